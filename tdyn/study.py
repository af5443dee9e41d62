"""The seed study reproduced (docs/model.md section 1 and 10): `tdyn study paper2019`.

Every operating point of the study is a steady state (straight runs, steady circles, the weight
block), solved in one vmapped batch per driveline variant; the lateral drift per 100 m comes from one
rollout sweep (tdyn.sweep) per variant. Published numbers come from the data/paper2019 dataset. Runs use the
prescribed-speed drive at the seed study's carrier speed (3 rad/s, about 1.6 m/s): in a steady state
the axle torques do not depend on which source holds the speed. Turning radii are those of the
reference point (rear-axle centre for FWS, mid-wheelbase for 4WS). `findings` judges each finding
of data/paper2019/findings.toml on the machine's variant by a stated rule (findings.csv, report.md).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import re
from pathlib import Path

import jax
import numpy as np

from tdyn import files, reading, scenario, simulate, steady, steering, sweep
from tdyn.params import VehicleParams, set_field, stack, with_added_masses
from tdyn.vehicle import initial_state

STUDIES = ("paper2019",)  # the published studies `tdyn study` reproduces
LOR = (3, 4, 5, 6, 7)  # a of a:b = x_g : (L - x_g), in tenths
LAR = (3, 4, 5, 6, 7)  # a of a:b = (t/2 - y_g) : (t/2 + y_g), in tenths
RADII_M = (8.8, 6.6, 4.7)
BLOCK = {"block front": 0.2, "block rear": 2.6}  # x of the 600 kg block behind the front axle [m]
BLOCK_KG, BLOCK_H_M = 600.0, 1.2
CARRIER_SPEED = 3.0
DISTANCE_M = 100.0
VARIANTS = {
    "no-spin axles, rigid centre (the machine)": ("nospin", "rigid"),
    "locked axles, rigid centre": ("locked", "rigid"),
    "open axles, rigid centre": ("open", "rigid"),
    "no-spin axles, open centre differential": ("nospin", "open"),
}
T = ("front_axle_torque_Nm", "rear_axle_torque_Nm")
# The published points and columns the study compares with: {run id: (point labels, target columns)};
# the LoR sweep's points are labelled "LoR a:b".
REQUIRED = {"lor-sweep": ((), T), "block": (tuple(BLOCK), (T[0],))}


def variant(params: VehicleParams, axle_diff: str, centre: str) -> VehicleParams:
    d = dataclasses.replace(params.driveline, axle_diff=axle_diff, centre=centre, drive="speed")
    return dataclasses.replace(params, driveline=d)


def published(data_dir: Path) -> dict[str, dict[str, dict]]:
    """The published steady targets of data_dir (data/paper2019): {run id: {point label: row}}, each row
    the point's condition and target columns. DatasetError (one line) where data_dir is not a valid
    dataset (tdyn.identify.dataset) or lacks a point or column the study compares with (REQUIRED)."""
    from tdyn.identify.dataset import DatasetError, load

    ds = load(data_dir)
    runs = {r.id: r for r in ds.runs}
    for rid, (points, columns) in REQUIRED.items():
        run = runs.get(rid)
        if run is None or not run.steady:
            raise DatasetError(f"{data_dir / 'dataset.toml'}: the study needs a steady run with id {rid!r}")
        missing = [c for c in columns if c not in run.channels] + [p for p in points if p not in run.points]
        missing += [p for p in run.points if rid == "lor-sweep" and not re.fullmatch(r"LoR \d:\d", p)]
        if missing:
            raise DatasetError(f"{run.file}: the study needs the points {', '.join(points) or 'LoR a:b'} and the "
                               f"columns {', '.join(columns)}; {missing[0]!r} is missing or misnamed")
    return {r.id: {label: {"point": label, **{k: float(v[i]) for k, v in (r.conditions | r.channels).items()}}
                   for i, label in enumerate(r.points)} for r in ds.runs}


def finding_list(data_dir: Path) -> list[dict]:
    """The findings of data_dir/findings.toml ([[finding]] tables with id and text); DatasetError (one
    line) where the file is missing or not of that shape."""
    from tdyn.identify.dataset import DatasetError

    path = data_dir / "findings.toml"
    raw = reading.read_toml(path, "the study's findings", DatasetError)
    items = raw.get("finding")
    if not isinstance(items, list) or not items or not all(
            isinstance(f, dict) and isinstance(f.get("id"), str) and isinstance(f.get("text"), str) for f in items):
        raise DatasetError(f"{path}: expected [[finding]] tables, each with an id and a text (strings)")
    return items


def lor_label(a):
    return f"LoR {a}:{10 - a}"


def lar_label(a):
    return f"LaR {a}:{10 - a}"


def circle_label(mode, R):
    return f"{mode.upper()} R {R:g} m"


def _points(params: VehicleParams) -> list[tuple[str, dict, list[dict], np.ndarray]]:
    """(label, field overrides, added masses, steer angles [4]) of every steady operating point."""
    L, t = float(params.body.wheelbase_m), float(params.body.track_m)
    level = np.zeros(4)
    rows = [("straight", {}, [], level)]
    rows += [(lor_label(a), {"body.cog_x_m": a / 10 * L, "body.cog_y_m": 0.0}, [], level) for a in LOR]
    rows += [(lar_label(a), {"body.cog_y_m": t * (0.5 - a / 10)}, [], level) for a in LAR]
    rows += [(circle_label(m, R), {}, [], np.asarray(steering.ackermann(m, R, L, t))) for m in steering.MODES for R in RADII_M]
    rows += [(lab, {}, [{"mass_kg": BLOCK_KG, "x_m": x, "y_m": 0.0, "h_m": BLOCK_H_M}], level) for lab, x in BLOCK.items()]
    return rows


def _batch(params: VehicleParams, rows):
    """Params and inputs batched along a leading axis, one entry per operating point. Every point
    carries one added mass (0 kg where there is no block), so all share one shape."""
    points = []
    for _, overrides, added, _ in rows:
        p = with_added_masses(params, added, 1)
        for name, value in overrides.items():
            p = set_field(p, name, value)
        points.append(p)
    return stack(points), stack([scenario.constant(CARRIER_SPEED, steer_rad=steer) for *_, steer in rows])


def lar_drift(params: VehicleParams) -> np.ndarray:
    """Lateral deviation [m] of the rear-axle centre over 100 m of a straight command, for each LaR: a
    straight rollout sweep over body.cog_y_m (tdyn.sweep)."""
    t = float(params.body.track_m)
    duration = 1.15 * DISTANCE_M / (CARRIER_SPEED * float(params.tire.r0_m - 0.04)) + 5.0
    axes = [sweep.axis("body.cog_y_m", [t * (0.5 - a / 10) for a in LAR]),
            sweep.axis("scenario.carrier_speed_rad_s", [CARRIER_SPEED])]
    res = sweep.run(params, axes, steady=False, duration_s=duration, distance_m=DISTANCE_M,
                    outputs=("lateral_deviation_m", "path_m"))
    dev = res.columns["lateral_deviation_m"]
    if not np.all(np.isfinite(dev)):
        raise RuntimeError(f"a LaR run covered less than {DISTANCE_M:g} m (paths {res.columns['path_m']} m)")
    return dev


def evaluate(params: VehicleParams) -> dict[str, dict[str, float]]:
    """All operating points of one driveline variant: {label: {channel: value}}."""
    rows = _points(params)
    batch, inputs = _batch(params, rows)
    _, out = jax.vmap(steady.steady_state)(batch, inputs)
    out = jax.device_get(out)
    if not np.all(out["steady_converged"] > 0):
        raise RuntimeError(f"a steady state of the study did not converge (residual {np.max(out['steady_residual']):.3g})")
    keys = (*T, "windup_power_W", "vehicle_speed_mps")
    table = {lab: {k: float(out[k][i]) for k in keys} for i, (lab, *_) in enumerate(rows)}
    for a, dev in zip(LAR, lar_drift(params)):
        table[lar_label(a)]["lateral_deviation_per_100m_m"] = float(dev)
    return table


def tables(results: dict, pub: dict) -> dict[str, list[dict]]:
    """The study's tables (rows of dicts), the machine's variant first, then the variants compared."""
    base = results[next(iter(VARIANTS))]
    lor_pub, block_pub = pub["lor-sweep"], pub["block"]
    lor = []
    for a in LOR:
        r = base[lor_label(a)]
        p = lor_pub.get(lor_label(a), {})
        lor.append({"LoR": f"{a}:{10 - a}", "x_g/L": a / 10, "front_Nm": r[T[0]], "rear_Nm": r[T[1]],
                    "total_Nm": r[T[0]] + r[T[1]], "published_front_Nm": p.get(T[0]), "published_rear_Nm": p.get(T[1])})
    lar = [{"LaR": f"{a}:{10 - a}", "front_Nm": base[lar_label(a)][T[0]], "rear_Nm": base[lar_label(a)][T[1]],
            "deviation_per_100m_m": base[lar_label(a)]["lateral_deviation_per_100m_m"]} for a in LAR]
    steer = [{"mode": "straight", "radius_m": None, "front_Nm": base["straight"][T[0]], "rear_Nm": base["straight"][T[1]],
              "windup_W": base["straight"]["windup_power_W"]}]
    steer += [{"mode": m.upper(), "radius_m": R, "front_Nm": base[circle_label(m, R)][T[0]],
               "rear_Nm": base[circle_label(m, R)][T[1]], "windup_W": base[circle_label(m, R)]["windup_power_W"]}
              for m in steering.MODES for R in RADII_M]
    block = [{"block": lab, "x_m": x, "front_Nm": base[lab][T[0]], "published_front_Nm": block_pub[lab][T[0]]}
             for lab, x in BLOCK.items()]
    variants = []
    for name, res in results.items():
        row = {"variant": name, "front LoR 3:7": res[lor_label(3)][T[0]], "front LoR 7:3": res[lor_label(7)][T[0]]}
        for m in steering.MODES:
            row[f"front {m.upper()} 4.7 m"] = res[circle_label(m, 4.7)][T[0]]
            row[f"wind-up {m.upper()} 4.7 m [W]"] = res[circle_label(m, 4.7)]["windup_power_W"]
        row["block rear - front [N m]"] = res["block rear"][T[0]] - res["block front"][T[0]]
        row["drift LaR 3:7 [m/100 m]"] = res[lar_label(3)]["lateral_deviation_per_100m_m"]
        variants.append(row)
    return {"lor_sweep": lor, "lar_sweep": lar, "steering": steer, "block": block, "variants": variants}


START_UP = "start-up"  # the label of the start-up rollouts in the machine's results
NOT_EVALUATED = "not evaluated"
ROLLOUT_ONLY = {"startup-spike": "the vehicle file's drive is not hydrostatic"}
FINDINGS_COLUMNS = ("id", "finding", "model", "published", "rule", "reproduced")


def _lor_finding(base: dict, pub: dict):
    f = np.array([base[lor_label(a)][T[0]] for a in LOR])
    r = np.array([base[lor_label(a)][T[1]] for a in LOR])
    spread = float(np.max(np.abs((f + r) / np.mean(f + r) - 1)))
    ends = [pub["lor-sweep"].get(lor_label(a), {}) for a in (LOR[0], LOR[-1])]
    pf, pr = ([e.get(k, float("nan")) for e in ends] for k in T)
    return (f"front {f[0]:.0f} -> {f[-1]:.0f}, rear {r[0]:.0f} -> {r[-1]:.0f} N m, total within {100 * spread:.1f} % of its mean",
            f"front {pf[0]:.0f} -> {pf[1]:.0f}, rear {pr[0]:.0f} -> {pr[1]:.0f} N m",
            "front rises and rear falls monotonically from LoR 3:7 to 7:3, total within 5 % of its mean",
            bool(np.all(np.diff(f) > 0) and np.all(np.diff(r) < 0) and spread < 0.05))


def _lar_finding(base: dict, pub: dict):
    d = {a: base[lar_label(a)]["lateral_deviation_per_100m_m"] for a in LAR}
    grows = all(abs(d[a]) < abs(d[b]) for side in (LAR[LAR.index(5):], LAR[LAR.index(5)::-1]) for a, b in zip(side, side[1:]))
    return ("drift " + " / ".join(f"{d[a]:+.3f}" for a in LAR) + " m per 100 m at LaR " + " / ".join(f"{a}:{10 - a}" for a in LAR),
            "zero at 5:5, growing with the offset (no numbers)",
            "|drift| at 5:5 under 0.01 m per 100 m and growing strictly with |LaR - 5:5| on both sides",
            bool(abs(d[5]) < 0.01 and grows))


def _circle_fronts(base: dict, mode: str) -> np.ndarray:
    return np.array([base[circle_label(mode, R)][T[0]] for R in RADII_M])


def _fws_finding(base: dict, pub: dict):
    f, f0 = _circle_fronts(base, "fws"), base["straight"][T[0]]
    return (f"front {f0:.0f} straight, " + " / ".join(f"{v:.0f}" for v in f) + " N m at " + " / ".join(f"{R:g}" for R in RADII_M) + " m",
            "falls with the radius, negative at 4.7 m (no numbers)",
            f"front below the straight value at {RADII_M[0]:g} m, falling as the radius shrinks, negative at {RADII_M[-1]:g} m",
            bool(f[0] < f0 and np.all(np.diff(f) < 0) and f[-1] < 0))


def _4ws_finding(base: dict, pub: dict):
    f0 = base["straight"][T[0]]
    f, r = _circle_fronts(base, "4ws"), np.array([base[circle_label("4ws", R)][T[1]] for R in RADII_M])
    change, change_fws = np.max(np.abs(f - f0)), np.max(np.abs(_circle_fronts(base, "fws") - f0))
    return ("front/rear " + ", ".join(f"{a:.0f}/{b:.0f}" for a, b in zip(f, r)) + f" N m; front change {change:.0f} vs FWS {change_fws:.0f} N m",
            "both axles positive, a smaller change than FWS (no numbers)",
            "front and rear positive at every radius, the front's largest change from straight smaller than FWS's",
            bool(np.all(f > 0) and np.all(r > 0) and change < change_fws))


def _block_finding(base: dict, pub: dict):
    rear, front = base["block rear"][T[0]], base["block front"][T[0]]
    p_rear, p_front = pub["block"]["block rear"][T[0]], pub["block"]["block front"][T[0]]
    return (f"block rear {rear:.0f}, front {front:.0f} N m (rear - front {rear - front:+.0f})",
            f"about {p_rear:.0f} N m at the rear, about {p_rear - p_front:.0f} N m less at the front",
            f"rear - front between +10 and +150 N m, block rear within 5 % of {p_rear:.0f} N m",
            bool(10.0 < rear - front < 150.0 and abs(rear / p_rear - 1) < 0.05))


def _startup_finding(base: dict, pub: dict):
    r = base[START_UP]
    return (f"front-axle peak {r['direct_peak_ratio']:.2f}x steady with the direct start, "
            f"{r['procedure_peak_ratio']:.2f}x with the test procedure (steady {r['steady_front_Nm']:.0f} N m)",
            "a spike in the simulation (direct start), none in the idling test (no numbers)",
            "peak over steady front-axle torque at least 2 with the direct start, at most 1.25 with the test procedure",
            bool(r["direct_peak_ratio"] >= 2.0 and r["procedure_peak_ratio"] <= 1.25))


def startup_torques(params: VehicleParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t [N] [s], front-axle torque [N m] of the direct start [N], of the test procedure [N]): the
    working cycle from rest on the file's (hydrostatic) drive at its own time step, for the seed's
    direct start and its test procedure (docs/model.md section 11.1), one vmapped rollout of both to
    2 s past the procedure's ramp."""
    dt = float(params.sim.dt_s)
    horizon = scenario.TEST_IDLE_S + scenario.TEST_RAMP_S + 2.0
    runs = [scenario.working_cycle(horizon, dt, idle_s=0.0, ramp_s=0.0), scenario.working_cycle(horizon, dt)]
    s0 = initial_state(params, jax.tree.map(lambda a: a[0], runs[0]))
    _, out = simulate.batch_rollout(params, s0, stack(runs), in_axes=(None, None, 0))
    front = np.asarray(jax.device_get(out[T[0]]))
    return scenario.times(horizon, dt), front[0], front[1]


