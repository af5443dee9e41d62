"""The 3D backend on MuJoCo MJX (docs/model.md section 3.9): the vehicle as a rigid multibody on rigid axles and
tires, rolling on tdyn's terrain, with the tire, ground, driveline and hydrostatic-drive functions
of the planar model.

Adds to the planar model: roll, pitch and the tires' vertical dynamics (wheel loads from the tire
spring-damper instead of the quasi-static load transfer of loads.py), grades as real planes and
smooth uneven ground. Needs the optional dependencies mujoco and mujoco-mjx (`pip install
'tdyn[mjx]'`); importing tdyn does not import this package.

    from tdyn import mjx as tmjx
    state, outputs = tmjx.rollout(params, inputs)            # same output names as tdyn.rollout
    state, outputs = tmjx.rollout(params, inputs, tmjx.terrain.uneven())

The same model behind the backend interface that the sweep, the fit and the CLI take:
`tdyn.backend.rollout(tdyn.backend.MJX(terrain=tmjx.terrain.uneven()), params, inputs)`.
"""

from tdyn.mjx import _mujoco

_mujoco.load()  # here, so a missing MuJoCo fails at import with the install line

from tdyn.mjx import terrain as terrain  # noqa: E402
from tdyn.mjx.model import mjcf as mjcf  # noqa: E402
from tdyn.mjx.dynamics import State3D as State3D  # noqa: E402
from tdyn.mjx.dynamics import batch_rollout as batch_rollout  # noqa: E402
from tdyn.mjx.dynamics import initial_state as initial_state  # noqa: E402
from tdyn.mjx.dynamics import rollout as rollout  # noqa: E402
