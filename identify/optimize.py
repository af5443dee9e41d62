"""Least-squares fitting (DESIGN 6): Levenberg-Marquardt on forward-mode Jacobians, optax optimisers,
vmapped multistart, a checkpoint every iteration.

Levenberg-Marquardt (Marquardt's scaling, Nielsen's damping update; Madsen, Nielsen & Tingleff,
"Methods for non-linear least squares problems", 2004, sections 3.2-3.3), bounded by projection
(Kanzow, Yamashita & Fukushima, J. Comput. Appl. Math. 172, 2004): the steps are taken in the box
coordinates v, where a field with two bounds is its position s = (theta - lo) / (hi - lo) in
[EPS, 1 - EPS] (the parameter itself, scaled) and every other coordinate is the optimiser's own x.
The logit transform x = logit(s) keeps the model inside the bounds, but a step taken in x near a
bound sees the flattened sigmoid (d theta / dx -> 0) and cannot come back; in v the Gauss-Newton
model is that of the parameter. With r, J_v at v and D = diag(J_v^T J_v), a coordinate at a bound
whose descent direction points out of the box is held (the active set); the rest solve
(J_v^T J_v + lambda D) dv = -J_v^T r, and v + dv is projected onto the box. Accept when the gain
ratio rho = (F(v) - F(v + dv)) / (L(0) - L(dv)) > 1e-4 (F = |r|^2 / 2, L the linear model), then
lambda *= max(1/3, 1 - (2 rho - 1)^3); otherwise lambda *= nu, nu *= 2. Every trial point is
evaluated with its Jacobian, so an accepted step costs one evaluation. All starts advance in lock
step through one vmapped evaluation. Each start stops for one of these reasons:
    "step": |dv * sqrt(D)| <= xtol * (|v * sqrt(D)| + xtol) on an accepted step;
    "cost": the actual and predicted relative reductions are both <= ftol;
    "gradient": max_j |g_j| / sqrt(D_j * 2F) <= gtol, g the projected gradient J_v^T r with the
        held coordinates' entries zero (the residual is orthogonal to J_v on the free set);
    "stalled": lambda > 1e16: no step reduces the cost;
    "max_iterations".

The fit state is a plain pytree of arrays (`FitState`), written after every iteration as JSON with
exact float round trips; a resumed fit re-evaluates the saved point and goes on with identical
arithmetic, so it ends where the uninterrupted fit ends.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from pathlib import Path
from typing import Callable

import jax
import numpy as np

from tdyn.identify.residuals import Problem, _evaluate, evaluate
from tdyn import files
from tdyn.params import ParamError

OPTIMIZERS = ("lm", "adam", "lbfgs")
ACCEPT = 1e-4
LAMBDA_MAX = 1e16
CHECKPOINT_STEPS = 50  # reverse mode (optax): rollout segments under jax.checkpoint
EPS = 1e-9  # the box of a bounded field in s = (theta - lo) / (hi - lo): [EPS, 1 - EPS]


@dataclasses.dataclass
class Options:
    optimizer: str = "lm"
    max_iterations: int = 100
    xtol: float = 1e-8
    ftol: float = 1e-8
    gtol: float = 1e-10
    lambda0: float = 1e-3
    learning_rate: float = 0.05  # adam, in the unconstrained space


@dataclasses.dataclass
class FitState:
    """Everything the next iteration needs, for S starts: x [S, K], lam, nu, cost [S], done [S],
    reason [S], iteration, history [iterations + 1][S] (the cost after each iteration)."""

    x: np.ndarray
    lam: np.ndarray
    nu: np.ndarray
    cost: np.ndarray
    done: np.ndarray
    reason: list
    iteration: int
    history: list
    opt_state: list | None = None  # optax: the flattened optimiser state

    def to_json(self, fingerprint: str) -> dict:
        return {"fingerprint": fingerprint, "x": self.x.tolist(), "lam": self.lam.tolist(), "nu": self.nu.tolist(),
                "cost": self.cost.tolist(), "done": self.done.tolist(), "reason": self.reason,
                "iteration": self.iteration, "history": self.history, "opt_state": self.opt_state}

    @classmethod
    def from_json(cls, d: dict) -> "FitState":
        return cls(np.array(d["x"], float), np.array(d["lam"], float), np.array(d["nu"], float),
                   np.array(d["cost"], float), np.array(d["done"], bool), list(d["reason"]), int(d["iteration"]),
                   [list(h) for h in d["history"]], d.get("opt_state"))


class ResumeError(ParamError):
    """A checkpoint that is missing or belongs to another fit (one line, about the argument "resume")."""


def fingerprint(problem: Problem, options: Options, X0: np.ndarray) -> str:
    """A hash of everything that determines the fit's path: data, vehicle, free set, options (but the
    iteration budget, which a resumed fit may raise), starts."""
    h = hashlib.sha256()
    for run in problem.dataset.runs:
        h.update(run.file.read_bytes())
    h.update((problem.dataset.root / "dataset.toml").read_bytes())
    opts = {k: v for k, v in dataclasses.asdict(options).items() if k != "max_iterations"}
    h.update(repr((problem.static, problem.dt_s, opts)).encode())
    leaves, treedef = jax.tree.flatten(problem.base)
    h.update(str(treedef).encode())
    for leaf in leaves:
        h.update(np.asarray(leaf).tobytes())
    h.update(np.asarray(X0, float).tobytes())
    h.update(np.asarray(problem.arrays.data).tobytes())
    return h.hexdigest()[:16]


def _cost(r):
    return 0.5 * np.sum(r * r, axis=-1)


def _box(problem: Problem, x):
    """Box coordinates v [S, K] of optimiser vectors x [S, K], dv/dx, and the box [lo, hi] [K]."""
    logit = np.zeros(x.shape[-1], bool)
    logit[:problem.n_phys] = [f.transform == "logit" for f in problem.static.free]
    s, t = 1.0 / (1.0 + np.exp(-x)), 1.0 / (1.0 + np.exp(x))
    v = np.where(logit, s, x)
    slope = np.where(logit, s * t, 1.0)
    return v, slope, np.where(logit, EPS, -np.inf), np.where(logit, 1.0 - EPS, np.inf), logit


def _from_box(v, logit):
    return np.where(logit, np.log(np.where(logit, v, 0.5)) - np.log1p(-np.where(logit, v, 0.5)), v)


def _gradient(J, r, v, lo, hi):
    """The projected gradient of F in box coordinates (J^T r with the held coordinates' entries
    zero) and the held coordinates: at a bound, with descent (-J^T r) pointing out of the box."""
    g = J.T @ r
    held = ((v <= lo * (1.0 + 1e-6)) & (g > 0)) | ((v >= hi - 1e-6 * EPS) & (g < 0))
    return np.where(held, 0.0, g), held


def _lm_step(J, r, v, lam, lo, hi):
    """The damped, projected Gauss-Newton step dv for one start in box coordinates, with the
    predicted reduction, the scaling D and the projected gradient (held coordinates do not move, so
    the predicted reduction is the same with it)."""
    A = J.T @ J
    g, held = _gradient(J, r, v, lo, hi)
    D = np.maximum(np.diag(A), 1e-12 * max(float(np.max(np.diag(A))), 1e-300))
    free = ~held
    dv = np.zeros_like(v)
    dv[free] = np.linalg.solve(A[np.ix_(free, free)] + lam * np.diag(D[free]), -g[free])
    dv = np.clip(v + dv, lo, hi) - v
    predicted = -(g @ dv + 0.5 * dv @ A @ dv)
    return dv, predicted, D, g


def _orthogonal(g, D, cost, gtol) -> bool:
    """MINPACK's gradient test: max_j |(J^T r)_j| / sqrt(D_j * 2F) <= gtol."""
    return bool(np.max(np.abs(g) / np.sqrt(D * 2.0 * max(cost, 1e-300))) <= gtol)


