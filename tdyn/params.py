"""Parameter pytrees: every field declared once, with its default, valid range, unit and meaning.

Every quantity that may be identified is an array leaf; a field is static (a pytree meta field) only
where changing it changes the computation graph (ground type, differential types, drive source).
Field names carry their SI unit; they are the dotted names used by the CLI (`--set body.cog_x_m=1.2`)
and by identification (`ground.K_m`).

Each leaf is declared with `leaf(default, lo, hi, unit, doc)`: its schema entry (Spec: default, None
for required; valid range and whether its ends are open) rides on the dataclass field as metadata,
and SCHEMA, CHOICES and BEKKER_ONLY are read off the dataclasses (docs/model.md section 4). The ranges are
wide enough for any wheeled machine of the class and narrow enough to catch a unit off by 1000 (a
mass in tonnes, a radius in mm, a pressure in bar). Reading and checking a vehicle file is
tdyn.vehicle_file's; its public names are importable from here too.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


class ParamError(ValueError):
    """A vehicle file, override or argument that cannot be used; the message is one line for the user.

    The library names fields and its own arguments, never command-line flags: `argument` is the name
    of the library argument at fault ("grid", "overrides", "outputs", ...) and `detail` the rest, so
    an entry point can put its own flag in front of the detail (the CLI writes `--grid <detail>`).
    """

    def __init__(self, detail: str, argument: str | None = None):
        super().__init__(f"{argument} {detail}" if argument else detail)
        self.detail, self.argument = detail, argument


@dataclass(frozen=True)
class Spec:
    """One field of the TOML schema: default (None = required), valid range, open or closed ends."""

    default: float | None
    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False
    hi_open: bool = False
    doc: str = ""

    def contains(self, v: float) -> bool:
        above = v > self.lo if self.lo_open else v >= self.lo
        below = v < self.hi if self.hi_open else v <= self.hi
        return above and below

    def range_text(self) -> str:
        left = "(" if self.lo_open else "["
        right = ")" if self.hi_open else "]"
        unit = f" {self.unit}" if self.unit else ""
        return f"{left}{self.lo:g}, {self.hi:g}{right}{unit}"


def leaf(default, lo, hi, unit="", doc="", lo_open=False, hi_open=False, table=None, bekker=False):
    """An array field declared with its schema entry: Spec(default, lo, hi, unit, ...) as metadata.

    table: the array-of-tables the field's entries come from (the added masses: [[body.added_mass]],
    one entry per mass, the field named added_<key>); bekker: the field applies to soft soil only.
    """
    spec = Spec(default, lo, hi, unit, lo_open, hi_open, doc)
    return field(metadata={"spec": spec, "table": table, "bekker": bekker})


def choice(*options: str, doc=""):
    """A static (meta) string field: one of options, the first the default."""
    return field(default=options[0], metadata={"static": True, "choices": options, "doc": doc})


def _attributes(cls) -> str:
    """The Attributes section of a params class: each field's valid range (or choices), unit and doc."""
    lines = ["", "", "    Attributes:"]
    for f in dataclasses.fields(cls):
        spec = f.metadata.get("spec")
        where = spec.range_text() if spec else " | ".join(f.metadata.get("choices", ()))
        doc = spec.doc if spec else f.metadata.get("doc", "")
        lines.append(f"        {f.name}: {where}{'; ' + doc if doc else ''}")
    return "\n".join(lines)


def pytree_dataclass(cls):
    """Freeze a dataclass and register it as a pytree; fields with metadata static=True are meta.
    Fields declared with `leaf` or `choice` are listed, with units and ranges, in the docstring."""
    cls = dataclass(frozen=True)(cls)
    data, meta = [], []
    for f in dataclasses.fields(cls):
        (meta if f.metadata.get("static") else data).append(f.name)
    if any("spec" in f.metadata or "choices" in f.metadata for f in dataclasses.fields(cls)):
        cls.__doc__ = (cls.__doc__ or "").rstrip() + _attributes(cls)
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


ADDED_TABLE = "added_mass"  # [[body.added_mass]]: one table per added mass