def startup(params: VehicleParams) -> dict[str, float]:
    """Peak over steady front-axle torque of the direct start and of the test procedure
    (startup_torques); the steady value is the direct start's at the end."""
    _, direct, procedure = startup_torques(params)
    steady_Nm = float(direct[-1])
    return {"steady_front_Nm": steady_Nm, "direct_peak_ratio": float(direct.max() / steady_Nm),
            "procedure_peak_ratio": float(procedure.max() / steady_Nm)}


FINDING_RULES = {"lor-front-rises": _lor_finding, "lar-drift": _lar_finding, "fws-front-dragged": _fws_finding,
                 "4ws-both-drive": _4ws_finding, "block-rear-raises-front": _block_finding,
                 "startup-spike": _startup_finding}
# Findings whose numbers come from rollouts of the file's own drive, absent where it has none.
NEEDS = {"startup-spike": START_UP}


def findings(results: dict, pub: dict, data_dir: Path) -> list[dict]:
    """One row per finding of data_dir/findings.toml, judged on the machine's variant (the first of
    VARIANTS): {id, finding, model, published, rule, reproduced ("yes", "no" or "not evaluated (why)")}.
    Model and published numbers are front/rear propeller-shaft torques [N m] and drifts [m per 100 m]."""
    base = results[next(iter(VARIANTS))]
    rows = []
    for f in finding_list(data_dir):
        rule, needs = FINDING_RULES.get(f["id"]), NEEDS.get(f["id"])
        if rule is None or (needs is not None and needs not in base):
            why = ROLLOUT_ONLY.get(f["id"], "no rule in tdyn.study.FINDING_RULES")
            rows.append(dict(zip(FINDINGS_COLUMNS, (f["id"], f["text"], "", "", "", f"{NOT_EVALUATED} ({why})"))))
            continue
        model, published_text, rule_text, ok = rule(base, pub)
        rows.append(dict(zip(FINDINGS_COLUMNS, (f["id"], f["text"], model, published_text, rule_text, "yes" if ok else "no"))))
    return rows


