"""The fit job end to end (what `tdyn fit` runs, and the notebooks call): load and check the dataset,
build the batched problem, optimise from one or more starts with a checkpoint per iteration,
analyse the uncertainty at the best optimum and write everything atomically.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from tdyn.identify import dataset, optimize, parameters, report, residuals, uncertainty
from tdyn import backend as tdyn_backend
from tdyn import files
from tdyn.identify.fit_state import FitState
from tdyn.params import BEKKER_ONLY, load_vehicle
from tdyn.progress import bar as progress_bar

CHECKPOINT = "checkpoint.json"


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """What to fit and how (the library arguments behind `tdyn fit`'s flags): free fields ("name" or
    "name=LO:HI") and priors ("name=MEAN:SD"), the number of starts, the nuisance parameters (a sensor
    offset per run, a common gain), the Huber threshold [sigma], the simulation grid dt_s [s], the
    starting vehicle with overrides, the model backend and the optimiser options."""

    free: tuple[str, ...] | None = None  # None: parameters.DEFAULT_FREE (DEFAULT_FREE_BEKKER on soft soil)
    priors: tuple[str, ...] = ()
    multistart: int = 1
    offsets: bool = True
    gain: bool = False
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
    ds = dataset.load(folder)
    params = load_vehicle(config.vehicle or ds.vehicle, list(config.overrides))
    dataset.check_vehicle(ds, params)
    names = config.free or (parameters.DEFAULT_FREE_BEKKER if params.ground.type == "bekker" else parameters.DEFAULT_FREE)
    free = parameters.parse_free(names, params.ground.type, config.priors)
    if params.ground.type == "hard":
        bekker = [f.name for f in free if f.name.split(".")[1] in BEKKER_ONLY]
        if bekker:
            raise parameters.FreeError(f"{bekker[0]}: a Bekker field, but the vehicle's ground.type is 'hard'", "free")
    problem = residuals.build(ds, params, free, config.offsets, config.gain, config.huber, config.dt_s, config.backend)
    X0 = problem.x0(parameters.multistart(free, params, config.multistart))
    return problem, X0


def fit(folder, out, config: FitConfig = FitConfig(), resume: bool = False, progress: bool = True,
        prepared=None) -> dict:
    """Fit a dataset folder and write fit.json, fitted_vehicle.toml, traces.npz and plots to out.
    `prepared`: the (problem, X0) of prepare(folder, config), when the caller already built it."""
    t0 = time.perf_counter()
    out = Path(out)
    problem, X0 = prepared or prepare(folder, config)
    bar = Progress(config.options.max_iterations) if progress else None
    try:
        state, r, J, y = optimize.run(problem, X0, config.options, out / CHECKPOINT, resume, bar)
    finally:
        if bar is not None:
            bar.close()
    P = problem.n_phys
    theta = np.asarray(parameters.to_theta(problem.static.free, state.x[:, :P]))
    same = optimize.same_optimum(state, theta)
    best = int(np.argmin(state.cost))
    analysis = uncertainty.analyse(problem, state.x[best], r[best], J[best])
    estimates = {f.name: float(v) for f, v in zip(problem.static.free, analysis["theta"])}
    vehicle_path = Path(config.vehicle or problem.dataset.vehicle)
    files.atomic_write_text(out / "fitted_vehicle.toml", report.fitted_vehicle_toml(vehicle_path, estimates))
    tr = report.traces(problem, y[best], state.x[best])
    report.write_traces(out / "traces.npz", tr)
    result = report.fit_json(problem, state, best, analysis, config.options,
                             np.asarray(parameters.to_theta(problem.static.free, X0[:, :P])), same,
                             time.perf_counter() - t0, "fitted_vehicle.toml", theta)
    result["residual_rms_Nm"] = report.residual_rms(tr)
    files.write_json(out / "fit.json", result)
    report.plots(out, result, tr)
    return result
