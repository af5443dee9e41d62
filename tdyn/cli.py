"""The `tdyn` command (DESIGN 7). Thin: it parses, validates, calls library functions and writes files.

Every error is one line on stderr naming the file, field and valid range, with exit status 2, and
nothing is written. Global JAX configuration (float64, for `fit` and `sweep` the CPU cores as devices)
is set here, at the entry point. The identification commands (fit, check, synth, report) import the
`identify` package when they run; the physics modules of tdyn never import it.
"""

from __future__ import annotations

import argparse
import math
import shlex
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
  tdyn simulate data/ewh35/vehicle.toml --drive hydrostatic --protocol working-cycle --stop-s 20 \
      --duration-s 30 --out out/cycle      the seed study's working cycle (add --direct-start for no idle)
  tdyn simulate data/ewh35/vehicle.toml --drive hydrostatic --protocol heavy-load --duration-s 40 --out out/heavy
      grade steps that shift the motor to 80 mL/r and, with the pedal floored, open the relief valve
  tdyn simulate data/ewh35/vehicle.toml --backend mjx --road-amplitude-m 0.02 --duration-s 10 --out out/road
      the 3D model (MuJoCo MJX: roll, pitch, tire vertical dynamics) on a 2 cm uneven test road

outputs in DIR: timeseries.csv (one column per channel, units in the names), summary.json
(front_axle_torque_Nm, rear_axle_torque_Nm, vehicle_speed_mps, per-wheel slips, loads, torques) and
timeseries.png (and hydraulics.png for the hydrostatic drive: engine speed, displacements, pressure,
relief flow, motor torque and speed); with --steady: summary.json and steady.png.
"""


class CliError(Exception):
    """A bad command line or input file: reported in one line, exit status 2."""


def _number(name, cast, valid, complaint):
    """An argparse type: text -> cast(text), refused in one line unless valid(value)."""
    def parse(text):
        try:
            v = cast(text)
        except ValueError:
            kind = "an integer" if cast is int else "a number"
            raise argparse.ArgumentTypeError(f"{name} must be {kind}, got {text!r}") from None
        if not valid(v):
            raise argparse.ArgumentTypeError(complaint(text))
        return v
    return parse


def _positive(name):
    return _number(name, float, lambda v: math.isfinite(v) and v > 0,
                   lambda text: f"{name} must be a finite number > 0, got {text!r}")


def _finite(name, lo, hi):
    return _number(name, float, lambda v: math.isfinite(v) and lo <= v <= hi,
                   lambda text: f"{name} = {text} is outside the valid range [{lo:g}, {hi:g}]")


def _count(name):
    return _number(name, int, lambda v: v >= 1, lambda text: f"{name} must be >= 1, got {text!r}")


def _load(args):
    from tdyn.params import load_vehicle, parse_override

    overrides = [parse_override(s) for s in args.set]
    if getattr(args, "drive", None):
        overrides.append(("driveline.drive", args.drive))
    if getattr(args, "dt_s", None):
        overrides.append(("sim.dt_s", args.dt_s))
    return load_vehicle(args.vehicle, overrides)


def _protocol(args):
    """The experiment.Protocol of `tdyn simulate`'s arguments."""
    from tdyn import experiment

    return experiment.Protocol(args.protocol, args.carrier_speed_rad_s, args.motor_torque_Nm, args.pedal,
                               args.grade_pct, args.radius_m, args.radius_convention, args.distance_m,
                               args.duration_s, args.ramp_s, 0.0 if args.direct_start else args.idle_s, args.stop_s,
                               args.motor_auto)


