"""gripper_wrench.png: each gripping leg's wrench against the grasp's bounds (issue 11).

One subplot per stage.  From a stage's ``gripper_wrench`` (world frame, at A) and the
surface normal n of the scenario, per leg: the normal force f_n = n·f [N], the
tangential force |f − f_n n| [N], the bending moment |m − m_n n| [N m] and the
torsion |m_n| [N m], each divided by its bound from ``wrench_bounds`` as the distribution QP's rows
(per tangent axis ``axes`` t1, t2: push or pull for f_n; μ (clamp + f_n) for the
tangential force, the linearised pyramid; bending; torsion): 1 is the bound.  Stages
without bounds (the thesis's and the weld's models) are drawn in physical units.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..optimise.time_grid import times_of  # noqa: E402
from .figure_grid import stage_grid  # noqa: E402

COMPONENTS = ("normal", "tangential", "bending", "torsion")


def wrench_components(w: np.ndarray, normal: np.ndarray) -> dict[str, np.ndarray]:
    """(N, 6) world wrenches → f_n [N] (push positive), |f_t| [N], |m_t| [N m], m_n [N m]."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    f, m = w[:, :3], w[:, 3:]
    fn = f @ n
    mn = m @ n
    return {"normal": fn, "tangential": np.linalg.norm(f - fn[:, None] * n, axis=1),
            "bending": np.linalg.norm(m - mn[:, None] * n, axis=1), "torsion": mn}


def utilisation(w: np.ndarray, axes: np.ndarray, bounds: dict[str, Any]) -> dict[str, np.ndarray]:
    """Each bounded component over its bound, as the distribution QP's rows
    (mechanics.contact.wrench_rows) in the world axes rows n, t1, t2: 1 = at the bound.
    The tangential force and the bending moment: the larger of the two axes."""
    n, t1, t2 = np.asarray(axes, float)
    f, m = w[:, :3], w[:, 3:]
    fn = f @ n
    mu, clamp = bounds["mu"], bounds["clamp_N"]
    return {
        "normal": np.where(fn >= 0, fn / bounds["normal_push_N"], -fn / bounds["normal_pull_N"]),
        "tangential": np.maximum(np.abs(f @ t1), np.abs(f @ t2)) / (mu * (clamp + fn)),
        "bending": np.maximum(np.abs(m @ t1), np.abs(m @ t2)) / bounds["bending_Nm"],
        "torsion": np.abs(m @ n) / bounds["torsion_Nm"],
    }


def plot_gripper_wrenches(results: dict[str, Any], path: Path) -> Path | None:
    """Draw gripper_wrench.png (None when no stage carries gripper wrenches)."""
    stages = [s for s in results["stages"] if s.get("gripper_wrench")]
    if not stages:
        return None
    normal = np.asarray(results.get("scenario", {}).get("surface_normal", [0.0, 0.0, 1.0]), float)
    fig, flat = stage_grid(len(stages), "Gripper wrenches against the grasp's bounds (1 = at the bound)")
    styles = {"normal": "-", "tangential": "--", "bending": "-.", "torsion": ":"}
    for ax, s in zip(flat, stages):
        t = times_of(s["t_f"], s["N"], s.get("dts"))[1:]
        bounds = s.get("wrench_bounds")
        for k, (leg, w) in enumerate(sorted(s["gripper_wrench"].items())):
            w = np.asarray(w, float)
            vals = utilisation(w, bounds["axes"][leg], bounds) if bounds else wrench_components(w, normal)
            for name in COMPONENTS:
                ax.plot(t, vals[name], styles[name], color=f"C{k}", lw=1, label=f"{leg} {name}")
        if bounds:
            ax.axhline(1.0, color="k", lw=0.8)
            ax.text(0.99, 1.0, "bound", transform=ax.get_yaxis_transform(), ha="right", va="bottom", fontsize=7)
            keep = 1.0 - float(bounds.get("tracking_margin") or 0.0)  # what the plan keeps to
            if keep < 1.0:
                ax.axhline(keep, color="k", lw=0.6, ls=":")
                ax.text(0.01, keep, "planned to", transform=ax.get_yaxis_transform(), ha="left", va="top",
                        fontsize=7)
            ax.set_ylim(0.0, 1.1)  # (a component at its bound shows just under the line)
            ax.set_ylabel("wrench / bound")
        else:
            ax.set_ylabel("N, N m (no bounds)")
        ax.set_title(f"{s['name']} ({s.get('contact_model', '?')})", fontsize=9)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        # colour says the leg, line style the component: one legend entry each, under the axes
        legs = sorted(s["gripper_wrench"])
        handles = [plt.Line2D([], [], color=f"C{k}", lw=1.5) for k in range(len(legs))]
        handles += [plt.Line2D([], [], color="0.3", ls=styles[name], lw=1.2) for name in COMPONENTS]
        ax.legend(handles, list(legs) + list(COMPONENTS), fontsize=7, ncol=4, loc="upper center",
                  bbox_to_anchor=(0.5, -0.22), frameon=False, handlelength=2.2, columnspacing=1.0)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
