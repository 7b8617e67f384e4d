"""The figures' readability rules, checked on the matplotlib objects: legends outside the
data, limit lines labelled with their values, whole-number iteration ticks, a zoom inset
where the signals change in a small part of a stage, stage names on cycle-time axes, and
the swing's target and via-point drawn where results.json puts them."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from kamambare.output import plots  # noqa: E402
from kamambare.output.results import build_results  # noqa: E402


@pytest.fixture
def results(synthetic_stages, synthetic_scenario):
    return build_results(synthetic_stages, synthetic_scenario)


def test_activity_window_finds_where_the_curves_change():
    t = np.linspace(0, 40, 401)
    y = np.where(t > 37, np.sin(t - 37), 0.0)
    lo, hi = plots.activity_window(t, [y, 2 * y])
    assert 37 <= lo and hi <= 40 and hi - lo < 3.1
    assert plots.activity_window(t, [np.zeros_like(t)]) == (0.0, 40.0)
    lo, hi = plots.activity_window(t, [np.sin(t)])  # changes everywhere: (almost) the whole axis
    assert hi - lo > 0.7 * 40


def _draw(results, drawer, s):
    fig, ax = plt.subplots()
    drawer(ax, s)
    plots._zoom_inset(ax, s)
    plots._legend_below(ax)
    fig.canvas.draw()
    return fig, ax


def test_currents_limit_lines_labelled_legend_outside(results):
    s = results["stages"][0]
    fig, ax = _draw(results, plots._currents, s)
    texts = [t.get_text() for t in ax.texts]
    imax = max(j["I_max"] for j in s["joints"])
    assert f"+I_max = {imax:g} A" in texts and f"−I_max = −{imax:g} A" in texts
    leg = ax.get_legend().get_window_extent()
    assert leg.y1 < ax.get_window_extent().y0  # below the axes: never on the data or the lines
    plt.close(fig)


def test_a_stage_that_moves_late_gets_a_zoom_inset(results):
    s = dict(results["stages"][0])
    n = s["N"]
    late = np.zeros(n)
    late[-5:] = [0.1, 0.5, 1.0, 0.4, 0.05]
    s["joints"] = [dict(s["joints"][0], current=list(late))]
    fig, ax = _draw(results, plots._joint_series("current", "input"), s)
    insets = [c for c in ax.child_axes]
    assert len(insets) == 1 and insets[0].get_title().startswith("zoom: ")
    lo, hi = insets[0].get_xlim()
    assert hi - lo < 0.35 * s["t_f"] and hi > 0.8 * s["t_f"]
    plt.close(fig)
    fig, ax = _draw(results, plots._joint_series("current", "input"), results["stages"][0])
    assert not ax.child_axes  # a swing that moves throughout: no inset
    plt.close(fig)


def test_convergence_ticks_are_whole_iterations(results):
    s = dict(results["stages"][0], residual_history=[1.0, 0.1, 0.01], method="fixed-point")
    fig, ax = plt.subplots()
    plots._convergence(1e-7, None, None)(ax, s)
    ax.set_xlim(0.7, 3.3)
    ticks = ax.get_xticks()
    assert np.allclose(ticks, np.round(ticks))
    assert any("ξ = 1e-07 N m" == t.get_text() for t in ax.texts)
    plt.close(fig)


def test_gripper_path_marks_target_and_via_point(results, tmp_path, monkeypatch):
    from kamambare.robot.model import build_robot_model

    swing = next(s for s in results["stages"] if s["kind"] == "swing")
    swing["grip_target"] = [0.3, 0.2, 0.0]
    swing["lift_height_m"] = 0.05
    captured = {}
    real_savefig = plt.Figure.savefig

    def keep(fig, path, **kw):
        captured["fig"] = fig
        return real_savefig(fig, path, **kw)

    monkeypatch.setattr(plt.Figure, "savefig", keep)
    monkeypatch.setattr(plt, "close", lambda fig=None: None)
    plots.plot_gripper_paths(results, tmp_path / "g.png", build_robot_model())
    ax = captured["fig"].axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_allclose(lines["target"].get_ydata(), swing["grip_target"])
    assert lines["target"].get_xdata()[0] == pytest.approx(swing["t_f"])
    via = lines["via-point"].get_ydata()
    start = np.array([lines[f"{c}_A{swing['legs'][0]}"].get_ydata()[0] for c in "xyz"])
    np.testing.assert_allclose(via, 0.5 * (start + np.array(swing["grip_target"])) + [0, 0, 0.05])


def test_cycle_plots_name_the_stages(results, tmp_path, monkeypatch):
    captured = {}
    real_savefig = plt.Figure.savefig
    monkeypatch.setattr(plt.Figure, "savefig", lambda fig, p, **kw: (captured.setdefault("fig", fig),
                                                                       real_savefig(fig, p, **kw)))
    monkeypatch.setattr(plt, "close", lambda fig=None: None)
    plots.plot_platform(results, tmp_path / "p.png")
    texts = [t.get_text() for t in captured["fig"].axes[0].texts]
    assert texts == [s["name"] for s in results["stages"]]
    styles = {ln.get_linestyle() for ln in captured["fig"].axes[0].get_lines() if len(ln.get_xdata()) > 2}
    assert len(styles) == 3  # x, y, z told apart where they coincide


def test_stage_titles_say_leg_or_legs(results, tmp_path, monkeypatch):
    """A swing of one leg is titled "(swing, leg 2)", two gripping legs "(support, legs 1, 3)" (every
    stage had "legs", also "legs 2")."""
    captured = {}
    real_savefig = plt.Figure.savefig
    monkeypatch.setattr(plt.Figure, "savefig", lambda fig, p, **kw: (captured.setdefault("fig", fig),
                                                                       real_savefig(fig, p, **kw)))
    monkeypatch.setattr(plt, "close", lambda fig=None: None)
    two = dict(results["stages"][1], name="III (l=2,4)", kind="support", legs=[2, 4])
    plots._per_stage(dict(results, stages=[results["stages"][0], two]), "Armature currents", "i_a [A]",
                     plots._currents, tmp_path / "c.png")
    titles = [ax.get_title() for ax in captured["fig"].axes if ax.get_title() and "zoom" not in ax.get_title()]
    s = results["stages"][0]
    assert titles == [f"{s['name']} ({s['kind']}, leg {s['legs'][0]})", "III (l=2,4) (support, legs 2, 4)"]