@pytree_dataclass
class BodyParams:
    """Rigid body of the machine (docs/model.md section 3.3). The CoG is measured from the front-axle centre:
    x backwards, y left, h up from the ground.

    Added masses (e.g. the 600 kg weight block) are arrays of shape [n]; their positions use the same
    frame. A mass of 0 kg keeps the shape when runs with and without the block are batched together.
    """

    mass_kg: Array = leaf(None, 100.0, 1e5, "kg", "body mass without added masses", lo_open=True)
    wheelbase_m: Array = leaf(None, 0.5, 10.0, "m", "front to rear axle, L")
    track_m: Array = leaf(None, 0.5, 5.0, "m", "left to right wheel centre, t")
    cog_x_m: Array = leaf(None, 0.0, 10.0, "m", "behind the front axle", lo_open=True, hi_open=True)
    cog_y_m: Array = leaf(0.0, -2.5, 2.5, "m", "left of the centreline", lo_open=True, hi_open=True)
    cog_h_m: Array = leaf(None, 0.1, 5.0, "m", "above the ground")
    yaw_inertia_kg_m2: Array = leaf(None, 1.0, 1e7, "kg m^2", "body yaw inertia about its own CoG")
    added_mass_kg: Array = leaf(None, 0.0, 1e5, "kg", "mass of each added mass [n]", table=ADDED_TABLE)
    added_x_m: Array = leaf(None, -10.0, 20.0, "m", "its CoG behind the front axle [n]", table=ADDED_TABLE)
    added_y_m: Array = leaf(0.0, -5.0, 5.0, "m", "its CoG left of the centreline [n]", table=ADDED_TABLE)
    added_h_m: Array = leaf(None, 0.0, 5.0, "m", "its CoG above the ground [n]", table=ADDED_TABLE)


@pytree_dataclass
class TireParams:
    """Pneumatic tire (docs/model.md section 3.1): unloaded radius, section, pressures, stiffness, rolling radius."""

    r0_m: Array = leaf(None, 0.1, 3.0, "m", "unloaded radius r0 (D = 2 r0)")
    section_width_m: Array = leaf(None, 0.05, 2.0, "m", "section width B")
    section_height_m: Array = leaf(None, 0.02, 1.5, "m", "section height H (deflection capped at 0.35 H)")
    p_i_Pa: Array = leaf(None, 1e4, 2e6, "Pa", "inflation pressure p_i")
    p_c_Pa: Array = leaf(0.5e5, 0.0, 1e6, "Pa", "carcass stiffness pressure p_c")
    k_z_N_per_m: Array = leaf(math.nan, 1e4, 1e8, "N/m", "omit to derive from p_i + p_c", lo_open=True)
    eta_r: Array = leaf(1.0 / 3.0, 0.0, 1.0, "", "rolling radius r_e = r0 - eta_r delta", lo_open=True)
    c_X: Array = leaf(0.85, 0.3, 1.5, "", "patch length / chord 2 sqrt(delta (D - delta))")
    wheel_inertia_kg_m2: Array = leaf(20.0, 0.01, 1e3, "kg m^2", "spin inertia of one wheel")
    damping_N_s_per_m: Array = leaf(2.0e4, 0.0, 1e7, "N s/m", "vertical tire damping (3D backend only)")
    slip_stiffness_per_load: Array = leaf(3.6, 0.1, 100.0, "", "brush: tread and carcass slip stiffness / W at W_ref, k_s")
    slip_stiffness_load_exponent: Array = leaf(0.7, 0.0, 2.0, "", "brush: C_t = k_s W_ref (W / W_ref)^n_s")
    reference_load_N: Array = leaf(40e3, 100.0, 1e6, "N", "brush: reference wheel load W_ref", lo_open=True)
    lateral_stiffness_ratio: Array = leaf(0.5, 0.05, 5.0, "", "brush: lateral / longitudinal tread stiffness")


@pytree_dataclass
class GroundParams:
    """Janosi-Hanamoto shear and resistance (docs/model.md section 3.2): hard ground, or Bekker soft soil."""

    c_Pa: Array = leaf(0.0, 0.0, 1e5, "Pa", "cohesion c")
    phi_deg: Array = leaf(None, 0.0, 60.0, "deg", "angle of internal shearing resistance phi", hi_open=True)
    K_m: Array = leaf(None, 1e-4, 0.5, "m", "shear deformation modulus K")
    f_r: Array = leaf(0.02, 0.0, 0.5, "", "rolling resistance coefficient R = f_r W")
    n: Array = leaf(0.8, 0.1, 2.0, "", "Bekker sinkage exponent", bekker=True)
    k_c_N_per_m_n1: Array = leaf(0.0, -1e7, 1e9, "N/m^(n+1)", "Bekker cohesive modulus k_c", bekker=True)
    k_phi_N_per_m_n2: Array = leaf(1e6, 0.0, 1e10, "N/m^(n+2)", "Bekker frictional modulus k_phi",
                                   lo_open=True, bekker=True)
    type: str = choice("hard", "bekker", doc="ground model")
    shear: str = choice("brush", "janosi", doc="patch shear: brush tire in series with the ground, or rigid tread")


