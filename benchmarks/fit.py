"""Calibration cost of tdyn's Levenberg-Marquardt against SciPy's and MuJoCo's least squares, and what
one Jacobian of the fit costs in forward mode, finite differences and reverse mode (docs/model.md section 6).

    python benchmarks/fit.py [--quick] [--dataset DIR] [--free NAME ...] [--max-iterations N]
                             [--solvers tdyn,scipy,mujoco] [--scipy-method trf|lm]
                             [--mujoco-batch vmap|loop] [--reverse-steps 25,50] [--reverse-timeout-s 300]

The problem is the one `tdyn fit DIR` solves: `identify.job.prepare(DIR, FitConfig(free=...))` with
the default FitConfig (default free set of the vehicle's ground type, one sensor offset per
time-series run, no gain, no Huber, no priors), which gives the batched problem and the start X0
[1, K] in the unconstrained optimiser space (K = P physical parameters + the nuisance parameters).
Default dataset: the shipped synthetic campaign data/ewh35/campaign. Every solver minimises the same
cost F = |r|^2 / 2 of the same residual function from the same X0:

1. Calibration. Each solver runs in a fresh process (nothing compiled before it starts, JAX's
   persistent compilation cache switched off), so its wall time includes its own compiles; the time
   of `prepare` (loading and batching the data, the same for all) is reported apart and not
   included. Wall time runs from the solver call to its return.
   - tdyn: `identify.optimize.run(problem, X0, Options())`: Levenberg-Marquardt where every trial
     point is evaluated with its Jacobian, `residuals.evaluate(problem, X, with_jacobian=True)`
     (forward mode through the rollouts for the P physical columns, closed form for the nuisance
     columns). Iterations and Jacobian evaluations are counted.
   - SciPy: `scipy.optimize.least_squares(fun, x0, method="trf", jac="2-point", x_scale="jac")` with
     fun(x) = residuals.evaluate(problem, x[None], with_jacobian=False)[0][0]: one jitted residual
     evaluation (one rollout of every run) per call, K + 1 calls per forward-difference Jacobian.
     Default tolerances (ftol = xtol = gtol = 1e-8). Every call of fun is counted (SciPy's own
     nfev leaves out the finite-difference calls of "trf").
   - MuJoCo: `mujoco.minimize.least_squares(x0, residual, x_scale="jac")` with its own forward
     finite-difference Jacobian and default tolerances. Its residual maps columns x [K, k] to
     residuals [n, k] and gets all K perturbed points of a Jacobian in one call; with
     --mujoco-batch vmap (default) such a call is ONE vmapped evaluation residuals.evaluate(problem,
     x.T, with_jacobian=False) of k points (a second compile, for the batch of K), with loop it is k
     calls of the same single-point function as SciPy's. Skipped with a note when mujoco is not
     installed.
   The compile time inside each wall time is estimated per compiled shape as (first call) - (median
   of the later calls of that shape), and the wall time less it is shown too (what a second run with a
   warm compilation cache would take, the persistent cache of the `tdyn` CLI). Iterations: tdyn's
   state.iteration, SciPy "trf" nfev - 1 (one trial point per iteration), MuJoCo its trace length - 1.
   Each baseline's final cost is compared with tdyn's, (F_baseline - F_tdyn) / F_tdyn, all costs
   re-evaluated by the same residual function, and its physical parameters with tdyn's (max relative
   difference).
2. Jacobian cost at X0 (one process, each function compiled by a first call that is timed apart):
   one residual evaluation (with_jacobian=False, the unit, "1 rollout"), the forward-mode Jacobian
   (with_jacobian=True), a forward finite-difference Jacobian of all K columns (K + 1 single-point
   evaluations, as SciPy's "2-point"; and one vmapped evaluation of the K + 1 points, as MuJoCo's
   vmap batch). They are timed in interleaved rounds (each round: 5 residual evaluations, then one
   of each Jacobian; 4 rounds, quick 2), so a changing load on a shared machine falls on all alike;
   the median is the figure, the min is printed beside it, and the cost in rollouts is the median
   over the median of one residual evaluation. A reverse-mode Jacobian of the P physical columns,
   `jax.jit(jax.jacrev(u -> residuals._evaluate(problem.static, x(u), problem.arrays,
   with_jacobian=False)[0]))` with the nuisance entries of x held at X0, runs in its own process,
   killed when it passes --reverse-timeout-s (default 300 s; twice that on a short horizon, which
   times several calls) or the memory limit (70% of the memory available at start); it is tried on
   the full horizon (not with --quick) and timed on the shorter horizons of --reverse-steps (the
   first steps of every run: the driver inputs, data and masks cut to that many samples), where one
   evaluation and the forward-mode Jacobian are timed in the same interleaved rounds (2 rounds: 5
   evaluations, 3 forward Jacobians, 1 reverse), so each cost is a multiple of a rollout of the same
   horizon; the full-horizon reverse cost is then extrapolated from the longest of them in proportion
   to the residual rows (labelled as an estimate). The forward-mode Jacobian's physical
   columns are checked against central finite differences (step eps^(1/3) max(1, |u_j|), 2P
   evaluations): the error of column j is max_i |J_ij - D_ij| / max_i |J_ij|, and the largest over
   j is printed; on the short horizons the reverse-mode Jacobian is checked against forward mode the
   same way.

All in float64 with the CPU cores exposed as JAX devices (the batch of runs is sharded over them), as
the `tdyn fit` entry point sets it. The machine may be shared: the load average at the start of each
process is printed with its figures.
"""

