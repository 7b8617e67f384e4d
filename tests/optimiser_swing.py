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
