"""Design-space sweeps (DESIGN 1, 7): the Cartesian product of grids over vehicle and scenario fields,
evaluated in fixed-size chunks by vmap, sharded over the devices, with optional sensitivities.

A grid axis names a dotted field and its values: any scalar field of the vehicle TOML (`body.cog_x_m`,
`tire.k_z_N_per_m`, `ground.K_m`, ...), a static choice (`driveline.axle_diff=nospin,locked`, one
compile per combination), or a scenario field (SCENARIO): `steer.mode` (fws / 4ws), `steer.radius_m`
(reference radius, DESIGN 3.6), `scenario.carrier_speed_rad_s`, `scenario.pedal`, `scenario.grade_pct`,
`scenario.motor_torque_Nm`. Every value is checked against its field's range, and the relations
between fields (CoG inside the wheelbase, ordered hydraulic settings, ...) at every corner of the grid:
each of those relations is monotone in each field, so it holds on the whole box when it holds at the
corners.

Each design point is a vector x [F] of its numeric grid values (and a 0/1 flag for 4WS). One point
function sets the fields (`set_field`), builds the inputs and returns the chosen outputs [K]:
- steady: `steady_state` of constant inputs (DESIGN 3.8), straight or a steady circle;
- rollout: the protocol's inputs (straight, or the steering cycle for FWS / 4WS turns) scaled per point (every protocol
  is linear in its command amplitudes: speed, torque, pedal, grade, steer angles) rolled out from rest by
  `simulate.step` in `lax.scan`, keeping only the last step's outputs and the reference point's path,
  so memory per point does not grow with the outputs logged; straight runs report the lateral deviation
  of the rear-axle centre (DESIGN 3.6) at `distance_m` of path (or at the end of the run) and the path
  covered; steering runs report the end of the steady circle of the steering cycle. With
  backend "mjx" the same inputs drive the 3D model (tdyn.mjx.dynamics.stepper) on flat ground.
With `grad`, `jax.jacfwd` of the point function adds d(output)/d(field) for every numeric field: forward
mode through the rollout, implicit-function derivatives through the steady state (custom_root).

Points are evaluated in chunks of a fixed size (`chunk` points per device, a multiple of LANES; the
last chunk padded with copies of the last point and the padding dropped), so there is one compile per
chunk shape and memory stays bounded by the chunk. The batch axis of each chunk is sharded over a mesh of the devices
(`jax.sharding`), and each device evaluates its shard with the same single-device program, so the table
does not depend on the device count: each point's arithmetic is independent of the others', and the
shard size is the same on any number of devices, while a partitioned (SPMD: jit or shard_map over the
mesh) program was measured to differ from the single-device one in the last bit. Other chunk sizes
agree to rounding (the last bit of a derivative may differ). The
per-device programs compile side by side. Under `jax.distributed` the mesh spans every process's
devices; each process evaluates the shards on its own devices and gathers the full table.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import sys
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from tdyn import scenario, simulate, steering
from tdyn.steady import steady_state
from tdyn.params import CHOICES, SCHEMA, SECTIONS, ParamError, Spec, VehicleParams, set_field, to_dict, validate
from tdyn.vehicle import derivative, drive_source, initial_state

# Scenario fields a grid may name besides the vehicle's (defaults: the CLI's `tdyn simulate`).
SCENARIO: dict[str, Spec] = {
    "steer.radius_m": Spec(None, 0.0, 1e4, "m", lo_open=True, doc="reference radius of the turn (left)"),
    "scenario.carrier_speed_rad_s": Spec(3.0, 0.0, 50.0, "rad/s", doc="speed drive command"),
    "scenario.pedal": Spec(0.4, 0.0, 1.0, doc="walking pedal of the hydrostatic drive"),
    "scenario.grade_pct": Spec(0.0, -60.0, 60.0, "%", doc="uphill road grade"),
    "scenario.motor_torque_Nm": Spec(0.0, -2000.0, 2000.0, "N m", doc="torque drive command"),
}
MODE = "steer.mode"
PROTOCOLS = ("straight", "fws", "4ws")
BACKENDS = ("planar", "mjx")
STEERING_CYCLE_FIELDS = ("steer.radius_m", "scenario.carrier_speed_rad_s", "scenario.pedal")
DEFAULT_OUTPUTS = ("front_axle_torque_Nm", "rear_axle_torque_Nm", "front_share", "windup_power_W",
                   "vehicle_speed_mps", "yaw_rate_rad_s")
STRAIGHT_OUTPUTS = ("lateral_deviation_m", "path_m")
DEFAULT_CHUNK = {"steady": 2048, "rollout": 256}
CONVERGED = 1e-6  # steady_residual of a converged steady state
# Points per device in a chunk come in multiples of LANES, the widest SIMD vector of doubles (AVX-512),
# so no point falls in a scalar remainder loop. A device's share of a chunk (its shard) has the same
# size on any number of devices, so the table's bits do not depend on the device count; other shard
# sizes may change the last bit of a derivative (measured: 8 against 16 points).
LANES = 8


@dataclass(frozen=True)
class Axis:
    """One grid axis: a dotted field and its values (floats, or strings for a choice)."""

    name: str
    values: tuple

    @property
    def numeric(self) -> bool:
        return not isinstance(self.values[0], str)


def _spec(name: str) -> Spec | tuple[str, ...]:
    """The range (Spec) or the choices of a grid field; ParamError naming the known fields."""
    if name in SCENARIO:
        return SCENARIO[name]
    if name == MODE:
        return steering.MODES
    section, _, key = name.partition(".")
    if section in ("steer", "scenario"):
        known = [MODE, *SCENARIO]
        raise ParamError(f"--grid {name}: unknown scenario field; known: {', '.join(known)}")
    if section not in SECTIONS or not key:
        raise ParamError(f"--grid {name}: expected section.field with a section of {', '.join(SECTIONS)}, "
                         f"or a scenario field ({MODE}, {', '.join(SCENARIO)})")
    if (section, key) in CHOICES:
        return CHOICES[(section, key)]
    if key not in SCHEMA[section]:
        known = sorted([*SCHEMA[section], *(k for s, k in CHOICES if s == section)])
        raise ParamError(f"--grid {name}: unknown field; known fields of [{section}]: {', '.join(known)}")
    return SCHEMA[section][key]


def axis(name: str, values) -> Axis:
    """A validated grid axis: every value inside the field's range (or one of its choices)."""
    spec = _spec(name)
    values = tuple(values)
    if not values:
        raise ParamError(f"--grid {name}: no values")
    if isinstance(spec, tuple):
        for v in values:
            if v not in spec:
                raise ParamError(f"--grid {name}={v}: not one of {', '.join(spec)}")
        return Axis(name, values)
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
            raise ParamError(f"--grid {name}={v!r}: not a finite number (valid range {spec.range_text()})")
        if not spec.contains(float(v)):
            raise ParamError(f"--grid {name}={float(v):g}: outside the valid range {spec.range_text()}")
        out.append(float(v))
    if len(set(out)) != len(out):
        raise ParamError(f"--grid {name}: repeated values")
    return Axis(name, tuple(out))


