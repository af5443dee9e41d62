"""Every benchmark in one run, written into benchmarks/RESULTS.md under this machine's heading.

    python benchmarks/run_all.py [--quick] [--only rollout,fit,jacobian,sweep,mjx,memory,distributed,design,commands]
                                 [--label NAME]
                                 [--results benchmarks/RESULTS.md] [--timeout-s 1800] [--pin-cores N]
                                 [--args NAME="ARGS"]...

Each benchmark script runs in its own process (its own compiles, JAX configuration and device
count) with the arguments below, and its markdown report goes into RESULTS.md verbatim, beside the
command that made it, its wall time and its exit status. RESULTS.md keeps one section per machine
label (default: "cpu" or "gpu", from JAX's default backend, and the device's name), so the CPU and
the GPU figures come from this same script and sit side by side; running it again on a machine
replaces that machine's section only. A benchmark that fails or times out is recorded as such (the
end of its error output), and the rest still run. The file is written atomically after every
benchmark, so an interrupted run keeps what it measured.

--pin-cores N (CPU figures on a bigger machine): every benchmark process is pinned to its own N
cores (sched_setaffinity, and N host devices for JAX) and the benchmarks run side by side, as many
at once as the machine has N-core groups; each then measures an N-core CPU as if alone (memory
bandwidth is still shared). The label says so.

| name | script and arguments (--quick) | what it compares |
|---|---|---|
| rollout | rollout.py (--quick) | scenario-steps/s at batch 1/64/1024 against SciPy solve_ivp BDF and diffrax Kvaerno3 |
| fit | fit.py --no-jacobian (--quick) | the calibration against scipy and mujoco least_squares, same cost |
| jacobian | fit.py --no-fit --reverse-timeout-s 120 (--quick) | one Jacobian: forward mode, finite differences, reverse |
| sweep | sweep.py (--quick) | steady and rollout sweep throughput, memory flat as the grid grows |
| mjx | mjx.py (--quick) | MJX steps/s at batch 1/64/1024 beside the planar model |
| memory | memory.py (--quick) | gradient memory against horizon and batch: reverse, checkpointed, forward |
| distributed | distributed.py (--quick) | sweep memory at 1e5 and 1e6 points; points/s of 1 and 2 local processes |
| design | design.py (--quick) | tdyn design: 1000 candidates ranked, compile included |

On a GPU the sweep runs with --points 100000 (10^5 scenarios) unless --quick. --args NAME="ARGS"
appends arguments to one benchmark's command (e.g. --args mjx="--duration-s 1"); RESULTS.md shows
the command as run.
"""

from __future__ import annotations

import argparse
import datetime
import os
import re
import shlex
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from machine import cpu_name, git_revision  # noqa: E402
from tdyn import files  # noqa: E402

BENCHMARKS = ("rollout", "fit", "jacobian", "sweep", "mjx", "memory", "distributed", "design", "commands")
SECTION = re.compile(r"^<!-- machine: (.+?) -->$", re.M)


def device() -> tuple[str, str]:
    """(platform, device name) of JAX's default backend, asked in a subprocess so that this
    process does not fix the device count that the benchmarks set for themselves."""
    code = "import jax; d = jax.devices()[0]; print(d.platform); print(getattr(d, 'device_kind', '') or '')"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    lines = done.stdout.strip().splitlines() or ["cpu", ""]
    platform = lines[0]
    name = lines[1] if platform != "cpu" and len(lines) > 1 else cpu_name()
    return platform, name


def commands(quick: bool, platform: str) -> dict[str, list[str]]:
    q = ["--quick"] if quick else []
    sweep = q if quick or platform == "cpu" else ["--points", "100000"]
    return {"rollout": ["rollout.py", *q], "fit": ["fit.py", "--no-jacobian", *q],
            "jacobian": ["fit.py", "--no-fit", "--reverse-timeout-s", "120", *q], "sweep": ["sweep.py", *sweep],
            "mjx": ["mjx.py", *q], "memory": ["memory.py", *q], "distributed": ["distributed.py", *q],
            "design": ["design.py", *q], "commands": ["commands.py", *(["--repeats", "1"] if quick else [])]}


def run_one(argv: list[str], timeout_s: float, cores: list[int] | None = None) -> tuple[str, float, str]:
    """(markdown, wall seconds, status) of one benchmark script, on its own cores if given."""
    t0 = time.perf_counter()
    env = dict(os.environ)
    if cores:
        flags = re.sub(r"--xla_force_host_platform_device_count=\d+", "", env.get("XLA_FLAGS", ""))
        env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={len(cores)}".strip()
    try:
        done = subprocess.run([sys.executable, str(HERE / argv[0]), *argv[1:]], capture_output=True, text=True,
                              timeout=timeout_s, cwd=HERE.parent, env=env, check=False,
                              preexec_fn=(lambda: os.sched_setaffinity(0, cores)) if cores else None)
    except subprocess.TimeoutExpired as e:
        out = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        return out, time.perf_counter() - t0, f"timed out after {timeout_s:.0f} s"
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        tail = "\n".join(done.stderr.strip().splitlines()[-15:])
        return done.stdout + f"\n```\n{tail}\n```\n", wall, f"failed (exit {done.returncode})"
    return done.stdout, wall, "ok"


