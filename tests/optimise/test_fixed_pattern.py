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
