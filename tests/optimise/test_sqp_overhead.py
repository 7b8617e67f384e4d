"""The banded SQP's per-solve shortcuts (session 11, slsqp): each gives the floats of the computation it
replaces — the trial point's violations from one set of row excesses, AᵀA's band kept with the
structure's equalities, the KKT structure found by the identity of read-only index arrays."""

from __future__ import annotations

import numpy as np
from optimiser_swing import swing_problem

from kamambare.mechanics.loads import SwingLoad
from kamambare.optimise import banded, sparse_lu
from kamambare.optimise.banded import build_banded_stage
from kamambare.optimise.banded_sqp import BandedSQP


def _bits(x: float) -> bytes:
    return np.float64(x).tobytes()


def test_violations_are_the_three_measures_to_the_bit() -> None:
    """BandedSQP._violations against violation, violation_max and theta_violation_max on iterates that
    violate every kind of row (and none), with and without the total-current cap.  Fails for a sum
    taken in another order or a largest row taken from the wrong array."""
    rng = np.random.default_rng(7)
    for cap in (None, 4.0):
        p = swing_problem(J_m=5e-6, N=40, cap=cap)
        sqp = BandedSQP(p, SwingLoad(2), build_banded_stage(p))
        for scale in (0.1, 1.0, 3.0, 30.0):
            i = scale * rng.standard_normal((40, 3)) * 10.0 ** rng.integers(-3, 3, (40, 3))
            V = 4.0 * scale * rng.standard_normal((40, 3))
            th = rng.uniform(-3.0, 2.0, (40, 3)) * scale
            v, vmax, thmax = sqp._violations(i, V, th)
            assert _bits(v) == _bits(sqp.violation(i, V, th))
            assert _bits(vmax) == _bits(sqp.violation_max(i, V, th))
            assert _bits(thmax) == _bits(sqp.theta_violation_max(th))
        inside = np.zeros((40, 3)), np.zeros((40, 3)), np.clip(np.zeros((40, 3)), sqp.th_min, sqp.th_max)
        assert sqp._violations(*inside) == (0.0, 0.0, 0.0)


def test_kept_gram_band_is_the_built_one_and_shared() -> None:
    """AᵀA's lower band (reduced_pd's) taken from the structure's store: the floats of
    _lower_band(AᵀA) for this SQP, the same array for a second stage of the structure, read-only."""
    banded.clear_shared_stores()
    p = swing_problem(J_m=5e-6, N=60)
    a = BandedSQP(p, SwingLoad(2), build_banded_stage(p))
    b = BandedSQP(p, SwingLoad(2), build_banded_stage(p))
    P = a.B_pattern.csc(np.broadcast_to(np.eye(9), (60, 9, 9)))  # (positive definite: the first rung)
    assert a.reduced_pd(P) and b.reduced_pd(P)
    ref = a._lower_band(a.AtA)
    assert a._ab_AtA is b._ab_AtA and not a._ab_AtA.flags.writeable  # (one array for the structure)
    assert a._ab_AtA.tobytes() == ref.tobytes() and a._AtA_diag_max == (float(np.abs(ref[0]).max()) or 1.0)
    assert a._AtA_coo is b._AtA_coo
    banded.clear_shared_stores()


def _arrays(n: int = 30):  # type: ignore[no-untyped-def]
    """The index arrays of a small KKT structure (P diagonal, A one row, G one row), read-only."""
    import scipy.sparse as sp

    p_rows = p_cols = np.arange(n)
    A = sp.csc_matrix(np.ones((1, n)))
    g_indptr, g_indices = np.arange(n + 1), np.zeros(n, np.int64)
    bound_cols = np.arange(0, n, 3)
    for x in (p_rows, A.indptr, A.indices, A.data, g_indptr, g_indices, bound_cols):
        x.flags.writeable = False
    return p_rows, p_cols, A, g_indptr, g_indices, 1, bound_cols


