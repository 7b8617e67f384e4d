"""The thesis's figures (ch. 6) as PNG files, drawn from a results.json document.

One figure per quantity, one subplot per stage (time from the stage's start [s]):

=========================  ============================================  ==============
file                       quantity                                      thesis figures
=========================  ============================================  ==============
joint_angles.png           θ of every moving joint [rad]                 6.5, 6.14
platform.png               P(t) − P(0) [m] and roll/pitch/yaw [rad]      6.6, 6.7
                           of the platform over the cycle
gripper_path.png           the swinging gripper's A_l(t), world [m]      6.15
load_torques.png           joint-side load torque τ [N m]                6.8, 6.16
currents.png               armature current i_a [A] and ±I_max           6.9, 6.17
voltages.png               armature voltage V_a [V] and ±V_max           6.10, 6.18
power.png                  Σ V_a i_a and Σ R_a i_a² [W]                  6.11, 6.19
convergence.png            ‖T^k − T^(k−1)‖∞ [N m], log axis, and ξ       6.12, 6.20
total_current.png          Σ |i_a| [A] and its cap                       6.13, 6.21, 6.24
kinetic_energy.png         ½ vᵀ M(q) v of the robot over the cycle [J]   6.25
                           (Pinocchio computeKineticEnergy) and the
                           centre of mass's ½ m v_c,x², v_c,y², v_c,z²
gripper_wrench.png         each gripping leg's wrench over its bounds    — (issue 11;
                           (output.wrench_plot)                          not in thesis)
=========================  ============================================  ==============

The platform's rotations are the roll-pitch-yaw angles (X-Y-Z about the world axes,
``pinocchio.rpy.matrixToRpy``) of its orientation: for the small tilts of a support stage
they are the rotations about the axes of {P} of fig. 6.7 to first order.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

from ..parallel import fork_map  # noqa: E402
from ..robot.model import URDF_PATH, build_robot_model, leg_index  # noqa: E402
from .results import stage_time_offsets  # noqa: E402
from .wrench_plot import plot_gripper_wrenches  # noqa: E402

DPI = 90


def _grid(n: int, title: str) -> tuple[plt.Figure, list[plt.Axes]]:
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    # Fixed margins, not constrained layout: the layout engine cost more than the drawing.
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.2 * rows), squeeze=False)
    fig.subplots_adjust(left=0.08 if cols > 1 else 0.14, right=0.98, bottom=0.22 / rows + 0.02,
                        top=1 - 0.3 / (3.2 * rows) - 0.04, wspace=0.32, hspace=0.55)
    fig.suptitle(title)
    flat = list(axes.ravel())
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def _times(s: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Sample times of a stage: t_0..t_N and t_1..t_N [s]."""
    t = np.linspace(0.0, s["t_f"], s["N"] + 1)
    return t, t[1:]


def _per_stage(results: dict[str, Any], title: str, ylabel: str,
               draw: Callable[[plt.Axes, dict[str, Any]], None], path: Path, xlabel: str = "t [s]") -> Path:
    stages = results["stages"]
    fig, axes = _grid(len(stages), title)
    for ax, s in zip(axes, stages):
        ax.set_title(f"{s['name']} ({s['kind']}, legs {', '.join(map(str, s['legs']))})", fontsize=9)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        draw(ax, s)  # (after the labels: a drawing may say what its own axis holds)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6, ncol=2)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _joint_series(key: str, sample: str) -> Callable[[plt.Axes, dict[str, Any]], None]:
    def draw(ax: plt.Axes, s: dict[str, Any]) -> None:
        t0, t1 = _times(s)
        for j in s["joints"]:
            ax.plot(t0 if sample == "state" else t1, j[key], label=j["name"], lw=1)
    return draw


def _currents(ax: plt.Axes, s: dict[str, Any]) -> None:
    _joint_series("current", "input")(ax, s)
    imax = max((j["I_max"] for j in s["joints"]), default=None)
    if imax:
        ax.axhline(imax, color="k", ls="--", lw=0.8)
        ax.axhline(-imax, color="k", ls="--", lw=0.8)


def _voltages(vmax: float) -> Callable[[plt.Axes, dict[str, Any]], None]:
    def draw(ax: plt.Axes, s: dict[str, Any]) -> None:
        _joint_series("voltage", "input")(ax, s)
        ax.axhline(vmax, color="k", ls="--", lw=0.8)
        ax.axhline(-vmax, color="k", ls="--", lw=0.8)
    return draw


