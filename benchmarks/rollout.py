"""Rollout throughput of tdyn against SciPy's BDF on the same equations (docs/model.md section 5).

    python benchmarks/rollout.py [--quick] [--batch 1,64,1024] [--duration-s 10] [--dt-s 0.002]
                                 [--dtype float32|float64|both] [--devices 1,2] [--drive speed,hydrostatic]
                                 [--no-diffrax]

What is measured, on the reference vehicle (data/ewh35/vehicle.toml), once for each drive source of
--drive (default: the prescribed-speed drive of the core model and the hydrostatic drive),
driving the "straight" protocol from rest: `tdyn.scenario.straight(duration, dt,
carrier_speed_rad_s=3.0, ramp_s=2.0)`, whose commands (carrier speed, motor torque, pedal) ramp up
over 2 s and then hold:

- tdyn: `tdyn.rollout` at batch 1 and `tdyn.batch_rollout(params, state0, inputs, in_axes=(0, None,
  None))` at larger batches, where the batch is a design sweep: body.cog_x_m spread evenly over
  0.3-0.7 of the wheelbase, every other parameter shared (broadcast to the batch axis). The first
  call (trace + compile + run) is timed apart from the later calls (run only; the fastest of as many
  as fit in about 2 s, at least one), each up to `block_until_ready`. Throughput is scenario-steps
  per second: batch * N / run time, N = duration / dt fixed steps.
- Devices: with --devices D > 1 the process gets D host CPU devices
  (--xla_force_host_platform_device_count) and the batch axis of the parameters is sharded over them,
  so XLA partitions the same batch_rollout call into D per-core programs (on one device it only
  parallelises inside single operations). Batches not divisible by D (and batch 1) are measured on
  one device only. Default: 1 and the machine's CPU count.
- SciPy: `solve_ivp(method="BDF", rtol=1e-6, atol=1e-8)` at batch 1 over the same horizon, on the full
  state vector [pose (x, y, psi), dyn] flattened with ravel_pytree: the RHS is `tdyn.derivative` and
  the Jacobian its `jax.jacfwd`, both jitted (parameters closed over as constants, compiled before
  the clock starts). The inputs at SciPy's t are the protocol's own: straight() moves every command
  from its value at rest to its held value along smoothstep(t / ramp_s), rebuilt here from those two
  instants and checked against the scenario arrays (tdyn holds each sample over its step). Its
  equivalent throughput is N / wall time (the steps of dt that tdyn takes over the same horizon),
  wall time again the fastest of the calls that fit in about 2 s. SciPy always runs in float64, on
  one device.
- diffrax (what a JAX user would otherwise pick; skipped with --no-diffrax or when diffrax is not
  installed, `pip install -e ".[bench]"`): `diffrax.diffeqsolve` with the implicit `Kvaerno3()` and
  `PIDController` at SciPy's tolerances and at rtol 1e-3, atol 1e-6, whose error is about tdyn's
  (float32: the loose pair only; DIFFRAX_TOLERANCES), t0 = 0, t1 = N dt, dt0 = dt,
  SaveAt(t1=True), max_steps 100000, on the same flattened [pose, dyn] and tdyn.derivative rates as
  SciPy, the inputs at t the same smoothstep ramp (in jnp, so that it traces). At every batch of the
  tdyn rows the solve is vmapped over the same parameters (the cog_x sweep, sharded the same way; at
  batch 1 the unswept vehicle) and jitted, on one device (on several CPU devices its LAPACK solves
  deadlock the intra-op thread pool); first call and best later call are timed as for tdyn, in
  the worker's dtype (a float32 failure is reported, not raised). Its equivalent throughput is batch *
  N / run time, as for SciPy; the report gives tdyn's throughput over diffrax's at the same batch
  (= diffrax run time / tdyn run time) and checks tdyn >= 10x diffrax at batch 1024.
- Agreement: the front-axle torque at the end of the horizon, evaluated by `tdyn.derivative` at each
  integrator's final state with the same inputs, SciPy against tdyn and diffrax at batch 1.

Each (dtype, device count) runs in its own subprocess (this script with --worker): float64 needs
jax_enable_x64 set before any array exists, float32 needs it off, and the device count is fixed when
the backend starts. The driver prints one markdown report and exits 0. Timings are wall clock on a
machine that may be shared: the report gives the load average when each worker started.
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
from jax.sharding import NamedSharding, PartitionSpec
from scipy.integrate import solve_ivp

import tdyn
from machine import cpu_name, git_revision, shown

try:
    import diffrax
except ImportError:  # an optional peer: the [bench] extra
    diffrax = None

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "data" / "ewh35" / "vehicle.toml"
CARRIER_SPEED_RAD_S = 3.0
RAMP_S = 2.0
COG_X_SPREAD = (0.3, 0.7)  # of the wheelbase
RTOL, ATOL = 1e-6, 1e-8
# diffrax's (rtol, atol): SciPy's, and a loose pair whose end-torque error is about tdyn's own at dt =
# 2 ms (a few 1e-3 against SciPy BDF): the tolerance that matches tdyn's accuracy. float32 runs the
# loose pair only (rtol 1e-6 is at float32's resolution: diffrax then takes ~70x the steps).
DIFFRAX_TOLERANCES = {"float64": ((RTOL, ATOL), (1e-3, 1e-6)), "float32": ((1e-3, 1e-6),)}
RUN_BUDGET_S = 2.0
TARGET_BATCH, TARGET_STEPS_PER_S = 1024, 1e6  # on the 2-core CPU (docs/model.md section 5)
TARGET_VS_DIFFRAX = 10.0  # tdyn's throughput over diffrax's at TARGET_BATCH
DIFFRAX_MAX_STEPS = 100_000


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke test: 2 s horizon, batches 1 and 64")
    ap.add_argument("--batch", help="comma-separated batch sizes (default 1,64,1024; quick: 1,64)")
    ap.add_argument("--duration-s", type=float, help="horizon [s] (default 10; quick: 2)")
    ap.add_argument("--dt-s", type=float, help="time step [s] (default: sim.dt_s of the vehicle file)")
    ap.add_argument("--dtype", choices=("float32", "float64", "both"), default="both")
    ap.add_argument("--devices", help="comma-separated host CPU device counts (default 1 and the CPU count)")
    ap.add_argument("--vehicle", type=Path, default=VEHICLE)
    ap.add_argument("--drive", default="speed,hydrostatic",
                    help="comma-separated drive sources, one set of rows each (default speed,hydrostatic)")
    ap.add_argument("--no-diffrax", action="store_true", help="skip the diffrax peer")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.batch is None:
        args.batch = "1,64" if args.quick else "1,64,1024"
    if args.duration_s is None:
        args.duration_s = 2.0 if args.quick else 10.0
    if args.devices is None:
        args.devices = ",".join(sorted({"1", str(os.cpu_count() or 1)}, key=int))
    return args


def int_list(text: str) -> list[int]:
    return [int(x) for x in text.split(",")]


# ---------------------------------------------------------------------------------------- worker


def timed(call):
    """(wall seconds, result) of call(), waiting for every output array."""
    t0 = time.perf_counter()
    result = jax.block_until_ready(call())
    return time.perf_counter() - t0, result


def best_of(call) -> tuple[float, int, object]:
    """(fastest wall seconds, number of calls, last result) of as many calls as fit in RUN_BUDGET_S
    (at least one); the fastest is the one least disturbed by other processes."""
    times, result = [], None
    while not times or sum(times) < RUN_BUDGET_S:
        wall_s, result = timed(call)
        times.append(wall_s)
    return min(times), len(times), result


def first(inputs):
    return jax.tree.map(lambda a: a[0], inputs)


def ramp_at(t: float) -> float:
    """The straight protocol's ramp fraction at time t [s] (0 at rest, 1 once held)."""
    return float(tdyn.scenario.smoothstep(t / RAMP_S))


