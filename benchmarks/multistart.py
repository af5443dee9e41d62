"""Multistart: how many of N starts spread over the bounds reach the same optimum (docs/model.md section 6).

    python benchmarks/multistart.py [--starts 16] [--dataset data/ewh35/campaign] [--quick]

`identify.fit` with FitConfig(multistart=N): start 0 is the vehicle file's values, starts 1..N-1 a
Halton sample of the free parameters' bounds (5% in from each bound); all starts advance in lock
step through one vmapped Levenberg-Marquardt evaluation per iteration. A start "reaches the
optimum" when its final cost is within 1e-6 (relative) of the best and every parameter within
1e-3 (relative) of the best start's (identify.optimize.same_optimum). The aim: at least 14 of 16.
Prints a markdown table of every start (where it began, where it ended, its cost and why it stopped).
--quick: 4 starts and two free parameters.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=16)
    ap.add_argument("--dataset", default=str(ROOT / "data/ewh35/campaign"))
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={os.cpu_count() or 1}".strip()
    import jax

    jax.config.update("jax_enable_x64", True)
    from tdyn.identify import FitConfig, fit

    starts = 4 if args.quick and args.starts == 16 else args.starts
    free = ("ground.K_m", "ground.f_r") if args.quick else None
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        result = fit(args.dataset, Path(tmp), FitConfig(free=free, multistart=starts), progress=True)
    wall = time.perf_counter() - t0
    ms = result["multistart"]
    names = list(result["parameters"])
    print(f"# Multistart on {args.dataset}: {ms['same_optimum']} of {ms['starts']} starts reach the same optimum\n")
    print(f"{platform.node()} ({os.cpu_count()} CPUs, {jax.devices()[0].platform} x {len(jax.devices())}), "
          f"{datetime.date.today()}, {wall:.0f} s wall, {result['iterations']} iterations\n")
    print("| start | " + " | ".join(names) + " | final cost | stopped on | same optimum |")
    print("|---|" + "---|" * (len(names) + 3))
    for k in range(ms["starts"]):
        cells = [f"{a:.4g} -> {b:.6g}" for a, b in zip(ms["starts_theta"][k], ms["finals_theta"][k])]
        print(f"| {k} | " + " | ".join(cells) + f" | {ms['costs'][k]:.8g} | {ms['stop_reasons'][k]} | "
              f"{'yes' if ms['same_optimum_mask'][k] else 'no'} |")
    print(file=sys.stderr)


if __name__ == "__main__":
    main()
