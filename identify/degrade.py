"""Degrade a clean synthetic campaign the way a field logger does (docs/model.md section 6.10): `tdyn
degrade CLEAN --out DIR`, so users can test a fit against logs like their own.

For run r the logger takes sample i at its clock's time t_i = i / rate_Hz + jitter_i [s] (jitter_i ~
N(0, jitter_s^2); a fraction `drop` of the rows is lost at random, and one gap of gap_s [s] per run
at a random place), and logs

    log_i = Q(clip(gain * y(t_i - delay_s) + o_r + d_r * t_i + road_Nm * (|v|/v_max) b(t_i) + w_i))

y the clean front-axle torque (interpolated linearly; the clean campaign's rate should be at least the
log rate), o_r ~ N(0, offset_Nm^2) and d_r ~ N(0, drift_Nm_per_s^2) per run, b band-limited unit
noise in road_band_Hz (synth.band_noise), w_i ~ N(0, white_Nm^2), clip at +-clip_Nm (0: none) and Q
rounding to quant_Nm steps (0: none). The degraded folder is synthetic (truth.toml is copied), has no
dt_s (a fit chooses its grid as for measured logs), states the sensor model to fit in [sensor] (all
terms, the delay shared: what its logs need) and the logger's settings and draws in [noise]
(sensor_truth: delay_s, gain, offset_Nm and drift_Nm_per_s per run, which the fit's report compares).
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
from pathlib import Path

import numpy as np

from tdyn import files, outputs
from tdyn.identify import dataset, synth
from tdyn.params import ParamError


class DegradeError(ParamError):
    """A logger setting out of its range or a source that cannot be degraded (one line)."""


@dataclasses.dataclass(frozen=True)
class Logger:
    """The logger's settings (SI units; the module docstring gives the model)."""

    rate_Hz: float = 128.0
    jitter_s: float = 0.0005
    drop: float = 0.01
    gap_s: float = 0.0
    delay_s: float = 0.06
    gain: float = 1.025
    offset_Nm: float = 30.0
    drift_Nm_per_s: float = 0.5
    white_Nm: float = 20.0
    road_Nm: float = 40.0
    road_band_Hz: tuple = (0.5, 3.0)
    quant_Nm: float = 0.5
    clip_Nm: float = 0.0


RANGES = {"rate_Hz": (1.0, 1e5), "jitter_s": (0.0, 0.01), "drop": (0.0, 0.5), "gap_s": (0.0, 60.0),
          "delay_s": (-1.0, 1.0), "gain": (0.5, 2.0), "offset_Nm": (0.0, 1e4), "drift_Nm_per_s": (0.0, 100.0),
          "white_Nm": (0.0, 1e4), "road_Nm": (0.0, 1e4), "quant_Nm": (0.0, 1e3), "clip_Nm": (0.0, 1e6)}


def check(logger: Logger) -> None:
    """DegradeError (argument the field's name) for a setting outside RANGES or a bad road band."""
    for key, (lo, hi) in RANGES.items():
        v = getattr(logger, key)
        if not (math.isfinite(v) and lo <= v <= hi):
            raise DegradeError(f"= {v:g} is outside the valid range [{lo:g}, {hi:g}]", key)
    lo, hi = logger.road_band_Hz
    if not 0 < lo < hi < logger.rate_Hz / 2:
        raise DegradeError(f"= [{lo:g}, {hi:g}] Hz: need 0 < lo < hi < rate_Hz / 2 = {logger.rate_Hz / 2:g} Hz",
                           "road_band_Hz")
    if logger.jitter_s * 4 >= 1.0 / logger.rate_Hz:
        raise DegradeError(f"= {logger.jitter_s:g} s: clock jitter must stay under a quarter of the sample "
                           f"interval 1 / rate_Hz = {1 / logger.rate_Hz:g} s", "jitter_s")


def sample_times(rng, duration_s: float, logger: Logger) -> np.ndarray:
    """The logger's time stamps [s] over [0, duration_s]: jittered, rows dropped, one gap."""
    n = int(math.floor(duration_s * logger.rate_Hz)) + 1
    t = np.arange(n) / logger.rate_Hz + rng.normal(0.0, 1.0, n) * logger.jitter_s
    keep = (rng.random(n) >= logger.drop) & (t >= 0) & (t <= duration_s)
    if logger.gap_s > 0:
        start = rng.uniform(0.1, 0.9) * max(duration_s - logger.gap_s, 0.0)
        keep &= ~((t > start) & (t < start + logger.gap_s))
    return np.sort(t[keep])


