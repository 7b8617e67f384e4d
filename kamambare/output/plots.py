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

from pathlib import Path
from typing import Any, Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

from ..parallel import fork_map  # noqa: E402
from ..robot.model import URDF_PATH, build_robot_model, leg_index  # noqa: E402
from ..optimise.time_grid import times_of  # noqa: E402
from .results import stage_time_offsets  # noqa: E402
from .figure_grid import stage_grid  # noqa: E402
from .wrench_plot import plot_gripper_wrenches  # noqa: E402

DPI = 100
LEGEND_FONT = 8
#: A stage whose motion fills less than this share of its time axis gets an inset enlarging it.
ZOOM_BELOW = 0.35


def _legend_below(ax: plt.Axes) -> None:
    """The axes' legend under its x label, outside the data and the limit lines."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, fontsize=LEGEND_FONT, ncol=min(4, len(handles)), loc="upper center",
                  bbox_to_anchor=(0.5, -0.2), frameon=False, handlelength=1.6, columnspacing=1.0)


def _limit_line(ax: plt.Axes, y: float, text: str, color: str = "k", ls: str = "--") -> None:
    """A horizontal limit line with its value written on it (right end, above the line)."""
    ax.axhline(y, color=color, ls=ls, lw=0.9)
    ax.annotate(text, xy=(0.99, y), xycoords=("axes fraction", "data"), ha="right",
                va="top" if y >= 0 else "bottom", fontsize=7.5, color=color,
                bbox=dict(boxstyle="square,pad=0.1", fc="white", ec="none", alpha=0.8))


def _times(s: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Sample times of a stage: t_0..t_N and t_1..t_N [s]."""
    t = times_of(s["t_f"], s["N"], s.get("dts"))  # a graded grid's own times
    return t, t[1:]


def activity_window(t: np.ndarray, ys: list[np.ndarray], share: float = 0.8) -> tuple[float, float]:
    """The shortest span of ``t`` [s] that holds ``share`` of the curves' total variation
    Σ_curves Σ_k |y_(k+1) − y_k| (all curves on one scale: the figure's): where a figure's
    signals change.  The whole of ``t`` when nothing changes."""
    var = np.zeros(len(t) - 1)
    for y in ys:
        y = np.asarray(y, dtype=float)
        if y.shape == t.shape and np.isfinite(y).all():
            var += np.abs(np.diff(y))
    total = var.sum()
    if len(t) < 3 or total <= 0:
        return float(t[0]), float(t[-1])
    c = np.concatenate([[0.0], np.cumsum(var)])  # c[k]: the variation up to t[k]
    best = (float(t[0]), float(t[-1]))
    j = 0
    for i in range(len(t)):
        while j < len(t) - 1 and c[j] - c[i] < share * total:
            j += 1
        if c[j] - c[i] < share * total:
            break
        if t[j] - t[i] < best[1] - best[0]:
            best = (float(t[i]), float(t[j]))
    return best


def _zoom_inset(ax: plt.Axes, s: dict[str, Any]) -> None:
    """Where the plotted signals change only within under ZOOM_BELOW of the stage's time
    axis (a support stage that moves in its last seconds): shade that span and enlarge it in
    an inset on the other side (the signals are steady there: nothing of interest hidden)."""
    t_f = float(s["t_f"])
    lines = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 2]
    if t_f <= 0 or not lines:
        return
    t = np.asarray(lines[0].get_xdata(), dtype=float)
    same = [np.asarray(ln.get_ydata(), dtype=float) for ln in lines if len(ln.get_xdata()) == len(t)]
    t0, t1 = activity_window(t, same)
    if (t1 - t0) >= ZOOM_BELOW * t_f:
        return
    pad = 0.15 * max(t1 - t0, t_f / 100)
    lo, hi = max(0.0, t0 - pad), min(t_f, t1 + pad)
    ax.axvspan(lo, hi, color="0.8", alpha=0.4, lw=0)
    left = (lo + hi) / 2 > t_f / 2  # the change is on the right: the inset on the left
    inset = ax.inset_axes([0.07 if left else 0.51, 0.22, 0.42, 0.56])
    ys = []
    for line in lines:
        x, y = np.asarray(line.get_xdata(), dtype=float), np.asarray(line.get_ydata(), dtype=float)
        inset.plot(x, y, color=line.get_color(), ls=line.get_linestyle(), lw=line.get_linewidth())
        ys.append(y[(x >= lo) & (x <= hi)])
    y_all = np.concatenate([v for v in ys if v.size]) if any(v.size for v in ys) else np.array([0.0, 1.0])
    span = float(np.ptp(y_all)) or 1.0
    inset.set_xlim(lo, hi)
    inset.set_ylim(y_all.min() - 0.08 * span, y_all.max() + 0.08 * span)
    inset.tick_params(labelsize=7)
    inset.set_title(f"zoom: {lo:.3g}–{hi:.3g} s", fontsize=7.5, pad=2)
    inset.grid(alpha=0.3)


