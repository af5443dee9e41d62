"""Profile-likelihood intervals (identify/profile.py, docs/model.md section 6.11): on a short noisy
campaign the profile statistic grows as z^2 near the optimum and its interval agrees with the Wald
interval, end for end (the model is nearly linear over it)."""

import numpy as np
import pytest

from conftest import ROOT
from tdyn.identify import profile, report, synth
from tdyn.identify.job import FitConfig, fit

VEHICLE = ROOT / "data/ewh35/vehicle.toml"
SHORT = {"idle_s": 1.0, "ramp_s": 1.5, "straight_s": 0.5, "steer_ramp_s": 0.8, "circle_s": 1.5, "stop_s": 0.8}


def test_crossing_interpolates_and_reports_open_ends():
    z = np.array([-2.0, -1.0, 1.0, 2.0])
    assert profile._crossing(z, z ** 2, +1) == (pytest.approx(2.0 - (4.0 - 3.841458820694124) / 3.0), False)
    assert profile._crossing(z, 0.5 * z ** 2, -1) == (-2.0, True)


def test_profile_intervals_agree_with_wald_where_the_model_is_nearly_linear(tmp_path):
    (tmp_path / "truth.toml").write_text("[ground]\nf_r = 0.024\nK_m = 0.014\n")
    programme = [{"id": "fws", "protocol": "fws", "radius_m": 6.6, **SHORT},
                 {"id": "4ws", "protocol": "4ws", "radius_m": 4.7, **SHORT}]
    ds = synth.synthesize(VEHICLE, tmp_path / "truth.toml", synth.read_noise(None), 2, tmp_path / "ds",
                          programme=programme, rate_hz=100.0)
    result = fit(ds, tmp_path / "fit", FitConfig(free=("ground.f_r", "ground.K_m"), profile=True), progress=False)
    for name, prof in result["profile"].items():
        wald = result["parameters"][name]["ci95"]
        assert not any(prof["open"])
        width = (prof["ci95"][1] - prof["ci95"][0]) / (wald[1] - wald[0])
        assert width == pytest.approx(1.0, abs=0.15), name
        D = {round((t - result["parameters"][name]["estimate"]) / result["parameters"][name]["stderr"]): v
             for t, v in prof["points"]}
        assert D[1] == pytest.approx(1.0, abs=0.3) and D[-2] == pytest.approx(4.0, abs=1.0), name
        assert np.max(np.abs(np.subtract(prof["ci95"], wald))) < 0.1 * (wald[1] - wald[0]), name
    assert "profile-likelihood 95% intervals" in report.summary_table(result)
