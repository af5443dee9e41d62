"""Experiment design (identify/candidates.py, information.py, design.py, design_job.py; docs/model.md section 6.8):
the statistics against a linear-Gaussian toy, the candidate files' refusals, and one small design end to end."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tdyn.identify import candidates, dataset, design, information

from conftest import ROOT

P = 3


def _toy(n_runs=12, seed=0):
    """A linear-Gaussian model y = X theta + e, e ~ N(0, sigma^2): run r has rows X_r [10, P]."""
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n_runs, 10, P)) * rng.uniform(0.2, 2.0, (n_runs, 1, P))
    return X, 0.5


def _criterion(kind="d", targets=None):
    return design.Criterion(kind, np.ones((1, P)), targets)


def test_log_det_of_spd_matrices_matches_numpy_over_a_batch_and_a_wide_scale_range():
    """design.logdet_spd (elimination without pivoting, in jnp) against the sum of the log eigenvalues
    of SPD matrices built from them, spanning 1e-8..1e4 (a covariance before and after informative
    runs), and against LAPACK's slogdet: both within the rounding of a condition number of 1e12."""
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.standard_normal((5, 7, 7)))
    eig = 10.0 ** rng.uniform(-8, 4, (5, 7))
    M = Q @ (eig[..., None] * np.swapaxes(Q, -1, -2))
    M = 0.5 * (M + np.swapaxes(M, -1, -2))
    ours = np.asarray(design.logdet_spd(jnp.asarray(M)))
    np.testing.assert_allclose(ours, np.log(eig).sum(axis=1), rtol=0, atol=1e-4)
    np.testing.assert_allclose(ours, np.linalg.slogdet(M)[1], rtol=0, atol=1e-4)


def test_fisher_information_of_a_linear_gaussian_model_is_JtJ_over_sigma2_and_its_inverse_the_covariance():
    X, sigma = _toy()
    J = X / sigma  # residual rows weighted by 1 / sigma, as residuals.py builds them
    model = information.Model(None, (None,) * P, np.zeros((1, P)), False, False, sigma,
                              {"white_Nm": sigma, "road_Nm": 0.0, "road_band_Hz": [0.5, 3.0]}, 0.01, 0.01, 1.0)
    A, D = information.moments(model, jnp.asarray(J), jnp.zeros(X.shape[:2]), jnp.ones(X.shape[:2]), jnp.ones(X.shape[:2]))
    S = information.score(model, A, D)
    A_total = np.asarray(A).sum(axis=0)
    np.testing.assert_allclose(A_total, sum(x.T @ x for x in X) / sigma**2, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(S), np.asarray(A), rtol=1e-12)  # white noise at sigma: B = A
    C = np.asarray(design.covariance(A_total[None], A_total[None]))[0]
    np.testing.assert_allclose(C, np.linalg.inv(A_total), rtol=1e-6)
    # Monte Carlo: least squares over noise draws has that covariance.
    rng = np.random.default_rng(1)
    Xs = X.reshape(-1, P)
    est = [np.linalg.lstsq(Xs, sigma * rng.standard_normal(len(Xs)), rcond=None)[0] for _ in range(4000)]
    np.testing.assert_allclose(np.cov(np.array(est).T), C, rtol=0.1, atol=0.1 * np.abs(C).max())


def test_profiling_out_the_offset_equals_the_schur_complement():
    X, sigma = _toy(1)
    J = X[0] / sigma
    model = information.Model(None, (None,) * P, np.zeros((1, P)), False, True, sigma,
                              {"white_Nm": sigma, "road_Nm": 0.0, "road_band_Hz": [0.5, 3.0]}, 0.01, 0.01, 1.0)
    A, _ = information.moments(model, jnp.asarray(J[None]), jnp.zeros((1, 10)), jnp.ones((1, 10)), jnp.ones((1, 10)))
    full = np.concatenate([J, np.ones((10, 1)) / sigma], axis=1)
    F = full.T @ full
    np.testing.assert_allclose(np.linalg.inv(np.asarray(A)[0]), np.linalg.inv(F)[:P, :P], rtol=1e-9)


