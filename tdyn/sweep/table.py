"""A sweep's table and what is made of it (docs/model.md section 7): the Result, the CSV and Parquet files
(written whole, or block by block from a streamed sweep's parts), the totals the summary needs, the
sensitivity ranking, the summary of a sweep (summary.json of `tdyn sweep`) and one figure per output
(tdyn.plots)."""

from __future__ import annotations

import csv
import io
import os
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tdyn.sweep.grid import Axis
from tdyn.sweep.point import DIAGNOSTICS

# The outputs `write_figures` draws by default.
PLOTTED = ("front_axle_torque_Nm", "rear_axle_torque_Nm", "front_share", "windup_power_W", "lateral_deviation_m")


@dataclass
class Result:
    """A sweep's table: the grid columns, outputs [n] and sensitivities d(output)/d(field) [n]; a
    streamed sweep (tdyn.sweep.stream) leaves columns empty, its table is in its folder."""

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
    n: int = 0  # design points
    processes: int = 1


def grad_column(output: str, field: str) -> str:
    return f"d({output})/d({field})"


class Totals:
    """What the summary needs of a table, gathered block by block so that a streamed table never sits in
    memory whole: the points, the failed ones, each output's range and each derivative's mean |value|."""

    def __init__(self, outputs: tuple[str, ...], grad_fields: tuple[str, ...]):
        self.outputs, self.grad_fields = outputs, grad_fields
        self.n = self.failed = 0
        self.lo, self.hi, self.abs_sum, self.count = {}, {}, {}, {}

    @classmethod
    def of(cls, result: Result) -> "Totals":
        totals = cls(result.outputs, result.grad_fields)
        totals.add(result.columns)
        return totals

    def add(self, columns: dict) -> None:
        vals = np.stack([columns[k] for k in self.outputs], axis=1)
        bad = ~np.all(np.isfinite(vals), axis=1)
        if "steady_converged" in columns:
            bad |= columns["steady_converged"] != 1.0
        self.n += vals.shape[0]
        self.failed += int(np.sum(bad))
        for k in self.outputs:
            c = columns[k]
            if np.any(np.isfinite(c)):
                self.lo[k] = min(self.lo.get(k, np.inf), float(np.nanmin(c)))
                self.hi[k] = max(self.hi.get(k, -np.inf), float(np.nanmax(c)))
        for k in self.outputs:
            for f in self.grad_fields if k not in DIAGNOSTICS else ():
                c = np.abs(columns[grad_column(k, f)])
                key = grad_column(k, f)
                self.abs_sum[key] = self.abs_sum.get(key, 0.0) + float(np.nansum(c))
                self.count[key] = self.count.get(key, 0) + int(np.sum(~np.isnan(c)))

    def mean_abs(self, column: str) -> float:
        return self.abs_sum[column] / self.count[column] if self.count[column] else float("nan")


def sensitivity_ranking(result: Result, totals: Totals | None = None) -> dict[str, list[tuple[str, float]]]:
    """For each output, the numeric fields ordered by how far they move it over the grid: the mean over
    the points of |d(output)/d(field)| times the field's span (max - min of its axis; 1 for a
    single-value axis). Says which design change moves e.g. the split most."""
    totals = totals or Totals.of(result)
    spans = {a.name: (max(a.values) - min(a.values)) or 1.0 for a in result.axes if a.numeric}
    out = {}
    for k in result.outputs:
        if k in DIAGNOSTICS:
            continue
        scores = [(f, totals.mean_abs(grad_column(k, f)) * spans[f]) for f in result.grad_fields]
        out[k] = sorted(scores, key=lambda s: -s[1])
    return out


def failed_points(result: Result) -> int:
    """Design points with a non-finite output, or (steady sweeps) whose steady state did not converge."""
    return Totals.of(result).failed