@pytree_dataclass
class DrivelineParams:
    """Gearbox, inter-axle coupling and axle differentials (docs/model.md section 3.4), and the drive source."""

    gear_ratio: Array = leaf(26.85, 1.0, 500.0, "", "gearbox, motor to carrier speed, i_g")
    axle_ratio: Array = leaf(1.0, 0.1, 50.0, "", "axle (final drive), propeller shaft to carrier, i_0")
    gear_efficiency: Array = leaf(1.0, 0.5, 1.0, "", "gearbox efficiency eta_g")
    axle_efficiency: Array = leaf(1.0, 0.5, 1.0, "", "axle efficiency eta_a")
    motor_inertia_kg_m2: Array = leaf(0.1, 0.0, 10.0, "kg m^2", "motor shaft inertia")
    overrun_width_Nm: Array = leaf(30.0, 0.1, 1e4, "N m", "smoothing of the no-spin overrun switch")
    demand_slip_width: Array = leaf(1e-5, 1e-9, 1e-2, "", "smoothing of the no-spin higher-speed-demand decision")
    axle_diff: str = choice("nospin", "locked", "open", doc="axle differentials")
    centre: str = choice("rigid", "open", doc="coupling of the front and rear axles")
    drive: str = choice("speed", "torque", "hydrostatic", doc="drive source (vehicle.DRIVES)")


@pytree_dataclass
class HydraulicParams:
    """Hydrostatic drive (docs/model.md sections 3.5 and 9): diesel engine, all-speed governor, speed-sensitive
    variable pump, closed-circuit line, relief valves, two-position motor. Displacements in m^3/rev,
    pressures in Pa: differential pressures of the closed circuit, high side minus the boost side
    (the boost pressure itself only offsets the logged line pressure)."""

    engine_idle_rpm: Array = leaf(800.0, 300.0, 3000.0, "rpm", "governor setpoint at zero pedal")
    engine_max_rpm: Array = leaf(2400.0, 500.0, 5000.0, "rpm", "governor setpoint at full pedal")
    engine_power_W: Array = leaf(85e3, 1e3, 1e6, "W", "rated power at engine_rated_rpm")
    engine_rated_rpm: Array = leaf(2400.0, 500.0, 5000.0, "rpm", "speed of rated power")
    engine_peak_torque_Nm: Array = leaf(420.0, 10.0, 1e4, "N m", "peak of the full-load curve")
    engine_peak_torque_rpm: Array = leaf(1500.0, 300.0, 5000.0, "rpm", "speed of peak torque")
    engine_droop: Array = leaf(0.08, 0.01, 0.3, "", "all-speed governor droop, 6-10 % typical")
    engine_inertia_kg_m2: Array = leaf(1.5, 0.05, 50.0, "kg m^2", "engine and pump")
    engine_friction_Nm: Array = leaf(20.0, 0.0, 1e3, "N m", "engine drag torque")
    pump_displacement_m3: Array = leaf(90e-6, 1e-6, 1e-3, "m^3/rev", "full pump displacement", lo_open=True)
    pump_n0_rpm: Array = leaf(900.0, 0.0, 5000.0, "rpm", "speed-sensitive control: stroke starts")
    pump_n1_rpm: Array = leaf(1900.0, 100.0, 5000.0, "rpm", "speed-sensitive control: full stroke")
    pump_power_limit_W: Array = leaf(80e3, 1e3, 1e6, "W", "pump power limiter")
    pump_swash_tau_s: Array = leaf(0.1, 1e-3, 5.0, "s", "lag of the swash plate")
    pump_eta_v: Array = leaf(0.95, 0.5, 1.0, "", "pump volumetric efficiency", lo_open=True)
    pump_eta_hm: Array = leaf(0.95, 0.5, 1.0, "", "pump hydro-mechanical efficiency", lo_open=True)
    cutoff_Pa: Array = leaf(400e5, 1e6, 1e8, "Pa", "pressure cut-off: pump destroke starts")
    cutoff_band_Pa: Array = leaf(30e5, 1e4, 1e7, "Pa", "pressure rise from start to full destroke")
    relief_Pa: Array = leaf(420e5, 1e6, 1e8, "Pa", "relief valve cracking pressure")
    relief_override_Pa: Array = leaf(20e5, 1e4, 1e7, "Pa", "pressure rise to pass the full pump flow")
    boost_Pa: Array = leaf(25e5, 0.0, 1e7, "Pa", "boost (low side) pressure")
    motor_displacement_m3: Array = leaf(80e-6, 1e-6, 1e-3, "m^3/rev", "full motor displacement", lo_open=True)
    motor_eps_min: Array = leaf(0.4, 0.05, 1.0, "", "small displacement / full displacement", lo_open=True)
    motor_shift_up_Pa: Array = leaf(250e5, 1e6, 1e8, "Pa", "pressure that shifts the motor to full displacement")
    motor_shift_down_Pa: Array = leaf(80e5, 1e5, 1e8, "Pa", "pressure that shifts it back to small")
    motor_spool_tau_s: Array = leaf(0.01, 1e-4, 1.0, "s", "lag of the latched shift spool state")
    motor_shift_tau_s: Array = leaf(1.0, 1e-3, 5.0, "s", "lag of the displacement following the spool")
    motor_rated_rpm: Array = leaf(3900.0, 100.0, 1e4, "rpm", "motor rated speed")
    motor_eta_v: Array = leaf(0.95, 0.5, 1.0, "", "motor volumetric efficiency", lo_open=True)
    motor_eta_hm: Array = leaf(0.95, 0.5, 1.0, "", "motor hydro-mechanical efficiency", lo_open=True)
    line_volume_m3: Array = leaf(1.5e-3, 1e-5, 0.1, "m^3", "oil volume of the high-pressure line")
    bulk_modulus_Pa: Array = leaf(1.2e9, 1e8, 1e10, "Pa", "effective bulk modulus of the oil")
    line_leakage_m3_per_s_Pa: Array = leaf(1e-12, 0.0, 1e-8, "m^3/(s Pa)", "external leakage")
    bypass_m3_per_s_Pa: Array = leaf(1e-8, 1e-11, 1e-5, "m^3/(s Pa)", "towing bypass, when open")


