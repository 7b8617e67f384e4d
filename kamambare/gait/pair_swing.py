"""Two legs swinging at once (the thesis's stages II and IV, and the two lifts of III, run
together in its 260 s cycle): two swing stages of the same t_f, held by the legs that grip
and do not swing.

With the platform held still, a leg in the air is a tree of its own: its joint torques
depend on its own motion only (RNEA on the subtree), so each leg's problem is the
:class:`~kamambare.gait.swing.SwingStage`'s, planned alone; the two are then given the
same t_f (the longer of the two after their t_f rules, the other planned again for it), and
the holding legs' torques are computed with both legs moving (the closed chain's inverse
dynamics, :meth:`SupportChain.holding_torque_series_legs`).  Each leg keeps its own
7 A cap (§6.5, fig. 6.24), so the stage stays within the 14 A per stage.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace


from ..errors import InfeasibleError
from ..mechanics.closed_chain import SupportChain
from ..mechanics.drive import holding_drive_torque
from ..optimise.stage_result import StageResult
from ..robot.model import JOINT_NAMES, leg_index
from .accounting import account_energy
from .context import GaitState, WalkContext
from .scenario import Stage as StageSpec
from .support import grip_drift
from .swing import SwingStage

#: At most this many re-plans to bring the two legs to one t_f (each t_f rule only lengthens).
SAME_T_F_ROUNDS = 4


@dataclass
class PairSwingStage:
    """``first`` and ``second`` (swings of two legs; ``second.concurrent``) as one stage."""

    first: StageSpec
    second: StageSpec

    @property
    def spec(self) -> StageSpec:
        """The pair as one stage spec (name "<first> + <second>", the longer t_f)."""
        return replace(self.first, name=f"{self.first.name} + {self.second.name}",
                       t_f=max(self.first.t_f, self.second.t_f))

    def _holders(self, state: GaitState) -> tuple[int, ...]:
        legs = {self.first.leg, self.second.leg}
        holders = tuple(g for g in state.gripping if g not in legs)
        if len(holders) < 2:
            raise InfeasibleError(f"legs {sorted(legs)} cannot swing at once: only {list(holders)} would hold the "
                                  f"platform (gripping: {state.gripping}); at least two must", stage=self.spec.name)
        return holders

    def _stages(self, state: GaitState, t_f: float | None = None) -> tuple[SwingStage, SwingStage]:
        holders = self._holders(state)
        mk = lambda sp: SwingStage(replace(sp, grounded=holders, t_f=sp.t_f if t_f is None else t_f))  # noqa: E731
        return mk(self.first), mk(self.second)

    def end_state(self, ctx: WalkContext, state: GaitState) -> GaitState:
        """Both legs placed at their targets (at rest): each leg's end state, one after the other."""
        a, b = self._stages(state)
        mid = a.end_state(ctx, state)
        end = b.end_state(ctx, GaitState(q=mid.q, gripping=state.gripping))
        on = [leg for leg in (self.first.leg, self.second.leg)
              if abs(ctx.height(ctx.gripper_point(end.q, leg))) < 1e-9]
        gripping = tuple(sorted((set(state.gripping) - {self.first.leg, self.second.leg}) | set(on)))
        return GaitState(q=end.q, gripping=gripping)

    def plan(self, ctx: WalkContext, state: GaitState) -> tuple[StageResult, GaitState]:
        t0 = time.perf_counter()
        holders = self._holders(state)
        a, b = self._stages(state)
        ra, _ = a.plan(ctx, state)
        rb, _ = b.plan(ctx, state)
        for _ in range(SAME_T_F_ROUNDS):  # the same t_f for both (each rule only lengthens)
            if abs(ra.t_f - rb.t_f) <= 1e-12 * max(ra.t_f, 1.0):
                break
            t = max(ra.t_f, rb.t_f)
            a2, b2 = self._stages(state, t)
            if ra.t_f < t:
                ra, _ = a2.plan(ctx, state)
            else:
                rb, _ = b2.plan(ctx, state)
        else:
            raise InfeasibleError(f"the two swings did not settle on one t_f ({ra.t_f:g} s, {rb.t_f:g} s)",
                                  stage=self.spec.name)
        res = self._merge(ctx, state, holders, ra, rb)
        res.t_proc_s = time.perf_counter() - t0
        end = self.end_state(ctx, state)
        return res, GaitState(q=res.q[-1].copy(), gripping=end.gripping, t=state.t + res.t_f)  # type: ignore[index]

    def _merge(self, ctx: WalkContext, state: GaitState, holders: tuple[int, ...], ra: StageResult,
               rb: StageResult) -> StageResult:
        la, lb = int(self.first.leg), int(self.second.leg)  # type: ignore[arg-type]
        res = StageResult(name=self.spec.name, kind="swing", legs=(la, lb), grounded=holders,
                          method=ra.method if ra.method == rb.method else f"{ra.method}+{rb.method}",
                          t_f=ra.t_f, N=ra.N, grid=ra.grid)
        res.iterations = max(ra.iterations, rb.iterations)
        res.converged = bool(ra.converged and rb.converged)
        res.residual_history = list(ra.residual_history) if len(ra.residual_history) >= len(rb.residual_history) \
            else list(rb.residual_history)
        res.lipschitz_bound = max(ra.lipschitz_bound, rb.lipschitz_bound)
        res.spectral_radius = max(ra.spectral_radius, rb.spectral_radius)
        for key in ("fixed_point_joule_energy_J", "coupled_joule_energy_J"):
            va, vb = getattr(ra, key), getattr(rb, key)
            if va is not None and vb is not None:
                setattr(res, key, va + vb)
        res.t_f_extensions = [{**e, "leg": la} for e in ra.t_f_extensions] + \
                             [{**e, "leg": lb} for e in rb.t_f_extensions]
        res.notes = [f"leg {la}: {n}" for n in ra.notes] + [f"leg {lb}: {n}" for n in rb.notes]
        res.joints = list(ra.joints) + list(rb.joints)
        q, v, a = ra.q.copy(), ra.v.copy(), ra.a.copy()  # type: ignore[union-attr]
        ib = leg_index(ctx.model, lb)
        q[:, list(ib.idx_q)] = rb.q[:, list(ib.idx_q)]  # type: ignore[index]
        v[:, list(ib.idx_v)] = rb.v[:, list(ib.idx_v)]  # type: ignore[index]
        a[:, list(ib.idx_v)] = rb.a[:, list(ib.idx_v)]  # type: ignore[index]
        res.q, res.v, res.a = q, v, a
        # the holding legs' torques with both legs moving
        mobility = 6 + 4 * len(holders) - 6 * len(holders)
        ground_joints = [JOINT_NAMES[4 * (g - 1) + i] for g in holders for i in range(4)]
        chain = SupportChain(ctx.model, holders, state.q, tuple(ground_joints[:max(mobility, 0)]),
                             stage=res.name, gravity_world=ctx.gravity)
        ia, iv = leg_index(ctx.model, la), ib
        cq = list(ia.idx_q) + list(ib.idx_q)
        cv = list(ia.idx_v) + list(iv.idx_v)
        tau_all, _ = chain.holding_torque_series_legs((la, lb), q[1:, cq], v[1:, cv], a[:, cv])
        hold = [nm for nm in JOINT_NAMES if not (nm.startswith(f"leg{la}_") or nm.startswith(f"leg{lb}_"))]
        cols = [JOINT_NAMES.index(nm) for nm in hold]
        tau = tau_all[:, cols]
        i_hold = ctx.r * holding_drive_torque(tau, ctx.scenario.drive) / ctx.motor.K_m  # a static hold through the drive
        res.holding_torque = tau
        res.holding_current = i_hold
        res.holding_joule_energy_J = ctx.motor.R_a * res.integral(i_hold ** 2)
        res.closure_residual_max = grip_drift(ctx, holders, state.q, q)
        # the books on the merged series (every motor once, the holding ones with both legs moving);
        # the constraints are each leg's own problem's
        account_energy(res, ctx.motor, ctx.r, ctx.scenario.drive)
        if ra.active_constraints is not None and rb.active_constraints is not None:
            ca, cb = ra.active_constraints, rb.active_constraints
            res.active_constraints = {
                "counts": {k: ca["counts"][k] + cb["counts"].get(k, 0) for k in ca["counts"]},
                "rows": {k: ca["rows"][k] + cb["rows"].get(k, 0) for k in ca["rows"]},
                "tolerance": ca["tolerance"]}
            res.constraints = {"legs": {f"leg{la}": ra.constraints, f"leg{lb}": rb.constraints}}
        return res