def parse_grid(text: str) -> Axis:
    """`FIELD=start:stop:n` (n evenly spaced values, both ends included) or `FIELD=v1,v2,...`."""
    if "=" not in text:
        raise ParamError(f"--grid {text!r}: expected FIELD=start:stop:n or FIELD=v1,v2,... "
                         "(e.g. body.cog_x_m=1.0:2.0:21, steer.radius_m=4.7,6.6,8.8)")
    name, rhs = (s.strip() for s in text.split("=", 1))
    spec = _spec(name)
    if isinstance(spec, tuple):
        return axis(name, [v.strip() for v in rhs.split(",")])
    if ":" in rhs:
        parts = rhs.split(":")
        try:
            if len(parts) != 3:
                raise ValueError
            start, stop, n = float(parts[0]), float(parts[1]), int(parts[2])
        except ValueError:
            raise ParamError(f"--grid {text}: expected start:stop:n with numbers start, stop and an integer "
                             "n >= 1") from None
        if n < 1 or (n == 1 and start != stop):
            raise ParamError(f"--grid {text}: n = {n} must be >= 2 (or 1 with start = stop)")
        return axis(name, np.linspace(start, stop, n).tolist())
    try:
        values = [float(v) for v in rhs.split(",")]
    except ValueError:
        raise ParamError(f"--grid {text}: values must be numbers (valid range {spec.range_text()})") from None
    return axis(name, values)


