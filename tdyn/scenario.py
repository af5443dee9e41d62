"""Driver inputs over time and the test protocols (DESIGN 2, 7).

`Inputs` holds one time step; a scenario is an `Inputs` whose leaves have a leading time axis [N],
scanned by `simulate.rollout`. Protocols are plain functions that build such arrays.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from tdyn.params import pytree_dataclass


@pytree_dataclass
class Inputs:
    """Driver and environment inputs at one instant.

    steer_rad: steer angle of each wheel [4] (FL, FR, RL, RR), positive to the left.
    carrier_speed_rad_s: carrier (mean wheel) speed command for the "speed" drive.
    motor_torque_Nm: motor shaft torque for the "torque" drive.
    grade_rad: uphill road grade along the heading.
    """

    steer_rad: jax.Array
    carrier_speed_rad_s: jax.Array
    motor_torque_Nm: jax.Array
    grade_rad: jax.Array


def constant(carrier_speed_rad_s=0.0, motor_torque_Nm=0.0, grade_rad=0.0, steer_rad=(0.0, 0.0, 0.0, 0.0)) -> Inputs:
    """Inputs of one instant (used for steady states and as a template)."""
    f = jnp.result_type(float)
    return Inputs(
        steer_rad=jnp.asarray(steer_rad, f),
        carrier_speed_rad_s=jnp.asarray(carrier_speed_rad_s, f),
        motor_torque_Nm=jnp.asarray(motor_torque_Nm, f),
        grade_rad=jnp.asarray(grade_rad, f),
    )


def smoothstep(x):
    """3x^2 - 2x^3 on [0, 1], clamped: a ramp with zero slope at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def n_steps(duration_s: float, dt_s: float) -> int:
    return int(round(duration_s / dt_s))


def straight(duration_s: float, dt_s: float, carrier_speed_rad_s=3.0, motor_torque_Nm=0.0,
             ramp_s: float = 2.0, grade_rad: float = 0.0) -> Inputs:
    """Straight run: steer 0; the speed (or torque) command ramps from 0 over ramp_s, then holds.

    Returns Inputs with leaves of shape [N] (N = duration_s / dt_s), steer [N, 4].
    """
    N = n_steps(duration_s, dt_s)
    t = np.arange(N) * dt_s
    ramp = smoothstep(t / ramp_s) if ramp_s > 0 else np.ones(N)
    f = jnp.result_type(float)
    return Inputs(
        steer_rad=jnp.zeros((N, 4), f),
        carrier_speed_rad_s=jnp.asarray(carrier_speed_rad_s * ramp, f),
        motor_torque_Nm=jnp.asarray(motor_torque_Nm * ramp, f),
        grade_rad=jnp.full((N,), grade_rad, f),
    )
