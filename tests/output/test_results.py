"""results.json: schema, no NaN, energies recomputed independently from the written series."""

from __future__ import annotations

import copy
import json
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from kamambare.errors import InputError
from kamambare.optimise.stage_result import JointSeries, StageResult
from kamambare.output.results import (
    SCHEMA,
    build_results,
    read_results,
    stage_energies,
    validate_results,
    write_results,
)
from kamambare.robot.model import JOINT_NAMES
from kamambare.robot.params import MotorParams


@pytest.fixture(scope="module")
def scenario(synthetic_scenario):
    return synthetic_scenario


@pytest.fixture(scope="module")
def results(synthetic_stages, scenario):
    return build_results(synthetic_stages, scenario)


def _const_stage(current: float, voltage: float, t_f: float, N: int, n_joints: int = 1) -> StageResult:
    z = np.zeros(N)
    joints = [JointSeries(f"leg2_q{k + 1}", "independent", 2.8, -1.0, 1.0, np.zeros(N + 1), np.zeros(N + 1),
                          z, z, z, np.full(N, current), np.full(N, voltage)) for k in range(n_joints)]
    q = np.zeros((N + 1, 23))
    q[:, 6] = 1.0
    return StageResult("II (l=2)", "swing", (2,), (1, 3), "fixed-point", t_f, N, q=q,
                       v=np.zeros((N + 1, 22)), a=np.zeros((N, 22)), joints=joints)


def test_constant_current_energies_by_hand():
    # 2 A through R_a = 0.5 Ω for 10 s in each of 3 motors at 6 V: E = 3·0.5·4·10 = 60 J,
    # electrical 3·6·2·10 = 360 J, charge 3·2·10/3600 A h, peak 2 A, peak total 6 A.
    motor = replace(MotorParams(), R_a=0.5)
    e = stage_energies(_const_stage(-2.0, -6.0, 10.0, 50, n_joints=3), motor)
    assert e["joule_energy_J"] == pytest.approx(60.0, rel=1e-12)
    assert e["electrical_energy_J"] == pytest.approx(360.0, rel=1e-12)
    assert e["charge_Ah"] == pytest.approx(60.0 / 3600.0, rel=1e-12)
    assert e["peak_current_A"] == pytest.approx(2.0)
    assert e["peak_total_current_A"] == pytest.approx(6.0)
    assert e["holding_joule_energy_J"] == 0.0


def test_graded_grid_energies_by_hand():
    """A graded grid (the last 10 % of t_f holds half of N): i = 1 A on the first half of the
    intervals (0.9 s each, 9 s in all) and 3 A on the second (0.1 s each), so E = R_a (1² · 9 + 3² · 1) J,
    every sum weighted by its own Δt_j (a uniform Δt would give R_a (1² · 5 + 3² · 5))."""
    from kamambare.optimise.time_grid import TimeGrid

    motor = replace(MotorParams(), R_a=0.5)
    N, t_f = 20, 10.0
    stage = _const_stage(0.0, 0.0, t_f, N, n_joints=1)
    stage.grid = TimeGrid(((0.9, 0.5), (0.1, 0.5)))
    stage.joints[0].current = np.r_[np.full(10, 1.0), np.full(10, 3.0)]
    stage.joints[0].voltage = np.r_[np.full(10, 2.0), np.full(10, -1.0)]
    stage.holding_current = np.column_stack([np.r_[np.full(10, 0.5), np.full(10, 2.0)]])
    e = stage_energies(stage, motor)
    assert e["joule_energy_J"] == pytest.approx(0.5 * (1.0 * 9.0 + 9.0 * 1.0), rel=1e-12)
    assert e["holding_joule_energy_J"] == pytest.approx(0.5 * (0.25 * 9.0 + 4.0 * 1.0), rel=1e-12)
    assert e["electrical_energy_J"] == pytest.approx(2.0 * 9.0 - 3.0 * 1.0 + e["holding_joule_energy_J"], rel=1e-12)
    assert e["charge_Ah"] * 3600 == pytest.approx(1.0 * 9.0 + 3.0 * 1.0 + 0.5 * 9.0 + 2.0 * 1.0, rel=1e-12)


