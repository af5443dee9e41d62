"""What a fit writes (docs/model.md section 4): fit.json, the fitted vehicle TOML, traces.npz and the plots, all
atomically, and the summary table that `tdyn fit` and `tdyn report` print.

fit.json: {"parameters": {name: {"estimate", "stderr", "ci95": [lo, hi], "start", "bounds", "truth"?,
"error_rel"?}}, "nuisance", "cost", "cost_history", "stop_reason", "iterations", "multistart",
"correlation": {"names", "matrix"}, "identifiability", "lumped", "residuals" (RMS per run) ...},
keyed by the dotted field names. traces.npz holds the measured and fitted channels for plots.
"""

from __future__ import annotations

import io
import math
import shutil
from pathlib import Path

import numpy as np

from tdyn import files, outputs
from tdyn.identify import adequacy, fit_file, sensor
from tdyn.identify.uncertainty import Z95
from tdyn.params import ParamError, dumps_toml, read_toml


def _f(v):
    return None if v is None or not math.isfinite(float(v)) else float(v)


def truth_values(ds, names) -> dict:
    if ds.truth is None:
        return {}
    raw = read_toml(ds.truth)
    out = {}
    for name in names:
        section, key = name.split(".")
        if key in raw.get(section, {}):
            out[name] = float(raw[section][key])
    return out


def lumped(problem, theta, cov_theta, truth: dict) -> dict:
    """The combinations that the known structural lumps leave determined (uncertainty.LUMPS), with a
    delta-method standard error and, where the truth is known, its value:
        tan(phi) + c / (p_i + p_c)        (c and phi both free);
        k_c / b + k_phi                   (a Bekker modulus free; b the static patch's smaller side)."""
    import jax

    from tdyn.identify.uncertainty import lumped_pairs
    from tdyn.vehicle import static_contact
    from tdyn.params import get_field, set_field

    names = [f.name for f in problem.static.free]
    pairs = lumped_pairs(problem)
    if not pairs:
        return {}
    p = problem.base
    for n, v in zip(names, theta):
        p = set_field(p, n, v)
    pressure = float(p.tire.p_i_Pa + p.tire.p_c_Pa)
    c = static_contact(p).tire
    b = float(np.mean(np.minimum(np.asarray(c.X), np.asarray(c.Y))))
    combos = {
        ("ground.c_Pa", "ground.phi_deg"): ("tan(phi) + c/(p_i + p_c)", "-",
                                            lambda g: math.tan(math.radians(g["ground.phi_deg"])) + g["ground.c_Pa"] / pressure),
        ("ground.k_c_N_per_m_n1", "ground.k_phi_N_per_m_n2"): (
            "k_c/b + k_phi", "N/m^(n+2)", lambda g: g["ground.k_c_N_per_m_n1"] / b + g["ground.k_phi_N_per_m_n2"]),
    }
    out = {}
    for pair in pairs:
        label, unit, fn = combos[pair]
        values = {n: float(jax.device_get(get_field(p, n))) for n in pair}
        est = fn(values)
        grad = np.zeros(len(names))
        for i, n in enumerate(names):
            if n in pair:
                h = 1e-6 * max(abs(values[n]), 1.0)
                grad[i] = (fn({**values, n: values[n] + h}) - fn({**values, n: values[n] - h})) / (2 * h)
        var = float(grad @ cov_theta @ grad)
        entry = {"estimate": est, "stderr": _f(math.sqrt(var)) if var > 0 else None, "unit": unit,
                 "fields": list(pair), "b_m": b, "pressure_Pa": pressure}
        if all(n in truth or n not in names for n in pair):
            t = fn({n: truth.get(n, values[n]) for n in pair})
            entry["truth"], entry["error_rel"] = t, (est - t) / t
        out[label] = entry
    return out


