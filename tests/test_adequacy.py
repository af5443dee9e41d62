"""Model adequacy and bounds (identify/adequacy.py, uncertainty.bound_side; docs/model.md sections 6.6,
6.11): Ljung-Box flags coloured residuals and passes white ones at its level, the structure statistic
sees a delay or a gain left in the residuals, the misfit warning, and a parameter at a bound reported
as such without a standard error."""

import numpy as np
import pytest

from conftest import ROOT
from tdyn.identify import adequacy, report, synth, uncertainty
from tdyn.identify.job import FitConfig, fit
from tdyn.identify.parameters import parse_free

VEHICLE = ROOT / "data/ewh35/vehicle.toml"
T = np.arange(3000) * 0.01


def model_channel():
    return 800.0 + 600.0 * np.sin(2 * np.pi * 0.4 * T) + 300.0 * np.tanh(3.0 * np.sin(2 * np.pi * 0.13 * T))


def test_ljung_box_passes_white_residuals_at_its_level_and_flags_coloured_ones():
    rng = np.random.default_rng(3)
    white = [adequacy.ljung_box(rng.standard_normal(3000))[1] for _ in range(200)]
    assert 0.0 <= np.mean(np.array(white) < adequacy.WHITE_P) <= 0.03  # a 1 % test rejects about 1 % of white series
    assert 0.2 < np.mean(np.array(white) < 0.5) < 0.8  # p is uniform under the null
    for phi in (0.2, 0.5):
        e = rng.standard_normal(3000)
        for k in range(1, e.size):
            e[k] += phi * e[k - 1]
        assert adequacy.ljung_box(e)[1] < 1e-6


def test_structure_sees_a_delay_and_a_gain_left_in_the_residuals():
    rng = np.random.default_rng(4)
    y = model_channel()
    noise = 20.0 * rng.standard_normal(T.size)
    assert adequacy.structure(noise, y, T) < 0.01
    delayed = np.interp(T - 0.06, T, y) - y + noise  # the log lags the model by 60 ms
    assert adequacy.structure(delayed, y, T) > 0.5
    signal = np.var(0.025 * y)  # a 2.5 % gain error: the regression explains its share of the variance
    assert adequacy.structure(0.025 * y + noise, y, T) == pytest.approx(signal / (signal + 400.0), abs=0.03)


def traces(measured, model):
    return {"t": T, "measured": measured[None, None], "model": model[None, None],
            "mask": np.ones((1, 1, T.size)), "labels": np.array(["a"]), "targets": np.array(["front_axle_torque_Nm"])}


def test_misfit_warning_only_when_the_model_does_not_explain_the_data():
    rng = np.random.default_rng(5)
    y = model_channel()
    good = adequacy.diagnose(traces(y + 20.0 * rng.standard_normal(T.size), y), 20.0)
    assert good["warning"] is None and not good["runs"]["a"]["misfit"]
    assert good["runs"]["a"]["rms_over_sigma"] == pytest.approx(1.0, abs=0.05) and good["runs"]["a"]["white"]
    bad = adequacy.diagnose(traces(1.025 * np.interp(T - 0.06, T, y) + 20.0 * rng.standard_normal(T.size), y), 20.0)
    assert bad["misfit"] == ["a"] and "does not explain the data" in bad["warning"]
    assert "WARNING" in report.adequacy_lines(bad)[0]


def test_bound_side_names_the_bound():
    free = parse_free(("ground.f_r=0.01:0.03", "body.cog_x_m=1.0:2.0"), "hard", ())
    theta = np.array([0.03 - 1e-12, 1.5])
    side = uncertainty.bound_side(free, theta, np.array([1e-12, 0.2]))
    assert list(side) == ["upper", ""]
    assert list(uncertainty.bound_side(free, np.array([0.01, 1.5]), np.array([0.0, 0.2]))) == ["lower", ""]


def test_a_parameter_at_its_bound_gets_no_near_zero_standard_error(tmp_path):
    short = {"idle_s": 1.0, "ramp_s": 1.5, "straight_s": 0.5, "steer_ramp_s": 0.8, "circle_s": 1.5, "stop_s": 0.8}
    (tmp_path / "truth.toml").write_text("[ground]\nf_r = 0.024\n")
    clean = synth.synthesize(VEHICLE, tmp_path / "truth.toml", synth.read_noise(None), 1, tmp_path / "ds",
                             programme=[{"id": "fws", "protocol": "fws", "radius_m": 6.6, **short}], rate_hz=100.0)
    result = fit(clean, tmp_path / "fit", FitConfig(free=("ground.f_r=0.01:0.018", "ground.K_m")), progress=False)
    p = result["parameters"]["ground.f_r"]
    assert p["estimate"] == pytest.approx(0.018, rel=1e-5) and p["at_bound"] == "upper"
    assert p["stderr"] is None and p["ci95"] == [None, None] and not p["truth_in_ci95"]
    assert result["parameters"]["ground.K_m"]["at_bound"] is None
    assert result["parameters"]["ground.K_m"]["stderr"] > 0
    assert "at upper bound" in report.summary_table(result)
