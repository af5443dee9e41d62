"""The Fisher information of test runs, from the fit's own forward-mode Jacobians (docs/model.md section 6.8).

A run r (a candidate, or a run already in the dataset) is simulated from rest by the fit's code
(residuals.build on an in-memory dataset whose logs are zero, residuals.evaluate): its weighted
residual rows J_r [N, P] = d(y_model / sigma) / du, u the optimiser's unconstrained parameters
(identify/parameters.py), on the design grid of step dt (coarser than the log: the information is
a sum over samples, so it is scaled by dt / dt_log, the number of log samples per grid step). With
a fitted common gain, the column y_model / sigma is added; a fitted sensor offset of the run is
profiled out by centring the rows over the logged samples (Frisch-Waugh-Lovell: the physical block
of the inverse is unchanged), J~ = J - mean_k J. The run contributes

    A_r = J~^T J~ (dt / dt_log)                                     the information [Q, Q]
    S_r = (w / sigma)^2 A_r + (rho / sigma)^2 Re(G^H G) / n_b (dt / dt_log)^2     the score covariance

with w the white noise and rho the road disturbance of the noise model (identify/synth.py): the
road term is band-limited white noise scaled by the speed, taken proportional to the drive command
(a_k = command_k / command_max), whose covariance on a record is the projection onto the n_b
frequency bins of the band divided by the fraction of bins kept; G = rfft(a J~) on those bins. The
predicted covariance of a programme is C_u = A^-1 S A^-1 with A and S summed over its runs and
the priors (section 6.6's Newey-West sandwich, whose expectation this is). Shapes: S samples of
the parameters (the estimate, or a prior sample), R runs, Q = P (+ 1 with the gain).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from tdyn import steering
from tdyn.identify import candidates as cand
from tdyn.identify import dataset, residuals
from tdyn.identify.dataset import Dataset, Run
from tdyn.params import VehicleParams, added_masses, set_field
from tdyn.progress import bar as progress_bar


@dataclasses.dataclass(frozen=True)
class Model:
    """What the information is computed for: the vehicle, the free set, the parameter samples
    thetas [S, P], the sensor nuisances (gain: a column; offsets: profiled out), the residual
    weight sigma_Nm [N m], the noise model (white_Nm, road_Nm [N m], road_band_Hz [2]), the
    design grid dt_s and the log's sample step log_dt_s [s], and command_max (the drive command
    that the road disturbance's speed scale refers to)."""

    params: VehicleParams
    free: tuple
    thetas: np.ndarray
    gain: bool
    offsets: bool
    sigma_Nm: float
    noise: dict
    dt_s: float
    log_dt_s: float
    command_max: float

    @property
    def n_q(self) -> int:
        return len(self.free) + int(self.gain)


def duration_s(run: Run) -> float:
    """The length of a candidate's log [s]: the steering cycle of its settings, as synth.synthesize
    makes every log (a straight run too: runs batch at one length)."""
    return residuals.cycle_timeline(run.settings).duration_s


def _dataset(runs: list[Run], durations: list[float], model: Model) -> Dataset:
    """An in-memory dataset of the runs with zero logs over [0, duration] on the design grid."""
    logged = []
    for r, d in zip(runs, durations):
        t = np.arange(int(math.floor(d / model.dt_s + 1e-9)) + 1) * model.dt_s
        logged.append(dataclasses.replace(r, id=r.id or f"run {len(logged) + 1}", time_s=t,
                                          channels={"front_axle_torque_Nm": np.zeros_like(t)}))
    return Dataset("design", Path("."), Path("."), True, "", model.sigma_Nm, model.dt_s, None, {}, tuple(logged))


def command(inputs, params: VehicleParams):
    """The drive command [R, N] that sets the speed: the pedal (hydrostatic drive), else the carrier speed."""
    return inputs.pedal if params.driveline.drive == "hydrostatic" else inputs.carrier_speed_rad_s


def moments(model: Model, J, y, mask, cmd):
    """(A [R, Q, Q], S [R, Q, Q]) of the module docstring from the weighted Jacobian J [R, N, P], the
    model channel y [R, N] [N m], the mask [R, N] and the drive command cmd [R, N] (jnp, traceable)."""
    cols = [J] + ([(mask * y / model.sigma_Nm)[..., None]] if model.gain else [])
    Jq = jnp.concatenate(cols, axis=-1)
    if model.offsets:
        n = jnp.maximum(jnp.sum(mask, axis=1), 1.0)[:, None, None]
        Jq = Jq - mask[..., None] * jnp.sum(Jq, axis=1, keepdims=True) / n
    scale = model.dt_s / model.log_dt_s
    A = jnp.einsum("rnq,rnp->rqp", Jq, Jq) * scale
    S = (model.noise["white_Nm"] / model.sigma_Nm) ** 2 * A
    if model.noise["road_Nm"] > 0:
        N = Jq.shape[1]
        f = np.fft.rfftfreq(N, model.dt_s)
        band = (f >= model.noise["road_band_Hz"][0]) & (f <= model.noise["road_band_Hz"][1])
        a = jnp.abs(cmd) / model.command_max
        G = jnp.fft.rfft(a[..., None] * Jq, axis=1)[:, np.nonzero(band)[0]]
        road = jnp.real(jnp.einsum("rkq,rkp->rqp", jnp.conj(G), G)) / max(int(band.sum()), 1)
        S = S + (model.noise["road_Nm"] / model.sigma_Nm) ** 2 * road * scale * scale
    return A, S