def points(axes: list[Axis]) -> dict[str, np.ndarray]:
    """The Cartesian product of the axes, first axis slowest: {name: values [n]}."""
    names = [a.name for a in axes]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ParamError(f"--grid {dup}: given twice")
    rows = list(itertools.product(*(a.values for a in axes)))
    return {a.name: np.array([r[i] for r in rows], dtype=object if not a.numeric else float)
            for i, a in enumerate(axes)}


def _vehicle_fields(axes) -> list[Axis]:
    return [a for a in axes if a.name.split(".")[0] in SECTIONS]


def check_corners(params: VehicleParams, axes: list[Axis], where: str = "--grid") -> None:
    """Validate the vehicle at every corner of the grid (each numeric field at its least and greatest
    value, every choice), so the relations between fields hold over the whole grid."""
    fields = _vehicle_fields(axes)
    base = to_dict(params)
    choices = [a.values if not a.numeric else (min(a.values), max(a.values)) for a in fields]
    for corner in itertools.product(*choices):
        raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
        for a, v in zip(fields, corner):
            section, key = a.name.split(".")
            raw[section][key] = v
        if raw["ground"]["type"] == "hard":
            for key in ("n", "k_c_N_per_m_n1", "k_phi_N_per_m_n2"):
                if not any(a.name == f"ground.{key}" for a in fields):
                    raw["ground"].pop(key, None)
        at = ", ".join(f"{a.name}={v:g}" if not isinstance(v, str) else f"{a.name}={v}" for a, v in zip(fields, corner))
        validate(raw, f"{where} (at {at})" if at else where)


@dataclass(frozen=True)
class Plan:
    """The static description of a sweep's point function (hashable: one compile per plan and shape)."""

    kind: str  # steady, straight (rollout), cycle (rollout of the steering cycle; FWS or 4WS per point)
    vehicle: tuple[str, ...]  # numeric vehicle fields, in x order
    scenario: tuple[str, ...]  # numeric scenario fields, after them in x
    outputs: tuple[str, ...]
    steering: bool  # a turn (steer.radius_m given)
    convention: str = "reference"
    distance_m: float | None = None
    grad: bool = False
    backend: str = "planar"  # planar (simulate.step) or mjx (the 3D model, tdyn.mjx, flat ground); rollouts only
    substeps: int = 1  # mjx: MJX steps per logged sample


def _command(plan: Plan, p: VehicleParams, x, four_ws):
    """The inputs of one instant for a design point (the amplitudes of a rollout protocol)."""
    s = {k: SCENARIO[k].default for k in SCENARIO}
    s.update({name: x[len(plan.vehicle) + i] for i, name in enumerate(plan.scenario)})
    steer = jnp.zeros(4)
    if plan.steering:
        L, t, R = p.body.wheelbase_m, p.body.track_m, s["steer.radius_m"]
        turn = {m: steering.ackermann(m, steering.reference_radius(m, R, L, t, plan.convention), L, t)
                for m in steering.MODES}
        steer = jnp.where(four_ws > 0.5, turn["4ws"], turn["fws"])
    return scenario.constant(s["scenario.carrier_speed_rad_s"], s["scenario.motor_torque_Nm"],
                             jnp.arctan(s["scenario.grade_pct"] / 100.0), steer, s["scenario.pedal"], motor_large=1.0)


def _derived(out: dict) -> dict:
    f, r = out["front_axle_torque_Nm"], out["rear_axle_torque_Nm"]
    total = f + r
    ok = jnp.abs(total) > 1e-9
    return {**out, "front_share": jnp.where(ok, f / jnp.where(ok, total, 1.0), jnp.nan)}


