"""RNEA over many samples at once, with exact first derivatives (numpy).

Pinocchio's Python API evaluates one configuration a call (≈ 4.7 µs a sample a pass for the
swing leg, most of it the call itself) and has no batched derivatives and no second derivatives.
This module is the recursive Newton–Euler algorithm of a fixed-base tree of revolute joints
(thesis (4.1)–(4.4), (4.19)–(4.25); Featherstone's RNEA, as ``pin.rnea`` computes it) written over
arrays whose last axis is the sample, so that one pass costs a fixed number of numpy operations
whatever N is.  The model — joint placements, axes, inertias, gravity — is read from the Pinocchio
model once (later changes to it are not seen).

* :class:`BatchRnea`: the recursion in the joints' frames, each quantity with *lanes* — lane 0 its
  value, then one lane per direction ∂/∂θ_b, ∂/∂θ̇_b, ∂/∂θ̈_b of chosen joints (forward mode: every
  product by the product rule).  Its one-lane pass is the vectorised torques; its derivatives
  (9 lanes, slower than Pinocchio's per-sample call here) are kept as an independent second
  implementation that the tests hold the closed form to.
* :class:`AnalyticRnea`: the first derivatives in closed form in the base frame (its docstring),
  ≈ 1.5× cheaper a sample than Pinocchio's call at N = 10⁴; and, by complex step through that
  closed form (q_c + i h: the imaginary parts are ∂/∂q_c of every derivative, exact to round-off,
  no subtraction), the second derivatives the coupled SQP's Hessian needs.

Frames: every joint frame is turned once (a constant rotation Q_i with Q_i e_z = u_i, the joint's
unit axis u_i) so that each joint rotates about its own z axis; the placements and inertias are
re-expressed in those frames (τ_i = u_i · n_i = e_z · n_i' is unchanged).  Spatial vectors are
Pinocchio's order, motions [v; ω], forces [f; n].

Supported: joints of one degree of freedom that are revolute (``JointModelRX/RY/RZ``,
``JointModelRevoluteUnaligned``) on a fixed base; :func:`supports` says whether a model is one
(any other joint: the caller keeps the per-sample Pinocchio path).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

_REVOLUTE = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0),
             "JointModelRZ": (0.0, 0.0, 1.0)}

#: Complex-step size relative to (1 + |θ|): far below round-off of θ, far above underflow.
COMPLEX_STEP = 1e-30

#: Samples per block: the working arrays of one block stay in cache (measured 256–10⁴: 2048–4096 best).
BLOCK = 2048


def _axis(jm) -> np.ndarray | None:  # type: ignore[no-untyped-def]
    name = jm.shortname()
    if name in _REVOLUTE:
        return np.array(_REVOLUTE[name])
    if name == "JointModelRevoluteUnaligned":
        u = np.asarray(jm.extract().axis, float).reshape(3)
        return u / np.linalg.norm(u)
    return None


def supports(model: pin.Model) -> bool:
    """True when every joint of ``model`` is a 1-DoF revolute joint (the base fixed)."""
    return all(_axis(model.joints[i]) is not None for i in range(1, model.njoints))


def _frame_to_z(u: np.ndarray) -> np.ndarray:
    """A rotation Q with Q e_z = u (u a unit vector)."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(u @ z)
    if c > 1.0 - 1e-15:
        return np.eye(3)
    if c < -1.0 + 1e-15:
        return np.diag([1.0, -1.0, -1.0])  # a half turn about x
    k = np.cross(z, u)
    s = np.linalg.norm(k)
    K = pin.skew(k / s)
    return np.eye(3) + s * K + (1.0 - c) * K @ K


def _rot_T(x, c, s):  # type: ignore[no-untyped-def]
    """Rz(q)ᵀ applied to each 3-block of a 6-vector array (6, L, B); c, s: cos q, sin q (B,)."""
    out = np.empty_like(x)
    for k in (0, 3):
        X, Y = x[k], x[k + 1]
        out[k] = c * X + s * Y
        out[k + 1] = c * Y - s * X
        out[k + 2] = x[k + 2]
    return out


