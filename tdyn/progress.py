"""Progress bars on stderr for long work (sweeps over design points, fits over iterations), from tqdm.

On a terminal the bar is redrawn in place; written to a log file (stderr not a terminal) it becomes
one plain line per update, at most one every LOG_INTERVAL_S seconds plus the first and the last, so
a log stays readable. Both bars of the project come from `bar`, so they behave alike.
"""

from __future__ import annotations

import sys

from tqdm import tqdm

TTY_INTERVAL_S = 0.2
LOG_INTERVAL_S = 10.0


class _Lines:
    """A stream for tqdm that turns its carriage-return redraws into whole lines (for log files)."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, text: str) -> None:
        text = text.replace("\r", "").rstrip()
        if text:
            self.stream.write(text + "\n")

    def flush(self) -> None:
        self.stream.flush()


def bar(total: int, desc: str, unit: str, stream=None) -> tqdm:
    """A tqdm bar over `total` units of work on `stream` (default stderr)."""
    stream = sys.stderr if stream is None else stream
    tty = hasattr(stream, "isatty") and stream.isatty()
    return tqdm(total=total, desc=desc, unit=unit, file=stream if tty else _Lines(stream), dynamic_ncols=tty,
                ncols=None if tty else 100, mininterval=TTY_INTERVAL_S if tty else LOG_INTERVAL_S,
                ascii=not tty, leave=True)