def _values(plan: Plan, base: VehicleParams, template, x, four_ws):
    """The chosen outputs [K] of one design point x [F] (the point function)."""
    p = base
    for i, name in enumerate(plan.vehicle):
        p = set_field(p, name, x[i])
    u = _command(plan, p, x, four_ws)
    if plan.kind == "steady":
        _, out = steady_state(p, u)
        out = _derived(out)
        return jnp.stack([out[k] for k in plan.outputs])

    first = jax.tree.map(lambda prof, amp: prof[0] * amp, template, u)
    state0, step = _stepper(plan.backend, p, first, plan.substeps)

    def body(carry, unit):
        state, _ = carry
        state, out = step(state, jax.tree.map(jnp.multiply, unit, u))
        return (state, out), (out["ref_x_m"], out["ref_y_m"])

    shapes = jax.eval_shape(lambda: step(state0, first)[1])
    zeros = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)
    (_, last), (ref_x, ref_y) = jax.lax.scan(body, (state0, zeros), template)
    out = _derived(last)
    if plan.kind == "straight":
        out["lateral_deviation_m"], out["path_m"] = simulate.path_deviation(ref_x, ref_y, plan.distance_m)
    return jnp.stack([out[k] for k in plan.outputs])


def _stepper(backend: str, p: VehicleParams, first, substeps: int = 1):
    """(initial state at rest, step(state, inputs) -> (state, outputs)) of one logged sample."""
    if backend == "mjx":
        from tdyn.mjx import dynamics, terrain

        return dynamics.stepper(p, first, terrain.flat(), substeps)
    return initial_state(p, first), lambda state, u: simulate.step(p, state, u)


@functools.lru_cache(maxsize=None)
def _batched(plan: Plan):
    """The jitted chunk function: the point function vmapped over the points of a chunk."""

    def one(base, template, x, four_ws):
        f = lambda z: _values(plan, base, template, z, four_ws)
        if plan.grad:
            return _value_and_jacfwd(f, x)
        v = f(x)
        return v, jnp.zeros(v.shape + (0,), v.dtype)

    return jax.jit(jax.vmap(one, in_axes=(None, None, 0, 0)))


_EXECUTABLES: dict = {}


def _executables(plan: Plan, base_on: dict, tmpl_on: dict, shard_rows: int, n_fields: int) -> dict:
    """{device: compiled chunk function for a shard of shard_rows points}: one single-device program
    per device, compiled side by side in threads (the compiler releases the GIL)."""
    from concurrent.futures import ThreadPoolExecutor

    from jax.sharding import SingleDeviceSharding

    fn = _batched(plan)
    f = jnp.result_type(float)

    def build(d):
        key = (plan, d, shard_rows, n_fields, jax.tree.structure(base_on[d]),
               tuple(a.shape for a in jax.tree.leaves(tmpl_on[d])))
        if key not in _EXECUTABLES:
            sd = SingleDeviceSharding(d)
            x = jax.ShapeDtypeStruct((shard_rows, n_fields), f, sharding=sd)
            w = jax.ShapeDtypeStruct((shard_rows,), f, sharding=sd)
            _EXECUTABLES[key] = fn.lower(base_on[d], tmpl_on[d], x, w).compile()
        return _EXECUTABLES[key]

    devices = list(base_on)
    if len(devices) == 1:
        return {devices[0]: build(devices[0])}
    with ThreadPoolExecutor(len(devices)) as pool:
        return dict(zip(devices, pool.map(build, devices)))


def _run_chunk(compiled: dict, base_on: dict, tmpl_on: dict, x: np.ndarray, four: np.ndarray, sharding):
    """One chunk: the points laid out over the mesh (NamedSharding over the batch axis), each device's
    shard evaluated by the single-device program (dispatched asynchronously, so the devices work in
    parallel), the shards assembled into global arrays (values [C, K], Jacobians [C, K, F])."""
    X, W = _global(x, sharding), _global(four, sharding)
    w_on = {s.device: s.data for s in W.addressable_shards}
    outs = [compiled[s.device](base_on[s.device], tmpl_on[s.device], s.data, w_on[s.device])
            for s in X.addressable_shards]
    C = x.shape[0]
    val = jax.make_array_from_single_device_arrays((C,) + outs[0][0].shape[1:], sharding, [o[0] for o in outs])
    jac = jax.make_array_from_single_device_arrays((C,) + outs[0][1].shape[1:], sharding, [o[1] for o in outs])
    return val, jac


