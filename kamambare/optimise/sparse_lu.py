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

import itertools
import os
import sys
import tempfile
import threading
from typing import Any

import numpy as np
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


def writeable_indices(M):  # type: ignore[no-untyped-def]
    """M itself when its index arrays are writeable (or it is not a compressed sparse matrix), else
    a shallow copy of M with copies of ``indices`` and ``indptr`` (the same data array, or a copy of
    it where it is read-only too: the coupled SQP's shared equalities): for a C extension that takes
    them as writeable (PIQP's ``setup`` and ``update`` raise "array is not writeable" on a
    :class:`CSCPattern`'s read-only ones; QDLDL takes them as they are)."""
    ind, ptr = getattr(M, "indices", None), getattr(M, "indptr", None)
    if ind is None or ptr is None or (ind.flags.writeable and ptr.flags.writeable and M.data.flags.writeable):
        return M
    C = object.__new__(type(M))
    C.__dict__.update(M.__dict__)
    C.indices, C.indptr = ind.copy(), ptr.copy()
    if not M.data.flags.writeable:
        C.data = M.data.copy()
    return C


def matvec(M, x: np.ndarray) -> np.ndarray:
    """M @ x for a CSR or CSC matrix M and a vector x (float64): scipy's own kernel
    (``_sparsetools.csr_matvec`` / ``csc_matvec``, what ``M @ x`` calls: the same floats, tested)
    without its dispatch (shape and type checks, ≈ 10–20 µs a call; the banded SQP's residuals
    and tests take ≈ 160 products a swing solve at N = 100).  Anything else: ``M @ x``."""
    fn = _MATVEC.get(getattr(M, "format", None)) if _MATVEC else None
    if fn is None or not _plain(M, x, M.shape[1]):
        return M @ x
    out = np.zeros(M.shape[0])
    fn(M.shape[0], M.shape[1], M.indptr, M.indices, M.data, x, out)
    return out


def rmatvec(M, x: np.ndarray) -> np.ndarray:
    """Mᵀ @ x for a CSC matrix M (Mᵀ is the CSR matrix of the same arrays, which ``M.T`` builds
    as an object a call): ``csr_matvec`` on M's arrays, the same floats as ``M.T @ x``."""
    if getattr(M, "format", None) != "csc" or not _MATVEC or not _plain(M, x, M.shape[0]):
        return M.T @ x
    out = np.zeros(M.shape[1])
    _MATVEC["csr"](M.shape[1], M.shape[0], M.indptr, M.indices, M.data, x, out)
    return out


def _plain(M, x, n: int) -> bool:  # type: ignore[no-untyped-def]
    """float64 matrix and contiguous float64 vector of length n (the kernels' own case)."""
    return (M.ndim == 2 and M.data.dtype == np.float64 and isinstance(x, np.ndarray) and x.dtype == np.float64
            and x.shape == (n,) and x.flags.c_contiguous)


try:  # (a private module of scipy's, stable since 0.x; without it, the checked product)
    from scipy.sparse import _sparsetools

    _MATVEC = {"csr": _sparsetools.csr_matvec, "csc": _sparsetools.csc_matvec}
except (ImportError, AttributeError):  # pragma: no cover
    _MATVEC = {}


#: The largest pattern (entries, duplicates included) whose :meth:`CSCPattern.values` sums its pairs
#: without reduceat (≈ 3 index arrays of its size kept): the swing's P ∪ AᵀA up to N ≈ 1400.
PAIRS_MAX_ENTRIES = 200_000


