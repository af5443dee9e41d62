"""Design sweeps (tdyn/sweep.py, `tdyn sweep`): grid parsing and refusals, steady circles and their
sensitivities against finite differences of the sweep itself, straight rollouts with their lateral
deviation, the same table bit for bit on one and two devices, and other chunk sizes to rounding.

Few compiles: the one-device and two-device runs (straight rollouts, cheap to compile) are subprocesses
started first and collected last, so they compile while the in-process sweeps run.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import VEHICLE
from test_cli import assert_refused, run_cli

import tdyn
from tdyn import simulate, sweep
from tdyn.params import ParamError

SPEED = tdyn.load_vehicle(VEHICLE, [("driveline.drive", "speed")])
# Steady circles over CoG x steering mode x radius, with sensitivities: 3 x 2 x 3 = 18 points, each
# numeric axis a centre value and its neighbours at +-h, so the table holds its own finite differences.
X, H_X, R, H_R = 1.4, 1e-4, 4.7, 1e-4
TURNS = ["--steady", "--drive", "speed", "--grad", "--grid", f"body.cog_x_m={X - H_X},{X},{X + H_X}",
         "--grid", "steer.mode=fws,4ws", "--grid", f"steer.radius_m={R - H_R},{R},{R + H_R}"]
# Straight rollouts from rest with sensitivities, 3 x 4 = 12 points: the drift over 15 m.
DRIFT = ["--drive", "speed", "--grad", "--duration-s", "12", "--distance-m", "15",
         "--grid", "body.cog_y_m=-0.3,0.0,0.3", "--grid", "body.cog_x_m=1.3,1.4,1.5,1.6"]
# (devices, chunk per device): one device in chunks of 8 (the second padded), two devices in one chunk of
# 16 (8 each, padded); in this process one chunk of 16 on one device.
SUBPROCESS_RUNS = ((1, 8), (2, 8))


def read_table(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def numbers(table, key):
    return table[key].astype(float)


@pytest.fixture(scope="module")
def device_runs(tmp_path_factory):
    """The DRIFT sweep through `python -m tdyn` on one and on two host devices, started at once (they
    compile while the in-process tests run)."""
    base = tmp_path_factory.mktemp("devices")
    procs = {}
    for n, chunk in SUBPROCESS_RUNS:
        env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={n}"}
        procs[n] = subprocess.Popen([sys.executable, "-m", "tdyn", "sweep", str(VEHICLE), *DRIFT, "--chunk", str(chunk),
                                     "--out", str(base / f"d{n}")], env=env, cwd=base, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
    yield procs, base
    for p in procs.values():
        if p.poll() is None:
            p.kill()


def collect(device_runs):
    procs, base = device_runs
    out = {}
    for n, p in procs.items():
        stdout, stderr = p.communicate(timeout=900)
        assert p.returncode == 0, stderr
        out[n] = (base / f"d{n}", stdout, stderr)
    return out


# --- grids and refusals (no compile) -----------------------------------------------------------------


def test_parse_range_list_and_choices():
    assert sweep.parse_grid("body.cog_x_m=1.0:2.0:3").values == (1.0, 1.5, 2.0)
    assert sweep.parse_grid("steer.radius_m=4.7,6.6,8.8").values == (4.7, 6.6, 8.8)
    assert sweep.parse_grid("steer.mode=fws,4ws").values == ("fws", "4ws")
    assert sweep.parse_grid("driveline.axle_diff=nospin,locked").values == ("nospin", "locked")
    assert sweep.parse_grid("ground.K_m=0.02").values == (0.02,)
    grid = sweep.points([sweep.parse_grid("body.cog_x_m=1,2"), sweep.parse_grid("steer.mode=fws,4ws")])
    assert grid["body.cog_x_m"].tolist() == [1.0, 1.0, 2.0, 2.0]  # the first axis varies slowest
    assert grid["steer.mode"].tolist() == ["fws", "4ws", "fws", "4ws"]


@pytest.mark.parametrize("args, texts", [
    (["--grid", "body.cog_x_m=0:2:3"], ["body.cog_x_m=0", "(0, 10) m"]),
    (["--grid", "body.cog_x_m=1.0:3.0:3"], ["body.cog_x_m = 3", "outside the wheelbase (0, 2.8) m"]),
    (["--grid", "body.wheelbase_m=2.5,3.0", "--grid", "body.cog_x_m=2.6"], ["body.wheelbase_m=2.5", "outside the wheelbase"]),
    (["--grid", "tire.k_z_N_per_m=-1,1e6"], ["tire.k_z_N_per_m=-1", "(10000, 1e+08] N/m"]),
    (["--grid", "body.cogx_m=1"], ["unknown field", "cog_x_m"]),
    (["--grid", "steer.mode=6ws", "--grid", "steer.radius_m=6.6"], ["steer.mode=6ws", "fws, 4ws"]),
    (["--grid", "steer.curve=1"], ["unknown scenario field", "steer.radius_m"]),
    (["--grid", "body.cog_x_m=1:2"], ["start:stop:n"]),
    (["--grid", "body.cog_x_m=1:2:0"], ["n = 0"]),
    (["--grid", "body.cog_x_m=a,b"], ["numbers", "(0, 10) m"]),
    (["--grid", "body.cog_x_m"], ["FIELD=start:stop:n"]),
    (["--grid", "body.cog_x_m=1,2", "--grid", "body.cog_x_m=1.5"], ["given twice"]),
    (["--protocol", "fws", "--grid", "steer.radius_m=1.5"], ["steer.radius_m=1.5", "too tight", "1.9"]),
    (["--grid", "steer.radius_m=6.6"], ["--grid steer.radius_m", "protocol fws|4ws"]),
    (["--protocol", "4ws", "--grid", "body.cog_x_m=1.2"], ["steer.radius_m"]),
    (["--protocol", "fws", "--grid", "steer.mode=fws,4ws", "--grid", "steer.radius_m=6.6"], ["both set"]),
    (["--grid", "sim.dt_s=0.002,0.004"], ["--grid sim.dt_s", "set sim.dt_s in the vehicle"]),
    (["--protocol", "fws", "--grid", "steer.radius_m=6.6", "--grid", "scenario.grade_pct=5"], ["steering cycle"]),
    (["--grid", "hydraulics.motor_shift_down_Pa=5e6,1.2e7"], ["motor_shift_down_Pa = 1.2e+07", "chatters"]),
    (["--grid", "scenario.pedal=1.5"], ["scenario.pedal=1.5", "[0, 1]"]),
    (["--steady", "--grid", "body.cog_x_m=1.2", "--outputs", "torque"], ["--outputs torque", "front_axle_torque_Nm"]),
    (["--grid", "body.cog_x_m=1.2", "--distance-m", "10", "--protocol", "fws", "--grid", "steer.radius_m=6"],
     ["--distance-m"]),
    (["--steady", "--drive", "torque", "--grid", "body.cog_x_m=1.2"], ["fixes the speed"]),
])
def test_bad_grid_exits_2_with_one_line_and_writes_nothing(args, texts, tmp_path):
    out = tmp_path / "out"
    rc, stdout, stderr = run_cli(["sweep", str(VEHICLE), *args, "--out", str(out)])
    line = assert_refused(rc, stdout, stderr, out)
    for t in texts:
        assert t in line, line


def test_library_refuses_with_param_error():
    with pytest.raises(ParamError, match="outside the valid range"):
        sweep.axis("ground.phi_deg", [30.0, 61.0])
    with pytest.raises(ParamError, match="grad needs a numeric"):
        sweep.run(SPEED, [sweep.axis("driveline.axle_diff", ["nospin"])], grad=True)


# --- steady circles: physics and sensitivities -----------------------------------------------------


@pytest.fixture(scope="module")
def turns_in_process(device_runs, tmp_path_factory):
    """The TURNS sweep in this process (one device) in chunks of 16 (--chunk 10 rounded up): 16 + 2 padded."""
    out = tmp_path_factory.mktemp("turns") / "chunk16"
    rc, stdout, stderr = run_cli(["sweep", str(VEHICLE), *TURNS, "--chunk", "10", "--out", str(out)])
    assert rc == 0, stderr
    return out, stdout, stderr


def test_turn_table_physics_and_files(turns_in_process):
    out, stdout, stderr = turns_in_process
    t = read_table(out / "table.csv")
    assert len(t["point"]) == 18
    assert list(t)[:4] == ["point", "body.cog_x_m", "steer.mode", "steer.radius_m"]
    assert np.all(numbers(t, "steady_residual") < 1e-9)
    front, rear = numbers(t, "front_axle_torque_Nm"), numbers(t, "rear_axle_torque_Nm")
    np.testing.assert_allclose(numbers(t, "front_share"), front / (front + rear))
    assert np.all(front[t["steer.mode"] == "fws"] < 0)  # docs/model.md section 1: in FWS circles the front axle is dragged
    assert np.all(front[t["steer.mode"] == "4ws"] > 0) and np.all(rear[t["steer.mode"] == "4ws"] > 0)
    for f in ("front_axle_torque_Nm", "rear_axle_torque_Nm", "front_share", "windup_power_W"):
        assert (out / f"{f}.png").stat().st_size > 10_000
    assert "18 design points" in stdout and "points/s" in stdout and "moves most with" in stdout
    assert "18/18" in stderr and "sweeping 18 design points" in stderr


def test_grad_columns_match_finite_differences_of_the_sweep(turns_in_process):
    """d(output)/d(field) at the centre of each mode's 3 x 3 block against central differences of the
    same table (implicit-function derivatives through the steady state)."""
    out = turns_in_process[0]
    t = read_table(out / "table.csv")
    x, r = numbers(t, "body.cog_x_m"), numbers(t, "steer.radius_m")
    for mode in ("fws", "4ws"):
        at = lambda dx, dr: np.flatnonzero((t["steer.mode"] == mode) & (x == X + dx) & (r == R + dr))[0]
        for output in ("front_axle_torque_Nm", "rear_axle_torque_Nm", "front_share", "windup_power_W",
                       "yaw_rate_rad_s"):
            y = numbers(t, output)
            for field, i_plus, i_minus, h in (("body.cog_x_m", at(H_X, 0), at(-H_X, 0), H_X),
                                              ("steer.radius_m", at(0, H_R), at(0, -H_R), H_R)):
                fd = (y[i_plus] - y[i_minus]) / (2 * h)
                d = numbers(t, sweep.grad_column(output, field))[at(0, 0)]
                assert d == pytest.approx(fd, rel=1e-4, abs=1e-7 * max(1.0, abs(y[at(0, 0)])) / h), (mode, output, field)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sensitivity"]["front_share"][0]["field"] in ("body.cog_x_m", "steer.radius_m")


# --- straight rollouts: drift, and one table whatever the devices and chunks ---------------------------


@pytest.fixture(scope="module")
def drift_in_process(device_runs, tmp_path_factory):
    """The DRIFT sweep in this process (one device) in chunks of 16 (--chunk 10 rounded up)."""
    out = tmp_path_factory.mktemp("drift") / "chunk16"
    rc, stdout, stderr = run_cli(["sweep", str(VEHICLE), *DRIFT, "--chunk", "10", "--out", str(out)])
    assert rc == 0, stderr
    return out


def test_one_and_two_devices_give_the_same_table_and_chunks_agree(device_runs, drift_in_process):
    runs = collect(device_runs)
    summary = {n: json.loads((runs[n][0] / "summary.json").read_text()) for n in runs}
    assert (summary[1]["devices"], summary[1]["chunk"]) == (1, 8)
    assert (summary[2]["devices"], summary[2]["chunk"]) == (2, 16) and "2 cpu device(s)" in runs[2][2]
    assert (runs[1][0] / "table.csv").read_bytes() == (runs[2][0] / "table.csv").read_bytes()
    assert json.loads((drift_in_process / "summary.json").read_text())["chunk"] == 16
    other, one = read_table(drift_in_process / "table.csv"), read_table(runs[1][0] / "table.csv")
    assert list(other) == list(one) and "d(lateral_deviation_m)/d(body.cog_y_m)" in one
    for k in list(one)[3:]:  # to rounding, on the scale of each column (wind-up power is a difference of powers)
        scale = np.max(np.abs(numbers(one, k)))
        np.testing.assert_allclose(numbers(other, k), numbers(one, k), rtol=1e-12, atol=1e-10 * scale, err_msg=k)


def test_straight_rollout_sweep_drifts_with_lateral_cog(drift_in_process):
    """docs/model.md section 1: zero drift at LaR 5:5, growing with the offset and changing side with it; the end of the
    sweep's rollout is the end of a plain rollout of the same point."""
    t = read_table(drift_in_process / "table.csv")
    rows = np.flatnonzero(numbers(t, "body.cog_x_m") == 1.5)
    dev, path = numbers(t, "lateral_deviation_m")[rows], numbers(t, "path_m")[rows]
    assert np.all(path > 15.0)
    assert abs(dev[1]) < 0.02 * max(abs(dev[0]), abs(dev[2]))
    assert np.sign(dev[0]) == -np.sign(dev[2]) and abs(dev[0]) > 0.01
    assert np.sign(numbers(t, "d(lateral_deviation_m)/d(body.cog_y_m)")[rows[1]]) == np.sign(dev[2] - dev[0])
    u = tdyn.scenario.straight(12.0, float(SPEED.sim.dt_s), 3.0, pedal=0.4)
    p = tdyn.set_field(tdyn.set_field(SPEED, "body.cog_y_m", 0.3), "body.cog_x_m", 1.5)
    _, out = tdyn.rollout(p, tdyn.initial_state(p, jax_first(u)), u)
    assert numbers(t, "front_axle_torque_Nm")[rows[2]] == pytest.approx(float(out["front_axle_torque_Nm"][-1]), rel=1e-9)
    assert dev[2] == pytest.approx(float(simulate.path_deviation(np.asarray(out["ref_x_m"]), np.asarray(out["ref_y_m"]),
                                                                 15.0)[0]), rel=1e-6)


