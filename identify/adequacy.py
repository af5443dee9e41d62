"""Does the model explain the data? Per-run residual diagnostics after every fit (docs/model.md section
6.11), from the traces (measured and fitted channels on the grid, masks).

For run r with residuals e_k = measured_k - model_k [N m] on its unmasked samples (n of them):

- rms_Nm, mean_Nm and rms_over_sigma = rms / sigma_Nm (the stated sensor noise);
- Ljung-Box (Ljung & Box, Biometrika 65, 1978): Q = n (n + 2) sum_{k=1..h} rho_k^2 / (n - k),
  rho_k the residuals' autocorrelation at lag k, h = LB_LAGS; p = P(chi2_h > Q). white = p >= 0.01.
  Correlated residuals are expected under a road disturbance (the Newey-West covariance of section
  6.6 accounts for them); whiteness alone is no verdict;
- structure: R^2 of the least-squares regression of e on [1, ydot, y, t] (ydot the model channel's
  time derivative, y the model, t the time): the share of the residual that a delay, a gain error or a
  drift would explain. Near 0 at an adequate fit (the sensor model's columns are exactly these);
- misfit: rms_over_sigma > RMS_WARN or structure > STRUCTURE_WARN. The fit then warns that the model
  does not explain the data: its intervals describe the noise, not the model's error.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import special

LB_LAGS = 20
WHITE_P = 0.01
RMS_WARN = 2.0
STRUCTURE_WARN = 0.1


def ljung_box(e: np.ndarray, lags: int = LB_LAGS) -> tuple[float, float]:
    """(Q, p) of the Ljung-Box test of e [n] over lags 1..lags; p = P(chi2_lags > Q), the regularised
    upper incomplete gamma function Q(lags / 2, Q / 2) (scipy.special, which imports in a quarter of
    the time of scipy.stats)."""
    e = e - e.mean()
    n = e.size
    den = float(e @ e)
    if den == 0.0 or n <= lags + 1:
        return 0.0, 1.0
    rho = np.array([float(e[:-k] @ e[k:]) / den for k in range(1, lags + 1)])
    q = float(n * (n + 2) * np.sum(rho * rho / (n - np.arange(1, lags + 1))))
    return q, float(special.gammaincc(0.5 * lags, 0.5 * q))


def structure(e: np.ndarray, y: np.ndarray, t: np.ndarray) -> float:
    """R^2 [-] of e regressed on [1, dy/dt, y, t] (all [n], t [s] evenly spaced)."""
    if e.size < 8:
        return 0.0
    X = np.stack([np.ones_like(t), np.gradient(y, t), y, t], axis=1)
    X = X / np.maximum(np.max(np.abs(X), axis=0), 1e-300)
    coef, *_ = np.linalg.lstsq(X, e, rcond=1e-10)
    total = float(np.sum((e - e.mean()) ** 2))
    return float(np.sum((X @ coef - e.mean()) ** 2) / total) if total > 0 else 0.0


def run_diagnostics(e, y, t, sigma: float) -> dict:
    rms = float(math.sqrt(np.mean(e * e)))
    q, p = ljung_box(e)
    r2 = structure(e, y, t)
    return {"rms_Nm": rms, "mean_Nm": float(np.mean(e)), "rms_over_sigma": rms / sigma, "ljung_box_Q": q,
            "ljung_box_p": p, "lags": LB_LAGS, "white": bool(p >= WHITE_P), "structure": r2,
            "misfit": bool(rms / sigma > RMS_WARN or r2 > STRUCTURE_WARN)}


def diagnose(tr: dict, sigma: float) -> dict:
    """{"runs": {label: diagnostics}, "misfit": [labels], "warning": text or None} of the front-axle
    channel (the first target) of traces tr; steady fits: {} (one value a point, no time series)."""
    t = np.asarray(tr["t"])
    if t.size < 2:
        return {}
    runs = {}
    for j, label in enumerate(tr["labels"]):
        m = tr["mask"][0, j] > 0
        if m.sum() > LB_LAGS + 1:
            e = (tr["measured"][0, j] - tr["model"][0, j])[m]
            runs[str(label)] = run_diagnostics(e, tr["model"][0, j][m], t[m], sigma)
    bad = [k for k, v in runs.items() if v["misfit"]]
    warning = None
    if bad:
        worst = max(bad, key=lambda k: runs[k]["rms_over_sigma"])
        warning = (f"the model does not explain the data in {len(bad)} of {len(runs)} runs ({', '.join(bad)}): "
                   f"residual RMS up to {runs[worst]['rms_over_sigma']:.2g} sigma_Nm, up to "
                   f"{max(runs[k]['structure'] for k in bad):.0%} of the residual explained by the model's "
                   "derivative, level or time (a delay, gain or drift not modelled?); the intervals describe the "
                   "noise, not this error (docs/model.md section 6.11)")
    return {"runs": runs, "misfit": bad, "warning": warning}


def spectrum_plot(out, tr: dict, sigma: float) -> None:
    """residual_spectrum.png: per run the residuals' power spectral density [N^2 m^2/Hz] (Welch: 8 s
    Hann segments, half overlap, mean removed: matplotlib.mlab.psd, as matplotlib is loaded for the
    plot anyway, where scipy.signal would add a second of imports), beside the level of white noise at
    sigma_Nm."""
    from matplotlib import mlab

    from tdyn.plots import save, subplots

    t = np.asarray(tr["t"])
    dt = float(t[1] - t[0])
    fig, ax = subplots(figsize=(7, 4.5), layout="constrained")
    for j, label in enumerate(tr["labels"]):
        m = tr["mask"][0, j] > 0
        e = (tr["measured"][0, j] - tr["model"][0, j])[m]
        if e.size > 16:
            n = min(e.size, int(8.0 / dt))
            p, f = mlab.psd(e, NFFT=n, Fs=1.0 / dt, detrend="mean", noverlap=n // 2)
            ax.loglog(f[1:], p[1:], lw=0.8, label=str(label))
    ax.axhline(2.0 * sigma * sigma * dt, color="k", ls="--", lw=1.0, label=f"white noise at sigma = {sigma:g} N m")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("residual PSD [N^2 m^2 / Hz]")
    ax.set_title("residual spectrum (measured - fitted model)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    save(fig, out / "residual_spectrum.png")
