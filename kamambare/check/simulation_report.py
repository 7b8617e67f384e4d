"""``kamambare simulate DIR``: every stage of a plan replayed through Pinocchio's constrained
dynamics (:mod:`kamambare.mechanics.simulation`), checked against the plan, written to
DIR/simulation.json and DIR/plots/simulation.png.

Targets (issue 11; each stage's ``checks`` in simulation.json says pass or fail):
tracking error ≤ 1e-3 rad, feedback ≤ 5 % RMS of the feedforward torque, simulated
gripper wrenches within the grasp's bounds (when the plan has bounds; 1 % slack for
the simulation's own error), simulated Joule loss within 2 % of the plan's.
A plan whose stage fails a target makes the command exit 3 (after writing both files).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import InputError, LimitsError
from ..mechanics.drive import DriveParams
from ..mechanics.simulation import SimulationSettings, simulate_stage, stage_plan
from ..robot.model import URDF_PATH, build_robot_model
from ..robot.params import MotorParams
from ..output.results import read_results, times_of
from ..output.wrench_plot import utilisation

TARGETS = {"tracking_error_max_rad": 1e-3, "feedback_rms_share": 0.05, "joule_relative_difference": 0.02,
           "wrench_utilisation_max": 1.01}


def _motor(results: dict[str, Any]) -> tuple[MotorParams, float]:
    m = results["motor"]
    base = MotorParams()
    motor = MotorParams(**{**base.__dict__, **{k: float(m[k]) for k in ("R_a", "K_m", "K_b", "J_m", "B_m", "V_max")}})
    return motor, float(m["r"])


def _drive(results: dict[str, Any]) -> DriveParams:
    """The plan's drive (results.json ``drive``); a results.json without it was planned with the
    ideal drive (the default before the drive model became it)."""
    d = results.get("drive")
    if d is None:
        return DriveParams.ideal()
    fields = {k: d[k] for k in DriveParams.__dataclass_fields__ if k in d}
    fields.setdefault("load_point", "end")  # a plan from before the key sampled its load at t_j
    try:
        return DriveParams(**fields)
    except (TypeError, InputError) as exc:
        raise InputError(f"results.json drive: {exc}") from exc


def checks(stage: dict[str, Any], bounds: dict[str, Any] | None) -> dict[str, Any]:
    """The targets for one simulated stage: value, limit, pass."""
    out = {}
    for key in ("tracking_error_max_rad", "feedback_rms_share", "joule_relative_difference"):
        val = stage.get(key)
        if val is None:
            continue
        out[key] = {"value": float(val), "limit": TARGETS[key], "pass": bool(abs(val) <= TARGETS[key])}
    if bounds:
        worst = 0.0
        for leg, w in stage["gripper_wrench"].items():
            u = utilisation(np.asarray(w, float), bounds["axes"][leg], bounds)
            worst = max(worst, max(float(np.max(np.abs(v))) for v in u.values()))
        stage["wrench_utilisation_max"] = worst
        out["wrench_utilisation_max"] = {"value": worst, "limit": TARGETS["wrench_utilisation_max"],
                                         "pass": bool(worst <= TARGETS["wrench_utilisation_max"])}
    return out


def simulate_results(results: dict[str, Any], settings: SimulationSettings = SimulationSettings(),
                     say: Callable[[str], None] | None = None) -> dict[str, Any]:
    """simulation.json's document for a results.json document."""
    urdf = results.get("scenario", {}).get("urdf") or URDF_PATH
    model = build_robot_model(urdf)
    motor, r = _motor(results)
    drive = _drive(results)
    stages = []
    for s in results["stages"]:
        out = simulate_stage(model, stage_plan(s, motor, r, drive), motor, r, settings, drive=drive)
        out["kind"] = s["kind"]
        out["contact_model"] = s.get("contact_model")
        out["checks"] = checks(out, s.get("wrench_bounds"))
        out["pass"] = all(c["pass"] for c in out["checks"].values())
        stages.append(out)
        if say is not None:
            c = out["checks"]
            say(f"simulated {s['name']}: tracking {out['tracking_error_max_rad']:.2e} rad, feedback "
                f"{100 * out['feedback_rms_share']:.2f} % RMS, loss {out['joule_simulated_J']:.4g} J vs planned "
                f"{out['joule_planned_J']:.4g} J"
                + (f", wrench/bound {out['wrench_utilisation_max']:.3f}" if "wrench_utilisation_max" in c else "")
                + ("" if out["pass"] else "  FAILS " + ", ".join(k for k, v in c.items() if not v["pass"])))
    return {"schema": "kamambare.simulation/1", "settings": settings.__dict__, "targets": TARGETS,
            "stages": stages, "pass": all(s["pass"] for s in stages)}