def test_idle_samples_cut_from_the_rollout_give_the_information_of_the_whole_log():
    """A run's idle phase is not simulated (information._standing): its rows are zero (the machine
    stands) but count in the offset's mean; the moments of the cut log with those samples counted
    equal the moments of the whole log, road term included."""
    X, sigma = _toy(1)
    J, k = X[0] / sigma, 7
    noise = {"white_Nm": sigma, "road_Nm": 2.0 * sigma, "road_band_Hz": [0.5, 3.0]}
    model = information.Model(None, (None,) * P, np.zeros((1, P)), True, True, sigma, noise, 0.05, 0.01, 1.0)
    speed = np.linspace(0.2, 1.0, 10)[None]
    y = np.linspace(-1.0, 2.0, 10)[None]
    cut = information.moments(model, jnp.asarray(J[None]), jnp.asarray(y), jnp.ones((1, 10)), jnp.asarray(speed), k)
    pad = lambda a: np.concatenate([np.zeros((1, k) + a.shape[2:]), a], axis=1)
    whole = information.moments(model, jnp.asarray(pad(J[None])), jnp.asarray(pad(y)), jnp.ones((1, 10 + k)),
                                jnp.asarray(pad(speed)))
    for a, b in zip(cut, whole):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-12)
    plain = information.moments(model, jnp.asarray(J[None]), jnp.asarray(y), jnp.ones((1, 10)), jnp.asarray(speed))
    assert not np.allclose(np.asarray(plain[0]), np.asarray(cut[0]))  # the idle samples do count


def test_idle_rows_are_zero_on_level_ground_and_not_on_a_grade_so_only_level_idle_is_cut():
    """The premise of the idle cut, on the fit's own Jacobian of whole logs: at idle on level ground
    the rows of J vanish (the machine stands), on an 8 % grade they do not (the drive holds it against
    the slope, and the held torque depends on the load split and radii), so a run on a grade is
    simulated whole; cutting it gave grade runs' information 0.45-1.4 times the fit's."""
    from tdyn.identify import design_job

    short = {"protocol": "straight", "idle_s": 2.0, "ramp_s": 2.0, "pedal": 0.4}
    space = candidates.space([{**short, "grade_pct": [0.0, 8.0]}], "test")
    config = design_job.DesignConfig(runs=1, refine_steps=0, free=("ground.K_m", "body.cog_x_m"), dt_s=0.05)
    model, cands, _, _ = design_job.prepare(ROOT / "data/ewh35/vehicle.toml", space, config)
    runs = [c.run for c in cands]
    problem = information._problem(model, runs, [4.0, 4.0])
    _, J, _ = information.residuals.evaluate(problem, problem.x0(model.thetas))
    C, R, N = np.asarray(problem.arrays.mask).shape
    rows = np.abs(J[0].reshape(C, R, N, -1)[0])  # the torque channel's rows
    idle = int(round(2.0 / 0.05))
    level, grade = (rows[j, :idle].max() / rows[j].max() for j in range(2))
    assert level < 1e-4 and grade > 0.1, (level, grade)
    assert information._standing(runs[0], 4.0, 0.05)[2] == idle
    assert information._standing(runs[1], 4.0, 0.05)[2] == 0


def _infos(X, sigma):
    A = np.einsum("rnp,rnq->rpq", X, X)[None] / sigma**2
    return A, A.copy()


