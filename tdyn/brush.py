"""Brush tire on hard ground (docs/model.md section 3.2.5): the tread and carcass in series with the
ground's shear, saturating at the patch's shear strength.

References: Pacejka, Tire and Vehicle Dynamics (3rd ed., 2012), ch. 3 (the brush model, parabolic
pressure, combined slip with anisotropic stiffness); Svendenius (2007), Tire modeling and friction
estimation, ch. 3; Wong, Theory of Ground Vehicles, ch. 2 (the ground's Janosi-Hanamoto shear, whose
small-slip stiffness F_max X / (2K) is the ground's share of the series compliance).

Scalar kernels for one tire, vmapped over wheels at the call site. Slip as in ground.slip.
"""

from __future__ import annotations

import jax.numpy as jnp

from tdyn import ground as gr
from tdyn import smooth
from tdyn.params import GroundParams, TireParams
from tdyn.tire import Contact

SLIP_NORM_EPS = gr.SLIP_NORM_EPS  # e in |.|_e, relative to F_max: a finite gradient at zero slip
LIFTED_N = 1e-12  # a patch with a shear strength below this carries no force (a lifted wheel)


def tread_stiffness(tire: TireParams, W):
    """Slip stiffness of the tread and carcass alone [N per unit slip], longitudinal and lateral:

    C_t,x = k_s * W_ref * (W / W_ref)^n_s,  C_t,y = r_y * C_t,x,
    k_s the slip stiffness per load at the reference load W_ref [N], n_s the load exponent (measured
    tires: 0.7-1, Pacejka section 4.3.2), r_y the lateral to longitudinal stiffness ratio.
    """
    C = tire.slip_stiffness_per_load * tire.reference_load_N * smooth.safe_power(W / tire.reference_load_N,
                                                                     tire.slip_stiffness_load_exponent)
    return C, tire.lateral_stiffness_ratio * C


def slip_stiffness(tire: TireParams, ground: GroundParams, c: Contact, F_max=None):
    """Slip stiffnesses (C_x, C_y) of the tire on the ground [N per unit slip]: the tread and carcass
    in series with the ground shear, 1/C = 1/C_t + 1/C_g, C_g = F_max X / (2K) the small-slip
    stiffness of the Janosi-Hanamoto shear over the patch (ground.shear_force). F_max: the patch's
    shear strength where the caller has it (ground.max_traction otherwise)."""
    C_tx, C_ty = tread_stiffness(tire, c.W)
    F_max = gr.max_traction(ground, c) if F_max is None else F_max
    C_g = F_max * c.X / (2.0 * ground.K_m)
    series = lambda C_t: smooth.safe_div(C_t * C_g, C_t + C_g)
    return series(C_tx), series(C_ty)


def shape(u):
    """h(u) = F / (3 F_max u), the brush's force over its linear value at u = C|sigma| / (3 F_max):

    h = 1 - u + u^2/3 below u = 1 (adhesion and sliding in the patch), 1/(3u) above (full sliding);
    F = F_max (1 - (1 - u)^3) joins F_max with zero first and second derivatives at u = 1 (Pacejka
    eq. 3.12 with a parabolic pressure distribution). Each branch sees only its own arguments.
    """
    sliding = u >= 1.0
    u_a = jnp.where(sliding, 0.0, u)
    u_s = jnp.where(sliding, u, 1.0)
    return jnp.where(sliding, 1.0 / (3.0 * u_s), 1.0 - u_a + u_a * u_a / 3.0)


def shear_force(tire: TireParams, ground: GroundParams, c: Contact, sx, sy):
    """Force of the patch in wheel axes [N] for slips (sx, sy) (Pacejka section 3.2.3, combined slip):

    u = |(C_x sx, C_y sy)|_e / (3 F_max);  F_x = C_x sx h(u),  F_y = C_y sy h(u),
    F_max = c X Y + W tan(phi) the patch's shear strength (ground.max_traction). Zero slip gives zero
    force; small slip gives (C_x sx, C_y sy); full slip gives F_max along the stiffness-weighted slip.
    """
    F_max = gr.max_traction(ground, c)
    C_x, C_y = slip_stiffness(tire, ground, c, F_max)
    fx, fy = C_x * sx, C_y * sy
    loaded = F_max > LIFTED_N
    F_s = jnp.where(loaded, F_max, 1.0)
    u = jnp.where(loaded, jnp.sqrt(fx * fx + fy * fy + (F_s * SLIP_NORM_EPS) ** 2) / (3.0 * F_s), 0.0)
    h = shape(u)
    return fx * h, fy * h
