"""Gradient-safe helpers (docs/model.md section 3, preamble). Physics modules call these, never a raw `x / v`.

Each branch that would produce a NaN gradient at a singular point uses the double-`where` pattern:
the unsafe operation only ever sees a safe argument, so its (discarded) gradient stays finite
(JAX FAQ, "gradients contain NaN where using where").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def softplus(x, w):
    """sp(x) = w * log(1 + exp(x / w)): a smooth max(x, 0) of width w, overflow-free."""
    return w * jax.nn.softplus(x / w)


def smax(a, b, w):
    """Smooth max(a, b) = b + sp(a - b); exceeds the true max by at most w*log(2)."""
    return b + softplus(a - b, w)


def smin(a, b, w):
    """Smooth min(a, b) = a - sp(a - b); falls below the true min by at most w*log(2)."""
    return a - softplus(a - b, w)


def sigmoid(x, w):
    """S(x / w) = 1 / (1 + exp(-x / w)): a smooth step of width w."""
    return jax.nn.sigmoid(x / w)


def smooth_sign(x, w):
    """x / sqrt(x^2 + w^2): a sign that is linear within |x| < w and differentiable at 0."""
    return x * jax.lax.rsqrt(x * x + w * w)


def safe_norm(v, eps, axis=-1):
    """|v|_e = sqrt(v.v + eps^2): a norm with a finite gradient at v = 0."""
    return jnp.sqrt(jnp.sum(v * v, axis=axis) + eps * eps)


def safe_sqrt(x, tiny=1e-12):
    """sqrt(x) for x >= tiny, 0 below, with a finite (zero) gradient where x <= tiny."""
    ok = x > tiny
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def safe_div(num, den, tiny=1e-12):
    """num / den where |den| > tiny, else 0, with finite gradients on both branches."""
    ok = jnp.abs(den) > tiny
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def safe_power(x, e, tiny=1e-30):
    """x**e for x >= 0, 0 where x <= tiny, with finite gradients in x and e there (double where)."""
    ok = x > tiny
    return jnp.where(ok, jnp.where(ok, x, 1.0) ** e, 0.0)
