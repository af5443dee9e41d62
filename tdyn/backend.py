"""The two models behind one interface: the planar model (docs/model.md section 3.7) and the 3D model on
MuJoCo MJX (docs/model.md section 3.9).

A backend is a small frozen, hashable description of a model (it can sit in a static jit argument,
or in a sweep's Plan) with
- `name`: "planar" or "mjx" (NAMES);
- `steady`: whether it can solve steady states (tdyn.steady solves the planar model only);
- `stepper(params, inputs0) -> (state0, step)`: the state at rest for the inputs of the first
  instant, and `step(state, u, u_next) -> (state, outputs)`, which advances one logged sample of
  params.sim.dt_s, the inputs going from u at its start to u_next at its end, and returns the
  outputs at its start, under u (time k dt for sample k).
  Planar: vehicle.initial_state and simulate.step (its exact-tangent custom_jvp Rosenbrock step);
  MJX: tdyn.mjx.dynamics.stepper on its terrain, in `substeps` MJX steps per sample;
- `at_dt(dt_s)`: the backend with its defaults that follow the time step filled in (MJX substeps).

`rollout(backend, params, inputs, state0=None)` scans the stepper over inputs [N] (jitted, one
compile per backend kind and shape; parameter and terrain values are traced); `tangent_rollouts`
rolls out a batch of runs with forward tangents along several parameter directions in one scan (the
fit's Jacobian, docs/model.md section 6). Backends are pytrees
too (the MJX terrain is a leaf), so a rollout can be vmapped over terrains. `by_name(name, **options)`
builds one for an entry point; the 3D backend imports MuJoCo only when it is asked for.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from tdyn import simulate
from tdyn.params import ParamError, VehicleParams
from tdyn.scenario import Inputs
from tdyn.vehicle import initial_state

NAMES = ("planar", "mjx")


@dataclass(frozen=True)
class Planar:
    """The planar model: body in the ground plane, quasi-static load transfer (docs/model.md section 3)."""

    name: ClassVar[str] = "planar"
    steady: ClassVar[bool] = True

    def at_dt(self, dt_s: float) -> Planar:
        return self

    def stepper(self, params: VehicleParams, inputs0: Inputs):
        """(vehicle.initial_state at rest, simulate.step of params)."""
        return initial_state(params, inputs0), functools.partial(simulate.step, params)


@dataclass(frozen=True, eq=False)
class MJX:
    """The 3D model (tdyn.mjx): roll, pitch and tire vertical dynamics on a terrain.

    - terrain: a tdyn.mjx.terrain.Terrain (None: flat ground; grades come from the inputs).
    - substeps: MJX steps per logged sample (None: steps of at most dynamics.MAX_SUBSTEP_S, set by at_dt).
    Equal (and hashed) by value, so the terrain must be concrete where a backend is a static argument.
    """

    terrain: Any = None
    substeps: int | None = None
    name: ClassVar[str] = "mjx"
    steady: ClassVar[bool] = False

    def at_dt(self, dt_s: float) -> MJX:
        if self.substeps is not None:
            return self
        from tdyn.mjx import dynamics

        return dataclasses.replace(self, substeps=dynamics.default_substeps(float(dt_s)))

    def stepper(self, params: VehicleParams, inputs0: Inputs):
        """tdyn.mjx.dynamics.stepper on this terrain; substeps must be set (at_dt)."""
        from tdyn.mjx import dynamics, terrain

        if self.substeps is None:
            raise ValueError("MJX.stepper needs substeps; take backend.at_dt(dt_s) first")
        ground = terrain.flat() if self.terrain is None else self.terrain
        return dynamics.stepper(params, inputs0, ground, self.substeps)

    def _key(self):
        leaves = None if self.terrain is None else tuple(
            (np.shape(a), tuple(np.ravel(a).tolist())) for a in jax.tree.leaves(self.terrain))
        return self.substeps, leaves

    def __eq__(self, other) -> bool:
        return type(other) is MJX and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


Backend = Planar | MJX
jax.tree_util.register_dataclass(Planar, data_fields=[], meta_fields=[])
jax.tree_util.register_dataclass(MJX, data_fields=["terrain"], meta_fields=["substeps"])


def by_name(name: str, **options) -> Backend:
    """The backend called name (NAMES) with its options (MJX: terrain, substeps). ParamError for an
    unknown name (argument "backend") or an option the backend does not take (argument: the option);
    ImportError with the install line when the 3D backend is asked for and MuJoCo MJX is missing."""
    kinds = {"planar": Planar, "mjx": MJX}
    if name not in kinds:
        raise ParamError(f"{name!r}: unknown; known: {', '.join(NAMES)}", argument="backend")
    known = {f.name for f in dataclasses.fields(kinds[name])}
    for key in options:
        if key not in known:
            raise ParamError(f"needs the 3D model (the mjx backend), not the {name} one", argument=key)
    if kinds[name] is MJX:
        from tdyn.mjx import _mujoco

        _mujoco.load()
    return kinds[name](**options)


@functools.partial(jax.jit, static_argnames="checkpoint_steps")
def _rollout(backend: Backend, params: VehicleParams, inputs: Inputs, state0, checkpoint_steps: int | None, after):
    start, step = backend.stepper(params, jax.tree.map(lambda a: a[0], inputs))
    return simulate.scan(step, start if state0 is None else state0, inputs, checkpoint_steps, after)


def rollout(backend: Backend, params: VehicleParams, inputs: Inputs, state0=None,
            checkpoint_steps: int | None = None, after: Inputs | None = None):
    """Roll the vehicle out on backend over inputs with a leading time axis [N] (scenario.py).

    state0: the start (default: the backend's state at rest for the first inputs). checkpoint_steps
    (static): scan in jax.checkpoint segments of that many steps, for reverse mode through long
    horizons (the values are the same). after: the inputs of the instant after the last sample, to
    which the last step goes (default: the last held), so a horizon rolled out in pieces equals one
    rollout. Returns (final state, outputs), every output stacked over time ([N] or [N, 4]), logged at
    k dt. The MJX substeps default from params.sim.dt_s, which must then be concrete (pass
    MJX(substeps=...) to roll out inside a transformation over dt).
    """
    return _rollout(backend.at_dt(params.sim.dt_s), params, inputs, state0, checkpoint_steps, after)


def _along(f, primals: tuple, tangents: tuple):
    """(f(*primals), the jvp of f along each of P stacked tangent directions, leading axis [P])."""
    return jax.vmap(lambda *t: jax.jvp(f, primals, t), out_axes=(None, 0))(*tangents)


def tangent_rollouts(backend: Backend, params_of, x, inputs: Inputs, names: tuple[str, ...]):
    """Channels of a batch of R rollouts from rest and their derivatives in x, in one scan.

    params_of: x [P] -> the runs' parameters (a batch of R runs: leading axis [R] on every leaf);
    inputs [R, N]; names: output channels (one value per instant); backend: with its time-step
    defaults set (`at_dt`). Returns (y [C, R, N], dy [C, R, N, P]): the channels of `rollout` for each
    run and their derivatives in each x_j, the forward sensitivities z'_k+1 = (d step / d(z, p)) (z'_k,
    p') carried beside the state. The values are jax.jacfwd's of the vmapped rollouts; carried by
    hand, the scan's body is traced once, where jacfwd of vmap of a scan transforms it once per layer
    (docs/model.md section 6). Traceable; jit it at the call site.
    """
    p, dp = _along(params_of, (x,), (jnp.eye(x.shape[0], dtype=x.dtype),))
    u0 = jax.tree.map(lambda a: a[:, 0], inputs)
    start = jax.vmap(lambda q, u: backend.stepper(q, u)[0])
    s0, d_s0 = _along(lambda q: start(q, u0), (p,), (dp,))
    by_time = jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), inputs)

    def advance(q, s, u, u_next):
        s1, out = jax.vmap(lambda qq, ss, a, b: backend.stepper(qq, a)[1](ss, a, b))(q, s, u, u_next)
        return s1, jnp.stack([out[c] for c in names])

    def body(carry, u_pair):
        s, d_s = carry
        (s1, y), (d_s1, d_y) = _along(lambda q, ss: advance(q, ss, *u_pair), (p, s), (dp, d_s))
        return (s1, d_s1), (y, d_y)

    _, (y, dy) = jax.lax.scan(body, (s0, d_s0), (by_time, simulate.next_inputs(by_time)))
    return jnp.transpose(y, (1, 2, 0)), jnp.transpose(dy, (2, 3, 0, 1))


def channels(backend: Backend, params: VehicleParams, inputs0: Inputs) -> dict[str, jax.ShapeDtypeStruct]:
    """The output channels of one step of backend (name -> shape and dtype), without running it."""
    state0, step = backend.at_dt(params.sim.dt_s).stepper(params, inputs0)
    return jax.eval_shape(lambda: step(state0, inputs0, inputs0)[1])