def nuisance(problem, analysis) -> dict:
    """fit.json's sensor parameters (docs/model.md section 6.10): per name estimate, stderr, ci95, unit,
    and truth, error and truth_in_ci95 where the dataset's [noise.sensor_truth] knows it (tdyn degrade)."""
    known = problem.dataset.noise.get("sensor_truth", {})
    out = {}
    for n, v, s in zip(problem.nuisance_names, analysis["nuisance"], analysis["nuisance_stderr"]):
        se = _f(s)
        entry = {"estimate": float(v), "stderr": se, "unit": sensor.unit(n),
                 "ci95": [None, None] if se is None else [float(v) - Z95 * se, float(v) + Z95 * se]}
        t = sensor.truth(n, known) if isinstance(known, dict) else None
        if isinstance(t, (int, float)):
            entry.update(truth=float(t), error=float(v) - t,
                         truth_in_ci95=bool(se is not None and entry["ci95"][0] <= t <= entry["ci95"][1]))
        out[n] = entry
    return out


def fit_json(problem, state, best, analysis, options, starts, same, wall_s, fitted_vehicle, finals=None) -> dict:
    free = problem.static.free
    names = [f.name for f in free]
    truth = truth_values(problem.dataset, names)
    params = {}
    for i, f in enumerate(free):
        est = float(analysis["theta"][i])
        entry = {"estimate": est, "stderr": _f(analysis["stderr"][i]),
                 "ci95": [_f(analysis["ci95"][i, 0]), _f(analysis["ci95"][i, 1])],
                 "start": float(starts[best, i]), "bounds": [f.lo, f.hi], "transform": f.transform,
                 "at_bound": analysis["at_bound"][i] or None}
        if f.prior_sd is not None:
            entry["prior"] = {"mean": f.prior_mean, "sd": f.prior_sd}
        if f.name in truth:
            t = truth[f.name]
            entry["truth"] = t
            entry["error_rel"] = (est - t) / t if t else est - t
            lo, hi = entry["ci95"]
            entry["truth_in_ci95"] = bool(lo is not None and lo <= t <= hi)
        params[f.name] = entry
    nuis = nuisance(problem, analysis)
    return {
        "dataset": str(problem.dataset.root), "vehicle": str(problem.dataset.vehicle),
        "synthetic": problem.dataset.synthetic, "fitted_vehicle": fitted_vehicle,
        "parameters": params, "nuisance": nuis,
        "cost": float(state.cost[best]), "stop_reason": state.reason[best], "iterations": state.iteration,
        "cost_history": [float(h[best]) for h in state.history], "optimizer": options.optimizer,
        "multistart": {"starts": int(state.x.shape[0]), "best": int(best), "same_optimum": int(np.sum(same)),
                       "costs": [float(c) for c in state.cost], "stop_reasons": list(state.reason),
                       "starts_theta": [[float(v) for v in row] for row in starts],
                       "finals_theta": [] if finals is None else [[float(v) for v in row] for row in finals],
                       "same_optimum_mask": [bool(v) for v in same]},
        "n_data": analysis["n_data"], "dof": analysis["dof"], "residual_scale": _f(analysis["residual_scale"]),
        "sigma_Nm": problem.sigma, "covariance_method": analysis["covariance_method"],
        "correlation": {"names": names, "matrix": [[_f(v) for v in row] for row in analysis["correlation"]]},
        "identifiability": analysis["identifiability"],
        "lumped": lumped(problem, analysis["theta"], np.nan_to_num(analysis["cov_theta"]), truth),
        "dt_s": problem.dt_s, "wall_s": wall_s,
    }


def fitted_vehicle_toml(vehicle: Path, estimates: dict) -> str:
    raw = read_toml(vehicle)
    for name, v in estimates.items():
        section, key = name.split(".")
        raw.setdefault(section, {})[key] = float(v)
    head = f"# Fitted by tdyn fit: {vehicle.name} with the estimates of fit.json ({', '.join(estimates)}).\n"
    return head + dumps_toml(raw)


