"""Synthetic campaigns (docs/model.md section 10): the seed study's test programme simulated with a known truth and
a documented noise model, written as a dataset folder that `tdyn fit` reads.

The programme (PROGRAMME): straight without block, with the 600 kg block at the rear and at the
front; FWS and 4WS steering cycles at 8.8, 6.6 and 4.7 m. Every run starts as the seed study's test
procedure (the defaults of dataset.RUN_NUMBERS: scenario.TEST_IDLE_S = 10 s, the machine standing with
the engine idling, so the logged torque is the sensor's offset plus noise; then the pedal eased in over
scenario.TEST_RAMP_S = 40 s, no start-up spike; docs/model.md section 11.1). Logs hold time_s,
front_axle_torque_Nm (the strain-gauged front propeller shaft) and vehicle_speed_mps at the simulation
grid (100 Hz by default).

Noise model (NOISE.toml; every field optional, defaults in NOISE_DEFAULTS), per run r and sample k:
    measured_k = model_k + offset_r + road_k + white_k
    white_k  ~ N(0, white_Nm^2), independent;
    offset_r ~ N(0, offset_Nm^2), constant over the run (the strain gauge's zero drift);
    road_k   = road_Nm * (|v_k| / v_max) * b_k: b is unit-RMS white noise band-limited to
               road_band_Hz (an ideal band-pass by FFT), scaled by the vehicle speed so the road
               disturbance vanishes at standstill (the idle phase).
`read_noise("none")` gives noise-free logs. The seed drives numpy's PCG64 generator; the same inputs
give the same files.
"""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import jax
import numpy as np

from tdyn.identify import residuals
from tdyn.identify.dataset import RUN_NUMBERS, Run
from tdyn import backend, files, limits, outputs, reading, simulate, steering
from tdyn.progress import bar as progress_bar
from tdyn.params import SCHEMA, ParamError, added_masses, apply_overrides, from_dict, read_toml, stack, with_added_masses
from tdyn.vehicle import initial_state
from tdyn.vehicle_file import check_partial

BLOCK = {"mass_kg": 600.0, "y_m": 0.0, "h_m": 1.2}
BLOCK_X_M = {"rear": 2.6, "front": 0.2}
RADII_M = (8.8, 6.6, 4.7)
PROGRAMME = (
    [{"id": "straight", "protocol": "straight"},
     {"id": "block-rear", "protocol": "straight", "added_mass": [{**BLOCK, "x_m": BLOCK_X_M["rear"]}]},
     {"id": "block-front", "protocol": "straight", "added_mass": [{**BLOCK, "x_m": BLOCK_X_M["front"]}]}]
    + [{"id": f"{mode}-{R:g}m", "protocol": mode, "radius_m": R} for mode in steering.MODES for R in RADII_M]
)
NOISE_DEFAULTS = {"white_Nm": 20.0, "offset_Nm": 30.0, "road_Nm": 40.0, "road_band_Hz": [0.5, 3.0]}
RATE_HZ = 100.0


class SynthError(ParamError):
    """A bad truth or noise file (one line); `argument` "noise" when read_noise's file is missing."""


def read_noise(noise: str | None) -> dict:
    """The noise model: NOISE_DEFAULTS updated from the NOISE.toml file `noise`; "none" gives no noise."""
    if noise == "none":
        return {"white_Nm": 0.0, "offset_Nm": 0.0, "road_Nm": 0.0, "road_band_Hz": NOISE_DEFAULTS["road_band_Hz"]}
    model = dict(NOISE_DEFAULTS)
    if noise is None:
        return model
    if reading.kind(noise, SynthError) == "missing":
        raise SynthError(f"{noise}: no such file (a NOISE.toml, or none for noise-free logs)", "noise")
    raw = reading.read_toml(noise, "a NOISE.toml, or none for noise-free logs", SynthError)
    for key, v in raw.items():
        if key not in NOISE_DEFAULTS:
            raise SynthError(f"{noise}: unknown noise field {key!r}; known: {', '.join(NOISE_DEFAULTS)}")
        if key == "road_band_Hz":
            if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v)
                    and 0 < v[0] < v[1] < RATE_HZ / 2):
                raise SynthError(f"{noise}: road_band_Hz must be [lo, hi] with 0 < lo < hi < {RATE_HZ / 2:g} Hz, "
                                 f"got {reading.number_text(v)}")
            model[key] = [float(x) for x in v]
        else:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1e4:
                raise SynthError(f"{noise}: {key} = {reading.number_text(v)} is outside the valid range [0, 10000] N m")
            model[key] = float(v)
    return model