@pytest.mark.parametrize("bandwidth", [None, 20])
def test_road_term_is_the_expected_score_covariance_of_synths_noise_under_the_fits_estimator(bandwidth):
    """synth's road disturbance (band-limited unit noise scaled by |v| / v_max): the predicted score
    covariance is the covariance of the score over noise draws (no bandwidth), and with a bandwidth
    the mean of the fit's Newey-West estimate (uncertainty.score_covariance) at that bandwidth."""
    from tdyn.identify import synth, uncertainty

    N, dt, sigma, rho, band = 400, 0.05, 20.0, 40.0, [0.5, 3.0]
    t = np.arange(N) * dt
    J = np.stack([np.sin(0.3 * t), np.cos(0.11 * t) + 0.2], axis=1) / sigma
    speed = np.minimum(t / 8.0, 1.0) * 1.3
    model = information.Model(None, (None,) * 2, np.zeros((1, 2)), False, False, sigma,
                              {"white_Nm": 0.0, "road_Nm": rho, "road_band_Hz": band}, dt, dt, 1.3, bandwidth)
    S = information.score(model, *information.moments(model, jnp.asarray(J[None]), jnp.zeros((1, N)), jnp.ones((1, N)),
                                                      jnp.asarray(speed[None])))
    rng = np.random.default_rng(3)
    draws = [rho * speed / 1.3 * synth.band_noise(rng, N, band, 1.0 / dt) / sigma for _ in range(3000)]
    if bandwidth is None:
        g = np.array([J.T @ r for r in draws])
        expected = g.T @ g / len(draws)
    else:
        expected = np.mean([uncertainty.score_covariance([J], [r], bandwidth) for r in draws], axis=0)
    np.testing.assert_allclose(np.asarray(S)[0], expected, rtol=0.08, atol=0.08 * np.abs(expected).max())


def test_greedy_d_optimal_picks_decrease_log_det_with_diminishing_gains():
    X, sigma = _toy()
    A, B = _infos(X, sigma)
    base = np.eye(P)[None] * 0.1
    steps = design.greedy(_criterion("d"), base, base, A, B, 6)
    values = [s["value"] for s in steps]
    gains = [s["gain"] for s in steps]
    assert all(g > 0 for g in gains) and np.all(np.diff(values) < 0)
    assert np.all(np.diff(gains) <= 1e-12)  # log det is submodular in the information: greedy gains shrink
    # the first pick is the best single run
    single = design.values(_criterion("d"), np.moveaxis(base[:, None] + A, 1, 0), np.moveaxis(base[:, None] + B, 1, 0))
    assert steps[0]["index"] == int(np.argmin(single))
    assert len({s["index"] for s in steps}) == 6


def test_targeted_criterion_prefers_runs_that_see_the_target():
    X = np.zeros((3, 10, P))
    X[0, :, 0] = 1.0  # sees parameter 0 only
    X[1, :, 1] = 1.0
    X[2, :, 2] = 1.0
    A, B = _infos(X, 1.0)
    base = np.eye(P)[None] * 0.01
    for i in range(P):
        target = np.eye(P)[i:i + 1]
        steps = design.greedy(_criterion("target", target), base, base, A, B, 1)
        assert steps[0]["index"] == i


def test_criterion_gradient_matches_finite_differences():
    X, sigma = _toy(3)
    A, _ = _infos(X, sigma)
    base = A[:, 0]
    for kind, targets in (("d", None), ("a", None), ("target", np.array([[1.0, -1.0, 0.0]]))):
        crit = _criterion(kind, targets)
        f = lambda s: design.value(crit, base + s * A[:, 1], base + s * A[:, 1])
        g = float(jax.grad(f)(0.7))
        h = 1e-5
        assert g == pytest.approx((float(f(0.7 + h)) - float(f(0.7 - h))) / (2 * h), rel=1e-6)


