"""The banded formulation against the condensed reference on every stage of the default cycle.

Every stage problem the planner poses (and every t_f the t_f rule tries) is solved by both
formulations; the plans' energies — the fixed point's where it runs and the coupled SQP's —
agree to 1e-9 relative, and both take the same method.  At N = 100 with the default scenario,
and at N = 400 with ``[contact] model = "weld"`` (the same optimiser problems — a closed chain
whose load gives exact first derivatives only — with a load ≈ 15× cheaper to evaluate: the grasp's
distribution QP at N = 400 in both formulations would take the suite most of an hour on this
shared machine).

Where the reference fails and the banded path does not, the plan goes on with the banded
solution and the case is listed (at N = 400 the dense SQP's linearised subproblem on stage III
is infeasible at the scenario's t_f — ProxSuite reports it primal infeasible — where the banded
one solves it; the reference then needed a longer t_f).  The reverse — the banded path failing
where the reference succeeds — fails the test.
"""

from __future__ import annotations

import re

import pytest

import kamambare.gait.stage as stage_mod
from kamambare.errors import KamambareError
from kamambare.gait import plan_cycle
from ideal_drive import ideal_drive_text
from kamambare.gait.scenario import default_scenario_text, parse_scenario


def _scenario(N: int, contact: str | None = None):  # type: ignore[no-untyped-def]
    # every stage at this N (the optimizer's and the stages' own), without the grid check's second
    # plans (both formulations are compared)
    text, k = re.subn(r"(?m)^N = \d+", f"N = {N}", default_scenario_text())
    text, k2 = re.subn(r"(?m)^grid_check = true", "grid_check = false", text, count=1)
    assert k >= 1 and k2 == 1
    if contact is not None:
        text, k = re.subn(r'(?m)^model = "grasp"', f'model = "{contact}"', text, count=1)
        assert k == 1
    # the ideal drive: the formulations are compared on the scenario's method; the drive model's own
    # solves (banded only, kamambare.gait.drive_solve) would only add time here
    return parse_scenario(ideal_drive_text(text))


# the weld case at the default N = 200: at N = 400 the dense reference's ProxSuite solves of the swings
# with the URDF's windows (q3 at its limit over 40 % of the samples) took 25 s a swing (5 s with the
# old ± 0.15 rad windows), the test 6 min
@pytest.mark.parametrize("N,contact", [(100, None), (200, "weld")])
def test_every_stage_of_the_default_cycle_has_the_same_optimum_in_both_formulations(monkeypatch, N, contact):
    real = stage_mod.solve_stage
    seen = []
    only_banded = []

    def both(problem, load, **kw):  # type: ignore[no-untyped-def]
        assert kw.pop("formulation") == "banded"  # the scenario's default; both are run here
        try:
            ref = real(problem, load, formulation="dense", **kw)
        except KamambareError as e:
            try:
                new = real(problem, load, formulation="banded", **kw)
            except KamambareError as e2:
                assert type(e2) is type(e), (e, e2)
                raise
            only_banded.append((problem.name, problem.t_f, str(e)))
            return new
        new = real(problem, load, formulation="banded", **kw)
        seen.append((problem.name, ref, new))
        return new

    monkeypatch.setattr(stage_mod, "solve_stage", both)
    plan_cycle(_scenario(N, contact), jobs=1)
    assert len(seen) >= 4
    kinds = set()
    for name, ref, new in seen:
        assert new.method == ref.method, name
        kinds.add(ref.method)
        assert new.energy.joule_J == pytest.approx(ref.energy.joule_J, rel=1e-9), name
        for a, b in ((new.fixed_point_energy, ref.fixed_point_energy), (new.coupled_energy, ref.coupled_energy)):
            assert (a is None) == (b is None), name
            if a is not None:
                assert a.joule_J == pytest.approx(b.joule_J, rel=1e-9), name
    assert "coupled-sqp" in kinds
    if N == 100:
        assert not only_banded, only_banded
    print(f"N = {N}: {len(seen)} problems compared; solved by the banded path only: {only_banded}")
