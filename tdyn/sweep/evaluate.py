"""Running a design sweep: `prepare` checks the grid against the vehicle and builds the point function's
Plan, `evaluate` runs its chunks over the devices into a Result (docs/model.md section 7); `run` does both."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import jax
import numpy as np

from tdyn import backend as backends
from tdyn import limits
from tdyn import progress as progress_bar
from tdyn import scenario
from tdyn.params import SECTIONS, ParamError, VehicleParams
from tdyn.sweep import devices as dev
from tdyn.sweep.grid import MODE, SCENARIO, Axis, check_corners, check_radii, check_size, kind, points, size
from tdyn.sweep.point import DEFAULT_OUTPUTS, DIAGNOSTICS, STRAIGHT_OUTPUTS, Plan, output_names, template
from tdyn.sweep.table import Result, grad_column
from tdyn.vehicle import drive_source

DEFAULT_CHUNK = {"steady": 2048, "rollout": 256}
PATH_FLOATS = 4  # a rollout's per-step memory per point: the reference point's path and scan buffers


@dataclass(frozen=True)
class Sweep:
    """A checked sweep, ready to evaluate: its plan, the points X [n, F] and 4WS flags [n], the
    vehicle of each combination of static choices with its rows, and the unit-amplitude inputs."""

    plan: Plan
    axes: tuple[Axis, ...]
    grid: dict
    X: np.ndarray
    four: np.ndarray
    groups: tuple
    template: object
    protocol: str
    chunk: int

    @property
    def n(self) -> int:
        return self.X.shape[0]


def _vehicles(params: VehicleParams, statics: list[Axis], grid: dict, n: int, steady: bool) -> tuple:
    """((vehicle, row indices), ...) for each combination of the static choice axes."""
    keys = list(zip(*(grid[a.name] for a in statics))) if statics else [()] * n
    rows: dict = {}
    for i, k in enumerate(keys):
        rows.setdefault(k, []).append(i)
    out = []
    for values, idx in rows.items():
        base = params
        for a, v in zip(statics, values):
            section, key = a.name.split(".")
            base = dataclasses.replace(base, **{section: dataclasses.replace(getattr(base, section), **{key: v})})
        if steady and drive_source(base).steady_guess is None:
            raise ParamError(f"a steady state needs a drive that fixes the speed (speed, hydrostatic); "
                             f"driveline.drive = {base.driveline.drive!r} does not", "steady")
        out.append((base, np.array(idx)))
    return tuple(out)


def _outputs(params, kind_, outputs, backend) -> tuple[str, ...]:
    """The chosen outputs, checked against what a sweep of this kind reports; steady sweeps add DIAGNOSTICS."""
    if outputs is None:
        outputs = DEFAULT_OUTPUTS + (STRAIGHT_OUTPUTS if kind_ == "straight" else ())
    known = output_names(params, kind_, backend)
    for k in outputs:
        if k not in known:
            raise ParamError(f"{k}: not a scalar output of a {kind_} sweep on the {backend.name} backend; "
                             f"known: {', '.join(known)}", "outputs")
    extra = tuple(k for k in DIAGNOSTICS if kind_ == "steady" and k not in outputs)
    return tuple(outputs) + extra


def _check_memory(params: VehicleParams, axes: list[Axis], kind_: str, outputs, grad: bool, duration_s: float,
                  chunk: int | None) -> None:
    """Refuse a sweep whose table, or whose rollout inputs and paths (a chunk's points x the steps, with
    one tangent per numeric axis), would not fit the memory limit (tdyn.limits); a straight rollout
    shorter than two steps."""
    n_grad = sum(a.numeric for a in axes) if grad else 0
    n_out = len(outputs or DEFAULT_OUTPUTS + STRAIGHT_OUTPUTS) + len(DIAGNOSTICS)
    check_size(axes, n_out * (1 + n_grad))
    if kind_ == "straight":
        points_per_chunk = min(chunk or DEFAULT_CHUNK["rollout"], size(axes))
        per_step = limits.FLOAT * (2 * limits.INPUT_FLOATS + PATH_FLOATS * points_per_chunk * (1 + n_grad))
        limits.check_steps(duration_s, float(params.sim.dt_s), per_step, "duration_s")


def prepare(params: VehicleParams, axes: list[Axis], steady: bool = True, protocol: str = "straight", outputs=None,
            grad: bool = False, duration_s: float = 10.0, distance_m: float | None = None,
            convention: str = "reference", chunk: int | None = None,
            backend: backends.Backend = backends.Planar()) -> Sweep:
    """Check a sweep (arguments as `run`) and build it; ParamError naming the argument at fault."""
    if steady and not backend.steady:
        raise ParamError(f"solves the planar model; the {backend.name} backend rolls out only "
                         "(drop steady or use the planar backend)", "steady")
    kind_, turn = kind(steady, protocol, axes, distance_m)
    check_corners(params, axes)
    _check_memory(params, axes, kind_, outputs, grad, duration_s, chunk)
    grid = points(axes)
    n = len(next(iter(grid.values()))) if grid else 1
    numeric = [a for a in axes if a.numeric]
    if grad and not numeric:
        raise ParamError("needs a numeric grid axis (a field with number values)", "grad")
    vehicle = tuple(a.name for a in numeric if a.name.split(".")[0] in SECTIONS)
    scenario_names = tuple(a.name for a in numeric if a.name in SCENARIO)
    X = np.stack([grid[k] for k in vehicle + scenario_names], axis=1).astype(float) if numeric else np.zeros((n, 0))
    four = (grid[MODE] == "4ws").astype(float) if MODE in grid else np.full(n, 1.0 if protocol == "4ws" else 0.0)
    if turn:
        check_radii(params, grid, four, convention)
    backend = backend.at_dt(params.sim.dt_s)
    plan = Plan(kind_, vehicle, scenario_names, _outputs(params, kind_, outputs, backend), turn, convention,
                distance_m, bool(grad), backend)
    statics = [a for a in axes if not a.numeric and a.name != MODE]
    groups = _vehicles(params, statics, grid, n, kind_ == "steady")
    dt = float(params.sim.dt_s)
    tmpl = scenario.constant() if kind_ == "steady" else template(kind_, dt, duration_s)
    per_device = chunk or DEFAULT_CHUNK["steady" if kind_ == "steady" else "rollout"]
    return Sweep(plan, tuple(axes), grid, X, four, groups, tmpl, protocol, dev.shard_rows(per_device, n))


def _store(pending, values, sens, bar):
    idx, (val, jac) = pending
    values[idx] = dev.fetch(val)[: idx.size]
    if sens is not None and jac.shape[-1]:
        sens[idx] = dev.fetch(jac)[: idx.size]
    if bar is not None:
        bar.update(idx.size)


def _table(sweep: Sweep, values, sens) -> dict:
    columns = {a.name: sweep.grid[a.name] for a in sweep.axes}
    columns.update({k: values[:, i] for i, k in enumerate(sweep.plan.outputs)})
    if sens is not None:
        for i, k in enumerate(sweep.plan.outputs):
            if k in DIAGNOSTICS:
                continue
            for j, f in enumerate(sweep.plan.vehicle + sweep.plan.scenario):
                columns[grad_column(k, f)] = sens[:, i, j]
    return columns


def evaluate(sweep: Sweep, devices=None, progress: bool = False) -> Result:
    """Evaluate every point of a prepared sweep over devices (default: every device, jax.devices()),
    sharding each chunk's batch axis over them (tdyn.sweep.devices); progress: a bar on stderr."""
    t0 = time.perf_counter()
    devices = list(devices if devices is not None else jax.devices())
    size = sweep.chunk * len(devices)
    batch = dev.batch_sharding(devices)
    local = dev.local_devices(batch)
    tmpl_on = {d: jax.device_put(sweep.template, d) for d in local}
    plan, X = sweep.plan, sweep.X
    values = np.full((sweep.n, len(plan.outputs)), np.nan)
    sens = np.full((sweep.n, len(plan.outputs), X.shape[1]), np.nan) if plan.grad else None
    bar = progress_bar.bar(sweep.n, "sweep", " points") if progress else None
    for base, rows in sweep.groups:
        base_on = {d: jax.device_put(base, d) for d in local}
        compiled = dev.executables(plan, base_on, tmpl_on, sweep.chunk, X.shape[1])
        pending = None
        for start in range(0, rows.size, size):
            idx = rows[start:start + size]
            pad = np.concatenate([idx, np.full(size - idx.size, idx[-1])])
            res = dev.run_chunk(compiled, base_on, tmpl_on, X[pad], sweep.four[pad], batch)
            if pending is not None:
                _store(pending, values, sens, bar)
            pending = (idx, res)
        _store(pending, values, sens, bar)
    if bar is not None:
        bar.close()
    grad_fields = plan.vehicle + plan.scenario if plan.grad else ()
    return Result(list(sweep.axes), _table(sweep, values, sens), plan.outputs, grad_fields, plan.kind,
                  time.perf_counter() - t0, len(devices), size, len(sweep.groups), sweep.protocol, plan.backend.name)


