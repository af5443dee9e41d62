"""The `tdyn` command (docs/model.md section 7, 8; tdyn/cli.py): refusals, steady state, a short rollout, overrides.

The CLI runs in-process through tdyn.cli.main (one compile per shape, shared by the module-scoped
fixtures), and once as `python -m tdyn` to check the entry point.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import BAD_VEHICLES, ROOT, VEHICLE

from tdyn import cli

WHEELS = ("FL", "FR", "RL", "RR")
G = 9.81


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """tdyn.cli.main in-process; returns (status, stdout, stderr). Usable from module-scoped fixtures."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main(argv)
        except SystemExit as exc:  # argparse: --help (0) and usage errors (2)
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def simulate(vehicle, out: Path, *extra: str) -> dict:
    rc, stdout, stderr = run_cli(["simulate", str(vehicle), *extra, "--out", str(out)])
    assert rc == 0, stderr
    return {"out": out, "stdout": stdout, "stderr": stderr,
            "summary": json.loads((out / "summary.json").read_text())}


@pytest.fixture(scope="module")
def steady_default(tmp_path_factory):
    return simulate(VEHICLE, tmp_path_factory.mktemp("steady") / "default", "--steady", "--drive", "speed")


@pytest.fixture(scope="module")
def steady_front_cog(tmp_path_factory):
    return simulate(VEHICLE, tmp_path_factory.mktemp("steady") / "lor37", "--steady", "--drive", "speed",
                    "--set", "body.cog_x_m=0.84")


@pytest.fixture(scope="module")
def rollout_3s(tmp_path_factory):
    return simulate(VEHICLE, tmp_path_factory.mktemp("rollout") / "run", "--duration-s", "3", "--drive", "speed")


# --- refusals: exit 2, one line on stderr, nothing written ------------------------------------------


def assert_refused(rc: int, stdout: str, stderr: str, out: Path) -> str:
    assert rc == 2
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("tdyn: error:")
    assert stdout == ""
    assert not out.exists()
    return lines[0]


@pytest.mark.parametrize("path", sorted(BAD_VEHICLES.glob("*.toml")), ids=lambda p: p.stem)
def test_bad_vehicle_file_exits_2_with_one_line_and_writes_nothing(path, tmp_path):
    out = tmp_path / "out"
    rc, stdout, stderr = run_cli(["simulate", str(path), "--out", str(out)])
    line = assert_refused(rc, stdout, stderr, out)
    assert str(path) in line


def test_bad_vehicle_files_exist():
    assert len(list(BAD_VEHICLES.glob("*.toml"))) >= 18


def test_missing_vehicle_file_exits_2(tmp_path):
    out = tmp_path / "out"
    line = assert_refused(*run_cli(["simulate", str(tmp_path / "nope.toml"), "--out", str(out)]), out)
    assert "nope.toml" in line and "no such file" in line


@pytest.mark.parametrize("extra, texts", [
    (["--direct-start", "--idle-s", "3"], ["--direct-start", "--idle-s", "--ramp-s"]),
    (["--duration-s", "5"], ["--duration-s", "idle phase (10 s"]),
], ids=["direct-start-with-idle", "ends-while-idling"])
def test_start_phase_that_cannot_run_is_refused(extra, texts, tmp_path):
    """The hydrostatic drive's default start is the seed study's test procedure (10 s at idle)."""
    out = tmp_path / "out"
    line = assert_refused(*run_cli(["simulate", str(VEHICLE), "--protocol", "working-cycle", *extra, "--out", str(out)]),
                          out)
    for text in texts:
        assert text in line, f"{text!r} not in {line!r}"


@pytest.mark.parametrize(
    "setting, texts",
    [
        ("body.nope=1", ["body.nope"]),
        ("nope", ["nope", "section.field=value"]),
        ("body.cog_x_m=nan", ["body.cog_x_m", "nan"]),
        ("tire.p_i_Pa=4.0", ["tire.p_i_Pa", "= 4 ", "[10000, 2e+06] Pa"]),
    ],
)
def test_bad_set_exits_2_naming_the_field(setting, texts, tmp_path):
    out = tmp_path / "out"
    line = assert_refused(*run_cli(["simulate", str(VEHICLE), "--steady", "--set", setting, "--out", str(out)]), out)
    for text in texts:
        assert text in line, f"{text!r} not in {line!r}"


# --- steady state -----------------------------------------------------------------------------------


def test_steady_writes_summary_and_plot(steady_default):
    out, s = steady_default["out"], steady_default["summary"]
    assert (out / "steady.png").stat().st_size > 1000
    assert not (out / "timeseries.csv").exists()
    for key in ("front_axle_torque_Nm", "rear_axle_torque_Nm", "vehicle_speed_mps"):
        assert isinstance(s[key], float) and math.isfinite(s[key]), key
    for key in ("wheel_slip", "wheel_load_N"):
        assert set(s[key]) == set(WHEELS), key
        assert all(math.isfinite(v) for v in s[key].values())
    assert "front-axle torque" in steady_default["stdout"]