def demote(markdown: str) -> str:
    """Headings of a benchmark's report two levels down, under the machine and benchmark headings."""
    return re.sub(r"^(#+) ", lambda m: "#" * min(len(m.group(1)) + 2, 6) + " ", markdown, flags=re.M)


def merge(existing: str, label: str, section: str) -> str:
    """RESULTS.md with the section of `label` replaced (or added), the others kept in order."""
    parts = SECTION.split(existing)
    head, sections = parts[0], dict(zip(parts[1::2], parts[2::2]))
    sections[label] = "\n" + section
    if not head.strip():
        head = ("# Benchmark results\n\nWritten by `python benchmarks/run_all.py` (see its docstring); one section per "
                "machine, each benchmark's own report under it. Ratios compare figures measured in the same run.\n\n")
    return head + "".join(f"<!-- machine: {k} -->{v.rstrip()}\n\n" for k, v in sections.items())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="every benchmark's --quick (a smoke run)")
    ap.add_argument("--only", help=f"comma-separated subset of {','.join(BENCHMARKS)}")
    ap.add_argument("--label", help="the machine's section label (default: platform and device name)")
    ap.add_argument("--results", type=Path, default=HERE / "RESULTS.md")
    ap.add_argument("--timeout-s", type=float, default=1800.0, help="per benchmark")
    ap.add_argument("--args", action="append", default=[], metavar='NAME="ARGS"',
                    help="extra arguments for one benchmark's script (repeatable)")
    ap.add_argument("--pin-cores", type=int, metavar="N",
                    help="run the benchmarks side by side, each pinned to its own N cores (CPU figures)")
    args = ap.parse_args(argv)
    names = args.only.split(",") if args.only else list(BENCHMARKS)
    unknown = sorted(set(names) - set(BENCHMARKS))
    if unknown:
        ap.error(f"--only: unknown benchmark(s) {', '.join(unknown)}; choose from {', '.join(BENCHMARKS)}")
    platform, name = device()
    label = args.label or f"{platform}: {name}" + (f", {args.pin_cores} cores pinned" if args.pin_cores else "")
    cmds = commands(args.quick, platform)
    for item in args.args:
        bench, _, extra = item.partition("=")
        if bench not in cmds:
            ap.error(f"--args {item}: unknown benchmark {bench!r}; choose from {', '.join(BENCHMARKS)}")
        cmds[bench] = cmds[bench] + shlex.split(extra)
    head = [f"## {label}\n", f"{datetime.date.today()}, tdyn {git_revision()}, Python {sys.version.split()[0]}, "
            f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f} at the start" + (" (--quick)" if args.quick else "")
            + "\n"]
    done: dict[str, str] = {}

    def record(bench: str, result: tuple[str, float, str]) -> None:
        markdown, wall, status = result
        print(f"[{bench}] {status}, {wall:.0f} s", file=sys.stderr, flush=True)
        done[bench] = (f"### {bench}\n\n`python benchmarks/{' '.join(cmds[bench])}`: {status}, {wall:.0f} s wall\n\n"
                       f"{demote(markdown).strip()}\n")
        existing = args.results.read_text() if args.results.is_file() else ""
        section = "\n".join(head + [done[b] for b in names if b in done])
        files.atomic_write_text(args.results, merge(existing, label, section))

    for bench in names:
        print(f"[{bench}] python benchmarks/{' '.join(cmds[bench])}", file=sys.stderr, flush=True)
    if args.pin_cores:
        available = sorted(os.sched_getaffinity(0))
        groups = [available[i:i + args.pin_cores] for i in range(0, len(available) - args.pin_cores + 1, args.pin_cores)]
        if not groups:
            ap.error(f"--pin-cores {args.pin_cores}: this process may use only {len(available)} cores")
        free = list(groups)
        lock = threading.Lock()

        def pinned(bench):
            with lock:
                cores = free.pop()
            try:
                return bench, run_one(cmds[bench], args.timeout_s, cores)
            finally:
                with lock:
                    free.append(cores)

        with ThreadPoolExecutor(max_workers=len(groups)) as pool:
            for bench, result in pool.map(pinned, names):
                record(bench, result)
    else:
        for bench in names:
            record(bench, run_one(cmds[bench], args.timeout_s))
    print(args.results)


if __name__ == "__main__":
    main()
