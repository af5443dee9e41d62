"""Steady operating points by safeguarded Newton with implicit-function gradients (docs/model.md section 3.8).

A steady state is a root of the rates of the integrated states, f(z) = 0 (the pose keeps moving).
With zero steer this is the straight run (a very large circle when the CoG is off the centreline);
with a steer input it is a steady circle. The solve is Newton's method with an affine-invariant
damping test (Deuflhard's natural monotonicity: a step length is accepted when the simplified Newton
correction shrinks), in a while_loop that stops each point once converged (jit/vmap clean). Where
it has not converged (a no-spin release or strong wind-up between the guess and the root can send it
astray), the root is sought again from the guess by pseudo-transient continuation, which follows the
physical transient to the stable steady state a rollout would reach. Derivatives of the root with
respect to the parameters come from the implicit-function theorem (a `jax.custom_jvp`), not from
unrolling the iterations:  dz*/dp = -(df/dz)^-1 df/dp.

A steady state needs a drive that fixes the speed: the "speed" source and the hydrostatic drive (its
pump flow) do; a prescribed motor torque on hard ground does not (the speed then grows or falls
without bound), and is refused. Each drive source supplies its own initial guess.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from tdyn.params import VehicleParams
from tdyn.scenario import Inputs
from tdyn.simulate import solve_dense
from tdyn import ground, loads
from tdyn.vehicle import State, derivative, drive_source, initial_state, static_contact

NEWTON_ITERATIONS = 30
CONVERGED = 1e-12  # relative Newton correction max_i |dz_i| / max(|z_i|, 1) at which the iteration stops
ACCEPTED = 1e-9  # a steady state whose further correction is below this is reported converged
PTC_ITERATIONS = 200
PTC_DT0_S = 1e-3  # first pseudo-time step [s], short against the wheel-spin time constants
STEP_LENGTHS = 2.0 ** -np.arange(12)  # damping factors, tried longest first until one passes (numpy: no
# array at import, so an entry point can still set the device count)


def _flat_rates(params, pose, unravel, inputs):
    """f: z [n] -> the rates [n] of the flattened integrated states z at a fixed pose (outputs dropped)."""
    def f(z):
        _, rates, _ = derivative(params, State(pose=pose, dyn=unravel(z)), inputs)
        return ravel_pytree(rates)[0]

    return f


def _relative(z, dz):
    return jnp.max(jnp.abs(dz) / jnp.maximum(jnp.abs(z), 1.0))


def _jacobian_and_rates(f, z):
    """(df/dz [n, n], f(z) [n]) from one forward-mode pass."""
    return jax.jacfwd(lambda x: (f(x), f(x)), has_aux=True)(z)


def _rate_norm(z, r):
    """RMS of the rates relative to max(|z|, 1) [1/s]."""
    return jnp.sqrt(jnp.mean((r / jnp.maximum(jnp.abs(z), 1.0)) ** 2))


def solve(f, z0, newton_iterations=NEWTON_ITERATIONS, ptc_iterations=PTC_ITERATIONS, dt0_s=PTC_DT0_S):
    """Root of f from the guess z0: damped Newton, and where it has not converged after
    `newton_iterations`, pseudo-transient continuation from z0 again. Returns (z, size): the iterate
    with the smallest simplified Newton correction seen, and that correction's relative size
    max_i |s_i| / max(|z_i|, 1), s = -(df/dz)^-1 f(z) with df/dz at the iterate before.

    Newton: z+ = z + t dz, dz = -(df/dz)^-1 f(z), with the longest t in STEP_LENGTHS whose simplified
    correction -(df/dz)^-1 f(z + t dz) shrinks by (1 - t/4) (Deuflhard's natural monotonicity test).

    Pseudo-transient continuation (Kelley and Keyes, SIAM J. Numer. Anal. 35, 1998): linearly implicit
    Euler steps of the rates, z+ = z + (I / dt - df/dz)^-1 f(z), the pseudo-time step grown by switched
    evolution relaxation, dt+ = dt ||f(z)|| / ||f(z+)|| (norms relative to max(|z|, 1)), and cut tenfold
    where the step lands on a non-finite point. It follows the transient from z0 to the stable steady
    state that a rollout would reach; as f -> 0, dt grows without bound and the step becomes Newton's.

    Both share one loop body: one linearisation per iteration (it gives f(z) too), then the trial
    step lengths in an inner while_loop, longest first and only as far as the first that passes, so
    a full Newton step costs one evaluation of f beside the linearisation, and f is traced twice in
    all (a traced copy costs compile time). The outer while_loop stops each point once its correction
    is below CONVERGED: under vmap a point's iterates do not depend on the rest of the batch.
    """
    eye = jnp.eye(z0.shape[0])
    total = newton_iterations + ptc_iterations
    lengths = jnp.asarray(STEP_LENGTHS, z0.dtype)

    def body(carry):
        k, z, ptc, dt, best, best_size = carry
        J, r = _jacobian_and_rates(f, z)
        dz = solve_dense(jnp.where(ptc, eye / dt, 0.0) - J, r)

        def trial(c):
            i = c[0] + 1
            z_t = z + lengths[i] * dz
            r_t = f(z_t)
            s_t = solve_dense(J, -r_t)
            return i, z_t, r_t, s_t, jnp.sum(s_t * s_t) < jnp.sum(dz * dz) * (1.0 - lengths[i] / 4.0) ** 2

        # Newton: the longest step length whose correction shrinks (the shortest when none does); the
        # continuation takes the full step (the first trial only) unless it lands on a non-finite point.
        more = lambda c: (c[0] < 0) | (~ptc & ~c[4] & (c[0] + 1 < lengths.shape[0]))
        _, z_t, r_t, s_t, _ = jax.lax.while_loop(more, trial, (-1, z, r, jnp.zeros_like(z), False))
        norm, norm_new = _rate_norm(z, r), _rate_norm(z_t, r_t)
        finite = jnp.isfinite(norm_new) & jnp.all(jnp.isfinite(s_t))
        stay = ptc & ~finite
        znew = jnp.where(stay, z, z_t)
        size = jnp.where(stay, jnp.inf, _relative(znew, s_t))
        dt = jnp.where(finite, jnp.minimum(dt * norm / norm_new, 1e12), dt / 10.0)
        better = size < best_size
        best, best_size = jnp.where(better, znew, best), jnp.where(better, size, best_size)
        restart = (k + 1 == newton_iterations) & ~(best_size <= CONVERGED)
        return (k + 1, jnp.where(restart, z0, znew), ptc | restart, jnp.where(restart, dt0_s, dt), best,
                best_size)

    def cond(carry):
        k, *_, best_size = carry
        return (k < total) & ~(best_size <= CONVERGED)

    init = (0, z0, jnp.asarray(newton_iterations == 0), jnp.asarray(dt0_s, z0.dtype), z0,
            jnp.asarray(jnp.inf, z0.dtype))
    _, _, _, _, best, best_size = jax.lax.while_loop(cond, body, init)
    return best, best_size


def guess(params: VehicleParams, inputs: Inputs) -> State:
    """The starting point of the solve: the drive source's own guess at the load torque of the motion
    resistance (at the static loads, with the compaction of soft soil) and the grade, rolling at the
    speed it gives, with the kinematic (bicycle) yaw rate and lateral velocity of the steer input."""
    src = drive_source(params)
    if src.steady_guess is None:
        raise ValueError(
            f"a steady state needs a drive that fixes the speed (speed, hydrostatic); "
            f"driveline.drive = {params.driveline.drive!r} does not"
        )
    mp, contact = static_contact(params, inputs.grade_rad)
    r_e = jnp.mean(contact.r_e)
    resistance = jnp.sum(ground.resistance(params.ground, contact)) + mp.m * loads.G * jnp.sin(inputs.grade_rad)
    omega_c, drive_states = src.steady_guess(params, inputs, resistance * r_e)
    state = initial_state(params, inputs, speed_mps=omega_c * r_e)
    v = omega_c * r_e
    tan_f, tan_r = jnp.tan(jnp.mean(inputs.steer_rad[:2])), jnp.tan(jnp.mean(inputs.steer_rad[2:]))
    yaw = v * (tan_f - tan_r) / params.body.wheelbase_m
    v_y = v * tan_r + yaw * (params.body.wheelbase_m - mp.x_g)
    body = jnp.stack([v, v_y, yaw])
    return State(pose=state.pose, dyn=dataclasses.replace(state.dyn, body=body, drive=drive_states))


def problem(params: VehicleParams, inputs: Inputs):
    """(f, z0, unravel, pose): the rates f(z) of the flattened integrated states whose root is the
    steady state, the guess z0, the map back to a Dyn and the pose the rates are evaluated at."""
    start = guess(params, inputs)
    z0, unravel = ravel_pytree(start.dyn)
    return _flat_rates(params, start.pose, unravel, inputs), z0, unravel, start.pose


@jax.custom_jvp
def _root(params: VehicleParams, inputs: Inputs):
    """(z*, the residual): the solve from the guess (`problem`). Its derivatives are those of the
    root (`_root_jvp`), not of the iterations."""
    f, z0, _, _ = problem(params, inputs)
    return solve(f, z0)


@_root.defjvp
def _root_jvp(primals, tangents):
    """The implicit-function theorem at the root z*: (df/dz) dz = -(df/dp dp + df/du du), solved by
    the dense solve of the Newton steps (simulate.solve_dense) in a custom_linear_solve, so that
    reverse mode transposes it as the solve with the transposed matrix. A custom_jvp, not
    lax.custom_root: the rule is traced only where the root is differentiated (custom_root traces
    its tangent solve in every program, 0.8 s of the steady sweep's 2.1 s trace)."""
    (params, inputs), (dp, du) = primals, tangents
    z, residual = _root(params, inputs)
    rates = lambda p, u, x: problem(p, u)[0](x)
    _, rhs = jax.jvp(lambda p, u: rates(p, u, z), (params, inputs), (dp, du))
    matvec = lambda x: jax.jvp(lambda y: rates(params, inputs, y), (z,), (x,))[1]
    J = jax.jacfwd(lambda y: rates(params, inputs, y))(z)
    dz = jax.lax.custom_linear_solve(matvec, -rhs, solve=lambda _, b: solve_dense(J, b),
                                     transpose_solve=lambda _, b: solve_dense(J.T, b))
    return (z, residual), (dz, jnp.zeros_like(residual))


def _steady(params: VehicleParams, inputs: Inputs):
    _, _, unravel, pose = problem(params, inputs)
    z, residual = _root(params, inputs)
    state = State(pose=pose, dyn=unravel(z))
    _, _, outputs = derivative(params, state, inputs)
    residual = jax.lax.stop_gradient(residual)
    converged = (residual < ACCEPTED).astype(residual.dtype)
    return state, {**outputs, "steady_residual": residual, "steady_converged": converged}


steady_state = jax.jit(_steady)
steady_state.__doc__ = """Steady operating point for constant inputs (one instant, no time axis).

Returns (state, outputs): outputs as logged by a rollout, plus "steady_residual", the size of the
simplified Newton correction at the returned state relative to each state (max_i |s_i| /
max(|z_i|, 1), s = -(df/dz)^-1 f(z) with df/dz at the iterate before it: the exact correction to
first order near a root), and "steady_converged", 1.0 where that is below ACCEPTED (1e-9), else
0.0: callers test the flag, not the residual. Differentiable in params by the implicit-function
theorem.
"""
