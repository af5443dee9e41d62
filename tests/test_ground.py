"""Janosi-Hanamoto shear over the patch, combined slip, resistance (docs/model.md section 3.2)."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy import integrate

from conftest import on_lete_sand, reference_vehicle
from tdyn import ground as gr
from tdyn import tire as tr

REF = reference_vehicle()
GROUND, TIRE = REF.ground, REF.tire
CONTACT = tr.contact(TIRE, 39000.0)
SAND = on_lete_sand(REF).ground


def wong_thrust(F_max, X, K, i):
    """Wong's closed form for pure longitudinal slip i: F = F_max*(1 - K/(iX)*(1 - exp(-iX/K)))."""
    return F_max * (1.0 - K / (i * X) * (1.0 - math.exp(-i * X / K)))


def test_zero_slip_gives_zero_thrust():
    Fx, Fy = gr.shear_force(GROUND, CONTACT, 0.0, 0.0)
    assert float(Fx) == 0.0 and float(Fy) == 0.0


@pytest.mark.parametrize("s", [1e-4, 0.01, 0.3, 5.0])
def test_thrust_is_odd_in_slip(s):
    for sx, sy in ((s, 0.0), (0.0, s), (s, 0.5 * s)):
        Fp = np.array(gr.shear_force(GROUND, CONTACT, sx, sy))
        Fm = np.array(gr.shear_force(GROUND, CONTACT, -sx, -sy))
        np.testing.assert_allclose(Fp, -Fm, rtol=1e-14, atol=0)


def test_small_slip_stiffness_is_Fmax_X_over_2K():
    F_max = float(gr.max_traction(GROUND, CONTACT))
    X, K = float(CONTACT.X), float(GROUND.K_m)
    stiffness = jax.grad(lambda s: gr.shear_force(GROUND, CONTACT, s, 0.0)[0])(0.0)
    assert float(stiffness) == pytest.approx(F_max * X / (2 * K), rel=1e-6)


@pytest.mark.parametrize("i", [1e-3, 0.02, 0.2, 1.0, 30.0])
def test_pure_longitudinal_slip_is_wongs_formula(i):
    F_max = float(gr.max_traction(GROUND, CONTACT))
    Fx, Fy = gr.shear_force(GROUND, CONTACT, i, 0.0)
    assert float(Fx) == pytest.approx(wong_thrust(F_max, float(CONTACT.X), float(GROUND.K_m), i), rel=1e-9)
    assert float(Fy) == 0.0


@pytest.mark.parametrize("ground", [GROUND, SAND], ids=["concrete", "sand"])
@pytest.mark.parametrize("sx,sy", [(0.004, 0.0), (0.05, -0.02), (-0.3, 0.1), (2.0, 0.0)])
def test_closed_form_equals_quadrature_of_the_shear_over_the_patch(ground, sx, sy):
    """F = Y * int_0^X tau(p, j(x)) dx, j = x*|sigma|, collinear with sigma (scipy quad, 1e-6 relative)."""
    X, Y, p = float(CONTACT.X), float(CONTACT.Y), float(CONTACT.p)
    s = math.hypot(sx, sy)
    magnitude, _ = integrate.quad(lambda x: float(gr.shear_stress(ground, p, x * s)), 0.0, X, epsabs=0, epsrel=1e-12)
    F_quad = Y * magnitude * np.array([sx, sy]) / s
    F = np.array(gr.shear_force(ground, CONTACT, sx, sy))
    np.testing.assert_allclose(F, F_quad, rtol=1e-6)


def test_full_slip_saturates_at_the_shear_strength():
    F_max = float(gr.max_traction(GROUND, CONTACT))
    Fx, _ = gr.shear_force(GROUND, CONTACT, -40.0, 0.0)  # locked wheel at 2 m/s, v_eps = 0.05
    assert -F_max < float(Fx) < -0.99 * F_max
    Fx, _ = gr.shear_force(GROUND, CONTACT, 1.0, 0.0)  # spinning wheel at standstill
    assert 0.9 * F_max < float(Fx) < F_max


