"""The MJCF model of the 3D backend, built from the same vehicle parameters as the planar model.

Bodies (MuJoCo world axes: x forwards, y left, z up; the chassis frame is level with its origin on
the ground below the front-axle centre when the machine stands loaded on level ground):
  chassis       free joint; the body's mass, its CoG (x_g behind the front axle, y_g left, h above
                the loaded ground) and inertia: yaw I_z from the vehicle file, roll and pitch
                ROLL_TO_YAW * I_z and PITCH_TO_YAW * I_z (class estimates: a 5 x 2.3 x 2.5 m box)
  added_i       each added mass (the 600 kg block) welded to the chassis at its own position, a
                cube of concrete (ADDED_DENSITY_KG_M3), so moving it moves the CoG
  knuckle_k     steering hinge (z) at each wheel centre k in FL, FR, RL, RR
  wheel_k       spin hinge (y) with the wheel's spin inertia
No suspension: the axles are rigid and the tires give the vertical, roll and pitch compliance.
MuJoCo contact, constraints and joint limits are off (the tires are tdyn's, see dynamics.py), so MJX
never runs its constraint solver; the Euler integrator with sparse Jacobians lowers to no LAPACK
call, which keeps large vmapped batches from stalling on the CPU.

Knuckles and wheels carry SMALL_MASS_KG each, taken off the chassis so that the total mass and CoG
are those of tdyn.loads.mass_properties exactly. `body_values(params)` holds every number that
depends on the parameters; `mjcf` writes them into the XML (for viewing, and the model's structure)
and `parametrise` writes them into an mjx.Model as traced values, so identification can
differentiate through CoG, masses and geometry.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from tdyn import loads
from tdyn.loads import WHEELS
from tdyn.mjx import _mujoco
from tdyn.params import VehicleParams, from_dict
from tdyn.vehicle import static_contact

ROLL_TO_YAW = 0.38  # I_xx / I_zz of a uniform 5 x 2.3 x 2.5 m box (length, width, height)
PITCH_TO_YAW = 1.03  # I_yy / I_zz of the same box
ADDED_DENSITY_KG_M3 = 2400.0  # an added mass is a cube of concrete
SMALL_MASS_KG = 1.0  # each knuckle and wheel body (MuJoCo needs mass on a jointed body)
KNUCKLE_INERTIA_KG_M2 = 0.1
WHEEL_TRANSVERSE_TO_SPIN = 0.6  # wheel inertia about x and z / about the spin axis (>= 0.5: a disc)


def static_deflection(params: VehicleParams, grade_rad=0.0):
    """Tire deflections [4] [m] under the static wheel loads (tdyn.vehicle.static_contact)."""
    return static_contact(params, grade_rad).tire.delta


def body_values(params: VehicleParams) -> dict:
    """Every parameter-dependent number of the model, in the chassis frame (arrays, traceable).

    knuckle_pos [4, 3]; chassis_mass, chassis_ipos [3], chassis_inertia [3]; added_mass [n],
    added_pos [n, 3], added_inertia [n, 3]; wheel_inertia [3]. The vehicle file describes the
    machine standing loaded on level ground (CoG and axle loads as weighed), so each wheel centre
    sits at r0 - delta_k, delta_k its static deflection under the loads of tdyn.loads: standing
    level, the model carries exactly those loads, and the CoG is x_g behind the front axle and h
    above the ground.
    """
    b, t = params.body, params.tire
    L, half = b.wheelbase_m, 0.5 * b.track_m
    z = t.r0_m - static_deflection(params)
    knuckle_pos = jnp.stack([
        jnp.stack([0.0 * L, half, z[0]]), jnp.stack([0.0 * L, -half, z[1]]),
        jnp.stack([-L, half, z[2]]), jnp.stack([-L, -half, z[3]]),
    ])
    cog = jnp.stack([-b.cog_x_m, b.cog_y_m, b.cog_h_m])
    small = 2.0 * SMALL_MASS_KG  # a knuckle and a wheel at every wheel centre
    chassis_mass = b.mass_kg - 4.0 * small
    chassis_ipos = (b.mass_kg * cog - small * jnp.sum(knuckle_pos, axis=0)) / chassis_mass
    I_z = b.yaw_inertia_kg_m2
    side = (b.added_mass_kg / ADDED_DENSITY_KG_M3) ** (1.0 / 3.0)
    I_cube = b.added_mass_kg * side**2 / 6.0
    J = t.wheel_inertia_kg_m2
    return {
        "knuckle_pos": knuckle_pos,
        "chassis_mass": chassis_mass,
        "chassis_ipos": chassis_ipos,
        "chassis_inertia": jnp.stack([ROLL_TO_YAW * I_z, PITCH_TO_YAW * I_z, I_z]),
        "added_mass": b.added_mass_kg,
        "added_pos": jnp.stack([-b.added_x_m, b.added_y_m, b.added_h_m], axis=-1),
        "added_inertia": jnp.stack([I_cube, I_cube, I_cube], axis=-1),
        "wheel_inertia": jnp.stack([WHEEL_TRANSVERSE_TO_SPIN * J, J, WHEEL_TRANSVERSE_TO_SPIN * J]),
    }


def _v(a) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.atleast_1d(np.asarray(a)))


def mjcf(params: VehicleParams, timestep_s: float = 5e-4) -> str:
    """The MJCF XML of the vehicle (concrete parameter values). Open it in MuJoCo's viewer to look."""
    v = jax.device_get(body_values(params))
    r0, B = float(params.tire.r0_m), float(params.tire.section_width_m)
    added = "".join(
        f'\n      <body name="added_{i}" pos="{_v(v["added_pos"][i])}">'
        f'<inertial pos="0 0 0" mass="{max(float(v["added_mass"][i]), 1e-6):.9g}" '
        f'diaginertia="{_v(np.maximum(v["added_inertia"][i], 1e-9))}"/>'
        f'<geom type="box" size="0.3 0.3 0.3" rgba="0.6 0.6 0.6 1"/></body>'
        for i in range(v["added_mass"].shape[0])
    )
    wheels = "".join(
        f'\n      <body name="knuckle_{w}" pos="{_v(v["knuckle_pos"][k])}">'
        f'\n        <joint name="steer_{w}" type="hinge" axis="0 0 1"/>'
        f'\n        <inertial pos="0 0 0" mass="{SMALL_MASS_KG:g}" diaginertia="{_v([KNUCKLE_INERTIA_KG_M2] * 3)}"/>'
        f'\n        <body name="wheel_{w}">'
        f'\n          <joint name="spin_{w}" type="hinge" axis="0 1 0"/>'
        f'\n          <inertial pos="0 0 0" mass="{SMALL_MASS_KG:g}" diaginertia="{_v(v["wheel_inertia"])}"/>'
        f'\n          <geom type="cylinder" size="{r0:.6g} {0.5 * B:.6g}" euler="90 0 0" rgba="0.1 0.1 0.1 1"/>'
        f'\n        </body>\n      </body>'
        for k, w in enumerate(WHEELS)
    )
    L = float(params.body.wheelbase_m)
    return f"""<mujoco model="tdyn vehicle">
  <compiler angle="radian" inertiafromgeom="false" fusestatic="false"/>
  <option timestep="{timestep_s:.9g}" gravity="0 0 {-loads.G:g}" integrator="Euler" jacobian="sparse">
    <flag contact="disable" constraint="disable" eulerdamp="disable"/>
  </option>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <geom name="ground" type="plane" size="200 200 0.1" rgba="0.8 0.8 0.7 1"/>
    <body name="chassis">
      <freejoint name="chassis"/>
      <inertial pos="{_v(v["chassis_ipos"])}" mass="{float(v["chassis_mass"]):.9g}" diaginertia="{_v(v["chassis_inertia"])}"/>
      <geom type="box" size="{0.5 * L + 1.0:.4g} 1.1 0.5" pos="{-0.5 * L:.4g} 0 {r0 + 0.6:.4g}" rgba="0.9 0.6 0.1 0.5"/>{added}{wheels}
    </body>
  </worldbody>
</mujoco>
"""


