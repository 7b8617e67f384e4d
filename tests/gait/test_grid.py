"""The grid check: the 2N plan decides, and a stage over the tolerance is not called converged."""

from __future__ import annotations

from dataclasses import dataclass, replace

import pytest

from kamambare.gait.grid import check_grid
from kamambare.gait.scenario import default_scenario
from kamambare.optimise.stage_result import StageResult


@dataclass
class _Ctx:
    scenario: object


class _Stage:
    """Plans with a Joule loss E(N) = 1 + 1/N (first order in the grid)."""

    def plan(self, ctx, start):
        N = ctx.scenario.optimizer.N
        res = StageResult(name="S", kind="swing", legs=(2,), grounded=(1, 3), method="m", t_f=1.0, N=N,
                          converged=True)
        res.energy_balance = {"stage": {"joule_J": 1.0 + 1.0 / N}}
        return res, None


@pytest.mark.parametrize("N, ok", [(20, False), (200, True)])
def test_the_2N_plan_decides(N, ok):
    sc = default_scenario()
    ctx = _Ctx(replace(sc, optimizer=replace(sc.optimizer, N=N)))
    res, _ = _Stage().plan(ctx, None)
    check_grid(ctx, _Stage(), None, res)
    g = res.grid_error_estimate
    fine = 1.0 + 1.0 / (2 * N)
    assert g["N_fine"] == 2 * N and g["joule_fine_J"] == pytest.approx(fine)
    assert g["relative_change"] == pytest.approx((1.0 / (2 * N)) / fine)
    assert g["within_tolerance"] is ok and res.converged is ok