def _value_and_jacfwd(f, x):
    """f(x) [K] and its forward-mode Jacobian [K, F], from one vmapped jvp over the unit tangents."""
    basis = jnp.eye(x.shape[0], dtype=x.dtype)
    val, tang = jax.vmap(lambda v: jax.jvp(f, (x,), (v,)), out_axes=(None, 1))(basis)
    return val, tang


def template(kind: str, dt_s: float, duration_s: float):
    """The unit-amplitude inputs [N] of a rollout (kind "straight", or "cycle": the steering cycle up to
    the end of its steady circle), every command 1 and steer 1 rad on each wheel: a design point's
    inputs are these times its command amplitudes (the inputs of one instant from _command)."""
    if kind == "straight":
        return scenario.straight(duration_s, dt_s, carrier_speed_rad_s=1.0, motor_torque_Nm=1.0, grade_rad=1.0,
                                 pedal=1.0, motor_large=1.0)
    u = scenario.steering_cycle(dt_s, np.ones(4), carrier_speed_rad_s=1.0, pedal=1.0, motor_large=1.0)
    end = min(int(round(scenario.steering_cycle_circle_end_s() / dt_s)) + 1, u.grade_rad.shape[0])
    return jax.tree.map(lambda a: a[:end], u)


class Progress:
    """A progress bar on stderr over the design points: redrawn in place on a terminal, else one line
    per tenth of the work."""

    def __init__(self, total: int, stream=None, width: int = 24, header: str = ""):
        self.total, self.width, self.header = total, width, header
        self.stream = sys.stderr if stream is None else stream
        self.t0, self.shown = time.perf_counter(), -1
        self.tty = hasattr(stream, "isatty") and stream.isatty()

    def __call__(self, done: int) -> None:
        if self.header:  # printed once the grid is validated, before the compile
            self.stream.write(self.header + "\n")
            self.header = ""
        tenth = int(10 * done / self.total)
        if not self.tty and tenth == self.shown and done < self.total:
            return
        self.shown = tenth
        s = time.perf_counter() - self.t0
        filled = int(round(self.width * done / self.total))
        rate = f"{done / s:.3g} points/s" if s > 0 and done else "compiling ..."
        self.stream.write(f"{chr(13) if self.tty else ''}  [{'#' * filled}{'.' * (self.width - filled)}] "
                          f"{done}/{self.total} points  {rate}  ({s:.0f} s){'' if self.tty else chr(10)}")
        if self.tty and done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def _mesh(devices):
    from jax.sharding import Mesh

    return Mesh(np.array(devices), ("batch",))


def _global(a: np.ndarray, sharding):
    """A jax.Array with this sharding from host data that every process holds in full."""
    a = np.asarray(a)
    return jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx])


def _fetch(a) -> np.ndarray:
    if jax.process_count() == 1:
        return np.asarray(a)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(a, tiled=True))


@dataclass
class Result:
    """A sweep's table: the grid columns, outputs [n] and sensitivities d(output)/d(field) [n]."""

    axes: list[Axis]
    columns: dict[str, np.ndarray]  # grid values, then outputs, then d(output)/d(field)
    outputs: tuple[str, ...]
    grad_fields: tuple[str, ...]
    kind: str
    wall_s: float
    devices: int
    chunk: int
    n_compiles: int

    @property
    def n(self) -> int:
        return len(next(iter(self.columns.values())))


def grad_column(output: str, field: str) -> str:
    return f"d({output})/d({field})"


