"""Free parameters (docs/model.md section 6): dotted vehicle fields with bounds, transforms and optional priors.

A bounded field theta in (lo, hi) is optimised as u in R with the logit transform
    theta = lo + (hi - lo) * sigmoid(u),
a field bounded below only with the log transform theta = lo + exp(u), so every step of the
optimiser keeps the parameters inside their bounds. Default bounds are the class ranges of docs/model.md section 9
(tdyn.params.CLASS_RANGES) and, for soft soil, the spread of Wong's soil tables (SOIL_RANGES); a
field in neither gets its schema range. A Gaussian prior N(mean, sd^2) adds the residual
(theta - mean) / sd to the least-squares problem (a MAP estimate; the data residuals are already in
units of their noise).

The nuisance parameters are linear in the model: a sensor offset o_r per time-series run and a
common gain g on the measured front-axle torque, m_measured = g * m_model + o_r.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from tdyn.params import CLASS_RANGES, SCHEMA, ParamError, get_field

DEFAULT_FREE = ("ground.K_m", "ground.phi_deg", "ground.f_r", "tire.k_z_N_per_m", "tire.eta_r",
                "body.cog_x_m", "body.cog_y_m")
DEFAULT_FREE_BEKKER = ("ground.n", "ground.k_phi_N_per_m_n2", "ground.c_Pa", "ground.phi_deg", "ground.K_m")
# Soft soils (Wong, Theory of Ground Vehicles, table 2.3 and docs/model.md section 9): LETE sand, sandy loam and
# clayey soil lie inside, with room either side.
SOIL_RANGES: dict[str, tuple[float, float]] = {
    "ground.n": (0.3, 1.3),
    "ground.k_c_N_per_m_n1": (0.0, 2.0e5),
    "ground.k_phi_N_per_m_n2": (1.0e5, 2.0e7),
    "ground.c_Pa": (0.0, 1.0e4),
    "ground.phi_deg": (10.0, 45.0),
    "ground.K_m": (0.002, 0.05),
}


class FreeError(ParamError):
    """A bad free-parameter or prior specification (one line); `argument` is "free", "priors" or
    "multistart", the argument of parse_free / multistart at fault."""


@dataclasses.dataclass(frozen=True)
class Free:
    name: str
    lo: float
    hi: float
    prior_mean: float | None = None
    prior_sd: float | None = None

    @property
    def transform(self) -> str:
        if math.isfinite(self.lo) and math.isfinite(self.hi):
            return "logit"
        return "log" if math.isfinite(self.lo) else "none"


def default_bounds(name: str, ground_type: str = "hard") -> tuple[float, float]:
    if ground_type == "bekker" and name in SOIL_RANGES:
        return SOIL_RANGES[name]
    if name in CLASS_RANGES:
        return CLASS_RANGES[name]
    section, key = name.split(".")
    spec = SCHEMA[section][key]
    return spec.lo, spec.hi


def _check_name(name: str) -> None:
    parts = name.split(".")
    if len(parts) != 2 or parts[0] not in SCHEMA or parts[1] not in SCHEMA[parts[0]] or parts[0] == "body.added_mass":
        known = ", ".join(f"{s}.{k}" for s in ("body", "tire", "ground") for k in SCHEMA[s])
        raise FreeError(f"{name}: unknown vehicle field; numeric fields such as {known}", "free")
    if parts[0] == "sim":
        raise FreeError(f"{name}: simulation settings are not physical parameters", "free")


def _range(text: str, name: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError:
        raise FreeError(f"{name}: expected LO:HI (two numbers), got {text!r}", "free") from None
    if math.isnan(a) or math.isnan(b) or not a < b:
        raise FreeError(f"{name}: the range {text!r} needs LO < HI", "free")
    section, key = name.split(".")
    spec = SCHEMA[section][key]
    if a < spec.lo or b > spec.hi:
        raise FreeError(f"{name}: the range {text!r} must lie inside the field's valid range {spec.range_text()}", "free")
    return a, b


def parse_free(specs, ground_type: str = "hard", priors=()) -> tuple[Free, ...]:
    """Free parameters from "name" or "name=LO:HI" strings, and priors from "name=MEAN:SD" strings."""
    out: dict[str, Free] = {}
    for spec in specs:
        name, _, rng = spec.partition("=")
        name = name.strip()
        _check_name(name)
        if name in out:
            raise FreeError(f"{name}: named twice", "free")
        lo, hi = _range(rng, name) if rng else default_bounds(name, ground_type)
        out[name] = Free(name, lo, hi)
    for spec in priors:
        name, _, rng = spec.partition("=")
        name = name.strip()
        if name not in out:
            raise FreeError(f"{name}: not a free parameter (free: {', '.join(out)})", "priors")
        try:
            mean, sd = (float(x) for x in rng.split(":"))
        except ValueError:
            raise FreeError(f"{name}: expected MEAN:SD, got {rng!r}", "priors") from None
        if not (math.isfinite(mean) and math.isfinite(sd) and sd > 0):
            raise FreeError(f"{name}: needs a finite mean and SD > 0, got {rng!r}", "priors")
        out[name] = dataclasses.replace(out[name], prior_mean=mean, prior_sd=sd)
    if not out:
        raise FreeError("names no parameter; name at least one", "free")
    return tuple(out.values())


def bounds(free: tuple[Free, ...]) -> tuple[np.ndarray, np.ndarray]:
    return np.array([f.lo for f in free]), np.array([f.hi for f in free])


def to_theta(free: tuple[Free, ...], u):
    """Physical values theta [..., P] from unconstrained u [..., P] (differentiable)."""
    cols = []
    for i, f in enumerate(free):
        ui = u[..., i]
        if f.transform == "logit":
            cols.append(f.lo + (f.hi - f.lo) * jax.nn.sigmoid(ui))
        elif f.transform == "log":
            cols.append(f.lo + jnp.exp(ui))
        else:
            cols.append(ui)
    return jnp.stack(cols, axis=-1)


def to_u(free: tuple[Free, ...], theta) -> np.ndarray:
    """The inverse of to_theta (concrete values strictly inside the bounds)."""
    theta = np.asarray(theta, float)
    cols = []
    for i, f in enumerate(free):
        x = theta[..., i]
        if f.transform == "logit":
            s = (x - f.lo) / (f.hi - f.lo)
            cols.append(np.log(s) - np.log1p(-s))
        elif f.transform == "log":
            cols.append(np.log(x - f.lo))
        else:
            cols.append(x)
    return np.stack(cols, axis=-1)


def dtheta_du(free: tuple[Free, ...], u) -> np.ndarray:
    """The transform's derivative d theta_i / d u_i [..., P] (the delta method's Jacobian)."""
    u = np.asarray(u, float)
    cols = []
    for i, f in enumerate(free):
        ui = u[..., i]
        if f.transform == "logit":
            s = 1.0 / (1.0 + np.exp(-ui))
            cols.append((f.hi - f.lo) * s * (1.0 - s))
        elif f.transform == "log":
            cols.append(np.exp(ui))
        else:
            cols.append(np.ones_like(ui))
    return np.stack(cols, axis=-1)


def interior(free: tuple[Free, ...], theta, margin: float = 1e-3) -> np.ndarray:
    """theta moved inside its bounds by at least margin of the range (a start must be interior)."""
    lo, hi = bounds(free)
    width = np.where(np.isfinite(hi - lo), hi - lo, np.abs(np.asarray(theta)) + 1.0)
    return np.clip(theta, lo + margin * width, hi - margin * width)


def start(free: tuple[Free, ...], params) -> np.ndarray:
    """The vehicle file's values of the free fields: the first start of a fit."""
    return np.array([float(get_field(params, f.name)) for f in free])


def halton(n: int, d: int, skip: int = 1) -> np.ndarray:
    """The first n points of the d-dimensional Halton sequence in (0, 1)^d (a space-filling sample)."""
    primes = [p for p in range(2, 200) if all(p % q for q in range(2, int(p ** 0.5) + 1))][:d]
    out = np.empty((n, d))
    for j, b in enumerate(primes):
        for i in range(n):
            k, f, x = i + skip, 1.0, 0.0
            while k > 0:
                f /= b
                x += f * (k % b)
                k //= b
            out[i, j] = x
    return out


def multistart(free: tuple[Free, ...], params, n: int) -> np.ndarray:
    """n starts [n, P]: the vehicle file's values, then a Halton sample spread over the bounds
    (kept 5% of each range away from the bounds)."""
    first = interior(free, start(free, params))
    if n <= 1:
        return first[None, :]
    lo, hi = bounds(free)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise FreeError("needs finite bounds on every free parameter", "multistart")
    s = 0.05 + 0.9 * halton(n - 1, len(free))
    return np.concatenate([first[None, :], lo + s * (hi - lo)], axis=0)
