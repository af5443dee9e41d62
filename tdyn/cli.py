"""The `tdyn` command (DESIGN 7). Thin: it parses, validates, calls library functions and writes files.

Every error is one line on stderr naming the file, field and valid range, with exit status 2, and
nothing is written. Global JAX configuration (float64) is set here, at the entry point.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from tdyn.params import ParamError

EPILOG_SIMULATE = """\
examples:
  tdyn simulate data/ewh35/vehicle.toml --out out/straight
      20 s straight run at 3 rad/s carrier speed (about 1.6 m/s), from rest
  tdyn simulate data/ewh35/vehicle.toml --steady --set body.cog_x_m=0.84 --out out/lor37
      steady state with the CoG at x_g/L = 0.3 (LoR 3:7)
  tdyn simulate data/ewh35/vehicle.toml --drive torque --motor-torque-Nm 90 --duration-s 10 --out out/t

outputs in DIR: timeseries.csv (one column per channel, units in the names), summary.json
(front_axle_torque_Nm, rear_axle_torque_Nm, vehicle_speed_mps, per-wheel slips, loads, torques) and
timeseries.png; with --steady: summary.json and steady.png.
"""


class CliError(Exception):
    """A bad command line or input file: reported in one line, exit status 2."""


def _positive(name):
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(v) or v <= 0:
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {text!r}")
        return v
    return parse


def _finite(name, lo, hi):
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (math.isfinite(v) and lo <= v <= hi):
            raise argparse.ArgumentTypeError(f"{name} = {text} is outside the valid range [{lo:g}, {hi:g}]")
        return v
    return parse


def _load(args):
    from tdyn.params import load_vehicle, parse_override

    overrides = [parse_override(s) for s in args.set]
    if getattr(args, "drive", None):
        overrides.append(("driveline.drive", args.drive))
    if getattr(args, "dt_s", None):
        overrides.append(("sim.dt_s", args.dt_s))
    return load_vehicle(args.vehicle, overrides)


def cmd_simulate(args) -> int:
    import jax

    from tdyn import files, plots, scenario, simulate, steady, vehicle

    params = _load(args)
    grade = math.atan(args.grade_pct / 100.0)
    label = f"{Path(args.vehicle).name}, {args.protocol}, drive {params.driveline.drive}"
    out = Path(args.out)
    if args.steady:
        inputs = scenario.constant(args.carrier_speed_rad_s, args.motor_torque_Nm, grade)
        try:
            state, values = steady.steady_state(params, inputs)
        except ValueError as err:
            raise CliError(f"--steady: {err}") from None
        values = jax.device_get(values)
        summary = {"source": "steady state (tdyn.steady)", **files.summary_values(values)}
        if not summary["steady_residual"] < 1e-6:
            raise CliError(f"steady state did not converge (residual {summary['steady_residual']:.3g}); "
                           "try a rollout without --steady")
        files.write_json(out / "summary.json", summary)
        plots.steady_bars(out / "steady.png", values, f"steady state: {label}")
    else:
        dt = float(params.sim.dt_s)
        inputs = scenario.straight(args.duration_s, dt, args.carrier_speed_rad_s, args.motor_torque_Nm,
                                   ramp_s=min(args.ramp_s, args.duration_s), grade_rad=grade)
        state0 = vehicle.initial_state(params, jax.tree.map(lambda a: a[0], inputs))
        print(f"simulating {args.duration_s:g} s at dt = {dt * 1e3:g} ms ({inputs.grade_rad.shape[0]} steps) ...",
              file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        _, outputs = simulate.rollout(params, state0, inputs)
        outputs = jax.device_get(outputs)
        print(f"done in {time.perf_counter() - t0:.1f} s (compile included)", file=sys.stderr)
        bad = [k for k, v in outputs.items() if not np.all(np.isfinite(v))]
        if bad:
            raise CliError(f"the rollout produced non-finite values in {', '.join(bad)}; try a smaller --dt-s")
        t = np.arange(inputs.grade_rad.shape[0]) * dt
        end = {k: v[-1] for k, v in outputs.items()}
        summary = {"source": f"end of a {args.duration_s:g} s rollout", **files.summary_values(end)}
        files.write_timeseries_csv(out / "timeseries.csv", t, outputs)
        files.write_json(out / "summary.json", summary)
        plots.timeseries(out / "timeseries.png", t, outputs, label)
    _print_summary(summary)
    print(f"wrote {out}/")
    return 0


def _print_summary(summary: dict) -> None:
    f, r = summary["front_axle_torque_Nm"], summary["rear_axle_torque_Nm"]
    print(f"{summary['source']}")
    print(f"  front-axle torque   {f:10.1f} N m")
    print(f"  rear-axle torque    {r:10.1f} N m")
    print(f"  total               {f + r:10.1f} N m   front share {f / (f + r) if f + r else float('nan'):.3f}")
    print(f"  vehicle speed       {summary['vehicle_speed_mps']:10.3f} m/s")
    print("  wheel        FL        FR        RL        RR")
    for key, scale, unit in (("wheel_torque_Nm", 1.0, "N m"), ("wheel_load_N", 1e-3, "kN"), ("wheel_slip", 100.0, "%")):
        vals = " ".join(f"{summary[key][w] * scale:9.2f}" for w in ("FL", "FR", "RL", "RR"))
        print(f"  {key.split('_')[1]:<8}{vals}  {unit}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="tdyn",
        description="Differentiable drive-system dynamics of AWD machines without a centre differential.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("simulate", help="roll out (or solve the steady state of) one run",
                       description="Simulate one run of a vehicle: a rollout from rest, or the steady state.",
                       epilog=EPILOG_SIMULATE, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("vehicle", help="vehicle TOML file (schema: DESIGN.md section 4)")
    s.add_argument("--protocol", choices=["straight"], default="straight", help="test protocol (default straight)")
    s.add_argument("--drive", choices=["speed", "torque"], help="drive source (default: the file's driveline.drive)")
    s.add_argument("--carrier-speed-rad-s", type=_finite("--carrier-speed-rad-s", 0.0, 50.0), default=3.0,
                   help="carrier (wheel) speed command for the speed drive [rad/s] (default 3.0)")
    s.add_argument("--motor-torque-Nm", type=_finite("--motor-torque-Nm", -2000.0, 2000.0), default=0.0,
                   help="motor shaft torque for the torque drive [N m] (default 0)")
    s.add_argument("--grade-pct", type=_finite("--grade-pct", -60.0, 60.0), default=0.0,
                   help="uphill road grade [%%] (default 0)")
    s.add_argument("--duration-s", type=_positive("--duration-s"), default=20.0, help="rollout length [s] (default 20)")
    s.add_argument("--ramp-s", type=_finite("--ramp-s", 0.0, 1e4), default=2.0,
                   help="the command ramps from 0 over this time [s] (default 2)")
    s.add_argument("--dt-s", type=_positive("--dt-s"), help="time step [s] (default: the file's sim.dt_s)")
    s.add_argument("--steady", action="store_true", help="solve the steady state instead of rolling out")
    s.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a vehicle field, e.g. --set body.cog_x_m=1.2 (repeatable)")
    s.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    s.set_defaults(func=cmd_simulate)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    try:
        return args.func(args)
    except (ParamError, CliError) as err:
        print(f"tdyn: error: {err}", file=sys.stderr)
        return 2