def _kind(is_steady: bool, protocol: str, axes: list[Axis]) -> tuple[str, bool]:
    """(kind of the point function, whether the points turn), after checking the grid fits."""
    names = {a.name for a in axes}
    if protocol not in PROTOCOLS:
        raise ParamError(f"unknown sweep protocol {protocol!r}; known: {', '.join(PROTOCOLS)}")
    turn = "steer.radius_m" in names
    if protocol != "straight" and MODE in names:
        raise ParamError(f"--grid {MODE} and --protocol {protocol} both set the steering mode; give one")
    if (protocol != "straight" or MODE in names) and not turn:
        raise ParamError("a turn needs --grid steer.radius_m=... (the seed study's radii: 4.7,6.6,8.8)")
    if turn and protocol == "straight" and MODE not in names:
        raise ParamError("--grid steer.radius_m needs --protocol fws|4ws or --grid steer.mode=fws,4ws")
    if is_steady:
        return "steady", turn
    if "sim.dt_s" in names:
        raise ParamError("--grid sim.dt_s: a rollout's step count follows dt; set it with --set sim.dt_s=...")
    if turn:
        for name in names - set(STEERING_CYCLE_FIELDS) - {MODE}:
            if name.split(".")[0] == "scenario":
                raise ParamError(f"--grid {name}: the steering cycle does not vary this command; "
                                 f"it varies {', '.join(STEERING_CYCLE_FIELDS)}")
        return "cycle", turn
    return "straight", turn


