"""Tire geometry under load (docs/model.md section 3.1): deflection, loaded and rolling radius, contact patch.

Scalar kernels for one tire; vmap them over wheels and scenarios at the call site.
"""

from __future__ import annotations

from typing import NamedTuple

import jax

from tdyn import smooth
from tdyn.params import TireParams

# Smoothing widths: a wheel load below LIFT_WIDTH_N counts as lifted; the deflection cap bends over
# DEFLECTION_WIDTH_M; the patch width meets the section width over PATCH_WIDTH_M.
LIFT_WIDTH_N = 10.0
DEFLECTION_WIDTH_M = 1e-4
PATCH_WIDTH_M = 1e-3
DEFLECTION_CAP = 0.35  # of the section height H


class Contact(NamedTuple):
    """The loaded tire. All scalars (or arrays of the same shape as the load).

    W: wheel load [N], smoothly clamped at 0 (wheel lift). delta: deflection [m].
    r_l: loaded radius, the torque arm [m]. r_e: effective rolling radius [m].
    X, Y: contact patch length and width [m]. p: mean ground pressure W / (X*Y) [Pa].
    """

    W: jax.Array
    delta: jax.Array
    r_l: jax.Array
    r_e: jax.Array
    X: jax.Array
    Y: jax.Array
    p: jax.Array


def deflection(tire: TireParams, W):
    """delta = smin(W / k_z, 0.35*H) [m], with W softplus-clamped at 0 [N] so a lifted wheel has none."""
    W = smooth.softplus(W, LIFT_WIDTH_N)
    return smooth.smin(W / tire.k_z_N_per_m, DEFLECTION_CAP * tire.section_height_m, DEFLECTION_WIDTH_M)


def contact(tire: TireParams, W) -> Contact:
    """The loaded tire for a wheel load W [N] (docs/model.md section 3.1; patch shape is our reconstruction).

    r_l = r0 - delta;  r_e = r0 - eta_r*delta;  X = c_X * 2*sqrt(delta*(D - delta)), D = 2 r0;
    S = W / (p_i + p_c);  Y = smin(S / X, B);  p = W / (X*Y).
    """
    delta = deflection(tire, W)
    W = smooth.softplus(W, LIFT_WIDTH_N)
    r0 = tire.r0_m
    D = 2.0 * r0
    X = tire.c_X * 2.0 * smooth.safe_sqrt(delta * (D - delta))
    S = W / (tire.p_i_Pa + tire.p_c_Pa)
    Y = smooth.smin(smooth.safe_div(S, X), tire.section_width_m, PATCH_WIDTH_M)
    p = smooth.safe_div(W, X * Y)
    return Contact(W=W, delta=delta, r_l=r0 - delta, r_e=r0 - tire.eta_r * delta, X=X, Y=Y, p=p)


def vertical_force(tire: TireParams, delta, delta_rate):
    """Wheel load of the tire as a vertical spring-damper (the 3D backend, docs/model.md section 3.9) [N].

    W = sp(k_z * delta + c_z * d(delta)/dt) with delta the deflection [m] (unloaded radius minus the
    wheel centre's distance to the ground) and c_z the tire damping [N s/m]; the softplus of width
    LIFT_WIDTH_N lets the wheel lift off without a kink. In a steady state delta = W / k_z, the
    deflection `contact` uses, so both backends see one tire.
    """
    return smooth.softplus(tire.k_z_N_per_m * delta + tire.damping_N_s_per_m * delta_rate, LIFT_WIDTH_N)
