"""The planar vehicle (docs/model.md section 3.6): body, wheel kinematics, tire forces, driveline and drive source.

`derivative(params, state, inputs) -> (rates, outputs)` assembles the modules: wheel loads from
loads.py, the loaded tire from tire.py, shear and resistance from ground.py, lock weights and the
gear train from driveline.py. The body moves in the road plane with velocities (v_x, v_y, r) of the
CoG in body axes (x forwards, y left); its pose (x, y, psi) is the CoG in world axes.

Drive sources share one interface: given the carrier speed, the load torque the wheels put on the
carrier and the carrier inertia, a source returns the drive torque at the carrier, the rates of its
own states and its outputs. "speed" is an ideal speed source (a stiff first-order servo on the
commanded carrier speed, so the carrier speed follows the command with lag tau_s and equals it in a
steady state); "torque" applies the commanded motor torque through the gearbox; "hydrostatic" is the
engine, pump, line and motor of hydraulics.py.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from tdyn import brush
from tdyn import driveline as dl
from tdyn import ground as gr
from tdyn import hydraulics
from tdyn import loads
from tdyn import tire as tr
from tdyn.params import VehicleParams, pytree_dataclass
from tdyn.scenario import Inputs


@pytree_dataclass
class Dyn:
    """The integrated (stiff) states: body velocities [3] (v_x, v_y [m/s], r [rad/s]), generalised
    driveline speeds [n_q] (rad/s, see driveline.py), filtered body accelerations [2] (a_x, a_y
    [m/s^2], which drive the load transfer), and the drive source's own states [n_d]."""

    body: jax.Array
    driveline: jax.Array
    load: jax.Array
    drive: jax.Array


@pytree_dataclass
class State:
    """pose [3]: CoG x, y [m] and heading psi [rad] in world axes; dyn: the integrated states."""

    pose: jax.Array
    dyn: Dyn


class DriveOut(NamedTuple):
    torque: jax.Array  # at the carrier [N m]
    rates: jax.Array  # d(drive states)/dt [n_d]
    outputs: dict


class DriveSource(NamedTuple):
    n_states: int
    init: Callable  # (params, inputs) -> states [n_d]
    carrier: Callable  # (params, states, omega_c, load_torque, inertia, inputs) -> DriveOut
    steady_guess: Callable | None  # (params, inputs, load_torque) -> (omega_c, states); None: no steady state


def _speed_carrier(params, s, omega_c, load_torque, inertia, inputs):
    servo = (inputs.carrier_speed_rad_s - omega_c) / params.sim.speed_servo_tau_s
    T = load_torque + inertia * servo
    return DriveOut(T, s, {"drive_torque_Nm": T})


def _torque_carrier(params, s, omega_c, load_torque, inertia, inputs):
    d = params.driveline
    T = dl.carrier_torque(d, inputs.motor_torque_Nm, dl.motor_speed(d, omega_c))
    return DriveOut(T, s, {"drive_torque_Nm": T})


def _no_states(params, inputs):
    return jnp.zeros((0,), jnp.result_type(float))


def _speed_guess(params, inputs, load_torque):
    return inputs.carrier_speed_rad_s, _no_states(params, inputs)


def _hydrostatic_carrier(params, s, omega_c, load_torque, inertia, inputs):
    return DriveOut(*hydraulics.drive(params, s, omega_c, load_torque, inertia, inputs))


DRIVES: dict[str, DriveSource] = {
    "speed": DriveSource(0, _no_states, _speed_carrier, _speed_guess),
    "torque": DriveSource(0, _no_states, _torque_carrier, None),
    "hydrostatic": DriveSource(hydraulics.N_STATES, hydraulics.initial_states, _hydrostatic_carrier,
                               hydraulics.steady_guess),
}


def drive_source(params: VehicleParams) -> DriveSource:
    return DRIVES[params.driveline.drive]


class StaticContact(NamedTuple):
    """The machine standing unaccelerated on a grade: `mass` the combined body and added masses
    (loads.MassProps), `tire` the four loaded tires (tire.Contact, arrays [4]; tire.W the loads [N])."""

    mass: loads.MassProps
    tire: tr.Contact


def static_contact(params: VehicleParams, grade_rad=0.0) -> StaticContact:
    """Mass properties, static wheel loads and the loaded tires at an uphill grade [rad].

    The loads of docs/model.md section 3.3 with a_x = a_y = 0 (they sum to m g cos(grade)), and the loaded
    tire of section 3.1 under each: deflection, radii and contact patch. The one place where the static
    loads meet the tires (the steady guess, the initial wheel speed, the 3D model's ride height and
    the report's static patch all use it).
    """
    mp = loads.mass_properties(params.body)
    W = loads.wheel_loads(params.body, mp, 0.0, 0.0, grade_rad)
    return StaticContact(mp, tr.contact(params.tire, W))


