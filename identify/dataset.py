"""The dataset folder (docs/model.md section 4, 10): dataset.toml plus one CSV per run; loading, validation, resampling.

dataset.toml holds name, vehicle (a path relative to the folder), synthetic (true/false), provenance,
optionally sigma_Nm (the torque measurement noise used to weight residuals, default 10 N m), dt_s
(the simulation grid of a fit; default the vehicle's sim.dt_s) and truth (a partial vehicle TOML
with the true values, for synthetic campaigns), and one [[run]] table per log:

    id, file, protocol            "straight", "fws", "4ws" (time series) or "steady" (one row a point)
    radius_m, radius_convention   fws / 4ws: turning radius and "reference" or "outer-front"
    pedal, carrier_speed_rad_s    the drive command (hydrostatic drive / prescribed-speed drive)
    grade_pct                     road grade, uphill positive
    idle_s, ramp_s                time at idle before the command ramps in, and the ramp length
                                  (defaults: the seed study's test procedure, scenario.TEST_IDLE_S, TEST_RAMP_S)
    straight_s, steer_ramp_s, circle_s, stop_s   the steering cycle's phases (scenario.steering_cycle)
    [[run.added_mass]]            mass_kg, x_m, y_m, h_m: weight blocks carried in this run
    [run.set]                     dotted vehicle fields that hold in this run ("driveline.gear_ratio")

A time-series CSV has time_s (s, from the start signal, strictly increasing) and
front_axle_torque_Nm, optionally rear_axle_torque_Nm and other logged channels. A steady CSV holds
one row per operating point: an optional `point` label, condition columns (dotted vehicle fields,
added_mass_kg / added_x_m / added_y_m / added_h_m for one block) and target columns with units in
their names. Everything is checked before any model runs; every refusal is one line naming the
file, the run or column and the valid range.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from tdyn import reading, scenario, steering
from tdyn.identify import resample
from tdyn.params import SCHEMA, ParamError
from tdyn.reading import NotANumber, finite_float, number_text
from tdyn.vehicle_file import check_partial

RUN_PROTOCOLS = ("straight", *steering.MODES, "steady")  # the protocol field of a [[run]]
# Channels a fit compares with the model (CSV column = model output).
TARGETS = ("front_axle_torque_Nm", "rear_axle_torque_Nm")
ADDED = {"added_mass_kg": "mass_kg", "added_x_m": "x_m", "added_y_m": "y_m", "added_h_m": "h_m"}
# A drive torque of this machine class is 10^2..10^4 N m; a log that never passes this peak is in kN m.
MIN_PEAK_TORQUE_NM = 50.0
MAX_TORQUE_NM = 1e5
DEFAULT_SIGMA_NM = 10.0
# The fit's default simulation grid [s] for time series, whatever the log rate (docs/model.md section
# 6.10; benchmarks/grid.py: the seed programme's front-axle torque 3.4 N m RMS from a 2 ms grid's,
# against 1.3 at 5 ms and 7.3 at 20 ms; the cost of a fit is proportional to 1 / dt).
FIT_DT_S = 0.01

RUN_NUMBERS = {  # field: (default, lo, hi)
    "radius_m": (None, 1.0, 1000.0),
    "pedal": (0.4, 0.0, 1.0),
    "carrier_speed_rad_s": (3.0, 0.0, 50.0),
    "grade_pct": (0.0, -60.0, 60.0),
    "idle_s": (scenario.TEST_IDLE_S, 0.0, 600.0),
    "ramp_s": (scenario.TEST_RAMP_S, 0.0, 60.0),
    "straight_s": (1.5, 0.0, 600.0),
    "steer_ramp_s": (1.5, 0.0, 60.0),
    "circle_s": (5.0, 0.0, 3600.0),
    "stop_s": (1.5, 0.0, 60.0),
}
RUN_KEYS = {"id", "file", "protocol", "radius_convention", "added_mass", "set", "source", *RUN_NUMBERS}
TOP_KEYS = {"name", "vehicle", "synthetic", "provenance", "sigma_Nm", "dt_s", "truth", "noise", "sensor", "run"}
SENSOR_SWITCHES = ("offset", "drift", "gain")  # [sensor]: true/false each; delay one of SENSOR_DELAYS
SENSOR_DELAYS = ("off", "shared", "run")


class DatasetError(ParamError):
    """A dataset that cannot be used: the message is one line naming the file, run, column and range."""


@dataclasses.dataclass(frozen=True)
class Run:
    """One log. Time-series runs hold time_s [n] and channels {name: [n]}; steady runs hold one row a
    point in `rows` (condition columns as floats) and their target channels in `channels`."""

    id: str
    file: Path
    protocol: str
    settings: dict  # RUN_NUMBERS values, radius_convention
    added_mass: tuple  # ({mass_kg, x_m, y_m, h_m}, ...)
    fields: dict  # dotted vehicle field -> value held in this run
    time_s: np.ndarray | None
    channels: dict
    points: tuple = ()  # steady: point labels
    conditions: dict = dataclasses.field(default_factory=dict)  # steady: column -> [points]

    @property
    def steady(self) -> bool:
        return self.protocol == "steady"

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1]) if self.time_s is not None else 0.0


@dataclasses.dataclass(frozen=True)
class Dataset:
    name: str
    root: Path
    vehicle: Path
    synthetic: bool
    provenance: str
    sigma_Nm: float
    dt_s: float | None
    truth: Path | None
    noise: dict
    runs: tuple[Run, ...]
    sensor: dict = dataclasses.field(default_factory=dict)  # the [sensor] table: which terms to fit

    @property
    def targets(self) -> tuple[str, ...]:
        """The target channels logged by at least one run, in TARGETS order (masks cover the runs
        that lack one)."""
        return tuple(t for t in TARGETS if any(t in r.channels for r in self.runs))


def _err(where, msg):
    raise DatasetError(f"{where}: {msg}")


def _number(where, key, v, lo, hi):
    try:
        x = finite_float(v)
    except NotANumber as err:
        _err(where, f"{key} = {number_text(v)} {err} (valid range [{lo:g}, {hi:g}])")
    if not lo <= x <= hi:
        _err(where, f"{key} = {x:g} is outside the valid range [{lo:g}, {hi:g}]")
    return x


def _field_spec(where, name):
    parts = name.split(".")
    if len(parts) != 2 or parts[0] not in SCHEMA or parts[1] not in SCHEMA[parts[0]]:
        _err(where, f"unknown vehicle field {name!r} (a dotted name such as body.cog_x_m)")
    return SCHEMA[parts[0]][parts[1]]


def _field_value(where, name, v):
    spec = _field_spec(where, name)
    v = _number(where, name, v, -math.inf, math.inf)
    if not spec.contains(v):
        _err(where, f"{name} = {v:g} is outside the valid range {spec.range_text()}")
    return v


def _added(where, table):
    spec = SCHEMA["body.added_mass"]
    if not isinstance(table, dict):
        _err(where, "added_mass must be a table of mass_kg, x_m, y_m, h_m")
    unknown = set(table) - set(spec)
    if unknown:
        _err(where, f"unknown added_mass field {sorted(unknown)[0]!r}; known: {', '.join(spec)}")
    out = {}
    for key, s in spec.items():
        if key not in table and s.default is None:
            _err(where, f"added_mass needs {key}")
        v = _number(where, f"added_mass.{key}", table.get(key, s.default), -math.inf, math.inf)
        if not s.contains(v):
            _err(where, f"added_mass.{key} = {v:g} is outside the valid range {s.range_text()}")
        out[key] = v
    return out


def _column(path, header, body, name):
    j = header.index(name)
    out = np.empty(len(body))
    for i, r in enumerate(body):
        try:
            out[i] = float(r[j])
        except ValueError:
            _err(path, f"column {name!r}, line {i + 2}: {r[j]!r} is not a number")
        if not math.isfinite(out[i]):
            _err(path, f"column {name!r}, line {i + 2}: {r[j].strip()} (NaN and inf are not valid data; "
                       "drop the row or fill the gap)")
    return out


def _check_torque(path, name, v, moving):
    peak = float(np.max(np.abs(v)))
    if peak > MAX_TORQUE_NM:
        _err(path, f"column {name!r} peaks at {peak:g} N m (largest magnitude), above {MAX_TORQUE_NM:g} N m: "
                   "is it in N mm?")
    if moving and peak < MIN_PEAK_TORQUE_NM:
        _err(path, f"column {name!r} peaks at {peak:g} N m (largest magnitude) while driving; axle torques of "
                   f"this machine are 10^2..10^4 N m (valid peak >= {MIN_PEAK_TORQUE_NM:g} N m): is it in kN m?")


def _time_series(path, header, body):
    for need in ("time_s", "front_axle_torque_Nm"):
        if need not in header:
            hint = [h for h in header if h.startswith(need.split("_N")[0].split("_s")[0])]
            _err(path, f"missing column {need!r}" + (f" (found {', '.join(hint)}: units go in the name, "
                                                         f"{need})" if hint else f"; columns: {', '.join(header)}"))
    t = _column(path, header, body, "time_s")
    if len(t) < 2:
        _err(path, "a time series needs at least two rows")
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        i = int(bad[0])
        _err(path, f"time_s is not strictly increasing: line {i + 3} has {t[i + 1]:g} s after {t[i]:g} s")
    if t[0] < 0:
        _err(path, f"time_s starts at {t[0]:g} s; it counts from the start signal (valid: >= 0)")
    channels = {h: _column(path, header, body, h) for h in header if h != "time_s"}
    for name in TARGETS:
        if name in channels:
            _check_torque(path, name, channels[name], moving=True)
    return t, channels


def _steady(path, header, body):
    targets = [h for h in header if h in TARGETS]
    if not targets:
        _err(path, f"a steady run needs a target column ({' or '.join(TARGETS)}); columns: {', '.join(header)}")
    points = tuple(r[header.index("point")].strip() for r in body) if "point" in header else tuple(
        f"point {i + 1}" for i in range(len(body)))
    conditions = {}
    for h in header:
        if h == "point" or h in targets:
            continue
        if h in ADDED:
            col = _column(path, header, body, h)
            spec = SCHEMA["body.added_mass"][ADDED[h]]
        else:
            spec = _field_spec(f"{path}: column {h!r}", h)
            col = _column(path, header, body, h)
        for i, v in enumerate(col):
            if not spec.contains(v):
                _err(path, f"column {h!r}, line {i + 2}: {v:g} is outside the valid range {spec.range_text()}")
        conditions[h] = col
    if conditions.keys() & ADDED.keys() and "added_mass_kg" not in conditions:
        _err(path, "added_x_m / added_y_m / added_h_m need an added_mass_kg column")
    channels = {h: _column(path, header, body, h) for h in targets}
    for name, v in channels.items():
        _check_torque(path, name, v, moving=False)
    return points, conditions, channels


def _run_fields(where: str, table: dict):
    """(id, protocol, settings, added masses, set fields, where) of a [[run]] table, checked."""
    if not isinstance(table, dict):
        _err(where, "each [[run]] must be a table")
    unknown = set(table) - RUN_KEYS
    if unknown:
        _err(where, f"unknown field {sorted(unknown)[0]!r}; known: {', '.join(sorted(RUN_KEYS))}")
    for key in ("id", "file", "protocol"):
        if key not in table:
            _err(where, f"missing field {key!r}")
        if not isinstance(table[key], str) or not table[key]:
            _err(where, f"{key} must be a non-empty string")
    rid, protocol = table["id"], table["protocol"]
    where = f"{where} (id {rid!r})"
    if protocol not in RUN_PROTOCOLS:
        _err(where, f"unknown protocol {protocol!r}; known: {', '.join(RUN_PROTOCOLS)}")
    settings = {}
    for key, (default, lo, hi) in RUN_NUMBERS.items():
        if key in table:
            settings[key] = _number(where, key, table[key], lo, hi)
        elif default is not None:
            settings[key] = default
    conv = table.get("radius_convention", "reference")
    if conv not in steering.CONVENTIONS:
        _err(where, f"radius_convention {conv!r} is not one of {', '.join(steering.CONVENTIONS)}")
    settings["radius_convention"] = conv
    if protocol in steering.MODES and "radius_m" not in settings:
        _err(where, f"protocol {protocol} needs radius_m (the seed study's radii: 8.8, 6.6, 4.7 m)")
    if protocol not in steering.MODES and "radius_m" in settings:
        _err(where, f"radius_m applies to protocol fws or 4ws, not {protocol}")
    added = table.get("added_mass", [])
    if not isinstance(added, list):
        _err(where, "added_mass must be an array of tables ([[run.added_mass]])")
    added = tuple(_added(f"{where} added_mass {i + 1}", a) for i, a in enumerate(added))
    fields = table.get("set", {})
    if not isinstance(fields, dict):
        _err(where, "set must be a table of dotted vehicle fields")
    fields = {k: _field_value(f"{where} set", k, v) for k, v in fields.items()}
    return rid, protocol, settings, added, fields, where


def _run(root: Path, where: str, table: dict) -> Run:
    rid, protocol, settings, added, fields, where = _run_fields(where, table)
    path = reading.inside(root, table["file"], f"{where}: file", DatasetError)
    header, body = reading.read_csv(path, f"the CSV log named by {where}", DatasetError)
    if protocol == "steady":
        points, conditions, channels = _steady(path, header, body)
        return Run(rid, path, protocol, settings, added, fields, None, channels, points, conditions)
    t, channels = _time_series(path, header, body)
    return Run(rid, path, protocol, settings, added, fields, t, channels)


def _named_file(meta_path: Path, key: str, name: str, path: Path) -> Path:
    """The file that dataset.toml names by `key` (= name), which must exist as a file."""
    found = reading.kind(path, DatasetError)
    if found == "folder":
        _err(meta_path, f"{key} = {name!r}: {path} is a folder, not a file")
    if found != "file":
        _err(meta_path, f"{key} = {number_text(name)}: no such file {path}")
    return path


def _truth(root: Path, meta_path: Path, name) -> Path | None:
    """The truth file inside the folder (a partial vehicle TOML), read and checked field by field."""
    if name is None:
        return None
    if not isinstance(name, str) or not name:
        _err(meta_path, "truth must be the name of a TOML file in the folder")
    path = _named_file(meta_path, "truth", name, reading.inside(root, name, f"{meta_path}: truth", DatasetError))
    check_partial(reading.read_toml(path, "a partial vehicle TOML of the true values", DatasetError), str(path),
                  DatasetError)
    return path


def _sensor(meta_path: Path, table) -> dict:
    """The [sensor] table (docs/model.md section 6.10): offset, drift, gain (true/false) and delay
    ("off", "shared", "run"), each optional."""
    if not isinstance(table, dict):
        _err(meta_path, "sensor must be a table ([sensor])")
    for key, v in table.items():
        if key in SENSOR_SWITCHES and not isinstance(v, bool):
            _err(meta_path, f"sensor.{key} = {number_text(v)} must be true or false")
        elif key == "delay" and v not in SENSOR_DELAYS:
            _err(meta_path, f"sensor.delay = {number_text(v)} is not one of {', '.join(SENSOR_DELAYS)}")
        elif key not in (*SENSOR_SWITCHES, "delay"):
            _err(meta_path, f"unknown sensor field {key!r}; known: {', '.join(SENSOR_SWITCHES)}, delay")
    return dict(table)


def programme(path: str | Path) -> list[dict]:
    """The [[run]] tables of a dataset.toml (a dataset's, or the skeleton `tdyn design` writes) as a
    programme for synth.synthesize: {id, protocol, the RUN_NUMBERS settings, added_mass}, each checked
    as `load` checks it (the CSV files need not exist). Time-series protocols only."""
    meta = reading.read_toml(path, "a dataset.toml with [[run]] tables", DatasetError)
    runs = meta.get("run", [])
    if not isinstance(runs, list) or not runs:
        _err(path, "no runs: a programme needs [[run]] tables (id, file, protocol)")
    out = []
    for i, table in enumerate(runs):
        rid, protocol, settings, added, fields, where = _run_fields(f"{path}: run {i + 1}", table)
        if protocol == "steady" or fields:
            _err(where, "a programme to simulate holds time-series runs without [run.set] fields")
        keep = {k: v for k, v in settings.items() if k in table and k in RUN_NUMBERS}
        out.append({"id": rid, "protocol": protocol, **keep, "added_mass": [dict(a) for a in added]})
    return out


def load(folder: str | Path) -> Dataset:
    """Read and validate a dataset folder. Raises DatasetError (one line) on the first problem."""
    root = Path(folder)
    meta_path = root / "dataset.toml"
    found = reading.kind(root, DatasetError)
    if found != "folder":
        _err(root, "no such dataset folder" if found == "missing" else
             "is not a folder (a dataset folder holds dataset.toml and its CSVs)")
    meta = reading.read_toml(meta_path, "a dataset folder holds dataset.toml and its CSVs", DatasetError)
    unknown = set(meta) - TOP_KEYS
    if unknown:
        _err(meta_path, f"unknown field {sorted(unknown)[0]!r}; known: {', '.join(sorted(TOP_KEYS))}")
    for key in ("name", "vehicle"):
        if not isinstance(meta.get(key), str) or not meta[key]:
            _err(meta_path, f"missing field {key!r} (a string)")
    vehicle = _named_file(meta_path, "vehicle", meta["vehicle"], root / meta["vehicle"])
    synthetic = meta.get("synthetic", False)
    if not isinstance(synthetic, bool):
        _err(meta_path, "synthetic must be true or false")
    sigma = _number(meta_path, "sigma_Nm", meta.get("sigma_Nm", DEFAULT_SIGMA_NM), 1e-3, 1e4)
    dt = meta.get("dt_s")
    if dt is not None:
        spec = SCHEMA["sim"]["dt_s"]
        dt = _number(meta_path, "dt_s", dt, spec.lo, spec.hi)
    truth = _truth(root, meta_path, meta.get("truth"))
    if not isinstance(meta.get("noise", {}), dict):
        _err(meta_path, "noise must be a table ([noise])")
    runs_raw = meta.get("run", [])
    if not isinstance(runs_raw, list) or not runs_raw:
        _err(meta_path, "no runs: add one [[run]] table per log (id, file, protocol)")
    runs = []
    seen: dict[str, int] = {}
    for i, table in enumerate(runs_raw):
        where = f"{meta_path}: run {i + 1}"
        rid = table.get("id") if isinstance(table, dict) else None
        if isinstance(rid, str) and rid in seen:
            _err(where, f"duplicate run id {rid!r} (also run {seen[rid] + 1}); ids must be unique")
        if isinstance(rid, str):
            seen[rid] = i
        runs.append(_run(root, where, table))
    kinds = {r.steady for r in runs}
    if len(kinds) > 1:
        _err(meta_path, "mixes steady and time-series runs; put them in two datasets")
    return Dataset(meta["name"], root, vehicle, synthetic, str(meta.get("provenance", "")).strip(), sigma, dt,
                   truth, dict(meta.get("noise", {})), tuple(runs), _sensor(meta_path, meta.get("sensor", {})))


def check_vehicle(ds: Dataset, params) -> None:
    """Checks that need the vehicle: steady runs with a prescribed speed, time series with a drive."""
    if not ds.runs[0].steady and params.driveline.drive == "torque":
        _err(ds.vehicle, "driveline.drive = 'torque' cannot follow a logged protocol; use 'speed' or 'hydrostatic'")


def simulation_dt(ds: Dataset, params, dt_s: float | None = None) -> float:
    """The fit's simulation grid [s]: dt_s, else the dataset's dt_s, else FIT_DT_S for time series (never
    the log's rate, nor the vehicle's finer sim.dt_s), the vehicle's sim.dt_s for steady runs."""
    return float(dt_s or ds.dt_s or (params.sim.dt_s if ds.runs[0].steady else FIT_DT_S))


def steps(ds: Dataset, dt_s: float) -> int:
    """The length of the simulation grid t_k = k*dt_s [s] over the longest time-series run; DatasetError
    where a run spans fewer than two steps of it."""
    counts = [min(r.duration_s / dt_s, 1e18) for r in ds.runs]  # capped: the memory check refuses those
    for r, n in zip(ds.runs, counts):
        if n + 1e-9 < 1:
            _err(r.file, f"run {r.id!r} lasts {r.duration_s:g} s, less than one step of the simulation grid "
                         f"(dt = {dt_s:g} s); a fit needs two grid points per run")
    return max(int(math.floor(n + 1e-9)) + 1 for n in counts)


def grid(ds: Dataset, dt_s: float) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """Resample every time-series run onto the simulation grid t_k = k*dt_s, padded to one length.

    Returns (t [N], values, masks): values[c] [R, N] is target c of ds.targets on the grid, anti-aliased
    (resample.onto_grid: cell means, gaps masked); masks[c] [R, N] is 1 where the run logged that
    channel (inside its time span, outside its gaps), 0 elsewhere and in the padding.
    """
    N = steps(ds, dt_s)
    t = np.arange(N) * dt_s
    values, masks = [], []
    for name in ds.targets:
        V, M = np.zeros((len(ds.runs), N)), np.zeros((len(ds.runs), N))
        for i, r in enumerate(ds.runs):
            if name in r.channels:
                V[i], M[i] = resample.onto_grid(r.time_s, r.channels[name], t)
        values.append(V)
        masks.append(M)
    return t, values, masks
