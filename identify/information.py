"""The Fisher information of test runs, from the fit's own forward-mode Jacobians (docs/model.md section 6.8).

A run r (a candidate, or a run already in the dataset) is simulated from rest by the fit's code
(residuals.build on an in-memory dataset whose logs are zero, residuals.evaluate): its weighted
residual rows J_r [N, P] = d(y_model / sigma) / du, u the optimiser's unconstrained parameters
(identify/parameters.py), on the design grid of step dt (coarser than the log: the information is
a sum over samples, so it is scaled by h = dt / dt_log, the number of log samples per grid step).
A run's idle phase on level ground is not simulated: the machine stands with the drive off, so its
rows are zero; its samples still count in the offset's mean (`_standing`; on a grade the drive holds
the machine against the slope and those rows are not zero). With
a fitted common gain, the column y_model / sigma is added; a fitted sensor offset of the run is
profiled out by centring the rows over the logged samples (Frisch-Waugh-Lovell: the physical block
of the inverse is unchanged), J~ = J - mean_k J. The run contributes

    A_r = J~^T J~ h                                                   the information [Q, Q]
    S_r = (w / sigma)^2 A_r + (rho / sigma)^2 M^T (K M) h^2             the score covariance
    M_k = a_k J~_k,   (K M)_k = sum_{|l| <= B} beta_l R(l dt) M_{k+l}
    R(tau) = mean over the band's n_b frequency bins f_j of cos(2 pi f_j tau),  beta_l = 1 - l / (B + 1)

with w the white noise and rho the road disturbance of synth's noise model (identify/synth.py):
band-limited unit-RMS noise b (autocorrelation R) scaled by a_k = |v_k| / v_max, the simulated
speed (the model's vehicle_speed_mps, the channel synth logs and scales by, here a masked second
channel of the Jacobian's rollout) over the top speed of the programme. The lag sum is the expectation
of the fit's Newey-West score covariance (section 6.6) at its bandwidth B (log samples, here B h
grid steps) with its Bartlett weights beta; without a bandwidth (B = None) every lag counts with
weight 1, the exact covariance. The predicted covariance of a programme is C_u = A^-1 S A^-1 with A
and S summed over its runs and the priors. Shapes: S samples of the parameters (the estimate, or a
prior sample), R runs, N grid steps, Q = P (+ 1 with the gain).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from tdyn import steering
from tdyn.identify import candidates as cand
from tdyn.identify import dataset, residuals, sensor
from tdyn.identify.dataset import Dataset, Run
from tdyn.params import VehicleParams, added_masses, set_field
from tdyn.progress import bar as progress_bar


SPEED = "vehicle_speed_mps"  # the model channel synth scales the road disturbance by
CHUNK = 128  # runs per compiled call


@dataclasses.dataclass(frozen=True)
class Model:
    """What the information is computed for: the vehicle, the free set, the parameter samples
    thetas [S, P], the sensor nuisances (gain: a column; offsets: profiled out), the residual
    weight sigma_Nm [N m], the noise model (white_Nm, road_Nm [N m], road_band_Hz [2]), the
    design grid dt_s and the log's sample step log_dt_s [s], speed_max [m/s] (the top speed of the
    programme, synth's v_max) and bandwidth (the fit's Newey-West lags in log samples; None: all)."""

    params: VehicleParams
    free: tuple
    thetas: np.ndarray
    gain: bool
    offsets: bool
    sigma_Nm: float
    noise: dict
    dt_s: float
    log_dt_s: float
    speed_max: float
    bandwidth: int | None = None

    @property
    def n_q(self) -> int:
        return len(self.free) + int(self.gain)


def duration_s(run: Run) -> float:
    """The length of a candidate's log [s]: the steering cycle of its settings, as synth.synthesize
    makes every log (a straight run too: runs batch at one length)."""
    return residuals.cycle_timeline(run.settings).duration_s


def _standing(run: Run, duration: float, dt: float) -> tuple[Run, float, int]:
    """(the run with its idle phase cut to under one grid step, the simulated length [s], the grid
    samples cut). At idle on level ground the machine stands with the drive off: its torque stays
    below 0.01 N m whatever the parameters, so those rows of J are zero and are not simulated (the run
    starts from rest where its command does); they still count in the offset's mean (moments). On a
    grade the drive holds the machine against the slope at idle, its axle torques react the grade
    force and depend on the parameters (load split, radii), so such a run is simulated whole."""
    k = int(math.floor(run.settings.get("idle_s", 0.0) / dt + 1e-9))
    if k == 0 or run.settings.get("grade_pct", 0.0) != 0.0:
        return run, duration, 0
    settings = {**run.settings, "idle_s": max(run.settings["idle_s"] - k * dt, 0.0)}
    return dataclasses.replace(run, settings=settings), duration - k * dt, k


def _dataset(runs: list[Run], durations: list[float], model: Model) -> Dataset:
    """An in-memory dataset of the runs with zero logs over [0, duration] on the design grid."""
    logged = []
    for r, d in zip(runs, durations):
        t = np.arange(int(math.floor(d / model.dt_s + 1e-9)) + 1) * model.dt_s
        logged.append(dataclasses.replace(r, id=r.id or f"run {len(logged) + 1}", time_s=t,
                                          channels={"front_axle_torque_Nm": np.zeros_like(t)}))
    return Dataset("design", Path("."), Path("."), True, "", model.sigma_Nm, model.dt_s, None, {}, tuple(logged))


def _road_kernel(model: Model, N: int, record: int) -> np.ndarray:
    """beta_l R(l dt) of the module docstring at lags l = 0..L-1 and -(L-1)..-1 (circular order, L = 2N)
    so that an FFT product of length 2N is the linear lag sum over |l| <= B; R over the frequency bins
    of the whole record (`record` >= N samples: synth draws the band noise over the whole log)."""
    f = np.fft.rfftfreq(record, model.dt_s)
    lo, hi = model.noise["road_band_Hz"]
    fb = f[(f >= lo) & (f <= hi)]
    B = N - 1 if model.bandwidth is None else min(N - 1, int(round(model.bandwidth * model.log_dt_s / model.dt_s)))
    lags = np.arange(B + 1)
    beta = np.ones(B + 1) if model.bandwidth is None else 1.0 - lags / (B + 1.0)
    k = beta * (np.cos(2 * np.pi * np.outer(lags, fb) * model.dt_s).mean(axis=1) if fb.size else 0.0)
    out = np.zeros(2 * N)
    out[:B + 1] = k
    out[2 * N - B:] = k[1:][::-1]
    return out


def moments(model: Model, J, y, mask, speed, standing: int = 0):
    """(A [R, Q, Q], D [R, Q, Q]) from the weighted Jacobian J [R, N, P], the model channel y [R, N]
    [N m], the mask [R, N], the simulated speed [R, N] [m/s] (jnp, traceable) and the idle samples
    before them that were not simulated (`_standing`: zero rows at rest; a number, the same for every
    run): A the information and D = M^T (K M) h^2 the road term of the module docstring at
    v_max = 1 m/s (score scales it). One compile per shape."""
    kernel = _road_kernel(model, J.shape[1], J.shape[1] + standing)
    return _moments(model.gain, model.offsets, standing, model.sigma_Nm, model.dt_s / model.log_dt_s, kernel,
                    J, y, mask, speed)


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _moments(gain: bool, offsets: bool, standing: int, sigma, h, kernel, J, y, mask, speed):
    cols = [J] + ([(mask * y / sigma)[..., None]] if gain else [])
    Jq = jnp.concatenate(cols, axis=-1)
    extra = 0.0
    if offsets:
        n = jnp.maximum(jnp.sum(mask, axis=1) + standing, 1.0)[:, None, None]
        mean = jnp.sum(Jq, axis=1, keepdims=True) / n
        Jq = Jq - mask[..., None] * mean
        extra = standing * jnp.einsum("rnq,rnp->rqp", mean, mean)
    A = (jnp.einsum("rnq,rnp->rqp", Jq, Jq) + extra) * h
    N = Jq.shape[1]
    M = jnp.abs(speed)[..., None] * Jq
    K = jnp.fft.rfft(kernel)
    KM = jnp.fft.irfft(jnp.fft.rfft(M, n=2 * N, axis=1) * K[None, :, None], n=2 * N, axis=1)[:, :N]
    return A, jnp.einsum("rnq,rnp->rqp", M, KM) * h * h


def score(model: Model, A, D):
    """The score covariance S = (w / sigma)^2 A + (rho / (sigma v_max))^2 D [..., Q, Q] of the module
    docstring, v_max = model.speed_max [m/s]."""
    w, rho = model.noise["white_Nm"], model.noise["road_Nm"]
    return (w / model.sigma_Nm) ** 2 * A + (rho / (model.sigma_Nm * model.speed_max)) ** 2 * D


def _problem(model: Model, runs: list[Run], durations: list[float]):
    """The fit's problem of the runs on the design grid, with the speed as a second model channel
    (masked: no residual rows), so that the Jacobian's rollout gives the speed too."""
    try:
        problem = residuals.build(_dataset(runs, durations, model), model.params, model.free,
                                  sensor=sensor.SensorModel(offset=False), dt_s=model.dt_s)
    except ValueError as err:  # steering.angles: a turn too tight for the vehicle
        if isinstance(err, cand.CandidateError):
            raise
        raise cand.CandidateError(f"candidate {runs[0].id if len(runs) == 1 else 'run'}: {err}") from None
    a = problem.arrays
    zero = jnp.zeros_like(a.mask[:1])
    arrays = dataclasses.replace(a, data=jnp.concatenate([a.data, zero]), mask=jnp.concatenate([a.mask, zero]))
    static = dataclasses.replace(problem.static, targets=(*problem.static.targets, SPEED))
    return dataclasses.replace(problem, static=static, arrays=arrays)


