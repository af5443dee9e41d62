"""The point function of a design sweep: one design point's vector x [F] of numeric grid values (and a
0/1 flag for 4WS) -> its chosen outputs [K], with d(output)/d(x) [K, F] by forward mode (docs/model.md section 7).

- steady: `steady_state` of constant inputs (docs/model.md section 3.8), straight or a steady circle;
- rollout: the protocol's unit-amplitude inputs (`template`: straight, or the steering cycle for FWS /
  4WS turns) scaled by the point's command amplitudes (every protocol is linear in them: speed,
  torque, pedal, grade, steer angles), rolled out from rest by the backend's stepper in `lax.scan`,
  keeping only the last step's outputs and the reference point's path, so memory per point does not
  grow with the outputs logged. Straight runs report the lateral deviation of the rear-axle centre
  (docs/model.md section 3.6) at `distance_m` of path (or at the end of the run) and the path covered;
  steering runs report the end of the steady circle of the steering cycle.
With `grad`, `jax.jacfwd` of the point function: forward mode through the rollout, implicit-function
derivatives through the steady state (tdyn.steady's custom_jvp).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from tdyn import backend as backends
from tdyn import scenario, simulate, steering
from tdyn.params import VehicleParams, set_field
from tdyn.steady import steady_state
from tdyn.sweep.grid import SCENARIO
from tdyn.vehicle import derivative, initial_state

DEFAULT_OUTPUTS = ("front_axle_torque_Nm", "rear_axle_torque_Nm", "front_share", "windup_power_W",
                   "vehicle_speed_mps", "yaw_rate_rad_s")
STRAIGHT_OUTPUTS = ("lateral_deviation_m", "path_m")
DIAGNOSTICS = ("steady_residual", "steady_converged")  # reported by every steady sweep; no derivatives


@dataclass(frozen=True)
class Plan:
    """The static description of a sweep's point function (hashable: one compile per plan and shape)."""

    kind: str  # steady, straight (rollout), cycle (rollout of the steering cycle; FWS or 4WS per point)
    vehicle: tuple[str, ...]  # numeric vehicle fields, in x order
    scenario: tuple[str, ...]  # numeric scenario fields, after them in x
    outputs: tuple[str, ...]
    steering: bool  # a turn (steer.radius_m given)
    convention: str = "reference"
    distance_m: float | None = None
    grad: bool = False
    backend: backends.Backend = backends.Planar()  # rollouts; substeps set (at_dt)


def command(plan: Plan, p: VehicleParams, x, four_ws):
    """The inputs of one instant for a design point (the amplitudes of a rollout protocol)."""
    s = {k: SCENARIO[k].default for k in SCENARIO}
    s.update({name: x[len(plan.vehicle) + i] for i, name in enumerate(plan.scenario)})
    steer = jnp.zeros(4)
    if plan.steering:
        L, t, R = p.body.wheelbase_m, p.body.track_m, s["steer.radius_m"]
        turn = {m: steering.ackermann(m, steering.reference_radius(m, R, L, t, plan.convention), L, t)
                for m in steering.MODES}
        steer = jnp.where(four_ws > 0.5, turn["4ws"], turn["fws"])
    return scenario.constant(s["scenario.carrier_speed_rad_s"], s["scenario.motor_torque_Nm"],
                             jnp.arctan(s["scenario.grade_pct"] / 100.0), steer, s["scenario.pedal"], motor_large=1.0)


def _derived(out: dict) -> dict:
    """The outputs with front_share = front / (front + rear axle torque) (NaN where the total is 0)."""
    f, r = out["front_axle_torque_Nm"], out["rear_axle_torque_Nm"]
    total = f + r
    ok = jnp.abs(total) > 1e-9
    return {**out, "front_share": jnp.where(ok, f / jnp.where(ok, total, 1.0), jnp.nan)}


def values(plan: Plan, base: VehicleParams, template, x, four_ws):
    """The chosen outputs [K] of one design point x [F] (the point function)."""
    p = base
    for i, name in enumerate(plan.vehicle):
        p = set_field(p, name, x[i])
    u = command(plan, p, x, four_ws)
    if plan.kind == "steady":
        _, out = steady_state(p, u)
        out = _derived(out)
        return jnp.stack([out[k] for k in plan.outputs])

    first = jax.tree.map(lambda prof, amp: prof[0] * amp, template, u)
    state0, step = plan.backend.stepper(p, first)

    def body(carry, unit, unit_next):
        state, _ = carry
        state, out = step(state, *(jax.tree.map(jnp.multiply, v, u) for v in (unit, unit_next)))
        return (state, out), (out["ref_x_m"], out["ref_y_m"])

    shapes = jax.eval_shape(lambda: step(state0, first, first)[1])
    zeros = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)
    (_, last), (ref_x, ref_y) = simulate.scan(body, (state0, zeros), template)
    out = _derived(last)
    if plan.kind == "straight":
        out["lateral_deviation_m"], out["path_m"] = simulate.path_deviation(ref_x, ref_y, plan.distance_m)
    return jnp.stack([out[k] for k in plan.outputs])


def _value_and_jacfwd(f, x):
    """f(x) [K] and its forward-mode Jacobian [K, F], from one vmapped jvp over the unit tangents."""
    basis = jnp.eye(x.shape[0], dtype=x.dtype)
    val, tang = jax.vmap(lambda v: jax.jvp(f, (x,), (v,)), out_axes=(None, 1))(basis)
    return val, tang


def batched(plan: Plan):
    """The chunk function: the point function vmapped over the points of a chunk; returns
    (values [C, K], Jacobians [C, K, F], empty without grad). tdyn.sweep.devices traces, stores and
    compiles it (tdyn.programs)."""

    def one(base, template, x, four_ws):
        f = lambda z: values(plan, base, template, z, four_ws)
        if plan.grad:
            return _value_and_jacfwd(f, x)
        v = f(x)
        return v, jnp.zeros(v.shape + (0,), v.dtype)

    return jax.vmap(one, in_axes=(None, None, 0, 0))


def template(kind: str, dt_s: float, duration_s: float):
    """The unit-amplitude inputs [N] of a rollout (kind "straight", or "cycle": the steering cycle up to
    the end of its steady circle), every command 1 and steer 1 rad on each wheel: a design point's
    inputs are these times its command amplitudes (the inputs of one instant from `command`)."""
    if kind == "straight":
        return scenario.straight(duration_s, dt_s, carrier_speed_rad_s=1.0, motor_torque_Nm=1.0, grade_rad=1.0,
                                 pedal=1.0, motor_large=1.0)
    u = scenario.steering_cycle(dt_s, np.ones(4), carrier_speed_rad_s=1.0, pedal=1.0, motor_large=1.0)
    end = min(int(round(scenario.steering_cycle_circle_end_s() / dt_s)) + 1, u.grade_rad.shape[0])
    return jax.tree.map(lambda a: a[:end], u)


def output_names(params: VehicleParams, kind: str, backend: backends.Backend = backends.Planar()) -> tuple[str, ...]:
    """The scalar outputs a sweep of this kind ("steady", "straight", "cycle") on this backend can report."""
    u = scenario.constant(3.0)
    if kind == "steady":
        shapes = jax.eval_shape(lambda: derivative(params, initial_state(params, u), u)[2])
    else:
        shapes = backends.channels(backend, params, u)
    names = [k for k, v in shapes.items() if v.shape == ()] + ["front_share"]
    names += list(DIAGNOSTICS) if kind == "steady" else []
    names += list(STRAIGHT_OUTPUTS) if kind == "straight" else []
    return tuple(names)