def test_schema_and_top_level(results, tmp_path):
    path = write_results(tmp_path / "results.json", results)
    text = path.read_text()
    for bad in ("NaN", "Infinity"):
        assert bad not in text
    doc = read_results(path)
    assert doc["schema"] == SCHEMA == "kamambare.plan/1"
    assert doc["joint_names"] == list(JOINT_NAMES)
    assert set(doc["motor"]) == {"R_a", "K_m", "K_b", "J_m", "B_m", "r", "V_max"}
    assert doc["motor"]["r"] == pytest.approx(1 / 719.0)
    assert doc["gravity"] == [0.0, 0.0, -9.81]
    s = doc["stages"][0]
    N = s["N"]
    assert np.shape(s["q"]) == (N + 1, 23) and np.shape(s["v"]) == (N + 1, 22) and np.shape(s["a"]) == (N, 22)
    assert s["dt"] == pytest.approx(s["t_f"] / N)
    assert s["lipschitz_bound"] is None  # NaN in the StageResult → null
    for j in s["joints"]:
        assert len(j["theta"]) == N + 1 and len(j["current"]) == N


def test_energies_recomputed_from_json_series(results, tmp_path, synthetic_stages):
    """Plain-Python sums over the numbers in the file (not the numpy code under test)."""
    doc = read_results(write_results(tmp_path / "r.json", results))
    R = doc["motor"]["R_a"]
    tot_j = tot_q = 0.0
    for s, src in zip(doc["stages"], synthetic_stages):
        dt = s["t_f"] / s["N"]
        joule = elec = charge = peak = 0.0
        peak_tot = 0.0
        for j in range(s["N"]):
            col = 0.0
            for jt in s["joints"]:
                i, V = jt["current"][j], jt["voltage"][j]
                joule += R * i * i * dt
                elec += V * i * dt
                charge += abs(i) * dt
                peak = max(peak, abs(i))
                col += abs(i)
            peak_tot = max(peak_tot, col)
        hold = 0.0
        hq = 0.0
        for row in s["holding_current"]:
            for i in row:
                hold += R * i * i * dt
                hq += abs(i) * dt
        assert s["joule_energy_J"] == pytest.approx(joule, rel=1e-9)
        assert s["holding_joule_energy_J"] == pytest.approx(hold, rel=1e-9)
        assert s["holding_joule_energy_J"] == pytest.approx(src.holding_joule_energy_J, rel=1e-9)
        assert s["electrical_energy_J"] == pytest.approx(elec + hold, rel=1e-9)
        assert s["charge_Ah"] == pytest.approx((charge + hq) / 3600, rel=1e-9)
        assert s["peak_current_A"] == pytest.approx(peak, rel=1e-12)
        assert s["peak_total_current_A"] == pytest.approx(peak_tot, rel=1e-12)
        tot_j += joule
        tot_q += (charge + hq) / 3600
    t = doc["totals"]
    assert t["joule_energy_J"] == pytest.approx(tot_j, rel=1e-9)
    assert t["charge_Ah"] == pytest.approx(tot_q, rel=1e-9)
    assert t["battery_share"] == pytest.approx(tot_q / 14.0, rel=1e-9)
    assert t["cycle_time_s"] == pytest.approx(sum(s["t_f"] for s in doc["stages"]))


def test_totals_displacement_from_first_and_last_configuration(synthetic_stages, scenario):
    stages = copy.deepcopy(synthetic_stages)
    stages[-1].q[-1, :3] += [0.03, 0.04, 0.0]  # the last sample's platform moved by (3, 4, 0) cm
    t = build_results(stages, scenario)["totals"]
    assert t["platform_displacement_m"] == pytest.approx([0.03, 0.04, 0.0], abs=1e-12)
    assert t["platform_displacement_norm_m"] == pytest.approx(0.05, abs=1e-12)
    assert t["mean_speed_m_s"] == pytest.approx(0.05 / t["cycle_time_s"])


def test_nan_in_a_series_is_refused_naming_stage_and_joint(synthetic_stages, scenario):
    stages = copy.deepcopy(synthetic_stages)
    stages[1].joints[2].current[5] = float("nan")
    with pytest.raises(InputError, match=r"II \(l=4\).*leg4_q3 current.*non-finite.*\[5\]"):
        build_results(stages, scenario)


def test_wrong_shape_is_refused(synthetic_stages, scenario):
    stages = copy.deepcopy(synthetic_stages)
    stages[0].q = stages[0].q[:-1]
    with pytest.raises(InputError, match=r"q.*shape"):
        build_results(stages, scenario)


