"""The two jobs of the performance issue from the command line, cold and warm (docs/model.md section 5).

    python benchmarks/commands.py [--jobs fit,sweep] [--repeats 2] [--json PATH]

- fit: `tdyn fit data/ewh35/campaign` (the README's main job; targets 15 s cold, 6 s warm);
- sweep: `tdyn sweep data/ewh35/vehicle.toml --steady --grid body.cog_x_m=0.84:1.96:100 --grid
  ground.K_m=0.008:0.03:100` (10^4 steady points, the file's hydrostatic drive; target 8 s).

Each job runs in its own subprocess with HOME set to a fresh folder, so its caches
(`~/.cache/tdyn/jax`, the compiled programs; `~/.cache/tdyn/programs`, the traced ones and the
sweep's compiled per-device program) start empty: once cold, then --repeats times each, alternating,
"warm" (both caches as the runs before left them) and the baseline "compile cache only" (the
programs folder deleted first: each process traces its programs again, as tdyn did before it kept
them, tdyn/programs.py; the first such sweep also compiles for its second device, whose program the
cold run moved there instead of compiling it). The fit then runs "another campaign" --repeats
times: the shipped campaign with the last 40 k samples (0.4 k s) of every run cut, k = 1, 2, ...,
each new to the caches, of a similar size: its grid falls in the shipped campaign's shape bucket
(docs/model.md section 6.2), so it runs the programs the runs before compiled. Wall time is the
whole process, imports included; "in the job" is the time the job prints ("done in"). The ratio is the median
baseline over the median warm time, from the same run. Timings are wall clock on a machine that may
be shared: the load average is printed before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import ROOT, cpu_name, git_revision

JOBS = {
    "fit": (["fit", "data/ewh35/campaign"], {"cold": 15.0, "warm": 6.0}),
    "sweep": (["sweep", "data/ewh35/vehicle.toml", "--steady", "--grid", "body.cog_x_m=0.84:1.96:100",
               "--grid", "ground.K_m=0.008:0.03:100"], {"cold": 8.0, "warm": 8.0}),
}


def run(args: list[str], home: Path, out: Path) -> dict:
    """One job in a fresh process: wall time [s] and the time it printed ("done in"), if any."""
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "tdyn", *args, "--out", str(out)], cwd=ROOT, capture_output=True,
                          text=True, env={**os.environ, "HOME": str(home)}, check=False)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"tdyn {' '.join(args)} exited {done.returncode}:\n{done.stderr[-2000:]}")
    inside = re.search(r"done in ([0-9.]+) s", done.stdout + done.stderr)
    return {"wall_s": wall, "job_s": float(inside.group(1)) if inside else None}


CAMPAIGN = ROOT / "data" / "ewh35" / "campaign"
CUT_SAMPLES = 40  # per repeat, from the end of every run of "another campaign"


def another_campaign(scratch: Path, cut: int) -> Path:
    """The shipped campaign with the last `cut` samples of every run's log dropped, beside a copy of
    its vehicle file (the dataset names it as ../vehicle.toml)."""
    folder = scratch / f"cut-{cut}" / CAMPAIGN.name
    shutil.copytree(CAMPAIGN, folder)
    shutil.copy(CAMPAIGN.parent / "vehicle.toml", folder.parent / "vehicle.toml")
    for log in folder.glob("*.csv"):
        lines = log.read_text().splitlines()
        log.write_text("\n".join(lines[:-cut]) + "\n")
    return folder


def measure(name: str, repeats: int, scratch: Path) -> list[dict]:
    args, _ = JOBS[name]
    home, out = scratch / f"home-{name}", scratch / f"out-{name}"
    home.mkdir()
    rows = [{"job": name, "condition": "cold", **run(args, home, out)}]
    for _ in range(repeats):
        rows.append({"job": name, "condition": "warm", **run(args, home, out)})
        shutil.rmtree(home / ".cache" / "tdyn" / "programs", ignore_errors=True)
        rows.append({"job": name, "condition": "compile cache only", **run(args, home, out)})
    if name == "fit":
        for k in range(1, repeats + 1):
            folder = another_campaign(scratch, CUT_SAMPLES * k)
            rows.append({"job": name, "condition": "another campaign",
                         **run(["fit", str(folder), *args[2:]], home, out)})
    return rows


def report(rows: list[dict]) -> str:
    lines = []
    for name in dict.fromkeys(r["job"] for r in rows):
        lines += ["| job | condition | runs | wall [s] | in the job [s] | target [s] |", "|---|---|---:|---|---|---:|"]
        walls = {}
        for cond in ("cold", "warm", "compile cache only", "another campaign"):
            got = [r for r in rows if r["job"] == name and r["condition"] == cond]
            if not got:
                continue
            walls[cond] = [r["wall_s"] for r in got]
            jobs = ", ".join(f"{r['job_s']:.1f}" for r in got if r["job_s"] is not None) or "-"
            target = JOBS[name][1].get(cond)
            lines.append(f"| {name} | {cond} | {len(got)} | {', '.join(f'{w:.1f}' for w in walls[cond])} | {jobs} "
                         f"| {target if target else '-'} |")
        warm, base = statistics.median(walls["warm"]), statistics.median(walls["compile cache only"])
        lines.append(f"\n{name}: warm {warm:.1f} s against {base:.1f} s with the compile cache only "
                     f"(median wall): **{base / warm:.2f}x**\n")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", default="fit,sweep", help="comma-separated, of: " + ", ".join(JOBS))
    ap.add_argument("--repeats", type=int, default=2, help="warm and baseline runs each (default 2)")
    ap.add_argument("--json", type=Path, help="write the rows here")
    a = ap.parse_args()
    names = [n for n in a.jobs.split(",") if n]
    unknown = [n for n in names if n not in JOBS]
    if unknown or a.repeats < 1:
        ap.error(f"--jobs: unknown {unknown}" if unknown else "--repeats must be at least 1")
    print(f"### The command line, cold and warm (benchmarks/commands.py)\n\n- tdyn {git_revision()}; {cpu_name()}; "
          f"os.cpu_count() = {os.cpu_count()}; load {os.getloadavg()[0]:.1f} at the start\n")
    with tempfile.TemporaryDirectory(prefix="tdyn-commands-") as tmp:
        rows = [r for n in names for r in measure(n, a.repeats, Path(tmp))]
    print(report(rows))
    print(f"load {os.getloadavg()[0]:.1f} at the end")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
