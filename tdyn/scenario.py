"""Driver inputs over time and the test protocols (docs/model.md section 2, 7, 11).

`Inputs` holds one time step; a scenario is an `Inputs` whose leaves have a leading time axis [N],
scanned by `simulate.rollout`. Protocols are plain functions of concrete numbers that build such
arrays; which inputs matter depends on the drive source (speed: carrier_speed_rad_s; torque:
motor_torque_Nm; hydrostatic: pedal, drive_enable, motor_large, bypass). How a run leaves rest (its
idle phase and the ramp of its command) is `start`: the seed study's test procedure on the
hydrostatic drive, the direct start (DIRECT_START) of its simulation on request.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from tdyn.params import pytree_dataclass

# The seed study's test procedure on the hydrostatic drive (docs/model.md section 11.1): the machine
# stands TEST_IDLE_S with the engine idling (its steering tests idle 10 s), then the driver eases the
# walking pedal in over TEST_RAMP_S (a smoothstep). The start-up peak of the front-axle torque is the
# vehicle's acceleration torque: on the reference vehicle about (1 + 2.5 s^2/m a_max) times the steady
# value, so 1.25x needs a_max <= 0.1 m/s^2; this ramp gives 0.075 m/s^2 at pedal 0.4, a peak of 1.19x.
TEST_IDLE_S = 10.0
TEST_RAMP_S = 40.0
# The speed and torque drives (model studies, not test runs): no idle phase, the command ramps in over [s].
COMMAND_RAMP_S = {"straight": 2.0, "fws": 3.0, "4ws": 3.0}
DIRECT_START = (0.0, 0.0)  # (idle_s, ramp_s) of the seed study's simulation: the command stepped at t = 0


@pytree_dataclass
class Inputs:
    """Driver and environment inputs at one instant.

    steer_rad: steer angle of each wheel [4] (FL, FR, RL, RR), positive to the left.
    carrier_speed_rad_s: carrier (mean wheel) speed command of the "speed" drive.
    motor_torque_Nm: motor shaft torque of the "torque" drive.
    grade_rad: uphill road grade along the heading.
    pedal: walking pedal 0..1 (engine speed setpoint, "hydrostatic" drive).
    drive_enable: 1 after the start signal, 0 after the stop signal (pump to neutral).
    motor_large: 1 holds the motor at full displacement (80 mL/r), 0 lets it shift with pressure.
    bypass: 1 opens the towing bypass (the motor turns freely, no drive torque).
    """

    steer_rad: jax.Array
    carrier_speed_rad_s: jax.Array
    motor_torque_Nm: jax.Array
    grade_rad: jax.Array
    pedal: jax.Array
    drive_enable: jax.Array
    motor_large: jax.Array
    bypass: jax.Array


def _inputs(N=None, steer_rad=0.0, carrier_speed_rad_s=0.0, motor_torque_Nm=0.0, grade_rad=0.0, pedal=0.0,
            drive_enable=1.0, motor_large=0.0, bypass=0.0) -> Inputs:
    f = jnp.result_type(float)
    shape = () if N is None else (N,)
    arr = lambda v: jnp.broadcast_to(jnp.asarray(v, f), shape)
    steer = jnp.broadcast_to(jnp.asarray(steer_rad, f), shape + (4,))
    return Inputs(steer_rad=steer, carrier_speed_rad_s=arr(carrier_speed_rad_s), motor_torque_Nm=arr(motor_torque_Nm),
                  grade_rad=arr(grade_rad), pedal=arr(pedal), drive_enable=arr(drive_enable),
                  motor_large=arr(motor_large), bypass=arr(bypass))


def constant(carrier_speed_rad_s=0.0, motor_torque_Nm=0.0, grade_rad=0.0, steer_rad=(0.0, 0.0, 0.0, 0.0),
             pedal=0.0, drive_enable=1.0, motor_large=0.0, bypass=0.0) -> Inputs:
    """Inputs of one instant (used for steady states and as a template)."""
    return _inputs(None, steer_rad, carrier_speed_rad_s, motor_torque_Nm, grade_rad, pedal, drive_enable,
                   motor_large, bypass)


def smoothstep(x, xp=np):
    """3x^2 - 2x^3 on [0, 1], clamped: a ramp with zero slope at both ends. xp: the array module
    (numpy on the host, jax.numpy for a traced x)."""
    x = xp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def n_steps(duration_s: float, dt_s: float) -> int:
    return int(round(duration_s / dt_s))


def times(duration_s: float, dt_s: float) -> np.ndarray:
    return np.arange(n_steps(duration_s, dt_s)) * dt_s


def ramp(t, start_s: float, length_s: float):
    """0 before start_s, smoothstep to 1 over length_s, 1 after (a step when length_s is 0)."""
    if length_s <= 0:
        return (t >= start_s).astype(float)
    return smoothstep((t - start_s) / length_s)


def straight(duration_s: float, dt_s: float, carrier_speed_rad_s=3.0, motor_torque_Nm=0.0,
             ramp_s: float = 2.0, grade_rad: float = 0.0, pedal: float = 0.4, motor_large: float = 1.0,
             idle_s: float = 0.0) -> Inputs:
    """Straight run: steer 0; after idle_s at rest (engine idling) the speed, torque or pedal command
    ramps from 0 over ramp_s, then holds. The hydrostatic motor is held at full displacement
    (80 mL/r, as in the seed study's tests) unless motor_large = 0 lets it shift with pressure.
    The defaults start a model study at once; a test run on the hydrostatic drive takes
    start("straight", "hydrostatic"), the seed study's test procedure.

    Returns Inputs with leaves of shape [N] (N = duration_s / dt_s), steer [N, 4].
    """
    t = times(duration_s, dt_s)
    r = ramp(t, idle_s, ramp_s)
    return _inputs(t.size, 0.0, carrier_speed_rad_s * r, motor_torque_Nm * r, grade_rad, pedal * r, 1.0, motor_large)


def working_cycle(duration_s: float, dt_s: float, pedal: float = 0.4, idle_s: float = TEST_IDLE_S,
                  ramp_s: float = TEST_RAMP_S, stop_s: float | None = None) -> Inputs:
    """The seed study's working cycle (hydrostatic drive): start signal at t = 0 with the engine idling,
    2nd gear, motor held at full displacement (80 mL/r), the walking pedal ramping to `pedal` after an
    idle phase of idle_s over ramp_s, and the stop signal at stop_s (pump to neutral, pedal released).

    The defaults are the seed study's test procedure (TEST_IDLE_S, TEST_RAMP_S); idle_s = ramp_s = 0
    (DIRECT_START) is the direct start of its simulation, the pedal stepped at the start signal.
    """
    t = times(duration_s, dt_s)
    stop_s = duration_s if stop_s is None else stop_s
    running = (t < stop_s).astype(float)
    return _inputs(t.size, pedal=pedal * ramp(t, idle_s, ramp_s) * running, drive_enable=running, motor_large=1.0)


def _steps(t, levels, step_times_s, ramp_s):
    """A signal that moves to levels[k] at step_times_s[k], each step smoothed over ramp_s."""
    out = np.full_like(t, levels[0], dtype=float)
    for prev, level, t0 in zip(levels[:-1], levels[1:], step_times_s[1:]):
        out = out + (level - prev) * ramp(t, t0, ramp_s)
    return out


def heavy_load(duration_s: float, dt_s: float, grades_pct=(0.0, 8.0, 20.0, 0.0), pedals=(0.3, 0.3, 1.0, 0.0),
               step_times_s=(0.0, 2.0, 15.0, 30.0), ramp_s: float = 1.0) -> Inputs:
    """Heavy load (hydrostatic drive, motor shifting with pressure), meant to start from the steady
    state of its first instant (cruising on the level at small motor displacement). The uphill grade
    and the pedal step together through grades_pct and pedals at step_times_s (each step smoothed over
    ramp_s): a moderate grade shifts the motor to full displacement; a grade beyond the drive's torque
    with the pedal floored stalls the machine against the pressure cut-off, where the pump, held at
    high engine speed, keeps stroking until the relief valve opens; back on the level with the pedal
    released the pressure falls below the shift-down pressure. Returns Inputs [N]."""
    t = times(duration_s, dt_s)
    grade = np.arctan(_steps(t, grades_pct, step_times_s, ramp_s) / 100.0)
    pedal = _steps(t, pedals, step_times_s, ramp_s)
    return _inputs(t.size, grade_rad=grade, pedal=pedal, drive_enable=1.0, motor_large=0.0)


@dataclass(frozen=True)
class SteeringCycle:
    """The timeline of the seed study's steering cycle, every phase in s.

    After idle_s at rest the drive command ramps in over start_s; the machine runs straight for
    straight_s, steers in over steer_ramp_s, holds the circle for circle_s, steers back out over
    steer_ramp_s, runs straight for OUT_S and ramps the command out over stop_s, then stands for
    REST_S. The instants below are sums in that order, so every user sees the same bits.
    """

    idle_s: float = 0.0
    start_s: float = 3.0
    straight_s: float = 3.0
    steer_ramp_s: float = 3.0
    circle_s: float = 20.0
    stop_s: float = 3.0

    OUT_S: ClassVar[float] = 2.0  # straight run after steering out
    REST_S: ClassVar[float] = 1.0  # at rest after the stop ramp

    @property
    def steer_in_s(self) -> float:
        """Start of the steer-in ramp."""
        return self.idle_s + self.start_s + self.straight_s

    @property
    def circle_end_s(self) -> float:
        """End of the steady circle (start of the steer-out ramp)."""
        return self.steer_in_s + self.steer_ramp_s + self.circle_s

    @property
    def stop_at_s(self) -> float:
        """Start of the stop ramp."""
        return self.circle_end_s + self.steer_ramp_s + self.OUT_S

    @property
    def duration_s(self) -> float:
        """Length of the whole cycle."""
        return self.stop_at_s + self.stop_s + self.REST_S


def steering_cycle(dt_s: float, steer_rad, carrier_speed_rad_s=3.0, pedal=0.4, motor_large=1.0, start_s=3.0,
                   straight_s=3.0, steer_ramp_s=3.0, circle_s=20.0, stop_s=3.0, idle_s=0.0) -> Inputs:
    """The seed study's steering cycle (timeline: SteeringCycle of the phase arguments, in s) to the
    steer angles steer_rad [4] [rad]. The drive command is carrier_speed_rad_s (speed drive) or the
    pedal with the motor held at full displacement (hydrostatic). The defaults start a model study at
    once; a test run on the hydrostatic drive takes start("fws", "hydrostatic") as (idle_s, start_s).
    Returns Inputs [N]."""
    c = SteeringCycle(idle_s, start_s, straight_s, steer_ramp_s, circle_s, stop_s)
    t = times(c.duration_s, dt_s)
    steer = ramp(t, c.steer_in_s, steer_ramp_s) - ramp(t, c.circle_end_s, steer_ramp_s)
    drive = ramp(t, idle_s, start_s) - ramp(t, c.stop_at_s, stop_s)
    return _inputs(t.size, steer[:, None] * np.asarray(steer_rad)[None, :], carrier_speed_rad_s * drive, 0.0, 0.0,
                   pedal * drive, 1.0, motor_large)


def steering_cycle_circle_end_s(start_s=3.0, straight_s=3.0, steer_ramp_s=3.0, circle_s=20.0, idle_s=0.0) -> float:
    """End of the steady circle of `steering_cycle` with these phases [s]."""
    return SteeringCycle(idle_s, start_s, straight_s, steer_ramp_s, circle_s).circle_end_s


PROTOCOLS = ("straight", "working-cycle", "heavy-load", "fws", "4ws")
HYDROSTATIC_ONLY = ("working-cycle", "heavy-load")
# Protocols that start from the steady state of their first instant rather than from rest.
START_STEADY = ("heavy-load",)


def start(name: str, drive: str, idle_s: float | None = None, ramp_s: float | None = None) -> tuple[float, float]:
    """(idle_s, ramp_s) [s] of protocol `name`'s start from rest on `drive`; None takes the default.

    On the hydrostatic drive a run from rest models a test run: the seed study's test procedure,
    TEST_IDLE_S at idle, then the pedal eased in over TEST_RAMP_S. The speed and torque drives (model
    studies) have no idle phase and ramp their command in over COMMAND_RAMP_S[name] (0 for the other
    protocols). DIRECT_START (0, 0) is the seed study's simulation.
    """
    default = (TEST_IDLE_S, TEST_RAMP_S) if drive == "hydrostatic" else (0.0, COMMAND_RAMP_S.get(name, 0.0))
    return (default[0] if idle_s is None else idle_s, default[1] if ramp_s is None else ramp_s)


def protocol(name: str, duration_s: float, dt_s: float, carrier_speed_rad_s=3.0, motor_torque_Nm=0.0,
             pedal=0.4, grade_rad=0.0, ramp_s=None, idle_s=None, stop_s=None, motor_large=1.0,
             drive: str = "hydrostatic") -> Inputs:
    """The inputs of a named protocol (PROTOCOLS but the steering cycles) over duration_s at time step
    dt_s. idle_s and ramp_s None take the defaults of `start` on `drive` (the straight run's ramp is cut
    to duration_s); DIRECT_START steps the command at t = 0; heavy-load has no start phase."""
    if name == "heavy-load":
        return heavy_load(duration_s, dt_s)
    if name not in ("straight", "working-cycle"):
        raise ValueError(f"unknown protocol {name!r}; known: {', '.join(PROTOCOLS)}")
    idle_s, ramp_s = start(name, drive, idle_s, ramp_s)
    if name == "straight":
        return straight(duration_s, dt_s, carrier_speed_rad_s, motor_torque_Nm, ramp_s=min(ramp_s, duration_s),
                        grade_rad=grade_rad, pedal=pedal, motor_large=motor_large, idle_s=idle_s)
    return working_cycle(duration_s, dt_s, pedal=pedal, idle_s=idle_s, ramp_s=ramp_s, stop_s=stop_s)
