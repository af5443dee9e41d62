"""Design-sweep throughput (docs/model.md section 5, issue 7): steady and rollout sweeps through `tdyn.sweep.run`.

    python benchmarks/sweep.py [--points 10000] [--rollout-points 250,1000] [--duration-s 10]
                               [--drive speed,hydrostatic] [--devices N] [--chunk N] [--json PATH] [--quick]

What is measured, on the reference vehicle (data/ewh35/vehicle.toml) with the drive of --drive:

- steady: a steady straight-run sweep of --points design points, the Cartesian product
  body.cog_x_m (0.84..1.96 m, points/100 values) x ground.K_m (0.008..0.03 m, 10) x
  tire.k_z_N_per_m (0.7e6..1.2e6 N/m, 10), evaluated by `tdyn.sweep.run(steady=True)` twice in one
  process: the first call includes tracing and the compile (the persistent compilation cache is off),
  the second is run time only. Throughput = points / wall time. With --grad, sensitivities too.
- rollout: straight rollouts from rest of --duration-s (at the file's dt, 2 ms: 5000 steps for 10 s)
  over body.cog_x_m x body.cog_y_m, at each size of --rollout-points, each in a fresh process, with
  the peak resident memory of that process (ru_maxrss): memory stays flat as the grid grows because
  the points run in chunks of a fixed size (256, or --chunk) and a rollout keeps only its last
  outputs and the reference point's path. Run twice in the process, as the steady sweep: throughput
  in scenarios/s and scenario-steps/s, with the compile and without.
- SciPy peer of the steady sweep: what a user would otherwise write, a Python loop of
  `scipy.optimize.root(f, z0, jac=J, method="hybr", tol=1e-12)` over --scipy-points points spread
  evenly through the same grid, f the same rates of the integrated states (`tdyn.steady.problem`)
  and J its `jax.jacfwd`, both jitted with the point's fields as arguments and compiled before the
  clock starts, z0 tdyn's own guess. Its points/s against tdyn's run-only points/s is the ratio;
  agreement is the largest relative difference of the front-axle torque on those points, and
  failures the points where SciPy reports no success.
- devices: every sweep shards its chunks over --devices host CPU devices (default: the CPU count, as
  the `tdyn sweep` command does); on a GPU machine the GPUs are used instead. The SciPy loop runs on
  one CPU core.

Each measurement runs in its own subprocess (this script with --worker), so the device count is fixed
before JAX starts and peak memory is that measurement's alone. Timings are wall clock on a machine that
may be shared: the report gives the load average before and after. Prints a markdown table; --json
writes the rows.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

from machine import cpu_name, git_revision

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "data" / "ewh35" / "vehicle.toml"


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=10_000, help="steady sweep size (default 10^4; >= 10^5 on a GPU)")
    ap.add_argument("--rollout-points", default="250,1000", help="rollout sweep sizes (default 250,1000)")
    ap.add_argument("--duration-s", type=float, default=10.0, help="rollout length [s] (default 10)")
    ap.add_argument("--drive", default="speed,hydrostatic", help="drive sources for the steady sweep")
    ap.add_argument("--rollout-drive", default="speed", help="drive source of the rollout sweeps (default speed)")
    ap.add_argument("--devices", type=int, default=None, help="host CPU devices (default: the CPU count)")
    ap.add_argument("--grad", action="store_true", help="steady sweep with sensitivities as well")
    ap.add_argument("--chunk", type=int, default=None,
                    help="points per device per compiled call (default: tdyn.sweep's, 2048 steady, 256 rollout; "
                         "a GPU wants 10^4-10^5)")
    ap.add_argument("--scipy-points", type=int, default=200,
                    help="points of the steady grid solved by scipy.optimize.root as the peer (default 200; 0: none)")
    ap.add_argument("--quick", action="store_true", help="smoke run: 1000 steady points, rollouts 64,128 x 2 s")
    ap.add_argument("--json", type=Path, help="write the rows as JSON here")
    ap.add_argument("--worker", choices=("steady", "rollout"), help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--one-drive", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.quick:
        args.points, args.rollout_points, args.duration_s = 1000, "64,128", 2.0
    return args


def steady_axes(sweep, n):
    per = max(1, n // 100)
    return [sweep.axis("body.cog_x_m", list(_linspace(0.84, 1.96, per))),
            sweep.axis("ground.K_m", list(_linspace(0.008, 0.03, 10 if n >= 100 else 1))),
            sweep.axis("tire.k_z_N_per_m", list(_linspace(0.7e6, 1.2e6, 10 if n >= 100 else 1)))]


def rollout_axes(sweep, n):
    ny = 10 if n >= 10 else 1
    return [sweep.axis("body.cog_x_m", list(_linspace(0.84, 1.96, max(1, n // ny)))),
            sweep.axis("body.cog_y_m", list(_linspace(-0.3, 0.3, ny)))]


def _linspace(a, b, n):
    return [a] if n == 1 else [a + (b - a) * i / (n - 1) for i in range(n)]


def worker(args) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import tdyn
    from tdyn import sweep

    params = tdyn.load_vehicle(VEHICLE, [("driveline.drive", args.one_drive)])
    row = {"devices": len(jax.devices()), "platform": jax.devices()[0].platform, "drive": args.one_drive}
    if args.worker == "steady":
        axes = steady_axes(sweep, args.n)
        t0 = time.perf_counter()
        first = sweep.run(params, axes, True, grad=args.grad, chunk=args.chunk)
        t1 = time.perf_counter()
        second = sweep.run(params, axes, True, grad=args.grad, chunk=args.chunk)
        t2 = time.perf_counter()
        assert sweep.table_csv(first) == sweep.table_csv(second)
        n = first.n
        worst = float(max(first.columns["steady_residual"]))
        row.update(kind="steady" + (" + grad" if args.grad else ""), points=n, chunk=first.chunk,
                   wall_with_compile_s=t1 - t0, wall_run_s=t2 - t1, points_per_s=n / (t2 - t1),
                   points_per_s_with_compile=n / (t1 - t0), worst_residual=worst)
        if args.scipy_points > 0:
            row["scipy"] = scipy_steady(params, first, min(args.scipy_points, n))
            row["scipy"]["ratio"] = row["points_per_s"] / row["scipy"]["points_per_s"]
    else:
        axes = rollout_axes(sweep, args.n)
        t0 = time.perf_counter()
        res = sweep.run(params, axes, False, duration_s=args.duration_s, chunk=args.chunk)
        t1 = time.perf_counter()
        sweep.run(params, axes, False, duration_s=args.duration_s, chunk=args.chunk)
        t2 = time.perf_counter()
        steps = int(round(args.duration_s / float(params.sim.dt_s)))
        row.update(kind=f"rollout {args.duration_s:g} s", points=res.n, chunk=res.chunk, steps=steps,
                   wall_with_compile_s=t1 - t0, wall_run_s=t2 - t1, points_per_s=res.n / (t2 - t1),
                   points_per_s_with_compile=res.n / (t1 - t0),
                   scenario_steps_per_s=res.n * steps / (t2 - t1),
                   scenario_steps_per_s_with_compile=res.n * steps / (t1 - t0))
    row["peak_rss_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return row


def scipy_steady(params, result, m: int) -> dict:
    """The peer: scipy.optimize.root (hybr) per point on m points spread evenly through the grid."""
    import jax
    import numpy as np
    import scipy
    from scipy.optimize import root

    import tdyn
    from tdyn import steady, sweep
    from tdyn.vehicle import State, derivative

    names = [a.name for a in result.axes]
    # The sweep's own command for a straight steady run (the grid has no scenario fields).
    u = sweep.command(sweep.Plan(kind="steady", vehicle=(), scenario=(), outputs=(), steering=False), params,
                       np.zeros(0), 0.0)

    def point(x):
        p = params
        for i, name in enumerate(names):
            p = tdyn.set_field(p, name, x[i])
        return p

    def rates(x, z):
        return steady.problem(point(x), u)[0](z)

    def front(x, z):
        p = point(x)
        _, _, unravel, pose = steady.problem(p, u)
        return derivative(p, State(pose=pose, dyn=unravel(z)), u)[2]["front_axle_torque_Nm"]

    f = jax.jit(rates)
    J = jax.jit(jax.jacfwd(rates, argnums=1))
    z_start = jax.jit(lambda x: steady.problem(point(x), u)[1])
    torque = jax.jit(front)
    idx = np.unique(np.linspace(0, result.n - 1, m).round().astype(int))
    X = np.stack([np.asarray(result.columns[k], float) for k in names], axis=1)[idx]
    z0 = np.asarray(z_start(X[0]))
    f(X[0], z0).block_until_ready(), J(X[0], z0).block_until_ready(), torque(X[0], z0).block_until_ready()
    t0 = time.perf_counter()
    sols = []
    for x in X:
        sols.append(root(lambda z: np.asarray(f(x, z)), np.asarray(z_start(x)), jac=lambda z: np.asarray(J(x, z)),
                         method="hybr", tol=1e-12))
    wall = time.perf_counter() - t0
    ours = np.asarray(result.columns["front_axle_torque_Nm"])[idx]
    theirs = np.array([float(torque(x, s.x)) for x, s in zip(X, sols)])
    ok = np.array([s.success for s in sols])
    diff = np.abs(theirs - ours) / np.maximum(np.abs(ours), 1.0)
    return {"points": int(idx.size), "wall_s": wall, "points_per_s": idx.size / wall, "failures": int((~ok).sum()),
            "max_rel_diff_front": float(np.max(diff[ok])) if ok.any() else float("nan"),
            "nfev_mean": float(np.mean([s.nfev for s in sols])), "version": scipy.__version__}


def spawn(args, kind, n, drive) -> dict:
    env = dict(os.environ)
    devices = args.devices or os.cpu_count() or 1
    if "xla_force_host_platform_device_count" not in env.get("XLA_FLAGS", ""):
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}").strip()
    cmd = [sys.executable, __file__, "--worker", kind, "--n", str(n), "--one-drive", drive,
           "--duration-s", str(args.duration_s), "--scipy-points", str(args.scipy_points)] + (["--grad"] if args.grad else [])
    cmd += ["--chunk", str(args.chunk)] if args.chunk else []
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"worker {kind} {n} {drive} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return 0
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    rows = []
    for drive in (d for d in args.drive.split(",") if d):
        rows.append(spawn(args, "steady", args.points, drive))
        print(f"  steady {drive}: {rows[-1]['wall_with_compile_s']:.1f} s", file=sys.stderr, flush=True)
    for n in (int(x) for x in args.rollout_points.split(",") if x):
        rows.append(spawn(args, "rollout", n, args.rollout_drive))
        print(f"  rollout {n}: {rows[-1]['wall_with_compile_s']:.1f} s", file=sys.stderr, flush=True)
    load1 = os.getloadavg()
    meta = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "cpu": cpu_name(), "cpus": os.cpu_count(), "python": platform.python_version(),
            "tdyn": git_revision(), "load_before": load0, "load_after": load1,
            "total_s": time.perf_counter() - t0}
    print(f"# tdyn design sweeps ({meta['date']}, {meta['cpu']}, {meta['cpus']} CPUs, tdyn {meta['tdyn']})\n")
    print(f"load average before {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, after {load1[0]:.2f} {load1[1]:.2f} "
          f"{load1[2]:.2f}\n")
    print("| sweep | drive | points | devices | chunk | wall incl. compile [s] | run only [s] | points/s (run) "
          "| points/s (incl. compile) | peak RSS [MiB] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        run = r.get("wall_run_s")
        rate = r.get("points_per_s")
        print(f"| {r['kind']} | {r['drive']} | {r['points']} | {r['devices']} {r['platform']} | {r['chunk']} | "
              f"{r['wall_with_compile_s']:.1f} | {'-' if run is None else f'{run:.2f}'} | "
              f"{'-' if rate is None else f'{rate:.3g}'} | {r['points_per_s_with_compile']:.3g} | {r['peak_rss_MiB']:.0f} |")
    for r in rows:
        if "scipy" in r:
            sp = r["scipy"]
            print(f"\nsteady {r['drive']}: worst steady_residual {r['worst_residual']:.1e}; SciPy peer (scipy "
                  f"{sp['version']} optimize.root hybr, jitted f and jacfwd, one core) on {sp['points']} of the points: "
                  f"{sp['points_per_s']:.3g} points/s ({sp['nfev_mean']:.1f} f calls per point), tdyn run-only "
                  f"**{sp['ratio']:.1f}x** faster; {sp['failures']} SciPy failures; front-axle torque agrees to "
                  f"{sp['max_rel_diff_front']:.1e} relative", end="")
    for r in rows:
        if "scenario_steps_per_s_with_compile" in r:
            print(f"\nrollout {r['points']} x {r['steps']} steps: {r['scenario_steps_per_s']:.3g} scenario-steps/s "
                  f"(run only), {r['scenario_steps_per_s_with_compile']:.3g} incl. compile, peak RSS "
                  f"{r['peak_rss_MiB']:.0f} MiB", end="")
    print()
    if args.json:
        args.json.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
