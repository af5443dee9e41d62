"""One test run of a vehicle, as `tdyn simulate` runs it (docs/model.md section 7): a protocol and its settings
become inputs (scenario.py), which roll out on a backend (tdyn.backend) or fix a steady state
(tdyn.steady); the run is summarised (summary.json) and written (timeseries.csv, figures).

    model = backend.Planar()
    run = experiment.build(params, experiment.Protocol("fws", radius_m=6.6), model)
    outputs = experiment.simulate(params, run, model)
    summary = experiment.summary(params, run, outputs, model)
    experiment.write("out/fws", params, run, outputs, summary, experiment.label("ewh35", params, run, model))

Errors are ParamError naming the Protocol field at fault (argument "protocol", "radius_m",
"distance_m", "duration_s", "steady"; by_name adds "terrain"); a rollout shorter than two steps, or
one that would not fit the memory limit (tdyn.limits), is refused before its inputs are made. A run
from rest on the hydrostatic drive follows the seed study's test procedure unless its Protocol says
otherwise (docs/model.md section 11.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from tdyn import backend as backends
from tdyn import files, hydraulics, limits, plots, scenario, steady, steering
from tdyn.params import ParamError, VehicleParams
from tdyn.simulate import lateral_deviation

TURNS = steering.MODES  # the protocols that run the steering cycle
CONSTANT = ("straight", *TURNS)  # the protocols with a steady operating point
DEFAULT_DURATION_S = 20.0  # a rollout's default length [s]
SETTLE_S = 10.0  # the default rollout runs at least this long after its start phase [s]


@dataclass(frozen=True)
class Protocol:
    """A test protocol (scenario.PROTOCOLS) and its settings.

    carrier_speed_rad_s [rad/s], motor_torque_Nm [N m] and pedal [0..1] are the drive commands;
    grade_pct [%] the uphill grade; radius_m [m] the turn of fws / 4ws (of the reference point, or
    of the outer front wheel with convention "outer-front"); distance_m [m] (straight) a path length
    to cover, reporting the lateral deviation over it; duration_s [s] the run (None: DEFAULT_DURATION_S,
    at least the start phase and SETTLE_S; steering cycles have their own); idle_s, ramp_s [s] the idle
    phase and the command's ramp-in (the start phase; None: scenario.start's defaults for the drive, on
    the hydrostatic drive the seed study's test procedure; scenario.DIRECT_START steps the command);
    stop_s [s] the working cycle's stop signal; motor_auto lets the hydrostatic motor shift with
    pressure (else held at its large displacement).
    """

    name: str = "straight"
    carrier_speed_rad_s: float = 3.0
    motor_torque_Nm: float = 0.0
    pedal: float = 0.4
    grade_pct: float = 0.0
    radius_m: float | None = None
    convention: str = "reference"
    distance_m: float | None = None
    duration_s: float | None = None
    ramp_s: float | None = None
    idle_s: float | None = None
    stop_s: float | None = None
    motor_auto: bool = False


@dataclass(frozen=True)
class Run:
    """A built run: its protocol, steer angles [4] [rad], constant inputs of the operating point,
    inputs [N] (None for a steady state) and duration [s]."""

    protocol: Protocol
    steer_rad: np.ndarray
    constant: scenario.Inputs
    inputs: scenario.Inputs | None
    duration_s: float

    @property
    def n_steps(self) -> int:
        return 0 if self.inputs is None else int(self.inputs.grade_rad.shape[0])


def steer_angles(params: VehicleParams, protocol: Protocol) -> np.ndarray:
    """Ackermann angles [4] of a fws / 4ws turn of protocol.radius_m (zeros for the other protocols)."""
    if protocol.name not in TURNS:
        if protocol.radius_m is not None:
            raise ParamError(f"applies to protocol fws or 4ws, not {protocol.name}", "radius_m")
        return np.zeros(4)
    if protocol.radius_m is None:
        raise ParamError(f"is needed by protocol {protocol.name} (the seed study's radii: 8.8, 6.6, 4.7 m)", "radius_m")
    try:
        return np.asarray(steering.angles(protocol.name, protocol.radius_m, float(params.body.wheelbase_m),
                                          float(params.body.track_m), protocol.convention))
    except ValueError as err:
        raise ParamError(f"{protocol.radius_m:g}: {err}", "radius_m") from None


def _check(params: VehicleParams, protocol: Protocol, backend: backends.Backend, is_steady: bool) -> None:
    drive = params.driveline.drive
    if protocol.name in scenario.HYDROSTATIC_ONLY and drive != "hydrostatic":
        raise ParamError(f"{protocol.name} needs the hydrostatic drive (this run has driveline.drive = {drive!r})",
                         "protocol")
    if protocol.distance_m is not None and protocol.name != "straight":
        raise ParamError("applies to protocol straight", "distance_m")
    if is_steady and not backend.steady:
        raise ParamError(f"solves the planar model; the {backend.name} backend rolls out only "
                         "(drop steady or use the planar backend)", "steady")
    if is_steady and protocol.name not in CONSTANT:
        raise ParamError(f"solves a constant operating point; protocol {protocol.name} varies in time", "steady")
    if protocol.name in scenario.START_STEADY and not backend.steady:
        raise ParamError(f"{protocol.name} starts from a planar steady state; the {backend.name} backend starts "
                         "from rest", "protocol")


def start_phase(params: VehicleParams, protocol: Protocol) -> tuple[float, float]:
    """(idle_s, ramp_s) [s] of the run's start from rest: the protocol's, else scenario.start's defaults on
    the vehicle's drive ((0, 0) for heavy-load, which starts steady)."""
    if protocol.name in scenario.START_STEADY:
        return 0.0, 0.0
    return scenario.start(protocol.name, params.driveline.drive, protocol.idle_s, protocol.ramp_s)


