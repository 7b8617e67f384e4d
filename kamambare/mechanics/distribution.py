"""Torque distributions of a support stage under the ``"thesis"`` and ``"grasp"`` contact models.

Both split, at one configuration of the closed chain, the generalized force
b = M a + h (RNEA, 22,) into joint torques τ (16,) and gripper wrenches λ (6g,)
(the surface's wrench on link 5 at A_l, frame ``leg{l}_A``):

    M a + h = Sᵀ τ + J_cᵀ λ          (the equations of motion; J_c the LOCAL
                                       frame Jacobians of leg{l}_A, 6g × 22)

Legs locked in the air hold their own rows (τ_j = b_j) in every model.

The thesis (:class:`ThesisDistribution`)
----------------------------------------
Ch. 3–4 couple a gripping leg to the platform through the *position of E only*:
the leg is a 3-joint chain (θ4, θ3, θ2) from the fixed link 5 to E, (3.7)–(3.8)
(J_q 3 × 3), the platform sees E move as v_E = [I Ω_F] ẋ_p, (3.12) (J_x1), the
virtual work (4.8) sums the torques τ_il over i = 2..4 only, and θ1 of a gripping
leg is passive (table 6.1: P = {θ1_1, θ1_3}).  On this model that is:

* the wrench the platform passes to link 2 through joint q1 has no moment at E —
  all three components (θ1 passive is the one along its axis; "position of E
  only" the two across it).  With F_E,l the RNEA wrench through joint q1 of leg l
  (``data.f``, joint frame, moment about E) and X*_l the dual action of ᴱM_A,
  this is (X*_l λ_l)_moment = (F_E,l)_moment: 3 rows per leg;
* the platform's own rows (free flyer): J_c,ffᵀ λ = b_ff: 6 rows (4.12);
* the six (3g) actuated torques τ = b_act − J_c,actᵀ λ.

(4.12)–(4.13): J_pᵀ τ = −F̂ with J_p = J_q⁻¹ J_x (4.9); J_p maps the platform's
virtual displacement to the *six actuated joints'*, so the pseudo-inverse
J_p^{+T} of (4.13) returns the least-squares, then *minimum-norm torque* vector.
That is the reading the text implies (``thesis_reading = "least_norm_torque"``):
the null space of J_pᵀ is τ = J_qᵀ f with f = (u, −u) along E1–E3, a squeeze
between the legs, and the pseudo-inverse picks its least-norm amount.  The
alternative, no internal force at E (the minimum-norm *force* at E, τ following
from it), is ``"least_force"`` — not what (4.13) says; kept to compare with
table 6.4 (docs/errata.md).

Departures from rigid-body truth (measured in ``info``):
* two point couplings at E1, E3 cannot carry a moment about the line E1–E3
  (J_p has rank 5 with two legs): the pseudo-inverse drops that component of the
  platform's load (``unbalanced``, N m) where the real θ1 joints carry it in
  bending;
* θ1 and the moments at E are zero by assumption: a rigid chain would let the
  joint q1 carry them (that is an admissible choice of λ, not a violation).

The grasp (:class:`GraspDistribution`)
--------------------------------------
The 6D weld with a bounded wrench (:func:`~kamambare.mechanics.contact.wrench_rows`):
per configuration the QP ("the distribution QP")

    min  Σ_j w_j τ_j² + ε ‖λ‖²      over x = (τ_g, λ)   (τ_g the grounded legs' joints)
    s.t. S_actᵀ τ_g + J_c,actᵀ λ = b_act                (equations of motion, active rows)
         lo ≤ C λ ≤ hi                                  (the grippers' bounds)

w_j = R_a (r/K_m)² (:func:`current_per_torque` — the one place the drive model
enters: i = r τ / K_m), so Σ w τ² = Σ R_a i² over *all* motors of the stage (the
locked legs' terms are constant and left out).  ε = ``lambda_regularisation`` ·
min w keeps the QP strictly convex where J_c loses rank (three level grips: rank
17 of 18) — no rank cut-off.  Per sample the active set of the previous one is tried
first: the KKT system on that set solved (one small LU), accepted when its point is
primal feasible and its multipliers have the right signs (the QP is strictly convex:
it is then the solution); the samples of a stage are tried in batches on one active set
(stacked LU), which accepts exactly the samples the one-by-one loop accepts.  Only when that guess fails is ProxSuite (dense, built once
per distribution, warm-started) called, and the active set it finds is then fixed and
the KKT system solved exactly ("polish").  On a fixed active set τ is affine in b and
smooth in J_c: :meth:`GraspDistribution.sensitivities` gives its exact derivatives
(implicit function theorem on the KKT system), for all samples at once.  A motion that
needs more wrench than allowed raises :class:`~kamambare.errors.LimitsError`
naming the stage, the leg, the component and the least excess (a second QP with
slacks).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
import proxsuite

from ..errors import LimitsError, NotConvergedError
from ..robot.params import DEFAULT, RobotParams
from .contact import ROW_NAMES, ContactSpec, normal_basis, wrench_rows

#: ProxSuite's semi-smooth Newton steps per outer iteration of a distribution QP (its default, 1 500,
#: lets one solve of max_iter outer iterations run 1.5 million steps).  Measured: the 29 865 solves of
#: the default plan, the turn-90 example and the contact tests took ≤ 28 steps each in all, so the bound
#: does not change a result; it bounds a solve (:mod:`kamambare.optimise.coupled` met one that ran > 10 min).
MAX_NEWTON_STEPS = 100


def current_per_torque(params: RobotParams = DEFAULT) -> float:
    """Motor current per joint-side torque [A/(N m)]: i = r τ / K_m (ideal gearbox).

    The drive model (gearbox efficiency, friction) plugs in here."""
    return params.gearbox.r / params.motor.K_m


def joule_weight(params: RobotParams = DEFAULT) -> float:
    """R_a (i/τ)² [W/(N m)²]: the Joule loss per squared joint torque."""
    return params.motor.R_a * current_per_torque(params) ** 2


@dataclass
class Layout:
    """Where a support chain's unknowns sit: the free flyer's and grounded legs'
    velocity indices (``active_v``), the grounded joints (``idx_v_joints``), and
    per grounded leg its q1 joint id, its frame A and its v indices."""

    grounded: tuple[int, ...]
    active_v: np.ndarray
    idx_v_joints: np.ndarray
    q1_joint: tuple[int, ...]
    frames: tuple[int, ...]
    leg_v: tuple[np.ndarray, ...]
    stage: str = "support"

    @classmethod
    def of(cls, chain) -> "Layout":  # type: ignore[no-untyped-def]
        legs = [chain.legs[g] for g in chain.grounded]
        return cls(tuple(chain.grounded), np.asarray(chain.active_v), np.asarray(chain.idx_v_joints),
                   tuple(li.joint_ids[0] for li in legs), tuple(li.frame_A for li in legs),
                   tuple(np.asarray(li.idx_v) for li in legs), chain.stage)


@dataclass
class Distributed:
    """τ (K, 16) [N m], λ (K, 6g) in the frames A, the worst residual of the
    equations of motion, and per-model information."""

    tau: np.ndarray
    lam: np.ndarray
    residual: float
    info: dict = field(default_factory=dict)


def e_wrenches(model: pin.Model, data: pin.Data, layout: Layout) -> np.ndarray:
    """(g, 6) the RNEA wrench through joint q1 of each grounded leg (joint frame,
    moment about E) — read from ``data.f`` after :func:`pinocchio.rnea` with no
    external force."""
    return np.array([data.f[j].vector for j in layout.q1_joint])


def e_dual_actions(model: pin.Model, data: pin.Data, layout: Layout) -> np.ndarray:
    """(g, 6, 6) X*_l: a wrench at A_l (frame A) expressed at E_l (joint q1's
    frame); needs ``data.oMi`` current (forwardKinematics: rnea does not update it)."""
    out = []
    for j, f in zip(layout.q1_joint, layout.frames):
        fr = model.frames[f]
        oMA = data.oMi[fr.parentJoint] * fr.placement
        out.append((data.oMi[j].actInv(oMA)).toDualActionMatrix())
    return np.array(out)


_LOCKED: dict = {}


def _locked(layout: Layout, nv: int) -> np.ndarray:
    """The v indices of the joints not in a grounded leg (legs in the air: they hold)."""
    return locked_v(layout.idx_v_joints, nv)


def locked_v(idx_v_joints, nv: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The v indices in 6..nv−1 not among ``idx_v_joints`` (the grounded legs' joints), ascending,
    cached per (joints, nv): the joints of the legs in the air, which hold."""
    key = (tuple(int(i) for i in idx_v_joints), nv)
    if key not in _LOCKED:
        g = set(key[0])
        _LOCKED[key] = np.array([i for i in range(6, nv) if i not in g], dtype=int)
    return _LOCKED[key]


