"""The start-up of the hydrostatic drive (docs/model.md section 11.1; finding 6 of section 1.1) on the shipped
vehicle file at its own time step: the seed study's direct start (the pedal stepped at the start signal)
spikes the front-axle torque to 2x its steady value or more; its test procedure (10 s at idle, then the
pedal eased in over 40 s) stays within 1.25x. Both rollouts have one length: one compile."""

import jax
import numpy as np
import pytest

import tdyn
from conftest import VEHICLE
from tdyn import experiment, scenario, study
from tdyn.identify import residuals, synth

P = tdyn.load_vehicle(VEHICLE)
DT = float(P.sim.dt_s)
START_S = scenario.TEST_IDLE_S + scenario.TEST_RAMP_S
HORIZON_S = START_S + 2.0  # just past the test procedure's ramp, whose peak lies before its end


@pytest.fixture(scope="module")
def torques():
    """(t, direct start, test procedure) from the study's own rollouts (tdyn.study.startup_torques)."""
    return study.startup_torques(P)


@pytest.fixture(scope="module")
def direct(torques):
    return torques[1]


@pytest.fixture(scope="module")
def steady_Nm(direct):
    """The steady front-axle torque [N m]: the direct start's, settled 50 s after the start signal."""
    assert direct[-1] == pytest.approx(direct[-int(2.0 / DT)], rel=1e-6)
    return float(direct[-1])


def test_finding_startup_spike_direct_start_reaches_twice_the_steady_front_axle_torque(direct, steady_Nm):
    assert np.max(direct) >= 2.0 * steady_Nm  # 3.8x: the acceleration torque at the relief pressure


def test_finding_startup_spike_seed_test_procedure_stays_within_1_25x_of_steady(torques, steady_Nm):
    t, _, torque = torques
    assert np.max(np.abs(torque[t <= scenario.TEST_IDLE_S])) < 1.0  # at rest while the engine idles
    assert np.max(torque) <= 1.25 * steady_Nm  # 1.19x
    assert torque[-1] == pytest.approx(steady_Nm, rel=0.01)


def test_the_study_reports_these_peaks(torques, steady_Nm):
    r = study.startup(P)
    assert r["steady_front_Nm"] == steady_Nm
    assert r["direct_peak_ratio"] == np.max(torques[1]) / steady_Nm >= 2.0
    assert r["procedure_peak_ratio"] == np.max(torques[2]) / steady_Nm <= 1.25


def _start(inputs, dt_s, end_s=START_S + 1.0):
    """The drive inputs of the start phase (the steering cycles steer in after it)."""
    n = scenario.n_steps(end_s, dt_s)
    return [np.asarray(a)[:n] for a in (inputs.pedal, inputs.drive_enable, inputs.motor_large)]


def test_straight_steering_cycles_and_campaign_runs_start_as_the_working_cycle():
    """What the rollouts above find holds for every test run on the hydrostatic drive: tdyn simulate's
    straight, fws and 4ws runs and a synthetic campaign's runs (identify/synth.py) start alike."""
    reference = _start(scenario.working_cycle(HORIZON_S, DT), DT)
    for name, radius in (("straight", None), ("fws", 6.6), ("4ws", 4.7)):
        run = experiment.build(P, experiment.Protocol(name, radius_m=radius))
        for a, b in zip(_start(run.inputs, DT), reference):
            np.testing.assert_array_equal(a, b, err_msg=name)
    dt = 1.0 / synth.RATE_HZ
    reference = _start(scenario.working_cycle(HORIZON_S, dt), dt)
    for table in synth.PROGRAMME:
        run = synth._run(dict(table))
        inputs = residuals.run_inputs(run, P, dt, scenario.n_steps(HORIZON_S, dt))
        for a, b in zip(_start(inputs, dt), reference):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-15, err_msg=table["id"])
