"""One BLAS thread while a stage is solved: the planner runs stages on worker
processes, and BLAS threads on top of them oversubscribe the cores."""

from __future__ import annotations

import contextlib
import ctypes
import glob
import os
from typing import Iterator


def _openblas_handles() -> list[tuple[ctypes.CDLL, str]]:
    """numpy's and scipy's bundled OpenBLAS libraries (already loaded), with their symbol prefix."""
    import numpy as _np
    import scipy as _sp

    out = []
    for pkg in (_np, _sp):
        libdir = os.path.join(os.path.dirname(os.path.dirname(pkg.__file__)), pkg.__name__ + ".libs")
        for path in glob.glob(os.path.join(libdir, "libscipy_openblas*.so*")):
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for prefix in ("scipy_openblas_", "openblas_"):
                for suffix in ("64_", "_64_", ""):
                    name = f"{prefix}set_num_threads{suffix}"
                    if hasattr(lib, name) and hasattr(lib, f"{prefix}get_num_threads{suffix}"):
                        out.append((lib, f"{prefix}%s_num_threads{suffix}"))
                        break
                else:
                    continue
                break
    return out


_BLAS: list[tuple[ctypes.CDLL, str]] | None = None


@contextlib.contextmanager
def single_thread_blas() -> Iterator[None]:
    """Run the block with one BLAS thread (restored after).

    The stage's matrices are small (≤ a few hundred): on a shared 2-core
    machine a multi-threaded OpenBLAS is up to 30× slower on them under load.
    """
    global _BLAS
    if _BLAS is None:
        try:
            _BLAS = _openblas_handles()
        except Exception:  # pragma: no cover - no bundled OpenBLAS: nothing to do
            _BLAS = []
    saved = []
    for lib, pattern in _BLAS:
        saved.append(int(getattr(lib, pattern % "get")()))
        getattr(lib, pattern % "set")(1)
    try:
        yield
    finally:
        for (lib, pattern), n in zip(_BLAS, saved):
            getattr(lib, pattern % "set")(n)