def traces(problem, y: np.ndarray, x: np.ndarray) -> dict:
    """Measured and fitted channels [C, R, N] (the model through the sensor model at x, sensor.logged),
    masks, the grid and the labels: what traces.npz holds and the plots draw."""
    P, R, n, N = problem.n_phys, y.shape[1], len(problem.labels), problem.n_steps
    z = problem.expand(np.asarray(x, float))[P:]
    o, d, g, tau = sensor.split(problem.static.sensor, z, R, problem.static.n_entries)
    front = np.array([t == "front_axle_torque_Nm" for t in problem.static.targets], float)[:, None, None]
    model = np.asarray(sensor.logged(problem.static.sensor, y, o, d, g, tau, problem.t, problem.dt_s, front))
    return {"t": problem.t[:N], "measured": np.asarray(problem.arrays.data)[:, :n, :N],
            "mask": np.asarray(problem.arrays.mask)[:, :n, :N], "model": model[:, :n, :N],
            "labels": np.array(problem.labels), "targets": np.array(problem.static.targets)}


def residual_rms(tr) -> dict:
    """RMS of model - measured [N m] per run (None for a run without data)."""
    out = {}
    for j, lab in enumerate(tr["labels"]):
        m = tr["mask"][:, j] > 0
        out[str(lab)] = float(np.sqrt(np.mean((tr["model"][:, j] - tr["measured"][:, j])[m] ** 2))) if m.any() else None
    return out


def write_traces(path: Path, tr: dict) -> None:
    buf = io.BytesIO()
    np.savez(buf, **tr)
    files.atomic_write_bytes(path, buf.getvalue())


def load(folder) -> tuple[dict, dict | None]:
    """What a fit wrote to `folder`: fit.json as a dict, and traces.npz as a mapping of arrays (None
    when the folder has no traces.npz). ParamError (one line) where the folder or fit.json is missing,
    or either file is damaged or not of tdyn fit (identify.fit_file)."""
    folder = Path(folder)
    if not (folder / "fit.json").exists():
        raise ParamError(f"{folder}: no fit.json (run tdyn fit ... --out {folder} first)")
    fit = fit_file.read_fit(folder / "fit.json")
    traces = folder / "traces.npz"
    return fit, fit_file.read_traces(traces) if traces.exists() else None


def redraw(folder, fit: dict, tr: dict) -> None:
    """Redraw the plots of a fit's folder as a whole (tdyn.outputs): its files are copied into a working
    folder beside it, the plots drawn there, and the copy renamed into place."""
    folder = Path(folder)
    with outputs.staged(folder, "fit") as work:
        for p in folder.iterdir():
            if p.is_file() and not p.name.startswith("."):
                shutil.copy2(p, work / p.name)
        plots(work, fit, tr)


def profile_lines(prof: dict) -> list[str]:
    """The summary's profile-likelihood intervals (profile.py), an open end marked '>' or '<'."""
    if not prof:
        return []
    out = ["", "profile-likelihood 95% intervals (beside the Wald ones above):"]
    for name, p in prof.items():
        (lo, hi), (olo, ohi) = p["ci95"], p["open"]
        out.append(f"  {name:<18} [{'<' if olo else ''}{lo:.6g}, {'>' if ohi else ''}{hi:.6g}]  (kappa {p['kappa']:.3g})")
    return out


def sensor_lines(nuisance: dict) -> list[str]:
    """The summary's lines on the sensor terms: gain and delays each, offsets and drifts by their
    largest magnitude; a truth where known."""
    def one(name, v):
        se = "-" if v["stderr"] is None else f"{v['stderr']:.3g}"
        truth = f", truth {v['truth']:.6g}" if "truth" in v else ""
        return f"{name} {v['estimate']:.6g} +- {se} {sensor.unit(name)}{truth}"

    parts = [one(n, v) for n, v in nuisance.items() if not n.startswith(("offset[", "drift["))]
    for kind in ("offset", "drift"):
        group = {n: v for n, v in nuisance.items() if n.startswith(kind + "[")}
        if group:
            n = max(group, key=lambda k: abs(group[k]["estimate"]))
            parts.append(f"largest |{kind}| " + one(n, group[n]))
    return ["", "sensor: " + "; ".join(parts)] if parts else []


def adequacy_lines(adequacy: dict) -> list[str]:
    """The summary's lines on model adequacy (identify/adequacy.py): the warning, or the all-clear."""
    runs = adequacy.get("runs", {})
    if not runs:
        return []
    white = sum(v["white"] for v in runs.values())
    worst = max(v["rms_over_sigma"] for v in runs.values())
    if adequacy["warning"]:
        return [f"WARNING: {adequacy['warning']}"]
    return [f"adequacy: the model explains the data in every run (residual RMS at most {worst:.2g} sigma_Nm, no "
            f"structure); {white} of {len(runs)} runs' residuals white (Ljung-Box), the others correlated in time "
            "(Newey-West covariance)"]


