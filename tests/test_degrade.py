"""Logs as they come (identify/resample.py, logcheck.py) and the degrade tool (identify/degrade.py),
docs/model.md section 6.10: resampling keeps a band-limited signal and suppresses what would alias,
gaps are masked and single drops bridged, the log statistics and the delay estimate find what was
put in, and a degraded campaign has the rate, drops, delay, gain and quantisation it was asked for."""

import numpy as np
import pytest

from tdyn.identify import dataset, degrade, logcheck, resample

GRID = np.arange(1000) * 0.01  # the fit's 10 ms grid, 10 s


def signal(t):
    return 300.0 * np.sin(2 * np.pi * 1.7 * t + 0.2) + 120.0 * np.sin(2 * np.pi * 0.3 * t)


def jittered(rate, n, rng, jitter=0.0005):
    return np.sort(np.arange(n) / rate + rng.normal(0.0, jitter, n))[1:]


@pytest.mark.parametrize("rate", [50.0, 128.0, 1000.0])
def test_resampling_preserves_a_band_limited_signal_at_any_rate(rate):
    rng = np.random.default_rng(1)
    ts = jittered(rate, int(10.5 * rate), rng)
    v, m = resample.onto_grid(ts, signal(ts), GRID)
    inside = m > 0
    assert inside[5:-5].all()
    # the cell mean's gain at 1.7 Hz is sinc(0.017) = 0.9995; linear interpolation of a 50 Hz log errs by < 0.5 %
    assert np.max(np.abs(v - signal(GRID))[inside]) < 0.006 * 420.0


def test_resampling_suppresses_what_would_alias():
    ts = np.arange(0, 10.2, 0.001)  # a 1 kHz log with a 93 Hz vibration, which a 100 Hz grid aliases to 7 Hz
    vib = 100.0 * np.sin(2 * np.pi * 93.0 * ts)
    v, m = resample.onto_grid(ts, vib, GRID)
    naive = np.interp(GRID, ts, vib)
    assert np.std(naive) > 60.0  # point sampling keeps the whole vibration, at 7 Hz
    assert np.std(v[m > 0]) < 0.1 * 100.0  # the cell mean: sinc(0.93) = 0.075 of it


def test_gaps_are_masked_and_single_drops_bridged():
    ts = np.arange(0, 10.0, 1 / 128.0)
    keep = np.ones(ts.size, bool)
    keep[300] = keep[500:502] = False  # one and two dropped rows
    keep[(ts > 4.0) & (ts < 4.6)] = False  # a 0.6 s gap
    ts = ts[keep]
    v, m = resample.onto_grid(ts, signal(ts), GRID)
    masked = GRID[m == 0]
    assert masked.min() >= 3.99 and masked.max() <= 4.61 and masked.size >= 58
    assert np.max(np.abs(v - signal(GRID))[m > 0]) < 0.01 * 420.0
    s = resample.log_stats(ts, signal(ts))
    assert s["gaps"] == 1 and s["longest_gap_s"] == pytest.approx(0.6, abs=0.02) and s["dropped"] == 3


def test_log_statistics_find_rate_jitter_and_clipping():
    rng = np.random.default_rng(2)
    ts = jittered(128.0, 5000, rng, jitter=0.0004)
    y = np.clip(signal(ts), -250.0, 1e9)
    s = resample.log_stats(ts, y)
    assert s["rate_Hz"] == pytest.approx(128.0, rel=1e-3)
    assert s["jitter_s"] == pytest.approx(0.0004 * np.sqrt(2), rel=0.15)  # an interval holds two jitters
    flat = int(np.sum(y == -250.0))  # in 25 stretches; a stretch shorter than resample.CLIP_RUN is not counted
    assert 0.97 * flat <= s["clipped"] <= flat and flat > 500 and s["gaps"] == 0
    assert resample.log_stats(ts, signal(ts))["clipped"] == 0


def test_delay_estimate_finds_a_sub_sample_lag_despite_offset_and_drift():
    dt = 0.01
    model = signal(GRID)
    for tau in (0.0, 0.063, -0.027):
        measured = signal(GRID - tau) * 1.03 + 40.0 + 2.0 * GRID
        est = logcheck.delay_estimate(measured, np.ones_like(GRID), model, dt)
        assert est == pytest.approx(tau, abs=2e-3)
    assert logcheck.delay_estimate(np.ones_like(GRID), np.ones_like(GRID), np.ones_like(GRID), dt) is None


def test_degraded_campaign_has_what_the_logger_was_asked_for(tmp_path):
    folder = tmp_path / "clean"
    folder.mkdir()
    t = np.arange(0, 20.0, 0.005)
    torque, speed = signal(t) + 500.0, np.minimum(t, 5.0) * 0.3
    (folder / "dataset.toml").write_text(
        f'name = "clean"\nvehicle = "{(dataset.Path(__file__).parents[1] / "data/ewh35/vehicle.toml").as_posix()}"\n'
        'synthetic = true\n\n[[run]]\nid = "a"\nfile = "a.csv"\nprotocol = "straight"\n')
    rows = "\n".join(f"{a:.9g},{b:.9g},{c:.9g}" for a, b, c in zip(t, torque, speed))
    (folder / "a.csv").write_text("time_s,front_axle_torque_Nm,vehicle_speed_mps\n" + rows + "\n")
    logger = degrade.Logger(rate_Hz=50.0, drop=0.05, delay_s=0.1, gain=0.97, offset_Nm=0.0, drift_Nm_per_s=0.0,
                            white_Nm=0.0, road_Nm=0.0, quant_Nm=0.5, gap_s=1.0, road_band_Hz=(0.5, 3.0))
    out = degrade.degrade(folder, tmp_path / "deg", logger, seed=5)
    ds = dataset.load(out)
    run = ds.runs[0]
    y = run.channels["front_axle_torque_Nm"]
    assert ds.synthetic and ds.dt_s is None and ds.sensor["delay"] == "shared" and ds.sigma_Nm == 10.0
    assert np.allclose(y / 0.5, np.round(y / 0.5))
    s = resample.log_stats(run.time_s, y)
    assert s["rate_Hz"] == pytest.approx(50.0, rel=0.01) and s["gaps"] == 1
    assert s["longest_gap_s"] == pytest.approx(1.0, abs=0.06)
    assert 0.02 < 1 - run.time_s.size / (20.0 * 50 - 50) < 0.09
    v, m = resample.onto_grid(run.time_s, y, np.arange(2000) * 0.01)
    model = np.interp(np.arange(2000) * 0.01, t, torque)
    assert logcheck.delay_estimate(v, m, model, 0.01) == pytest.approx(0.1, abs=3e-3)
    assert np.median(y / np.interp(run.time_s - 0.1, t, torque)) == pytest.approx(0.97, abs=1e-3)
    assert ds.noise["sensor_truth"]["delay_s"] == 0.1
    with pytest.raises(degrade.DegradeError, match="outside the valid range"):
        degrade.degrade(folder, tmp_path / "bad", degrade.Logger(drop=0.9))
