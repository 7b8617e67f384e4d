"""The optimiser's load for a support stage (the closed chain seen from its independent joints).

:class:`SupportLoad` evaluates the same closed-chain model as
:meth:`SupportChain.load <kamambare.mechanics.closed_chain.SupportChain.load>` (its
``reference_load`` is exactly that slow path, kept for tests) but fast:

Positions
    Warm starts: the last call's per-sample configurations q_k, tangents N_k,
    Jacobians and independent values θ_k are kept.  Samples whose θ did not
    change keep them as they are; the others continue from q_k to θ in sub-steps
    of at most ``warm_step`` = 0.1 rad (the first SQP / fixed-point iterates move
    θ by 0.3 rad) with a second-order predictor q ⊕ (N Δ + ½ a_d(q, N Δ)) (a_d the
    drift acceleration of the velocity N Δ; first order for steps ≤ 1e-3) and
    Newton on the dependents, all samples at once (one Pinocchio pass per
    iteration, batched linear algebra), to a tighter tolerance than the chain's
    (1e-14, or until the residual stops falling).  When a sample does not
    converge, or its correction leaves the predicted branch (> 0.05 in any
    coordinate), the whole call falls back to the chain's own continuation from
    q_start (the reference behaviour), sample by sample.

One configuration, one Jacobian
    In the free-flyer's tangent space (v), with joint independents: J_c(q)
    (6g × 22: the LOCAL frame Jacobians J_A, equal to the chain's Jlog6·J_A on
    the manifold), the tangent N = [I; −J_dep⁻¹ J_ind] (so v = N θ̇; the same N
    as the chain's chart, cond(J_dep) = cond(K_d), checked against cond_max),
    the drift a_d with J_c a_d = −J̇_c v, a_d[ind] = 0 (so a = N θ̈ + a_d), and
    the minimum-weighted-norm distribution τ_g = W⁻¹Cᵀ(CW⁻¹Cᵀ)⁻¹Qᵀ b_active with
    Q an orthonormal basis of ker J_c,active (QR of N_active; the distribution
    does not depend on the basis) and b = M a + h (RNEA).  One
    computeJointJacobians per configuration feeds the residual, N, the drift and
    the distribution.

Derivatives
    ∂τ/∂θ̈ = S P M N exactly (τ is affine in θ̈).
    ∂τ/∂θ̇ = S P (∂rnea/∂v + M ∂a_d/∂v) N exactly, ∂a_d,dep/∂v = −J_dep⁻¹ ∂γ/∂v
    (computeRNEADerivatives, getFrameAccelerationDerivatives).  Friction (4.26),
    when on, adds S P diag(γ) N (its viscous part; the Coulomb step has no
    derivative).  At fixed q, τ is a quadratic polynomial in θ̇ (the drift and
    h − g are quadratic forms in v = N θ̇), which ``weighted_hessian_exact`` uses.
    ∂τ/∂θ (exact, ``theta_derivative = "exact"``): the chain rule along the
    tangent t_j = N e_j through J (Pinocchio's frame velocity derivatives
    ∂(J u)/∂q for u = N e_i and a_d), the drift (frame acceleration derivatives),
    RNEA (computeRNEADerivatives) and the distribution operator.  The
    alternative ``"fd"``: central differences along the tangent, q ⊕ (±h N e_j),
    h = 1e-5, *without* a position re-solve (the closed-chain torque extends
    smoothly off the manifold, and a curve that leaves it by O(h²) changes the
    central difference by O(h²) only).  Either way no Newton noise enters (the
    reference's central differences through Newton solves at 1e-12 carry
    ≈ 1e-12 / 1e-6 of it).

Contact models "thesis" and "grasp" (mechanics.distribution)
    The chain's ``contact_distribution`` replaces the minimum-norm operator S P:
    per sample b = M a + h (RNEA; with the wrenches through the joints q1 for the
    thesis) is handed to the distribution.  Its map from b to τ is linear (the
    thesis's pseudo-inverse) or affine on a fixed active set (the grasp's QP).
    The grasp (``contact_derivative = "exact"``, the default): with the base
    point's active sets held, τ_g solves the linear KKT system K(J_c) s = r(J_c, b)
    of :meth:`GraspDistribution.sensitivities`; its derivative along x_j is
    K⁻¹(δr − δK s) (implicit function theorem) with δb from the weld's chain rule
    (computeRNEADerivatives, the frame velocity / acceleration derivatives: ∂b/∂θ
    along the tangent, ∂b/∂θ̇, ∂b/∂θ̈ = M N) and δJ_c from the frame Jacobian
    time variation along t_j — exact, one KKT factorisation a sample.  The thesis
    (and ``"fd"``): central differences with the active sets held: in θ̈ exact
    (τ affine in θ̈), in θ̇ exact (quadratic), in θ along the tangent
    (``theta_step``, O(h²), as ``"fd"`` above).

Closed forms (``kinematics = "closed_form"``; per kernel from the call's size where it pays: ``closed_form_min``,
``jacobians_min``, ``integrate_min``)
    The closure's residual and J_c by composing the joints' placements along each leg
    (:meth:`_fk_jacobians`), q ⊕ v (:meth:`_integrate`), and the drift γ, ∂γ/∂v, (∂γ/∂q) t and
    δJ_c from J_c alone by motion cross products along each leg's chain (:meth:`_chain_terms`),
    for all samples at once in numpy, in place of Pinocchio's passes a sample.  Exact to round-off
    (tested against those passes); each has a fixed cost a call and pays from its own sample count
    on (γ and the derivative terms from ≈ 50, J_c from ≈ 160, q ⊕ v from ≈ 320: docs/speed.md,
    support round), but none below ``closed_form_min`` = 500: the plans do not absorb their
    round-off (the drive default's adaptive grid came out another with them on from 64), so the
    cycles' calls (N ≤ 400) are Pinocchio's, bit for bit main's.

Dependent joints
    Every call also gives the dependent joints' (the grounded legs' other joints)
    τ_d, θ̇_d = (N θ̇)_d, θ̈_d = (N θ̈ + a_d)_d (:class:`DependentSeries`), and
    :meth:`load` their derivatives in x (exact under the grasp; central
    differences, as above, under the weld and the thesis): the optimiser counts
    their motors' loss.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin

from ..errors import ClosureError, InputError, SingularityError
from ..robot.model import JOINT_NAMES
from .closed_chain import CHECK_TOL, PLATFORM_COORDS, SupportChain, SupportTrajectory
from .distribution import (
    e_dual_actions,
    e_wrenches,
    locked_v,
    lstsq_apply,
    lstsq_factors,
)
from .loads import DependentSeries, LoadSeries, mirror_upper
from .rnea_batch import _c3  # (a × b over the leading axis of length 3)

_LOCAL = pin.ReferenceFrame.LOCAL


class _GroundedTree(NamedTuple):
    """The grounded sub-tree of :meth:`SupportLoad._reduced`: the model with the legs in the air locked."""

    model: Any  # pin.Model (buildReducedModel)
    data: Any  # its pin.Data
    iq: np.ndarray  # (nq_r,) its q coordinates in the whole model's
    iv: np.ndarray  # (nv_r,) its v coordinates (= SupportLoad.active_v)
    frames: list  # the grip frames' ids in it
    iq_locked: np.ndarray  # the locked joints' q coordinates (whole model)
    q_locked: np.ndarray  # ... and their values (q_start)
    grip_slices: list  # (frame id, J_c's rows of that grip)
    grip_frames: list  # (the grip's inverse placement, frame id)


class SupportLoad:
    """The optimiser's load for a support stage: the independent joints' share
    of the closed chain's minimum-norm torque distribution (4.13), with exact
    ∂τ/∂θ, ∂τ/∂θ̇, ∂τ/∂θ̈ along the manifold (see the module text).
    ``distribution`` as in :meth:`SupportChain.inverse_dynamics`.  ``stats``
    counts calls, Newton passes and fallbacks to the continuation from q_start.
    """

    #: central-difference step along the tangent for ∂τ/∂θ [rad]
    theta_step: float = 1e-5
    #: difference step for ∂τ/∂θ̇ [rad/s] (exact for a quadratic: only round-off)
    dtheta_step: float = 1.0
    #: Newton tolerance on ‖r‖∞ of the warm-started solve (tighter than the chain's)
    newton_tol: float = 1e-14
    #: largest correction from the prediction [rad or m] before the branch is distrusted
    max_correction: float = 0.05
    #: largest change of an independent coordinate per warm-start sub-step [rad]
    warm_step: float = 0.1
    #: "exact" (chain rule through Pinocchio's kinematic / RNEA derivatives) or "fd"
    #: (central differences along the tangent)
    theta_derivative: str = "exact"
    #: under a contact model with a KKT sensitivity (the grasp): "exact" (implicit function
    #: theorem on the distribution's KKT system) or "fd" (central differences, active set held)
    contact_derivative: str = "exact"
    #: the closure's kinematics — its residual and J_c (:meth:`_fk_jacobians`), q ⊕ v
    #: (:meth:`_integrate`), the grip frames' drift γ, its derivatives and δJ_c (:meth:`_chain_terms`)
    #: — "closed_form" (numpy, all samples at once) or "pinocchio" (its passes a sample at a time:
    #: the reference, tested equal to round-off); read when the load is built
    kinematics: str = "closed_form"
    #: fewest samples in a call for any closed form (below it the call is Pinocchio's, bit for bit
    #: main's: the cycles' N ≤ 400).  Each kernel pays from fewer (measured, docs/speed.md,
    #: support round: γ and the derivative pass's terms (:meth:`_chain_terms`) from ≈ 50, J_c from
    #: ≈ 160, q ⊕ v from ≈ 320), but the plans do not absorb their round-off: with them on from 64 /
    #: 160 / 320 the drive default's adaptive grid (three N = 100 drive plans that crawl to their
    #: stop) came out another, and its stage I 1.2e-3 from main's in energy, for no CPU gained
    closed_form_min: int = 500
    #: fewest samples (with ``closed_form_min``) for the closure's residual and J_c in closed form
    #: (:meth:`_fk_jacobians`: a fixed ≈ 1.1 ms and ≈ 3.6 µs a sample against Pinocchio's ≈ 13 µs).
    #: Below ``closed_form_min`` (500) at the packaged values, so they decide nothing there (a call of
    #: ≥ 500 samples passes both): they matter only where ``closed_form_min`` is lowered below them
    #: (the tests do, to 0), kept as the kernels' own break-evens
    jacobians_min: int = 160
    #: fewest samples (with ``closed_form_min``) for q ⊕ v in closed form (:meth:`_integrate`:
    #: ≈ 0.2 ms fixed against ≈ 1.4 µs a sample); as ``jacobians_min``, inactive at the packaged
    #: ``closed_form_min``
    integrate_min: int = 320
    #: within a closed-form call, fewest rows for the closure's residual, J_c and q ⊕ v by the
    #: closed forms (Newton's last steps on a few samples: Pinocchio's passes a sample cost less)
    batch_min: int = 24
    #: the closure's residual and J_c (:meth:`_jacobians`) and the drift (:meth:`_drift`) by
    #: Pinocchio's passes on the grounded sub-tree (:meth:`_reduced`) where it applies: the same
    #: operations on the grip frames' chains, so the same numbers bit for bit (tested); the drift at
    #: ≈ 0.85 of the cost, the Jacobian pass at about the same (its call cheaper, the scatter back into
    #: 22 columns as dear: docs/speed.md, "Session 10: supportload"); False: on the whole model
    reduced_kinematics: bool = True
    #: the grasp's values from its distribution alone (``solve_active``, not ``solve_samples``' 16
    #: torques, λ and residual), and :meth:`_tangents` not computed again for the J_c it was last
    #: given (the derivatives at the point whose values were just taken): the same numbers; False:
    #: both computed (the reference)
    lean_values: bool = True

    def __init__(self, chain: SupportChain, distribution: str = "min_norm") -> None:
        self.chain = chain
        self.joint_names = tuple(chain.independent)
        self.distribution = distribution
        if any(n in PLATFORM_COORDS for n in chain.independent):
            raise InputError("SupportLoad needs joint independents, not platform coordinates", stage=chain.stage)
        m = chain.model
        self.model = m
        self.data = m.createData()
        self.n = len(chain.independent)
        self.ind_v = np.array([6 + JOINT_NAMES.index(nm) for nm in chain.independent], dtype=int)
        self.active_v = np.asarray(chain.active_v, dtype=int)
        self.dep_v = np.array([i for i in self.active_v if i not in set(self.ind_v)], dtype=int)
        # positions inside the active set
        pos = {int(i): k for k, i in enumerate(self.active_v)}
        self.ind_a = np.array([pos[int(i)] for i in self.ind_v], dtype=int)
        self.dep_a = np.array([pos[int(i)] for i in self.dep_v], dtype=int)
        self.jg_a = np.arange(6, chain.n_act)  # grounded joints inside the active set
        self.cols = chain.independent_torque_columns()
        # the dependent joints: the grounded legs' joints that are not independent (their
        # motors follow the closure; their currents count in the stage's loss)
        g_cols = [int(i) - 6 for i in chain.idx_v_joints]
        self.dep_cols = np.array([c for c in g_cols if c not in set(self.cols.tolist())], dtype=int)
        self.dep_names = tuple(JOINT_NAMES[c] for c in self.dep_cols)
        self.dep_g = np.array([g_cols.index(c) for c in self.dep_cols], dtype=int)
        self.dep_vj = 6 + self.dep_cols  # their velocity indices
        # the independent joints inside the grounded-joint block (rows of τ_g)
        self.ind_g = np.array([list(chain.idx_v_joints).index(i) for i in self.ind_v], dtype=int)
        W = chain._weights(distribution)
        self.Winv_g = 1.0 / W[chain.idx_v_joints - 6]
        self.frames = list(chain.frames)
        self.grip_inv = list(chain.grip_inv)
        self._grip_inv_rt = [(G.rotation.copy(), G.translation.copy()) for G in self.grip_inv]
        self.n_con = chain.n_con
        # the grip-row tables of the per-sample Pinocchio loops (each grip frame, its six rows of
        # J_c / γ / the residual; with its placement's inverse): built once here, not per call
        rows = [slice(6 * c, 6 * c + 6) for c in range(len(self.frames))]
        self._grip_rows = list(zip(self.frames, rows))
        self._grip_inv_rows = list(zip(self.grip_inv, self.frames, rows))
        self._chains = self._chain_columns()
        js = [m.joints[j] for j in range(1, m.njoints)]
        self._flat = bool(self.kinematics == "closed_form" and js and js[0].shortname() == "JointModelFreeFlyer" and js[0].idx_q == 0
                          and js[0].idx_v == 0 and all(j.nq == 1 and j.nv == 1 and j.idx_q == j.idx_v + 1
                                                       for j in js[1:]))
        self._fk = self._fk_chains()
        self._cf = self._cf_jac = self._cf_int = False
        self.clear_cache()
        self.stats = {"calls": 0, "fallbacks": 0, "cold_fallbacks": 0, "newton_iterations": 0, "handed_over": 0}
        self.contact = getattr(chain, "contact_distribution", None)

    # -- the grounded sub-tree ------------------------------------------------------------
    def _reduced(self, Q: np.ndarray):  # type: ignore[no-untyped-def]
        """The :class:`_GroundedTree` of the model with the legs in the air locked at q_start (``pin.buildReducedModel``: their bodies
        welded to the platform, which carries them), or None where that does not hold (a leg in
        the air that moves in ``Q``, none in the air).  The derivative passes run on it: the same
        numbers for every row and column the load uses (the active ones: the platform and the
        grounded legs' joints; Q, N, v and a vanish on the locked legs' coordinates), at about half
        the cost on the default stages (nv 14 instead of 22: computeRNEADerivatives 17 → 9.5 µs)."""
        if not hasattr(self, "_red"):
            m = self.model
            keep = {int(i) for i in self.active_v}
            lock = [j for j in range(1, m.njoints) if m.joints[j].nv == 1 and m.joints[j].idx_v not in keep]
            self._red = None
            if lock and len(keep) == m.nv - len(lock):
                mr = pin.buildReducedModel(m, lock, self.chain.q_start)
                iq, iv = [], []
                for j in range(1, mr.njoints):
                    jf = m.joints[m.getJointId(mr.names[j])]
                    iq += range(jf.idx_q, jf.idx_q + jf.nq)
                    iv += range(jf.idx_v, jf.idx_v + jf.nv)
                iq_l = np.array([m.joints[j].idx_q for j in lock], dtype=int)
                if list(iv) == [int(i) for i in self.active_v] and mr.nv == len(iv):
                    fr = [mr.getFrameId(m.frames[f].name) for f in self.frames]
                    self._red = _GroundedTree(mr, mr.createData(), np.array(iq, dtype=int), np.array(iv, dtype=int),
                                              fr, iq_l, self.chain.q_start[iq_l].copy(),
                                              [(f, slice(6 * c, 6 * c + 6)) for c, f in enumerate(fr)],
                                              list(zip(self.grip_inv, fr)))
        red = self._red
        if red is None or not np.array_equal(Q[:, red.iq_locked],
                                             np.broadcast_to(red.q_locked, (len(Q), len(red.q_locked)))):
            return None
        return red

    # -- configurations: q ⊕ v for all samples at once ---------------------------------------
    def _integrate(self, Q: np.ndarray, V: np.ndarray) -> np.ndarray:
        """(K, nq) q ⊕ v, what ``pin.integrate`` gives a sample at a time, for all K at once where
        the model is a free flyer at q 0–6 / v 0–5 followed by one-dof joints (q_j = v_j + 1;
        :func:`_integrate_free_flyer` for the base, q + v for the joints); else Pinocchio's."""
        if not (self._flat and self._cf_int) or len(Q) < self.batch_min:
            m, integrate = self.model, pin.integrate
            out = np.empty(Q.shape)
            for k, (q, v) in enumerate(zip(Q, V)):
                out[k] = integrate(m, q, v)
            return out
        out = np.empty_like(Q)
        out[:, 7:] = Q[:, 7:] + V[:, 6:]
        out[:, :7] = _integrate_free_flyer(Q[:, :7], V[:, :6])
        return out

    # -- the closure's residual and Jacobian for all samples at once ----------------------------
    def _fk_chains(self):  # type: ignore[no-untyped-def]
        """Per grip frame the data :meth:`_fk_jacobians` composes — the free flyer's joint
        placement, then per revolute joint on the way (v column, placement R, p, unit axis), the
        frame's placement on its joint — or None where the chain is not a free flyer followed by
        revolute joints (RX, RY, RZ, unaligned), or ``kinematics`` is not "closed_form"."""
        if self._chains is None or not self._flat:
            return None
        m = self.model
        axes = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}
        out = []
        for f in self.frames:
            fr = m.frames[f]
            sup = list(m.supports[fr.parentJoint])[1:]
            joints = []
            for j in sup[1:]:
                name = m.joints[j].shortname()
                if name in axes:
                    a = np.array(axes[name])
                elif name == "JointModelRevoluteUnaligned":
                    a = np.asarray(m.joints[j].extract().axis, float).copy()
                else:
                    return None
                P = m.jointPlacements[j]
                a = a / np.linalg.norm(a)
                A = _hat(a[None])[0]
                PR = P.rotation.copy()  # P R(a, q) = P + sin q P â + (1 − cos q) P â² (Rodrigues)
                joints.append((m.joints[j].idx_v, (PR[:, :, None], (PR @ A)[:, :, None], (PR @ A @ A)[:, :, None]),
                               P.translation.copy()[:, None], a[:, None]))
            P0 = m.jointPlacements[sup[0]]
            out.append(((P0.rotation.copy(), P0.translation.copy()), joints,
                        (fr.placement.rotation.copy(), fr.placement.translation.copy())))
        return out

    def _fk_jacobians(self, Q: np.ndarray):  # type: ignore[no-untyped-def]
        """(R (K, 6g), J (K, 6g, nv)): :meth:`_jacobians`' residuals log6(G⁻¹ ᵒM_A) and LOCAL grip
        frame Jacobians, computed for all K configurations at once by composing the joints'
        placements along each leg (ᵒM_i = ᵒM_λ(i) · P_i · R(a_i, q_i); column i of the frame's
        LOCAL Jacobian is the joint's twist (0, a_i) carried to the frame, ᶠX_i (0, a_i); the free
        flyer's six columns ᶠX_base) — what Pinocchio's computeJointJacobians, getFrameJacobian and
        log6 give a sample at a time, to round-off."""
        K = Q.shape[0]
        nv = self.model.nv
        R = np.empty((K, self.n_con))
        JT = np.zeros((self.n_con, nv, K))  # (J with the samples last)
        # (rotations (3, 3, K), vectors (3, K): the samples on the last axis, every product a few
        # whole-array operations)
        Rq = _quat_matrix(Q[:, 3:7]).transpose(1, 2, 0)
        pq = Q[:, :3].T
        for c, ((P0R, P0p), joints, (FR, Fp)) in enumerate(self._fk):
            Rbase = _mm(P0R[:, :, None], Rq)  # ᵒM_base = P_0 · M(q_ff)
            pbase = P0p[:, None] + _mv(P0R[:, :, None], pq)
            Ro, po = Rbase, pbase
            places = []
            for iv, (P, PA, PAA), Pp, a in joints:
                po = po + _mv(Ro, Pp)  # ᵒM_λ · P_i · R(a, q) (a revolute joint moves no origin)
                qi = Q[:, iv + 1]
                Ro = _mm(Ro, P + PA * np.sin(qi) + PAA * (1.0 - np.cos(qi)))
                places.append((iv, Ro, po, a))
            pf = po + _mv(Ro, Fp[:, None])
            Rf = _mm(Ro, FR[:, :, None])  # ᵒM_A
            RfT = Rf.transpose(1, 0, 2)
            r0, r3 = 6 * c, 6 * c + 3
            # the free flyer's block: Ad(ᶠM_base), ᶠM_base = ᵒM_A⁻¹ ᵒM_base
            Rfb = _mm(RfT, Rbase)
            pfb = _mv(RfT, pbase - pf)
            JT[r0:r3, :3] = Rfb
            JT[r3:r3 + 3, 3:6] = Rfb
            for j in range(3):
                JT[r0:r3, 3 + j] = _c3(pfb, Rfb[:, j])
            for iv, Ri, pi, a in places:  # ᶠX_i (0, a): (p_fi × R_fi a, R_fi a)
                w = _mv(RfT, _mv(Ri, a))
                JT[r0:r3, iv] = _c3(_mv(RfT, pi - pf), w)
                JT[r3:r3 + 3, iv] = w
            GR, Gp = self._grip_inv_rt[c]
            R[:, r0:r0 + 6] = _log6(_mm(GR[:, :, None], Rf).transpose(2, 0, 1), (Gp[:, None] + _mv(GR[:, :, None], pf)).T)
        return R, np.ascontiguousarray(JT.transpose(2, 0, 1))

    # -- the grip frames' kinematics in closed form ------------------------------------------
    def _chain_columns(self):  # type: ignore[no-untyped-def]
        """Per grip frame the v columns of its leg's joints from the platform to the grip, in
        chain order, or None where :meth:`_chain_terms`' closed form does not apply (a root that
        is not a free flyer at v 0–5, a joint on the way that is not one-dof)."""
        if self.kinematics != "closed_form":
            return None
        m = self.model
        out = []
        for f in self.frames:
            sup = list(m.supports[m.frames[f].parentJoint])[1:]  # (the universe first)
            if not sup or m.joints[sup[0]].nv != 6 or m.joints[sup[0]].idx_v != 0 \
                    or any(m.joints[j].nv != 1 for j in sup[1:]):
                return None
            out.append([m.joints[j].idx_v for j in sup[1:]])
        if len({len(c) for c in out}) != 1:
            return None
        return np.array(out, dtype=int)

    def _chain_terms(self, J: np.ndarray, V: np.ndarray, X: np.ndarray | None = None):  # type: ignore[no-untyped-def]
        """The grip frames' drift and its derivatives from their LOCAL Jacobians J (K, 6g, nv)
        alone, in closed form for all samples at once (what :meth:`_drift`, Pinocchio's frame
        Jacobian time variation and its frame acceleration derivatives give, to round-off):

        along the chain platform → joint 1 → … → grip (the free flyer's six columns one block
        b = 0, each joint one block, U_b = J_b v_b its share of the frame's LOCAL twist, W_b =
        Σ_(b'>b) U_b' the share of the blocks after it, P_b = Σ_(b'<b) U_b' of those before;
        × the motion cross product), the frame Jacobian's variation along a velocity t is
        δJ_b = −(Σ_(b'>b) J_b' t_b') × J_b (each joint's axis, seen from the grip, is moved by
        the joints after it), so that the drift (the frame's acceleration at a = 0) is
        γ = J̇ v = −Σ_b W_b × U_b, its v-derivative ∂γ/∂v_b = J_b × (W_b − P_b), and its variation
        along t, δγ = −Σ_b (δW_b × U_b + W_b × δU_b), δU_b = δJ_b v_b.

        Returns γ (K, 6g, 1); with ``X`` (K, nv, p) the directions t_j also δ_j J_c (K, p, 6g, nv),
        δ_j γ (K, 6g, p) and ∂γ/∂v (K, 6g, nv)."""
        K, nc, nv = J.shape
        L = self._chains  # (g, m)
        g = L.shape[0]
        gi = np.arange(g)[:, None]
        # (twists' components on the first axis: the cross products are on contiguous slices)
        J4 = J.reshape(K, g, 6, nv)
        Jf = np.ascontiguousarray(J4[..., :6].transpose(2, 0, 1, 3))  # (6, K, g, 6): the free flyer's columns
        JL = np.ascontiguousarray(J4[:, gi, :, L].transpose(3, 2, 0, 1))  # (6, K, g, m): the joints' columns
        U = np.concatenate([(Jf * V[None, :, None, :6]).sum(axis=3)[..., None], JL * V[:, L][None]],
                           axis=3)  # (6, K, g, B): the blocks' shares of the frames' twists
        W = _suffix(U)
        gam = -_mcross(W, U).sum(axis=3).transpose(1, 2, 0).reshape(K, nc, 1)
        if X is None:
            return gam
        p = X.shape[2]
        D = W - _prefix(U)  # W_b − P_b
        dgdv = np.zeros((K, g, 6, nv))
        dgdv[..., :6] = _mcross(Jf, W[..., :1]).transpose(1, 2, 0, 3)  # ∂γ/∂v_b = J_b × (W_b − P_b), P_0 = 0
        dgdv[:, gi, :, L] = _mcross(JL, D[..., 1:]).transpose(2, 3, 1, 0)
        # per direction t_j: T_b = Σ_(b'>b) J_b' t_b', δJ_b = −T_b × J_b, δU_b = −T_b × U_b
        TL = JL[:, :, :, None, :] * X[:, L].transpose(0, 1, 3, 2)[None]  # (6, K, g, p, m)
        T = np.zeros(TL.shape[:-1] + (TL.shape[-1] + 1,))  # (6, K, g, p, B)
        T[..., :-1] = np.cumsum(TL[..., ::-1], axis=-1)[..., ::-1]
        dJ = np.zeros((6, K, g, p, nv))  # (components first; (K, p, 6g, nv) at the end)
        dJ[..., :6] = _mcross(Jf[:, :, :, None, :], T[..., :1])
        dJl = _mcross(JL[:, :, :, None, :], T[..., 1:])
        for c in range(g):
            dJc = dJ[:, :, c]  # (a view)
            dJc[..., L[c]] = dJl[:, :, c]
        dU = _mcross(U[:, :, :, None, :], T)  # δU_b = −T_b × U_b = U_b × T_b
        dgam = _mcross(dU, D[:, :, :, None, :]).sum(axis=4)  # Σ_b δU_b × D_b  (6, K, g, p)
        return gam, dJ.transpose(1, 3, 2, 0, 4).reshape(K, p, nc, nv), dgam.transpose(1, 2, 0, 3).reshape(K, nc, p), dgdv.reshape(K, nc, nv)

    # -- cache ----------------------------------------------------------------------------
    def clear_cache(self) -> None:
        """Forget the warm start (the next call continues from q_start)."""
        self._last: tuple | None = None  # (the point, the LoadSeries) of the last evaluation, see load
        self._Q: np.ndarray | None = None
        self._TH: np.ndarray | None = None
        self._NT: np.ndarray | None = None
        self._J: np.ndarray | None = None
        self._R: np.ndarray | None = None
        self._tangent_memo: tuple | None = None  # (J_c, J_dep⁻¹, N, the cond_max checked against or None) of the last _tangents

    def _remember(self, Q, J, R, Nt) -> None:  # type: ignore[no-untyped-def]
        """Keep a successful call's configurations for the next warm start."""
        self._Q, self._TH, self._NT, self._J, self._R = Q, Q[:, self.ind_v + 1].copy(), Nt, J, R

    # -- the public protocol --------------------------------------------------------------
    def torques(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
        th, dth, ddth = self._inputs(theta, dtheta, ddtheta)
        Q, J, R = self._positions(th)
        out = self._evaluate(Q, J, dth, ddth)
        self._remember(Q, J, R, out["N"])
        return out["tau"]

    def with_dependent(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray
                       ) -> tuple[np.ndarray, DependentSeries]:
        """τ (N, n) of the independent joints and the dependent joints' series (no derivatives)."""
        th, dth, ddth = self._inputs(theta, dtheta, ddtheta)
        Q, J, R = self._positions(th)
        out = self._evaluate(Q, J, dth, ddth)
        self._remember(Q, J, R, out["N"])
        return out["tau"], self._dependent(out)

    def _dependent(self, out: dict, D: np.ndarray | None = None) -> DependentSeries:
        """The dependent joints' τ, θ̇, θ̈ from an evaluation; ``D`` (K, n + 3m, 3n) the
        derivatives of the stacked [τ, τ_d, θ̇_d, θ̈_d] (:meth:`_stacked`)."""
        vj = self.dep_vj
        if D is None:
            return DependentSeries(self.dep_names, out["tau_dep"], out["V"][:, vj], out["A"][:, vj])
        n, m = self.n, len(vj)
        return DependentSeries(self.dep_names, out["tau_dep"], out["V"][:, vj], out["A"][:, vj],
                               d_tau=D[:, n:n + m], d_dtheta=D[:, n + m:n + 2 * m], d_ddtheta=D[:, n + 2 * m:])

    def _stacked(self, out: dict) -> np.ndarray:
        """(K, n + 3m): τ of the independent joints, then τ_d, θ̇_d, θ̈_d of the dependent ones."""
        vj = self.dep_vj
        return np.hstack([out["tau"], out["tau_dep"], out["V"][:, vj], out["A"][:, vj]])

    def _stacked_differences(self, Q, Nt, dth, ddth, ev) -> np.ndarray:  # type: ignore[no-untyped-def]
        """(K, n + 3m, 3n) derivatives of :meth:`_stacked` with respect to x = [θ, θ̇, θ̈] by
        central differences of ``ev(Q, J, θ̇, θ̈)`` (an evaluation with anything discrete — the
        grasp's active sets — held): in θ̈ exact (affine), in θ̇ exact (quadratic at fixed q,
        step ``dtheta_step``), in θ along the tangent q ⊕ (±h N e_j), h = ``theta_step``, O(h²)."""
        K, n = dth.shape
        m = self.model
        D = np.empty((K, n + 3 * len(self.dep_vj), 3 * n))
        for j in range(n):
            for p_, h in ((1, self.dtheta_step), (2, 1.0)):
                out = []
                for sg in (1.0, -1.0):
                    x = [dth.copy(), ddth.copy()]
                    x[p_ - 1][:, j] += sg * h
                    out.append(self._stacked(ev(Q, None, x[0], x[1])))
                D[:, :, p_ * n + j] = (out[0] - out[1]) / (2 * h)
        h = self.theta_step
        for j in range(n):
            out = []
            for sg in (1.0, -1.0):
                Qp = np.array([pin.integrate(m, Q[k], (sg * h) * Nt[k, :, j]) for k in range(K)])
                out.append(self._stacked(ev(Qp, self._frame_jacobians(Qp), dth, ddth)))
            D[:, :, j] = (out[0] - out[1]) / (2 * h)
        return D

    def derivatives(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray):  # type: ignore[no-untyped-def]
        s = self.load(theta, dtheta, ddtheta)
        return s.dtau_dq, s.dtau_dv, s.dtau_da

    def load(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> LoadSeries:
        """τ (N, n) and the three (N, n, n) derivatives in one pass.

        A call at exactly the last evaluation's point (the same arrays bit for bit, no other
        evaluation between) returns that evaluation's series: what computing it again gives to
        round-off (the positions polished by Newton from themselves, ≤ 1e-14), without the cost —
        §6.4's start check and the coupled SQP's first iterate evaluate the same point (≈ 25 ms at
        N = 200).  The series' arrays are shared, so callers must not write into them."""
        key = _point_key(theta, dtheta, ddtheta)
        if self._last is not None and self._last[0] == key:
            self.stats["handed_over"] += 1
            return self._last[1]
        out = self._load(theta, dtheta, ddtheta)
        self._last = (key, out)
        return out

    def _load(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> LoadSeries:
        th, dth, ddth = self._inputs(theta, dtheta, ddtheta)
        N, n = th.shape
        Q, J, R = self._positions(th)
        if self.contact is not None:
            return self._load_contact(Q, J, R, dth, ddth)
        # (the merged derivative pass: δJ_c along the tangents, and from it δ(J N e_i), instead of a
        # kinematics-derivative pass a direction; the closed forms where the call is large enough)
        base = self._evaluate(Q, J, dth, ddth, derivs=True, jacobian_variations=True)
        self._remember(Q, J, R, base["N"])
        tau, Nt, SPall = base["tau"], base["N"], base["SPall"]
        # ∂τ/∂θ̈ = S P M N, ∂τ/∂θ̇ = S P (∂rnea/∂v + M ∂a/∂v (+ diag γ)) N, ∂a_dep/∂v = −J_dep⁻¹ ∂γ/∂v
        # (exact; every grounded joint's row: the independent ones, then the dependent ones)
        dAdv, dBdv, dBda = self._motion_rate_derivatives(base, Nt)
        Da, Dv = SPall @ dBda, SPall @ dBdv
        ig, dg = self.ind_g, self.dep_g
        vj = self.dep_vj
        if self.theta_derivative == "fd":
            Dq = self._dtau_dtheta_fd(Q, Nt, dth, ddth)
            Jq = J

            def ev(Qx, Jx, dx, ddx):  # type: ignore[no-untyped-def]
                return self._evaluate(Qx, Jq if Jx is None else Jx, dx, ddx, check=False)

            dep = self._dependent(base, self._stacked_differences(Q, Nt, dth, ddth, ev))
            return LoadSeries(tau, Dq, Dv[:, ig], Da[:, ig], dep)
        Dq, dV, dA = self._dtau_dtheta(base, Nt, SPall, dth, ddth)
        zero = np.zeros((Nt.shape[0], len(vj), n))
        dep = DependentSeries(self.dep_names, base["tau_dep"], base["V"][:, vj], base["A"][:, vj],
                              d_tau=np.concatenate([Dq[:, dg], Dv[:, dg], Da[:, dg]], axis=2),
                              d_dtheta=np.concatenate([dV[:, vj], Nt[:, vj], zero], axis=2),
                              d_ddtheta=np.concatenate([dA[:, vj], dAdv[:, vj], Nt[:, vj]], axis=2))
        return LoadSeries(tau, Dq[:, ig], Dv[:, ig], Da[:, ig], dep)

    def weighted_hessian_exact(self, theta, dtheta, ddtheta, weights, step: float = 1e-4,
                               dependent_weights=None, motor=None, r: float | None = None):  # type: ignore[no-untyped-def]
        """Per-sample (N, 3n, 3n) Hessian of Σ_a w[j, a] τ_a(x_j) (+ Σ_d c[j, d] i_d(x_j)), x_j = [θ_j, θ̇_j, θ̈_j].

        ``dependent_weights`` c (N, m) with ``motor`` and the gear ratio ``r``: also the dependent
        motors' currents i_d = (J_m θ̈_d / r + B_m θ̇_d / r + r τ_d) / K_m
        (:func:`kamambare.mechanics.loads.dependent_currents`), the closure's second-order term
        a support stage's Lagrangian has (the SQP's weights 2 ω i_d on them).  τ and i_d are affine
        in θ̈ with slopes that depend on q only, and quadratic in θ̇ at fixed q:
        ∂²/∂θ̈² = ∂²/∂θ̈∂θ̇ = 0, and ∂/∂θ̇ is affine in θ̇, so its forward differences in θ̇ are exact
        for any step (``dtheta_step``, 1 rad/s: n derivative calls; ∂/∂θ is quadratic in θ̇, so the
        θ–θ̇ block is taken from the θ columns).  The θ columns are central differences (``step``)
        of the exact first derivatives (2n calls, each with its position solve); the θ̈ row block
        follows by symmetry: 3n calls a Hessian, and the one at x, which is a pass of its own unless
        x is the point of this load's last evaluation (the same arrays bit for bit, no evaluation
        between: :meth:`load` hands that one over) — 3n + 1 passes from a cold point (tested).

        Not named ``weighted_hessian`` on purpose: the coupled SQP and the drive path pick that name
        up.  Measured (session 9, docs/speed.md "Session 9: support100"): with the dependent term the
        banded SQP converges quadratically on the ideal cycle's support stages at N = 100 (I 16 → 4
        iterations, III (l=2,4) 24 → 3) — the linear rate of Gauss–Newton there is this missing
        term, not an active-set walk — but only when it takes the indefinite P its reduced-PD test
        refuses (stage I at every iteration), and at 3n derivative calls a Hessian it costs stage I more
        than the iterations it saves; the independent torques' term alone (without ``dependent_weights``)
        leaves Gauss–Newton's rate (16 → 14).
        """
        x = [np.asarray(theta, float), np.asarray(dtheta, float), np.asarray(ddtheta, float)]
        wts = np.asarray(weights, float)
        N, n = x[0].shape
        dep_w = None
        if dependent_weights is not None:
            if motor is None or r is None:
                raise InputError("weighted_hessian_exact: dependent_weights need motor and r", stage=self.chain.stage)
            dep_w = np.asarray(dependent_weights, float)
            if dep_w.shape != (N, len(self.dep_names)):
                raise InputError(f"dependent_weights must be (N, {len(self.dep_names)}), got {dep_w.shape}",
                                 stage=self.chain.stage)
            c_a, c_v, c_t = motor.J_m / (r * motor.K_m), motor.B_m / (r * motor.K_m), r / motor.K_m

        def gradient(xs):  # type: ignore[no-untyped-def]  # (N, 3n): ∇_x of the weighted sum
            ls = self.load(*xs)
            g = np.einsum("ja,jab->jb", wts, np.concatenate([ls.dtau_dq, ls.dtau_dv, ls.dtau_da], axis=2))
            if dep_w is not None:
                dp = ls.dependent
                g += np.einsum("jd,jdb->jb", dep_w, c_a * dp.d_ddtheta + c_v * dp.d_dtheta + c_t * dp.d_tau)
            return g

        H = np.zeros((N, 3 * n, 3 * n))
        g0 = gradient(x)  # (handed over where x is the last evaluation's point; else one pass more)
        for p, h in ((1, self.dtheta_step), (0, step)):
            for b in range(n):
                xp = [y.copy() for y in x]
                xp[p][:, b] += h
                if p == 1:  # forward: ∂/∂θ̇ and ∂/∂θ̈ are affine in θ̇ at fixed q (n calls, not 2n);
                    # the θ rows (∂/∂θ is quadratic in θ̇) come from the θ columns by symmetry below,
                    # the θ̈ rows are zero (∂²/∂θ̈∂θ̇ = 0)
                    H[:, n:2 * n, p * n + b] = (gradient(xp) - g0)[:, n:2 * n] / h
                    continue
                xm = [y.copy() for y in x]
                xm[p][:, b] -= h
                H[:, :, p * n + b] = (gradient(xp) - gradient(xm)) / (2 * h)
        # the θ–θ̇ block and the θ̈ columns from the θ columns, by symmetry
        H[:, :n, n:2 * n] = H[:, n:2 * n, :n].transpose(0, 2, 1)
        H[:, :2 * n, 2 * n:] = H[:, 2 * n:, :2 * n].transpose(0, 2, 1)
        H[:, 2 * n:, 2 * n:] = 0.0
        return 0.5 * (H + H.transpose(0, 2, 1))

    def _dtau_dtheta_fd(self, Q, Nt, dth, ddth):  # type: ignore[no-untyped-def]
        """∂τ/∂θ by central differences along the tangent, without a re-solve
        (the torque extends smoothly off the manifold; the curve q ⊕ s N e_j leaves
        it by O(s²), which changes the central difference by O(h²) only)."""
        N, n = dth.shape
        h = self.theta_step
        reps = 2 * n
        Qp = np.empty((reps * N, self.model.nq))
        r = 0
        m = self.model
        for j in range(n):
            for sg in (1.0, -1.0):
                for k in range(N):
                    Qp[r] = pin.integrate(m, Q[k], (sg * h) * Nt[k, :, j])
                    r += 1
        Jp = self._frame_jacobians(Qp)
        taup = self._evaluate(Qp, Jp, np.tile(dth, (reps, 1)), np.tile(ddth, (reps, 1)), check=False)["tau"]
        taup = taup.reshape(reps, N, n)
        Dq = np.empty((N, n, n))
        for j in range(n):
            Dq[:, :, j] = (taup[2 * j] - taup[2 * j + 1]) / (2 * h)
        return Dq

    def _dtau_dtheta(self, base, Nt, SPall, dth, ddth):  # type: ignore[no-untyped-def]
        """(∂τ_g/∂θ (K, n_g, n) of every grounded joint, δv, δa (K, nv, n)) exactly: the
        derivative along the tangent t_j = N e_j of
        τ = S P(q) b(q, v, a), v = N θ̇, a = N θ̈ + a_d, by the chain rule:

        δ_j(J u) = ∂(J u)/∂q t_j (Pinocchio's frame velocity derivatives);
        δN_dep = −J_dep⁻¹ δJ N;  δv = δN θ̇;
        δa_d,dep = −J_dep⁻¹ (∂γ/∂q t_j + ∂γ/∂v δv + δJ a_d);  δa = δN θ̈ + δa_d
        (∂γ/∂q t_j + δJ a_d from one pass: the frames' acceleration at (q, v, a_d));
        δb = ∂rnea/∂q t_j + ∂rnea/∂v δv + M δa;
        P = W⁻¹Cᵀ G⁻¹ Nᵀ (basis N, C = N_gᵀ, G = C W⁻¹ Cᵀ) differentiated in δN.
        """
        K, nv, n = Nt.shape
        act = self.active_v
        dN, dV, dA, dB = self._motion_theta_derivatives(base, Nt, dth, ddth)
        B = base["B"]
        # P in the basis N and its derivative
        Na = Nt[:, act, :]
        C = Na[:, self.jg_a, :].transpose(0, 2, 1)  # (K, n, n_g)
        Wi = self.Winv_g[None, :, None]
        WCt = C.transpose(0, 2, 1) * Wi
        Gi = np.linalg.inv(C @ WCt)
        GiNt = Gi @ Na.transpose(0, 2, 1)  # (K, n, n_act)
        GiNtB = GiNt @ B[:, :, None]  # (K, n, 1)
        Dq = SPall @ dB
        for j in range(n):
            dNa = dN[:, :, :, j][:, act]
            dC = dNa[:, self.jg_a, :].transpose(0, 2, 1)
            X = dC @ WCt
            dG = X + X.transpose(0, 2, 1)
            # δP b = W⁻¹δCᵀ G⁻¹Nᵀb − W⁻¹Cᵀ G⁻¹ δG G⁻¹Nᵀb + W⁻¹Cᵀ G⁻¹ δNᵀ b
            dPb = (dC.transpose(0, 2, 1) * Wi) @ GiNtB - WCt @ (Gi @ (dG @ GiNtB)) \
                + WCt @ (Gi @ (dNa.transpose(0, 2, 1) @ B[:, :, None]))
            Dq[:, :, j] += dPb[:, :, 0]
        return Dq, dV, dA

    def _motion_theta_derivatives(self, base, Nt, dth, ddth):  # type: ignore[no-untyped-def]
        """(δN (K, nv, n, n), δv, δa (K, nv, n), δb (K, n_act, n)): the derivatives along the
        tangents t_j = N e_j of N, v = N θ̇, a = N θ̈ + a_d and b = M a + h (+ viscous friction)
        at fixed θ̇, θ̈ (the chain rule of :meth:`_dtau_dtheta`'s text)."""
        K, nv, n = Nt.shape
        act, dep = self.active_v, self.dep_v
        Jinv = base["Jinv"]
        M = base["M_a"]  # (M, ∂rnea/∂q, ∂rnea/∂v, ∂γ/∂v: their active rows and columns, "_a")
        DJN_t = base["DJN_t"]  # δ_j(J N e_i) (K, 6g, n_i, n_j)
        nd = len(dep)
        # (batched matmuls: the same sums as the einsums "kcd,kdij->kcij", "kvij,ki->kvj", faster)
        dNd = -(Jinv @ DJN_t.reshape(K, nd, n * n)).reshape(K, nd, n, n)  # only N's dependent rows move
        dN = np.zeros((K, nv, n, n))
        dN[:, dep] = dNd
        dV = np.zeros((K, nv, n))  # (K, nv, n_j)
        dV[:, dep] = (dth[:, None, None, :] @ dNd)[:, :, 0, :]
        # (dgdq_t holds (∂γ/∂q + ∂(J a_d)/∂q) t_j: the drift's and the Jacobian's q-variations at once)
        dgam = base["dgdq_t"] + base["dgdv_a"] @ dV[:, act]  # (K, 6g, n)  (dV vanishes off the active v)
        dA = np.zeros((K, nv, n))
        dA[:, dep] = (ddth[:, None, None, :] @ dNd)[:, :, 0, :] - Jinv @ dgam
        dB = base["dRdq_a"] @ Nt[:, act] + base["dRdv_a"] @ dV[:, act] + M @ dA[:, act]  # (K, n_act, n)
        fr = self.chain.friction
        if fr is not None:
            gam_v = np.broadcast_to(np.asarray(fr.viscous, float), (16,))
            dB[:, 6:] += gam_v[self.chain.idx_v_joints - 6][None, :, None] * dV[:, self.chain.idx_v_joints]
        return dN, dV, dA, dB

    def _motion_rate_derivatives(self, base, Nt):  # type: ignore[no-untyped-def]
        """(∂a/∂θ̇ (K, nv, n), ∂b/∂θ̇, ∂b/∂θ̈ (K, n_act, n)) at fixed q: v = N θ̇,
        ∂a_dep/∂v = −J_dep⁻¹ ∂γ/∂v, ∂a/∂θ̈ = N (+ viscous friction in ∂b/∂θ̇)."""
        act = self.active_v
        M = base["M_a"]  # (active rows and columns: N, v and a vanish off them)
        Na = Nt[:, act, :]
        dAdv = np.zeros_like(Nt)
        dAdv[:, self.dep_v] = base["dAddv_a"] @ Na
        dBdv = (base["dRdv_a"] + M[:, :, self.dep_a] @ base["dAddv_a"]) @ Na
        fr = self.chain.friction
        if fr is not None:
            gam = np.broadcast_to(np.asarray(fr.viscous, float), (16,))
            Gd = np.zeros(self.chain.n_act)
            Gd[6:] = gam[self.chain.idx_v_joints - 6]
            dBdv = dBdv + Gd[None, :, None] * Na
        dBda = M @ Na
        return dAdv, dBdv, dBda

    def _jacobian_variations(self, Q: np.ndarray, Nt: np.ndarray) -> np.ndarray:
        """(K, n, 6g, nv) δ_j J_c = d/ds J_c(q ⊕ s t_j) at s = 0 along the tangents t_j = N e_j
        (Pinocchio's frame Jacobian time variation with the velocity t_j)."""
        m, d = self.model, self.data
        K, nv, n = Nt.shape
        red = self._reduced(Q)
        if red is not None:  # on the grounded sub-tree (the locked legs' columns of J_c are zero)
            mr, dr, iq, iv = red[:4]
            grips = red.grip_slices
            Qr, Ntr = Q[:, iq], Nt[:, iv]
            sub = np.empty((K, n, self.n_con, len(iv)))
            variation, frame_variation = pin.computeJointJacobiansTimeVariation, pin.getFrameJacobianTimeVariation
            for k in range(K):
                Qk, Ntk = Qr[k], Ntr[k]
                for j in range(n):
                    variation(mr, dr, Qk, Ntk[:, j])
                    skj = sub[k, j]
                    for f, rc in grips:
                        skj[rc] = frame_variation(mr, dr, f, _LOCAL)
            out = np.zeros((K, n, self.n_con, nv))
            out[..., iv] = sub
            return out
        out = np.empty((K, n, self.n_con, nv))
        for k in range(K):
            for j in range(n):
                pin.computeJointJacobiansTimeVariation(m, d, Q[k], Nt[k, :, j])
                for c, f in enumerate(self.frames):
                    out[k, j, 6 * c:6 * c + 6] = pin.getFrameJacobianTimeVariation(m, d, f, _LOCAL)
        return out

    def _derivative_data_merged(self, Q, J, Nt, Jinv, V, ddth, out: dict) -> None:  # type: ignore[no-untyped-def]
        """What :meth:`_evaluate` (``derivs``, ``jacobian_variations``) hands the exact derivatives,
        in two Pinocchio passes a sample (into ``out``): δ_j J_c along the tangents, then at
        (q, v, 0) the grip frames' drift γ (their acceleration) and its derivatives ∂γ/∂q, ∂γ/∂v
        (computeForwardKinematicsDerivatives); then RNEA's derivatives at (q, v, a).

        The drift's q-derivative with a_d held, ∂γ/∂q + ∂(J a_d)/∂q, is needed along the tangents
        only: (∂γ/∂q) t_j + (δ_j J_c) a_d, the second term from the Jacobian variations already
        at hand — where the frames' acceleration derivatives at (q, v, a_d) would need a pass of
        their own after a_d (one kinematics pass a sample fewer; the same numbers to round-off)."""
        m, d = self.model, self.data
        K, nv, _ = Nt.shape
        nc = self.n_con
        act = self.active_v
        red = self._reduced(Q)
        # (on the grounded sub-tree where the legs in the air are locked: :meth:`_reduced`; its
        # coordinates are the active ones, in the same order)
        if red is not None:
            m, d, iq, iv = red[:4]
            grips = red.grip_slices
            Qp, Vp = Q[:, iq], V[:, iv]
        else:
            iv, Qp, Vp = np.arange(nv), Q, V
            grips = self._grip_rows
        nvp = len(iv)
        if self._chains is not None and self._cf:  # from J_c alone, all samples at once (:meth:`_chain_terms`)
            gam, dJ, dgam_t, dgdv = self._chain_terms(J, V, Nt)
            dgdvp = dgdv[:, :, act]
        else:  # Pinocchio's passes, a sample at a time (the reference)
            dJ = self._jacobian_variations(Q, Nt)
            gam = np.empty((K, nc, 1))
            dg0p = np.empty((K, nc, nvp))
            dgdvp = np.empty((K, nc, nvp))
            zero = np.zeros(nvp)
            fk_derivatives, acceleration, acceleration_derivatives = (
                pin.computeForwardKinematicsDerivatives, pin.getFrameAcceleration, pin.getFrameAccelerationDerivatives)
            for k in range(K):
                fk_derivatives(m, d, Qp[k], Vp[k], zero)
                gk, g0k, gvk = gam[k, :, 0], dg0p[k], dgdvp[k]
                for f, rc in grips:
                    gk[rc] = acceleration(m, d, f, _LOCAL).vector
                    _, aq, av, _ = acceleration_derivatives(m, d, f, _LOCAL)
                    g0k[rc] = aq
                    gvk[rc] = av
            if red is None:  # the active columns (∂γ/∂q, ∂γ/∂v vanish on the locked legs')
                dg0p, dgdvp = dg0p[:, :, act], dgdvp[:, :, act]
            dgam_t = dg0p @ Nt[:, act]
        # J_c a = −J̇_c v with a[ind] = θ̈: a = N θ̈ + a_d
        A = np.einsum("kvn,kn->kv", Nt, ddth)
        ad = (Jinv @ gam)[:, :, 0]
        A[:, self.dep_v] -= ad
        Ad = np.zeros((K, nv))
        Ad[:, self.dep_v] = -ad
        B = np.empty((K, len(act)))
        Msp = np.empty((K, nvp, nvp))
        dRdqp = np.empty((K, nvp, nvp))
        dRdvp = np.empty((K, nvp, nvp))
        Ap = A[:, iv]
        rows = act if red is None else slice(None)  # (the reduced model's torques are the active rows)
        rnea_derivatives = pin.computeRNEADerivatives
        for k in range(K):
            dq_, dv_, M = rnea_derivatives(m, d, Qp[k], Vp[k], Ap[k])
            B[k] = d.tau[rows]
            Msp[k] = M
            dRdqp[k] = dq_
            dRdvp[k] = dv_
        Msp = mirror_upper(Msp)  # Pinocchio fills M's upper triangle
        if red is None:  # the active rows and columns (what the chain rule reads)
            ix = (slice(None), act[:, None], act[None, :])
            Msp, dRdqp, dRdvp = Msp[ix], dRdqp[ix], dRdvp[ix]
        out["dJ"] = dJ
        out["DJN_t"] = (dJ @ Nt[:, None]).transpose(0, 2, 3, 1)  # δ_j(J N e_i) (K, 6g, n_i, n_j)
        out["dgdq_t"] = dgam_t + (dJ @ Ad[:, None, :, None])[..., 0].transpose(0, 2, 1)
        out.update(Jinv=Jinv, V=V, A=A, B=B, M_a=Msp, dAddv_a=-Jinv @ dgdvp, dRdq_a=dRdqp, dRdv_a=dRdvp,
                   dgdv_a=dgdvp, Ad=Ad)

    def _load_grasp_exact(self, Q, J, R, dth, ddth) -> LoadSeries:  # type: ignore[no-untyped-def]
        """τ, the dependent series and their exact derivatives under the grasp (module text):
        with the active set of the base point held, the distribution is the solution of a
        linear KKT system K(J) s = r(J, b); its derivative along a direction with δJ, δb is
        K⁻¹(δr − δK s) (:meth:`GraspDistribution.sensitivities`), δb from Pinocchio's RNEA and
        kinematics derivatives, δJ from the frame Jacobian time variation."""
        K, n = dth.shape
        mo = self._evaluate(Q, J, dth, ddth, derivs=True, motion_only=True, jacobian_variations=True)
        Nt = mo["N"]
        self._remember(Q, J, R, Nt)
        # the distribution of b = M a + h (the active rows, from the RNEA derivatives' pass)
        sols: list = []
        X, acts = self.contact.solve_active(J, mo["B"], solutions=sols)
        base = {"tau": X[:, self.ind_g], "tau_dep": X[:, self.dep_g], "active": acts, "V": mo["V"], "A": mo["A"]}
        _, dV, dA, dBq = self._motion_theta_derivatives(mo, Nt, dth, ddth)
        dAdv, dBdv, dBda = self._motion_rate_derivatives(mo, Nt)
        dJ = mo["dJ"]  # δ_j J_c (J_c moves along θ only)
        dB_all = np.concatenate([dBq, dBdv, dBda], axis=2)  # (K, n_act, 3n): θ, θ̇, θ̈ columns
        dtau = self.contact.sensitivities(J, mo["B"], base["active"], dJ, dB_all, solutions=sols)
        vj = self.dep_vj
        zero = np.zeros((K, len(vj), n))
        d_dth = np.concatenate([dV[:, vj], Nt[:, vj], zero], axis=2)
        d_ddth = np.concatenate([dA[:, vj], dAdv[:, vj], Nt[:, vj]], axis=2)
        Dt = dtau[:, self.ind_g]
        dep = DependentSeries(self.dep_names, base["tau_dep"], base["V"][:, vj], base["A"][:, vj],
                              d_tau=dtau[:, self.dep_g], d_dtheta=d_dth, d_ddtheta=d_ddth)
        return LoadSeries(base["tau"], Dt[:, :, :n], Dt[:, :, n:2 * n], Dt[:, :, 2 * n:], dep)

    def trajectory(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> SupportTrajectory:
        """The stage's motion at the samples: what :meth:`SupportChain.trajectory` gives (q, v, a,
        the 16 joints' torques, λ and cond K_d per sample) from this load's warm-started positions
        (the optimiser's last calls were at or next to these θ) and one batched distribution,
        where the chain continues from q_start sample by sample and distributes each alone.  The
        same model: q on the closure to the tighter ``newton_tol``, v = N θ̇, a = N θ̈ + a_d,
        τ and λ from the contact distribution of b = M a + h (the locked legs' rows: their
        holding torques).  Under the thesis's model the same, its distribution of all samples at
        once (:meth:`ThesisDistribution.solve_configurations`); under the weld (no contact
        distribution) with the minimum-norm distribution the chain's: τ by this load's operator
        S P (:meth:`_evaluate`), λ the least-squares solution of J_c,activeᵀ λ = b_active − Sᵀτ
        (batched SVDs, ``lstsq``'s cut-off); any other distribution: the chain's own trajectory."""
        dist = self.contact
        grasp, thesis = hasattr(dist, "solve_samples"), hasattr(dist, "solve_configurations")
        weld = dist is None and self.distribution == "min_norm"
        if not (grasp or thesis or weld):
            return self.chain.trajectory(theta, dtheta, ddtheta)
        th, dth, ddth = self._inputs(theta, dtheta, ddtheta)
        Q, J, R = self._positions(th)
        Jinv, Nt = self._tangents(Q, J, True)
        self._remember(Q, J, R, Nt)
        V = np.einsum("kvn,kn->kv", Nt, dth)
        A = np.einsum("kvn,kn->kv", Nt, ddth)
        A[:, self.dep_v] -= (Jinv @ self._drift(Q, V))[:, :, 0]  # (Pinocchio's: once a stage)
        B, FE, XE = self._joint_forces(Q, V, A, dist if thesis else None)
        if thesis:
            tau, lam, _ = dist.solve_configurations(J, B, FE, XE)
        elif grasp:
            out = dist.solve_samples(J, B)
            tau, lam = out.tau, out.lam
        else:
            tau, lam = self._weld_distribution(Nt, J, B)
        sv = np.linalg.svd(J[:, :, self.dep_v], compute_uv=False)
        with np.errstate(divide="ignore"):
            cond = np.where(sv[:, -1] > 0, sv[:, 0] / sv[:, -1], np.inf)
        return SupportTrajectory(Q, V, A, tau, lam, cond)

    def _operator(self, Nt: np.ndarray) -> np.ndarray:
        """The minimum-norm distribution operator S P (K, n_g, n_act) [dimensionless: τ_g [N m] =
        S P b_active, b in N m and N] from an orthonormal basis of the tangents' active rows:
        Q_b = qr(N_active) (K, n_act, n), C = Q_b's grounded-joint rows (K, n, n_g), S P =
        W⁻¹Cᵀ (C W⁻¹Cᵀ)⁻¹ Q_bᵀ (one place for :meth:`_evaluate` and :meth:`_weld_distribution`)."""
        Qb, _ = np.linalg.qr(Nt[:, self.active_v, :])  # (K, n_act, n)
        C = Qb[:, self.jg_a, :].transpose(0, 2, 1)  # (K, n, n_g)
        WCt = C.transpose(0, 2, 1) * self.Winv_g[None, :, None]  # (K, n_g, n)
        return WCt @ np.linalg.solve(C @ WCt, Qb.transpose(0, 2, 1))

    def _weld_distribution(self, Nt: np.ndarray, J: np.ndarray, B: np.ndarray):  # type: ignore[no-untyped-def]
        """(τ (K, 16) [N m], λ (K, 6g) [N, N m: each grip's force, then moment]) of the minimum-norm
        distribution (the chain's ``_distribute`` without a contact model) for K samples at once, from
        the tangents Nt (K, nv, n), the grips' J_c (K, 6g, nv) and b = RNEA(q, v, a) (K, nv) [N on the
        platform's linear coordinates, N m on the others]:
        τ_g = S P b_active (the operator of
        :meth:`_evaluate`), the legs in the air their own rows, λ = (J_c,activeᵀ)⁺ (b_active − Sᵀτ)
        by batched SVDs with ``numpy.linalg.lstsq``'s cut-off (max(m, n) ε σ_max)."""
        ch = self.chain
        act = self.active_v
        SPall = self._operator(Nt)  # (K, n_g, n_act)
        Ba = B[:, act]
        tau_g = np.einsum("kga,ka->kg", SPall, Ba)
        K = len(B)
        tau = np.zeros((K, 16))
        locked = locked_v(ch.idx_v_joints, self.model.nv)
        tau[:, locked - 6] = B[:, locked]
        tau[:, ch.idx_v_joints - 6] = tau_g
        rhs = Ba.copy()
        rhs[:, 6:] -= tau_g
        At = J[:, :, act].transpose(0, 2, 1)  # (K, n_act, 6g)
        lam = lstsq_apply(*lstsq_factors(At), rhs)
        return tau, lam

    def _drift_at(self, Q: np.ndarray, J: np.ndarray, V: np.ndarray) -> np.ndarray:
        """:meth:`_drift` at configurations Q whose LOCAL grip Jacobians are J: in closed form from J
        (:meth:`_chain_terms`, all samples at once) where it applies, else Pinocchio's pass."""
        if self._chains is not None and self._cf:
            return self._chain_terms(J, V)
        return self._drift(Q, V)

    def _drift(self, Q: np.ndarray, V: np.ndarray) -> np.ndarray:
        """γ (K, 6g, 1): the grip frames' LOCAL accelerations at velocity V and zero acceleration
        (J_c a = −γ on the closure)."""
        m, d = self.model, self.data
        kinematics, acceleration = pin.forwardKinematics, pin.getFrameAcceleration  # (bound once, as in _jacobians)
        red = self._reduced(Q) if self.reduced_kinematics and len(Q) else None
        if red is not None:  # on the grounded sub-tree, the same numbers (as in :meth:`_jacobians`); the
            # returned accelerations (fresh objects) collected and copied out at once
            mr, dr, iq, iv = red[:4]
            zero = np.zeros(len(iv))
            acc = []
            acc_add = acc.append
            for q, v in zip(Q[:, iq], V[:, iv]):
                kinematics(mr, dr, q, v, zero)
                for _, f in red.grip_frames:
                    acc_add(acceleration(mr, dr, f, _LOCAL))
            return np.array([a.vector for a in acc]).reshape(len(Q), self.n_con, 1)
        zero = np.zeros(m.nv)
        gam = np.empty((len(Q), self.n_con, 1))
        grips = self._grip_rows
        for k in range(len(Q)):
            kinematics(m, d, Q[k], V[k], zero)
            gk = gam[k, :, 0]
            for f, rc in grips:
                gk[rc] = acceleration(m, d, f, _LOCAL).vector
        return gam

    def reference_load(self, theta, dtheta, ddtheta, with_derivatives: bool = True) -> LoadSeries:  # type: ignore[no-untyped-def]
        """The slow reference: :meth:`SupportChain.load` (continuation from q_start,
        central differences through the whole chain).  For tests."""
        return self.chain.load(theta, dtheta, ddtheta, distribution=self.distribution,
                               with_derivatives=with_derivatives)

    # -- internals ------------------------------------------------------------------------
    def _inputs(self, theta, dtheta, ddtheta):  # type: ignore[no-untyped-def]
        n = self.n
        out = []
        for x, what in ((theta, "theta"), (dtheta, "dtheta"), (ddtheta, "ddtheta")):
            x = np.asarray(x, dtype=float)
            if x.ndim != 2 or x.shape[1] != n:
                raise InputError(f"{what} must be (N, {n}), got shape {x.shape}", stage=self.chain.stage)
            if not np.all(np.isfinite(x)):
                raise InputError(f"{what} has non-finite entries", stage=self.chain.stage)
            out.append(x)
        if not out[0].shape == out[1].shape == out[2].shape:
            raise InputError("theta, dtheta, ddtheta must have the same shape", stage=self.chain.stage)
        self.stats["calls"] += 1
        self._last = None  # (every evaluation moves the warm start: the last one is this one)
        # (this call's: the closed forms or Pinocchio's, per kernel)
        K = out[0].shape[0]
        self._cf = K >= self.closed_form_min
        self._cf_jac = self._cf and K >= self.jacobians_min
        self._cf_int = self._cf and K >= self.integrate_min
        return out

    def _jacobians(self, Q: np.ndarray, rows: np.ndarray | None = None,
                   R: np.ndarray | None = None, J: np.ndarray | None = None):  # type: ignore[no-untyped-def]
        """Residuals (K, 6g) and the LOCAL frame Jacobians (K, 6g, 22) at Q[rows].

        The chain's J_c is Jlog6(r) · J_A; Jlog6 = I + O(‖r‖), so at the solved
        configurations (‖r‖ ≤ 1e-14) the two agree to round-off, and Newton with
        J_A alone still converges quadratically."""
        m, d = self.model, self.data
        K = Q.shape[0]
        if R is None:
            R = np.empty((K, self.n_con))
            J = np.empty((K, self.n_con, m.nv))
        rows = np.arange(K) if rows is None else rows
        if self._fk is not None and self._cf_jac and len(rows) >= self.batch_min:  # all at once (:meth:`_fk_jacobians`)
            R[rows], J[rows] = self._fk_jacobians(Q[rows])
            rows = rows[np.isnan(R[rows]).any(axis=1)]  # (a grip frame ≈ π from its grip: Pinocchio's)
        # (Pinocchio's functions and each frame's rows bound once: a sample's glue is most of its
        # ≈ 15 µs, and this loop ≈ a fifth of the drive cycle's stage I; the same calls, the same numbers)
        joint_jacobians, placement, log6, frame_jacobian = (pin.computeJointJacobians, pin.updateFramePlacement,
                                                            pin.log6, pin.getFrameJacobian)
        red = self._reduced(Q[rows]) if self.reduced_kinematics and len(rows) else None
        if red is not None:
            # on the grounded sub-tree (:meth:`_reduced`): the grip frames' chains are the same joints
            # with the same placements, so the same operations give the same numbers (tested equal bit
            # for bit), at nv 14 instead of 22; the locked legs' columns of J_c are zero
            mr, dr, iq, iv = red[:4]
            grips_r = [(Gi, f, rc) for (Gi, f), (_, rc) in zip(red.grip_frames, red.grip_slices)]
            K_r = len(rows)
            Rr = np.empty((K_r, self.n_con))
            Jr = np.empty((K_r, self.n_con, len(iv)))
            for q, Rk, Jk in zip(Q[rows[:, None], iq[None, :]], Rr, Jr):
                joint_jacobians(mr, dr, q)
                for Gi, f, rc in grips_r:
                    Rk[rc] = log6(Gi * placement(mr, dr, f)).vector
                    Jk[rc] = frame_jacobian(mr, dr, f, _LOCAL)
            R[rows] = Rr
            Jf = np.zeros((K_r, self.n_con, m.nv))
            Jf[:, :, iv] = Jr
            J[rows] = Jf
            return R, J
        grips = self._grip_inv_rows
        for k in rows:
            joint_jacobians(m, d, Q[k])
            Rk, Jk = R[k], J[k]
            for Gi, f, rc in grips:
                Rk[rc] = log6(Gi * placement(m, d, f)).vector
                Jk[rc] = frame_jacobian(m, d, f, _LOCAL)
        return R, J

    def _frame_jacobians(self, Q: np.ndarray) -> np.ndarray:
        """LOCAL frame Jacobians (K, 6g, 22) without Jlog6: equal to J_c on the
        manifold, a smooth extension off it (for the tangential differences)."""
        m, d = self.model, self.data
        J = np.empty((Q.shape[0], self.n_con, m.nv))
        for k in range(Q.shape[0]):
            pin.computeJointJacobians(m, d, Q[k])
            for c, f in enumerate(self.frames):
                J[k, 6 * c:6 * c + 6] = pin.getFrameJacobian(m, d, f, _LOCAL)
        return J

    def _positions(self, th: np.ndarray):  # type: ignore[no-untyped-def]
        """Configurations (N, 23) with the independents at th, and their J_c.  Without a warm
        start (the first call, a new N) every sample starts at q_start and is continued to its
        θ as a warm start would be (all samples at once, sub-steps of ``warm_step``, the same
        branch checks); the chain's continuation sample by sample when that fails or when q_start
        itself is singular for the independents (the symmetric stance)."""
        N = th.shape[0]
        cold = self._Q is None or self._Q.shape[0] != N
        if cold:
            try:
                self._seed(N)
            except (SingularityError, np.linalg.LinAlgError):  # (q_start singular: the symmetric stance)
                self.stats["cold_fallbacks"] += 1
                return self._continuation(th)
        try:
            return self._warm_positions(th)
        except (ClosureError, _Fallback, np.linalg.LinAlgError):
            self.stats["fallbacks" if not cold else "cold_fallbacks"] += 1
        return self._continuation(th)

    def _seed(self, N: int) -> None:
        """A warm start with every one of N samples at q_start (its J_c and tangent)."""
        q0 = self.chain.q_start[None].copy()
        R, J = self._jacobians(q0)
        _, Nt = self._tangents(q0, J, True)
        rep = lambda X: np.repeat(X, N, axis=0)  # noqa: E731
        self._remember(rep(q0), rep(J), rep(R), rep(Nt))

    def _continuation(self, th: np.ndarray):  # type: ignore[no-untyped-def]
        """The chain's own continuation from q_start (the reference path)."""
        ch = self.chain
        Q = np.empty((th.shape[0], self.model.nq))
        q = ch.q_start
        for k in range(th.shape[0]):
            q = ch.continue_to(q, th[k])
            Q[k] = q
        R, J = self._jacobians(Q)
        # polish to the tighter tolerance (one or two Newton steps from ≤ 1e-12)
        Q, R, J = self._newton(Q, R, J, Q.copy())
        self._check(Q, R)
        return Q, J, R

    def _warm_positions(self, th: np.ndarray):  # type: ignore[no-untyped-def]
        """Continue every sample from its cached configuration to th, in sub-steps
        of at most ``warm_step`` in the independents (predictor along the cached /
        current tangent, Newton corrector), all moved samples at once; samples
        whose θ did not change keep their configuration and Jacobian."""
        th0 = self._TH
        delta = th - th0
        size = np.abs(delta).max(axis=1)
        moving = np.flatnonzero(size > 0)
        Q, R, J = self._Q.copy(), self._R.copy(), self._J.copy()
        if moving.size == 0:
            return Q, J, R
        nsub = np.zeros(len(size), dtype=int)
        nsub[moving] = np.maximum(1, np.ceil(size[moving] / self.warm_step)).astype(int)
        NT = self._NT
        iq = self.ind_v + 1
        for s in range(1, int(nsub.max()) + 1):
            rows = np.flatnonzero(nsub >= s)
            frac_prev = (s - 1) / nsub[rows]
            frac = s / nsub[rows]
            step = (frac - frac_prev)[:, None] * delta[rows]
            Xi = np.einsum("kvn,kn->kv", NT[rows], step)
            # second-order predictor along the manifold where the step is not tiny:
            # q ⊕ (N Δ + ½ a_d(q, N Δ)), a_d the drift acceleration of the velocity
            # N Δ (θ̈ = 0): error O(Δ³) instead of O(Δ²)
            big = np.flatnonzero(np.abs(step).max(axis=1) > 1e-3)
            if big.size:
                Jr = J[rows[big]]
                gam = self._drift_at(Q[rows[big]], Jr, Xi[big])
                Xi[big[:, None], self.dep_v[None, :]] -= 0.5 * np.linalg.solve(Jr[:, :, self.dep_v], gam)[:, :, 0]
            Q[rows] = self._integrate(Q[rows], Xi)
            Q[rows[:, None], iq] = th0[rows] + frac[:, None] * delta[rows]
            Qpred = Q.copy()
            self._jacobians(Q, rows, R, J)
            Q, R, J = self._newton(Q, R, J, Qpred)
            if s < nsub.max():  # tangents at the new points for the next predictor
                more = np.flatnonzero(nsub > s)
                NT = NT.copy()
                Jm = J[more]
                NT[more[:, None], self.dep_v[None, :], :] = -np.linalg.solve(Jm[:, :, self.dep_v],
                                                                             Jm[:, :, self.ind_v])
        self._check(Q, R)
        return Q, J, R

    def _newton(self, Q, R, J, Qpred):  # type: ignore[no-untyped-def]
        m = self.model
        ch = self.chain
        err = np.abs(R).max(axis=1)
        prev = np.full(len(err), np.inf)
        for _ in range(ch.max_iter):
            # iterate while above the tight tolerance and still improving clearly
            todo = np.flatnonzero((err > self.newton_tol) & ((err < 0.5 * prev) | (err > ch.tol)))
            if todo.size == 0:
                break
            Jd = J[todo][:, :, self.dep_v]
            step = -np.linalg.solve(Jd, R[todo][:, :, None])[:, :, 0]
            big = np.abs(step).max(axis=1)
            scale = np.minimum(1.0, ch.max_step / np.maximum(big, 1e-300))
            step *= scale[:, None]
            dv = np.zeros((todo.size, m.nv))
            dv[:, self.dep_v] = step
            Q[todo] = self._integrate(Q[todo], dv)
            self.stats["newton_iterations"] += 1
            self._jacobians(Q, todo, R, J)
            prev[todo] = err[todo]
            err[todo] = np.abs(R[todo]).max(axis=1)
        if np.any(err > ch.tol):
            raise _Fallback("Newton did not converge")
        if np.abs(Q - Qpred).max() > self.max_correction:  # (quaternion entries move by ≈ half the angle)
            raise _Fallback("corrector left the branch")
        return Q, R, J

    def _check(self, Q: np.ndarray, R: np.ndarray) -> None:
        ch = self.chain
        bad = np.flatnonzero(np.abs(R).max(axis=1) > CHECK_TOL)
        if bad.size:
            ch._check_residual(R[bad[0]])
        ch.check_limits_series(Q)  # the chain's check and tolerance (closed_chain.LIMIT_TOL)

    def _load_contact(self, Q, J, R, dth, ddth) -> LoadSeries:  # type: ignore[no-untyped-def]
        """τ and its derivatives under a "thesis" / "grasp" contact model (module text)."""
        if self.contact_derivative == "exact" and hasattr(self.contact, "sensitivities"):
            return self._load_grasp_exact(Q, J, R, dth, ddth)
        base = self._evaluate_contact(Q, J, dth, ddth)
        self._remember(Q, J, R, base["N"])
        act = base["active"]
        n = self.n

        at_q = base.get("at_q")

        def ev(Qx, Jx, dx, ddx):  # type: ignore[no-untyped-def]
            # (the differences in θ̇, θ̈ are at the base point's Q and J: its X*_l and factors)
            return self._evaluate_contact(Qx, J if Jx is None else Jx, dx, ddx, check=False, active=act,
                                          at_q=at_q if (Qx is Q and Jx is None) else None)

        D = self._stacked_differences(Q, base["N"], dth, ddth, ev)
        Dt = D[:, :n]
        return LoadSeries(base["tau"], Dt[:, :, :n], Dt[:, :, n:2 * n], Dt[:, :, 2 * n:], self._dependent(base, D))

    def _evaluate_contact(self, Q, J, dth, ddth, check: bool = True, active=None, at_q=None):  # type: ignore[no-untyped-def]
        """τ (K, n) under the chain's contact distribution, the tangents N and the
        distribution's active sets (grasp; None for the thesis).  ``at_q``: for the thesis, what
        depends on the configurations alone — the dual actions X*_l (K, g, 6, 6) and the
        distribution's factors — from a call at these Q, J (returned as ``out["at_q"]``)."""
        ch = self.chain
        dist = self.contact
        Jinv, Nt = self._tangents(Q, J, check)
        K = Q.shape[0]
        m, d = self.model, self.data
        V = np.einsum("kvn,kn->kv", Nt, dth)
        gam = self._drift_at(Q, J, V)
        A = np.einsum("kvn,kn->kv", Nt, ddth)
        A[:, self.dep_v] -= (Jinv @ gam)[:, :, 0]
        fr = ch.friction
        if hasattr(dist, "solve_samples"):  # the grasp: every sample's QP in one batched call
            Bf, _, _ = self._joint_forces(Q, V, A)
            if self.lean_values:
                # (solve_samples' distribution without the 16 torques, λ and the residual it also
                # assembles: the grounded joints' τ are X's first columns, as there)
                X, acts = dist.solve_active(J, Bf[:, self.active_v], active)
                return {"tau": X[:, self.ind_g], "N": Nt, "active": acts, "tau_dep": X[:, self.dep_g],
                        "V": V, "A": A}
            out = dist.solve_samples(J, Bf, active)
            return {"tau": out.tau[:, self.cols], "N": Nt, "active": out.info["active"],
                    "tau_dep": out.tau[:, self.dep_cols], "V": V, "A": A}
        if hasattr(dist, "solve_configurations"):  # the thesis: every sample at once (batched SVDs)
            fresh = at_q is None
            Bf, FE, XE = self._joint_forces(Q, V, A, dist, None if fresh else at_q[0])
            tau16, _, geo = dist.solve_configurations(J, Bf, FE, XE, None if fresh else at_q[1])
            return {"tau": tau16[:, self.cols], "N": Nt, "active": [None] * K, "tau_dep": tau16[:, self.dep_cols],
                    "V": V, "A": A, "at_q": (XE, geo)}
        # the per-sample reference: not reached with the package's distributions (the grasp's and the
        # thesis's have the batched calls above); a distribution with only ``solve``, and the tests
        # that compare the batched calls with it (test_distribution.py: solve_configurations removed)
        tau = np.empty((K, self.n))
        tau_dep = np.empty((K, len(self.dep_cols)))
        acts = []
        for k in range(K):
            b = pin.rnea(m, d, Q[k], V[k], A[k]).copy()
            FE = XE = None
            if dist.needs_e_wrench:
                FE = e_wrenches(m, d, dist.layout)[None]
                pin.forwardKinematics(m, d, Q[k])  # rnea leaves data.oMi as it found it
                XE = e_dual_actions(m, d, dist.layout)
            if fr is not None:
                b[6:] += fr.torque(V[k, 6:])
            out = dist.solve(J[k], b[None], FE, XE, None if active is None else active[k:k + 1])
            tau[k] = out.tau[0, self.cols]
            tau_dep[k] = out.tau[0, self.dep_cols]
            acts.append(None if "active" not in out.info else out.info["active"][0])
        return {"tau": tau, "N": Nt, "active": acts, "tau_dep": tau_dep, "V": V, "A": A}

    def _joint_forces(self, Q, V, A, thesis=None, XE=None):  # type: ignore[no-untyped-def]
        """b = RNEA(q, v, a) (K, nv) [N m, N] of every sample, the chain's joint friction added; with
        ``thesis`` (its distribution) also each sample's external wrenches F_E (K, g, 6) [N, N m] and
        dual actions X*_l (K, g, 6, 6) (from the placements; ``XE``: those of a call at the same Q,
        kept: X*_l depends on q alone), else None for both.  (One loop for :meth:`trajectory` and
        :meth:`_evaluate_contact`.)"""
        m, d = self.model, self.data
        K = len(Q)
        B = np.empty((K, m.nv))
        FE = None if thesis is None else np.empty((K, thesis.g, 6))
        fresh = thesis is not None and XE is None
        if fresh:
            XE = np.empty((K, thesis.g, 6, 6))
        rnea = pin.rnea
        for k in range(K):
            B[k] = rnea(m, d, Q[k], V[k], A[k])
            if thesis is not None:
                FE[k] = e_wrenches(m, d, thesis.layout)
                if fresh:
                    pin.forwardKinematics(m, d, Q[k])  # rnea leaves data.oMi as it found it
                    XE[k] = thesis.dual_actions(m, d)
        fr = self.chain.friction
        if fr is not None:
            B[:, 6:] += fr.torque(V[:, 6:])
        return B, FE, XE

    def _tangents(self, Q, J, check: bool):  # type: ignore[no-untyped-def]
        """J_dep⁻¹ (K, 6g, 6g) and the tangents N (K, 22, n), checking cond(J_dep)."""
        ch = self.chain
        K = Q.shape[0]
        memo = self._tangent_memo
        if self.lean_values and memo is not None and memo[0].shape == J.shape \
                and (not check or memo[3] == ch.cond_max) and np.array_equal(memo[0], J):
            # the last tangents' J_c again (the derivatives at the point the values were just taken
            # at: the positions unmoved): the same inverse and tangents, not computed again
            return memo[1], memo[2]
        Jdep = J[:, :, self.dep_v]
        Jinv = np.linalg.inv(Jdep)
        if check:
            # screen with ‖J‖_F ‖J⁻¹‖_F ≥ cond₂; the exact cond₂ only where the screen fails
            est = np.sqrt((Jdep ** 2).sum(axis=(1, 2)) * (Jinv ** 2).sum(axis=(1, 2)))
            sus = np.flatnonzero(~(est <= ch.cond_max))
            if sus.size:
                sv = np.linalg.svd(Jdep[sus], compute_uv=False)
                with np.errstate(divide="ignore"):
                    cond = np.where(sv[:, -1] > 0, sv[:, 0] / sv[:, -1], np.inf)
                if np.any(~(cond <= ch.cond_max)):
                    c = float(np.nanmax(np.where(np.isnan(cond), np.inf, cond)))
                    raise SingularityError(
                        f"dependent block of the constraint Jacobian is singular: cond = {c:.3e} > "
                        f"{ch.cond_max:.1e} with independent {ch.independent}; choose other independent "
                        f"coordinates", stage=ch.stage, legs=ch.grounded)
        Nt = np.zeros((K, self.model.nv, self.n))
        Nt[:, self.dep_v, :] = -Jinv @ J[:, :, self.ind_v]
        Nt[:, self.ind_v, np.arange(self.n)] = 1.0
        if self.lean_values:
            # (handed out again as they are: read-only, so that no caller's in-place write reaches the
            # next call's; memo[3] the cond_max they were checked against, None when not checked)
            Jinv.flags.writeable = Nt.flags.writeable = False
            self._tangent_memo = (J.copy(), Jinv, Nt, ch.cond_max if check else None)
        return Jinv, Nt

    def _evaluate(self, Q, J, dth, ddth, derivs: bool = False, check: bool = True,  # type: ignore[no-untyped-def]
                  motion_only: bool = False, jacobian_variations: bool = False):
        """τ (K, n) at configurations Q with J_c J; and the intermediates.  ``motion_only``:
        the motion, b = M a + h (active rows) and, with ``derivs``, their derivatives' data
        only — no distribution (what a contact model's exact derivatives start from).
        ``jacobian_variations`` (with ``derivs``): also δ_j J_c along the tangents
        (:meth:`_jacobian_variations`, ``out["dJ"]``), from which δ_j(J N e_i) = δ_j J_c N e_i
        follows without the per-direction kinematics-derivative passes."""
        ch = self.chain
        if self.contact is not None and not motion_only:
            return self._evaluate_contact(Q, J, dth, ddth, check=check)
        K = Q.shape[0]
        Jinv, Nt = self._tangents(Q, J, check)  # J_dep⁻¹ and the tangents, cond(J_dep) checked
        out = {"N": Nt}
        if not motion_only:
            SPall = self._operator(Nt)  # (K, n_g, n_act)
            SP = SPall[:, self.ind_g, :]  # (K, n, n_act)
            out["SP"], out["SPall"] = SP, SPall
        m, d = self.model, self.data
        V = np.einsum("kvn,kn->kv", Nt, dth)
        zero = np.zeros(m.nv)
        act = self.active_v
        B = np.empty((K, len(act)))
        if derivs and jacobian_variations:
            self._derivative_data_merged(Q, J, Nt, Jinv, V, ddth, out)
            A, B = out["A"], out["B"]
        elif derivs:
            n = self.n
            DJN = np.empty((K, n, self.n_con, m.nv))  # ∂(J N e_i)/∂q
            for k in range(K):
                for i in range(n):
                    pin.computeForwardKinematicsDerivatives(m, d, Q[k], Nt[k, :, i], zero)
                    for c, f in enumerate(self.frames):
                        DJN[k, i, 6 * c:6 * c + 6] = pin.getFrameVelocityDerivatives(m, d, f, _LOCAL)[0]
            # δ_j J N e_i = DJN[:, i] @ t_j  → (K, 6g, n_i, n_j)
            out["DJN_t"] = np.einsum("kicv,kvj->kcij", DJN, Nt)
            gam = self._drift_at(Q, J, V)
            out.update(Jinv=Jinv, V=V)
            # J_c a = −J̇_c v with a[ind] = θ̈: a = N θ̈ + a_d
            A = np.einsum("kvn,kn->kv", Nt, ddth)
            A[:, self.dep_v] -= (Jinv @ gam)[:, :, 0]
            Ms = np.empty((K, m.nv, m.nv))
            dRdq = np.empty((K, m.nv, m.nv))
            dRdv = np.empty((K, m.nv, m.nv))
            # the grip frames' acceleration J a_d + J̇ v at (q, v, a_d): its q-derivative is
            # ∂γ/∂q + ∂(J a_d)/∂q (a_d held), its v-derivative ∂γ/∂v — one pass for both
            dgdq = np.empty((K, self.n_con, m.nv))  # ∂γ/∂q + ∂(J a_d)/∂q
            dgdv = np.empty((K, self.n_con, m.nv))
            Ad = np.zeros((K, m.nv))
            Ad[:, self.dep_v] = A[:, self.dep_v] - np.einsum("kvn,kn->kv", Nt[:, self.dep_v, :], ddth)
            for k in range(K):
                pin.computeForwardKinematicsDerivatives(m, d, Q[k], V[k], Ad[k])
                for c, f in enumerate(self.frames):
                    _, aq, av, _ = pin.getFrameAccelerationDerivatives(m, d, f, _LOCAL)
                    dgdq[k, 6 * c:6 * c + 6] = aq
                    dgdv[k, 6 * c:6 * c + 6] = av
                dq_, dv_, M = pin.computeRNEADerivatives(m, d, Q[k], V[k], A[k])
                B[k] = d.tau[act]
                Ms[k] = M
                dRdq[k] = dq_
                dRdv[k] = dv_
            M = mirror_upper(Ms)
            ix = (slice(None), act[:, None], act[None, :])
            out["dgdv_a"] = dgdv[:, :, act]  # (∂γ/∂v vanishes on the locked legs' columns)
            out["dAddv_a"] = -Jinv @ out["dgdv_a"]
            out["dgdq_t"] = dgdq @ Nt
            out.update(M_a=M[ix], dRdq_a=dRdq[ix], dRdv_a=dRdv[ix], Ad=Ad)
        else:
            gam = self._drift_at(Q, J, V)
            # J_c a = −J̇_c v with a[ind] = θ̈: a = N θ̈ + a_d
            A = np.einsum("kvn,kn->kv", Nt, ddth)
            A[:, self.dep_v] -= (Jinv @ gam)[:, :, 0]
            for k in range(K):
                B[k] = pin.rnea(m, d, Q[k], V[k], A[k])[act]
        fr = ch.friction
        if fr is not None:
            tf = fr.torque(V[:, 6:])
            B[:, 6:] += tf[:, ch.idx_v_joints - 6]
        out["V"], out["A"] = V, A
        out["B"] = B
        if motion_only:
            return out
        out["tau"] = np.einsum("kna,ka->kn", SP, B)
        out["tau_dep"] = np.einsum("kna,ka->kn", SPall[:, self.dep_g, :], B)
        return out


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    """(K, 3, 3) rotation matrices of unit quaternions q (K, 4) = (x, y, z, w)."""
    x, y, z, w = q.T
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def _mm(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A B for stacks of 3 × 3 matrices (3, 3, K) (or (3, 3, 1): one for all)."""
    return A[:, 0, None] * B[None, 0] + A[:, 1, None] * B[None, 1] + A[:, 2, None] * B[None, 2]


def _mv(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A v for (3, 3, K) matrices and (3, K) vectors (either K may be 1)."""
    return A[:, 0] * v[0] + A[:, 1] * v[1] + A[:, 2] * v[2]


def _hat(p: np.ndarray) -> np.ndarray:
    """(K, 3, 3) the cross-product matrices p̂ (p̂ x = p × x) of p (K, 3)."""
    H = np.zeros((len(p), 3, 3))
    H[:, 0, 1], H[:, 0, 2] = -p[:, 2], p[:, 1]
    H[:, 1, 0], H[:, 1, 2] = p[:, 2], -p[:, 0]
    H[:, 2, 0], H[:, 2, 1] = -p[:, 1], p[:, 0]
    return H


def _log6(Rm: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(K, 6) log6 of the placements (R (K, 3, 3), p (K, 3)) as Pinocchio's ``log6`` (linear part
    first): ω = θ/sin θ · vee(R − Rᵀ)/2 with θ = atan2(‖vee(R − Rᵀ)‖/2, (tr R − 1)/2) (accurate at
    the closure, θ ≈ 1e-15), v = α p − ½ ω × p + β (ω·p) ω, α = θ sin θ / (2(1 − cos θ)),
    β = 1/θ² − sin θ / (2θ(1 − cos θ)), both by their series below θ = 1e-4."""
    sv = 0.5 * np.stack([Rm[:, 2, 1] - Rm[:, 1, 2], Rm[:, 0, 2] - Rm[:, 2, 0], Rm[:, 1, 0] - Rm[:, 0, 1]], axis=1)
    sn = np.sqrt((sv * sv).sum(axis=1))
    cs = 0.5 * (Rm[:, 0, 0] + Rm[:, 1, 1] + Rm[:, 2, 2] - 1.0)
    th = np.arctan2(sn, cs)
    small = th < 1e-4
    t2 = th * th
    ths = np.where(small, 1.0, th)
    ratio = np.where(small, 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0, ths / np.where(small, 1.0, sn))
    om = ratio[:, None] * sv
    st, ct = np.sin(ths), np.cos(ths)
    alpha = np.where(small, 1.0 - t2 / 12.0 - t2 * t2 / 720.0, ths * st / (2.0 * (1.0 - ct)))
    beta = np.where(small, 1.0 / 12.0 + t2 / 720.0, 1.0 / (ths * ths) - st / (2.0 * ths * (1.0 - ct)))
    v = alpha[:, None] * p - 0.5 * np.cross(om, p) + (beta * (om * p).sum(axis=1))[:, None] * om
    out = np.concatenate([v, om], axis=1)
    out[th > 3.0] = np.nan  # (near π vee(R − Rᵀ) loses the axis: left to Pinocchio's log6)
    return out


def _integrate_free_flyer(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(K, 7) the free flyer's q ⊕ v for K configurations q = (p, quaternion x y z w) and LOCAL
    velocities v = (v_lin, ω) at once: M₀ exp6(v) as Pinocchio's integrate (p₁ = p₀ + R₀ V(ω) v_lin,
    V = I + (1 − cos θ)/θ² ω̂ + (θ − sin θ)/θ³ ω̂², θ = ‖ω‖; the rotation as the quaternion product
    q₀ ⊗ (sin(θ/2) ω/θ, cos(θ/2)), where Pinocchio converts R₀ exp3(ω) back to a quaternion: equal
    to round-off), in the same hemisphere as q₀ and normalised to first order as Pinocchio does.
    Below θ = 1e-4 the three ratios by their Taylor series (error < 1e-17)."""
    p0, x, y, z, w = q[:, :3], q[:, 3], q[:, 4], q[:, 5], q[:, 6]
    u, om = v[:, :3], v[:, 3:]
    th2 = (om * om).sum(axis=1)
    th = np.sqrt(th2)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    c1 = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - np.cos(ths)) / (ths * ths))
    c2 = np.where(small, 1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0, (ths - np.sin(ths)) / (ths ** 3))
    sh = np.where(small, 0.5 - th2 / 48.0 + th2 * th2 / 3840.0, np.sin(0.5 * ths) / ths)
    wxu = np.cross(om, u)
    te = u + c1[:, None] * wxu + c2[:, None] * np.cross(om, wxu)  # V(ω) v_lin
    R = _quat_matrix(q[:, 3:7])  # R₀ te, R₀ from the unit quaternion
    out = np.empty_like(q)
    out[:, :3] = p0 + (R @ te[:, :, None])[:, :, 0]
    ex, ey, ez = (sh[:, None] * om).T
    ew = np.cos(0.5 * th)
    qx = w * ex + x * ew + y * ez - z * ey
    qy = w * ey - x * ez + y * ew + z * ex
    qz = w * ez + x * ey - y * ex + z * ew
    qw = w * ew - x * ex - y * ey - z * ez
    Qn = np.stack([qx, qy, qz, qw], axis=1)
    Qn *= np.where((Qn * q[:, 3:]).sum(axis=1) < 0, -1.0, 1.0)[:, None]
    Qn *= (0.5 * (3.0 - (Qn * Qn).sum(axis=1)))[:, None]  # first-order normalisation
    out[:, 3:] = Qn
    return out


def _mcross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The motion cross product a × b = (ω × v_b + v × ω_b, ω × ω_b) of twists a = (v, ω), b
    with their 6 components on the first axis (broadcast over the others)."""
    a0, a1, a2, a3, a4, a5 = a
    b0, b1, b2, b3, b4, b5 = b
    out = np.empty((6,) + np.broadcast_shapes(a.shape[1:], b.shape[1:]))
    out[0] = a4 * b2 - a5 * b1 + a1 * b5 - a2 * b4
    out[1] = a5 * b0 - a3 * b2 + a2 * b3 - a0 * b5
    out[2] = a3 * b1 - a4 * b0 + a0 * b4 - a1 * b3
    out[3] = a4 * b5 - a5 * b4
    out[4] = a5 * b3 - a3 * b5
    out[5] = a3 * b4 - a4 * b3
    return out


def _suffix(U: np.ndarray) -> np.ndarray:
    """Σ over the blocks after each one (exclusive), blocks on the last axis."""
    out = np.zeros_like(U)
    out[..., :-1] = np.cumsum(U[..., :0:-1], axis=-1)[..., ::-1]
    return out


def _prefix(U: np.ndarray) -> np.ndarray:
    """Σ over the blocks before each one (exclusive), blocks on the last axis."""
    out = np.zeros_like(U)
    out[..., 1:] = np.cumsum(U[..., :-1], axis=-1)
    return out


def _point_key(*xs: np.ndarray) -> tuple:
    """A point (θ, θ̇, θ̈) as exact bytes with shapes: equal keys are the same arrays bit for bit."""
    out = []
    for x in xs:
        a = np.ascontiguousarray(x, dtype=float)
        out += [a.shape, a.tobytes()]
    return tuple(out)


class _Fallback(Exception):
    """The warm start is not trusted: continue from q_start instead."""
