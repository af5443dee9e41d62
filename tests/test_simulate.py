"""Rollouts: agreement with the steady state, time-step convergence, gradients, no retrace, batching."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tdyn
from conftest import reference_vehicle
from tdyn import scenario, simulate

REF = reference_vehicle()
FIELDS = ("ground.K_m", "tire.k_z_N_per_m", "tire.eta_r", "body.cog_x_m")
KEYS = ("front_axle_torque_Nm", "rear_axle_torque_Nm", "vehicle_speed_mps")


def with_dt(params, dt):
    return dataclasses.replace(params, sim=dataclasses.replace(params.sim, dt_s=jnp.asarray(dt)))


def run(params, duration=20.0, speed=3.0):
    dt = float(params.sim.dt_s)
    u = scenario.straight(duration, dt, speed)
    s0 = tdyn.initial_state(params, jax.tree.map(lambda a: a[0], u))
    _, out = tdyn.rollout(params, s0, u)
    return {k: float(out[k][-1]) for k in KEYS}, out


CASES = {"reference": REF, "LoR 3:7 (front axle dragged)": tdyn.set_field(REF, "body.cog_x_m", jnp.asarray(0.84))}


@pytest.fixture(scope="module", params=list(CASES))
def ends(request):
    p = CASES[request.param]
    _, steady = tdyn.steady_state(p, scenario.constant(3.0))
    return {"steady": {k: float(steady[k]) for k in KEYS}, "dt": run(p)[0], "dt/2": run(with_dt(p, 0.001))[0]}


def test_rollout_end_agrees_with_steady_state(ends):
    for k in KEYS:
        assert ends["dt"][k] == pytest.approx(ends["steady"][k], rel=5e-3), k


def test_halving_dt_changes_steady_outputs_by_less_than_one_percent(ends):
    for k in KEYS:
        assert ends["dt/2"][k] == pytest.approx(ends["dt"][k], rel=1e-2), k


def test_stable_at_5_ms_from_rest():
    end, out = run(with_dt(REF, 0.005), duration=10.0)
    assert all(np.all(np.isfinite(v)) for v in out.values())
    _, steady = tdyn.steady_state(REF, scenario.constant(3.0))
    assert end["front_axle_torque_Nm"] == pytest.approx(float(steady["front_axle_torque_Nm"]), rel=5e-3)


def test_standstill_stays_at_rest():
    end, out = run(REF, duration=2.0, speed=0.0)
    assert all(np.all(np.isfinite(v)) for v in out.values())
    assert np.max(np.abs(out["vehicle_speed_mps"])) < 1e-9


def test_no_retrace_for_new_parameter_values():
    run(REF)
    size = tdyn.rollout._cache_size()
    for K, x in ((0.02, 1.3), (0.011, 1.7)):
        p = tdyn.set_field(tdyn.set_field(REF, "ground.K_m", jnp.asarray(K)), "body.cog_x_m", jnp.asarray(x))
        run(p)
    assert tdyn.rollout._cache_size() == size


def test_batch_rollout_equals_single_rollouts():
    xs = jnp.array([1.0, 1.512, 1.9])
    dt = float(REF.sim.dt_s)
    u = scenario.straight(3.0, dt, 3.0)
    s0 = tdyn.initial_state(REF, jax.tree.map(lambda a: a[0], u))
    batched = jax.tree.map(lambda a: jnp.broadcast_to(a, (3,) + a.shape), REF)
    batched = tdyn.set_field(batched, "body.cog_x_m", xs)
    _, out = tdyn.batch_rollout(batched, s0, u, in_axes=(0, None, None))
    for i, x in enumerate(xs):
        _, single = tdyn.rollout(tdyn.set_field(REF, "body.cog_x_m", x), s0, u)
        np.testing.assert_allclose(out["front_axle_torque_Nm"][i], single["front_axle_torque_Nm"], rtol=1e-10, atol=1e-8)


def front_after(values, duration=10.0):
    p = REF
    for name, v in zip(FIELDS, values):
        p = tdyn.set_field(p, name, v)
    u = scenario.straight(duration, float(REF.sim.dt_s), 3.0)
    s0 = tdyn.initial_state(p, jax.tree.map(lambda a: a[0], u))
    _, out = simulate._rollout(p, s0, u)
    return out["front_axle_torque_Nm"][-1]


def test_rollout_gradients_match_central_differences():
    """d(front-axle torque)/d(K, k_z, eta_r, cog_x) after a 10 s rollout, forward mode vs central FD."""
    x0 = jnp.stack([tdyn.get_field(REF, n) for n in FIELDS])
    jac = np.asarray(jax.jit(jax.jacfwd(front_after))(x0))
    f = jax.jit(front_after)
    for i in range(len(FIELDS)):
        h = 1e-5 * float(x0[i])
        fd = (float(f(x0.at[i].add(h))) - float(f(x0.at[i].add(-h)))) / (2 * h)
        assert jac[i] == pytest.approx(fd, rel=1e-4), FIELDS[i]


def test_written_out_tangent_of_the_step_equals_forward_mode_through_it():
    """simulate.step's custom JVP against jax.jacfwd traced through the plain step (step.fun), over
    a start from rest that passes through the transient, with tangents of the time step and of the
    inputs (a scale of the speed command, so u_k and u_k+1 both carry one) as well."""
    fields = FIELDS + ("sim.dt_s",)
    x0 = jnp.concatenate([jnp.stack([tdyn.get_field(REF, n) for n in fields]), jnp.ones(1)])
    u = scenario.straight(1.5, float(REF.sim.dt_s), 3.0, ramp_s=0.5)

    def torques(step, values):
        p = REF
        for name, v in zip(fields, values):
            p = tdyn.set_field(p, name, v)
        us = dataclasses.replace(u, carrier_speed_rad_s=u.carrier_speed_rad_s * values[-1])
        s0 = tdyn.initial_state(p, jax.tree.map(lambda a: a[0], us))
        _, out = jax.lax.scan(lambda s, uu: step(p, s, *uu), s0, (us, simulate.next_inputs(us)))
        return jnp.stack([out["front_axle_torque_Nm"], out["x_m"]])[:, ::25]

    written = jax.jit(jax.jacfwd(lambda x: torques(simulate.step, x)))(x0)
    traced = jax.jit(jax.jacfwd(lambda x: torques(simulate.step.fun, x)))(x0)
    scale = np.max(np.abs(traced), axis=(0, 1))
    assert np.all(scale > 0)
    np.testing.assert_array_less(np.max(np.abs(written - traced), axis=(0, 1)) / scale, 1e-10)


def test_the_step_follows_a_ramp_input_without_lag():
    """z' = lam (u(t) - z) under the ramp u = t: the exact solution trails u by 1 / lam once the
    transient has died. The step with the input term f_u (u_k+1 - u_k) is backward Euler, whose ramp
    solution trails by exactly 1 / lam at any h; without it (input held over the step) by 1 / lam + h."""
    lam, h = 20.0, 0.01
    f = lambda z, u: (lam * (u - z), None)

    def body(z, k):
        z1, _ = simulate.linearly_implicit_euler(f, z, k * h, (k + 1) * h, h)
        return z1, z1

    ks = jnp.arange(400.0)
    z = np.asarray(jax.lax.scan(body, jnp.zeros(1), ks)[1])[:, 0]
    trail = (ks + 1) * h - z
    np.testing.assert_allclose(trail[-50:], 1 / lam, rtol=1e-9)


def test_input_driven_outputs_do_not_lag_with_the_time_step():
    """The speed during a speed-command ramp at dt = 10 and 5 ms against 0.5 ms: the time shift that
    best maps the coarse trace onto the fine one stays under 0.2 ms (the step held the input over the
    step before, which lagged it by about dt: 9.6 ms at 10 ms)."""
    def speed(dt):
        p = tdyn.set_field(REF, "sim.dt_s", dt)
        u = scenario.straight(4.0, dt, 3.0, ramp_s=4.0)
        _, out = simulate.rollout(p, tdyn.initial_state(p, jax.tree.map(lambda a: a[0], u)), u)
        return np.arange(u.pedal.shape[0]) * dt, np.asarray(out["vehicle_speed_mps"])

    t_ref, y_ref = speed(0.0005)
    slope = np.gradient(y_ref, t_ref)
    for dt in (0.01, 0.005):
        t, y = speed(dt)
        mid = (t > 1.5) & (t < 3.5)
        dy = np.interp(t[mid], t_ref, slope)
        lag = np.sum((np.interp(t[mid], t_ref, y_ref) - y[mid]) * dy) / np.sum(dy * dy)
        assert abs(lag) < 2e-4, (dt, lag)


def test_reverse_mode_through_the_rollout_matches_forward_mode():
    x0 = jnp.stack([tdyn.get_field(REF, n) for n in FIELDS])
    short = lambda x: front_after(x, duration=1.0)
    np.testing.assert_allclose(jax.jit(jax.grad(short))(x0), jax.jit(jax.jacfwd(short))(x0), rtol=1e-8)


def test_checkpointed_segments_give_the_same_rollout_and_gradient_in_less_memory():
    """90 steps in segments of 40 (the last one padded): the same loss (outputs cut to the horizon,
    the final state held through the padding) and gradient; reverse mode stores less (XLA's own
    accounting of the compiled gradient's temporaries)."""
    x0 = jnp.stack([tdyn.get_field(REF, n) for n in FIELDS])
    u = scenario.straight(90 * float(REF.sim.dt_s), float(REF.sim.dt_s), 3.0, ramp_s=0.1)

    def loss(segment):
        def f(values):
            p = REF
            for name, v in zip(FIELDS, values):
                p = tdyn.set_field(p, name, v)
            final, out = simulate._rollout(p, tdyn.initial_state(p, jax.tree.map(lambda a: a[0], u)), u, segment)
            assert out["front_axle_torque_Nm"].shape == (90,)
            return jnp.sum(out["front_axle_torque_Nm"] ** 2) + 1e6 * jnp.sum(final.pose)
        return f

    compiled = [jax.jit(jax.value_and_grad(loss(seg))).lower(x0).compile() for seg in (None, 40)]
    (v0, g0), (v1, g1) = (c(x0) for c in compiled)
    np.testing.assert_allclose(v1, v0, rtol=1e-12)
    np.testing.assert_allclose(g1, g0, rtol=1e-10)
    temp = [c.memory_analysis().temp_size_in_bytes for c in compiled]
    assert temp[1] < temp[0]


def test_torque_drive_accelerates_with_excess_torque():
    p = dataclasses.replace(REF, driveline=dataclasses.replace(REF.driveline, drive="torque"))
    dt = float(p.sim.dt_s)
    resist = float(p.ground.f_r * p.body.mass_kg) * 9.81 * float(p.tire.r0_m) / float(p.driveline.gear_ratio)
    u = scenario.straight(5.0, dt, motor_torque_Nm=2.0 * resist, ramp_s=0.5)
    s0 = tdyn.initial_state(p, jax.tree.map(lambda a: a[0], u))
    _, out = tdyn.rollout(p, s0, u)
    v = np.asarray(out["vehicle_speed_mps"])
    assert np.all(np.isfinite(v)) and v[-1] > v[len(v) // 2] > 0.05


def test_planar_backend_rollout_is_the_planar_kernel_bit_for_bit():
    """tdyn.backend.rollout on Planar() scans the same step as simulate.rollout, from the same start."""
    u = scenario.straight(1.0, float(REF.sim.dt_s), 3.0)
    _, kernel = tdyn.rollout(REF, tdyn.initial_state(REF, jax.tree.map(lambda a: a[0], u)), u)
    _, planar = tdyn.backend.rollout(tdyn.backend.Planar(), REF, u)
    assert kernel.keys() == planar.keys()
    for k in kernel:
        np.testing.assert_array_equal(np.asarray(planar[k]), np.asarray(kernel[k]), err_msg=k)
    assert tdyn.backend.by_name("planar") == tdyn.backend.Planar() and tdyn.backend.Planar().steady
    with pytest.raises(tdyn.ParamError, match="needs the 3D model"):
        tdyn.backend.by_name("planar", terrain=None)


@pytest.mark.parametrize("backend, duration_s", [(tdyn.backend.Planar(), 1.5), (tdyn.backend.MJX(), 0.3)],
                         ids=["planar", "mjx"])
def test_tangent_rollouts_equal_jacfwd_of_the_vmapped_rollouts(backend, duration_s):
    """backend.tangent_rollouts (forward sensitivities carried through one scan) against jax.jacfwd
    of the same runs rolled out by backend.rollout and vmapped, on the planar and the 3D backend (the
    fit's Jacobian on either): two runs with different CoG and speed commands, derivatives in K, k_z
    and the CoG, which also moves the start's wheel loads."""
    u = scenario.straight(duration_s, float(REF.sim.dt_s), 3.0, ramp_s=0.5)
    inputs = jax.tree.map(lambda a: jnp.stack([a, 0.7 * a]), u)
    base = tdyn.set_field(jax.tree.map(lambda a: jnp.stack([a, a]), REF), "body.cog_x_m", jnp.array([1.4, 1.7]))
    names = ("front_axle_torque_Nm", "vehicle_speed_mps")
    backend = backend.at_dt(float(REF.sim.dt_s))

    def params_of(x):
        p = tdyn.set_field(base, "ground.K_m", jnp.broadcast_to(x[0], (2,)))
        p = tdyn.set_field(p, "tire.k_z_N_per_m", jnp.broadcast_to(x[1], (2,)))
        return tdyn.set_field(p, "body.cog_x_m", base.body.cog_x_m + x[2])

    def channels(x):
        out = jax.vmap(lambda q, uu: tdyn.backend.rollout(backend, q, uu)[1])(params_of(x), inputs)
        return jnp.stack([out[c] for c in names])

    x0 = jnp.array([0.013, 8.6e5, 0.0])
    y, dy = jax.jit(lambda x: tdyn.backend.tangent_rollouts(backend, params_of, x, inputs, names))(x0)
    assert y.shape == (2, 2, u.grade_rad.shape[0]) and dy.shape == y.shape + (3,)
    def channels_twice(x):
        c = channels(x)
        return c, c

    expected, values = jax.jit(jax.jacfwd(channels_twice, has_aux=True))(x0)
    np.testing.assert_allclose(np.asarray(y), np.asarray(values), rtol=1e-12, atol=1e-9)
    expected = np.asarray(expected)
    scale = np.max(np.abs(expected), axis=(0, 1, 2))
    assert np.all(scale > 0)
    np.testing.assert_array_less(np.max(np.abs(np.asarray(dy) - expected), axis=(0, 1, 2)) / scale, 1e-10)