def _chunk(model: Model, runs: list[Run], durations: list[float], standing: int):
    """(A [S, R, Q, Q], D [S, R, Q, Q], top speed [S, R] [m/s]) of runs (their idle phases cut:
    `standing` samples each) at every parameter sample, one vmapped evaluation."""
    problem = _problem(model, runs, durations)
    _, J, y = residuals.evaluate(problem, problem.x0(model.thetas))
    C, R, N = np.asarray(problem.arrays.mask).shape
    J = J.reshape(J.shape[0], C, R, N, -1)[:, 0]
    mask = np.asarray(problem.arrays.mask)[0]
    out = [moments(model, J[s], y[s, 0], mask, y[s, 1], standing) for s in range(J.shape[0])]
    n = len(runs)
    top = np.max(np.abs(y[:, 1, :n]) * mask[None, :n], axis=-1)
    return np.stack([np.asarray(a)[:n] for a, _ in out]), np.stack([np.asarray(d)[:n] for _, d in out]), top


def information(model: Model, runs: list[Run], durations: list[float], chunk: int = CHUNK, progress: bool = True):
    """(A [S, R, Q, Q], D [S, R, Q, Q], top speed [S, R] [m/s]) of every run (moments), in chunks of
    `chunk` runs of one length and idle phase (the last chunk padded with copies, so each compiles
    once), with a progress bar over the runs. The idle phases are not simulated (`_standing`)."""
    cut = [_standing(r, d, model.dt_s) for r, d in zip(runs, durations)]
    runs, key = [c[0] for c in cut], [(c[1], c[2]) for c in cut]
    order = sorted(range(len(runs)), key=lambda i: key[i])
    A = np.zeros((len(model.thetas), len(runs), model.n_q, model.n_q))
    D = np.zeros_like(A)
    top = np.zeros((len(model.thetas), len(runs)))
    bar = progress_bar(len(runs), "information", "run") if progress else None
    i = 0
    while i < len(order):
        same = [j for j in order[i:i + chunk] if key[j] == key[order[i]]]
        idx = same + [same[-1]] * (min(chunk, len(runs)) - len(same))
        a, d, v = _chunk(model, [runs[j] for j in idx], [key[same[0]][0]] * len(idx), key[same[0]][1])
        A[:, same], D[:, same], top[:, same] = a[:, :len(same)], d[:, :len(same)], v[:, :len(same)]
        i += len(same)
        if bar is not None:
            bar.update(len(same))
    if bar is not None:
        bar.close()
    return A, D, top


