"""optimise.sparse_lu: a singular KKT matrix is ``None``, and SuperLU's BLAS ``xerbla`` lines
(printed to fd 2 from C before it raises) do not reach the user's terminal; other output does."""

from __future__ import annotations

import os

import numpy as np
import scipy.sparse as sp

import kamambare.optimise.sparse_lu as slu


def test_factorises_and_solves_a_regular_matrix_and_refuses_a_singular_one():
    rng = np.random.default_rng(3)
    A = sp.random(60, 60, density=0.1, random_state=4) + sp.identity(60) * 5.0
    lu = slu.sparse_lu(sp.csc_matrix(A))
    b = rng.standard_normal(60)
    assert np.linalg.norm(A @ lu.solve(b) - b) <= 1e-12 * np.linalg.norm(b)
    S = sp.lil_matrix(A)
    S[:, 7] = 0.0
    assert slu.sparse_lu(sp.csc_matrix(S)) is None


def test_xerbla_lines_are_dropped_other_output_kept_and_fd2_restored(capfd, monkeypatch):
    def superlu_failing(K, permc_spec):  # what SuperLU does on the singular KKT of a drive swing
        os.write(2, b" ** On entry to DTRSV  parameter number  6 had an illegal value\n")
        os.write(2, b"a heartbeat line\n")
        os.write(2, b" ** On entry to DGEMV  parameter number  2 had an illegal value\n")
        raise RuntimeError("failed to factorize matrix at line 406 in file dpanel_bmod.c")

    monkeypatch.setattr(slu, "splu", superlu_failing)
    assert slu.sparse_lu(sp.identity(3, format="csc")) is None
    os.write(2, b"after\n")
    err = capfd.readouterr().err
    assert "On entry to" not in err
    assert err == "a heartbeat line\nafter\n"


def test_xerbla_lines_on_stdout_are_dropped_too(capfd, monkeypatch):
    """The drive model's swings had SuperLU's BLAS complaints on fd 1, among the plan's output."""

    def superlu_failing(K, permc_spec):
        os.write(1, b" ** On entry to DTRSV  parameter number  6 had an illegal value\n")
        os.write(1, b"a line of output\n")
        raise RuntimeError("failed to factorize matrix")

    monkeypatch.setattr(slu, "splu", superlu_failing)
    assert slu.sparse_lu(sp.identity(3, format="csc")) is None
    assert capfd.readouterr().out == "a line of output\n"


def test_matvec_and_rmatvec_are_scipys_products_to_the_bit():
    """The kernels called directly (the banded SQP's residuals) give the very floats of scipy's
    ``M @ x`` and ``M.T @ x``, for CSC and CSR, rectangular; anything else (a non-contiguous
    vector, a COO matrix) falls back to the checked product.  (rmatvec with M's own shape passed
    to the kernel, not the transpose's, reads past the arrays: the kernels check nothing.)"""
    rng = np.random.default_rng(5)
    A = sp.random(40, 70, density=0.15, random_state=6, format="csc")
    x, y = rng.standard_normal(70), rng.standard_normal(40)
    for M in (A, A.tocsr()):
        assert np.array_equal(slu.matvec(M, x), M @ x)
        assert np.array_equal(slu.matvec(M.T.tocsr(), y), M.T @ y)
    assert np.array_equal(slu.rmatvec(A, y), A.T @ y)
    assert np.array_equal(slu.rmatvec(A.tocsr(), y), A.T @ y)  # (CSR: the checked product)
    strided = rng.standard_normal(140)[::2]
    assert np.array_equal(slu.matvec(A, strided), A @ strided)
    assert np.array_equal(slu.matvec(A.tocoo(), x), A @ x)
    assert not np.allclose(slu.matvec(A, x)[:39], (A @ x)[1:])  # (the comparison does discriminate)
