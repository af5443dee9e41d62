"""Fixed-step stiff integration and lax.scan rollouts (DESIGN 3.7).

The tire slip stiffness against the driveline and body inertia gives time constants well below
1 ms (at standstill, with slip regularised by v_eps, they shrink further), so explicit schemes need
dt ~ 0.1 ms. We use the linearly implicit (Rosenbrock) Euler method on the integrated states z:

    (I - h J) dz = h f(z),   J = df/dz by forward mode (jax.jacfwd),   z <- z + dz,

which is L-stable on the linearised dynamics, so dt = 2-5 ms is stable down to standstill, and whose
fixed points are exactly those of f (steady outputs do not depend on dt). The pose (x, y, psi),
which no force depends on, follows from the new velocities (semi-implicit Euler).

`rollout(params, state0, inputs)` is jitted once per shape; parameter values are traced, so new
values do not recompile. Batch it with `jax.vmap` at the call site (see `batch_rollout`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from tdyn.params import VehicleParams
from tdyn.scenario import Inputs
from tdyn.vehicle import State, derivative


def solve_dense(Amat, b):
    """Solve the small dense system Amat x = b by unrolled Gaussian elimination with partial pivoting.

    n is static and small (< 20); unrolled elementwise code vectorises under vmap, where batched
    LAPACK calls on the CPU run one tiny matrix at a time.
    """
    n = b.shape[0]
    M = jnp.concatenate([Amat, b[:, None]], axis=1)
    for k in range(n):
        col = jnp.abs(M[k:, k])
        p = k + jnp.argmax(col)
        rows = jnp.arange(n)
        perm = jnp.where(rows == k, p, jnp.where(rows == p, k, rows))
        M = M[perm]
        pivot = M[k, k]
        factors = M[k + 1:, k] / pivot
        M = M.at[k + 1:].add(-factors[:, None] * M[k][None, :])
    x = jnp.zeros((n,), b.dtype)
    for k in reversed(range(n)):
        x = x.at[k].set((M[k, n] - jnp.dot(M[k, k + 1:n], x[k + 1:])) / M[k, k])
    return x


def linearly_implicit_euler(f, z0, h):
    """One Rosenbrock-Euler step z1 = z0 + (I - h J)^-1 h f(z0), J = df/dz by forward mode.

    f: z [n] -> (rates [n], aux); h: step [s]. Returns (z1, aux at z0). Shared by the planar rollout
    and the driveline of the 3D backend (tdyn.mjx).
    """
    def g(z):
        fz, aux = f(z)
        return fz, (fz, aux)

    J, (fz, aux) = jax.jacfwd(g, has_aux=True)(z0)
    n = z0.shape[0]
    return z0 + solve_dense(jnp.eye(n, dtype=z0.dtype) - h * J, h * fz), aux


def step(params: VehicleParams, state: State, inputs: Inputs):
    """One Rosenbrock-Euler step of size params.sim.dt_s. Returns (new state, outputs at the old one)."""
    h = params.sim.dt_s
    z0, unravel = ravel_pytree(state.dyn)

    def f(z):
        _, rates, outputs = derivative(params, State(pose=state.pose, dyn=unravel(z)), inputs)
        return ravel_pytree(rates)[0], outputs

    z1, outputs = linearly_implicit_euler(f, z0, h)
    dyn1 = unravel(z1)
    v_x, v_y, r = dyn1.body[0], dyn1.body[1], dyn1.body[2]
    psi1 = state.pose[2] + h * r
    pose1 = jnp.stack([
        state.pose[0] + h * (v_x * jnp.cos(psi1) - v_y * jnp.sin(psi1)),
        state.pose[1] + h * (v_x * jnp.sin(psi1) + v_y * jnp.cos(psi1)),
        psi1,
    ])
    outputs = {**outputs, "x_m": state.pose[0], "y_m": state.pose[1], "heading_rad": state.pose[2]}
    return State(pose=pose1, dyn=dyn1), outputs


def _rollout(params: VehicleParams, state0: State, inputs: Inputs):
    def body(state, u):
        return step(params, state, u)

    return jax.lax.scan(body, state0, inputs)


rollout = jax.jit(_rollout)
rollout.__doc__ = """Roll the vehicle out over inputs with a leading time axis [N].

Returns (final state, outputs) with every output stacked over time ([N] or [N, 4]); output k is
logged at the start of step k, at time k*dt.
"""


@functools.lru_cache(maxsize=None)
def _batched(in_axes):
    return jax.jit(jax.vmap(_rollout, in_axes=in_axes))


def batch_rollout(params: VehicleParams, state0: State, inputs: Inputs, in_axes=(0, 0, 0)):
    """rollout vmapped over scenarios. in_axes: 0 (batched along the leading axis) or None (shared)
    for params, state0 and inputs. One compile per batch shape and in_axes."""
    return _batched(tuple(in_axes))(params, state0, inputs)


def lateral_deviation(outputs: dict, distance_m: float) -> float:
    """Sideways drift [m] of the reference point (rear-axle centre) once it has covered distance_m of
    path, from a straight-command rollout's logged ref_x_m, ref_y_m (DESIGN 3.6). Concrete values."""
    x, y = np.asarray(outputs["ref_x_m"]), np.asarray(outputs["ref_y_m"])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    if s[-1] < distance_m:
        raise ValueError(f"the run covered {s[-1]:.1f} m, less than the {distance_m:g} m asked for")
    return float(np.interp(distance_m, s, y) - y[0])


def final_values(outputs: dict, window: int = 1) -> dict:
    """The mean of the last `window` samples of each output (the end of a rollout)."""
    return {k: jnp.mean(v[-window:], axis=0) for k, v in outputs.items()}
