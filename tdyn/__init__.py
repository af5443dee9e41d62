"""tdyn: differentiable drive-system dynamics of AWD off-road machines without a centre differential.

The public surface; notebooks and the CLI use only these names. Global JAX configuration (x64) is
left to the entry point: enable it with `jax.config.update("jax_enable_x64", True)` for fitting.
Both models sit behind one interface, `tdyn.backend` (`Planar()`, `MJX(terrain=...)`, `rollout`); the
3D one lives in the subpackage `tdyn.mjx`, which needs the optional MuJoCo extra
(`pip install 'tdyn[mjx]'`); importing tdyn does not import it.
"""

import os as _os
import pathlib as _pathlib

import jaxlib.version as _jaxlib_version

# XLA's CPU backend in jaxlib 0.10 compiles tdyn's programs about twice as fast, and runs them 1.3-1.6x
# faster, with its classic emitters than with its newer fusion emitters (docs/model.md section 5). XLA
# reads the flag when its backend starts, so it is set here, before any computation; an XLA_FLAGS that
# names it wins. Only for the jaxlib minor release where it was measured: XLA aborts the process on a
# flag it does not know, and a later release may drop this one.
if (_jaxlib_version.__version__.split(".")[:2] == ["0", "10"]
        and "xla_cpu_use_fusion_emitters" not in _os.environ.get("XLA_FLAGS", "")):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " --xla_cpu_use_fusion_emitters=false").strip()

# In a source checkout the identification code is the top-level identify/ folder, which the installed
# distribution maps to tdyn.identify (pyproject.toml, package-dir). When this tdyn is the checkout's
# own (`python -m tdyn` run from the checkout, which shadows an installed copy), let tdyn.identify be
# found there too. An installed tdyn has no pyproject.toml beside it, so it never looks outside.
_CHECKOUT = _pathlib.Path(__file__).resolve().parent.parent
if (_CHECKOUT / "pyproject.toml").is_file() and (_CHECKOUT / "identify" / "residuals.py").is_file():
    __path__.append(str(_CHECKOUT))

from tdyn import backend as backend  # noqa: E402
from tdyn import experiment as experiment
from tdyn import scenario as scenario
from tdyn import study as study
from tdyn import sweep as sweep
from tdyn.loads import WHEELS as WHEELS
from tdyn.params import ParamError as ParamError
from tdyn.params import VehicleParams as VehicleParams
from tdyn.params import from_dict as from_dict
from tdyn.params import get_field as get_field
from tdyn.params import load_vehicle as load_vehicle
from tdyn.params import set_field as set_field
from tdyn.scenario import Inputs as Inputs
from tdyn.simulate import batch_rollout as batch_rollout
from tdyn.simulate import rollout as rollout
from tdyn.simulate import step as step
from tdyn.steady import steady_state as steady_state
from tdyn.vehicle import State as State
from tdyn.vehicle import derivative as derivative
from tdyn.vehicle import initial_state as initial_state

__version__ = "0.1.0"