def _settings_fn(candidate: cand.Candidate, keys: tuple, problem):
    """arrays(values [m]) -> the problem's arrays with the candidate's settings `keys` set to values
    (traceable): the drive commands scale linearly, the steer angles follow steering.ackermann, the
    grade is the straight run's constant, the block is the candidate's last added mass."""
    run, base = candidate.run, problem.arrays
    block = len(added_masses(problem.base))
    L, t = float(problem.base.body.wheelbase_m), float(problem.base.body.track_m)
    # the unrefined steer angles, evaluated here: under the refinement's jit every jnp value is traced
    a0 = np.asarray(steering.ackermann(run.protocol, run.settings["radius_m"], L, t)) if "radius_m" in keys else None

    def apply(values):
        u, p = base.inputs, base.params
        for key, v in zip(keys, values):
            if key == "pedal":
                u = dataclasses.replace(u, pedal=u.pedal * v / run.settings["pedal"])
            elif key == "carrier_speed_rad_s":
                u = dataclasses.replace(u, carrier_speed_rad_s=u.carrier_speed_rad_s * v / run.settings[key])
            elif key == "grade_pct":
                u = dataclasses.replace(u, grade_rad=jnp.full_like(u.grade_rad, jnp.arctan(v / 100.0)))
            elif key == "radius_m":
                ratio = jnp.where(a0 != 0, steering.ackermann(run.protocol, v, L, t) / np.where(a0 != 0, a0, 1.0), 0.0)
                u = dataclasses.replace(u, steer_rad=u.steer_rad * ratio)
            else:
                name = {"block_mass_kg": "body.added_mass_kg", "block_x_m": "body.added_x_m"}[key]
                col = getattr(p.body, name.split(".")[1])
                p = set_field(p, name, col.at[:, block].set(v))
        return dataclasses.replace(base, params=p, inputs=u)

    return apply


