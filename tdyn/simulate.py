"""Fixed-step stiff integration and lax.scan rollouts (docs/model.md section 3.7).

The tire slip stiffness against the driveline and body inertia gives time constants well below
1 ms (at standstill, with slip regularised by v_eps, they shrink further), so explicit schemes need
dt ~ 0.1 ms. We use the linearly implicit (Rosenbrock) Euler method on the integrated states z of
the non-autonomous system z' = f(z, u(t)):

    (I - h J) dz = h (f(z, u_k) + f_u (u_k+1 - u_k)),   J = df/dz, f_u = df/du by forward mode,
    z <- z + dz,

which is L-stable on the linearised dynamics, so dt = 2-5 ms is stable down to standstill, and whose
fixed points are exactly those of f (steady outputs do not depend on dt). The input term is the
Rosenbrock scheme's time derivative h f_t, with u(t) linear over the step: without it, the step
answers the input one step late, a lag of dt in every input-driven output (docs/model.md section 3.7). The pose (x, y, psi),
which no force depends on, follows from the new velocities (semi-implicit Euler).

`rollout(params, state0, inputs)` is jitted once per shape; parameter values are traced, so new
values do not recompile. Batch it with `jax.vmap` at the call site (see `batch_rollout`). It is the
planar kernel behind `tdyn.backend.Planar`, whose `(state0, step)` stepper is this module's `step`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from tdyn.params import VehicleParams
from tdyn.scenario import Inputs
from tdyn.vehicle import State, derivative


def solve_dense(Amat, b):
    """Solve the small dense system Amat x = b (Amat [n, n], b [n] or [n, k]) by Gauss-Jordan
    elimination with partial pivoting on the augmented matrix [Amat | b] (docs/model.md section 3.7).

    Step k swaps the row of the largest |pivot| among rows k..n-1 into row k, scales it to a unit
    pivot and eliminates column k from every other row; after n steps the augmented columns hold x.
    Written in jnp, so under vmap it is one vectorised program over the batch: LAPACK's batched
    getrf (jnp.linalg.solve) splits large batches over the intra-op thread pool and waits inside a
    pool thread, which deadlocks when concurrent solves (two devices, or two independent solves in
    one program) hold every thread of the pool. The n steps are a rolled fori_loop: written out, they
    compiled slower and ran slower in batched rollouts and in the fit's Jacobian (docs/model.md
    section 3.7). A singular Amat gives inf or NaN, as LAPACK does.
    """
    n = Amat.shape[-1]
    ab = jnp.concatenate([Amat, b.reshape(n, -1)], axis=1)
    rows = jnp.arange(n)

    def eliminate(k, ab):
        p = jnp.argmax(jnp.where(rows >= k, jnp.abs(ab[:, k]), -1.0))
        swap = (rows == k).astype(ab.dtype) - (rows == p).astype(ab.dtype)
        ab = ab + swap[:, None] * (ab[p] - ab[k])[None, :]
        pivot_row = ab[k] / ab[k, k]
        return jnp.where((rows == k)[:, None], pivot_row[None, :], ab - ab[:, k, None] * pivot_row[None, :])

    ab = jax.lax.fori_loop(0, n, eliminate, ab)
    return ab[:, n:].reshape(b.shape)


def _rates(params: VehicleParams, pose, z, inputs: Inputs, unravel):
    """(f(z) raveled, outputs) of vehicle.derivative at pose and integrated states z."""
    _, rates, outputs = derivative(params, State(pose=pose, dyn=unravel(z)), inputs)
    return ravel_pytree(rates)[0], outputs


def _input_step(inputs: Inputs, inputs_next: Inputs) -> Inputs:
    """u_k+1 - u_k, the input's change over the step."""
    return jax.tree.map(jnp.subtract, inputs_next, inputs)


def next_inputs(inputs: Inputs, after: Inputs | None = None) -> Inputs:
    """The inputs of the following sample, u_k+1 for each k, of inputs with a leading time axis [N];
    u_N is `after` (one instant), or the last one held (u_N = u_N-1) when it is None."""
    last = jax.tree.map(lambda a: a[-1:], inputs) if after is None else jax.tree.map(lambda a: a[None], after)
    return jax.tree.map(lambda a, b: jnp.concatenate([a[1:], b]), inputs, last)


def _advance_pose(pose, dyn1, h):
    """Semi-implicit Euler for the pose (x, y, psi) from the new body velocities."""
    v_x, v_y, r = dyn1.body[0], dyn1.body[1], dyn1.body[2]
    psi1 = pose[2] + h * r
    return jnp.stack([
        pose[0] + h * (v_x * jnp.cos(psi1) - v_y * jnp.sin(psi1)),
        pose[1] + h * (v_x * jnp.sin(psi1) + v_y * jnp.cos(psi1)),
        psi1,
    ])