class CSCPattern:
    """A fixed COO pattern (rows, cols) of a sparse matrix, converted to CSC once: :meth:`csc`
    gives ``sp.csc_matrix((vals, (rows, cols)), shape)`` for any values in the pattern's order
    (duplicates summed, explicit zeros kept) without scipy's per-call COO checks, index-type
    conversions and sort.  Measured on the swing at N = 100: the SQP's matrices are rebuilt
    ≈ 30 times a solve and the COO path's Python overhead was ≈ 15 % of the solve.

    ``order``: the COO entries in CSC order (column, then row; stable), ``starts``: the first
    entry of each distinct (row, column) in that order (without duplicates built only if asked for); ``row``, ``col`` (nnz,): the CSC
    entries' coordinates.  Every index array is flagged read-only (a pattern is shared: the
    process-wide caches hand one to several stages, and its matrices share its ``indices`` and
    ``indptr``, so an in-place scipy call on one of them, e.g. ``eliminate_zeros``, raises instead
    of corrupting the others); a C extension that takes index arrays as writeable (PIQP) is given
    copies (:func:`writeable_indices`)."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> None:
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        cols = np.asarray(cols, dtype=np.int64).reshape(-1)
        if rows.shape != cols.shape:
            raise ValueError(f"pattern rows {rows.shape} and columns {cols.shape} differ in length")
        if rows.size and (rows.min() < 0 or cols.min() < 0 or rows.max() >= shape[0] or cols.max() >= shape[1]):
            raise ValueError(f"pattern index outside the shape {shape}")
        self.shape = (int(shape[0]), int(shape[1]))
        self.size = rows.size
        # (one stable argsort of the column-major key: the patterns here are runs of blocks, which
        # timsort merges in ≈ linear time; np.lexsort on the two keys took 2-4× as long)
        self.order = np.argsort(cols * max(self.shape[0], 1) + rows, kind="stable")
        r, c = rows[self.order], cols[self.order]
        first = np.ones(r.size, bool)
        first[1:] = (r[1:] != r[:-1]) | (c[1:] != c[:-1])
        self.duplicates = not bool(first.all())
        # (without duplicates — the SQP's Jᵢ and P, the KKT structure's — no run starts and the sorted
        # coordinates themselves, not copies: at N = 10⁴ three arrays of ≈ 10⁶ int64 fewer a pattern)
        self._starts = np.flatnonzero(first) if self.duplicates else None
        # where no (row, column) is listed more than twice (P ∪ AᵀA, G's voltage rows: the SQP's), the
        # sums of :meth:`values` as one gather and one add of the pairs' second entries, not
        # ``np.add.reduceat`` (≈ 100 µs against ≈ 20 for the swing's 13 764 entries at N = 100: its
        # per-segment overhead): the same floats (a pair's sum v₀ + v₁ is what reduceat computes for a
        # segment of two; a segment of one is its entry).  None: reduceat (groups of three or more, or
        # a pattern of more than PAIRS_MAX_ENTRIES: its three index arrays would add ≈ 20 MB at N = 10⁴)
        self._pairs = None
        if self.duplicates and r.size <= PAIRS_MAX_ENTRIES:
            sizes = np.diff(np.append(self._starts, r.size))
            if int(sizes.max()) <= 2:
                two = np.flatnonzero(sizes == 2)
                self._pairs = (self.order[self._starts], two, self.order[self._starts[two] + 1])
        idx = np.int32 if max(self.shape + (r.size,)) < 2 ** 31 - 1 else np.int64
        self.row, self.col = (r[first], c[first]) if self.duplicates else (r, c)
        self.indices = self.row.astype(idx)
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(self.col, minlength=self.shape[1]))]).astype(idx)
        for a in ((self.order, self.row, self.col, self.indices, self.indptr) + (() if self._starts is None else (self._starts,))
                  + (() if self._pairs is None else self._pairs)):
            a.flags.writeable = False

    @property
    def starts(self) -> np.ndarray:
        """The first entry of each distinct (row, column) in CSC order (read-only): kept where the
        pattern has duplicates (what :meth:`values` sums), else every entry, built at a first use."""
        if self._starts is None:
            a = np.arange(self.size)
            a.flags.writeable = False
            self._starts = a
        return self._starts

    def values(self, vals: np.ndarray) -> np.ndarray:
        """The CSC data for the COO values ``vals`` (in the pattern's order)."""
        vals = np.asarray(vals, dtype=float).reshape(-1)
        if vals.size != self.size:
            raise ValueError(f"{vals.size} values for a pattern of {self.size} entries")
        if self._pairs is not None:  # (every group of one or two entries: the same floats as reduceat)
            first, two, second = self._pairs
            v = vals[first]
            v[two] += vals[second]
            return v
        v = vals[self.order]
        return np.add.reduceat(v, self._starts) if self.duplicates and v.size else v

    def csc(self, vals: np.ndarray) -> sp.csc_matrix:
        return self.matrix(self.values(vals))

    def matrix(self, data: np.ndarray) -> sp.csc_matrix:
        """The CSC matrix of this pattern with ``data`` in CSC order (shared index arrays)."""
        template = self.__dict__.get("_template")
        if template is None:  # built once, by scipy's checked constructor
            template = sp.csc_matrix((np.zeros(self.indices.size), self.indices, self.indptr),
                                     shape=self.shape, copy=False)
            template.has_sorted_indices = True
            template.has_canonical_format = True
            self._template = template
        data = np.asarray(data, dtype=float)
        if data.shape != (self.indices.size,):
            raise ValueError(f"{data.shape} data for a pattern of {self.indices.size} entries")
        # a shallow clone of the checked template with its own data (≈ 1 µs against ≈ 30 µs for
        # scipy's constructor, ≈ 20 matrices a solve): the index arrays are shared, as before
        M = object.__new__(type(template))
        M.__dict__.update(template.__dict__)
        M.data = data
        return M

    def holds(self, M) -> bool:  # type: ignore[no-untyped-def]
        """Is M a CSC matrix of exactly this pattern (its data then in this pattern's order)?"""
        t = self.__dict__.get("_template")
        if t is not None and type(M) is sp.csc_matrix and M.indices is t.indices and M.indptr is t.indptr:
            return True  # (a matrix of this pattern's own: its index arrays; isinstance and the shape cost ≈ 10 µs)
        return (isinstance(M, sp.csc_matrix) and M.shape == self.shape
                and (M.indices is self.indices or (M.indices.size == self.indices.size
                                                   and np.array_equal(M.indices, self.indices)
                                                   and np.array_equal(M.indptr, self.indptr))))


#: The KKT patterns of :class:`QuasiDefiniteKKT` kept in a process (:func:`kkt_structure`): up to this
#: many, each of at most KKT_STRUCTURE_MAX_SIZE rows (above that a stage's pattern is built for it alone:
#: a swing from N ≈ 500 on, the large-N solves keep their memory and their code path to themselves;
#: the cycles' stages, N ≤ 400, are within it).
KKT_STRUCTURE_CACHE = 8
KKT_STRUCTURE_MAX_SIZE = 12000
_kkt_structures: dict[bytes, _KKTStructure] = {}
#: The last look-ups of :func:`kkt_structure` whose index arrays were all read-only, by those arrays'
#: identities: (the arrays themselves — held, so that no other array takes their ids —, the bytes key,
#: the structure).  A stage's SQP asks with its structure's shared read-only arrays (the CSC patterns
#: of :func:`banded_sqp.sqp_patterns`, the equalities of its store) at every solve: found by identity,
#: without joining ≈ 30 000 indices into a key (≈ 0.1 ms a solve at N = 100).  At most
#: KKT_STRUCTURE_CACHE entries; an entry whose structure has left ``_kkt_structures`` is not used.
_kkt_by_identity: dict[tuple, tuple] = {}


def identity_fetch(memo: dict, ident: tuple, arrays: tuple, cache: dict):  # type: ignore[no-untyped-def]
    """The value ``memo`` holds for ``ident`` (a look-up key built from ``arrays``' identities) where
    its entry holds these very arrays and its value is still ``cache``'s under its key (then made
    ``cache``'s most recently used); else None.  Under the caller's lock.  ``memo``'s entries:
    (the arrays — held, so that no other array takes their ids —, ``cache``'s key, the value)."""
    entry = memo.get(ident)
    if entry is None or len(entry[0]) != len(arrays) or not all(a is b for a, b in zip(entry[0], arrays)) \
            or cache.get(entry[1]) is not entry[2]:
        return None
    cache[entry[1]] = cache.pop(entry[1])  # (most recently used last)
    return entry[2]


def identity_keep(memo: dict, ident: tuple, arrays: tuple, key, value, capacity: int) -> None:  # type: ignore[no-untyped-def]
    """Record in ``memo`` that ``arrays`` (identified by ``ident``) found ``value`` under ``cache``'s
    ``key`` (:func:`identity_fetch`), the oldest entries dropped to keep at most ``capacity``.  Under
    the caller's lock."""
    memo.pop(ident, None)
    while len(memo) >= capacity:
        memo.pop(next(iter(memo)))
    memo[ident] = (arrays, key, value)
#: counters of :func:`kkt_structure` (built, reused) and of the QDLDL solvers (AMD + symbolic analysis
#: done, reused from a released one), for the benchmarks and tests
KKT_STRUCTURE_STATS = {"built": 0, "reused": 0, "solvers_built": 0, "solvers_reused": 0}
#: held for every look-up, insertion and eviction of ``_kkt_structures``, every access to a
#: structure's ``spare`` list and every update of KKT_STRUCTURE_STATS (threads of one process may
#: solve stages at once: the progress heartbeat, a caller's thread pool)
_structures_lock = threading.Lock()


class _KKTStructure:
    """What a :class:`QuasiDefiniteKKT` pattern is, independent of the values: the CSC pattern of
    the upper triangle, each block's entries' positions in its data, G's entries grouped by row,
    and the QDLDL solvers released by the objects that used this pattern (:meth:`QuasiDefiniteKKT.release`:
    each holds this pattern's AMD ordering and symbolic analysis, so the next object's first
    factorisation is a numeric refactorisation, to the bit the one a new solver makes — tested).
    Its arrays and its pattern's are read-only once built (flagged so); the one mutable part,
    ``spare``, is read and written only under ``_structures_lock`` (:meth:`take_spare`,
    :meth:`give_spare`)."""

    def __init__(self, p_rows, p_cols, A, g_indptr, g_indices, m_g: int, bound_cols) -> None:  # type: ignore[no-untyped-def]
        nz = A.shape[1]
        self.nz, self.m_eq, self.m_g = nz, A.shape[0], int(m_g)
        self.bound_cols = np.array(bound_cols, dtype=np.int64)
        self.n_b = self.bound_cols.size
        self.size = nz + self.m_eq + self.m_g + self.n_b
        self.g_indptr, self.g_indices = np.array(g_indptr), np.array(g_indices)
        self.bound_pos = np.full(nz, -1, dtype=np.int64)
        self.bound_pos[self.bound_cols] = np.arange(self.n_b)
        p_rows, p_cols = np.asarray(p_rows, np.int64), np.asarray(p_cols, np.int64)
        p_up = p_rows <= p_cols
        a_cols = np.repeat(np.arange(nz, dtype=np.int64), np.diff(A.indptr))  # A's CSC entries' columns
        a_rows = np.asarray(A.indices, np.int64)
        g_cols = np.repeat(np.arange(nz, dtype=np.int64), np.diff(self.g_indptr))  # G's column of each entry
        g_rows = np.asarray(self.g_indices, np.int64)
        self.g_row = g_rows
        o_eq, o_g, o_b = nz, nz + self.m_eq, nz + self.m_eq + self.m_g
        rows = [p_rows[p_up], a_cols, g_cols, self.bound_cols, np.arange(nz, self.size)]
        cols = [p_cols[p_up], o_eq + a_rows, o_g + g_rows, o_b + np.arange(self.n_b), np.arange(nz, self.size)]
        self.pattern = CSCPattern(np.concatenate(rows), np.concatenate(cols), (self.size, self.size))
        if self.pattern.duplicates:
            raise ValueError("P's or G's pattern lists an entry twice")
        # each block's entries' positions in the CSC data (the pattern's order inverted): a
        # factorisation scatters the new values into one matrix, kept, instead of re-assembling it
        where = np.empty(self.pattern.size, np.int64)
        where[self.pattern.order] = np.arange(self.pattern.size)
        sizes = np.cumsum([0] + [r.size for r in rows])
        self.at_p, self.at_a, self.at_g, self.at_b, self.at_diag = (where[a:b] for a, b in itertools.pairwise(sizes))
        # P's upper entries as indices; G's entries grouped by row (an active set's change
        # rewrites only its rows' entries: see :meth:`QuasiDefiniteKKT.factor`)
        self.p_up_idx = np.flatnonzero(p_up)
        self.g_by_row = np.argsort(g_rows, kind="stable")
        self.g_row_ptr = np.concatenate([[0], np.cumsum(np.bincount(g_rows, minlength=self.m_g))])
        for a in (self.bound_cols, self.g_indptr, self.g_indices, self.bound_pos, self.g_row, self.at_p, self.at_a,
                  self.at_g, self.at_b, self.at_diag, self.p_up_idx, self.g_by_row, self.g_row_ptr):
            a.flags.writeable = False
        self.spare: list = []  # released QDLDL solvers of this pattern (their AMD and symbolic analysis)

    def take_spare(self):  # type: ignore[no-untyped-def]
        """A released solver of this pattern (counted), or None: atomically (two objects of this
        pattern factorising at once in two threads never get the same one)."""
        with _structures_lock:
            if not self.spare:
                return None
            KKT_STRUCTURE_STATS["solvers_reused"] += 1
            return self.spare.pop()

    def give_spare(self, solver, keep: int = 2) -> None:  # type: ignore[no-untyped-def]
        """Keep ``solver`` for the next object of this pattern (at most ``keep`` of them)."""
        with _structures_lock:
            if len(self.spare) < keep:
                self.spare.append(solver)


def kkt_structure(p_rows, p_cols, A, g_indptr, g_indices, m_g: int, bound_cols) -> _KKTStructure:  # type: ignore[no-untyped-def]
    """The :class:`_KKTStructure` of these patterns: the one kept in this process for equal index
    arrays (compared in full: the key is their bytes), else built (and kept while at most
    KKT_STRUCTURE_MAX_SIZE rows, the last KKT_STRUCTURE_CACHE of them).  A stage's SQP builds its
    pattern at its first subproblem; a stage of the same structure in the same process (the same N,
    joints, equalities' and rows' patterns: the plan's mirrored swings, a stage solved again from
    another start, the drive model's continuation) finds it here."""
    size = A.shape[1] + A.shape[0] + int(m_g) + len(bound_cols)
    if size > KKT_STRUCTURE_MAX_SIZE:
        built = _KKTStructure(p_rows, p_cols, A, g_indptr, g_indices, m_g, bound_cols)
        with _structures_lock:
            KKT_STRUCTURE_STATS["built"] += 1
        return built
    given = (p_rows, p_cols, A.indptr, A.indices, g_indptr, g_indices, bound_cols)
    frozen = all(isinstance(a, np.ndarray) and not a.flags.writeable for a in given)
    ident = (tuple(A.shape), int(m_g)) + tuple(id(a) for a in given) if frozen else None
    if frozen:  # (read-only arrays asked for again: the structure found by their identities)
        with _structures_lock:
            found = identity_fetch(_kkt_by_identity, ident, given, _kkt_structures)
            if found is not None:
                KKT_STRUCTURE_STATS["reused"] += 1
                return found
    arrays = [np.asarray(a, np.int64) for a in (p_rows, p_cols, A.indptr, A.indices, g_indptr, g_indices, bound_cols)]
    key = b"".join([np.array([A.shape[0], A.shape[1], int(m_g)] + [a.size for a in arrays], np.int64).tobytes()]
                   + [a.tobytes() for a in arrays])
    with _structures_lock:  # (a build is done under it too: two threads never build one pattern twice)
        hit = _kkt_structures.pop(key, None)
        if hit is None:
            hit = _KKTStructure(p_rows, p_cols, A, g_indptr, g_indices, m_g, bound_cols)
            KKT_STRUCTURE_STATS["built"] += 1
            while len(_kkt_structures) >= KKT_STRUCTURE_CACHE:
                _kkt_structures.pop(next(iter(_kkt_structures)))
        else:
            KKT_STRUCTURE_STATS["reused"] += 1
        _kkt_structures[key] = hit  # (most recently used last)
        if frozen:
            identity_keep(_kkt_by_identity, ident, given, key, hit, KKT_STRUCTURE_CACHE)
    return hit


class QuasiDefiniteKKT:
    """Every active set's KKT matrix of one QP pattern in ONE fixed sparsity pattern, factorised
    by QDLDL (LDLᵀ without pivoting, its AMD ordering and symbolic analysis done once: later
    factorisations are numeric only, :meth:`factor`).

    Unknowns [d (nz); λ_eq (m_eq); λ_G (m_G); λ_x (n_b)] for the QP min ½dᵀPd + qᵀd,
    A d = b, rows G d and the bounds of the columns ``bound_cols``.  Every row of G and every
    bound has its place in the matrix: an active row holds its coupling (G_r, or the unit row)
    and −δ on the diagonal, an inactive one zeros there (explicit zeros: the pattern stays) and
    −1 on the diagonal, so that its multiplier solves to 0 and it decouples.  The equalities
    carry −δ too.  With δ > 0 the matrix [P Eᵀ; E −δI] is quasi-definite where P is positive
    definite, whose LDLᵀ exists in any symmetric order (Vanderbei 1995); where P is so only on
    the null space the pivots are still checked by the caller: every solve is refined against
    the unregularised system (:meth:`banded_sqp.BandedSQP._refine`) and trusted only at its
    round-off, else factorised by SuperLU (:func:`sparse_lu`).

    ``p_rows, p_cols`` (the CSC coordinates of P's pattern, its data in that order), ``A``
    (CSC), ``g_indptr, g_indices`` (G's CSC pattern).  Measured on the swing at N = 100
    (1618 × 1618 KKT): SuperLU (COLAMD) 2.3 ms a factorisation, QDLDL's numeric refactorisation
    of this pattern (2500 × 2500) ≈ 0.2 ms; at N = 1000 28 ms against ≈ 2 ms.

    The pattern's part (:class:`_KKTStructure`) is shared by the objects of equal patterns in a
    process (:func:`kkt_structure`), and so is, once an object releases it (:meth:`release`), its
    QDLDL solver: the AMD ordering and symbolic analysis (at N = 100 a new solver's first
    factorisation takes ≈ 2.5 ms, a refactorisation ≈ 0.2 ms) are done once a pattern, not once
    a solve."""

    def __init__(self, p_rows, p_cols, A, g_indptr, g_indices, m_g: int, bound_cols, delta: float) -> None:  # type: ignore[no-untyped-def]
        if A.format != "csc":
            A = A.tocsc()
        st = self.structure = kkt_structure(p_rows, p_cols, A, g_indptr, g_indices, m_g, bound_cols)
        self.nz, self.m_eq, self.m_g, self.n_b, self.size = st.nz, st.m_eq, st.m_g, st.n_b, st.size
        self.bound_cols, self.bound_pos = st.bound_cols, st.bound_pos
        self.g_indptr, self.g_indices = g_indptr, g_indices
        self.pattern = st.pattern
        self.delta = float(delta)
        data = np.zeros(st.pattern.size)
        data[st.at_a] = A.data  # (A's CSC order: at_a's)
        self._K = st.pattern.matrix(data)
        self._diag = np.full(self.size - self.nz, -self.delta)
        self._solver = None
        self.factorisations = 0
        self._last: tuple | None = None  # (P's data, G's data, G's active mask) of the matrix held

    def matches(self, g_indptr, g_indices) -> bool:  # type: ignore[no-untyped-def]
        seen = self.__dict__.get("_matched")  # (the arrays last found equal: G's shared pattern, every subproblem)
        if seen is not None and g_indptr is seen[0] and g_indices is seen[1]:
            return True
        ok = (g_indptr is self.g_indptr and g_indices is self.g_indices) or (
            g_indptr.size == self.g_indptr.size and g_indices.size == self.g_indices.size
            and np.array_equal(g_indptr, self.g_indptr) and np.array_equal(g_indices, self.g_indices))
        if ok:
            self._matched = (g_indptr, g_indices)
        return ok

    def factor(self, p_data, g_data, active_g, active_b) -> bool:  # type: ignore[no-untyped-def]
        """Factorise for P's data, G's data (CSC orders) and the active rows (bool masks: G's
        rows, the bound columns' positions); False when QDLDL refused (the caller falls back).
        The matrix is kept between calls: P's and G's data are written again only when they are
        other arrays than the last call's (an array passed again is taken as unchanged: the SQP
        builds new ones a subproblem), and for the same G only the rows whose activity changed
        (a repair changes a few; measured at N = 10⁴ the full rewrite was ≈ 33 ms a factorisation
        in numpy's scatter against ≈ 41 ms of QDLDL's own)."""
        import qdldl

        st = self.structure
        K, data, o_b = self._K, self._K.data, self.m_eq + self.m_g
        last = self._last
        if last is None or last[0] is not p_data:
            data[st.at_p] = p_data[st.p_up_idx]
        if last is None or last[1] is not g_data:
            data[st.at_g] = np.where(active_g[st.g_row], g_data, 0.0)
        else:  # the same G (a repair of the same subproblem): only the rows whose activity changed
            rows = np.flatnonzero(active_g != last[2])
            if rows.size:
                lens = st.g_row_ptr[rows + 1] - st.g_row_ptr[rows]
                at = np.repeat(st.g_row_ptr[rows] - np.cumsum(lens) + lens, lens) + np.arange(int(lens.sum()))
                ent = st.g_by_row[at]
                data[st.at_g[ent]] = np.where(active_g[st.g_row[ent]], g_data[ent], 0.0)
        self._last = (p_data, g_data, active_g.copy())
        data[st.at_b] = active_b
        diag = self._diag
        diag[self.m_eq:o_b] = np.where(active_g, -self.delta, -1.0)
        diag[o_b:] = np.where(active_b, -self.delta, -1.0)
        data[st.at_diag] = diag
        try:
            if self._solver is None:  # a released solver of this pattern: numeric only
                self._solver = st.take_spare()
            if self._solver is None:
                self._solver = qdldl.Solver(K, upper=True)
                with _structures_lock:
                    KKT_STRUCTURE_STATS["solvers_built"] += 1
            else:
                self._solver.update(K, upper=True)
        except (ValueError, RuntimeError):
            self._solver = None
            self._last = None
            return False
        self.factorisations += 1
        return True

    def solve(self, rhs):  # type: ignore[no-untyped-def]
        return self._solver.solve(rhs)

    def release(self) -> None:
        """Hand this object's QDLDL solver to its pattern (:class:`_KKTStructure`) for the next
        object of that pattern; this one factorises afresh if used again."""
        if self._solver is not None and self.size <= KKT_STRUCTURE_MAX_SIZE:
            self.structure.give_spare(self._solver)
        self._solver = None
        self._last = None
