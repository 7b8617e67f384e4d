"""The flat module names of kamambare 0.1 (``kamambare.model``, ``kamambare.gait``'s
neighbours, …) as aliases of their homes in the layer subpackages, so that a user's
``from kamambare.scenario import load_scenario`` keeps working (with a DeprecationWarning
naming the new place).  Nothing inside the package uses these names.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings

#: old name (under kamambare) → new dotted path (under kamambare)
MOVED = {
    "model": "robot.model", "params": "robot.params", "kinematics": "robot.kinematics",
    "jacobians": "robot.jacobians", "singularity": "robot.singularity", "mobility": "robot.mobility",
    "dynamics": "mechanics.dynamics", "closed_chain": "mechanics.closed_chain", "loads": "mechanics.loads",
    "support_load": "mechanics.support_load", "motor": "mechanics.motor",
    "qp": "optimise.qp", "fixed_point": "optimise.fixed_point", "certificate": "optimise.certificate",
    "coupled": "optimise.coupled", "tf_rule": "optimise.tf_rule", "stage_result": "optimise.stage_result",
    "walk_design": "gait.walk_design", "scenario": "gait.scenario",
    "results": "output.results", "plots": "output.plots", "replay": "output.replay",
}


class MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolves ``kamambare.<old>`` to the module at its new path (the same module object)."""

    def find_spec(self, fullname, path=None, target=None):  # type: ignore[no-untyped-def]
        head, _, name = fullname.partition(".")
        if head != "kamambare" or name not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec):  # type: ignore[no-untyped-def]
        new = "kamambare." + MOVED[spec.name.partition(".")[2]]
        warnings.warn(f"{spec.name} moved to {new}; import it from there", DeprecationWarning, stacklevel=3)
        module = importlib.import_module(new)
        self._real_spec = module.__spec__
        return module

    def exec_module(self, module):  # type: ignore[no-untyped-def]
        # the import system stamped the alias's spec on the real module: give it its own back
        module.__spec__ = self._real_spec


def install() -> None:
    if not any(isinstance(f, MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.append(MovedModuleFinder())
