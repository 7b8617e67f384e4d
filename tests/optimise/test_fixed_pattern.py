"""The banded SQP's fixed-pattern assembly (CSCPattern, BandedSQP.kkt_matrix) against the
straightforward scipy assembly (``sp.csc_matrix((vals, (rows, cols)))``): equal matrices."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from optimiser_swing import swing_problem

from kamambare.mechanics.loads import SwingLoad
from kamambare.optimise.banded import build_banded_stage
from kamambare.optimise.banded_sqp import BandedSQP, CSCPattern


def _same(A, B, rtol: float = 0.0) -> bool:  # type: ignore[no-untyped-def]
    """Equal shape, pattern (explicit zeros included) and values (to ``rtol`` of the largest)."""
    A, B = sp.csc_matrix(A), sp.csc_matrix(B)
    A.sort_indices()
    B.sort_indices()
    if A.shape != B.shape or not (np.array_equal(A.indptr, B.indptr) and np.array_equal(A.indices, B.indices)):
        return False
    scale = max(float(np.abs(A.data).max()) if A.nnz else 0.0, 1.0)
    return bool(np.abs(A.data - B.data).max() <= rtol * scale) if A.nnz else True


def test_csc_pattern_equals_scipy_assembly_and_a_wrong_pattern_differs() -> None:
    rng = np.random.default_rng(3)
    shape = (40, 30)
    rows = rng.integers(0, shape[0], 500)  # many duplicates (summed) ...
    cols = rng.integers(0, shape[1], 500)
    vals = rng.standard_normal(500)
    vals[::7] = 0.0  # ... and explicit zeros (kept: the pattern stays fixed)
    pat = CSCPattern(rows, cols, shape)
    ref = sp.csc_matrix((vals, (rows, cols)), shape=shape)
    M = pat.csc(vals)
    assert pat.duplicates and _same(M, ref, rtol=1e-15)
    assert pat.holds(M) and not pat.holds(M.tocsr())
    # the same values on a pattern with two entries' rows swapped: a different matrix
    k = int(np.flatnonzero(rows != rows[0])[0])
    wrong = rows.copy()
    wrong[[0, k]] = wrong[[k, 0]]
    assert not _same(CSCPattern(wrong, cols, shape).csc(vals), ref, rtol=1e-12)
    with pytest.raises(ValueError):
        pat.csc(vals[:-1])
    with pytest.raises(ValueError):
        CSCPattern(rows, cols, (shape[0] - 1, shape[1]))


def test_csc_pattern_pairs_sum_as_reduceat_to_the_bit() -> None:
    """CSCPattern.values where no entry is listed more than twice (the SQP's P ∪ AᵀA and G): the pairs
    summed by one gather and one add, the floats of ``np.add.reduceat`` over the CSC-ordered values
    (what it used, and still uses where an entry is listed three times or more) — signed zeros and
    magnitudes 1e-300 … 1e300 included.  Fails for a pair's second entry taken from the wrong place or
    not added."""
    rng = np.random.default_rng(11)
    shape = (60, 50)
    base_r, base_c = rng.integers(0, shape[0], 900), rng.integers(0, shape[1], 900)
    key = np.unique(base_c * shape[0] + base_r)  # distinct entries, some listed twice below
    rows, cols = key % shape[0], key // shape[0]
    twice = rng.random(key.size) < 0.4
    rows, cols = np.concatenate([rows, rows[twice]]), np.concatenate([cols, cols[twice]])
    perm = rng.permutation(rows.size)  # (the pairs' entries anywhere in the COO order)
    rows, cols = rows[perm], cols[perm]
    pat = CSCPattern(rows, cols, shape)
    assert pat.duplicates and pat._pairs is not None
    for trial in range(20):
        vals = rng.standard_normal(rows.size) * 10.0 ** rng.integers(-300, 300, rows.size)
        vals[rng.random(rows.size) < 0.1] = -0.0
        vals[rng.random(rows.size) < 0.1] = 0.0
        ref = np.add.reduceat(vals[pat.order], pat.starts)
        got = pat.values(vals)
        assert got.tobytes() == ref.tobytes()  # (bit for bit: the signs of zeros too)
    # a pattern above PAIRS_MAX_ENTRIES: reduceat, as before (its index arrays not kept)
    from kamambare.optimise import sparse_lu

    big = sparse_lu.PAIRS_MAX_ENTRIES
    try:
        sparse_lu.PAIRS_MAX_ENTRIES = rows.size - 1
        large = CSCPattern(rows, cols, shape)
    finally:
        sparse_lu.PAIRS_MAX_ENTRIES = big
    assert large._pairs is None and large.values(vals).tobytes() == pat.values(vals).tobytes()
    # three listings of one entry: reduceat, as before
    tri = CSCPattern(np.array([0, 0, 0, 1]), np.array([0, 0, 0, 0]), (2, 1))
    assert tri._pairs is None
    v = np.array([1e16, 1.0, -1e16, 2.0])
    assert tri.values(v).tobytes() == np.add.reduceat(v[tri.order], tri.starts).tobytes()


def test_csc_pattern_matrices_are_independent_clones_that_behave_as_scipy_built_ones() -> None:
    """CSCPattern.matrix clones one checked template (scipy's constructor is not called per
    matrix): each matrix must own its data (two from one pattern differ; changing one leaves the
    other), share the index arrays, and act as sp.csc_matrix does (products, transpose, sums,
    conversion).  Fails if the clone shares the template's data or one matrix object is reused."""
    rng = np.random.default_rng(5)
    shape = (25, 20)
    rows, cols = rng.integers(0, shape[0], 120), rng.integers(0, shape[1], 120)
    pat = CSCPattern(rows, cols, shape)
    v1, v2 = rng.standard_normal(120), rng.standard_normal(120)
    M1, M2 = pat.csc(v1), pat.csc(v2)
    R1, R2 = (sp.csc_matrix((v, (rows, cols)), shape=shape) for v in (v1, v2))
    assert M1 is not M2 and M1.data is not M2.data and M1.indices is M2.indices
    x, y = rng.standard_normal(shape[1]), rng.standard_normal(shape[0])
    for M, R in ((M1, R1), (M2, R2)):
        assert type(M) is sp.csc_matrix and M.shape == shape and M.has_sorted_indices
        np.testing.assert_allclose(M @ x, R @ x, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(M.T @ y, R.T @ y, rtol=1e-14, atol=1e-14)
        assert _same(M.tocsr(), R, rtol=1e-15) and _same(M + M, 2 * R, rtol=1e-15)
    M1.data[:] = 0.0
    assert _same(M2, R2, rtol=1e-15) and pat.csc(v1).data.any()
    with pytest.raises(ValueError):
        pat.matrix(np.zeros(pat.indices.size + 1))


@pytest.mark.parametrize("cap", [None, 4.0])
def test_sqp_matrices_equal_the_straightforward_assembly(cap) -> None:  # type: ignore[no-untyped-def]
    """P, G (the cap's rows: duplicates summed), P + ρ AᵀA, P's band and the KKT matrices of the
    swing's first subproblem, on its own active set and on random ones."""
    p, load = swing_problem(J_m=5e-6, N=40, cap=cap), SwingLoad(2)
    st = build_banded_stage(p)
    W0 = np.column_stack([s.w for s in st.solve_all(np.zeros((p.N, 3)))])
    th, dth, _ = st.trajectory(W0)
    sqp = BandedSQP(p, load, st)
    s = sqp.evaluate(W0, th[1:], dth[1:], derivatives=True)
    Jl = sqp.local_jacobian(s)
    Bl = 2.0 * (Jl.transpose(0, 2, 1) @ Jl) + sqp.curvature(s, 2.0 * s.i)
    P, q, beq, G, *_ = sqp.qp_data(s, Jl, Bl)
    assert _same(P, sp.csc_matrix((Bl.reshape(-1), (sqp.B_rows, sqp.B_cols)), shape=P.shape))
    g_vals = [Jl.reshape(-1), sqp.Ra * Jl.reshape(-1), np.full(sqp.n * sqp.N, sqp.Kb_r)]
    if cap is not None:
        g_vals.append((sqp.patterns[:, None, :, None] * Jl[None]).reshape(-1))
    assert _same(G, sp.csc_matrix((np.concatenate(g_vals), sqp.G_index), shape=sqp.G_shape), rtol=1e-15)
    Ji = sp.csc_matrix((Jl.reshape(-1), (sqp.J_rows, sqp.J_cols)), shape=(sqp.n * sqp.N, sqp.nz))
    assert np.allclose(q, 2.0 * (Ji.T @ s.i.T.reshape(-1)), rtol=0, atol=1e-15 * np.abs(q).max())
    # P + ρ AᵀA and P's lower band: the fixed-pattern path and the generic one (a COO P)
    rho = 3.7
    fast = sqp.augmented((P, q, beq, G), rho)[0]
    slow = sqp.augmented((P.tocoo(), q, beq, G), rho)[0]
    assert sqp.B_pattern.holds(P) and _same(fast, slow, rtol=1e-15)
    assert np.array_equal(sqp._lower_band(P), sqp._lower_band(P.tocoo()))
    # the KKT matrices
    Gr = G.tocsr()
    rng = np.random.default_rng(5)
    cases = [(np.zeros(0, int), np.zeros(0, int)),
             (np.flatnonzero(rng.random(G.shape[0]) < 0.1), np.flatnonzero(rng.random(sqp.nz) < 0.05)),
             (np.flatnonzero(rng.random(G.shape[0]) < 0.3), np.zeros(0, int))]
    for ig, ix in cases:
        K = sqp.kkt_matrix(P, Gr, ig, ix)
        assert _same(K, sqp.kkt_matrix_coo(P, Gr, ig, ix)), (ig.size, ix.size)
    # a wrong active row (one G row swapped for another) is a different matrix
    ig, ix = cases[1]
    other = np.setdiff1d(np.arange(G.shape[0]), ig)[0]
    assert not _same(sqp.kkt_matrix(P, Gr, ig, ix), sqp.kkt_matrix_coo(P, Gr, np.sort(np.r_[ig[1:], other]), ix))


def _block_diag_permuted(As, N: int):  # type: ignore[no-untyped-def]
    """The stage's equalities as BandedSQP assembled them before stage_equalities: scipy's
    block_diag, its columns permuted to the sample-major order (the reference)."""
    from kamambare.optimise.banded_sqp import sample_major_columns

    n = len(As)
    j = np.arange(N)
    col = sample_major_columns(N, n)
    old = np.arange(n)[None, :, None] * 3 * N + 3 * j[:, None, None] + np.arange(3)[None, None, :]
    perm = np.empty(3 * n * N, int)
    perm[col.reshape(-1)] = old.reshape(-1)
    return sp.block_diag(As, format="csc")[:, perm].tocsc()


@pytest.mark.parametrize("N", [7, 40])
def test_stage_equalities_equal_scipys_permuted_block_diag_and_a_wrong_order_differs(N) -> None:  # type: ignore[no-untyped-def]
    """stage_equalities (one gather) gives the permuted block_diag's CSC arrays exactly (indptr,
    indices, data) on the swing's three joints (a via-point on q2: the joints' A differ in rows);
    the joints in another order give another matrix, and a joint's A with unsorted indices takes
    scipy's assembly (the same matrix)."""
    from kamambare.optimise.banded_sqp import sample_major_columns, stage_equalities

    cols = sample_major_columns(N, 3)  # (the column map, element by element)
    assert cols.shape == (N, 3, 3) and all(cols[jj, b, k] == 9 * jj + 3 * b + k
                                           for jj in range(N) for b in range(3) for k in range(3))
    st = build_banded_stage(swing_problem(J_m=5e-6, N=N))
    As = [qp.A for qp in st.qps]
    ref = _block_diag_permuted(As, N)
    M = stage_equalities(As, N)
    assert M.shape == ref.shape and M.has_sorted_indices
    for a in ("indptr", "indices", "data"):
        assert np.array_equal(getattr(M, a), getattr(ref, a)), a
    swapped = stage_equalities([As[1], As[0], As[2]], N)
    assert swapped.shape == ref.shape and not _same(swapped, ref)
    A0 = As[0].copy()
    for c in range(A0.shape[1]):  # each column's entries reversed: not canonical
        s, e = A0.indptr[c], A0.indptr[c + 1]
        A0.indices[s:e], A0.data[s:e] = A0.indices[s:e][::-1].copy(), A0.data[s:e][::-1].copy()
    A0.has_sorted_indices = False
    assert _same(stage_equalities([A0, As[1], As[2]], N), ref)


def test_sqp_patterns_are_shared_by_stages_of_one_structure_and_equal_a_fresh_build(monkeypatch) -> None:
    """Two BandedSQPs of stages of one structure (the same N, joints, AᵀA pattern; other targets
    and motor) share one _SQPPatterns object; its arrays equal a build with the cache emptied, and
    its index maps are read-only; a stage with a cap or another N gets its own."""
    from kamambare.optimise import banded_sqp
    from kamambare.robot.params import MotorParams

    load = SwingLoad(2)
    p1 = swing_problem(J_m=5e-6, N=30)
    p2 = swing_problem(J_m=1e-3, N=30, name="II (l=4)")
    assert p2.motor != MotorParams(J_m=5e-6)
    s1 = BandedSQP(p1, load, build_banded_stage(p1))
    s2 = BandedSQP(p2, load, build_banded_stage(p2))
    assert s1.B_pattern is s2.B_pattern and s1.G_pattern is s2.G_pattern and s1.col is s2.col
    assert not s1.col.flags.writeable and not s1.J_rows.flags.writeable
    monkeypatch.setattr(banded_sqp, "_sqp_patterns", {})
    s3 = BandedSQP(p1, load, build_banded_stage(p1))
    assert s3.B_pattern is not s1.B_pattern
    for a in ("col", "row", "J_rows", "J_cols", "B_rows", "B_cols", "_B_low", "_B_band_flat", "_bound_cols", "patterns"):
        assert np.array_equal(getattr(s3, a), getattr(s1, a)), a
    for name in ("J_pattern", "B_pattern", "aug_pattern", "G_pattern"):
        a, b = getattr(s1, name), getattr(s3, name)
        for f in ("order", "starts", "row", "col", "indices", "indptr"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), (name, f)
    assert all(np.array_equal(x, y) for x, y in zip(s1.G_index, s3.G_index))
    capped = swing_problem(J_m=5e-6, N=30, cap=4.0)
    other_n = swing_problem(J_m=5e-6, N=32)
    for p in (capped, other_n):
        assert BandedSQP(p, load, build_banded_stage(p)).G_pattern is not s3.G_pattern


def test_a_released_qdldl_solver_refactorises_to_the_bit_of_a_new_one(monkeypatch) -> None:
    """QuasiDefiniteKKT objects of one pattern share its structure (kkt_structure), and the second
    takes the first's released QDLDL solver (its AMD ordering and symbolic analysis) for a numeric
    refactorisation: for other values (another δ, P, G and active set) its matrix and its solves
    equal, to the bit, those of an object built with the cache emptied (a new solver); the solver
    reused without its update would solve the first object's system (the check fails then)."""
    from optimiser_swing import first_subproblem

    from kamambare.optimise import sparse_lu
    from kamambare.optimise.sparse_lu import KKT_STRUCTURE_STATS, QuasiDefiniteKKT

    sqp, data, _ = first_subproblem(N=40)
    P, G = data[0], data[3]

    def make(delta):  # type: ignore[no-untyped-def]
        return QuasiDefiniteKKT(sqp.B_pattern.row, sqp.B_pattern.col, sqp.Aeq, G.indptr.copy(), G.indices.copy(),
                                G.shape[0], sqp._bound_cols, delta)

    rng = np.random.default_rng(11)
    m_g, n_b = G.shape[0], sqp._bound_cols.size
    a = make(1e-9)
    ag, ab = np.zeros(m_g, bool), np.zeros(n_b, bool)
    ab[rng.choice(n_b, 6, replace=False)] = True
    assert a.factor(P.data, G.data, ag, ab)
    a.release()
    assert a._solver is None and len(a.structure.spare) == 1
    before = dict(KKT_STRUCTURE_STATS)
    b = make(2e-9)
    assert b.structure is a.structure and KKT_STRUCTURE_STATS["reused"] == before["reused"] + 1
    ag2, ab2 = ag.copy(), np.zeros(n_b, bool)
    ag2[rng.choice(m_g, 4, replace=False)] = True
    ab2[rng.choice(n_b, 5, replace=False)] = True
    p2, g2 = 1.3 * P.data, 0.7 * G.data
    assert b.factor(p2, g2, ag2, ab2) and KKT_STRUCTURE_STATS["solvers_reused"] == before["solvers_reused"] + 1
    monkeypatch.setattr(sparse_lu, "_kkt_structures", {})
    c = make(2e-9)
    assert c.structure is not a.structure
    assert c.factor(p2, g2, ag2, ab2) and KKT_STRUCTURE_STATS["solvers_built"] == before["solvers_built"] + 1
    assert np.array_equal(b._K.data, c._K.data)
    rhs = rng.standard_normal(b.size)
    assert np.array_equal(b.solve(rhs), c.solve(rhs))
    # the reused solver without its numeric refactorisation: the first object's factors, visibly off
    stale = make(1e-9)
    assert stale.factor(P.data, G.data, ag, ab)
    assert not np.allclose(stale.solve(rhs), c.solve(rhs), rtol=1e-6)


def test_the_swing_with_the_shared_patterns_is_the_swing_built_afresh(monkeypatch) -> None:
    """The swing's SQP (N = 100, J_m = 5e-6) solved twice in a row (the second on the first's
    patterns and QDLDL solver) and with every cache emptied: the same controls W to the bit, the
    same iterations and counters; the second solve reused the patterns and the solver."""
    from kamambare.optimise import banded_sqp, sparse_lu
    from kamambare.optimise.banded_sqp import SQP_PATTERNS_STATS, solve_coupled_banded
    from kamambare.optimise.sparse_lu import KKT_STRUCTURE_STATS

    p, load = swing_problem(J_m=5e-6, N=100), SwingLoad(2)
    solve_coupled_banded(p, load)
    before = (dict(SQP_PATTERNS_STATS), dict(KKT_STRUCTURE_STATS))
    warm = solve_coupled_banded(p, load)
    assert SQP_PATTERNS_STATS["reused"] == before[0]["reused"] + 1
    assert KKT_STRUCTURE_STATS["solvers_reused"] == before[1]["solvers_reused"] + 1
    assert KKT_STRUCTURE_STATS["solvers_built"] == before[1]["solvers_built"]
    monkeypatch.setattr(banded_sqp, "_sqp_patterns", {})
    monkeypatch.setattr(sparse_lu, "_kkt_structures", {})
    cold = solve_coupled_banded(p, load)
    assert warm.converged and cold.converged
    assert np.array_equal(warm.w, cold.w) and warm.energy.joule_J == cold.energy.joule_J
    assert warm.fixed_point_info["sqp_stats"] == cold.fixed_point_info["sqp_stats"]


def test_reduced_pd_takes_the_rungs_cholesky_banded_takes(monkeypatch) -> None:
    """BandedSQP.reduced_pd (LAPACK's dpbtrf in place on a buffer) against the ladder by scipy's
    cholesky_banded on ab_P + f ρ₀ ab_AᵀA (its form before): the same answer and rung for the
    swing's first P (not positive definite on the null space: every rung fails), for P + c I
    (definite: a low rung) and for the later Hessians' rung walk (from the last rung found)."""
    from optimiser_swing import first_subproblem
    from scipy.linalg import cholesky_banded

    from kamambare.optimise import banded_sqp

    def reference(sqp, P, last):  # type: ignore[no-untyped-def]
        rho0 = (float(np.abs(P.diagonal()).max()) or 1.0) / (float(np.abs(sqp.AtA.diagonal()).max()) or 1.0)
        ab_P, ab_A = sqp._lower_band(P), sqp._lower_band(sqp.AtA)
        start = banded_sqp.LADDER.index(last) if last in banded_sqp.LADDER else 0
        for f in banded_sqp.LADDER[start:] + banded_sqp.LADDER[:start][::-1]:
            try:
                cholesky_banded(ab_P + (f * rho0) * ab_A if f else ab_P, lower=True, check_finite=False)
            except np.linalg.LinAlgError:
                continue
            return True, f, f * rho0
        return False, last, None

    sqp, data, _ = first_subproblem(N=60)
    P = data[0]
    # P's band against the C-ordered one reduced_pd factorised before (the F-ordered map's check)
    bp = sqp.B_pattern
    low = bp.row >= bp.col
    ref_band = np.zeros((sqp.bw + 1) * sqp.nz)
    ref_band[(bp.row[low] - bp.col[low]) * sqp.nz + bp.col[low]] = P.data[low]
    assert np.array_equal(sqp._lower_band(P), ref_band.reshape(sqp.bw + 1, sqp.nz))
    # shifts across the definiteness boundaries of the rungs (where a wrong sum would change a verdict)
    d = float(np.abs(P.diagonal()).max())
    shifts = [0.0, 1.0, 1e3, -1e3] + [s * d * 10.0 ** e for s in (1.0, -1.0) for e in np.arange(-12.0, 0.5, 0.5)]
    answers = set()
    for c in shifts:
        Pc = (P + c * sp.identity(P.shape[0], format="csc")).tocsc() if c else P
        for last in (0.0, 1e4):
            sqp._rho_last, sqp._rho_used = last, None
            want = reference(sqp, Pc, last)
            got = sqp.reduced_pd(Pc)
            assert got == want[0] and sqp._rho_last == want[1], (c, last)
            if got:
                assert sqp._rho_used == want[2]
            answers.add((got, sqp._rho_last))
    assert len(answers) >= 4  # (definite and not, at different rungs: the check can tell them apart)


def test_the_cached_patterns_arrays_are_read_only_and_their_matrices_refuse_in_place_index_changes() -> None:
    """Every index array of a cached _SQPPatterns' CSC patterns and of a cached KKT structure is
    read-only: an in-place scipy call that rewrites a matrix's indices (``eliminate_zeros`` on a
    matrix of the pattern with an explicit zero) raises instead of corrupting the next stage's
    pattern, and the pattern is unchanged after it.  Fails if a pattern's arrays are writeable."""
    from optimiser_swing import first_subproblem

    sqp, data, _ = first_subproblem(N=40)
    for name in ("J_pattern", "B_pattern", "aug_pattern", "G_pattern"):
        pat = getattr(sqp, name)
        for f in ("order", "starts", "row", "col", "indices", "indptr"):
            assert not getattr(pat, f).flags.writeable, (name, f)
    pat = sqp.B_pattern
    before = pat.indices.copy(), pat.indptr.copy()
    vals = np.ones(pat.indices.size)
    vals[3] = 0.0
    M = pat.matrix(vals)
    with pytest.raises(ValueError):
        M.eliminate_zeros()
    assert np.array_equal(pat.indices, before[0]) and np.array_equal(pat.indptr, before[1])
    assert sqp.B_pattern.csc(np.ones(pat.size)).nnz == pat.indices.size
    from kamambare.optimise.sparse_lu import QuasiDefiniteKKT

    G = data[3]
    ldl = QuasiDefiniteKKT(sqp.B_pattern.row, sqp.B_pattern.col, sqp.Aeq, G.indptr.copy(), G.indices.copy(),
                           G.shape[0], sqp._bound_cols, 1e-9)
    st = ldl.structure
    for f in ("indices", "indptr", "order", "starts", "row", "col"):
        assert not getattr(st.pattern, f).flags.writeable, f
    for f in ("bound_cols", "at_p", "at_a", "at_g", "at_b", "at_diag", "g_by_row", "g_row_ptr"):
        assert not getattr(st, f).flags.writeable, f


def test_a_released_solver_goes_to_one_of_two_objects_factorising_at_once() -> None:
    """Two QuasiDefiniteKKT objects of one pattern factorise at once in two threads with one
    released solver in the pattern's ``spare`` list: one takes it, the other builds its own, both
    factorise.  The list's length is read slowly (a sleep in ``__len__``) so that without the lock
    both threads see it non-empty and the second ``pop`` raises IndexError (seen failing so)."""
    import threading
    import time

    from optimiser_swing import first_subproblem

    from kamambare.optimise.sparse_lu import QuasiDefiniteKKT

    sqp, data, _ = first_subproblem(N=40)
    P, G = data[0], data[3]

    def make():  # type: ignore[no-untyped-def]
        return QuasiDefiniteKKT(sqp.B_pattern.row, sqp.B_pattern.col, sqp.Aeq, G.indptr.copy(), G.indices.copy(),
                                G.shape[0], sqp._bound_cols, 1e-9)

    ag, ab = np.zeros(G.shape[0], bool), np.zeros(sqp._bound_cols.size, bool)
    first = make()
    assert first.factor(P.data, G.data, ag, ab)
    solver = first._solver

    class SlowList(list):
        def __len__(self) -> int:  # read, then a pause (another thread reads the same)
            n = super().__len__()
            time.sleep(0.05)
            return n

        def __bool__(self) -> bool:
            return len(self) > 0

    st = first.structure
    saved = st.spare
    st.spare = SlowList([solver])
    try:
        objs, errors = [make(), make()], []

        def run(o):  # type: ignore[no-untyped-def]
            try:
                assert o.factor(P.data, G.data, ag, ab)
            except BaseException as e:  # noqa: BLE001 (reported below)
                errors.append(e)

        threads = [threading.Thread(target=run, args=(o,)) for o in objs]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        assert sum(o._solver is solver for o in objs) == 1 and all(o._solver is not None for o in objs)
        rhs = np.random.default_rng(2).standard_normal(first.size)
        assert np.array_equal(objs[0].solve(rhs), objs[1].solve(rhs))
    finally:
        st.spare = saved


def test_two_swings_solved_at_once_in_two_threads_equal_them_solved_in_turn(monkeypatch) -> None:
    """Two swings of one structure (the shared patterns and QDLDL solvers) solved in two threads at
    once (a short switch interval: the threads interleave inside the solves) give the controls, to
    the bit, and the counters of the same swings solved one after the other."""
    import sys
    import threading

    from kamambare.optimise import banded_sqp, sparse_lu
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    load = SwingLoad(2)
    probs = [swing_problem(J_m=5e-6, N=60), swing_problem(J_m=1e-3, N=60, name="II (l=4)")]
    monkeypatch.setattr(banded_sqp, "_sqp_patterns", {})
    monkeypatch.setattr(sparse_lu, "_kkt_structures", {})
    serial = [solve_coupled_banded(p, load) for p in probs]
    monkeypatch.setattr(banded_sqp, "_sqp_patterns", {})
    monkeypatch.setattr(sparse_lu, "_kkt_structures", {})
    out: list = [None, None]
    errors: list = []

    def run(k: int) -> None:
        try:
            for _ in range(2):  # (the second on the patterns and solvers the threads left)
                out[k] = solve_coupled_banded(probs[k], load)
        except BaseException as e:  # noqa: BLE001 (reported below)
            errors.append(e)

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)
    try:
        threads = [threading.Thread(target=run, args=(k,)) for k in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(old)
    assert not errors, errors
    for a, b in zip(serial, out):
        assert a.converged and b.converged
        assert np.array_equal(a.w, b.w) and a.energy.joule_J == b.energy.joule_J
        assert a.fixed_point_info["sqp_stats"] == b.fixed_point_info["sqp_stats"]


def test_lower_band_refuses_an_entry_below_the_band() -> None:
    """_lower_band's generic path (a COO matrix) puts an entry at the band's edge (row − col = bw)
    in its place, and raises on one below it (row − col = bw + 1), whose flat position would be the
    next column's diagonal slot (before the check: P's band silently wrong, the rungs' verdicts
    with it; seen)."""
    from optimiser_swing import first_subproblem

    sqp = first_subproblem(N=20)[0]
    nz, bw = sqp.nz, sqp.bw
    edge = sp.coo_matrix(([2.0, 1.0, 3.0], ([0, bw, 5 + bw], [0, 0, 5])), shape=(nz, nz))
    ab = sqp._lower_band(edge)
    assert ab.shape == (bw + 1, nz) and ab[0, 0] == 2.0 and ab[bw, 0] == 1.0 and ab[bw, 5] == 3.0
    assert ab.sum() == 6.0
    below = sp.coo_matrix(([2.0, 1.0], ([0, bw + 1], [0, 0])), shape=(nz, nz))
    with pytest.raises(RuntimeError, match="below its lower band"):
        sqp._lower_band(below)


def _variant(base, changes: dict):  # type: ignore[no-untyped-def]
    """``base`` with joint b's fields replaced: ``changes`` {b: {field: value}}."""
    from dataclasses import replace

    return replace(base, joints=tuple(replace(js, **changes.get(b, {})) for b, js in enumerate(base.joints)))


def test_stages_differing_in_data_share_the_patterns_and_in_structure_do_not(monkeypatch) -> None:
    """The process-wide caches' keys against what the patterns depend on.  Stages that differ only
    in data (the windows, the targets, a via-point's value, a graded grid's weights, the motor) share
    the SQP patterns and the KKT structure of the first, and each solves, W and counters to the bit,
    as with the caches emptied; stages that differ in structure (N, the current cap, a via-point's
    sample) get patterns or a KKT structure of their own and solve as with the caches emptied.
    Seen failing with a key component dropped: m_cap from sqp_patterns' key (the capped stage takes
    the uncapped G pattern), A's arrays from kkt_structure's (the moved via-point's stage takes the
    other A's structure: wrong KKT matrices)."""
    from dataclasses import replace

    from kamambare.optimise import banded_sqp, sparse_lu
    from kamambare.optimise.banded_sqp import SQP_PATTERNS_STATS, solve_coupled_banded
    from kamambare.optimise.sparse_lu import KKT_STRUCTURE_STATS
    from kamambare.optimise.time_grid import TimeGrid
    from kamambare.robot.params import MotorParams

    load = SwingLoad(2)
    N = 40
    base = swing_problem(J_m=5e-6, N=N)
    graded = replace(base, grid=TimeGrid(((0.85, 0.5), (0.15, 0.5))))
    data_only = {
        "windows": _variant(base, {0: {"theta_min": -0.7, "theta_max": 0.5}, 2: {"theta_min": -2.7}}),
        "targets": _variant(base, {0: {"theta_target": 0.25}, 2: {"theta_target": -2.1}}),
        "via value": _variant(base, {1: {"via_points": ((N // 2, 0.95),)}}),
        "graded grid": graded,
        "grid weights": replace(base, grid=TimeGrid(((0.7, 0.5), (0.3, 0.5)))),
        "motor": replace(base, motor=MotorParams(J_m=1e-3)),
    }
    structure = {
        "N": swing_problem(J_m=5e-6, N=N + 2),
        "cap": swing_problem(J_m=5e-6, N=N, cap=4.0),
        "via sample": _variant(base, {1: {"via_points": ((N // 2 + 3, 0.9),)}}),
    }

    def cold(p):  # type: ignore[no-untyped-def]
        with monkeypatch.context() as m:
            m.setattr(banded_sqp, "_sqp_patterns", {})
            m.setattr(sparse_lu, "_kkt_structures", {})
            return solve_coupled_banded(p, load)

    def same(a, b) -> bool:  # type: ignore[no-untyped-def]
        return (a.converged == b.converged and np.array_equal(a.w, b.w) and a.energy.joule_J == b.energy.joule_J
                and a.fixed_point_info["sqp_stats"] == b.fixed_point_info["sqp_stats"])

    monkeypatch.setattr(banded_sqp, "_sqp_patterns", {})
    monkeypatch.setattr(sparse_lu, "_kkt_structures", {})
    first = BandedSQP(base, load, build_banded_stage(base))
    solve_coupled_banded(base, load)  # (its KKT structure kept)
    for name, p in data_only.items():
        sqp = BandedSQP(p, load, build_banded_stage(p))
        assert sqp.B_pattern is first.B_pattern and sqp.G_pattern is first.G_pattern, name
        before = dict(KKT_STRUCTURE_STATS)
        warm = solve_coupled_banded(p, load)
        assert KKT_STRUCTURE_STATS["built"] == before["built"] and KKT_STRUCTURE_STATS["reused"] > before["reused"], name
        assert warm.converged and same(warm, cold(p)), name
    for name, p in structure.items():
        before = dict(SQP_PATTERNS_STATS), dict(KKT_STRUCTURE_STATS)
        sqp = BandedSQP(p, load, build_banded_stage(p))
        own_patterns = sqp.G_pattern is not first.G_pattern
        warm = solve_coupled_banded(p, load)
        own_kkt = KKT_STRUCTURE_STATS["built"] > before[1]["built"]
        assert own_kkt, name  # (a structure of its own: its KKT pattern differs)
        if name in ("N", "cap"):
            assert own_patterns and SQP_PATTERNS_STATS["built"] > before[0]["built"], name
        assert same(warm, cold(p)), name