def test_G_branches_join_continuously():
    for u0 in (gr.SERIES_BELOW, gr.ASYMPTOTE_ABOVE):
        below, above = gr.shear_G(u0 * (1 - 1e-9)), gr.shear_G(u0 * (1 + 1e-9))
        assert float(below) == pytest.approx(float(above), rel=1e-8)
    u = np.linspace(0.2, 25.0, 50)
    np.testing.assert_allclose(gr.shear_G(u), (u - 1 + np.exp(-u)) / u**2, rtol=1e-12)


def test_G_float32_accuracy_near_zero():
    u = np.float32(0.01)
    exact = (0.5 - 0.01 / 6 + 1e-4 / 24)
    assert abs(float(gr.shear_G(jnp.float32(u))) - exact) < 1e-6


def test_slip_definitions():
    sx, sy = gr.slip(0.5, 4.0, 1.9, 0.0, 0.05)
    v_t = math.sqrt(2.0**2 + 0.05**2)
    assert float(sx) == pytest.approx((2.0 - 1.9) / v_t)
    assert float(sy) == 0.0
    sx, sy = gr.slip(0.5, 0.0, 0.0, 0.0, 0.05)  # standstill
    assert float(sx) == 0.0 and float(sy) == 0.0
    _, sy = gr.slip(0.5, 4.0, 2.0, 0.1, 0.05)
    assert float(sy) < 0.0  # lateral force opposes lateral velocity


def test_hard_ground_resistance_is_f_r_W_opposing_travel():
    R = float(gr.resistance(GROUND, CONTACT))
    assert R == pytest.approx(float(GROUND.f_r * CONTACT.W))
    assert float(gr.resistance_force(GROUND, CONTACT, 2.0, 0.05)) == pytest.approx(-R, rel=1e-3)
    assert float(gr.resistance_force(GROUND, CONTACT, -2.0, 0.05)) == pytest.approx(R, rel=1e-3)
    assert float(gr.resistance_force(GROUND, CONTACT, 0.0, 0.05)) == 0.0


def test_bekker_sinkage_and_compaction_resistance():
    c = CONTACT
    b = min(float(c.X), float(c.Y))
    k = float(SAND.k_c_N_per_m_n1) / b + float(SAND.k_phi_N_per_m_n2)
    n = float(SAND.n)
    z0 = (float(c.p) / k) ** (1 / n)
    assert float(gr.sinkage(SAND, c)) == pytest.approx(z0, rel=1e-3)
    R_c = float(c.Y) * k * z0 ** (n + 1) / (n + 1)
    assert float(gr.resistance(SAND, c)) == pytest.approx(float(SAND.f_r * c.W) + R_c, rel=1e-3)
    # On the same load the soft soil resists more than concrete.
    assert float(gr.resistance(SAND, c)) > float(gr.resistance(GROUND, c))


@pytest.mark.parametrize("ground", [GROUND, SAND], ids=["concrete", "sand"])
@pytest.mark.parametrize("sx,sy", [(0.0, 0.0), (0.003, 0.001), (0.2, -0.05), (-40.0, 0.0), (1.0, 0.0)])
def test_check_grads_force_and_resistance(ground, sx, sy):
    def f(sx, sy, K, phi, W):
        g = dataclasses.replace(ground, K_m=K, phi_deg=phi)
        c = tr.contact(TIRE, W)
        Fx, Fy = gr.shear_force(g, c, sx, sy)
        return jnp.stack([Fx, Fy, gr.resistance(g, c)])

    args = (sx, sy, ground.K_m, ground.phi_deg, 39000.0)
    if sx == sy == 0.0:
        # At zero slip |sigma| has its regularised kink (width 1e-9): check the slip directions with a
        # finite-difference step far below the curvature scale of G, the parameters with the usual one.
        check_grads(lambda sx, sy: f(sx, sy, *args[2:]), args[:2], order=1, modes=("fwd", "rev"), eps=1e-9)
        check_grads(lambda *p: f(sx, sy, *p), args[2:], order=1, modes=("fwd", "rev"), eps=1e-6)
    else:
        check_grads(f, args, order=1, modes=("fwd", "rev"), eps=1e-6)


@pytest.mark.parametrize("u", [0.0, 0.05, 3.0, 80.0])
def test_check_grads_G(u):
    check_grads(gr.shear_G, (u,), order=2, modes=("fwd", "rev"), eps=1e-6)
