"""The grid of a design sweep: axes over vehicle and scenario fields, their Cartesian product, and the
checks that the grid fits the vehicle and the kind of sweep (docs/model.md section 7).

A grid axis names a dotted field and its values: any scalar field of the vehicle TOML (`body.cog_x_m`,
`tire.k_z_N_per_m`, `ground.K_m`, ...), a static choice (`driveline.axle_diff=nospin,locked`), or a
scenario field (SCENARIO, MODE). Every value is checked against its field's range, and the relations
between fields (CoG inside the wheelbase, ordered hydraulic settings, ...) at every corner of the grid:
each of those relations is monotone in each field, so it holds on the whole box when it holds at the
corners. Errors are ParamError with argument "grid" (or the library argument at fault).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from tdyn import limits, steering
from tdyn.params import BEKKER_ONLY, CHOICES, SCHEMA, SECTIONS, ParamError, Spec, VehicleParams, to_dict, validate

# Scenario fields a grid may name besides the vehicle's (defaults: those of `tdyn simulate`).
SCENARIO: dict[str, Spec] = {
    "steer.radius_m": Spec(None, 0.0, 1e4, "m", lo_open=True, doc="reference radius of the turn (left)"),
    "scenario.carrier_speed_rad_s": Spec(3.0, 0.0, 50.0, "rad/s", doc="speed drive command"),
    "scenario.pedal": Spec(0.4, 0.0, 1.0, doc="walking pedal of the hydrostatic drive"),
    "scenario.grade_pct": Spec(0.0, -60.0, 60.0, "%", doc="uphill road grade"),
    "scenario.motor_torque_Nm": Spec(0.0, -2000.0, 2000.0, "N m", doc="torque drive command"),
}
MODE = "steer.mode"
SWEEP_PROTOCOLS = ("straight", "fws", "4ws")  # the protocols a sweep runs: straight, or turns of either mode
STEERING_CYCLE_FIELDS = ("steer.radius_m", "scenario.carrier_speed_rad_s", "scenario.pedal")
AXIS_BYTES_PER_VALUE = 100  # an axis value as a float, a Python float in the tuple and its table column
# A design point's memory per table column [bytes]: the values, the sensitivities, the columns, the CSV.
TABLE_BYTES_PER_VALUE = 48


@dataclass(frozen=True)
class Axis:
    """One grid axis: a dotted field and its values (floats, or strings for a choice)."""

    name: str
    values: tuple

    @property
    def numeric(self) -> bool:
        return not isinstance(self.values[0], str)


def _spec(name: str) -> Spec | tuple[str, ...]:
    """The range (Spec) or the choices of a grid field; ParamError naming the known fields."""
    if name in SCENARIO:
        return SCENARIO[name]
    if name == MODE:
        return steering.MODES
    section, _, key = name.partition(".")
    if section in ("steer", "scenario"):
        raise ParamError(f"{name}: unknown scenario field; known: {', '.join([MODE, *SCENARIO])}", "grid")
    if section not in SECTIONS or not key:
        raise ParamError(f"{name}: expected section.field with a section of {', '.join(SECTIONS)}, "
                         f"or a scenario field ({MODE}, {', '.join(SCENARIO)})", "grid")
    if (section, key) in CHOICES:
        return CHOICES[(section, key)]
    if key not in SCHEMA[section]:
        known = sorted([*SCHEMA[section], *(k for s, k in CHOICES if s == section)])
        raise ParamError(f"{name}: unknown field; known fields of [{section}]: {', '.join(known)}", "grid")
    return SCHEMA[section][key]


def _number(name: str, spec: Spec, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
        raise ParamError(f"{name}={v!r}: not a finite number (valid range {spec.range_text()})", "grid")
    if not spec.contains(float(v)):
        raise ParamError(f"{name}={float(v):g}: outside the valid range {spec.range_text()}", "grid")
    return float(v)


def axis(name: str, values) -> Axis:
    """A validated grid axis: every value inside the field's range (or one of its choices)."""
    spec = _spec(name)
    values = tuple(values)
    if not values:
        raise ParamError(f"{name}: no values", "grid")
    if isinstance(spec, tuple):
        for v in values:
            if v not in spec:
                raise ParamError(f"{name}={v}: not one of {', '.join(spec)}", "grid")
        return Axis(name, values)
    out = [_number(name, spec, v) for v in values]
    if len(set(out)) != len(out):
        raise ParamError(f"{name}: repeated values", "grid")
    return Axis(name, tuple(out))


def parse_grid(text: str) -> Axis:
    """`FIELD=start:stop:n` (n evenly spaced values, both ends included) or `FIELD=v1,v2,...`."""
    if "=" not in text:
        raise ParamError(f"{text!r}: expected FIELD=start:stop:n or FIELD=v1,v2,... "
                         "(e.g. body.cog_x_m=1.0:2.0:21, steer.radius_m=4.7,6.6,8.8)", "grid")
    name, rhs = (s.strip() for s in text.split("=", 1))
    spec = _spec(name)
    if isinstance(spec, tuple):
        return axis(name, [v.strip() for v in rhs.split(",")])
    if ":" in rhs:
        parts = rhs.split(":")
        try:
            if len(parts) != 3:
                raise ValueError
            start, stop, n = float(parts[0]), float(parts[1]), int(parts[2])
        except ValueError:
            raise ParamError(f"{text}: expected start:stop:n with numbers start, stop and an integer n >= 1",
                             "grid") from None
        if n < 1 or (n == 1 and start != stop):
            raise ParamError(f"{text}: n = {n} must be >= 2 (or 1 with start = stop)", "grid")
        limits.check(n * AXIS_BYTES_PER_VALUE, f"{name}: {n:.3g} values", "grid")
        return axis(name, np.linspace(start, stop, n).tolist())
    try:
        values = [float(v) for v in rhs.split(",")]
    except ValueError:
        raise ParamError(f"{text}: values must be numbers (valid range {spec.range_text()})", "grid") from None
    return axis(name, values)