def cmd_simulate(args) -> int:
    from tdyn import experiment

    params = _load(args)
    out = Path(args.out)
    try:
        backend = _backend(args)
        run = experiment.build(params, _protocol(args), backend, args.steady)
        title = experiment.label(Path(args.vehicle).name, params, run, backend)
        if args.steady:
            summary = experiment.write_steady(out, experiment.solve_steady(params, run), title)
        else:
            print(f"simulating {run.duration_s:g} s at dt = {float(params.sim.dt_s) * 1e3:g} ms ({run.n_steps} steps, "
                  f"{backend.name} backend) ...", file=sys.stderr, flush=True)
            t0 = time.perf_counter()
            outputs = experiment.simulate(params, run, backend)
            print(f"done in {time.perf_counter() - t0:.1f} s (compile included)", file=sys.stderr)
            summary = experiment.summary(params, run, outputs, backend)
            experiment.write(out, params, run, outputs, summary, title)
    except ParamError as err:
        raise _flagged(err) from None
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
    print(f"  wind-up power       {summary['windup_power_W'] / 1e3:10.2f} kW")
    if "lateral_deviation_m" in summary:
        print(f"  lateral deviation   {summary['lateral_deviation_m']:10.3f} m over {summary['distance_m']:g} m")
    print("  wheel        FL        FR        RL        RR")
    for key, scale, unit in (("wheel_torque_Nm", 1.0, "N m"), ("wheel_load_N", 1e-3, "kN"), ("wheel_slip", 100.0, "%")):
        vals = " ".join(f"{summary[key][w] * scale:9.2f}" for w in ("FL", "FR", "RL", "RR"))
        print(f"  {key.split('_')[1]:<8}{vals}  {unit}")


def cmd_study(args) -> int:
    from tdyn import study
    from tdyn.params import load_vehicle, parse_override

    data = Path(args.data)
    if not (data / "dataset.toml").is_file():
        raise CliError(f"{data}: no dataset.toml (run from the tdyn checkout, or pass --data DIR)")
    vehicle = load_vehicle(args.vehicle, [parse_override(x) for x in args.set])
    t0 = time.perf_counter()
    results = study.run(vehicle, data, Path(args.out), progress=lambda m: print(m, file=sys.stderr, flush=True))
    base = results[next(iter(study.VARIANTS))]
    print(f"done in {time.perf_counter() - t0:.0f} s")
    for a in (3, 7):
        r = base[study.lor_label(a)]
        print(f"  {study.lor_label(a)}: front {r['front_axle_torque_Nm']:8.0f}  rear {r['rear_axle_torque_Nm']:8.0f} N m")
    for m in ("fws", "4ws"):
        print(f"  {m.upper()} front-axle torque at 8.8 / 6.6 / 4.7 m: "
              + " / ".join(f"{base[study.circle_label(m, R)]['front_axle_torque_Nm']:.0f}" for R in study.RADII_M) + " N m")
    print(f"  block rear - block front: {base['block rear']['front_axle_torque_Nm'] - base['block front']['front_axle_torque_Nm']:.0f} N m")
    print(f"wrote {args.out}/ (report.md, tables as .csv and .md, figures as .png)")
    return 0


