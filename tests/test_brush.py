"""Brush tire on hard ground in series with the ground's shear (docs/model.md section 3.2.5)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from conftest import reference_vehicle
from tdyn import brush
from tdyn import ground as gr
from tdyn import tire as tr

REF = reference_vehicle()
GROUND, TIRE = REF.ground, REF.tire
W_STATIC = 39000.0
CONTACT = tr.contact(TIRE, W_STATIC)


def force(sx, sy, W=W_STATIC, tire=TIRE, ground=GROUND):
    return np.array(brush.shear_force(tire, ground, tr.contact(tire, W), sx, sy))


def test_zero_slip_gives_zero_force():
    assert np.all(force(0.0, 0.0) == 0.0)


@pytest.mark.parametrize("s", [1e-5, 0.01, 0.2, 3.0])
def test_force_is_odd_in_slip(s):
    for sx, sy in ((s, 0.0), (0.0, s), (s, -0.7 * s)):
        np.testing.assert_allclose(force(sx, sy), -force(-sx, -sy), rtol=1e-14, atol=0)


def test_small_slip_stiffness_is_tread_in_series_with_ground():
    """dF_x/ds_x at zero slip = 1/(1/C_t + 2K/(F_max X)), C_t = k_s W_ref (W/W_ref)^n_s; lateral with r_y C_t."""
    F_max = float(gr.max_traction(GROUND, CONTACT))
    C_g = F_max * float(CONTACT.X) / (2.0 * float(GROUND.K_m))
    k_s, n_s = float(TIRE.slip_stiffness_per_load), float(TIRE.slip_stiffness_load_exponent)
    W_ref, r_y = float(TIRE.reference_load_N), float(TIRE.lateral_stiffness_ratio)
    C_t = k_s * W_ref * (float(CONTACT.W) / W_ref) ** n_s
    series = lambda C: C * C_g / (C + C_g)
    Cx = jax.grad(lambda s: brush.shear_force(TIRE, GROUND, CONTACT, s, 0.0)[0])(0.0)
    Cy = jax.grad(lambda s: brush.shear_force(TIRE, GROUND, CONTACT, 0.0, s)[1])(0.0)
    assert float(Cx) == pytest.approx(series(C_t), rel=1e-9)
    assert float(Cy) == pytest.approx(series(r_y * C_t), rel=1e-9)


def test_stiff_ground_leaves_the_pure_brush_law():
    """K -> 0: F = F_max (1 - (1 - u)^3), u = C_t |s| / (3 F_max), Pacejka's parabolic-pressure brush."""
    stiff = dataclasses.replace(GROUND, K_m=jnp.asarray(1e-9))
    F_max = float(gr.max_traction(stiff, CONTACT))
    C_t = float(brush.tread_stiffness(TIRE, CONTACT.W)[0])
    for s in (0.001, 0.05, 0.2, 0.5):
        u = min(C_t * s / (3 * F_max), 1.0)
        assert force(s, 0.0, ground=stiff)[0] == pytest.approx(F_max * (1 - (1 - u) ** 3), rel=1e-7)


def test_full_slip_saturates_at_the_shear_strength_along_the_weighted_slip():
    F_max = float(gr.max_traction(GROUND, CONTACT))
    C_x, C_y = (float(c) for c in brush.slip_stiffness(TIRE, GROUND, CONTACT))
    s_sliding = 3.0 * F_max / C_x  # the slip where the whole patch slides
    for sx, sy in ((s_sliding * 1.01, 0.0), (-40.0, 0.0), (2 * s_sliding, 2 * s_sliding)):
        F = force(sx, sy)
        assert np.hypot(*F) == pytest.approx(F_max, rel=1e-12)
    assert np.hypot(*force(0.9 * s_sliding, 0.0)) < F_max
    F = force(2 * s_sliding, 2 * s_sliding)
    assert F[1] / F[0] == pytest.approx(C_y / C_x, rel=1e-12)


