"""The `tdyn` command (docs/model.md section 7): parse, call library functions, print.

Thin by design: every workflow is a library function that notebooks call too (tdyn.experiment,
tdyn.study, tdyn.sweep, tdyn.identify); the subcommands only turn arguments into those calls
(`simulation`, `identification`; the declarations are in `parser`). The library speaks in fields and
argument names; `main` turns a library error about an argument into a line naming its flag. Every
error is one line on stderr, exit status 2, and nothing is written. Global JAX configuration (float64,
the compile cache, and for `fit` and `sweep` the CPU cores as devices) is set here, at the entry point.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from tdyn.cli.arguments import CliError
from tdyn.cli.parser import build_parser
from tdyn.params import ParamError

# Library arguments (ParamError.argument) whose flag is not "--" + the argument with dashes.
FLAGS = {"overrides": "--set", "priors": "--prior", "terrain": "--road-amplitude-m",
         "convention": "--radius-convention"}


def flag(argument: str) -> str:
    """The command-line flag that sets a library argument (FLAGS, else --argument-with-dashes)."""
    return FLAGS.get(argument, "--" + argument.replace("_", "-"))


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
        argument = getattr(err, "argument", None)
        print(f"tdyn: error: {f'{flag(argument)} {err.detail}' if argument else err}", file=sys.stderr)
        return 2
