"""Parameter pytrees, the vehicle TOML schema and its validation.

Every quantity that may be identified is an array leaf; a field is static (a pytree meta field) only
where changing it changes the computation graph (ground type, differential types, drive source).
Field names carry their SI unit; they are the dotted names used by the CLI (`--set body.cog_x_m=1.2`)
and by identification (`ground.K_m`).

The schema (DESIGN.md section 4) lists for every field its default (None: required), its valid range
and whether the bounds are open. Loading refuses unknown fields, missing required fields, values that
are not finite numbers and values outside the valid range, with one line that names the file, the
field, the value and the range. The ranges are wide enough for any wheeled machine of the class and
narrow enough to catch a unit off by 1000 (a mass in tonnes, a radius in mm, a pressure in bar).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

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


def pytree_dataclass(cls):
    """Freeze a dataclass and register it as a pytree; fields with metadata static=True are meta."""
    cls = dataclass(frozen=True)(cls)
    data, meta = [], []
    for f in dataclasses.fields(cls):
        (meta if f.metadata.get("static") else data).append(f.name)
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


def static(default: str):
    return field(default=default, metadata={"static": True})


@pytree_dataclass
class BodyParams:
    """Rigid body of the machine. The CoG is measured from the front-axle centre: x backwards, y left.

    Added masses (e.g. the 600 kg weight block) are arrays of shape [n]; their positions use the same
    frame. A mass of 0 kg keeps the shape when runs with and without the block are batched together.
    """

    mass_kg: Array
    wheelbase_m: Array
    track_m: Array
    cog_x_m: Array
    cog_y_m: Array
    cog_h_m: Array
    yaw_inertia_kg_m2: Array
    added_mass_kg: Array
    added_x_m: Array
    added_y_m: Array
    added_h_m: Array


@pytree_dataclass
class TireParams:
    """Pneumatic tire (DESIGN 3.1): unloaded radius, section, pressures, stiffness, rolling radius."""

    r0_m: Array
    section_width_m: Array
    section_height_m: Array
    p_i_Pa: Array
    p_c_Pa: Array
    k_z_N_per_m: Array
    eta_r: Array
    c_X: Array
    wheel_inertia_kg_m2: Array
    damping_N_s_per_m: Array


@pytree_dataclass
class GroundParams:
    """Janosi-Hanamoto shear and resistance (DESIGN 3.2). `type` is "hard" or "bekker"."""

    c_Pa: Array
    phi_deg: Array
    K_m: Array
    f_r: Array
    n: Array
    k_c_N_per_m_n1: Array
    k_phi_N_per_m_n2: Array
    type: str = static("hard")


@pytree_dataclass
class DrivelineParams:
    """Gearbox, inter-axle coupling and axle differentials (DESIGN 3.4), and the drive source."""

    gear_ratio: Array
    axle_ratio: Array
    gear_efficiency: Array
    axle_efficiency: Array
    motor_inertia_kg_m2: Array
    overrun_width_Nm: Array
    axle_diff: str = static("nospin")
    centre: str = static("rigid")
    drive: str = static("speed")


@pytree_dataclass
class HydraulicParams:
    """Hydrostatic drive (DESIGN 3.5, 9): diesel engine with all-speed governor, speed-sensitive
    variable pump, closed-circuit line, relief valves, two-position motor. Displacements in m^3/rev,
    pressures in Pa: differential pressures of the closed circuit, high side minus the boost side
    (the boost pressure itself only offsets the logged line pressure)."""

    engine_idle_rpm: Array
    engine_max_rpm: Array
    engine_power_W: Array
    engine_rated_rpm: Array
    engine_peak_torque_Nm: Array
    engine_peak_torque_rpm: Array
    engine_droop: Array
    engine_inertia_kg_m2: Array
    engine_friction_Nm: Array
    pump_displacement_m3: Array
    pump_n0_rpm: Array
    pump_n1_rpm: Array
    pump_power_limit_W: Array
    pump_swash_tau_s: Array
    pump_eta_v: Array
    pump_eta_hm: Array
    cutoff_Pa: Array
    cutoff_band_Pa: Array
    relief_Pa: Array
    relief_override_Pa: Array
    boost_Pa: Array
    motor_displacement_m3: Array
    motor_eps_min: Array
    motor_shift_up_Pa: Array
    motor_shift_down_Pa: Array
    motor_spool_tau_s: Array
    motor_shift_tau_s: Array
    motor_rated_rpm: Array
    motor_eta_v: Array
    motor_eta_hm: Array
    line_volume_m3: Array
    bulk_modulus_Pa: Array
    line_leakage_m3_per_s_Pa: Array
    bypass_m3_per_s_Pa: Array


@pytree_dataclass
class SimParams:
    """Integration settings: time step, slip regularisation speed, load-transfer and servo lags."""

    dt_s: Array
    v_eps_mps: Array
    load_transfer_tau_s: Array
    speed_servo_tau_s: Array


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


# The schema. Physics ranges (DESIGN 9 gives the class estimates that identification uses as bounds).
SCHEMA: dict[str, dict[str, Spec]] = {
    "body": {
        "mass_kg": Spec(None, 100.0, 1e5, "kg", lo_open=True, doc="body mass without added masses"),
        "wheelbase_m": Spec(None, 0.5, 10.0, "m"),
        "track_m": Spec(None, 0.5, 5.0, "m"),
        "cog_x_m": Spec(None, 0.0, 10.0, "m", lo_open=True, hi_open=True, doc="behind the front axle"),
        "cog_y_m": Spec(0.0, -2.5, 2.5, "m", lo_open=True, hi_open=True, doc="left of the centreline"),
        "cog_h_m": Spec(None, 0.1, 5.0, "m"),
        "yaw_inertia_kg_m2": Spec(None, 1.0, 1e7, "kg m^2"),
    },
    "body.added_mass": {
        "mass_kg": Spec(None, 0.0, 1e5, "kg"),
        "x_m": Spec(None, -10.0, 20.0, "m"),
        "y_m": Spec(0.0, -5.0, 5.0, "m"),
        "h_m": Spec(None, 0.0, 5.0, "m"),
    },
    "tire": {
        "r0_m": Spec(None, 0.1, 3.0, "m"),
        "section_width_m": Spec(None, 0.05, 2.0, "m"),
        "section_height_m": Spec(None, 0.02, 1.5, "m"),
        "p_i_Pa": Spec(None, 1e4, 2e6, "Pa"),
        "p_c_Pa": Spec(0.5e5, 0.0, 1e6, "Pa"),
        "k_z_N_per_m": Spec(math.nan, 1e4, 1e8, "N/m", lo_open=True, doc="omit to derive from p_i + p_c"),
        "eta_r": Spec(1.0 / 3.0, 0.0, 1.0, lo_open=True),
        "c_X": Spec(0.85, 0.3, 1.5),
        "wheel_inertia_kg_m2": Spec(20.0, 0.01, 1e3, "kg m^2"),
        "damping_N_s_per_m": Spec(2.0e4, 0.0, 1e7, "N s/m", doc="vertical tire damping (3D backend only)"),
    },
    "ground": {
        "c_Pa": Spec(0.0, 0.0, 1e5, "Pa"),
        "phi_deg": Spec(None, 0.0, 60.0, "deg", hi_open=True),
        "K_m": Spec(None, 1e-4, 0.5, "m"),
        "f_r": Spec(0.02, 0.0, 0.5),
        "n": Spec(0.8, 0.1, 2.0),
        "k_c_N_per_m_n1": Spec(0.0, -1e7, 1e9, "N/m^(n+1)"),
        "k_phi_N_per_m_n2": Spec(1e6, 0.0, 1e10, "N/m^(n+2)", lo_open=True),
    },
    "driveline": {
        "gear_ratio": Spec(26.85, 1.0, 500.0),
        "axle_ratio": Spec(1.0, 0.1, 50.0),
        "gear_efficiency": Spec(1.0, 0.5, 1.0),
        "axle_efficiency": Spec(1.0, 0.5, 1.0),
        "motor_inertia_kg_m2": Spec(0.1, 0.0, 10.0, "kg m^2"),
        "overrun_width_Nm": Spec(30.0, 0.1, 1e4, "N m", doc="smoothing of the no-spin overrun switch"),
    },
    "hydraulics": {
        "engine_idle_rpm": Spec(800.0, 300.0, 3000.0, "rpm"),
        "engine_max_rpm": Spec(2400.0, 500.0, 5000.0, "rpm", doc="governor setpoint at full pedal"),
        "engine_power_W": Spec(85e3, 1e3, 1e6, "W", doc="rated power at engine_rated_rpm"),
        "engine_rated_rpm": Spec(2400.0, 500.0, 5000.0, "rpm"),
        "engine_peak_torque_Nm": Spec(420.0, 10.0, 1e4, "N m"),
        "engine_peak_torque_rpm": Spec(1500.0, 300.0, 5000.0, "rpm"),
        "engine_droop": Spec(0.08, 0.01, 0.3, doc="all-speed governor droop, 6-10 % typical"),
        "engine_inertia_kg_m2": Spec(1.5, 0.05, 50.0, "kg m^2", doc="engine and pump"),
        "engine_friction_Nm": Spec(20.0, 0.0, 1e3, "N m"),
        "pump_displacement_m3": Spec(90e-6, 1e-6, 1e-3, "m^3/rev", lo_open=True),
        "pump_n0_rpm": Spec(900.0, 0.0, 5000.0, "rpm", doc="speed-sensitive control: stroke starts"),
        "pump_n1_rpm": Spec(1900.0, 100.0, 5000.0, "rpm", doc="speed-sensitive control: full stroke"),
        "pump_power_limit_W": Spec(80e3, 1e3, 1e6, "W"),
        "pump_swash_tau_s": Spec(0.1, 1e-3, 5.0, "s"),
        "pump_eta_v": Spec(0.95, 0.5, 1.0, lo_open=True),
        "pump_eta_hm": Spec(0.95, 0.5, 1.0, lo_open=True),
        "cutoff_Pa": Spec(400e5, 1e6, 1e8, "Pa"),
        "cutoff_band_Pa": Spec(30e5, 1e4, 1e7, "Pa", doc="pressure rise from start to full destroke"),
        "relief_Pa": Spec(420e5, 1e6, 1e8, "Pa"),
        "relief_override_Pa": Spec(20e5, 1e4, 1e7, "Pa", doc="pressure rise to pass the full pump flow"),
        "boost_Pa": Spec(25e5, 0.0, 1e7, "Pa"),
        "motor_displacement_m3": Spec(80e-6, 1e-6, 1e-3, "m^3/rev", lo_open=True),
        "motor_eps_min": Spec(0.4, 0.05, 1.0, lo_open=True, doc="small displacement / full displacement"),
        "motor_shift_up_Pa": Spec(250e5, 1e6, 1e8, "Pa"),
        "motor_shift_down_Pa": Spec(80e5, 1e5, 1e8, "Pa"),
        "motor_spool_tau_s": Spec(0.01, 1e-4, 1.0, "s", doc="lag of the latched shift spool state"),
        "motor_shift_tau_s": Spec(1.0, 1e-3, 5.0, "s", doc="lag of the displacement following the spool"),
        "motor_rated_rpm": Spec(3900.0, 100.0, 1e4, "rpm"),
        "motor_eta_v": Spec(0.95, 0.5, 1.0, lo_open=True),
        "motor_eta_hm": Spec(0.95, 0.5, 1.0, lo_open=True),
        "line_volume_m3": Spec(1.5e-3, 1e-5, 0.1, "m^3"),
        "bulk_modulus_Pa": Spec(1.2e9, 1e8, 1e10, "Pa"),
        "line_leakage_m3_per_s_Pa": Spec(1e-12, 0.0, 1e-8, "m^3/(s Pa)", doc="external leakage"),
        "bypass_m3_per_s_Pa": Spec(1e-8, 1e-11, 1e-5, "m^3/(s Pa)", doc="towing bypass, when open"),
    },
    "sim": {
        "dt_s": Spec(0.002, 1e-5, 0.05, "s"),
        "v_eps_mps": Spec(0.05, 1e-3, 1.0, "m/s"),
        "load_transfer_tau_s": Spec(0.05, 1e-3, 5.0, "s"),
        "speed_servo_tau_s": Spec(0.02, 1e-4, 5.0, "s"),
    },
}

# The class ranges of DESIGN section 9: where the reference machine's parameters plausibly lie. They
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
}

CHOICES = {
    ("ground", "type"): ("hard", "bekker"),
    ("driveline", "axle_diff"): ("nospin", "locked", "open"),
    ("driveline", "centre"): ("rigid", "open"),
    ("driveline", "drive"): ("speed", "torque", "hydrostatic"),
}
BEKKER_ONLY = ("n", "k_c_N_per_m_n1", "k_phi_N_per_m_n2")


def _number(where: str, name: str, value: Any, valid: str = "") -> float:
    valid = f" (valid range {valid})" if valid else ""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParamError(f"{where}: {name} = {value!r} is not a number{valid}")
    v = float(value)
    if not math.isfinite(v):
        raise ParamError(f"{where}: {name} = {value!r} is not finite{valid}")
    return v


def _check_table(where: str, prefix: str, table: dict, specs: dict[str, Spec], choices: dict) -> dict:
    known = set(specs) | set(choices)
    for key in table:
        if key not in known:
            raise ParamError(
                f"{where}: unknown field {prefix}.{key}; known fields of [{prefix}]: {', '.join(sorted(known))}"
            )
    out: dict[str, Any] = {}
    for key, options in choices.items():
        value = table.get(key, options[0])
        if value not in options:
            raise ParamError(f"{where}: {prefix}.{key} = {value!r} is not one of {', '.join(map(repr, options))}")
        out[key] = value
    for key, spec in specs.items():
        if key not in table:
            if spec.default is None:
                raise ParamError(f"{where}: missing required field {prefix}.{key} (valid range {spec.range_text()})")
            out[key] = spec.default
            continue
        v = _number(where, f"{prefix}.{key}", table[key], spec.range_text())
        if not spec.contains(v):
            raise ParamError(f"{where}: {prefix}.{key} = {v:g} is outside the valid range {spec.range_text()}")
        out[key] = v
    return out


def _cross_checks(where: str, s: dict[str, dict]) -> None:
    """Relations between fields that single-field ranges cannot express."""
    b, t, g = s["body"], s["tire"], s["ground"]
    L = b["wheelbase_m"]
    if not 0.0 < b["cog_x_m"] < L:
        raise ParamError(f"{where}: body.cog_x_m = {b['cog_x_m']:g} is outside the wheelbase (0, {L:g}) m")
    half = b["track_m"] / 2
    if not -half < b["cog_y_m"] < half:
        raise ParamError(f"{where}: body.cog_y_m = {b['cog_y_m']:g} is outside the track (-{half:g}, {half:g}) m")
    m = b["mass_kg"] + sum(a["mass_kg"] for a in b["added_mass"])
    x_g = (b["mass_kg"] * b["cog_x_m"] + sum(a["mass_kg"] * a["x_m"] for a in b["added_mass"])) / m
    if not 0.0 < x_g < L:
        raise ParamError(f"{where}: body.added_mass moves the combined CoG to x = {x_g:g} m, outside the wheelbase (0, {L:g}) m")
    if t["section_height_m"] >= t["r0_m"]:
        raise ParamError(
            f"{where}: tire.section_height_m = {t['section_height_m']:g} must be below tire.r0_m = {t['r0_m']:g} m"
        )
    _hydraulic_checks(where, s["hydraulics"])
    if g["type"] == "hard":
        for key in BEKKER_ONLY:
            if key in s["_given_ground"]:
                raise ParamError(f"{where}: ground.{key} applies only to ground.type = 'bekker' (this file has 'hard')")


# Pairs of hydraulic fields where the first must exceed the second: (high, low, unit, reason).
ORDERED_HYDRAULICS = (
    ("relief_Pa", "cutoff_Pa", "Pa", ""),
    ("pump_n1_rpm", "pump_n0_rpm", "rpm", ""),
    ("engine_rated_rpm", "engine_peak_torque_rpm", "rpm", " (the full-load curve runs from peak torque to rated power)"),
    ("engine_max_rpm", "engine_idle_rpm", "rpm", ""),
)


def _hydraulic_checks(where: str, h: dict) -> None:
    """The relations DESIGN 3.5 needs: a motor shift without chatter, and the orderings above."""
    up, dn, eps = h["motor_shift_up_Pa"], h["motor_shift_down_Pa"], h["motor_eps_min"]
    if not dn < eps * up:
        raise ParamError(
            f"{where}: hydraulics.motor_shift_down_Pa = {dn:g} must be below motor_eps_min * motor_shift_up_Pa "
            f"= {eps * up:g} Pa, or the motor shift chatters (after a shift up the pressure falls to eps_min*p_up)"
        )
    for hi, lo, unit, why in ORDERED_HYDRAULICS:
        if not h[hi] > h[lo]:
            raise ParamError(f"{where}: hydraulics.{hi} = {h[hi]:g} must be above hydraulics.{lo} = {h[lo]:g} {unit}{why}")


def derived_k_z(tire: dict) -> float:
    """k_z = pi * (p_i + p_c) * sqrt(D * B) [N/m]: Hadekel-type relation (DESIGN 3.1), D = 2 r0."""
    return math.pi * (tire["p_i_Pa"] + tire["p_c_Pa"]) * math.sqrt(2.0 * tire["r0_m"] * tire["section_width_m"])


def _static_choices(section: str) -> dict:
    return {k: v for (sec, k), v in CHOICES.items() if sec == section}


def validate(raw: dict, where: str = "<vehicle>") -> dict[str, dict]:
    """Check a raw TOML mapping against the schema; return plain dicts of floats and choices."""
    for key in raw:
        if key not in SECTIONS:
            raise ParamError(f"{where}: unknown section [{key}]; known sections: {', '.join(SECTIONS)}")
    out: dict[str, dict] = {}
    for section in SECTIONS:
        table = raw.get(section, {})
        if not isinstance(table, dict):
            raise ParamError(f"{where}: [{section}] must be a table, not {section} = {table!r}")
        table = dict(table)
        added = table.pop("added_mass", []) if section == "body" else None
        if section == "body" and "body" not in raw:
            raise ParamError(f"{where}: missing section [body]")
        out[section] = _check_table(where, section, table, SCHEMA[section], _static_choices(section))
        if section == "body":
            if not isinstance(added, list) or not all(isinstance(a, dict) for a in added):
                raise ParamError(f"{where}: body.added_mass must be an array of tables ([[body.added_mass]])")
            out["body"]["added_mass"] = [
                _check_table(where, f"body.added_mass[{i}]", a, SCHEMA["body.added_mass"], {})
                for i, a in enumerate(added)
            ]
    out["_given_ground"] = set(raw.get("ground", {}))
    _cross_checks(where, out)
    del out["_given_ground"]
    if math.isnan(out["tire"]["k_z_N_per_m"]):
        out["tire"]["k_z_N_per_m"] = derived_k_z(out["tire"])
    return out


def _arr(v) -> Array:
    return jnp.asarray(v, dtype=jnp.result_type(float))


def from_dict(raw: dict, where: str = "<vehicle>") -> VehicleParams:
    """Validated params from a TOML-shaped mapping (as read from a vehicle file)."""
    s = validate(raw, where)
    body = dict(s["body"])
    added = body.pop("added_mass")
    body_kw = {k: _arr(v) for k, v in body.items()}
    for key in ("mass_kg", "x_m", "y_m", "h_m"):
        body_kw[f"added_{key}"] = _arr(np.array([a[key] for a in added], dtype=float).reshape(-1))
    def build(cls, d):
        return cls(**{k: (v if isinstance(v, str) else _arr(v)) for k, v in d.items()})
    return VehicleParams(
        body=BodyParams(**body_kw),
        tire=build(TireParams, s["tire"]),
        ground=build(GroundParams, s["ground"]),
        driveline=build(DrivelineParams, s["driveline"]),
        hydraulics=build(HydraulicParams, s["hydraulics"]),
        sim=build(SimParams, s["sim"]),
    )


def parse_override(text: str) -> tuple[str, Any]:
    """Parse one `--set section.field=value` override; the value is read as a TOML value."""
    if "=" not in text:
        raise ParamError(f"--set {text!r}: expected section.field=value, e.g. body.cog_x_m=1.2")
    name, value = text.split("=", 1)
    name = name.strip()
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return name, parsed


def apply_overrides(raw: dict, overrides: list[tuple[str, Any]]) -> dict:
    """A copy of the raw TOML mapping with dotted-name overrides applied (validated later)."""
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items()}
    for name, value in overrides:
        parts = name.split(".")
        if len(parts) != 2:
            raise ParamError(f"--set {name}: expected section.field (e.g. body.cog_x_m)")
        section, key = parts
        if section not in SECTIONS:
            raise ParamError(f"--set {name}: unknown section {section!r}; known sections: {', '.join(SECTIONS)}")
        raw.setdefault(section, {})[key] = value
    return raw


def read_toml(path: str | Path) -> dict:
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ParamError(f"{path}: no such file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ParamError(f"{path}: malformed TOML: {err}") from None
    except OSError as err:
        raise ParamError(f"{path}: cannot read: {err.strerror}") from None


def load_vehicle(path: str | Path, overrides: list[tuple[str, Any]] = ()) -> VehicleParams:
    """Read, override and validate a vehicle TOML file (DESIGN.md section 4)."""
    raw = apply_overrides(read_toml(path), list(overrides))
    return from_dict(raw, str(path))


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


def to_dict(params: VehicleParams) -> dict:
    """The TOML-shaped mapping of params (the inverse of from_dict for concrete values)."""
    out: dict[str, dict] = {}
    for section in SECTIONS:
        sub = getattr(params, section)
        table: dict[str, Any] = {}
        for f in dataclasses.fields(sub):
            v = getattr(sub, f.name)
            if f.name.startswith("added_"):
                continue
            table[f.name] = v if isinstance(v, str) else float(v)
        out[section] = table
    b = params.body
    out["body"]["added_mass"] = [
        {"mass_kg": float(m), "x_m": float(x), "y_m": float(y), "h_m": float(h)}
        for m, x, y, h in zip(*(np.atleast_1d(np.asarray(a)) for a in (b.added_mass_kg, b.added_x_m, b.added_y_m, b.added_h_m)))
    ]
    if params.ground.type == "hard":
        for key in BEKKER_ONLY:
            out["ground"].pop(key)
    return out


def dumps_toml(d: dict) -> str:
    """Write a TOML-shaped mapping of floats, strings and [[body.added_mass]] tables."""
    lines: list[str] = []
    def value(v):
        return f'"{v}"' if isinstance(v, str) else repr(float(v))
    for section, table in d.items():
        lines.append(f"[{section}]")
        for k, v in table.items():
            if k != "added_mass":
                lines.append(f"{k} = {value(v)}")
        for a in table.get("added_mass", []):
            lines.append("")
            lines.append(f"[[{section}.added_mass]]")
            lines.extend(f"{k} = {value(v)}" for k, v in a.items())
        lines.append("")
    return "\n".join(lines)