def test_refinement_raises_the_information_and_stays_in_range():
    """A run whose information grows towards z = 0.8 of its range: the refinement moves there and not out of [0, 1]."""
    X, sigma = _toy(2)
    A, _ = _infos(X, sigma)
    rest = A[:, 0]
    shape = jnp.asarray(A[0, 1])
    info = lambda z: ((1.0 + 4.0 * jnp.exp(-20.0 * (z[0] - 0.8) ** 2)) * shape[None],) * 2
    z, v, first, kept = design.refine(_criterion("d"), rest, rest, info, np.array([0.3]), steps=12)
    assert v < first and kept > 0
    assert 0.0 <= z[0] <= 1.0 and abs(z[0] - 0.8) < 0.1
    z, *_ = design.refine(_criterion("d"), rest, rest, lambda z: ((1.0 + 3.0 * z[0]) * shape[None],) * 2,
                          np.array([0.9]), steps=6)
    assert z[0] == 1.0  # pushed onto the bound, not past it
    z, v, first, kept = design.refine(_criterion("d"), rest, rest, lambda z: ((1.0 + 3.0 * z[0]) * shape[None],) * 2,
                                      np.array([1.0]), steps=6)
    assert z[0] == 1.0 and kept == 0 and v == first  # the optimum at the bound: no component left to move


def test_refinement_gradient_through_the_rollouts_matches_finite_differences():
    """information.traced, the information of a candidate as a function of its continuous settings
    (a steering cycle's radius and pedal) through the fit's rollouts: at the unrefined settings its
    criterion is the ranked information's, and the refinement's gradient of the criterion through it
    (design.value_and_gradient) matches central differences of its values. One free parameter, so the
    criterion is a function of the information's one entry and its score's. The finite differences
    take the values of the same program, which compiles once. The radius's steer angles once broke
    under the refinement's jit."""
    from tdyn.identify import design_job

    short = {"idle_s": 1.0, "ramp_s": 2.0, "straight_s": 0.5, "steer_ramp_s": 0.5, "circle_s": 1.0, "stop_s": 0.5}
    space = candidates.space([{"protocol": "fws", "radius_m": {"lo": 5.0, "hi": 8.0, "n": 2},
                               "pedal": {"lo": 0.3, "hi": 0.5, "n": 2}, **short}], "test")
    config = design_job.DesignConfig(runs=1, refine_steps=0, free=("body.cog_x_m",), dt_s=0.05)
    model, cands, _, criterion = design_job.prepare(ROOT / "data/ewh35/vehicle.toml", space, config)
    model = dataclasses.replace(model, speed_max=1.5)
    c = cands[0]
    keys = information.refinable(c)
    assert keys == ("pedal", "radius_m")
    info = information.traced(model, c, keys)
    v0 = np.array([c.settings[k] for k in keys])
    A, D, _ = information.information(model, [c.run], [information.duration_s(c.run)], progress=False)
    assert A.shape[-2:] == (1, 1)
    ranked = design.value(criterion, jnp.asarray(A[:, 0]), information.score(model, A, D)[:, 0])
    both = design.value_and_gradient(lambda v: design.value(criterion, *info(v)))
    value, g = both(jnp.asarray(v0))
    g = np.asarray(g)
    assert float(value) == pytest.approx(float(ranked), rel=1e-8)
    step = 1e-4 * v0
    fd = [(float(both(jnp.asarray(v0 + step * e))[0]) - float(both(jnp.asarray(v0 - step * e))[0])) / (2 * step[i])
          for i, e in enumerate(np.eye(2))]
    assert np.all(np.abs(g) > 0)
    np.testing.assert_allclose(g, fd, rtol=1e-3)


def test_candidate_grids_and_ranges():
    space = candidates.space([{"protocol": ["fws", "4ws"], "radius_m": {"lo": 4.7, "hi": 10.0, "n": 3}, "pedal": 0.4},
                              candidates.parse_spec("protocol=straight block_mass_kg=600 block_x_m=0.2,2.6")], "test")
    assert len(space) == 8
    assert [c.run.protocol for c in space[:3]] == ["fws"] * 3
    assert space[0].ranges == {"radius_m": (4.7, 10.0)} and space[0].run.settings["radius_m"] == 4.7
    assert space[-1].run.added_mass[0]["x_m"] == 2.6 and space[-1].ranges == {}
    assert len({c.run.id for c in space}) == 8


