"""Rollouts of the 3D model (docs/model.md section 3.9): MJX rigid-body dynamics, tdyn tires, driveline and drive.

One step of the scan is one logged sample of length params.sim.dt_s, split into `substeps` MJX
steps of h = dt / substeps. Each sub-step, from the current state:
 1. the steer angles of the inputs are set on the steering hinges and the driveline's wheel speeds
    on the spin hinges (the driveline is the wheels' spin dynamics, as in the planar model);
 2. mjx.fwd_position and mjx.fwd_velocity give the wheel centres p, the knuckle axes and the body
    velocities; the wheel-centre velocity is v = v_o + w x (p - x_o) (free joint: origin velocity
    in world axes, angular velocity in body axes);
 3. per wheel, the ground (terrain.py) gives height z_g and normal n; the wheel centre's distance to
    the ground is d = (p_z - z_g) n_z, the tire deflection delta = r0 - d, its rate -v.n, and the
    wheel load W = tire.vertical_force(delta, rate). The wheel axes are the knuckle's heading
    projected on the ground, e_x, and e_y = n x e_x; v_x = v.e_x, v_y = v.e_y;
 4. vehicle.wheels (the planar model's tire, ground, driveline and drive-source function) gives the
    ground forces, and the driveline and drive states step by simulate.linearly_implicit_euler, as
    in the planar model (the slip stiffness against the wheel inertia is the stiff part);
 5. the force F = F_x e_x + F_y e_y + W n acts at the contact point p - d n through xfrc_applied
    (force and torque about the wheel's centre of mass, its centre); the hinges take the opposite of
    that torque's components along their axes (the drive torque on the spin joint, the steering
    reaction on the steer joint), so the wrench reaches the chassis as through a welded wheel;
 6. mjx.fwd_actuation, mjx.fwd_acceleration and mjx.euler advance the body.
The tire forces are explicit in the body motion (step 5 uses the state of step 2); the slip
stiffness at standstill (v_t = v_eps) then needs h <~ 0.5 ms, hence the default of 4 sub-steps per
2 ms sample. Each logged step is wrapped in jax.checkpoint, so reverse mode stores one state per
sample and recomputes the sub-steps.

Outputs carry the planar rollout's names (tdyn.simulate.rollout) for the channels the 3D model has,
plus roll_rad (left side up), pitch_rad (nose up), cog_height_m (world z of the CoG) and
wheel_deflection_m [4]; x_m, y_m are the CoG's world position (the CoG starts at the origin).
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from tdyn import backend, loads, simulate, smooth, vehicle
from tdyn import tire as tr
from tdyn import driveline as dl
from tdyn.mjx import _mujoco, terrain as terrain_mod
from tdyn.mjx import model as mdl
from tdyn.params import VehicleParams
from tdyn.scenario import Inputs

MAX_SUBSTEP_S = 5e-4  # explicit tire forces at standstill are stable below about this step


def default_substeps(dt_s: float) -> int:
    """Sub-steps per logged step so that each is at most MAX_SUBSTEP_S."""
    return max(1, math.ceil(dt_s / MAX_SUBSTEP_S - 1e-6))


class State3D(NamedTuple):
    """data: the mjx.Data (body pose and velocities); z: driveline speeds and drive states (as the
    planar State's dyn.driveline and dyn.drive); omega: wheel speeds [4] [rad/s] for the spin
    hinges; heading: integrated yaw angle [rad] (unwrapped)."""

    data: Any
    z: jax.Array
    omega: jax.Array
    heading: jax.Array


class Kinematics(NamedTuple):
    W: jax.Array  # wheel loads [4] [N]
    delta: jax.Array  # tire deflections [4] [m]
    dist: jax.Array  # wheel centre to ground [4] [m]
    n: jax.Array  # ground normals [4, 3]
    e_x: jax.Array  # wheel heading on the ground [4, 3]
    e_y: jax.Array  # n x e_x [4, 3]
    vxw: jax.Array  # wheel-centre velocity along e_x [4] [m/s]
    vyw: jax.Array  # along e_y [4] [m/s]


def _unit(v):
    return v / smooth.safe_norm(v, 1e-12)[..., None]


def _velocity_at(d, layout, points):
    """World velocity of chassis-fixed points [k, 3] from the free joint's qvel."""
    R = d.xmat[layout.chassis]
    w = R @ d.qvel[3:6]
    return d.qvel[0:3] + jnp.cross(w, points - d.xpos[layout.chassis])


def _ground(terrain, grade, xy):
    z, gx, gy = jax.vmap(terrain_mod.height, (None, None, 0, 0))(terrain, grade, xy[:, 0], xy[:, 1])
    n_z = jax.lax.rsqrt(1.0 + gx * gx + gy * gy)
    return z, jnp.stack([-gx * n_z, -gy * n_z, n_z], axis=-1)


def wheel_kinematics(params: VehicleParams, terrain, layout, d, grade_rad) -> Kinematics:
    """Step 3 of the module docstring, from an mjx.Data after fwd_position and fwd_velocity."""
    p = d.xpos[layout.wheel]
    v = _velocity_at(d, layout, p)
    z_g, n = _ground(terrain, grade_rad, p)
    dist = (p[:, 2] - z_g) * n[:, 2]
    delta = params.tire.r0_m - dist
    W = tr.vertical_force(params.tire, delta, -jnp.sum(v * n, axis=-1))
    heading = d.xmat[layout.knuckle][:, :, 0]
    e_x = _unit(heading - jnp.sum(heading * n, axis=-1, keepdims=True) * n)
    e_y = jnp.cross(n, e_x)
    return Kinematics(W, delta, dist, n, e_x, e_y, jnp.sum(v * e_x, -1), jnp.sum(v * e_y, -1))


def _n_q(params):
    return dl.coordinates(params.driveline).shape[1]


def _substep(mx, layout, params, terrain, state: State3D, u: Inputs, u_end: Inputs, h):
    _, mjx = _mujoco.load()
    d = state.data
    d = d.replace(qpos=d.qpos.at[layout.steer_q].set(u.steer_rad),
                  qvel=d.qvel.at[layout.steer_v].set(0.0).at[layout.spin_v].set(state.omega))
    d = d_now = mjx.fwd_velocity(mx, mjx.fwd_position(mx, d))
    k = wheel_kinematics(params, terrain, layout, d, u.grade_rad)
    n_q = _n_q(params)

    def f(z, uu):
        w = vehicle.wheels(params, k.W, k.vxw, k.vyw, z[:n_q], z[n_q:], uu)
        return jnp.concatenate([w.q_rate, w.drive_rate]), w

    z1, w = simulate.linearly_implicit_euler(f, state.z, u, u_end, h)
    F = w.Fxw[:, None] * k.e_x + w.Fy[:, None] * k.e_y + k.W[:, None] * k.n
    tau = jnp.cross(-k.dist[:, None] * k.n, F)
    R_k = d.xmat[layout.knuckle]
    qfrc = (jnp.zeros_like(d.qfrc_applied)
            .at[layout.spin_v].set(-jnp.sum(R_k[:, :, 1] * tau, -1))
            .at[layout.steer_v].set(-jnp.sum(R_k[:, :, 2] * tau, -1)))
    xfrc = jnp.zeros_like(d.xfrc_applied).at[layout.wheel].set(jnp.concatenate([F, tau], axis=-1))
    d = mjx.fwd_acceleration(mx, mjx.fwd_actuation(mx, d.replace(xfrc_applied=xfrc, qfrc_applied=qfrc)))
    d = mjx.euler(mx, d.replace(qacc=d.qacc_smooth))
    omega = w.outputs["wheel_speed_rad_s"]
    return State3D(d, z1, omega, state.heading), (d_now, k, w)


def _outputs(params, layout, d, k: Kinematics, w: vehicle.Wheels, heading):
    """The logged channels at the start of a step (after its first fwd_position / fwd_velocity)."""
    R = d.xmat[layout.chassis]
    cog = d.subtree_com[layout.chassis]
    v_cog = _velocity_at(d, layout, cog[None])[0]
    ref = d.xpos[layout.chassis] + R @ jnp.stack([-params.body.wheelbase_m, 0.0, 0.0])
    axles = ("front_axle_torque_Nm", "rear_axle_torque_Nm")
    return {
        **{key: w.outputs[key] for key in axles},
        "vehicle_speed_mps": jnp.dot(v_cog, R[:, 0]),
        "lateral_speed_mps": jnp.dot(v_cog, R[:, 1]),
        "yaw_rate_rad_s": (R @ d.qvel[3:6])[2],
        **{key: v for key, v in w.outputs.items() if key not in axles},
        "ref_x_m": ref[0],
        "ref_y_m": ref[1],
        **w.drive_outputs,
        "x_m": cog[0],
        "y_m": cog[1],
        "heading_rad": heading,
        "roll_rad": jnp.arcsin(R[2, 1]),
        "pitch_rad": jnp.arcsin(R[2, 0]),
        "cog_height_m": cog[2],
        "wheel_deflection_m": k.delta,
    }


def initial_state(params: VehicleParams, inputs0: Inputs, terrain=None) -> State3D:
    """At rest on the ground, tires at their static deflection: the CoG above the world origin,
    heading 0; the chassis height, roll and pitch fit the four wheel centres to the ground at the
    static loads by least squares (small angles; the tire damping settles the rest)."""
    _, mjx = _mujoco.load()
    terrain = terrain_mod.flat() if terrain is None else terrain
    _, mx, layout = mdl.base(params.body.added_mass_kg.shape[-1])
    f = jnp.result_type(float)
    mp = loads.mass_properties(params.body)
    origin_xy = jnp.stack([mp.x_g, -mp.y_g])
    kp = mdl.body_values(params)["knuckle_pos"]
    xy = origin_xy[None, :] + kp[:, :2]
    z_g, n = _ground(terrain, inputs0.grade_rad, xy)
    target = z_g + (params.tire.r0_m - mdl.static_deflection(params, inputs0.grade_rad)) / n[:, 2]
    # wheel centre z = z_c + z_k + w_x y_k - w_y x_k (chassis-frame z_k; small rotation w about x and y)
    A = jnp.stack([jnp.ones(4, f), kp[:, 1], -kp[:, 0]], axis=1)
    zc, wx, wy = simulate.solve_dense(A.T @ A, A.T @ (target - kp[:, 2]))
    quat = jnp.stack([1.0, 0.5 * wx, 0.5 * wy, 0.0])
    d = mjx.make_data(mx)
    qpos = d.qpos.astype(f).at[0:3].set(jnp.stack([origin_xy[0], origin_xy[1], zc])).at[3:7].set(quat / jnp.linalg.norm(quat))
    d = d.replace(qpos=qpos, qvel=d.qvel.astype(f))
    s0 = vehicle.initial_state(params, inputs0)
    z0 = jnp.concatenate([s0.dyn.driveline, s0.dyn.drive])
    return State3D(d, z0, jnp.zeros(4, f), jnp.zeros((), f))


def stepper(params: VehicleParams, inputs0: Inputs, terrain, substeps: int):
    """(state at rest, sample step): step(state, u, u_next) -> (state, outputs) advances one logged
    sample of params.sim.dt_s in `substeps` MJX steps, the inputs linear from u at its start to u_next
    at its end (sub-step j from u + (j / substeps) (u_next - u) to the next such point), logging the
    outputs of its first sub-step. The step is wrapped in jax.checkpoint; scan it over the samples
    (tdyn.backend.MJX is this stepper)."""
    _, mx, layout = mdl.base(params.body.added_mass_kg.shape[-1])
    h = params.sim.dt_s / substeps
    mx = mdl.parametrise(mx, layout, params, h)

    def substep(state, u, u_end):
        new, (d, k, w) = _substep(mx, layout, params, terrain, state, u, u_end, h)
        return new, _outputs(params, layout, d, k, w, state.heading)

    @jax.checkpoint
    def sample(state, u, u_next):
        # One traced copy of the sub-step; the sample logs the outputs of its first.
        at = lambda a: jax.tree.map(lambda x, y: x + a * (y - x), u, u_next)
        fractions = jnp.arange(substeps, dtype=params.sim.dt_s.dtype) / substeps
        state, outs = jax.lax.scan(lambda c, a: substep(c, at(a), at(a + 1.0 / substeps)), state, fractions)
        out = jax.tree.map(lambda a: a[0], outs)
        return state._replace(heading=state.heading + params.sim.dt_s * out["yaw_rate_rad_s"]), out

    return initial_state(params, inputs0, terrain), sample


def rollout(params: VehicleParams, inputs: Inputs, terrain=None, substeps: int | None = None):
    """Roll the 3D vehicle out from rest over inputs with a leading time axis [N] (scenario.py):
    tdyn.backend.rollout on backend.MJX(terrain, substeps).

    terrain: a terrain.Terrain (default flat; the grade comes from inputs.grade_rad); substeps: MJX
    steps per logged step (default: steps of at most 0.5 ms). Returns (final State3D, outputs), the
    outputs stacked over time like tdyn.simulate.rollout's ([N] or [N, 4]), logged at k*dt. Jitted;
    parameter and terrain values are traced (no recompile), so jax.jacfwd and jax.grad work through it.
    """
    terrain = terrain_mod.flat() if terrain is None else terrain
    return backend.rollout(backend.MJX(terrain, substeps), params, inputs)


@functools.lru_cache(maxsize=None)
def _batched(in_axes, substeps):
    one = lambda params, inputs, terrain: rollout(params, inputs, terrain, substeps)
    return jax.jit(jax.vmap(one, in_axes=in_axes))


def batch_rollout(params: VehicleParams, inputs: Inputs, terrain=None, in_axes=(0, None, None),
                  substeps: int | None = None):
    """rollout vmapped over vehicles or scenarios: in_axes for (params, inputs, terrain), each 0
    (batched along the leading axis) or None (shared); substeps default from the largest dt. One
    compile per batch shape, in_axes and substeps."""
    terrain = terrain_mod.flat() if terrain is None else terrain
    if substeps is None:
        substeps = default_substeps(float(jnp.max(params.sim.dt_s)))
    return _batched(tuple(in_axes), substeps)(params, inputs, terrain)