EPILOG_SWEEP = """\
examples:
  tdyn sweep data/ewh35/vehicle.toml --steady --grid body.cog_x_m=1.0:2.0:21 --out out/lor
      steady straight runs over 21 CoG positions (hydrostatic drive, pedal 0.4)
  tdyn sweep data/ewh35/vehicle.toml --steady --drive speed --grid body.cog_x_m=0.84:1.96:15 \
      --grid steer.mode=fws,4ws --grid steer.radius_m=4.7,6.6,8.8 --grad --out out/turns
      steady circles, CoG x steering mode x radius, with d(output)/d(field) columns
  tdyn sweep data/ewh35/vehicle.toml --drive speed --grid body.cog_y_m=-0.38:0.38:9 --distance-m 100 \
      --duration-s 75 --out out/drift     straight rollouts from rest: lateral drift over 100 m
  tdyn sweep data/ewh35/vehicle.toml --drive speed --protocol fws --grid steer.radius_m=4.7,6.6,8.8 \
      --grid driveline.axle_diff=nospin,locked --out out/fws     steering-cycle rollouts, two drivelines
  tdyn sweep data/ewh35/vehicle.toml --backend mjx --drive speed --grid scenario.grade_pct=0,5,10 \
      --duration-s 5 --out out/grade3d     3D rollouts (roll, pitch, tire springs) up three grades

grid fields: any scalar vehicle field by its dotted name (body.cog_x_m, tire.k_z_N_per_m, ground.K_m,
...; choices such as driveline.axle_diff=nospin,locked,open compile once each), and the scenario
fields steer.mode (fws,4ws), steer.radius_m (reference radius: rear-axle centre for FWS, mid-wheelbase
for 4WS), scenario.carrier_speed_rad_s (default 3), scenario.pedal (0.4), scenario.grade_pct (0),
scenario.motor_torque_Nm (0). FIELD=start:stop:n is n evenly spaced values, ends included; FIELD=v1,v2
a list; FIELD=v one value. Every value is checked against the field's range, and the vehicle at
every corner of the grid.

The points are evaluated in chunks (--chunk points per device, a multiple of 8) by vmap, sharded over
every device: the CPU cores (exposed as JAX devices) or the GPUs.

outputs in DIR: table.csv (one row per design point: the grid values, the outputs, with --grad the
d(output)/d(field) columns; table.parquet too when pyarrow is installed), summary.json (grid, timing,
devices, output ranges, with --grad the fields ranked by how far they move each output over the
grid) and one figure per output (OUTPUT.png: lines, or a heatmap over two long numeric axes).
Exit status 1 when some points did not converge or came out non-finite (they stay in the table).
"""


# Library arguments whose flag is not "--" + the argument with dashes (ParamError.argument -> flag).
FLAGS = {"terrain": "--road-amplitude-m", "convention": "--radius-convention"}


def _flagged(err: ParamError) -> ParamError | CliError:
    """A library error about an argument as the command line's: its flag in front of the detail."""
    if not err.argument:
        return err
    return CliError(f"{FLAGS.get(err.argument, '--' + err.argument.replace('_', '-'))} {err.detail}")


def _backend(args):
    """The --backend of args, on the uneven test road of --road-amplitude-m > 0 (simulate); a CliError
    with the install line when MuJoCo MJX is missing."""
    from tdyn import backend

    try:
        options = {}
        if getattr(args, "road_amplitude_m", 0.0) > 0:
            from tdyn.mjx import terrain

            options["terrain"] = terrain.uneven(args.road_amplitude_m, args.road_wavelength_m)
        return backend.by_name(args.backend, **options)
    except ImportError as err:
        raise CliError(str(err)) from None


def cmd_sweep(args) -> int:
    import jax

    from tdyn import files, sweep

    params = _load(args)
    devices = jax.devices()
    try:
        axes = [sweep.parse_grid(g) for g in args.grid]
        prepared = sweep.prepare(params, axes, args.steady, args.protocol, args.outputs, args.grad, args.duration_s,
                                 args.distance_m, args.radius_convention, args.chunk, _backend(args))
    except ParamError as err:
        raise _flagged(err) from None
    print(f"sweeping {prepared.n} design points ({' x '.join(f'{a.name} [{len(a.values)}]' for a in axes)}), "
          f"{'steady states' if args.steady else args.protocol + ' rollouts'}{', with sensitivities' if args.grad else ''}"
          f", drive {params.driveline.drive}, {args.backend} backend, on {len(devices)} {devices[0].platform} "
          "device(s); the first chunk includes the compile", file=sys.stderr, flush=True)
    result = sweep.evaluate(prepared, devices, progress=True)
    summary = sweep.summary(result, str(args.vehicle), params.driveline.drive)
    out = Path(args.out)
    if jax.process_index() == 0:
        made = sweep.write(out, result)
        files.write_json(out / "summary.json", summary)
        sweep.write_figures(out, result)
    _print_sweep(result, summary)
    if summary["failed_points"]:
        print(f"tdyn: {summary['failed_points']} of {result.n} design points did not converge or are non-finite "
              "(kept in the table; see steady_converged)", file=sys.stderr)
        return 1
    print(f"wrote {out}/ ({', '.join(made)}, summary.json, figures)")
    return 0


