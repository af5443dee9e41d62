"""Scale-out of design sweeps (docs/model.md section 7.1, issue 19): memory flat in the number of points,
and points/s against the number of processes of a `jax.distributed` job on this machine.

    python benchmarks/distributed.py [--points 100000,1000000] [--scaling-points 200000]
                                     [--processes 1,2] [--repeat 2] [--quick] [--json FILE]

- memory: `tdyn sweep --steady --drive speed` over body.cog_x_m x ground.K_m (1000 K values, the
  cog axis as long as the count asks) streamed into its folder, one run per point count, each in its
  own process on every CPU device; its peak RSS (wait4) and the time per point. The sweep keeps one
  part per device in memory and assembles table.csv and table.parquet block by block, so the peak
  should not grow with the points: the report gives the ratio of the largest to the smallest run.
- scaling: the --scaling-points sweep by 1 process on one device, then by P local processes of one
  job (one CPU device each, `--distributed` with a localhost coordinator) for each P of --processes,
  and by one process on P devices (the local sharding) beside it; points/s from launch to exit of the
  job (the shortest of --repeat runs), and the speed-up against one process.
Every measured run finds its program in the compile cache (a one-part warm-up sweep compiles it
first), so the figures are evaluation, table and start-up, without the compile's time and memory.

Timings are wall clock on a machine that may be shared: the report gives the load average before and
after. Prints a markdown report; --json writes the rows.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import cpu_name, git_revision

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "data" / "ewh35" / "vehicle.toml"
K_VALUES = 1000
CHUNK = 2048


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", default="100000,1000000", help="point counts of the memory runs (default 1e5,1e6)")
    ap.add_argument("--scaling-points", type=int, default=200_000, help="points of the scaling runs (default 2e5)")
    ap.add_argument("--processes", default="1,2", help="process counts of the scaling runs (default 1,2)")
    ap.add_argument("--repeat", type=int, default=2, help="scaling runs per job, the shortest reported (default 2)")
    ap.add_argument("--quick", action="store_true", help="a smoke run: 1e4 and 1e5 points, 2e4 for the scaling")
    ap.add_argument("--json", help="also write the rows to this file")
    args = ap.parse_args(argv)
    if args.quick:
        args.points, args.scaling_points = "10000,100000", 20_000
    args.points = [int(float(v)) for v in args.points.split(",")]
    args.processes = [int(v) for v in args.processes.split(",")]
    return args


def grid(points: int) -> list[str]:
    """A steady grid of about `points` points: body.cog_x_m x K_VALUES values of ground.K_m."""
    n_x = max(1, points // K_VALUES)
    return ["--steady", "--drive", "speed", "--chunk", str(CHUNK), "--grid", f"body.cog_x_m=0.84:1.96:{n_x}",
            "--grid", f"ground.K_m=0.008:0.03:{K_VALUES}" if n_x > 1 else f"ground.K_m=0.008:0.03:{points}"]


def command(points: int, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "tdyn", "sweep", str(VEHICLE), *grid(points), *extra, "--out", str(out)]


def launch(argv: list[str], devices: int | None) -> subprocess.Popen:
    env = dict(os.environ)
    if devices is not None:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    return subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def wait(proc: subprocess.Popen) -> int:
    """Wait for proc; its peak RSS [bytes]. SystemExit with its stderr when it failed."""
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(proc.args)} failed ({proc.returncode}):\n{err[-3000:]}")
    return usage.ru_maxrss * 1024


def warm(scratch: Path, devices: int | None) -> None:
    """Compile the sweep's program into the compile cache (a sweep over the same two axes as the
    measured runs, of more than one part, so the same fields and part shape: the same program), so
    the measured runs load it: the compile's own peak memory and time stay out of the figures."""
    wait(launch(command(3 * K_VALUES, scratch / "warm"), devices))
    shutil.rmtree(scratch / "warm")


