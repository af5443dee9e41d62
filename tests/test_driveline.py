"""Driveline kinematics, efficiencies and the no-spin lock (docs/model.md section 3.4)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from conftest import reference_vehicle
from tdyn import driveline as dl

REF = reference_vehicle()
W_T = 30.0
W_S = float(REF.driveline.demand_slip_width)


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


LOSSY = dataclasses.replace(REF.driveline, gear_efficiency=jnp.asarray(0.9), axle_efficiency=jnp.asarray(0.95))
I_TOTAL = float(LOSSY.gear_ratio * LOSSY.axle_ratio)
I_AXLE = float(LOSSY.axle_ratio)


def gearbox_powers(T_m, omega_m):
    """(motor power, carrier power) [W] through the lossy gearbox."""
    T_c = float(dl.carrier_torque(LOSSY, T_m, omega_m))
    return T_m * omega_m, T_c * omega_m / I_TOTAL


def axle_powers(T_axle, omega_axle):
    """(propeller-shaft power, wheel power) [W] through the lossy axle."""
    T_s = float(dl.shaft_torque(LOSSY, T_axle, omega_axle))
    return T_s * I_AXLE * omega_axle, T_axle * omega_axle


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["forwards", "reverse"])
def test_drive_loses_on_the_output_side_forwards_and_in_reverse(sign):
    """Drive, forwards (T, omega > 0) and reversing (T, omega < 0): the power flows motor -> wheels, so
    the output torque is eta times the ideal one in both directions, and output power = eta * input."""
    T_c = float(dl.carrier_torque(LOSSY, sign * 100.0, sign * 150.0))
    assert T_c == pytest.approx(sign * I_TOTAL * 100.0 * 0.9, rel=1e-9)
    assert float(dl.shaft_torque(LOSSY, sign * 1000.0, sign * 5.0)) == pytest.approx(sign * 1000.0 / (I_AXLE * 0.95), rel=1e-9)
    P_in, P_out = gearbox_powers(sign * 100.0, sign * 150.0)
    assert P_in > 0 and P_out == pytest.approx(0.9 * P_in, rel=1e-9)
    P_in, P_out = axle_powers(sign * 1000.0, sign * 5.0)
    assert P_in > 0 and P_out == pytest.approx(0.95 * P_in, rel=1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["forwards", "reverse"])
def test_overrun_moves_the_loss_to_the_motor_side(sign):
    """Overrun (torque against speed: the wheels drive the motor): the motor receives eta times the
    carrier's power, so the carrier torque is the motor torque over eta, and the axle shaft gets eta
    times the wheels' power. The old torque-sign law had the loss on the wrong side when reversing."""
    T_m, omega_m = -sign * 100.0, sign * 150.0
    assert float(dl.carrier_torque(LOSSY, T_m, omega_m)) == pytest.approx(I_TOTAL * T_m / 0.9, rel=1e-9)
    P_motor, P_carrier = gearbox_powers(T_m, omega_m)
    assert P_carrier < 0 and P_motor == pytest.approx(0.9 * P_carrier, rel=1e-9)
    P_shaft, P_wheels = axle_powers(-sign * 1000.0, sign * 5.0)
    assert P_wheels < 0 and P_shaft == pytest.approx(0.95 * P_wheels, rel=1e-9)


def test_factor_is_one_at_zero_power_and_exact_beyond_five_widths():
    w = dl.POWER_WIDTH_W
    assert float(dl.efficiency_factor(0.0, 150.0, 0.9)) == 1.0
    assert float(dl.efficiency_factor(2000.0, 0.0, 0.9)) == 1.0
    assert float(dl.efficiency_factor(1.0, 5.0 * w, 0.9)) == pytest.approx(0.9, rel=1e-5)
    assert float(dl.efficiency_factor(-1.0, 5.0 * w, 0.9)) == pytest.approx(1 / 0.9, rel=1e-5)
    s = np.asarray([dl.efficiency_factor(T, 1.0, 0.9) for T in np.linspace(-3 * w, 3 * w, 61)])
    assert np.all(np.diff(s) < 0)  # monotone from 1/eta (overrun) to eta (drive)


def test_unit_efficiency_is_bit_exact():
    """The reference vehicle's efficiencies of 1.0: the gear train is the ideal ratio, to the bit."""
    for T, omega in ((123.4, -5.0), (-7.0, 0.0), (0.0, 0.0)):
        assert float(dl.carrier_torque(REF.driveline, T, omega)) == float(REF.driveline.gear_ratio * REF.driveline.axle_ratio * T)
        assert float(dl.shaft_torque(REF.driveline, T, omega)) == float(T / REF.driveline.axle_ratio)