def test_write_refuses_nan_document(results, tmp_path):
    doc = copy.deepcopy(results)
    doc["totals"]["joule_energy_J"] = math.nan
    with pytest.raises(ValueError):
        write_results(tmp_path / "x.json", doc)
    assert list(tmp_path.iterdir()) == []  # no partial or temporary file left


@pytest.mark.parametrize("edit, key", [
    (lambda d: d.__setitem__("schema", "kamambare.plan/0"), "schema"),
    (lambda d: d["stages"][0].pop("joule_energy_J"), "stages[0].joule_energy_J"),
    (lambda d: d["stages"][1]["q"].pop(), "stages[1].q"),
    (lambda d: d["stages"][0]["joints"][1]["current"].append(0.0), "stages[0].joints[1].current"),
    (lambda d: d["totals"].pop("charge_Ah"), "totals.charge_Ah"),
])
def test_read_results_names_the_broken_key(results, tmp_path, edit, key):
    doc = copy.deepcopy(results)
    edit(doc)
    p = tmp_path / "r.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError) as ei:
        read_results(p)
    assert f"key {key}" in str(ei.value) and str(p) in str(ei.value)


def test_read_results_rejects_nan_literal_and_malformed(results, tmp_path):
    p = tmp_path / "r.json"
    text = json.dumps(results, separators=(",", ":"))
    assert '"lipschitz_bound":null' in text
    p.write_text(text.replace('"lipschitz_bound":null', '"lipschitz_bound":NaN', 1))
    with pytest.raises(InputError, match="malformed JSON"):
        read_results(p)
    p.write_text("{")
    with pytest.raises(InputError, match="malformed JSON"):
        read_results(p)
    with pytest.raises(InputError, match="not found"):
        read_results(tmp_path / "missing.json")


def test_validate_accepts_its_own_output(results):
    assert validate_results(copy.deepcopy(results)) is not None


@settings(deadline=None, max_examples=100)
@given(arrays(np.float64, st.tuples(st.integers(1, 4), st.integers(2, 30)),
              elements=st.floats(-5, 5, allow_nan=False)),
       st.floats(0.1, 100.0))
def test_energy_inequalities(cur, t_f):
    """Cauchy–Schwarz: (Σ|i|Δt)² ≤ n t_f Σ i² Δt; peak ≤ peak total ≤ n·peak; E ≥ 0."""
    n, N = cur.shape
    stage = _const_stage(0.0, 0.0, t_f, N, n_joints=n)
    for k, j in enumerate(stage.joints):
        j.current = cur[k]
    motor = MotorParams()
    e = stage_energies(stage, motor)
    E, Q = e["joule_energy_J"], e["charge_Ah"] * 3600
    assert E >= 0
    assert Q**2 <= n * t_f * E / motor.R_a * (1 + 1e-9) + 1e-12
    assert e["peak_current_A"] <= e["peak_total_current_A"] * (1 + 1e-12) + 1e-15
    assert e["peak_total_current_A"] <= n * e["peak_current_A"] * (1 + 1e-12) + 1e-15


def test_kinetic_energy_of_the_plots_against_crba(results, robot_model):
    """plots.kinetic_energy (computeKineticEnergy, centerOfMass) against ½ vᵀ M v from crba
    and the centre of mass's velocity from finite differences of its position."""
    import pinocchio as pin

    from kamambare.output.plots import kinetic_energy

    t, ke, com = kinetic_energy(results, robot_model)
    data = robot_model.createData()
    m = pin.computeTotalMass(robot_model)
    s = results["stages"][0]
    q, v = np.array(s["q"]), np.array(s["v"])
    for k in (0, 7, 15, 29):
        M = pin.crba(robot_model, data, q[k])
        M = np.triu(M) + np.triu(M, 1).T
        assert ke[k] == pytest.approx(0.5 * v[k] @ M @ v[k], rel=1e-10, abs=1e-15)
        h = 1e-6
        c_plus = pin.centerOfMass(robot_model, data, pin.integrate(robot_model, q[k], h * v[k]))
        c_minus = pin.centerOfMass(robot_model, data, pin.integrate(robot_model, q[k], -h * v[k]))
        vc = (c_plus - c_minus) / (2 * h)
        np.testing.assert_allclose(com[k], 0.5 * m * vc**2, rtol=1e-5, atol=1e-12)
    assert len(t) == sum(st["N"] + 1 for st in results["stages"])
    assert ke.max() > 0