def _duration(params: VehicleParams, protocol: Protocol, constant) -> float:
    """The run's length [s]: protocol.duration_s; else long enough to cover distance_m at the steady speed
    after the start phase (idle + ramp); else DEFAULT_DURATION_S, at least the start phase + SETTLE_S."""
    start = sum(start_phase(params, protocol))
    if protocol.distance_m is None:
        if protocol.duration_s is not None:
            return protocol.duration_s
        return max(DEFAULT_DURATION_S, start + SETTLE_S)
    try:
        speed = float(steady.steady_state(params, constant)[1]["vehicle_speed_mps"])
    except ValueError as err:
        raise ParamError(f"needs the steady speed: {err}", "distance_m") from None
    if not speed > 0.05:
        raise ParamError(f"cannot be covered: the commanded steady speed {speed:.3g} m/s is too low", "distance_m")
    return start + 1.1 * protocol.distance_m / speed + 5.0


def _cycle(params: VehicleParams, protocol: Protocol) -> scenario.SteeringCycle:
    """The steering cycle's timeline of a fws / 4ws run: its start phase, the other phases the defaults."""
    idle_s, start_s = start_phase(params, protocol)
    return scenario.SteeringCycle(idle_s=idle_s, start_s=start_s)


def build(params: VehicleParams, protocol: Protocol, backend: backends.Backend = backends.Planar(),
          is_steady: bool = False) -> Run:
    """The run of protocol for this vehicle on backend (a steady state with is_steady); ParamError
    for settings that do not fit the protocol, the drive or the backend."""
    _check(params, protocol, backend, is_steady)
    steer = steer_angles(params, protocol)
    p = protocol
    large = 0.0 if p.motor_auto else 1.0
    constant = scenario.constant(p.carrier_speed_rad_s, p.motor_torque_Nm, math.atan(p.grade_pct / 100.0),
                                 steer_rad=steer, pedal=p.pedal, motor_large=large)
    if is_steady:
        return Run(p, steer, constant, None, 0.0)
    dt = float(params.sim.dt_s)
    if p.name in TURNS:
        c = _cycle(params, p)
        inputs = scenario.steering_cycle(dt, steer, p.carrier_speed_rad_s, p.pedal, idle_s=c.idle_s, start_s=c.start_s)
        return Run(p, steer, constant, inputs, inputs.grade_rad.shape[0] * dt)
    duration = _duration(params, p, constant)
    if p.distance_m is None:
        limits.check_steps(duration, dt, limits.ROLLOUT_BYTES_PER_STEP, "duration_s")
    else:
        limits.check_steps(duration, dt, limits.ROLLOUT_BYTES_PER_STEP, "distance_m",
                           f"= {p.distance_m:g} m (a run of {duration:g} s)")
    idle_s, ramp_s = start_phase(params, p)
    if duration <= idle_s:
        raise ParamError(f"{duration:g} s ends in the idle phase ({idle_s:g} s at rest before the command ramps in); "
                         "lengthen it or shorten the idle phase", "duration_s")
    inputs = scenario.protocol(p.name, duration, dt, p.carrier_speed_rad_s, p.motor_torque_Nm, p.pedal,
                               math.atan(p.grade_pct / 100.0), ramp_s, idle_s, p.stop_s, large)
    return Run(p, steer, constant, inputs, duration)


