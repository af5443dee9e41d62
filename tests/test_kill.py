"""SIGKILL at random moments (docs/model.md section 8.2): `tdyn simulate`, `sweep` and `fit` run once to
the end (which warms the compile cache) and once more (which measures how long the job takes with the
cache warm, T), are then killed twice after delays drawn from a seeded RNG over [0.1 T, T], so that each
kill lands inside a job, and run once more: after every kill the --out folder is absent or whole, and
the last run leaves it whole with no temporaries beside it. While the first fit runs, a second fit into
the same folder is refused by the lock and writes nothing.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT
from tdyn import outputs

V = str(ROOT / "data" / "ewh35" / "vehicle.toml")
RNG = random.Random(16)
KILLS = 2


def _simulate_whole(out: Path) -> bool:
    with open(out / "timeseries.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    summary = json.loads((out / "summary.json").read_text())
    return (sorted(p.name for p in out.iterdir()) == ["summary.json", "timeseries.csv", "timeseries.png"]
            and len(rows) == 1 + 500 and float(rows[-1][1]) == pytest.approx(summary["front_axle_torque_Nm"]))


def _sweep_whole(out: Path) -> bool:
    with open(out / "table.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    return (len(rows) == 4 and json.loads((out / "summary.json").read_text())["points"] == 3
            and {"table.csv", "summary.json", "front_share.png"} <= {p.name for p in out.iterdir()})


def _fit_whole(out: Path) -> bool:
    fit = json.loads((out / "fit.json").read_text())
    with np.load(out / "traces.npz") as tr:
        complete = set(tr.files) >= {"measured", "model"}
    names = {"fit.json", "fitted_vehicle.toml", "traces.npz", "checkpoint.json", "measured_vs_model.png",
             "residuals.png", "cost.png", "correlation.png"}
    return complete and list(fit["parameters"]) == ["ground.K_m"] and {p.name for p in out.iterdir()} == names


JOBS = {
    "simulate": (["simulate", V, "--drive", "speed", "--duration-s", "1"], _simulate_whole),
    "sweep": (["sweep", V, "--steady", "--drive", "speed", "--grid", "body.cog_x_m=1.2:1.8:3"], _sweep_whole),
    "fit": (["fit", str(ROOT / "data" / "paper2019"), "--free", "ground.K_m", "--max-iterations", "2"], _fit_whole),
}


def _start(argv, out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tdyn", *argv, "--out", str(out)], cwd=out.parent,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(ROOT)})


def _finish(proc: subprocess.Popen) -> None:
    _, err = proc.communicate(timeout=600)
    assert proc.returncode in (0, 1), err.decode()


def _while_locked(out: Path, proc: subprocess.Popen) -> None:
    """Once the job holds the lock: a second fit into the same folder (another free set) is refused in
    one line and writes nothing."""
    from tdyn import cli

    while outputs.lock_holder(out) is None and proc.poll() is None:
        time.sleep(0.02)
    before = sorted(p.name for p in out.parent.iterdir())
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = cli.main(["fit", str(ROOT / "data" / "paper2019"), "--free", "ground.f_r", "--out", str(out)])
    assert proc.poll() is None, "the first fit ended before the second started: no overlap to test"
    lines = err.getvalue().splitlines()
    assert rc == 2 and len(lines) == 1 and f"another tdyn job (pid {proc.pid})" in lines[0], err.getvalue()
    assert sorted(p.name for p in out.parent.iterdir()) == before


@pytest.mark.parametrize("name", list(JOBS))
def test_a_killed_job_leaves_its_folder_whole_or_absent(name, tmp_path):
    argv, whole = JOBS[name]
    out = tmp_path / "out"
    proc = _start(argv, out)
    if name == "fit":
        _while_locked(out, proc)
    _finish(proc)
    assert whole(out)
    t0 = time.perf_counter()
    _finish(_start(argv, out))
    T = time.perf_counter() - t0
    assert whole(out)
    for i, delay in enumerate(RNG.uniform(0.1 * T, T) for _ in range(KILLS)):
        if i % 2 == 0:  # a job into a new folder, then one replacing a whole folder
            shutil.rmtree(out, ignore_errors=True)
        proc = _start(argv, out)
        time.sleep(delay)
        proc.kill()
        proc.wait()
        assert not out.exists() or whole(out), f"killed after {delay:.2f} s of {T:.2f} s"
    _finish(_start(argv, out))
    assert whole(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporaries, no lock
