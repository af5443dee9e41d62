"""Fits of field-logger campaigns (docs/model.md sections 6.10, 6.11; issue 15's acceptance).

    python benchmarks/fieldlogs.py campaigns [--campaigns shipped stiff soft] [--no-off] [--out DIR]
                                                                 three truths x three loggers, default fit,
                                                                 then the same with the sensor model off
    python benchmarks/fieldlogs.py seeds [--seeds 20] [--out DIR]   one clean campaign, one logger,
                                                                 --seeds degradations: interval coverage
    python benchmarks/fieldlogs.py mjx [--seeds 20] [--road-amplitude-m 0.02] [--road-wavelength-m 3] [--show]
                                                                 the same with the clean campaign simulated
                                                                 by the 3D backend on an uneven road

Each campaign: `tdyn synth --noise none --rate-hz 200` of the seed programme at its truth, `tdyn
degrade` with its logger, `identify.fit` with the default configuration (what `tdyn fit DATASET --out
DIR` runs). Printed per fit: every default free parameter's error and whether the truth lies in its
95 % and 99.9 % intervals (the 99.9 % one from the 95 % one's standard error in the optimiser's
coordinate: the image of u +- 3.29 se(u)), the sensor terms against their truth, the adequacy
verdict and the wall time. The sensor-off fits print the adequacy warning. Results go to
DIR/fieldlogs-WHAT.json.

seeds and mjx print the coverage table (`cover`): per parameter the fits whose 95 % interval holds the
truth, the mean relative error and the mean error in standard errors, the same for the gain and the
delay, the offsets and drifts inside, the adequacy warnings and the fit times. mjx fits the planar
model to logs the 3D model made (`tdyn synth --backend mjx`, docs/model.md sections 3.9, 6.11): roll,
pitch, tire vertical dynamics and the road's wind-up are not in the fitted model, so its coverage
says what the planar intervals are worth on a machine the planar model only approximates. --show
prints the table of the fits a run wrote so far (one cut short) without fitting.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from tdyn import backend  # noqa: E402
from tdyn.identify import degrade, parameters, synth  # noqa: E402
from tdyn.identify.job import FitConfig, fit  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "data/ewh35/vehicle.toml"
Z999 = 3.2905267314918945
RATE_HZ = 200.0  # the clean campaigns' rate (above the loggers')
# The 3D campaign's road (tdyn.mjx.terrain.uneven): 2 cm at 3 m and 1 cm at 2.1 m across at 30 deg, 16 mm
# RMS; over the octave about 3 m an ISO 8608 class E-F road (a rough unpaved site track).
ROAD_AMPLITUDE_M = 0.02
ROAD_WAVELENGTH_M = 3.0
MACHINE = f"{platform.node()} ({os.cpu_count()} CPUs, {platform.machine()})"
TRUTHS = {
    "shipped": ROOT / "data/ewh35/campaign/truth.toml",
    "stiff": {"ground": {"K_m": 0.017, "phi_deg": 34.0, "f_r": 0.021}, "tire": {"k_z_N_per_m": 0.95e6, "eta_r": 0.27},
              "body": {"cog_x_m": 1.50, "cog_y_m": -0.02}},
    "soft": {"ground": {"K_m": 0.011, "phi_deg": 38.0, "f_r": 0.027}, "tire": {"k_z_N_per_m": 0.80e6, "eta_r": 0.33},
             "body": {"cog_x_m": 1.62, "cog_y_m": 0.06}},
}
LOGGERS = {
    "shipped": degrade.Logger(),
    "stiff": degrade.Logger(rate_Hz=100.0, delay_s=0.1, gain=0.97, drift_Nm_per_s=1.0, offset_Nm=50.0),
    "soft": degrade.Logger(rate_Hz=50.0, jitter_s=0.001, drop=0.02, gap_s=2.0, delay_s=0.04, gain=1.04,
                           white_Nm=15.0, road_Nm=30.0),
}


def _truth_file(folder: Path, truth) -> Path:
    if isinstance(truth, Path):
        return truth
    path = folder / "truth-in.toml"
    path.write_text("".join(f"[{s}]\n" + "".join(f"{k} = {v!r}\n" for k, v in t.items()) + "\n" for s, t in truth.items()))
    return path


def clean(folder: Path, truth, model=backend.Planar()) -> Path:
    """The noise-free campaign of the seed programme at `truth`, simulated on `model` at RATE_HZ."""
    folder.mkdir(parents=True, exist_ok=True)
    return synth.synthesize(VEHICLE, _truth_file(folder, truth), synth.read_noise("none"), 0, folder / "clean",
                            rate_hz=RATE_HZ, model=model, progress=not isinstance(model, backend.Planar))


def _wide(entry, free_spec) -> tuple:
    """The 99.9 % interval: the image of u +- 3.29 se(u), se(u) from the 95 % interval's half width."""
    lo, hi = entry["ci95"]
    if lo is None:
        return None, None
    f = parameters.parse_free((free_spec,), "hard", ())
    u = parameters.to_u(f, np.array([[lo], [hi]]))[:, 0]
    mid, se = 0.5 * (u[0] + u[1]), (u[1] - u[0]) / (2 * 1.959963984540054)
    th = np.asarray(parameters.to_theta(f, np.array([[mid - Z999 * se], [mid + Z999 * se]])))[:, 0]
    return float(th[0]), float(th[1])


