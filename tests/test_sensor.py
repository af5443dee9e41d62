"""The sensor model of the front-axle torque log (identify/sensor.py, docs/model.md section 6.10): the
sub-sample delay of a band-limited signal, the closed-form Jacobian columns against central
differences of the residuals, the [sensor] table and its defaults, and a degraded log's delay,
gain, offsets and drifts recovered by a fit. A short programme on a 100 Hz grid keeps it small."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import ROOT
from tdyn.identify import dataset, degrade, residuals, sensor, synth
from tdyn.identify.job import FitConfig, fit
from tdyn.params import load_vehicle

VEHICLE = ROOT / "data/ewh35/vehicle.toml"
SHORT = {"idle_s": 1.0, "ramp_s": 1.5, "straight_s": 0.5, "steer_ramp_s": 0.8, "circle_s": 1.5, "stop_s": 0.8}
PROGRAMME = [
    {"id": "straight", "protocol": "straight", **SHORT},
    {"id": "fws-6.6m", "protocol": "fws", "radius_m": 6.6, **SHORT},
    {"id": "4ws-4.7m", "protocol": "4ws", "radius_m": 4.7, **SHORT},
]
TRUTH_TEXT = "[ground]\nf_r = 0.022\n"
LOGGER = degrade.Logger(rate_Hz=128.0, jitter_s=0.0005, drop=0.01, delay_s=0.08, gain=1.04, offset_Nm=30.0,
                        drift_Nm_per_s=4.0, white_Nm=5.0, road_Nm=0.0, quant_Nm=0.5)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sensor")
    (folder / "truth-in.toml").write_text(TRUTH_TEXT)
    return synth.synthesize(VEHICLE, folder / "truth-in.toml", synth.read_noise("none"), 0, folder / "clean",
                            programme=PROGRAMME, rate_hz=100.0)


def test_delay_of_a_band_limited_signal_is_sub_sample_and_exact_on_the_grid():
    dt = 0.01
    t = np.arange(600) * dt
    y = np.sin(2 * np.pi * 1.3 * t) + 0.5 * np.cos(2 * np.pi * 0.4 * t + 0.3)
    exact = lambda tau: np.sin(2 * np.pi * 1.3 * (t - tau)) + 0.5 * np.cos(2 * np.pi * 0.4 * (t - tau) + 0.3)
    inner = slice(20, -20)
    for tau in (0.0374, -0.0213, 0.1):
        value, slope = sensor.delayed(jnp.asarray(y), jnp.asarray(tau), dt)
        assert np.max(np.abs(np.asarray(value) - exact(tau))[inner]) < 2e-4  # cubic Hermite, 77 samples a period
        h = 1e-6
        fd = (exact(tau + h) - exact(tau - h)) / (2 * h)
        assert np.max(np.abs(np.asarray(slope) - fd)[inner]) < 0.02 * np.max(np.abs(fd))
    shifted, _ = sensor.delayed(jnp.asarray(y), jnp.asarray(3 * dt), dt)
    assert np.array_equal(np.asarray(shifted)[3:], y[:-3]) and np.all(np.asarray(shifted)[:3] == y[0])


def test_delay_slope_is_the_derivative_of_the_interpolant():
    rng = np.random.default_rng(0)
    y = jnp.asarray(np.cumsum(rng.standard_normal(50)))
    f = lambda tau: sensor.delayed(y, tau, 0.02)[0]
    for tau in (0.013, 0.0471, -0.031):
        fd = (f(tau + 1e-7) - f(tau - 1e-7)) / 2e-7
        np.testing.assert_allclose(sensor.delayed(y, tau, 0.02)[1][3:-3], fd[3:-3], rtol=1e-5, atol=1e-5)


def test_sensor_table_and_defaults(tmp_path, clean):
    assert sensor.resolve(False, {}) == sensor.MEASURED and sensor.resolve(True, {}) == sensor.SYNTHETIC
    assert sensor.resolve(True, {"delay": "run"}, gain=True) == sensor.SensorModel(gain=True, delay="run")
    assert sensor.resolve(False, {"gain": False}, gain=None, drift=False).gain is False
    text = (clean / "dataset.toml").read_text()
    for table, message in (("[sensor]\ngain = 1\n", "sensor.gain = 1 must be true or false"),
                           ('[sensor]\ndelay = "each"\n', "sensor.delay = 'each' is not one of off, shared, run"),
                           ("[sensor]\nlag = true\n", "unknown sensor field 'lag'")):
        bad = tmp_path / f"bad{len(message)}"
        bad.mkdir()
        for p in clean.iterdir():
            (bad / p.name).write_bytes(p.read_bytes())
        (bad / "dataset.toml").write_text(text.replace("[noise]", table + "\n[noise]"))
        with pytest.raises(dataset.DatasetError, match=message.replace("(", r"\(")):
            dataset.load(bad)


@pytest.fixture(scope="module")
def sensed(clean):
    """(problem, x): f_r free beside every sensor term, x with offsets, drifts, a gain and sub-sample
    delays away from neutral."""
    ds = dataset.load(clean)
    params = load_vehicle(ds.vehicle)
    free = residuals.prm.parse_free(("ground.f_r",), params.ground.type, ())
    model = sensor.SensorModel(offset=True, drift=True, gain=True, delay="run")
    problem = residuals.build(ds, params, free, model)
    x = problem.x0(np.array([[0.021]]))[0]
    R = len(ds.runs)
    x[1:1 + R] = [12.0, -5.0, 3.0]  # offsets
    x[1 + R:1 + 2 * R] = [0.5, -1.0, 2.0]  # drifts
    x[1 + 2 * R] = 1.03
    x[2 + 2 * R:] = [0.031, 0.0547, 0.0768]  # delays [s], sub-sample
    return problem, x


def test_jacobian_columns_match_central_differences(sensed):
    problem, x = sensed
    r, J, _ = residuals.evaluate(problem, x[None])
    f = jax.jit(lambda xx: residuals._evaluate(problem.static, xx, problem.arrays, False)[0])
    for k in range(x.size):
        h = 1e-4 * max(abs(x[k]), 1e-2)
        e = np.zeros_like(x)
        e[k] = h
        fd = (np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h)
        scale = np.max(np.abs(fd)) + 1e-12
        assert np.max(np.abs(J[0][:, k] - fd)) < 1e-3 * scale, problem.names[k]


def test_several_starts_evaluate_as_each_start_alone(sensed):
    """evaluate of S = 2 starts (vmapped over the starts) against each start alone (the one-start
    program, which takes no vmap): residuals, Jacobians and model channels, to the rounding that the
    two programs' different operation order leaves after about 600 steps (a few 1e-9 where it is largest)."""
    problem, x = sensed
    other = x.copy()
    other[0] = residuals.prm.to_u(problem.static.free, np.array([[0.025]]))[0, 0]
    other[-1] = 0.02
    X = np.stack([x, other])
    both = residuals.evaluate(problem, X)
    for s in range(2):
        alone = residuals.evaluate(problem, X[s:s + 1])
        for a, b in zip(both, alone, strict=True):
            np.testing.assert_allclose(a[s], b[0], rtol=1e-7, atol=1e-7)