def _rot(x, c, s):  # type: ignore[no-untyped-def]
    """Rz(q) applied to each 3-block of (6, L, B)."""
    out = np.empty_like(x)
    for k in (0, 3):
        X, Y = x[k], x[k + 1]
        out[k] = c * X - s * Y
        out[k + 1] = s * X + c * Y
        out[k + 2] = x[k + 2]
    return out


def _perp(x):  # type: ignore[no-untyped-def]
    """x × e_z on each 3-block of (6, …): (y, −x, 0)."""
    out = np.zeros_like(x)
    out[0], out[1] = x[1], -x[0]
    out[3], out[4] = x[4], -x[3]
    return out


class BatchRnea:
    """Vectorised RNEA of a fixed-base revolute tree and its tangent recursion.

    ``model``: a Pinocchio model accepted by :func:`supports` (read once: later changes to it are
    not seen).  ``gravity`` [m/s²] in the base frame, default the model's own.
    """

    def __init__(self, model: pin.Model, gravity: np.ndarray | None = None) -> None:
        if not supports(model):
            kinds = sorted({model.joints[i].shortname() for i in range(1, model.njoints)})
            raise ValueError(f"BatchRnea needs 1-DoF revolute joints only, the model has {kinds}")
        self.nv = model.nv
        self.nj = model.njoints - 1  # joints 1..nj (0 is the fixed base)
        self.parent = [int(model.parents[i]) for i in range(model.njoints)]
        self.idx_v = [int(model.joints[i].idx_v) for i in range(model.njoints)]
        Q = [np.eye(3)]
        for i in range(1, model.njoints):
            Q.append(_frame_to_z(_axis(model.joints[i])))
        self.X: list[np.ndarray] = [np.zeros((6, 6))]  # motion actInv of the turned placement
        self.XT: list[np.ndarray] = [np.zeros((6, 6))]  # its transpose: the force act
        self.I: list[np.ndarray] = [np.zeros((6, 6))]
        for i in range(1, model.njoints):
            Qp = pin.SE3(Q[self.parent[i]], np.zeros(3))
            Qi = pin.SE3(Q[i], np.zeros(3))
            P = Qp.inverse() * model.jointPlacements[i] * Qi
            Xi = np.array(P.inverse().action)
            self.X.append(Xi)
            self.XT.append(Xi.T.copy())
            self.I.append(np.array(model.inertias[i].se3Action(Qi.inverse()).matrix()))
        g = np.array(model.gravity.linear if gravity is None else gravity, float).reshape(3)
        self.gravity = g

    # ------------------------------------------------------------------------------------------
    def _pass(self, q, dq, ddq, active: Sequence[int]):  # type: ignore[no-untyped-def]
        """One block: q, dq, ddq (nv, B) (real or complex), ``active`` the v-indices with lanes.

        Returns τ lanes (nv, L, B): lane 0 the torques, lanes 1 + b, 1 + n + b, 1 + 2n + b the
        derivatives by θ, θ̇, θ̈ of the b-th active joint."""
        n = len(active)
        L, Lv = 1 + 3 * n, 1 + 2 * n
        B = q.shape[1]
        dt = np.result_type(q.dtype, float)
        lane_of = {int(iv): b for b, iv in enumerate(active)}
        nj = self.nj
        cs = np.cos(q)
        sn = np.sin(q)
        vel: list = [None] * (nj + 1)
        acc: list = [None] * (nj + 1)
        frc: list = [None] * (nj + 1)
        a0 = np.zeros((6, L, B), dt)
        a0[:3, 0] = -self.gravity[:, None]
        acc[0] = a0
        for i in range(1, nj + 1):
            p, iv = self.parent[i], self.idx_v[i]
            c, s = cs[iv], sn[iv]
            b = lane_of.get(iv)
            # velocity: v_i = Rzᵀ X_i v_p + S q̇ (+ its lanes)
            if vel[p] is None:
                v = np.zeros((6, Lv, B), dt)
            else:
                v = _rot_T((self.X[i] @ vel[p].reshape(6, -1)).reshape(6, Lv, B), c, s)
                if b is not None:
                    v[:, 1 + b] += _perp(v[:, 0])
            v[5, 0] += dq[iv]
            if b is not None:
                v[5, 1 + n + b] += 1.0
            # acceleration: a_i = Rzᵀ X_i a_p + S q̈ + q̇ (v_i × S)
            a = _rot_T((self.X[i] @ acc[p].reshape(6, -1)).reshape(6, L, B), c, s)
            if b is not None:
                a[:, 1 + b] += _perp(a[:, 0])
            a[5, 0] += ddq[iv]
            if b is not None:
                a[5, 1 + 2 * n + b] += 1.0
            pv = _perp(v)
            a[:, :Lv] += dq[iv] * pv
            if b is not None:
                a[:, 1 + n + b] += pv[:, 0]
            # force: f_i = I a_i + v_i ×* I v_i
            h = (self.I[i] @ v.reshape(6, -1)).reshape(6, Lv, B)
            f = (self.I[i] @ a.reshape(6, -1)).reshape(6, L, B)
            f[:, :Lv] += _fcross(v, h[:, :1])
            f[:, 1:Lv] += _fcross(v[:, :1], h[:, 1:])
            vel[i], acc[i], frc[i] = v, a, f
        tau = np.empty((self.nv, L, B), dt)
        for i in range(nj, 0, -1):
            p, iv = self.parent[i], self.idx_v[i]
            f = frc[i]
            tau[iv] = f[5]
            if p > 0:
                r = _rot(f, cs[iv], sn[iv])
                b = lane_of.get(iv)
                if b is not None:
                    r[:, 1 + b] -= _perp(r[:, 0])
                frc[p] += (self.XT[i] @ r.reshape(6, -1)).reshape(6, L, B)
        return tau

    def _run(self, Q, V, A, active, dtype=float):  # type: ignore[no-untyped-def]
        """The pass over blocks of samples; Q, V, A (N, nv) → τ lanes (N, nv, L)."""
        N = Q.shape[0]
        L = 1 + 3 * len(active)
        out = np.empty((N, self.nv, L), dtype)
        for lo in range(0, N, BLOCK):
            hi = min(N, lo + BLOCK)
            t = self._pass(Q[lo:hi].T, V[lo:hi].T, A[lo:hi].T, active)
            out[lo:hi] = t.transpose(2, 0, 1)
        return out

    # ------------------------------------------------------------------------------------------
    def torques(self, Q: np.ndarray, V: np.ndarray, A: np.ndarray) -> np.ndarray:
        """(N, nv) RNEA torques [N m] of (N, nv) q [rad], q̇ [rad/s], q̈ [rad/s²]."""
        return self._run(Q, V, A, ())[:, :, 0]

    def derivatives(self, Q, V, A, active: Sequence[int]):  # type: ignore[no-untyped-def]
        """τ (N, nv) and (N, nv, n) ∂τ/∂q, ∂τ/∂q̇, ∂τ/∂q̈ by the ``active`` v-indices (n of them).

        Exact (forward mode); ∂τ/∂q̈ is the columns of the mass matrix."""
        n = len(active)
        t = self._run(Q, V, A, tuple(active))
        return t[:, :, 0], t[:, :, 1:1 + n], t[:, :, 1 + n:1 + 2 * n], t[:, :, 1 + 2 * n:]


