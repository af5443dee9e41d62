"""The fit's default simulation grid (docs/model.md section 6.10): the seed programme at the shipped
campaign's truth, rolled out at several steps dt, each against the finest, sampled at common times.

    python benchmarks/grid.py [--dts 0.002 0.005 0.01 0.02]

Prints per dt the RMS and the largest front-axle torque difference [N m] from the finest grid over
all runs, the lag of the finest grid's torque behind this grid's (logcheck.delay_estimate: what a
fit on this grid sees as sensor delay; negative: the coarse grid lags), and the rollout time: a grid is accurate enough where the RMS stays well under the log's
noise (sigma 10-20 N m)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from tdyn.identify import logcheck, residuals, synth  # noqa: E402
from tdyn.params import set_field  # noqa: E402

ROOT = Path(__file__).resolve().parents[1] / "data" / "ewh35"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dts", nargs="+", type=float, default=[0.002, 0.005, 0.01, 0.02])
    args = ap.parse_args()
    params = synth.truth_vehicle(ROOT / "vehicle.toml", ROOT / "campaign" / "truth.toml")
    runs = [synth._run(t) for t in synth.PROGRAMME]
    cycle = max(residuals.cycle_timeline(r.settings).duration_s for r in runs)
    common = np.arange(0.0, cycle, 0.02)
    logs = {}
    for dt in sorted(args.dts):
        t0 = time.perf_counter()
        out = synth.simulate_runs(set_field(params, "sim.dt_s", dt), runs, dt, [cycle] * len(runs))
        wall = time.perf_counter() - t0
        logs[dt] = (np.stack([np.interp(common, t, ch["front_axle_torque_Nm"]) for t, ch in out]), wall)
    ref, _ = logs[min(logs)]
    for dt, (y, wall) in logs.items():
        d = y - ref
        lags = [logcheck.delay_estimate(ref[i], np.ones_like(common), y[i], 0.02) for i in range(len(runs))]
        lag = np.median([v for v in lags if v is not None]) if any(v is not None for v in lags) else 0.0
        print(f"dt {dt:g} s: RMS {np.sqrt(np.mean(d * d)):.3g} N m, max {np.max(np.abs(d)):.3g} N m "
              f"from dt {min(logs):g} s, which lags this grid's torque by {1e3 * lag:+.1f} ms (median over the runs); "
              f"rollout of {len(runs)} runs {wall:.1f} s (compile included)")


if __name__ == "__main__":
    main()