def test_nospin_drive_both_locked():
    lam = dl.nospin_lock(jnp.array([0.01, 0.012, 0.02, 0.02]), jnp.array([500.0, 600.0, 800.0, 800.0]), W_T, W_S)
    np.testing.assert_allclose(lam, 1.0, atol=1e-6)


def test_nospin_turn_outer_wheel_overruns_inner_stays_locked():
    # Left turn: the right (outer) wheels demand more speed, so their slip at carrier speed is lower
    # and their locked torque would brake.
    sx = jnp.array([0.01, -0.01, 0.02, -0.005])
    T = jnp.array([800.0, -600.0, 900.0, -400.0])
    lam = np.asarray(dl.nospin_lock(sx, T, W_T, W_S))
    assert lam[0] == pytest.approx(1.0, abs=1e-6) and lam[2] == pytest.approx(1.0, abs=1e-6)
    assert lam[1] < 1e-6 and lam[3] < 1e-5


def test_nospin_coast_in_a_turn_inner_keeps_braking():
    sx = jnp.array([-0.005, -0.02, -0.005, -0.02])
    T = jnp.array([-300.0, -900.0, -300.0, -900.0])
    lam = np.asarray(dl.nospin_lock(sx, T, W_T, W_S))
    np.testing.assert_allclose(lam[[0, 2]], 1.0, atol=1e-6)
    np.testing.assert_allclose(lam[[1, 3]], 0.0, atol=1e-6)


def test_nospin_tie_releases_one_wheel_worth():
    """Straight running with a dragged axle: the two half-released wheels carry one wheel's torque."""
    lam = np.asarray(dl.nospin_lock(jnp.full(4, -0.001), jnp.full(4, -400.0), W_T, W_S))
    np.testing.assert_allclose(lam, 0.5, atol=1e-6)


@pytest.mark.parametrize("T", [[500.0, 480.0, 0.0, 10.0], [-50.0, 20.0, -400.0, -400.0]])
def test_check_grads_nospin(T):
    check_grads(lambda sx, T: dl.nospin_lock(sx, T, W_T, W_S), (jnp.array([0.01, 0.0105, -0.002, 0.0]), jnp.array(T)),
                order=1, modes=("fwd", "rev"), eps=1e-6)


@pytest.mark.parametrize("sx", [[0.0, 0.0, 0.0, 0.0], [1.0, -1.0, -1.0, 1.0], [0.01, 0.01 + 0.5 * W_S, -0.002, -0.002 - 2 * W_S]])
def test_nospin_gradients_finite_at_zero_and_full_slip_and_within_the_demand_width(sx):
    """The default demand width w_s is narrow (docs/model.md section 3.4): the lock weights still have
    finite gradients, equal to central differences on a step well inside w_s, at zero slip
    (standstill, zero torque), full slip (|sx| = 1: sx_R - sx_L = 2e5 w_s) and inside the band."""
    T = jnp.array([0.0, 20.0, -400.0, -380.0])
    jac = jax.jacfwd(lambda x: dl.nospin_lock(x, T, W_T, W_S))(jnp.array(sx))
    assert np.all(np.isfinite(np.asarray(jac)))
    check_grads(lambda x, T: dl.nospin_lock(x, T, W_T, W_S), (jnp.array(sx), T), order=2, modes=("fwd", "rev"),
                eps=1e-3 * W_S)


@pytest.mark.parametrize("T,omega", [(0.0, 0.0), (0.0, 40.0), (300.0, 0.0), (-300.0, 0.2), (50.0, -3.0)])
def test_efficiency_gradients_finite_at_standstill_and_zero_torque(T, omega):
    """d/d(T, omega, eta) of the gearbox and axle torques: finite, and jax.grad equals central
    differences, at standstill, zero torque and within the power width."""
    def f(x):
        d = dataclasses.replace(LOSSY, gear_efficiency=x[2], axle_efficiency=x[2] + 0.05)
        return jnp.stack([dl.carrier_torque(d, x[0], x[1]), dl.shaft_torque(d, x[0], x[1])])

    x0 = jnp.array([T, omega, 0.9])
    jac = np.asarray(jax.jacrev(f)(x0))
    assert np.all(np.isfinite(jac))
    h = 1e-5
    for i in range(3):
        fd = (np.asarray(f(x0.at[i].add(h))) - np.asarray(f(x0.at[i].add(-h)))) / (2 * h)
        np.testing.assert_allclose(jac[:, i], fd, rtol=1e-6, atol=1e-6)
    check_grads(f, (x0,), order=2, modes=("fwd", "rev"), eps=1e-5)
