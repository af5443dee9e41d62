"""The fit job end to end (what `tdyn fit` runs, and the notebooks call): load and check the dataset,
build the batched problem (refusing what would not fit the memory), optimise from one or more starts
with a checkpoint per iteration, analyse the uncertainty at the best optimum and write the output
folder as a whole (tdyn.outputs).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import time
from pathlib import Path

import numpy as np

from tdyn.identify import adequacy, dataset, optimize, parameters, profile, report, residuals, sensor, uncertainty
from tdyn import backend as tdyn_backend
from tdyn import files, limits, outputs
from tdyn.identify.fit_state import FitState
from tdyn.params import BEKKER_ONLY, SCHEMA, ParamError, load_vehicle
from tdyn.progress import bar as progress_bar

CHECKPOINT = "checkpoint.json"
FIT_COPIES = 4  # the Jacobian on the device, on the host, in the step, and the tangent rollouts' outputs


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """What to fit and how (the library arguments behind `tdyn fit`'s flags): free fields ("name" or
    "name=LO:HI") and priors ("name=MEAN:SD"), the number of starts, the sensor terms (offset and drift per
    run, a gain, a delay shared or per run; None: as the dataset says), the Huber threshold [sigma], the simulation grid dt_s [s], the
    starting vehicle with overrides, the model backend and the optimiser options."""

    free: tuple[str, ...] | None = None  # None: parameters.DEFAULT_FREE (DEFAULT_FREE_BEKKER on soft soil)
    priors: tuple[str, ...] = ()
    multistart: int = 1
    offsets: bool | None = None  # the sensor terms (docs/model.md section 6.10); None: the dataset's
    drift: bool | None = None    # [sensor] table, else sensor.MEASURED (measured data) or SYNTHETIC
    gain: bool | None = None
    delay: str | None = None     # "off", "shared", "run"
    profile: bool = False  # profile-likelihood intervals beside the Wald ones (profile.py)
    huber: float | None = None
    dt_s: float | None = None
    vehicle: Path | None = None  # default: the dataset's vehicle
    overrides: tuple = ()
    backend: tdyn_backend.Backend = tdyn_backend.Planar()  # or tdyn.backend.MJX(): the 3D model (time series)
    options: optimize.Options = dataclasses.field(default_factory=optimize.Options)


class Progress:
    """The fit's progress bar on stderr (tdyn.progress): one update per iteration over the budget, with
    the best cost, the smallest damping lambda and how many starts have stopped."""

    def __init__(self, max_iterations: int, stream=None):
        self.bar = progress_bar(max_iterations, "fit", "it", stream)

    def __call__(self, state: FitState, seconds: float) -> None:
        self.bar.set_postfix_str(f"cost {float(np.min(state.cost)):.6g}  lambda {float(np.min(state.lam)):.2g}  "
                                 f"{int(np.sum(state.done))}/{state.x.shape[0]} stopped", refresh=False)
        self.bar.update(state.iteration - self.bar.n)

    def close(self) -> None:
        self.bar.close()


def prepare(folder, config: FitConfig):
    """The batched problem and the starts X0 [S, K] of a fit, after every check that needs no model run:
    the options, the dataset and vehicle, the free set, the grid and the memory (tdyn.limits)."""
    optimize.check(config.options, config.multistart)
    spec = SCHEMA["sim"]["dt_s"]
    if config.dt_s is not None and not (math.isfinite(config.dt_s) and spec.contains(config.dt_s)):
        raise ParamError(f"= {config.dt_s:g} s is outside the valid range of sim.dt_s {spec.range_text()}", "dt_s")
    ds = dataset.load(folder)
    params = load_vehicle(config.vehicle or ds.vehicle, list(config.overrides))
    dataset.check_vehicle(ds, params)
    names = config.free or (parameters.DEFAULT_FREE_BEKKER if params.ground.type == "bekker" else parameters.DEFAULT_FREE)
    free = parameters.parse_free(names, params.ground.type, config.priors)
    if params.ground.type == "hard":
        bekker = [f.name for f in free if f.name.split(".")[1] in BEKKER_ONLY]
        if bekker:
            raise parameters.FreeError(f"{bekker[0]}: a Bekker field, but the vehicle's ground.type is 'hard'", "free")
    model = sensor_model(ds, config)
    _check_memory(ds, params, free, config, model)
    problem = residuals.build(ds, params, free, model, config.huber, config.dt_s, config.backend, buckets=True)
    X0 = problem.x0(parameters.multistart(free, params, config.multistart))
    return problem, X0


def sensor_model(ds, config: FitConfig) -> sensor.SensorModel:
    """The fit's sensor model: the dataset's (sensor.resolve) with the config's terms laid over it."""
    return sensor.resolve(ds.synthetic, ds.sensor, offset=config.offsets, drift=config.drift, gain=config.gain,
                          delay=config.delay)


