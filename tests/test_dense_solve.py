"""The dense solve of the implicit step and the steady Newton iteration (tdyn.simulate.solve_dense,
docs/model.md section 3.7): Gauss-Jordan elimination with partial pivoting, against NumPy's LAPACK
solve, its derivatives against the analytic ones, and large batches on two CPU devices at once (where
LAPACK's batched solve deadlocks)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tdyn.simulate import solve_dense

RNG = np.random.default_rng(7)


def _well_posed(n):
    return RNG.normal(size=(n, n)) + n * np.eye(n)


@pytest.mark.parametrize("columns", [None, 1, 12])
def test_solve_matches_lapack(columns):
    A = _well_posed(11)
    b = RNG.normal(size=(11,) if columns is None else (11, columns))
    x = np.asarray(solve_dense(jnp.asarray(A), jnp.asarray(b)))
    assert x.shape == b.shape
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-12, atol=1e-12)


def test_pivoting_handles_a_zero_leading_diagonal():
    """Without row exchanges the first pivot is zero; with them the solve is exact."""
    A = np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 3.0], [4.0, 5.0, 0.0]])
    b = np.array([1.0, 2.0, 3.0])
    x = np.asarray(solve_dense(jnp.asarray(A), jnp.asarray(b)))
    np.testing.assert_allclose(A @ x, b, atol=1e-14)


def test_stiff_step_matrix_is_solved_to_rounding():
    """M = I - h J with a stiff J (entries spanning 1e-2..1e6, as the tire slip terms give): the
    residual of the solve is at rounding of the matrix's size."""
    J = RNG.normal(size=(11, 11)) * np.logspace(-2, 6, 11)[:, None]
    M = np.eye(11) - 0.01 * J
    b = RNG.normal(size=11)
    x = np.asarray(solve_dense(jnp.asarray(M), jnp.asarray(b)))
    assert np.max(np.abs(M @ x - b)) < 1e-9 * np.max(np.abs(M)) * np.max(np.abs(x))


def test_derivatives_match_the_analytic_ones():
    """d x = A^-1 (d b - d A x), by forward and reverse mode through the elimination."""
    A, b = jnp.asarray(_well_posed(6)), jnp.asarray(RNG.normal(size=6))
    dA, db = jnp.asarray(RNG.normal(size=(6, 6))), jnp.asarray(RNG.normal(size=6))
    x, dx = jax.jvp(solve_dense, (A, b), (dA, db))
    np.testing.assert_allclose(dx, np.linalg.solve(A, db - dA @ x), rtol=1e-10, atol=1e-12)
    w = jnp.asarray(RNG.normal(size=6))
    gA, gb = jax.grad(lambda A, b: w @ solve_dense(A, b), argnums=(0, 1))(A, b)
    lam = np.linalg.solve(np.asarray(A).T, w)
    np.testing.assert_allclose(gb, lam, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(gA, -np.outer(lam, x), rtol=1e-10, atol=1e-12)


def test_singular_matrix_gives_non_finite_values_not_garbage():
    x = solve_dense(jnp.zeros((3, 3)), jnp.ones(3))
    assert not np.all(np.isfinite(np.asarray(x)))


CONCURRENT = textwrap.dedent("""
    import jax, jax.numpy as jnp
    jax.config.update("jax_num_cpu_devices", 2)
    jax.config.update("jax_enable_x64", True)
    from tdyn.simulate import solve_dense
    A = jax.random.normal(jax.random.key(0), (2048, 11, 11)) + 3 * jnp.eye(11)
    b = jax.random.normal(jax.random.key(1), (2048, 11))
    two = jax.jit(lambda A, b: (jax.vmap(solve_dense)(A, b), jax.vmap(solve_dense)(A + 1.0, 2 * b)))
    for _ in range(20):
        out = [two(jax.device_put(A, d), jax.device_put(b, d)) for d in jax.devices()]
        jax.block_until_ready(out)
    print("done")
""")


def test_large_batches_on_two_devices_at_once_finish():
    """Two independent batched solves of 2048 systems in one program, dispatched to two CPU devices
    side by side, twenty times: jnp.linalg.solve deadlocks here (jaxlib 0.10: every intra-op thread
    waits inside LAPACK's batch split); solve_dense must finish."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    run = subprocess.run([sys.executable, "-c", CONCURRENT], capture_output=True, text=True, timeout=180, env=env)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip() == "done"