def stage_title(s: dict[str, Any]) -> str:
    """A stage's subplot title: its name, kind and moving legs ("II (l=2) (swing, leg 2)",
    "I (support, legs 1, 3)")."""
    legs = s["legs"]
    return f"{s['name']} ({s['kind']}, {'leg' if len(legs) == 1 else 'legs'} {', '.join(map(str, legs))})"


def _per_stage(results: dict[str, Any], title: str, ylabel: str,
               draw: Callable[[plt.Axes, dict[str, Any]], None], path: Path, xlabel: str = "t [s]",
               zoom: bool = True) -> Path:
    stages = results["stages"]
    fig, axes = stage_grid(len(stages), title)
    for ax, s in zip(axes, stages):
        ax.set_title(stage_title(s), fontsize=10)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        draw(ax, s)  # (after the labels: a drawing may say what its own axis holds)
        ax.grid(alpha=0.3)
        if zoom:
            _zoom_inset(ax, s)
        _legend_below(ax)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _joint_series(key: str, sample: str) -> Callable[[plt.Axes, dict[str, Any]], None]:
    def draw(ax: plt.Axes, s: dict[str, Any]) -> None:
        t0, t1 = _times(s)
        for j in s["joints"]:
            ax.plot(t0 if sample == "state" else t1, j[key], label=j["name"], lw=1.2)
    return draw


def _currents(ax: plt.Axes, s: dict[str, Any]) -> None:
    _joint_series("current", "input")(ax, s)
    imax = max((j["I_max"] for j in s["joints"]), default=None)
    if imax:
        _limit_line(ax, imax, f"+I_max = {imax:g} A")
        _limit_line(ax, -imax, f"−I_max = −{imax:g} A")


def _voltages(vmax: float) -> Callable[[plt.Axes, dict[str, Any]], None]:
    def draw(ax: plt.Axes, s: dict[str, Any]) -> None:
        _joint_series("voltage", "input")(ax, s)
        _limit_line(ax, vmax, f"+V_max = {vmax:g} V")
        _limit_line(ax, -vmax, f"−V_max = −{vmax:g} V")
    return draw


def _power(R_a: float) -> Callable[[plt.Axes, dict[str, Any]], None]:
    def draw(ax: plt.Axes, s: dict[str, Any]) -> None:
        _, t1 = _times(s)
        i = np.array([j["current"] for j in s["joints"]]).reshape(-1, s["N"])
        V = np.array([j["voltage"] for j in s["joints"]]).reshape(-1, s["N"])
        ax.plot(t1, np.sum(V * i, axis=0), label="Σ V_a i_a (electrical)", lw=1.2)
        ax.plot(t1, np.sum(R_a * i**2, axis=0), label="Σ R_a i_a² (Joule)", lw=1.2, ls="--")
    return draw


def _convergence(xi: float | None, sqp_tol: float | None, sqp_flat: float | None
                 ) -> Callable[[plt.Axes, dict[str, Any]], None]:
    """The fixed point's ‖T^k − T^(k−1)‖∞ [N m] against ξ, or, where the coupled SQP planned,
    the size of its steps against its two stops: the tolerance, and the larger step accepted
    when it predicts no decrease.  An SQP step is the larger of its largest change of a
    current [A] and of an angle [rad], taken as pure numbers: its axis is marked [–]."""
    from matplotlib.ticker import MaxNLocator

    def draw(ax: plt.Axes, s: dict[str, Any]) -> None:
        h = [x for x in s["residual_history"] if x is not None and x > 0]
        if h:
            ax.semilogy(np.arange(1, len(h) + 1), h, "o-", ms=3, label="fixed-point residual"
                        if s["method"] == "fixed-point" else "SQP step")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # iterations are whole numbers
        if s["method"] == "fixed-point":
            if xi:
                _limit_line(ax, xi, f"ξ = {xi:g} N m")
        else:
            ax.set_ylabel("SQP step size [–]")
            if sqp_tol:
                _limit_line(ax, sqp_tol, f"tolerance {sqp_tol:g}")
            if sqp_flat:
                _limit_line(ax, sqp_flat, f"{sqp_flat:g} if no decrease predicted", ls=":")
    return draw


def _total_current(limits: dict[str, float]) -> Callable[[plt.Axes, dict[str, Any]], None]:
    def draw(ax: plt.Axes, s: dict[str, Any]) -> None:
        _, t1 = _times(s)
        i = np.abs(np.array([j["current"] for j in s["joints"]]).reshape(-1, s["N"]))
        ax.plot(t1, i.sum(axis=0), label="Σ|i_a|", lw=1.2)
        cap = limits.get("total_current_stage_A") if s["kind"] == "support" else \
            limits.get("total_current_swing_leg_A")
        if cap:
            _limit_line(ax, cap, f"cap {cap:g} A", color="r")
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


