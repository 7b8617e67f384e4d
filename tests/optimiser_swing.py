"""The realistic swing of leg 2 used by the optimiser's tests (brief: stance → new grip)."""

from __future__ import annotations

from kamambare.optimise.qp import JointSpec, StageProblem
from kamambare.robot.params import MotorParams

R = 1.0 / 719.0
STANCE = (0.0, 0.6, -2.17)  # q1, q2, q3 [rad]; q4 = 0 (link 5 vertical, gripper ≈ 0.23 m below E)
LIFT_Q2 = 0.9  # via-point of q2 at mid-time: lifts the gripper clear of the surface


def swing_problem(J_m: float = 1e-3, N: int = 100, t_f: float = 60.0, I_max: float = 2.8,
                  cap: float | None = None, name: str = "II (l=2)") -> StageProblem:
    specs = (
        JointSpec("leg2_q1", 0.0, 0.3, -0.78, 0.59, I_max),
        JointSpec("leg2_q2", 0.6, 0.6, -0.3, 1.4, I_max, ((N // 2, LIFT_Q2),)),
        JointSpec("leg2_q3", -2.17, -2.17, -2.8, -0.5, I_max),
    )
    return StageProblem(name, specs, N, t_f, MotorParams(J_m=J_m), R, V_max=12.0,
                        total_current_cap=cap)


def cold_start(p: StageProblem):  # type: ignore[no-untyped-def]
    """The banded stage of ``p`` and the SQP's start, the T = 0 QPs' point: (stage, W0, θ, θ̇)."""
    import numpy as np

    from kamambare.optimise.banded import build_banded_stage

    st = build_banded_stage(p)
    W0 = np.column_stack([s.w for s in st.solve_all(np.zeros((p.N, len(p.joints))))])
    th, dth, _ = st.trajectory(W0)
    return st, W0, th, dth


def sqp_with_switch(monkeypatch, switch: str, p: StageProblem, load, start=None):  # type: ignore[no-untyped-def]
    """``p``'s banded SQP from the T = 0 QPs' point (``start``: :func:`cold_start`'s, if the caller
    has it) with the ``banded_sqp`` module switch ``switch`` on, then off:
    {True: (sqp, state, history, converged, reason), False: (...)}, each run on a fresh
    :class:`BandedSQP` of one shared banded stage."""
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    st, W0, th, dth = cold_start(p) if start is None else start
    runs = {}
    for on in (True, False):
        monkeypatch.setattr(banded_sqp, switch, on)
        sqp = BandedSQP(p, load, st)
        runs[on] = (sqp, *sqp.solve(W0, th[1:], dth[1:]))
    return runs


def repair_until_exact(sqp, data, active, max_repairs: int = 20):  # type: ignore[no-untyped-def]
    """Repair ``active`` on ``data`` (``sqp.kkt(..., repair=True)``) until the step is exact (no
    further set); returns (the last kkt output, the active set it holds)."""
    for _ in range(max_repairs):
        out = sqp.kkt(data, active, repair=True)
        assert out is not None
        if out[3] is None:
            return out, active
        active = out[3]
    raise AssertionError(f"the repairs did not settle in {max_repairs}")


def first_subproblem(N: int = 300, k: int = 1, with_piqp_data: bool = False):  # type: ignore[no-untyped-def]
    """The banded SQP of this swing (J_m = 5e-6, from the T = 0 QPs) and its k-th subproblem's
    data, with PIQP's active set of it: (sqp, data, (ag, ax)), or (sqp, data, data_piqp, PIQP's
    result) with ``with_piqp_data``."""

    from kamambare.mechanics.loads import SwingLoad
    from kamambare.optimise import banded_sqp
    from kamambare.optimise.banded_sqp import BandedSQP

    p, load = swing_problem(J_m=5e-6, N=N), SwingLoad(2)
    st, W0, th, dth = cold_start(p)
    sqp = BandedSQP(p, load, st)
    seen = []
    real = BandedSQP.subproblem

    def spy(self, data, data_piqp, fallback=None, *same_qp):  # type: ignore[no-untyped-def]
        seen.append((data, data_piqp() if callable(data_piqp) else data_piqp))
        return real(self, data, data_piqp, fallback, *same_qp)

    BandedSQP.subproblem = spy
    try:
        sqp.solve(W0, th[1:], dth[1:], max_iterations=k)
    finally:
        BandedSQP.subproblem = real
    data, data_piqp = seen[k - 1]
    res, _ = sqp.piqp(data_piqp)
    if with_piqp_data:
        return sqp, data, data_piqp, res
    return sqp, data, banded_sqp.piqp_active_set(res, data)