# ==============================================================================================
# Analytical first derivatives in the base frame (fewer operations than the tangent lanes)
# ==============================================================================================

def _c3(a, b, out=None, acc: bool = False):  # type: ignore[no-untyped-def]
    """a × b over the leading axis (3, …), into ``out`` if given (added to it with ``acc``)."""
    if out is None:
        out = np.empty(np.broadcast_shapes(a.shape, b.shape), np.result_type(a, b))
        acc = False
    for k, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        t = a[i] * b[j]
        t -= a[j] * b[i]
        if acc:
            out[k] += t
        else:
            out[k] = t
    return out


def _mcross(m, x):  # type: ignore[no-untyped-def]
    """Motion cross m × x, [v; ω] (6, B): [ω × v' + v × ω'; ω × ω']."""
    out = np.empty(np.broadcast_shapes(m.shape, x.shape), np.result_type(m, x))
    _c3(m[3:], x[:3], out[:3])
    _c3(m[:3], x[3:], out[:3], acc=True)
    _c3(m[3:], x[3:], out[3:])
    return out


def _fcross(m, f):  # type: ignore[no-untyped-def]
    """m ×* f for a motion m = [v; ω] and a force f = [f; n] (6, B): [ω × f; ω × n + v × f]."""
    out = np.empty(np.broadcast_shapes(m.shape, f.shape), np.result_type(m, f))
    _c3(m[3:], f[:3], out[:3])
    _c3(m[3:], f[3:], out[3:])
    _c3(m[:3], f[:3], out[3:], acc=True)
    return out


