"""Steady straight operating points (docs/model.md section 3.8) and the seed study's qualitative LoR finding (docs/model.md section 1)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import tdyn
from conftest import reference_vehicle
from tdyn import scenario, steady, steering

REF = reference_vehicle()
U = scenario.constant(carrier_speed_rad_s=3.0)
FIELDS = ("ground.K_m", "tire.k_z_N_per_m", "tire.eta_r", "body.cog_x_m")


def centred(params, x_ratio=0.5):
    L = params.body.wheelbase_m
    return dataclasses.replace(params, body=dataclasses.replace(params.body, cog_x_m=x_ratio * L, cog_y_m=jnp.asarray(0.0)))


def front_rear(params, inputs=U):
    _, out = tdyn.steady_state(params, inputs)
    return float(out["front_axle_torque_Nm"]), float(out["rear_axle_torque_Nm"])


def test_converges_to_a_root():
    _, out = tdyn.steady_state(REF, U)
    assert float(out["steady_residual"]) < 1e-9
    assert np.isfinite(float(out["front_axle_torque_Nm"]))


def test_thrusts_balance_resistances_in_a_steady_straight_run():
    _, out = tdyn.steady_state(centred(REF), U)
    assert float(jnp.sum(out["wheel_thrust_N"])) == pytest.approx(float(jnp.sum(out["wheel_resistance_N"])), rel=1e-6)


def test_total_torque_is_about_f_r_m_g_r_l():
    f, r = front_rear(REF)
    _, out = tdyn.steady_state(REF, U)
    r_l = float(REF.tire.r0_m) - float(jnp.mean(out["wheel_load_N"])) / float(REF.tire.k_z_N_per_m)
    expected = float(REF.ground.f_r) * float(REF.body.mass_kg) * 9.81 * r_l
    assert f + r == pytest.approx(expected, rel=0.03)


@pytest.mark.parametrize("axle_diff", ["nospin", "locked", "open"])
def test_symmetric_cog_gives_equal_axle_torques(axle_diff):
    p = centred(dataclasses.replace(REF, driveline=dataclasses.replace(REF.driveline, axle_diff=axle_diff)))
    f, r = front_rear(p)
    assert f == pytest.approx(r, rel=1e-9)
    assert f > 0


@pytest.mark.parametrize("x_ratio", [0.3, 0.42, 0.6])
def test_mirrored_lor_gives_mirrored_torques(x_ratio):
    f1, r1 = front_rear(centred(REF, x_ratio))
    f2, r2 = front_rear(centred(REF, 1.0 - x_ratio))
    assert f1 == pytest.approx(r2, rel=1e-8, abs=1e-6)
    assert r1 == pytest.approx(f2, rel=1e-8, abs=1e-6)


def lor_sweep(params, ratios):
    batched = tdyn.set_field(params, "body.cog_x_m", jnp.asarray(ratios) * params.body.wheelbase_m)
    axes = tdyn.set_field(jax.tree.map(lambda _: None, params), "body.cog_x_m", 0)
    _, out = jax.vmap(tdyn.steady_state, in_axes=(axes, None))(batched, U)
    return np.asarray(out["front_axle_torque_Nm"]), np.asarray(out["rear_axle_torque_Nm"])


def test_lor_sweep_front_torque_rises_and_total_stays_constant():
    """docs/model.md section 1: LoR 3:7 .. 7:3, front-axle torque rises, total within 5% of its mean."""
    front, rear = lor_sweep(REF, np.linspace(0.3, 0.7, 9))
    assert np.all(np.diff(front) > 0) and np.all(np.diff(rear) < 0)
    total = front + rear
    assert np.max(np.abs(total / total.mean() - 1.0)) < 0.05
    # The axle far from the CoG drives more torque.
    assert front[0] < rear[0] and front[-1] > rear[-1]


def test_refuses_a_drive_that_does_not_fix_the_speed():
    p = dataclasses.replace(REF, driveline=dataclasses.replace(REF.driveline, drive="torque"))
    with pytest.raises(ValueError, match="fixes the speed"):
        tdyn.steady_state(p, U)


def test_standstill_steady_state_is_rest_with_finite_gradients():
    u0 = scenario.constant(carrier_speed_rad_s=0.0)
    _, out = tdyn.steady_state(REF, u0)
    assert abs(float(out["vehicle_speed_mps"])) < 1e-12
    g = jax.grad(lambda K: tdyn.steady_state(tdyn.set_field(REF, "ground.K_m", K), u0)[1]["front_axle_torque_Nm"])(REF.ground.K_m)
    assert np.isfinite(float(g))


def front_of(values):
    p = REF
    for name, v in zip(FIELDS, values):
        p = tdyn.set_field(p, name, v)
    return tdyn.steady_state(p, U)[1]["front_axle_torque_Nm"]


def test_implicit_gradients_match_central_differences():
    x0 = jnp.stack([tdyn.get_field(REF, n) for n in FIELDS])
    fwd = np.asarray(jax.jacfwd(front_of)(x0))
    rev = np.asarray(jax.grad(front_of)(x0))
    np.testing.assert_allclose(fwd, rev, rtol=1e-10)
    f = jax.jit(front_of)
    for i in range(len(FIELDS)):
        h = 1e-5 * float(x0[i])
        fd = (float(f(x0.at[i].add(h))) - float(f(x0.at[i].add(-h)))) / (2 * h)
        assert fwd[i] == pytest.approx(fd, rel=1e-4), FIELDS[i]


# The rigid-tread Janosi-Hanamoto tire (ground.shear = "janosi", the previous reference's K): the
# lateral-offset laws below are its mechanism, which the brush tire of docs/model.md section 3.2.5
# removes (tests/test_paper2019.py measures the shipped file); the hard point is hard for it.
JH = dataclasses.replace(REF, ground=dataclasses.replace(REF.ground, shear="janosi", K_m=jnp.asarray(0.015)))


# A lateral CoG offset on a straight (the seed study's LaR sweep, tests/test_paper2019.py). LaR a:b =
# (t/2 - y_g):(t/2 + y_g), so the left wheels carry the share (1/2 + e) of each axle, e = y_g / t.
def at_lar(params, a, axle_diff=None):
    p = tdyn.set_field(params, "body.cog_y_m", float(params.body.track_m) * (0.5 - a / 10))
    if axle_diff is not None:
        p = dataclasses.replace(p, driveline=dataclasses.replace(p.driveline, axle_diff=axle_diff))
    return p


def stiffness_split_and_windup(out):
    """(s_f, F_f - s_f (F_f + F_r)) of a steady straight run: the front share of the total that equal
    slips would give (slip stiffness ~ W^1.5), and the front-axle torque beyond it (the wind-up part)."""
    W = np.asarray(out["wheel_load_N"])
    Wf, Wr = (W[0] + W[1]) ** 1.5, (W[2] + W[3]) ** 1.5
    s_f = Wf / (Wf + Wr)
    f, r = float(out["front_axle_torque_Nm"]), float(out["rear_axle_torque_Nm"])
    return s_f, f - s_f * (f + r)


def h_share(e):
    """h(e) = (1/2 + e)^2.5 + (1/2 - e)^2.5: how the axle's stiffness-weighted radius loss grows with e."""
    return (0.5 + e) ** 2.5 + (0.5 - e) ** 2.5


