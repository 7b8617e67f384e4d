"""The sparse LU of a KKT matrix, or ``None`` when SuperLU finds it singular.

An active set whose rows are dependent (or nearly: the drive model's smoothed rows carry entries
down to 1e-23) gives a singular KKT matrix, and the callers treat it as "this active set does not
define a point".  SuperLU notices only inside its
supernodal column updates: it first calls BLAS with a negative dimension, and the BLAS error
handler (``xerbla``) prints ``** On entry to DTRSV parameter number 6 had an illegal value`` (and
DGEMV's) before SuperLU raises, to file descriptor 1 or 2 (both seen: the swings of the drive
model printed to fd 1, interleaved with the plan's own output).  Measured on swing II (l=2) under the
drive model: 2 of its 80 factorisations, 10 such lines each, in the middle of the planner's
progress output.  So fds 1 and 2 are captured for the call: ``xerbla``'s lines are dropped, anything else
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

#: The text of the BLAS error handler's message (reference BLAS, OpenBLAS and SuperLU's own alike).
XERBLA_LINE = b"** On entry to "

_lock = threading.Lock()
_captures: dict[int, Any] = {}  # fd -> one unlinked temporary file per process, reused


def _flush_python_streams() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, ValueError, OSError):
            pass


def sparse_lu(K: sp.spmatrix) -> Any:
    """``scipy.sparse.linalg.splu(K, permc_spec="COLAMD")``, or ``None`` when K is singular
    (SuperLU's RuntimeError); BLAS ``xerbla`` lines printed during the call (to fd 1 or 2,
    depending on which library's handler runs) are dropped, other output passed on."""
    with _lock:
        _flush_python_streams()
        saved = {}
        for fd in (1, 2):
            cap = _captures.get(fd)
            if cap is None:
                cap = _captures[fd] = tempfile.TemporaryFile()  # unlinked at creation: nothing left behind
            cap.seek(0)
            cap.truncate()
            saved[fd] = os.dup(fd)
            os.dup2(cap.fileno(), fd)
        try:
            try:
                return splu(K, permc_spec="COLAMD")
            except RuntimeError:
                return None
        finally:
            for fd, keep in saved.items():
                os.dup2(keep, fd)
                os.close(keep)
                cap = _captures[fd]
                cap.seek(0)
                rest = b"".join(line for line in cap.read().splitlines(keepends=True)
                                if not line.lstrip().startswith(XERBLA_LINE))
                if rest:
                    os.write(fd, rest)
