"""identify: parameter identification on top of tdyn (docs/model.md section 6).

    dataset       the dataset folder (dataset.toml + CSV logs): loading, validation, resampling
    parameters    free parameters: bounds, transforms, priors, multistart samples
    residuals     model against measurement for all runs at once (vmap, masks, one compile)
    fit_state     the immutable fit state (a pytree) and its JSON checkpoint
    lm            Levenberg-Marquardt on forward-mode Jacobians, all starts in lock step (init / step)
    optax_fit     adam and L-BFGS from optax on reverse-mode gradients (init / step)
    optimize      the driver: OPTIMIZERS, Options, the loop that steps, checkpoints and resumes
    uncertainty   covariance, intervals, correlations, identifiability (SVD)
    synth         synthetic campaigns with a documented noise model
    degrade       a clean synthetic campaign degraded as a field logger delivers it (tdyn degrade)
    sensor        the sensor model of the torque log: gain, delay, zero offset and drift (nuisances)
    resample      logs of any rate, jittered or with gaps, onto the simulation grid (anti-aliased)
    logcheck      what `tdyn check` says: the runs, per log rate, jitter, gaps, clipping, a delay estimate
    adequacy      per-run residual diagnostics and the misfit warning
    profile       profile-likelihood intervals (`tdyn fit --profile`)
    report        fit.json, the fitted vehicle TOML, plots, the summary table
    job           the fit end to end, as `tdyn fit` runs it: `identify.fit(folder, out, FitConfig(...))`
    spread        fits over the processes of a jax.distributed job: a multistart fit's starts in blocks
                  (`fit_multistart`), a fleet of datasets into one folder each (`fit_fleet`)
    candidates, information, design, design_job, design_report
                  experiment design, as `tdyn design` runs it: `identify.run_design(source, space, out, DesignConfig(...))`

The global JAX configuration (float64, CPU device count) is the caller's: the `tdyn` entry point
sets it; in a notebook call `jax.config.update("jax_enable_x64", True)` first.
"""

from tdyn.identify.candidates import read as read_candidates
from tdyn.identify.candidates import space as candidate_space
from tdyn.identify.dataset import DatasetError
from tdyn.identify.logcheck import describe as describe_dataset
from tdyn.identify.dataset import load as load_dataset
from tdyn.identify.dataset import programme as read_programme
from tdyn.identify.design_job import DesignConfig, run_design
from tdyn.identify.fit_state import FitState
from tdyn.identify.job import FitConfig, fit, prepare
from tdyn.identify.optimize import Options, ResumeError
from tdyn.identify.parameters import FreeError
from tdyn.identify.report import load as load_fit
from tdyn.identify.spread import fit_fleet, fit_multistart
from tdyn.identify.synth import SynthError, read_noise, synthesize

__all__ = ["DatasetError", "DesignConfig", "FitConfig", "FitState", "FreeError", "Options", "ResumeError", "SynthError",
           "candidate_space", "describe_dataset", "fit", "fit_fleet", "fit_multistart", "load_dataset", "load_fit",
           "prepare", "read_candidates", "read_noise", "read_programme", "run_design", "synthesize"]
