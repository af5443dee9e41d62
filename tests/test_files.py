"""Output files: atomic writes and unit-carrying column names."""

import json

import numpy as np
import pytest

from tdyn import files


def test_atomic_write_replaces_whole_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "a" / "summary.json"
    files.write_json(p, {"x": 1.0})
    files.write_json(p, {"x": 2.0})
    assert json.loads(p.read_text()) == {"x": 2.0}
    assert [q.name for q in p.parent.iterdir()] == ["summary.json"]


def test_failed_write_keeps_the_old_file(tmp_path):
    p = tmp_path / "t.csv"
    files.atomic_write_text(p, "old")

    class Boom:
        def encode(self):
            raise RuntimeError("boom")

    with pytest.raises(Exception):
        files.atomic_write_text(p, Boom())
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["t.csv"]


def test_wheel_columns_put_the_wheel_before_the_unit():
    assert files.wheel_column("wheel_torque_Nm", "FL") == "wheel_torque_FL_Nm"
    assert files.wheel_column("wheel_load_N", "RR") == "wheel_load_RR_N"
    assert files.wheel_column("wheel_slip", "FR") == "wheel_slip_FR"
    cols = files.flatten_outputs({"wheel_slip": np.zeros((3, 4)), "front_axle_torque_Nm": np.ones(3)})
    assert set(cols) == {"wheel_slip_FL", "wheel_slip_FR", "wheel_slip_RL", "wheel_slip_RR", "front_axle_torque_Nm"}


def test_timeseries_csv_starts_with_time_and_the_measured_channel(tmp_path):
    p = tmp_path / "ts.csv"
    files.write_timeseries_csv(p, np.arange(3) * 0.1, {"vehicle_speed_mps": np.ones(3), "front_axle_torque_Nm": np.full(3, 5.0),
                                                       "wheel_load_N": np.ones((3, 4))})
    header = p.read_text().splitlines()[0].split(",")
    assert header[:3] == ["time_s", "front_axle_torque_Nm", "vehicle_speed_mps"]
