"""Fits over the processes of a `jax.distributed` job (docs/model.md section 6.9), on localhost (CPU,
gloo collectives): a multistart fit with its starts spread over two processes gives the one-process
fit.json bit for bit (but its wall time), and a fleet of two datasets fitted by two processes gives each
its own folder with the one-process result.

A tiny synthetic campaign (one short straight run at 25 Hz, one free parameter, three iterations),
so the fit's compile, the cost of these tests, stays short; the one-process and two-process fits start
at once.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
from conftest import VEHICLE
from test_distributed import finish, free_port

from tdyn.identify import synth

SHORT = {"idle_s": 0.5, "ramp_s": 1.0, "straight_s": 0.5, "steer_ramp_s": 0.5, "circle_s": 0.5, "stop_s": 0.5}
PROGRAMME = [{"id": "straight", "protocol": "straight", **SHORT}]
FIT = ["--free", "ground.K_m", "--no-offsets", "--multistart", "4", "--max-iterations", "3"]
ENV = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=1"}


def start(args: list[str], cwd) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tdyn", "fit", *args], env=ENV, cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def pair(args: list[str], cwd) -> list[subprocess.Popen]:
    port = free_port()
    return [start([*args, "--distributed", "--coordinator", f"localhost:{port}", "--num-processes", "2",
                   "--process-id", str(i)], cwd) for i in range(2)]


def fit_json(folder) -> dict:
    fit = json.loads((folder / "fit.json").read_text())
    fit.pop("wall_s")
    return fit


@pytest.fixture(scope="module")
def fits(tmp_path_factory):
    base = tmp_path_factory.mktemp("fits")
    truth = base / "truth.toml"
    truth.write_text("[ground]\nK_m = 0.018\n")
    data = synth.synthesize(VEHICLE, truth, synth.read_noise(None), 0, base / "tiny", programme=PROGRAMME,
                            rate_hz=25.0)
    one = start([str(data), *FIT, "--out", str(base / "one")], base)
    two = pair([str(data), *FIT, "--out", str(base / "two")], base)
    yield base, data, one, two
    for p in (one, *two):
        if p.poll() is None:
            p.kill()


def test_a_multistart_fit_over_two_processes_is_the_one_process_fit(fits):
    base, data, one, two = fits
    rc, stdout, stderr = finish(one)
    assert rc == 0, stderr
    results = [finish(p) for p in two]
    assert [r[0] for r in results] == [0, 0], [r[2][-2000:] for r in results]
    assert fit_json(base / "two") == fit_json(base / "one")
    assert fit_json(base / "one")["multistart"]["starts"] == 4
    for name in ("fitted_vehicle.toml", "traces.npz"):
        assert (base / "two" / name).read_bytes() == (base / "one" / name).read_bytes(), name
    assert sorted(p.name for p in (base / "two").glob("checkpoint*.json")) == ["checkpoint-0-of-2.json",
                                                                               "checkpoint-1-of-2.json"]
    assert not list((base / "two").glob(".*"))  # the blocks' hand-over files are gone
    assert "ground.K_m" in results[0][1] and "ground.K_m" not in results[1][1]  # process 0 reports


def test_a_fleet_over_two_processes_fits_each_dataset_into_its_folder(fits):
    base, data, one, two = fits
    finish(one)
    for name in ("truck1", "truck2"):  # beside the campaign: its relative vehicle path holds
        shutil.copytree(data, base / name)
    folders = [str(base / n) for n in ("truck1", "truck2")]
    results = [finish(p) for p in pair([*folders, *FIT, "--out", str(base / "fleet")], base)]
    assert [r[0] for r in results] == [0, 0], [r[2][-2000:] for r in results]
    reference = fit_json(base / "one")
    for name in ("truck1", "truck2"):
        fit = fit_json(base / "fleet" / name)
        assert fit["parameters"] == reference["parameters"] and fit["cost"] == reference["cost"], name
    assert "fitted 1 of 2 datasets" in results[0][1] and "fitted 1 of 2 datasets" in results[1][1]
