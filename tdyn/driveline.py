"""Driveline kinematics and torques (docs/model.md section 3.4): gearbox, inter-axle coupling, axle differentials.

The driveline is written in generalised speeds q (a Lagrangian description of the constrained
gear train): wheel speeds are omega = A q with A a constant [4, n_q] matrix fixed by the static
choices, and the equations of motion are  M dq/dt = e_c T_in - A^T T_w  with T_w the ground torque
on each wheel and T_in the drive torque at the carrier. Columns of A (FL, FR, RL, RR):
  carrier speed omega_c          [1, 1, 1, 1]     always (the mean wheel speed)
  centre "open": front - rear    [1, 1, -1, -1]   equal front/rear torques, free speeds
  axle "open": left - right      [1, -1, 0, 0], [0, 0, 1, -1]
The columns are orthogonal and all wheels have one inertia, so M is diagonal.

"nospin" axles are kinematically locked; the overrunning wheel is released by a smooth lock weight
(see `nospin_lock`). Wheel order everywhere: FL, FR, RL, RR.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from tdyn import smooth
from tdyn.params import DrivelineParams, TireParams

# Width of the smooth power-flow direction of the efficiencies [W]: the power a 1 bar pressure moves
# through the pump at idle (the hydraulics' former 1 bar pressure width), under 0.2 % of the engine's
# rated power, so every operating point that moves the machine is beyond a few widths (exact), while
# the switch at standstill spans a speed of POWER_WIDTH_W / T, about 0.01 rad/s at 10 kN m.
POWER_WIDTH_W = 100.0


def coordinates(driveline: DrivelineParams) -> np.ndarray:
    """The constant map A [4, n_q] from generalised speeds to wheel speeds (static choices only)."""
    cols = [[1.0, 1.0, 1.0, 1.0]]
    if driveline.centre == "open":
        cols.append([1.0, 1.0, -1.0, -1.0])
    if driveline.axle_diff == "open":
        cols += [[1.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, -1.0]]
    return np.array(cols).T


def inertias(driveline: DrivelineParams, tire: TireParams, A: np.ndarray):
    """Diagonal of M [n_q] in kg m^2: J_w |A_i|^2, plus the motor J_m (i_g i_0)^2 on the carrier speed."""
    M = tire.wheel_inertia_kg_m2 * jnp.asarray((A * A).sum(axis=0))
    reflected = driveline.motor_inertia_kg_m2 * (driveline.gear_ratio * driveline.axle_ratio) ** 2
    return M.at[0].add(reflected)


def efficiency_factor(T, omega, eta, w=POWER_WIDTH_W):
    """eta^s with s = tanh(T omega / w), the smooth sign of the transmitted power P = T omega [W]
    (docs/model.md section 3.4). T [N m] and omega [rad/s] are the torque and speed of one shaft of the
    element; the caller multiplies its output-side torque (or divides its input-side torque) by the
    factor, so the loss sits on the side the power leaves: output = eta * input in drive (P > 0, also
    reversing, T < 0 and omega < 0), and the roles swap in overrun (P < 0). Exact (|s| = 1 to 1e-4)
    beyond 5 widths; at P = 0 it is 1: no power, no loss to assign, and the law stays odd in P.
    Smooth everywhere, with finite gradients at T = 0 and omega = 0 (eta > 0)."""
    return eta ** jnp.tanh(T * omega / w)


def carrier_torque(driveline: DrivelineParams, T_motor, omega_motor):
    """Torque at the differential carriers [N m] from the motor torque T_m [N m] at motor speed
    omega_m [rad/s]: i_g * i_0 * eta_g^s * T_m, s the smooth sign of T_m omega_m (docs/model.md section 3.4)."""
    i = driveline.gear_ratio * driveline.axle_ratio
    return i * T_motor * efficiency_factor(T_motor, omega_motor, driveline.gear_efficiency)


def motor_speed(driveline: DrivelineParams, omega_c):
    """Motor shaft speed [rad/s] for carrier (mean wheel) speed omega_c: i_g * i_0 * omega_c."""
    return driveline.gear_ratio * driveline.axle_ratio * omega_c


def shaft_torque(driveline: DrivelineParams, T_axle, omega_axle):
    """Propeller-shaft torque [N m] of an axle carrying wheel torque T_axle [N m] at the axle's mean
    wheel speed omega_axle [rad/s]: T / (i_0 * eta_a^s), s the smooth sign of T_axle omega_axle.

    The front one is the measured channel, "front-axle torque" (docs/model.md section 3.4).
    """
    return T_axle / (driveline.axle_ratio * efficiency_factor(T_axle, omega_axle, driveline.axle_efficiency))


def nospin_lock(sx_locked, T_locked, width_Nm, width_s):
    """Lock weights [4] of no-spin axle differentials (docs/model.md section 3.4, US Army NoSPIN manuals).

    Per axle, the wheel with the lower speed demand (the higher slip at carrier speed: the inner wheel
    in a turn) stays locked, in drive and coast. The other stays locked while its locked torque is
    positive and overruns (weight -> 0, free rolling) when locking would brake it:
        s_L = S((sx_R - sx_L) / w_s)            probability that L has the higher speed demand
        lambda_L = 1 - s_L (1 - S(T_L / w_T)),  lambda_R = 1 - (1 - s_L)(1 - S(T_R / w_T)).
    sx_locked, T_locked: slip and wheel torque [N m] of each wheel held at carrier speed, shape [4];
    width_Nm: w_T [N m] (`driveline.overrun_width_Nm`); width_s: w_s, dimensionless slip
    (`driveline.demand_slip_width`), small against the left/right slip differences so that a dragged
    axle releases one wheel, as the sharp rule does, not half of both.
    In a tie (straight running) each wheel gets half the release, so the axle carries about one locked
    wheel's braking torque, as the discrete rule does. On a straight with unequal wheel loads (lateral
    CoG offset) the heavier wheel rolls on the smaller r_e, so it has the higher speed demand: it is the
    one released, and only once its locked torque turns negative (a NoSPIN on mismatched rolling radii
    keeps the smaller wheel overrunning); a lightly loaded wheel is never released for its light load.
    """
    sL, sR = sx_locked[0::2], sx_locked[1::2]
    TL, TR = T_locked[0::2], T_locked[1::2]
    s_left = smooth.sigmoid(sR - sL, width_s)
    lam_L = 1.0 - s_left * (1.0 - smooth.sigmoid(TL, width_Nm))
    lam_R = 1.0 - (1.0 - s_left) * (1.0 - smooth.sigmoid(TR, width_Nm))
    return jnp.stack([lam_L[0], lam_R[0], lam_L[1], lam_R[1]])
