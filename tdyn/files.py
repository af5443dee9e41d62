"""Output files: atomic writes, time-series CSV and summary JSON with units in the column names.

Every file is written to a temporary name in its folder and renamed into place, so a reader (or a
killed job) never sees half a file.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from tdyn.loads import WHEELS


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def write_json(path: str | Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def wheel_column(name: str, wheel: str) -> str:
    """'wheel_torque_Nm', 'FL' -> 'wheel_torque_FL_Nm': the wheel goes before the unit suffix."""
    units = ("_Nm", "_N", "_rad_s", "_m", "_mps")
    for u in units:
        if name.endswith(u):
            return f"{name[: -len(u)]}_{wheel}{u}"
    return f"{name}_{wheel}"


def flatten_outputs(outputs: dict) -> dict[str, np.ndarray]:
    """One column per channel: per-wheel outputs [..., 4] become four columns named by wheel."""
    cols: dict[str, np.ndarray] = {}
    for name, v in outputs.items():
        v = np.asarray(v)
        if v.ndim >= 1 and v.shape[-1] == 4 and name.startswith(("wheel_", "rolling_")):
            for i, w in enumerate(WHEELS):
                cols[wheel_column(name, w)] = v[..., i]
        else:
            cols[name] = v
    return cols


FIRST_COLUMNS = ("front_axle_torque_Nm", "rear_axle_torque_Nm", "vehicle_speed_mps", "x_m", "y_m", "heading_rad")


def write_timeseries_csv(path: str | Path, time_s: np.ndarray, outputs: dict) -> None:
    """One row per time step; the measured channel and the speed come first, then the rest by name."""
    flat = flatten_outputs(outputs)
    first = [k for k in FIRST_COLUMNS if k in flat]
    cols = {"time_s": np.asarray(time_s), **{k: flat[k] for k in first},
            **{k: v for k, v in flat.items() if k not in first}}
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(cols)
    data = np.stack([np.asarray(c, dtype=float) for c in cols.values()], axis=1)
    for row in data:
        writer.writerow([f"{x:.9g}" for x in row])
    atomic_write_text(path, buf.getvalue())


def summary_values(values: dict) -> dict:
    """Scalars as floats and per-wheel values as {FL: ..., FR: ..., RL: ..., RR: ...}; the measured
    channel and the speed first."""
    out = {}
    order = [k for k in FIRST_COLUMNS if k in values] + sorted(k for k in values if k not in FIRST_COLUMNS)
    for name in order:
        v = values[name]
        v = np.asarray(v)
        if v.ndim == 1 and v.shape[0] == 4:
            out[name] = {w: float(x) for w, x in zip(WHEELS, v)}
        elif v.ndim == 0:
            out[name] = float(v)
    return out