def _print_sweep(result, summary) -> None:
    print(f"{result.n} design points in {result.wall_s:.1f} s ({result.n / result.wall_s:.3g} points/s, compile "
          f"included) on {result.devices} device(s), chunks of {result.chunk} ({result.chunk // result.devices} per device)")
    print(f"  {'output':<24} {'min':>12} {'max':>12}")
    for k, (lo, hi) in summary["ranges"].items():
        print(f"  {k:<24} {lo:12.5g} {hi:12.5g}")
    for k, ranked in summary.get("sensitivity", {}).items():
        top = ", ".join(f"{r['field']} {r['mean_abs_derivative_times_span']:.3g}" for r in ranked[:3])
        print(f"  {k} moves most with: {top}  (mean |d/d field| x span)")


EPILOG_FIT = """\
examples:
  tdyn fit data/ewh35/campaign --out results/
      the default free set on the shipped synthetic campaign (truth in data/ewh35/campaign/truth.toml)
  tdyn fit data/ewh35/campaign --free ground.K_m ground.f_r=0.01:0.04 --prior ground.f_r=0.02:0.005 --out out/fit2
      two free parameters, one with its own bounds and a Gaussian prior
  tdyn fit data/ewh35/campaign --multistart 16 --out out/ms     16 starts spread over the bounds
  tdyn fit data/paper2019 --out out/paper     the seed study's published numbers (steady targets)
  tdyn fit data/ewh35/campaign --out results/ --resume          continue a killed fit

free parameters are dotted vehicle fields, NAME or NAME=LO:HI (default bounds: DESIGN.md section 9).
The default free set is ground.K_m ground.phi_deg ground.f_r tire.k_z_N_per_m tire.eta_r
body.cog_x_m body.cog_y_m (on Bekker soil: ground.n ground.k_phi_N_per_m_n2 ground.c_Pa
ground.phi_deg ground.K_m). Time-series runs get a sensor offset each (--no-offsets drops them).

outputs in DIR: fit.json (estimates, standard errors, 95% intervals, correlations, identifiability,
cost history, stop reason), fitted_vehicle.toml, traces.npz, measured_vs_model.png, residuals.png,
cost.png, correlation.png, and checkpoint.json (written every iteration, for --resume).
"""


def _fit_config(args):
    from tdyn.identify import job, optimize

    options = optimize.Options(optimizer=args.optimizer, max_iterations=args.max_iterations)
    return job.FitConfig(free=tuple(args.free) if args.free else None, priors=tuple(args.prior),
                         multistart=args.multistart, offsets=not args.no_offsets, gain=args.gain,
                         huber=args.huber, dt_s=args.dt_s, vehicle=Path(args.vehicle) if args.vehicle else None,
                         overrides=tuple(_overrides(args.set)), options=options, backend=args.backend)


def _overrides(items):
    from tdyn.params import parse_override

    return [parse_override(x) for x in items]


def cmd_fit(args) -> int:
    from tdyn.identify import job, report

    out = Path(args.out)
    config = _fit_config(args)
    problem, X0 = job.prepare(args.dataset, config)
    n = len(problem.labels)
    kind = "steady points" if problem.static.steady else f"runs on a {problem.t.size}-step grid (dt = {problem.dt_s:g} s)"
    print(f"fitting {', '.join(f.name for f in problem.static.free)}\n  to {n} {kind}, {problem.n_data()} data; "
          f"{X0.shape[0]} start(s), {config.options.optimizer}; the first iteration includes the compile",
          file=sys.stderr, flush=True)
    result = job.fit(args.dataset, out, config, resume=args.resume, prepared=(problem, X0))
    print(report.summary_table(result))
    print(f"done in {result['wall_s']:.1f} s; wrote {out}/ (fit.json, fitted_vehicle.toml, plots)")
    return 0


