"""The sensor model of the front-axle torque channel (docs/model.md section 6.10): what a strain-gauge
logger does to the shaft torque, as nuisance parameters of the fit.

For run r on the simulation grid t_k = k dt [s], the model of the logged front-axle torque is

    y_log(t_k) = g * y(t_k - tau_r) + o_r + d_r * t_k

y [N m] the model's shaft torque, g [-] the gauge's gain (one per logger), o_r [N m] the zero offset
and d_r [N m/s] its linear drift over the run, tau_r [s] the logger's delay, one for all runs
(delay = "shared": one logger, one clock) or one per run ("run"). Each term is switched on or off
(SensorModel); off, it keeps its neutral value (g = 1, o = d = tau = 0). The delayed channel
y(t - tau) is the cubic Hermite interpolant of the grid samples with central-difference tangents
(C1 in tau, sub-sample, exact at tau = k dt), held at y(0) before the start (the machine rests) and at
y(t_end) after the end. Every Jacobian column comes in closed form:

    d y_log / d o_r   = 1,        d y_log / d d_r = t_k,        d y_log / d g = y(t_k - tau_r),
    d y_log / d tau_r = -g * ydot(t_k - tau_r)   (ydot the derivative of the interpolant),
    d y_log / d theta = g * (d y / d theta)(t_k - tau_r)   (the same interpolation of the tangents).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from tdyn.identify.dataset import SENSOR_DELAYS as DELAYS
UNITS = {"offset": "N m", "drift": "N m/s", "gain": "-", "delay": "s"}


@dataclasses.dataclass(frozen=True)
class SensorModel:
    """Which sensor terms the fit estimates: offset o_r, drift d_r, gain g (booleans) and the delay
    ("off", "shared" by all runs, or one per "run")."""

    offset: bool = True
    drift: bool = False
    gain: bool = False
    delay: str = "off"

    def __post_init__(self):
        if self.delay not in DELAYS:
            raise ValueError(f"delay = {self.delay!r} is not one of {', '.join(DELAYS)}")

    def names(self, labels) -> tuple:
        """The nuisance parameters' names, in the order of the optimiser vector (after the physical ones)."""
        out = tuple(f"offset[{lab}]" for lab in labels) if self.offset else ()
        out += tuple(f"drift[{lab}]" for lab in labels) if self.drift else ()
        out += ("gain",) if self.gain else ()
        if self.delay == "shared":
            out += ("delay",)
        elif self.delay == "run":
            out += tuple(f"delay[{lab}]" for lab in labels)
        return out

    def neutral(self, labels) -> np.ndarray:
        """The neutral starting values (gain 1, the rest 0) of names(labels)."""
        return np.array([1.0 if n == "gain" else 0.0 for n in self.names(labels)])

    def describe(self) -> str:
        on = [k for k in ("offset", "drift", "gain") if getattr(self, k)]
        on += [f"delay ({self.delay})"] if self.delay != "off" else []
        return ", ".join(on) or "none (the log is the shaft torque)"


# The defaults: a measured log gets the whole model; a synthetic one (tdyn synth: exact clock, exact
# gauge, constant zero) its offsets only. A dataset's [sensor] table or the command line overrides them.
MEASURED = SensorModel(offset=True, drift=True, gain=True, delay="shared")
SYNTHETIC = SensorModel(offset=True)


def resolve(synthetic: bool, table: dict, **given) -> SensorModel:
    """The sensor model of a fit: MEASURED or SYNTHETIC by the dataset's synthetic flag, then its
    [sensor] table (dataset.py), then the given terms (None: keep)."""
    base = dataclasses.asdict(SYNTHETIC if synthetic else MEASURED)
    base.update(table)
    base.update({k: v for k, v in given.items() if v is not None})
    return SensorModel(**base)


def unit(name: str) -> str:
    """The unit of a nuisance parameter by its name ("offset[run]" -> "N m")."""
    return UNITS[name.split("[")[0]]


def truth(name: str, sensor_truth: dict):
    """The true value of a nuisance parameter from a degraded dataset's [noise.sensor_truth] table
    (identify/degrade.py), or None."""
    kind, _, rest = name.partition("[")
    key = {"offset": "offset_Nm", "drift": "drift_Nm_per_s", "gain": "gain", "delay": "delay_s"}[kind]
    value = sensor_truth.get(key)
    return value.get(rest[:-1]) if isinstance(value, dict) else value