def ramp_traced(t):
    """ramp_at for a traced t (smoothstep in jax.numpy)."""
    return tdyn.scenario.smoothstep(t / RAMP_S, jnp)


def straight_inputs(dt: float):
    """r -> the straight protocol's Inputs at ramp fraction r (jit-compatible in r): each command
    moves from its value at rest (ramp_s = RAMP_S, t = 0) to its held value (ramp_s = 0)."""
    at_rest = first(tdyn.scenario.straight(dt, dt, carrier_speed_rad_s=CARRIER_SPEED_RAD_S, ramp_s=RAMP_S))
    held = first(tdyn.scenario.straight(dt, dt, carrier_speed_rad_s=CARRIER_SPEED_RAD_S, ramp_s=0.0))
    return lambda r: jax.tree.map(lambda a, b: a + (b - a) * r, at_rest, held)


def check_inputs(inputs, inputs_of, dt: float) -> None:
    """Refuse to run if inputs_of(ramp_traced(k dt)) is not the scenario array's sample k (which
    checks ramp_traced against the scenario's own smoothstep too)."""
    t = jnp.arange(inputs.grade_rad.shape[0]) * dt
    rebuilt = jax.vmap(lambda tk: inputs_of(ramp_traced(tk)))(t)
    for a, b in zip(jax.tree.leaves(inputs), jax.tree.leaves(rebuilt), strict=True):
        if not np.allclose(a, b, rtol=1e-5, atol=1e-6):
            raise RuntimeError("the straight protocol is no longer one smoothstep ramp: update straight_inputs")


