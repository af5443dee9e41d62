"""Running a design sweep (docs/model.md section 7): `prepare` checks the grid against the vehicle and
builds the point function's Plan and the grid's Layout; `evaluate` runs its parts over the devices into
a Result in memory, `stream` into Parquet parts in a folder and then the table files (section 7.1, flat
memory, resumable, over the processes of a `jax.distributed` job); `run` is prepare and evaluate."""

from __future__ import annotations

import collections
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from tdyn import backend as backends
from tdyn import distributed, limits
from tdyn import progress as progress_bar
from tdyn import scenario
from tdyn.params import SECTIONS, ParamError, VehicleParams
from tdyn.sweep import devices as dev
from tdyn.sweep import store
from tdyn.sweep.grid import (MODE, SCENARIO, Axis, check_corners, check_names, check_radii, check_size, kind, points,
                             size)
from tdyn.sweep.layout import Layout, grid_columns
from tdyn.sweep.point import DEFAULT_OUTPUTS, DIAGNOSTICS, STRAIGHT_OUTPUTS, Plan, output_names, template
from tdyn.sweep.table import Result, Totals, grad_column
from tdyn.vehicle import drive_source

DEFAULT_CHUNK = {"steady": 2048, "rollout": 256}
PATH_FLOATS = 4  # a rollout's per-step memory per point: the reference point's path and scan buffers
DISK_BYTES_PER_VALUE = 40  # a table value on disk: its part, its CSV text and its Parquet column