@pytree_dataclass
class SimParams:
    """Integration settings: time step, slip regularisation speed, load-transfer and servo lags."""

    dt_s: Array = leaf(0.002, 1e-5, 0.05, "s", "time step of the rollout")
    v_eps_mps: Array = leaf(0.05, 1e-3, 1.0, "m/s", "slip regularisation speed at standstill")
    load_transfer_tau_s: Array = leaf(0.05, 1e-3, 5.0, "s", "lag of the accelerations behind the load transfer")
    speed_servo_tau_s: Array = leaf(0.02, 1e-4, 5.0, "s", "lag of the speed drive's servo")


@pytree_dataclass
class VehicleParams:
    body: BodyParams
    tire: TireParams
    ground: GroundParams
    driveline: DrivelineParams
    hydraulics: HydraulicParams
    sim: SimParams


SECTIONS = {
    "body": BodyParams,
    "tire": TireParams,
    "ground": GroundParams,
    "driveline": DrivelineParams,
    "hydraulics": HydraulicParams,
    "sim": SimParams,
}


def _schema() -> dict[str, dict[str, Spec]]:
    """{section: {field: Spec}}; an array-of-tables (the added masses) follows its section as
    "section.table", keyed by the field name without its prefix (added_mass_kg -> mass_kg)."""
    out: dict[str, dict[str, Spec]] = {}
    for section, cls in SECTIONS.items():
        out[section] = {}
        for f in dataclasses.fields(cls):
            if "spec" not in f.metadata:
                continue
            table = f.metadata["table"]
            if table:
                out.setdefault(f"{section}.{table}", {})[f.name.split("_", 1)[1]] = f.metadata["spec"]
            else:
                out[section][f.name] = f.metadata["spec"]
    return out


# The schema of the vehicle file, read off the declarations above.
SCHEMA: dict[str, dict[str, Spec]] = _schema()
CHOICES: dict[tuple[str, str], tuple[str, ...]] = {
    (section, f.name): f.metadata["choices"]
    for section, cls in SECTIONS.items() for f in dataclasses.fields(cls) if "choices" in f.metadata
}
BEKKER_ONLY = tuple(f.name for f in dataclasses.fields(GroundParams) if f.metadata.get("bekker"))
# The body fields of an added mass: {key of [[body.added_mass]]: BodyParams field}.
ADDED = {f.name.split("_", 1)[1]: f.name for f in dataclasses.fields(BodyParams) if f.metadata.get("table")}

