"""`tdyn synth --backend mjx` (identify/synth.py, docs/model.md section 10): a campaign simulated by the 3D
model is a dataset like the planar one, and on flat ground its torque is the planar synth's.

One straight run and one 4WS turn of a short timeline at 100 Hz (10 ms samples, 20 MJX sub-steps
each), noise-free. The models differ in what the 3D one adds: the load transfer goes through the tire
springs (the chassis pitches under the start's acceleration and rolls in the turn) and the tires have
vertical dynamics, where the planar model transfers load quasi-statically (docs/model.md section 3.9).
tests/test_mjx.py bounds that difference by 2 % of the torque at steady state straight and 5 % in a
circle. The short cycle is mostly transient (a start spike of 5 kN m, a circle that ends near the
torque's sign change), so the bounds here are on the planar torque's RMS over the run (about 2 kN m):
the RMS of the difference within 3 % of it (measured 1.2 and 1.3 %, 2026-12-21), and the mean over
the circle's last half second within 3 % of it (measured 0.5 and 0.9 %)."""

import numpy as np
import pytest

from conftest import ROOT
from tdyn import backend, cli
from tdyn.identify import dataset, synth
from tdyn.mjx import terrain

VEHICLE = ROOT / "data/ewh35/vehicle.toml"
TRUTH = ROOT / "data/ewh35/campaign/truth.toml"
SHORT = {"idle_s": 0.5, "ramp_s": 1.5, "straight_s": 0.5, "steer_ramp_s": 1.0, "circle_s": 2.0, "stop_s": 1.0}
RUNS = [{"id": "straight", "protocol": "straight", **SHORT}, {"id": "4ws-4.7m", "protocol": "4ws", "radius_m": 4.7, **SHORT}]
TORQUE = "front_axle_torque_Nm"


def programme(path):
    lines = []
    for run in RUNS:
        lines += ["[[run]]", f'id = "{run["id"]}"', f'file = "{run["id"]}.csv"'] + [
            f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"' for k, v in run.items() if k != "id"]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("synth3d")
    prog = str(programme(tmp / "programme.toml"))
    for name in ("planar", "mjx"):
        argv = ["synth", str(VEHICLE), "--truth", str(TRUTH), "--noise", "none", "--programme", prog,
                "--backend", name, "--out", str(tmp / name)]
        assert cli.main(argv) == 0
    return {name: dataset.load(tmp / name) for name in ("planar", "mjx")}


def test_the_3d_campaign_is_a_dataset_whose_provenance_names_the_backend(campaigns):
    ds = campaigns["mjx"]
    assert ds.synthetic and ds.dt_s == pytest.approx(0.01)
    assert [r.id for r in ds.runs] == [r["id"] for r in RUNS]
    assert "3D backend" in ds.provenance and "flat ground" in ds.provenance
    assert "planar model" in campaigns["planar"].provenance


@pytest.mark.parametrize("i", range(len(RUNS)))
def test_on_flat_ground_the_3d_torque_is_the_planar_one(campaigns, i):
    flat, planar = campaigns["mjx"].runs[i], campaigns["planar"].runs[i]
    np.testing.assert_array_equal(flat.time_s, planar.time_s)
    a, b = flat.channels[TORQUE], planar.channels[TORQUE]
    rms = lambda x: float(np.sqrt(np.mean(x * x)))
    assert rms(a - b) < 0.03 * rms(b)
    end = slice(-int(1.5 / 0.01), -int(1.0 / 0.01))  # the last half second of the circle, before the stop
    assert abs(np.mean(a[end]) - np.mean(b[end])) < 0.03 * rms(b)


def test_the_provenance_gives_the_road_in_si_units():
    text = synth.model_text(backend.MJX(terrain=terrain.uneven(0.02, 3.0)).at_dt(0.005))
    assert "0.02 m amplitude, 3 m wavelength at 0 deg" in text and "0.01 m amplitude" in text
    assert "10 sub-steps" in text


def test_the_chunked_3d_rollout_is_one_rollout(monkeypatch):
    """synth.rollout_3d splits the horizon into chunks, each carrying the last one's state and stepping
    its last sample towards the next chunk's first inputs: the samples are those of one rollout."""
    import jax

    from tdyn import scenario
    from tdyn.params import stack

    params = synth.truth_vehicle(VEHICLE, TRUTH, [("sim.dt_s", 0.01)])
    u = scenario.straight(0.7, 0.01, 3.0, ramp_s=0.5)
    model = backend.MJX(terrain=terrain.uneven(0.02, 3.0)).at_dt(0.01)
    _, whole = backend.rollout(model, params, u)
    monkeypatch.setattr(synth, "CHUNK_S", 0.2)
    P, U = stack([params]), jax.tree.map(lambda a: np.asarray(a)[None], u)
    parts = synth.rollout_3d(model, P, U, 0.01, progress=False)
    for key in synth.KEPT:
        np.testing.assert_allclose(parts[key][0], np.asarray(whole[key]), rtol=1e-9, atol=1e-6 * np.abs(whole[key]).max())
