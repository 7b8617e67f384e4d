"""kamambare: minimum-electrical-loss gaits for the Kamambaré climbing quadruped.

The package follows the thesis (Bernardi, EP-USP, 2011) on a Pinocchio model of the robot
built from ``urdf/kamambare.urdf.xacro``.  Its layers, each a subpackage that imports only
the ones above it in this list:

* :mod:`kamambare.robot` -- the model (xacro → URDF → Pinocchio), its numbers, the thesis's kinematics;
* :mod:`kamambare.mechanics` -- the motor, the swing leg's and the closed chain's dynamics, the loads;
* :mod:`kamambare.optimise` -- per-joint QPs, the fixed point and its certificate, the coupled SQP;
* :mod:`kamambare.gait` -- stages, the walk, the scenario format and the cycle planner;
* :mod:`kamambare.output` -- results.json, the figures, the replay page;

with :mod:`kamambare.cli` (the command line), :mod:`kamambare.errors` (exceptions and exit
codes) and :mod:`kamambare.parallel` (worker processes) beside them.
"""

from . import _moved
from .errors import (  # noqa: F401
    InfeasibleError,
    InputError,
    KamambareError,
    NotConvergedError,
)

__version__ = "0.1.0"

_moved.install()  # kamambare.model, kamambare.scenario, ... of 0.1 still import (deprecated)
