"""What `tdyn check` says of a dataset (docs/model.md section 6.10): its runs (`describe`), and per
time-series run the log rate, clock jitter, dropped rows, gaps and clipped samples (resample.log_stats), and a first estimate
of the sensor delay.

The delay estimate: the model at the vehicle file's values (one batched rollout on the fit's grid,
synth.simulate_runs) and the log resampled onto that grid are differenced in time (which removes
offsets and slow drifts) and cross-correlated over lags |l| <= MAX_LAG_S; the peak is refined to a
sub-sample lag by a parabola through its neighbours:

    tau = dt (l* + (c[l*-1] - c[l*+1]) / (2 (c[l*-1] - 2 c[l*] + c[l*+1])))

A positive delay means the log lags the model. It is a first look (the vehicle file's parameters are
not the fitted ones, and a slowly changing run has little to correlate); the fit estimates the delay
with the sensor model (sensor.py).
"""

from __future__ import annotations

import numpy as np

from tdyn.identify import dataset, resample

MAX_LAG_S = 0.5


def describe(ds: Dataset, params) -> str:
    """A listing of the dataset (what `tdyn check` prints): its kind and vehicle, the targets, the
    residual weight sigma_Nm [N m] and simulation grid dt_s [s] (dataset.simulation_dt), then one line per run: protocol, radius, duration, samples and peak front-axle torque,
    or a steady run's points and condition columns."""
    lines = [f"{ds.root}: dataset {ds.name!r}, {'SYNTHETIC' if ds.synthetic else 'measured'}, vehicle {ds.vehicle}",
             f"  {len(ds.runs)} runs, targets {', '.join(ds.targets)}; residual weight sigma = {ds.sigma_Nm:g} N m; "
             f"simulation grid dt = {dataset.simulation_dt(ds, params):g} s"]
    for r in ds.runs:
        if r.steady:
            lines.append(f"  {r.id:<14} steady      {len(r.points)} points  conditions: {', '.join(r.conditions) or '-'}")
            continue
        peak = float(abs(r.channels["front_axle_torque_Nm"]).max())
        extra = f" R {r.settings['radius_m']:g} m" if "radius_m" in r.settings else ""
        blocks = f", {len(r.added_mass)} added mass(es)" if r.added_mass else ""
        lines.append(f"  {r.id:<14} {r.protocol:<5}{extra:<9} {r.duration_s:6.1f} s  {r.time_s.size:6d} samples  "
                     f"peak |front| {peak:7.0f} N m{blocks}")
    if ds.truth:
        lines.append(f"  truth: {ds.truth}")
    return "\n".join(lines)


def delay_estimate(measured: np.ndarray, mask: np.ndarray, model: np.ndarray, dt: float) -> float | None:
    """The lag [s] at which the time derivative of measured [N] (on the grid, mask [N]) best matches the
    model's, or None where the log has nothing to correlate."""
    keep = (mask[1:] > 0) & (mask[:-1] > 0)
    a = np.where(keep, np.diff(measured), 0.0)
    b = np.where(keep, np.diff(model), 0.0)
    L = min(int(round(MAX_LAG_S / dt)), a.size // 4)
    if L < 2 or not np.any(b) or not np.any(a):
        return None
    lags = np.arange(-L, L + 1)
    c = np.array([np.dot(a[max(l, 0):a.size + min(l, 0)], b[max(-l, 0):b.size - max(l, 0)]) for l in lags])
    i = int(np.argmax(c))
    if i in (0, c.size - 1):
        return None
    den = c[i - 1] - 2 * c[i] + c[i + 1]
    frac = 0.5 * (c[i - 1] - c[i + 1]) / den if den < 0 else 0.0
    return float((lags[i] + frac) * dt)


def model_logs(ds: dataset.Dataset, params, dt: float, n: int) -> np.ndarray:
    """The model's front-axle torque [R, n] of every time-series run at the vehicle's values, on the grid."""
    from tdyn.identify import synth
    from tdyn.params import set_field

    logs = synth.simulate_runs(set_field(params, "sim.dt_s", dt), list(ds.runs), dt, [(n - 1) * dt] * len(ds.runs))
    return np.stack([ch["front_axle_torque_Nm"][:n] for _, ch in logs])


def lines(ds: dataset.Dataset, params, delays: bool = True) -> list[str]:
    """One line per time-series run: rate, jitter, dropped rows, gaps, clipping and the delay estimate."""
    if ds.runs[0].steady:
        return []
    dt = dataset.simulation_dt(ds, params)
    t, values, masks = dataset.grid(ds, dt)
    front = ds.targets.index("front_axle_torque_Nm")
    model = model_logs(ds, params, dt, t.size) if delays else None
    out = ["  logs (front_axle_torque_Nm): rate, jitter, dropped rows, gaps, clipped samples, first delay estimate"]
    found = []
    for i, r in enumerate(ds.runs):
        s = resample.log_stats(r.time_s, r.channels["front_axle_torque_Nm"])
        tau = delay_estimate(values[front][i], masks[front][i], model[i], dt) if delays else None
        if tau is not None:
            found.append(tau)
        gaps = f"{s['gaps']} gaps (longest {s['longest_gap_s']:.3g} s)" if s["gaps"] else "no gaps"
        clip = f"{s['clipped']} clipped" if s["clipped"] else "no clipping"
        out.append(f"  {r.id:<14} {s['rate_Hz']:7.1f} Hz  jitter {1e3 * s['jitter_s']:.2g} ms  {s['dropped']} dropped  "
                   f"{gaps}  {clip}  delay " + ("-" if tau is None else f"{1e3 * tau:+.0f} ms"))
    if found:
        out.append(f"  delay estimate over the runs (median): {1e3 * float(np.median(found)):+.0f} ms (the log lags "
                   "the model at the vehicle file's values; the fit estimates it, docs/model.md section 6.10)")
    return out
