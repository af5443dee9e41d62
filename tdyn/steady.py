"""Steady operating points by safeguarded Newton with implicit-function gradients (DESIGN 3.8).

A steady state is a root of the rates of the integrated states, f(z) = 0 (the pose keeps moving).
With zero steer this is the straight run (a very large circle when the CoG is off the centreline);
with a steer input it is a steady circle. The solve is Newton's method with an affine-invariant
damping test (Deuflhard's natural monotonicity: a step length is accepted when the simplified Newton
correction shrinks), run for a fixed number of iterations so it is jit/vmap clean. Derivatives of
the root with respect to the parameters come from the implicit-function theorem via
`jax.lax.custom_root`, not from unrolling the iterations:  dz*/dp = -(df/dz)^-1 df/dp.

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
from tdyn import loads
from tdyn.vehicle import State, derivative, drive_source, initial_state, static_rolling_radius

NEWTON_ITERATIONS = 30
STEP_LENGTHS = 2.0 ** -np.arange(12)  # damping factors tried at each iteration, all in parallel (numpy: no
# array at import, so an entry point can still set the device count)


def _rates(params, pose, unravel, inputs):
    def f(z):
        _, rates, _ = derivative(params, State(pose=pose, dyn=unravel(z)), inputs)
        return ravel_pytree(rates)[0]

    return f


def newton(f, z0, iterations=NEWTON_ITERATIONS):
    """Damped Newton for f(z) = 0 with the natural monotonicity test; fixed iteration count."""

    def body(_, z):
        J = jax.jacfwd(f)(z)
        dz = solve_dense(J, -f(z))
        size = jnp.sum(dz * dz)
        cand = z[None, :] + STEP_LENGTHS[:, None] * dz[None, :]
        simplified = jax.vmap(lambda zc: solve_dense(J, -f(zc)))(cand)
        ok = jnp.sum(simplified * simplified, axis=1) < size * (1.0 - STEP_LENGTHS / 4.0) ** 2
        pick = jnp.argmax(ok)  # the longest acceptable step; the shortest if none is acceptable
        pick = jnp.where(jnp.any(ok), pick, STEP_LENGTHS.shape[0] - 1)
        return jnp.where(size > 0, cand[pick], z)

    return jax.lax.fori_loop(0, iterations, body, z0)


def _tangent_solve(g, y):
    """Solve the linear system g(x) = y of the implicit-function theorem, (df/dz) x = y. By the same
    unrolled elimination as the Newton steps (simulate.solve_dense): under vmap it vectorises, and its
    bits do not depend on the batch size (batched LAPACK calls' did, in the last bit). A
    custom_linear_solve, so reverse mode transposes it as the solve with the transposed matrix."""
    J = jax.jacfwd(g)(jnp.zeros_like(y))
    return jax.lax.custom_linear_solve(g, y, solve=lambda _, b: solve_dense(J, b),
                                       transpose_solve=lambda _, b: solve_dense(J.T, b))


def _steady(params: VehicleParams, inputs: Inputs):
    src = drive_source(params)
    if src.steady_guess is None:
        raise ValueError(
            f"a steady state needs a drive that fixes the speed (speed, hydrostatic); "
            f"driveline.drive = {params.driveline.drive!r} does not"
        )
    mp = loads.mass_properties(params.body)
    r_e = static_rolling_radius(params, inputs)
    resistance = mp.m * loads.G * (params.ground.f_r * jnp.cos(inputs.grade_rad) + jnp.sin(inputs.grade_rad))
    omega_c, drive_states = src.steady_guess(params, inputs, resistance * r_e)
    guess = initial_state(params, inputs, speed_mps=omega_c * r_e)
    # Kinematic (bicycle) yaw rate and lateral velocity of the CoG for the steer input.
    v = omega_c * r_e
    tan_f, tan_r = jnp.tan(jnp.mean(inputs.steer_rad[:2])), jnp.tan(jnp.mean(inputs.steer_rad[2:]))
    yaw = v * (tan_f - tan_r) / params.body.wheelbase_m
    v_y = v * tan_r + yaw * (params.body.wheelbase_m - mp.x_g)
    body = jnp.stack([v, v_y, yaw])
    guess = State(pose=guess.pose, dyn=dataclasses.replace(guess.dyn, body=body, drive=drive_states))
    z0, unravel = ravel_pytree(guess.dyn)
    f = _rates(params, guess.pose, unravel, inputs)
    tangent = _tangent_solve
    z = jax.lax.custom_root(f, z0, lambda fun, x0: newton(fun, x0), tangent)
    state = State(pose=guess.pose, dyn=unravel(z))
    _, rates, outputs = derivative(params, state, inputs)
    correction = solve_dense(jax.jacfwd(f)(z), -ravel_pytree(rates)[0])
    residual = jnp.max(jnp.abs(correction) / jnp.maximum(jnp.abs(z), 1.0))
    outputs = {**outputs, "steady_residual": jax.lax.stop_gradient(residual)}
    return state, outputs


steady_state = jax.jit(_steady)
steady_state.__doc__ = """Steady operating point for constant inputs (one instant, no time axis).

Returns (state, outputs): outputs as logged by a rollout, plus "steady_residual", the size of a
further Newton correction relative to each state (max_i |dz_i| / max(|z_i|, 1)): below 1e-9 when
converged. Differentiable in params by the implicit-function theorem.
"""