def _tests(options, x, dx, D, g, cost, new_cost, predicted):
    sq = np.sqrt(D)
    if np.linalg.norm(dx * sq) <= options.xtol * (np.linalg.norm(x * sq) + options.xtol):
        return "step"
    if cost > 0 and (cost - new_cost) <= options.ftol * cost and predicted <= options.ftol * cost:
        return "cost"
    if new_cost == 0.0 or _orthogonal(g, D, new_cost, options.gtol):
        return "gradient"
    return None


def levenberg_marquardt(problem: Problem, state: FitState, options: Options,
                        on_iteration: Callable[[FitState, float], None] | None = None):
    """Run LM from `state` until every start stops. Returns (state, r, J, y) at the final points
    (y: the model channels, as residuals.evaluate gives them)."""
    r, J, y = (np.array(a) for a in evaluate(problem, state.x))
    if not np.all(np.isfinite(r)):
        bad = [i for i in range(r.shape[0]) if not np.all(np.isfinite(r[i]))]
        raise FloatingPointError(f"the model is not finite at start(s) {bad}; check the vehicle file and bounds")
    state.cost = _cost(r)
    if not state.history:
        state.history.append(state.cost.tolist())
    while not np.all(state.done) and state.iteration < options.max_iterations:
        t0 = time.perf_counter()
        S = state.x.shape[0]
        v, slope, lo, hi, logit = _box(problem, state.x)
        trial = state.x.copy()
        steps = [None] * S
        for s in range(S):
            if not state.done[s]:
                steps[s] = _lm_step(J[s] / slope[s], r[s], v[s], state.lam[s], lo, hi)
                trial[s] = _from_box(v[s] + steps[s][0], logit)
        r_t, J_t, y_t = evaluate(problem, trial)
        cost_t = _cost(r_t)
        v_t, slope_t = _box(problem, trial)[:2]
        for s in range(S):
            if state.done[s]:
                continue
            dv, predicted, D, g = steps[s]
            ok = np.isfinite(cost_t[s]) and predicted > 0 and (state.cost[s] - cost_t[s]) > ACCEPT * predicted
            if ok:
                rho = (state.cost[s] - cost_t[s]) / predicted
                g_t = _gradient(J_t[s] / slope_t[s], r_t[s], v_t[s], lo, hi)[0]
                reason = _tests(options, v[s], dv, D, g_t, state.cost[s], cost_t[s], predicted)
                state.x[s], r[s], J[s], y[s], state.cost[s] = trial[s], r_t[s], J_t[s], y_t[s], cost_t[s]
                state.lam[s] *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                state.nu[s] = 2.0
            else:
                reason = "gradient" if _orthogonal(g, D, state.cost[s], options.gtol) else None
                state.lam[s] *= state.nu[s]
                state.nu[s] *= 2.0
                if reason is None and state.lam[s] > LAMBDA_MAX:
                    reason = "stalled"
            if reason:
                state.done[s], state.reason[s] = True, reason
        state.iteration += 1
        state.history.append(state.cost.tolist())
        if on_iteration:
            on_iteration(state, time.perf_counter() - t0)
    for s in range(state.x.shape[0]):
        if not state.done[s]:
            state.reason[s] = "max_iterations"
    return state, r, J, y


