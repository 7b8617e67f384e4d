"""A revolute tree's joint-space dynamics as exact trigonometric polynomials (numpy, any N).

For chosen revolute joints θ of a fixed-base tree (every other joint locked at a constant angle),

    τ(θ, θ̇, θ̈) = M(θ) θ̈ + h(θ, θ̇) + g(θ),    h_a = Σ_bc Γ_abc θ̇_b θ̇_c,
    Γ_abc = ½ (∂_c M_ab + ∂_b M_ac − ∂_a M_bc)                      (Christoffel symbols)

(Lagrange's equations of the active coordinates: the locked joints do no work in them; RNEA adds no
velocity-dependent force).  Each entry of M and g is a trigonometric polynomial in the angles, of
degree ≤ 2 in each joint (a joint's rotation enters a body's inertia and the placements between
frames at most twice: M_ij = Σ_k (ᵏX_i S_i)ᵀ I_k (ᵏX_j S_j), g_i = Σ_k (ᵏX_i S_i)ᵀ I_k ᵏX_0 a_g),
of degree 0 in M and 1 in g for a joint with no active joint above it (it turns its whole subtree
rigidly: the kinetic energy does not see it, gravity's direction does).  So

    M_ab(θ) = Σ_k C^M_{k,ab} Φ_k(θ),   g_a(θ) = Σ_k C^g_{k,a} Φ_k(θ),
    Φ(θ) = ⊗_b [1, cos θ_b, sin θ_b, cos 2θ_b, sin 2θ_b][:2F_b + 1]   (tensor-product basis),

with constant coefficients, which :class:`TrigDynamics` reads off Pinocchio (``pin.crba`` and
``pin.computeGeneralizedGravity`` at well-spread angles, least squares: exact to round-off since the
functions lie in the basis), then *checks* on other points against ``pin.rnea`` (τ),
``pin.crba`` and the gravity; a model that fails the check (e.g. a prismatic joint: not a
trigonometric polynomial) is refused (:class:`TrigDynamics` raises ValueError; ``RneaLoad`` then
keeps Pinocchio's path).  The model is read once: later changes to it are not seen.

Every derivative then is a derivative of the basis — d/dθ [1, c, s, c₂, s₂] = [0, −s, c, −2s₂, 2c₂]
— and so exact: ∂τ/∂θ (from ∂²M, ∂g), ∂τ/∂θ̇ (2Γθ̇), M, and the weighted Hessian of Σ_a w_a τ_a the
coupled SQP needs (its θθ block from ∂³M and ∂²g — the second θ-derivatives of the basis against the
coefficients of g, M and Γ —, θθ̇ from ∂²M, θθ̈ and θ̇θ̇ from ∂M), in one pass
of a fixed number of numpy operations on (N, …) arrays (no per-sample Python loop): at N = 100 the
whole first and second derivatives cost less than one loop of ``pin.computeRNEADerivatives``
(``python benchmarks/bench_swing_load.py``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: Largest tensor basis (Π (2F_b + 1) over the joints) built: three joints (75 terms with one on the
#: base, 125 without); more joints, the caller keeps its other paths.  Measured with four joints of a
#: leg (375 terms, 299 kept): τ to only ≈ 4e-11 of Pinocchio's (the fit's conditioning at K + 24
#: points) and 16× the three joints' 19 terms in every pass: not worth it.
MAX_BASIS = 125

#: Samples per block of :class:`TrigDynamics`'s passes (the gathered factors, ≈ 4.5 kB a sample, and the
#: per-sample tables stay in cache).
BLOCK = 1024

#: The identification's check: worst |error| over the check's points, relative to the largest |value|
#: of the whole matrix and of each component (each entry of M, each joint's g and τ) against its own
#: largest |value|, floored at CHECK_COMPONENT_FLOOR of the whole's (a component that is 0 or nearly
#: so, e.g. an entry of M across a perpendicular pair, is held to round-off of the whole).  Measured on
#: the four legs' swing loads: 1.9e-15 / 1.2e-15 / 2.5e-15 (M, g, τ) of the whole, 3.4e-15 / 1.2e-15 /
#: 4.0e-15 per component.
CHECK_TOL = 1e-10
CHECK_COMPONENT_FLOOR = 1e-3


#: d/dq of [1, cos q, sin q, cos 2q, sin 2q] = _D @ that vector.
_D = np.array([[0, 0, 0, 0, 0], [0, 0, -1, 0, 0], [0, 1, 0, 0, 0], [0, 0, 0, 0, -2], [0, 0, 0, 2, 0]], float)


def _basis_all(Q: np.ndarray, R: int) -> np.ndarray:
    """(N, n, R, 5): the r-th derivatives (r < R) of [1, cos θ_b, sin θ_b, cos 2θ_b, sin 2θ_b] for every
    joint b: the values, then one product by the constant [D⁰ᵀ … D^(R−1)ᵀ]."""
    N, n = Q.shape
    c, s = np.cos(Q), np.sin(Q)
    base = np.empty((N, n, 5))
    base[..., 0] = 1.0
    base[..., 1] = c
    base[..., 2] = s
    base[..., 3] = c * c - s * s  # cos 2θ
    base[..., 4] = 2.0 * s * c  # sin 2θ
    if R == 1:  # the values alone (the product by D⁰ᵀ = I would copy them)
        return base.reshape(N, n, 1, 5)
    return (base.reshape(N * n, 5) @ _DSTACK[R]).reshape(N, n, R, 5)


_DSTACK = {R: np.hstack([np.linalg.matrix_power(_D, r).T for r in range(R)]) for R in range(1, 5)}


def _points(S: int, n: int, stream: int) -> np.ndarray:
    """(S, n) angles in (−π, π) [rad], a Kronecker sequence (frac of (s + ½) √p_b, p_b primes, shifted by
    ``stream``): well spread for the least squares, deterministic, and no random generator to load."""
    roots = np.sqrt(np.array([2.0, 3.0, 5.0, 7.0, 11.0, 13.0, 17.0, 19.0, 23.0, 29.0, 31.0, 37.0])[:n])
    s = np.arange(S)[:, None] + 0.5 + 0.37 * stream
    return np.pi * (2.0 * np.mod(s * roots + 0.23 * stream, 1.0) - 1.0)


class TrigDynamics:
    """τ, its exact first derivatives and weighted Hessian of n revolute joints (module docstring).

    ``mass(q)`` (n, n) and ``gravity(q)`` (n,) [N m] at angles q (n,) [rad]: Pinocchio's, of the
    active joints, the others locked; ``rooted[b]``: joint b has no active joint above it (degree
    1 in its angle).  ``rnea(q, v, a)`` (n,): the torques, for the check.  Raises ValueError if the
    model is not a trigonometric polynomial of the assumed degrees (the check's errors in the message).

    One basis Φ (the tensor product, degree 1 for a rooted joint, 2 otherwise) for all of M, g and
    the Christoffel symbols (their coefficients: d/dθ_d on the basis is a constant matrix D_d, so
    ∂_d M has coefficients D_dᵀ C^M); terms whose coefficients vanish in all three (|c| ≤ 1e-13 of
    the largest) are dropped.  Per sample the coefficients are first combined with the sample's
    θ̈, θ̇ and weights (products with constant tables, BLAS), then contracted with Φ and its
    θ-derivatives (batched products over the samples):

        τ_a = Σ_k Φ_k T_ka,  T_ka = C^g_ka + Σ_b C^M_kab θ̈_b + ½ Σ_bc C^Γ_kabc θ̇_b θ̇_c,
        ∂τ_a/∂θ_d = Σ_k ∂_dΦ_k T_ka,  ∂τ_a/∂θ̇_b = Σ_kc Φ_k C^Γ_kabc θ̇_c,  M_ab = Σ_k Φ_k C^M_kab,

    C^Γ_kabc the coefficients of 2Γ_abc; the weighted Hessian's blocks the same contractions with
    Σ_a w_a folded into the tables (θθ from ∂²Φ, θθ̇ and θθ̈ from ∂Φ, θ̇θ̇ from Φ; θ̈θ̈ = θ̇θ̈ = 0)."""

    def __init__(self, n: int, mass: Callable, gravity: Callable, rnea: Callable,
                 rooted: tuple[bool, ...]) -> None:
        self.n = n
        F = tuple(1 if r else 2 for r in rooted)
        self.Kj = tuple(2 * f + 1 for f in F)
        K = int(np.prod(self.Kj))
        if K > MAX_BASIS:
            raise ValueError(f"basis of {K} terms > MAX_BASIS = {MAX_BASIS}")
        S = K + 24
        Q = _points(S, n, 0)
        Phi = self._phi(Q)
        Mq = np.array([mass(q) for q in Q]).reshape(S, n * n)
        sol = np.linalg.lstsq(Phi, np.concatenate([Mq, np.array([gravity(q) for q in Q])], axis=1), rcond=None)[0]
        CM, Cg = sol[:, :n * n], sol[:, n * n:]
        CM = 0.5 * (CM + CM.reshape(K, n, n).transpose(0, 2, 1).reshape(K, n * n))  # M symmetric
        CM = CM.reshape(K, n, n)
        # ∂_d M's coefficients: D_dᵀ C^M, D_d = I ⊗ … ⊗ D (joint d) ⊗ … ⊗ I (on the tensor's axis d)
        Ct = CM.reshape(self.Kj + (n, n))
        dM = np.empty((K, n, n, n))  # [k, d, a, b]
        for d in range(n):
            Dd = _D[:self.Kj[d], :self.Kj[d]]
            dM[:, d] = np.moveaxis(np.tensordot(Dd, Ct, axes=([0], [d])), 0, d).reshape(K, n, n)
        # 2Γ_abc = ∂_c M_ab + ∂_b M_ac − ∂_a M_bc: [k, a, b, c]
        CG = dM.transpose(0, 2, 3, 1) + dM.transpose(0, 2, 1, 3) - dM
        keep = np.flatnonzero((np.abs(CM).reshape(K, -1).max(1) > 1e-13 * np.abs(CM).max())
                              | (np.abs(Cg).max(1) > 1e-13 * np.abs(Cg).max())
                              | (np.abs(CG).reshape(K, -1).max(1) > 1e-13 * max(np.abs(CG).max(), 1e-300)))
        self.keep = keep
        self.K = Kk = keep.size
        CM, Cg, CG = CM[keep], Cg[keep], CG[keep]
        # the constant tables (rows: what a sample's vector multiplies; columns: k-major)
        self.Ctau = np.concatenate([Cg.reshape(1, Kk * n),  # 1
                                    CM.transpose(2, 0, 1).reshape(n, Kk * n),  # θ̈_b → [k, a]
                                    CG.transpose(2, 3, 0, 1).reshape(n * n, Kk * n)])  # ½ θ̇_b θ̇_c
        self.CMt = CM.reshape(Kk, n * n)
        self.Cv = CG.transpose(3, 0, 1, 2).reshape(n, Kk * n * n)  # θ̇_c → [k, a, b]
        self.Cwv = CG.transpose(1, 3, 0, 2).reshape(n * n, Kk * n)  # w_a θ̇_c → [k, b]
        self.Cw = np.concatenate([CM, CG.reshape(Kk, n, n * n)], axis=2).transpose(1, 0, 2).reshape(
            n, Kk * (n + n * n))  # w_a → [k, (b | b c)]
        # the θ-derivative orders of Φ: 0; e_d; e_d + e_e (d ≤ e)
        self.pairs = [(d, e) for d in range(n) for e in range(d, n)]
        alph = [np.zeros(n, int)] + [np.eye(n, dtype=int)[d] for d in range(n)]
        alph += [np.eye(n, dtype=int)[d] + np.eye(n, dtype=int)[e] for d, e in self.pairs]
        self.alph = np.array(alph)
        self.n_alpha = {0: 1, 1: 1 + n, 2: len(alph)}
        # flat positions in _basis_all's (n, order + 1, 5) of joint b's factor of term k under ∂^α
        kj = np.array(np.unravel_index(keep, self.Kj))  # (n, K): each kept term's index per joint
        self._gather = {}
        for order in (0, 1, 2):
            al = self.alph[:self.n_alpha[order]]  # (C, n)
            R = order + 1
            self._gather[order] = (np.arange(n)[:, None, None] * R * 5 + al.T[:, :, None] * 5
                                   + kj[:, None, :])  # (n, C, K)
        self.pair_index = np.empty((n, n), int)
        for i, (d, e) in enumerate(self.pairs):
            self.pair_index[d, e] = self.pair_index[e, d] = i
        # the check, on fresh points: M, g, and the whole τ (h from ∂M) against pin.rnea
        T = 16
        Qt = _points(T, n, 1)
        Vt, At = 2.0 * _points(T, n, 2), 3.0 * _points(T, n, 3)
        ref = np.array([rnea(q, v, a) for q, v, a in zip(Qt, Vt, At)])
        Z = np.zeros((T, n))
        errs = {
            "M": self._rel(self.derivatives(Qt, Z, Z)[3], np.array([mass(q) for q in Qt])),
            "g": self._rel(self.torques(Qt, Z, Z), np.array([gravity(q) for q in Qt])),
            "tau": self._rel(self.torques(Qt, Vt, At), ref),
        }
        self.check_error = max(errs.values())
        if not self.check_error <= CHECK_TOL:
            raise ValueError(f"not a trigonometric polynomial of the assumed degrees: relative errors {errs}")

    @staticmethod
    def _rel(x: np.ndarray, ref: np.ndarray) -> float:
        """The check's error of x (S, …) against ref: the larger of max |x − ref| / max |ref| and,
        per component (the axes after the samples'), max |x − ref| / max(its own max |ref|,
        CHECK_COMPONENT_FLOOR · max |ref|) (:data:`CHECK_TOL`)."""
        err, scale = np.abs(x - ref), np.abs(ref)
        whole = max(1e-300, float(scale.max()))
        own = np.maximum(scale.max(axis=0), CHECK_COMPONENT_FLOOR * whole)
        return max(float(err.max()) / whole, float((err.max(axis=0) / own).max()))

    def _phi(self, Q: np.ndarray) -> np.ndarray:
        """(S, K_full) Φ over the full basis at the rows of Q (the fit)."""
        N, n = Q.shape
        P = _basis_all(Q, 1)[:, :, 0]  # (N, n, 5)
        out = P[:, 0, :self.Kj[0]]
        for b in range(1, n):
            out = (out[:, :, None] * P[:, b, None, :self.Kj[b]]).reshape(N, -1)
        return out

    def parts(self, Q: np.ndarray, order: int = 2) -> np.ndarray:
        """(N, |α|, K): Φ at θ (the rows of Q) and its θ-derivatives to ``order`` (0, 1, 2): what
        depends on θ only (the caller may keep it for the same point's Hessian).  Each kept term's
        factors gathered at once from the joints' basis derivatives, then multiplied."""
        N, n = Q.shape
        if N > BLOCK:  # in blocks: the gathered factors (n |α| K a sample) stay in cache
            out = np.empty((N, self.n_alpha[order], self.K))
            for lo in range(0, N, BLOCK):
                out[lo:lo + BLOCK] = self.parts(Q[lo:lo + BLOCK], order)
            return out
        P = _basis_all(Q, order + 1).reshape(N, -1)  # (N, n (order + 1) 5)
        G = P[:, self._gather[order]]  # (N, n, |α|, K)
        out = G[:, 0]
        for b in range(1, n):
            out = out * G[:, b]
        return out

    def torques(self, Q: np.ndarray, V: np.ndarray, A: np.ndarray, parts=None) -> np.ndarray:  # type: ignore[no-untyped-def]
        """(N, n) τ [N m] at (N, n) θ [rad], θ̇ [rad/s], θ̈ [rad/s²]."""
        Ph = self.parts(Q, 0) if parts is None else parts
        N = V.shape[0]
        if N > BLOCK:
            return np.concatenate([self.torques(Q[lo:lo + BLOCK], V[lo:lo + BLOCK], A[lo:lo + BLOCK],
                                                Ph[lo:lo + BLOCK]) for lo in range(0, N, BLOCK)])
        T = self._T(V, A)
        return (Ph[:, :1] @ T)[:, 0]

    def _T(self, V, A):  # type: ignore[no-untyped-def]
        """(N, K, n) T_ka of the class docstring."""
        N, n = V.shape
        feat = np.empty((N, 1 + n + n * n))
        feat[:, 0] = 1.0
        feat[:, 1:1 + n] = A
        feat[:, 1 + n:] = (0.5 * V[:, :, None] * V[:, None, :]).reshape(N, n * n)
        return (feat @ self.Ctau).reshape(N, self.K, n)

    def derivatives(self, Q: np.ndarray, V: np.ndarray, A: np.ndarray, weights: np.ndarray | None = None,
                    parts=None):  # type: ignore[no-untyped-def]
        """τ (N, n) [N m], ∂τ/∂θ [N m/rad], ∂τ/∂θ̇ [N m s/rad], ∂τ/∂θ̈ = M [kg m²] (N, n, n) (entry
        [j, a, b] = ∂τ_a/∂x_b) at θ [rad], θ̇ [rad/s], θ̈ [rad/s²], and with ``weights`` (N, n) the
        Hessian (N, 3n, 3n) of Σ_a w_a τ_a in x = [θ, θ̇, θ̈] (else None; its units as :meth:`hessian`'s).
        ``parts``: :meth:`parts` (Q, 2 with weights, else ≥ 1) if already computed at Q."""
        N, n = V.shape
        K = self.K
        Ph = self.parts(Q, 2 if weights is not None else 1) if parts is None else parts
        if N > BLOCK:  # in blocks of samples: the per-sample tables stay in cache
            outs = [self.derivatives(Q[lo:lo + BLOCK], V[lo:lo + BLOCK], A[lo:lo + BLOCK],
                                     None if weights is None else weights[lo:lo + BLOCK], Ph[lo:lo + BLOCK])
                    for lo in range(0, N, BLOCK)]
            return tuple(None if o[0] is None else np.concatenate(o) for o in zip(*outs))
        P0, P1 = Ph[:, :1], Ph[:, 1:1 + n]
        T = self._T(V, A)
        tau = (P0 @ T)[:, 0]
        Dq = (P1 @ T).transpose(0, 2, 1)  # [a, d]
        M = (P0[:, 0] @ self.CMt).reshape(N, n, n)
        Dv = (P0 @ (V @ self.Cv).reshape(N, K, n * n))[:, 0].reshape(N, n, n)
        if weights is None:
            return tau, Dq, Dv, M, None
        return tau, Dq, Dv, M, self.hessian(Q, V, A, weights, Ph, T)

    def hessian(self, Q: np.ndarray, V: np.ndarray, A: np.ndarray, weights: np.ndarray, parts=None,
                T=None) -> np.ndarray:  # type: ignore[no-untyped-def]
        """(N, 3n, 3n) the Hessian of Σ_a w_a τ_a in x = [θ, θ̇, θ̈] (``weights`` (N, n) the w, of
        units [w]): blocks θθ [w N m/rad²], θθ̇ [w N m s/rad²], θθ̈ [w kg m²/rad] (= [w N m s²/rad²]),
        θ̇θ̇ [w N m s²/rad²], θ̇θ̈ = θ̈θ̈ = 0 (τ is linear in θ̈ and M does not depend on θ̇);
        ``parts`` = :meth:`parts` (Q, 2) if already computed at Q."""
        N, n = V.shape
        K = self.K
        Ph = self.parts(Q, 2) if parts is None else parts
        if N > BLOCK:  # in blocks of samples (as derivatives)
            return np.concatenate([self.hessian(Q[lo:lo + BLOCK], V[lo:lo + BLOCK], A[lo:lo + BLOCK],
                                                weights[lo:lo + BLOCK], Ph[lo:lo + BLOCK],
                                                None if T is None else T[lo:lo + BLOCK])
                                   for lo in range(0, N, BLOCK)])
        P0, P1 = Ph[:, :1], Ph[:, 1:1 + n]
        T = self._T(V, A) if T is None else T
        w = weights
        H = np.zeros((N, 3 * n, 3 * n))
        c = T @ w[:, :, None]  # (N, K, 1): Σ_a w_a T_ka
        Hqq = (Ph[:, 1 + n:] @ c)[:, :, 0][:, self.pair_index]  # (N, n, n)
        WU = ((w[:, :, None] * V[:, None, :]).reshape(N, n * n) @ self.Cwv).reshape(N, K, n)
        Hqv = P1 @ WU
        WMV = (w @ self.Cw).reshape(N, K, n + n * n)
        Hqa = P1 @ WMV[:, :, :n]
        Hvv = (P0 @ WMV[:, :, n:])[:, 0].reshape(N, n, n)
        H[:, :n, :n] = Hqq
        H[:, :n, n:2 * n] = Hqv
        H[:, n:2 * n, :n] = Hqv.transpose(0, 2, 1)
        H[:, :n, 2 * n:] = Hqa
        H[:, 2 * n:, :n] = Hqa.transpose(0, 2, 1)
        H[:, n:2 * n, n:2 * n] = 0.5 * (Hvv + Hvv.transpose(0, 2, 1))
        return H