def _stage_lines(ax: plt.Axes, results: dict[str, Any], names: bool = True) -> None:
    """Stage boundaries on a cycle-time axis, every other stage shaded, and (``names``) each
    stage's name above its span."""
    import matplotlib.transforms as mtransforms

    offsets = stage_time_offsets(results)
    ends = [t0 + float(s["t_f"]) for t0, s in zip(offsets, results["stages"])]
    trans = mtransforms.blended_transform_factory(ax.transData, ax.transAxes)
    for k, (t0, t1, s) in enumerate(zip(offsets, ends, results["stages"])):
        if k:
            ax.axvline(t0, color="0.5", lw=0.7, ls=":")
        if k % 2:
            ax.axvspan(t0, t1, color="0.92", lw=0, zorder=0)
        if names:
            ax.text(0.5 * (t0 + t1), 1.02, s["name"], transform=trans, ha="center", va="bottom",
                    fontsize=7.5, rotation=30 if (t1 - t0) < 0.09 * (ends[-1] or 1) else 0)


def _legend_right(ax: plt.Axes) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=LEGEND_FONT, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)


def plot_platform(results: dict[str, Any], path: Path) -> Path:
    t, q, _ = _cycle_axes(results)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6.4), sharex=True)
    fig.subplots_adjust(left=0.09, right=0.8, top=0.88, bottom=0.09, hspace=0.3)
    fig.suptitle("Platform centre P and orientation over the cycle (figs. 6.6, 6.7)", fontsize=12)
    d = q[:, :3] - q[0, :3]
    # distinct line styles: where two components are equal (x = y on a diagonal) both stay visible
    styles = [dict(ls="-", lw=1.6), dict(ls="--", lw=1.6), dict(ls=":", lw=2.0)]
    for k, lab in enumerate("xyz"):
        a1.plot(t, d[:, k], label=f"{lab}_P − {lab}_P(0)", **styles[k])
    a1.set_ylabel("displacement [m]")
    rpy = np.array([pin.rpy.matrixToRpy(pin.Quaternion(qq[3:7]).toRotationMatrix()) for qq in q])
    for k, lab in enumerate(("roll (about x)", "pitch (about y)", "yaw (about z)")):
        a2.plot(t, rpy[:, k], label=lab, **styles[k])
    a2.set_ylabel("rotation [rad]")
    a2.set_xlabel("cycle time [s]")
    for ax, names in ((a1, True), (a2, False)):
        _stage_lines(ax, results, names=names)
        ax.grid(alpha=0.3)
        _legend_right(ax)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def swing_targets(results: dict[str, Any], s: dict[str, Any], start: np.ndarray
                  ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """A swing's target (world [m], the scenario's ``grip_target``) and its via-point: the
    midpoint of the start ``start`` and the target, ``lift_height_m`` along the surface
    normal (reached at t_f/2); None where results.json does not say."""
    if "grip_target" not in s:
        return None, None
    target = np.asarray(s["grip_target"], dtype=float)
    h = float(s.get("lift_height_m", 0.0))
    if h <= 0:
        return target, None
    n = np.asarray(results.get("scenario", {}).get("surface_normal", [0.0, 0.0, 1.0]), dtype=float)
    return target, 0.5 * (start + target) + h * n / np.linalg.norm(n)


def plot_gripper_paths(results: dict[str, Any], path: Path, model: pin.Model) -> Path | None:
    swings = [s for s in results["stages"] if s["kind"] == "swing"]
    if not swings:
        return None
    data = model.createData()
    fig, axes = stage_grid(len(swings), "Swinging gripper point A_l in the world (fig. 6.15)")
    colors = ("C0", "C1", "C2")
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
                ax.plot(t, pts[:, k], color=colors[k], lw=1.3, label=f"{lab}_A{leg}")
            target, via = swing_targets(results, s, pts[0])
            if target is not None:
                ax.plot([t[-1]] * 3, target, "X", color="k", ms=8, mfc="none", mew=1.5, ls="none",
                        label="target", zorder=5)
            if via is not None:
                ax.plot([0.5 * t[-1]] * 3, via, "D", color="k", ms=6, mfc="none", mew=1.3, ls="none",
                        label="via-point", zorder=5)
        ax.set_title(s["name"], fontsize=10)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("position [m]")
        ax.grid(alpha=0.3)
        _legend_below(ax)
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
    fig, ax = plt.subplots(figsize=(10, 4.2))
    fig.subplots_adjust(left=0.09, right=0.8, top=0.82, bottom=0.13)
    ax.plot(t, ke, "k", lw=1.6, label="robot ½ vᵀM v")
    for k, (lab, ls) in enumerate(zip("xyz", ("--", "-.", ":"))):
        ax.plot(t, com[:, k], lw=1.2, ls=ls, label=f"CoM ½ m v_{lab}²")
    _stage_lines(ax, results)
    ax.set_xlabel("cycle time [s]")
    ax.set_ylabel("kinetic energy [J]")
    fig.suptitle("Kinetic energy over the cycle (fig. 6.25)", fontsize=12)
    ax.grid(alpha=0.3)
    _legend_right(ax)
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
                           out / "convergence.png", xlabel="iteration k", zoom=False),
        lambda: _per_stage(results, "Total current of the moving motors (figs. 6.13, 6.21, 6.24)", "Σ|i_a| [A]",
                           _total_current(limits), out / "total_current.png"),
        lambda: plot_kinetic_energy(results, out / "kinetic_energy.png", model),
        lambda: plot_gripper_wrenches(results, out / "gripper_wrench.png"),
    ]
    return figures
