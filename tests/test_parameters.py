"""Free parameters: transforms, bounds, priors, multistart samples (identify/parameters.py)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import reference_vehicle
from tdyn.identify import parameters as prm
from tdyn.params import CLASS_RANGES


def test_default_bounds_are_the_class_ranges():
    free = prm.parse_free(prm.DEFAULT_FREE)
    for f in free:
        assert (f.lo, f.hi) == CLASS_RANGES[f.name]
        assert f.transform == "logit"
    sand = prm.parse_free(prm.DEFAULT_FREE_BEKKER, "bekker")
    assert all((f.lo, f.hi) == prm.SOIL_RANGES[f.name] for f in sand)


def test_transform_round_trip_and_derivative():
    # parse_free keeps bounds inside each field's valid range (all finite); a library caller may
    # still give half-open or open bounds, which take the log and identity transforms.
    free = (*prm.parse_free(["ground.K_m"]), prm.Free("ground.f_r", 0.0, math.inf),
            prm.Free("body.cog_y_m", -math.inf, math.inf))
    assert [f.transform for f in free] == ["logit", "log", "none"]
    theta = np.array([0.0123, 0.031, -0.07])
    u = prm.to_u(free, theta)
    np.testing.assert_allclose(prm.to_theta(free, jnp.asarray(u)), theta, rtol=1e-12)
    d = prm.dtheta_du(free, u)
    auto = jax.jacfwd(lambda x: prm.to_theta(free, x))(jnp.asarray(u)).diagonal()
    np.testing.assert_allclose(d, auto, rtol=1e-12)


def test_every_u_maps_inside_the_bounds():
    free = prm.parse_free(prm.DEFAULT_FREE)
    lo, hi = prm.bounds(free)
    u = np.random.default_rng(0).normal(0.0, 30.0, (200, len(free)))
    theta = np.asarray(prm.to_theta(free, jnp.asarray(u)))
    assert np.all(theta >= lo) and np.all(theta <= hi)


@pytest.mark.parametrize("spec, message", [
    (["ground.K"], "unknown vehicle field"),
    (["ground.K_m", "ground.K_m"], "named twice"),
    (["ground.K_m=0.04:0.01"], "LO < HI"),
    (["ground.K_m=a:b"], "two numbers"),
    (["sim.dt_s"], "not physical"),
])
def test_bad_free_specs_are_refused(spec, message):
    with pytest.raises(prm.FreeError, match=message):
        prm.parse_free(spec)


def test_priors_attach_to_free_parameters_only():
    free = prm.parse_free(["ground.f_r"], priors=["ground.f_r=0.02:0.005"])
    assert (free[0].prior_mean, free[0].prior_sd) == (0.02, 0.005)
    with pytest.raises(prm.FreeError, match="not a free parameter"):
        prm.parse_free(["ground.f_r"], priors=["ground.K_m=0.01:0.001"])
    with pytest.raises(prm.FreeError, match="SD > 0"):
        prm.parse_free(["ground.f_r"], priors=["ground.f_r=0.02:0"])


def test_halton_fills_the_cube_evenly():
    h = prm.halton(256, 3)
    assert h.shape == (256, 3) and np.all((h > 0) & (h < 1))
    counts = np.histogramdd(h, bins=(4, 4, 4))[0]  # 4 per cell if perfectly even
    assert counts.min() >= 2 and counts.max() <= 6


def test_multistart_starts_at_the_vehicle_then_spreads_over_the_bounds():
    params = reference_vehicle()
    free = prm.parse_free(prm.DEFAULT_FREE)
    X = prm.multistart(free, params, 16)
    np.testing.assert_allclose(X[0], prm.interior(free, prm.start(free, params)))
    lo, hi = prm.bounds(free)
    inner = (X[1:] - lo) / (hi - lo)
    assert np.all((inner >= 0.05) & (inner <= 0.95))
    assert np.all(inner.max(axis=0) - inner.min(axis=0) > 0.6)  # every coordinate spread out
