"""Defer numpy submodules that the planner never uses but scipy's array-API layer touches.

Any scipy submodule imports ``scipy._lib._array_api``, whose vendored ``array_api_compat.numpy``
clones numpy's namespace: ``hasattr(numpy, name)`` for every name in ``dir(numpy)``, which
imports numpy's lazily loaded submodules — ``numpy.f2py`` (the Fortran wrapper generator),
``numpy.testing``, ``numpy.ma``, ``numpy.random``, ``numpy.polynomial`` — ≈ 40 % of scipy's
import time (``python -X importtime``).  :func:`defer_numpy_submodules` registers those
submodules with :class:`importlib.util.LazyLoader` first: the clone gets module objects whose
code runs on their first attribute access (so ``np.random.default_rng`` and
``np.polynomial.legendre`` work as before, loaded where first used), and the ones nobody
touches are never executed.  Only the command line calls it (its processes import the
planner); a library user's ``import kamambare`` is left as numpy and scipy make it.
"""

from __future__ import annotations

import importlib.util
import sys

#: numpy submodules deferred (the planner uses random and polynomial at run time, loaded then).
DEFERRED = ("f2py", "testing", "ma", "random", "polynomial")


def defer_numpy_submodules(names: tuple[str, ...] = DEFERRED) -> list[str]:
    """Register numpy's ``names`` submodules as lazy modules (those not imported yet);
    returns the ones registered.  Imports numpy itself (the planner needs it)."""
    import numpy

    done = []
    for short in names:
        full = f"numpy.{short}"
        if full in sys.modules:
            continue
        spec = importlib.util.find_spec(full)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            continue
        spec.loader = importlib.util.LazyLoader(spec.loader)
        module = importlib.util.module_from_spec(spec)
        sys.modules[full] = module
        spec.loader.exec_module(module)  # lazy: runs the module's code on first attribute access
        setattr(numpy, short, module)  # numpy's __getattr__ would import it; the attribute answers first
        done.append(full)
    return done