@pytest.mark.parametrize("a", [4, 6])
def test_lateral_offset_moves_the_split_through_the_stiffness_weighted_rolling_radius(a):
    """Why a lateral CoG offset moves the axle torques of locked axles. Linearised per wheel,
    T_k ~ C_k s_k with the Janosi-Hanamoto slip stiffness C_k = F_max X/(2K) ~ W_k^1.5 (F_max ~ W,
    X ~ sqrt(delta) ~ W^0.5) and the slip at carrier speed s_k ~ u - eta_r W_k/(k_z r0) (r_e = r0 -
    eta_r W/k_z, docs/model.md section 3.1-3.2). An axle of load W_i split (1/2 +- e) gives W_i^1.5 [g(e) u - b h(e) W_i]
    with g = sum (1/2 +- e)^1.5, h = sum (1/2 +- e)^2.5: the heavier wheel is both stiffer and smaller,
    so the axle rolls on a stiffness-weighted radius that falls with e, more for the heavier axle.
    With the total fixed by the resistances, F_f = s_f F + h(e) * const * W_f^1.5 W_r^1.5 (W_r - W_f) / sum:
    the wind-up part of the front-axle torque grows as h(e)/h(0) (x1.075 at LaR 4:6, x1.30 at 3:7),
    and vanishes for equal axle loads or a load-independent rolling radius (next test)."""
    base = tdyn.steady_state(at_lar(JH, 5, "locked"), U)[1]
    off = tdyn.steady_state(at_lar(JH, a, "locked"), U)[1]
    s0, wind0 = stiffness_split_and_windup(base)
    s1, wind1 = stiffness_split_and_windup(off)
    assert s1 == pytest.approx(s0, rel=1e-6)  # the offset leaves the axle loads alone
    assert wind0 > 0.3 * float(base["front_axle_torque_Nm"])
    assert wind1 / wind0 == pytest.approx(h_share(0.1) / h_share(0.0), rel=0.02)
    assert float(off["front_axle_torque_Nm"]) > float(base["front_axle_torque_Nm"])