def _texts(rows: list[dict]) -> tuple[str, str]:
    """(CSV, markdown) of a table; numbers to 4 significant figures, missing values empty."""
    cols = list(rows[0])
    fmt = lambda v: "" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    w.writerows([[fmt(r[c]) for c in cols] for r in rows])
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    md += ["| " + " | ".join(fmt(r[c]) for c in cols) + " |" for r in rows]
    return buf.getvalue(), "\n".join(md) + "\n"


def _lor_figure(results: dict, names: list[str], pub: dict, out: Path) -> str:
    """LoR sweep: the machine's axle torques against the published points, and the front axle by variant."""
    from tdyn import plots

    base = results[names[0]]
    fig, ax = plots.subplots(1, 2, figsize=(12, 4.5))
    x = np.array(LOR) / 10
    ax[0].plot(x, [base[lor_label(a)][T[0]] for a in LOR], "o-", label="front axle (model)")
    ax[0].plot(x, [base[lor_label(a)][T[1]] for a in LOR], "s-", label="rear axle (model)")
    ax[0].plot(x, [base[lor_label(a)][T[0]] + base[lor_label(a)][T[1]] for a in LOR], "k--", label="total (model)")
    for lab, row in pub["lor-sweep"].items():
        xa = int(lab.split()[1].split(":")[0]) / 10
        ax[0].plot(xa, row[T[0]], "C0x", ms=11, mew=2.5)
        ax[0].plot(xa, row[T[1]], "C1x", ms=11, mew=2.5)
    ax[0].plot([], [], "kx", ms=9, mew=2, label="published (seed study)")
    ax[0].set_title(f"LoR sweep: {names[0]}")
    for i, name in enumerate(names):
        ax[1].plot(x, [results[name][lor_label(a)][T[0]] for a in LOR], "o-", color=f"C{i}", label=name)
    ax[1].set_title("front-axle torque by driveline variant")
    for a in ax:
        a.set_xlabel("x_g / L (LoR = x_g : (L - x_g))")
        a.set_ylabel("propeller-shaft torque [N m]")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    plots.save(fig, out / "lor_sweep.png")
    return "lor_sweep.png"


