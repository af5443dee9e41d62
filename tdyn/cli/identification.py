"""`tdyn fit`, `tdyn check`, `tdyn synth` and `tdyn report`: arguments -> tdyn.identify -> printed results."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from tdyn.cli.arguments import model, overrides


def _fit_config(args):
    from tdyn.identify import job, optimize

    options = optimize.Options(optimizer=args.optimizer, max_iterations=args.max_iterations)
    return job.FitConfig(free=tuple(args.free) if args.free else None, priors=tuple(args.prior),
                         multistart=args.multistart, offsets=args.offsets, drift=args.drift, gain=args.gain,
                         delay=args.delay, profile=args.profile,
                         huber=args.huber, dt_s=args.dt_s, vehicle=Path(args.vehicle) if args.vehicle else None,
                         overrides=tuple(overrides(args.set)), options=options, backend=model(args))


def _announcement(problem, X0, config) -> str:
    """The fit's first lines on stderr: what is fitted to what, with how many starts."""
    n = len(problem.labels)
    kind = "steady points" if problem.static.steady else f"runs on a {problem.n_steps}-step grid (dt = {problem.dt_s:g} s)"
    return (f"fitting {', '.join(f.name for f in problem.static.free)}\n  to {n} {kind}, {problem.n_data()} data; "
            f"{X0.shape[0]} start(s), {config.options.optimizer}; the first iteration includes the compile")


def cmd_fit(args) -> int:
    """One dataset (its starts spread over the processes with --distributed), or a fleet of datasets,
    each into DIR/NAME, dealt over the processes (tdyn.identify.spread)."""
    from tdyn.identify import job, report, spread

    config = _fit_config(args)
    if len(args.dataset) > 1:
        announce = lambda f, p, x: print(f"{f}: {_announcement(p, x, config)}", file=sys.stderr, flush=True)
        results = spread.fit_fleet(args.dataset, Path(args.out), config, args.resume, announce=announce)
        for result in results:
            print(f"{result['dataset']}:\n{report.summary_table(result)}")
        print(f"fitted {len(results)} of {len(args.dataset)} datasets in this process; wrote {args.out}/NAME/ for each")
        return 0
    if args.distributed:
        announce = lambda p, x: print(_announcement(p, x, config), file=sys.stderr, flush=True)
        result = spread.fit_multistart(args.dataset[0], Path(args.out), config, args.resume, announce=announce)
        if result is None:
            return 0
    else:
        problem, X0 = job.prepare(args.dataset[0], config)
        announce = lambda p, x: print(_announcement(p, x, config), file=sys.stderr, flush=True)
        result = job.fit(args.dataset[0], Path(args.out), config, resume=args.resume, prepared=(problem, X0),
                         announce=announce)
    print(report.summary_table(result))
    print(f"done in {result['wall_s']:.1f} s; wrote {args.out}/ (fit.json, fitted_vehicle.toml, plots)")
    return 0


def cmd_check(args) -> int:
    from tdyn.identify import dataset, logcheck
    from tdyn.params import load_vehicle

    ds = dataset.load(args.dataset)
    params = load_vehicle(ds.vehicle)
    dataset.check_vehicle(ds, params)
    print(logcheck.describe(ds, params))
    for line in logcheck.lines(ds, params, delays=not args.no_delay):
        print(line)
    print("ok")
    return 0


def _synth_command(args) -> str:
    """This synth command, rebuilt from its parsed arguments for the provenance (--rate-hz, --backend,
    the road and --set only when given)."""
    from tdyn.identify import synth

    words = ["tdyn", "synth", args.vehicle, "--truth", args.truth]
    words += ["--noise", args.noise] if args.noise is not None else []
    words += ["--seed", str(args.seed)]
    words += ["--rate-hz", f"{args.rate_hz:g}"] if args.rate_hz != synth.RATE_HZ else []
    words += ["--backend", args.backend] if args.backend != "planar" else []
    if args.road_amplitude_m > 0:
        words += ["--road-amplitude-m", f"{args.road_amplitude_m:g}", "--road-wavelength-m", f"{args.road_wavelength_m:g}"]
    for item in args.programme:
        words += ["--programme", item]
    for item in args.set:
        words += ["--set", item]
    return shlex.join([*words, "--record-command", "--out", args.out])


def cmd_synth(args) -> int:
    from tdyn.identify import dataset, synth

    programme = [t for path in args.programme for t in dataset.programme(path)] or synth.PROGRAMME
    out = synth.synthesize(Path(args.vehicle), Path(args.truth), synth.read_noise(args.noise), args.seed, Path(args.out),
                           programme=programme, rate_hz=args.rate_hz, overrides=overrides(args.set),
                           command=_synth_command(args) if args.record_command else "",
                           noise_file=Path(args.noise) if args.noise not in (None, "none") else None,
                           model=model(args), progress=True)
    print(f"wrote {out}/ ({len(programme)} runs on the {args.backend} backend, SYNTHETIC); check it with: "
          f"tdyn check {out}")
    return 0


def cmd_degrade(args) -> int:
    import dataclasses

    from tdyn.identify import degrade

    logger = degrade.Logger(**{f.name: (tuple(getattr(args, f.name)) if f.name == "road_band_Hz" else
                                         getattr(args, f.name)) for f in dataclasses.fields(degrade.Logger)})
    out = degrade.degrade(Path(args.clean), Path(args.out), logger, args.seed)
    print(f"wrote {out}/ ({logger.rate_Hz:g} Hz logs, delay {logger.delay_s:g} s, gain {logger.gain:g}; SYNTHETIC); "
          f"check it with: tdyn check {out}")
    return 0


def cmd_report(args) -> int:
    from tdyn.identify import report

    fit, traces = report.load(args.dir)
    table = report.summary_table(fit)
    if traces is not None:
        report.redraw(args.dir, fit, traces)
    print(table)
    if traces is not None:
        print(f"redrew the plots in {args.dir}/")
    return 0


def cmd_design(args) -> int:
    from tdyn.identify import candidates, design_job, design_report

    space = candidates.read(args.candidates) if args.candidates else ()
    space = tuple(space) + candidates.space([candidates.parse_spec(s) for s in args.candidate], "--candidate") \
        if args.candidate else space
    if not space:
        raise candidates.CandidateError("names no candidates: give --candidates FILE or --candidate SPEC", "candidates")
    config = design_job.DesignConfig(runs=args.runs, criterion=args.criterion, targets=tuple(args.target),
                                     free=tuple(args.free) if args.free else None, priors=tuple(args.prior),
                                     samples=args.samples, dt_s=args.design_dt_s, refine_steps=args.refine_steps,
                                     noise=args.noise, seed=args.seed)
    result = design_job.run_design(args.source, space, Path(args.out), config, fit_dir=args.fit)
    print(design_report.table(result))
    print(f"{result['candidates']} candidates ranked in {result['information_s']:.1f} s (information), "
          f"{result['wall_s']:.1f} s in all; wrote {args.out}/ (design.json, design.csv, intervals.png, dataset.toml)")
    return 0
