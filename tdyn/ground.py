"""Tire-ground forces (docs/model.md section 3.2): Janosi-Hanamoto shear over the contact patch, combined slip,
rolling resistance on hard ground and Bekker compaction resistance on soft soil.

References: Janosi & Hanamoto (1961); Wong, Theory of Ground Vehicles, ch. 2 and 4; Bekker (1969).
Scalar kernels for one tire, vmapped over wheels at the call site.
"""

from __future__ import annotations

import jax.numpy as jnp

from tdyn import smooth
from tdyn.params import GroundParams
from tdyn.tire import Contact

SLIP_NORM_EPS = 1e-9  # e in |sigma|_e: regularises d|sigma|/dsigma at zero slip
SERIES_BELOW = 0.1  # below this u the exact G loses ~1e-3 to cancellation in float32
ASYMPTOTE_ABOVE = 30.0  # above this u, exp(-u) < 1e-13: G = (u - 1)/u^2


def shear_stress(ground: GroundParams, p, j):
    """tau = (c + p*tan(phi)) * (1 - exp(-j/K)) [Pa] for pressure p [Pa] and shear displacement j [m]."""
    return (ground.c_Pa + p * jnp.tan(jnp.deg2rad(ground.phi_deg))) * (1.0 - jnp.exp(-j / ground.K_m))


def shear_G(u):
    """G(u) = (u - 1 + exp(-u)) / u^2, the patch integral of the shear law (dimensionless, u >= 0).

    Series 1/2 - u/6 + u^2/24 - u^3/120 + u^4/720 below u = 0.1; (u - 1)/u^2 above u = 30; each
    branch sees only arguments where it is finite (double where).
    """
    small = u < SERIES_BELOW
    large = u > ASYMPTOTE_ABOVE
    u_mid = jnp.where(small | large, 1.0, u)
    exact = (u_mid - 1.0 + jnp.exp(-u_mid)) / (u_mid * u_mid)
    u_s = jnp.where(small, u, 0.0)
    series = 0.5 + u_s * (-1.0 / 6.0 + u_s * (1.0 / 24.0 + u_s * (-1.0 / 120.0 + u_s / 720.0)))
    u_l = jnp.where(large, u, ASYMPTOTE_ABOVE)
    asymptote = (u_l - 1.0) / (u_l * u_l)
    return jnp.where(small, series, jnp.where(large, asymptote, exact))


def slip(r_e, omega, v_x, v_y, v_eps):
    """Slip vector in wheel axes (docs/model.md section 3.2), driving and braking in one expression.

    v_t = sqrt((r_e*omega)^2 + v_eps^2);  sigma = ((r_e*omega - v_x)/v_t, -v_y/v_t).
    r_e [m], omega [rad/s], wheel-centre velocity v_x, v_y [m/s] in wheel axes. Returns (sx, sy).
    """
    v_w = r_e * omega
    inv = jnp.reciprocal(jnp.sqrt(v_w * v_w + v_eps * v_eps))
    return (v_w - v_x) * inv, -v_y * inv


def max_traction(ground: GroundParams, c: Contact):
    """F_max = c*X*Y + W*tan(phi) [N]: the shear strength of the patch (Mohr-Coulomb)."""
    return ground.c_Pa * c.X * c.Y + c.W * jnp.tan(jnp.deg2rad(ground.phi_deg))


def shear_force(ground: GroundParams, c: Contact, sx, sy):
    """Gross shear force of the patch in wheel axes [N], collinear with the slip (Chrono SCM does the same).

    u = (X/K)*|sigma|_e;  F = F_max * (X/K) * G(u) * sigma. Pure longitudinal slip i gives Wong's
    F = F_max*(1 - K/(i X)*(1 - exp(-i X/K))), with small-slip stiffness F_max*X/(2K).
    """
    a = c.X / ground.K_m
    u = a * jnp.sqrt(sx * sx + sy * sy + SLIP_NORM_EPS**2)
    scale = max_traction(ground, c) * a * shear_G(u)
    return scale * sx, scale * sy


def _bekker_pressure_ratio(ground: GroundParams, c: Contact):
    """p / (k_c/b + k_phi) [m^n] and the modulus k_c/b + k_phi, with b = smin(X, Y) the smaller side."""
    b = smooth.smin(c.X, c.Y, 1e-3)
    k = smooth.safe_div(ground.k_c_N_per_m_n1, b) + ground.k_phi_N_per_m_n2
    return smooth.safe_div(c.p, k), k


def sinkage(ground: GroundParams, c: Contact):
    """Bekker static sinkage z0 = (p / (k_c/b + k_phi))^(1/n) [m] under mean ground pressure p."""
    ratio, _ = _bekker_pressure_ratio(ground, c)
    return smooth.safe_power(ratio, 1.0 / ground.n)


def resistance(ground: GroundParams, c: Contact):
    """Motion resistance magnitude R [N] (docs/model.md section 3.2).

    hard:   R = f_r * W.
    bekker: R = f_r * W + R_c, R_c = Y * (k_c/b + k_phi) * z0^(n+1) / (n+1) (Bekker compaction);
            f_r then stands for the tire's own hysteresis.
    """
    R = ground.f_r * c.W
    if ground.type == "bekker":
        ratio, k = _bekker_pressure_ratio(ground, c)
        n = ground.n
        R = R + c.Y * k * smooth.safe_power(ratio, (n + 1.0) / n) / (n + 1.0)
    return R


def resistance_force(ground: GroundParams, c: Contact, v_x, v_eps):
    """Resistance along the wheel's x axis [N], opposing its travel: -R * v_x/sqrt(v_x^2 + v_eps^2)."""
    return -resistance(ground, c) * smooth.smooth_sign(v_x, v_eps)