def jax_first(u):
    import jax

    return jax.tree.map(lambda a: a[0], u)


def test_sweep_figure_draws_each_point_in_its_cell(tmp_path, monkeypatch):
    """The heatmap and line figures put every point's value at its own grid position, from a table in
    shuffled order, with a third axis (one panel per value) and a point repeated (the first one drawn)."""
    from tdyn import plots
    from tdyn.sweep.grid import Axis

    xs, ys, modes = (0.5, 1.0, 2.0), tuple(np.linspace(10.0, 20.0, 9)), ("fws", "4ws")
    pts = [(x, y, m) for x in xs for y in ys for m in modes]
    order = np.random.default_rng(3).permutation(len(pts))
    table = [pts[k] for k in order] + [(xs[0], ys[0], "fws")]
    value = lambda x, y, m: 100.0 * x + y + (0.5 if m == "4ws" else 0.0)
    columns = {"a": np.array([p[0] for p in table]), "b": np.array([p[1] for p in table]),
               "steer.mode": np.array([p[2] for p in table], dtype=object),
               "out": np.array([value(*p) for p in table[:-1]] + [-1.0])}
    heat_axes = [Axis("a", xs), Axis("b", ys), Axis("steer.mode", modes)]
    line_axes = [Axis("b", ys), Axis("a", xs), Axis("steer.mode", modes)]
    drawn = {}
    monkeypatch.setattr(plots, "save", lambda fig, path: drawn.__setitem__(str(path), fig))
    plots.sweep_figure(tmp_path / "heat.png", heat_axes, columns, "out")
    plots.sweep_figure(tmp_path / "lines.png", line_axes, columns, "out")
    for panel, m in zip(drawn[str(tmp_path / "heat.png")].axes, modes):
        grid = np.asarray(panel.collections[0].get_array()).reshape(len(ys), len(xs))
        np.testing.assert_array_equal(grid, [[value(x, y, m) for x in xs] for y in ys])
    for panel, m in zip(drawn[str(tmp_path / "lines.png")].axes, modes):
        lines = [ln for ln in panel.get_lines() if ln.get_label() in {f"a = {x:g}" for x in xs}]
        for ln, x in zip(lines, xs):
            np.testing.assert_array_equal(ln.get_ydata(), [value(x, y, m) for y in ys])
        assert len(lines) == len(xs)
