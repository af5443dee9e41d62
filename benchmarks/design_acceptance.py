"""The acceptance checks of `tdyn design` (issue 18; docs/model.md section 6.8) on the synthetic campaigns.

    python benchmarks/design_acceptance.py det [--runs 9] [--draws 10]
    python benchmarks/design_acceptance.py widths [--seeds 10] [--runs 3] [--rate-hz 100]
    python benchmarks/design_acceptance.py soft [--runs 3]

det: from scratch (data/ewh35/vehicle.toml at its values, the noise of data/ewh35/campaign), the
determinant of the relative covariance of the default free set after K designed runs (D-optimal,
from data/ewh35/candidates.toml) against the seed's own programme (synth.PROGRAMME, the shipped
campaign's 9 runs: all of them for K = 9, else their best K by the same greedy choice) and against
`--draws` random choices of K candidates. Information only, no fits.

widths: synthesise the seed programme at seed 0 and fit it; design K runs at that fit; then for each
of `--seeds` seeds synthesise the programme plus the K proposed runs and refit; compare each
parameter's median achieved 95 % interval width with the predicted one (within 25 %: issue 18).

soft: the sand campaign (data/ewh35/campaign-sand, its vehicle at its values): the lump the
identifiability report names for the default Bekker free set (tan(phi) + c / (p_i + p_c)), the
'target' criterion on its parts c_Pa and phi_deg, and whether the proposed runs separate them (the
predicted correlation of the two and their relative sds before and after, and the best single
candidate's); why not (the static patch against the tire's width, docs/model.md section 6.7), and
runs with blocks of 15 and 30 t (HEAVY, outside the crew's candidates) that widen the patch.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
EWH = ROOT / "data/ewh35"


def _space(extra_runs=()):
    from tdyn.identify import candidates

    space = candidates.read(EWH / "candidates.toml")
    return space + tuple(candidates.Candidate(r, -1, {}) for r in extra_runs)


def _information(source, space, config, ds=None):
    """(model, criterion, A0, B0 [S, Q, Q] of ds's runs, A, B [S, R, Q, Q] of every candidate), v_max
    over them all."""
    from tdyn.identify import design_job

    model, cands, _, criterion = design_job.prepare(source, space, config)
    model, A0, B0, A, B = design_job.programme_information(model, cands, ds, progress=False).moments(model)
    return model, criterion, A0, B0, A, B


def _relative_cov(model, criterion, A0, B0, A, B, idx):
    """The relative covariance [P, P] (mean over the samples) of the base programme A0, B0 and the runs idx."""
    from tdyn.identify import design

    a, b = A0 + A[:, list(idx)].sum(axis=1), B0 + B[:, list(idx)].sum(axis=1)
    return np.asarray(design.relative(criterion, design.covariance(a, b))).mean(axis=0)


def det(k: int, draws: int) -> None:
    from tdyn.identify import dataset, design, design_job

    seed = dataset.load(EWH / "campaign").runs
    space = _space(seed)
    config = design_job.DesignConfig(criterion="d", noise=str(EWH / "campaign/noise.toml"))
    model, crit, zero, _, A, B = _information(EWH / "vehicle.toml", space, config)
    n = len(space) - len(seed)
    chosen = [s["index"] for s in design.greedy(crit, zero, zero, A[:, :n], B[:, :n], k)]
    own = list(range(n, len(space))) if k == len(seed) else \
        [n + s["index"] for s in design.greedy(crit, zero, zero, A[:, n:], B[:, n:], k)]
    logdet = lambda idx: float(np.linalg.slogdet(_relative_cov(model, crit, zero, zero, A, B, idx))[1])
    rng = np.random.default_rng(0)
    random = [logdet(rng.choice(n, k, replace=False)) for _ in range(draws)]
    d_design, d_own = logdet(chosen), logdet(own)
    print(f"# design acceptance: det of the covariance (benchmarks/design_acceptance.py det)\n")
    print(f"- {n} candidates (data/ewh35/candidates.toml), default free set at data/ewh35/vehicle.toml's values, "
          f"the noise of data/ewh35/campaign, {k} runs, from scratch")
    print(f"- designed: {', '.join(space[i].run.id for i in chosen)}: log det {d_design:.2f}")
    print(f"- the seed's programme ({'all 9 runs' if k == len(seed) else f'its best {k} runs'}: "
          f"{', '.join(space[i].run.id for i in own)}): log det {d_own:.2f}; det ratio seed / designed "
          f"{np.exp(d_own - d_design):.3g} (issue: >= 4)")
    beaten = sum(r > d_design for r in random)
    print(f"- {draws} random draws of {k}: log det {', '.join(f'{r:.2f}' for r in random)}; beaten in "
          f"{beaten} of {draws} (issue: >= 9 of 10); det ratio draw / designed, median "
          f"{np.exp(np.median(random) - d_design):.3g}")


def _fit(folder, out):
    from tdyn.identify import job

    res = job.fit(folder, out, progress=False)
    print(f"  {Path(folder).name}: {res['covariance_method']}", file=sys.stderr, flush=True)
    return {n: p["ci95"][1] - p["ci95"][0] for n, p in res["parameters"].items()}


def _synth(out, seed, rate_hz, programmes=()):
    from tdyn.identify import dataset, synth

    programme = [t for p in programmes for t in dataset.programme(p)] or synth.PROGRAMME
    synth.synthesize(EWH / "vehicle.toml", EWH / "campaign/truth.toml",
                     synth.read_noise(str(EWH / "campaign/noise.toml")), seed, out, programme=programme,
                     rate_hz=rate_hz, noise_file=EWH / "campaign/noise.toml")


def widths(seeds: int, k: int, rate_hz: float) -> None:
    from tdyn.identify import design_job

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        _synth(tmp / "campaign", 0, rate_hz)
        _fit(tmp / "campaign", tmp / "fit")
        config = design_job.DesignConfig(runs=k, refine_steps=0)
        res = design_job.run_design(tmp / "campaign", _space(), tmp / "plan", config, fit_dir=tmp / "fit", progress=False)
        predicted = res["runs"][-1]["ci95_width"]
        achieved = []
        for s in range(1, seeds + 1):
            _synth(tmp / f"s{s}", s, rate_hz, [tmp / "campaign/dataset.toml", tmp / "plan/dataset.toml"])
            achieved.append(_fit(tmp / f"s{s}", tmp / f"f{s}"))
            print(f"  seed {s}: {json.dumps({n: round(w / predicted[n], 3) for n, w in achieved[-1].items()})}",
                  file=sys.stderr, flush=True)
    print(f"# design acceptance: predicted vs achieved widths (benchmarks/design_acceptance.py widths)\n")
    print(f"- the seed programme at {rate_hz:g} Hz, seed 0, fitted; {k} runs designed (D-optimal, "
          f"data/ewh35/candidates.toml): {', '.join(r['run'] for r in res['runs'])}; "
          f"{seeds} seeds of the programme + those runs refitted; {time.perf_counter() - t0:.0f} s; "
          f"load average {os.getloadavg()[0]:.1f}")
    print("\n| parameter | predicted width | achieved (median) | achieved / predicted | min | max |\n|---|---|---|---|---|---|")
    for n, w in predicted.items():
        a = np.array([x[n] for x in achieved])
        print(f"| {n} | {w:.4g} | {np.median(a):.4g} | {np.median(a) / w:.3f} | {a.min() / w:.3f} | {a.max() / w:.3f} |")


def _pair_stats(C, i, j):
    return np.sqrt(C[i, i]), np.sqrt(C[j, j]), C[i, j] / np.sqrt(C[i, i] * C[j, j])


HEAVY = {"protocol": "straight", "pedal": 0.3, "block_mass_kg": [15000.0, 30000.0], "block_x_m": [0.2, 2.6]}


def _patch(vehicle, space):
    """(the widest static patch Y / B over the candidates, their largest static wheel load [N], the wheel
    load at which the patch reaches the tire's width [N]): tire.contact at the static axle loads."""
    import jax.numpy as jnp

    from tdyn import tire
    from tdyn.params import load_vehicle

    p = load_vehicle(vehicle)
    L, m, xg, g = float(p.body.wheelbase_m), float(p.body.mass_kg), float(p.body.cog_x_m), 9.81
    loads = []
    for c in space:
        mb, xb = (c.run.added_mass[-1]["mass_kg"], c.run.added_mass[-1]["x_m"]) if c.run.added_mass else (0.0, 0.0)
        loads += [g * (m * (L - xg) + mb * (L - xb)) / L / 2, g * (m * xg + mb * xb) / L / 2]
    W = max(loads)
    width = lambda w: float(tire.contact(p.tire, jnp.asarray(w)).Y / p.tire.section_width_m)
    grid = np.linspace(W, 20 * W, 400)
    full = grid[np.argmax([width(w) > 0.999 for w in grid])]
    return width(W), W, full


def soft(k: int) -> None:
    from tdyn.identify import candidates, dataset, design, design_job

    ds = dataset.load(EWH / "campaign-sand")
    crew = _space()
    space = crew + candidates.space([HEAVY], "heavy blocks")
    parts = ("ground.c_Pa", "ground.phi_deg")
    config = design_job.DesignConfig(criterion="target", targets=parts, noise=str(EWH / "campaign-sand/noise.toml"))
    model, crit, A0, B0, A, B = _information(EWH / "campaign-sand", space, config, ds)
    names = [f.name for f in model.free]
    i, j = names.index(parts[0]), names.index(parts[1])
    n = len(crew)
    steps = design.greedy(crit, A0, B0, A[:, :n], B[:, :n], k)
    stats = lambda idx: _pair_stats(_relative_cov(model, crit, A0, B0, A, B, idx), i, j)
    single = [stats([c]) for c in range(len(space))]
    best = int(np.argmin([abs(s[2]) for s in single[:n]]))
    ratio, W, full = _patch(EWH / "vehicle-sand.toml", crew)
    print(f"# design acceptance: soft soil (benchmarks/design_acceptance.py soft)\n")
    print(f"- data/ewh35/campaign-sand's 9 runs at data/ewh35/vehicle-sand.toml's values, free {', '.join(names)}; "
          f"the lump tan(phi) + c / (p_i + p_c); 'target' criterion on {parts[0]} and {parts[1]}, {k} runs "
          f"from the {n} candidates of data/ewh35/candidates.toml")
    fmt = lambda s: f"sd(c) {s[0]:.3g}, sd(phi) {s[1]:.3g} (relative), corr(c, phi) {s[2]:+.4f}"
    print(f"- the campaign: {fmt(stats([]))}")
    print(f"- + {', '.join(space[s['index']].run.id for s in steps)}: {fmt(stats([s['index'] for s in steps]))}")
    print(f"- the candidate that lowers |corr| most alone, {space[best].run.id}: {fmt(single[best])}")
    print(f"- why: c X Y + W tan(phi) = W (c / (p_i + p_c) + tan(phi)) while the patch is narrower than the tire; "
          f"the candidates' largest static wheel load {W / 1e3:.1f} kN gives Y / B = {ratio:.2f}; the patch "
          f"reaches the tire's width at {full / 1e3:.0f} kN per wheel")
    for c in range(n, len(space)):
        print(f"- outside the crew's candidates, {space[c].run.id}: {fmt(single[c])}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("check", choices=("det", "widths", "soft"))
    ap.add_argument("--runs", type=int, default=None, help="K (det: 9, the seed programme's length; else 3)")
    ap.add_argument("--draws", type=int, default=10)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--rate-hz", type=float, default=100.0)
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_num_cpu_devices", len(os.sched_getaffinity(0)))
    jax.config.update("jax_enable_x64", True)
    if args.check == "det":
        det(args.runs or 9, args.draws)
    elif args.check == "widths":
        widths(args.seeds, args.runs or 3, args.rate_hz)
    else:
        soft(args.runs or 3)


if __name__ == "__main__":
    main()