def summarise(result: dict) -> dict:
    rows = {}
    for name, p in result["parameters"].items():
        lo, hi = _wide(p, f"{name}={p['bounds'][0]}:{p['bounds'][1]}")
        rows[name] = {"error_rel": p.get("error_rel"), "in95": p.get("truth_in_ci95"), "stderr": p.get("stderr"),
                      "in999": lo is not None and lo <= p["truth"] <= hi, "estimate": p["estimate"], "truth": p["truth"],
                      "at_bound": p.get("at_bound")}
    sensors = {n: {k: v.get(k) for k in ("estimate", "stderr", "truth", "truth_in_ci95")}
               for n, v in result["nuisance"].items()}
    return {"parameters": rows, "sensor": sensors, "warning": result.get("adequacy", {}).get("warning"),
            "wall_s": result["wall_s"], "residual_rms_Nm": result["residual_rms_Nm"], "iterations": result.get("iterations")}


def show(label: str, s: dict) -> None:
    print(f"== {label}: {s['wall_s']:.1f} s; warning: {s['warning'] or 'none'}")
    for name, r in s["parameters"].items():
        err = "-" if r["error_rel"] is None else f"{100 * r['error_rel']:+.2f} %"
        extra = f" (abs {r['estimate'] - r['truth']:+.4f} m)" if name.startswith("body.") else ""
        print(f"   {name:<18} {err}{extra}  in95 {r['in95']}  in99.9 {r['in999']}  {r['at_bound'] or ''}")
    for name in ("gain", "delay"):
        if name in s["sensor"]:
            v = s["sensor"][name]
            print(f"   {name:<18} {v['estimate']:.5g} +- {v['stderr']:.2g} (truth {v['truth']}, in95 {v['truth_in_ci95']})")
    cover = [v["truth_in_ci95"] for n, v in s["sensor"].items() if n.startswith(("offset", "drift"))]
    if cover:
        print(f"   offsets and drifts: {sum(map(bool, cover))} of {len(cover)} inside their 95 % intervals")
    sys.stdout.flush()


def campaigns(out: Path, keys, off: bool) -> dict:
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for key in keys:
            base = clean(Path(tmp) / key, TRUTHS[key])
            deg = degrade.degrade(base, Path(tmp) / key / "logger", LOGGERS[key], seed=11)
            res[key] = summarise(fit(deg, Path(tmp) / key / "fit", FitConfig(), progress=False))
            show(f"{key} ({LOGGERS[key].rate_Hz:g} Hz, delay {LOGGERS[key].delay_s:g} s)", res[key])
            if not off:
                continue
            res[key + " sensor off"] = summarise(fit(deg, Path(tmp) / key / "off",
                                                     FitConfig(drift=False, gain=False, delay="off"), progress=False))
            show(f"{key}, sensor model off", res[key + " sensor off"])
    return res


def seeds(out: Path, n: int, model=backend.Planar(), what: str = "seeds") -> dict:
    """One clean campaign of the shipped truth simulated on `model`, degraded by the default logger
    for seeds 1..n, each fitted with the default configuration; the coverage table of `cover`.
    Written to out/fieldlogs-WHAT.json after every fit (kept if cut short)."""
    res = {}
    meta = {"model": synth.model_text(model.at_dt(1.0 / RATE_HZ)), "rate_Hz": RATE_HZ, "machine": MACHINE,
            "date": str(datetime.date.today())}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        base = clean(Path(tmp) / "c", TRUTHS["shipped"], model)
        meta["clean_wall_s"] = time.perf_counter() - t0
        print(f"clean campaign on {meta['model']}: {meta['clean_wall_s']:.0f} s", flush=True)
        for seed in range(1, n + 1):
            t0 = time.perf_counter()
            deg = degrade.degrade(base, Path(tmp) / f"s{seed}", degrade.Logger(), seed=seed)
            res[seed] = summarise(fit(deg, Path(tmp) / f"f{seed}", FitConfig(), progress=False))
            inside = {k: v["in95"] for k, v in res[seed]["parameters"].items()}
            print(f"seed {seed}: {sum(inside.values())} of {len(inside)} inside ({', '.join(k for k, v in inside.items() if not v) or '-'}), "
                  f"{time.perf_counter() - t0:.0f} s; delay {res[seed]['sensor']['delay']['estimate']:.4f}", flush=True)
            record = {"campaign": meta, "coverage": cover(res), "fits": res}
            (out / f"fieldlogs-{what}.json").write_text(json.dumps(record, indent=1, default=str))
    show_cover(record["coverage"], meta)
    return record


