"""Least-squares fitting (DESIGN 6): Levenberg-Marquardt on forward-mode Jacobians, optax optimisers,
vmapped multistart, a checkpoint every iteration.

Levenberg-Marquardt (Marquardt's scaling, Nielsen's damping update; Madsen, Nielsen & Tingleff,
"Methods for non-linear least squares problems", 2004, sections 3.2-3.3): with r, J at x and
D = diag(J^T J), solve (J^T J + lambda D) dx = -J^T r; accept when the gain ratio
rho = (F(x) - F(x + dx)) / (L(0) - L(dx)) > 1e-4 (F = |r|^2 / 2, L the linear model), then
lambda *= max(1/3, 1 - (2 rho - 1)^3); otherwise lambda *= nu, nu *= 2. Every trial point is
evaluated with its Jacobian, so an accepted step costs one evaluation. All starts advance in lock
step through one vmapped evaluation. Each start stops for one of these reasons:
    "step": |dx * sqrt(D)| <= xtol * (|x * sqrt(D)| + xtol) on an accepted step;
    "cost": the actual and predicted relative reductions are both <= ftol;
    "gradient": max_j |(J^T r)_j| / sqrt(D_j * 2F) <= gtol (the residual is orthogonal to J);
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

from identify.residuals import Problem, _evaluate, evaluate
from tdyn import files

OPTIMIZERS = ("lm", "adam", "lbfgs")
ACCEPT = 1e-4
LAMBDA_MAX = 1e16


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


class ResumeError(ValueError):
    """A checkpoint that does not belong to this fit (one line)."""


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


def _lm_step(J, r, x, lam):
    """The damped Gauss-Newton step for one start, with the predicted reduction and scaling."""
    A = J.T @ J
    g = J.T @ r
    D = np.maximum(np.diag(A), 1e-12 * max(float(np.max(np.diag(A))), 1e-300))
    dx = np.linalg.solve(A + lam * np.diag(D), -g)
    predicted = -(g @ dx + 0.5 * dx @ A @ dx)
    return dx, predicted, D, g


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
        trial = state.x.copy()
        steps = [None] * S
        for s in range(S):
            if not state.done[s]:
                steps[s] = _lm_step(J[s], r[s], state.x[s], state.lam[s])
                trial[s] = state.x[s] + steps[s][0]
        r_t, J_t, y_t = evaluate(problem, trial)
        cost_t = _cost(r_t)
        for s in range(S):
            if state.done[s]:
                continue
            dx, predicted, D, g = steps[s]
            ok = np.isfinite(cost_t[s]) and predicted > 0 and (state.cost[s] - cost_t[s]) > ACCEPT * predicted
            if ok:
                rho = (state.cost[s] - cost_t[s]) / predicted
                reason = _tests(options, state.x[s], dx, D, J_t[s].T @ r_t[s], state.cost[s], cost_t[s], predicted)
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
    many parameters. Stops on "cost" (relative change <= ftol over 10 iterations), "gradient"
    (|grad|_inf <= gtol * max(F, 1)) or "max_iterations". Returns (state, r, J, y) like LM."""
    import jax
    import jax.numpy as jnp
    import optax

    if state.x.shape[0] != 1:
        raise ValueError(f"--optimizer {options.optimizer} runs one start; use --optimizer lm for --multistart")
    opt = optax.adam(options.learning_rate) if options.optimizer == "adam" else optax.lbfgs()
    static = problem.static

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
            raise ResumeError(f"--resume: no checkpoint at {checkpoint}; run the fit without --resume first")
        saved = json.loads(checkpoint.read_text())
        if saved.get("fingerprint") != key:
            raise ResumeError(f"--resume: {checkpoint} belongs to a different fit (dataset, vehicle, free set or "
                              "options changed); run without --resume to start over")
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
