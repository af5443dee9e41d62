"""`tdyn simulate`, `tdyn study` and `tdyn sweep`: arguments -> library calls (tdyn.experiment, tdyn.study,
tdyn.sweep) -> printed summaries."""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path

from tdyn import reading
from tdyn.cli.arguments import CliError, model, load

FIGURE_POINTS = 50_000  # larger sweeps skip the figures (their table is read whole to draw them)


def _protocol(args):
    """The experiment.Protocol of `tdyn simulate`'s arguments; --direct-start is scenario.DIRECT_START."""
    from tdyn import experiment, scenario

    idle_s, ramp_s = args.idle_s, args.ramp_s
    if args.direct_start:
        if idle_s is not None or ramp_s is not None:
            raise CliError("--direct-start steps the command at the start signal (no idle phase, no ramp); "
                           "drop --idle-s and --ramp-s")
        idle_s, ramp_s = scenario.DIRECT_START
    return experiment.Protocol(args.protocol, args.carrier_speed_rad_s, args.motor_torque_Nm, args.pedal,
                               args.grade_pct, args.radius_m, args.radius_convention, args.distance_m,
                               args.duration_s, ramp_s, idle_s, args.stop_s, args.motor_auto)


def cmd_simulate(args) -> int:
    from tdyn import experiment, outputs

    params = load(args)
    backend = model(args)
    run = experiment.build(params, _protocol(args), backend, args.steady)
    title = experiment.label(Path(args.vehicle).name, params, run, backend)
    with outputs.staged(args.out, "simulate") as work:
        if args.steady:
            summary = experiment.write_steady(work, experiment.solve_steady(params, run), title)
        else:
            print(f"simulating {run.duration_s:g} s at dt = {float(params.sim.dt_s) * 1e3:g} ms ({run.n_steps} steps, "
                  f"{backend.name} backend) ...", file=sys.stderr, flush=True)
            t0 = time.perf_counter()
            outputs_ = experiment.simulate(params, run, backend)
            print(f"done in {time.perf_counter() - t0:.1f} s (compile included)", file=sys.stderr)
            summary = experiment.summary(params, run, outputs_, backend)
            experiment.write(work, params, run, outputs_, summary, title)
    _print_summary(summary)
    print(f"wrote {args.out}/")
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
    from tdyn import outputs, study
    from tdyn.params import load_vehicle, parse_override

    data = Path(args.data)
    if reading.kind(data / "dataset.toml") != "file":
        raise CliError(f"{data}: no dataset.toml (run from the tdyn checkout, or pass --data DIR)")
    vehicle = load_vehicle(args.vehicle, [parse_override(x) for x in args.set])
    published = study.published(data)
    study.finding_list(data)
    t0 = time.perf_counter()
    with outputs.staged(args.out, "study") as work:
        results = study.run(vehicle, data, work, progress=lambda m: print(m, file=sys.stderr, flush=True))
    print(f"done in {time.perf_counter() - t0:.0f} s; findings ({next(iter(study.VARIANTS))}):")
    for row in study.findings(results, published, data):
        print(f"  {row['id']:<24} {row['reproduced']:<4} model: {row['model'] or '-'}; published: {row['published'] or '-'}")
    print(f"wrote {args.out}/ (report.md, findings.csv, results.json, tables as .csv and .md, figures as .png)")
    return 0


def cmd_sweep(args) -> int:
    """The sweep streamed into the output folder (tdyn.sweep.stream): process 0 makes the working folder,
    every process writes its parts there, process 0 assembles the table and writes the rest."""
    import jax

    from tdyn import distributed, files, outputs, sweep

    params = load(args)
    devices = jax.devices()
    axes = [sweep.parse_grid(g) for g in args.grid]
    prepared = sweep.prepare(params, axes, args.steady, args.protocol, args.outputs, args.grad, args.duration_s,
                             args.distance_m, args.radius_convention, args.chunk, model(args))
    first = jax.process_index() == 0
    staged = outputs.staged(args.out, "sweep", resume=args.resume, resumable=True) if first \
        else contextlib.nullcontext(outputs.working(args.out))
    announce = lambda: print(
        f"sweeping {prepared.n} design points ({' x '.join(f'{a.name} [{len(a.values)}]' for a in axes)}), "
        f"{'steady states' if args.steady else args.protocol + ' rollouts'}{', with sensitivities' if args.grad else ''}, "
        f"drive {params.driveline.drive}, {args.backend} backend, on {len(devices)} {devices[0].platform} device(s) of "
        f"{jax.process_count()} process(es); the first part includes the compile", file=sys.stderr, flush=True)
    with staged as work:
        distributed.barrier("tdyn.sweep.folder")
        result, totals = sweep.stream(prepared, work, devices, progress=True, resume=args.resume, announce=announce)
        if not first:
            print(f"process {jax.process_index()}: wrote its parts in {result.wall_s:.1f} s", file=sys.stderr)
            return 0
        summary = sweep.summary(result, str(args.vehicle), params.driveline.drive, totals)
        files.write_json(work / "summary.json", summary)
        if result.n <= FIGURE_POINTS:
            sweep.write_figures(work, sweep.read_table(work, result))
    _print_sweep(result, summary)
    if summary["failed_points"]:
        print(f"tdyn: {summary['failed_points']} of {result.n} design points did not converge or are non-finite "
              "(kept in the table; see steady_converged)", file=sys.stderr)
        return 1
    print(f"wrote {args.out}/ (table.csv, table.parquet, manifest.json, summary.json"
          f"{', figures' if result.n <= FIGURE_POINTS else ''})")
    return 0


def _print_sweep(result, summary) -> None:
    print(f"{result.n} design points in {result.wall_s:.1f} s ({result.n / result.wall_s:.3g} points/s, "
          f"{1e6 * result.wall_s / result.n:.3g} us per point, compile included) on {result.devices} device(s) of "
          f"{result.processes} process(es), chunks of {result.chunk} ({result.chunk // result.devices} per device)")
    print(f"  {'output':<24} {'min':>12} {'max':>12}")
    for k, (lo, hi) in summary["ranges"].items():
        print(f"  {k:<24} {lo:12.5g} {hi:12.5g}")
    for k, ranked in summary.get("sensitivity", {}).items():
        top = ", ".join(f"{r['field']} {r['mean_abs_derivative_times_span']:.3g}" for r in ranked[:3])
        print(f"  {k} moves most with: {top}  (mean |d/d field| x span)")
