"""Rollout throughput of tdyn against SciPy's BDF on the same equations (DESIGN 5).

    python benchmarks/rollout.py [--quick] [--batch 1,64,1024] [--duration-s 10] [--dt-s 0.002]
                                 [--dtype float32|float64|both]

What is measured, on the reference vehicle (data/ewh35/vehicle.toml) driving the "straight" protocol
(carrier speed ramped to 3 rad/s over 2 s, then held) from rest:

- tdyn: `tdyn.rollout` at batch 1 and `tdyn.batch_rollout(params, state0, inputs, in_axes=(0, None,
  None))` at larger batches, where the batch is a design sweep: body.cog_x_m spread evenly over
  0.3-0.7 of the wheelbase, every other parameter shared (broadcast to the batch axis). The first
  call (trace + compile + run) is timed apart from the later calls (run only; the fastest of as many
  as fit in about 2 s, at least one), each up to `block_until_ready`. Throughput is scenario-steps
  per second: batch * N / run time, N = duration / dt fixed steps.
- SciPy: `solve_ivp(method="BDF", rtol=1e-6, atol=1e-8)` at batch 1 over the same horizon, on the full
  state vector [pose (x, y, psi), dyn] flattened with ravel_pytree: the RHS is `tdyn.derivative` and
  the Jacobian its `jax.jacfwd`, both jitted (parameters closed over as constants, compiled before
  the clock starts), with the same smoothstep speed ramp evaluated at SciPy's t. Its equivalent
  throughput is N / wall time (the steps of dt that tdyn takes over the same horizon). SciPy always
  runs in float64.
- Agreement: the front-axle torque at the end of the horizon, evaluated by `tdyn.derivative` at each
  integrator's final state, SciPy against tdyn at batch 1.

Each dtype runs in its own subprocess (this script with --worker), because float64 needs
jax_enable_x64 set before any array exists and float32 needs it off. The driver prints one
markdown report and exits 0.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import scipy
from jax.flatten_util import ravel_pytree
from scipy.integrate import solve_ivp

import tdyn

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "data" / "ewh35" / "vehicle.toml"
CARRIER_SPEED_RAD_S = 3.0
RAMP_S = 2.0
COG_X_SPREAD = (0.3, 0.7)  # of the wheelbase
RTOL, ATOL = 1e-6, 1e-8
RUN_BUDGET_S = 2.0
TARGET_STEPS_PER_S = 1e6  # at batch 1024 on the 2-core CPU (DESIGN 5)


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke test: 2 s horizon, batches 1 and 64")
    ap.add_argument("--batch", help="comma-separated batch sizes (default 1,64,1024; quick: 1,64)")
    ap.add_argument("--duration-s", type=float, help="horizon [s] (default 10; quick: 2)")
    ap.add_argument("--dt-s", type=float, help="time step [s] (default: sim.dt_s of the vehicle file)")
    ap.add_argument("--dtype", choices=("float32", "float64", "both"), default="both")
    ap.add_argument("--vehicle", type=Path, default=VEHICLE)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.batch is None:
        args.batch = "1,64" if args.quick else "1,64,1024"
    if args.duration_s is None:
        args.duration_s = 2.0 if args.quick else 10.0
    return args


# ---------------------------------------------------------------------------------------- worker


def timed(call):
    """(wall seconds, result) of call(), waiting for every output array."""
    t0 = time.perf_counter()
    result = jax.block_until_ready(call())
    return time.perf_counter() - t0, result


def speed_at(t: float) -> float:
    """The straight protocol's carrier-speed command at time t (the ramp of tdyn.scenario.straight)."""
    return CARRIER_SPEED_RAD_S * float(tdyn.scenario.smoothstep(t / RAMP_S))


def inputs_at(t: float) -> tdyn.Inputs:
    return tdyn.scenario.constant(carrier_speed_rad_s=speed_at(t))


def front_axle_torque(params, state, t: float) -> float:
    """Front-axle (propeller-shaft) torque [N m] of a state at time t."""
    return float(tdyn.derivative(params, state, inputs_at(t))[2]["front_axle_torque_Nm"])


