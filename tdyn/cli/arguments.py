"""The command line's own pieces: its error, argparse number types, the vehicle and overrides of a
command's arguments (docs/model.md section 7)."""

from __future__ import annotations

import argparse
import math


class CliError(Exception):
    """A bad command line or input file: reported in one line, exit status 2."""


def number(name, cast, valid, complaint):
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


def positive(name):
    return number(name, float, lambda v: math.isfinite(v) and v > 0,
                   lambda text: f"{name} must be a finite number > 0, got {text!r}")


def finite(name, lo, hi):
    return number(name, float, lambda v: math.isfinite(v) and lo <= v <= hi,
                   lambda text: f"{name} = {text} is outside the valid range [{lo:g}, {hi:g}]")


def count(name):
    return number(name, int, lambda v: v >= 1, lambda text: f"{name} must be an integer >= 1, got {text!r}")


def natural(name):
    return number(name, int, lambda v: v >= 0, lambda text: f"{name} must be an integer >= 0, got {text!r}")


def load(args):
    from tdyn.params import load_vehicle, parse_override

    overrides = [parse_override(s) for s in args.set]
    if getattr(args, "drive", None):
        overrides.append(("driveline.drive", args.drive))
    if getattr(args, "dt_s", None):
        overrides.append(("sim.dt_s", args.dt_s))
    return load_vehicle(args.vehicle, overrides)


def overrides(items):
    from tdyn.params import parse_override

    return [parse_override(x) for x in items]


def model(args):
    """The --backend of args, on the uneven test road of --road-amplitude-m > 0 (simulate); a CliError
    with the install line when MuJoCo MJX is missing."""
    from tdyn import backend as models

    try:
        options = {}
        if getattr(args, "road_amplitude_m", 0.0) > 0:
            from tdyn.mjx import terrain

            options["terrain"] = terrain.uneven(args.road_amplitude_m, args.road_wavelength_m)
        return models.by_name(args.backend, **options)
    except ImportError as err:
        raise CliError(str(err)) from None
