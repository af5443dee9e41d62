"""Model against measurement for every run at once (docs/model.md section 6): one vmapped, jitted function.

Each run of a dataset becomes one entry of a batch: its vehicle parameters (the vehicle file, the
run's own fields and added masses, then the free parameters), its driver inputs rebuilt from the
protocol settings (`run_inputs`, shared with synth.py so a synthetic log and its fit see the same
inputs) and its logs resampled onto the simulation grid, padded to one length with masks. A fit pads
the grid and the batch further, to shape buckets (`bucket`), so that a campaign of a similar size
runs the programs another one compiled (docs/model.md section 6.2). A time
series is a rollout from rest; a steady run is one steady state per point (prescribed-speed drive at
the run's carrier speed: in a steady state the axle torques do not depend on which source holds it).

The weighted residual of target channel c, run r, sample k is
    e = mask * (y_log - y_measured) / sigma,
y_log the sensor model's log of the model channel (sensor.py: gain, delay, offset and drift on the
front-axle torque channel, docs/model.md section 6.10; the rear channel as modelled), optionally passed through the Huber function (r = psi(e), sum r^2 / 2 = sum huber(e)), plus one
residual (theta_i - mean_i) / sd_i per Gaussian prior. `evaluate` returns the residuals and their
Jacobian: forward mode (jax.jacfwd) through the rollouts for the physical parameters, closed form for
the sensor parameters (offsets, drifts, gain, delay), so they cost nothing extra.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from tdyn.identify import parameters as prm
from tdyn.identify import sensor as sen
from tdyn.identify.dataset import ADDED, Dataset, DatasetError, Run, grid, simulation_dt
from tdyn import backend as tdyn_backend
from tdyn import programs, scenario, steady, steering
from tdyn.params import (VehicleParams, added_masses, get_field, pytree_dataclass, set_field, stack,
                         with_added_masses)


def run_inputs(run: Run, params: VehicleParams, dt_s: float, n_steps: int) -> scenario.Inputs:
    """The driver inputs [n_steps] of a time-series run, from its protocol settings (dataset.py)."""
    s = run.settings
    if run.protocol == "straight":
        return scenario.straight(n_steps * dt_s, dt_s, s["carrier_speed_rad_s"], ramp_s=s["ramp_s"],
                                 grade_rad=math.atan(s["grade_pct"] / 100.0), pedal=s["pedal"], idle_s=s["idle_s"])
    angles = np.asarray(steering.angles(run.protocol, s["radius_m"], float(params.body.wheelbase_m),
                                        float(params.body.track_m), s["radius_convention"]))
    u = scenario.steering_cycle(dt_s, angles, s["carrier_speed_rad_s"], s["pedal"],
                                **dataclasses.asdict(cycle_timeline(s)))
    n = u.grade_rad.shape[0]
    idx = np.minimum(np.arange(n_steps), n - 1)
    return jax.tree.map(lambda a: np.asarray(a)[idx], u)  # on the host: an eager gather per leaf is slow


def cycle_timeline(run_settings: dict) -> scenario.SteeringCycle:
    """The phases of a steering-cycle run from its protocol settings (dataset.py); its ramp_s is the
    drive command's start ramp."""
    s = run_settings
    return scenario.SteeringCycle(idle_s=s["idle_s"], start_s=s["ramp_s"], straight_s=s["straight_s"],
                                  steer_ramp_s=s["steer_ramp_s"], circle_s=s["circle_s"], stop_s=s["stop_s"])


STEPS_PER_OCTAVE = 8  # grid lengths a fit pads to: at most 1/8 more steps than the longest run
RUNS_PER_OCTAVE = 4  # batch sizes: at most 1/4 more entries than the runs (or steady points)