def _finish(state: State, z1, outputs, unravel, h):
    dyn1 = unravel(z1)
    outputs = {**outputs, "x_m": state.pose[0], "y_m": state.pose[1], "heading_rad": state.pose[2]}
    return State(pose=_advance_pose(state.pose, dyn1, h), dyn=dyn1), outputs


def _linearise(f, z0, u0, du, h):
    """r = f(z0, u0) + f_u du, the aux of f(z0, u0) and M = I - h J, J = df/dz, by forward mode
    over the n states and the one input direction du; f: (z [n], u) -> (rates [n], aux)."""
    n = z0.shape[0]

    def g(x):
        fz, aux = f(x[:n], jax.tree.map(lambda a, d: a + x[n] * d, u0, du))
        return fz, (fz, aux)

    x0 = jnp.concatenate([z0, jnp.zeros(1, z0.dtype)])
    J, (fz, aux) = jax.jacfwd(g, has_aux=True)(x0)
    return fz + J[:, n], aux, jnp.eye(n, dtype=z0.dtype) - h * J[:, :n]


def linearly_implicit_euler(f, z0, u0, u1, h):
    """One Rosenbrock-Euler step z1 = z0 + (I - h J)^-1 h (f(z0, u0) + f_u (u1 - u0)), J = df/dz.

    f: (z [n], u) -> (rates [n], aux), u a pytree of the inputs u0 at the step's start and u1 at its
    end; h: step [s]. Returns (z1, aux at (z0, u0)). The planar rollout's step (with its own
    tangent, `step`) and the driveline of the 3D backend (tdyn.mjx) take it.
    """
    r, aux, M = _linearise(f, z0, u0, _input_step(u0, u1), h)
    return z0 + solve_dense(M, h * r), aux


def _planar_rates(params, pose, unravel):
    return lambda z, u: _rates(params, pose, z, u, unravel)


@jax.custom_jvp
def step(params: VehicleParams, state: State, inputs: Inputs, inputs_next: Inputs):
    """One Rosenbrock-Euler step of size params.sim.dt_s from the inputs at its start to those at its
    end (inputs_next). Returns (new state, outputs at the old one, under inputs).

    Differentiating it (jax.jvp, jacfwd, grad) uses the exact tangent of the step, written out
    instead of traced through the nested jacfwd: with dz = M^-1 h r, r = f + f_u du, M = I - h J,

        d(dz) = M^-1 h (dr + dJ dz),

    where dr + dJ dz, with dz held fixed, is the tangent of G(z, u, du, p) = f + J dz + f_u du, one
    jvp of f in the direction (dz, du). A parameter tangent then costs about two evaluations of f per
    step, where forward mode through the traced jacfwd costs n + 2 (one per state and the input
    direction). (A tangent of dt_s adds M^-1 dh G.)
    """
    z0, unravel = ravel_pytree(state.dyn)
    h = params.sim.dt_s
    z1, outputs = linearly_implicit_euler(_planar_rates(params, state.pose, unravel), z0, inputs, inputs_next, h)
    return _finish(state, z1, outputs, unravel, h)


@step.defjvp
def _step_jvp(primals, tangents):
    params, state, inputs, inputs_next = primals
    d_params, d_state, d_inputs, d_inputs_next = tangents
    z0, unravel = ravel_pytree(state.dyn)
    du = _input_step(inputs, inputs_next)
    h = params.sim.dt_s
    r, outputs, M = _linearise(_planar_rates(params, state.pose, unravel), z0, inputs, du, h)
    sol = solve_dense(M, jnp.concatenate([h * r[:, None], jnp.eye(z0.shape[0], dtype=z0.dtype)], axis=1))
    dz, M_inv = sol[:, 0], sol[:, 1:]

    def G(p, pose, z, u, du):
        (f, outs), (lin, _) = jax.jvp(_planar_rates(p, pose, unravel), (z, u), (dz, du))
        return f + lin, outs

    dz0 = ravel_pytree(d_state.dyn)[0]
    dh = d_params.sim.dt_s
    (g0, _), (dg, d_outputs) = jax.jvp(G, (params, state.pose, z0, inputs, du),
                                       (d_params, d_state.pose, dz0, d_inputs, _input_step(d_inputs, d_inputs_next)))
    d_z1 = dz0 + M_inv @ (h * dg + dh * g0)
    return jax.jvp(lambda pose, z1, hh, outs: _finish(State(pose=pose, dyn=state.dyn), z1, outs, unravel, hh),
                   (state.pose, z0 + dz, h, outputs), (d_state.pose, d_z1, dh, d_outputs))