def truth_vehicle(vehicle: Path, truth: Path, overrides=()):
    """The vehicle file with the truth file's fields laid over it (a partial vehicle TOML)."""
    raw = read_toml(vehicle)
    t = read_toml(truth)
    check_partial(t, str(truth))
    for section, table in t.items():
        if not isinstance(raw.get(section), dict):
            raise ParamError(f"{truth}: [{section}] is not a section of the vehicle file {vehicle}")
        for key, value in table.items():
            raw[section][key] = value
    return from_dict(apply_overrides(raw, list(overrides)), f"{truth} over {vehicle}")


def _run(table: dict) -> Run:
    settings = {k: d for k, (d, _, _) in RUN_NUMBERS.items() if d is not None}
    settings.update({k: v for k, v in table.items() if k in RUN_NUMBERS})
    settings["radius_convention"] = "reference"
    return Run(table["id"], Path(f"{table['id']}.csv"), table["protocol"], settings,
               tuple(table.get("added_mass", ())), {}, None, {})


def band_noise(rng, n, band, rate):
    x = rng.standard_normal(n)
    X = np.fft.rfft(x)
    f = np.fft.rfftfreq(n, 1.0 / rate)
    X[(f < band[0]) | (f > band[1])] = 0.0
    b = np.fft.irfft(X, n)
    rms = np.sqrt(np.mean(b * b))
    return b / rms if rms > 0 else b


KEPT = ("front_axle_torque_Nm", "rear_axle_torque_Nm", "vehicle_speed_mps")
CHUNK_S = 5.0  # simulated time per compiled call of the 3D rollout [s]: the progress bar's step


def simulate_runs(params, runs: list[Run], dt_s: float, durations: list[float], model: backend.Backend = backend.Planar(),
                  progress: bool = False):
    """Noise-free front-axle torque and speed of every run, rolled out as one batch on `model`: the
    planar model in one batched rollout, the 3D model (tdyn.mjx) vmapped over the runs in time chunks
    (rollout_3d; a progress bar on stderr when `progress`). Returns a list of (t [n], {channel: [n]})."""
    N = max(int(round(d / dt_s)) + 1 for d in durations)
    carried = added_masses(params)
    M = max(1, max(len(carried) + len(r.added_mass) for r in runs))
    P = stack([with_added_masses(params, carried + list(r.added_mass), M) for r in runs])
    U = jax.tree.map(lambda *a: np.stack(a), *[residuals.run_inputs(r, params, dt_s, N) for r in runs])
    if isinstance(model, backend.Planar):
        S0 = jax.vmap(lambda q, u: initial_state(q, jax.tree.map(lambda a: a[0], u)))(P, U)
        _, out = simulate.batch_rollout(P, S0, U)
        out = jax.device_get({k: out[k] for k in KEPT})
    else:
        out = rollout_3d(model.at_dt(dt_s), P, U, dt_s, progress)
    res = []
    for i, d in enumerate(durations):
        n = int(round(d / dt_s)) + 1
        res.append((np.arange(n) * dt_s, {k: v[i, :n] for k, v in out.items()}))
    return res


