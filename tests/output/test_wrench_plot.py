"""The gripper-wrench figure's utilisation against hand values, and the figure written."""

import numpy as np

from kamambare.output.wrench_plot import plot_gripper_wrenches, utilisation

BOUNDS = {"mu": 0.5, "normal_pull_N": 50.0, "normal_push_N": 100.0, "clamp_N": 40.0, "bending_Nm": 4.0,
          "torsion_Nm": 1.0}
AXES = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]  # n, t1, t2 (world)


def test_utilisation_by_hand():
    w = np.array([[3.0, -1.0, 20.0, 0.5, -2.0, 0.25],   # push 20 N, |f_t| ≤ 3 N, bending 2 N m, torsion 0.25
                  [0.0, 0.0, -25.0, 0.0, 0.0, -1.0]])   # pull 25 N, torsion at its bound
    u = utilisation(w, AXES, BOUNDS)
    np.testing.assert_allclose(u["normal"], [0.2, 0.5])
    np.testing.assert_allclose(u["tangential"], [3.0 / (0.5 * 60.0), 0.0])
    np.testing.assert_allclose(u["bending"], [0.5, 0.0])
    np.testing.assert_allclose(u["torsion"], [0.25, 1.0])


def test_figure_written(tmp_path):
    N = 5
    w = np.zeros((N, 6))
    w[:, 2] = 40.0
    stage = {"name": "I", "t_f": 1.0, "N": N, "contact_model": "grasp", "gripper_wrench": {"leg1": w.tolist()},
             "wrench_bounds": {**BOUNDS, "axes": {"leg1": AXES}}}
    other = {**stage, "name": "I'", "contact_model": "weld", "wrench_bounds": None}
    path = plot_gripper_wrenches({"stages": [stage, other], "scenario": {"surface_normal": [0, 0, 1]}},
                                 tmp_path / "w.png")
    assert path.stat().st_size > 5000
    assert plot_gripper_wrenches({"stages": [{"name": "x"}]}, tmp_path / "none.png") is None
