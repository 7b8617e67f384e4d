"""The figures' layout: one subplot a stage, three to a row, each with room below it for its
legend (outside the data), shared by every per-stage figure of the output and check layers."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def stage_grid(n: int, title: str) -> tuple[plt.Figure, list[plt.Axes]]:
    """A figure of ``n`` subplots (3 a row) titled ``title``; the unused cells hidden."""
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    # Fixed margins, not constrained layout: the layout engine cost more than the drawing.
    # Each subplot keeps room below it for its legend (outside the data).
    h = 4.4
    fig, axes = plt.subplots(rows, cols, figsize=(5.4 * cols, h * rows), squeeze=False)
    fig.subplots_adjust(left=0.09 if cols > 1 else 0.16, right=0.98, bottom=1.25 / (h * rows),
                        top=1 - 0.75 / (h * rows), wspace=0.3, hspace=0.95)
    fig.suptitle(title, fontsize=12)
    flat = list(axes.ravel())
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]