def front_axle_torque(params, state, inputs) -> float:
    """Front-axle (propeller-shaft) torque [N m] of a state under the inputs of one instant."""
    return float(tdyn.derivative(params, state, inputs)[2]["front_axle_torque_Nm"])


def cog_sweep(params, batch: int):
    """params with a leading batch axis on every leaf, sharded over all devices, and body.cog_x_m
    spread evenly over COG_X_SPREAD of the wheelbase."""
    batched = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch,) + a.shape), params)
    lo, hi = COG_X_SPREAD
    cog_x = jnp.linspace(lo, hi, batch, dtype=params.body.cog_x_m.dtype) * params.body.wheelbase_m
    swept = tdyn.set_field(batched, "body.cog_x_m", cog_x)
    mesh = jax.make_mesh((jax.device_count(),), ("batch",), axis_types=(jax.sharding.AxisType.Auto,))
    return jax.device_put(swept, NamedSharding(mesh, PartitionSpec("batch")))


def time_rollout(params, state0, inputs, batch: int, end_inputs) -> dict:
    """First-call and best later-call times of one batch size, and at batch 1 the front-axle torque of
    the final state under end_inputs."""
    if batch == 1:
        def call():
            return tdyn.rollout(params, state0, inputs)
    else:
        swept = cog_sweep(params, batch)

        def call():
            return tdyn.batch_rollout(swept, state0, inputs, in_axes=(0, None, None))

    first_s, (final, _) = timed(call)
    run_s, runs, _ = best_of(call)
    n = inputs.grade_rad.shape[0]
    row = {"batch": batch, "first_s": first_s, "run_s": run_s, "runs": runs, "steps_per_s": batch * n / run_s}
    if batch == 1:
        row["front_axle_torque_end_Nm"] = front_axle_torque(params, final, end_inputs)
    return row


def flat_rhs(state0, inputs_of):
    """(y0, unravel, rhs): state0 flattened to [pose, dyn] by ravel_pytree and rhs(params, y, r), the
    flattened tdyn.derivative rates under the inputs at ramp fraction r."""
    y0, unravel = ravel_pytree(state0)

    def rhs(params, y, r):
        pose_rate, rates, _ = tdyn.derivative(params, unravel(y), inputs_of(r))
        return ravel_pytree(tdyn.State(pose=pose_rate, dyn=rates))[0]

    return y0, unravel, rhs


