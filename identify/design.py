"""Design criteria, greedy selection and gradient refinement of test runs (docs/model.md section 6.8).

Everything works on information matrices in the unconstrained space u of the free parameters
(identify/parameters.py), over S parameter samples: A [S, Q, Q] the information and B [S, Q, Q]
the score covariance of a programme (identify/information.py), Q = P physical parameters (+ the
gain). The predicted covariance is C_u = A^-1 B A^-1 (with white noise at the residual weight,
B = A and C_u = A^-1, the inverse Fisher information); its physical block maps to relative units
by D = diag(dtheta/du / scale) (scale: |theta|, or the bound width near zero; uncertainty._scales),
C = D C_u[:P, :P] D. Criteria, each to be minimised and averaged over the samples (Bayesian design
when the samples are drawn from a prior):

    "d"       log det C                        (D-optimal)
    "a"       trace C                          (A-optimal, relative variances)
    "target"  sum_t c_t^T C c_t / |c_t|^2       the variance of named parameters or combinations c_t
                                                (coefficients on relative changes)

The greedy choice adds, k times, the candidate that lowers the criterion most; the refinement moves
the continuous settings of a chosen run inside their ranges by projected gradient steps on the
criterion (gradient by jax), accepting a step only where the criterion falls. A ridge RIDGE I on A and B (a
weak prior, sd 1000 in u) keeps C_u finite before the runs determine every parameter.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from tdyn.identify import uncertainty
from tdyn.params import ParamError
from tdyn.simulate import solve_dense

CRITERIA = ("d", "a", "target")
RIDGE = 1e-6


class DesignError(ParamError):
    """A design that cannot be made (one line naming the argument and the valid choices)."""


@dataclasses.dataclass(frozen=True)
class Criterion:
    """A criterion of the module docstring: its kind, the relative-unit map d [S, P] (dtheta/du /
    scale at each sample) and, for "target", the combinations c [T, P] on relative changes."""

    kind: str
    d: np.ndarray
    targets: np.ndarray | None = None


@jax.jit
def covariance(A, B):
    """C_u = A^-1 B A^-1 [..., Q, Q] (jnp), the ridge added to A and B as a weak prior."""
    ridge = RIDGE * jnp.eye(A.shape[-1])
    A_inv = _inverse(A + ridge)
    return A_inv @ (B + ridge) @ A_inv


def _inverse(M):
    """M^-1 for M [..., Q, Q] by tdyn.simulate.solve_dense over the leading axes (LAPACK's batched
    inverse can deadlock on several CPU devices; see solve_dense)."""
    eye = jnp.eye(M.shape[-1], dtype=M.dtype)
    return jnp.vectorize(lambda m: solve_dense(m, eye), signature="(q,q)->(q,q)")(M)


def logdet_spd(M):
    """log det M for symmetric positive definite M [..., Q, Q] (jnp): the sum of the log pivots of
    Gaussian elimination without pivoting (the Cholesky factor's squared diagonal), which is stable
    for SPD matrices; written in jnp for the reason of _inverse."""
    Q = M.shape[-1]
    rows = jnp.arange(Q)

    def one(m):
        def eliminate(k, carry):
            m, total = carry
            pivot = m[k, k]
            below = (rows > k).astype(m.dtype)
            m = m - jnp.outer(below * m[:, k], below * m[k, :]) / pivot
            return m, total + jnp.log(pivot)

        return jax.lax.fori_loop(0, Q, eliminate, (m, jnp.zeros((), m.dtype)))[1]

    return jnp.vectorize(one, signature="(q,q)->()")(M)


def relative(criterion: Criterion, C_u):
    """The physical block of C_u [S, Q, Q] in relative units [S, P, P]."""
    return _relative(jnp.asarray(criterion.d), C_u)


def _relative(d, C_u):
    P = d.shape[-1]
    return C_u[..., :P, :P] * d[..., :, None] * d[..., None, :]


def value(criterion: Criterion, A, B):
    """The criterion of a programme with information A and score covariance B [S, Q, Q], averaged
    over the samples (jnp: jit, vmap and grad clean; one compile per kind and shape)."""
    return _value(*_parts(criterion), A, B)


def _parts(criterion: Criterion):
    """(kind, d, targets) of a criterion as the jitted functions take them (kind static)."""
    targets = None if criterion.targets is None else jnp.asarray(criterion.targets)
    return criterion.kind, jnp.asarray(criterion.d), targets


@functools.partial(jax.jit, static_argnums=0)
def _value(kind: str, d, targets, A, B):
    C = _relative(d, covariance(A, B))
    if kind == "d":
        per = logdet_spd(C)
    elif kind == "a":
        per = jnp.trace(C, axis1=-2, axis2=-1)
    else:
        per = jnp.sum(jnp.einsum("tp,spq,tq->st", targets, C, targets) / jnp.sum(targets * targets, axis=1), axis=1)
    return jnp.mean(per)


def values(criterion: Criterion, A, B) -> np.ndarray:
    """The criterion of many programmes at once: A, B [M, S, Q, Q] -> [M]."""
    return np.asarray(_values(*_parts(criterion), jnp.asarray(A), jnp.asarray(B)))


@functools.partial(jax.jit, static_argnums=0)
def _values(kind: str, d, targets, A, B):
    return jax.vmap(lambda a, b: _value(kind, d, targets, a, b))(A, B)


def greedy(criterion: Criterion, A0, B0, A, B, k: int) -> list[dict]:
    """k runs chosen one at a time from candidates with information A and B [S, R, Q, Q] on top of
    the base programme A0, B0 [S, Q, Q] (the dataset's runs and the priors); each candidate at most
    once. Returns per step {index, value, gain}: the criterion after adding it and its decrease."""
    R = A.shape[1]
    if not 1 <= k <= R:
        raise DesignError(f"= {k}: choose between 1 and the {R} candidates", "runs")
    At, Bt = np.asarray(A0, float), np.asarray(B0, float)
    current = float(value(criterion, At, Bt))
    taken = np.zeros(R, bool)
    steps = []
    for _ in range(k):
        trial = values(criterion, np.moveaxis(At[:, None] + A, 1, 0), np.moveaxis(Bt[:, None] + B, 1, 0))
        trial = np.where(taken | ~np.isfinite(trial), np.inf, trial)
        j = int(np.argmin(trial))
        taken[j] = True
        At, Bt = At + A[:, j], Bt + B[:, j]
        steps.append({"index": j, "value": float(trial[j]), "gain": current - float(trial[j])})
        current = float(trial[j])
    return steps


def value_and_gradient(f):
    """z [m] -> (f(z), grad f(z) [m]) for a scalar f: m forward-mode derivatives along the unit vectors
    from one jitted jvp program. jax.jacfwd, which carries the m tangents at once, made a program that
    traced 3.5-4x and compiled 1.2-1.5x as long for the refinement's forward-over-forward rollouts,
    to save hundredths of a second of run time (docs/model.md section 6.8)."""
    slope = jax.jit(lambda z, e: jax.jvp(f, (z,), (e,)))

    def at(z):
        pairs = [slope(z, e) for e in jnp.eye(z.shape[0], dtype=z.dtype)]
        return pairs[0][0], jnp.stack([d for _, d in pairs])

    return at


def refine(criterion: Criterion, A_rest, B_rest, info, z0, steps: int = 5, step0: float = 0.25):
    """Projected gradient descent on z in [0, 1]^m (the settings scaled to their ranges) of
    criterion(A_rest + A(z), B_rest + B(z)), info(z) -> (A(z), B(z)) [S, Q, Q] differentiable:
    the gradient's components that push a setting out of its range are dropped, a step goes to
    clip(z - eta g / max|g|) and is kept where the criterion falls, else eta halves; it stops where
    no component is left (an optimum at the bounds). Returns (z, value at z, value at z0, number of
    steps kept)."""
    def f(z):
        a, b = info(z)  # traced once: the program is the rollouts' forward-over-forward Jacobian
        return value(criterion, A_rest + a, B_rest + b)

    both = value_and_gradient(f)
    z = jnp.asarray(z0, float)
    v, g = both(z)
    first, kept, eta = float(v), 0, step0
    for _ in range(steps):
        g = jnp.where(((z <= 0.0) & (g > 0)) | ((z >= 1.0) & (g < 0)), 0.0, g)
        scale = float(jnp.max(jnp.abs(g)))
        if not scale > 0:
            break
        trial = jnp.clip(z - eta * g / scale, 0.0, 1.0)
        v_new, g_new = both(trial)
        if float(v_new) < float(v):
            z, g, v, kept = trial, g_new, v_new, kept + 1
        else:
            eta /= 2.0
    return np.asarray(z), float(v), first, kept


def interval_widths(criterion: Criterion, free, u, A, B) -> np.ndarray:
    """The predicted 95 % interval widths [S, P] of the physical parameters (section 6.6: the image
    of u +- 1.96 se(u) under the transform) for information A and score covariance B [S, Q, Q] at
    the unconstrained estimates u [S, P]."""
    from tdyn.identify import parameters as prm

    se = np.sqrt(np.maximum(np.diagonal(np.asarray(covariance(A, B)), axis1=-2, axis2=-1), 0.0))[:, :len(free)]
    hi = np.asarray(prm.to_theta(free, u + uncertainty.Z95 * se))
    lo = np.asarray(prm.to_theta(free, u - uncertainty.Z95 * se))
    return hi - lo
