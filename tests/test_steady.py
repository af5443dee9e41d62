"""Steady straight operating points (DESIGN 3.8) and the seed study's qualitative LoR finding (DESIGN 1)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tdyn
from conftest import reference_vehicle
from tdyn import scenario

REF = reference_vehicle()
U = scenario.constant(carrier_speed_rad_s=3.0)
FIELDS = ("ground.K_m", "tire.k_z_N_per_m", "tire.eta_r", "body.cog_x_m")


def centred(params, x_ratio=0.5):
    L = params.body.wheelbase_m
    return dataclasses.replace(params, body=dataclasses.replace(params.body, cog_x_m=x_ratio * L, cog_y_m=jnp.asarray(0.0)))


def front_rear(params, inputs=U):
    _, out = tdyn.steady_state(params, inputs)
    return float(out["front_axle_torque_Nm"]), float(out["rear_axle_torque_Nm"])


def test_converges_to_a_root():
    _, out = tdyn.steady_state(REF, U)
    assert float(out["steady_residual"]) < 1e-9
    assert np.isfinite(float(out["front_axle_torque_Nm"]))


def test_thrusts_balance_resistances_in_a_steady_straight_run():
    _, out = tdyn.steady_state(centred(REF), U)
    assert float(jnp.sum(out["wheel_thrust_N"])) == pytest.approx(float(jnp.sum(out["wheel_resistance_N"])), rel=1e-6)


def test_total_torque_is_about_f_r_m_g_r_l():
    f, r = front_rear(REF)
    _, out = tdyn.steady_state(REF, U)
    r_l = float(REF.tire.r0_m) - float(jnp.mean(out["wheel_load_N"])) / float(REF.tire.k_z_N_per_m)
    expected = float(REF.ground.f_r) * float(REF.body.mass_kg) * 9.81 * r_l
    assert f + r == pytest.approx(expected, rel=0.03)


@pytest.mark.parametrize("axle_diff", ["nospin", "locked", "open"])
def test_symmetric_cog_gives_equal_axle_torques(axle_diff):
    p = centred(dataclasses.replace(REF, driveline=dataclasses.replace(REF.driveline, axle_diff=axle_diff)))
    f, r = front_rear(p)
    assert f == pytest.approx(r, rel=1e-9)
    assert f > 0


@pytest.mark.parametrize("x_ratio", [0.3, 0.42, 0.6])
def test_mirrored_lor_gives_mirrored_torques(x_ratio):
    f1, r1 = front_rear(centred(REF, x_ratio))
    f2, r2 = front_rear(centred(REF, 1.0 - x_ratio))
    assert f1 == pytest.approx(r2, rel=1e-8, abs=1e-6)
    assert r1 == pytest.approx(f2, rel=1e-8, abs=1e-6)


def lor_sweep(params, ratios):
    batched = tdyn.set_field(params, "body.cog_x_m", jnp.asarray(ratios) * params.body.wheelbase_m)
    axes = tdyn.set_field(jax.tree.map(lambda _: None, params), "body.cog_x_m", 0)
    _, out = jax.vmap(tdyn.steady_state, in_axes=(axes, None))(batched, U)
    return np.asarray(out["front_axle_torque_Nm"]), np.asarray(out["rear_axle_torque_Nm"])


def test_lor_sweep_front_torque_rises_and_total_stays_constant():
    """DESIGN 1: LoR 3:7 .. 7:3, front-axle torque rises, total within 5% of its mean."""
    front, rear = lor_sweep(REF, np.linspace(0.3, 0.7, 9))
    assert np.all(np.diff(front) > 0) and np.all(np.diff(rear) < 0)
    total = front + rear
    assert np.max(np.abs(total / total.mean() - 1.0)) < 0.05
    # The axle far from the CoG drives more torque.
    assert front[0] < rear[0] and front[-1] > rear[-1]


def test_refuses_a_drive_that_does_not_fix_the_speed():
    p = dataclasses.replace(REF, driveline=dataclasses.replace(REF.driveline, drive="torque"))
    with pytest.raises(ValueError, match="fixes the speed"):
        tdyn.steady_state(p, U)


def test_standstill_steady_state_is_rest_with_finite_gradients():
    u0 = scenario.constant(carrier_speed_rad_s=0.0)
    _, out = tdyn.steady_state(REF, u0)
    assert abs(float(out["vehicle_speed_mps"])) < 1e-12
    g = jax.grad(lambda K: tdyn.steady_state(tdyn.set_field(REF, "ground.K_m", K), u0)[1]["front_axle_torque_Nm"])(REF.ground.K_m)
    assert np.isfinite(float(g))


def front_of(values):
    p = REF
    for name, v in zip(FIELDS, values):
        p = tdyn.set_field(p, name, v)
    return tdyn.steady_state(p, U)[1]["front_axle_torque_Nm"]


def test_implicit_gradients_match_central_differences():
    x0 = jnp.stack([tdyn.get_field(REF, n) for n in FIELDS])
    fwd = np.asarray(jax.jacfwd(front_of)(x0))
    rev = np.asarray(jax.grad(front_of)(x0))
    np.testing.assert_allclose(fwd, rev, rtol=1e-10)
    f = jax.jit(front_of)
    for i in range(len(FIELDS)):
        h = 1e-5 * float(x0[i])
        fd = (float(f(x0.at[i].add(h))) - float(f(x0.at[i].add(-h)))) / (2 * h)
        assert fwd[i] == pytest.approx(fd, rel=1e-4), FIELDS[i]
