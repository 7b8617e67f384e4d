"""kamambare: minimum-electrical-loss gaits for the Kamambaré climbing quadruped.

The package follows the thesis (Bernardi, EP-USP, 2011) on a Pinocchio model
of the robot built from ``urdf/kamambare.urdf.xacro``:

* :mod:`kamambare.model` -- xacro → URDF → Pinocchio models;
* :mod:`kamambare.params` -- robot, motor, gearbox and battery numbers;
* :mod:`kamambare.errors` -- the project's exceptions and exit codes.
"""

from .errors import (  # noqa: F401
    InfeasibleError,
    InputError,
    KamambareError,
    NotConvergedError,
)

__version__ = "0.1.0"