# The class ranges of docs/model.md section 9: where the reference machine's parameters plausibly lie. They
# bound identification and the property tests; the schema above only refuses the unphysical.
CLASS_RANGES: dict[str, tuple[float, float]] = {
    "body.mass_kg": (6500.0, 17000.0),
    "body.wheelbase_m": (2.5, 3.1),
    "body.track_m": (1.75, 2.1),
    "body.cog_x_m": (0.2 * 2.8, 0.8 * 2.8),  # x_g / L = 0.2 .. 0.8 at the reference wheelbase
    "body.cog_y_m": (-0.3, 0.3),
    "body.cog_h_m": (1.0, 1.8),
    "tire.p_i_Pa": (3.0e5, 5.0e5),
    "tire.p_c_Pa": (0.2e5, 1.0e5),
    "tire.k_z_N_per_m": (0.66e6, 1.24e6),  # pi*(p_i + p_c)*sqrt(D*B) over the pressure ranges
    "tire.eta_r": (0.2, 1.0),
    "tire.c_X": (0.75, 1.0),
    "ground.f_r": (0.01, 0.05),
    "ground.c_Pa": (0.0, 5.0e3),
    "ground.phi_deg": (30.0, 42.0),
    "ground.K_m": (0.005, 0.04),
    "tire.slip_stiffness_per_load": (2.0, 15.0),
    "tire.slip_stiffness_load_exponent": (0.6, 1.0),
    "tire.lateral_stiffness_ratio": (0.3, 1.5),
}


def get_field(params: VehicleParams, name: str):
    """The leaf at a dotted name such as 'ground.K_m'."""
    section, key = name.split(".")
    return getattr(getattr(params, section), key)


def set_field(params: VehicleParams, name: str, value) -> VehicleParams:
    """A copy of params with the leaf at a dotted name replaced (traced values and batches allowed).

    The value takes the dtype of the leaf it replaces, so a Python float does not become a weakly
    typed array that would recompile a jitted rollout. (On a tree of vmap axes, leaves are kept.)
    """
    section, key = name.split(".")
    old = getattr(getattr(params, section), key)
    if isinstance(old, (jax.Array, np.ndarray)) and value is not None:
        value = jnp.asarray(value, dtype=old.dtype)
    sub = dataclasses.replace(getattr(params, section), **{key: value})
    return dataclasses.replace(params, **{section: sub})


def added_masses(params: VehicleParams) -> list[dict[str, float]]:
    """The vehicle's own added masses as [[body.added_mass]] tables ({mass_kg, x_m, y_m, h_m}),
    leaving out the 0 kg rows that pad a batch (concrete params only)."""
    cols = [np.atleast_1d(np.asarray(getattr(params.body, name))) for name in ADDED.values()]
    return [dict(zip(ADDED, map(float, row))) for row in zip(*cols) if row[0] > 0]


def with_added_masses(params: VehicleParams, masses: list[dict], n: int) -> VehicleParams:
    """params carrying exactly the added masses `masses` ([[body.added_mass]] tables, every key
    given), padded with 0 kg rows to n of them: params with different masses then share one shape
    and batch together (`stack`). Replaces the vehicle's own added masses (see `added_masses`)."""
    if len(masses) > n:
        raise ValueError(f"{len(masses)} added masses do not fit in {n} rows")
    rows = list(masses) + [dict.fromkeys(ADDED, 0.0)] * (n - len(masses))
    f = jnp.result_type(float)
    columns = {name: jnp.asarray([m[key] for m in rows], f) for key, name in ADDED.items()}
    return dataclasses.replace(params, body=dataclasses.replace(params.body, **columns))


def stack(trees: list):
    """Pytrees of one structure (params, inputs) stacked along a new leading axis: the batch of vmap."""
    return jax.tree.map(lambda *a: jnp.stack(a), *trees)


# The vehicle file (reading, overrides, validation) lives in tdyn.vehicle_file, which builds on the
# declarations above; its public names are importable from here, as they always were.
from tdyn.vehicle_file import (  # noqa: E402
    apply_overrides as apply_overrides,
    derived_k_z as derived_k_z,
    dumps_toml as dumps_toml,
    from_dict as from_dict,
    load_vehicle as load_vehicle,
    parse_override as parse_override,
    read_toml as read_toml,
    to_dict as to_dict,
    validate as validate,
)
