"""Protocols: shapes, ramps and the phases they promise."""

import numpy as np
import pytest

from tdyn import scenario, steering


def test_straight_ramps_then_holds():
    u = scenario.straight(4.0, 0.002, carrier_speed_rad_s=3.0, ramp_s=2.0, pedal=0.5)
    assert u.carrier_speed_rad_s.shape == (2000,) and u.steer_rad.shape == (2000, 4)
    c = np.asarray(u.carrier_speed_rad_s)
    assert c[0] == 0.0 and np.all(np.diff(c) >= 0) and np.all(c[1000:] == 3.0)
    assert float(u.pedal[-1]) == 0.5


def test_working_cycle_phases():
    u = scenario.working_cycle(20.0, 0.01, pedal=0.4, idle_s=3.0, ramp_s=5.0, stop_s=15.0)
    t = np.arange(2000) * 0.01
    pedal, enable = np.asarray(u.pedal), np.asarray(u.drive_enable)
    assert np.all(pedal[t < 3.0] == 0.0) and np.allclose(pedal[(t > 8.0) & (t < 15.0)], 0.4)
    assert np.all(enable[t < 15.0] == 1.0) and np.all(enable[t >= 15.0] == 0.0) and np.all(pedal[t >= 15.0] == 0.0)
    assert np.all(np.asarray(u.motor_large) == 1.0)
    direct = scenario.working_cycle(5.0, 0.01, idle_s=0.0, ramp_s=0.0)
    assert float(direct.pedal[0]) == 0.4


def test_start_is_the_seed_test_procedure_on_the_hydrostatic_drive_and_at_once_on_the_others():
    assert (scenario.TEST_IDLE_S, scenario.TEST_RAMP_S) == (10.0, 40.0)
    for name in ("straight", "working-cycle", "fws", "4ws"):
        assert scenario.start(name, "hydrostatic") == (10.0, 40.0)
    assert scenario.start("straight", "speed") == (0.0, 2.0) and scenario.start("fws", "torque") == (0.0, 3.0)
    assert scenario.start("4ws", "hydrostatic", *scenario.DIRECT_START) == (0.0, 0.0)
    assert scenario.start("straight", "hydrostatic", ramp_s=5.0) == (10.0, 5.0)


def test_protocol_defaults_idle_then_ease_the_pedal_in_and_direct_start_steps_it():
    dt = 0.01
    t = scenario.times(60.0, dt)
    for name in ("straight", "working-cycle"):
        pedal = np.asarray(scenario.protocol(name, 60.0, dt).pedal)
        assert np.all(pedal[t <= 10.0] == 0.0) and np.all(np.diff(pedal) >= 0) and np.all(pedal[t >= 50.0] == 0.4)
        direct = scenario.protocol(name, 1.0, dt, idle_s=0.0, ramp_s=0.0)
        assert np.all(np.asarray(direct.pedal) == 0.4)
    speed = np.asarray(scenario.protocol("straight", 4.0, dt, drive="speed").carrier_speed_rad_s)
    assert speed[0] == 0.0 and 0.0 < speed[100] < 3.0 and np.all(speed[200:] == 3.0)
    np.testing.assert_array_equal(scenario.working_cycle(60.0, dt).pedal, scenario.protocol("working-cycle", 60.0, dt).pedal)


def test_heavy_load_steps_grade_and_pedal():
    u = scenario.heavy_load(40.0, 0.01)
    t = np.arange(4000) * 0.01
    grade = np.tan(np.asarray(u.grade_rad)) * 100
    assert grade[t < 2.0].max() == 0.0
    assert grade[(t > 4) & (t < 15)] == pytest.approx(8.0)
    assert grade[(t > 17) & (t < 30)] == pytest.approx(20.0)
    assert np.asarray(u.pedal)[(t > 17) & (t < 30)] == pytest.approx(1.0)
    assert np.asarray(u.pedal)[-1] == 0.0


def test_steering_cycle_holds_the_circle_and_returns_straight():
    angles = np.asarray(steering.ackermann("fws", 6.6, 2.8, 1.9))
    dt = 0.01
    u = scenario.steering_cycle(dt, angles)
    end = scenario.steering_cycle_circle_end_s()
    steer = np.asarray(u.steer_rad)
    np.testing.assert_allclose(steer[int((end - 1.0) / dt)], angles)
    np.testing.assert_allclose(steer[-1], 0.0)
    assert float(u.carrier_speed_rad_s[-1]) == 0.0


def test_steering_cycle_follows_its_timeline():
    """One timeline: the inputs' length, steer-in, circle end and stop are SteeringCycle's instants."""
    c = scenario.SteeringCycle(idle_s=1.5, start_s=2.5, straight_s=1.5, steer_ramp_s=1.5, circle_s=5.0, stop_s=1.5)
    assert (c.steer_in_s, c.circle_end_s, c.stop_at_s, c.duration_s) == (5.5, 12.0, 15.5, 18.0)
    dt = 0.01
    u = scenario.steering_cycle(dt, np.ones(4), idle_s=1.5, start_s=2.5, straight_s=1.5, steer_ramp_s=1.5,
                                circle_s=5.0, stop_s=1.5)
    t = scenario.times(c.duration_s, dt)
    assert u.steer_rad.shape == (t.size, 4)
    steer, drive = np.asarray(u.steer_rad[:, 0]), np.asarray(u.carrier_speed_rad_s)
    assert np.all(steer[t <= c.steer_in_s] == 0.0) and np.all(steer[(t >= c.steer_in_s + 1.5) & (t <= c.circle_end_s)] == 1.0)
    assert np.all(steer[t >= c.circle_end_s + 1.5] == 0.0)
    assert np.all(drive[t <= c.idle_s] == 0.0) and np.all(drive[t >= c.stop_at_s + 1.5] == 0.0)
    assert scenario.steering_cycle_circle_end_s() == scenario.SteeringCycle().circle_end_s == 29.0


def test_unknown_protocol_refused():
    with pytest.raises(ValueError, match="unknown protocol"):
        scenario.protocol("zigzag", 1.0, 0.01)