def time_scipy(params, state0, inputs_of, t_end: float) -> dict:
    """solve_ivp BDF on [pose, dyn] with the jitted tdyn derivative and its forward-mode Jacobian."""
    y0, unravel, rhs_of = flat_rhs(state0, inputs_of)

    def rhs(y, r):
        return rhs_of(params, y, r)

    rhs_jit, jac_jit = jax.jit(rhs), jax.jit(jax.jacfwd(rhs))

    # ramp_at returns a Python float: numpy scalars (SciPy's t) dispatch ~100x slower in JAX.
    def fun(t, y):
        return np.asarray(rhs_jit(y, ramp_at(t)))

    def jac(t, y):
        return np.asarray(jac_jit(y, ramp_at(t)))

    y0 = np.asarray(y0)
    fun(0.0, y0), jac(0.0, y0)  # compile before the clock starts
    wall_s, runs, sol = best_of(lambda: solve_ivp(fun, (0.0, t_end), y0, method="BDF", jac=jac, rtol=RTOL, atol=ATOL))
    if not sol.success:
        raise RuntimeError(f"solve_ivp BDF failed: {sol.message}")
    final = unravel(jnp.asarray(sol.y[:, -1]))
    return {"wall_s": wall_s, "runs": runs, "nfev": int(sol.nfev), "njev": int(sol.njev), "nlu": int(sol.nlu),
            "steps": len(sol.t) - 1, "n_states": int(y0.size),
            "front_axle_torque_end_Nm": front_axle_torque(params, final, inputs_of(ramp_at(t_end)))}


def diffrax_solve(state0, inputs_of, t_end: float, dt: float, rtol: float, atol: float):
    """(unravel, solve): solve(params with a leading batch axis) -> (final flat states [batch, n],
    accepted steps [batch]), Kvaerno3 with a PID controller at rtol, atol, vmapped and jitted."""
    y0, unravel, rhs = flat_rhs(state0, inputs_of)
    term = diffrax.ODETerm(lambda t, y, params: rhs(params, y, ramp_traced(t)))
    controller = diffrax.PIDController(rtol=rtol, atol=atol)

    def solve_one(params):
        sol = diffrax.diffeqsolve(term, diffrax.Kvaerno3(), 0.0, t_end, dt, y0, args=params,
                                  saveat=diffrax.SaveAt(t1=True), stepsize_controller=controller,
                                  max_steps=DIFFRAX_MAX_STEPS)
        return sol.ys[-1], sol.stats["num_accepted_steps"]

    return unravel, jax.jit(jax.vmap(solve_one))


def time_diffrax(params, state0, inputs_of, batch: int, n: int, dt: float, tol: tuple) -> dict:
    """First-call and best later-call times of the diffrax solve at one batch size (the cog_x sweep;
    at batch 1 the unswept vehicle) and tolerances tol = (rtol, atol), and at batch 1 the front-axle
    torque of the final state."""
    unravel, solve = diffrax_solve(state0, inputs_of, n * dt, dt, *tol)
    batched = cog_sweep(params, batch) if batch > 1 else jax.tree.map(lambda a: jnp.asarray(a)[None], params)
    first_s, (final, accepted) = timed(lambda: solve(batched))
    run_s, runs, _ = best_of(lambda: solve(batched))
    row = {"batch": batch, "rtol": tol[0], "atol": tol[1], "first_s": first_s, "run_s": run_s, "runs": runs,
           "accepted_steps": float(jnp.mean(accepted)), "steps_per_s": batch * n / run_s}
    if batch == 1:
        row["front_axle_torque_end_Nm"] = front_axle_torque(params, unravel(final[0]), inputs_of(ramp_at(n * dt)))
    return row


def error_text(exc: Exception) -> str:
    """The line that says why a solve failed: equinox's runtime error (diffrax's message) when it is
    inside the XLA callback traceback, else the exception's first line."""
    lines = str(exc).strip().splitlines() or [""]
    why = next((line for line in lines if "EquinoxRuntimeError:" in line), None)
    return why.split("EquinoxRuntimeError:", 1)[1].strip() if why else f"{type(exc).__name__}: {lines[0]}"