def cmd_check(args) -> int:
    from tdyn.identify import dataset
    from tdyn.params import load_vehicle

    ds = dataset.load(args.dataset)
    params = load_vehicle(ds.vehicle)
    dataset.check_vehicle(ds, params)
    print(dataset.describe(ds, params))
    print("ok")
    return 0


def _synth_command(args) -> str:
    """This synth command, rebuilt from its parsed arguments for the provenance (--rate-hz and --set
    only when given)."""
    from tdyn.identify import synth

    words = ["tdyn", "synth", args.vehicle, "--truth", args.truth]
    words += ["--noise", args.noise] if args.noise is not None else []
    words += ["--seed", str(args.seed)]
    words += ["--rate-hz", f"{args.rate_hz:g}"] if args.rate_hz != synth.RATE_HZ else []
    for item in args.set:
        words += ["--set", item]
    return shlex.join([*words, "--record-command", "--out", args.out])


def cmd_synth(args) -> int:
    from tdyn.identify import synth

    out = synth.synthesize(Path(args.vehicle), Path(args.truth), synth.read_noise(args.noise), args.seed, Path(args.out),
                           rate_hz=args.rate_hz, overrides=_overrides(args.set),
                           command=_synth_command(args) if args.record_command else "",
                           noise_file=Path(args.noise) if args.noise not in (None, "none") else None)
    print(f"wrote {out}/ ({len(synth.PROGRAMME)} runs, SYNTHETIC); check it with: tdyn check {out}")
    return 0


