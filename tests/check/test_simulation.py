"""The plan replayed through Pinocchio's constrained dynamics (mechanics.simulation).

Stage I of the default walk (grasp contact) is planned, written as results.json would
hold it, and simulated: tracking ≤ 1e-3 rad, feedback ≤ 5 % RMS of the feedforward,
the simulated gripper wrenches within 1 N of the planned ones and within the
gripper's bounds (planned with the default tracking margin; planned to the bound, they
overshoot it), the Joule loss within 2 %.  The same loop with the load term of the feedforward flipped (the printed sign of
(5.23)) or the rotors' inertia left out of the plant misses the targets: the check can fail.
"""

import numpy as np
import pytest
from ideal_drive import ideal_scenario

from kamambare import gait
from kamambare.check.simulation_report import checks
from kamambare.gait.planner import build_walk
from kamambare.mechanics.drive import DriveParams
from kamambare.mechanics.simulation import SimulationSettings, simulate_stage, stage_plan
from kamambare.output.results import build_results


@pytest.fixture(scope="module")
def stage_one():
    sc = ideal_scenario()
    ctx = gait.WalkContext.from_scenario(sc)
    stage = build_walk(sc)[0]
    res, _ = stage.plan(ctx, gait.initial_state(ctx))
    doc = build_results([res], sc)
    return ctx, doc["stages"][0]


def run(ctx, s, **kw):
    drive = ctx.scenario.drive  # the plan's drive: its currents, and the simulated ones, go through it
    return simulate_stage(ctx.model, stage_plan(s, ctx.motor, ctx.r, drive), ctx.motor, ctx.r, drive=drive, **kw)


def test_stage_one_simulates_as_planned(stage_one):
    ctx, s = stage_one
    out = run(ctx, s)
    assert out["step_s"] <= s["dt"] / 20 + 1e-15
    assert out["tracking_error_max_rad"] <= 1e-3
    assert out["feedback_rms_share"] <= 0.05
    assert abs(out["joule_relative_difference"]) <= 0.02
    assert out["wrench_difference_max"] <= 1.0  # [N, N m]
    assert out["wrench_undetermined_dim"] == 0  # two grips: λ is determined by the motion
    c = checks(out, s["wrench_bounds"])
    assert all(v["pass"] for k, v in c.items() if k != "wrench_utilisation_max"), c


def test_stage_one_simulated_wrenches_within_the_bounds(stage_one):
    """Planned with the default tracking margin (3 % of each wrench bound left to the
    joint loops) the simulated wrenches stay within the gripper's own bounds."""
    ctx, s = stage_one
    c = checks(run(ctx, s), s["wrench_bounds"])
    assert c["wrench_utilisation_max"]["value"] <= 1.0 + 1e-6, c["wrench_utilisation_max"]


def test_planned_to_the_bound_the_simulated_wrench_overshoots_it():
    """Why the margin: with tracking_margin = 0 stage I's plan holds the bending moment at its
    bound at every sample and the feedback pushes the simulated one past it (1.014 at the
    end of the stroke's dash, measured) — over the check's 1 % slack: the check can fail."""
    import dataclasses

    sc = ideal_scenario()
    # at N = 100, where it was measured (at the default N = 200 the overshoot is 1.0076: still past
    # the bound, within the check's 1 % slack)
    sc = dataclasses.replace(sc, contact=dataclasses.replace(sc.contact, tracking_margin=0.0),
                             optimizer=dataclasses.replace(sc.optimizer, N=100))
    ctx = gait.WalkContext.from_scenario(sc)
    res, _ = build_walk(sc)[0].plan(ctx, gait.initial_state(ctx))
    s = build_results([res], sc)["stages"][0]
    c = checks(run(ctx, s), s["wrench_bounds"])
    assert c["wrench_utilisation_max"]["value"] > 1.01
    assert not c["wrench_utilisation_max"]["pass"]


def test_a_wrong_feedforward_sign_is_caught(stage_one):
    ctx, s = stage_one
    out = run(ctx, s, ff_load_sign=-1.0)
    c = checks(out, s["wrench_bounds"])
    assert not c["tracking_error_max_rad"]["pass"]
    assert not c["feedback_rms_share"]["pass"]
    assert out["wrench_difference_max"] > 10.0


def test_a_missing_rotor_inertia_is_caught(stage_one):
    """Feedforward without the rotor term u/r (the reflected inertia and damping dropped)."""
    ctx, s = stage_one
    s2 = dict(s, joints=[dict(j, u=[0.0] * len(j["u"])) for j in s["joints"]])
    out = run(ctx, s2)
    assert out["tracking_error_max_rad"] > 1e-3 or out["feedback_rms_share"] > 0.05


def test_fewer_than_twenty_substeps_refused(stage_one):
    ctx, s = stage_one
    with pytest.raises(Exception, match="substeps"):
        run(ctx, s, settings=SimulationSettings(substeps=10))


def test_results_carry_the_contact_model_and_the_gripper_wrenches(stage_one):
    """results.json's per-stage contact keys; the grips' vertical forces carry the robot's
    weight (table 6.2: 8.29 kg) — the motion is slow: its inertial forces stay below 1.5 N
    (1.1 N in the last sample at N = 200, where the stage's final dash stops; 0.6 N at N = 100)."""
    ctx, s = stage_one
    assert s["contact_model"] == "grasp"
    assert set(s["gripper_wrench"]) == {"leg1", "leg3"}
    W = np.array([np.asarray(w, float) for w in s["gripper_wrench"].values()])
    assert W.shape == (2, s["N"], 6)
    np.testing.assert_allclose(W[:, :, 2].sum(axis=0), 8.29 * 9.81, atol=1.5)
    b = s["wrench_bounds"]
    assert {"mu", "normal_pull_N", "normal_push_N", "clamp_N", "bending_Nm", "torsion_Nm", "axes"} <= set(b)
    n = np.asarray(b["axes"]["leg1"], float)[0]
    np.testing.assert_allclose(n, [0.0, 0.0, 1.0], atol=1e-9)  # the outward surface normal


