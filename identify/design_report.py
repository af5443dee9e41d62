"""What `tdyn design` writes and prints (docs/model.md section 6.8): the ranked table of the proposed runs
with the predicted 95 % interval of every parameter after each, the widths against the number of
runs (intervals.png), design.json and the dataset.toml skeleton of the proposed runs that
`tdyn synth --programme` simulates and dataset.load reads once the CSV logs exist.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

import numpy as np

from tdyn import files, plots
from tdyn.identify import design, parameters, synth


def _programme_stats(model, criterion, A, B) -> tuple[float, np.ndarray, float]:
    """(criterion, interval widths [P] (mean over the samples), log det of the relative covariance)."""
    u = parameters.to_u(model.free, model.thetas)
    widths = design.interval_widths(criterion, model.free, u, A, B).mean(axis=0)
    logdet = float(np.mean(np.linalg.slogdet(np.asarray(design.relative(criterion, design.covariance(A, B))))[1]))
    return float(design.value(criterion, A, B)), widths, logdet


def result(model, criterion, cands, steps, chosen, infos, A0, B0, ds, before=None) -> dict:
    """design.json's value: the parameters, the programme before the design (`before`: its (A, B) at
    its own top speed; default A0, B0) and after each run (A0, B0 and the runs' infos at the top speed
    of the dataset's runs and all the chosen ones, synth's v_max when it simulates them together)."""
    names = [f.name for f in model.free]
    first = _programme_stats(model, criterion, A0, B0)
    value0, widths0, logdet0 = _programme_stats(model, criterion, *before) if before is not None else first
    rows, A, B, current = [], A0, B0, first[0]
    for step, c, (a, b) in zip(steps, chosen, infos):
        A, B = A + a, B + b
        value, widths, logdet = _programme_stats(model, criterion, A, B)
        rows.append({"step": len(rows) + 1, "run": c.run.id, "protocol": c.run.protocol, "settings": c.settings,
                     "criterion": value, "gain": current - value, "greedy_gain": step["gain"],
                     "logdet_relative_covariance": logdet, "ci95_width": dict(zip(names, map(float, widths)))})
        current = value
    return {"criterion": criterion.kind, "parameters": {n: float(v) for n, v in zip(names, model.thetas.mean(axis=0))},
            "samples": int(len(model.thetas)), "noise": model.noise, "design_dt_s": model.dt_s,
            "dataset_runs": len(ds.runs) if ds is not None else 0,
            "before": {"criterion": value0, "logdet_relative_covariance": logdet0,
                       "ci95_width": dict(zip(names, map(float, widths0)))},
            "runs": rows}


def table(res: dict) -> str:
    """The ranked table: run, criterion gain, and the predicted 95 % interval width of each parameter."""
    names = list(res["parameters"])
    short = [n.split(".")[1][:12] for n in names]
    head = f"{'#':>2}  {'run':<34} {'gain':>9}  " + "  ".join(f"{s:>12}" for s in short)
    lines = [head, "-" * len(head)]
    before = res["before"]["ci95_width"]
    lines.append(f"{0:>2}  {'(before: the runs already driven)':<34} {'':>9}  " + "  ".join(f"{before[n]:12.4g}" for n in names))
    for r in res["runs"]:
        lines.append(f"{r['step']:>2}  {r['run'][:34]:<34} {r['gain']:9.4g}  "
                     + "  ".join(f"{r['ci95_width'][n]:12.4g}" for n in names))
    return "\n".join(lines)


def _csv(res: dict) -> str:
    names = list(res["parameters"])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["step", "run", "protocol", "criterion", "gain"] + [f"ci95_width[{n}]" for n in names])
    for r in res["runs"]:
        w.writerow([r["step"], r["run"], r["protocol"], repr(r["criterion"]), repr(r["gain"])]
                   + [repr(r["ci95_width"][n]) for n in names])
    return buf.getvalue()


def _figure(path: Path, res: dict) -> None:
    """Predicted 95 % interval widths, relative to the estimate, against the number of proposed runs."""
    names = list(res["parameters"])
    fig, ax = plots.subplots(figsize=(7, 4))
    k = np.arange(len(res["runs"]) + 1)
    for n in names:
        w = [res["before"]["ci95_width"][n]] + [r["ci95_width"][n] for r in res["runs"]]
        ax.semilogy(k, np.asarray(w) / max(abs(res["parameters"][n]), 1e-300), "o-", label=n)
    ax.set_xticks(k)
    ax.set_xlabel("proposed runs added")
    ax.set_ylabel("predicted 95 % interval width / |estimate|")
    ax.set_title(f"tdyn design ({res['criterion']}-optimal), {res['dataset_runs']} runs driven before")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    plots.save(fig, path)


def skeleton(chosen, model, ds, source, out: Path) -> str:
    """dataset.toml of the proposed runs: dataset.load reads it once the CSVs exist, `tdyn synth
    --programme` simulates it (synth.run_toml writes each [[run]])."""
    vehicle = Path(ds.vehicle if ds is not None else source).resolve()
    rel = os.path.relpath(vehicle, out.resolve())
    lines = [f'name = "{out.name}"', f'vehicle = "{rel}"', "synthetic = false", f"sigma_Nm = {float(model.sigma_Nm)!r}",
             f"dt_s = {float(model.log_dt_s)!r}",
             'provenance = """\nPROPOSED by tdyn design: runs to drive next; log each run into the CSV its [[run]] names '
             '(time_s, front_axle_torque_Nm).\n"""']
    for c in chosen:
        lines += synth.run_toml(c.run.id, c.run)
    return "\n".join(lines) + "\n"


def write(work: Path, res: dict, chosen, model, ds, source) -> None:
    files.write_json(work / "design.json", res)
    files.atomic_write_text(work / "design.csv", _csv(res))
    files.atomic_write_text(work / "dataset.toml", skeleton(chosen, model, ds, source, work.parent / _final(work)))
    _figure(work / "intervals.png", res)


def _final(work: Path) -> str:
    """The name of the output folder that the working folder .NAME.partial becomes (tdyn.outputs)."""
    name = work.name
    return name[1:-len(".partial")] if name.startswith(".") and name.endswith(".partial") else name