@pytest.fixture(scope="module")
def degraded(clean, tmp_path_factory):
    return degrade.degrade(clean, tmp_path_factory.mktemp("deg") / "logger", LOGGER, seed=4)


def test_degraded_log_gives_back_delay_gain_offsets_and_drifts(degraded, tmp_path):
    ds = dataset.load(degraded)
    assert ds.dt_s is None and ds.sensor == {"offset": True, "drift": True, "gain": True, "delay": "shared"}
    result = fit(degraded, tmp_path / "fit", FitConfig(free=("ground.f_r",)), progress=False)
    nuis = result["nuisance"]
    truth = ds.noise["sensor_truth"]
    assert nuis["delay"]["stderr"] < 0.005 and nuis["gain"]["stderr"] < 0.005  # determined, not merely covered
    assert nuis["delay"]["estimate"] == pytest.approx(LOGGER.delay_s, abs=max(4 * nuis["delay"]["stderr"], 2e-3))
    assert nuis["gain"]["estimate"] == pytest.approx(LOGGER.gain, abs=4 * nuis["gain"]["stderr"])
    for rid in truth["offset_Nm"]:
        for key, name in (("offset_Nm", "offset"), ("drift_Nm_per_s", "drift")):
            est = nuis[f"{name}[{rid}]"]
            assert est["estimate"] == pytest.approx(truth[key][rid], abs=4 * est["stderr"]), (rid, name)
            assert est["truth"] == truth[key][rid] and est["unit"] == sensor.unit(name)
    assert result["parameters"]["ground.f_r"]["truth_in_ci95"] and result["adequacy"]["warning"] is None
    off = fit(degraded, tmp_path / "off", FitConfig(free=("ground.f_r",), drift=False, gain=False, delay="off"),
              progress=False)
    assert set(off["nuisance"]) == {f"offset[{p['id']}]" for p in PROGRAMME}
    assert off["residual_scale"] > 1.5 * result["residual_scale"]  # the lag, gain and drift left in the residuals
    assert off["adequacy"]["misfit"] and "does not explain the data" in off["adequacy"]["warning"]


