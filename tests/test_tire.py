"""Tire geometry under load (docs/model.md section 3.1)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import tdyn
from conftest import reference_vehicle
from tdyn import tire as tr

REF = reference_vehicle()
T = REF.tire


def test_deflection_is_load_over_stiffness():
    W = 39000.0
    assert float(tr.deflection(T, W)) == pytest.approx(W / float(T.k_z_N_per_m), rel=1e-9)


def test_deflection_capped_at_35_percent_of_section_height():
    cap = 0.35 * float(T.section_height_m)
    assert float(tr.deflection(T, 1e7)) == pytest.approx(cap, rel=1e-3)
    assert float(tr.deflection(T, 1e7)) <= cap


def test_radii_follow_deflection():
    c = tr.contact(T, 39000.0)
    d = float(c.delta)
    assert float(c.r_l) == pytest.approx(float(T.r0_m) - d)
    assert float(c.r_e) == pytest.approx(float(T.r0_m) - float(T.eta_r) * d)
    assert float(c.r_l) < float(c.r_e) < float(T.r0_m)


def test_patch_shape_and_pressure():
    W = 39000.0
    c = tr.contact(T, W)
    d, D = float(c.delta), 2 * float(T.r0_m)
    assert float(c.X) == pytest.approx(float(T.c_X) * 2 * math.sqrt(d * (D - d)), rel=1e-9)
    S = W / float(T.p_i_Pa + T.p_c_Pa)
    assert float(c.Y) == pytest.approx(min(S / float(c.X), float(T.section_width_m)), rel=1e-6)
    assert float(c.p) == pytest.approx(W / float(c.X * c.Y), rel=1e-9)
    # While the patch is narrower than the section, the mean pressure is the inflation + carcass pressure.
    assert float(c.p) == pytest.approx(float(T.p_i_Pa + T.p_c_Pa), rel=1e-6)


def test_patch_width_limited_by_section_width_at_high_load():
    c = tr.contact(T, 120000.0)
    assert float(c.Y) <= float(T.section_width_m)
    assert float(c.p) > float(T.p_i_Pa + T.p_c_Pa)


def test_wheel_lift_gives_no_contact_and_finite_gradients():
    c = tr.contact(T, -5000.0)
    assert float(c.W) < 1e-100 or float(c.W) < 1e-6
    assert float(c.delta) < 1e-9 and float(c.X) < 1e-3
    g = jax.grad(lambda W: sum(jnp.sum(x) for x in tr.contact(T, W)))(-5000.0)
    assert np.isfinite(float(g))


@pytest.mark.parametrize("W", [200.0, 39000.0, 90000.0])
def test_check_grads_contact(W):
    def f(W, k_z, eta_r):
        tp = tdyn.params.TireParams(**{**T.__dict__, "k_z_N_per_m": k_z, "eta_r": eta_r})
        return jnp.stack(list(tr.contact(tp, W)))

    check_grads(f, (W, T.k_z_N_per_m, T.eta_r), order=1, modes=("fwd", "rev"), eps=1e-3 * W)


def test_vertical_force_is_the_static_load_at_the_static_deflection_and_lifts_off():
    """The 3D backend's spring-damper and `contact` agree in a steady state: W(W/k_z, 0) = W."""
    W = 39000.0
    assert float(tr.vertical_force(T, tr.deflection(T, W), 0.0)) == pytest.approx(W, rel=1e-9)
    assert float(tr.vertical_force(T, -0.01, 0.0)) < 1e-6
    assert float(tr.vertical_force(T, 0.04, -0.5)) < float(tr.vertical_force(T, 0.04, 0.0))
    check_grads(lambda d, v: tr.vertical_force(T, d, v), (0.0, 0.0), order=1, modes=("fwd", "rev"))