def test_kkt_structure_found_by_identity_only_while_kept(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """kkt_structure asked again with the same read-only arrays returns the kept structure without
    building its key; once the structure has left the cache (emptied, as the benchmarks' cold
    solves do) it is built again, not taken from the identity memo; writeable arrays are not
    memoised (they could change under the same identity).  Fails with the memo used without the
    cache's check."""
    monkeypatch.setattr(sparse_lu, "_kkt_structures", {})
    monkeypatch.setattr(sparse_lu, "_kkt_by_identity", {})
    args = _arrays()
    first = sparse_lu.kkt_structure(*args)
    assert sparse_lu.kkt_structure(*args) is first and len(sparse_lu._kkt_by_identity) == 1
    monkeypatch.setattr(sparse_lu, "_kkt_structures", {})  # (evicted: the memo's entry is stale)
    again = sparse_lu.kkt_structure(*args)
    assert again is not first
    assert np.array_equal(again.pattern.indices, first.pattern.indices)
    p_rows, p_cols, A, g_indptr, g_indices, m_g, bound_cols = args
    copy = p_rows.copy()  # (writeable)
    loose = sparse_lu.kkt_structure(copy, p_cols, A, g_indptr, g_indices, m_g, bound_cols)
    assert loose is again  # (found by its bytes, as before)
    assert len(sparse_lu._kkt_by_identity) == 1  # (the read-only arrays' entry only)
    assert all(m[0][0] is not copy for m in sparse_lu._kkt_by_identity.values())


def test_kkt_residual_is_the_reference_to_the_bit(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """BandedSQP._kkt_residual (written into one array) against _kkt_residual_reference (the
    concatenations it replaced) on a swing subproblem's data, with held rows of G and held θ bounds
    and without: equal bytes.  Fails for an operand subtracted in another order or a block written
    to the wrong rows."""
    from kamambare.optimise.banded_sqp import solve_coupled_banded

    seen = []
    kkt = BandedSQP.kkt

    def spy(self, data, *a, **k):  # type: ignore[no-untyped-def]
        seen.append((self, data))
        return kkt(self, data, *a, **k)

    monkeypatch.setattr(BandedSQP, "kkt", spy)
    solve_coupled_banded(swing_problem(J_m=5e-6, N=40), SwingLoad(2))
    sqp, data = seen[0]
    rng = np.random.default_rng(2)
    G = data[3]
    for n_g, n_x in ((0, 0), (0, 17), (5, 0), (9, 23)):
        ig = np.sort(rng.choice(G.shape[0], n_g, replace=False))
        ix = np.sort(rng.choice(sqp._bound_cols, n_x, replace=False))
        size = sqp.nz + sqp.Aeq.shape[0] + n_g + n_x
        sol = rng.standard_normal(size)
        e = rng.standard_normal(size - sqp.nz)
        got = sqp._kkt_residual(data, sol, ig, ix, e)
        assert got.tobytes() == sqp._kkt_residual_reference(data, sol, ig, ix, e).tobytes()


def test_sqp_patterns_found_by_identity_only_while_kept(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """sqp_patterns asked again with the structure's read-only AᵀA returns the kept patterns without
    building its key; once they have left the cache they are built again (not taken from the identity
    memo); a writeable AᵀA is looked up by its bytes, as before.  Fails with the memo used without the
    cache's check."""
    from kamambare.optimise import banded_sqp

    monkeypatch.setattr(banded_sqp, "_sqp_patterns", {})
    monkeypatch.setattr(banded_sqp, "_sqp_patterns_by_identity", {})
    banded.clear_shared_stores()
    p = swing_problem(J_m=5e-6, N=30)
    AtA = BandedSQP(p, SwingLoad(2), build_banded_stage(p)).AtA
    assert not AtA.indptr.flags.writeable
    first = banded_sqp.sqp_patterns(30, 3, 0, AtA)
    assert banded_sqp.sqp_patterns(30, 3, 0, AtA) is first and len(banded_sqp._sqp_patterns_by_identity) == 1
    monkeypatch.setattr(banded_sqp, "_sqp_patterns", {})  # (evicted: the memo's entry is stale)
    again = banded_sqp.sqp_patterns(30, 3, 0, AtA)
    assert again is not first and np.array_equal(again.B_pattern.indices, first.B_pattern.indices)
    loose = AtA.copy()  # (writeable arrays)
    assert banded_sqp.sqp_patterns(30, 3, 0, loose) is again
    assert len(banded_sqp._sqp_patterns_by_identity) == 1
    banded.clear_shared_stores()


def test_z_of_and_split_follow_the_column_map() -> None:
    """BandedSQP.z_of and split (by reshapes of the sample-major layout) against the scatter and
    gather through the column map ``col`` they replaced: the same arrays, split's its own copies.
    Fails for another component order in the stack."""
    from types import SimpleNamespace

    rng = np.random.default_rng(4)
    p = swing_problem(J_m=5e-6, N=25)
    sqp = BandedSQP(p, SwingLoad(2), build_banded_stage(p))
    W, TH, DTH = (rng.standard_normal((25, 3)) for _ in range(3))
    ref = np.empty(sqp.nz)
    for k, x in enumerate((W, TH, DTH)):
        ref[sqp.col[..., k].reshape(-1)] = x.reshape(-1)
    assert np.array_equal(sqp.z_of(SimpleNamespace(W=W, TH=TH, DTH=DTH)), ref)
    d = rng.standard_normal(sqp.nz)
    parts = sqp.split(d)
    for k in range(3):
        assert np.array_equal(parts[k], d[sqp.col[..., k]]) and not np.shares_memory(parts[k], d)