def _apply(mass, h1, IO, x):  # type: ignore[no-untyped-def]
    """Spatial inertia of parameters (mass, first moment h1 = m c, second moment about the origin
    IO (3, 3, B)) applied to a motion x = [v; ω] (6, B): [m v − h1 × ω; IO ω + h1 × v].  Linear in
    the parameters, so composite inertias (and their time derivatives) are sums of them."""
    v, w = x[:3], x[3:]
    out = np.empty((6,) + np.broadcast_shapes(h1.shape[1:], x.shape[1:]), np.result_type(h1, IO, x))
    _c3(w, h1, out[:3])  # −h1 × ω = ω × h1
    if mass is not None:
        out[:3] += mass * v
    ang = out[3:]
    np.multiply(IO[:, 0], w[0], out=ang)  # IO ω, written out (einsum is slow on complex arrays)
    ang += IO[:, 1] * w[1]
    ang += IO[:, 2] * w[2]
    _c3(h1, v, out[3:], acc=True)
    return out


def _vec_const(R, x):  # type: ignore[no-untyped-def]
    """R (3, 3, B) times a constant vector x (3,) → (3, B)."""
    out = R[:, 0] * x[0]
    out += R[:, 1] * x[1]
    out += R[:, 2] * x[2]
    return out


def _mat_const(R, C):  # type: ignore[no-untyped-def]
    """R (3, 3, B) times a constant matrix C (3, 3) → (3, 3, B)."""
    out = np.empty(R.shape, R.dtype)
    for k in range(3):
        out[:, k] = _vec_const(R, C[:, k])
    return out


def _dot(a, b):  # type: ignore[no-untyped-def]
    t = a[0] * b[0]
    for k in range(1, a.shape[0]):
        t += a[k] * b[k]
    return t


