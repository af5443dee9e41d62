"""Mass properties and wheel loads (docs/model.md section 3.3)."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from conftest import reference_vehicle
from tdyn import loads

REF = reference_vehicle()


def with_block(body, mass=600.0, x=2.6, y=0.0, h=1.2):
    return dataclasses.replace(body, added_mass_kg=jnp.array([mass]), added_x_m=jnp.array([x]),
                               added_y_m=jnp.array([y]), added_h_m=jnp.array([h]))


@pytest.mark.parametrize("block", [None, (600.0, 2.6, 0.0, 1.2), (600.0, 0.2, 0.3, 1.0)])
@pytest.mark.parametrize("a_x,a_y,grade", [(0.0, 0.0, 0.0), (1.2, 0.0, 0.0), (0.0, 2.5, 0.0), (-0.8, 1.0, 0.1)])
def test_loads_sum_to_m_g_cos_grade(block, a_x, a_y, grade):
    body = REF.body if block is None else with_block(REF.body, *block)
    mp = loads.mass_properties(body)
    W = loads.wheel_loads(body, mp, a_x, a_y, grade)
    m = float(body.mass_kg) + (0.0 if block is None else block[0])
    assert float(mp.m) == m
    assert float(jnp.sum(W)) == pytest.approx(m * loads.G * np.cos(grade), rel=1e-13)


def test_static_axle_loads_and_left_share():
    b = REF.body
    mp = loads.mass_properties(b)
    W = np.asarray(loads.wheel_loads(b, mp, 0.0, 0.0, 0.0))
    mg, L, x, t, y = float(mp.m) * loads.G, float(b.wheelbase_m), float(b.cog_x_m), float(b.track_m), float(b.cog_y_m)
    assert W[0] + W[1] == pytest.approx(mg * (L - x) / L)
    assert W[2] + W[3] == pytest.approx(mg * x / L)
    assert (W[0] + W[2]) / mg == pytest.approx(0.5 + y / t)


def test_moment_balance_about_the_cog():
    """Normal loads balance gravity, grade and inertia moments about both axes through the ground point below the CoG."""
    b = REF.body
    mp = loads.mass_properties(b)
    a_x, a_y, th = 0.7, 1.5, 0.08
    W = np.asarray(loads.wheel_loads(b, mp, a_x, a_y, th))
    x_k, y_k = (np.asarray(v) for v in loads.wheel_positions(b, mp))
    m, h = float(mp.m), float(mp.h)
    # Pitch: sum W_k x_k (x forward of the CoG) = m (a_x + g sin th) h.
    assert np.sum(W * x_k) == pytest.approx(-m * (a_x + loads.G * np.sin(th)) * h, rel=1e-10)
    # Roll: sum W_k y_k (y left of the CoG) = -m a_y h.
    assert np.sum(W * y_k) == pytest.approx(-m * a_y * h, rel=1e-10)


def test_block_moves_the_cog_and_adds_yaw_inertia():
    body = with_block(REF.body, 600.0, 2.6, 0.0, 1.2)
    mp = loads.mass_properties(body)
    m0, x0 = float(REF.body.mass_kg), float(REF.body.cog_x_m)
    assert float(mp.x_g) == pytest.approx((m0 * x0 + 600 * 2.6) / (m0 + 600))
    assert float(mp.I_z) > float(REF.body.yaw_inertia_kg_m2)
    W_rear = np.asarray(loads.wheel_loads(body, mp, 0.0, 0.0, 0.0))
    front = with_block(REF.body, 600.0, 0.2, 0.0, 1.2)
    W_front = np.asarray(loads.wheel_loads(front, loads.mass_properties(front), 0.0, 0.0, 0.0))
    assert W_rear[2] > W_front[2] and W_rear[0] < W_front[0]


def test_grade_moves_load_to_the_rear_by_m_g_sin_h_over_L():
    b = REF.body
    mp = loads.mass_properties(b)
    th = np.arctan(0.1)
    W0 = np.asarray(loads.wheel_loads(b, mp, 0.0, 0.0, 0.0))
    W1 = np.asarray(loads.wheel_loads(b, mp, 0.0, 0.0, th))
    shift = float(mp.m) * loads.G * np.sin(th) * float(b.cog_h_m) / float(b.wheelbase_m)
    front_static_on_grade = (W0[0] + W0[1]) * np.cos(th)
    assert W1[0] + W1[1] == pytest.approx(front_static_on_grade - shift, rel=1e-12)


def test_check_grads_loads():
    def f(x, y, h, a_x, a_y, th):
        body = dataclasses.replace(with_block(REF.body), cog_x_m=x, cog_y_m=y, cog_h_m=h)
        mp = loads.mass_properties(body)
        return jnp.concatenate([loads.wheel_loads(body, mp, a_x, a_y, th), jnp.stack(list(mp))])

    check_grads(f, (1.5, 0.02, 1.5, 0.5, 1.0, 0.05), order=2, modes=("fwd", "rev"), eps=1e-6)
