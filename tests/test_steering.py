"""Steering kinematics (docs/model.md section 3.6): Ackermann angles and the radius conventions."""

import math

import numpy as np
import pytest

from tdyn import steering

L, T = 2.8, 1.9


@pytest.mark.parametrize("R", [4.7, 6.6, 8.8, 50.0])
def test_fws_ackermann_closed_form(R):
    fl, fr, rl, rr = np.asarray(steering.ackermann("fws", R, L, T))
    assert fl == pytest.approx(math.atan(L / (R - T / 2)))
    assert fr == pytest.approx(math.atan(L / (R + T / 2)))
    assert rl == rr == 0.0
    # All wheel axes meet at the turn centre on the rear-axle line, R to the left of its centre.
    for angle, y in ((fl, T / 2), (fr, -T / 2)):
        assert L / math.tan(angle) + y == pytest.approx(R)


@pytest.mark.parametrize("R", [4.7, 6.6, 8.8])
def test_4ws_is_symmetric_counter_phase_about_mid_wheelbase(R):
    fl, fr, rl, rr = np.asarray(steering.ackermann("4ws", R, L, T))
    assert (rl, rr) == pytest.approx((-fl, -fr))
    assert fl == pytest.approx(math.atan((L / 2) / (R - T / 2)))
    assert fr == pytest.approx(math.atan((L / 2) / (R + T / 2)))


@pytest.mark.parametrize("mode", steering.MODES)
@pytest.mark.parametrize("R_FO", [5.5, 6.6, 8.8])
def test_radius_conventions_round_trip(mode, R_FO):
    R0 = float(steering.reference_radius(mode, R_FO, L, T, "outer-front"))
    lever = L if mode == "fws" else L / 2
    assert R0 == pytest.approx(math.sqrt(R_FO**2 - lever**2) - T / 2)
    assert float(steering.outer_front_radius(mode, R0, L, T)) == pytest.approx(R_FO, rel=1e-12)
    assert float(steering.reference_radius(mode, R_FO, L, T, "reference")) == R_FO


def test_outer_front_wheel_path_is_the_largest():
    R0 = 6.6
    fl, fr, _, _ = np.asarray(steering.ackermann("fws", R0, L, T))
    # The outer front wheel's distance to the turn centre is the outer-front radius.
    assert math.hypot(L, R0 + T / 2) == pytest.approx(float(steering.outer_front_radius("fws", R0, L, T)))
    assert fl > fr > 0


def test_unknown_mode_and_convention_refused():
    with pytest.raises(ValueError, match="steering mode"):
        steering.ackermann("crab", 5.0, L, T)
    with pytest.raises(ValueError, match="radius convention"):
        steering.reference_radius("fws", 5.0, L, T, "inner")
