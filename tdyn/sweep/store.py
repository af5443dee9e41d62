"""A streamed sweep's store in its working folder (docs/model.md section 7.1): one Parquet file per part
(tdyn.sweep.layout) under `parts/`, and `manifest.json`, which names the sweep (a fingerprint of
everything that sets its numbers) and its parts.

Every process writes the parts it evaluated, each atomically (a temporary name, then a rename), so a
part file that exists is whole; a resumed sweep keeps the parts of a manifest with its own fingerprint
and evaluates the rest. Once every part is written, process 0 assembles the table in table order,
block by block (a block of `chunk` consecutive points needs at most two parts of each group), into
table.csv and table.parquet, gathering the summary's totals on the way; memory stays flat in the number
of points. The parts are then removed and the manifest marked complete.
"""

from __future__ import annotations

import hashlib
import io
import shutil
from pathlib import Path

import jax
import numpy as np

from tdyn import files, reading
from tdyn.params import ParamError
from tdyn.sweep.layout import Layout
from tdyn.sweep.table import TableWriter, Totals

MANIFEST = "manifest.json"
PARTS = "parts"
FORMAT = "tdyn sweep parts 1"


def fingerprint(sweep) -> str:
    """A hash of everything that sets a sweep's numbers: the plan, the axes, the part size, every group's
    vehicle, the inputs' template, and the JAX version that compiles them."""
    h = hashlib.sha256(repr((sweep.plan, sweep.axes, sweep.layout, sweep.protocol, jax.__version__)).encode())
    for leaf in jax.tree.leaves((sweep.groups, sweep.template)):
        h.update(np.asarray(leaf).tobytes())
    h.update(repr(jax.tree.structure(sweep.groups)).encode())
    return h.hexdigest()[:16]


def part_path(folder: Path, part: int) -> Path:
    return Path(folder) / PARTS / f"part-{part:06d}.parquet"


def begin(folder: Path, sweep, resume: bool) -> None:
    """Process 0 at the start: with resume, check that a manifest left in the folder is this sweep's
    (ParamError, argument "resume", otherwise); write the manifest."""
    path = Path(folder) / MANIFEST
    key = fingerprint(sweep)
    if resume and path.is_file():
        saved = reading.read_json(path, "a sweep manifest written by tdyn sweep")
        if not isinstance(saved, dict) or saved.get("fingerprint") != key:
            raise ParamError(f"found {path} of a different sweep (vehicle, grid, outputs, chunk or JAX version "
                             "changed); start the sweep afresh (without --resume)", "resume")
    (Path(folder) / PARTS).mkdir(exist_ok=True)
    files.write_json(path, {"format": FORMAT, "fingerprint": key, "points": sweep.n, "chunk": sweep.chunk,
                            "parts": sweep.layout.parts, "groups": sweep.layout.groups, "complete": False})


def finished(folder: Path, layout: Layout) -> set[int]:
    """The parts already written in the folder."""
    return {p for p in range(layout.parts) if part_path(folder, p).is_file()}


def write_part(folder: Path, part: int, columns: dict) -> None:
    """One part's rows (point numbers, grid values, outputs, derivatives), atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(pa.table({k: (v.astype(str) if v.dtype == object else v) for k, v in columns.items()}), buf)
    files.atomic_write_bytes(part_path(folder, part), buf.getvalue())


def _read_part(folder: Path, part: int, rows: int) -> dict:
    import pyarrow.parquet as pq

    table = pq.read_table(part_path(folder, part))
    if table.num_rows != rows:
        raise RuntimeError(f"{part_path(folder, part)}: {table.num_rows} rows, expected {rows}")
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def _blocks(folder: Path, layout: Layout):
    """The table in blocks of `chunk` consecutive points, each {column: values [rows]} without the
    point column, read from the parts (those of the current block kept, the rest dropped)."""
    cache: dict = {}
    for start in range(0, layout.n, layout.chunk):
        points = np.arange(start, min(start + layout.chunk, layout.n))
        part, row = layout.locate(points)
        needed = np.unique(part)
        cache = {int(p): cache.get(int(p)) or _read_part(folder, int(p), layout.part_points(int(p)).size)
                 for p in needed}
        first = cache[int(needed[0])]
        block = {}
        for name in first:
            if name == "point":
                continue
            out = np.empty(points.size, dtype=first[name].dtype)
            for p in needed:
                sel = part == p
                out[sel] = cache[int(p)][name][row[sel]]
            block[name] = out
        yield block


def assemble(folder: Path, layout: Layout, totals: Totals) -> list[str]:
    """Process 0 at the end: table.csv and table.parquet from the parts, in table order, adding each
    block to totals; the parts removed and the manifest marked complete. Returns the file names."""
    writer = TableWriter(folder)
    for block in _blocks(folder, layout):
        totals.add(block)
        writer.add(block)
    made = writer.close()
    shutil.rmtree(Path(folder) / PARTS)
    path = Path(folder) / MANIFEST
    files.write_json(path, {**reading.read_json(path, "a sweep manifest written by tdyn sweep"), "complete": True})
    return made
