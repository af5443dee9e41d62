"""The fit state (docs/model.md section 6): an immutable pytree of everything the next iteration of an
optimiser needs, for S starts at once, and its checkpoint as JSON with exact float round trips.

Optimisers follow optax's convention (optax `_src/base.py`): a pair of pure functions,
`init(state) -> state` (evaluate a fresh or checkpointed state so it can step) and
`step(state) -> state` (one iteration; returns a new state, never changes its argument), that one
driver loop (identify.optimize.run) calls, checkpoints and reports. JSON writes floats as their
shortest repr, which reads back to the same bits, so a resumed fit goes on with identical arithmetic.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, NamedTuple

import jax
import numpy as np

from tdyn.params import pytree_dataclass


@pytree_dataclass
class FitState:
    """Attributes:
        x: [S, K] the optimiser vectors (unconstrained parameters, then offsets and gain).
        lam: [S] Levenberg-Marquardt damping lambda [-].
        nu: [S] the factor lambda grows by on the next refused step [-].
        cost: [S] F = |r|^2 / 2 at x [-] (inf before the first evaluation).
        done: [S] whether each start has stopped.
        reason: S stop reasons ("" while running; identify.lm and identify.optax_fit name them); static.
        iteration: iterations taken.
        history: [iterations + 1, S] the cost after each iteration ([0, S] before the first evaluation).
        opt_state: optax: its optimiser state (a pytree; read from a checkpoint, the list of its leaves
            until the optimiser's init casts them); None for LM and before optax's init.
        r, J, y: LM: the residuals [S, n], Jacobians [S, n, K] and model channels at x (the next
            step's linearisation); None for optax. Not checkpointed: a resumed fit re-evaluates them.
    """

    x: np.ndarray
    lam: np.ndarray
    nu: np.ndarray
    cost: np.ndarray
    done: np.ndarray
    reason: tuple = dataclasses.field(metadata={"static": True})
    iteration: int
    history: np.ndarray
    opt_state: object = None
    r: np.ndarray | None = None
    J: np.ndarray | None = None
    y: np.ndarray | None = None

    def to_json(self, fingerprint: str) -> dict:
        """The checkpoint: every field but the linearisation (r, J, y), under the fit's fingerprint."""
        opt_state = None if self.opt_state is None else [np.asarray(leaf).tolist() for leaf in jax.tree.leaves(self.opt_state)]
        return {"fingerprint": fingerprint, "x": self.x.tolist(), "lam": self.lam.tolist(), "nu": self.nu.tolist(),
                "cost": self.cost.tolist(), "done": self.done.tolist(), "reason": list(self.reason),
                "iteration": self.iteration, "history": self.history.tolist(), "opt_state": opt_state}

    @classmethod
    def from_json(cls, d: dict) -> "FitState":
        """The state a checkpoint holds (the optax leaves as nested lists, cast by the optimiser's init)."""
        x = np.array(d["x"], float)
        return cls(x, np.array(d["lam"], float), np.array(d["nu"], float), np.array(d["cost"], float),
                   np.array(d["done"], bool), tuple(d["reason"]), int(d["iteration"]),
                   np.array(d["history"], float).reshape(-1, x.shape[0]), d.get("opt_state"))


def check_shape(state: FitState, shape: tuple) -> None:
    """ValueError unless a state read from a checkpoint fits starts of `shape` [S, K]: x [S, K] finite,
    lam, nu, cost, done [S], S reasons, iteration >= 0 and the history [rows, S]."""
    S = shape[0]
    if state.x.shape != tuple(shape) or not np.all(np.isfinite(state.x)):
        raise ValueError(f"x has shape {state.x.shape} (expected {tuple(shape)}, finite)")
    for name in ("lam", "nu", "cost", "done"):
        if getattr(state, name).shape != (S,):
            raise ValueError(f"{name} has shape {getattr(state, name).shape} (expected ({S},))")
    if len(state.reason) != S or not all(isinstance(r, str) for r in state.reason):
        raise ValueError(f"reason must list {S} strings")
    if state.iteration < 0 or state.history.shape[1:] != (S,):
        raise ValueError("iteration or history out of shape")


def start(X0: np.ndarray, lambda0: float) -> FitState:
    """A fresh state at the starts X0 [S, K]: damping lambda0, nothing evaluated yet."""
    S = X0.shape[0]
    return FitState(np.array(X0, float), np.full(S, lambda0), np.full(S, 2.0), np.full(S, math.inf),
                    np.zeros(S, bool), ("",) * S, 0, np.zeros((0, S)))


def next_iteration(state: FitState, **changes) -> FitState:
    """The state with `changes` applied, one iteration on, and the new cost appended to the history."""
    new = dataclasses.replace(state, iteration=state.iteration + 1, **changes)
    return dataclasses.replace(new, history=np.concatenate([state.history, new.cost[None, :]]))


class Optimizer(NamedTuple):
    """An iterative optimiser as two pure functions of the fit state (optax's init / update)."""

    init: Callable[[FitState], FitState]
    step: Callable[[FitState], FitState]


def stopped(state: FitState, reason: str) -> FitState:
    """The state with `reason` given to every start still running (the driver's "max_iterations")."""
    return dataclasses.replace(state, reason=tuple(q if d else reason for q, d in zip(state.reason, state.done)))
