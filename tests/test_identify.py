"""Identification end to end on steady datasets (cheap: one steady solve per point): recovery of a
known truth, identifiability of a lumped pair, checkpoint and resume, the seed study's numbers."""

import csv
import dataclasses
import json
import math

import jax

import numpy as np
import pytest

from conftest import ROOT, write_toml
from tdyn.identify import dataset, fit_state, lm, optimize, parameters as prm, residuals, uncertainty
from tdyn.identify.job import FitConfig, prepare
from tdyn import cli
from tdyn.params import CLASS_RANGES, load_vehicle, read_toml

# Operating points: the CoG along the wheelbase (LoR 3:7 .. 7:3) and a 600 kg block front and rear.
LOR_X_M = (0.84, 1.4, 1.96)
BLOCK_X_M = (0.2, 2.6)


def steady_dataset(folder, vehicle, truth: dict, targets=("front_axle_torque_Nm", "rear_axle_torque_Nm")):
    """A steady dataset whose targets are the model's values at `truth` (dotted field -> value)."""
    folder.mkdir(parents=True, exist_ok=True)
    runs = {"lor": ("body.cog_x_m", [[x] for x in LOR_X_M]),
            "block": ("added_mass_kg,added_x_m,added_h_m", [[600.0, x, 1.2] for x in BLOCK_X_M])}
    for rid, (cols, rows) in runs.items():
        with open(folder / f"{rid}.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["point", *cols.split(","), *targets])
            w.writerows([[f"p{i}", *row, *[0.0] * len(targets)] for i, row in enumerate(rows)])
    (folder / "dataset.toml").write_text(
        f'name = "steady"\nvehicle = "{vehicle}"\nsynthetic = true\nsigma_Nm = 10.0\n'
        + "".join(f'\n[[run]]\nid = "{rid}"\nfile = "{rid}.csv"\nprotocol = "steady"\n' for rid in runs))
    ds = dataset.load(folder)
    params = load_vehicle(ds.vehicle)
    free = prm.parse_free(list(truth))
    problem = residuals.build(ds, params, free)
    _, y = residuals.evaluate(problem, problem.x0(np.array(list(truth.values()))), with_jacobian=False)
    k = 0
    for rid, (cols, rows) in runs.items():
        with open(folder / f"{rid}.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["point", *cols.split(","), *targets])
            for i, row in enumerate(rows):
                w.writerow([f"p{i}", *row, *(repr(float(y[0, c, k + i, 0])) for c in range(len(targets)))])
        k += len(rows)
    return folder


TRUTH = {"ground.K_m": 0.021, "tire.eta_r": 0.27, "ground.f_r": 0.023}


@pytest.fixture(scope="module")
def steady_problem(tmp_path_factory):
    folder = steady_dataset(tmp_path_factory.mktemp("steady"), ROOT / "data/ewh35/vehicle.toml", TRUTH)
    return prepare(folder, FitConfig(free=tuple(TRUTH)))


def test_noise_free_steady_fit_recovers_the_truth(steady_problem):
    problem, X0 = steady_problem
    state, r, J, _ = optimize.run(problem, X0, optimize.Options())
    theta = np.asarray(prm.to_theta(problem.static.free, state.x[0, :problem.n_phys]))
    np.testing.assert_allclose(theta, list(TRUTH.values()), rtol=1e-6)
    assert state.reason[0] in ("step", "cost", "gradient")
    a = uncertainty.analyse(problem, state.x[0], r[0], J[0])
    assert a["covariance_method"] == "iid" and a["dof"] == 10 - 3
    # Straight steady points see K and eta_r mostly through one combination (both set how much slip
    # a torque costs): at 10 N m noise that combination is poorly determined, f_r is not.
    ident = a["identifiability"]
    assert [d["status"] for d in ident["directions"]] == ["determined", "determined", "poorly determined"]
    assert ident["poorly_determined"] == ["ground.K_m", "tire.eta_r"]


def test_resumed_fit_ends_where_the_uninterrupted_fit_ends(steady_problem, tmp_path):
    problem, X0 = steady_problem
    whole, *_ = optimize.run(problem, X0, optimize.Options(), tmp_path / "a.json")
    optimize.run(problem, X0, optimize.Options(max_iterations=2), tmp_path / "b.json")
    assert json.loads((tmp_path / "b.json").read_text())["iteration"] == 2
    resumed, *_ = optimize.run(problem, X0, optimize.Options(), tmp_path / "b.json", resume=True)
    assert resumed.iteration == whole.iteration
    np.testing.assert_array_equal(resumed.x, whole.x)
    assert resumed.reason == whole.reason


def test_the_fit_state_is_an_immutable_pytree_and_a_step_returns_a_new_one(steady_problem):
    problem, X0 = steady_problem
    optimizer = lm.levenberg_marquardt(problem, optimize.Options())
    state = optimizer.init(fit_state.start(X0, 1e-3))
    before = jax.tree.map(np.copy, state)
    after = optimizer.step(state)
    assert (state.iteration, after.iteration) == (0, 1) and after.history.shape == (2, 1)
    jax.tree.map(np.testing.assert_array_equal, state, before)  # the step left its argument alone
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.iteration = 3
    back = fit_state.FitState.from_json(json.loads(json.dumps(after.to_json("key"))))
    for name in ("x", "lam", "nu", "cost", "done", "history"):  # exact float round trips
        np.testing.assert_array_equal(getattr(back, name), getattr(after, name))
    assert back.reason == after.reason and back.iteration == after.iteration


def test_resume_refuses_a_checkpoint_of_another_fit(steady_problem, tmp_path):
    problem, X0 = steady_problem
    optimize.run(problem, X0, optimize.Options(max_iterations=1), tmp_path / "c.json")
    with pytest.raises(optimize.ResumeError, match="different fit"):
        optimize.run(problem, X0 * 1.01, optimize.Options(), tmp_path / "c.json", resume=True)
    with pytest.raises(optimize.ResumeError, match="no checkpoint"):
        optimize.run(problem, X0, optimize.Options(), tmp_path / "none.json", resume=True)


def test_multistart_from_spread_starts_reaches_one_optimum(steady_problem):
    problem, _ = steady_problem
    params = problem.base
    X0 = problem.x0(prm.multistart(problem.static.free, params, 8))
    state, *_ = optimize.run(problem, X0, optimize.Options())
    theta = np.asarray(prm.to_theta(problem.static.free, state.x[:, :problem.n_phys]))
    assert np.sum(optimize.same_optimum(state, theta)) >= 7


@pytest.mark.parametrize("optimizer", ["adam", "lbfgs"])
def test_optax_optimizers_reduce_the_cost(steady_problem, optimizer):
    problem, X0 = steady_problem
    state, *_ = optimize.run(problem, X0, optimize.Options(optimizer=optimizer, max_iterations=15))
    assert state.cost[0] < 0.5 * state.history[0][0]
    assert state.reason[0] in ("max_iterations", "cost", "gradient")


def test_lumped_bekker_moduli_are_named(tmp_path):
    vehicle = write_toml(tmp_path / "sand.toml", read_toml(ROOT / "data/ewh35/vehicle-sand.toml"))
    truth = {"ground.k_c_N_per_m_n1": 102e3, "ground.k_phi_N_per_m_n2": 5301e3, "ground.n": 0.79}
    folder = steady_dataset(tmp_path / "ds", vehicle, truth)
    problem, X0 = prepare(folder, FitConfig(free=tuple(truth)))
    state, r, J, _ = optimize.run(problem, X0, optimize.Options())
    ident = uncertainty.analyse(problem, state.x[0], r[0], J[0])["identifiability"]
    weak = [d for d in ident["directions"] if d["status"] != "determined"]
    assert weak, "k_c and k_phi act through k_c/b + k_phi: a direction must be poorly determined"
    assert {"ground.k_c_N_per_m_n1", "ground.k_phi_N_per_m_n2"} <= set(ident["poorly_determined"])
    assert any("k_c/b + k_phi" in n for n in ident["notes"])


def _ar1(rng, rho, n):
    e = rng.standard_normal(n)
    x = np.zeros(n)
    for k in range(1, n):
        x[k] = rho * x[k - 1] + e[k]
    return x / x.std()


def _andrews(rho, share, n):
    """Andrews' Bartlett bandwidth for white noise plus an AR(1) part (uncertainty.bandwidth's formula)."""
    s0 = 1 - share + share * (1 + rho) / (1 - rho)
    s1 = 2 * share * rho / (1 - rho) ** 2
    return 1.1447 * ((s1 / s0) ** 2 * n) ** (1 / 3)


@pytest.mark.parametrize("share", [0.3, 0.7, 1.0])
def test_hac_bandwidth_is_andrews_plug_in_for_white_plus_ar1_whatever_the_white_share(share):
    """The rule recovers the bandwidth of the process it models (to the sampling noise of a1 and a2),
    and diluting the correlated part with white noise barely moves it: the old last-lag-above-0.05
    rule jumped between a few samples and hundreds when the disturbance got quieter."""
    rng = np.random.default_rng(1)
    runs = [np.sqrt(share) * _ar1(rng, 0.95, 4000) + np.sqrt(1 - share) * rng.standard_normal(4000) for _ in range(4)]
    B = uncertainty.bandwidth(runs)
    assert B == pytest.approx(_andrews(0.95, share, 16000), rel=0.15)
    assert B == pytest.approx(_andrews(0.95, 1.0, 16000), rel=0.2)


def test_hac_bandwidth_of_white_residuals_is_about_zero_and_capped_for_persistent_ones():
    rng = np.random.default_rng(2)
    assert uncertainty.bandwidth([rng.standard_normal(4000)]) <= 2
    assert uncertainty.bandwidth([np.zeros(100)]) == 0
    assert uncertainty.bandwidth([_ar1(rng, 0.9999, 4000)]) == uncertainty.MAX_LAG


def test_hac_bandwidth_is_stable_for_synths_road_disturbance_under_a_quieter_road():
    """synth's band-limited road noise (0.5-3 Hz, 20 Hz log) plus white noise: halving the road's share,
    as a faster proposed run does to a campaign's runs through synth's speed scale, moves the bandwidth
    by under a third (the band-limited noise is not quite AR(1)), new noise draws by under 15 %; the
    old rule (the last lag with |acf| >= 0.05) gave 13 to 310 samples on similar draws."""
    from tdyn.identify import synth

    def runs(seed, road):
        rng = np.random.default_rng(seed)
        return [road * synth.band_noise(rng, 1200, [0.5, 3.0], 20.0) + rng.standard_normal(1200) for _ in range(9)]

    loud = [uncertainty.bandwidth(runs(s, 2.0)) for s in range(3)]
    quiet = [uncertainty.bandwidth(runs(s, 2.0 / np.sqrt(2.0))) for s in range(3)]
    assert max(loud) <= 1.15 * min(loud) and max(quiet) <= 1.15 * min(quiet), (loud, quiet)
    assert max(loud + quiet) <= 1.35 * min(loud + quiet), (loud, quiet)
    assert min(loud + quiet) >= 10


def test_hac_score_covariance_is_the_bartlett_sum():
    rng = np.random.default_rng(1)
    J = rng.standard_normal((50, 2))
    r = rng.standard_normal(50)
    S = uncertainty.score_covariance([J], [r], 2)
    g = J * r[:, None]
    direct = g.T @ g + sum((1 - lag / 3) * (g[:-lag].T @ g[lag:] + g[lag:].T @ g[:-lag]) for lag in (1, 2))
    np.testing.assert_allclose(S, direct, rtol=1e-12)


@pytest.fixture(scope="module")
def paper_fit(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert cli.main(["fit", str(ROOT / "data/paper2019"), "--out", str(out)]) == 0
    return out, json.loads((out / "fit.json").read_text())


def test_paper2019_fit_reproduces_the_published_numbers(paper_fit):
    out, fit_ = paper_fit
    tr = np.load(out / "traces.npz")
    labels = [str(s) for s in tr["labels"]]
    model, meas, mask = tr["model"][..., 0], tr["measured"][..., 0], tr["mask"][..., 0] > 0
    for j, lab in enumerate(labels):
        for c in range(model.shape[0]):
            if not mask[c, j]:
                continue
            if lab.startswith("lor-sweep"):
                assert abs(model[c, j] / meas[c, j] - 1) < 0.05, (lab, c, model[c, j], meas[c, j])
            else:
                assert abs(model[c, j] - meas[c, j]) < 50.0, (lab, model[c, j], meas[c, j])
    for name, p in fit_["parameters"].items():
        lo, hi = CLASS_RANGES[name]
        assert lo <= p["estimate"] <= hi, name


def test_paper2019_report_says_what_the_numbers_do_not_determine(paper_fit, capsys):
    out, fit_ = paper_fit
    assert fit_["dof"] < 0 and all(p["stderr"] is None for p in fit_["parameters"].values())
    ident = fit_["identifiability"]
    assert sum(d["status"] != "determined" for d in ident["directions"]) >= 1
    assert ident["poorly_determined"]
    assert cli.main(["report", str(out)]) == 0
    text = capsys.readouterr().out
    assert "not determined by the data alone" in text
    fitted = load_vehicle(out / "fitted_vehicle.toml")
    assert math.isclose(float(fitted.ground.K_m), fit_["parameters"]["ground.K_m"]["estimate"], rel_tol=1e-12)
    for f in ("measured_vs_model.png", "residuals.png", "cost.png", "correlation.png"):
        assert (out / f).stat().st_size > 10_000
