"""Driveline kinematics, efficiencies and the no-spin lock (docs/model.md section 3.4)."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from conftest import reference_vehicle
from tdyn import driveline as dl

REF = reference_vehicle()
W_T = 30.0


@pytest.mark.parametrize("axle_diff", ["nospin", "locked", "open"])
@pytest.mark.parametrize("centre", ["rigid", "open"])
def test_coordinates_are_orthogonal_and_carrier_is_mean_wheel_speed(axle_diff, centre):
    d = dataclasses.replace(REF.driveline, axle_diff=axle_diff, centre=centre)
    A = dl.coordinates(d)
    n = 1 + (centre == "open") + 2 * (axle_diff == "open")
    assert A.shape == (4, n)
    G = A.T @ A
    np.testing.assert_allclose(G, np.diag(np.diag(G)))
    np.testing.assert_allclose(A[:, 0], 1.0)
    M = np.asarray(dl.inertias(d, REF.tire, A))
    assert M.shape == (n,) and np.all(M > 0)


def test_open_differential_equilibrium_is_equal_torques():
    """With open axles, the generalised forces on the difference speeds vanish iff the torques are equal."""
    d = dataclasses.replace(REF.driveline, axle_diff="open", centre="open")
    A = dl.coordinates(d)
    T = np.array([300.0, 300.0, 300.0, 300.0])
    np.testing.assert_allclose((A.T @ T)[1:], 0.0)
    assert np.any((A.T @ np.array([300.0, 200.0, 300.0, 300.0]))[1:] != 0)


def test_efficiency_by_power_flow_direction():
    d = dataclasses.replace(REF.driveline, gear_efficiency=jnp.asarray(0.9), axle_efficiency=jnp.asarray(0.95))
    assert float(dl.carrier_torque(d, 100.0)) == pytest.approx(26.85 * 100 * 0.9, rel=1e-3)
    assert float(dl.carrier_torque(d, -100.0)) == pytest.approx(-26.85 * 100 / 0.9, rel=1e-3)
    assert float(dl.shaft_torque(d, 1000.0)) == pytest.approx(1000 / 0.95, rel=1e-3)
    assert float(dl.shaft_torque(d, -1000.0)) == pytest.approx(-1000 * 0.95, rel=1e-3)
    assert float(dl.motor_speed(d, 2.0)) == pytest.approx(2.0 * 26.85)


def test_nospin_drive_both_locked():
    lam = dl.nospin_lock(jnp.array([0.01, 0.012, 0.02, 0.02]), jnp.array([500.0, 600.0, 800.0, 800.0]), W_T)
    np.testing.assert_allclose(lam, 1.0, atol=1e-6)


def test_nospin_turn_outer_wheel_overruns_inner_stays_locked():
    # Left turn: the right (outer) wheels demand more speed, so their slip at carrier speed is lower
    # and their locked torque would brake.
    sx = jnp.array([0.01, -0.01, 0.02, -0.005])
    T = jnp.array([800.0, -600.0, 900.0, -400.0])
    lam = np.asarray(dl.nospin_lock(sx, T, W_T))
    assert lam[0] == pytest.approx(1.0, abs=1e-6) and lam[2] == pytest.approx(1.0, abs=1e-6)
    assert lam[1] < 1e-6 and lam[3] < 1e-5


def test_nospin_coast_in_a_turn_inner_keeps_braking():
    sx = jnp.array([-0.005, -0.02, -0.005, -0.02])
    T = jnp.array([-300.0, -900.0, -300.0, -900.0])
    lam = np.asarray(dl.nospin_lock(sx, T, W_T))
    np.testing.assert_allclose(lam[[0, 2]], 1.0, atol=1e-6)
    np.testing.assert_allclose(lam[[1, 3]], 0.0, atol=1e-6)


def test_nospin_tie_releases_one_wheel_worth():
    """Straight running with a dragged axle: the two half-released wheels carry one wheel's torque."""
    lam = np.asarray(dl.nospin_lock(jnp.full(4, -0.001), jnp.full(4, -400.0), W_T))
    np.testing.assert_allclose(lam, 0.5, atol=1e-6)


@pytest.mark.parametrize("T", [[500.0, 480.0, 0.0, 10.0], [-50.0, 20.0, -400.0, -400.0]])
def test_check_grads_nospin(T):
    check_grads(lambda sx, T: dl.nospin_lock(sx, T, W_T), (jnp.array([0.01, 0.0105, -0.002, 0.0]), jnp.array(T)),
                order=1, modes=("fwd", "rev"), eps=1e-6)


def test_check_grads_efficiency():
    d = dataclasses.replace(REF.driveline, gear_efficiency=jnp.asarray(0.9), axle_efficiency=jnp.asarray(0.95))
    check_grads(lambda T: jnp.stack([dl.carrier_torque(d, T), dl.shaft_torque(d, T)]), (0.3,), order=1,
                modes=("fwd", "rev"), eps=1e-6)