def degrade_run(rng, t_clean, torque, speed, v_max, logger: Logger):
    """(time stamps [s], logged torque [N m], offset [N m], drift [N m/s]) of one clean run."""
    ts = sample_times(rng, float(t_clean[-1]), logger)
    offset = rng.normal() * logger.offset_Nm
    drift = rng.normal() * logger.drift_Nm_per_s
    rate = (t_clean.size - 1) / (t_clean[-1] - t_clean[0])
    road = synth.band_noise(rng, t_clean.size, logger.road_band_Hz, rate) * np.abs(speed) / v_max
    y = (logger.gain * np.interp(ts - logger.delay_s, t_clean, torque) + offset + drift * ts
         + logger.road_Nm * np.interp(ts, t_clean, road) + logger.white_Nm * rng.standard_normal(ts.size))
    if logger.clip_Nm > 0:
        y = np.clip(y, -logger.clip_Nm, logger.clip_Nm)
    if logger.quant_Nm > 0:
        y = np.round(y / logger.quant_Nm) * logger.quant_Nm
    return ts, y, offset, drift


def _toml(ds, out: Path, logger: Logger, draws: dict, seed: int) -> str:
    vehicle_rel = os.path.relpath(ds.vehicle.resolve(), out.resolve())
    provenance = (f"SYNTHETIC: the clean campaign {ds.root} degraded by tdyn degrade (identify/degrade.py), seed "
                  f"{seed}; the logger's settings and draws in [noise].")
    lines = [f'name = "{out.name}"', f'vehicle = "{vehicle_rel}"', "synthetic = true", f"sigma_Nm = {logger.white_Nm or ds.sigma_Nm!r}"]
    lines += ['truth = "truth.toml"'] if ds.truth else []
    lines += [f'provenance = """\n{provenance}\n"""', "", "[sensor]", "offset = true", "drift = true", "gain = true",
              'delay = "shared"', "", "[noise]"]
    lines += [f"{k} = {list(v) if isinstance(v, tuple) else v!r}" for k, v in dataclasses.asdict(logger).items()]
    lines += ["", "[noise.sensor_truth]", f"delay_s = {logger.delay_s!r}", f"gain = {logger.gain!r}"]
    for key in ("offset_Nm", "drift_Nm_per_s"):
        lines += ["", f"[noise.sensor_truth.{key}]"] + [f'"{rid}" = {v[key]!r}' for rid, v in draws.items()]
    for run in ds.runs:
        lines += synth.run_toml(run.id, run)
    return "\n".join(lines) + "\n"


def degrade(clean: Path, out: Path, logger: Logger = Logger(), seed: int = 0) -> Path:
    """Write the degraded copy of the clean time-series campaign `clean` at `out` (as a whole, tdyn.outputs)."""
    check(logger)
    outputs.check(out, "degrade")
    ds = dataset.load(clean)
    for run in ds.runs:
        if run.steady or run.fields or "vehicle_speed_mps" not in run.channels:
            raise DegradeError(f"{run.file}: run {run.id!r} is not a clean tdyn synth log (time series with "
                               "vehicle_speed_mps and no [run.set] fields)", "clean")
    rng = np.random.Generator(np.random.PCG64(seed))
    v_max = max(float(np.max(np.abs(r.channels["vehicle_speed_mps"]))) for r in ds.runs) or 1.0
    out = Path(out)
    draws = {}
    with outputs.staged(out, "degrade") as work:
        for run in ds.runs:
            ch = run.channels
            ts, y, o, d = degrade_run(rng, run.time_s, ch["front_axle_torque_Nm"], ch["vehicle_speed_mps"], v_max,
                                      logger)
            draws[run.id] = {"offset_Nm": o, "drift_Nm_per_s": d}
            speed = np.interp(ts, run.time_s, ch["vehicle_speed_mps"])
            files.write_timeseries_csv(work / f"{run.id}.csv", ts, {"front_axle_torque_Nm": y,
                                                                    "vehicle_speed_mps": speed})
        if ds.truth:
            shutil.copyfile(ds.truth, work / "truth.toml")
        files.atomic_write_text(work / "dataset.toml", _toml(ds, out, logger, draws, seed))
    return out