def run(params: VehicleParams, axes: list[Axis], steady: bool = True, protocol: str = "straight", outputs=None,
        grad: bool = False, duration_s: float = 10.0, distance_m: float | None = None, convention: str = "reference",
        chunk: int | None = None, devices=None, progress: bool = False,
        backend: backends.Backend = backends.Planar()) -> Result:
    """Evaluate every point of the grid (the Cartesian product of axes, first axis slowest).

    - params: the vehicle (unbatched); its static fields may be overridden by choice axes.
    - steady: steady states (constant inputs) if True, else rollouts from rest of duration_s.
    - protocol: "straight", or "fws" / "4ws": turns of the radii of a steer.radius_m axis (steady
      circles, or rollouts of the steering cycle with the values at the end of its circle). A
      steer.mode axis gives the mode per point instead. Straight rollouts report the lateral deviation
      at distance_m of path (or at the end of the run).
    - outputs: scalar output channels (default DEFAULT_OUTPUTS, plus STRAIGHT_OUTPUTS for straight
      rollouts); steady sweeps add steady_residual and steady_converged.
    - grad: add d(output)/d(field) columns for every numeric axis (forward mode).
    - chunk: points per device per compiled call (default 2048 steady, 256 rollout; no larger than the
      grid, rounded up to a multiple of LANES); a chunk holds chunk x devices points.
    - devices: the devices to shard over (default: every device, jax.devices()).
    - progress: a progress bar over the points on stderr (tdyn.progress).
    - backend: tdyn.backend.Planar(), or MJX() for rollouts of the 3D model (grades are real planes
      there, scenario.grade_pct; needs the mjx extra).
    Returns a Result; raises ParamError (argument: "grid", "outputs", "steady", "grad", "distance_m",
    "protocol") for a grid that does not fit the vehicle or the kind.
    """
    sweep = prepare(params, axes, steady, protocol, outputs, grad, duration_s, distance_m, convention, chunk, backend)
    return evaluate(sweep, devices, progress)