def static_rolling_radius(params: VehicleParams, inputs: Inputs):
    """Mean effective rolling radius r_e [m] of the four wheels under static loads."""
    return jnp.mean(static_contact(params, inputs.grade_rad).tire.r_e)


def initial_state(params: VehicleParams, inputs: Inputs, speed_mps=0.0) -> State:
    """A state at rest (or rolling freely at speed_mps, wheels at the matching speed), heading 0."""
    f = jnp.result_type(float)
    A = dl.coordinates(params.driveline)
    q = jnp.zeros((A.shape[1],), f).at[0].set(speed_mps / static_rolling_radius(params, inputs))
    return State(
        pose=jnp.zeros((3,), f),
        dyn=Dyn(
            body=jnp.asarray([speed_mps, 0.0, 0.0], f),
            driveline=q,
            load=jnp.zeros((2,), f),
            drive=drive_source(params).init(params, inputs),
        ),
    )


def _tire_forces(params: VehicleParams, c: tr.Contact, omega, vxw, vyw):
    sx, sy = gr.slip(c.r_e, omega, vxw, vyw, params.sim.v_eps_mps)
    if params.ground.shear == "brush":
        Fx, Fy = brush.shear_force(params.tire, params.ground, c, sx, sy)
    else:
        Fx, Fy = gr.shear_force(params.ground, c, sx, sy)
    return sx, sy, Fx, Fy


class Wheels(NamedTuple):
    """What the wheels do at one instant (`wheels`): per-wheel arrays have shape [4].

    Fxw, Fy: ground force on each wheel in wheel axes (thrust plus resistance, lateral) [N];
    q_rate: d(driveline speeds)/dt; drive_rate: d(drive states)/dt; outputs: the axle and wheel
    channels of a rollout (front_axle_torque_Nm, wheel_load_N, ...); drive_outputs: the drive's.
    """

    Fxw: jax.Array
    Fy: jax.Array
    q_rate: jax.Array
    drive_rate: jax.Array
    outputs: dict
    drive_outputs: dict


def wheels(params: VehicleParams, W, vxw, vyw, q, drive_states, inputs: Inputs) -> Wheels:
    """Tires, ground, driveline and drive source for given wheel loads and wheel-centre velocities.

    The part of the vehicle both backends share (the planar body here, the 3D body of tdyn.mjx):
    W [4] wheel loads [N]; vxw, vyw [4] wheel-centre velocities in wheel axes [m/s]; q [n_q]
    generalised driveline speeds [rad/s] (driveline.py); drive_states [n_d] (the drive source's).
    Loaded tire (tire.py), slip and Janosi-Hanamoto shear (ground.py), no-spin lock weights and the
    gear train (driveline.py), the drive torque at the carrier (drive source), then
    M dq/dt = e_c T_in - A^T T_w with T_w = F_x r_l (Wong's thrust model, docs/model.md section 3.2).
    """
    d = params.driveline
    c = tr.contact(params.tire, W)
    A = dl.coordinates(d)
    omega_locked = jnp.asarray(A) @ q
    sx, sy, Fx, Fy = _tire_forces(params, c, omega_locked, vxw, vyw)
    if d.axle_diff == "nospin":
        lam = dl.nospin_lock(sx, Fx * c.r_l, d.overrun_width_Nm, d.demand_slip_width)
        omega_free = vxw / c.r_e
        omega = lam * omega_locked + (1.0 - lam) * omega_free
        sx, sy, Fx, Fy = _tire_forces(params, c, omega, vxw, vyw)
    else:
        lam = jnp.ones(4, omega_locked.dtype)
        omega = omega_locked

    Rx = gr.resistance_force(params.ground, c, vxw, params.sim.v_eps_mps)

    T_w = Fx * c.r_l
    M = dl.inertias(d, params.tire, A)
    Q = jnp.asarray(A).T @ T_w
    drv = drive_source(params).carrier(params, drive_states, q[0], Q[0], M[0], inputs)
    q_rate = (-Q).at[0].add(drv.torque) / M

    # Shaft torques include the inertia torque of the wheels that follow the carrier.
    T_shaft_w = T_w + lam * params.tire.wheel_inertia_kg_m2 * (jnp.asarray(A) @ q_rate)
    P_w = T_w * omega
    outputs = {
        "front_axle_torque_Nm": dl.shaft_torque(d, T_shaft_w[0] + T_shaft_w[1], 0.5 * (omega[0] + omega[1])),
        "rear_axle_torque_Nm": dl.shaft_torque(d, T_shaft_w[2] + T_shaft_w[3], 0.5 * (omega[2] + omega[3])),
        "carrier_speed_rad_s": q[0],
        "motor_speed_rad_s": dl.motor_speed(d, q[0]),
        "wheel_torque_Nm": T_w,
        "wheel_speed_rad_s": omega,
        "wheel_slip": sx,
        "wheel_lateral_slip": sy,
        "wheel_load_N": c.W,
        "wheel_thrust_N": Fx,
        "wheel_lateral_force_N": Fy,
        "wheel_resistance_N": -Rx,
        "wheel_lock": lam,
        "rolling_radius_m": c.r_e,
        "windup_power_W": 0.5 * (jnp.sum(jnp.abs(P_w)) - jnp.abs(jnp.sum(P_w))),
    }
    return Wheels(Fxw=Fx + Rx, Fy=Fy, q_rate=q_rate, drive_rate=drv.rates, outputs=outputs, drive_outputs=drv.outputs)


