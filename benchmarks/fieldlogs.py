"""Fits of field-logger campaigns (docs/model.md sections 6.10, 6.11; issue 15's acceptance).

    python benchmarks/fieldlogs.py campaigns [--campaigns shipped stiff soft] [--no-off] [--out DIR]
                                                                 three truths x three loggers, default fit,
                                                                 then the same with the sensor model off
    python benchmarks/fieldlogs.py seeds [--seeds 20] [--out DIR]   one clean campaign, one logger,
                                                                 --seeds degradations: interval coverage

Each campaign: `tdyn synth --noise none --rate-hz 200` of the seed programme at its truth, `tdyn
degrade` with its logger, `identify.fit` with the default configuration (what `tdyn fit DATASET --out
DIR` runs). Printed per fit: every default free parameter's error and whether the truth lies in its
95 % and 99.9 % intervals (the 99.9 % one from the 95 % one's standard error in the optimiser's
coordinate: the image of u +- 3.29 se(u)), the sensor terms against their truth, the adequacy
verdict and the wall time. The sensor-off fits print the adequacy warning. Results go to
DIR/fieldlogs.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from tdyn.identify import degrade, parameters, synth  # noqa: E402
from tdyn.identify.job import FitConfig, fit  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "data/ewh35/vehicle.toml"
Z999 = 3.2905267314918945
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


def clean(folder: Path, truth) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    return synth.synthesize(VEHICLE, _truth_file(folder, truth), synth.read_noise("none"), 0, folder / "clean",
                            rate_hz=200.0)


def _wide(entry, free_spec) -> tuple:
    """The 99.9 % interval: the image of u +- 3.29 se(u), se(u) from the 95 % interval's half width."""
    import numpy as np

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
        rows[name] = {"error_rel": p.get("error_rel"), "in95": p.get("truth_in_ci95"),
                      "in999": lo is not None and lo <= p["truth"] <= hi, "estimate": p["estimate"], "truth": p["truth"],
                      "at_bound": p.get("at_bound")}
    sensors = {n: {k: v.get(k) for k in ("estimate", "stderr", "truth", "truth_in_ci95")}
               for n, v in result["nuisance"].items()}
    return {"parameters": rows, "sensor": sensors, "warning": result.get("adequacy", {}).get("warning"),
            "wall_s": result["wall_s"], "residual_rms_Nm": result["residual_rms_Nm"]}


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


def seeds(out: Path, n: int) -> dict:
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        base = clean(Path(tmp) / "c", TRUTHS["shipped"])
        for seed in range(1, n + 1):
            t0 = time.perf_counter()
            deg = degrade.degrade(base, Path(tmp) / f"s{seed}", degrade.Logger(), seed=seed)
            res[seed] = summarise(fit(deg, Path(tmp) / f"f{seed}", FitConfig(), progress=False))
            inside = {k: v["in95"] for k, v in res[seed]["parameters"].items()}
            print(f"seed {seed}: {sum(inside.values())} of {len(inside)} inside ({', '.join(k for k, v in inside.items() if not v) or '-'}), "
                  f"{time.perf_counter() - t0:.0f} s; delay {res[seed]['sensor']['delay']['estimate']:.4f}", flush=True)
            (out / "fieldlogs-seeds.json").write_text(json.dumps(res, indent=1, default=str))  # kept if cut short
    names = list(res[1]["parameters"])
    for name in names + ["gain", "delay"]:
        hits = [res[s]["parameters"][name]["in95"] if name in names else res[s]["sensor"][name]["truth_in_ci95"]
                for s in res]
        print(f"{name:<18} 95 % interval holds the truth in {sum(map(bool, hits))} of {len(hits)}")
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("campaigns", "seeds"))
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--out", type=Path, default=Path("."))
    ap.add_argument("--campaigns", nargs="+", choices=list(TRUTHS), default=list(TRUTHS), help="which campaigns")
    ap.add_argument("--no-off", action="store_true", help="skip the fits with the sensor model off")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    res = (campaigns(args.out, args.campaigns, not args.no_off) if args.what == "campaigns"
           else seeds(args.out, args.seeds))
    (args.out / f"fieldlogs-{args.what}.json").write_text(json.dumps(res, indent=1, default=str))


if __name__ == "__main__":
    main()