def diffrax_rows(args, params, state0, inputs_of, batches: list[int], n: int, dt: float) -> list[dict]:
    """time_diffrax at every batch and tolerance pair of the dtype (DIFFRAX_TOLERANCES); in float32
    a failure ends that pair's rows with its error text."""
    rows = []
    for tol in DIFFRAX_TOLERANCES[args.dtype]:
        for batch in batches:
            try:
                rows.append(time_diffrax(params, state0, inputs_of, batch, n, dt, tol))
            except Exception as exc:  # a float32 failure is a result, not a crash
                if args.dtype != "float32":
                    raise
                rows.append({"batch": batch, "rtol": tol[0], "atol": tol[1], "error": error_text(exc)})
                break
    return rows


def measure(args) -> dict:
    """All figures of one dtype and device count (a fresh process; x64 is set before any array)."""
    jax.config.update("jax_enable_x64", args.dtype == "float64")
    devices = int(args.devices)
    if jax.device_count() != devices:
        raise RuntimeError(f"asked for {devices} host devices, JAX has {jax.device_count()}")
    params = tdyn.load_vehicle(args.vehicle, [("driveline.drive", args.drive)])
    if args.dt_s is not None:
        params = tdyn.set_field(params, "sim.dt_s", jnp.asarray(args.dt_s, params.sim.dt_s.dtype))
    dt = float(params.sim.dt_s)
    inputs = tdyn.scenario.straight(args.duration_s, dt, carrier_speed_rad_s=CARRIER_SPEED_RAD_S, ramp_s=RAMP_S)
    n = inputs.grade_rad.shape[0]
    inputs_of = straight_inputs(dt)
    check_inputs(inputs, inputs_of, dt)
    state0 = tdyn.initial_state(params, first(inputs))
    batches = [b for b in int_list(args.batch) if devices == 1 or (b > 1 and b % devices == 0)]
    out = {
        "dtype": args.dtype, "devices": devices, "load_avg_1min": os.getloadavg()[0],
        "dt_s": dt, "n_steps": n, "t_end_s": n * dt, "drive": params.driveline.drive,
        "n_dyn": int(ravel_pytree(state0.dyn)[0].size),
        "jax": jax.__version__, "device_kind": jax.devices()[0].device_kind,
        "rollouts": [time_rollout(params, state0, inputs, b, inputs_of(ramp_at(n * dt))) for b in batches],
    }
    if args.dtype == "float64" and devices == 1:
        out["scipy"] = time_scipy(params, state0, inputs_of, n * dt)
    if args.no_diffrax or diffrax is None:
        out["diffrax_skipped"] = "skipped (--no-diffrax)" if args.no_diffrax else \
            'not installed (pip install -e ".[bench]")'
    elif devices > 1 and jax.devices()[0].platform == "cpu":
        # Its implicit stages solve by LAPACK getrf, which waits inside the intra-op thread pool: on two
        # CPU devices the batch-1024 solve hung (2026-12-21; batch 64 ran), as tdyn's own did before
        # simulate.solve_dense.
        out["diffrax_skipped"] = "not run on several CPU devices (its LAPACK solves deadlock the thread pool)"
    else:
        out["diffrax_version"] = diffrax.__version__
        out["diffrax"] = diffrax_rows(args, params, state0, inputs_of, batches, n, dt)
    return out


# ---------------------------------------------------------------------------------------- driver