@jax.jit
def derivative(params: VehicleParams, state: State, inputs: Inputs):
    """Rates of the state and the logged outputs at one instant (docs/model.md section 3.1-3.6).

    Returns (pose_rate [3], Dyn of rates, outputs dict). Per-wheel outputs have shape [4].

    Jitted, so that in a program it is one call: JAX transforms its body once per kind of
    transformation (jvp, vmap) and reuses that wherever the same transformation meets it again, where
    a plain function is traced anew at every call site (10 in the steady solve, whose loops vmap
    traces more than once). XLA inlines the call; the values are bit-identical (docs/model.md section 5).
    """
    b = params.body
    v_x, v_y, r = state.dyn.body[0], state.dyn.body[1], state.dyn.body[2]
    a_f = state.dyn.load
    psi = state.pose[2]

    mp = loads.mass_properties(b)
    x_k, y_k = loads.wheel_positions(b, mp)
    W = loads.wheel_loads(b, mp, a_f[0], a_f[1], inputs.grade_rad)

    # Wheel-centre velocities: body axes, then wheel axes (steer angle delta, positive left).
    vx_b, vy_b = v_x - r * y_k, v_y + r * x_k
    cs, sn = jnp.cos(inputs.steer_rad), jnp.sin(inputs.steer_rad)
    vxw, vyw = cs * vx_b + sn * vy_b, -sn * vx_b + cs * vy_b

    w = wheels(params, W, vxw, vyw, state.dyn.driveline, state.dyn.drive, inputs)
    Fxb, Fyb = cs * w.Fxw - sn * w.Fy, sn * w.Fxw + cs * w.Fy

    g_x = -mp.m * loads.G * jnp.sin(inputs.grade_rad)
    a_x = (jnp.sum(Fxb) + g_x) / mp.m
    a_y = jnp.sum(Fyb) / mp.m
    Mz = jnp.sum(x_k * Fyb - y_k * Fxb)
    body_rate = jnp.stack([a_x + r * v_y, a_y - r * v_x, Mz / mp.I_z])
    load_rate = (jnp.stack([a_x, a_y]) - a_f) / params.sim.load_transfer_tau_s

    pose_rate = jnp.stack([v_x * jnp.cos(psi) - v_y * jnp.sin(psi), v_x * jnp.sin(psi) + v_y * jnp.cos(psi), r])
    # Reference point: the rear-axle centre, at (x_g - L, -y_g) from the CoG in body axes.
    rx, ry = mp.x_g - b.wheelbase_m, -mp.y_g
    ref = (state.pose[0] + jnp.cos(psi) * rx - jnp.sin(psi) * ry, state.pose[1] + jnp.sin(psi) * rx + jnp.cos(psi) * ry)
    rates = Dyn(body=body_rate, driveline=w.q_rate, load=load_rate, drive=w.drive_rate)
    axles = ("front_axle_torque_Nm", "rear_axle_torque_Nm")
    outputs = {
        **{k: w.outputs[k] for k in axles},
        "vehicle_speed_mps": v_x,
        "lateral_speed_mps": v_y,
        "yaw_rate_rad_s": r,
        **{k: v for k, v in w.outputs.items() if k not in axles},
        "ref_x_m": ref[0],
        "ref_y_m": ref[1],
        "accel_x_mps2": a_x,
        "accel_y_mps2": a_y,
        **w.drive_outputs,
    }
    return pose_rate, rates, outputs
