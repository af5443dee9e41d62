"""The candidate space of an experiment design (docs/model.md section 6.8): test runs a crew could drive next.

A candidate space is a list of families. A family is one table of settings; every setting is a
value, a list of values (a discrete grid) or a range {lo, hi, n} (n evenly spaced values, ends
included, that the gradient refinement may move anywhere inside [lo, hi]); the candidates of a
family are the Cartesian product of its settings. In a TOML file:

    [[family]]
    protocol = ["fws", "4ws"]            # straight, fws or 4ws (dataset.RUN_PROTOCOLS, not steady)
    radius_m = {lo = 4.7, hi = 10.0, n = 5}
    pedal = 0.4

    [[family]]
    protocol = "straight"
    block_mass_kg = [0, 600]             # one weight block (0: none) at block_x_m, block_y_m, block_h_m
    block_x_m = {lo = 0.2, hi = 2.6, n = 4}

On the command line a family is one string, "protocol=fws,4ws radius_m=4.7:10:5 pedal=0.4"
(LO:HI:N a range, A,B a grid). Settings are the [[run]] fields of a dataset (dataset.RUN_NUMBERS:
radius_m, pedal, carrier_speed_rad_s, grade_pct, idle_s, ramp_s and the steering-cycle phases, in
their units and valid ranges) and the block's mass_kg, x_m, y_m, h_m (the [[run.added_mass]] ranges).
Every candidate becomes a dataset.Run, so the fit's own code (residuals.run_inputs, residuals.build)
simulates it. Refusals are CandidateError, one line naming the file, the family, the field and the
valid range.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np

from tdyn import reading, steering
from tdyn.identify.dataset import RUN_NUMBERS, Run
from tdyn.params import SCHEMA, ParamError

PROTOCOLS = ("straight", *steering.MODES)
BLOCK = {"block_mass_kg": "mass_kg", "block_x_m": "x_m", "block_y_m": "y_m", "block_h_m": "h_m"}
BLOCK_DEFAULTS = {"block_mass_kg": 0.0, "block_x_m": 1.4, "block_y_m": 0.0, "block_h_m": 1.2}
STEERING_ONLY = ("radius_m", "straight_s", "steer_ramp_s", "circle_s", "stop_s")
# The continuous settings that the gradient refinement moves (design.refine); the others are a grid.
REFINABLE = ("pedal", "carrier_speed_rad_s", "radius_m", "grade_pct", "block_mass_kg", "block_x_m")
MAX_CANDIDATES = 100_000
SHORT = {"radius_m": "R", "pedal": "p", "carrier_speed_rad_s": "w", "block_mass_kg": "block", "block_x_m": "x",
         "block_y_m": "y", "block_h_m": "h"}  # in the generated run ids


class CandidateError(ParamError):
    """A bad candidate space (one line naming the file, the family, the field and the valid range)."""


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One candidate run: its dataset.Run (no log yet), the family it came from and, per refinable
    setting given as a range, its bounds (lo, hi)."""

    run: Run
    family: int
    ranges: dict  # setting -> (lo, hi)

    @property
    def settings(self) -> dict:
        """The run's settings with the block's, as the table and dataset.toml show them."""
        out = {k: v for k, v in self.run.settings.items() if k in RUN_NUMBERS}
        if self.run.protocol == "straight":
            out = {k: v for k, v in out.items() if k not in STEERING_ONLY}
        for key, field in BLOCK.items():
            if self.run.added_mass:
                out[key] = self.run.added_mass[-1][field]
        return out


def _valid_range(key: str) -> tuple[float, float]:
    if key in BLOCK:
        spec = SCHEMA["body.added_mass"][BLOCK[key]]
        return spec.lo, spec.hi
    return RUN_NUMBERS[key][1], RUN_NUMBERS[key][2]


def _number(where: str, key: str, v) -> float:
    lo, hi = _valid_range(key)
    try:
        x = reading.finite_float(v)
    except reading.NotANumber as err:
        raise CandidateError(f"{where}: {key} = {reading.number_text(v)} {err} (valid range [{lo:g}, {hi:g}])") from None
    if not lo <= x <= hi:
        raise CandidateError(f"{where}: {key} = {x:g} is outside the valid range [{lo:g}, {hi:g}]")
    return x


def _values(where: str, key: str, v) -> tuple[list, tuple | None]:
    """(the grid of values, (lo, hi) for a range) of one setting."""
    if key == "protocol":
        names = v if isinstance(v, list) else [v]
        for name in names:
            if name not in PROTOCOLS:
                raise CandidateError(f"{where}: protocol {reading.number_text(name)} is not one of {', '.join(PROTOCOLS)}")
        return names, None
    if isinstance(v, dict):
        if set(v) != {"lo", "hi", "n"}:
            raise CandidateError(f"{where}: {key} as a range is {{lo, hi, n}}, got the fields {', '.join(sorted(v))}")
        lo, hi = _number(where, key, v["lo"]), _number(where, key, v["hi"])
        n = v["n"]
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 1000 or not lo < hi:
            raise CandidateError(f"{where}: {key} = {{lo = {lo:g}, hi = {hi:g}, n = {reading.number_text(n)}}} needs "
                                 "lo < hi and an integer n in [1, 1000]")
        return list(np.linspace(lo, hi, n)), (lo, hi)
    items = v if isinstance(v, list) else [v]
    if not items:
        raise CandidateError(f"{where}: {key} is an empty list")
    return [_number(where, key, x) for x in items], None


