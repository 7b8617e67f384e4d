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

:func:`import_scipy_linalg_with_plain_docs` (the command line's too) loads scipy.linalg without
its decorators' parsing of ≈ 70 docstrings (≈ 30 ms).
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


class _PlainDoc:
    """Stands for scipy's ``FunctionDoc`` (its numpydoc parser) while scipy.linalg loads.

    scipy.linalg's ``_apply_over_batch`` decorator parses the docstring of ≈ 70 functions at
    import, only to add a note on batched arguments to each and print it back (≈ 30 ms of CPU
    of the planner's ≈ 0.5 s import, half of scipy.linalg's: measured by process_time, 14
    interleaved pairs).  This keeps each function's own docstring as it is and the added
    lines after it, without parsing it; the functions themselves are untouched (only their
    ``__doc__`` is written by the decorator)."""

    def __init__(self, func: object, *args: object, **kwargs: object) -> None:
        self._doc = (getattr(func, "__doc__", None) or "").strip("\n")
        self._added: dict[str, list] = {}

    def __getitem__(self, section: str) -> list:
        return self._added.setdefault(section, [])

    def __setitem__(self, section: str, value: list) -> None:
        self._added[section] = value

    def __str__(self) -> str:
        more = [str(line) for lines in self._added.values() for line in lines]
        # (FunctionDoc's text starts with the signature, a line the decorators drop)
        return "\n".join(["(signature)", self._doc, *(f"\n{m}" for m in more)])


def import_scipy_linalg_with_plain_docs() -> bool:
    """Import scipy.linalg with its decorators' docstring rewrites unparsed (:class:`_PlainDoc`);
    scipy's parser is put back right after.  Returns whether it did (False: scipy.linalg was loaded
    already, or this scipy has no ``scipy._lib._util.FunctionDoc``: then it is imported as usual)."""
    if "scipy.linalg" in sys.modules:
        return False
    import scipy._lib._util as util

    parser = getattr(util, "FunctionDoc", None)
    if parser is None:
        import scipy.linalg  # noqa: F401

        return False
    util.FunctionDoc = _PlainDoc  # type: ignore[attr-defined]
    try:
        import scipy.linalg  # noqa: F401
    finally:
        util.FunctionDoc = parser  # type: ignore[attr-defined]
    return True