def _problem(model: Model, runs: list[Run], durations: list[float]):
    try:
        return residuals.build(_dataset(runs, durations, model), model.params, model.free, offsets=False, gain=False,
                               dt_s=model.dt_s)
    except ValueError as err:  # steering.angles: a turn too tight for the vehicle
        if isinstance(err, cand.CandidateError):
            raise
        raise cand.CandidateError(f"candidate {runs[0].id if len(runs) == 1 else 'run'}: {err}") from None


def _chunk(model: Model, runs: list[Run], durations: list[float]):
    """(A [S, R, Q, Q], S [S, R, Q, Q]) of runs at every parameter sample, one vmapped evaluation."""
    problem = _problem(model, runs, durations)
    _, J, y = residuals.evaluate(problem, problem.x0(model.thetas))
    C, R, N = np.asarray(problem.arrays.mask).shape
    J = J.reshape(J.shape[0], C, R, N, -1)[:, 0]
    mask = np.asarray(problem.arrays.mask)[0]
    cmd = np.asarray(command(problem.arrays.inputs, problem.base))
    out = [moments(model, J[s], y[s, 0], mask, cmd) for s in range(J.shape[0])]
    n = len(runs)
    return np.stack([np.asarray(a)[:n] for a, _ in out]), np.stack([np.asarray(b)[:n] for _, b in out])


def information(model: Model, runs: list[Run], durations: list[float], chunk: int = 64, progress: bool = True):
    """(A [S, R, Q, Q], S [S, R, Q, Q]) of every run, in chunks of `chunk` runs of one length (the
    last chunk padded with copies, so each length compiles once), with a progress bar over the runs."""
    order = sorted(range(len(runs)), key=lambda i: durations[i])
    A = np.zeros((len(model.thetas), len(runs), model.n_q, model.n_q))
    S = np.zeros_like(A)
    bar = progress_bar(len(runs), "information", "run") if progress else None
    i = 0
    while i < len(order):
        same = [j for j in order[i:i + chunk] if durations[j] == durations[order[i]]]
        idx = same + [same[-1]] * (chunk - len(same))
        a, s = _chunk(model, [runs[j] for j in idx], [durations[j] for j in idx])
        A[:, same], S[:, same] = a[:, :len(same)], s[:, :len(same)]
        i += len(same)
        if bar is not None:
            bar.update(len(same))
    if bar is not None:
        bar.close()
    return A, S


def _settings_fn(candidate: cand.Candidate, keys: tuple, problem):
    """arrays(values [m]) -> the problem's arrays with the candidate's settings `keys` set to values
    (traceable): the drive commands scale linearly, the steer angles follow steering.ackermann, the
    grade is the straight run's constant, the block is the candidate's last added mass."""
    run, base = candidate.run, problem.arrays
    block = len(added_masses(problem.base))
    L, t = float(problem.base.body.wheelbase_m), float(problem.base.body.track_m)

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
                a0 = np.asarray(steering.ackermann(run.protocol, run.settings["radius_m"], L, t))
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
    values, differentiable in values (forward mode through the rollouts)."""
    d = duration_s(candidate.run)
    problem = _problem(model, [candidate.run], [d])
    X = jnp.asarray(problem.x0(model.thetas))
    apply = _settings_fn(candidate, keys, problem)
    mask = jnp.asarray(problem.arrays.mask)[0, :1]

    def info(values):
        arrays = apply(values)
        C, R, N = arrays.mask.shape

        def one(x):
            J, y = residuals.jacobian(problem.static, x, arrays)
            a, s = moments(model, J.reshape(C, R, N, -1)[0, :1], y[0, :1], mask, command(arrays.inputs, problem.base)[:1])
            return a[0], s[0]

        return jax.vmap(one)(X)

    return info


def of_dataset(model: Model, ds: Dataset, chunk: int = 64, progress: bool = True):
    """(A [S, Q, Q], S [S, Q, Q]) of the runs already driven: each over its own log's span."""
    runs = list(ds.runs)
    A, S = information(model, runs, [r.duration_s for r in runs], chunk=min(chunk, len(runs)), progress=progress)
    return A.sum(axis=1), S.sum(axis=1)


def log_dt(ds: dataset.Dataset | None, rate_hz: float) -> float:
    """The sample step of the logs [s]: the dataset's grid, else 1 / rate_hz."""
    return float(ds.dt_s) if ds is not None and ds.dt_s else 1.0 / rate_hz