def _run(protocol: str, values: dict, where: str) -> Run:
    settings = {k: d for k, (d, _, _) in RUN_NUMBERS.items() if d is not None}
    settings.update({k: v for k, v in values.items() if k in RUN_NUMBERS})
    settings["radius_convention"] = "reference"
    if protocol in steering.MODES and "radius_m" not in settings:
        raise CandidateError(f"{where}: protocol {protocol} needs radius_m (the seed study's radii: 8.8, 6.6, 4.7 m)")
    block = {field: values.get(key, BLOCK_DEFAULTS[key]) for key, field in BLOCK.items()}
    added = (block,) if block["mass_kg"] > 0 else ()
    return Run("", Path(""), protocol, settings, added, {}, None, {})


def _name(run: Run, varied: list[str]) -> str:
    shown = [k for k in varied if k != "protocol" and not (run.protocol == "straight" and k in STEERING_ONLY)]
    values = {**run.settings, **{k: run.added_mass[-1][f] if run.added_mass else 0.0 for k, f in BLOCK.items()}}
    return "-".join([run.protocol] + [f"{SHORT.get(k, k.split('_')[0])}{values[k]:.4g}" for k in shown])


def family(table: dict, where: str, index: int) -> list[Candidate]:
    """The candidates of one family table (module docstring)."""
    if not isinstance(table, dict):
        raise CandidateError(f"{where}: a family is a table of settings")
    known = {"protocol", *RUN_NUMBERS, *BLOCK}
    unknown = sorted(set(table) - known)
    if unknown:
        raise CandidateError(f"{where}: unknown setting {unknown[0]!r}; known: {', '.join(sorted(known))}")
    if "protocol" not in table:
        raise CandidateError(f"{where}: missing setting 'protocol' (one of {', '.join(PROTOCOLS)})")
    grids = {k: _values(where, k, v) for k, v in table.items()}
    ranges = {k: r for k, (_, r) in grids.items() if r is not None and k in REFINABLE}
    keys = list(grids)
    if math.prod(len(grids[k][0]) for k in keys) > MAX_CANDIDATES:
        raise CandidateError(f"{where}: more than {MAX_CANDIDATES} candidates; use coarser grids")
    varied = [k for k in keys if len(grids[k][0]) > 1]
    out = []
    for combo in itertools.product(*(grids[k][0] for k in keys)):
        values = dict(zip(keys, combo))
        run = _run(values.pop("protocol"), values, where)
        if run.protocol == "straight" and "radius_m" in values:
            raise CandidateError(f"{where}: radius_m applies to protocol fws or 4ws, not straight")
        out.append(Candidate(dataclasses.replace(run, id=_name(run, varied)), index,
                             {k: r for k, r in ranges.items() if run.protocol != "straight" or k != "radius_m"}))
    return out


def space(families: list[dict], where: str) -> tuple[Candidate, ...]:
    """Every candidate of a list of family tables, with unique ids (a counter where two coincide)."""
    if not families:
        raise CandidateError(f"{where}: no candidates; give at least one [[family]]")
    out = [c for i, t in enumerate(families) for c in family(t, f"{where}: family {i + 1}", i)]
    seen: dict[str, int] = {}
    unique = []
    for c in out:
        n = seen.get(c.run.id, 0)
        seen[c.run.id] = n + 1
        unique.append(c if n == 0 else dataclasses.replace(c, run=dataclasses.replace(c.run, id=f"{c.run.id}-{n + 1}")))
    if len(unique) > MAX_CANDIDATES:
        raise CandidateError(f"{where}: {len(unique)} candidates, more than {MAX_CANDIDATES}; use coarser grids")
    return tuple(unique)


def read(path: str | Path) -> tuple[Candidate, ...]:
    """The candidate space of a TOML file of [[family]] tables."""
    raw = reading.read_toml(path, "a candidate file of [[family]] tables", CandidateError)
    unknown = sorted(set(raw) - {"family"})
    if unknown:
        raise CandidateError(f"{path}: unknown field {unknown[0]!r}; a candidate file holds [[family]] tables")
    families = raw.get("family", [])
    if not isinstance(families, list):
        raise CandidateError(f"{path}: family must be an array of tables ([[family]])")
    return space(families, str(path))


def _spec_value(text: str):
    parts = text.split(":")
    if len(parts) == 3:
        lo, hi, n = parts
        try:
            return {"lo": float(lo), "hi": float(hi), "n": int(n)}
        except ValueError:
            raise CandidateError(f"{text!r}: a range is LO:HI:N (two numbers and an integer)") from None
    return [float(s) if _is_number(s) else s for s in text.split(",")]


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def parse_spec(text: str) -> dict:
    """A family table from a command-line string "KEY=VALUES KEY=VALUES ..." (module docstring)."""
    table = {}
    for word in text.split():
        key, sep, value = word.partition("=")
        if not sep or not value:
            raise CandidateError(f"{text!r}: {word!r} is not KEY=VALUES", "candidate")
        table[key] = _spec_value(value)
    return table
