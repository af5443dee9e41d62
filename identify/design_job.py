"""The experiment design end to end (what `tdyn design` runs; docs/model.md section 6.8): the runs already
driven (a dataset) or none (a vehicle), the parameter values (a fit.json, the vehicle's, or a prior
sample), the candidates' information, the greedy choice of k runs, the refinement of their
continuous settings, and the output folder: design.json, design.csv, intervals.png and a
dataset.toml skeleton of the proposed runs (tdyn.outputs: whole or absent).
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from pathlib import Path

import numpy as np

from tdyn import outputs, reading
from tdyn.identify import candidates as cand
from tdyn.identify import dataset, design, design_report, fit_file, information, parameters, synth, uncertainty
from tdyn.params import load_vehicle


@dataclasses.dataclass(frozen=True)
class DesignConfig:
    """What to design (the library arguments behind `tdyn design`'s flags): the number of runs, the
    criterion (design.CRITERIA) and its targets ("NAME" or "C1*NAME1+C2*NAME2", physical
    coefficients), the free set and priors (as `tdyn fit`; default: the fit's, else the default
    set), samples (0: at the estimate; N: N draws from the priors, else a Halton sample of the
    bounds: Bayesian design), the design grid dt_s [s], the refinement's steps (0: none), the
    chunk of candidates per compiled call, the noise model (a NOISE.toml or "none"; default the
    dataset's [noise], else white noise at sigma_Nm), the sensor nuisances (gain: None as the fit)
    and the Newey-West bandwidth the fit will use [log samples] (None: the fit's, else every lag)."""

    runs: int = 3
    criterion: str = "d"
    targets: tuple[str, ...] = ()
    free: tuple[str, ...] | None = None
    priors: tuple[str, ...] = ()
    samples: int = 0
    dt_s: float = 0.05
    refine_steps: int = 3
    chunk: int = information.CHUNK
    noise: str | None = None
    gain: bool | None = None
    offsets: bool = True
    seed: int = 0
    bandwidth: int | None = None


def _source(source: Path):
    """(dataset or None, vehicle path) of a dataset folder or a vehicle TOML."""
    if reading.kind(source, dataset.DatasetError) == "folder":
        ds = dataset.load(source)
        return ds, ds.vehicle
    return None, source


def _free(config: DesignConfig, fit: dict | None, ground_type: str):
    if config.free:
        names = config.free
    elif fit is not None:
        names = tuple(f"{n}={p['bounds'][0]!r}:{p['bounds'][1]!r}" for n, p in fit["parameters"].items())
    else:
        names = parameters.DEFAULT_FREE_BEKKER if ground_type == "bekker" else parameters.DEFAULT_FREE
    return parameters.parse_free(names, ground_type, config.priors)


def _thetas(config: DesignConfig, free, params, fit: dict | None) -> np.ndarray:
    """The parameter samples [S, P]: the estimate (fit.json, else the vehicle's), or a prior sample."""
    if config.samples == 0:
        point = parameters.start(free, params)
        if fit is not None:
            point = np.array([fit["parameters"].get(f.name, {}).get("estimate", v) for f, v in zip(free, point)])
        return parameters.interior(free, point)[None, :]
    lo, hi = parameters.bounds(free)
    if all(f.prior_sd is not None for f in free):
        rng = np.random.Generator(np.random.PCG64(config.seed))
        draw = np.array([f.prior_mean for f in free]) + rng.standard_normal((config.samples, len(free))) * np.array(
            [f.prior_sd for f in free])
        return parameters.interior(free, draw, 0.01)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise design.DesignError("needs finite bounds (or a prior on every free parameter) to sample", "samples")
    return lo + (0.05 + 0.9 * parameters.halton(config.samples, len(free))) * (hi - lo)


def _noise(config: DesignConfig, ds, fit: dict | None) -> dict:
    if config.noise is not None:
        return synth.read_noise(config.noise)
    if ds is not None and ds.noise:
        return {**synth.NOISE_DEFAULTS, **ds.noise}
    scale = max(float(fit["residual_scale"] or 1.0), 1.0) if fit is not None else 1.0
    sigma = ds.sigma_Nm if ds is not None else dataset.DEFAULT_SIGMA_NM
    return {"white_Nm": sigma * scale, "offset_Nm": 0.0, "road_Nm": 0.0, "road_band_Hz": synth.NOISE_DEFAULTS["road_band_Hz"]}


def _targets(specs, free, scale: np.ndarray) -> np.ndarray:
    """Combinations [T, P] on relative changes from "NAME" or "C1*NAME1+C2*NAME2" (physical coefficients)."""
    names = [f.name for f in free]
    rows = []
    for spec in specs:
        row = np.zeros(len(names))
        for term in spec.replace("-", "+-").split("+"):
            if not term.strip():
                continue
            coef, _, name = term.strip().rpartition("*")
            name = name.strip()
            if name not in names:
                raise design.DesignError(f"{spec!r}: {name!r} is not a free parameter (free: {', '.join(names)})", "target")
            try:
                c = float(coef) if coef not in ("", "-") else (-1.0 if coef == "-" else 1.0)
            except ValueError:
                raise design.DesignError(f"{spec!r}: {coef!r} is not a number (terms are C*NAME)", "target") from None
            row[names.index(name)] += c
        rows.append(row * scale)
    return np.array(rows)


def _bandwidth(config: DesignConfig, fit: dict | None) -> int | None:
    """The Newey-West bandwidth [log samples] the prediction expects the fit to use (section 6.6):
    config.bandwidth, else the fit's (its covariance_method), else None (every lag)."""
    if config.bandwidth is not None:
        return config.bandwidth
    found = re.search(r"bandwidth (\d+) samples", fit.get("covariance_method", "")) if fit is not None else None
    return int(found.group(1)) if found else None


def prepare(source, candidate_space, config: DesignConfig, fit_dir=None):
    """Every check that needs no model run: the source, the fit, the free set, the candidates and the
    criterion. Returns the information model (its speed_max a placeholder that programme_information
    sets), the candidates, the dataset (or None) and the criterion."""
    if config.criterion not in design.CRITERIA:
        raise design.DesignError(f"{config.criterion!r}: known: {', '.join(design.CRITERIA)}", "criterion")
    if (config.criterion == "target") != bool(config.targets):
        raise design.DesignError("names the parameters of the 'target' criterion (and only of it)", "target")
    if not (math.isfinite(config.dt_s) and 1e-5 <= config.dt_s <= 0.05):
        raise design.DesignError(f"= {config.dt_s:g} s is outside the valid range of sim.dt_s [1e-05, 0.05]", "design_dt_s")
    ds, vehicle = _source(Path(source))
    params = load_vehicle(vehicle)
    fit = fit_file.read_fit(Path(fit_dir) / "fit.json") if fit_dir is not None else None
    free = _free(config, fit, params.ground.type)
    thetas = _thetas(config, free, params, fit)
    noise = _noise(config, ds, fit)
    gain = config.gain if config.gain is not None else bool(fit is not None and "gain" in fit.get("nuisance", {}))
    sigma = ds.sigma_Nm if ds is not None else noise["white_Nm"] or dataset.DEFAULT_SIGMA_NM
    model = information.Model(params, free, thetas, gain, config.offsets, sigma, noise, config.dt_s,
                              information.log_dt(ds, synth.RATE_HZ), 1.0, _bandwidth(config, fit))
    u = parameters.to_u(free, thetas)
    scale = np.stack([uncertainty.scales(free, t) for t in thetas])
    d = parameters.dtheta_du(free, u) / scale
    targets = _targets(config.targets, free, scale[0]) if config.criterion == "target" else None
    return model, tuple(candidate_space), ds, design.Criterion(config.criterion, d, targets)


def _priors(model: information.Model) -> np.ndarray:
    """The priors' information [S, Q, Q] in u: (dtheta/du / sd)^2 on the diagonal."""
    u = parameters.to_u(model.free, model.thetas)
    d = parameters.dtheta_du(model.free, u)
    sd = np.array([f.prior_sd if f.prior_sd is not None else np.inf for f in model.free])
    out = np.zeros((len(model.thetas), model.n_q, model.n_q))
    idx = np.arange(len(model.free))
    out[:, idx, idx] = (d / sd) ** 2
    return out


@dataclasses.dataclass(frozen=True)
class Programme:
    """The information of the dataset's runs and the candidates (programme_information): the priors'
    prior [S, Q, Q]; A0, D0 [S, Q, Q] summed over the dataset's runs and top0 [S] their top speed
    [m/s]; A, D [S, R, Q, Q] and top [S, R] of the candidates (information.moments)."""

    prior: np.ndarray
    A0: np.ndarray
    D0: np.ndarray
    top0: np.ndarray
    A: np.ndarray
    D: np.ndarray
    top: np.ndarray

    def moments(self, model: information.Model, chosen=None):
        """(the model with speed_max v_max, A0, B0 [S, Q, Q] with the priors, A, B [S, R, Q, Q]), B the
        score covariance (information.score) at v_max, synth's top speed of the programme: over the
        dataset's runs and the candidates `chosen` (default: every candidate)."""
        top = self.top if chosen is None else self.top[:, list(chosen)]
        model = dataclasses.replace(model, speed_max=float(max(np.max(self.top0, initial=0.0), np.max(top, initial=0.0))) or 1.0)
        return (model, self.prior + self.A0, self.prior + information.score(model, self.A0, self.D0), self.A,
                information.score(model, self.A, self.D))


def programme_information(model: information.Model, cands, ds, chunk: int = information.CHUNK,
                          progress: bool = True) -> Programme:
    """The dataset's runs and the candidates in one pass (one compile per run length)."""
    driven = list(ds.runs) if ds is not None else []
    runs = driven + [c.run for c in cands]
    durations = [r.duration_s for r in driven] + [information.duration_s(c.run) for c in cands]
    A, D, top = information.information(model, runs, durations, chunk, progress)
    n = len(driven)
    return Programme(_priors(model), A[:, :n].sum(axis=1), D[:, :n].sum(axis=1), top[:, :n].max(axis=1, initial=0.0),
                     A[:, n:], D[:, n:], top[:, n:])


def run_design(source, candidate_space, out, config: DesignConfig = DesignConfig(), fit_dir=None,
               progress: bool = True) -> dict:
    """Design config.runs runs from the candidates and write the folder `out` (module docstring)."""
    t0 = time.perf_counter()
    out = Path(out)
    outputs.check(out, "design")
    model, cands, ds, criterion = prepare(source, candidate_space, config, fit_dir)
    if not 1 <= config.runs <= len(cands):
        raise design.DesignError(f"= {config.runs}: choose between 1 and the {len(cands)} candidates", "runs")
    t1 = time.perf_counter()
    prog = programme_information(model, cands, ds, config.chunk, progress)
    t_info = time.perf_counter() - t1
    steps = design.greedy(criterion, *prog.moments(model)[1:], config.runs)
    before = prog.moments(model, [])[1:3]
    model, A0, B0, A, B = prog.moments(model, [s["index"] for s in steps])
    chosen = [cands[s["index"]] for s in steps]
    infos = [(A[:, s["index"]], B[:, s["index"]]) for s in steps]
    refined = [_refine(model, criterion, A0, B0, chosen, infos, j, config.refine_steps) for j in range(len(chosen))]
    chosen, infos = [r[0] for r in refined], [r[1] for r in refined]
    result = design_report.result(model, criterion, cands, steps, chosen, infos, A0, B0, ds, before)
    result.update(config=dataclasses.asdict(config), source=str(source), fit=str(fit_dir) if fit_dir else None,
                  candidates=len(cands), information_s=t_info, wall_s=time.perf_counter() - t0,
                  refined=[r[2] for r in refined])
    with outputs.staged(out, "design") as work:
        design_report.write(work, result, chosen, model, ds, source)
    return result


def _refine(model, criterion, A0, B0, chosen, infos, j, n_steps: int):
    """(candidate, (A, B), refinement record) of chosen run j, its continuous settings refined with the
    other chosen runs held."""
    c = chosen[j]
    keys = information.refinable(c)
    if n_steps == 0 or not keys:
        return c, infos[j], None
    lo = np.array([c.ranges[k][0] for k in keys])
    hi = np.array([c.ranges[k][1] for k in keys])
    values0 = np.array([c.settings[k] for k in keys])
    info = information.traced(model, c, keys)
    A_rest = A0 + sum(a for i, (a, _) in enumerate(infos) if i != j)
    B_rest = B0 + sum(b for i, (_, b) in enumerate(infos) if i != j)
    scaled = lambda z: info(lo + (hi - lo) * z)
    z, v, first, kept = design.refine(criterion, A_rest, B_rest, scaled, (values0 - lo) / (hi - lo), n_steps)
    values = lo + (hi - lo) * z
    if kept == 0:
        return c, infos[j], {"settings": dict(zip(keys, map(float, values0))), "steps": 0, "value": first}
    a, b = (np.asarray(x) for x in scaled(z))
    return _moved(c, keys, values), (a, b), {"settings": dict(zip(keys, map(float, values))), "steps": kept,
                                             "value": v, "before": first}


def _moved(c: cand.Candidate, keys, values) -> cand.Candidate:
    """The candidate with its settings `keys` at values (the block's in its added mass)."""
    settings = dict(c.run.settings)
    added = [dict(a) for a in c.run.added_mass]
    for k, v in zip(keys, values):
        if k in cand.BLOCK:
            added[-1][cand.BLOCK[k]] = float(v)
        else:
            settings[k] = float(v)
    run = dataclasses.replace(c.run, id=f"{c.run.id}-refined", settings=settings, added_mass=tuple(added))
    return dataclasses.replace(c, run=run)