def lstsq_factors(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A stack of least-squares problems A_k x = b_k (A (K, m, n)) factorised once: (U, σ⁺, Vᵀ) of
    the thin SVDs, σ⁺ = 1/σ above ``numpy.linalg.lstsq``'s cut-off max(m, n) ε σ_max and 0 below, so
    that :func:`lstsq_apply` gives lstsq's minimum-norm solution for every k at once."""
    U, sv, Vt = np.linalg.svd(A, full_matrices=False)
    cut = np.finfo(float).eps * max(A.shape[1:]) * sv[:, :1]
    return U, np.where(sv > cut, 1.0 / np.where(sv > cut, sv, 1.0), 0.0), Vt


def lstsq_apply(U: np.ndarray, sinv: np.ndarray, Vt: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x (K, n) = V σ⁺ Uᵀ b_k for b (K, m), from :func:`lstsq_factors`."""
    return np.einsum("kji,kj->ki", Vt, np.einsum("kij,ki->kj", U, b) * sinv)


class _KKTInverse:
    """Solves with a stack of KKT matrices K = [H, Eᵀ; E, 0] (k, s, s), H = J_gᵀJ_g + εI positive
    definite (λ_min(H) ≥ ε), E (k, s − m6, m6) the rows below it: the pseudo-inverse with singular
    values at or below ``rcond`` times the largest cut off (what ``numpy.linalg.lstsq(…, rcond)``
    returns).

    K's small singular values are of order λ_min(H) ≥ ε (on the null space of E) and
    σ_min(E)²/‖H‖ (across it).  Where both lie ``margin`` times above the cut-off — ε ≥ margin ·
    rcond · ‖K‖∞ and σ_min(E)² ≥ margin · rcond · ‖K‖∞² (‖K‖∞ ≥ σ_max(K) ≥ ‖H‖) — the cut removes
    nothing and the pseudo-inverse is the inverse: solved by batched LU, the same to round-off at
    a seventh of the cost.  Otherwise (a degenerate active set: rows of E dependent, K singular;
    or a badly scaled K) by SVD."""

    margin: float = 100.0

    def __init__(self, K: np.ndarray, m6: int, eps: float, rcond: float) -> None:
        self.K = K
        E = K[:, m6:, :m6]
        EEt = E @ E.transpose(0, 2, 1)
        norm = np.abs(K).sum(axis=2).max(axis=1)  # ‖K‖∞
        cut = self.margin * rcond * norm
        # σ_min(E)² ≥ cut ‖K‖∞: where E Eᵀ − cut ‖K‖∞ I has a Cholesky factor for every sample (the
        # usual case: a seventh of eigvalsh's cost), else by the smallest eigenvalues.  The same
        # decision as the eigenvalue test except where σ_min(E)² is within round-off of the bar
        # (≈ ε ‖E Eᵀ‖ of it: the factorisation and eigvalsh round differently), where either may be
        # taken — not bit for bit there, and harmless: the bar is ``margin`` = 100 times the cut-off,
        # so both sides of it are solved correctly (tested at 0.5× and 2× the bar)
        try:
            np.linalg.cholesky(EEt - (cut * norm)[:, None, None] * np.eye(EEt.shape[1]))
            big = np.ones(len(K), dtype=bool)
        except np.linalg.LinAlgError:
            big = np.linalg.eigvalsh(EEt)[:, 0] >= cut * norm  # σ(E)², ascending
        lu = (eps >= cut) & big
        self.lu = np.flatnonzero(lu)
        self._by_svd(np.flatnonzero(~lu), rcond)
        self.rcond = rcond

    def _by_svd(self, rows: np.ndarray, rcond: float) -> None:
        self.svd = rows
        if rows.size:
            self.U, sv, self.Vt = np.linalg.svd(self.K[rows])
            self.sinv = np.where(sv > rcond * sv[:, :1], 1.0 / np.where(sv > 0, sv, 1.0), 0.0)

    def apply(self, R: np.ndarray) -> np.ndarray:
        """K⁺ R for R (k, s, c)."""
        out = np.empty(R.shape)
        if self.lu.size:
            try:
                out[self.lu] = np.linalg.solve(self.K[self.lu], R[self.lu])
            except np.linalg.LinAlgError:  # exactly singular after all: every sample by SVD
                self.lu = self.lu[:0]
                self._by_svd(np.arange(len(self.K)), self.rcond)
        if self.svd.size:
            out[self.svd] = self.Vt.transpose(0, 2, 1) @ (self.sinv[:, :, None]
                                                          * (self.U.transpose(0, 2, 1) @ R[self.svd]))
        return out


class ThesisDistribution:
    """The thesis's load path (see the module text): (4.8) over i = 2..4, θ1 passive,
    coupling at E by force only, (4.13) as a pseudo-inverse."""

    #: relative singular-value threshold of (4.13)'s pseudo-inverse (the rank loss
    #: with two legs is structural: the moment about E1–E3, exactly zero singular value)
    pinv_rtol: float = 1e-9
    needs_e_wrench = True

    def __init__(self, layout: Layout, spec: ContactSpec) -> None:
        self.layout = layout
        self.reading = spec.thesis_reading
        g = len(layout.grounded)
        self.g = g
        # actuated: q2..q4 of each grounded leg (positions in v)
        self.act_v = np.array([i for lv in layout.leg_v for i in lv[1:]], dtype=int)
        self.q1_v = np.array([lv[0] for lv in layout.leg_v], dtype=int)
        self._grips: tuple | None = None  # (the model, per leg (q1 joint, frame A's joint, its placement))

    def dual_actions(self, model: pin.Model, data: pin.Data) -> np.ndarray:
        """:func:`e_dual_actions` with the frames' parent joints and placements read from the model
        once (the same products, the same numbers; ≈ 11 against 16 µs a sample)."""
        if self._grips is None or self._grips[0] is not model:
            lay = self.layout
            self._grips = (model, [(j, model.frames[f].parentJoint, model.frames[f].placement.copy())
                                   for j, f in zip(lay.q1_joint, lay.frames)])
        oMi = data.oMi
        return np.array([oMi[j].actInv(oMi[p] * P).toDualActionMatrix() for j, p, P in self._grips[1]])

    def solve(self, J: np.ndarray, B: np.ndarray, FE: np.ndarray, XE: np.ndarray,
              active: object = None) -> Distributed:
        """J (6g, nv) at one configuration; B (K, nv); FE (K, g, 6) and XE (g, 6, 6)
        from :func:`e_wrenches` / :func:`e_dual_actions`."""
        g, nv = self.g, J.shape[1]
        K = B.shape[0]
        # the load path's own constraint, exact: no moment at E (θ1 passive, E a point
        # coupling): E_m λ = e_m, 3 rows per leg, full rank; λ = λ0 + Y μ (μ ~ the forces at E)
        Em = np.zeros((3 * g, 6 * g))
        for l in range(g):
            Em[3 * l:3 * l + 3, 6 * l:6 * l + 6] = XE[l][3:6]
        em = FE[:, :, 3:6].reshape(K, 3 * g)
        U, s, Vt = np.linalg.svd(Em)
        lam0 = em @ ((Vt[:3 * g].T / s) @ U.T).T
        Y = Vt[3 * g:].T  # (6g, 3g): the wrenches at A with no moment at E
        # (4.12) the platform's rows, solved by (4.13)'s pseudo-inverse: least squares (the
        # moment about E1–E3 two point couplings cannot carry is dropped), then the reading's
        # least norm over the squeeze
        P = J[:, :6].T @ Y  # (6, 3g)
        pr = B[:, :6] - lam0 @ J[:, :6]
        U, s, Vt = np.linalg.svd(P)
        r = int(np.sum(s > self.pinv_rtol * s[0]))
        mu_p = pr @ ((Vt[:r].T / s[:r]) @ U[:, :r].T).T
        lam_p = lam0 + mu_p @ Y.T
        Z = Y @ Vt[r:].T  # (6g, k): the internal (squeeze) wrenches
        Ja = J[:, self.act_v]  # (6g, 3g)
        tau_p = B[:, self.act_v] - lam_p @ Ja
        if Z.shape[1]:
            if self.reading == "least_norm_torque":  # (4.13): min ‖τ‖ over the squeeze
                G = -(Ja.T @ Z)  # τ = τ_p + G z
                rhs = tau_p
            else:  # "least_force": min Σ‖F_E‖² (no internal force at E)
                XL = np.zeros((3 * g, 6 * g))
                for l in range(g):
                    XL[3 * l:3 * l + 3, 6 * l:6 * l + 6] = XE[l][0:3]
                G = -(XL @ Z)
                rhs = FE[:, :, 0:3].reshape(K, 3 * g) - lam_p @ XL.T
            z = -np.linalg.lstsq(G, rhs.T, rcond=None)[0].T
            lam = lam_p + z @ Z.T
        else:
            lam = lam_p
        tau = np.zeros((K, 16))
        locked = _locked(self.layout, nv)
        tau[:, locked - 6] = B[:, locked]
        tau[:, self.act_v - 6] = B[:, self.act_v] - lam @ Ja
        tau[:, self.q1_v - 6] = 0.0  # passive (table 6.1)
        res = B.copy()
        res[:, 6:] -= tau
        res -= lam @ J
        unbalanced = np.abs(pr - (lam - lam0) @ J[:, :6]).max(axis=1)
        return Distributed(tau, lam, float(np.abs(res).max()),
                           {"unbalanced": unbalanced, "rank": r, "residual_rows": np.abs(res).max(axis=0)})


    def solve_configurations(self, Js: np.ndarray, B: np.ndarray, FE: np.ndarray, XE: np.ndarray,
                             geometry: dict | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
        """(τ (K, 16) [N m], λ (K, 6g) [N, N m: each grip's force, then moment], the geometry):
        :meth:`solve` for K samples each at its own configuration, all at once — Js (K, 6g, nv) the
        samples' J_c, B (K, nv) = RNEA(q, v, a) [N on the platform's linear coordinates, N m on the
        others], FE (K, g, 6) the wrenches through each grounded leg's q1 [N, N m], XE (K, g, 6, 6)
        the dual actions X*_l (its moment-from-force block in m, the rest dimensionless) — by batched SVDs (the same steps; the final least squares by the SVD with
        numpy's ``lstsq`` cut-off, max(m, n) ε of the largest singular value: equal to :meth:`solve`
        to round-off, tested).  Samples whose (4.13) ranks differ are solved in groups of one rank.
        The SVDs depend on the configurations alone (J_c, X*_l): ``geometry``, returned by a call
        at the same configurations, skips them (the same numbers)."""
        g, nv = self.g, Js.shape[2]
        K = B.shape[0]
        geo = self._geometry(Js, XE) if geometry is None else geometry
        em = FE[:, :, 3:6].reshape(K, 3 * g)
        # λ0 = Em⁺ e_m, Y the wrenches at A with no moment at E (Em's null space)
        lam0 = np.einsum("kji,kj->ki", geo["V0"], np.einsum("kij,ki->kj", geo["U0"], em) / geo["s0"])
        Y = geo["Y"]
        pr = B[:, :6] - np.einsum("kc,kcf->kf", lam0, Js[:, :, :6])
        Ja = geo["Ja"]
        lam = np.empty((K, 6 * g))
        for ks, Uk, sk, Vk, Z, Ug, sinv, Vg, XL in geo["groups"]:
            mu = np.einsum("kji,kj->ki", Vk, np.einsum("kij,ki->kj", Uk, pr[ks]) / sk)
            lam_p = lam0[ks] + np.einsum("kcj,kj->kc", Y[ks], mu)
            if Z.shape[2]:
                if self.reading == "least_norm_torque":
                    rhs = B[ks][:, self.act_v] - np.einsum("kc,kca->ka", lam_p, Ja[ks])
                else:
                    rhs = FE[ks][:, :, 0:3].reshape(len(ks), 3 * g) - np.einsum("kc,kjc->kj", lam_p, XL)
                z = -lstsq_apply(Ug, sinv, Vg, rhs)
                lam[ks] = lam_p + np.einsum("kcj,kj->kc", Z, z)
            else:
                lam[ks] = lam_p
        tau = np.zeros((K, 16))
        locked = _locked(self.layout, nv)
        tau[:, locked - 6] = B[:, locked]
        tau[:, self.act_v - 6] = B[:, self.act_v] - np.einsum("kc,kca->ka", lam, Ja)
        tau[:, self.q1_v - 6] = 0.0  # passive (table 6.1)
        return tau, lam, geo

    def _geometry(self, Js: np.ndarray, XE: np.ndarray) -> dict:
        """:meth:`solve_configurations`' factors at K configurations: Em's SVD, Y, (4.12)'s
        P = J_ffᵀ Y and its SVD, the rank groups with their squeeze wrenches Z and the SVD of the
        least-squares matrix G of the reading."""
        g = self.g
        K = len(Js)
        Em = np.zeros((K, 3 * g, 6 * g))
        for l in range(g):
            Em[:, 3 * l:3 * l + 3, 6 * l:6 * l + 6] = XE[:, l, 3:6]
        U, sv, Vt = np.linalg.svd(Em)
        Y = Vt[:, 3 * g:].transpose(0, 2, 1)  # (K, 6g, 3g)
        P = Js[:, :, :6].transpose(0, 2, 1) @ Y  # (K, 6, 3g)
        U2, s2, Vt2 = np.linalg.svd(P)
        rank = np.sum(s2 > self.pinv_rtol * s2[:, :1], axis=1)
        Ja = Js[:, :, self.act_v]  # (K, 6g, 3g)
        groups = []
        for r in np.unique(rank):
            ks = np.flatnonzero(rank == r)
            Vk = Vt2[ks]
            Z = Y[ks] @ Vk[:, r:].transpose(0, 2, 1)  # (k, 6g, 3g − r): the internal (squeeze) wrenches
            Ug = sinv = Vg = XL = None
            if Z.shape[2]:
                if self.reading == "least_norm_torque":  # (4.13): min ‖τ‖ over the squeeze
                    G = -(Ja[ks].transpose(0, 2, 1) @ Z)
                else:  # "least_force": min Σ‖F_E‖² (no internal force at E)
                    XL = np.zeros((len(ks), 3 * g, 6 * g))
                    for l in range(g):
                        XL[:, 3 * l:3 * l + 3, 6 * l:6 * l + 6] = XE[ks, l, 0:3]
                    G = -(XL @ Z)
                Ug, sinv, Vg = lstsq_factors(G)
            groups.append((ks, U2[ks][:, :, :r], s2[ks][:, :r], Vk[:, :r], Z, Ug, sinv, Vg, XL))
        return {"U0": U, "s0": sv, "V0": Vt[:, :3 * g], "Y": Y, "Ja": Ja, "groups": groups}


class GraspDistribution:
    """The 6D weld with bounded gripper wrenches, τ the minimum of Σ R_a i² (see the
    module text).  Build once per stage (the QP and the wrench rows); ``grip_rotations``
    are the grip frames' ᵒR_A (constant on the manifold: the grips are welded)."""

    lambda_regularisation: float = 1e-8
    #: a multiplier above this (relative to the largest) marks its bound active
    active_tol: float = 1e-9
    #: allowed excess of a bound by the polished solution [N, N m]
    bound_tol: float = 1e-7
    #: :meth:`solve_active`'s windows of guesses end where the last call's active sets changed
    #: (``window_margin`` samples on) instead of doubling from 16: the same samples accepted, the
    #: same numbers (the windows are batches), fewer samples solved past a miss; False: doubling
    predicted_windows: bool = True
    window_margin: int = 2
    needs_e_wrench = False

    def __init__(self, layout: Layout, spec: ContactSpec, grip_rotations, normal_world,
                 params: RobotParams = DEFAULT) -> None:
        self.layout = layout
        self.spec = spec
        g = len(layout.grounded)
        self.g = g
        self.ng = len(layout.idx_v_joints)
        self.n = self.ng + 6 * g
        self.n_eq = len(layout.active_v)
        self.w = joule_weight(params)
        blocks = [wrench_rows(spec, normal_basis(np.asarray(R), normal_world)) for R in grip_rotations]
        self.C = np.zeros((8 * g, self.n))
        self.lo = np.concatenate([b[1] for b in blocks])
        self.hi = np.concatenate([b[2] for b in blocks])
        for l, (C, _, _) in enumerate(blocks):
            self.C[8 * l:8 * l + 8, self.ng + 6 * l:self.ng + 6 * l + 6] = C
        self.H = np.diag(np.r_[np.full(self.ng, 2 * self.w), np.full(6 * g, 2 * self.lambda_regularisation * self.w)])
        self._Hinv = 1.0 / np.diag(self.H)
        self.qp = proxsuite.proxqp.dense.QP(self.n, self.n_eq, 8 * g)
        self.qp.settings.eps_abs = 1e-10
        self.qp.settings.eps_rel = 0.0
        self.qp.settings.max_iter = 1000
        self.qp.settings.max_iter_in = MAX_NEWTON_STEPS
        self.qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
        self._built = False
        self._warm: tuple | None = None
        self.stats = {"qp_solves": 0, "qp_iterations": 0, "kkt_guesses": 0}
        self._last_act: tuple | None = None  # the last active set found (the next guess)
        self._prev_acts: list | None = None  # the last call's active sets, sample by sample (its windows)
        self._uniform = False  # the last call's samples all on the guessed active set
        BIG = 1e20
        self._lo_ps = np.where(np.isfinite(self.lo), self.lo, -BIG)
        self._hi_ps = np.where(np.isfinite(self.hi), self.hi, BIG)

    def _A(self, J: np.ndarray) -> np.ndarray:
        av = self.layout.active_v
        A = np.zeros((self.n_eq, self.n))
        A[6:, :self.ng] = np.eye(self.ng)
        A[:, self.ng:] = J[:, av].T
        return A

    def solve(self, J: np.ndarray, B: np.ndarray, FE: object = None, XE: object = None,
              active: object = None) -> Distributed:
        """J (6g, nv); B (K, nv).  ``active`` (K lists of (row, side)) fixes the active
        set (for derivatives); otherwise the QP finds it."""
        return self.solve_samples(np.broadcast_to(J, (B.shape[0],) + J.shape), B, active)

    def solve_samples(self, Js: np.ndarray, B: np.ndarray, active: object = None) -> Distributed:
        """As :meth:`solve`, each sample k at its own configuration: Js (K, 6g, nv), B (K, nv).

        Sample by sample as in the module text (the previous sample's active set first, ProxSuite
        where that guess fails), computed in batches: the current active set is tried on a window
        of the samples still to do at once (:meth:`_guesses`, one batched KKT solve), the samples
        before the first failure are accepted (exactly what the sample-by-sample loop accepts: the
        guess changes only at a failure), the failing one is solved by ProxSuite, and so on."""
        K, nv = B.shape
        X, acts = self.solve_active(Js, B[:, self.layout.active_v], active)
        tau = np.zeros((K, 16))
        locked = _locked(self.layout, nv)
        tau[:, locked - 6] = B[:, locked]
        tau[:, self.layout.idx_v_joints - 6] = X[:, :self.ng]
        lam = X[:, self.ng:]
        res = B.copy()
        res[:, 6:] -= tau
        res -= np.einsum("kc,kcv->kv", lam, Js)
        return Distributed(tau, lam, float(np.abs(res).max()), {"active": acts})

    def solve_active(self, Js: np.ndarray, Ba: np.ndarray, active: object = None,
                     solutions: list | None = None):  # type: ignore[no-untyped-def]
        """(X (K, n) = (τ_g, λ) per sample, the K active sets) for the equations' active rows
        Ba (K, n_eq) at Js (K, 6g, nv): what :meth:`solve_samples` distributes.  ``solutions``
        (a list, filled in place to K entries): each sample's KKT solution s = (λ, ν) on its active
        set (:meth:`_kkt_systems`), which :meth:`sensitivities` takes instead of solving again."""
        K = len(Ba)
        X = np.empty((K, self.n))
        acts: list = [None] * K
        sols: list = [None] * K
        if active is not None:
            groups: dict = {}
            for k in range(K):
                groups.setdefault(tuple(active[k]), []).append(k)
            for act, ks in groups.items():
                ks = np.asarray(ks)
                x, _, sol = self._polish_samples(Js[ks], Ba[ks], act)
                X[ks] = x
                for i, k in enumerate(ks):
                    acts[k] = active[k]
                    sols[k] = sol[i]
        else:
            # the first window: every sample when the last call's samples all took the guess (one
            # batch instead of 16, 32, 64, …: the cycles' stages keep one active set throughout),
            # else 16, doubling while the guess holds.  With ``predicted_windows`` and a last call of
            # as many samples, a window instead ends where the last call's samples stopped taking
            # the guess (``window_margin`` samples on): the SQP's iterates move the switches of the
            # active set by a sample or two, so the miss is most often inside that window and the
            # samples after it are not solved for nothing (the windows are only batches: each
            # sample's KKT solve is the same whatever batch it is in, tested bit for bit)
            k, window = 0, (K if self._uniform else 16)
            solves = self.stats["qp_solves"]
            prev = self._prev_acts if self.predicted_windows and self._prev_acts is not None \
                and len(self._prev_acts) == K else None
            predicted, chatter = prev is not None, False
            while k < K:
                if self._last_act is not None:
                    stop, kind = min(K, k + window), "doubling"
                    if predicted and chatter:  # (a run missed at its first sample: the sets alternate
                        # here, sample by sample; a short window)
                        stop, kind = min(K, k + 1 + self.window_margin), "short"
                    elif predicted:
                        # the last call's run of this active set at k, or starting a few samples on (its
                        # switch moved earlier), to where it ended + margin; no run near k: the last call
                        # took another set here, a miss expected at k
                        p, guess = k, self._last_act
                        while p < min(K, k + 1 + self.window_margin) and prev[p] != guess:
                            p += 1
                        q = p
                        while p < K and prev[p] == guess:
                            p += 1
                        kind = "run" if p > q else "miss"
                        stop = min(K, (p if p > q else k) + 1 + self.window_margin)
                    x, ok, sol = self._guesses(Js[k:stop], Ba[k:stop], self._last_act)
                    good = int(np.argmin(ok)) if not ok.all() else len(ok)
                    X[k:k + good] = x[:good]
                    acts[k:k + good] = [self._last_act] * good
                    sols[k:k + good] = list(sol[:good])
                    self.stats["kkt_guesses"] += good
                    k += good
                    window = 2 * window if good == len(ok) else 16
                    if good == len(ok) and kind != "doubling":  # (held past the prediction: 8, doubling)
                        window = 8
                    predicted = prev is not None and good < len(ok)  # (after a miss: predicted again)
                    chatter = good == 0 and kind in ("run", "short")
                    if k == K or good == len(ok):
                        continue
                act = self._qp(self._A(Js[k]), Ba[k], k, Js[k])[1]
                self._last_act = act
                x, _, sol = self._polish_samples(Js[k:k + 1], Ba[k:k + 1], act)
                X[k] = x[0]
                acts[k] = act
                sols[k] = sol[0]
                k += 1
            self._uniform = self.stats["qp_solves"] == solves
            self._prev_acts = acts
        if solutions is not None:
            solutions[:] = sols
        return X, acts

    def _outcome(self, qp, A: np.ndarray, b: np.ndarray, *warm: np.ndarray):  # type: ignore[no-untyped-def]
        """Solve ``qp`` (from ``warm`` = (x, y, z) when given), count it, and return (x, y, z, the
        excess over the wrench rows (m,), the equality residual)."""
        qp.solve(*warm)
        self.stats["qp_solves"] += 1
        self.stats["qp_iterations"] += qp.results.info.iter
        x, y, z = qp.results.x.copy(), qp.results.y.copy(), qp.results.z.copy()
        Cx = self.C @ x
        return x, y, z, np.maximum(Cx - self.hi, self.lo - Cx), float(np.abs(A @ x - b).max())

    def _qp(self, A: np.ndarray, b: np.ndarray, k: int, J: np.ndarray | None = None):  # type: ignore[no-untyped-def]
        qp = self.qp
        if not self._built:
            qp.init(self.H, np.zeros(self.n), A, b, self.C, self._lo_ps, self._hi_ps)
            self._built = True
        else:
            qp.update(A=A, b=b)
        # (the warm start is the last sample ProxSuite solved, which may lie many samples back now
        # that the previous active set is tried first; a failure from it is solved again cold below)
        x, y, z, excess, eq = self._outcome(qp, A, b, *(self._warm or ()))
        if qp.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED or excess.max() > 1e-6 \
                or eq > 1e-6:
            # once more from a cold start on this sample's data: the reused solver, updated and warm
            # started from another sample, reports PROXQP_PRIMAL_INFEASIBLE on QPs a fresh solve
            # solves in a few iterations (seen on turning and crossing strokes, the gait generator's)
            qp.init(self.H, np.zeros(self.n), A, b, self.C, self._lo_ps, self._hi_ps)
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
            x, y, z, excess, eq = self._outcome(qp, A, b)
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
            if qp.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
                # and once by a solver that has seen no other sample (seen: the reused one, re-initialised,
                # still called a turn stroke's first sample primal infeasible; a new one solves it)
                qp = proxsuite.proxqp.dense.QP(self.n, self.n_eq, self.C.shape[0])
                qp.settings.eps_abs, qp.settings.eps_rel, qp.settings.max_iter = 1e-10, 0.0, 10000
                qp.settings.max_iter_in = MAX_NEWTON_STEPS
                qp.init(self.H, np.zeros(self.n), A, b, self.C, self._lo_ps, self._hi_ps)
                x, y, z, excess, eq = self._outcome(qp, A, b)
        if qp.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED or excess.max() > 1e-6 \
                or eq > 1e-6:
            return None, self._infeasible(A, b, k, J)
        self._warm = (x, y, z)
        zmax = max(float(np.abs(z).max()), 1e-300)
        act = tuple((i, 1 if z[i] > 0 else -1) for i in range(len(z))
                    if abs(z[i]) > self.active_tol * max(zmax, 1.0))
        return x, act

    def _polish(self, J: np.ndarray, b: np.ndarray, act) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
        """The KKT solution x = (τ_g, λ) with the active rows as equalities (exact, affine in b),
        and the active rows' multipliers ν (upper bound: ν ≥ 0 at the optimum; lower: ν ≤ 0).

        The joint rows of the equations of motion give τ_g = b_g − J_gᵀλ; what is left is
        min w ‖b_g − J_gᵀλ‖² + ε w ‖λ‖² s.t. J_ffᵀλ = b_ff and the active rows, a KKT
        system in λ alone (6g + 6 + active, :meth:`_kkt_systems`), solved by LU (least squares
        if singular).  One weight w for all motors (identical motors and gearboxes): a
        per-joint drive model makes it J_g W J_gᵀ and J_g W b_g, W = diag(w_j)."""
        x, nu, _ = self._polish_samples(J[None], b[None], act)
        return x[0], nu[0]

    def _guesses(self, Js: np.ndarray, Ba: np.ndarray, act):  # type: ignore[no-untyped-def]
        """(x (K, n), ok (K,), s (K, 6g + 6 + active)): per sample the KKT point of ``act`` (the
        previous sample's active set), whether it is the sample's QP solution — primal feasible
        (every bound within ``bound_tol``) with multipliers of the right signs: the QP is strictly
        convex, so it is then its unique solution — and the KKT system's solution s = (λ, ν).
        Js (K, 6g, nv), Ba (K, n_eq) the equations' active rows."""
        x, nu, sol = self._polish_samples(Js, Ba, act)
        ok = np.ones(len(x), dtype=bool)
        if nu.shape[1]:
            sides = np.array([sd for _, sd in act], dtype=float)
            scale = np.maximum(1.0, np.abs(nu).max(axis=1))
            ok &= ~np.any(sides * nu < -1e-9 * scale[:, None], axis=1)
        Cx = self._bound_rows(x)
        ok &= ~(np.any(Cx > self.hi + self.bound_tol, axis=1) | np.any(Cx < self.lo - self.bound_tol, axis=1))
        return x, ok, sol

    def _bound_rows(self, x: np.ndarray) -> np.ndarray:
        """C x per sample (K, rows) by one small product a sample, the same floats whatever K: ``x @ C.T``
        is a gemv for one row and a gemm for more, which round differently (≈ 1e-15), so a window's
        bound test — and the active set accepted at a tie — would depend on how the samples were batched."""
        return (self.C @ x[:, :, None])[:, :, 0]

    def _polish_samples(self, Js: np.ndarray, Ba: np.ndarray, act):  # type: ignore[no-untyped-def]
        """:meth:`_polish` for K samples on one active set (batched LU; a sample whose system is
        singular by least squares, as there): x (K, n), ν (K, active), and the KKT system's
        solution s = (λ, ν_ff, ν) (K, 6g + 6 + active)."""
        Kmat, rhs, Jg, bg, m6 = self._kkt_systems(Js, Ba, act)
        try:
            sol = np.linalg.solve(Kmat, rhs[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            sol = np.empty_like(rhs)
            for k in range(len(rhs)):
                try:
                    sol[k] = np.linalg.solve(Kmat[k], rhs[k])
                except np.linalg.LinAlgError:
                    sol[k] = np.linalg.lstsq(Kmat[k], rhs[k], rcond=None)[0]
        lam = sol[:, :m6]
        return np.concatenate([bg - (Jg @ lam[:, :, None])[:, :, 0], lam], axis=1), sol[:, m6 + 6:], sol

    def _kkt_systems(self, Js: np.ndarray, Ba: np.ndarray, act):  # type: ignore[no-untyped-def]
        """(Kmat (K, s, s), rhs (K, s), Jg (K, ng, 6g), bg (K, ng), m6): :meth:`_polish`'s KKT system in
        λ for K samples on one active set, Js (K, 6g, nv), Ba (K, n_eq) (s = 6g + 6 + active)."""
        ng = self.ng
        Jg = Js[:, :, self.layout.idx_v_joints].transpose(0, 2, 1)  # (K, ng, 6g)
        Jff = Js[:, :, self.layout.active_v[:6]]  # (K, 6g, 6) = J_ffᵀᵀ
        bg = Ba[:, 6:]
        rows = [i for i, _ in act]
        K, m6 = len(Js), Jg.shape[2]
        s = m6 + 6 + len(rows)
        Kmat = np.zeros((K, s, s))
        JtJ = Jg.transpose(0, 2, 1) @ Jg
        JtJ[:, np.arange(m6), np.arange(m6)] += self.lambda_regularisation
        Kmat[:, :m6, :m6] = JtJ
        Kmat[:, :m6, m6:m6 + 6] = Jff
        Kmat[:, m6:m6 + 6, :m6] = Jff.transpose(0, 2, 1)
        if rows:
            Cr = self.C[rows, ng:]
            Kmat[:, :m6, m6 + 6:] = Cr.T
            Kmat[:, m6 + 6:, :m6] = Cr
        rhs = np.empty((K, s))
        rhs[:, :m6] = (Jg.transpose(0, 2, 1) @ bg[:, :, None])[:, :, 0]
        rhs[:, m6:m6 + 6] = Ba[:, :6]
        rhs[:, m6 + 6:] = [self.hi[i] if sd > 0 else self.lo[i] for i, sd in act]
        return Kmat, rhs, Jg, bg, m6

    def sensitivities(self, Js: np.ndarray, Ba: np.ndarray, acts, dJ: np.ndarray, dB: np.ndarray,  # type: ignore[no-untyped-def]
                      solutions: list | None = None) -> np.ndarray:
        """(K, ng, p) the derivatives of the grounded joints' τ_g along p directions for K samples,
        each with its active set ``acts[k]`` held: Js (K, 6g, nv) and Ba (K, n_eq) (the equations'
        active rows) at the points, dJ (K, p_J, 6g, nv) the derivatives of J_c along the first
        p_J ≤ p directions (zero along the others), dB (K, n_eq, p) those of b along all p.

        The polished distribution solves K(J) s = r(J, b), s = (λ, ν) (:meth:`_polish`); with
        the active set fixed it is smooth, and (implicit function theorem)
        δs = K⁻¹ (δr − δK s), δτ_g = δb_g − δJ_g λ − J_g δλ, where
        K = [J_gᵀJ_g + εI, Eᵀ; E, 0], E = [J_ffᵀ; C_active], r = [J_gᵀ b_g; b_ff; bounds]
        (C, the bounds and so δE's C rows are constant: the grips are welded).  K⁻¹ is the
        pseudo-inverse with a cut-off (1e-12 relative, by SVD, as least squares): on a degenerate
        active set (rows dependent with the platform's equations, seen on turning strokes) K is
        singular in the multipliers, while the primal part (λ, τ) is unique (the QP is strictly
        convex): the minimum-norm solve keeps it exact.  Samples sharing an active set are
        solved as one batch.  ``solutions``: the samples' KKT solutions s on their active sets
        from :meth:`solve_active` (the same systems solved by the same batched LU, so the same
        numbers), used where the whole batch is solved by LU instead of solving for s again."""
        K, _, p = dB.shape
        pJ = dJ.shape[1]
        gv, ffv = self.layout.idx_v_joints, self.layout.active_v[:6]
        out = np.empty((K, self.ng, p))
        groups: dict = {}
        for k, act in enumerate(acts):
            groups.setdefault(tuple(act), []).append(k)
        for act, ks in groups.items():
            ks = np.asarray(ks)
            Kmat, rhs, Jg, bg, m6 = self._kkt_systems(Js[ks], Ba[ks], act)
            pinv = _KKTInverse(Kmat, m6, self.lambda_regularisation, 1e-12)
            known = solutions is not None and not pinv.svd.size
            if known:  # (the LU solve of solve_active, the same matrices: the same numbers)
                sol = np.array([solutions[k] for k in ks])
            else:
                sol = pinv.apply(rhs[:, :, None])[:, :, 0]
            o = self._sensitivity_batch(pinv, sol, Jg, bg, dJ[ks], dB[ks], m6, pJ, gv, ffv)
            if known and not pinv.lu.size:  # (an LU failed after all: every sample by SVD, as without)
                sol = pinv.apply(rhs[:, :, None])[:, :, 0]
                o = self._sensitivity_batch(pinv, sol, Jg, bg, dJ[ks], dB[ks], m6, pJ, gv, ffv)
            out[ks] = o
        return out

    @staticmethod
    def _sensitivity_batch(pinv, sol, Jg, bg, dJk, dBk, m6, pJ, gv, ffv):  # type: ignore[no-untyped-def]
        """:meth:`sensitivities` for one batch of samples on one active set, from its KKT
        solutions ``sol`` = (λ, ν): δτ_g (k, ng, p)."""
        p = dBk.shape[2]
        lam, nu = sol[:, :m6], sol[:, m6:]
        dJg = dJk[:, :, :, gv].transpose(0, 1, 3, 2)  # (k, pJ, ng, 6g)
        dJff = dJk[:, :, :, ffv].transpose(0, 1, 3, 2)  # (k, pJ, 6, 6g)
        dbg = dBk[:, 6:]  # (k, ng, p)
        JgT = Jg.transpose(0, 2, 1)
        DL = np.einsum("kpgc,kc->kgp", dJg, lam)  # δJ_g λ (k, ng, pJ)
        resid = bg - (Jg @ lam[:, :, None])[:, :, 0]  # b_g − J_g λ
        R = np.zeros((len(sol), pinv.K.shape[1], p))
        # δr − δK s, per direction
        R[:, :m6] = JgT @ dbg
        R[:, :m6, :pJ] += (np.einsum("kpgc,kg->kcp", dJg, resid) - JgT @ DL
                           - np.einsum("kpfc,kf->kcp", dJff, nu[:, :6]))
        R[:, m6:m6 + 6] = dBk[:, :6]
        R[:, m6:m6 + 6, :pJ] -= np.einsum("kpfc,kc->kfp", dJff, lam)
        ds = pinv.apply(R)
        o = dbg - Jg @ ds[:, :m6]
        o[:, :, :pJ] -= DL
        return o

    def kkt_residuals(self, J: np.ndarray, b: np.ndarray, x: np.ndarray) -> dict:
        """The KKT conditions of the distribution QP at x (for tests): stationarity
        ‖H x + Aᵀy + Cᵀz‖ with y, z by least squares over the active rows, the sign
        of z, primal feasibility and complementarity."""
        A = self._A(J)
        ba = b[self.layout.active_v]
        Cx = self.C @ x
        tol = 1e-7
        up = np.flatnonzero(Cx >= self.hi - tol)
        dn = np.flatnonzero(Cx <= self.lo + tol)
        G = np.vstack([A, self.C[up], self.C[dn]])
        mult = np.linalg.lstsq(G.T, -(self.H @ x), rcond=None)[0]
        y = mult[:A.shape[0]]
        zu = mult[A.shape[0]:A.shape[0] + len(up)]
        zd = mult[A.shape[0] + len(up):]
        stat = self.H @ x + G.T @ mult
        return {"stationarity": float(np.abs(stat).max()), "equality": float(np.abs(A @ x - ba).max()),
                "bound_excess": float(max(0.0, np.max(np.maximum(Cx - self.hi, self.lo - Cx)))),
                "dual_sign": float(max(0.0, -min(np.r_[zu, -zd, 0.0]))), "y": y}

    def _piqp_active_set(self, A: np.ndarray, b: np.ndarray):  # type: ignore[no-untyped-def]
        """The active set of this sample's QP by PIQP (dense interior point), for the QPs ProxSuite
        wrongly calls primal infeasible (seen: a turn stroke's SQP trial point, feasible with a
        margin of ≈ 1 N m, with a degenerate optimal active set — the two legs' bending rows and
        the platform's equations dependent); None when PIQP fails too."""
        import piqp

        solver = piqp.DenseSolver()
        st = solver.settings
        st.eps_abs, st.eps_rel, st.max_iter, st.verbose = 1e-10, 0.0, 500, False
        solver.setup(self.H, np.zeros(self.n), A, b, self.C, self.lo, self.hi,
                     np.full(self.n, -np.inf), np.full(self.n, np.inf))
        if not str(solver.solve()).endswith("PIQP_SOLVED"):
            return None
        z = solver.result.z_u - solver.result.z_l
        zmax = max(float(np.abs(z).max()), 1.0)
        return tuple((i, 1 if z[i] > 0 else -1) for i in range(len(z)) if abs(z[i]) > 1e-7 * zmax)

    def _infeasible(self, A: np.ndarray, b: np.ndarray, k: int, J: np.ndarray | None = None):  # type: ignore[no-untyped-def]
        """Raise LimitsError with the least excess over the bounds (a QP with slacks s ≥ 0:
        lo − s ≤ C λ ≤ hi + s, min ‖s‖² first)."""
        n, m = self.n, self.C.shape[0]
        H = np.zeros((n + m, n + m))
        H[:n, :n] = 1e-9 * self.H
        H[n:, n:] = 2.0 * np.eye(m)
        Aeq = np.hstack([A, np.zeros((A.shape[0], m))])
        C = np.vstack([np.hstack([self.C, -np.eye(m)]), np.hstack([self.C, np.eye(m)]),
                       np.hstack([np.zeros((m, n)), np.eye(m)])])
        BIG = 1e20
        lo = np.r_[np.full(m, -BIG), self._lo_ps, np.zeros(m)]
        hi = np.r_[self._hi_ps, np.full(m, BIG), np.full(m, BIG)]
        qp = proxsuite.proxqp.dense.QP(n + m, A.shape[0], 3 * m)
        qp.settings.eps_abs = 1e-9
        qp.settings.max_iter_in = MAX_NEWTON_STEPS
        qp.init(H, np.zeros(n + m), Aeq, b, C, lo, hi)
        qp.solve()
        s = qp.results.x[n:]
        i = int(np.argmax(s))
        if s[i] <= 1e-7:  # feasible after all: the first QP stopped short, not the grasp
            # (seen at a bound's edge: a turn stroke's SQP trial point that needs the bending bound
            # to 1e-8; ProxSuite calls it primal infeasible, cold or new) — the active set from the
            # slack QP's point, repaired on the KKT system, is the QP's solution when it settles
            act = None if J is None else self._piqp_active_set(A, b)
            if act is not None:
                self.stats["piqp_rescues"] = self.stats.get("piqp_rescues", 0) + 1
                return act
            raise NotConvergedError(
                f"the distribution QP did not converge at sample {k + 1} (status "
                f"{self.qp.results.info.status}), though the bounds admit a solution", stage=self.layout.stage)
        leg = self.layout.grounded[i // 8]
        comp = ROW_NAMES[i % 8]
        unit = "N m" if i % 8 >= 5 else "N"
        raise LimitsError(
            f"the motion needs more wrench from gripper leg{leg} than the grasp allows: its {comp} exceeds "
            f"its bound by at least {s[i]:.4g} {unit} (sample {k + 1}; the bound less contact.tracking_margin; "
            f"bounds in [contact])",
            stage=self.layout.stage, leg=leg, component=comp)


def make_distribution(chain, spec: ContactSpec):  # type: ignore[no-untyped-def]
    """The distribution of ``spec.model`` for a :class:`SupportChain` (None for "weld":
    the chain's own minimum-norm distribution)."""
    if spec.model == "weld":
        return None
    layout = Layout.of(chain)
    if spec.model == "thesis":
        return ThesisDistribution(layout, spec)
    normal = chain.surface_normal
    if normal is None:  # no surface given: the surface is normal to gravity
        normal = -np.asarray(chain.model.gravity.linear, float)
        normal = normal / np.linalg.norm(normal)
    return GraspDistribution(layout, spec, [G.rotation for G in chain.grip], normal, chain.params)
