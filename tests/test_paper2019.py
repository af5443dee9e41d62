"""The seed study's qualitative findings (data/paper2019/findings.toml, docs/model.md section 1) as tests, on the
reference vehicle's parameters, through the study's own evaluation (tdyn/study.py)."""

import tomllib

import jax
import numpy as np
import pytest

import tdyn
from conftest import ROOT, VEHICLE, reference_vehicle
import test_startup  # finding 6, a rollout rather than a steady state of the study, is tested there
from tdyn import scenario, steering, study

REF = reference_vehicle()
DATA = ROOT / "data" / "paper2019"


@pytest.fixture(scope="module")
def machine():
    return study.evaluate(study.variant(REF, "nospin", "rigid"))


@pytest.fixture(scope="module")
def locked():
    return study.evaluate(study.variant(REF, "locked", "rigid"))


def front(res, label):
    return res[label]["front_axle_torque_Nm"]


def test_every_finding_has_a_test():
    findings = tomllib.loads((DATA / "findings.toml").read_text())["finding"]
    names = {f["id"].replace("-", "_") for f in findings}
    tests = [n for n in (*globals(), *vars(test_startup)) if n.startswith("test_finding_")]
    assert all(any(t.startswith(f"test_finding_{n}") for t in tests) for n in names)


def test_finding_lor_front_rises(machine):
    """Front rises, rear falls, the total within 5 % of its mean (max - min), and the shipped file's
    endpoints within 5 % (or 30 N m) of the published 388 / 1684 (3:7) and 1680 / 374 (7:3)."""
    f = [front(machine, study.lor_label(a)) for a in study.LOR]
    r = [machine[study.lor_label(a)]["rear_axle_torque_Nm"] for a in study.LOR]
    total = np.array(f) + np.array(r)
    assert np.all(np.diff(f) > 0) and np.all(np.diff(r) < 0)
    assert (np.max(total) - np.min(total)) / np.mean(total) < 0.05
    pub = study.published(DATA)["lor-sweep"]
    for a in (3, 7):
        lab = study.lor_label(a)
        for k in study.T:
            assert machine[lab][k] == pytest.approx(pub[lab][k], abs=max(30.0, 0.05 * pub[lab][k])), (lab, k)


def test_finding_lar_drift(machine):
    """LaR leaves the front-axle torque within 2 % of its 5:5 value at 4:6 and 6:4, within 3 % at 3:7
    and 7:3; the drift per 100 m is under 1 cm at 5:5 and grows strictly with the offset on either
    side, changing side with it."""
    f5 = front(machine, study.lar_label(5))
    for a, tol in ((4, 0.02), (6, 0.02), (3, 0.03), (7, 0.03)):
        assert front(machine, study.lar_label(a)) == pytest.approx(f5, rel=tol), a
    dev = {a: machine[study.lar_label(a)]["lateral_deviation_per_100m_m"] for a in study.LAR}
    assert abs(dev[5]) < 0.01
    assert abs(dev[5]) < abs(dev[4]) < abs(dev[3])
    assert abs(dev[5]) < abs(dev[6]) < abs(dev[7])
    assert np.sign(dev[3]) == -np.sign(dev[7])


def test_lar_moves_the_axle_torques_when_the_tire_is_the_rigid_tread_shear():
    """The mechanism the brush tire removes (docs/model.md section 3.2.5): with the rigid-tread
    Janosi-Hanamoto patch (slip stiffness ~ W^1.5) a lateral offset moves the front-axle torque by far
    more than 3 % at LaR 3:7, as the heavier wheel is also the much stiffer one."""
    p = REF
    jh = tdyn.load_vehicle(VEHICLE, [("ground.shear", "janosi"), ("ground.K_m", 0.015), ("driveline.drive", "speed")])
    t = float(p.body.track_m)
    def front_at(params, a):
        _, o = tdyn.steady_state(tdyn.set_field(params, "body.cog_y_m", t * (0.5 - a / 10)), scenario.constant(3.0))
        return float(o["front_axle_torque_Nm"])
    assert abs(front_at(jh, 3) / front_at(jh, 5) - 1) > 0.1
    assert abs(front_at(p, 3) / front_at(p, 5) - 1) < 0.03


