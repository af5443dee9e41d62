"""Uncertainty and identifiability at a least-squares optimum (docs/model.md section 6).

Covariance in the unconstrained space u (physical parameters and nuisance parameters together):
    iid residuals:   C_u = s^2 (J^T J)^+,  s^2 = 2 F / (n - k)   (n data, k parameters);
    time series:     C_u = (J^T J)^+ S (J^T J)^+ with the Newey-West (Bartlett) long-run score
                     covariance S = sum_runs sum_|l|<=B (1 - |l|/(B+1)) sum_t g_t g_{t+l}^T, g_t = J_t r_t,
                     which stays honest when the residuals are correlated in time (road disturbance);
                     the bandwidth B by Andrews' plug-in rule on a white + AR(1) model of the residuals.
The delta method maps to physical values: se(theta_i) = |dtheta_i/du_i| se(u_i); the 95% interval
is the image of u_i +- 1.96 se(u_i) (the same to first order, and inside the bounds).

Identifiability: the physical columns of J, with the nuisance columns projected out, are scaled to
relative changes (column i times |theta_i|, or times its bound width when theta_i is near zero) and
decomposed by SVD. A right singular vector v with singular value s_v is a combination of relative
parameter changes whose effect on the residuals is s_v per unit; its standard deviation is
s / s_v with s = max(residual scale, 1) in units of the dataset's sigma_Nm, so noise-free synthetic
data are judged at the stated sensor noise (identifiability is a property of the test programme,
not of one noise draw). A direction is "not determined" when
s_v / s_max < 1e-6 (the data cannot see it at all; structural or numerical rank loss) and "poorly
determined" when its standard deviation exceeds 10% of the parameters (s / s_v > 0.1); parameters
with a component above 0.3 in such a direction are named with it.
"""

from __future__ import annotations

import math

import numpy as np

from tdyn.identify import parameters as prm

Z95 = 1.959963984540054
RANK_TOL = 1e-6
POOR_REL_SD = 0.1
NAME_COMPONENT = 0.3
MAX_LAG = 500
RHO_MAX = 0.999


def bandwidth(r_runs: list[np.ndarray], max_lag: int = MAX_LAG) -> int:
    """Newey-West bandwidth by Andrews' plug-in rule (Econometrica 59 (1991) 817-858) for the
    Bartlett kernel, B = 1.1447 (alpha N)^(1/3) with N the pooled samples, alpha = (s1 / s0)^2 from a
    model of the residuals fitted to their pooled lag-1 and lag-2 autocorrelations a1, a2 (within runs):
    white noise plus an AR(1) part of share s and coefficient rho (a_l = s rho^l for l >= 1), so
    rho = a2 / a1 and s = a1^2 / a2 where a2 >= a1^2, else Andrews' pure AR(1) (s = 1, rho = a1):

        s0 = sum_l gamma_l / gamma_0 = 1 - s + s (1 + rho) / (1 - rho),
        s1 = sum_l |l| gamma_l / gamma_0 = 2 s rho / (1 - rho)^2.

    Continuous in the data (the two branches meet at a2 = a1^2; rho is clipped to +-0.999): the white
    part's share does not move the correlation time the rule sees, only how much of the long-run
    variance the correlated part holds, so no small change of the residuals moves B from a few
    samples to hundreds. White residuals give B of about 2; at most max_lag (docs/model.md section 6.6)."""
    den = sum(float(np.sum(r * r)) for r in r_runs)
    n = sum(r.size for r in r_runs)
    if den == 0.0:
        return 0
    a1, a2 = (sum(float(np.dot(r[:-lag], r[lag:])) for r in r_runs if r.size > lag) / den for lag in (1, 2))
    if a2 >= a1 * a1 and a1 > 0.0:
        rho, share = min(a2 / a1, RHO_MAX), a1 * a1 / a2
    else:
        rho, share = float(np.clip(a1, -RHO_MAX, RHO_MAX)), 1.0
    s0 = 1.0 - share + share * (1.0 + rho) / (1.0 - rho)
    s1 = 2.0 * share * rho / (1.0 - rho) ** 2
    return int(min(round(1.1447 * ((s1 / s0) ** 2 * n) ** (1.0 / 3.0)), max_lag))  # s0 > 0 for |rho| < 1


def score_covariance(J_runs: list[np.ndarray], r_runs: list[np.ndarray], B: int) -> np.ndarray:
    """S = sum over runs of the Bartlett-weighted autocovariances of the scores g_t = J_t r_t."""
    k = J_runs[0].shape[1]
    S = np.zeros((k, k))
    for J, r in zip(J_runs, r_runs):
        g = J * r[:, None]
        S += g.T @ g
        for lag in range(1, B + 1):
            w = 1.0 - lag / (B + 1.0)
            G = g[:-lag].T @ g[lag:]
            S += w * (G + G.T)
    return S