def test_simulate_command_without_results(tmp_path):
    from kamambare import cli

    assert cli.main(["simulate", str(tmp_path)]) == 2
    assert not (tmp_path / "simulation.json").exists()


@pytest.fixture(scope="module")
def graded_stage_one():
    """Stage I (ideal drive) on a graded grid: half of N = 100 intervals in the last 10 % of t_f."""
    import dataclasses

    from kamambare.optimise.time_grid import TimeGrid

    sc = ideal_scenario()
    sc = dataclasses.replace(sc, drive=DriveParams.ideal(), optimizer=dataclasses.replace(sc.optimizer, grid_check=False),
                             stages=tuple(dataclasses.replace(st, N=100, grid=TimeGrid.parse([[0.9, 0.5], [0.1, 0.5]]))
                                          if st.name == "I" else st for st in sc.stages))
    ctx = gait.WalkContext.from_scenario(sc)
    res, _ = build_walk(sc)[0].plan(ctx, gait.initial_state(ctx))
    return ctx, build_results([res], sc)["stages"][0]


def test_a_graded_plan_simulates_as_planned(graded_stage_one):
    """results.json carries a graded grid's Δt_j; the simulation steps each interval by Δt_j / 20 and
    meets the same targets as on the uniform grid (tracking, feedback, Joule loss within 2 %)."""
    ctx, s = graded_stage_one
    d = np.asarray(s["dts"], float)
    assert s["dt"] is None and s["grid"] == [[0.9, 0.5], [0.1, 0.5]] and d.shape == (100,)
    np.testing.assert_allclose(d[:50], 0.9 * s["t_f"] / 50)
    np.testing.assert_allclose(d[50:], 0.1 * s["t_f"] / 50)
    out = run(ctx, s)
    assert out["tracking_error_max_rad"] <= 1e-3
    assert out["feedback_rms_share"] <= 0.05
    assert abs(out["joule_relative_difference"]) <= 0.02
    assert out["wrench_difference_max"] <= 1.0


def test_a_graded_plan_replayed_on_a_uniform_grid_is_caught(graded_stage_one):
    """The same plan with its dts dropped (the simulation then assumes t_f / N) misses the targets:
    the check sees the grid."""
    ctx, s = graded_stage_one
    out = run(ctx, dict(s, dts=None, dt=s["t_f"] / s["N"]))
    assert out["tracking_error_max_rad"] > 1e-3 or abs(out["joule_relative_difference"]) > 0.02


def test_the_simulation_figure_keeps_its_legend_readable_and_off_the_data(synthetic_stages, synthetic_scenario,
                                                                         tmp_path, monkeypatch):
    """simulation.png: each stage's legend below its axes in a readable size (it sat on the curves at
    5 pt, unreadable at the figure's 90 dpi), and a feedback share under 0.1 % not shown as "0.0 %"."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from kamambare.check.simulation_report import plot_simulation
    from kamambare.output.results import build_results

    results = build_results(synthetic_stages, synthetic_scenario)
    sim = {"stages": [{"name": s["name"], "gripper_wrench": {f"leg{leg}": np.ones((s["N"], 6)) for leg in (1, 3)},
                       "tracking_error_max_rad": 3e-5,
                       "feedback_rms_share": 3e-4, "joule_simulated_J": 1.0, "joule_planned_J": 1.0}
                      for s in results["stages"]]}
    captured = {}
    real_savefig = plt.Figure.savefig
    monkeypatch.setattr(plt.Figure, "savefig", lambda fig, p, **kw: (captured.setdefault("fig", fig),
                                                                       real_savefig(fig, p, **kw)))
    monkeypatch.setattr(plt, "close", lambda fig=None: None)
    plot_simulation(sim, results, tmp_path / "simulation.png")
    fig = captured["fig"]
    fig.canvas.draw()
    for ax in fig.axes:
        if not ax.get_title():
            continue
        assert "fb 0.03 %" in ax.get_title(), ax.get_title()
        leg = ax.get_legend()
        assert min(t.get_fontsize() for t in leg.get_texts()) >= 7
        assert leg.get_window_extent().y1 < ax.get_window_extent().y0  # below the axes, off the data


def test_simulate_interrupted_while_it_writes_leaves_no_temporary(synthetic_stages, synthetic_scenario, tmp_path,
                                                                   monkeypatch):
    """Ctrl-C between writing simulation.json's temporary and its rename: no simulation.json.tmp left in
    the plan's directory (its name was fixed and nothing removed it), no simulation.json half-made."""
    from pathlib import Path

    import kamambare.check.simulation_report as report
    from kamambare.output.results import write_results

    results = build_results(synthetic_stages, synthetic_scenario)
    write_results(tmp_path / "results.json", results)
    monkeypatch.setattr(report, "simulate_results", lambda *a, **kw: {"stages": [], "pass": True})

    def interrupted(self, target):
        raise KeyboardInterrupt

    monkeypatch.setattr(Path, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        report.simulate_directory(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]
