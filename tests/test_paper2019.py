"""The seed study's qualitative findings (data/paper2019/findings.toml, docs/model.md section 1) as tests, on the
reference vehicle's parameters, through the study's own evaluation (tdyn/study.py)."""

import tomllib

import jax
import numpy as np
import pytest

import tdyn
from conftest import ROOT, reference_vehicle
import test_startup  # finding 6, a rollout rather than a steady state of the study, is tested there
from tdyn import scenario, steering, study

REF = reference_vehicle()
DATA = ROOT / "data" / "paper2019"
# A parameter set inside docs/model.md section 9's class ranges that reproduces the published LoR endpoints
# (388 / 1684 N m at 3:7) within 2 %: found by a grid over eta_r and K (tire-ground slip stiffness
# against rolling-radius sensitivity), every other field the reference vehicle's.
PAPER_CONSISTENT = {"tire.eta_r": 0.23, "ground.K_m": 0.0235, "body.cog_y_m": 0.0}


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
    f = [front(machine, study.lor_label(a)) for a in study.LOR]
    total = [machine[study.lor_label(a)]["front_axle_torque_Nm"] + machine[study.lor_label(a)]["rear_axle_torque_Nm"] for a in study.LOR]
    assert np.all(np.diff(f) > 0)
    assert np.max(np.abs(np.array(total) / np.mean(total) - 1)) < 0.05


def test_finding_lar_drift(machine):
    """LaR moves the axle torques far less than LoR (the seed study: not at all); the drift per 100 m
    is ~0 at 5:5 and grows with the offset, changing side with it.

    Why not "< 2 %" at the reference LoR 5.4:4.6: on a locked or no-spin axle the heavier wheel rolls on
    the smaller radius and is the stiffer one (slip stiffness ~ W^1.5), so a lateral offset lowers each
    axle's stiffness-weighted rolling radius, the heavier rear axle's more. The wind-up part of the
    front-axle torque (beyond the split equal slips would give; ~330 N m here, set by the published LoR
    endpoints) grows as h(e)/h(0): x1.075 at 4:6, x1.30 at 3:7 (tests/test_steady.py pins the law). With
    the paper-consistent parameters: front +2.3 %, rear -2.2 % at 4:6; +7.0 %, -7.2 % at 3:7 (locked
    axles +8.3, -9.1 %: the no-spin releases the heavy rear-left wheel, whose locked torque would
    brake). "< 2 %" holds for |y_g| < 0.18 m (LaR 4.05:5.95 to 5.95:4.05) and, at every LaR, with equal
    axle loads (next test). With the reference parameters (eta_r 1/3, K 0.015) the wind-up part is
    ~740 N m and the rear wheels barely drive (slip 0.001): from y_g ~ 0.05 m the heavy rear wheel's
    locked torque is negative, the no-spin releases it (at 3:7 the heavy front one as well) and the
    split falls back to the light wheels' (3:7: front -38 %, rear +174 %). Within docs/model.md section 9's ranges no
    parameter set that keeps the LoR finding gives less than 6 % at 3:7 (1.5 % at 4:6 at best)."""
    p = REF
    for name, value in PAPER_CONSISTENT.items():
        p = tdyn.set_field(p, name, value)
    L, t = float(p.body.wheelbase_m), float(p.body.track_m)
    def axles(name, value):
        _, o = tdyn.steady_state(tdyn.set_field(p, name, value), scenario.constant(3.0))
        return np.array([float(o["front_axle_torque_Nm"]), float(o["rear_axle_torque_Nm"])])
    lar = np.array([axles("body.cog_y_m", t * (0.5 - a / 10)) for a in study.LAR])
    lor = np.array([axles("body.cog_x_m", a / 10 * L) for a in study.LOR])
    lar_change = np.max(np.abs(lar / lar[study.LAR.index(5)] - 1))
    lor_change = np.max(np.abs(lor[:, 0] / lor[study.LOR.index(5), 0] - 1))
    assert lar_change < 0.12 * lor_change
    centre = lar[study.LAR.index(5)]
    for a in (4, 6):
        np.testing.assert_allclose(lar[study.LAR.index(a)], centre, rtol=0.03)
    dev = {a: machine[study.lar_label(a)]["lateral_deviation_per_100m_m"] for a in study.LAR}
    assert abs(dev[5]) < 0.01
    assert abs(dev[5]) < abs(dev[4]) < abs(dev[3])
    assert abs(dev[5]) < abs(dev[6]) < abs(dev[7])
    assert np.sign(dev[3]) == -np.sign(dev[7])


def test_lar_leaves_the_axle_torques_within_2_percent_with_equal_axle_loads():
    """The seed study's "LaR changes the axle torques by < 2 %" at every LaR of the sweep holds in the
    model where the axles carry equal loads (LoR 5:5), with the paper-consistent parameters: the wind-up
    part of the split is zero there (tests/test_steady.py) and only the total moves (+1.3 % at 3:7, as
    thrust moves to the lightly loaded wheels with the longer torque arm)."""
    p = REF
    for name, value in PAPER_CONSISTENT.items():
        p = tdyn.set_field(p, name, value)
    p = tdyn.set_field(p, "body.cog_x_m", 0.5 * float(p.body.wheelbase_m))
    t = float(p.body.track_m)
    def axles(a):
        _, o = tdyn.steady_state(tdyn.set_field(p, "body.cog_y_m", t * (0.5 - a / 10)), scenario.constant(3.0))
        return np.array([float(o["front_axle_torque_Nm"]), float(o["rear_axle_torque_Nm"])])
    lar = np.array([axles(a) for a in study.LAR])
    change = np.abs(lar / lar[study.LAR.index(5)] - 1)
    assert np.max(change) < 0.02
    assert np.all(change[study.LAR.index(3)] > 0.005)  # it is not zero: the total rises


def test_paper_consistent_parameters_reproduce_the_published_lor_endpoints():
    p = REF
    for name, value in PAPER_CONSISTENT.items():
        p = tdyn.set_field(p, name, value)
    pub = study.published(DATA)["lor-sweep"]
    for label, x in (("LoR 3:7", 0.84), ("LoR 7:3", 1.96)):
        _, o = tdyn.steady_state(tdyn.set_field(p, "body.cog_x_m", x), scenario.constant(3.0))
        assert float(o["front_axle_torque_Nm"]) == pytest.approx(pub[label]["front_axle_torque_Nm"], rel=0.05, abs=30.0)
        assert float(o["rear_axle_torque_Nm"]) == pytest.approx(pub[label]["rear_axle_torque_Nm"], rel=0.05, abs=30.0)


def test_finding_fws_front_dragged(machine):
    f = [front(machine, study.circle_label("fws", R)) for R in study.RADII_M]  # 8.8, 6.6, 4.7 m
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
    assert front(machine, "block rear") > front(machine, "block front")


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
