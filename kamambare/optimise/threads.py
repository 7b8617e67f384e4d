"""One BLAS thread while a stage is solved: the planner runs stages on worker
processes, and BLAS threads on top of them oversubscribe the cores.

By ``threadpoolctl`` (it finds every BLAS/OpenMP pool loaded in the process — numpy's and
scipy's bundled OpenBLAS here — and sets it through the library's own API), in place of a
hand-written ctypes lookup of OpenBLAS's symbols.  One controller is built per process, at
the first use (building it scans the loaded libraries: ≈ 2 ms; each use then costs ≈ 20 µs,
where ``threadpool_limits`` scans again every time, ≈ 0.3 ms).
"""

from __future__ import annotations

import contextlib
from typing import Iterator

_CONTROLLER = None


@contextlib.contextmanager
def single_thread_blas() -> Iterator[None]:
    """Run the block with one BLAS thread (restored after).

    A stage's dense blocks are small (per sample 3n × 3n, the reference path's ≤ a few
    hundred): on a shared 2-core machine a multi-threaded OpenBLAS is up to 30× slower
    on them under load.
    """
    global _CONTROLLER
    if _CONTROLLER is None:
        import numpy  # noqa: F401  (the pools must be loaded before the controller looks)
        import scipy.linalg  # noqa: F401
        from threadpoolctl import ThreadpoolController

        _CONTROLLER = ThreadpoolController()
    with _CONTROLLER.limit(limits=1, user_api="blas"):
        yield
