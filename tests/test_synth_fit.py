"""Synthetic campaigns and time-series fits (identify/synth.py, residuals.py, job.py, the CLI): a short
programme at 50 Hz keeps the rollouts small; the physics is the shipped campaign's."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import ROOT
from tdyn.identify import dataset, synth
from tdyn.identify.job import FitConfig, fit
from tdyn import cli

VEHICLE = ROOT / "data/ewh35/vehicle.toml"
SHORT = {"idle_s": 0.5, "ramp_s": 1.5, "straight_s": 0.5, "steer_ramp_s": 1.0, "circle_s": 2.0, "stop_s": 1.0}
PROGRAMME = [
    {"id": "straight", "protocol": "straight", **SHORT},
    {"id": "block-rear", "protocol": "straight", **SHORT, "added_mass": [{"mass_kg": 600.0, "x_m": 2.6, "y_m": 0.0, "h_m": 1.2}]},
    {"id": "fws-6.6m", "protocol": "fws", "radius_m": 6.6, **SHORT},
    {"id": "4ws-4.7m", "protocol": "4ws", "radius_m": 4.7, **SHORT},
]
FREE = ("ground.K_m", "ground.f_r", "body.cog_x_m")
TRUTH_TEXT = "[ground]\nK_m = 0.018\nf_r = 0.022\n\n[body]\ncog_x_m = 1.56\n"


def make(folder, noise="none", seed=0):
    truth = folder.parent / "truth-in.toml"
    truth.write_text(TRUTH_TEXT)
    return synth.synthesize(VEHICLE, truth, synth.read_noise(noise), seed, folder, programme=PROGRAMME, rate_hz=50.0)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return make(tmp_path_factory.mktemp("campaign") / "clean")


def test_synth_writes_a_dataset_that_loads_and_is_labelled_synthetic(clean):
    ds = dataset.load(clean)
    assert ds.synthetic and "SYNTHETIC" in ds.provenance and ds.dt_s == 0.02
    assert [r.id for r in ds.runs] == [p["id"] for p in PROGRAMME]
    assert (clean / "truth.toml").read_text() == TRUTH_TEXT
    straight = ds.runs[0]
    idle = straight.time_s < SHORT["idle_s"]
    assert np.max(np.abs(straight.channels["front_axle_torque_Nm"][idle])) < 1.0  # noise-free idle phase


def test_same_seed_same_files_and_noise_statistics(tmp_path):
    a, b = make(tmp_path / "a", None, 7), make(tmp_path / "b", None, 7)
    clean_ = make(tmp_path / "c")
    for p in PROGRAMME:
        assert (a / f"{p['id']}.csv").read_bytes() == (b / f"{p['id']}.csv").read_bytes()
    ds, ref = dataset.load(a), dataset.load(clean_)
    e = np.concatenate([r.channels["front_axle_torque_Nm"] - q.channels["front_axle_torque_Nm"]
                        for r, q in zip(ds.runs, ref.runs)])
    noise = synth.NOISE_DEFAULTS
    assert 0.5 * noise["white_Nm"] < np.std(e) < 3.0 * noise["white_Nm"] + noise["road_Nm"] + noise["offset_Nm"]
    idle = [r.channels["front_axle_torque_Nm"][r.time_s < SHORT["idle_s"]] - q.channels["front_axle_torque_Nm"][r.time_s < SHORT["idle_s"]]
            for r, q in zip(ds.runs, ref.runs)]
    # In the idle phase only white noise and the run's offset remain (no road disturbance at standstill).
    assert all(abs(np.std(x) - noise["white_Nm"]) < 0.5 * noise["white_Nm"] for x in idle)


@pytest.mark.parametrize("text, message", [
    ("white = 1.0\n", "unknown noise field"),
    ("white_Nm = -1.0\n", "valid range"),
    ("road_band_Hz = [3.0, 1.0]\n", "road_band_Hz"),
])
def test_bad_noise_files_are_refused(tmp_path, text, message):
    (tmp_path / "n.toml").write_text(text)
    with pytest.raises(synth.SynthError, match=message):
        synth.read_noise(str(tmp_path / "n.toml"))


def test_noise_free_time_series_fit_recovers_the_truth(clean, tmp_path):
    result = fit(clean, tmp_path / "fit", FitConfig(free=FREE), progress=False)
    for name in FREE:
        p = result["parameters"][name]
        assert abs(p["error_rel"]) < 1e-5, (name, p)
    assert all(abs(v["estimate"]) < 1e-3 for v in result["nuisance"].values())  # no offset in clean logs
    assert result["stop_reason"] in ("step", "cost", "gradient")
    for f in ("fit.json", "fitted_vehicle.toml", "traces.npz", "measured_vs_model.png", "residuals.png",
              "cost.png", "correlation.png", "checkpoint.json"):
        assert (tmp_path / "fit" / f).is_file(), f


def _fit_cmd(folder, out, *extra):
    env = dict(os.environ)
    return [sys.executable, "-m", "tdyn", "fit", str(folder), "--free", *FREE, "--out", str(out), *extra], env


def test_noisy_fit_brackets_the_truth_and_a_killed_fit_resumes_to_it(tmp_path):
    noisy = make(tmp_path / "noisy", None, 5)
    cmd, env = _fit_cmd(noisy, tmp_path / "whole")
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    whole = json.loads((tmp_path / "whole" / "fit.json").read_text())
    assert whole["iterations"] >= 3
    for name in FREE:
        p = whole["parameters"][name]
        assert p["stderr"] > 0 and abs(p["estimate"] - p["truth"]) < 4.0 * p["stderr"], (name, p)
    assert whole["covariance_method"].startswith("newey-west")
    assert len(whole["nuisance"]) == len(PROGRAMME)

    cmd, env = _fit_cmd(noisy, tmp_path / "killed")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = tmp_path / ".killed.partial" / "checkpoint.json"  # the working folder (tdyn.outputs)
    deadline = time.time() + 300
    while time.time() < deadline:
        try:
            if json.loads(ckpt.read_text())["iteration"] >= 1:
                break
        except (FileNotFoundError, json.JSONDecodeError):
            pass
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = json.loads(ckpt.read_text())["iteration"]
    assert killed_at < whole["iterations"] and not (tmp_path / "killed").exists()  # whole or absent
    cmd, env = _fit_cmd(noisy, tmp_path / "killed", "--resume")
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    resumed = json.loads((tmp_path / "killed" / "fit.json").read_text())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["killed", "noisy", "truth-in.toml", "whole"]  # no temporaries
    assert resumed["iterations"] == whole["iterations"]
    for name in FREE:
        assert resumed["parameters"][name]["estimate"] == whole["parameters"][name]["estimate"]


def test_cli_synth_check_and_errors(tmp_path, capsys):
    assert cli.main(["synth", str(VEHICLE), "--truth", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "d")]) == 2
    assert "missing.toml" in capsys.readouterr().err and not (tmp_path / "d").exists()
    assert cli.main(["fit", str(ROOT / "data/paper2019"), "--free", "ground.K", "--out", str(tmp_path / "f")]) == 2
    assert "unknown vehicle field" in capsys.readouterr().err and not (tmp_path / "f").exists()