@dataclass(frozen=True)
class Sweep:
    """A checked sweep, ready to evaluate: its plan, axes and layout (tdyn.sweep.layout), the vehicle of
    each group (combination of static choices), and the unit-amplitude inputs."""

    plan: Plan
    axes: tuple[Axis, ...]
    layout: Layout
    groups: tuple
    template: object
    protocol: str

    @property
    def n(self) -> int:
        return self.layout.n

    @property
    def chunk(self) -> int:
        return self.layout.chunk

    def inputs(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The points' numeric grid values X [rows, F] in plan order and their 4WS flags [rows]."""
        grid = grid_columns(self.axes, points)
        names = self.plan.vehicle + self.plan.scenario
        X = np.stack([grid[k] for k in names], axis=1) if names else np.zeros((points.size, 0))
        four = ((grid[MODE] == "4ws").astype(float) if MODE in grid
                else np.full(points.size, 1.0 if self.protocol == "4ws" else 0.0))
        return X, four


def _vehicles(params: VehicleParams, axes: list[Axis], layout: Layout, steady: bool) -> tuple:
    """The vehicle of each group: params with the group's static choices."""
    out = []
    for g in range(layout.groups):
        base = params
        for pos, i in zip(layout.static, layout.static_indices(g)):
            section, key = axes[pos].name.split(".")
            base = dataclasses.replace(base, **{section: dataclasses.replace(getattr(base, section),
                                                                              **{key: axes[pos].values[i]})})
        if steady and drive_source(base).steady_guess is None:
            raise ParamError(f"a steady state needs a drive that fixes the speed (speed, hydrostatic); "
                             f"driveline.drive = {base.driveline.drive!r} does not", "steady")
        out.append(base)
    return tuple(out)


def _corners(axes: list[Axis]) -> list[Axis]:
    """The axes cut to their corners (least and greatest value of a numeric axis, every choice): the
    radius checks are monotone in each field, so they hold on the grid when they hold there."""
    return [Axis(a.name, tuple(sorted({min(a.values), max(a.values)}))) if a.numeric else a for a in axes]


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


def _columns(outputs, axes: list[Axis], grad: bool) -> int:
    """A table's columns per point besides the grid: the outputs, the diagnostics and the derivatives."""
    n_grad = sum(a.numeric for a in axes) if grad else 0
    return (len(outputs or DEFAULT_OUTPUTS + STRAIGHT_OUTPUTS) + len(DIAGNOSTICS)) * (1 + n_grad)


def _check_memory(params: VehicleParams, axes: list[Axis], kind_: str, grad: bool, duration_s: float,
                  chunk: int | None) -> None:
    """Refuse a sweep whose rollout inputs and paths (a chunk's points x the steps, with one tangent per
    numeric axis) would not fit the memory limit (tdyn.limits); a straight rollout shorter than two steps."""
    if kind_ == "straight":
        n_grad = sum(a.numeric for a in axes) if grad else 0
        points_per_chunk = min(chunk or DEFAULT_CHUNK["rollout"], size(axes))
        per_step = limits.FLOAT * (2 * limits.INPUT_FLOATS + PATH_FLOATS * points_per_chunk * (1 + n_grad))
        limits.check_steps(duration_s, float(params.sim.dt_s), per_step, "duration_s")


def prepare(params: VehicleParams, axes: list[Axis], steady: bool = True, protocol: str = "straight", outputs=None,
            grad: bool = False, duration_s: float = 10.0, distance_m: float | None = None,
            convention: str = "reference", chunk: int | None = None,
            backend: backends.Backend = backends.Planar()) -> Sweep:
    """Check a sweep (arguments as `run`) and build it; ParamError naming the argument at fault. Builds
    nothing over the whole grid: the points come from the layout part by part."""
    if steady and not backend.steady:
        raise ParamError(f"solves the planar model; the {backend.name} backend rolls out only "
                         "(drop steady or use the planar backend)", "steady")
    kind_, turn = kind(steady, protocol, axes, distance_m)
    check_names(axes)
    check_corners(params, axes)
    _check_memory(params, axes, kind_, grad, duration_s, chunk)
    numeric = [a for a in axes if a.numeric]
    if grad and not numeric:
        raise ParamError("needs a numeric grid axis (a field with number values)", "grad")
    if turn:
        corners = _corners(axes)
        grid = points(corners)
        four = (grid[MODE] == "4ws").astype(float) if MODE in grid else np.full(size(corners), float(protocol == "4ws"))
        check_radii(params, grid, four, convention)
    backend = backend.at_dt(params.sim.dt_s)
    plan = Plan(kind_, tuple(a.name for a in numeric if a.name.split(".")[0] in SECTIONS),
                tuple(a.name for a in numeric if a.name in SCENARIO), _outputs(params, kind_, outputs, backend), turn,
                convention, distance_m, bool(grad), backend)
    per_device = chunk or DEFAULT_CHUNK["steady" if kind_ == "steady" else "rollout"]
    static = tuple(i for i, a in enumerate(axes) if not a.numeric and a.name != MODE)
    layout = Layout(tuple(len(a.values) for a in axes), static, dev.shard_rows(per_device, size(axes)))
    tmpl = scenario.constant() if kind_ == "steady" else template(kind_, float(params.sim.dt_s), duration_s)
    return Sweep(plan, tuple(axes), layout, _vehicles(params, axes, layout, kind_ == "steady"), tmpl, protocol)


def _part_columns(sweep: Sweep, pts: np.ndarray, values: np.ndarray, sens: np.ndarray) -> dict:
    """One part's table columns: the grid values, the outputs, and with grad the derivatives."""
    columns = grid_columns(sweep.axes, pts)
    columns.update({k: values[:, i] for i, k in enumerate(sweep.plan.outputs)})
    if sweep.plan.grad:
        for i, k in enumerate(sweep.plan.outputs):
            if k in DIAGNOSTICS:
                continue
            for j, f in enumerate(sweep.plan.vehicle + sweep.plan.scenario):
                columns[grad_column(k, f)] = sens[:, i, j]
    return columns


def _parts(sweep: Sweep, devices: list, skip=frozenset()):
    """Evaluate the parts that this process's devices own (tdyn.sweep.devices.owner), but those in skip:
    yields (part, point numbers [rows], values [rows, K], Jacobians [rows, K, F]) in part order, each
    part dispatched to its device before the one a device count earlier is fetched, so the devices
    work side by side."""
    local = dev.local(devices)
    tmpl_on = {d: jax.device_put(sweep.template, d) for d in local}
    F = len(sweep.plan.vehicle + sweep.plan.scenario)
    for g, base in enumerate(sweep.groups):
        mine = [p for p in sweep.layout.group_parts(g) if dev.owner(devices, p) in tmpl_on and p not in skip]
        if not mine:
            continue
        base_on = {d: jax.device_put(base, d) for d in local}
        compiled = dev.executables(sweep.plan, base_on, tmpl_on, sweep.chunk, F)
        queue = collections.deque()
        for p in mine:
            d = dev.owner(devices, p)
            pts = sweep.layout.part_points(p)
            X, four = sweep.inputs(np.concatenate([pts, np.full(sweep.chunk - pts.size, pts[-1])]))
            queue.append((p, pts, compiled[d](base_on[d], tmpl_on[d], jax.device_put(X, d), jax.device_put(four, d))))
            if len(queue) > len(local):
                yield _fetched(queue.popleft())
        while queue:
            yield _fetched(queue.popleft())


def _fetched(item):
    p, pts, (val, jac) = item
    return p, pts, np.asarray(val)[: pts.size], np.asarray(jac)[: pts.size]


def _result(sweep: Sweep, columns: dict, devices: list, t0: float) -> Result:
    plan = sweep.plan
    return Result(list(sweep.axes), columns, plan.outputs, plan.vehicle + plan.scenario if plan.grad else (),
                  plan.kind, time.perf_counter() - t0, len(devices), sweep.chunk * len(devices), len(sweep.groups),
                  sweep.protocol, plan.backend.name, sweep.n, jax.process_count())


def evaluate(sweep: Sweep, devices=None, progress: bool = False) -> Result:
    """Evaluate every point of a prepared sweep over devices (default: every device of every process,
    jax.devices()), into a Result in memory, on every process (tdyn.distributed.gather); progress: a
    bar on stderr. For grids larger than the memory, `stream`."""
    t0 = time.perf_counter()
    devices = list(devices if devices is not None else jax.devices())
    check_size(list(sweep.axes), _columns(sweep.plan.outputs, list(sweep.axes), sweep.plan.grad))
    K, F = len(sweep.plan.outputs), len(sweep.plan.vehicle + sweep.plan.scenario)
    values = np.full((sweep.n, K), np.nan)
    sens = np.full((sweep.n, K, F if sweep.plan.grad else 0), np.nan)
    mine = np.zeros(sweep.n, bool)
    bar = progress_bar.bar(sweep.n, "sweep", " points") if progress else None
    for _, pts, v, j in _parts(sweep, devices):
        values[pts], sens[pts], mine[pts] = v, j, True
        if bar is not None:
            bar.update(pts.size)
    if bar is not None:
        bar.close()
    if jax.process_count() > 1:
        owner = np.argmax(distributed.gather(mine), axis=0)
        values = np.take_along_axis(distributed.gather(values), owner[None, :, None], 0)[0]
        sens = np.take_along_axis(distributed.gather(sens), owner[None, :, None, None], 0)[0]
    return _result(sweep, _part_columns(sweep, np.arange(sweep.n), values, sens), devices, t0)


def stream(sweep: Sweep, folder, devices=None, progress: bool = False, resume: bool = False, announce=None):
    """Evaluate a prepared sweep into the folder (docs/model.md section 7.1): every process writes the
    parts its devices own as Parquet (tdyn.sweep.store), skipping those a killed run left when resume;
    then process 0 assembles table.csv and table.parquet, block by block. Memory stays flat in the
    number of points. Call it on every process of a jax.distributed job, with the same folder (a shared
    file system across hosts), after process 0 has made it. Returns (Result with empty columns,
    Totals) on process 0, (Result, None) on the others; ParamError (argument "grid") when the table
    would not fit the disk, ("resume") for a folder of another sweep; distributed.ProcessLost when a
    process of the job stops. announce(): called on process 0 once those checks have passed."""
    t0 = time.perf_counter()
    folder = Path(folder)
    devices = list(devices if devices is not None else jax.devices())
    n_values = sweep.n * (len(sweep.axes) + _columns(sweep.plan.outputs, list(sweep.axes), sweep.plan.grad))
    limits.check_disk(n_values * DISK_BYTES_PER_VALUE, f"{' x '.join(str(s) for s in sweep.layout.shape)} = "
                      f"{sweep.n:.3g} design points", folder, "grid")
    if jax.process_index() == 0:
        store.begin(folder, sweep, resume)
        if announce is not None:
            announce()
    distributed.barrier("tdyn.sweep.begin")
    done = store.finished(folder, sweep.layout) if resume else set()
    owned = [p for p in range(sweep.layout.parts) if dev.owner(devices, p).process_index == jax.process_index()]
    bar = progress_bar.bar(sum(sweep.layout.part_points(p).size for p in owned), "sweep", " points") if progress else None
    if bar is not None:
        bar.update(sum(sweep.layout.part_points(p).size for p in owned if p in done))
    for p, pts, v, j in _parts(sweep, devices, done):
        store.write_part(folder, p, {"point": pts, **_part_columns(sweep, pts, v, j)})
        if bar is not None:
            bar.update(pts.size)
    if bar is not None:
        bar.close()
    distributed.barrier("tdyn.sweep.parts")
    result = _result(sweep, {}, devices, t0)
    if jax.process_index() != 0:
        return result, None
    totals = Totals(result.outputs, result.grad_fields)
    store.assemble(folder, sweep.layout, totals)
    return dataclasses.replace(result, wall_s=time.perf_counter() - t0), totals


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