class AnalyticRnea(BatchRnea):
    """:class:`BatchRnea` with the first derivatives in closed form, in the base frame.

    Every quantity of the subtree of joint j moves rigidly with q_j, so its base-frame derivative
    by q_j is a cross product with the joint's screw S_j, and what does not move rigidly (the
    parent's velocity and acceleration) enters through w_j = S_j × v_λ(j) and
    ψ_j = S_j × a_λ(j) + v_λ(j) × w_j.  With the composite inertia Ȳ_i of the subtree of i, its
    time derivative dȲ_i/dt and its momentum H_i (all sums over the subtree: the inertia is linear
    in its parameters m, m c, I_O):

        ∂τ_i/∂q_j = S_i·(B̄_i w_j − Ȳ_i ψ_j)      (j ancestor of i or i itself)
                  = S_i·(S_j ×* F_j + B̄_j w_j − Ȳ_j ψ_j)   (j a descendant of i)
        ∂τ_i/∂q̇_j = −S_i·(B̄_k S_j + 2 Ȳ_k w_j),   k the deeper of i, j
        M_ij      = S_i·Ȳ_k S_j

    with B̄ x = −(dȲ/dt) x − x ×* H and F_j the subtree's force (B̄ = Ȳ[v×] − [v×*]Ȳ + ⟨h⟩
    summed; derivation in the module docstring's terms, checked against
    ``pin.computeRNEADerivatives`` in ``tests/mechanics/test_rnea_batch.py``).  Written for real
    or complex arrays (the complex step of :meth:`dtheta_derivatives` goes through it).
    """

    def __init__(self, model: pin.Model, gravity: np.ndarray | None = None) -> None:
        super().__init__(model, gravity)
        self.Rpl, self.ppl, self.mass, self.lever, self.Ic = [None], [None], [0.0], [None], [None]
        Q = [np.eye(3)]
        for i in range(1, model.njoints):
            Q.append(_frame_to_z(_axis(model.joints[i])))
        for i in range(1, model.njoints):
            P = pin.SE3(Q[self.parent[i]], np.zeros(3)).inverse() * model.jointPlacements[i] \
                * pin.SE3(Q[i], np.zeros(3))
            Y = model.inertias[i].se3Action(pin.SE3(Q[i], np.zeros(3)).inverse())
            self.Rpl.append(np.array(P.rotation))
            self.ppl.append(np.array(P.translation))
            self.mass.append(float(Y.mass))
            self.lever.append(np.array(Y.lever))
            self.Ic.append(np.array(Y.inertia))
        anc = [set() for _ in range(model.njoints)]
        for i in range(1, model.njoints):
            anc[i] = anc[self.parent[i]] | {i}
        self.anc = anc  # ancestors of i, i included (the base excluded)

    def _analytic(self, q, dq, ddq, cols: Sequence[int], gravity=None):  # type: ignore[no-untyped-def]
        """One block: (nv, B) q, q̇, q̈ → τ (nv, B) and (nv, n, B) ∂τ/∂q, ∂τ/∂q̇, M by the columns
        ``cols`` (v-indices); ``gravity`` [m/s²] in place of the model's."""
        nj = self.nj
        g = self.gravity if gravity is None else gravity
        B = dq.shape[1]
        # q: (nv, B), or a list of nv rows of which one may be complex (a complex step): the bodies
        # before that joint then stay real, the arithmetic turning complex where it reaches them
        dt = np.result_type(*[x.dtype for x in q], float)
        cs, sn = [np.cos(x) for x in q], [np.sin(x) for x in q]
        R: list = [None] * (nj + 1)
        p: list = [None] * (nj + 1)
        S: list = [None] * (nj + 1)
        vel: list = [None] * (nj + 1)
        acc: list = [None] * (nj + 1)
        R[0] = np.broadcast_to(np.eye(3)[:, :, None], (3, 3, B))
        p[0] = np.zeros((3, B))
        vel[0] = np.zeros((6, B))
        acc[0] = np.zeros((6, B))
        acc[0][:3] = -g[:, None]
        F: list = [None] * (nj + 1)
        H: list = [None] * (nj + 1)
        h1: list = [None] * (nj + 1)
        IO: list = [None] * (nj + 1)
        h1d: list = [None] * (nj + 1)
        IOd: list = [None] * (nj + 1)
        mc: list = [0.0] * (nj + 1)
        for i in range(1, nj + 1):
            par, iv = self.parent[i], self.idx_v[i]
            c, s = cs[iv], sn[iv]
            Rp = _mat_const(R[par], self.Rpl[i])
            Ri = np.empty((3, 3, B), np.result_type(c, Rp))
            Ri[:, 0] = c * Rp[:, 0] + s * Rp[:, 1]
            Ri[:, 1] = c * Rp[:, 1] - s * Rp[:, 0]
            Ri[:, 2] = Rp[:, 2]
            pi = p[par] + _vec_const(R[par], self.ppl[i])
            u = Ri[:, 2]
            Si = np.concatenate((_c3(pi, u), u))
            v = vel[par] + Si * dq[iv]
            a = acc[par] + Si * ddq[iv]
            if par > 0:  # v_i × S_i q̇_i = v_λ × S_i q̇_i (S × S = 0); v_λ = 0 on the base
                a += _mcross(vel[par], Si) * dq[iv]
            # body inertia in the base frame: parameters m, m c, I_O (about the origin)
            m = self.mass[i]
            com = pi + _vec_const(Ri, self.lever[i])
            T = _mat_const(Ri, self.Ic[i])
            Icw = T[:, None, 0] * Ri[None, :, 0]  # R Ic Rᵀ = Σ_k (R Ic)[:, k] R[:, k]ᵀ
            Icw += T[:, None, 1] * Ri[None, :, 1]
            Icw += T[:, None, 2] * Ri[None, :, 2]
            # I_O = Ic + m(|c|² 1 − c cᵀ)
            IOi = Icw - m * (com[:, None] * com[None])
            cc = m * _dot(com, com)
            for k in range(3):
                IOi[k, k] += cc
            hh = m * com
            # time derivatives (the body moves with v): ċ = v_lin + ω × c, İc = [ω]×Ic − Ic[ω]×,
            # d(m(|c|²1 − c cᵀ))/dt = m(2 c·ċ 1 − ċ cᵀ − c ċᵀ): with P = [ω]×Ic − m ċ cᵀ,
            # İ_O = P + Pᵀ + 2 m (c·ċ) 1
            w = v[3:]
            cdot = v[:3] + _c3(w, com)
            P = _c3(w[:, None], Icw)  # [ω]× Ic, column by column
            P -= m * (cdot[:, None] * com[None])
            IOd_i = P + P.transpose(1, 0, 2)
            cd = 2 * m * _dot(com, cdot)
            for k in range(3):
                IOd_i[k, k] += cd
            hmom = _apply(m, hh, IOi, v)
            f = _apply(m, hh, IOi, a) + _fcross(v, hmom)
            R[i], p[i], S[i], vel[i], acc[i] = Ri, pi, Si, v, a
            F[i], H[i], h1[i], IO[i], h1d[i], IOd[i], mc[i] = f, hmom, hh, IOi, m * cdot, IOd_i, m
        for i in range(nj, 0, -1):  # composites of the subtrees
            par = self.parent[i]
            if par > 0:
                F[par] = F[par] + F[i]
                H[par] = H[par] + H[i]
                h1[par] = h1[par] + h1[i]
                IO[par] = IO[par] + IO[i]
                h1d[par] = h1d[par] + h1d[i]
                IOd[par] = IOd[par] + IOd[i]
                mc[par] = mc[par] + mc[i]
        nv = self.nv
        tau = np.empty((nv, B), dt)
        YS: list = [None] * (nj + 1)
        BtS: list = [None] * (nj + 1)
        for i in range(1, nj + 1):
            tau[self.idx_v[i]] = _dot(S[i], F[i])
            ydS = _apply(None, h1d[i], IOd[i], S[i])
            YS[i] = _apply(mc[i], h1[i], IO[i], S[i])
            BtS[i] = -ydS + _fcross(S[i], H[i])
        jid = {self.idx_v[j]: j for j in range(1, nj + 1)}
        n = len(cols)
        Dq = np.zeros((nv, n, B), dt)
        Dv = np.zeros((nv, n, B), dt)
        Da = np.zeros((nv, n, B), dt)
        for b, col in enumerate(cols):
            j = jid[col]
            par = self.parent[j]
            if par > 0:
                w = _mcross(S[j], vel[par])
                psi = _mcross(S[j], acc[par]) + _mcross(vel[par], w)
            else:  # on the base: v_λ = 0
                w = np.zeros_like(S[j])
                psi = _mcross(S[j], acc[par])
            G = Bsum = Yw = None
            for i in range(1, nj + 1):
                r = self.idx_v[i]
                if j in self.anc[i]:  # j ⪯ i
                    Dq[r, b] = _dot(BtS[i], w) - _dot(YS[i], psi)
                    Dv[r, b] = -_dot(BtS[i], S[j]) - 2 * _dot(YS[i], w)
                    Da[r, b] = _dot(YS[i], S[j])
                elif i in self.anc[j]:  # j a descendant of i
                    if G is None:
                        Bw = -_apply(None, h1d[j], IOd[j], w) - _fcross(w, H[j])
                        G = _fcross(S[j], F[j]) + Bw - _apply(mc[j], h1[j], IO[j], psi)
                        Yw = _apply(mc[j], h1[j], IO[j], w)
                        Bsum = -_apply(None, h1d[j], IOd[j], S[j]) - _fcross(S[j], H[j]) + 2 * Yw
                    Dq[r, b] = _dot(S[i], G)
                    Dv[r, b] = -_dot(S[i], Bsum)
                    Da[r, b] = _dot(S[i], YS[j])
        return tau, Dq, Dv, Da

    def derivatives(self, Q, V, A, active: Sequence[int]):  # type: ignore[no-untyped-def]
        return self._run_analytic(Q, V, A, tuple(active), float)

    def _run_analytic(self, Q, V, A, active, dtype, gravity=None, step=None):  # type: ignore[no-untyped-def]
        """The closed form over blocks of samples; ``step`` = (v-index, h): q of that joint + i h."""
        N, nv, n = Q.shape[0], self.nv, len(active)
        tau = np.empty((N, nv), dtype)
        D = [np.empty((N, nv, n), dtype) for _ in range(3)]
        for lo in range(0, N, BLOCK):
            hi = min(N, lo + BLOCK)
            q = Q[lo:hi].T
            if step is not None:
                q = list(q)
                q[step[0]] = q[step[0]] + 1j * step[1]
            out = self._analytic(q, V[lo:hi].T, A[lo:hi].T, active, gravity)
            tau[lo:hi] = out[0].T
            for k in range(3):
                D[k][lo:hi] = out[1 + k].transpose(2, 0, 1)
        return (tau, *D)

    def dtheta_derivatives(self, Q, V, A, active: Sequence[int]):  # type: ignore[no-untyped-def]
        """∂/∂q_c of (τ, ∂τ/∂q, ∂τ/∂q̇, M) for each active c: four arrays (n, N, nv[, n]) (entry
        [c, j, a(, b)]); and the real (τ, ∂τ/∂q, ∂τ/∂q̇, M) at the point (or None).

        A joint on the fixed base (the swing leg's q1) turns the whole tree rigidly, so the loads
        depend on its angle only through the direction of gravity relative to the tree: the
        derivatives by it are the gravity part (v = a = 0) of τ and ∂τ/∂q at the gravity
        g' = −u × g (u its axis), M and ∂τ/∂q̇ none — one real pass, none when g ∥ u.  The other
        joints by complex step through the closed form (q_c + i h, h = 1e-30·(1 + max|q_c|):
        exact to round-off, no subtraction), one pass each, in which the bodies before joint c
        stay in real arithmetic."""
        active = tuple(active)
        n, N, nv = len(active), Q.shape[0], self.nv
        jid = {self.idx_v[j]: j for j in range(1, self.nj + 1)}
        d2 = [np.zeros((n, N, nv)), np.zeros((n, N, nv, n)), np.zeros((n, N, nv, n)),
              np.zeros((n, N, nv, n))]
        root = [c for c, iv in enumerate(active) if self.parent[jid[iv]] == 0]
        rest = [c for c in range(n) if c not in root]
        zero = np.zeros_like(V)
        for c in root:
            u = self.Rpl[jid[active[c]]][:, 2]
            g1 = -np.cross(u, self.gravity)
            if np.abs(g1).max() > 1e-14 * (1.0 + np.abs(self.gravity).max()):
                t, Dq, _, _ = self._run_analytic(Q, zero, zero, active, float, gravity=g1)
                d2[0][c], d2[1][c] = t, Dq
        base = None
        for c in rest:
            iv = active[c]
            h = COMPLEX_STEP * (1.0 + float(np.abs(Q[:, iv]).max()))
            out = self._run_analytic(Q, V, A, active, complex, step=(iv, h))
            for k_, x in enumerate(out):
                d2[k_][c] = x.imag / h
            if base is None:
                base = tuple(x.real for x in out)
        return tuple(d2), base
