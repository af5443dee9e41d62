"""Logs as they come onto the simulation grid (docs/model.md section 6.10): any rate, irregular time
stamps, gaps; and what `tdyn check` reports of a log (rate, jitter, gaps, clipping).

Resampling onto t_k = k dt [s]: the log is interpolated linearly at m points spread evenly over the
cell [t_k - dt/2, t_k + dt/2] and averaged, m = ceil(dt / median sample interval) (1 when the log is
slower than the grid: plain linear interpolation). The cell mean is a box filter of width dt, the
anti-aliasing filter of the grid (gain sinc(f dt): 0.996 at 5 Hz, 0 at 1/dt, -3.9 dB at the grid's
Nyquist frequency for dt = 0.01 s); the signal a fit sees lies under 5 Hz. A grid point is masked
(no residual) outside the log's span and where its cell overlaps a gap: an interval between
consecutive samples longer than GAP_FACTOR median intervals (one or two dropped rows are bridged).
"""

from __future__ import annotations

import math

import numpy as np

GAP_FACTOR = 4.0  # a sample interval this many median intervals long is a gap
CLIP_RUN = 3  # this many consecutive samples at the log's extreme value flag clipping


def _gaps(time_s: np.ndarray) -> np.ndarray:
    """The gaps [G, 2] (start, end) [s]: intervals longer than GAP_FACTOR median intervals."""
    dts = np.diff(time_s)
    big = np.nonzero(dts > GAP_FACTOR * np.median(dts))[0]
    return np.stack([time_s[big], time_s[big + 1]], axis=1) if big.size else np.zeros((0, 2))


def onto_grid(time_s: np.ndarray, values: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(values on the grid t [N], mask [N]) of one log (time_s [n] strictly increasing, values [n]),
    as the module docstring says; values are 0 where the mask is."""
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    m = max(1, math.ceil(dt / float(np.median(np.diff(time_s))) - 1e-9))
    offsets = ((np.arange(m) + 0.5) / m - 0.5) * dt if m > 1 else np.zeros(1)
    cell = np.mean(np.interp(t[:, None] + offsets[None, :], time_s, values), axis=1)
    inside = (t >= time_s[0] - 1e-9) & (t <= time_s[-1] + 1e-9)
    for lo, hi in _gaps(time_s):
        inside &= ~((t + dt / 2 > lo) & (t - dt / 2 < hi))
    return np.where(inside, cell, 0.0), inside.astype(float)


def _clipped(values: np.ndarray) -> int:
    """Samples in runs of >= CLIP_RUN consecutive equal values at the log's maximum or minimum."""
    out = 0
    for extreme in (values.max(), values.min()):
        at = np.concatenate([[0], (values == extreme).astype(int), [0]])
        edges = np.diff(at)
        lengths = np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]
        out += int(lengths[lengths >= CLIP_RUN].sum())
    return out


def log_stats(time_s: np.ndarray, values: np.ndarray) -> dict:
    """What `tdyn check` reports of a log: rate_Hz (1 / median interval), jitter_s (the median absolute
    deviation of the intervals, times 1.4826: their sd for Gaussian jitter, blind to dropped rows),
    dropped (rows missing, from the intervals near 2, 3 .. GAP_FACTOR median intervals), gaps (count
    and longest [s]) and clipped (samples flat at the extreme, CLIP_RUN in a row)."""
    dts = np.diff(time_s)
    med = float(np.median(dts))
    bridged = dts[(dts > 1.5 * med) & (dts <= GAP_FACTOR * med)]
    gaps = _gaps(time_s)
    return {"rate_Hz": 1.0 / med, "jitter_s": 1.4826 * float(np.median(np.abs(dts - med))),
            "dropped": int(np.sum(np.round(bridged / med) - 1)), "gaps": int(gaps.shape[0]),
            "longest_gap_s": float(np.max(gaps[:, 1] - gaps[:, 0])) if gaps.size else 0.0,
            "clipped": _clipped(values)}