def summary_table(fit: dict) -> str:
    rows = [("parameter", "estimate", "std error", "95% interval", "truth", "error")]
    for name, p in fit["parameters"].items():
        ci = p["ci95"]
        se = f"at {p['at_bound']} bound" if p.get("at_bound") else "-" if p["stderr"] is None else f"{p['stderr']:.3g}"
        rows.append((name, f"{p['estimate']:.6g}", se,
                     "-" if ci[0] is None else f"[{ci[0]:.6g}, {ci[1]:.6g}]",
                     f"{p['truth']:.6g}" if "truth" in p else "-",
                     f"{100 * p['error_rel']:+.3f}%" if "error_rel" in p else "-"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines += profile_lines(fit.get("profile", {}))
    lines += sensor_lines(fit.get("nuisance", {}))
    ms = fit["multistart"]
    lines.append("")
    lines.append(f"cost {fit['cost']:.6g} after {fit['iterations']} iterations, stopped on {fit['stop_reason']!r}"
                 + (f"; {ms['same_optimum']} of {ms['starts']} starts reached this optimum" if ms["starts"] > 1 else ""))
    scale = fit["residual_scale"]
    lines.append(f"{fit['n_data']} data, {fit['dof']} degrees of freedom, residual RMS "
                 + ("-" if scale is None else f"{scale * fit['sigma_Nm']:.3g} N m") + f"; covariance {fit['covariance_method']}")
    ident = fit["identifiability"]
    weak = [d for d in ident["directions"] if d["status"] != "determined"]
    if weak:
        lines.append("identifiability: the data do not pin down these combinations of relative changes:")
        for d in weak:
            sd = "-" if d["sd"] is None else f"{d['sd']:.3g}"
            lines.append(f"  {d['status']}: {d['text']}  (singular value ratio {d['relative']:.2g}, sd {sd})")
        lines.append(f"  so these are not determined by the data alone: {', '.join(ident['poorly_determined'])}")
    else:
        lines.append("identifiability: every free parameter is determined by the data")
    lines += adequacy_lines(fit.get("adequacy", {}))
    for note in ident["notes"]:
        lines.append(f"note: {note}")
    for k, v in fit.get("lumped", {}).items():
        se = "-" if v["stderr"] is None else f"{v['stderr']:.3g}"
        truth = f", truth {v['truth']:.6g} ({100 * v['error_rel']:+.3f}%)" if "truth" in v else ""
        lines.append(f"lumped: {k} = {v['estimate']:.6g} {v['unit']} (std error {se}{truth})")
    return "\n".join(lines)


def _steady_plots(out: Path, targets, labels, meas, model, mask) -> None:
    """measured_vs_model.png and residuals.png of steady targets: one marker per point and channel."""
    from tdyn.plots import save, subplots

    fig, ax = subplots(figsize=(8, 4.5), layout="constrained")
    xs = np.arange(len(labels))
    for c, name in enumerate(targets):
        m = mask[c, :, 0]
        ax.plot(xs[m], meas[c, m, 0], "o", ms=9, mfc="none", label=f"{name} target")
        ax.plot(xs[m], model[c, m, 0], "x", ms=9, label=f"{name} fitted model")
    ax.set_xticks(xs, labels, rotation=20, ha="right")
    ax.set_ylabel("torque [N m]")
    ax.set_title("steady targets and the fitted model")
    ax.legend()
    ax.grid(alpha=0.3)
    save(fig, out / "measured_vs_model.png")
    fig, ax = subplots(figsize=(8, 4), layout="constrained")
    for c, name in enumerate(targets):
        m = mask[c, :, 0]
        ax.bar(xs[m] + 0.2 * c, (model - meas)[c, m, 0], width=0.2, label=name)
    ax.set_xticks(xs, labels, rotation=20, ha="right")
    ax.set_ylabel("model - target [N m]")
    ax.axhline(0, color="k", lw=0.8)
    ax.legend()
    save(fig, out / "residuals.png")


def _time_series_plots(out: Path, t, labels, meas, model, mask) -> None:
    """measured_vs_model.png and residuals.png of time-series runs: one panel per run, front-axle
    torque [N m] over time [s]."""
    from tdyn.plots import save, subplots

    R = len(labels)
    cols = min(3, R)
    rows = math.ceil(R / cols)
    for kind in ("measured_vs_model", "residuals"):
        fig, axes = subplots(rows, cols, figsize=(4.2 * cols, 2.6 * rows), squeeze=False, sharex=True,
                             layout="constrained")
        for j in range(rows * cols):
            ax = axes.flat[j]
            if j >= R:
                ax.axis("off")
                continue
            m = mask[0, j]
            if kind == "measured_vs_model":
                ax.plot(t[m], meas[0, j, m], color="0.6", lw=0.6, label="measured")
                ax.plot(t[m], model[0, j, m], color="C3", lw=1.2, label="fitted model")
                ax.set_ylabel("front-axle torque [N m]", fontsize=8)
            else:
                ax.plot(t[m], meas[0, j, m] - model[0, j, m], color="C0", lw=0.6)
                ax.axhline(0, color="k", lw=0.8)
                ax.set_ylabel("measured - model [N m]", fontsize=8)
            ax.set_title(labels[j], fontsize=9)
            ax.grid(alpha=0.3)
            if j >= R - cols:
                ax.set_xlabel("time [s]")
        if kind == "measured_vs_model":
            axes.flat[0].legend(fontsize=8)
        fig.suptitle("front-axle torque: measured and fitted model" if kind == "measured_vs_model"
                     else "residuals (measured - fitted model)")
        save(fig, out / f"{kind}.png")


def _cost_plot(out: Path, fit: dict) -> None:
    """cost.png: the cost history F = |r|^2 / 2 [-] of the best start, log scale."""
    from tdyn.plots import save, subplots

    fig, ax = subplots(figsize=(6, 4), layout="constrained")
    hist = np.asarray(fit["cost_history"])
    ax.semilogy(np.arange(hist.size), np.maximum(hist, 1e-300), "o-")
    ax.set_xlabel("iteration")
    ax.set_ylabel("cost  F = |r|^2 / 2  [-]")
    ax.set_title(f"cost history ({fit['optimizer']}, stopped on {fit['stop_reason']})")
    ax.grid(alpha=0.3, which="both")
    save(fig, out / "cost.png")


def _correlation_plot(out: Path, fit: dict) -> None:
    """correlation.png: the parameter correlation matrix [-], each entry written in its cell."""
    from tdyn.plots import save, subplots

    names = fit["correlation"]["names"]
    M = np.array([[np.nan if v is None else v for v in row] for row in fit["correlation"]["matrix"]], float)
    fig, ax = subplots(figsize=(1.0 + 0.8 * len(names), 0.6 + 0.8 * len(names)), layout="constrained")
    im = ax.imshow(M, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    for i in range(len(names)):
        for j in range(len(names)):
            if np.isfinite(M[i, j]):
                ax.text(j, i, f"{M[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if abs(M[i, j]) > 0.6 else "black")
    fig.colorbar(im, ax=ax, label="correlation [-]")
    ax.set_title("parameter correlations")
    save(fig, out / "correlation.png")


def plots(out: Path, fit: dict, tr) -> None:
    """measured_vs_model.png, residuals.png, residual_spectrum.png (time series), cost.png, correlation.png in
    out, from the traces (the mapping `traces` returns, or traces.npz loaded)."""
    t, meas, model, mask = tr["t"], tr["measured"], tr["model"], tr["mask"] > 0
    labels, targets = [str(s) for s in tr["labels"]], [str(s) for s in tr["targets"]]
    if t.size == 1:
        _steady_plots(out, targets, labels, meas, model, mask)
    else:
        _time_series_plots(out, t, labels, meas, model, mask)
        adequacy.spectrum_plot(out, tr, fit["sigma_Nm"])
    _cost_plot(out, fit)
    _correlation_plot(out, fit)
