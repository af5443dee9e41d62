"""A sweep's table and what is made of it: the Result, CSV and Parquet files, the sensitivity ranking,
the summary of a sweep (summary.json of `tdyn sweep`) and one figure per output (tdyn.plots)."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tdyn import files
from tdyn.sweep.grid import Axis
from tdyn.sweep.point import DIAGNOSTICS

# The outputs `write_figures` draws by default.
PLOTTED = ("front_axle_torque_Nm", "rear_axle_torque_Nm", "front_share", "windup_power_W", "lateral_deviation_m")


@dataclass
class Result:
    """A sweep's table: the grid columns, outputs [n] and sensitivities d(output)/d(field) [n]."""

    axes: list[Axis]
    columns: dict[str, np.ndarray]  # grid values, then outputs, then d(output)/d(field)
    outputs: tuple[str, ...]
    grad_fields: tuple[str, ...]
    kind: str
    wall_s: float
    devices: int
    chunk: int
    n_compiles: int
    protocol: str = "straight"
    backend: str = "planar"  # the backend's name

    @property
    def n(self) -> int:
        return len(next(iter(self.columns.values())))


def grad_column(output: str, field: str) -> str:
    return f"d({output})/d({field})"


def sensitivity_ranking(result: Result) -> dict[str, list[tuple[str, float]]]:
    """For each output, the numeric fields ordered by how far they move it over the grid: the mean over
    the points of |d(output)/d(field)| times the field's span (max - min of its axis; 1 for a
    single-value axis). Says which design change moves e.g. the split most."""
    spans = {a.name: (max(a.values) - min(a.values)) or 1.0 for a in result.axes if a.numeric}
    out = {}
    for k in result.outputs:
        if k in DIAGNOSTICS:
            continue
        scores = [(f, float(np.nanmean(np.abs(result.columns[grad_column(k, f)]))) * spans[f]) for f in result.grad_fields]
        out[k] = sorted(scores, key=lambda s: -s[1])
    return out


def failed_points(result: Result) -> int:
    """Design points with a non-finite output, or (steady sweeps) whose steady state did not converge."""
    vals = np.stack([result.columns[k] for k in result.outputs], axis=1)
    bad = ~np.all(np.isfinite(vals), axis=1)
    if "steady_converged" in result.columns:
        bad |= result.columns["steady_converged"] != 1.0
    return int(np.sum(bad))


def summary(result: Result, vehicle: str, drive: str) -> dict:
    """The summary of a sweep (summary.json): grid, timing, devices, output ranges, failed points and,
    with sensitivities, the fields ranked by how far they move each output over the grid."""
    out = {"vehicle": vehicle, "kind": result.kind, "protocol": result.protocol, "drive": drive,
           "backend": result.backend, "points": result.n, "grid": {a.name: list(a.values) for a in result.axes},
           "outputs": list(result.outputs), "wall_s": result.wall_s, "points_per_s": result.n / result.wall_s,
           "devices": result.devices, "chunk": result.chunk, "failed_points": failed_points(result),
           "ranges": {k: [float(np.nanmin(result.columns[k])), float(np.nanmax(result.columns[k]))]
                      for k in result.outputs if np.any(np.isfinite(result.columns[k]))}}
    if result.grad_fields:
        out["sensitivity"] = {k: [{"field": f, "mean_abs_derivative_times_span": v} for f, v in ranked]
                              for k, ranked in sensitivity_ranking(result).items()}
    return out


def table_csv(result: Result) -> str:
    """The table as CSV: one row per design point, floats written exactly (shortest round-trip repr)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["point", *result.columns])
    cols = list(result.columns.values())
    for i in range(result.n):
        w.writerow([i, *(c[i] if isinstance(c[i], str) else repr(float(c[i])) for c in cols)])
    return buf.getvalue()


def table_parquet(result: Result) -> bytes | None:
    """The table as Parquet bytes, or None when pyarrow is not installed."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    cols = {"point": np.arange(result.n)}
    cols.update({k: (v.astype(str) if v.dtype == object else v) for k, v in result.columns.items()})
    buf = io.BytesIO()
    pq.write_table(pa.table(cols), buf)
    return buf.getvalue()


def write(out, result: Result) -> list[str]:
    """Write result's table to the folder out, atomically: table.csv, and table.parquet when pyarrow is
    installed. Returns the file names."""
    out = Path(out)
    files.atomic_write_text(out / "table.csv", table_csv(result))
    made = ["table.csv"]
    parquet = table_parquet(result)
    if parquet is not None:
        files.atomic_write_bytes(out / "table.parquet", parquet)
        made.append("table.parquet")
    return made


def figure(path, result: Result, output: str) -> None:
    """A PNG of one output over the grid (tdyn.plots.sweep_figure: lines, or a heatmap of two long axes)."""
    from tdyn import plots

    plots.sweep_figure(path, result.axes, result.columns, output)


def write_figures(out, result: Result, outputs=PLOTTED) -> list[str]:
    """OUTPUT.png in the folder out for each of outputs that the sweep reported with a finite value."""
    made = []
    for k in result.outputs:
        if k in outputs and np.any(np.isfinite(result.columns[k])):
            figure(Path(out) / f"{k}.png", result, k)
            made.append(f"{k}.png")
    return made
