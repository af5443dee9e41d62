"""Coverage of tdyn fit's 95% intervals on noisy synthetic campaigns (docs/model.md section 6, issue acceptance).

    python benchmarks/coverage.py [--seeds 20] [--jobs N] [--quick] [--vehicle V --truth T --noise N]

For each seed s = 1..--seeds: `identify.synthesize` writes the seed study's test programme (the
shipped campaign's: data/ewh35/vehicle.toml, data/ewh35/campaign/truth.toml and noise.toml by
default) with that seed's noise draw into a temporary folder, and `identify.fit` fits it with the
default free set from the vehicle file's values. For every free parameter the script counts the
seeds whose 95% interval holds the truth (the aim: at least 17 of 20, i.e. the nominal 95% within
binomial spread), and prints the mean error in standard errors and the spread of the estimates
against the mean reported standard error (a ratio near 1 means the standard errors are honest).

Seeds run in --jobs worker processes (default: CPU count / 2), each exposing 2 CPU cores as JAX
devices; each worker compiles once and fits its seeds in turn. --quick: a short programme (straight,
block rear, FWS 6.6 m, 4WS 4.7 m; 50 Hz) with three free parameters (the truth file's values of
those three, the rest at the vehicle file's) and 4 seeds.
"""

from __future__ import annotations

import argparse
import datetime
import multiprocessing as mp
import os
import platform
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
QUICK = {"idle_s": 0.5, "ramp_s": 1.5, "straight_s": 0.5, "steer_ramp_s": 1.0, "circle_s": 2.0, "stop_s": 1.0}


def _setup():
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count=2".strip()
    import jax

    jax.config.update("jax_enable_x64", True)


def _worker(job):
    seeds, args = job
    _setup()
    from tdyn.identify import FitConfig, fit, synth

    programme, free, rate = synth.PROGRAMME, None, synth.RATE_HZ
    if args["quick"]:
        free, rate = ("ground.K_m", "ground.f_r", "body.cog_x_m"), 50.0
        programme = [{**p, **QUICK} for p in synth.PROGRAMME if p["id"] in ("straight", "block-rear", "fws-6.6m", "4ws-4.7m")]
    noise = synth.read_noise(args["noise"])
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        truth = Path(args["truth"])
        if free is not None:  # the truth of the free fields only: the others stay at the vehicle's values
            raw = tomllib.loads(truth.read_text())
            keep = {s: {k: v for k, v in t.items() if f"{s}.{k}" in free} for s, t in raw.items()}
            truth = Path(tmp) / "truth.toml"
            truth.write_text("".join(f"[{s}]\n" + "".join(f"{k} = {v!r}\n" for k, v in t.items()) for s, t in keep.items() if t))
        for seed in seeds:
            t0 = time.perf_counter()
            folder = synth.synthesize(Path(args["vehicle"]), truth, noise, seed, Path(tmp) / f"s{seed}",
                                      programme=programme, rate_hz=rate)
            result = fit(folder, Path(tmp) / f"fit{seed}", FitConfig(free=free), progress=False)
            rows.append((seed, result, time.perf_counter() - t0))
            print(f"seed {seed}: cost {result['cost']:.6g}, {result['iterations']} iterations, "
                  f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 2) // 2))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--vehicle", default=str(ROOT / "data/ewh35/vehicle.toml"))
    ap.add_argument("--truth", default=str(ROOT / "data/ewh35/campaign/truth.toml"))
    ap.add_argument("--noise", default=str(ROOT / "data/ewh35/campaign/noise.toml"))
    args = ap.parse_args()
    n = 4 if args.quick and args.seeds == 20 else args.seeds
    seeds = list(range(1, n + 1))
    jobs = max(1, min(args.jobs, n))
    chunks = [(seeds[i::jobs], vars(args)) for i in range(jobs)]
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(jobs) as pool:
        rows = [r for chunk in pool.map(_worker, chunks) for r in chunk]
    wall = time.perf_counter() - t0
    import numpy as np

    rows.sort(key=lambda r: r[0])
    names = list(rows[0][1]["parameters"])
    print(f"# Coverage of the 95% intervals, {n} noisy synthetic campaigns\n")
    print(f"{platform.node()} ({os.cpu_count()} CPUs, {platform.machine()}), {datetime.date.today()}, "
          f"{jobs} workers, {wall:.0f} s wall; truth {args.truth}, noise {args.noise}"
          + (" (quick programme)" if args.quick else "") + "\n")
    print("| parameter | truth | inside 95% interval | mean (estimate - truth) / stderr | sd of estimates / mean stderr |")
    print("|---|---|---|---|---|")
    for name in names:
        p = [r[1]["parameters"][name] for r in rows]
        inside = sum(bool(x.get("truth_in_ci95")) for x in p)
        z = np.array([(x["estimate"] - x["truth"]) / x["stderr"] for x in p if x["stderr"]])
        est = np.array([x["estimate"] for x in p])
        se = np.array([x["stderr"] for x in p if x["stderr"]])
        print(f"| {name} | {p[0]['truth']:.6g} | {inside} / {n} | {z.mean():+.2f} | {est.std(ddof=1) / se.mean():.2f} |")
    costs = [r[1]["cost"] for r in rows]
    print(f"\nfit cost {min(costs):.6g} .. {max(costs):.6g}; iterations "
          f"{min(r[1]['iterations'] for r in rows)} .. {max(r[1]['iterations'] for r in rows)}; "
          f"covariance {rows[0][1]['covariance_method'].split(' (')[0]}; per seed (synth + fit) "
          f"{np.mean([r[2] for r in rows]):.0f} s in a worker")


if __name__ == "__main__":
    main()