def _lar_figure(results: dict, names: list[str], pub: dict, out: Path) -> str:
    """LaR sweep: the drift over 100 m by variant, and the machine's axle torques."""
    from tdyn import plots

    base = results[names[0]]
    fig, ax = plots.subplots(1, 2, figsize=(12, 4.5))
    x = [a / 10 for a in LAR]
    for i, name in enumerate(names):
        ax[0].plot(x, [results[name][lar_label(a)]["lateral_deviation_per_100m_m"] for a in LAR], "o-", color=f"C{i}", label=name)
    ax[0].set_ylabel("lateral deviation over 100 m [m]")
    ax[0].set_title("LaR sweep: drift over 100 m, straight command")
    ax[1].plot(x, [base[lar_label(a)][T[0]] for a in LAR], "o-", label="front axle")
    ax[1].plot(x, [base[lar_label(a)][T[1]] for a in LAR], "s-", label="rear axle")
    ax[1].set_ylabel("propeller-shaft torque [N m]")
    ax[1].set_title("LaR sweep: axle torques (no-spin machine)")
    for a in ax:
        a.set_xlabel("(t/2 - y_g) / t (LaR a:b, a = 10 x this)")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    plots.save(fig, out / "lar_sweep.png")
    return "lar_sweep.png"


def _steering_figure(results: dict, names: list[str], pub: dict, out: Path) -> str:
    """Steady circles: the machine's axle torques, and the wind-up power by variant."""
    from tdyn import plots

    base = results[names[0]]
    fig, ax = plots.subplots(1, 2, figsize=(12, 4.5))
    for j, m in enumerate(steering.MODES):
        for k, (key, label) in enumerate(((T[0], "front"), (T[1], "rear"))):
            ax[0].plot(RADII_M, [base[circle_label(m, R)][key] for R in RADII_M], ["o-", "s--"][k], color=f"C{j}",
                       label=f"{m.upper()} {label} axle")
        for i, name in enumerate(names):
            ax[1].plot(RADII_M, [results[name][circle_label(m, R)]["windup_power_W"] / 1e3 for R in RADII_M],
                       ["o-", "s--"][j], color=f"C{i}", label=f"{m.upper()}: {name}")
    ax[0].axhline(0.0, color="k", lw=0.7)
    ax[0].set_ylabel("propeller-shaft torque [N m]")
    ax[0].set_title(f"steady circles at 1.6 m/s ({names[0]})")
    ax[1].set_ylabel("wind-up (circulating) power [kW]")
    ax[1].set_title("wind-up by driveline variant")
    for a in ax:
        a.set_xlabel("turning radius of the reference point [m]")
        a.invert_xaxis()
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    plots.save(fig, out / "steering.png")
    return "steering.png"


