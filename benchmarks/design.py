"""Time to rank 1000 candidate runs with `tdyn design`'s library workflow, compile included (docs/model.md section 6.8).

    python benchmarks/design.py [--quick] [--candidates 1000] [--design-dt-s 0.05]

The candidates: FWS and 4WS steering cycles over 25 radii x 10 pedals, and straight runs with the
600 kg block at 25 positions x 20 pedals, each the seed study's test procedure (64 s); the default
free set of the reference machine at the vehicle file's values, no runs driven before (the design
from scratch), D-optimal, 3 runs, no refinement. Prints a markdown report (run_all.py).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="40 candidates (a smoke run)")
    ap.add_argument("--design-dt-s", type=float, default=0.05)
    args = ap.parse_args(argv)
    import jax

    n_dev = len(os.sched_getaffinity(0))
    jax.config.update("jax_num_cpu_devices", n_dev)
    jax.config.update("jax_enable_x64", True)
    from tdyn.identify import candidates, design_job

    radii, pedals, positions = (5, 2, 5) if args.quick else (25, 10, 25)
    space = candidates.space([
        {"protocol": ["fws", "4ws"], "radius_m": {"lo": 4.7, "hi": 12.0, "n": radii}, "pedal": {"lo": 0.2, "hi": 0.6, "n": pedals}},
        {"protocol": "straight", "block_mass_kg": 600.0, "block_x_m": {"lo": 0.2, "hi": 2.6, "n": positions},
         "pedal": {"lo": 0.2, "hi": 0.6, "n": 2 * pedals}}], "benchmark")
    config = design_job.DesignConfig(runs=3, refine_steps=0, dt_s=args.design_dt_s)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        res = design_job.run_design(HERE.parent / "data/ewh35/vehicle.toml", space, Path(tmp) / "design", config,
                                    progress=False)
    wall = time.perf_counter() - t0
    print("# tdyn design: ranking candidates (benchmarks/design.py)\n")
    print(f"- {len(space)} candidates (64 s runs on a {args.design_dt_s:g} s design grid), default free set, "
          f"D-optimal, 3 runs; {n_dev} JAX CPU devices; load average {os.getloadavg()[0]:.1f} at the end")
    print(f"- information of every candidate (compile included): {res['information_s']:.1f} s")
    print(f"- the whole design (prepare, information, greedy choice, outputs): {wall:.1f} s")
    print(f"- chosen: {', '.join(r['run'] for r in res['runs'])}")


if __name__ == "__main__":
    main()