def optax_fit(problem: Problem, state: FitState, options: Options,
              on_iteration: Callable[[FitState, float], None] | None = None):
    """Minimise F = |r|^2 / 2 with optax from one start: adam, or L-BFGS with optax's zoom line
    search. The gradient is reverse mode (jax.value_and_grad), the cheap direction when there are
    many parameters, through rollouts in jax.checkpoint segments of CHECKPOINT_STEPS steps (memory
    ~N/K + K steps instead of N). Stops on "cost" (relative change <= ftol over 10 iterations), "gradient"
    (|grad|_inf <= gtol * max(F, 1)) or "max_iterations". Returns (state, r, J, y) like LM."""
    import jax
    import jax.numpy as jnp
    import optax

    if state.x.shape[0] != 1:
        raise ValueError(f"--optimizer {options.optimizer} runs one start; use --optimizer lm for --multistart")
    opt = optax.adam(options.learning_rate) if options.optimizer == "adam" else optax.lbfgs()
    static = dataclasses.replace(problem.static, checkpoint_steps=CHECKPOINT_STEPS)

    def cost(x, arrays):
        r, _ = _evaluate(static, x, arrays, with_jacobian=False)
        return 0.5 * jnp.sum(r * r)

    @jax.jit
    def update(x, opt_state, arrays):
        v, g = jax.value_and_grad(cost)(x, arrays)
        if options.optimizer == "adam":
            updates, opt_state = opt.update(g, opt_state, x)
        else:
            updates, opt_state = opt.update(g, opt_state, x, value=v, grad=g, value_fn=lambda z: cost(z, arrays))
        return optax.apply_updates(x, updates), opt_state, v, g

    x = jnp.asarray(state.x[0])
    template = opt.init(x)
    leaves, treedef = jax.tree.flatten(template)
    opt_state = template if state.opt_state is None else jax.tree.unflatten(
        treedef, [jnp.asarray(np.array(v, dtype=np.asarray(t).dtype)) for v, t in zip(state.opt_state, leaves)])
    if not state.history:
        state.history.append([float(cost(x, problem.arrays))])
    while not state.done[0] and state.iteration < options.max_iterations:
        t0 = time.perf_counter()
        x, opt_state, v, g = update(x, opt_state, problem.arrays)
        state.x = np.asarray(x)[None, :].copy()
        state.cost = np.array([float(cost(x, problem.arrays))])
        state.iteration += 1
        state.history.append(state.cost.tolist())
        state.opt_state = [np.asarray(leaf).tolist() for leaf in jax.tree.leaves(opt_state)]
        if float(jnp.max(jnp.abs(g))) <= options.gtol * max(float(v), 1.0):
            state.done[0], state.reason[0] = True, "gradient"
        elif len(state.history) > 10 and abs(state.history[-11][0] - state.cost[0]) <= options.ftol * state.cost[0]:
            state.done[0], state.reason[0] = True, "cost"
        if on_iteration:
            on_iteration(state, time.perf_counter() - t0)
    if not state.done[0]:
        state.reason[0] = "max_iterations"
    r, J, y = evaluate(problem, state.x)
    return state, r, J, y