def run_worker(args, dtype: str, devices: int, drive: str) -> dict:
    """measure() in a subprocess with `devices` host CPU devices; its last stdout line is the JSON."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--dtype", dtype, "--devices", str(devices),
           "--batch", args.batch, "--duration-s", repr(args.duration_s), "--vehicle", str(args.vehicle),
           "--drive", drive]
    if args.dt_s is not None:
        cmd += ["--dt-s", repr(args.dt_s)]
    if args.no_diffrax:
        cmd.append("--no-diffrax")
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={devices}".strip()
    done = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, check=True, env=env)
    return json.loads(done.stdout.strip().splitlines()[-1])


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


def header(args, first: dict) -> list[str]:
    n, dt, t_end = first["n_steps"], first["dt_s"], first["t_end_s"]
    return [
        "## tdyn rollout throughput (benchmarks/rollout.py)",
        "",
        f"- date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}; tdyn {git_revision()}",
        f"- machine: {platform.platform()}; {cpu_name()}; {os.cpu_count()} CPUs",
        f"- software: Python {platform.python_version()}, jax {first['jax']} ({first['device_kind']} backend), "
        f"numpy {np.__version__}, scipy {scipy.__version__}"
        + (f", diffrax {first['diffrax_version']}" if "diffrax_version" in first else ""),
        f"- scenario: straight (carrier_speed_rad_s={CARRIER_SPEED_RAD_S:g}, ramp_s={RAMP_S:g}), {t_end:g} s at "
        f"dt {dt * 1e3:g} ms = {n} steps, from rest; vehicle {shown(args.vehicle)}, {first['drive']} drive, "
        f"{first['n_dyn']} integrated states",
        f"- batches > 1: batch_rollout(in_axes=(0, None, None)) over a body.cog_x_m sweep of "
        f"{COG_X_SPREAD[0]:g}-{COG_X_SPREAD[1]:g} L, batch axis sharded over the devices",
    ]


def throughput_table(results: list[dict], scipy_rate: float | None) -> list[str]:
    lines = [
        "| dtype | devices | batch | first call [s] (compile + run) | run [s] (best of n) "
        "| scenario-steps/s | vs SciPy BDF | load avg at start |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for res in results:
        for row in res["rollouts"]:
            ratio = f"{row['steps_per_s'] / scipy_rate:.2f}x" if scipy_rate else "-"
            lines.append(f"| {res['dtype']} | {res['devices']} | {row['batch']} | {row['first_s']:.2f} "
                         f"| {row['run_s']:.3f} ({row['runs']}) | {row['steps_per_s']:.3g} | {ratio} "
                         f"| {res['load_avg_1min']:.2f} |")
    return lines


def scipy_tables(results: list[dict], sp: dict, scipy_rate: float, t_end: float) -> list[str]:
    lines = [
        f"SciPy solve_ivp BDF (batch 1, float64, rtol {RTOL:g}, atol {ATOL:g}) on {sp['n_states']} states "
        "[pose, dyn] with the jitted tdyn.derivative and its jax.jacfwd Jacobian:",
        "",
        "| wall [s] (best of n) | steps taken | RHS evals | Jacobian evals | LU decompositions | scenario-steps/s |",
        "|---:|---:|---:|---:|---:|---:|",
        f"| {sp['wall_s']:.3f} ({sp['runs']}) | {sp['steps']} | {sp['nfev']} | {sp['njev']} | {sp['nlu']} "
        f"| {scipy_rate:.3g} |",
        "",
        f"| front-axle torque at t = {t_end:g} s | [N m] | rel. diff vs SciPy |",
        "|---|---:|---:|",
        f"| SciPy BDF | {sp['front_axle_torque_end_Nm']:.4f} | - |",
    ]
    for res in results:
        for row in res["rollouts"]:
            if "front_axle_torque_end_Nm" in row:
                T, T_ref = row["front_axle_torque_end_Nm"], sp["front_axle_torque_end_Nm"]
                lines.append(f"| tdyn {res['dtype']}, batch 1 | {T:.4f} | {rel(T, T_ref):.2e} |")
    return lines


def diffrax_tables(results: list[dict], sp: dict | None, t_end: float) -> list[str]:
    """The diffrax rows beside the same worker's tdyn rows, its end torque against SciPy's and tdyn's,
    and the target tdyn >= TARGET_VS_DIFFRAX x diffrax at TARGET_BATCH."""
    lines = [
        "diffrax Kvaerno3 (PID controller) on the same rates, vmapped:",
        "",
        "| dtype | devices | rtol, atol | batch | first call [s] (compile + run) | run [s] (best of n) "
        "| steps taken (mean) | scenario-steps/s | tdyn / diffrax (steps/s) |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    ends, targets = [], []
    for res in results:
        tdyn_rate = {row["batch"]: row["steps_per_s"] for row in res["rollouts"]}
        tdyn_end = {row["batch"]: row.get("front_axle_torque_end_Nm") for row in res["rollouts"]}
        for row in res["diffrax"]:
            tol = f"{row['rtol']:g}, {row['atol']:g}"
            if "error" in row:
                lines.append(f"| {res['dtype']} | {res['devices']} | {tol} | {row['batch']} | failed: {row['error']} "
                             "| | | | |")
                continue
            ratio = tdyn_rate[row["batch"]] / row["steps_per_s"]
            lines.append(f"| {res['dtype']} | {res['devices']} | {tol} | {row['batch']} | {row['first_s']:.2f} "
                         f"| {row['run_s']:.3f} ({row['runs']}) | {row['accepted_steps']:.0f} "
                         f"| {row['steps_per_s']:.3g} | {ratio:.1f}x |")
            if "front_axle_torque_end_Nm" in row:
                T = row["front_axle_torque_end_Nm"]
                vs_sp = f"{rel(T, sp['front_axle_torque_end_Nm']):.2e}" if sp else "-"
                ends.append(f"| diffrax {res['dtype']} ({tol}), batch 1 | {T:.4f} | {vs_sp} "
                            f"| {rel(T, tdyn_end[1]):.2e} |")
            if row["batch"] == TARGET_BATCH:
                verdict = "met" if ratio >= TARGET_VS_DIFFRAX else "not met"
                targets.append(f"- {res['dtype']}, {res['devices']} device(s), rtol, atol {tol}: {ratio:.1f}x "
                               f"({verdict})")
    if ends:
        lines += ["", f"| front-axle torque at t = {t_end:g} s | [N m] | rel. diff vs SciPy "
                  "| rel. diff vs tdyn (same dtype) |", "|---|---:|---:|---:|", *ends]
    if targets:
        lines += ["", f"Target tdyn >= {TARGET_VS_DIFFRAX:g}x diffrax at batch {TARGET_BATCH}:", *targets]
    return lines


def target_lines(results: list[dict]) -> list[str]:
    lines = []
    for res in results:
        for row in res["rollouts"]:
            if row["batch"] == TARGET_BATCH:
                verdict = "met" if row["steps_per_s"] >= TARGET_STEPS_PER_S else "not met"
                lines.append(f"- {res['dtype']}, {res['devices']} device(s): {row['steps_per_s']:.3g} ({verdict})")
    if lines:
        lines.insert(0, f"Target >= {TARGET_STEPS_PER_S:.0e} scenario-steps/s at batch {TARGET_BATCH}:")
    return lines


def report(args, results: list[dict]) -> str:
    """One section per drive source: throughput, SciPy, agreement, diffrax, target."""
    parts = []
    for drive in dict.fromkeys(res["drive"] for res in results):
        rs = [res for res in results if res["drive"] == drive]
        sp = next((res["scipy"] for res in rs if "scipy" in res), None)
        scipy_rate = rs[0]["n_steps"] / sp["wall_s"] if sp else None
        sections = [[f"## {drive} drive"], header(args, rs[0]), throughput_table(rs, scipy_rate)]
        if sp:
            sections.append(scipy_tables(rs, sp, scipy_rate, rs[0]["t_end_s"]))
        peers = [res for res in rs if "diffrax" in res]
        if peers:
            sections.append(diffrax_tables(peers, sp, rs[0]["t_end_s"]))
        sections += [[f"diffrax peer, {res['dtype']} on {res['devices']} device(s): {res['diffrax_skipped']}"]
                     for res in rs if "diffrax_skipped" in res]
        sections.append(target_lines(rs))
        parts.append("\n\n".join("\n".join(s) for s in sections if s))
    return "\n\n".join(parts)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker:
        print(json.dumps(measure(args)))
        return 0
    dtypes = ("float64", "float32") if args.dtype == "both" else (args.dtype,)
    results = [run_worker(args, dtype, devices, drive) for drive in args.drive.split(",")
               for devices in int_list(args.devices) for dtype in dtypes]
    print(report(args, [res for res in results if res["rollouts"]]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
