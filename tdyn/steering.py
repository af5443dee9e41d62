"""Steering kinematics (docs/model.md section 3.6): Ackermann angles for front-wheel steer (FWS) and symmetric
four-wheel steer (4WS), and the two radius conventions.

FWS: the path radius R0 is that of the rear-axle centre; the front wheels steer so that their axes
meet on the rear-axle line: tan(delta_in) = L / (R0 - t/2), tan(delta_out) = L / (R0 + t/2).
4WS: counter-phase front and rear angles of equal size, R0 about the mid-wheelbase point:
tan(delta_in) = (L/2) / (R0 - t/2), tan(delta_out) = (L/2) / (R0 + t/2), rear = -front.
Radii may be quoted at the outer front wheel instead (the seed study's 8.8, 6.6, 4.7 m may be):
R0 = sqrt(R_FO^2 - L^2) - t/2 (FWS), sqrt(R_FO^2 - (L/2)^2) - t/2 (4WS).
Positive radii turn left (steer angles positive to the left); wheel order FL, FR, RL, RR.
"""

from __future__ import annotations

import jax.numpy as jnp

MODES = ("fws", "4ws")
CONVENTIONS = ("reference", "outer-front")


def _lever(mode: str, L):
    """Distance from the reference point's axle line to the steered front axle: L (FWS), L/2 (4WS)."""
    if mode not in MODES:
        raise ValueError(f"unknown steering mode {mode!r}; known: {', '.join(MODES)}")
    return L if mode == "fws" else 0.5 * L


def reference_radius(mode: str, R, L, t, convention: str = "reference"):
    """Path radius R0 [m] of the reference point from a radius quoted in `convention`."""
    if convention == "reference":
        return R
    if convention == "outer-front":
        return jnp.sqrt(R * R - _lever(mode, L) ** 2) - 0.5 * t
    raise ValueError(f"unknown radius convention {convention!r}; known: {', '.join(CONVENTIONS)}")


def outer_front_radius(mode: str, R0, L, t):
    """Radius [m] of the outer front wheel's path for reference radius R0: sqrt((R0 + t/2)^2 + a^2)."""
    return jnp.sqrt((R0 + 0.5 * t) ** 2 + _lever(mode, L) ** 2)


def ackermann(mode: str, R0, L, t):
    """Steer angles [4] (FL, FR, RL, RR) [rad] for a left turn of reference radius R0 > t/2 [m]."""
    a = _lever(mode, L)
    inner = jnp.arctan(a / (R0 - 0.5 * t))
    outer = jnp.arctan(a / (R0 + 0.5 * t))
    front = jnp.stack([inner, outer])
    rear = -front if mode == "4ws" else jnp.zeros(2)
    return jnp.concatenate([front, rear])


def angles(mode: str, radius_m: float, L: float, t: float, convention: str = "reference"):
    """Steer angles [4] [rad] for a left turn of radius_m quoted in `convention`, with the tight-turn
    checks: the outer front wheel's radius must exceed hypot(lever, t), the reference radius t.
    Concrete numbers in, ValueError with the limit out when the turn is too tight."""
    lever = float(_lever(mode, L))
    if convention == "outer-front" and not radius_m > (lever * lever + t * t) ** 0.5:
        raise ValueError(f"radius {radius_m:g} m at the outer front wheel is too tight for this vehicle "
                         f"(needs > {(lever * lever + t * t) ** 0.5:.2f} m)")
    R0 = float(reference_radius(mode, radius_m, L, t, convention))
    if not R0 > t:
        raise ValueError(f"reference radius {R0:.2f} m is too tight for track {t:g} m (needs > {t:g} m)")
    return ackermann(mode, R0, L, t)