from __future__ import annotations

import os

if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + f" --xla_force_host_platform_device_count={os.cpu_count() or 1}").strip()

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_enable_compilation_cache", False)  # every compile counts in the wall time

import argparse
import dataclasses
import datetime
import io
import json
import math
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from machine import cpu_name, git_revision, shown

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DATASET = ROOT / "data" / "ewh35" / "campaign"
QUICK_FREE = ("ground.K_m", "ground.f_r")
QUICK_MAX_ITERATIONS = 5
MEMORY_FRACTION = 0.7
SOLVERS = ("tdyn", "scipy", "mujoco")


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"smoke run: --free {' '.join(QUICK_FREE)}, at most {QUICK_MAX_ITERATIONS} iterations, "
                         "reverse mode on 20 steps only")
    ap.add_argument("--dataset", type=Path, default=DATASET, help="dataset folder (default data/ewh35/campaign)")
    ap.add_argument("--free", nargs="+", metavar="NAME", help="free parameters (default: the FitConfig default)")
    ap.add_argument("--max-iterations", type=int,
                    help="iteration limit of every solver (default: each solver's own default; quick: 5)")
    ap.add_argument("--solvers", default=",".join(SOLVERS), help="comma-separated subset of tdyn,scipy,mujoco")
    ap.add_argument("--scipy-method", choices=("trf", "lm"), default="trf")
    ap.add_argument("--mujoco-batch", choices=("vmap", "loop"), default="vmap",
                    help="how MuJoCo's batched residual calls are evaluated (default vmap)")
    ap.add_argument("--reverse-steps", help="comma-separated short horizons [steps] for reverse mode "
                                            "(default 25,50; quick: 20)")
    ap.add_argument("--reverse-timeout-s", type=float, default=300.0,
                    help="kill the full-horizon reverse-mode Jacobian after this long (default 300)")
    ap.add_argument("--no-jacobian", action="store_true", help="skip part 2 (Jacobian cost)")
    ap.add_argument("--no-fit", action="store_true", help="skip part 1 (calibration)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.quick:
        args.free = args.free or list(QUICK_FREE)
        args.max_iterations = args.max_iterations or QUICK_MAX_ITERATIONS
    if args.reverse_steps is None:
        args.reverse_steps = "20" if args.quick else "25,50"
    return args


# ---------------------------------------------------------------------------------------- worker


def prepare(args):
    """(problem, X0, seconds) of identify.job.prepare with the default FitConfig (and --free)."""
    from tdyn.identify import job

    t0 = time.perf_counter()
    config = job.FitConfig(free=tuple(args.free) if args.free else None)
    problem, X0 = job.prepare(args.dataset, config)
    return problem, np.asarray(X0, float), time.perf_counter() - t0


def cost_of(r) -> float:
    r = np.asarray(r, float)
    return float(0.5 * r @ r)


class Timed:
    """Wraps a function: counts its calls and records each call's wall time under a shape key."""

    def __init__(self, fn, key=lambda *a, **k: ()):
        self.fn, self.key = fn, key
        self.times: dict = {}

    def __call__(self, *a, **k):
        t0 = time.perf_counter()
        out = self.fn(*a, **k)
        self.times.setdefault(str(self.key(*a, **k)), []).append(time.perf_counter() - t0)
        return out

    @property
    def calls(self) -> int:
        return sum(len(v) for v in self.times.values())

    def compile_estimate(self) -> float:
        """Sum over shapes of (first call) - (median of the later calls): the compile time."""
        total = 0.0
        for ts in self.times.values():
            rest = float(np.median(ts[1:])) if len(ts) > 1 else 0.0
            total += max(ts[0] - rest, 0.0)
        return total

    def per_call(self) -> dict:
        return {k: {"calls": len(v), "first_s": v[0], "median_later_s": float(np.median(v[1:])) if len(v) > 1 else None}
                for k, v in self.times.items()}


def theta_of(problem, x) -> list:
    from tdyn.identify import parameters

    return np.asarray(parameters.to_theta(problem.static.free, np.asarray(x)[None, :problem.n_phys]))[0].tolist()


def single_point_fun(problem):
    from tdyn.identify import residuals

    def fun(x):
        return np.asarray(residuals.evaluate(problem, np.asarray(x, float)[None], with_jacobian=False)[0][0])

    return fun


def worker_tdyn(args, problem, X0) -> dict:
    from tdyn.identify import lm, optimize, residuals

    options = optimize.Options()
    if args.max_iterations:
        options = dataclasses.replace(options, max_iterations=args.max_iterations)
    timed = Timed(residuals.evaluate, key=lambda problem, X, with_jacobian=True: (np.shape(X), with_jacobian))
    lm.evaluate = timed  # identify.lm calls residuals.evaluate under this name

    def progress(state, seconds):
        sys.stderr.write(f"  tdyn LM iteration {state.iteration:3d}  cost {float(state.cost[0]):.10g}  "
                         f"lambda {float(state.lam[0]):.2g}  {seconds:.1f} s\n")

    t0 = time.perf_counter()
    state, r, _, _ = optimize.run(problem, X0, options, on_iteration=progress)
    wall = time.perf_counter() - t0
    x = np.asarray(state.x[0])
    return {"wall_s": wall, "cost": float(state.cost[0]), "cost_check": cost_of(r[0]),
            "iterations": int(state.iteration), "reason": state.reason[0], "jacobian_evals": timed.calls,
            "residual_evals": 0, "compile_s": timed.compile_estimate(), "calls": timed.per_call(),
            "x": x.tolist(), "theta": theta_of(problem, x), "max_iterations": options.max_iterations}


def worker_scipy(args, problem, X0) -> dict:
    import scipy
    from scipy.optimize import least_squares

    fun = Timed(single_point_fun(problem))
    kw = {}
    if args.max_iterations:
        # "trf" counts the iterations' own evaluations in max_nfev, "lm" the finite-difference ones too.
        kw["max_nfev"] = args.max_iterations * (1 if args.scipy_method == "trf" else X0.shape[1] + 1)
    t0 = time.perf_counter()
    res = least_squares(fun, X0[0], method=args.scipy_method, jac="2-point", x_scale="jac", **kw)
    wall = time.perf_counter() - t0
    r = single_point_fun(problem)(res.x)
    # "trf" evaluates one trial point per iteration (nfev, the first is x0); "lm" counts its FD calls in nfev.
    iterations = int(res.nfev) - 1 if args.scipy_method == "trf" else None
    return {"wall_s": wall, "cost": cost_of(r), "solver_cost": float(res.cost), "iterations": iterations,
            "nfev_scipy": int(res.nfev), "njev": int(res.njev) if res.njev is not None else None,
            "reason": f"status {res.status}: {res.message}", "residual_evals": fun.calls, "jacobian_evals": 0,
            "compile_s": fun.compile_estimate(), "calls": fun.per_call(), "x": res.x.tolist(),
            "theta": theta_of(problem, res.x), "version": scipy.__version__, "method": args.scipy_method}


def worker_mujoco(args, problem, X0) -> dict:
    try:
        import mujoco
        from mujoco import minimize
    except ImportError as e:
        return {"skipped": f"mujoco is not installed ({e}); pip install mujoco"}
    from tdyn.identify import residuals

    single = single_point_fun(problem)

    def residual_vmap(xs):
        return np.asarray(residuals.evaluate(problem, np.asarray(xs, float).T, with_jacobian=False)[0].T, np.float64)

    def residual_loop(xs):
        return np.stack([single(xs[:, j]) for j in range(xs.shape[1])], axis=1)

    if args.mujoco_batch == "vmap":
        residual = Timed(residual_vmap, key=lambda xs: np.shape(xs)[1])
    else:
        single = Timed(single)
        residual = Timed(residual_loop, key=lambda xs: np.shape(xs)[1])
    kw = {"max_iter": args.max_iterations} if args.max_iterations else {}
    log = io.StringIO()
    t0 = time.perf_counter()
    x, trace = minimize.least_squares(X0[0], residual, x_scale="jac", verbose=minimize.Verbosity.FINAL,
                                      output=log, **kw)
    wall = time.perf_counter() - t0
    points = sum(int(k) * len(v) for k, v in residual.times.items())
    timed_single = single if args.mujoco_batch == "loop" else residual
    x = np.asarray(x, float)
    message = " ".join(line.strip() for line in log.getvalue().splitlines() if line.startswith("Terminated"))
    return {"wall_s": wall, "cost": cost_of(single_point_fun(problem)(x)), "solver_cost": float(trace[-1].objective),
            "iterations": len(trace) - 1, "reason": message, "residual_evals": points, "residual_calls": residual.calls,
            "jacobian_evals": 0, "compile_s": timed_single.compile_estimate(), "calls": timed_single.per_call(),
            "x": x.tolist(), "theta": theta_of(problem, x), "version": mujoco.__version__, "batch": args.mujoco_batch}


def timed_call(call):
    t0 = time.perf_counter()
    out = jax.block_until_ready(call())
    return time.perf_counter() - t0, out


def column_error(J, D) -> float:
    """max_j max_i |J_ij - D_ij| / max_i |J_ij| over the columns j."""
    J, D = np.asarray(J), np.asarray(D)
    scale = np.maximum(np.max(np.abs(J), axis=0), 1e-300)
    return float(np.max(np.max(np.abs(J - D), axis=0) / scale))


def jacobian_functions(problem, x0):
    """One-point residual r(x), forward-mode Jacobian J(x) and the jitted reverse-mode Jacobian of the
    physical columns, all on problem's arrays."""
    import jax.numpy as jnp

    from tdyn.identify import residuals

    P = problem.n_phys
    static = problem.static
    rest = problem.expand(x0)[P:]

    def r_of_u(u, arrays):
        return residuals._evaluate(static, jnp.concatenate([u, rest]), arrays, with_jacobian=False)[0]

    jacrev = jax.jit(jax.jacrev(r_of_u))
    evaluate = lambda X, wj: residuals.evaluate(problem, X, with_jacobian=wj)
    return evaluate, (lambda: jacrev(jnp.asarray(x0[:P]), problem.arrays))


def interleaved(calls: dict, rounds: int) -> dict:
    """{name: [seconds]} of `rounds` rounds, each timing every call of calls = {name: (fn, repeats)}
    in turn, so a load that changes over time (a shared machine) falls on all of them alike."""
    times = {name: [] for name in calls}
    for _ in range(rounds):
        for name, (fn, repeats) in calls.items():
            for _ in range(repeats):
                times[name].append(timed_call(fn)[0])
    return times


def summary(times: dict, out: dict) -> None:
    """name_s (median), name_min_s, name_calls into out."""
    for name, ts in times.items():
        out[f"{name}_s"], out[f"{name}_min_s"], out[f"{name}_calls"] = float(np.median(ts)), min(ts), len(ts)


def fd_points(x0: np.ndarray) -> np.ndarray:
    """x0 and its K forward-difference neighbours (SciPy's "2-point" step, sqrt(eps) max(1, |x|))."""
    K = x0.size
    return np.stack([x0] + [x0 + np.eye(K)[j] * np.sqrt(np.finfo(float).eps) * max(1.0, abs(x0[j])) for j in range(K)])


def worker_jacobian(args, problem, X0) -> dict:
    evaluate, _ = jacobian_functions(problem, X0[0])
    x0 = X0[0]
    K, P = x0.size, problem.n_phys
    pts = fd_points(x0)
    out = {"K": K, "P": P}
    out["residual_first_s"], (r0, _) = timed_call(lambda: evaluate(X0, False))
    out["n_residuals"] = int(r0.shape[1])
    out["forward_first_s"], (_, J, _) = timed_call(lambda: evaluate(X0, True))
    J = np.asarray(J[0])
    out["fd_vmap_first_s"], _ = timed_call(lambda: evaluate(pts, False))
    times = interleaved({
        "residual": (lambda: evaluate(X0, False), 5),
        "forward": (lambda: evaluate(X0, True), 1),
        "fd_sequential": (lambda: [evaluate(p[None], False) for p in pts], 1),
        "fd_vmap": (lambda: evaluate(pts, False), 1),
    }, rounds=2 if args.quick else 4)
    summary(times, out)
    # Central differences of the physical columns.
    h = np.finfo(float).eps ** (1 / 3) * np.maximum(1.0, np.abs(x0[:P]))
    cols = []
    for j in range(P):
        e = np.zeros(K)
        e[j] = h[j]
        rp = evaluate((x0 + e)[None], False)[0][0]
        rm = evaluate((x0 - e)[None], False)[0][0]
        cols.append((rp - rm) / (2 * h[j]))
    D = np.stack(cols, axis=1)
    out["central_fd_error"] = column_error(J[:, :P], D)
    out["central_fd_error_per_column"] = (np.max(np.abs(J[:, :P] - D), axis=0)
                                          / np.maximum(np.max(np.abs(J[:, :P]), axis=0), 1e-300)).tolist()
    out["names"] = list(problem.names[:P])
    return out


def truncated(problem, steps: int):
    """The problem on the first `steps` samples of every run (time series; steady problems as they are)."""
    if problem.static.steady or steps is None or steps >= problem.arrays.data.shape[-1]:
        return problem
    a = problem.arrays
    arrays = dataclasses.replace(a, inputs=jax.tree.map(lambda v: v[:, :steps], a.inputs), data=a.data[..., :steps],
                                 mask=a.mask[..., :steps])
    return dataclasses.replace(problem, arrays=arrays, t=problem.t[:steps], n_steps=min(problem.n_steps, steps))


def worker_reverse(args, problem, X0) -> dict:
    """Reverse-mode Jacobian of the physical columns on the first --steps samples (None: all)."""
    prob = truncated(problem, args.steps)
    evaluate, jacrev = jacobian_functions(prob, X0[0])
    N = int(prob.arrays.data.shape[-1])
    P = prob.n_phys
    out = {"steps": N, "full": args.steps is None, "P": P}
    sys.stderr.write(f"  reverse mode on {N} steps: compiling and running jax.jacrev ...\n")
    out["reverse_first_s"], Jr = timed_call(jacrev)
    out["n_residuals"] = int(Jr.shape[0])
    if args.steps is None:
        return out  # one call at the full horizon is all the budget allows
    out["residual_first_s"], _ = timed_call(lambda: evaluate(X0, False))
    out["forward_first_s"], (_, J, _) = timed_call(lambda: evaluate(X0, True))
    summary(interleaved({"residual": (lambda: evaluate(X0, False), 5), "forward": (lambda: evaluate(X0, True), 3),
                         "reverse": (jacrev, 1)}, rounds=2), out)
    out["reverse_vs_forward_error"] = column_error(np.asarray(J[0])[:, :P], np.asarray(Jr))
    return out


def measure(args) -> dict:
    problem, X0, prep_s = prepare(args)
    head = {"worker": args.worker, "prepare_s": prep_s, "load_avg_1min": os.getloadavg()[0],
            "jax": jax.__version__, "devices": jax.device_count(), "device_kind": jax.devices()[0].device_kind,
            "K": int(X0.shape[1]), "P": problem.n_phys, "names": list(problem.names),
            "n_residuals": int(problem.arrays.data.size) + sum(f.prior_sd is not None for f in problem.static.free),
            "n_data": problem.n_data(), "runs": len(problem.labels), "steps": int(problem.arrays.data.shape[-1]),
            "dt_s": problem.dt_s, "steady": problem.static.steady}
    fn = {"tdyn": worker_tdyn, "scipy": worker_scipy, "mujoco": worker_mujoco, "jacobian": worker_jacobian,
          "reverse": worker_reverse}[args.worker]
    return {**head, **fn(args, problem, X0)}


# ---------------------------------------------------------------------------------------- driver


def mem_available_bytes() -> float:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024
    except OSError:
        pass
    return math.inf


def rss_bytes(pid: int) -> float:
    """Resident memory of a process and its children (by /proc), 0 once it is gone."""
    total = 0.0
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                total += float(line.split()[1]) * 1024
    except OSError:
        return 0.0
    return total


def run_worker(args, worker: str, steps: int | None = None, timeout_s: float | None = None) -> dict:
    """measure() in a fresh process; its last stdout line is the JSON. Killed past timeout_s or the
    memory limit, which is then reported in place of figures."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", worker, "--dataset", str(args.dataset),
           "--scipy-method", args.scipy_method, "--mujoco-batch", args.mujoco_batch]
    if args.quick:
        cmd.append("--quick")
    if args.free:
        cmd += ["--free", *args.free]
    if args.max_iterations:
        cmd += ["--max-iterations", str(args.max_iterations)]
    if steps is not None:
        cmd += ["--steps", str(steps)]
    limit = MEMORY_FRACTION * mem_available_bytes()
    sys.stderr.write(f"[fit.py] {worker}{'' if steps is None else f' ({steps} steps)'} ...\n")
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    peak, killed = 0.0, None
    while proc.poll() is None:
        peak = max(peak, rss_bytes(proc.pid))
        elapsed = time.perf_counter() - t0
        if timeout_s is not None and elapsed > timeout_s:
            killed = f"killed after {elapsed:.0f} s (limit {timeout_s:.0f} s)"
        elif peak > limit:
            killed = f"killed at {peak / 2**30:.1f} GiB resident (limit {limit / 2**30:.1f} GiB, {MEMORY_FRACTION:.0%} " \
                     "of the memory available at start)"
        if killed:
            proc.kill()
            proc.wait()
            break
        time.sleep(0.2)
    stdout = proc.stdout.read()
    elapsed = time.perf_counter() - t0
    if killed:
        return {"worker": worker, "killed": killed, "elapsed_s": elapsed, "peak_rss_gib": peak / 2**30}
    if proc.returncode != 0:
        return {"worker": worker, "failed": f"exit status {proc.returncode}", "elapsed_s": elapsed,
                "peak_rss_gib": peak / 2**30}
    out = json.loads(stdout.strip().splitlines()[-1])
    out["peak_rss_gib"] = peak / 2**30
    out["process_s"] = elapsed
    return out


def fmt(v, spec=".2f", none="-") -> str:
    return none if v is None else format(v, spec)


def header(args, first: dict) -> list[str]:
    import scipy

    try:
        import mujoco
        mj = f"mujoco {mujoco.__version__}"
    except ImportError:
        mj = "mujoco not installed"
    problem = (f"{first['runs']} {'steady points' if first['steady'] else 'time-series runs'}, "
               f"{first['steps']} samples each at dt {first['dt_s'] * 1e3:g} ms, {first['n_residuals']} residual rows "
               f"({first['n_data']} unmasked data points and priors; the rest is masked padding); K = {first['K']} optimiser variables: P = {first['P']} "
               f"physical ({', '.join(first['names'][:first['P']])}) + {first['K'] - first['P']} nuisance")
    return [
        "## tdyn calibration cost (benchmarks/fit.py)",
        "",
        f"- date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}; tdyn {git_revision()}"
        f"{'; --quick' if args.quick else ''}",
        f"- machine: {platform.platform()}; {cpu_name()}; os.cpu_count() = {os.cpu_count()}; "
        f"{first['devices']} JAX {first['device_kind']} devices",
        f"- software: Python {platform.python_version()}, jax {first['jax']}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}, {mj}",
        f"- dataset: {shown(args.dataset)}; {problem}",
        f"- `prepare` (load + batch, not in the wall times): {first['prepare_s']:.1f} s",
    ]


def rel(a: float, b: float) -> float:
    return (a - b) / abs(b)


def fit_tables(args, fits: dict) -> list[str]:
    td = fits.get("tdyn")
    ok_td = td is not None and "wall_s" in td
    lines = [
        "### 1. Calibration to convergence, compile included",
        "",
        "| solver | Jacobian | final cost F | vs tdyn (F - F_tdyn) / F_tdyn | max rel. diff of theta vs tdyn "
        "| iterations | evaluations | wall [s] | of which compile [s] | wall / tdyn wall "
        "| wall - compile [s] | (wall - compile) / tdyn's | stop | load avg |",
        "|---|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---|---:|",
    ]
    notes = []
    labels = {"tdyn": ("tdyn LM (identify.optimize.run)", "forward mode"),
              "scipy": (f"scipy least_squares {args.scipy_method}", "2-point FD, x_scale=jac"),
              "mujoco": ("mujoco.minimize.least_squares", f"forward FD ({args.mujoco_batch}), x_scale=jac")}
    for name, res in fits.items():
        label, jac = labels[name]
        if "skipped" in res:
            notes.append(f"- {name}: skipped: {res['skipped']}")
            continue
        if "killed" in res or "failed" in res:
            notes.append(f"- {name}: {res.get('killed') or res.get('failed')} after {res['elapsed_s']:.0f} s")
            continue
        if name == "tdyn":
            evals = f"{res['jacobian_evals']} Jacobian (r + J)"
        elif name == "scipy":
            evals = f"{res['residual_evals']} residual (SciPy nfev {res['nfev_scipy']}, njev {res['njev']})"
        else:
            evals = f"{res['residual_evals']} residual points in {res['residual_calls']} calls"
        vs = "-" if name == "tdyn" or not ok_td else f"{rel(res['cost'], td['cost']):+.2e}"
        dth = "-"
        if name != "tdyn" and ok_td:
            a, b = np.asarray(res["theta"]), np.asarray(td["theta"])
            dth = f"{float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300))):.2e}"
        ratio = "1" if name == "tdyn" else (f"{res['wall_s'] / td['wall_s']:.2f}" if ok_td else "-")
        run_s = res["wall_s"] - res["compile_s"]
        run_ratio = "1" if name == "tdyn" else (f"{run_s / (td['wall_s'] - td['compile_s']):.2f}" if ok_td else "-")
        it = res["iterations"] if res["iterations"] is not None else "-"
        lines.append(f"| {label} | {jac} | {res['cost']:.10g} | {vs} | {dth} | {it} | {evals} | {res['wall_s']:.1f} "
                     f"| {res['compile_s']:.1f} | {ratio} | {run_s:.1f} | {run_ratio} | {res['reason']} "
                     f"| {res['load_avg_1min']:.2f} |")
    lines.append("")
    lines.append("Per compiled shape (first call = compile + run; the compile column is first - median later):")
    lines.append("")
    lines.append("| solver | shape | calls | first call [s] | median later call [s] |")
    lines.append("|---|---|---:|---:|---:|")
    for name, res in fits.items():
        for shape, c in res.get("calls", {}).items():
            lines.append(f"| {name} | {shape} | {c['calls']} | {c['first_s']:.2f} | {fmt(c['median_later_s'], '.3f')} |")
    if ok_td:
        lines += ["", "Estimates (physical parameters):", "",
                  "| parameter | " + " | ".join(n for n in fits if "theta" in fits[n]) + " |",
                  "|---|" + "---:|" * sum("theta" in fits[n] for n in fits)]
        for i, pname in enumerate(td["names"][:td["P"]]):
            lines.append(f"| {pname} | " + " | ".join(f"{fits[n]['theta'][i]:.8g}" for n in fits if "theta" in fits[n])
                         + " |")
    if notes:
        lines += [""] + notes
    return lines


def med(res: dict, name: str) -> str:
    """'median (min, n)' of an interleaved timing."""
    return f"{res[name + '_s']:.4g} ({res[name + '_min_s']:.4g}, {res[name + '_calls']})"


def jacobian_tables(jac: dict | None, reverse: list[dict]) -> list[str]:
    lines = ["### 2. Jacobian cost at X0", ""]
    if jac is not None and "residual_s" in jac:
        one = jac["residual_s"]
        K, P = jac["K"], jac["P"]
        lines += [
            f"K = {K} optimiser variables, P = {P} physical (tdyn's {K - P} nuisance columns are closed form), "
            f"{jac['n_residuals']} residual rows, {jac['steps']} steps per run; load avg {jac['load_avg_1min']:.2f}. "
            "Run times: median (min, calls) of interleaved rounds; cost in rollouts = median / median of one "
            "residual evaluation.",
            "",
            "| what | columns | first call [s] (compile + run) | run [s] median (min, n) | cost in rollouts |",
            "|---|---:|---:|---:|---:|",
            f"| one residual evaluation (with_jacobian=False) | - | {jac['residual_first_s']:.2f} "
            f"| {med(jac, 'residual')} | 1 |",
            f"| forward-mode Jacobian (with_jacobian=True) | {K} ({P} by jacfwd) | {jac['forward_first_s']:.2f} "
            f"| {med(jac, 'forward')} | {jac['forward_s'] / one:.1f} |",
            f"| forward FD, K + 1 = {K + 1} single-point evaluations | {K} | - "
            f"| {med(jac, 'fd_sequential')} | {jac['fd_sequential_s'] / one:.1f} |",
            f"| forward FD, one vmapped evaluation of K + 1 points | {K} | {jac['fd_vmap_first_s']:.2f} "
            f"| {med(jac, 'fd_vmap')} | {jac['fd_vmap_s'] / one:.1f} |",
        ]
        full = next((r for r in reverse if r.get("full_attempt")), None)
        if full is not None:
            if "reverse_first_s" in full:
                lines.append(f"| reverse-mode Jacobian (jacrev), full horizon | {P} | {full['reverse_first_s']:.2f} | - "
                             f"| {full['reverse_first_s'] / one:.0f} (first call, compile included) |")
            else:
                why = full.get("killed") or full.get("failed") or full.get("skipped")
                lines.append(f"| reverse-mode Jacobian (jacrev), full horizon | {P} | {why}, peak "
                             f"{full.get('peak_rss_gib', 0):.1f} GiB resident | - "
                             f"| > {full.get('elapsed_s', 0) / one:.0f} (time to the kill / rollout) |")
        lines += ["", f"Forward-mode physical columns against central finite differences: max column error "
                      f"{jac['central_fd_error']:.2e} (per column: "
                      + ", ".join(f"{n} {e:.1e}" for n, e in zip(jac["names"], jac["central_fd_error_per_column"]))
                      + ")."]
    elif jac is not None:
        lines.append(f"Jacobian worker: {jac.get('killed') or jac.get('failed')}")
    short = [r for r in reverse if not r.get("full_attempt")]
    if short:
        lines += ["", "Reverse mode on shorter horizons (the first steps of every run); each cost in rollouts of "
                      "the same horizon, run times median (min, n) of interleaved rounds:", "",
                  "| steps | residual rows | rollout [s] | forward-mode J [s] | forward in rollouts "
                  "| jacrev first call [s] | jacrev run [s] | jacrev in rollouts | jacrev vs forward, max column error "
                  "| peak memory [GiB] |",
                  "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in short:
            if "reverse_s" not in r:
                lines.append(f"| {r.get('steps_asked')} | - | - | - | - | {r.get('killed') or r.get('failed')} | - | - "
                             f"| - | {r.get('peak_rss_gib', 0):.1f} |")
                continue
            lines.append(f"| {r['steps']} | {r['n_residuals']} | {med(r, 'residual')} | {med(r, 'forward')} "
                         f"| {r['forward_s'] / r['residual_s']:.1f} | {r['reverse_first_s']:.1f} "
                         f"| {med(r, 'reverse')} | {r['reverse_s'] / r['residual_s']:.0f} "
                         f"| {r['reverse_vs_forward_error']:.1e} | {r['peak_rss_gib']:.1f} |")
        done = [r for r in short if "reverse_s" in r]
        if jac is not None and "residual_s" in jac and done:
            r = done[-1]
            est = r["reverse_s"] / r["residual_s"] * jac["n_residuals"] / r["n_residuals"]
            lines += ["", f"Extrapolated to the full horizon (reverse mode pulls back one cotangent per residual row, "
                          f"so its cost in rollouts grows with the rows): about {est:.0f} rollouts = "
                          f"{est * jac['residual_s']:.0f} s per Jacobian, against "
                          f"{jac['forward_s'] / jac['residual_s']:.1f} rollouts in forward mode (an estimate from "
                          f"{r['steps']} steps, not a measurement)."]
    return lines


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker:
        if args.worker == "reverse" and args.steps == 0:
            args.steps = None
        print(json.dumps(measure(args)))
        return 0
    solvers = [s for s in args.solvers.split(",") if s]
    for s in solvers:
        if s not in SOLVERS:
            raise SystemExit(f"--solvers: unknown solver {s!r} (tdyn, scipy, mujoco)")
    fits = {s: run_worker(args, s) for s in solvers} if not args.no_fit else {}
    jac, reverse = None, []
    if not args.no_jacobian:
        jac = run_worker(args, "jacobian")
        for steps in [int(s) for s in args.reverse_steps.split(",") if s]:
            r = run_worker(args, "reverse", steps=steps, timeout_s=2 * args.reverse_timeout_s)
            r["steps_asked"] = steps
            reverse.append(r)
        if not args.quick:
            r = run_worker(args, "reverse", steps=0, timeout_s=args.reverse_timeout_s)
            r["full_attempt"] = True
            reverse.append(r)
    first = next((r for r in [*fits.values(), jac] if r and "prepare_s" in r), None)
    if first is None:
        print("no worker finished:", json.dumps([*fits.values(), jac], indent=1))
        return 1
    sections = [header(args, first)]
    if fits:
        sections.append(fit_tables(args, fits))
    if jac is not None:
        sections.append(jacobian_tables(jac, reverse))
    print("\n\n".join("\n".join(s) for s in sections))
    return 0


if __name__ == "__main__":
    sys.exit(main())
