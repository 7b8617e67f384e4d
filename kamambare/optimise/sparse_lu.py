"""The sparse LU of a KKT matrix, or ``None`` when SuperLU finds it singular.

An active set whose rows are dependent (or nearly: the drive model's smoothed rows carry entries
down to 1e-23) gives a singular KKT matrix, and the callers treat it as "this active set does not
define a point".  SuperLU notices only inside its
supernodal column updates: it first calls BLAS with a negative dimension, and the BLAS error
handler (``xerbla``) prints ``** On entry to DTRSV parameter number 6 had an illegal value`` (and
DGEMV's) straight to file descriptor 2, before SuperLU raises.  Measured on swing II (l=2) under the
drive model: 2 of its 80 factorisations, 10 such lines each, in the middle of the planner's
progress output.  So fd 2 is captured for the call: ``xerbla``'s lines are dropped, anything else
(a heartbeat line of :mod:`kamambare.progress` written meanwhile from its thread) is passed on.
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
from typing import Any

import scipy.sparse as sp
from scipy.sparse.linalg import splu

#: The text of the BLAS error handler's message (reference BLAS and OpenBLAS alike).
XERBLA_LINE = b"** On entry to "

_lock = threading.Lock()
_capture: Any = None  # one unlinked temporary file per process, reused


def sparse_lu(K: sp.spmatrix) -> Any:
    """``scipy.sparse.linalg.splu(K, permc_spec="COLAMD")``, or ``None`` when K is singular
    (SuperLU's RuntimeError); BLAS ``xerbla`` lines printed during the call are dropped."""
    global _capture
    with _lock:
        if _capture is None:
            _capture = tempfile.TemporaryFile()  # unlinked at creation: nothing is left behind
        try:
            sys.stderr.flush()
        except (AttributeError, ValueError, OSError):
            pass
        saved = os.dup(2)
        _capture.seek(0)
        _capture.truncate()
        os.dup2(_capture.fileno(), 2)
        try:
            try:
                return splu(K, permc_spec="COLAMD")
            except RuntimeError:
                return None
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            _capture.seek(0)
            rest = b"".join(line for line in _capture.read().splitlines(keepends=True)
                            if not line.lstrip().startswith(XERBLA_LINE))
            if rest:
                os.write(2, rest)