def test_shape_joins_with_zero_first_and_second_derivative_of_the_force():
    """F/F_max = 3u h(u): value, slope and curvature continuous at u = 1 (C2 join to full sliding)."""
    g = lambda u: 3.0 * u * brush.shape(u)
    for d in (g, jax.grad(g), jax.grad(jax.grad(g))):
        below, above = float(d(1.0 - 1e-7)), float(d(1.0 + 1e-7))
        assert below == pytest.approx(above, abs=1e-5)
    assert float(g(1.0)) == pytest.approx(1.0) and float(jax.grad(g)(0.0)) == pytest.approx(3.0)


def test_force_grows_monotonically_with_slip_and_stays_below_the_strength():
    s = np.linspace(0.0, 2.0, 401)
    F = np.array([force(x, 0.0)[0] for x in s])
    assert np.all(np.diff(F) >= -1e-9 * F[-1]) and F[-1] <= float(gr.max_traction(GROUND, CONTACT)) * (1 + 1e-12)


def test_slip_stiffness_grows_sublinearly_with_load():
    """With the exponent below 1 and the ground shear in series, C/W falls as the load rises."""
    C = [float(brush.slip_stiffness(TIRE, GROUND, tr.contact(TIRE, W))[0]) / W for W in (10e3, 39e3, 80e3)]
    assert C[0] > C[1] > C[2]


@pytest.mark.parametrize("W", [0.0, -500.0, 1e-3, 39000.0])
def test_finite_at_standstill_lifted_wheel_and_full_slip(W):
    """No NaN or inf in force or gradient at a lifted wheel, zero slip and full slip (double where)."""
    def f(sx, sy, W):
        return jnp.sum(jnp.stack(brush.shear_force(TIRE, GROUND, tr.contact(TIRE, W), sx, sy)))
    for sx, sy in ((0.0, 0.0), (1.0, 0.0), (-1.0, 0.3), (1e-12, 0.0)):
        g = jax.grad(f, argnums=(0, 1, 2))(sx, sy, W)
        assert np.isfinite(float(f(sx, sy, W))) and all(np.isfinite(float(x)) for x in g)


@pytest.mark.parametrize("sx,sy", [(0.003, 0.0), (0.05, -0.02), (0.4, 0.3)])
def test_gradients_match_finite_differences(sx, sy):
    """d(force)/d(slip, load, k_s, n_s, K) against central differences (jax.test_util.check_grads)."""
    def f(sx, sy, W, k_s, n_s, K):
        t = dataclasses.replace(TIRE, slip_stiffness_per_load=k_s, slip_stiffness_load_exponent=n_s)
        g = dataclasses.replace(GROUND, K_m=K)
        return jnp.stack(brush.shear_force(t, g, tr.contact(t, W), sx, sy))
    args = (sx, sy, W_STATIC, float(TIRE.slip_stiffness_per_load), float(TIRE.slip_stiffness_load_exponent),
            float(GROUND.K_m))
    check_grads(f, args, order=1, modes=("fwd", "rev"), eps=1e-6, rtol=1e-5)


def test_the_vehicle_file_selects_the_shear_law():
    """ground.shear = "janosi" gives the rigid-tread patch integral, "brush" this module."""
    from tdyn import vehicle

    c = tr.contact(TIRE, jnp.full(4, W_STATIC))
    omega = jnp.full(4, 3.0)
    vx, vy = jnp.full(4, 1.55), jnp.zeros(4)
    janosi = dataclasses.replace(REF, ground=dataclasses.replace(GROUND, shear="janosi"))
    _, _, Fb, _ = vehicle._tire_forces(REF, c, omega, vx, vy)
    _, _, Fj, _ = vehicle._tire_forces(janosi, c, omega, vx, vy)
    sx, sy = gr.slip(c.r_e, omega, vx, vy, REF.sim.v_eps_mps)
    np.testing.assert_allclose(Fb, brush.shear_force(TIRE, GROUND, c, sx, sy)[0], rtol=1e-14)
    np.testing.assert_allclose(Fj, gr.shear_force(GROUND, c, sx, sy)[0], rtol=1e-14)
    assert not np.allclose(Fb, Fj)