@pytest.mark.parametrize("text, words", [
    ('[[family]]\nprotocol = "steady"\n', ["family 1", "protocol", "straight, fws, 4ws"]),
    ('[[family]]\nprotocol = "fws"\nradius_m = 2000.0\n', ["family 1", "radius_m = 2000", "[1, 1000]"]),
    ('[[family]]\nprotocol = "fws"\nradius_m = {lo = 9.0, hi = 5.0, n = 3}\n', ["radius_m", "lo < hi"]),
    ('[[family]]\nprotocol = "straight"\npedal = 1.5\n', ["pedal = 1.5", "[0, 1]"]),
    ('[[family]]\nprotocol = "straight"\nspeed = 3\n', ["unknown setting 'speed'"]),
    ('[[family]]\nprotocol = "fws"\n', ["needs radius_m"]),
    ('[[family]]\nprotocol = "straight"\nblock_mass_kg = -5\n', ["block_mass_kg = -5"]),
    ('[[family]]\nprotocol = "straight"\nradius_m = 5.0\n', ["radius_m applies to protocol fws or 4ws"]),
    ('[[run]]\n', ["unknown field 'run'"]),
    ('protocol = [', ["malformed TOML"]),
])
def test_bad_candidate_files_are_one_line_naming_file_and_field(tmp_path, text, words):
    path = tmp_path / "cands.toml"
    path.write_text(text)
    with pytest.raises(candidates.CandidateError) as err:
        candidates.read(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg
    for w in words:
        assert w in msg


def test_bad_candidate_file_through_the_cli(tmp_path):
    path = tmp_path / "cands.toml"
    path.write_text('[[family]]\nprotocol = "fws"\nradius_m = [0.5]\n')
    done = subprocess.run([sys.executable, "-m", "tdyn", "design", str(ROOT / "data/ewh35/vehicle.toml"), "--candidates",
                           str(path), "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert done.returncode == 2 and done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "radius_m = 0.5" in lines[0] and "[1, 1000]" in lines[0] and str(path) in lines[0]
    assert not (tmp_path / "out").exists()


def test_design_end_to_end_writes_a_skeleton_that_synth_and_load_read(tmp_path):
    """A small design from scratch on short runs; its dataset.toml is a programme for synth and, once
    simulated, a dataset that loads."""
    short = "idle_s=1 ramp_s=2 straight_s=0.5 steer_ramp_s=0.5 circle_s=1 stop_s=0.5"
    argv = [sys.executable, "-m", "tdyn", "design", str(ROOT / "data/ewh35/vehicle.toml"),
            "--candidate", f"protocol=fws,4ws radius_m=4.7,8.8 {short}",
            "--candidate", f"protocol=straight block_mass_kg=0,600 block_x_m=2.6 {short}",
            "--free", "ground.K_m", "ground.f_r", "body.cog_x_m", "--runs", "3", "--refine-steps", "0",
            "--out", str(tmp_path / "plan")]
    done = subprocess.run(argv, capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    res = json.loads((tmp_path / "plan" / "design.json").read_text())
    assert len(res["runs"]) == 3 and res["candidates"] == 6
    gains = [r["gain"] for r in res["runs"]]
    assert all(g > 0 for g in gains)
    w = [r["ci95_width"]["ground.K_m"] for r in res["runs"]]
    assert w[2] <= w[0]
    assert (tmp_path / "plan" / "intervals.png").stat().st_size > 1000
    programme = dataset.programme(tmp_path / "plan" / "dataset.toml")
    assert [t["id"] for t in programme] == [r["run"] for r in res["runs"]]
    synth = subprocess.run([sys.executable, "-m", "tdyn", "synth", str(ROOT / "data/ewh35/vehicle.toml"), "--truth",
                            str(ROOT / "data/ewh35/campaign/truth.toml"), "--programme",
                            str(tmp_path / "plan" / "dataset.toml"), "--rate-hz", "20", "--out", str(tmp_path / "sim")],
                           capture_output=True, text=True)
    assert synth.returncode == 0, synth.stderr
    assert len(dataset.load(tmp_path / "sim").runs) == 3