def summary(result: Result, vehicle: str, drive: str, totals: Totals | None = None) -> dict:
    """The summary of a sweep (summary.json): grid, timing, devices, output ranges, failed points and,
    with sensitivities, the fields ranked by how far they move each output over the grid. totals: those
    of a streamed table (default: of result.columns)."""
    totals = totals or Totals.of(result)
    out = {"vehicle": vehicle, "kind": result.kind, "protocol": result.protocol, "drive": drive,
           "backend": result.backend, "points": result.n, "grid": {a.name: list(a.values) for a in result.axes},
           "outputs": list(result.outputs), "wall_s": result.wall_s, "points_per_s": result.n / result.wall_s,
           "s_per_point": result.wall_s / result.n, "devices": result.devices, "processes": result.processes,
           "chunk": result.chunk, "failed_points": totals.failed,
           "ranges": {k: [totals.lo[k], totals.hi[k]] for k in result.outputs if k in totals.lo}}
    if result.grad_fields:
        out["sensitivity"] = {k: [{"field": f, "mean_abs_derivative_times_span": v} for f, v in ranked]
                              for k, ranked in sensitivity_ranking(result, totals).items()}
    return out


def _csv_rows(columns: dict, start: int) -> str:
    """CSV rows of a block of the table whose first point is `start`: floats written exactly (shortest
    round-trip repr)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = list(columns.values())
    n = len(cols[0]) if cols else 0
    for i in range(n):
        w.writerow([start + i, *(c[i] if isinstance(c[i], str) else repr(float(c[i])) for c in cols)])
    return buf.getvalue()


def _arrow(columns: dict, start: int):
    import pyarrow as pa

    n = len(next(iter(columns.values())))
    cols = {"point": np.arange(start, start + n)}
    cols.update({k: (v.astype(str) if v.dtype == object else v) for k, v in columns.items()})
    return pa.table(cols)


def table_csv(result: Result) -> str:
    """The table as CSV: one row per design point, floats written exactly (shortest round-trip repr)."""
    return ",".join(["point", *result.columns]) + "\n" + _csv_rows(result.columns, 0)


def table_parquet(result: Result) -> bytes:
    """The table as Parquet bytes."""
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(_arrow(result.columns, 0), buf)
    return buf.getvalue()


class TableWriter:
    """table.csv and table.parquet in a folder, written block by block in table order (a block: the
    columns of consecutive points), each file under a temporary name until `close` renames it."""

    def __init__(self, folder):
        import pyarrow.parquet as pq

        self.folder, self.start, self.pq = Path(folder), 0, pq
        self.csv = open(self.folder / ".table.csv.tmp", "w", newline="")
        self.parquet = None

    def add(self, columns: dict) -> None:
        if self.parquet is None:
            self.csv.write(",".join(["point", *columns]) + "\n")
        self.csv.write(_csv_rows(columns, self.start))
        table = _arrow(columns, self.start)
        if self.parquet is None:
            self.parquet = self.pq.ParquetWriter(self.folder / ".table.parquet.tmp", table.schema)
        self.parquet.write_table(table)
        self.start += table.num_rows

    def close(self) -> list[str]:
        self.csv.close()
        self.parquet.close()
        for name in ("table.csv", "table.parquet"):
            os.replace(self.folder / f".{name}.tmp", self.folder / name)
        return ["table.csv", "table.parquet"]


def write(out, result: Result) -> list[str]:
    """Write result's table to the folder out: table.csv and table.parquet. Returns the file names."""
    Path(out).mkdir(parents=True, exist_ok=True)
    writer = TableWriter(out)
    writer.add(result.columns)
    return writer.close()


def read_table(folder, result: Result) -> Result:
    """result with its columns read from folder/table.parquet (a streamed sweep's table, for its figures)."""
    import pyarrow.parquet as pq

    table = pq.read_table(Path(folder) / "table.parquet")
    columns = {k: table.column(k).to_numpy(zero_copy_only=False) for k in table.column_names if k != "point"}
    return dataclasses.replace(result, columns=columns)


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
