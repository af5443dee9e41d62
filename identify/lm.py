"""Levenberg-Marquardt on forward-mode Jacobians, bounded by projection, all starts in lock step
(docs/model.md section 6), as an init / step pair on the fit state (identify.fit_state).

Marquardt's scaling, Nielsen's damping update (Madsen, Nielsen & Tingleff, "Methods for non-linear
least squares problems", 2004, sections 3.2-3.3), bounded by projection (Kanzow, Yamashita &
Fukushima, J. Comput. Appl. Math. 172, 2004): the steps are taken in the box coordinates v, where a
field with two bounds is its position s = (theta - lo) / (hi - lo) in [EPS, 1 - EPS] (the parameter
itself, scaled) and every other coordinate is the optimiser's own x. The logit transform
x = logit(s) keeps the model inside the bounds, but a step taken in x near a bound sees the
flattened sigmoid (d theta / dx -> 0) and cannot come back; in v the Gauss-Newton model is that of
the parameter. With r, J_v at v and D = diag(J_v^T J_v), a coordinate at a bound whose descent
direction points out of the box is held (the active set); the rest solve
(J_v^T J_v + lambda D) dv = -J_v^T r, and v + dv is projected onto the box. Accept when the gain
ratio rho = (F(v) - F(v + dv)) / (L(0) - L(dv)) > ACCEPT (F = |r|^2 / 2 [-], L the linear model),
then lambda *= max(1/3, 1 - (2 rho - 1)^3); otherwise lambda *= nu, nu *= 2. Every trial point is
evaluated with its Jacobian, so an accepted step costs one evaluation. All starts advance in lock
step through one vmapped evaluation. Each start stops for one of these reasons:
    "step": |dv * sqrt(D)| <= xtol * (|v * sqrt(D)| + xtol) on an accepted step;
    "cost": the actual and predicted relative reductions are both <= ftol;
    "gradient": max_j |g_j| / sqrt(D_j * 2F) <= gtol, g the projected gradient J_v^T r with the
        held coordinates' entries zero (the residual is orthogonal to J_v on the free set);
    "stalled": lambda > LAMBDA_MAX: no step reduces the cost;
    "max_iterations" (given by the driver, identify.optimize.run).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tdyn.identify.fit_state import FitState, Optimizer, next_iteration
from tdyn.identify.residuals import Problem, evaluate

ACCEPT = 1e-4
LAMBDA_MAX = 1e16
EPS = 1e-9  # the box of a bounded field in s = (theta - lo) / (hi - lo): [EPS, 1 - EPS]


def _cost(r):
    """F = |r|^2 / 2 [-] of residuals r [..., n] (in units of their noise)."""
    return 0.5 * np.sum(r * r, axis=-1)


def _box(problem: Problem, x):
    """Box coordinates v [S, K] of optimiser vectors x [S, K], dv/dx, the box [lo, hi] [K] and which
    coordinates are logit-transformed [K]: v = sigmoid(x) for those, v = x for the rest."""
    logit = np.zeros(x.shape[-1], bool)
    logit[:problem.n_phys] = [f.transform == "logit" for f in problem.static.free]
    s, t = 1.0 / (1.0 + np.exp(-x)), 1.0 / (1.0 + np.exp(x))
    v = np.where(logit, s, x)
    slope = np.where(logit, s * t, 1.0)
    return v, slope, np.where(logit, EPS, -np.inf), np.where(logit, 1.0 - EPS, np.inf), logit


def _from_box(v, logit):
    """The optimiser vector of box coordinates v: x = logit(v) where logit, else v."""
    return np.where(logit, np.log(np.where(logit, v, 0.5)) - np.log1p(-np.where(logit, v, 0.5)), v)


def _gradient(J, r, v, lo, hi):
    """The projected gradient of F in box coordinates (J^T r with the held coordinates' entries
    zero) and the held coordinates: at a bound, with descent (-J^T r) pointing out of the box."""
    g = J.T @ r
    held = ((v <= lo * (1.0 + 1e-6)) & (g > 0)) | ((v >= hi - 1e-6 * EPS) & (g < 0))
    return np.where(held, 0.0, g), held


def _damped_step(J, r, v, lam, lo, hi):
    """The damped, projected Gauss-Newton step dv for one start in box coordinates, with the
    predicted reduction L(0) - L(dv), the scaling D and the projected gradient (held coordinates do
    not move, so the predicted reduction is the same with it)."""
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
    """The stop reason after an accepted step ("step", "cost", "gradient"), or None."""
    sq = np.sqrt(D)
    if np.linalg.norm(dx * sq) <= options.xtol * (np.linalg.norm(x * sq) + options.xtol):
        return "step"
    if cost > 0 and (cost - new_cost) <= options.ftol * cost and predicted <= options.ftol * cost:
        return "cost"
    if new_cost == 0.0 or _orthogonal(g, D, new_cost, options.gtol):
        return "gradient"
    return None


def _init(problem: Problem, state: FitState) -> FitState:
    """Evaluate r, J, y and the cost at the state's x (a fresh start or a checkpoint's point)."""
    r, J, y = (np.array(a) for a in evaluate(problem, state.x))
    if not np.all(np.isfinite(r)):
        bad = [i for i in range(r.shape[0]) if not np.all(np.isfinite(r[i]))]
        raise FloatingPointError(f"the model is not finite at start(s) {bad}; check the vehicle file and bounds")
    cost = _cost(r)
    history = state.history if len(state.history) else cost[None, :]
    return dataclasses.replace(state, cost=cost, history=history, r=r, J=J, y=y)


def _step(problem: Problem, options, state: FitState) -> FitState:
    """One iteration: a damped step for every running start, the trial points evaluated in one
    batch, each accepted or refused by its gain ratio."""
    v, slope, lo, hi, logit = _box(problem, state.x)
    running = np.flatnonzero(~state.done)
    trial, steps = state.x.copy(), {}
    for s in running:
        steps[s] = _damped_step(state.J[s] / slope[s], state.r[s], v[s], state.lam[s], lo, hi)
        trial[s] = _from_box(v[s] + steps[s][0], logit)
    r_t, J_t, y_t = evaluate(problem, trial)
    cost_t = _cost(r_t)
    v_t, slope_t = _box(problem, trial)[:2]
    new = {k: np.array(getattr(state, k)) for k in ("x", "r", "J", "y", "cost", "lam", "nu", "done")}
    reason = list(state.reason)
    for s in running:
        dv, predicted, D, g = steps[s]
        cost = state.cost[s]
        if np.isfinite(cost_t[s]) and predicted > 0 and (cost - cost_t[s]) > ACCEPT * predicted:
            rho = (cost - cost_t[s]) / predicted
            g_t = _gradient(J_t[s] / slope_t[s], r_t[s], v_t[s], lo, hi)[0]
            reason[s] = _tests(options, v[s], dv, D, g_t, cost, cost_t[s], predicted)
            for k, value in (("x", trial), ("r", r_t), ("J", J_t), ("y", y_t), ("cost", cost_t)):
                new[k][s] = value[s]
            new["lam"][s] *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            new["nu"][s] = 2.0
        else:
            reason[s] = "gradient" if _orthogonal(g, D, cost, options.gtol) else None
            new["lam"][s] *= new["nu"][s]
            new["nu"][s] *= 2.0
            if reason[s] is None and new["lam"][s] > LAMBDA_MAX:
                reason[s] = "stalled"
        new["done"][s] = bool(reason[s])
        reason[s] = reason[s] or state.reason[s]
    return next_iteration(state, reason=tuple(reason), **new)


def levenberg_marquardt(problem: Problem, options) -> Optimizer:
    """LM on `problem` with the tolerances of `options` (identify.optimize.Options: xtol, ftol,
    gtol): init evaluates the state's point, step takes one iteration of every running start."""
    return Optimizer(lambda state: _init(problem, state), lambda state: _step(problem, options, state))