def cog_sweep(params, batch: int):
    """params with a leading batch axis on every leaf and body.cog_x_m spread over COG_X_SPREAD * L."""
    batched = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch,) + a.shape), params)
    lo, hi = COG_X_SPREAD
    cog_x = jnp.linspace(lo, hi, batch, dtype=params.body.cog_x_m.dtype) * params.body.wheelbase_m
    return tdyn.set_field(batched, "body.cog_x_m", cog_x)


def time_rollout(params, state0, inputs, batch: int) -> dict:
    """First-call and best later-call times of one batch size, and the batch-1 end torque."""
    if batch == 1:
        def call():
            return tdyn.rollout(params, state0, inputs)
    else:
        swept = cog_sweep(params, batch)

        def call():
            return tdyn.batch_rollout(swept, state0, inputs, in_axes=(0, None, None))

    first_s, (final, _) = timed(call)
    runs = []
    while not runs or sum(runs) < RUN_BUDGET_S:
        runs.append(timed(call)[0])
    n = inputs.grade_rad.shape[0]
    row = {"batch": batch, "first_s": first_s, "run_s": min(runs), "runs": len(runs),
           "steps_per_s": batch * n / min(runs)}
    if batch == 1:
        row["front_axle_torque_end_Nm"] = front_axle_torque(params, final, n * float(params.sim.dt_s))
    return row


def time_scipy(params, state0, t_end: float) -> dict:
    """solve_ivp BDF on [pose, dyn] with the jitted tdyn derivative and its forward-mode Jacobian."""
    y0, unravel = ravel_pytree(state0)

    def rhs(y, speed):
        pose_rate, rates, _ = tdyn.derivative(params, unravel(y), tdyn.scenario.constant(carrier_speed_rad_s=speed))
        return ravel_pytree(tdyn.State(pose=pose_rate, dyn=rates))[0]

    rhs_jit, jac_jit = jax.jit(rhs), jax.jit(jax.jacfwd(rhs))

    def fun(t, y):
        return np.asarray(rhs_jit(y, speed_at(t)))

    def jac(t, y):
        return np.asarray(jac_jit(y, speed_at(t)))

    y0 = np.asarray(y0)
    fun(0.0, y0), jac(0.0, y0)  # compile before the clock starts
    wall_s, sol = timed(lambda: solve_ivp(fun, (0.0, t_end), y0, method="BDF", jac=jac, rtol=RTOL, atol=ATOL))
    if not sol.success:
        raise RuntimeError(f"solve_ivp BDF failed: {sol.message}")
    final = unravel(jnp.asarray(sol.y[:, -1]))
    return {"wall_s": wall_s, "nfev": int(sol.nfev), "njev": int(sol.njev), "nlu": int(sol.nlu),
            "steps": len(sol.t) - 1, "front_axle_torque_end_Nm": front_axle_torque(params, final, t_end)}


def measure(args) -> dict:
    """All figures of one dtype (runs in a fresh process; sets x64 before any array exists)."""
    jax.config.update("jax_enable_x64", args.dtype == "float64")
    params = tdyn.load_vehicle(args.vehicle)
    if args.dt_s is not None:
        params = tdyn.set_field(params, "sim.dt_s", jnp.asarray(args.dt_s, params.sim.dt_s.dtype))
    dt = float(params.sim.dt_s)
    inputs = tdyn.scenario.straight(args.duration_s, dt, carrier_speed_rad_s=CARRIER_SPEED_RAD_S, ramp_s=RAMP_S)
    n = inputs.grade_rad.shape[0]
    state0 = tdyn.initial_state(params, jax.tree.map(lambda a: a[0], inputs))
    out = {
        "dtype": args.dtype, "dt_s": dt, "n_steps": n, "t_end_s": n * dt,
        "jax": jax.__version__, "device": f"{len(jax.devices())} x {jax.devices()[0].device_kind}",
        "rollouts": [time_rollout(params, state0, inputs, int(b)) for b in args.batch.split(",")],
    }
    if args.dtype == "float64":
        out["scipy"] = time_scipy(params, state0, n * dt)
    return out


# ---------------------------------------------------------------------------------------- driver


