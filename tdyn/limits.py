"""Memory budgets (docs/model.md section 8.3): a job's memory is estimated from its sizes before anything
large is allocated, and a job that would not fit is refused in one line that says how much it would
need and what the limit is.

The limit is the environment variable TDYN_MEMORY_LIMIT (bytes, or a number with K, M, G or T, binary
units), else the machine's memory: the physical memory, or a smaller cgroup limit (a container's).
The estimates are upper bounds of the few arrays that dominate (a rollout's per-step outputs, a
sweep's table, a fit's Jacobian and tangent rollouts); they are meant to refuse jobs that can never
fit, not to predict the peak to the megabyte.
"""

from __future__ import annotations

import functools
import math
import os
import shutil
from pathlib import Path

from tdyn.params import ParamError

ENV = "TDYN_MEMORY_LIMIT"
UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
CGROUP_FILES = ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes")
FLOAT = 8  # bytes of a float64
# The bytes of memory a parsed input file takes per byte of the file (Python strings and lists).
READ_FACTOR = 12
INPUT_FLOATS = 12  # scenario.Inputs per time step: four steer angles and seven commands
# A rollout's memory per time step [bytes]: about 80 output channels as float64 on the device, on the
# host and stacked for the CSV, the CSV's text, and the inputs.
ROLLOUT_BYTES_PER_STEP = 6 * 1024


def size_text(n: float) -> str:
    """A byte count for people: '3.6 TiB', '512 MiB', '12 B'."""
    if not math.isfinite(n) or n >= 2**70:
        return "more than 1 ZiB"
    for unit, scale in (("PiB", 2**50), ("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def _parse_limit(text: str) -> int:
    """TDYN_MEMORY_LIMIT's value as bytes ('8G', '512M', '1000000'); ParamError when malformed."""
    t = text.strip().upper().removesuffix("B").removesuffix("I")
    unit = t[-1] if t and t[-1] in "KMGT" else ""
    try:
        value = float(t[: len(t) - len(unit)])
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ParamError(f"{ENV} = {text!r}: expected a size such as 8G, 512M or a number of bytes")
    return int(value * UNITS[unit])


@functools.lru_cache(maxsize=1)
def _machine_memory() -> int:
    """Physical memory in bytes, or a smaller cgroup memory limit (read once)."""
    try:
        total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        total = 2**40
    for name in CGROUP_FILES:
        try:
            text = Path(name).read_text().strip()
        except OSError:
            continue
        if text.isdigit():
            total = min(total, int(text))
    return total


def limit() -> tuple[int, str]:
    """(the memory limit in bytes, where it comes from)."""
    text = os.environ.get(ENV)
    if text:
        return _parse_limit(text), ENV
    return _machine_memory(), f"this machine's memory; set {ENV} to change it"


def check(need: float, what: str, argument: str | None = None, error=ParamError) -> None:
    """Refuse (error(detail, argument)) when `need` bytes exceed the limit: `what` names the job's
    size, e.g. "5e+11 time steps of 2 ms"."""
    cap, source = limit()
    if need > cap:
        amount = size_text(need)
        raise error(f"{what} would need {'' if amount.startswith('more') else 'about '}{amount} of memory; the limit "
                    f"is {size_text(cap)} ({source})", argument)


def check_disk(need: float, what: str, folder: Path, argument: str | None = None) -> None:
    """Refuse (ParamError(detail, argument)) when `need` bytes exceed the free space of the file system
    that holds `folder` (a streamed output: its size is not bounded by the memory)."""
    free = shutil.disk_usage(folder).free
    if need > free:
        raise ParamError(f"{what} would need about {size_text(need)} of disk; {size_text(free)} is free in {folder}",
                         argument)


def check_file(path: Path, size: int, error=ParamError) -> None:
    """Refuse an input file whose parsed contents would not fit the memory limit."""
    check(size * READ_FACTOR, f"{path}: reading this {size_text(size)} file", None, error)


def check_steps(duration_s: float, dt_s: float, bytes_per_step: float, argument: str, given: str = "") -> int:
    """The step count of a rollout of duration_s at dt_s, refused (ParamError about `argument`, whose
    value `given` describes: default "= duration_s s") below two steps or when bytes_per_step * steps
    exceed the memory limit."""
    given = given or f"= {duration_s:g} s"
    steps = duration_s / dt_s
    if steps < 1.5:
        raise ParamError(f"{given} is shorter than two time steps of {dt_s:g} s (the least a rollout can run: "
                         f"{2 * dt_s:g} s)", argument)
    check(steps * bytes_per_step, f"{given}: {steps:.3g} time steps of {dt_s:g} s", argument)
    return round(steps)