def cover(res: dict) -> dict:
    """Per parameter over the fits: how many 95 % intervals hold the truth, the mean estimate, its
    relative error (estimate - truth) / truth, the median standard error se and the median error in
    standard errors z = (estimate - truth) / se (medians: under misfit a fit near a bound can report
    a vanishing se), how many fits ended at a bound; per
    sensor term (gain, delay) the same; the offsets and drifts inside; the adequacy warnings,
    the fit times [s] and the worst run's residual RMS [N m] (means over the fits)."""
    fits = list(res.values())
    rows = {name: _row([f["parameters"][name] for f in fits], "in95") for name in fits[0]["parameters"]}
    rows.update({name: _row([f["sensor"][name] for f in fits], "truth_in_ci95") for name in ("gain", "delay")})
    terms = [v["truth_in_ci95"] for f in fits for n, v in f["sensor"].items() if n.startswith(("offset", "drift"))]
    walls = [f["wall_s"] for f in fits]
    return {"n": len(fits), "rows": rows, "offsets_drifts_inside": [sum(map(bool, terms)), len(terms)],
            "warnings": sum(f["warning"] is not None for f in fits), "wall_s": [min(walls), _mean(walls), max(walls)],
            "iterations": _mean([f["iterations"] for f in fits]),
            "worst_rms_Nm": _mean([max(f["residual_rms_Nm"].values()) for f in fits])}


def _mean(xs):
    return float(np.mean(xs)) if xs else None


def _row(entries: list, inside_key: str) -> dict:
    """cover's row of one parameter or sensor term from its entries over the fits (summarise's
    parameters or sensor entries; inside_key names the truth-in-95 % flag)."""
    se = [x for x in entries if x["stderr"]]
    return {"inside": sum(bool(x[inside_key]) for x in entries), "truth": entries[0]["truth"],
            "estimate": _mean([x["estimate"] for x in entries]),
            "error_rel": _mean([x["estimate"] / x["truth"] - 1 for x in entries]),
            "z": float(np.median([(x["estimate"] - x["truth"]) / x["stderr"] for x in se])) if se else None,
            "stderr": float(np.median([x["stderr"] for x in se])) if se else None,
            "at_bound": sum(bool(x.get("at_bound")) for x in entries)}


def show_cover(c: dict, meta: dict) -> None:
    """The coverage as a Markdown table (benchmarks/RESULTS.md)."""
    n = c["n"]
    print(f"\n{n} seeds, clean campaign at {meta['rate_Hz']:g} Hz on {meta['model']}; {meta['machine']}, {meta['date']}\n")
    print("| parameter | truth | mean estimate | 95 % interval holds the truth | mean error | median stderr | "
          "median error / stderr | at a bound |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in c["rows"].items():
        err = "-" if r["error_rel"] is None else f"{100 * r['error_rel']:+.2f} %"
        z = "-" if r["z"] is None else f"{r['z']:+.2f}"
        se = "-" if r["stderr"] is None else f"{r['stderr']:.3g} ({100 * r['stderr'] / abs(r['truth']):.3g} %)"
        print(f"| {name} | {r['truth']:.4g} | {r['estimate']:.4g} | {r['inside']} of {n} | {err} | {se} | {z} | "
              f"{r['at_bound']} |")
    inside, total = c["offsets_drifts_inside"]
    lo, avg, hi = c["wall_s"]
    print(f"\noffsets and drifts inside their 95 % intervals: {inside} of {total}; adequacy warnings: "
          f"{c['warnings']} of {n}; worst run's residual RMS {c['worst_rms_Nm']:.1f} N m (mean); fit wall time {lo:.0f} / "
          f"{avg:.0f} / {hi:.0f} s (min / mean / max), {c['iterations']:.1f} iterations (mean); clean campaign {meta['clean_wall_s']:.0f} s", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("campaigns", "seeds", "mjx"))
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--road-amplitude-m", type=float, default=ROAD_AMPLITUDE_M, help="mjx: the road's amplitude [m]")
    ap.add_argument("--road-wavelength-m", type=float, default=ROAD_WAVELENGTH_M, help="mjx: its wavelength [m]")
    ap.add_argument("--out", type=Path, default=Path("."))
    ap.add_argument("--campaigns", nargs="+", choices=list(TRUTHS), default=list(TRUTHS), help="which campaigns")
    ap.add_argument("--no-off", action="store_true", help="skip the fits with the sensor model off")
    ap.add_argument("--show", action="store_true", help="seeds, mjx: print the coverage table of the fits in "
                    "DIR/fieldlogs-WHAT.json (a run cut short) instead of fitting")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.show:
        record = json.loads((args.out / f"fieldlogs-{args.what}.json").read_text())
        show_cover(cover(record["fits"]), record["campaign"])
        return
    if args.what == "campaigns":
        res = campaigns(args.out, args.campaigns, not args.no_off)
        (args.out / "fieldlogs-campaigns.json").write_text(json.dumps(res, indent=1, default=str))
    elif args.what == "seeds":
        seeds(args.out, args.seeds)
    else:
        from tdyn.mjx import terrain

        road = terrain.uneven(args.road_amplitude_m, args.road_wavelength_m) if args.road_amplitude_m > 0 else None
        seeds(args.out, args.seeds, backend.by_name("mjx", terrain=road), "mjx")


if __name__ == "__main__":
    main()
