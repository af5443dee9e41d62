"""Property test (docs/model.md section 8): no NaN or inf in outputs or gradients anywhere in the class ranges of
docs/model.md section 9, for steady states and rollouts from rest, on every differential variant."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tdyn
from conftest import on_lete_sand, reference_vehicle
from tdyn import scenario
from tdyn.params import CLASS_RANGES

N = 24


def sample(params, n, seed):
    """n parameter sets drawn uniformly from the class ranges (a batch along a new leading axis)."""
    rng = np.random.default_rng(seed)
    batched = jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + a.shape), params)
    for name, (lo, hi) in CLASS_RANGES.items():
        batched = tdyn.set_field(batched, name, rng.uniform(lo, hi, n))
    L = np.asarray(tdyn.get_field(batched, "body.wheelbase_m"))
    batched = tdyn.set_field(batched, "body.cog_x_m", rng.uniform(0.2, 0.8, n) * L)
    return batched


@pytest.mark.parametrize("axle_diff,centre,drive,sand,seed", [
    ("nospin", "rigid", "speed", False, 0), ("locked", "rigid", "speed", False, 1), ("open", "open", "speed", False, 2),
    ("nospin", "rigid", "hydrostatic", True, 3),
])
def test_finite_everywhere_in_the_class_ranges(axle_diff, centre, drive, sand, seed):
    """Speed drive on hard ground for three drivelines, and the hydrostatic drive (its motor shifting
    by itself) on LETE sand, where the compaction resistance decides the motor displacement."""
    p = reference_vehicle(drive)
    p = on_lete_sand(p) if sand else p
    p = dataclasses.replace(p, driveline=dataclasses.replace(p.driveline, axle_diff=axle_diff, centre=centre))
    batch = sample(p, N, seed)
    u = scenario.straight(2.0, float(p.sim.dt_s), 4.0, ramp_s=0.5, pedal=0.4)
    s0 = tdyn.initial_state(p, jax.tree.map(lambda a: a[0], u))
    _, out = tdyn.batch_rollout(batch, s0, u, in_axes=(0, None, None))
    for k, v in out.items():
        assert np.all(np.isfinite(v)), k

    def front(params):
        out = tdyn.steady_state(params, scenario.constant(4.0, pedal=0.4))[1]
        return out["front_axle_torque_Nm"], out

    grads, steady = jax.vmap(jax.grad(front, has_aux=True))(batch)
    assert np.all(np.asarray(steady["steady_residual"]) < 1e-6)
    for k, v in steady.items():
        assert np.all(np.isfinite(v)), k
    for name in CLASS_RANGES:
        assert np.all(np.isfinite(tdyn.get_field(grads, name))), name