def memory_runs(points: list[int], scratch: Path) -> list[dict]:
    warm(scratch, None)
    rows = []
    for n in points:
        out = scratch / f"memory{n}"
        t0 = time.perf_counter()
        rss = wait(launch(command(n, out), None))
        wall = time.perf_counter() - t0
        summary = json.loads((out / "summary.json").read_text())
        rows.append({"points": summary["points"], "peak_rss_MiB": rss / 2**20, "wall_s": wall,
                     "sweep_s": summary["wall_s"], "us_per_point": 1e6 * summary["wall_s"] / summary["points"],
                     "devices": summary["devices"], "table_MiB": (out / "table.csv").stat().st_size / 2**20})
        shutil.rmtree(out)
    return rows


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def job(points: int, out: Path, processes: int, devices_each: int, repeat: int) -> float:
    """Wall seconds of one sweep job, `processes` local processes of devices_each CPU devices: the
    shortest of `repeat` runs (the machine may be shared)."""
    return min(_job(points, out, processes, devices_each) for _ in range(repeat))


def _job(points: int, out: Path, processes: int, devices_each: int) -> float:
    t0 = time.perf_counter()
    if processes == 1:
        wait(launch(command(points, out), devices_each))
    else:
        port = free_port()
        procs = [launch(command(points, out, "--distributed", "--coordinator", f"localhost:{port}", "--num-processes",
                                str(processes), "--process-id", str(i)), devices_each) for i in range(processes)]
        for p in procs:
            wait(p)
    wall = time.perf_counter() - t0
    shutil.rmtree(out)
    return wall


def scaling_runs(points: int, processes: list[int], scratch: Path, repeat: int) -> list[dict]:
    warm(scratch, 1)
    base = job(points, scratch / "base", 1, 1, repeat)
    rows = [{"job": "1 process, 1 device", "processes": 1, "devices": 1, "wall_s": base, "points_per_s": points / base,
             "speedup": 1.0}]
    for P in (p for p in processes if p > 1):
        for label, procs, each in ((f"{P} processes, 1 device each", P, 1), (f"1 process, {P} devices", 1, P)):
            wall = job(points, scratch / f"p{procs}d{each}", procs, each, repeat)
            rows.append({"job": label, "processes": procs, "devices": procs * each, "wall_s": wall,
                         "points_per_s": points / wall, "speedup": base / wall})
    return rows


def report(memory: list[dict], scaling: list[dict], scaling_points: int, meta: dict) -> str:
    lines = [f"# tdyn sweeps across processes ({meta['date']}, {meta['cpu']}, {meta['cpus']} CPUs, tdyn {meta['tdyn']})",
             "", f"load average {meta['load_before']:.2f} before, {meta['load_after']:.2f} after", "",
             "Memory (steady speed-drive sweeps streamed to Parquet parts, every CPU device of one process):", "",
             "| points | peak RSS [MiB] | sweep [s] | us per point | wall [s] | table.csv [MiB] |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['points']:.3g} | {r['peak_rss_MiB']:.0f} | {r['sweep_s']:.1f} | {r['us_per_point']:.0f} | "
              f"{r['wall_s']:.1f} | {r['table_MiB']:.1f} |" for r in memory]
    ratio = memory[-1]["peak_rss_MiB"] / memory[0]["peak_rss_MiB"]
    lines += ["", f"peak RSS at {memory[-1]['points']:.3g} points / at {memory[0]['points']:.3g}: **{ratio:.3f}** "
              f"({'within' if abs(ratio - 1) <= 0.10 else 'NOT within'} 10 %)", "",
              f"Scaling ({scaling_points:.3g} steady points, launch to exit, compile cached, the shortest of "
              f"{meta['repeat']} runs):", "",
              "| job | devices | wall [s] | points/s | speed-up |", "|---|---|---|---|---|"]
    lines += [f"| {r['job']} | {r['devices']} | {r['wall_s']:.1f} | {r['points_per_s']:.3g} | {r['speedup']:.2f}x |"
              for r in scaling]
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    meta = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "cpu": cpu_name(),
            "cpus": os.cpu_count(), "tdyn": git_revision(), "load_before": os.getloadavg()[0], "repeat": args.repeat}
    with tempfile.TemporaryDirectory(prefix="tdyn-distributed-") as tmp:
        memory = memory_runs(args.points, Path(tmp))
        scaling = scaling_runs(args.scaling_points, args.processes, Path(tmp), args.repeat)
    meta["load_after"] = os.getloadavg()[0]
    print(report(memory, scaling, args.scaling_points, meta))
    if args.json:
        Path(args.json).write_text(json.dumps({"meta": meta, "memory": memory, "scaling": scaling}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