def test_steady_torque_balances_rolling_resistance(steady_default, vehicle_raw):
    """Straight, level, steady: the axle torques carry the rolling resistance, f_r m g at r_l."""
    b, t, g = vehicle_raw["body"], vehicle_raw["tire"], vehicle_raw["ground"]
    m = b["mass_kg"]
    r_l = t["r0_m"] - m * G / 4 / t["k_z_N_per_m"]  # loaded radius at the static wheel load
    expected = g["f_r"] * m * G * r_l
    s = steady_default["summary"]
    total = s["front_axle_torque_Nm"] + s["rear_axle_torque_Nm"]
    assert total == pytest.approx(expected, rel=0.10)
    # The wheel loads carry the weight; the carrier speed sets the speed (3 rad/s * ~0.52 m).
    assert sum(s["wheel_load_N"].values()) == pytest.approx(m * G, rel=1e-6)
    assert s["vehicle_speed_mps"] == pytest.approx(3.0 * r_l, rel=0.1)


def test_set_cog_x_changes_the_split(steady_default, steady_front_cog):
    """LoR 3:7 (CoG near the front axle): the axle far from the CoG, the rear, drives more (docs/model.md section 1)."""
    d, f = steady_default["summary"], steady_front_cog["summary"]
    assert f["front_axle_torque_Nm"] != pytest.approx(d["front_axle_torque_Nm"], rel=0.05)
    assert f["rear_axle_torque_Nm"] > f["front_axle_torque_Nm"]
    assert d["front_axle_torque_Nm"] > d["rear_axle_torque_Nm"]  # x_g/L = 0.54: the front is far
    # The total stays nearly constant (docs/model.md section 1).
    total = lambda s: s["front_axle_torque_Nm"] + s["rear_axle_torque_Nm"]
    assert total(f) == pytest.approx(total(d), rel=0.10)  # the model: +5.3 %; the paper: within 1 %


# --- rollout ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rollout_csv(rollout_3s):
    with open(rollout_3s["out"] / "timeseries.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def test_rollout_writes_csv_summary_and_plot(rollout_3s, rollout_csv):
    out = rollout_3s["out"]
    assert (out / "timeseries.png").stat().st_size > 1000
    assert (out / "summary.json").exists()
    header, data = rollout_csv
    assert header[:2] == ["time_s", "front_axle_torque_Nm"]
    assert "rear_axle_torque_Nm" in header and "vehicle_speed_mps" in header
    assert all(f"wheel_slip_{w}" in header for w in WHEELS)
    assert data.shape == (1500, len(header))
    assert np.all(np.isfinite(data))
    t = data[:, 0]
    assert t[0] == 0.0
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(np.diff(t), 0.002, rtol=1e-6)


def test_rollout_summary_is_the_last_row(rollout_3s, rollout_csv):
    header, data = rollout_csv
    s = rollout_3s["summary"]
    for key in ("front_axle_torque_Nm", "rear_axle_torque_Nm", "vehicle_speed_mps"):
        assert s[key] == pytest.approx(data[-1, header.index(key)], rel=1e-8, abs=1e-9), key
    for w in WHEELS:
        assert s["wheel_slip"][w] == pytest.approx(data[-1, header.index(f"wheel_slip_{w}")], rel=1e-8, abs=1e-12)


def test_rollout_reaches_the_steady_state(rollout_3s, steady_default):
    """After the 2 s ramp the 3 s rollout has settled near the steady point (same physics, same command)."""
    r, s = rollout_3s["summary"], steady_default["summary"]
    assert r["vehicle_speed_mps"] == pytest.approx(s["vehicle_speed_mps"], rel=0.02)
    total = lambda x: x["front_axle_torque_Nm"] + x["rear_axle_torque_Nm"]
    assert total(r) == pytest.approx(total(s), rel=0.05)


# --- help and entry point ---------------------------------------------------------------------------


def test_simulate_help_names_the_options():
    rc, stdout, _ = run_cli(["simulate", "--help"])
    assert rc == 0
    for text in ("--carrier-speed-rad-s", "--steady", "--set", "--out", "summary.json"):
        assert text in stdout


def test_python_m_tdyn_help():
    proc = subprocess.run([sys.executable, "-m", "tdyn", "--help"], capture_output=True, text=True, cwd=ROOT,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "simulate" in proc.stdout and proc.stdout.startswith("usage: tdyn")


def test_fit_and_sweep_expose_the_cpu_cores_as_devices(tmp_path):
    """`tdyn fit` and `tdyn sweep` set JAX's CPU device count to the core count before JAX starts."""
    import os

    code = ("import jax\nfrom tdyn import cli\n"
            "cli.identification.cmd_fit = cli.simulation.cmd_sweep = lambda args: print(jax.device_count()) or 0\n"
            "cli.main(['fit', 'x', '--out', 'y'])\ncli.main(['sweep', 'v.toml', '--grid', 'a=1', '--out', 'y'])\n")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == [str(len(os.sched_getaffinity(0)))] * 2


def test_library_errors_print_the_flag_of_their_argument(tmp_path):
    out = tmp_path / "out"
    line = assert_refused(*run_cli(["fit", str(ROOT / "data/paper2019"), "--free", "ground.K_m", "ground.K_m",
                                    "--out", str(out)]), out)
    assert line == "tdyn: error: --free ground.K_m: named twice"
    line = assert_refused(*run_cli(["fit", str(ROOT / "data/paper2019"), "--free", "ground.K_m",
                                    "--prior", "ground.f_r=0.02:0.005", "--out", str(out)]), out)
    assert line == "tdyn: error: --prior ground.f_r: not a free parameter (free: ground.K_m)"
    assert [cli.flag(a) for a in ("grid", "overrides", "priors", "distance_m", "terrain")] == [
        "--grid", "--set", "--prior", "--distance-m", "--road-amplitude-m"]