@pytest.mark.parametrize("case", ["load-independent rolling radius", "equal axle loads"])
def test_lateral_offset_leaves_the_split_where_there_is_no_wind_up_part(case):
    """The two limits of the law above: with r_e independent of load (eta_r -> 0) the slips are equal and
    the split follows the stiffnesses, s_f, for any e; with equal axle loads (LoR 5:5) front and rear
    change alike. What is left is the total: thrust moves to the lightly loaded wheels, whose torque arm
    r_l = r0 - delta is longer (+1.6 % at LaR 4:6 for the locked reference axles at LoR 5:5)."""
    if case == "load-independent rolling radius":
        p = tdyn.set_field(JH, "tire.eta_r", 1e-3)
    else:
        p = tdyn.set_field(JH, "body.cog_x_m", 0.5 * float(JH.body.wheelbase_m))
    base = tdyn.steady_state(at_lar(p, 5, "locked"), U)[1]
    off = tdyn.steady_state(at_lar(p, 4, "locked"), U)[1]
    share = lambda o: float(o["front_axle_torque_Nm"]) / float(o["front_axle_torque_Nm"] + o["rear_axle_torque_Nm"])
    assert share(off) == pytest.approx(share(base), abs=1e-3)
    if case == "load-independent rolling radius":
        s_f, wind = stiffness_split_and_windup(base)
        assert abs(wind) < 0.02 * float(base["front_axle_torque_Nm"])


def test_lateral_offset_nospin_releases_only_the_heavy_wheel_that_locking_would_brake():
    """On a straight with the CoG 0.19 m left (LaR 4:6) the left wheels carry 60 % of each axle and
    roll on the smaller radius, so they have the lower slip at carrier speed: the higher speed demand,
    the wheels a no-spin may release (docs/model.md section 3.4; with mismatched rolling radii a NoSPIN keeps the
    smaller wheel overrunning). It releases one only where locking would brake it: the reference rear-left
    wheel (locked axles: T_RL < 0). The front-left wheel, as heavy but still driving when locked, stays
    locked, and so do the lightly loaded right wheels."""
    p = at_lar(JH, 4)
    _, o = tdyn.steady_state(p, U)
    _, o_locked = tdyn.steady_state(at_lar(JH, 4, "locked"), U)
    W, r_e = np.asarray(o["wheel_load_N"]), np.asarray(o["rolling_radius_m"])
    lam, T, T_locked = np.asarray(o["wheel_lock"]), np.asarray(o["wheel_torque_Nm"]), np.asarray(o_locked["wheel_torque_Nm"])
    assert W[0] > W[1] and W[2] > W[3] and r_e[0] < r_e[1] and r_e[2] < r_e[3]
    assert T_locked[2] < 0 < min(T_locked[0], T_locked[1], T_locked[3])
    assert lam[2] < 1e-3 and abs(T[2]) < 1.0
    assert min(lam[0], lam[1], lam[3]) > 0.999 and min(T[0], T[1], T[3]) > 100.0
    # A heavily loaded wheel that still drives when locked is not released (eta_r 0.23, K 0.0235 m).
    pc = tdyn.set_field(tdyn.set_field(p, "tire.eta_r", 0.23), "ground.K_m", 0.0235)
    _, o = tdyn.steady_state(pc, U)
    assert np.all(np.asarray(o["wheel_torque_Nm"]) > 100.0) and np.all(np.asarray(o["wheel_lock"]) > 0.99)


# A point from the class ranges (docs/model.md section 9) where damped Newton from the kinematic guess stalls: the CoG
# near the front axle winds the front up against the rear, and the front-right no-spin releases on the way.
HARD = {"body.mass_kg": 15039.33751160286, "body.wheelbase_m": 2.9113251906884168, "body.track_m": 2.056769480783746,
        "body.cog_x_m": 0.7091842865778906, "body.cog_y_m": -0.012007245715300707, "body.cog_h_m": 1.2070916745367457,
        "tire.p_i_Pa": 383076.8074742449, "tire.p_c_Pa": 45275.48362941602, "tire.k_z_N_per_m": 663717.1519452999,
        "tire.eta_r": 0.9322591680894128, "tire.c_X": 0.9533835160449089, "ground.f_r": 0.026277912025572246,
        "ground.c_Pa": 2380.834816084978, "ground.phi_deg": 38.71348213120776, "ground.K_m": 0.0054251284139764395}


