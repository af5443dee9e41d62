"""Profile-likelihood intervals of the physical parameters (`tdyn fit --profile`; docs/model.md section
6.11), beside the Wald intervals of section 6.6.

For parameter i, in the optimiser's coordinate u_i (the transform of section 6.1), the profile points
are u_i = u^_i + z se(u_i) for z in Z_GRID; at each the other coordinates are re-optimised with u_i
held: they start at the linearised conditional optimum x_o = x^_o - A_oo^-1 A_oi (u_i - u^_i) and
take ITERATIONS damped Gauss-Newton steps (A = J^T J, damping 1e-6 diag(A)), keeping the lowest
cost F = |r|^2/2 found. All points of a parameter are one vmapped evaluation (residuals.evaluate,
the starts' batch axis: one compile for every parameter). The profile statistic

    D(u_i) = 2 (F_profile(u_i) - F^) / kappa_i,     kappa_i = C_u,ii / (A^+)_ii

scales the likelihood ratio by the ratio of the fit's (Newey-West) variance to the curvature's
(the two agree for white residuals at sigma_Nm; under correlated or larger residuals the ratio
keeps the profile interval as honest as the Wald one to first order, Chandler & Bate, Biometrika 94,
2007). The 95 % interval is {u_i : D <= 3.84}, its ends found by linear interpolation of D between
the points and mapped to theta; an end beyond the outermost point is reported as that point's
value with open = true. A profile interval unlike the Wald interval says the model is nonlinear in
that parameter over its interval, and the profile's is then the one to trust.
"""

from __future__ import annotations

import numpy as np

from tdyn.identify import parameters as prm
from tdyn.identify import residuals

Z_GRID = np.array([-4.0, -3.0, -2.0, -1.0, 1.0, 2.0, 3.0, 4.0])
ITERATIONS = 3
CHI2_95 = 3.841458820694124


def _steps(problem, X, i: int, iterations: int):
    """Re-optimise every row of X [M, K] with coordinate i held: (lowest cost [M], its x [M, K])."""
    best_cost, best_x = np.full(X.shape[0], np.inf), X.copy()
    for it in range(iterations + 1):
        r, J, _ = residuals.evaluate(problem, X)
        cost = 0.5 * np.sum(r * r, axis=1)
        better = cost < best_cost
        best_cost, best_x = np.where(better, cost, best_cost), np.where(better[:, None], X, best_x)
        if it == iterations:
            break
        keep = np.arange(X.shape[1]) != i
        for m in range(X.shape[0]):
            Jo = J[m][:, keep]
            A = Jo.T @ Jo
            dx = np.linalg.solve(A + 1e-6 * np.diag(np.maximum(np.diag(A), 1e-300)), -Jo.T @ r[m])
            X[m, keep] = best_x[m, keep] + dx if better[m] else X[m, keep] + 0.5 * (best_x[m, keep] - X[m, keep])
    return best_cost, best_x


def _crossing(z, D, side: int):
    """The z where D first reaches CHI2_95 going out from 0 on one side (+1 or -1), and whether it is open."""
    zs, ds = [0.0], [0.0]
    for zz, dd in sorted(zip(z, D), key=lambda p: abs(p[0])):
        if np.sign(zz) == side:
            zs.append(zz)
            ds.append(dd)
    for k in range(1, len(zs)):
        if ds[k] >= CHI2_95:
            f = (CHI2_95 - ds[k - 1]) / (ds[k] - ds[k - 1]) if ds[k] > ds[k - 1] else 1.0
            return zs[k - 1] + f * (zs[k] - zs[k - 1]), False
    return zs[-1], True


def profile(problem, x: np.ndarray, J: np.ndarray, analysis: dict, iterations: int = ITERATIONS) -> dict:
    """{name: {ci95, open, kappa, points: [[theta, D], ...]}} for each physical parameter off its bounds."""
    free, P = problem.static.free, problem.n_phys
    A = J.T @ J
    A_pinv = np.linalg.pinv(A, rcond=1e-12, hermitian=True)
    d = prm.dtheta_du(free, x[:P])
    F_hat = float(analysis["cost"])
    out = {}
    for i, f in enumerate(free):
        se = analysis["stderr"][i]
        if not np.isfinite(se) or analysis["at_bound"][i]:
            continue
        se_u = se / d[i]
        kappa = se_u ** 2 / A_pinv[i, i]
        keep = np.arange(x.size) != i
        cond = -np.linalg.lstsq(A[np.ix_(keep, keep)], A[keep, i], rcond=1e-12)[0]
        X = np.tile(x, (Z_GRID.size, 1))
        X[:, i] += Z_GRID * se_u
        X[:, keep] += np.outer(Z_GRID * se_u, cond)
        cost, _ = _steps(problem, X, i, iterations)
        D = 2.0 * (cost - F_hat) / kappa
        (z_lo, open_lo), (z_hi, open_hi) = _crossing(Z_GRID, D, -1), _crossing(Z_GRID, D, +1)
        u_ends = x[i] + np.array([z_lo, z_hi]) * se_u
        theta = lambda uu: float(np.asarray(prm.to_theta((f,), np.array([uu])))[0])
        out[f.name] = {"ci95": [theta(u_ends[0]), theta(u_ends[1])], "open": [bool(open_lo), bool(open_hi)],
                       "kappa": float(kappa),
                       "points": [[theta(x[i] + z * se_u), float(v)] for z, v in zip(Z_GRID, D)]}
    return out