def test_buckets_are_a_ladder_of_per_octave_sizes_padding_by_less_than_one_part_in_per_octave():
    for per_octave in (1, 4, 8):
        sizes = [residuals.bucket(n, per_octave) for n in range(1, 5000)]
        for n, b in enumerate(sizes, start=1):
            assert n <= b < n * (1 + 1 / per_octave) or (n <= per_octave and b == n), (n, per_octave)
            assert residuals.bucket(b, per_octave) == b
        assert sizes == sorted(sizes)
        assert len({b for n, b in enumerate(sizes, start=1) if 2048 < n <= 4096}) == per_octave


def test_a_bucketed_problem_fits_as_the_campaign_and_serves_a_campaign_of_another_size(sensed, clean, tmp_path,
                                                                                     monkeypatch):
    """residuals.build(buckets=True) pads the grid and the batch (a padding run, as one-per-octave
    buckets give 3 runs -> 4), masked: the residuals, the Jacobian's columns of the real variables and
    the traces are those of the unpadded problem. A campaign a few samples shorter lands in the same
    buckets and evaluates with the program already traced (tdyn.programs), not a new one."""
    from tdyn import programs
    from tdyn.identify import report

    problem, x = sensed
    monkeypatch.setattr(residuals, "RUNS_PER_OCTAVE", 1)
    ds = dataset.load(clean)
    padded = residuals.build(ds, problem.base, problem.static.free, problem.static.sensor, buckets=True)
    C, R, N = problem.arrays.data.shape
    Cp, Rp, Np = padded.arrays.data.shape
    assert (Cp, Rp) == (C, residuals.bucket(R, 1)) and Rp > R and N < Np == residuals.bucket(N, 8)
    assert padded.names == problem.names and padded.n_data() == problem.n_data()
    r, J, y = residuals.evaluate(problem, x[None])
    rp, Jp, yp = residuals.evaluate(padded, x[None])
    assert Jp.shape[-1] == J.shape[-1] == x.size
    rows = lambda a, n_c, n_r, n: a[0, :C * Rp * Np].reshape(n_c, n_r, n, -1)[:, :R, :N]
    np.testing.assert_allclose(rows(rp[..., None], Cp, Rp, Np), r[0].reshape(C, R, N, 1), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rows(Jp, Cp, Rp, Np), J[0].reshape(C, R, N, -1), rtol=1e-7, atol=1e-7 * np.abs(J).max())
    assert np.sum(rp[0] ** 2) == pytest.approx(np.sum(r[0] ** 2), rel=1e-12)
    for key, a in report.traces(problem, y[0], x).items():
        b = report.traces(padded, yp[0], x)[key]
        assert a.shape == b.shape, key
        if a.dtype.kind == "f":
            np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9)

    shorter = tmp_path / "shorter"
    shorter.mkdir()
    for p in clean.iterdir():
        text = p.read_text()
        (shorter / p.name).write_text("\n".join(text.splitlines()[:-7]) + "\n" if p.suffix == ".csv" else text)
    other = residuals.build(dataset.load(shorter), problem.base, problem.static.free, problem.static.sensor,
                            buckets=True)
    assert other.n_steps < padded.n_steps and other.arrays.data.shape == padded.arrays.data.shape
    traced = set(programs._EXPORTED)
    residuals.evaluate(other, other.x0(np.array([[0.021]])))
    assert set(programs._EXPORTED) == traced
