"""Dataset folders (identify.dataset): a tiny valid dataset loads and resamples onto the fit grid; each bad
copy of it (one defect each, tests/data/bad/<case>/) is refused with one line naming the file, the run or
column and the value or valid range, by load(), by `tdyn check` and by `tdyn fit` before any model runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tdyn.identify import dataset
from tdyn.identify.dataset import DatasetError
from tdyn import cli

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
GOOD = HERE / "data" / "good_tiny"
BAD = HERE / "data" / "bad"
VEHICLE = ROOT / "data" / "ewh35" / "vehicle.toml"

# case: (the file whose defect it is, the substrings the one-line message must hold)
CASES = {
    "nan": ("fws-6.6m.csv", ["fws-6.6m.csv", "'front_axle_torque_Nm'", "line 22", "nan", "NaN and inf are not valid"]),
    "non_monotonic_time": ("straight.csv", ["straight.csv", "time_s", "not strictly increasing", "line 32",
                                            "0.28 s after 0.29 s"]),
    "missing_column": ("fws-6.6m.csv", ["fws-6.6m.csv", "missing column 'front_axle_torque_Nm'",
                                        "columns: time_s, vehicle_speed_mps"]),
    "torque_kNm": ("straight.csv", ["straight.csv", "'front_axle_torque_Nm'", "1.46914", "valid peak >= 50 N m",
                                    "kN m"]),
    "unknown_protocol": ("dataset.toml", ["dataset.toml", "run 2", "id 'fws-6.6m'", "unknown protocol 'slalom'",
                                          "known: straight, fws, 4ws, steady"]),
    "missing_file": ("fws-6.6m.csv", ["missing_file/fws-6.6m.csv", "no such file", "id 'fws-6.6m'"]),
    "duplicate_run_ids": ("dataset.toml", ["dataset.toml", "run 2", "duplicate run id 'straight'", "also run 1",
                                           "unique"]),
}


def test_cases_are_all_on_disk():
    assert sorted(p.name for p in BAD.iterdir() if p.is_dir()) == sorted(CASES)


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_case_is_the_base_with_one_defect(case):
    """Every file of a bad copy but the defective one is the base's (dataset.toml up to the vehicle path)."""
    defect = CASES[case][0]
    folder = BAD / case
    names = {p.name for p in GOOD.iterdir()} | {p.name for p in folder.iterdir()}
    for name in sorted(names - {defect}):
        good, bad = (GOOD / name).read_text(), (folder / name).read_text()
        if name == "dataset.toml":
            good = good.replace('"../../../data/', '"../../../../data/')
        assert bad == good, f"{case}/{name} differs from good_tiny/{name}"


def test_good_tiny_loads():
    ds = dataset.load(GOOD)
    assert ds.name == "tiny"
    assert ds.synthetic is True
    assert ds.sigma_Nm == 20.0 and ds.dt_s == 0.01
    assert ds.vehicle.resolve() == VEHICLE
    assert [r.id for r in ds.runs] == ["straight", "fws-6.6m"]
    assert [r.protocol for r in ds.runs] == ["straight", "fws"]
    assert [r.duration_s for r in ds.runs] == pytest.approx([0.49, 0.44], abs=1e-12)
    assert [r.time_s.size for r in ds.runs] == [50, 45]
    assert not any(r.steady for r in ds.runs)
    assert ds.runs[1].settings["radius_m"] == 6.6
    assert ds.runs[1].settings["radius_convention"] == "reference"
    assert "radius_m" not in ds.runs[0].settings
    assert ds.targets == ("front_axle_torque_Nm",)
    for r in ds.runs:
        assert set(r.channels) == {"front_axle_torque_Nm", "vehicle_speed_mps"}
        torque = r.channels["front_axle_torque_Nm"]
        assert 100.0 <= torque.min() and 1400.0 < torque.max() <= 1500.0


def test_bad_vehicles_path_resolves_from_bad_cases():
    for case in CASES:
        ds_toml = (BAD / case / "dataset.toml").read_text()
        assert 'vehicle = "../../../../data/ewh35/vehicle.toml"' in ds_toml
        assert (BAD / case / "../../../../data/ewh35/vehicle.toml").resolve() == VEHICLE


