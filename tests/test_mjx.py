"""The 3D backend (tdyn.mjx, docs/model.md section 3.9) against the planar model and physics, and its derivatives.

One compiled function serves every test: a vmapped forward-mode (jvp) 5 s rollout of a batch of
scenarios, each entry with its own parameter vector x = (cog_x, K, k_z), inputs, terrain and
tangent. The planar references are steady states (tdyn.steady_state) of the same vehicle.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tdyn
from conftest import VEHICLE, reference_vehicle
from tdyn import loads, scenario, steering
from tdyn import mjx as tmjx
from tdyn.mjx import dynamics, model

REF = reference_vehicle()
FIELDS = ("body.cog_x_m", "ground.K_m", "tire.k_z_N_per_m")
X0 = np.array([float(tdyn.get_field(REF, n)) for n in FIELDS])
DT = float(REF.sim.dt_s)
DURATION_S = 5.0
SPEED = 3.0  # carrier speed command [rad/s], about 1.6 m/s
GRADE = math.atan(0.10)
STEER = np.asarray(steering.angles("fws", 8.8, float(REF.body.wheelbase_m), float(REF.body.track_m)))
FD_STEP = 1e-4  # relative


def inputs(speed=SPEED, grade=0.0, steer=0.0):
    """Speed ramped in over 1 s; steer (a multiple of the 8.8 m FWS angles) ramped in over 1-2.5 s."""
    t = scenario.times(DURATION_S, DT)
    steer_rad = scenario.ramp(t, 1.0, 1.5)[:, None] * (steer * STEER)[None, :]
    return scenario._inputs(t.size, steer_rad=steer_rad, carrier_speed_rad_s=speed * scenario.ramp(t, 0.0, 1.0),
                            grade_rad=grade)


def road(amplitude_m):
    """The test road of terrain.uneven with its amplitude scaled (0: flat, same shapes)."""
    r = tmjx.terrain.uneven()
    return tmjx.terrain.Terrain(r.amplitude_m * (amplitude_m / 0.02), r.k_x_rad_per_m, r.k_y_rad_per_m, r.phase_rad)


def unit(i):
    return np.eye(3)[i]


DERIVATIVE = {"body.cog_x_m": "flat d/dcog_x", "ground.K_m": "flat d/dK", "tire.k_z_N_per_m": "flat d/dk_z"}
# label: (x, tangent, inputs, terrain). Tangents of the flat run give d(front)/dx; FD entries perturb x.
ENTRIES = {
    "flat d/dcog_x": (X0, unit(0), inputs(), road(0.0)),
    "flat d/dK": (X0, unit(1), inputs(), road(0.0)),
    "flat d/dk_z": (X0, unit(2), inputs(), road(0.0)),
    "grade": (X0, 0 * X0, inputs(grade=GRADE), road(0.0)),
    "grade, stiff tires": (X0 * [1, 1, 20], 0 * X0, inputs(grade=GRADE), road(0.0)),
    "fws 8.8 m": (X0, 0 * X0, inputs(steer=1.0), road(0.0)),
    "uneven": (X0, 0 * X0, inputs(), road(0.02)),
    "standstill": (X0, X0, inputs(speed=0.0), road(0.0)),
    **{f"fd {s:+d} {FIELDS[i]}": (X0 * (1 + s * FD_STEP * unit(i)), 0 * X0, inputs(), road(0.0))
       for i in range(3) for s in (1, -1)},
}
CHANNELS = ("front_axle_torque_Nm", "rear_axle_torque_Nm", "vehicle_speed_mps", "yaw_rate_rad_s", "wheel_load_N")


def with_x(x):
    p = REF
    for name, v in zip(FIELDS, x):
        p = tdyn.set_field(p, name, v)
    return p


def entry(x, tangent, u, terrain):
    def f(x):
        _, out = tmjx.rollout(with_x(x), u, terrain, substeps=dynamics.default_substeps(DT))
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(v)) for v in out.values()]))
        return out["front_axle_torque_Nm"][-1], ({k: out[k] for k in CHANNELS}, finite)

    front, d_front, (out, finite) = jax.jvp(f, (x,), (tangent,), has_aux=True)
    return front, d_front, out, finite


@pytest.fixture(scope="module")
def batch():
    stack = lambda *a: jnp.stack([jnp.asarray(v) for v in a])
    args = [jax.tree.map(stack, *[e[j] for e in ENTRIES.values()]) for j in range(4)]
    front, d_front, out, finite = jax.jit(jax.vmap(entry))(*args)
    return {label: {"front": float(front[i]), "d_front": float(d_front[i]), "finite": bool(finite[i]),
                    **{k: np.asarray(v[i]) for k, v in out.items()}}
            for i, label in enumerate(ENTRIES)}


@pytest.fixture(scope="module")
def planar():
    cases = {"flat": scenario.constant(SPEED), "grade": scenario.constant(SPEED, grade_rad=GRADE),
             "fws 8.8 m": scenario.constant(SPEED, steer_rad=STEER)}
    return {k: {c: np.asarray(v) for c, v in tdyn.steady_state(REF, u)[1].items()} for k, u in cases.items()}


def end(run, key, window=50):
    return float(np.mean(run[key][-window:], axis=0)) if run[key].ndim == 1 else np.mean(run[key][-window:], axis=0)


def test_every_run_is_finite(batch):
    assert all(run["finite"] for run in batch.values()), [k for k, r in batch.items() if not r["finite"]]


@pytest.mark.parametrize("key", ["front_axle_torque_Nm", "rear_axle_torque_Nm", "vehicle_speed_mps"])
def test_flat_straight_steady_state_matches_the_planar_model(batch, planar, key):
    assert end(batch["flat d/dK"], key) == pytest.approx(float(planar["flat"][key]), rel=0.02)


@pytest.mark.parametrize("key", ["front_axle_torque_Nm", "rear_axle_torque_Nm", "yaw_rate_rad_s"])
def test_fws_circle_matches_the_planar_model(batch, planar, key):
    """FWS at 8.8 m: the front axle is dragged (negative torque) in both models."""
    assert end(batch["fws 8.8 m"], key) == pytest.approx(float(planar["fws 8.8 m"][key]), rel=0.05)


def rear_transfer(run):
    """Load moved to the rear axle by the grade [N]: its rear-axle load minus cos(grade) times the
    static level one (which the model carries exactly when standing level, see model.body_values)."""
    mp = loads.mass_properties(REF.body)
    level = float(np.sum(loads.wheel_loads(REF.body, mp, 0.0, 0.0, 0.0)[2:]))
    return float(np.sum(end(run, "wheel_load_N")[2:])) - math.cos(GRADE) * level


def test_grade_moves_load_to_the_rear_axle_by_m_g_sin_h_over_L(batch):
    """Rigid tires: m g sin(grade) h / L (docs/model.md section 3.3). Compliant tires let the chassis pitch nose-up
    by dW/(k_z L) per unit transfer, and the CoG, h - r_l above the wheel centres, leans back with
    it: the transfer grows by 1 / (1 - m g (h - r_l) / (k_z L^2)), about 2 % for the reference tire."""
    mp = loads.mass_properties(REF.body)
    L, k_z = float(REF.body.wheelbase_m), float(REF.tire.k_z_N_per_m)
    rigid = float(mp.m) * loads.G * math.sin(GRADE) * float(mp.h) / L
    assert rear_transfer(batch["grade, stiff tires"]) == pytest.approx(rigid, rel=0.02)
    r_l = float(REF.tire.r0_m) - float(np.mean(end(batch["flat d/dK"], "wheel_load_N"))) / k_z
    pitch = 1.0 / (1.0 - float(mp.m) * loads.G * (float(mp.h) - r_l) / (k_z * L * L))
    assert rear_transfer(batch["grade"]) == pytest.approx(rigid * pitch, rel=0.01)


@pytest.mark.parametrize("key", ["front_axle_torque_Nm", "rear_axle_torque_Nm"])
def test_grade_torque_split_follows_the_planar_model(batch, planar, key):
    assert end(batch["grade"], key) == pytest.approx(float(planar["grade"][key]), rel=0.02)


def test_uneven_ground_makes_the_front_axle_torque_fluctuate(batch):
    """The seed study attributes the measured torque fluctuation to road disturbance: on the 2 cm
    test road the wheel loads, rolling radii and so the torque split vary with the road."""
    last = slice(-1000, None)  # the last 2 s, at steady speed
    uneven = batch["uneven"]["front_axle_torque_Nm"][last]
    flat = batch["flat d/dK"]["front_axle_torque_Nm"][last]
    assert np.std(uneven) > 10.0 * np.std(flat)
    assert np.std(uneven) > 0.1 * abs(np.mean(flat))
    assert np.mean(batch["uneven"]["vehicle_speed_mps"][last]) == pytest.approx(end(batch["flat d/dK"], "vehicle_speed_mps"), rel=0.02)


def test_standstill_stays_at_rest_with_finite_derivatives(batch):
    run = batch["standstill"]
    assert np.max(np.abs(run["vehicle_speed_mps"])) < 1e-3
    assert np.isfinite(run["d_front"])


@pytest.mark.parametrize("i", range(3), ids=FIELDS)
def test_forward_mode_derivative_matches_central_differences(batch, i):
    """d(front-axle torque at 5 s)/d(cog_x, K, k_z) through the 3D rollout, jvp vs central differences."""
    h = FD_STEP * X0[i]
    fd = (batch[f"fd +1 {FIELDS[i]}"]["front"] - batch[f"fd -1 {FIELDS[i]}"]["front"]) / (2 * h)
    assert batch[DERIVATIVE[FIELDS[i]]]["d_front"] == pytest.approx(fd, rel=1e-3)


def test_moving_the_added_mass_moves_the_model_cog():
    """The 600 kg block is its own welded body: its position is a traced model value."""
    p = REF
    block = dict(added_mass_kg=jnp.asarray([600.0]), added_x_m=jnp.asarray([2.6]), added_y_m=jnp.asarray([0.0]),
                 added_h_m=jnp.asarray([1.2]))
    p = tdyn.set_field(p, "body.added_mass_kg", block["added_mass_kg"])
    for k in ("added_x_m", "added_y_m", "added_h_m"):
        p = tdyn.set_field(p, f"body.{k}", block[k])
    m, mx, layout = model.base(1)

    def cog_x(x_block):
        q = model.parametrise(mx, layout, tdyn.set_field(p, "body.added_x_m", jnp.stack([x_block])), 1e-3)
        # At qpos0 every body frame is a translation of its parent's: add body_pos down the tree.
        pos = [jnp.zeros(3)]
        for b in range(1, m.nbody):
            pos.append(pos[m.body_parentid[b]] + q.body_pos[b])
        com = jnp.stack(pos) + q.body_ipos
        return -jnp.sum(q.body_mass * com[:, 0]) / jnp.sum(q.body_mass)

    mp = loads.mass_properties(p.body)
    x, dx = jax.jit(jax.value_and_grad(cog_x))(2.6)
    assert float(x) == pytest.approx(float(mp.x_g), rel=1e-9)
    assert float(dx) == pytest.approx(600.0 / float(mp.m), rel=1e-9)


@pytest.mark.parametrize("extra, message", [
    (["--backend", "mjx", "--steady"], "--steady solves the planar model"),
    (["--backend", "mjx", "--drive", "hydrostatic", "--protocol", "heavy-load"], "starts from rest"),
    (["--road-amplitude-m", "0.02"], "needs the 3D model"),
])
def test_cli_refuses_what_the_backend_cannot_do(tmp_path, extra, message):
    from test_cli import run_cli

    rc, _, err = run_cli(["simulate", str(VEHICLE), *extra, "--out", str(tmp_path / "out")])
    assert rc == 2 and message in err
    assert not (tmp_path / "out").exists()


def test_sweep_on_the_mjx_backend_is_the_3d_rollout_of_each_point():
    """tdyn.sweep on the MJX backend: each point's outputs are the 3D rollout's at the end of the run."""
    from tdyn import sweep

    duration = 0.2
    axes = [sweep.axis("body.cog_x_m", [1.2, 1.6])]
    res = sweep.run(REF, axes, steady=False, duration_s=duration, devices=jax.devices()[:1], backend=tdyn.backend.MJX(),
                    outputs=("front_axle_torque_Nm", "rear_axle_torque_Nm", "pitch_rad", "path_m"))
    u = scenario.straight(duration, DT, 3.0, pedal=0.4, motor_large=1.0)
    for i, x in enumerate((1.2, 1.6)):
        _, out = tmjx.rollout(tdyn.set_field(REF, "body.cog_x_m", x), u)
        for k in ("front_axle_torque_Nm", "rear_axle_torque_Nm", "pitch_rad"):
            assert res.columns[k][i] == pytest.approx(float(out[k][-1]), rel=1e-9, abs=1e-12), k
    assert res.columns["front_axle_torque_Nm"][0] != res.columns["front_axle_torque_Nm"][1]
    with pytest.raises(tdyn.ParamError, match="steady solves the planar model"):
        sweep.run(REF, axes, steady=True, backend=tdyn.backend.MJX())