def analyse(problem, x: np.ndarray, r: np.ndarray, J: np.ndarray) -> dict:
    """Standard errors, intervals, correlations and identifiability at the optimum x [K]."""
    free = problem.static.free
    P, K = len(free), x.size
    C, R, N = np.asarray(problem.arrays.data).shape
    mask = np.asarray(problem.arrays.mask).reshape(-1) > 0
    n = int(mask.sum()) + (r.size - C * R * N)
    dof = n - K
    cost = 0.5 * float(r @ r)
    A = J.T @ J
    A_inv = np.linalg.pinv(A, rcond=1e-12, hermitian=True)
    s2 = 2.0 * cost / dof if dof > 0 else math.nan
    method, B = "iid", 0
    if not problem.static.steady and dof > 0:
        rr = r[: C * R * N].reshape(C, R, N)
        JJ = J[: C * R * N].reshape(C, R, N, K)
        keep = np.asarray(problem.arrays.mask) > 0
        r_runs = [rr[c, j][keep[c, j]] for c in range(C) for j in range(R) if keep[c, j].any()]
        J_runs = [JJ[c, j][keep[c, j]] for c in range(C) for j in range(R) if keep[c, j].any()]
        B = bandwidth(r_runs)
        S = score_covariance(J_runs, r_runs, B)
        if r.size > C * R * N:  # prior rows are independent of the data
            Jp, rp = J[C * R * N:], r[C * R * N:]
            S += (Jp * rp[:, None]).T @ (Jp * rp[:, None])
        cov_u = A_inv @ S @ A_inv * (n / dof)
        method = f"newey-west (bandwidth {B} samples)"
    else:
        cov_u = s2 * A_inv
    se_u = np.sqrt(np.maximum(np.diag(cov_u), 0.0))
    u = x[:P]
    theta = np.asarray(prm.to_theta(free, u))
    d = prm.dtheta_du(free, u)
    at = bound_side(free, theta, d)
    se = np.where((d > 0) & (at == ""), d * se_u[:P], math.nan)  # at a bound: no standard error (6.6)
    lo_u, hi_u = u - Z95 * se_u[:P], u + Z95 * se_u[:P]
    ci = np.stack([np.asarray(prm.to_theta(free, lo_u)), np.asarray(prm.to_theta(free, hi_u))], axis=1)
    cov_theta = cov_u[:P, :P] * np.outer(d, d)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov_theta / np.outer(se, se)
    ident = identifiability(problem, u, J, r, dof)
    finite = dof > 0
    out = {
        "n_data": n, "n_parameters": K, "dof": dof, "cost": cost,
        "residual_scale": math.sqrt(s2) if dof > 0 else None,
        "covariance_method": method,
        "theta": theta, "stderr": se if finite else np.full(P, math.nan),
        "ci95": np.where(np.isfinite(se)[:, None], ci, math.nan) if finite else np.full((P, 2), math.nan),
        "correlation": corr, "cov_theta": cov_theta, "nuisance": x[P:], "nuisance_stderr": se_u[P:],
        "identifiability": ident, "at_bound": at,
    }
    return out


def bound_side(free, theta, d) -> np.ndarray:
    """Per parameter "lower" or "upper" where it sits at that bound (within 1e-6 of the bound width, or
    where the transform has flattened: dtheta/du <= 0), else "". The curvature there says nothing of
    the uncertainty (the optimum lies outside the box), so such a parameter gets no standard error."""
    out = np.full(len(free), "", dtype=object)
    for i, f in enumerate(free):
        if _at_bound(f, theta[i]) or not d[i] > 0:
            mid = 0.5 * (f.lo + f.hi) if math.isfinite(f.hi - f.lo) else (f.lo if math.isfinite(f.lo) else -math.inf)
            out[i] = "lower" if theta[i] < mid or not math.isfinite(f.hi) else "upper"
    return out


def _scales(problem, theta):
    return scales(problem.static.free, theta)


def scales(free, theta) -> np.ndarray:
    """The relative-unit scale of each parameter [P]: |theta_i|, or its bound width when |theta_i| is
    under 5 % of it (section 6.7; experiment design, section 6.8, uses the same units)."""
    lo, hi = prm.bounds(free)
    width = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    return np.where(np.abs(theta) > 0.05 * width, np.abs(theta), width)