def run(params: VehicleParams, axes: list[Axis], steady: bool = True, protocol: str = "straight", outputs=None,
        grad: bool = False,
        duration_s: float = 10.0, distance_m: float | None = None, convention: str = "reference",
        chunk: int | None = None, devices=None, progress=None, backend: str = "planar") -> Result:
    """Evaluate every point of the grid (the Cartesian product of axes, first axis slowest).

    - params: the vehicle (unbatched); its static fields may be overridden by choice axes.
    - steady: steady states (constant inputs) if True, else rollouts from rest of duration_s.
    - protocol: "straight", or "fws" / "4ws": turns of the radii of a steer.radius_m axis (steady
      circles, or rollouts of the steering cycle with the values at the end of its circle). A
      steer.mode axis gives the mode per point instead. Straight rollouts report the lateral deviation
      at distance_m of path (or at the end of the run).
    - outputs: scalar output channels (default DEFAULT_OUTPUTS, plus STRAIGHT_OUTPUTS for straight
      rollouts, plus steady_residual for steady sweeps).
    - grad: add d(output)/d(field) columns for every numeric axis (forward mode).
    - chunk: points per device per compiled call (default 2048 steady, 256 rollout; no larger than the
      grid, rounded up to a multiple of LANES); a chunk holds chunk x devices points.
    - devices: the devices to shard over (default: every device, jax.devices()).
    - progress: a callable(done points), e.g. Progress(n).
    - backend: "planar", or "mjx" for rollouts of the 3D model on flat ground (tdyn.mjx; needs the
      mjx extra; grades are real planes there, scenario.grade_pct).
    Returns a Result; raises ParamError for a grid that does not fit the vehicle or the kind.
    """
    t0 = time.perf_counter()
    if backend not in BACKENDS:
        raise ParamError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    if backend == "mjx" and steady:
        raise ParamError("--steady solves the planar model; the mjx backend rolls out only "
                         "(drop --steady or use --backend planar)")
    kind, turn = _kind(steady, protocol, axes)
    check_corners(params, axes)
    grid = points(axes)
    n = len(next(iter(grid.values()))) if grid else 1
    numeric = [a for a in axes if a.numeric]
    vehicle_names = tuple(a.name for a in numeric if a.name.split(".")[0] in SECTIONS)
    scenario_names = tuple(a.name for a in numeric if a.name in SCENARIO)
    statics = [a for a in axes if not a.numeric and a.name != MODE]
    if outputs is None:
        outputs = DEFAULT_OUTPUTS + (STRAIGHT_OUTPUTS if kind == "straight" else ())
    outputs = tuple(outputs)
    if grad and not numeric:
        raise ParamError("--grad needs a numeric grid axis (a field with number values)")
    X = np.stack([grid[name] for name in vehicle_names + scenario_names], axis=1) if numeric else np.zeros((n, 0))
    X = X.astype(float)
    if MODE in grid:
        four = (grid[MODE] == "4ws").astype(float)
    else:
        four = np.full(n, 1.0 if protocol == "4ws" else 0.0)
    if turn:
        _check_radii(params, grid, four, convention)
    _check_outputs(params, kind, outputs, backend)
    if kind == "steady" and "steady_residual" not in outputs:
        outputs = outputs + ("steady_residual",)
    substeps = 1
    if backend == "mjx":
        from tdyn.mjx import dynamics

        substeps = dynamics.default_substeps(float(params.sim.dt_s))
    plan = Plan(kind, vehicle_names, scenario_names, outputs, turn, convention, distance_m, bool(grad), backend, substeps)
    devices = list(devices if devices is not None else jax.devices())
    D = len(devices)
    per_device = chunk or DEFAULT_CHUNK["steady" if kind == "steady" else "rollout"]
    per_device = -(-min(per_device, n) // LANES) * LANES  # the same on any number of devices
    size = per_device * D
    mesh = _mesh(devices)
    from jax.sharding import NamedSharding, PartitionSpec

    batch = NamedSharding(mesh, PartitionSpec("batch"))
    dt = float(params.sim.dt_s)
    tmpl = scenario.constant() if kind == "steady" else template(kind, dt, duration_s)
    groups = []
    for static_values, rows in _groups(statics, grid, n):
        base = params
        for a, v in zip(statics, static_values):
            section, key = a.name.split(".")
            base = dataclasses.replace(base, **{section: dataclasses.replace(getattr(base, section), **{key: v})})
        if kind == "steady" and drive_source(base).steady_guess is None:
            raise ParamError(f"--steady: a steady state needs a drive that fixes the speed (speed, hydrostatic); "
                             f"driveline.drive = {base.driveline.drive!r} does not")
        groups.append((base, rows))
    if progress:
        progress(0)
    local = [d for d in mesh.devices.flat if d.process_index == jax.process_index()]
    tmpl_on = {d: jax.device_put(tmpl, d) for d in local}

    values = np.full((n, len(outputs)), np.nan)
    sens = np.full((n, len(outputs), X.shape[1]), np.nan) if grad else None
    done, compiles = 0, 0
    for base, rows in groups:
        base_on = {d: jax.device_put(base, d) for d in local}
        compiled = _executables(plan, base_on, tmpl_on, size // D, X.shape[1])
        compiles += 1
        pending = None
        for start in range(0, rows.size, size):
            idx = rows[start:start + size]
            pad = np.concatenate([idx, np.full(size - idx.size, idx[-1])])
            res = _run_chunk(compiled, base_on, tmpl_on, X[pad], four[pad], batch)
            if pending is not None:
                done = _store(pending, values, sens, done, progress)
            pending = (idx, res)
        done = _store(pending, values, sens, done, progress)
    columns = {a.name: grid[a.name] for a in axes}
    columns.update({k: values[:, i] for i, k in enumerate(outputs)})
    fields = vehicle_names + scenario_names
    if grad:
        for i, k in enumerate(outputs):
            if k == "steady_residual":
                continue
            for j, f in enumerate(fields):
                columns[grad_column(k, f)] = sens[:, i, j]
    return Result(list(axes), columns, outputs, fields if grad else (), kind, time.perf_counter() - t0, D, size, compiles)


def _store(pending, values, sens, done, progress):
    idx, (val, jac) = pending
    values[idx] = _fetch(val)[: idx.size]
    if sens is not None and jac.shape[-1]:
        sens[idx] = _fetch(jac)[: idx.size]
    done += idx.size
    if progress:
        progress(done)
    return done


def _groups(statics: list[Axis], grid: dict, n: int):
    """[(static values, row indices)] for each combination of the static choice axes."""
    if not statics:
        return [((), np.arange(n))]
    keys = list(zip(*(grid[a.name] for a in statics)))
    out = {}
    for i, k in enumerate(keys):
        out.setdefault(k, []).append(i)
    return [(k, np.array(v)) for k, v in out.items()]


def _check_radii(params, grid, four, convention):
    """Every turn is wider than the track (steering.angles' tight-turn limits), point by point."""
    n = four.size
    L = grid.get("body.wheelbase_m", np.full(n, float(params.body.wheelbase_m)))
    t = grid.get("body.track_m", np.full(n, float(params.body.track_m)))
    R = grid["steer.radius_m"]
    lever = np.where(four > 0.5, 0.5 * L, L)
    if convention == "outer-front":
        if np.any(R <= np.hypot(lever, t)):
            i = int(np.argmax(R <= np.hypot(lever, t)))
            raise ParamError(f"--grid steer.radius_m={R[i]:g}: too tight at the outer front wheel for this vehicle "
                             f"(needs > {np.hypot(lever[i], t[i]):.2f} m)")
        R0 = np.sqrt(R * R - lever * lever) - 0.5 * t
    else:
        R0 = R
    if np.any(R0 <= t):
        i = int(np.argmax(R0 <= t))
        raise ParamError(f"--grid steer.radius_m={R[i]:g}: reference radius {R0[i]:.2f} m is too tight for track "
                         f"{t[i]:g} m (needs > {t[i]:g} m)")


def output_names(params: VehicleParams, kind: str, backend: str = "planar") -> tuple[str, ...]:
    """The scalar outputs a sweep of this kind ("steady", "straight", "cycle") on this backend can report."""
    u = scenario.constant(3.0)
    if backend == "mjx":
        state0, step = _stepper(backend, params, u)
        shapes = jax.eval_shape(lambda: step(state0, u)[1])
    else:
        shapes = jax.eval_shape(lambda: derivative(params, initial_state(params, u), u)[2])
    names = [k for k, v in shapes.items() if v.shape == ()] + ["front_share"]
    names += ["steady_residual"] if kind == "steady" else [k for k in ("x_m", "y_m", "heading_rad") if k not in names]
    names += list(STRAIGHT_OUTPUTS) if kind == "straight" else []
    return tuple(names)


def _check_outputs(params, kind, outputs, backend):
    known = output_names(params, kind, backend)
    for k in outputs:
        if k not in known:
            raise ParamError(f"--outputs {k}: not a scalar output of a {kind} sweep on the {backend} backend; "
                             f"known: {', '.join(known)}")


def sensitivity_ranking(result: Result) -> dict[str, list[tuple[str, float]]]:
    """For each output, the numeric fields ordered by how far they move it over the grid: the mean over
    the points of |d(output)/d(field)| times the field's span (max - min of its axis; 1 for a
    single-value axis). Says which design change moves e.g. the split most."""
    spans = {a.name: (max(a.values) - min(a.values)) or 1.0 for a in result.axes if a.numeric}
    out = {}
    for k in result.outputs:
        if k == "steady_residual":
            continue
        scores = [(f, float(np.nanmean(np.abs(result.columns[grad_column(k, f)]))) * spans[f]) for f in result.grad_fields]
        out[k] = sorted(scores, key=lambda s: -s[1])
    return out


def table_csv(result: Result) -> str:
    """The table as CSV: one row per design point, floats written exactly (shortest round-trip repr)."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["point", *result.columns])
    cols = list(result.columns.values())
    for i in range(result.n):
        w.writerow([i, *(c[i] if isinstance(c[i], str) else repr(float(c[i])) for c in cols)])
    return buf.getvalue()


def table_parquet(result: Result) -> bytes | None:
    """The table as Parquet bytes, or None when pyarrow is not installed."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    import io

    cols = {"point": np.arange(result.n)}
    cols.update({k: (v.astype(str) if v.dtype == object else v) for k, v in result.columns.items()})
    buf = io.BytesIO()
    pq.write_table(pa.table(cols), buf)
    return buf.getvalue()



def write(out, result: Result) -> list[str]:
    """Write result's table to the folder out, atomically: table.csv, and table.parquet when pyarrow is
    installed. Returns the file names."""
    from pathlib import Path

    from tdyn import files

    out = Path(out)
    files.atomic_write_text(out / "table.csv", table_csv(result))
    made = ["table.csv"]
    parquet = table_parquet(result)
    if parquet is not None:
        files.atomic_write_bytes(out / "table.parquet", parquet)
        made.append("table.parquet")
    return made


def figure(path, result: Result, output: str) -> None:
    """A PNG of one output over the grid (tdyn.plots.sweep_figure: lines, or a heatmap of two long axes)."""
    from tdyn import plots

    plots.sweep_figure(path, result.axes, result.columns, output)