def _block_figure(results: dict, names: list[str], pub: dict, out: Path) -> str:
    """The weight block: the machine's front-axle torque against the experiment."""
    from tdyn import plots

    base = results[names[0]]
    fig, ax = plots.subplots(figsize=(7, 4.5))
    labs = list(BLOCK)
    xs = np.arange(len(labs))
    ax.bar(xs - 0.2, [base[lab][T[0]] for lab in labs], 0.4, label="model")
    ax.bar(xs + 0.2, [pub["block"][lab][T[0]] for lab in labs], 0.4, label="published (experiment)", hatch="//")
    ax.set_xticks(xs, [f"600 kg {lab}" for lab in labs])
    ax.set_ylabel("front-axle torque [N m]")
    ax.set_title("weight block experiment, straight, 1.6 m/s")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    plots.save(fig, out / "block.png")
    return "block.png"


def figures(results: dict, pub: dict, out: Path) -> list[str]:
    """One figure per section (PNG), published points marked; returns the file names."""
    names = [n for n in VARIANTS if n in results]  # the variants evaluated, the machine first
    return [draw(results, names, pub, out) for draw in (_lor_figure, _lar_figure, _steering_figure, _block_figure)]


def run(vehicle: VehicleParams, data_dir: Path, out: Path, progress=print) -> dict:
    """Run the whole study and write its tables (CSV, markdown), findings.csv, figures and report.md
    (the findings first) to out."""
    pub = published(data_dir)
    results = {}
    for i, (name, (axle_diff, centre)) in enumerate(VARIANTS.items()):
        progress(f"[{i + 1}/{len(VARIANTS)}] {name} ...")
        results[name] = evaluate(variant(vehicle, axle_diff, centre))
    if vehicle.driveline.drive == "hydrostatic":
        progress("start-up: the working cycle from rest, direct start and test procedure ...")
        results[next(iter(VARIANTS))][START_UP] = startup(vehicle)
    tabs = tables(results, pub)
    csv_text, md = _texts(findings(results, pub, data_dir))
    files.atomic_write_text(out / "findings.csv", csv_text)
    report = ["# The seed study reproduced (tdyn study paper2019)", "",
              "Steady states at 3 rad/s carrier speed (speed drive); radii of the reference point; "
              "published numbers from data/paper2019. The model uses the vehicle file's parameters, not fitted ones.", "",
              f"## findings ({next(iter(VARIANTS))})", "", md]
    for name, rows in tabs.items():
        csv_text, md = _texts(rows)
        files.atomic_write_text(out / f"{name}.csv", csv_text)
        files.atomic_write_text(out / f"{name}.md", md)
        report += [f"## {name.replace('_', ' ')}", "", md]
    for fig in figures(results, pub, out):
        report += [f"![{fig}]({fig})", ""]
    files.atomic_write_text(out / "report.md", "\n".join(report))
    files.write_json(out / "results.json", results)
    return results