def size(axes: list[Axis]) -> int:
    """The number of design points: the product of the axes' lengths."""
    return math.prod(len(a.values) for a in axes)


def check_size(axes: list[Axis], columns: int) -> None:
    """Refuse a grid whose table of `columns` per point would not fit the memory limit."""
    n = size(axes)
    limits.check(n * (len(axes) + columns) * TABLE_BYTES_PER_VALUE,
                 f"{' x '.join(str(len(a.values)) for a in axes)} = {n:.3g} design points", "grid")


def check_names(axes: list[Axis]) -> None:
    """Refuse a field given twice."""
    names = [a.name for a in axes]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ParamError(f"{dup}: given twice", "grid")


def points(axes: list[Axis]) -> dict[str, np.ndarray]:
    """The Cartesian product of the axes, first axis slowest: {name: values [n]} (small grids: a
    sweep's points come from tdyn.sweep.layout part by part)."""
    check_names(axes)
    rows = list(itertools.product(*(a.values for a in axes)))
    return {a.name: np.array([r[i] for r in rows], dtype=object if not a.numeric else float)
            for i, a in enumerate(axes)}


def check_corners(params: VehicleParams, axes: list[Axis]) -> None:
    """Validate the vehicle at every corner of the grid (each numeric field at its least and greatest
    value, every choice), so the relations between fields hold over the whole grid."""
    fields = [a for a in axes if a.name.split(".")[0] in SECTIONS]
    base = to_dict(params)
    choices = [a.values if not a.numeric else (min(a.values), max(a.values)) for a in fields]
    for corner in itertools.product(*choices):
        raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
        for a, v in zip(fields, corner):
            section, key = a.name.split(".")
            raw[section][key] = v
        if raw["ground"]["type"] == "hard":
            for key in BEKKER_ONLY:
                if not any(a.name == f"ground.{key}" for a in fields):
                    raw["ground"].pop(key, None)
        at = ", ".join(f"{a.name}={v:g}" if not isinstance(v, str) else f"{a.name}={v}" for a, v in zip(fields, corner))
        try:
            validate(raw, f"(at {at})" if at else "")
        except ParamError as err:
            raise ParamError(str(err).removeprefix(": "), "grid") from None


def check_radii(params: VehicleParams, grid: dict, four, convention: str) -> None:
    """Every turn is wider than the track (steering.angles' tight-turn limits), point by point."""
    n = four.size
    L = grid.get("body.wheelbase_m", np.full(n, float(params.body.wheelbase_m)))
    t = grid.get("body.track_m", np.full(n, float(params.body.track_m)))
    R = grid["steer.radius_m"]
    lever = np.where(four > 0.5, 0.5 * L, L)
    if convention == "outer-front":
        if np.any(R <= np.hypot(lever, t)):
            i = int(np.argmax(R <= np.hypot(lever, t)))
            raise ParamError(f"steer.radius_m={R[i]:g}: too tight at the outer front wheel for this vehicle "
                             f"(needs > {np.hypot(lever[i], t[i]):.2f} m)", "grid")
        R0 = np.sqrt(R * R - lever * lever) - 0.5 * t
    else:
        R0 = R
    if np.any(R0 <= t):
        i = int(np.argmax(R0 <= t))
        raise ParamError(f"steer.radius_m={R[i]:g}: reference radius {R0[i]:.2f} m is too tight for track "
                         f"{t[i]:g} m (needs > {t[i]:g} m)", "grid")


def kind(steady: bool, protocol: str, axes: list[Axis], distance_m=None) -> tuple[str, bool]:
    """(kind of the point function: "steady", "straight" or "cycle"; whether the points turn), after
    checking that the grid, the protocol and distance_m fit together."""
    names = {a.name for a in axes}
    if protocol not in SWEEP_PROTOCOLS:
        raise ParamError(f"{protocol!r}: unknown sweep protocol; known: {', '.join(SWEEP_PROTOCOLS)}", "protocol")
    if distance_m is not None and (steady or protocol != "straight"):
        raise ParamError("applies to straight rollouts (steady off, protocol straight)", "distance_m")
    turn = "steer.radius_m" in names
    if protocol != "straight" and MODE in names:
        raise ParamError(f"{MODE} and protocol {protocol} both set the steering mode; give one", "grid")
    if (protocol != "straight" or MODE in names) and not turn:
        raise ParamError("steer.radius_m=... is needed for a turn (the seed study's radii: 4.7,6.6,8.8)", "grid")
    if turn and protocol == "straight" and MODE not in names:
        raise ParamError("steer.radius_m needs protocol fws|4ws or a grid axis steer.mode=fws,4ws", "grid")
    if steady:
        return "steady", turn
    if "sim.dt_s" in names:
        raise ParamError("sim.dt_s: a rollout's step count follows dt; set sim.dt_s in the vehicle instead", "grid")
    if turn:
        for name in names - set(STEERING_CYCLE_FIELDS) - {MODE}:
            if name.split(".")[0] == "scenario":
                raise ParamError(f"{name}: the steering cycle does not vary this command; "
                                 f"it varies {', '.join(STEERING_CYCLE_FIELDS)}", "grid")
        return "cycle", turn
    return "straight", turn