def cmd_report(args) -> int:
    from tdyn.identify import report

    d = Path(args.dir)
    if not (d / "fit.json").is_file():
        raise CliError(f"{d}: no fit.json (run tdyn fit ... --out {d} first)")
    fit, traces = report.load(d)
    print(report.summary_table(fit))
    if traces is not None:
        report.plots(d, fit, traces)
        print(f"redrew the plots in {d}/")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from tdyn.identify.optimize import OPTIMIZERS

    p = argparse.ArgumentParser(
        prog="tdyn",
        description="Differentiable drive-system dynamics of AWD machines without a centre differential.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("simulate", help="roll out (or solve the steady state of) one run",
                       description="Simulate one run of a vehicle: a rollout from rest, or the steady state.",
                       epilog=EPILOG_SIMULATE, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("vehicle", help="vehicle TOML file (schema: DESIGN.md section 4)")
    s.add_argument("--protocol", choices=["straight", "working-cycle", "heavy-load", "fws", "4ws"], default="straight",
                   help="test protocol (default straight); working-cycle and heavy-load need the hydrostatic drive; "
                        "fws and 4ws run the steering cycle (straight, steer in, circle, steer out, stop)")
    s.add_argument("--radius-m", type=_positive("--radius-m"), help="fws/4ws: turning radius [m] (left turn)")
    s.add_argument("--radius-convention", choices=["reference", "outer-front"], default="reference",
                   help="fws/4ws: --radius-m is that of the reference point (rear-axle centre for FWS, "
                        "mid-wheelbase for 4WS; default) or of the outer front wheel")
    s.add_argument("--distance-m", type=_positive("--distance-m"),
                   help="straight: run until this distance is covered and report the lateral deviation of the "
                        "rear-axle centre over it (lateral_deviation_m)")
    s.add_argument("--drive", choices=["speed", "torque", "hydrostatic"],
                   help="drive source (default: the file's driveline.drive)")
    s.add_argument("--pedal", type=_finite("--pedal", 0.0, 1.0), default=0.4,
                   help="walking pedal 0..1 for the hydrostatic drive (default 0.4)")
    s.add_argument("--motor-auto", action="store_true",
                   help="straight/--steady: let the hydrostatic motor shift with pressure (default: held at 80 mL/r)")
    s.add_argument("--idle-s", type=_finite("--idle-s", 0.0, 1e4), default=3.0,
                   help="working-cycle: engine idling with the drive engaged before the pedal ramps in [s] (default 3)")
    s.add_argument("--direct-start", action="store_true",
                   help="working-cycle: pedal stepped at the start signal, no idle phase (the seed study's simulation)")
    s.add_argument("--stop-s", type=_finite("--stop-s", 0.0, 1e4),
                   help="working-cycle: time of the stop signal [s] (default: none)")
    s.add_argument("--carrier-speed-rad-s", type=_finite("--carrier-speed-rad-s", 0.0, 50.0), default=3.0,
                   help="carrier (wheel) speed command for the speed drive [rad/s] (default 3.0)")
    s.add_argument("--motor-torque-Nm", type=_finite("--motor-torque-Nm", -2000.0, 2000.0), default=0.0,
                   help="motor shaft torque for the torque drive [N m] (default 0)")
    s.add_argument("--grade-pct", type=_finite("--grade-pct", -60.0, 60.0), default=0.0,
                   help="uphill road grade [%%] (default 0)")
    s.add_argument("--duration-s", type=_positive("--duration-s"), default=20.0, help="rollout length [s] (default 20)")
    s.add_argument("--ramp-s", type=_finite("--ramp-s", 0.0, 1e4),
                   help="the command (speed, torque or pedal) ramps in over this time [s] "
                        "(default 2 for straight, 5 for working-cycle)")
    s.add_argument("--dt-s", type=_positive("--dt-s"), help="time step [s] (default: the file's sim.dt_s)")
    s.add_argument("--steady", action="store_true", help="solve the steady state instead of rolling out")
    s.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a vehicle field, e.g. --set body.cog_x_m=1.2 (repeatable)")
    s.add_argument("--backend", choices=["planar", "mjx"], default="planar",
                   help="planar: the planar model (default); mjx: the 3D model on MuJoCo MJX (roll, pitch, tire "
                        "vertical dynamics, grades as planes, uneven ground; rollouts from rest only; needs "
                        "pip install 'tdyn[mjx]')")
    s.add_argument("--road-amplitude-m", type=_finite("--road-amplitude-m", 0.0, 0.2), default=0.0,
                   help="mjx: amplitude of the uneven test road (tdyn.mjx.terrain.uneven) [m] (default 0: flat)")
    s.add_argument("--road-wavelength-m", type=_positive("--road-wavelength-m"), default=3.0,
                   help="mjx: wavelength of the uneven test road [m] (default 3)")
    s.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    s.set_defaults(func=cmd_simulate)

    st = sub.add_parser("study", help="reproduce a published study (paper2019: the seed study)",
                        description="Reproduce the seed study (DESIGN.md section 1): LoR and LaR sweeps, FWS and 4WS "
                                    "circles at 8.8, 6.6, 4.7 m, the 600 kg block front and rear, each for the no-spin "
                                    "machine and for locked, open and open-centre drivelines; tables, figures and a "
                                    "report beside the published numbers.",
                        epilog="example:\n  tdyn study paper2019 --out out/paper2019", formatter_class=argparse.RawDescriptionHelpFormatter)
    st.add_argument("name", choices=["paper2019"], help="the study")
    st.add_argument("--vehicle", default="data/ewh35/vehicle.toml", help="vehicle TOML (default data/ewh35/vehicle.toml)")
    st.add_argument("--data", default="data/paper2019", help="the published numbers (default data/paper2019)")
    st.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a vehicle field, e.g. --set tire.eta_r=0.23 --set ground.K_m=0.0235 "
                         "(a parameter set that reproduces the published LoR endpoints)")
    st.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    st.set_defaults(func=cmd_study)

    sw = sub.add_parser("sweep", help="evaluate a design grid (steady states or rollouts), with sensitivities",
                        description="Evaluate the Cartesian product of --grid axes over vehicle and scenario fields: "
                                    "steady states or rollouts from rest, vmapped in chunks and sharded over every "
                                    "device; one table row per design point, figures of the chosen outputs.",
                        epilog=EPILOG_SWEEP, formatter_class=argparse.RawDescriptionHelpFormatter)
    sw.add_argument("vehicle", help="vehicle TOML file (schema: DESIGN.md section 4)")
    sw.add_argument("--grid", action="append", required=True, metavar="FIELD=start:stop:n|FIELD=v1,v2,...",
                    help="a grid axis (repeatable; the first axis varies slowest in the table)")
    sw.add_argument("--steady", action="store_true", help="solve steady states instead of rolling out")
    sw.add_argument("--protocol", choices=["straight", "fws", "4ws"], default="straight",
                    help="straight (default), or turns of steer.radius_m with front-wheel or four-wheel steer "
                         "(rollouts: the steering cycle, values at the end of the circle)")
    sw.add_argument("--radius-convention", choices=["reference", "outer-front"], default="reference",
                    help="steer.radius_m is that of the reference point (default) or of the outer front wheel")
    sw.add_argument("--duration-s", type=_positive("--duration-s"), default=10.0,
                    help="straight rollouts: length [s] (default 10)")
    sw.add_argument("--distance-m", type=_positive("--distance-m"),
                    help="straight rollouts: report lateral_deviation_m at this path length of the rear-axle "
                         "centre (default: at the end of the run)")
    sw.add_argument("--outputs", nargs="+", metavar="NAME",
                    help="scalar outputs (default front_axle_torque_Nm rear_axle_torque_Nm front_share "
                         "windup_power_W vehicle_speed_mps yaw_rate_rad_s; straight rollouts add "
                         "lateral_deviation_m path_m)")
    sw.add_argument("--grad", action="store_true",
                    help="add d(output)/d(field) columns for every numeric axis (forward mode; implicit "
                         "derivatives through steady states)")
    sw.add_argument("--chunk", type=_count("--chunk"), metavar="N",
                    help="design points per device per compiled call (default 2048 steady, 256 rollouts; "
                         "rounded up to a multiple of 8); the table is the same on any number of devices")
    sw.add_argument("--drive", choices=["speed", "torque", "hydrostatic"],
                    help="drive source (default: the file's driveline.drive)")
    sw.add_argument("--backend", choices=["planar", "mjx"], default="planar",
                    help="planar model (default), or rollouts of the 3D model on flat ground (MuJoCo MJX; "
                         "pip install 'tdyn[mjx]'; about 10x slower per point, one long compile)")
    sw.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a vehicle field for every point, e.g. --set sim.dt_s=0.004 (repeatable)")
    sw.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    sw.set_defaults(func=cmd_sweep)

    f = sub.add_parser("fit", help="identify parameters from a dataset of logs (or published steady numbers)",
                       description="Fit free vehicle parameters to every run of a dataset at once (Levenberg-Marquardt "
                                   "on forward-mode Jacobians), with standard errors, 95%% intervals, correlations and "
                                   "an identifiability report.",
                       epilog=EPILOG_FIT, formatter_class=argparse.RawDescriptionHelpFormatter)
    f.add_argument("dataset", help="dataset folder (dataset.toml + one CSV per run; DESIGN.md section 4)")
    f.add_argument("--free", nargs="+", metavar="FIELD[=LO:HI]", help="free parameters (replaces the default set)")
    f.add_argument("--prior", action="append", default=[], metavar="FIELD=MEAN:SD", help="Gaussian prior on a free field")
    f.add_argument("--multistart", type=int, default=1, metavar="N",
                   help="N starts: the vehicle file's values, then a Halton sample of the bounds (default 1)")
    f.add_argument("--optimizer", choices=OPTIMIZERS, default="lm", help="default lm (Levenberg-Marquardt)")
    f.add_argument("--max-iterations", type=int, default=100, metavar="N", help="iteration budget (default 100)")
    f.add_argument("--no-offsets", action="store_true", help="no per-run sensor offsets on the front-axle torque")
    f.add_argument("--gain", action="store_true", help="fit a common gain of the front-axle torque sensor")
    f.add_argument("--huber", type=_positive("--huber"), metavar="DELTA",
                   help="robust Huber loss with threshold DELTA (in units of sigma_Nm)")
    f.add_argument("--dt-s", type=_positive("--dt-s"), help="simulation grid (default: the dataset's dt_s, else the vehicle's)")
    f.add_argument("--vehicle", help="vehicle TOML to start from (default: the one dataset.toml names)")
    f.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a vehicle field")
    f.add_argument("--backend", choices=["planar", "mjx"], default="planar",
                   help="model of the time-series runs: planar (default) or mjx, the 3D model (slower; needs "
                        "pip install 'tdyn[mjx]')")
    f.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.json")
    f.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    f.set_defaults(func=cmd_fit)

    c = sub.add_parser("check", help="validate a dataset folder without fitting",
                       description="Read and validate a dataset (dataset.toml, every CSV, the vehicle) and list its runs.")
    c.add_argument("dataset", help="dataset folder")
    c.set_defaults(func=cmd_check)

    sy = sub.add_parser("synth", help="simulate a synthetic test campaign with a known truth",
                        description="Simulate the seed study's test programme (straight, block rear, block front; FWS "
                                    "and 4WS at 8.8, 6.6, 4.7 m) with the truth laid over the vehicle, add the documented "
                                    "noise (identify/synth.py) and write a dataset folder labelled synthetic.",
                        epilog="example:\n  tdyn synth data/ewh35/vehicle.toml --truth data/ewh35/campaign/truth.toml "
                               "--noise data/ewh35/campaign/noise.toml --seed 1 --out out/campaign",
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sy.add_argument("vehicle", help="vehicle TOML (the fit's starting values)")
    sy.add_argument("--truth", required=True, help="partial vehicle TOML: the true values")
    sy.add_argument("--noise", help="NOISE.toml (white_Nm, offset_Nm, road_Nm, road_band_Hz), or none "
                                    "(default: the documented default noise)")
    sy.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sy.add_argument("--rate-hz", type=_positive("--rate-hz"), default=100.0, help="log rate = simulation grid (default 100)")
    sy.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a vehicle field")
    sy.add_argument("--record-command", action="store_true", help="write this command line into the provenance")
    sy.add_argument("--out", required=True, metavar="DIR", help="dataset folder to write (replaced atomically)")
    sy.set_defaults(func=cmd_synth)

    rp = sub.add_parser("report", help="print a fit's summary table and redraw its plots",
                        description="Read DIR/fit.json (and traces.npz) written by tdyn fit; print the summary table "
                                    "and redraw the plots.")
    rp.add_argument("dir", help="the --out folder of a fit")
    rp.set_defaults(func=cmd_report)
    return p


# The library argument an error names (ParamError.argument) -> the flag that sets it.
FLAGS = {"grid": "--grid", "outputs": "--outputs", "overrides": "--set", "free": "--free", "priors": "--prior",
         "resume": "--resume", "multistart": "--multistart", "optimizer": "--optimizer", "noise": "--noise"}


def _cpu_devices() -> None:
    """Expose the CPU cores as JAX devices, so a fit spreads its runs (a sweep its design points) over
    them: JAX's jax_num_cpu_devices, which holds only until the backend starts (an in-process caller
    may have started it: then its devices stay). An XLA_FLAGS device count set by the user wins."""
    import os

    import jax

    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # the backend has started already
        pass


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command in ("fit", "sweep"):
        _cpu_devices()
    import jax

    jax.config.update("jax_enable_x64", True)
    # Compiled programs are cached on disk, so a second run of the same job skips the compile.
    jax.config.update("jax_compilation_cache_dir", str(Path.home() / ".cache" / "tdyn" / "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    try:
        return args.func(args)
    except (ParamError, CliError) as err:
        text = f"{FLAGS[err.argument]} {err.detail}" if getattr(err, "argument", None) in FLAGS else str(err)
        print(f"tdyn: error: {text}", file=sys.stderr)
        return 2