def identifiability(problem, u: np.ndarray, J: np.ndarray, r: np.ndarray, dof: int) -> dict:
    """The SVD report of the module docstring at the unconstrained physical parameters u [P]."""
    free = problem.static.free
    P = len(free)
    theta = np.asarray(prm.to_theta(free, u))
    d = prm.dtheta_du(free, u)
    # d r / d theta, scaled; a parameter pinned at a bound (d = 0) has no column: the data cannot move it.
    Js = J[:, :P] * np.where(d > 0, _scales(problem, theta) / np.where(d > 0, d, 1.0), 0.0)
    scale = _scales(problem, theta)
    Jn = J[:, P:]
    if Jn.shape[1]:
        Q, _ = np.linalg.qr(Jn)
        Js = Js - Q @ (Q.T @ Js)
    _, sv, Vt = np.linalg.svd(Js, full_matrices=False)
    s_res = math.sqrt(float(r @ r) / dof) if dof > 0 else 1.0
    s_res = max(s_res, 1.0)
    names = [f.name for f in free]
    directions, flagged = [], set()
    for i in range(P):
        v = Vt[i] * np.sign(Vt[i][np.argmax(np.abs(Vt[i]))])
        ratio = sv[i] / sv[0] if sv[0] > 0 else 0.0
        rel_sd = s_res / sv[i] if sv[i] > 0 and math.isfinite(s_res) else math.inf
        status = "not determined" if ratio < RANK_TOL else ("poorly determined" if rel_sd > POOR_REL_SD else "determined")
        big = [j for j in np.argsort(-np.abs(v)) if abs(v[j]) > NAME_COMPONENT]
        text = " ".join(f"{'+' if v[j] >= 0 else '-'} {abs(v[j]):.2f} d{_unit_word(names[j], theta[j], scale[j])}"
                        for j in big).lstrip("+ ")
        if status != "determined":
            flagged.update(names[j] for j in big)
        directions.append({"singular_value": float(sv[i]), "relative": float(ratio),
                           "sd": None if not math.isfinite(rel_sd) else float(rel_sd), "status": status,
                           "combination": {names[j]: float(v[j]) for j in range(P)}, "text": text})
    notes = lumped_notes(problem)
    for pair in lumped_pairs(problem):
        if all(n in names for n in pair) and any(d["status"] != "determined" for d in directions):
            flagged.update(pair)
    notes += [f"{names[i]} = {theta[i]:.6g} sits at a bound of [{free[i].lo:g}, {free[i].hi:g}]: widen the bounds "
              "or fix it" for i in range(P) if not d[i] > 0 or _at_bound(free[i], theta[i])]
    return {"directions": directions, "poorly_determined": sorted(flagged), "notes": notes,
            "scales": {n: float(s) for n, s in zip(names, scale)}}


def _at_bound(f, value, rel: float = 1e-6) -> bool:
    width = f.hi - f.lo if math.isfinite(f.hi - f.lo) else max(abs(value), 1.0)
    return (math.isfinite(f.lo) and value - f.lo < rel * width) or (math.isfinite(f.hi) and f.hi - value < rel * width)


def _unit_word(name, value, scale):
    return f"log {name}" if abs(abs(value) - scale) < 1e-12 * max(scale, 1e-300) else f"({name} / {scale:.3g})"


LUMPS = {
    ("ground.c_Pa", "ground.phi_deg"):
        "ground.c_Pa and ground.phi_deg enter the shear strength F_max = c X Y + W tan(phi) with a patch area "
        "X Y = W / (p_i + p_c) (while the patch is narrower than the tire), so the logs determine "
        "tan(phi) + c / (p_i + p_c) (see lumped), not the two apart",
    ("ground.k_c_N_per_m_n1", "ground.k_phi_N_per_m_n2"):
        "ground.k_c_N_per_m_n1 and ground.k_phi_N_per_m_n2 enter only through the pressure-sinkage modulus "
        "k_c/b + k_phi (b the contact patch's smaller side): the logs determine that sum (see lumped), not the "
        "two apart; a k_c fixed away from the truth moves k_phi by the difference / b",
}


def lumped_pairs(problem) -> list[tuple[str, str]]:
    """The known structural lumps (docs/model.md section 6) that apply to this fit: both fields free (c, phi), or
    either free on Bekker soil (k_c, k_phi)."""
    names = {f.name for f in problem.static.free}
    out = []
    if {"ground.c_Pa", "ground.phi_deg"} <= names:
        out.append(("ground.c_Pa", "ground.phi_deg"))
    if problem.base.ground.type == "bekker" and {"ground.k_c_N_per_m_n1", "ground.k_phi_N_per_m_n2"} & names:
        out.append(("ground.k_c_N_per_m_n1", "ground.k_phi_N_per_m_n2"))
    return out


def lumped_notes(problem) -> list[str]:
    return [LUMPS[pair] for pair in lumped_pairs(problem)]