def _power(R_a: float) -> Callable[[plt.Axes, dict[str, Any]], None]:
    def draw(ax: plt.Axes, s: dict[str, Any]) -> None:
        _, t1 = _times(s)
        i = np.array([j["current"] for j in s["joints"]]).reshape(-1, s["N"])
        V = np.array([j["voltage"] for j in s["joints"]]).reshape(-1, s["N"])
        ax.plot(t1, np.sum(V * i, axis=0), label="Σ V_a i_a (electrical)")
        ax.plot(t1, np.sum(R_a * i**2, axis=0), label="Σ R_a i_a² (Joule)")
    return draw


def _convergence(xi: float | None, sqp_tol: float | None, sqp_flat: float | None
                 ) -> Callable[[plt.Axes, dict[str, Any]], None]:
    """The fixed point's ‖T^k − T^(k−1)‖∞ [N m] against ξ, or, where the coupled SQP planned,
    the size of its steps (on the currents [A] and the angles [rad]) against its two stops:
    the tolerance, and the larger step accepted when it predicts no decrease."""
    def draw(ax: plt.Axes, s: dict[str, Any]) -> None:
        h = [x for x in s["residual_history"] if x is not None and x > 0]
        if h:
            ax.semilogy(np.arange(1, len(h) + 1), h, "o-", ms=3)
        if s["method"] == "fixed-point":
            if xi:
                ax.axhline(xi, color="k", ls="--", lw=0.8, label="ξ")
        else:
            ax.set_ylabel("SQP step, ‖Δi‖∞ [A] or ‖Δθ‖∞ [rad]", fontsize=8)
            if sqp_tol:
                ax.axhline(sqp_tol, color="k", ls="--", lw=0.8, label="SQP tolerance")
            if sqp_flat:
                ax.axhline(sqp_flat, color="k", ls=":", lw=0.8, label="… if no decrease predicted")
    return draw


def _total_current(limits: dict[str, float]) -> Callable[[plt.Axes, dict[str, Any]], None]:
    def draw(ax: plt.Axes, s: dict[str, Any]) -> None:
        _, t1 = _times(s)
        i = np.abs(np.array([j["current"] for j in s["joints"]]).reshape(-1, s["N"]))
        ax.plot(t1, i.sum(axis=0), label="Σ|i_a|")
        cap = limits.get("total_current_stage_A") if s["kind"] == "support" else \
            limits.get("total_current_swing_leg_A")
        if cap:
            ax.axhline(cap, color="r", ls="--", lw=0.8, label=f"cap {cap:g} A")
    return draw


