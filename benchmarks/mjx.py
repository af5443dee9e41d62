"""Rollout throughput of the 3D backend (tdyn.mjx on MuJoCo MJX) beside the planar model, same run.

    JAX_PLATFORMS=cpu python benchmarks/mjx.py [--quick] [--batch 1,64,1024] [--duration-s 2]
                                               [--x64] [--json PATH]
    python benchmarks/mjx.py --json mjx-gpu.json          # on a GPU machine: the default device

What is measured, on the reference vehicle (data/ewh35/vehicle.toml) with the prescribed-speed
drive, driving `tdyn.scenario.straight(duration, dt, carrier_speed_rad_s=3.0, ramp_s=1.0)` from
rest on flat ground, on JAX's default device:
- mjx: `tdyn.backend.rollout(MJX(), params, inputs)` at batch 1 and, above, the same vmapped over a
  design sweep of body.cog_x_m over 0.3-0.7 of the wheelbase (every other parameter shared); each
  logged step of dt is `substeps` MJX steps (default 4 at 2 ms).
- planar: the same on `Planar()`, same batch and inputs.
The first call (trace + compile + run) is timed apart from the later ones (run only, the fastest of
as many as fit in about 2 s, at least one), each up to block_until_ready. Throughput is scenario
steps per second: batch * N / run time with N = duration / dt logged steps (the MJX sub-steps are
counted once per logged step, so the two backends are compared on the same simulated time).
--quick (for the CPU): a 0.2 s horizon. Precision float32 unless --x64.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from machine import cpu_name, git_revision

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "data" / "ewh35" / "vehicle.toml"
COG_X_SPREAD = (0.3, 0.7)  # of the wheelbase
RUN_BUDGET_S = 2.0


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="CPU run: 0.2 s horizon (default 2 s)")
    ap.add_argument("--batch", help="comma-separated batch sizes (default 1,64,1024)")
    ap.add_argument("--duration-s", type=float, help="horizon [s] (default 2; quick: 0.2)")
    ap.add_argument("--x64", action="store_true", help="float64 (default float32)")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the results as JSON")
    args = ap.parse_args(argv)
    args.batch = [int(b) for b in (args.batch or "1,64,1024").split(",")]
    args.duration_s = args.duration_s or (0.2 if args.quick else 2.0)
    return args


def timed(call):
    t0 = time.perf_counter()
    result = jax.block_until_ready(call())
    return time.perf_counter() - t0, result


def best_of(call):
    """(fastest wall seconds, number of calls, last result) of the calls that fit in RUN_BUDGET_S."""
    times, result = [], None
    while not times or sum(times) < RUN_BUDGET_S:
        wall_s, result = timed(call)
        times.append(wall_s)
    return min(times), len(times), result


def sweep(params, batch):
    """params broadcast to [batch] with body.cog_x_m spread over COG_X_SPREAD of the wheelbase."""
    import tdyn

    L = float(params.body.wheelbase_m)
    p = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch,) + jnp.shape(a)), params)
    return tdyn.set_field(p, "body.cog_x_m", jnp.linspace(COG_X_SPREAD[0] * L, COG_X_SPREAD[1] * L, batch))


def measure(backend, params, inputs, batch):
    """Time tdyn.backend.rollout on backend, alone (batch 1) or vmapped over a cog_x sweep."""
    from tdyn.backend import rollout

    backend = backend.at_dt(params.sim.dt_s)
    if batch == 1:
        call = lambda: rollout(backend, params, inputs)[1]
    else:
        batched = jax.jit(jax.vmap(lambda p: rollout(backend, p, inputs)[1]))
        call = lambda: batched(sweep(params, batch))
    first_s, _ = timed(call)
    run_s, calls, out = best_of(call)
    n = inputs.grade_rad.shape[0]
    front = np.asarray(out["front_axle_torque_Nm"])
    return {"backend": backend.name, "batch": batch, "steps": n, "first_call_s": first_s, "run_s": run_s, "calls": calls,
            "steps_per_s": batch * n / run_s, "finite": bool(np.all(np.isfinite(front))),
            "front_axle_torque_end_Nm": float(front.reshape(-1, n)[0, -1])}


def main(argv=None) -> int:
    args = parse_args(argv)
    jax.config.update("jax_enable_x64", args.x64)
    sys.path.insert(0, str(ROOT))
    import tdyn
    from tdyn import scenario
    from tdyn.backend import MJX, Planar
    from tdyn.mjx import dynamics

    params = tdyn.load_vehicle(VEHICLE, [("driveline.drive", "speed")])
    dt = float(params.sim.dt_s)
    inputs = scenario.straight(args.duration_s, dt, 3.0, ramp_s=1.0)
    device = jax.devices()[0]
    rows = []
    for batch in args.batch:
        for backend in (MJX(), Planar()):
            rows.append(measure(backend, params, inputs, batch))
            r = rows[-1]
            print(f"  {backend.name:<6} batch {batch:5d}: first call {r['first_call_s']:7.1f} s, run {r['run_s']:8.3f} s",
                  file=sys.stderr, flush=True)
    planar = {r["batch"]: r["steps_per_s"] for r in rows if r["backend"] == Planar.name}
    for r in rows:
        r["mjx_over_planar"] = r["steps_per_s"] / planar[r["batch"]] if r["backend"] == MJX.name else None
    substeps = dynamics.default_substeps(dt)
    print(f"# tdyn.mjx rollout throughput ({datetime.date.today()}, tdyn {git_revision()})\n")
    print(f"device: {device.platform} {device.device_kind} ({cpu_name() if device.platform == 'cpu' else ''}); "
          f"{'float64' if args.x64 else 'float32'}; load average {os.getloadavg()[0]:.1f}; straight run from rest, "
          f"{args.duration_s:g} s at dt = {dt * 1e3:g} ms ({inputs.grade_rad.shape[0]} logged steps, "
          f"{substeps} MJX steps each)\n")
    print("| backend | batch | first call [s] | run [s] | steps/s | MJX / planar | finite |")
    print("|---|---:|---:|---:|---:|---:|---|")
    for r in rows:
        ratio = f"{r['mjx_over_planar']:.3f}" if r["mjx_over_planar"] is not None else ""
        print(f"| {r['backend']} | {r['batch']} | {r['first_call_s']:.1f} | {r['run_s']:.3f} | {r['steps_per_s']:.3g} "
              f"| {ratio} | {r['finite']} |")
    if args.json:
        report = {"date": str(datetime.date.today()), "revision": git_revision(), "device": str(device),
                  "platform": device.platform, "device_kind": device.device_kind, "cpu": cpu_name(),
                  "dtype": "float64" if args.x64 else "float32", "duration_s": args.duration_s, "dt_s": dt,
                  "substeps": substeps, "load_average": os.getloadavg()[0], "rows": rows}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
