"""Scale-out (docs/model.md section 7.1): the layout of a grid into parts, a sweep over two processes of a
`jax.distributed` job on localhost (CPU, gloo collectives) against one process, bit for bit; a sweep
killed mid-way and resumed from its parts; a lost process ending the job with one line, the rest
resumed by one process.

Few compiles: every sweep is the same straight-rollout grid (cheap to compile) on one device per
process, so after the first compile the processes load the program from the compile cache; the
one-process and two-process runs start at once and are collected by the tests that need them.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import VEHICLE

from tdyn import sweep

# Straight rollouts from rest, 12 x 20 = 240 points in 30 parts of 8: long enough to kill mid-way.
GRID = ["--drive", "speed", "--duration-s", "6", "--chunk", "8", "--grid", "body.cog_y_m=-0.3:0.3:12",
        "--grid", "body.cog_x_m=1.3:1.6:20"]
PARTS = 30
TIMEOUT_S = 600
ENV = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=1"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def start(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tdyn", "sweep", str(VEHICLE), *GRID, *extra, "--out", str(out)],
                            env=ENV, cwd=out.parent, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def start_pair(out: Path, *extra: str, heartbeat_s: int = 30) -> list[subprocess.Popen]:
    port = free_port()
    return [start(out, "--distributed", "--coordinator", f"localhost:{port}", "--num-processes", "2",
                  "--process-id", str(i), "--heartbeat-s", str(heartbeat_s), *extra) for i in range(2)]


def finish(proc: subprocess.Popen) -> tuple[int, str, str]:
    try:
        stdout, stderr = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
    return proc.returncode, stdout, stderr


def parts(out: Path) -> list[Path]:
    return sorted((out.parent / f".{out.name}.partial" / "parts").glob("part-*.parquet"))


def wait_for(predicate, procs, timeout_s: float = TIMEOUT_S) -> None:
    t0 = time.monotonic()
    while not predicate():
        assert all(p.poll() is None for p in procs), "the sweep ended before it could be killed"
        assert time.monotonic() - t0 < timeout_s, "timed out"
        time.sleep(0.02)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The grid in one process and in two processes of one job, started at once."""
    base = tmp_path_factory.mktemp("distributed")
    procs = {"one": [start(base / "one")], "two": start_pair(base / "two")}
    yield base, procs
    for group in procs.values():
        for p in group:
            if p.poll() is None:
                p.kill()


@pytest.fixture(scope="module")
def reference(runs):
    base, procs = runs
    rc, stdout, stderr = finish(procs["one"][0])
    assert rc == 0, stderr
    return base / "one"


# --- the layout (no compile) ---------------------------------------------------------------------------


@pytest.mark.parametrize("shape, static, chunk", [((5, 2, 3), (1,), 8), ((4, 3), (), 8), ((3, 2, 2), (0, 2), 16),
                                                  ((7,), (0,), 8), ((), (), 8)])
def test_parts_cover_the_grid_once_and_locate_inverts_them(shape, static, chunk):
    layout = sweep.Layout(shape, static, chunk)
    seen = np.concatenate([layout.part_points(p) for p in range(layout.parts)])
    assert np.array_equal(np.sort(seen), np.arange(layout.n))
    for p in range(layout.parts):
        pts = layout.part_points(p)
        part, row = layout.locate(pts)
        assert np.all(part == p) and np.array_equal(row, np.arange(pts.size)) and pts.size <= chunk


# --- one process against two -----------------------------------------------------------------------------


def test_two_processes_give_the_one_process_table_bit_for_bit(runs, reference):
    base, procs = runs
    results = [finish(p) for p in procs["two"]]
    assert [r[0] for r in results] == [0, 0], [r[2][-2000:] for r in results]
    two = base / "two"
    assert (two / "table.csv").read_bytes() == (reference / "table.csv").read_bytes()
    assert (two / "table.parquet").is_file() and not (two / "parts").exists()
    summary = json.loads((two / "summary.json").read_text())
    assert (summary["processes"], summary["devices"], summary["points"]) == (2, 2, 240)
    assert json.loads((two / "manifest.json").read_text())["complete"] is True
    assert "of 2 process(es)" in results[0][1] and "us per point" in results[0][1]


# --- kill and resume (a foreign manifest's refusal: tests/bad_inputs.py) ----------------------------------------------------------------


def test_a_killed_sweep_resumes_from_its_parts_to_the_same_table(reference, tmp_path):
    out = tmp_path / "killed"
    proc = start(out)
    wait_for(lambda: len(parts(out)) >= 3, [proc])
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    left = len(parts(out))
    assert 3 <= left < PARTS
    rc, stdout, stderr = finish(start(out, "--resume"))
    assert rc == 0, stderr
    assert (out / "table.csv").read_bytes() == (reference / "table.csv").read_bytes()


def test_a_lost_process_ends_the_job_with_one_line_and_the_rest_resumes(reference, tmp_path):
    """Process 1 killed once it has written a part: process 0 stops at the next barrier with one line
    (exit status 4) and keeps the parts; one process resumes the job to the same table."""
    out = tmp_path / "lost"
    pair = start_pair(out)
    odd = lambda: any(int(p.stem.split("-")[1]) % 2 for p in parts(out))  # process 1 owns the odd parts
    wait_for(odd, pair)
    pair[1].send_signal(signal.SIGKILL)
    rc, stdout, stderr = finish(pair[0])
    lines = [line for line in stderr.splitlines() if line.startswith("tdyn: error:")]
    assert rc == 4, stderr[-2000:]
    assert len(lines) == 1 and "another process stopped" in lines[0] and "--resume" in lines[0], stderr[-2000:]
    assert 0 < len(parts(out)) < PARTS
    rc, stdout, stderr = finish(start(out, "--resume"))
    assert rc == 0, stderr
    assert (out / "table.csv").read_bytes() == (reference / "table.csv").read_bytes()
