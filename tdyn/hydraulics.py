"""Hydrostatic drive (docs/model.md section 3.5): diesel engine with an all-speed governor, speed-sensitive variable
pump with power limiting and pressure cut-off, closed-circuit line, relief valves, and a two-position
motor whose displacement shifts with the line pressure through a latched spool.

Pressures are differential pressures of the closed circuit dp = p_high - p_boost [Pa], positive when
driving forwards, negative when the motor brakes the vehicle (the other line is then the high one).
Displacements V are in m^3/rev, so a unit's torque is V * dp / (2 pi) and its flow V * omega / (2 pi).
The component laws are textbook hydrostatics (Ivantysyn & Ivantysynova, Hydrostatic Pumps and
Motors; Manring, Hydraulic Control Systems); the control laws (speed-sensitive stroke, governor
droop, latched shift) are our reconstruction of the seed study's drive.

The drive states s = [omega_e, eps_p, dp, h, eps_m]: engine speed [rad/s], pump displacement fraction,
differential line pressure [Pa], motor shift-spool state (0 small, 1 large) and motor displacement
fraction. `drive(params, s, omega_c, ...)` is the drive-source interface of vehicle.py.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from tdyn import driveline as dl
from tdyn import smooth
from tdyn.params import HydraulicParams

RPM = 2.0 * math.pi / 60.0  # rad/s per rpm
N_STATES = 5
PRESSURE_WIDTH_PA = 1e5  # smoothing of pressure switches (1 bar)
SPEED_WIDTH_RPM = 10.0
TORQUE_WIDTH_NM = 1.0


def _unit_clip(x, w):
    """Smooth clip of x to [0, 1] with corner width w."""
    return smooth.smin(smooth.smax(x, 0.0, w), 1.0, w)


def full_load_torque(h: HydraulicParams, omega_e):
    """Full-load curve [N m]: a parabola through the peak torque (n_pk, T_pk) and the rated point
    (n_r, P_r / omega_r), floored at 20 % of the peak."""
    n = omega_e / RPM
    T_rated = h.engine_power_W / (h.engine_rated_rpm * RPM)
    k = (h.engine_peak_torque_Nm - T_rated) / (h.engine_rated_rpm - h.engine_peak_torque_rpm) ** 2
    T = h.engine_peak_torque_Nm - k * (n - h.engine_peak_torque_rpm) ** 2
    return smooth.smax(T, 0.2 * h.engine_peak_torque_Nm, TORQUE_WIDTH_NM)


def governor_setpoint(h: HydraulicParams, pedal):
    """Engine speed setpoint [rad/s]: idle at pedal 0, engine_max_rpm at pedal 1."""
    return (h.engine_idle_rpm + pedal * (h.engine_max_rpm - h.engine_idle_rpm)) * RPM


def engine_torque(h: HydraulicParams, omega_e, pedal):
    """All-speed governor with droop: T = T_pk (omega_set - omega_e) / (droop omega_max), limited by the
    full-load curve above and by the engine's friction (motoring) torque below [N m]."""
    T_gov = h.engine_peak_torque_Nm * (governor_setpoint(h, pedal) - omega_e) / (h.engine_droop * h.engine_max_rpm * RPM)
    T = smooth.smax(T_gov, -h.engine_friction_Nm, TORQUE_WIDTH_NM)
    return smooth.smin(T, full_load_torque(h, omega_e), TORQUE_WIDTH_NM)


def pump_setpoint(h: HydraulicParams, omega_e, dp, enable):
    """Pump displacement fraction setpoint (speed-sensitive control, power limit, cut-off):
    eps = enable * clip((n - n0)/(n1 - n0)) * min(1, P_lim 2 pi / (V_p omega_e dp)) * clip(1 - (dp - p_co)/band)."""
    n = omega_e / RPM
    speed = _unit_clip((n - h.pump_n0_rpm) / (h.pump_n1_rpm - h.pump_n0_rpm), SPEED_WIDTH_RPM / (h.pump_n1_rpm - h.pump_n0_rpm))
    full_power = h.pump_displacement_m3 * omega_e * smooth.smax(dp, 0.0, PRESSURE_WIDTH_PA) / (2.0 * math.pi)
    power = smooth.smin(1.0, h.pump_power_limit_W / smooth.smax(full_power, 1.0, 1.0), 1e-3)
    cutoff = _unit_clip(1.0 - (dp - h.cutoff_Pa) / h.cutoff_band_Pa, PRESSURE_WIDTH_PA / h.cutoff_band_Pa)
    return enable * speed * power * cutoff


def leakage_coefficient(V, eta_v, rated_rpm, dp_rated):
    """C_l = (1 - eta_v) * V * n_rated / dp_rated [m^3/(s Pa)] from the rated volumetric efficiency."""
    return (1.0 - eta_v) * V * (rated_rpm / 60.0) / dp_rated