def refinable(candidate: cand.Candidate) -> tuple:
    """The settings of a candidate that the refinement may move: given as a range, and with a value
    that the traced settings can scale from (a drive command > 0, a block that is there)."""
    run = candidate.run
    ok = {"pedal": run.settings["pedal"] > 0, "carrier_speed_rad_s": run.settings["carrier_speed_rad_s"] > 0,
          "grade_pct": run.protocol == "straight", "radius_m": run.protocol in steering.MODES,
          "block_mass_kg": bool(run.added_mass), "block_x_m": bool(run.added_mass)}
    return tuple(k for k in cand.REFINABLE if k in candidate.ranges and ok[k])


def traced(model: Model, candidate: cand.Candidate, keys: tuple):
    """info(values [m]) -> (A [S, Q, Q], S [S, Q, Q]) of the candidate with its settings `keys` at
    values, differentiable in values (forward mode through the rollouts; the road disturbance's
    speed scale is held at the unrefined run's, v_max at model.speed_max)."""
    run, d, standing = _standing(candidate.run, duration_s(candidate.run), model.dt_s)
    problem = _problem(model, [run], [d])
    X = jnp.asarray(problem.x0(model.thetas))
    apply = _settings_fn(candidate, keys, problem)
    mask = jnp.asarray(problem.arrays.mask)[0, :1]
    _, y0 = residuals.evaluate(problem, X, with_jacobian=False)
    speed = jnp.asarray(y0[:, 1, :1])

    def info(values):
        arrays = apply(values)
        C, R, N = arrays.mask.shape

        def one(x, v):
            J, y = residuals.jacobian(problem.static, x, arrays)
            a, dd = moments(model, J.reshape(C, R, N, -1)[0, :1], y[0, :1], mask, v, standing)
            return a[0], score(model, a, dd)[0]

        return jax.vmap(one)(X, speed)

    return info


def log_dt(ds: dataset.Dataset | None, rate_hz: float) -> float:
    """The sample step of the logs [s]: the dataset's grid, else 1 / rate_hz."""
    return float(ds.dt_s) if ds is not None and ds.dt_s else 1.0 / rate_hz