def rollout_3d(model: backend.MJX, P, U, dt_s: float, progress: bool) -> dict:
    """The KEPT channels [R, N] of the runs P, U ([R] vehicles, [R, N] inputs) on the 3D backend
    (substeps set): one compiled call, jax.vmap over the runs, per chunk of at most CHUNK_S of simulated
    time, each starting from the state the last one ended in (the scan split in time: the same samples
    as one scan over N). Vmapped, nine runs step about 3.5 times as fast as one by one (2-core CPU)."""
    N = U.grade_rad.shape[1]
    chunks = -(-N // max(1, int(round(CHUNK_S / dt_s))))
    k = -(-N // chunks)  # equal chunks of at most CHUNK_S, the last padded by fewer than `chunks` samples
    last = np.minimum(np.arange(chunks * k), N - 1)  # the last inputs held over the padding
    U = jax.tree.map(lambda a: np.asarray(a)[:, last], U)
    start = jax.jit(jax.vmap(lambda q, u0: model.stepper(q, u0)[0]))
    state = start(P, jax.tree.map(lambda a: a[:, 0], U))
    step = jax.jit(jax.vmap(lambda q, u, s, after: backend.rollout(model, q, u, s, after=after)))
    bar = progress_bar(chunks * k, f"3D rollout of {U.grade_rad.shape[0]} runs", " samples") if progress else None
    parts = []
    for c in range(chunks):
        after = jax.tree.map(lambda a: a[:, min((c + 1) * k, a.shape[1] - 1)], U)  # the next chunk's first
        state, out = step(P, jax.tree.map(lambda a: a[:, c * k:(c + 1) * k], U), state, after)
        parts.append(jax.device_get({key: out[key] for key in KEPT}))
        if bar is not None:
            bar.update(k)
    if bar is not None:
        bar.close()
    return {key: np.concatenate([p[key] for p in parts], axis=1)[:, :N] for key in KEPT}


STEERING_ONLY = ("radius_m", "straight_s", "steer_ramp_s", "circle_s", "stop_s")


def _dataset_toml(name, vehicle_rel, provenance, sigma, dt, noise, tables, runs) -> str:
    lines = [f'name = "{name}"', f'vehicle = "{vehicle_rel}"', "synthetic = true", f"sigma_Nm = {sigma!r}",
             f"dt_s = {dt!r}", 'truth = "truth.toml"', f'provenance = """\n{provenance.strip()}\n"""', "",
             "[noise]"]
    for k, v in noise.items():
        lines.append(f"{k} = {v!r}")
    for t, run in zip(tables, runs):
        lines += run_toml(t["id"], run)
    return "\n".join(lines) + "\n"


def run_toml(rid: str, run: Run) -> list[str]:
    """The [[run]] table of a dataset.toml for run (its protocol settings and added masses), logged in rid.csv."""
    lines = ["", "[[run]]", f'id = "{rid}"', f'file = "{rid}.csv"', f'protocol = "{run.protocol}"']
    keys = [k for k in RUN_NUMBERS if k in run.settings and (run.protocol != "straight" or k not in STEERING_ONLY)]
    lines += [f"{k} = {float(run.settings[k])!r}" for k in keys]
    if run.protocol != "straight":
        lines.append(f'radius_convention = "{run.settings["radius_convention"]}"')
    for a in run.added_mass:
        lines += ["[[run.added_mass]]"] + [f"{k} = {float(v)!r}" for k, v in a.items()]
    return lines


def model_text(model: backend.Backend) -> str:
    """The backend that simulated a campaign, for its provenance: the planar model, or the 3D one with
    its sub-steps and its ground, every road component z_i = a_i sin(k_i . (x, y) + phi_i) as its
    amplitude a_i [m], wavelength 2 pi / |k_i| [m] and direction atan2(k_y, k_x) [deg] to the path."""
    if isinstance(model, backend.Planar):
        return "the planar model (docs/model.md section 3.7)"
    road = model.terrain
    waves = [] if road is None else zip(*(np.asarray(x, float) for x in (road.amplitude_m, road.k_x_rad_per_m,
                                                                           road.k_y_rad_per_m)))
    text = [f"{a:g} m amplitude, {2 * math.pi / math.hypot(kx, ky):.3g} m wavelength at "
            f"{math.degrees(math.atan2(ky, kx)):.3g} deg" for a, kx, ky in waves]
    ground = "an uneven road (tdyn.mjx.terrain.uneven: " + "; ".join(text) + ")" if text else "flat ground"
    return f"the 3D backend (tdyn.mjx, MuJoCo MJX, {model.substeps} sub-steps per sample; docs/model.md section 3.9) on {ground}"


def _step(rate_hz: float) -> float:
    """The simulation step 1 / rate_hz [s], refused (argument "rate_hz") outside the range of sim.dt_s."""
    spec = SCHEMA["sim"]["dt_s"]
    if not (rate_hz > 0 and math.isfinite(rate_hz) and spec.contains(1.0 / rate_hz)):
        raise SynthError(f"= {rate_hz:g} Hz: the log rate is the simulation grid, so 1 / rate must lie in sim.dt_s's "
                         f"valid range {spec.range_text()} ({1 / spec.hi:g} to {1 / spec.lo:g} Hz)", "rate_hz")
    return 1.0 / rate_hz


def synthesize(vehicle: Path, truth: Path, noise: dict, seed: int, out: Path, programme=PROGRAMME,
               rate_hz: float = RATE_HZ, overrides=(), name: str | None = None, command: str = "",
               noise_file: Path | None = None, model: backend.Backend = backend.Planar(),
               progress: bool = False) -> Path:
    """Write a synthetic dataset folder at `out` (as a whole: built beside it, then renamed; tdyn.outputs,
    which checks the folder first). The truth file (and the noise file, when given) are copied into it
    as truth.toml and noise.toml. model: the backend that simulates the runs (tdyn.backend: the planar
    model, or the 3D one on its terrain, at rate_hz with its sub-steps; the provenance names it);
    progress: a progress bar on stderr over the 3D rollout."""
    outputs.check(out, "synth")
    dt = _step(rate_hz)
    params = truth_vehicle(vehicle, truth, [*overrides, ("sim.dt_s", dt)])
    tables = [dict(t) for t in programme]
    ids = [t["id"] for t in tables]
    twice = sorted({i for i in ids if ids.count(i) > 1})
    if twice:
        raise SynthError(f"run id {twice[0]!r} appears twice in the programme; ids must be unique", "programme")
    runs = [_run(t) for t in tables]
    # Every log is as long as the steering cycle: runs are batched at one length anyway.
    cycle = max(residuals.cycle_timeline(r.settings).duration_s for r in runs)
    steps = cycle / dt
    limits.check(steps * len(runs) * limits.ROLLOUT_BYTES_PER_STEP,
                 f"= {rate_hz:g} Hz: {len(runs)} logs of {cycle:g} s ({steps:.3g} steps each)", "rate_hz")
    logs = simulate_runs(params, runs, dt, [cycle] * len(runs), model, progress)
    rng = np.random.Generator(np.random.PCG64(seed))
    v_max = max(float(np.max(np.abs(c["vehicle_speed_mps"]))) for _, c in logs) or 1.0
    out = Path(out)
    with outputs.staged(out, "synth") as work:
        for t, (time_s, ch) in zip(tables, logs):
            n = time_s.size
            road = band_noise(rng, n, noise["road_band_Hz"], rate_hz) * np.abs(ch["vehicle_speed_mps"]) / v_max
            torque = (ch["front_axle_torque_Nm"] + rng.normal(0.0, 1.0) * noise["offset_Nm"]
                      + noise["road_Nm"] * road + noise["white_Nm"] * rng.standard_normal(n))
            files.write_timeseries_csv(work / f"{t['id']}.csv", time_s,
                                       {"front_axle_torque_Nm": torque, "vehicle_speed_mps": ch["vehicle_speed_mps"]})
        shutil.copyfile(truth, work / "truth.toml")
        if noise_file is not None:
            shutil.copyfile(noise_file, work / "noise.toml")
        sigma = noise["white_Nm"] if noise["white_Nm"] > 0 else 10.0
        noisy = any(noise[k] > 0 for k in ("white_Nm", "offset_Nm", "road_Nm"))
        provenance = (f"SYNTHETIC: simulated by tdyn synth{' (' + command + ')' if command else ''} from the vehicle "
                      f"{Path(vehicle).name} with the true values of truth.toml, on {model_text(model.at_dt(dt))}, "
                      f"seed {seed}, "
                      + ("noise model in [noise] (identify/synth.py documents it)." if noisy else "no noise."))
        vehicle_rel = os.path.relpath(Path(vehicle).resolve(), out.resolve())
        files.atomic_write_text(work / "dataset.toml", _dataset_toml(
            name or out.name, vehicle_rel, provenance, sigma, dt, noise, tables, runs))
    return out
