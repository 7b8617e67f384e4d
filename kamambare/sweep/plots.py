"""The sweep's pictures (``DIR/plots/``), drawn from the table's rows.

* ``pareto.png``: energy per metre [J/m] (electrical energy of the cycle over the platform's
  displacement) against mean speed [m/s] of every planned design; the non-dominated ones
  (no other design is both faster and cheaper per metre) joined and ringed, each labelled
  with its axis values.  Designs that did not plan are counted in the title.
* ``axis-<key>.png``, one per axis: the cycle's electrical energy [J] against the axis's
  value, a line per combination of the other axes (a scatter when they are too many to tell
  apart), infeasible and failed designs marked with a cross at the bottom.

:func:`pareto_front` is the non-dominated set, kept apart from the drawing (and tested).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Sequence

from .spec import Axis

MAX_LINES = 10


def pareto_front(points: Sequence[tuple[float, float]]) -> list[int]:
    """Indices of the non-dominated points of (speed, energy per metre): maximise the first,
    minimise the second.  A point is dominated when another is at least as fast and at most as
    costly and strictly better in one of the two."""
    front = []
    for i, (v, e) in enumerate(points):
        dominated = any((v2 >= v and e2 <= e) and (v2 > v or e2 < e)
                        for j, (v2, e2) in enumerate(points) if j != i)
        if not dominated:
            front.append(i)
    return front


def _label(row: dict[str, Any], axes: Sequence[Axis]) -> str:
    return ", ".join(f"{a.key.split('.')[-1]}={row[a.key]:.4g}" if isinstance(row[a.key], float)
                     else f"{a.key.split('.')[-1]}={row[a.key]}" for a in axes)


def _slug(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", key).strip("_")


def draw_pareto(rows: Sequence[dict[str, Any]], axes: Sequence[Axis], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = [r for r in rows if r["status"] in ("ok", "not-converged") and r.get("energy_per_metre_J_m") is not None]
    failed = len(rows) - len(good)
    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=120)
    if good:
        pts = [(r["mean_speed_m_s"], r["energy_per_metre_J_m"]) for r in good]
        ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=18, color="0.6", label="planned designs", zorder=2)
        front = sorted(pareto_front(pts), key=lambda i: pts[i][0])
        fx, fy = [pts[i][0] for i in front], [pts[i][1] for i in front]
        ax.plot(fx, fy, "-", color="tab:red", lw=1.2, zorder=3)
        ax.scatter(fx, fy, s=60, facecolors="none", edgecolors="tab:red", lw=1.5, zorder=4,
                   label=f"non-dominated ({len(front)})")
        # designs with the same figures (an axis that changes nothing) share one label
        x_mid = (min(p[0] for p in pts) + max(p[0] for p in pts)) / 2
        labelled: dict[tuple[float, float], int] = {}
        for i in front:
            labelled.setdefault(pts[i], i)
        for xy, i in list(labelled.items())[:12]:
            alike = sum(1 for j in front if pts[j] == xy)
            text = _label(good[i], axes) + (f" (and {alike - 1} more alike)" if alike > 1 else "")
            right = xy[0] > x_mid  # labels of points on the right go to their left, inside the axes
            ax.annotate(text, xy, textcoords="offset points", xytext=(-6 if right else 6, 6), fontsize=7,
                        color="tab:red", ha="right" if right else "left")
        unconv = [p for r, p in zip(good, pts) if r["status"] == "not-converged"]
        if unconv:
            ax.scatter([p[0] for p in unconv], [p[1] for p in unconv], marker="s", s=30, facecolors="none",
                       edgecolors="tab:orange", label="a stage not converged", zorder=3)
        if max(p[1] for p in pts) / max(min(p[1] for p in pts), 1e-300) > 30:
            ax.set_yscale("log")
    ax.set_xlabel("mean speed [m/s]")
    ax.set_ylabel("electrical energy per metre [J/m]")
    ax.set_title(f"Designs: {len(good)} planned, {failed} did not plan (infeasible / error)")
    ax.grid(True, alpha=0.3)
    if good:
        ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def draw_axis(rows: Sequence[dict[str, Any]], axes: Sequence[Axis], axis: Axis, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in axis.values)
    order = {v if not isinstance(v, list) else str(v): k for k, v in enumerate(axis.values)}

    def xval(r: dict[str, Any]) -> float:
        v = r[axis.key]
        return float(v) if numeric else float(order.get(v if not isinstance(v, list) else str(v), -1))

    others = [a for a in axes if a is not axis]
    good = [r for r in rows if r["status"] in ("ok", "not-converged")]
    bad = [r for r in rows if r not in good]
    fig, ax = plt.subplots(figsize=(7.5, 5), dpi=120)
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in good:
        groups.setdefault(tuple(str(r[a.key]) for a in others), []).append(r)
    if others and len(groups) <= MAX_LINES:
        for g, rs in sorted(groups.items()):
            rs = sorted(rs, key=xval)
            label = ", ".join(f"{a.key.split('.')[-1]}={v}" for a, v in zip(others, g))
            ax.plot([xval(r) for r in rs], [r["electrical_energy_J"] for r in rs], "o-", ms=4, lw=1, label=label)
        ax.legend(fontsize=7, loc="best")
    else:
        ax.plot([xval(r) for r in good], [r["electrical_energy_J"] for r in good], "o",
                ms=4, color="tab:blue", label="planned")
    if bad:
        ax.scatter([xval(r) for r in bad], [0.0] * len(bad), marker="x", color="tab:red", zorder=5,
                   transform=ax.get_xaxis_transform(), clip_on=False,
                   label=f"did not plan ({len(bad)})")
        ax.legend(fontsize=7, loc="best")
    if axis.log:
        ax.set_xscale("log")
    if not numeric:
        ax.set_xticks(range(len(axis.values)), [str(v) for v in axis.values])
    ax.set_xlabel(axis.key)
    ax.set_ylabel("electrical energy of the cycle [J]")
    ax.set_title(f"{axis.key} against energy")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def draw_all(rows: Sequence[dict[str, Any]], axes: Sequence[Axis], out: Path) -> list[Path]:
    """Every picture into ``out`` (created); returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [draw_pareto(rows, axes, out / "pareto.png")]
    paths += [draw_axis(rows, axes, a, out / f"axis-{_slug(a.key)}.png") for a in axes]
    return paths