def test_steady_state_is_where_a_long_rollout_settles_where_newton_alone_stalls():
    p = JH
    for name, value in HARD.items():
        p = tdyn.set_field(p, name, value)
    _, out = tdyn.steady_state(p, scenario.constant(4.0))
    assert float(out["steady_residual"]) < 1e-9
    u = scenario.straight(20.0, float(p.sim.dt_s), 4.0, ramp_s=2.0)
    _, log = tdyn.rollout(p, tdyn.initial_state(p, jax.tree.map(lambda a: a[0], u)), u)
    for k in ("front_axle_torque_Nm", "rear_axle_torque_Nm", "yaw_rate_rad_s", "wheel_lock"):
        np.testing.assert_allclose(np.asarray(out[k]), np.asarray(log[k][-1]), rtol=1e-6, atol=1e-6, err_msg=k)
    assert float(out["front_axle_torque_Nm"]) < 0 < float(out["rear_axle_torque_Nm"])


def test_pseudo_transient_continuation_finds_the_root_newton_finds_on_the_reference():
    """Both solvers of tdyn.steady reach the same root where Newton converges (the reference)."""
    state, _ = tdyn.steady_state(REF, U)
    f, z0, _, _ = steady.problem(REF, U)
    z, size = jax.jit(lambda z0: steady.solve(f, z0, newton_iterations=0))(z0)
    assert float(size) < 1e-9
    exact = np.linalg.solve(np.asarray(jax.jacfwd(f)(z)), -np.asarray(f(z)))  # the exact Newton correction at z
    assert np.max(np.abs(exact) / np.maximum(np.abs(np.asarray(z)), 1.0)) < 1e-9
    np.testing.assert_allclose(np.asarray(z), np.asarray(ravel_pytree(state.dyn)[0]), rtol=1e-8, atol=1e-10)


# The no-spin's demand decision against a sharp rule (docs/model.md section 3.4). Straight runs whose rear
# axle is dragged (the rigid-tread tire JH with the CoG at 0.6 L and 0.7 L: locking would brake both
# rear wheels; the shipped brush tire drags no axle on a straight inside the class ranges), where a lateral offset
# y_g makes the rear wheels' slips at carrier speed differ by about 5e-5 per mm (9e-4 at the reference's
# 19 mm, the size of the former width 1e-3), and an FWS circle, whose front axle is dragged, with the CoG
# 0.3 m left (slips differing by ~0.14). Sharp: the same steady state with the width 1e-9.
SHARP_DEMAND_WIDTH = 1e-9
DEMAND_CASES = {
    "straight, CoG 0.6 L, 19 mm left": (JH, 0.6, 0.019, (0.0, 0.0, 0.0, 0.0)),
    "straight, CoG 0.7 L, 5 mm left": (JH, 0.7, 0.005, (0.0, 0.0, 0.0, 0.0)),
    "FWS 8.8 m, reference CoG x, 0.3 m left": (
        REF, None, 0.3, tuple(steering.ackermann("fws", 8.8, float(REF.body.wheelbase_m), float(REF.body.track_m)).tolist())),
}


def axle_torques_and_locks(params, inputs, width):
    _, out = tdyn.steady_state(tdyn.set_field(params, "driveline.demand_slip_width", width), inputs)
    assert float(out["steady_converged"]) == 1.0
    return np.array([float(out["front_axle_torque_Nm"]), float(out["rear_axle_torque_Nm"])]), np.asarray(out["wheel_lock"])


@pytest.mark.parametrize("case", list(DEMAND_CASES))
def test_nospin_demand_width_keeps_the_axle_torques_within_1_percent_of_a_sharp_rule(case):
    """With the default `driveline.demand_slip_width` both axle torques are within 1 % of the sharp
    rule's (measured: under 0.01 %), where the former width 1e-3 half-released both wheels of the
    dragged rear axle (front +2.2 % and rear +23 % at 19 mm, +2.6 % and +9.6 % at 5 mm). The sharp
    root is discrete: each wheel locked or released."""
    base, x_ratio, y_g, steer = DEMAND_CASES[case]
    p = tdyn.set_field(base, "body.cog_y_m", y_g)
    if x_ratio is not None:
        p = tdyn.set_field(p, "body.cog_x_m", x_ratio * float(REF.body.wheelbase_m))
    u = scenario.constant(carrier_speed_rad_s=3.0, steer_rad=steer)
    sharp, lam = axle_torques_and_locks(p, u, SHARP_DEMAND_WIDTH)
    assert np.all(np.minimum(lam, 1.0 - lam) < 1e-3), lam
    assert np.any(lam < 1e-3) and np.any(sharp < 0)  # a wheel released and an axle dragged
    smooth, _ = axle_torques_and_locks(p, u, float(REF.driveline.demand_slip_width))
    np.testing.assert_array_less(np.abs(smooth / sharp - 1.0), 0.01)
