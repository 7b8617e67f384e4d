"""One joint's hold-and-dash under the RS-540 / 70103 drive (scripts/dash_reduced.py): the plan model's
exact discrete optimum (ZOH current per interval, the switch at the midpoint speed; onset enumerated, the
dash a least-squares problem) converges to the continuous-time optimum computed without a grid
(reachability Gramian by quadrature, minimised over the dash's duration), on the graded grid that gives
the last 10 % of t_f half of N.  And the optimum motion does not depend on R_a: under current control the
electromechanical time constant J_m R_a/(K_b K_m) sets no time scale of the dash (docs/drive-and-grid.md).
"""

from __future__ import annotations

import importlib.util
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kamambare.mechanics.drive import DriveParams
from kamambare.robot.params import MotorParams

_spec = importlib.util.spec_from_file_location(
    "dash_reduced", Path(__file__).resolve().parents[2] / "scripts" / "dash_reduced.py")
dash = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dash)  # type: ignore[union-attr]

TAU, D, TF = 4.0, 0.3, 40.0  # joint load [N m], lift [rad], t_f [s]


def graded(N: int) -> np.ndarray:
    """Δt_j [s]: the first 90 % of t_f in N/2 intervals, the last 10 % in N/2."""
    return np.concatenate([np.full(N // 2, 0.9 * TF / (N // 2)), np.full(N // 2, 0.1 * TF / (N // 2))])


@pytest.fixture(scope="module")
def continuous():  # type: ignore[no-untyped-def]
    return dash.continuous_optimum(MotorParams(), TF, TAU, D, DriveParams())


def test_hold_and_dash_converges_to_the_continuous_optimum(continuous) -> None:  # type: ignore[no-untyped-def]
    cont, T = continuous
    assert 0.5 < T < 1.0  # the dash lasts ≈ 0.76 s: a time scale of the trade-off, not of τ_m = 32 ms
    err = []
    for N in (200, 400):
        loss, _k, _ = dash.discrete_optimum(MotorParams(), graded(N), TAU, D, DriveParams())
        err.append((loss - cont) / cont)
    # measured: +0.025 %, +0.007 % (N = 100: +0.23 %)
    assert 0 < err[0] < 5e-4 and 0 < err[1] < 1.5e-4 and err[1] < err[0] / 2.5


def test_the_dash_does_not_depend_on_R_a() -> None:
    m = MotorParams()
    l1, k1, u1 = dash.discrete_optimum(m, graded(100), TAU, D, DriveParams())
    l2, k2, u2 = dash.discrete_optimum(replace(m, R_a=10 * m.R_a), graded(100), TAU, D, DriveParams())
    assert k1 == k2 and np.allclose(u1, u2, rtol=1e-12, atol=1e-15) and l2 == pytest.approx(10 * l1, rel=1e-12)