def solve_steady(params: VehicleParams, run: Run) -> dict:
    """The steady state of the run's operating point (host values); ParamError unless it converged."""
    try:
        _, values = steady.steady_state(params, run.constant)
    except ValueError as err:
        raise ParamError(f"failed: {err}", "steady") from None
    values = jax.device_get(values)
    if values["steady_converged"] != 1.0:
        raise ParamError(f"did not converge (residual {float(values['steady_residual']):.3g}); try a rollout instead",
                         "steady")
    return values


def simulate(params: VehicleParams, run: Run, backend: backends.Backend = backends.Planar()) -> dict:
    """The run rolled out on backend (host arrays [N] or [N, 4]), from rest, or from the steady state
    of the first inputs for the protocols of scenario.START_STEADY; ParamError if non-finite."""
    first = jax.tree.map(lambda a: a[0], run.inputs)
    state0 = steady.steady_state(params, first)[0] if run.protocol.name in scenario.START_STEADY else None
    _, outputs = backends.rollout(backend, params, run.inputs, state0)
    outputs = jax.device_get(outputs)
    bad = [k for k, v in outputs.items() if not np.all(np.isfinite(v))]
    if bad:
        raise ParamError(f"the rollout produced non-finite values in {', '.join(bad)}; try a smaller sim.dt_s")
    return outputs


def summary(params: VehicleParams, run: Run, outputs: dict, backend: backends.Backend) -> dict:
    """The summary of a rollout (summary.json): every output at the end of the run (of the steady circle
    for a steering cycle), the backend, and where they apply the lateral deviation over distance_m and
    the hydrostatic drive's shifts and peaks."""
    dt, n = float(params.sim.dt_s), run.n_steps
    if run.protocol.name in TURNS:
        i = min(int(round(_cycle(params, run.protocol).circle_end_s / dt)), n - 1)
        source = f"end of the circle (t = {i * dt:g} s) of the steering cycle"
    else:
        i, source = n - 1, f"end of a {run.duration_s:g} s rollout"
    out = {"source": source, **files.summary_values({k: v[i] for k, v in outputs.items()}), "backend": backend.name}
    if run.protocol.distance_m is not None:
        out["lateral_deviation_m"] = lateral_deviation(outputs, run.protocol.distance_m)
        out["distance_m"] = run.protocol.distance_m
    if "motor_displacement_m3" in outputs:
        out["motor_shifts"] = hydraulics.count_shifts(params.hydraulics, outputs["motor_displacement_m3"])
        out["peak_pressure_Pa"] = float(np.max(outputs["pressure_Pa"]))
        out["peak_front_axle_torque_Nm"] = float(np.max(outputs["front_axle_torque_Nm"]))
    return out



def label(name: str, params: VehicleParams, run: Run, backend: backends.Backend) -> str:
    """The figures' title: vehicle name, protocol (and radius), drive and, for the 3D model, the backend."""
    p = run.protocol
    return (f"{name}, {p.name}" + (f" R = {p.radius_m:g} m" if p.radius_m else "") + f", drive {params.driveline.drive}"
            + ("" if backend.steady else f", 3D ({backend.name})"))


def write_steady(out, values: dict, title: str) -> dict:
    """summary.json and steady.png of a steady state (values of solve_steady) in the folder out; returns
    the summary."""
    out = Path(out)
    result = {"source": "steady state (tdyn.steady)", **files.summary_values(values)}
    files.write_json(out / "summary.json", result)
    plots.steady_bars(out / "steady.png", values, f"steady state: {title}")
    return result


def write(out, params: VehicleParams, run: Run, outputs: dict, result: dict, title: str) -> list[str]:
    """timeseries.csv, summary.json (result) and timeseries.png of a rollout in the folder out, and
    hydraulics.png (with the valve settings) for the hydrostatic drive. Returns the file names."""
    out = Path(out)
    t = np.arange(run.n_steps) * float(params.sim.dt_s)
    files.write_timeseries_csv(out / "timeseries.csv", t, outputs)
    files.write_json(out / "summary.json", result)
    plots.timeseries(out / "timeseries.png", t, outputs, title)
    made = ["timeseries.csv", "summary.json", "timeseries.png"]
    if "pressure_Pa" in outputs:
        h = params.hydraulics
        levels = {"relief": h.relief_Pa, "cut-off": h.cutoff_Pa, "shift up": h.motor_shift_up_Pa,
                  "shift down": h.motor_shift_down_Pa}
        plots.hydraulics(out / "hydraulics.png", t, outputs, title, {k: float(v + h.boost_Pa) for k, v in levels.items()})
        made.append("hydraulics.png")
    return made