def split(model: SensorModel, z, R: int, n: int):
    """Per-entry sensor values (o [R], d [R], g [], tau [R]) from the nuisance vector z; the R - n
    padding entries of the batch get neutral values."""
    pad = lambda v: jnp.concatenate([v, jnp.zeros((R - n,), z.dtype)])
    zero, i = jnp.zeros((R,), z.dtype), 0
    o = d = tau = zero
    if model.offset:
        o, i = pad(z[i:i + n]), i + n
    if model.drift:
        d, i = pad(z[i:i + n]), i + n
    g = jnp.ones((), z.dtype)
    if model.gain:
        g, i = z[i], i + 1
    if model.delay == "shared":
        tau = jnp.full((R,), z[i])
    elif model.delay == "run":
        tau = pad(z[i:i + n])
    return o, d, g, tau


def _hermite(y, s):
    """The cubic Hermite interpolant of y [N] (tangents by central differences, one-sided at the ends) at
    fractional sample positions s [M], and its derivative in s; s outside [0, N-1] is held at the ends."""
    N = y.shape[-1]
    m = jnp.concatenate([y[1:2] - y[:1], 0.5 * (y[2:] - y[:-2]), y[-1:] - y[-2:-1]])
    inside = (s > 0) & (s < N - 1)
    sc = jnp.clip(s, 0.0, N - 1.0)
    i = jnp.clip(jnp.floor(sc), 0, N - 2).astype(jnp.int32)
    f = sc - i
    p0, p1, m0, m1 = y[i], y[i + 1], m[i], m[i + 1]
    f2, f3 = f * f, f * f * f
    value = (2 * f3 - 3 * f2 + 1) * p0 + (f3 - 2 * f2 + f) * m0 + (3 * f2 - 2 * f3) * p1 + (f3 - f2) * m1
    slope = (6 * f2 - 6 * f) * (p0 - p1) + (3 * f2 - 4 * f + 1) * m0 + (3 * f2 - 2 * f) * m1
    return value, jnp.where(inside, slope, 0.0)


def delayed(y, tau, dt: float):
    """y(t_k - tau) and its derivative in tau [N m/s] for channels y [..., N] on the grid t_k = k dt [s],
    one delay tau [s] per leading entry (tau shaped like y[..., 0])."""
    N = y.shape[-1]
    flat, taus = y.reshape(-1, N), jnp.broadcast_to(tau, y.shape[:-1]).reshape(-1)
    k = jnp.arange(N, dtype=y.dtype)
    value, slope = jax.vmap(lambda row, t: _hermite(row, k - t / dt))(flat, taus)
    return value.reshape(y.shape), (-slope / dt).reshape(y.shape)


def delayed_tangents(dy, tau, dt: float):
    """The tangents dy [..., N, P] delayed as delayed() delays y (the interpolation is linear in y)."""
    return jax.vmap(lambda col: delayed(col, tau, dt)[0], in_axes=-1, out_axes=-1)(dy)


def columns(model: SensorModel, w, ys, dys_dtau, g, t, n: int):
    """The nuisance columns [C, R, N, Q] of the weighted residuals w * (y_log - data), w [C, R, N] the
    mask over sigma on the front channel (0 elsewhere), ys the delayed model, t [N] the grid [s]."""
    R = w.shape[1]
    eye = jnp.eye(R, n, dtype=w.dtype)[None, :, None, :]
    cols = []
    if model.offset:
        cols.append(w[..., None] * eye)
    if model.drift:
        cols.append((w * t)[..., None] * eye)
    if model.gain:
        cols.append((w * ys)[..., None])
    dtau = w * g * dys_dtau
    if model.delay == "shared":
        cols.append(dtau[..., None])
    elif model.delay == "run":
        cols.append(dtau[..., None] * eye)
    return cols


def logged(model: SensorModel, model_y, o, d, g, tau, t, dt: float, front):
    """The sensor model's log [C, R, N] of model channels model_y [C, R, N] (numpy or jax), the terms
    acting on the channels where front [C, 1, 1] is 1."""
    ys = jnp.asarray(model_y)
    if model.delay != "off":
        ys, _ = delayed(ys, front[..., 0] * tau[None, :], dt)
    gain = 1.0 + front * (g - 1.0)
    return gain * ys + front * (o[None, :, None] + d[None, :, None] * t)