def _check_memory(ds, params, free, config: FitConfig, model) -> None:
    """Refuse a fit whose grid, inputs, Jacobians and tangent rollouts (S starts x the data x one tangent
    per free parameter, FIT_COPIES times) would not fit the memory limit; runs shorter than two steps."""
    if ds.runs[0].steady:
        return
    dt = residuals.simulation_dt(ds, params, config.dt_s)
    N = dataset.steps(ds, dt)
    R, C, S = len(ds.runs), len(ds.targets), config.multistart
    n, r = residuals.bucket(N, residuals.STEPS_PER_OCTAVE), residuals.bucket(R, residuals.RUNS_PER_OCTAVE)  # padded
    K = len(free) + len(model.names(range(r)))
    floats = r * n * (limits.INPUT_FLOATS + 2 * C) + FIT_COPIES * S * C * r * n * (len(free) + 1 + K)
    longest = max(ds.runs, key=lambda r: r.duration_s)
    limits.check(floats * limits.FLOAT, f"{ds.root}: {R} runs on a {N:.3g}-step grid (dt = {dt:g} s; run "
                                        f"{longest.id!r} lasts {longest.duration_s:g} s), {S} start(s),")


def _checkpoint_into(out: Path, work: Path) -> None:
    """Resuming into a fresh working folder: start from the finished fit's checkpoint in out, if any."""
    if not (work / CHECKPOINT).exists() and (out / CHECKPOINT).is_file():
        shutil.copyfile(out / CHECKPOINT, work / CHECKPOINT)


def fit(folder, out, config: FitConfig = FitConfig(), resume: bool = False, progress: bool = True,
        prepared=None, announce=None) -> dict:
    """Fit a dataset folder and write fit.json, fitted_vehicle.toml, traces.npz, plots and the checkpoint
    to out, as a whole (tdyn.outputs: built in .OUT.partial beside it, which a killed fit leaves for
    resume=True to continue in). `prepared`: the (problem, X0) of prepare(folder, config), when the
    caller already built it; `announce(problem, X0)`: called once the folder is locked, before the
    first iteration."""
    t0 = time.perf_counter()
    out = Path(out)
    problem, X0 = prepared or prepare(folder, config)
    with outputs.staged(out, "fit", resume=resume, resumable=True) as work:
        if resume:
            _checkpoint_into(out, work)
            optimize.resume_state(problem, config.options, X0, work / CHECKPOINT)  # refused before any output
        if announce is not None:
            announce(problem, X0)
        return _run(problem, X0, config, work, resume, progress, t0)


def _run(problem, X0, config: FitConfig, work: Path, resume: bool, progress: bool, t0: float) -> dict:
    """The fit itself: optimise with a checkpoint per iteration, analyse the best optimum, write the files."""
    state, r, J, y = optimize_starts(problem, X0, config, work / CHECKPOINT, resume, progress)
    best = int(np.argmin(state.cost))
    return write_result(problem, X0, config, work, state, (r[best], J[best], y[best]), t0)


def optimize_starts(problem, X0, config: FitConfig, checkpoint: Path, resume: bool, progress: bool):
    """optimize.run from the starts X0 with its progress bar: (state, r, J, y) at the final points."""
    bar = Progress(config.options.max_iterations) if progress else None
    try:
        return optimize.run(problem, X0, config.options, checkpoint, resume, bar)
    finally:
        if bar is not None:
            bar.close()


def write_result(problem, X0, config: FitConfig, work: Path, state, best_linearisation, t0: float) -> dict:
    """Analyse the best start's optimum (its residuals, Jacobian and model channels) and write fit.json,
    fitted_vehicle.toml, traces.npz and the plots into work; returns fit.json's content."""
    r, J, y = best_linearisation
    P = problem.n_phys
    theta = np.asarray(parameters.to_theta(problem.static.free, state.x[:, :P]))
    same = optimize.same_optimum(state, theta)
    best = int(np.argmin(state.cost))
    analysis = uncertainty.analyse(problem, state.x[best], r, J)
    estimates = {f.name: float(v) for f, v in zip(problem.static.free, analysis["theta"])}
    vehicle_path = Path(config.vehicle or problem.dataset.vehicle)
    files.atomic_write_text(work / "fitted_vehicle.toml", report.fitted_vehicle_toml(vehicle_path, estimates))
    tr = report.traces(problem, y, state.x[best])
    report.write_traces(work / "traces.npz", tr)
    result = report.fit_json(problem, state, best, analysis, config.options,
                             np.asarray(parameters.to_theta(problem.static.free, X0[:, :P])), same,
                             time.perf_counter() - t0, "fitted_vehicle.toml", theta)
    result["residual_rms_Nm"] = report.residual_rms(tr)
    result["adequacy"] = adequacy.diagnose(tr, problem.sigma)
    if config.profile:
        result["profile"] = profile.profile(problem, state.x[best], J, analysis)
    files.write_json(work / "fit.json", result)
    report.plots(work, result, tr)
    return result