def plot_simulation(sim: dict[str, Any], results: dict[str, Any], path: Path) -> Path:
    """simulation.png: per stage the simulated gripper wrenches (solid) against the
    planned (dashed), and in the title the tracking error, feedback share and losses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..output.figure_grid import stage_grid

    st = sim["stages"]
    fig, flat = stage_grid(len(st), "Constrained-dynamics replay: gripper forces, simulated (solid) vs planned (dashed)")
    for ax, s, p in zip(flat, st, results["stages"]):
        t = times_of(p["t_f"], p["N"], p.get("dts"))[1:]
        for k, (leg, w) in enumerate(sorted(s["gripper_wrench"].items())):
            w = np.asarray(w, float)
            wp = np.asarray(p.get("gripper_wrench", {}).get(leg, np.full_like(w, np.nan)), float)
            for c, lab in ((0, "Fx"), (1, "Fy"), (2, "Fz")):
                ax.plot(t, w[:, c], color=f"C{3 * k + c}", lw=1, label=f"{leg} {lab}")
                ax.plot(t, wp[:, c], "--", color=f"C{3 * k + c}", lw=0.8)
        ax.set_title(f"{s['name']}: err {s['tracking_error_max_rad']:.1e} rad, fb "
                     f"{100 * s['feedback_rms_share']:.2g} %\nloss {s['joule_simulated_J']:.3g} J "
                     f"(plan {s['joule_planned_J']:.3g} J)", fontsize=8)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("force [N], world")
        ax.grid(alpha=0.3)
        handles, labels = ax.get_legend_handles_labels()
        if handles:  # below the axes, as the plan's figures have theirs: off the curves, readable
            ax.legend(handles, labels, fontsize=7, ncol=min(6, len(handles)), loc="upper center",
                      bbox_to_anchor=(0.5, -0.2), frameon=False, handlelength=1.4, columnspacing=0.8)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _write_atomically(path: Path, write: Callable[[Path], Any]) -> None:
    """``write`` into a temporary sibling of ``path`` (the same suffix: matplotlib reads the format from
    it), then renamed into place: an error or Ctrl-C leaves neither a half-written ``path`` nor the
    temporary."""
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.tmp-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)  # (mkstemp makes it 0600)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def simulate_directory(directory: str | Path, settings: SimulationSettings = SimulationSettings(),
                       say: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Replay DIR/results.json; write DIR/simulation.json and DIR/plots/simulation.png.
    Raises LimitsError (exit 3) after writing when a stage misses a target."""
    d = Path(directory)
    if not d.is_dir():
        raise InputError(f"{d} is not a directory (give the output directory of `kamambare plan`)")
    results = read_results(d / "results.json")
    sim = simulate_results(results, settings, say)
    _write_atomically(d / "simulation.json", lambda tmp: tmp.write_text(json.dumps(sim, indent=1)))
    (d / "plots").mkdir(exist_ok=True)
    _write_atomically(d / "plots" / "simulation.png", lambda tmp: plot_simulation(sim, results, tmp))
    if not sim["pass"]:
        bad = [s["name"] for s in sim["stages"] if not s["pass"]]
        raise LimitsError(f"the simulated plan misses its targets in stage(s) {bad} (see simulation.json)")
    return sim
