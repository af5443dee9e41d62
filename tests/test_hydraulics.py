"""Hydrostatic drive (docs/model.md section 3.5): static relations, power balance, the motor shift, the relief valve,
the start-up spike, time-step convergence and gradients."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import tdyn
from conftest import reference_vehicle
from tdyn import hydraulics as hy
from tdyn import scenario

P = reference_vehicle("hydrostatic")
H = P.hydraulics
DT = float(P.sim.dt_s)
CRUISE = scenario.constant(pedal=0.4)
WORK = scenario.constant(pedal=0.4, motor_large=1.0)
CYCLE_S = 25.0  # one horizon for the working-cycle runs: one compile


def with_dt(params, dt):
    return dataclasses.replace(params, sim=dataclasses.replace(params.sim, dt_s=jnp.asarray(dt)))


def run(params, inputs, state0=None):
    first = jax.tree.map(lambda a: a[0], inputs)
    s0 = tdyn.initial_state(params, first) if state0 is None else state0
    _, out = tdyn.rollout(params, s0, inputs)
    return jax.device_get(out)


@pytest.fixture(scope="module")
def steady():
    return {name: jax.device_get(tdyn.steady_state(P, u)[1]) for name, u in (("cruise", CRUISE), ("work", WORK))}


@pytest.fixture(scope="module")
def heavy():
    u = scenario.heavy_load(40.0, DT)
    s0 = tdyn.steady_state(P, jax.tree.map(lambda a: a[0], u))[0]
    return run(P, u, s0)


# --- static relations -------------------------------------------------------------------------------

def test_motor_torque_is_eps_V_dp_eta_over_2pi():
    eps, dp = 0.7, 200e5
    _, _, _, T_m = hy.units(H, 150.0, 0.5, dp, eps, 80.0)
    assert float(T_m) == pytest.approx(eps * float(H.motor_displacement_m3) * dp * float(H.motor_eta_hm) / (2 * math.pi), rel=1e-9)
    _, T_p, _, _ = hy.units(H, 150.0, 0.5, dp, eps, 80.0)
    assert float(T_p) == pytest.approx(0.5 * float(H.pump_displacement_m3) * dp / (2 * math.pi * float(H.pump_eta_hm)), rel=1e-9)


def ideal_torques(omega_e, eps_p, dp, eps_m):
    """(pump, motor) ideal torques eps V dp / (2 pi) [N m]."""
    return (eps_p * float(H.pump_displacement_m3) * dp / (2 * math.pi),
            eps_m * float(H.motor_displacement_m3) * dp / (2 * math.pi))


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["forwards", "reverse"])
def test_units_in_drive_lose_on_the_output_side_forwards_and_in_reverse(sign):
    """Drive (engine -> pump -> line -> motor -> wheels), forwards (dp > 0, omega_m > 0) and in reverse
    (dp < 0, omega_m < 0): pump shaft power * eta_p = ideal hydraulic power, motor shaft power = eta_m *
    its ideal hydraulic power, with the same efficiency both ways."""
    dp, omega_e, omega_m = sign * 200e5, 150.0, sign * 80.0
    eps_p = 0.5 * sign  # reversing: the pump strokes over centre and keeps pumping (dp eps_p > 0)
    _, T_p, _, T_m = hy.units(H, omega_e, eps_p, dp, 0.7, omega_m)
    Ti_p, Ti_m = ideal_torques(omega_e, eps_p, dp, 0.7)
    assert float(T_p) * omega_e * float(H.pump_eta_hm) == pytest.approx(Ti_p * omega_e, rel=1e-9)
    assert float(T_m) * omega_m == pytest.approx(float(H.motor_eta_hm) * Ti_m * omega_m, rel=1e-9)
    assert float(T_m) * omega_m > 0


def test_units_in_overrun_lose_on_the_wheel_side():
    """Overrun (the wheels drive the motor against the line, which motors the pump and the engine):
    the motor's hydraulic power is eta_m times its shaft power, the pump's shaft power eta_p times its
    hydraulic power. The torque-sign law put both losses on the wrong side when reversing."""
    dp, omega_e, omega_m = -150e5, 150.0, 80.0
    _, T_p, _, T_m = hy.units(H, omega_e, 0.5, dp, 0.7, omega_m)
    Ti_p, Ti_m = ideal_torques(omega_e, 0.5, dp, 0.7)
    assert Ti_m * omega_m == pytest.approx(float(H.motor_eta_hm) * float(T_m) * omega_m, rel=1e-9)
    assert float(T_p) * omega_e == pytest.approx(float(H.pump_eta_hm) * Ti_p * omega_e, rel=1e-9)
    _, _, _, T_back = hy.units(H, omega_e, 0.5, -dp, 0.7, -omega_m)  # reversing, braking: dp > 0, omega_m < 0
    assert float(T_back) == pytest.approx(-Ti_m / float(H.motor_eta_hm), rel=1e-9)


@pytest.mark.parametrize("dp,omega", [(0.0, 0.0), (0.0, 80.0), (200e5, 0.0), (-1e4, 1.0)])
def test_unit_torques_have_finite_exact_gradients_at_standstill_and_zero_pressure(dp, omega):
    """jax.grad of the pump and motor torques against central differences where the power is zero or
    within its smoothing width (motor at standstill, no pressure)."""
    def f(x):
        return jnp.stack(hy.units(H, x[1] + 150.0, 0.5, x[0] * 1e5, 0.7, x[1])[1::2])

    x0 = jnp.array([dp / 1e5, omega])
    jac = np.asarray(jax.jacrev(f)(x0))
    assert np.all(np.isfinite(jac))
    for i in range(2):
        fd = (np.asarray(f(x0.at[i].add(1e-5))) - np.asarray(f(x0.at[i].add(-1e-5)))) / 2e-5
        np.testing.assert_allclose(jac[:, i], fd, rtol=1e-6, atol=1e-6)


def test_leakage_from_rated_volumetric_efficiency():
    C = hy.leakage_coefficient(90e-6, 0.95, 2400.0, 400e5)
    Q_ideal = 90e-6 * 2400.0 / 60.0
    assert C * 400e5 == pytest.approx(0.05 * Q_ideal)


@pytest.mark.parametrize("case", ["cruise", "work"])
def test_steady_speed_follows_pump_flow_over_motor_displacement(steady, case):
    o = steady[case]
    dp = float(o["pressure_Pa"]) - float(H.boost_Pa)
    assert float(o["steady_residual"]) < 1e-9
    leak = (float(hy.motor_leakage(H)) + float(H.line_leakage_m3_per_s_Pa)) * dp
    omega_m = 2 * math.pi * (float(o["pump_flow_m3_s"]) - leak) / float(o["motor_displacement_m3"])
    assert float(o["motor_speed_rad_s"]) == pytest.approx(omega_m, rel=1e-6)
    ideal = 2 * math.pi * float(o["pump_flow_m3_s"]) / float(o["motor_displacement_m3"])
    assert 0.8 * ideal < float(o["motor_speed_rad_s"]) < ideal  # leakage costs some per cent


@pytest.mark.parametrize("case", ["cruise", "work"])
def test_power_balance_engine_pump_line_motor_wheels(steady, case):
    o = {k: float(np.asarray(v).sum()) if np.ndim(v) else float(v) for k, v in steady[case].items()}
    dp = o["pressure_Pa"] - float(H.boost_Pa)
    omega_e = o["engine_speed_rpm"] * hy.RPM
    eps_p = o["pump_displacement_m3"] / float(H.pump_displacement_m3)
    # Engine = pump shaft (no engine acceleration in a steady state).
    assert o["engine_power_W"] == pytest.approx(o["pump_shaft_power_W"], rel=5e-3)
    # Pump shaft = hydraulic + pump leakage + pump friction.
    pump_losses = float(hy.pump_leakage(H)) * dp * dp + (1 / float(H.pump_eta_hm) - 1) * eps_p * float(H.pump_displacement_m3) * dp * omega_e / (2 * math.pi)
    assert o["pump_shaft_power_W"] == pytest.approx(o["hydraulic_power_W"] + pump_losses, rel=5e-3)
    # Hydraulic = motor shaft + motor leakage and friction + line leakage and relief.
    eps_m = o["motor_displacement_m3"] / float(H.motor_displacement_m3)
    motor_losses = float(hy.motor_leakage(H)) * dp * dp + (1 - float(H.motor_eta_hm)) * eps_m * float(H.motor_displacement_m3) * dp * o["motor_speed_rad_s"] / (2 * math.pi)
    line_losses = (float(H.line_leakage_m3_per_s_Pa) * dp + o["relief_flow_m3_s"]) * dp
    assert o["hydraulic_power_W"] == pytest.approx(o["motor_shaft_power_W"] + motor_losses + line_losses, rel=5e-3)
    # Motor shaft = wheel power (gearbox efficiency 1 in the reference file).
    wheel_power = o["wheel_torque_Nm"] * o["carrier_speed_rad_s"]
    assert o["motor_shaft_power_W"] == pytest.approx(wheel_power, rel=5e-3)


def test_full_load_curve_passes_the_rated_points():
    assert float(hy.full_load_torque(H, float(H.engine_peak_torque_rpm) * hy.RPM)) == pytest.approx(float(H.engine_peak_torque_Nm))
    rated = float(H.engine_rated_rpm) * hy.RPM
    assert float(hy.full_load_torque(H, rated)) * rated == pytest.approx(float(H.engine_power_W), rel=1e-6)


def test_governor_droop_and_pump_speed_sensitivity():
    omega_set = float(hy.governor_setpoint(H, 1.0))
    droop_speed = omega_set * (1 - float(H.engine_droop) * 0.5)
    # Half the droop below the setpoint the governor asks for half the peak torque (not full-load limited there).
    assert float(hy.engine_torque(H, droop_speed, 1.0)) == pytest.approx(0.5 * float(H.engine_peak_torque_Nm), rel=2e-2)
    below = float(hy.pump_setpoint(H, 800 * hy.RPM, 0.0, 1.0))
    half = float(hy.pump_setpoint(H, 1400 * hy.RPM, 0.0, 1.0))
    full = float(hy.pump_setpoint(H, 2300 * hy.RPM, 0.0, 1.0))
    assert below < 1e-3 and half == pytest.approx(0.5, abs=0.02) and full == pytest.approx(1.0, abs=0.01)
    assert float(hy.pump_setpoint(H, 2300 * hy.RPM, 0.0, 0.0)) == 0.0  # before the start signal / after stop
    assert float(hy.pump_setpoint(H, 2300 * hy.RPM, float(H.cutoff_Pa + H.cutoff_band_Pa) + 3e5, 1.0)) < 0.01


# --- motor shift ------------------------------------------------------------------------------------

def test_spool_shifts_up_at_p_up_and_back_at_p_dn():
    """A slow pressure sweep up and down through the shift relay alone (forward Euler at 1 ms)."""
    dps = np.concatenate([np.linspace(0, 300e5, 30001), np.linspace(300e5, 0, 30001)])
    tau = H.motor_spool_tau_s

    def euler(spool, dp):
        spool = spool + 1e-3 / tau * (hy.spool_target(H, spool, dp) - spool)
        return spool, spool

    states = np.asarray(jax.lax.scan(euler, jnp.asarray(0.0), jnp.asarray(dps))[1])
    up = np.argmax(states > 0.5)
    down = len(dps) // 2 + np.argmax(states[len(dps) // 2:] < 0.5)
    assert dps[up] == pytest.approx(float(H.motor_shift_up_Pa), abs=3e5)
    assert dps[down] == pytest.approx(float(H.motor_shift_down_Pa), abs=3e5)
    # In the hysteresis band the spool holds either end: it never rests midway.
    band = (dps > 100e5) & (dps < 240e5)
    assert np.all((states[band] < 0.05) | (states[band] > 0.95))


def test_heavy_load_shifts_up_under_load_and_down_after_release_without_chatter(heavy):
    assert hy.count_shifts(H, heavy["motor_displacement_m3"]) == 2
    spool = np.asarray(heavy["motor_spool"])
    dp = np.asarray(heavy["pressure_Pa"]) - float(H.boost_Pa)
    up = np.argmax(spool > 0.5)
    down = up + np.argmax(spool[up:] < 0.5)
    # Each shift follows its threshold crossing within a few spool time constants.
    lag = int(5 * float(H.motor_spool_tau_s) / DT)
    assert np.all(dp[up - lag:up] < float(H.motor_shift_up_Pa) + 5e5) and dp[up] > float(H.motor_shift_up_Pa)
    crossed = np.nonzero(dp[up:down] > float(H.motor_shift_down_Pa))[0][-1] + up
    assert 0 < down - crossed <= lag


def test_relief_opens_in_a_persistent_stall_and_pressure_stays_below_relief_plus_override(heavy):
    dp = np.asarray(heavy["pressure_Pa"]) - float(H.boost_Pa)
    assert dp.max() <= float(H.relief_Pa + H.relief_override_Pa)
    stall = slice(int(20 / DT), int(29 / DT))
    assert np.min(heavy["relief_flow_m3_s"][stall]) > 1e-5  # > 0.6 L/min the whole stall
    assert np.max(np.abs(heavy["vehicle_speed_mps"][stall])) < 0.2


def test_refuses_hydraulic_parameters_that_chatter_or_overlap():
    for override, match in ((("hydraulics.motor_shift_down_Pa", 110e5), "chatters"),
                            (("hydraulics.relief_Pa", 390e5), "cutoff_Pa"),
                            (("hydraulics.motor_displacement_m3", -80e-6), "motor_displacement_m3"),
                            (("hydraulics.engine_rated_rpm", 1500.0), "engine_peak_torque_rpm")):
        with pytest.raises(tdyn.ParamError, match=match):
            tdyn.load_vehicle("data/ewh35/vehicle.toml", [override])


# --- start-up, towing, stop -------------------------------------------------------------------------

def test_direct_start_spikes_onto_the_relief_valve_and_a_ramped_pedal_stays_below_cut_off(steady):
    """The direct start against a 3 s idle and a 5 s pedal ramp (the seed study's test procedure, idle
    10 s and a 40 s ramp, is tests/test_startup.py)."""
    direct = run(P, scenario.working_cycle(CYCLE_S, DT, idle_s=0.0, ramp_s=0.0))
    idle = run(P, scenario.working_cycle(CYCLE_S, DT, idle_s=3.0, ramp_s=5.0))
    T_steady = float(steady["work"]["front_axle_torque_Nm"])
    peak_direct, peak_idle = np.max(direct["front_axle_torque_Nm"]), np.max(idle["front_axle_torque_Nm"])
    assert peak_direct > 3.0 * T_steady and peak_direct > 1.5 * peak_idle
    assert np.max(direct["relief_flow_m3_s"]) > 1e-5  # the spike drives the pressure onto the relief valve
    assert np.max(idle["pressure_Pa"]) < float(H.cutoff_Pa)
    assert np.max(idle["relief_flow_m3_s"]) < 1e-9
    for out in (direct, idle):
        assert out["front_axle_torque_Nm"][-1] == pytest.approx(T_steady, rel=5e-3)


def test_towing_bypass_lets_the_machine_roll_freely():
    """Towed at 2 m/s with the pump in neutral: with the bypass open the motor turns freely and only the
    rolling resistance decelerates the machine; closed, the motor pumps against the line and brakes."""
    def towed(bypass):
        u = scenario.working_cycle(CYCLE_S, DT, pedal=0.0, idle_s=0.0, ramp_s=0.0, stop_s=0.0)
        u = dataclasses.replace(u, bypass=jnp.full_like(u.bypass, bypass), motor_large=jnp.zeros_like(u.bypass))
        return run(P, u, tdyn.initial_state(P, jax.tree.map(lambda a: a[0], u), speed_mps=2.0))

    free, braked = towed(1.0), towed(0.0)
    t4 = slice(0, int(4.0 / DT))
    assert np.max(np.abs(free["motor_torque_Nm"][t4])) < 0.02 * np.max(np.abs(braked["motor_torque_Nm"][t4]))
    coast = 2.0 - float(P.ground.f_r) * 9.81 * 4.0
    assert free["vehicle_speed_mps"][t4.stop] == pytest.approx(coast, rel=0.05)
    assert braked["vehicle_speed_mps"][t4.stop] < 0.5 * coast


def test_stop_signal_brakes_the_machine_to_rest():
    out = run(P, scenario.working_cycle(CYCLE_S, DT, idle_s=3.0, ramp_s=5.0, stop_s=15.0))
    assert np.min(out["pressure_Pa"]) < 0  # the motor pumps: hydrostatic braking
    assert abs(out["vehicle_speed_mps"][-1]) < 1e-3


# --- numerics ---------------------------------------------------------------------------------------

def test_steady_state_agrees_with_the_end_of_a_long_rollout_and_halving_dt(steady):
    ends = {}
    for dt in (DT, DT / 2):
        out = run(with_dt(P, dt), scenario.straight(60.0, dt, pedal=0.4, motor_large=0.0))
        ends[dt] = {k: float(out[k][-1]) for k in ("front_axle_torque_Nm", "vehicle_speed_mps", "pressure_Pa")}
    for k, v in ends[DT].items():
        assert v == pytest.approx(float(steady["cruise"][k]), rel=5e-3), k
        assert ends[DT / 2][k] == pytest.approx(v, rel=1e-2), k


def test_gradients_through_shift_relief_and_governor_match_central_differences():
    """d(outputs)/d(hydraulic parameters) from the steady state with the motor large (shift), at a
    stall-level pressure (relief, cut-off) and through the governor droop, against central FD. With
    the no-spin demand width at 1e-4: at the default 1e-5 the steady solver does not find the stall
    point (7.5 % slip, creeping back at 6.5 mm/s, 445 bar in a rollout) from its zero-slip guess and
    says so (steady_converged = 0), a limitation docs/model.md section 3.8 states."""
    names = ("hydraulics.engine_droop", "hydraulics.motor_shift_up_Pa", "hydraulics.relief_Pa", "ground.K_m")
    stall = tdyn.set_field(P, "driveline.demand_slip_width", 1e-4)

    def f(x, u):
        q = stall
        for n, v in zip(names, x):
            q = tdyn.set_field(q, n, v)
        o = tdyn.steady_state(q, u)[1]
        return jnp.stack([o["front_axle_torque_Nm"], o["pressure_Pa"] / 1e5, o["engine_speed_rpm"]])

    x0 = jnp.stack([tdyn.get_field(stall, n) for n in names])
    for u in (WORK, scenario.constant(pedal=1.0, grade_rad=math.atan(0.2))):
        jac = np.asarray(jax.jacfwd(f)(x0, u))
        assert np.all(np.isfinite(jac))
        fj = jax.jit(f)
        for i in range(len(names)):
            h = 1e-6 * float(x0[i])
            fd = (np.asarray(fj(x0.at[i].add(h), u)) - np.asarray(fj(x0.at[i].add(-h), u))) / (2 * h)
            np.testing.assert_allclose(jac[:, i], fd, rtol=1e-4, atol=1e-6 * np.abs(jac).max(), err_msg=names[i])


@pytest.mark.parametrize("dp,omega_e", [(0.0, 84.0), (2.5e7, 150.0), (4.3e7, 250.0), (-3e7, 120.0)])
def test_check_grads_hydraulic_kernels(dp, omega_e):
    def f(dp, omega_e, spool):
        return jnp.stack([hy.engine_torque(H, omega_e, 0.6), hy.pump_setpoint(H, omega_e, dp, 1.0),
                          hy.relief_flow(H, dp) * 1e4, hy.spool_target(H, spool, dp),
                          *hy.units(H, omega_e, 0.6, dp, 0.7, 60.0)[1::2]])

    check_grads(f, (dp, omega_e, 0.3), order=1, modes=("fwd", "rev"), eps=1e-3, rtol=1e-4, atol=1e-6)
