"""Fits spread over the processes of a `jax.distributed` job (docs/model.md section 6.9): the starts of one
multistart fit dealt in blocks over the processes, or a fleet of datasets (one vehicle each) dealt over
them, each fitted into its own output folder.

Multistart: the starts X0 [S, K] are cut into blocks of B = max(MIN_BLOCK, ceil(S / P)) consecutive
starts, one per process (the last padded with copies of its last start, dropped afterwards); each
process runs Levenberg-Marquardt on its block, all its starts in lock step as a one-process fit runs
all of them, with its own checkpoint, and writes its block's final state and its best start's
linearisation into the shared working folder. Process 0 merges the blocks (a block that stopped early
has its final costs repeated in the history, as a stopped start's cost stays in a one-process fit)
and analyses and writes the best optimum. Each start's arithmetic does not depend on how many starts
share its batch (measured: a batch of 4 against two of 2, bit for bit; a batch of one compiles to
another program, hence MIN_BLOCK), so fit.json is the one-process fit's but for its wall time (tested).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import time
from pathlib import Path

import jax
import numpy as np

from tdyn import distributed, files, outputs, reading
from tdyn.identify import job
from tdyn.identify.fit_state import FitState
from tdyn.params import ParamError

MIN_BLOCK = 2


def block(starts: int, processes: int, index: int) -> range:
    """The starts of process `index`: a block of B = max(MIN_BLOCK, ceil(starts / processes))."""
    B = max(MIN_BLOCK, -(-starts // processes))
    return range(min(index * B, starts), min((index + 1) * B, starts))


def _names(work: Path, index: int, processes: int) -> tuple[Path, Path, Path]:
    tag = f"{index}-of-{processes}"
    return work / f"checkpoint-{tag}.json", work / f".starts-{tag}.json", work / f".best-{tag}.npz"


def _fit_block(problem, X0, config, work: Path, resume: bool, progress: bool) -> None:
    """This process's block of starts, fitted; its final state and best linearisation written."""
    S, P, i = X0.shape[0], jax.process_count(), jax.process_index()
    rows = list(block(S, P, i))
    if not rows:
        return
    B = max(MIN_BLOCK, -(-S // P))
    checkpoint, starts, best = _names(work, i, P)
    state, r, J, y = job.optimize_starts(problem, X0[rows + rows[-1:] * (B - len(rows))], config, checkpoint,
                                         resume, progress)
    n = len(rows)
    state = dataclasses.replace(state, x=state.x[:n], lam=state.lam[:n], nu=state.nu[:n], cost=state.cost[:n],
                                done=state.done[:n], reason=state.reason[:n], history=state.history[:, :n],
                                r=None, J=None, y=None)
    b = int(np.argmin(state.cost))
    files.write_json(starts, state.to_json(""))
    buf = io.BytesIO()
    np.savez(buf, r=r[b], J=J[b], y=y[b])
    files.atomic_write_bytes(best, buf.getvalue())


def _merge(work: Path, starts: int) -> tuple[FitState, tuple]:
    """Process 0: the blocks' states as one state of every start, and the best start's (r, J, y); the
    block files removed."""
    P = jax.process_count()
    owners = [i for i in range(P) if block(starts, P, i)]
    states = [FitState.from_json(reading.read_json(_names(work, i, P)[1])) for i in owners]
    iterations = max(s.iteration for s in states)
    history = np.concatenate([np.concatenate([s.history, np.repeat(s.history[-1:], iterations - s.iteration, 0)])
                              for s in states], axis=1)
    cat = lambda name: np.concatenate([getattr(s, name) for s in states])
    state = FitState(cat("x"), cat("lam"), cat("nu"), cat("cost"), cat("done"), sum((s.reason for s in states), ()),
                     iterations, history)
    owner = owners[int(np.searchsorted([block(starts, P, i).stop for i in owners], np.argmin(state.cost), "right"))]
    with np.load(_names(work, owner, P)[2]) as f:
        best = (f["r"], f["J"], f["y"])
    for i in owners:
        for path in _names(work, i, P)[1:]:
            path.unlink()
    return state, best


def fit_multistart(folder, out, config: job.FitConfig, resume: bool = False, progress: bool = True,
                   announce=None) -> dict | None:
    """A multistart fit with its starts spread over the processes of the job (call it on every
    process, `out` on a shared file system). Returns fit.json's content on process 0, None elsewhere;
    distributed.ProcessLost when a process stops (the block checkpoints stay for resume=True on the
    same number of processes)."""
    t0 = time.perf_counter()
    problem, X0 = job.prepare(folder, config)
    first = jax.process_index() == 0
    staged = outputs.staged(out, "fit", resume=resume, resumable=True) if first \
        else contextlib.nullcontext(outputs.working(out))
    with staged as work:
        if first and announce is not None:
            announce(problem, X0)
        distributed.barrier("tdyn.fit.folder")
        _fit_block(problem, X0, config, work, resume, progress and first)
        distributed.barrier("tdyn.fit.starts")
        if not first:
            return None
        state, best = _merge(work, X0.shape[0])
        return job.write_result(problem, X0, config, work, state, best, t0)


def fleet_folders(folders, out) -> list[Path]:
    """The output folder of each dataset of a fleet: out/NAME, NAME the dataset folder's name;
    ParamError for two datasets of one name."""
    names = [Path(f).resolve().name for f in folders]
    for f, n in zip(folders, names):
        if names.count(n) > 1:
            raise ParamError(f"{f}: two datasets are named {n!r}; each fits into {out}/NAME, so the names must "
                             "differ")
    return [Path(out) / n for n in names]


def fit_fleet(folders, out, config: job.FitConfig, resume: bool = False, progress: bool = True,
              announce=None) -> list[dict]:
    """Fit every dataset folder (one vehicle each) into out/NAME, the datasets dealt over the processes
    of the job in turn (one process: all of them, one after another). Returns the fit.json contents of
    this process's datasets."""
    targets = fleet_folders(folders, out)
    P, i = jax.process_count(), jax.process_index()
    results = []
    for folder, target in list(zip(folders, targets))[i::P]:
        prepared = job.prepare(folder, config)
        results.append(job.fit(folder, target, config, resume, progress, prepared,
                               None if announce is None else lambda p, x, f=folder: announce(f, p, x)))
    distributed.barrier("tdyn.fit.fleet")
    return results