def test_finding_fws_front_dragged(machine):
    """Below the straight value at 8.8 m, falling as the radius shrinks, negative (dragged) at 4.7 m."""
    f = [front(machine, study.circle_label("fws", R)) for R in study.RADII_M]  # 8.8, 6.6, 4.7 m
    assert f[0] < front(machine, "straight")
    assert np.all(np.diff(f) < 0)
    assert f[-1] < 0


def test_finding_4ws_both_drive(machine):
    fws = [front(machine, study.circle_label("fws", R)) for R in study.RADII_M]
    for R in study.RADII_M:
        r = machine[study.circle_label("4ws", R)]
        assert r["front_axle_torque_Nm"] > 0 and r["rear_axle_torque_Nm"] > 0
    ws4 = [front(machine, study.circle_label("4ws", R)) for R in study.RADII_M]
    assert abs(ws4[-1] - ws4[0]) < abs(fws[-1] - fws[0])


def test_finding_block_rear_raises_front(machine):
    """The 600 kg block at the rear raises the front-axle torque by +10 ... +150 N m over the block at
    the front, and the block-rear value is within 5 % of the experiment's 1350 N m."""
    rear, fr = front(machine, "block rear"), front(machine, "block front")
    assert 10.0 < rear - fr < 150.0
    pub = study.published(DATA)["block"]["block rear"]["front_axle_torque_Nm"]
    assert rear == pytest.approx(pub, rel=0.05)


def test_fws_circle_outer_wheels_overrun_inner_carry(machine):
    L, t = float(REF.body.wheelbase_m), float(REF.body.track_m)
    for R in study.RADII_M:
        _, o = tdyn.steady_state(REF, scenario.constant(3.0, steer_rad=steering.ackermann("fws", R, L, t)))
        T = np.asarray(o["wheel_torque_Nm"])  # left turn: FL, RL inner; FR, RR outer
        assert abs(T[1]) < 1.0 and abs(T[3]) < 1.0
        assert abs(T[0]) > 100.0 and abs(T[2]) > 100.0


def test_locked_axles_wind_up_more_in_fws_circles(machine, locked):
    for R in study.RADII_M:
        lab = study.circle_label("fws", R)
        windup = lambda r: r[lab]["front_axle_torque_Nm"] - r[lab]["rear_axle_torque_Nm"]
        assert locked[lab]["windup_power_W"] > machine[lab]["windup_power_W"]
        assert abs(windup(locked)) != pytest.approx(abs(windup(machine)), rel=0.05)


@pytest.mark.parametrize("mode", steering.MODES)
def test_steady_circle_agrees_with_the_end_of_a_long_rollout(mode):
    L, t = float(REF.body.wheelbase_m), float(REF.body.track_m)
    angles = steering.ackermann(mode, 6.6, L, t)
    u = scenario.steering_cycle(float(REF.sim.dt_s), angles)
    _, out = tdyn.rollout(REF, tdyn.initial_state(REF, jax.tree.map(lambda a: a[0], u)), u)
    i = int(round(scenario.steering_cycle_circle_end_s() / float(REF.sim.dt_s)))
    _, o = tdyn.steady_state(REF, scenario.constant(3.0, steer_rad=angles))
    for k in ("front_axle_torque_Nm", "rear_axle_torque_Nm", "yaw_rate_rad_s"):
        assert float(out[k][i]) == pytest.approx(float(o[k]), rel=1e-2), k


def test_study_tables_and_figures_with_published_numbers(machine, locked, tmp_path):
    results = {name: (machine if ad == "nospin" else locked) for name, (ad, _) in study.VARIANTS.items()}
    pub = study.published(DATA)
    tabs = study.tables(results, pub)
    assert tabs["lor_sweep"][0]["published_front_Nm"] == 388.0 and tabs["lor_sweep"][-1]["published_rear_Nm"] == 374.0
    assert [r["published_front_Nm"] for r in tabs["block"]] == [1300.0, 1350.0]
    made = study.figures(results, pub, tmp_path)
    assert all((tmp_path / f).stat().st_size > 10_000 for f in made)
