"""Least-squares fitting (docs/model.md section 6): the optimisers (OPTIMIZERS) run by one driver loop that
checkpoints the fit state after every iteration and reports progress.

"lm" is Levenberg-Marquardt on forward-mode Jacobians with every start in lock step (identify.lm),
"adam" and "lbfgs" the optax optimisers on reverse-mode gradients from one start
(identify.optax_fit); each is an init / step pair on the immutable fit state (identify.fit_state).
The checkpoint is that state as JSON with exact float round trips, under a fingerprint of
everything that determines the fit's path; a resumed fit re-evaluates the saved point and goes on
with identical arithmetic, so it ends where the uninterrupted fit ends, bit for bit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from pathlib import Path
from typing import Callable

import jax
import numpy as np

from tdyn import files, reading
from tdyn.identify import fit_state, lm, optax_fit
from tdyn.identify.fit_state import FitState
from tdyn.identify.residuals import Problem, evaluate
from tdyn.params import ParamError

OPTIMIZERS = {"lm": lm.levenberg_marquardt, "adam": optax_fit.optax_optimizer, "lbfgs": optax_fit.optax_optimizer}
ONE_START = ("adam", "lbfgs")


@dataclasses.dataclass(frozen=True)
class Options:
    """optimizer: a key of OPTIMIZERS; max_iterations: the budget; xtol, ftol, gtol: the stop tests'
    tolerances [-] (identify.lm, identify.optax_fit); lambda0: LM's first damping [-];
    learning_rate: adam's, in the unconstrained space."""

    optimizer: str = "lm"
    max_iterations: int = 100
    xtol: float = 1e-8
    ftol: float = 1e-8
    gtol: float = 1e-10
    lambda0: float = 1e-3
    learning_rate: float = 0.05


class ResumeError(ParamError):
    """A checkpoint that is missing or belongs to another fit (one line, about the argument "resume")."""


def fingerprint(problem: Problem, options: Options, X0: np.ndarray) -> str:
    """A hash of everything that determines the fit's path: data, vehicle, free set, options (but the
    iteration budget, which a resumed fit may raise), starts."""
    h = hashlib.sha256()
    for run in problem.dataset.runs:
        h.update(run.file.read_bytes())
    h.update((problem.dataset.root / "dataset.toml").read_bytes())
    opts = {k: v for k, v in dataclasses.asdict(options).items() if k != "max_iterations"}
    h.update(repr((problem.static, problem.dt_s, opts)).encode())
    leaves, treedef = jax.tree.flatten(problem.base)
    h.update(str(treedef).encode())
    for leaf in leaves:
        h.update(np.asarray(leaf).tobytes())
    h.update(np.asarray(X0, float).tobytes())
    h.update(np.asarray(problem.arrays.data).tobytes())
    return h.hexdigest()[:16]


def check(options: Options, starts: int) -> None:
    """Refuse options that cannot run (ParamError naming the argument): an unknown optimiser, fewer than
    one start or iteration, several starts for a one-start optimiser."""
    if options.optimizer not in OPTIMIZERS:
        raise ParamError(f"{options.optimizer!r} is not one of {', '.join(OPTIMIZERS)}", "optimizer")
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        raise ParamError(f"must be an integer >= 1, got {starts!r}", "multistart")
    n = options.max_iterations
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParamError(f"must be an integer >= 1, got {n!r}", "max_iterations")
    if options.optimizer in ONE_START and starts != 1:
        raise ParamError(f"{options.optimizer} runs one start; lm runs several (multistart)", "optimizer")


def _resume(checkpoint: Path | None, key: str, X0: np.ndarray) -> FitState:
    """The state of a checkpoint of this fit (fingerprint `key`, starts X0); ResumeError (one line) for
    a missing, damaged or foreign checkpoint."""
    if checkpoint is None or not checkpoint.is_file():
        raise ResumeError(f"found no checkpoint at {checkpoint}; run the fit afresh first", "resume")
    try:
        saved = reading.read_json(checkpoint, "a checkpoint written by tdyn fit", ResumeError)
    except ResumeError as err:
        raise ResumeError(f"{err.detail}; start the fit afresh (without --resume)", "resume") from None
    if not isinstance(saved, dict) or saved.get("fingerprint") != key:
        raise ResumeError(f"found {checkpoint} of a different fit (dataset, vehicle, free set or options "
                          "changed); start the fit afresh", "resume")
    try:
        state = FitState.from_json(saved)
        fit_state.check_shape(state, X0.shape)
    except (KeyError, TypeError, ValueError, IndexError) as err:
        raise ResumeError(f"{checkpoint}: is damaged ({type(err).__name__}: {str(err)[:120]}); start the fit "
                          "afresh", "resume") from None
    return state


def resume_state(problem: Problem, options: Options, X0: np.ndarray, checkpoint: Path) -> FitState:
    """The state a resumed fit goes on from: the checkpoint, refused (ResumeError, one line) when it is
    missing, damaged or of another fit."""
    return _resume(checkpoint, fingerprint(problem, options, X0), X0)


def run(problem: Problem, X0: np.ndarray, options: Options, checkpoint: Path | None = None, resume: bool = False,
        on_iteration: Callable[[FitState, float], None] | None = None):
    """Fit from the starts X0 [S, K] until every start stops or the budget is spent, writing the
    state to `checkpoint` after every iteration (and resuming from it when asked) and calling
    on_iteration(state, seconds) after each. Returns (state, r, J, y) at the final points of every
    start (y: the model channels, as residuals.evaluate gives them)."""
    check(options, X0.shape[0])
    key = fingerprint(problem, options, X0)
    if resume:
        state = _resume(checkpoint, key, X0)
    else:
        state = fit_state.start(X0, options.lambda0)
        if checkpoint is not None:
            files.write_json(checkpoint, state.to_json(key))
    optimizer = OPTIMIZERS[options.optimizer](problem, options)
    state = optimizer.init(state)
    while not np.all(state.done) and state.iteration < options.max_iterations:
        t0 = time.perf_counter()
        state = optimizer.step(state)
        seconds = time.perf_counter() - t0
        if checkpoint is not None:
            files.write_json(checkpoint, state.to_json(key))
        if on_iteration:
            on_iteration(state, seconds)
    state = fit_state.stopped(state, "max_iterations")
    if state.r is None:  # the optax steps carry no Jacobian: one evaluation at the end
        r, J, y = evaluate(problem, state.x)
        return dataclasses.replace(state, r=r, J=J, y=y), r, J, y
    return state, state.r, state.J, state.y


def same_optimum(state: FitState, theta: np.ndarray, rtol_cost: float = 1e-6, rtol_theta: float = 1e-3) -> np.ndarray:
    """Which starts reached the best start's optimum: cost within rtol_cost (relative, or 1e-12
    absolute) and every physical parameter within rtol_theta of the best's."""
    best = int(np.argmin(state.cost))
    c0 = state.cost[best]
    near_cost = np.abs(state.cost - c0) <= rtol_cost * abs(c0) + 1e-12
    scale = np.maximum(np.abs(theta[best]), 1e-12)
    near_theta = np.all(np.abs(theta - theta[best]) <= rtol_theta * scale + 1e-9, axis=1)
    return near_cost & near_theta
