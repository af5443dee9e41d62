"""Mass properties and wheel loads (docs/model.md section 3.3). Wheel order everywhere: FL, FR, RL, RR.

Frame: x backwards from the front-axle centre, y to the left, h up from the ground. Body-frame
accelerations a_x (forwards) and a_y (to the left) are those of the CoG.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from tdyn.params import BodyParams

G = 9.81  # gravitational acceleration [m/s^2]
WHEELS = ("FL", "FR", "RL", "RR")


class MassProps(NamedTuple):
    """Combined body and added masses: m [kg]; CoG x_g, y_g, h [m]; yaw inertia I_z [kg m^2] about it."""

    m: jnp.ndarray
    x_g: jnp.ndarray
    y_g: jnp.ndarray
    h: jnp.ndarray
    I_z: jnp.ndarray


def mass_properties(body: BodyParams) -> MassProps:
    """One rigid body from the body and its added masses; I_z by the parallel-axis theorem."""
    m_b, m_a = body.mass_kg, body.added_mass_kg
    m = m_b + jnp.sum(m_a)
    x_g = (m_b * body.cog_x_m + jnp.sum(m_a * body.added_x_m)) / m
    y_g = (m_b * body.cog_y_m + jnp.sum(m_a * body.added_y_m)) / m
    h = (m_b * body.cog_h_m + jnp.sum(m_a * body.added_h_m)) / m
    d2_b = (body.cog_x_m - x_g) ** 2 + (body.cog_y_m - y_g) ** 2
    d2_a = (body.added_x_m - x_g) ** 2 + (body.added_y_m - y_g) ** 2
    I_z = body.yaw_inertia_kg_m2 + m_b * d2_b + jnp.sum(m_a * d2_a)
    return MassProps(m, x_g, y_g, h, I_z)


def wheel_positions(body: BodyParams, mp: MassProps):
    """Wheel-centre positions relative to the CoG in body axes (x forwards, y left): ([4], [4]) [m]."""
    L, t = body.wheelbase_m, body.track_m
    x_f, x_r = mp.x_g, mp.x_g - L
    y_l, y_r = t / 2 - mp.y_g, -t / 2 - mp.y_g
    return jnp.stack([x_f, x_f, x_r, x_r]), jnp.stack([y_l, y_r, y_l, y_r])


def wheel_loads(body: BodyParams, mp: MassProps, a_x, a_y, grade_rad):
    """Normal loads [4] in N (docs/model.md section 3.3); they sum to m*g*cos(grade) exactly.

    W_f = m g cos(th) (L - x_g)/L - m (a_x + g sin(th)) h/L,  W_r = m g cos(th) - W_f;
    left share 1/2 + y_g/t of each axle; lateral transfer m a_y h / t from left to right, split by the
    static axle shares (L - x_g)/L and x_g/L. th: uphill grade [rad].
    """
    L, t = body.wheelbase_m, body.track_m
    mg = mp.m * G * jnp.cos(grade_rad)
    longitudinal = mp.m * (a_x + G * jnp.sin(grade_rad)) * mp.h / L
    share_f = (L - mp.x_g) / L
    W_f = mg * share_f - longitudinal
    W_r = mg - W_f
    left = 0.5 + mp.y_g / t
    lateral = mp.m * a_y * mp.h / t
    dW_f, dW_r = lateral * share_f, lateral * (1.0 - share_f)
    return jnp.stack([
        W_f * left - dW_f,
        W_f * (1.0 - left) + dW_f,
        W_r * left - dW_r,
        W_r * (1.0 - left) + dW_r,
    ])