def initial_state(X0: np.ndarray, options: Options) -> FitState:
    S = X0.shape[0]
    return FitState(np.array(X0, float), np.full(S, options.lambda0), np.full(S, 2.0), np.full(S, math.inf),
                    np.zeros(S, bool), [""] * S, 0, [])


def run(problem: Problem, X0: np.ndarray, options: Options, checkpoint: Path | None = None, resume: bool = False,
        on_iteration: Callable[[FitState, float], None] | None = None):
    """Fit from the starts X0 [S, K], checkpointing to `checkpoint` after every iteration (and
    resuming from it when asked). Returns (state, r, J, y) at the final points of every start."""
    key = fingerprint(problem, options, X0)
    state = initial_state(X0, options)
    if resume:
        if checkpoint is None or not checkpoint.is_file():
            raise ResumeError(f"found no checkpoint at {checkpoint}; run the fit afresh first", "resume")
        saved = json.loads(checkpoint.read_text())
        if saved.get("fingerprint") != key:
            raise ResumeError(f"found {checkpoint} of a different fit (dataset, vehicle, free set or options "
                              "changed); start the fit afresh", "resume")
        state = FitState.from_json(saved)

    def step(st: FitState, seconds: float):
        if checkpoint is not None:
            files.write_json(checkpoint, st.to_json(key))
        if on_iteration:
            on_iteration(st, seconds)

    if checkpoint is not None and not resume:
        files.write_json(checkpoint, state.to_json(key))
    fit = levenberg_marquardt if options.optimizer == "lm" else optax_fit
    return fit(problem, state, options, step)


def same_optimum(state: FitState, theta: np.ndarray, rtol_cost: float = 1e-6, rtol_theta: float = 1e-3) -> np.ndarray:
    """Which starts reached the best start's optimum: cost within rtol_cost (relative, or 1e-12
    absolute) and every physical parameter within rtol_theta of the best's."""
    best = int(np.argmin(state.cost))
    c0 = state.cost[best]
    near_cost = np.abs(state.cost - c0) <= rtol_cost * abs(c0) + 1e-12
    scale = np.maximum(np.abs(theta[best]), 1e-12)
    near_theta = np.all(np.abs(theta - theta[best]) <= rtol_theta * scale + 1e-9, axis=1)
    return near_cost & near_theta