@pytest.mark.parametrize("case", sorted(CASES))
def test_load_refuses_bad_case(case):
    with pytest.raises(DatasetError) as info:
        dataset.load(BAD / case)
    msg = str(info.value)
    assert "\n" not in msg and msg.strip() == msg and msg
    for part in CASES[case][1]:
        assert part in msg, f"{case}: {part!r} not in {msg!r}"


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("tdyn: error: ")
    return lines[0]


@pytest.mark.parametrize("case", sorted(CASES))
def test_check_refuses_bad_case(case, capsys):
    assert cli.main(["check", str(BAD / case)]) == 2
    out, err = capsys.readouterr()
    line = _one_error_line(err)
    for part in CASES[case][1]:
        assert part in line
    assert "ok" not in out.split()


@pytest.mark.parametrize("case", sorted(CASES))
def test_fit_refuses_bad_case_and_writes_nothing(case, tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["fit", str(BAD / case), "--out", str(out)]) == 2
    _, err = capsys.readouterr()
    line = _one_error_line(err)
    for part in CASES[case][1]:
        assert part in line
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("folder", [GOOD, ROOT / "data" / "ewh35" / "campaign", ROOT / "data" / "paper2019"],
                         ids=["good_tiny", "ewh35-campaign", "paper2019"])
def test_check_accepts_valid_datasets(folder, capsys):
    assert cli.main(["check", str(folder)]) == 0
    out, err = capsys.readouterr()
    assert out.strip().splitlines()[-1] == "ok"
    assert "error" not in err


@pytest.mark.parametrize("step", [1, 2])
def test_grid(step):
    ds = dataset.load(GOOD)
    dt = 0.01 * step
    t, values, masks = dataset.grid(ds, dt)
    n = [50 // step, 45 // step + 1 if 45 % step else 45 // step]  # grid points inside [0, duration]
    N = max(n)
    assert t.shape == (N,)
    np.testing.assert_allclose(t, np.arange(N) * dt, rtol=0, atol=1e-15)
    assert len(values) == len(masks) == len(ds.targets) == 1
    V, M = values[0], masks[0]
    assert V.shape == M.shape == (2, N)
    assert set(np.unique(M)) <= {0.0, 1.0}
    for i, r in enumerate(ds.runs):
        inside = (t >= r.time_s[0] - 1e-9) & (t <= r.time_s[-1] + 1e-9)
        assert inside.sum() == n[i]
        assert np.all(M[i, :n[i]] == 1.0) and np.all(M[i, n[i]:] == 0.0)
        assert np.all(V[i, n[i]:] == 0.0)
        y = r.channels["front_axle_torque_Nm"]
        if step == 1:  # the grid points are the sample times: resampling returns the samples
            np.testing.assert_allclose(V[i, :n[i]], y[:n[i]], rtol=1e-12)
        else:  # a log twice the grid's rate: the mean of its interpolant over each cell (anti-aliasing, 6.10)
            lo, mid, hi = np.concatenate([y[:1], y[1::2]]), y[::2], np.concatenate([y[1::2], y[-1:]])
            cell = (lo[:mid.size] + 2 * mid + hi[:mid.size]) / 4
            np.testing.assert_allclose(V[i, :n[i]], cell[:n[i]], rtol=1e-12)
    # the shorter run (fws, 0.44 s) is padded with zeros, with mask 0
    assert n[1] < N and M[1, -1] == 0.0 and V[1, -1] == 0.0


def test_grid_between_samples_is_linear():
    ds = dataset.load(GOOD)
    r = ds.runs[0]
    t, values, _ = dataset.grid(ds, 0.005)
    torque = r.channels["front_axle_torque_Nm"]
    mid = 0.5 * (torque[:-1] + torque[1:])
    np.testing.assert_allclose(values[0][0, 1:2 * (len(torque) - 1):2], mid, rtol=1e-9)