def bucket(n: int, per_octave: int) -> int:
    """The smallest size >= n on a ladder of `per_octave` (a power of two) evenly spaced sizes per
    octave: n up to per_octave, else the next multiple of 2^(floor(log2 n) - log2 per_octave), which
    exceeds n by less than n / per_octave (per_octave 8: 6401 -> 6656, 6656 -> 6656, 6657 -> 7168)."""
    if n <= per_octave:
        return n
    step = 1 << (n.bit_length() - 1 - (per_octave.bit_length() - 1))
    return -(-n // step) * step


@pytree_dataclass
class Arrays:
    """The batch (one entry per time-series run, or per steady point) that `evaluate` takes."""

    params: VehicleParams  # [R, ...]
    inputs: scenario.Inputs  # [R, N, ...] (time series) or [R, ...] (steady)
    cond_value: jax.Array  # [P, R] value a run's own condition gives a free field
    cond_active: jax.Array  # [P, R] 1 where it does (the free value is not used there)
    data: jax.Array  # [C, R, N]
    mask: jax.Array  # [C, R, N]
    sigma: jax.Array  # [] the noise level sigma_Nm of the dataset [N m] (traced: a program serves any)


@dataclasses.dataclass(frozen=True)
class Static:
    """What `evaluate` compiles against (hashable)."""

    free: tuple
    steady: bool
    targets: tuple
    sensor: sen.SensorModel
    huber: float | None
    n_entries: int  # batch entries with sensor terms in the program's vector (Problem.expand)
    checkpoint_steps: int | None = None  # rollouts in jax.checkpoint segments (reverse mode: optax)
    backend: tdyn_backend.Backend = tdyn_backend.Planar()  # the model of the time series (substeps set: at_dt)
    dt_s: float = 0.0  # the grid's step [s] (time series: the sensor model's delay and drift)


@dataclasses.dataclass(frozen=True)
class Problem:
    dataset: Dataset
    base: VehicleParams
    static: Static
    arrays: Arrays
    labels: tuple  # one per real batch entry: run id (steady: "run id / point")
    t: np.ndarray  # [N] the simulation grid (time series), padding included
    dt_s: float
    n_steps: int  # the grid's steps up to the end of the longest run (t[:n_steps])
    columns: np.ndarray  # [K] where each optimiser variable sits in the program's vector [K']
    template: np.ndarray  # [K'] the program's vector with the sensor terms neutral

    @property
    def n_phys(self) -> int:
        return len(self.static.free)

    @property
    def nuisance_names(self) -> tuple:
        return self.static.sensor.names(self.labels)

    @property
    def names(self) -> tuple:
        return tuple(f.name for f in self.static.free) + self.nuisance_names

    def x0(self, theta) -> np.ndarray:
        """Optimiser vectors [..., K] for physical starts theta [..., P]: the sensor terms neutral."""
        theta = np.atleast_2d(theta)
        nuis = np.tile(self.static.sensor.neutral(self.labels), (theta.shape[0], 1))
        return np.concatenate([prm.to_u(self.static.free, theta), nuis], axis=1)

    def expand(self, X):
        """Optimiser vectors X [..., K] as the program's vectors [..., K']: the sensor terms of the
        batch's padding entries neutral (the identity where there are none). A jax array (traced or
        not) gives a jax array, anything else a numpy one (no program to compile on the host)."""
        if isinstance(X, jax.Array):
            base = jnp.broadcast_to(jnp.asarray(self.template, X.dtype), X.shape[:-1] + self.template.shape)
            return base.at[..., self.columns].set(X)
        X = np.asarray(X, float)
        out = np.broadcast_to(self.template, X.shape[:-1] + self.template.shape).copy()
        out[..., self.columns] = X
        return out

    @property
    def sigma(self) -> float:
        return float(self.dataset.sigma_Nm)

    def n_data(self) -> int:
        return int(np.sum(np.asarray(self.arrays.mask))) + sum(f.prior_sd is not None for f in self.static.free)


def _entries(ds: Dataset, params: VehicleParams):
    """(label, {field: value}, [added masses], run, point index) per batch entry."""
    out = []
    for run in ds.runs:
        if not run.steady:
            out.append((run.id, dict(run.fields), added_masses(params) + list(run.added_mass), run, None))
            continue
        for k, point in enumerate(run.points):
            fields = dict(run.fields)
            fields.update({name: float(col[k]) for name, col in run.conditions.items() if name not in ADDED})
            added = added_masses(params) + list(run.added_mass)
            if "added_mass_kg" in run.conditions:
                block = {v: float(run.conditions[c][k]) if c in run.conditions else 0.0 for c, v in ADDED.items()}
                added.append(block)
            out.append((f"{run.id} / {point}", fields, added, run, k))
    return out


def build(ds: Dataset, params: VehicleParams, free: tuple, sensor: sen.SensorModel = sen.SYNTHETIC,
          huber: float | None = None, dt_s: float | None = None,
          backend: tdyn_backend.Backend = tdyn_backend.Planar(), buckets: bool = False) -> Problem:
    """The batched problem of a dataset for a vehicle and a free set; the time series roll out on
    backend (a tdyn.backend object), steady runs need one that solves steady states; sensor: the
    nuisance terms of the front-axle torque channel (steady targets take none). buckets: pad the grid
    to bucket(N, STEPS_PER_OCTAVE) steps and the batch to bucket(R, RUNS_PER_OCTAVE) entries (then to a
    multiple of the device count, as always), masked, the padding entries with sensor terms of their
    own in the program's vector, so that the programs depend on the buckets, not on the campaign."""
    if ds.runs[0].steady and not backend.steady:
        raise DatasetError(f"{ds.root}: steady runs are planar steady states; the {backend.name} backend fits "
                           "time series only")
    entries = _entries(ds, params)
    n_real = len(entries)
    devices = jax.local_devices()  # under jax.distributed each process fits on its own devices
    R = bucket(n_real, RUNS_PER_OCTAVE) if buckets else n_real
    R = -(-R // len(devices)) * len(devices)
    entries += [entries[-1]] * (R - n_real)  # padding: masked out below
    steady_kind = ds.runs[0].steady
    if steady_kind:
        params = dataclasses.replace(params, driveline=dataclasses.replace(params.driveline, drive="speed"))
        sensor = sen.SensorModel(offset=False)
    dt = simulation_dt(ds, params, dt_s)
    params = set_field(params, "sim.dt_s", dt)
    M = max(1, max(len(e[2]) for e in entries))
    batch = stack([with_added_masses(params, e[2], M) for e in entries])
    names = sorted({k for e in entries for k in e[1]})
    for name in names:
        default = np.asarray(get_field(params, name))
        batch = set_field(batch, name, np.array([e[1].get(name, default) for e in entries]))
    P = len(free)
    cond_value, cond_active = np.zeros((P, R)), np.zeros((P, R))
    for i, f in enumerate(free):
        for j, e in enumerate(entries):
            if f.name in e[1]:
                cond_value[i, j], cond_active[i, j] = e[1][f.name], 1.0
    C = len(ds.targets)
    if steady_kind:
        t, n_steps = np.zeros(1), 1
        data, mask = np.zeros((C, R, 1)), np.zeros((C, R, 1))
        for j, (_, _, _, run, k) in enumerate(entries[:n_real]):
            for c, name in enumerate(ds.targets):
                if name in run.channels:
                    data[c, j, 0], mask[c, j, 0] = run.channels[name][k], 1.0
        inputs = []
        for _, _, _, run, _ in entries:
            s = run.settings
            inputs.append(scenario.constant(s["carrier_speed_rad_s"], grade_rad=math.atan(s["grade_pct"] / 100.0)))
    else:
        t, values, masks = grid(ds, dt)
        n_steps = t.size
        N = bucket(n_steps, STEPS_PER_OCTAVE) if buckets else n_steps
        t = np.arange(N) * dt
        data, mask = np.zeros((C, R, N)), np.zeros((C, R, N))
        data[:, :n_real, :n_steps], mask[:, :n_real, :n_steps] = np.stack(values), np.stack(masks)
        inputs = [run_inputs(e[3], params, dt, t.size) for e in entries]
    mask[:, n_real:] = 0.0
    inputs = stack(inputs)
    arrays = _shard(Arrays(batch, inputs, jnp.asarray(cond_value), jnp.asarray(cond_active), jnp.asarray(data),
                           jnp.asarray(mask), jnp.asarray(float(ds.sigma_Nm))), devices)
    n_program = R if buckets else n_real
    static = Static(tuple(free), steady_kind, ds.targets, sensor, huber, n_program, backend=backend.at_dt(dt), dt_s=dt)
    where = {name: P + i for i, name in enumerate(sensor.names(range(n_program)))}
    columns = np.array(list(range(P)) + [where[name] for name in sensor.names(range(n_real))], int)
    template = np.concatenate([np.zeros(P), sensor.neutral(range(n_program))])
    return Problem(ds, params, static, arrays, tuple(e[0] for e in entries[:n_real]), t, dt, n_steps, columns,
                   template)


def _shard(arrays: Arrays, devices) -> Arrays:
    """Spread the batch axis over the local devices (CPU cores exposed as devices by the entry point,
    or GPUs): each device rolls out its share of the runs."""
    if len(devices) == 1:
        return arrays
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(devices), ("batch",))
    first, second = NamedSharding(mesh, PartitionSpec("batch")), NamedSharding(mesh, PartitionSpec(None, "batch"))
    return Arrays(jax.device_put(arrays.params, first), jax.device_put(arrays.inputs, first),
                  *(jax.device_put(a, second) for a in (arrays.cond_value, arrays.cond_active, arrays.data, arrays.mask)),
                  jax.device_put(arrays.sigma, NamedSharding(mesh, PartitionSpec())))


def _params(static: Static, theta, arrays: Arrays) -> VehicleParams:
    """The batch's vehicle parameters [R] for physical parameters theta [P]: each free field theta_i,
    or the run's own value where its condition sets the field."""
    p = arrays.params
    for i, f in enumerate(static.free):
        p = set_field(p, f.name, jnp.where(arrays.cond_active[i] > 0, arrays.cond_value[i], theta[i]))
    return p


def _model(static: Static, theta, arrays: Arrays):
    """Model channels [C, R, N] for physical parameters theta [P]."""
    p = _params(static, theta, arrays)
    if static.steady:
        _, out = jax.vmap(steady.steady_state)(p, arrays.inputs)
        return jnp.stack([out[c] for c in static.targets])[..., None]

    def one(q, u):
        _, out = tdyn_backend.rollout(static.backend, q, u, checkpoint_steps=static.checkpoint_steps)
        return jnp.stack([out[c] for c in static.targets])

    return jnp.swapaxes(jax.vmap(one)(p, arrays.inputs), 0, 1)


def _model_tangents(static: Static, u, arrays: Arrays):
    """(model channels y [C, R, N], dy/du [C, R, N, P]) at optimiser variables u [P]: time series by
    forward sensitivities through the rollouts (tdyn.backend.tangent_rollouts), steady runs by jacfwd."""
    model = lambda uu: _model(static, prm.to_theta(static.free, uu), arrays)
    if static.steady:
        dy, y = jax.jacfwd(lambda uu: (lambda m: (m, m))(model(uu)), has_aux=True)(u)
        return y, dy
    params_of = lambda uu: _params(static, prm.to_theta(static.free, uu), arrays)
    return tdyn_backend.tangent_rollouts(static.backend, params_of, u, arrays.inputs, static.targets)


def _huber(e, delta):
    """psi(e) with psi^2/2 = Huber(e), and psi'(e); double where keeps the sqrt branch finite."""
    big = jnp.abs(e) > delta
    arg = jnp.where(big, 2.0 * delta * jnp.abs(e) - delta * delta, 1.0)
    root = jnp.sqrt(arg)
    return jnp.where(big, jnp.sign(e) * root, e), jnp.where(big, delta / root, 1.0)


def _evaluate(static: Static, x, arrays: Arrays, with_jacobian: bool = True):
    C, R, N = arrays.data.shape
    P = len(static.free)
    u = x[:P]
    o, d, g, tau = sen.split(static.sensor, x[P:], R, static.n_entries)
    model = lambda uu: _model(static, prm.to_theta(static.free, uu), arrays)
    if with_jacobian:
        y, dy = _model_tangents(static, u, arrays)
    else:
        y = model(u)
    front = jnp.asarray([t == "front_axle_torque_Nm" for t in static.targets], x.dtype)[:, None, None]
    t = jnp.arange(N, dtype=x.dtype) * static.dt_s
    taus = front[..., 0] * tau[None, :]  # the sensor model belongs to the front-axle torque sensor
    ys, dys = sen.delayed(y, taus, static.dt_s) if static.sensor.delay != "off" else (y, jnp.zeros_like(y))
    gain = 1.0 + front * (g - 1.0)
    m = arrays.mask
    e = m * (gain * ys + front * (o[None, :, None] + d[None, :, None] * t) - arrays.data) / arrays.sigma
    psi, dpsi = _huber(e, static.huber) if static.huber else (e, jnp.ones_like(e))
    theta = prm.to_theta(static.free, u)
    priors = [(i, f) for i, f in enumerate(static.free) if f.prior_sd is not None]
    r = jnp.concatenate([psi.reshape(-1)] + [((theta[i] - f.prior_mean) / f.prior_sd)[None] for i, f in priors])
    if not with_jacobian:
        return r, y
    dys_du = sen.delayed_tangents(dy, taus, static.dt_s) if static.sensor.delay != "off" else dy
    cols = [(m * gain / arrays.sigma)[..., None] * dys_du]
    cols += sen.columns(static.sensor, m * front / arrays.sigma, ys, dys, g, t, static.n_entries)
    J = (dpsi[..., None] * jnp.concatenate(cols, axis=-1)).reshape(C * R * N, -1)
    if priors:
        dth = jax.jacfwd(lambda uu: prm.to_theta(static.free, uu))(u).diagonal()
        rows = jnp.zeros((len(priors), J.shape[1]), J.dtype)
        for k, (i, f) in enumerate(priors):
            rows = rows.at[k, i].set(dth[i] / f.prior_sd)
        J = jnp.concatenate([J, rows], axis=0)
    return r, J, y


def jacobian(static: Static, x, arrays: Arrays):
    """(J [n, K'], y [C, R, N]) at one program vector x [K'] (Problem.expand), traceable in x and arrays (experiment
    design differentiates the information of a run through its settings, docs/model.md section 6.8)."""
    _, J, y = _evaluate(static, x, arrays)
    return J, y


def _evaluate_many(static: Static, X, arrays: Arrays, with_jacobian: bool):
    if X.shape[0] == 1:  # one start: no vmap, whose batching of the rollouts' scan costs seconds of tracing
        return jax.tree.map(lambda a: a[None], _evaluate(static, X[0], arrays, with_jacobian))
    return jax.vmap(lambda x: _evaluate(static, x, arrays, with_jacobian))(X)


def evaluate(problem: Problem, X, with_jacobian: bool = True):
    """Residuals r [S, n], Jacobians J [S, n, K] and model channels y [S, C, R, N] at optimiser
    vectors X [S, K] (several starts at once; one compile per problem shape, its traced program kept
    on disk by tdyn.programs, so a warm run does not trace it). The program takes the vectors
    expanded (Problem.expand); the Jacobian's columns of the padding entries are dropped."""
    arrays = problem.arrays
    placed = arrays.data.sharding
    if isinstance(placed, jax.sharding.NamedSharding):  # the runs spread over devices: X on each of them
        placed = jax.sharding.NamedSharding(placed.mesh, jax.sharding.PartitionSpec())
    X = jax.device_put(problem.expand(np.atleast_2d(np.asarray(X, float))), placed)
    fun = lambda X, arrays: _evaluate_many(problem.static, X, arrays, with_jacobian)
    out = jax.device_get(programs.compiled(fun, (problem.static, with_jacobian), X, arrays)(X, arrays))
    if not with_jacobian:
        return out
    r, J, y = out
    return r, J[..., problem.columns], y