def pump_leakage(h: HydraulicParams):
    return leakage_coefficient(h.pump_displacement_m3, h.pump_eta_v, h.engine_rated_rpm, h.cutoff_Pa)


def motor_leakage(h: HydraulicParams):
    return leakage_coefficient(h.motor_displacement_m3, h.motor_eta_v, h.motor_rated_rpm, h.cutoff_Pa)


def relief_conductance(h: HydraulicParams):
    """C_rv [m^3/(s Pa)]: the full pump flow passes at the relief setting plus its override."""
    Q_max = h.pump_displacement_m3 * h.engine_max_rpm / 60.0
    return Q_max / h.relief_override_Pa


def relief_flow(h: HydraulicParams, dp):
    """Q_rv = C_rv * (sp(dp - p_rv) - sp(-dp - p_rv)) [m^3/s]: one relief valve per line."""
    C = relief_conductance(h)
    return C * (smooth.softplus(dp - h.relief_Pa, PRESSURE_WIDTH_PA) - smooth.softplus(-dp - h.relief_Pa, PRESSURE_WIDTH_PA))


def spool_target(h: HydraulicParams, spool, dp):
    """Latched shift relay: 1 above p_up, 0 below p_dn, and in between a bistable latch that completes
    a started shift (the spool's detent), so the relay never rests midway:
    target = S_up + (1 - S_up - S_dn) S((h - 1/2)/0.1),  S_up = S((dp - p_up)/w), S_dn = S((p_dn - dp)/w)."""
    up = smooth.sigmoid(dp - h.motor_shift_up_Pa, PRESSURE_WIDTH_PA)
    down = smooth.sigmoid(h.motor_shift_down_Pa - dp, PRESSURE_WIDTH_PA)
    return up + (1.0 - up - down) * smooth.sigmoid(spool - 0.5, 0.1)


def motor_fraction_target(h: HydraulicParams, spool, large):
    """Displacement fraction the motor moves to: eps_min with the spool at 0, 1 at 1 (a steep blend of
    the spool state, kept apart from it so the relay completes before the pressure drops), or 1 when
    the operator selects the large displacement (large = 1)."""
    auto = h.motor_eps_min + (1.0 - h.motor_eps_min) * smooth.sigmoid(spool - 0.5, 0.05)
    return auto + large * (1.0 - auto)


def units(h: HydraulicParams, omega_e, eps_p, dp, eps_m, omega_m):
    """Flows [m^3/s] and shaft torques [N m] of pump and motor (docs/model.md section 3.5):
    Q_p = eps_p V_p omega_e/(2 pi) - C_lp dp,  T_p = T_ip / eta_hm^s_p,  T_ip = eps_p V_p dp / (2 pi),
    Q_m = eps_m V_m omega_m/(2 pi) + C_lm dp,  T_m = T_im eta_hm^s_m,   T_im = eps_m V_m dp / (2 pi),
    s the smooth sign of the unit's ideal shaft power T_i omega: a pump driven by the engine (s_p = 1)
    takes more than its ideal torque, one motored by the line (overrun, s_p = -1) gives less; a motor
    driving the wheels gives less, one driven by them (braking through the line) takes more."""
    two_pi = 2.0 * math.pi
    Q_p = eps_p * h.pump_displacement_m3 * omega_e / two_pi - pump_leakage(h) * dp
    T_ip = eps_p * h.pump_displacement_m3 * dp / two_pi
    T_p = T_ip / dl.efficiency_factor(T_ip, omega_e, h.pump_eta_hm)
    Q_m = eps_m * h.motor_displacement_m3 * omega_m / two_pi + motor_leakage(h) * dp
    T_im = eps_m * h.motor_displacement_m3 * dp / two_pi
    T_m = T_im * dl.efficiency_factor(T_im, omega_m, h.motor_eta_hm)
    return Q_p, T_p, Q_m, T_m


def initial_states(params, inputs):
    """Engine at idle, pump at zero stroke, no pressure, motor at the displacement the inputs select."""
    h = params.hydraulics
    eps_m = h.motor_eps_min + inputs.motor_large * (1.0 - h.motor_eps_min)
    return jnp.stack([h.engine_idle_rpm * RPM, 0.0 * eps_m, 0.0 * eps_m, inputs.motor_large * 1.0, eps_m])


