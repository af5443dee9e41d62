"""The `tdyn` command (docs/model.md section 7): parse, call library functions, print.

Thin by design: every workflow is a library function that notebooks call too (tdyn.experiment,
tdyn.study, tdyn.sweep, tdyn.identify); the subcommands only turn arguments into those calls
(`simulation`, `identification`; the declarations are in `parser`). The library speaks in fields and
argument names; `main` turns a library error about an argument into a line naming its flag. Every
refusal (a bad argument or input file, an output folder that cannot be written, a job too large for
the memory) is one line on stderr, exit status 2, and nothing is written; the output folder is
checked before anything is computed (tdyn.outputs). A failure that is tdyn's own is one line too,
exit status 3 (TDYN_TRACEBACK=1 shows its traceback). Global JAX configuration (float64,
the compile cache, and for `fit` and `sweep` the CPU cores as devices) is set here, at the entry point.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from tdyn import limits, reading
from tdyn.cli.arguments import CliError
from tdyn.cli.parser import build_parser
from tdyn.params import ParamError

# Library arguments (ParamError.argument) whose flag is not "--" + the argument with dashes.
FLAGS = {"overrides": "--set", "priors": "--prior", "terrain": "--road-amplitude-m",
         "convention": "--radius-convention"}


def flag(argument: str) -> str:
    """The command-line flag that sets a library argument (FLAGS, else --argument-with-dashes in lower
    case: rate_Hz is --rate-hz)."""
    return FLAGS.get(argument, "--" + argument.replace("_", "-").lower())


def _cpu_devices() -> None:
    """Expose the CPU cores as JAX devices, so a fit spreads its runs (a sweep its design points) over
    them: JAX's jax_num_cpu_devices, which holds only until the backend starts (an in-process caller
    may have started it: then its devices stay). An XLA_FLAGS device count set by the user wins."""
    import jax

    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # the backend has started already
        pass


# The commands that write a new --out folder (tdyn.outputs.OUTPUT_FILES); `report` redraws a fit's
# folder once its fit.json has been read.
WRITES = ("simulate", "sweep", "study", "fit", "synth", "degrade", "design")
INTERNAL_ERROR = 3  # exit status of a failure that is tdyn's, not the input's
PROCESS_LOST = 4  # exit status when another process of a distributed job stopped


def _refusal(err: Exception) -> str:
    """The one line of a refusal: a library error with its flag, an OS error with its file."""
    if isinstance(err, OSError):
        where = f"{reading.shown(err.filename)}: " if err.filename else ""
        return f"{where}{err.strerror or err}"
    if isinstance(err, MemoryError):
        return f"out of memory ({err or 'the job does not fit'}); see {limits.ENV} in docs/model.md section 8.3"
    argument = getattr(err, "argument", None)
    return f"{flag(argument)} {err.detail}" if argument else str(err)


def _start_distributed(args) -> None:
    """Join the distributed job of --distributed (tdyn.distributed.start), the CPU collectives on gloo;
    the coordinator's flags without --distributed are refused."""
    import jax

    from tdyn import distributed

    if not getattr(args, "distributed", False):
        given = [f for f in ("coordinator", "num_processes", "process_id") if getattr(args, f, None) is not None]
        if given:
            raise CliError(f"{flag(given[0])} needs --distributed")
        return
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    distributed.start(args.coordinator, args.num_processes, args.process_id, args.heartbeat_s)


def _dispatch(args) -> int:
    """Join a distributed job if asked, check the output folder (process 0, which writes it) before
    anything is computed, then run the command."""
    import jax

    from tdyn import outputs

    _start_distributed(args)
    if args.command in WRITES and jax.process_index() == 0:
        for out in _out_folders(args):
            outputs.check(out, args.command)
    return args.func(args)


def _out_folders(args) -> list:
    """The folders a command writes: --out, or for a fit of several datasets --out/NAME for each."""
    if args.command == "fit" and len(args.dataset) > 1:
        from tdyn.identify import spread

        return spread.fleet_folders(args.dataset, args.out)
    return [args.out]


def _lost(err: Exception) -> int:
    """Another process of a distributed job stopped: one line, and out at once, before the runtime's
    heartbeat ends this process with its own report."""
    print(f"tdyn: error: {err}; what was written so far (a sweep's parts, a fit's checkpoints) is kept: rerun the "
          "same command with --resume",
          file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(PROCESS_LOST)


def main(argv: list[str] | None = None) -> int:
    """Run one command; every refusal is one line on stderr with exit status 2 (docs/model.md section 8)."""
    args = build_parser().parse_args(argv)
    if isinstance(getattr(args, "out", None), str):
        args.out = os.path.normpath(args.out)  # "results/" is reported as results/, not results//
    if args.command in ("fit", "sweep", "design"):
        _cpu_devices()
    import jax

    jax.config.update("jax_enable_x64", True)
    # Compiled programs are cached on disk, so a second run of the same job skips the compile. All of
    # them: a fit's four dozen small programs (the host code's array operations) took 1.9 s to compile
    # and take 0.25 s to load (docs/model.md section 5).
    jax.config.update("jax_compilation_cache_dir", str(Path.home() / ".cache" / "tdyn" / "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    from tdyn.distributed import ProcessLost

    try:
        return _dispatch(args)
    except ProcessLost as err:
        return _lost(err)
    except (ParamError, CliError, OSError, MemoryError) as err:
        print(f"tdyn: error: {' '.join(_refusal(err).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tdyn: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # a bug: one line, unless TDYN_TRACEBACK asks for the traceback
        if os.environ.get("TDYN_TRACEBACK"):
            raise
        print(f"tdyn: internal error: {type(err).__name__}: {' '.join(str(err).split())[:300]} (a bug in tdyn; "
              "set TDYN_TRACEBACK=1 for the traceback and report it)", file=sys.stderr)
        return INTERNAL_ERROR