def scan(body, state0, inputs, checkpoint_steps: int | None = None, after: Inputs | None = None):
    """jax.lax.scan of body(state, u_k, u_k+1) -> (state, outputs) over inputs with a leading time axis
    [N] (u_k+1 from `next_inputs`, u_N = after or the last held); with checkpoint_steps, in segments of
    that many steps under jax.checkpoint (`_segmented_scan`). The rollout of either backend
    (tdyn.backend.rollout) and of the planar kernel (`rollout`)."""
    pairs = (inputs, next_inputs(inputs, after))
    paired = lambda state, xs: body(state, *xs)
    if checkpoint_steps is None:
        return jax.lax.scan(paired, state0, pairs)
    return _segmented_scan(paired, state0, pairs, checkpoint_steps)


def _rollout(params: VehicleParams, state0: State, inputs: Inputs, checkpoint_steps: int | None = None):
    return scan(functools.partial(step, params), state0, inputs, checkpoint_steps)


def _segmented_scan(body, state0, inputs, segment: int):
    """lax.scan(body, state0, inputs) as an outer scan over segments of `segment` steps, each under
    jax.checkpoint: reverse mode then stores the state at segment ends only and recomputes inside
    a segment, so its memory grows as N / segment + segment instead of N steps of residuals. The
    inputs are padded to whole segments; padded steps hold the state and their outputs are dropped."""
    n = jax.tree.leaves(inputs)[0].shape[0]
    n_seg = -(-n // segment)
    pad = n_seg * segment - n
    padded = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]), inputs)
    live = (jnp.arange(n_seg * segment) < n).reshape(n_seg, segment)
    chunks = jax.tree.map(lambda a: a.reshape((n_seg, segment) + a.shape[1:]), padded)

    def masked(state, xs):
        u, keep = xs
        new, out = body(state, u)
        return jax.tree.map(lambda a, b: jnp.where(keep, a, b), new, state), out

    @jax.checkpoint
    def segment_scan(state, xs):
        return jax.lax.scan(masked, state, xs)

    final, outs = jax.lax.scan(segment_scan, state0, (chunks, live))
    return final, jax.tree.map(lambda a: a.reshape((n_seg * segment,) + a.shape[2:])[:n], outs)


rollout = jax.jit(_rollout, static_argnames="checkpoint_steps")
rollout.__doc__ = """Roll the vehicle out over inputs with a leading time axis [N].

Returns (final state, outputs) with every output stacked over time ([N] or [N, 4]); output k is
logged at the start of step k, at time k*dt. checkpoint_steps (static): segments of that many
steps under jax.checkpoint, for reverse mode through long horizons (`_segmented_scan`); the values
are the same.
"""


@functools.lru_cache(maxsize=None)
def _batched(in_axes):
    return jax.jit(jax.vmap(_rollout, in_axes=in_axes))


def batch_rollout(params: VehicleParams, state0: State, inputs: Inputs, in_axes=(0, 0, 0)):
    """rollout vmapped over scenarios. in_axes: 0 (batched along the leading axis) or None (shared)
    for params, state0 and inputs. One compile per batch shape and in_axes."""
    return _batched(tuple(in_axes))(params, state0, inputs)


def path_deviation(x, y, distance_m=None):
    """(lateral deviation [m], path length [m]) of the reference point's path x, y [N] (traced or
    concrete): the sideways drift y(s = distance_m) - y(0) along the path length s, or at the end of
    the path when distance_m is None; NaN when the path is shorter than distance_m (docs/model.md section 3.6)."""
    s = jnp.concatenate([jnp.zeros(1, x.dtype), jnp.cumsum(jnp.hypot(jnp.diff(x), jnp.diff(y)))])
    if distance_m is None:
        return y[-1] - y[0], s[-1]
    dev = jnp.interp(distance_m, s, y) - y[0]
    return jnp.where(s[-1] >= distance_m, dev, jnp.nan), s[-1]


def lateral_deviation(outputs: dict, distance_m: float) -> float:
    """Sideways drift [m] of the reference point (rear-axle centre) once it has covered distance_m of
    path, from a straight-command rollout's logged ref_x_m, ref_y_m (docs/model.md section 3.6). Concrete values."""
    dev, s = path_deviation(jnp.asarray(outputs["ref_x_m"]), jnp.asarray(outputs["ref_y_m"]), distance_m)
    if float(s) < distance_m:
        raise ValueError(f"the run covered {float(s):.1f} m, less than the {distance_m:g} m asked for")
    return float(dev)