def _cycle_axes(results: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cycle time, q and v over the whole cycle (each stage's samples, back to back)."""
    ts, qs, vs = [], [], []
    for t0, s in zip(stage_time_offsets(results), results["stages"]):
        t, _ = _times(s)
        ts.append(t0 + t)
        qs.append(np.asarray(s["q"], dtype=float))
        vs.append(np.asarray(s["v"], dtype=float))
    return np.concatenate(ts), np.vstack(qs), np.vstack(vs)


def _stage_lines(ax: plt.Axes, results: dict[str, Any]) -> None:
    for t0 in stage_time_offsets(results)[1:]:
        ax.axvline(t0, color="0.6", lw=0.6, ls=":")


def plot_platform(results: dict[str, Any], path: Path) -> Path:
    t, q, _ = _cycle_axes(results)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True, layout="constrained")
    fig.suptitle("Platform centre P and orientation over the cycle (figs. 6.6, 6.7)")
    d = q[:, :3] - q[0, :3]
    for k, lab in enumerate("xyz"):
        a1.plot(t, d[:, k], label=f"{lab}_P − {lab}_P(0)")
    a1.set_ylabel("displacement [m]")
    rpy = np.array([pin.rpy.matrixToRpy(pin.Quaternion(qq[3:7]).toRotationMatrix()) for qq in q])
    for k, lab in enumerate(("roll (x)", "pitch (y)", "yaw (z)")):
        a2.plot(t, rpy[:, k], label=lab)
    a2.set_ylabel("rotation [rad]")
    a2.set_xlabel("cycle time [s]")
    for ax in (a1, a2):
        _stage_lines(ax, results)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_gripper_paths(results: dict[str, Any], path: Path, model: pin.Model) -> Path | None:
    swings = [s for s in results["stages"] if s["kind"] == "swing"]
    if not swings:
        return None
    data = model.createData()
    fig, axes = _grid(len(swings), "Swinging gripper point A_l in the world (fig. 6.15)")
    for ax, s in zip(axes, swings):
        t, _ = _times(s)
        for leg in s["legs"]:
            fid = leg_index(model, leg).frame_A
            pts = []
            for qq in s["q"]:
                pin.framesForwardKinematics(model, data, np.asarray(qq, dtype=float))
                pts.append(data.oMf[fid].translation.copy())
            pts = np.array(pts)
            for k, lab in enumerate("xyz"):
                ax.plot(t, pts[:, k], label=f"{lab}_A{leg}")
        ax.set_title(s["name"], fontsize=9)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("position [m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def kinetic_energy(results: dict[str, Any], model: pin.Model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cycle time [s], the robot's kinetic energy ½ vᵀ M(q) v [J] and the centre of mass's
    ½ m v_c,k² [J] for k = x, y, z (world axes), at every sample of the cycle."""
    t, q, v = _cycle_axes(results)
    data = model.createData()
    m = pin.computeTotalMass(model)
    ke = np.empty(len(t))
    com = np.empty((len(t), 3))
    for k in range(len(t)):
        ke[k] = pin.computeKineticEnergy(model, data, q[k], v[k])
        pin.centerOfMass(model, data, q[k], v[k])
        com[k] = 0.5 * m * data.vcom[0] ** 2
    return t, ke, com


def plot_kinetic_energy(results: dict[str, Any], path: Path, model: pin.Model) -> Path:
    t, ke, com = kinetic_energy(results, model)
    fig, ax = plt.subplots(figsize=(8, 3.6), layout="constrained")
    ax.plot(t, ke, "k", label="robot ½ vᵀM v")
    for k, lab in enumerate("xyz"):
        ax.plot(t, com[:, k], lw=0.9, label=f"CoM ½ m v_{lab}²")
    _stage_lines(ax, results)
    ax.set_xlabel("cycle time [s]")
    ax.set_ylabel("kinetic energy [J]")
    ax.set_title("Kinetic energy over the cycle (fig. 6.25)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def write_plots(results: dict[str, Any], directory: str | Path, jobs: int | None = None) -> list[Path]:
    """Draw every figure of the module table into ``directory`` (created), on ``jobs``
    processes (default: the CPUs available); return the files."""
    tasks = figure_tasks(results, directory)
    files: list[Path | None] = [None] * len(tasks)
    for k, f in fork_map(tasks, jobs):
        files[k] = f
    return [f for f in files if f is not None]


def figure_tasks(results: dict[str, Any], directory: str | Path) -> list[Callable[[], Path | None]]:
    """One task per figure (each draws and writes its file, returns its path or None): they are
    independent, so a caller may run them on worker processes along with other work."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    urdf = results.get("scenario", {}).get("urdf") or URDF_PATH
    model = build_robot_model(urdf)
    R_a = float(results["motor"]["R_a"])
    limits = results.get("limits", {})
    vmax = float(limits.get("V_max_V", results["motor"]["V_max"]))
    # (matplotlib's tick layout is most of the time, about 0.5 s a figure)
    figures: list[Callable[[], Path | None]] = [
        lambda: _per_stage(results, "Joint angles (figs. 6.5, 6.14)", "θ [rad]",
                           _joint_series("theta", "state"), out / "joint_angles.png"),
        lambda: plot_platform(results, out / "platform.png"),
        lambda: plot_gripper_paths(results, out / "gripper_path.png", model),
        lambda: _per_stage(results, "Joint-side load torques (figs. 6.8, 6.16)", "τ [N m]",
                           _joint_series("tau_load", "input"), out / "load_torques.png"),
        lambda: _per_stage(results, "Armature currents (figs. 6.9, 6.17)", "i_a [A]", _currents,
                           out / "currents.png"),
        lambda: _per_stage(results, "Armature voltages (figs. 6.10, 6.18)", "V_a [V]", _voltages(vmax),
                           out / "voltages.png"),
        lambda: _per_stage(results, "Total motor power (figs. 6.11, 6.19)", "power [W]", _power(R_a),
                           out / "power.png"),
        lambda: _per_stage(results, "Convergence (figs. 6.12, 6.20): the fixed point's residual, or the SQP's steps",
                           "‖T^k − T^(k−1)‖∞ [N m]",
                           _convergence(results.get("optimizer", {}).get("xi"),
                                        results.get("optimizer", {}).get("sqp_step_tol"),
                                        results.get("optimizer", {}).get("sqp_flat_step_tol")),
                           out / "convergence.png", xlabel="iteration k"),
        lambda: _per_stage(results, "Total current of the moving motors (figs. 6.13, 6.21, 6.24)", "Σ|i_a| [A]",
                           _total_current(limits), out / "total_current.png"),
        lambda: plot_kinetic_energy(results, out / "kinetic_energy.png", model),
        lambda: plot_gripper_wrenches(results, out / "gripper_wrench.png"),
    ]
    return figures