def drive(params, s, omega_c, load_torque, inertia, inputs):
    """The hydrostatic drive source: (torque at the carrier [N m], d(states)/dt [5], outputs)."""
    h, d = params.hydraulics, params.driveline
    omega_e, eps_p, dp, spool, eps_m = s[0], s[1], s[2], s[3], s[4]
    omega_m = dl.motor_speed(d, omega_c)
    T_e = engine_torque(h, omega_e, inputs.pedal)
    Q_p, T_p, Q_m, T_m = units(h, omega_e, eps_p, dp, eps_m, omega_m)
    Q_rv = relief_flow(h, dp)
    Q_ext = h.line_leakage_m3_per_s_Pa * dp + inputs.bypass * h.bypass_m3_per_s_Pa * dp
    rates = jnp.stack([
        (T_e - T_p) / h.engine_inertia_kg_m2,
        (pump_setpoint(h, omega_e, dp, inputs.drive_enable) - eps_p) / h.pump_swash_tau_s,
        h.bulk_modulus_Pa / h.line_volume_m3 * (Q_p - Q_m - Q_rv - Q_ext),
        (spool_target(h, spool, dp) - spool) / h.motor_spool_tau_s,
        (motor_fraction_target(h, spool, inputs.motor_large) - eps_m) / h.motor_shift_tau_s,
    ])
    outputs = {
        "engine_speed_rpm": omega_e / RPM,
        "engine_torque_Nm": T_e,
        "pump_displacement_m3": eps_p * h.pump_displacement_m3,
        "motor_displacement_m3": eps_m * h.motor_displacement_m3,
        "pressure_Pa": h.boost_Pa + dp,
        "relief_flow_m3_s": Q_rv,
        "pump_flow_m3_s": Q_p,
        "motor_flow_m3_s": Q_m,
        "motor_torque_Nm": T_m,
        "motor_speed_rad_s": omega_m,
        "motor_spool": spool,
        "engine_power_W": T_e * omega_e,
        "pump_shaft_power_W": T_p * omega_e,
        "hydraulic_power_W": dp * Q_p,
        "motor_shaft_power_W": T_m * omega_m,
    }
    return dl.carrier_torque(d, T_m, omega_m), rates, outputs


def steady_guess(params, inputs, load_torque):
    """A starting point for the steady-state Newton solve: (carrier speed [rad/s], states [5]).

    The motor torque carries load_torque [N m at the carriers]; the motor displacement is the one the
    shift logic settles on at that torque; the engine speed sits below the governor setpoint by the
    droop the pump torque causes; the carrier speed follows the pump flow less the leakages. The
    efficiencies are inverted with the power-flow sign of `units`: the guess drives forwards (pump
    flow >= 0, omega_m > 0), so the motor's power has the sign of its torque (nominal speed omega_fwd,
    the motor speed of the full pump stroke) and the pump's that of dp.
    """
    h, d = params.hydraulics, params.driveline
    two_pi = 2.0 * math.pi
    omega_set = governor_setpoint(h, inputs.pedal)
    omega_fwd = omega_set * h.pump_displacement_m3 / h.motor_displacement_m3
    T_ideal = load_torque / (d.gear_ratio * d.axle_ratio)
    T_m = T_ideal / dl.efficiency_factor(T_ideal, omega_fwd, d.gear_efficiency)
    eta_m = dl.efficiency_factor(T_m, omega_fwd, h.motor_eta_hm)
    dp_small = T_m * two_pi / (h.motor_eps_min * h.motor_displacement_m3 * eta_m)
    large = jnp.maximum(inputs.motor_large, jnp.where(dp_small > h.motor_shift_up_Pa, 1.0, 0.0))
    eps_m = h.motor_eps_min + large * (1.0 - h.motor_eps_min)
    dp = T_m * two_pi / (eps_m * h.motor_displacement_m3 * eta_m)
    omega_e = omega_set
    for _ in range(3):
        eps_p = pump_setpoint(h, omega_e, dp, inputs.drive_enable)
        T_ip = eps_p * h.pump_displacement_m3 * dp / two_pi
        T_p = T_ip / dl.efficiency_factor(T_ip, omega_e, h.pump_eta_hm)
        omega_e = omega_set - T_p * h.engine_droop * h.engine_max_rpm * RPM / h.engine_peak_torque_Nm
    Q_p = eps_p * h.pump_displacement_m3 * omega_e / two_pi - (pump_leakage(h) + h.line_leakage_m3_per_s_Pa) * dp
    omega_m = two_pi * (Q_p - relief_flow(h, dp) - motor_leakage(h) * dp) / (eps_m * h.motor_displacement_m3)
    states = jnp.stack([omega_e, eps_p, dp, large, eps_m])
    return omega_m / (d.gear_ratio * d.axle_ratio), states


def count_shifts(h: HydraulicParams, motor_displacement_m3) -> int:
    """Number of motor shifts in a logged displacement series [N]: crossings of the midpoint between
    the small and the full displacement (concrete values; for reports and tests)."""
    import numpy as np

    mid = 0.5 * (1.0 + float(h.motor_eps_min)) * float(h.motor_displacement_m3)
    large = np.asarray(motor_displacement_m3) > mid
    return int(np.count_nonzero(large[1:] != large[:-1]))