class Layout(NamedTuple):
    """Indices into the model (static numpy arrays): body ids and qpos / dof addresses, wheel order."""

    chassis: int
    added: np.ndarray
    knuckle: np.ndarray
    wheel: np.ndarray
    steer_q: np.ndarray
    steer_v: np.ndarray
    spin_q: np.ndarray
    spin_v: np.ndarray


# The structure of the model depends only on the number of added masses; its numbers are replaced
# by `parametrise`, so one compiled model serves every parameter value.
_TEMPLATE = {
    "body": {"mass_kg": 15900.0, "wheelbase_m": 2.8, "track_m": 1.9, "cog_x_m": 1.5, "cog_h_m": 1.5,
             "yaw_inertia_kg_m2": 4e4},
    "tire": {"r0_m": 0.538, "section_width_m": 0.405, "section_height_m": 0.284, "p_i_Pa": 4e5},
    "ground": {"phi_deg": 38.7, "K_m": 0.015},
}


@functools.lru_cache(maxsize=None)
def base(n_added: int):
    """(mujoco.MjModel, mjx.Model, Layout) of the structure with n_added added masses."""
    mujoco, mjx = _mujoco.load()
    raw = {k: dict(v) for k, v in _TEMPLATE.items()}
    raw["body"]["added_mass"] = [{"mass_kg": 1.0, "x_m": 1.5, "h_m": 1.0}] * n_added
    with jax.ensure_compile_time_eval():  # base() may first be called while tracing a rollout
        m = mujoco.MjModel.from_xml_string(mjcf(from_dict(raw, "<mjx template>")))
        mx = mjx.put_model(m)
    name = lambda kind, n: mujoco.mj_name2id(m, kind, n)
    B, J = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT
    steer = np.array([name(J, f"steer_{w}") for w in WHEELS])
    spin = np.array([name(J, f"spin_{w}") for w in WHEELS])
    layout = Layout(
        chassis=name(B, "chassis"),
        added=np.array([name(B, f"added_{i}") for i in range(n_added)], dtype=int),
        knuckle=np.array([name(B, f"knuckle_{w}") for w in WHEELS]),
        wheel=np.array([name(B, f"wheel_{w}") for w in WHEELS]),
        steer_q=m.jnt_qposadr[steer], steer_v=m.jnt_dofadr[steer],
        spin_q=m.jnt_qposadr[spin], spin_v=m.jnt_dofadr[spin],
    )
    return m, mx, layout


def parametrise(mx, layout: Layout, params: VehicleParams, timestep_s):
    """The mjx.Model with the masses, CoG, inertias and geometry of params (traced values)."""
    v = body_values(params)
    f = v["chassis_mass"].dtype
    mass = jnp.asarray(mx.body_mass, f).at[layout.chassis].set(v["chassis_mass"]).at[layout.added].set(v["added_mass"])
    ipos = jnp.asarray(mx.body_ipos, f).at[layout.chassis].set(v["chassis_ipos"])
    pos = jnp.asarray(mx.body_pos, f).at[layout.knuckle].set(v["knuckle_pos"]).at[layout.added].set(v["added_pos"])
    inertia = (jnp.asarray(mx.body_inertia, f).at[layout.chassis].set(v["chassis_inertia"])
               .at[layout.added].set(v["added_inertia"]).at[layout.wheel].set(v["wheel_inertia"]))
    return mx.tree_replace({"body_mass": mass, "body_ipos": ipos, "body_pos": pos, "body_inertia": inertia,
                            "opt.timestep": jnp.asarray(timestep_s, f)})