def run_worker(args, dtype: str) -> dict:
    """measure() for one dtype in a subprocess; its last stdout line is the JSON result."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--dtype", dtype,
           "--batch", args.batch, "--duration-s", repr(args.duration_s), "--vehicle", str(args.vehicle)]
    if args.dt_s is not None:
        cmd += ["--dt-s", repr(args.dt_s)]
    done = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def shown(path: Path) -> str:
    """path relative to the repository root where it lies inside it."""
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


def report(args, results: dict[str, dict]) -> str:
    any_result = next(iter(results.values()))
    scipy_res = results.get("float64", {}).get("scipy")
    n, dt, t_end = any_result["n_steps"], any_result["dt_s"], any_result["t_end_s"]
    scipy_rate = n / scipy_res["wall_s"] if scipy_res else None
    lines = [
        "## tdyn rollout throughput (benchmarks/rollout.py)",
        "",
        f"- date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"- machine: {platform.platform()}; {cpu_name()}; {os.cpu_count()} CPUs",
        f"- software: Python {platform.python_version()}, jax {any_result['jax']} on {any_result['device']}, "
        f"numpy {np.__version__}, scipy {scipy.__version__}",
        f"- scenario: straight, {t_end:g} s at dt {dt * 1e3:g} ms = {n} steps, carrier speed "
        f"{CARRIER_SPEED_RAD_S:g} rad/s ramped over {RAMP_S:g} s, from rest; vehicle {shown(args.vehicle)}; batches > 1 sweep body.cog_x_m over "
        f"{COG_X_SPREAD[0]:g}-{COG_X_SPREAD[1]:g} L (batch_rollout, in_axes=(0, None, None))",
        "",
        "| dtype | batch | first call [s] (compile + run) | run [s] | scenario-steps/s | vs SciPy BDF |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for dtype, res in results.items():
        for row in res["rollouts"]:
            ratio = f"{row['steps_per_s'] / scipy_rate:.2f}x" if scipy_rate else "-"
            lines.append(f"| {dtype} | {row['batch']} | {row['first_s']:.2f} | {row['run_s']:.3f} "
                         f"| {row['steps_per_s']:.3g} | {ratio} |")
    if scipy_res:
        lines += [
            "",
            f"SciPy solve_ivp BDF (batch 1, float64, rtol {RTOL:g}, atol {ATOL:g}) on [pose (3), dyn (6)], "
            "jitted tdyn.derivative and jax.jacfwd Jacobian:",
            "",
            "| wall [s] | steps taken | RHS evals | Jacobian evals | LU decompositions | scenario-steps/s |",
            "|---:|---:|---:|---:|---:|---:|",
            f"| {scipy_res['wall_s']:.3f} | {scipy_res['steps']} | {scipy_res['nfev']} | {scipy_res['njev']} "
            f"| {scipy_res['nlu']} | {scipy_rate:.3g} |",
            "",
            f"| front-axle torque at t = {t_end:g} s | [N m] | rel. diff vs SciPy |",
            "|---|---:|---:|",
            f"| SciPy BDF | {scipy_res['front_axle_torque_end_Nm']:.4f} | - |",
        ]
        for dtype, res in results.items():
            T = res["rollouts"][0].get("front_axle_torque_end_Nm")
            if T is not None:
                lines.append(f"| tdyn {dtype}, batch 1 | {T:.4f} | {rel(T, scipy_res['front_axle_torque_end_Nm']):.2e} |")
    big = [(d, r) for d, res in results.items() for r in res["rollouts"] if r["batch"] == 1024]
    if big:
        lines.append("")
        for dtype, row in big:
            verdict = "met" if row["steps_per_s"] >= TARGET_STEPS_PER_S else "not met"
            lines.append(f"Target >= {TARGET_STEPS_PER_S:.0e} scenario-steps/s at batch 1024, {dtype}: "
                         f"{row['steps_per_s']:.3g} ({verdict}).")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker:
        print(json.dumps(measure(args)))
        return 0
    dtypes = ("float64", "float32") if args.dtype == "both" else (args.dtype,)
    results = {dtype: run_worker(args, dtype) for dtype in dtypes}
    print(report(args, results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
