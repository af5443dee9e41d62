"""The planar vehicle's derivative: balances, symmetry, and finiteness at the singular points (docs/model.md section 3.6, 8)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree
from jax.test_util import check_grads

from conftest import reference_vehicle
from tdyn import scenario, vehicle

REF = reference_vehicle()
VARIANTS = [("nospin", "rigid"), ("locked", "rigid"), ("open", "open")]


def variant(axle_diff, centre, drive="speed"):
    return dataclasses.replace(REF, driveline=dataclasses.replace(REF.driveline, axle_diff=axle_diff, centre=centre, drive=drive))


def state_with(params, v_x=0.0, v_y=0.0, r=0.0, omega=0.0, a=(0.0, 0.0)):
    s = vehicle.initial_state(params, scenario.constant())
    dyn = dataclasses.replace(s.dyn, body=jnp.array([v_x, v_y, r]), driveline=s.dyn.driveline.at[0].set(omega),
                              load=jnp.array(a))
    return dataclasses.replace(s, dyn=dyn)


SINGULAR = {
    "standstill": dict(),
    "locked wheels at 2 m/s": dict(v_x=2.0, omega=0.0),
    "spinning wheels at standstill": dict(v_x=0.0, omega=10.0),
    "sliding sideways": dict(v_x=0.0, v_y=1.0, r=0.3),
    "wheel lift": dict(v_x=1.5, omega=3.0, a=(0.0, 9.0)),
}


@pytest.mark.parametrize("axle_diff,centre", VARIANTS)
def test_outputs_and_gradients_finite_at_singular_points(axle_diff, centre):
    p = variant(axle_diff, centre)
    u = scenario.constant(carrier_speed_rad_s=3.0, steer_rad=(0.1, 0.08, 0.0, 0.0))
    template = state_with(p)
    _, unravel = ravel_pytree(template.dyn)

    def f(z, K, k_z, x_g):
        q = dataclasses.replace(p, ground=dataclasses.replace(p.ground, K_m=K),
                                tire=dataclasses.replace(p.tire, k_z_N_per_m=k_z),
                                body=dataclasses.replace(p.body, cog_x_m=x_g))
        _, rates, out = vehicle.derivative(q, dataclasses.replace(template, dyn=unravel(z)), u)
        return ravel_pytree(rates)[0], out

    def g(*a):
        rates, out = f(*a)
        return jnp.concatenate([rates, jnp.stack([out["front_axle_torque_Nm"], out["rear_axle_torque_Nm"]])])

    args = (p.ground.K_m, p.tire.k_z_N_per_m, p.body.cog_x_m)
    value = jax.jit(f)
    fwd = jax.jit(jax.jacfwd(g, argnums=(0, 1, 2, 3)))
    rev = jax.jit(jax.jacrev(g, argnums=(0, 1, 2, 3)))
    for case, kw in SINGULAR.items():
        z = ravel_pytree(state_with(p, **kw).dyn)[0]
        for name, tree in (("value", value(z, *args)), ("jacfwd", fwd(z, *args)), ("jacrev", rev(z, *args))):
            for leaf in jax.tree.leaves(tree):
                assert np.all(np.isfinite(leaf)), f"{case}: non-finite {name}"


def test_wheel_lift_case_lifts_the_left_wheels():
    p = REF
    _, _, out = vehicle.derivative(p, state_with(p, **SINGULAR["wheel lift"]), scenario.constant(3.0))
    W = np.asarray(out["wheel_load_N"])
    assert W[0] < 1.0 and W[2] < 1.0
    assert abs(float(out["wheel_thrust_N"][0])) < 1.0


def test_force_balance_and_resistance_at_zero_slip():
    """Wheels rolling at their free speed: no thrust, only rolling resistance decelerates the body."""
    p = variant("locked", "rigid", drive="torque")
    sym = dataclasses.replace(p, body=dataclasses.replace(p.body, cog_x_m=p.body.wheelbase_m / 2, cog_y_m=jnp.asarray(0.0)))
    _, _, out = vehicle.derivative(sym, state_with(sym, v_x=2.0), scenario.constant())
    r_e = float(out["rolling_radius_m"][0])
    np.testing.assert_allclose(out["rolling_radius_m"], r_e, rtol=1e-14)
    _, rates, out = vehicle.derivative(sym, state_with(sym, v_x=2.0, omega=2.0 / r_e), scenario.constant())
    np.testing.assert_allclose(out["wheel_thrust_N"], 0.0, atol=1e-6)
    decel = -float(sym.ground.f_r) * 9.81 * 2.0 / np.hypot(2.0, float(sym.sim.v_eps_mps))
    assert float(rates.body[0]) == pytest.approx(decel, rel=1e-9)
    assert float(out["front_axle_torque_Nm"]) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("axle_diff", ["nospin", "locked", "open"])
def test_check_grads_derivative(axle_diff):
    p = variant(axle_diff, "rigid")
    s = state_with(p, v_x=1.5, v_y=0.02, r=0.01, omega=2.9)
    u = scenario.constant(3.0, steer_rad=(0.05, 0.04, 0.0, 0.0))
    z0, unravel = ravel_pytree(s.dyn)

    def f(z, eta_r, phi):
        q = dataclasses.replace(p, tire=dataclasses.replace(p.tire, eta_r=eta_r),
                                ground=dataclasses.replace(p.ground, phi_deg=phi))
        _, rates, out = vehicle.derivative(q, dataclasses.replace(s, dyn=unravel(z)), u)
        return jnp.concatenate([ravel_pytree(rates)[0], jnp.stack([out["front_axle_torque_Nm"], out["rear_axle_torque_Nm"]])])

    check_grads(f, (z0, p.tire.eta_r, p.ground.phi_deg), order=1, modes=("fwd", "rev"), eps=1e-7, rtol=1e-4)


def test_static_contact_carries_the_weight_on_the_grade():
    """Static loads sum to m g cos(grade); the tires under them are tire.contact's."""
    from tdyn import loads, tire

    p = reference_vehicle()
    grade = 0.1
    sc = vehicle.static_contact(p, grade)
    np.testing.assert_allclose(float(jnp.sum(sc.tire.W)), float(sc.mass.m * loads.G * jnp.cos(grade)), rtol=1e-12)
    W = loads.wheel_loads(p.body, loads.mass_properties(p.body), 0.0, 0.0, grade)
    np.testing.assert_array_equal(np.asarray(sc.tire.r_e), np.asarray(tire.contact(p.tire, W).r_e))

