"""The ground surface of the 3D backend: a plane at the road grade plus a smooth height function.

z(x, y) = tan(theta) * x + sum_i a_i * sin(k_x,i * x + k_y,i * y + phi_i)   [m]

in world axes (x along the start heading, y to the left, z up), theta the uphill grade of the
inputs (Inputs.grade_rad, taken as a plane through the starting CoG: use constant grades). The
height is smooth, so the tire's deflection and its rate have gradients everywhere; this also avoids
MJX's missing cylinder-heightfield collision (MuJoCo contact stays off for the wheels). The
components are the parameters; `flat()` has none, `uneven()` is a documented test road.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from tdyn.params import pytree_dataclass


@pytree_dataclass
class Terrain:
    """Height components [n]: amplitude a [m], wavenumbers k_x, k_y [rad/m], phase phi [rad]."""

    amplitude_m: jax.Array
    k_x_rad_per_m: jax.Array
    k_y_rad_per_m: jax.Array
    phase_rad: jax.Array


def flat() -> Terrain:
    """No unevenness: the ground is the grade plane (level for grade 0)."""
    z = jnp.zeros((0,), jnp.result_type(float))
    return Terrain(z, z, z, z)


def uneven(amplitude_m: float = 0.02, wavelength_m: float = 3.0) -> Terrain:
    """A test road: a wave of amplitude_m and wavelength_m along the path, and one of half the
    amplitude at 0.7 of the wavelength running at 30 degrees across it, so the left and right wheel
    tracks differ (roll and pitch, unequal wheel loads, a fluctuating axle torque)."""
    k = 2.0 * math.pi / wavelength_m
    k2 = k / 0.7
    f = jnp.result_type(float)
    return Terrain(
        amplitude_m=jnp.asarray([amplitude_m, 0.5 * amplitude_m], f),
        k_x_rad_per_m=jnp.asarray([k, k2 * math.cos(math.pi / 6)], f),
        k_y_rad_per_m=jnp.asarray([0.0, k2 * math.sin(math.pi / 6)], f),
        phase_rad=jnp.asarray([0.0, 1.0], f),
    )


def height(terrain: Terrain, grade_rad, x, y):
    """Ground height z [m] and its slopes dz/dx, dz/dy at world (x, y) [m]; scalars (vmap for more)."""
    arg = terrain.k_x_rad_per_m * x + terrain.k_y_rad_per_m * y + terrain.phase_rad
    s, c = jnp.sin(arg), jnp.cos(arg)
    g = jnp.tan(grade_rad)
    z = g * x + jnp.sum(terrain.amplitude_m * s)
    dzdx = g + jnp.sum(terrain.amplitude_m * terrain.k_x_rad_per_m * c)
    dzdy = jnp.sum(terrain.amplitude_m * terrain.k_y_rad_per_m * c)
    return z, dzdx, dzdy
