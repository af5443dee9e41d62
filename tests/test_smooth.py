"""Gradient-safe helpers: values in their limits, finite gradients at the singular points."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from tdyn import smooth


def test_softplus_limits_and_overflow():
    w = 0.1
    assert float(smooth.softplus(10.0, w)) == pytest.approx(10.0, rel=1e-12)
    assert float(smooth.softplus(-10.0, w)) == pytest.approx(0.0, abs=1e-40)
    assert float(smooth.softplus(0.0, w)) == pytest.approx(w * np.log(2.0))
    assert np.isfinite(float(smooth.softplus(1e6, 1e-3)))


def test_smax_smin_bracket_the_true_extrema():
    a, b, w = 1.0, 1.2, 0.01
    assert max(a, b) <= float(smooth.smax(a, b, w)) <= max(a, b) + w * np.log(2) + 1e-12
    assert min(a, b) - w * np.log(2) - 1e-12 <= float(smooth.smin(a, b, w)) <= min(a, b)


@pytest.mark.parametrize("fn", [smooth.safe_sqrt, lambda x: smooth.safe_div(1.0, x), lambda x: smooth.safe_norm(jnp.stack([x, x]), 1e-6)])
def test_gradient_finite_at_zero(fn):
    g = jax.grad(lambda x: fn(x))(0.0)
    assert np.isfinite(float(g))


def test_safe_div_and_sqrt_values():
    assert float(smooth.safe_div(3.0, 2.0)) == 1.5
    assert float(smooth.safe_div(3.0, 0.0)) == 0.0
    assert float(smooth.safe_sqrt(4.0)) == 2.0
    assert float(smooth.safe_sqrt(-1.0)) == 0.0


@pytest.mark.parametrize("x", [-0.3, 0.0, 0.05, 2.0])
def test_check_grads(x):
    w = 0.1
    for fn in (lambda v: smooth.softplus(v, w), lambda v: smooth.smax(v, 0.1, w), lambda v: smooth.smin(v, 0.1, w),
               lambda v: smooth.sigmoid(v, w), lambda v: smooth.smooth_sign(v, w)):
        check_grads(fn, (x,), order=2, modes=("fwd", "rev"), eps=1e-6)
