"""A small base scenario for sweep tests: the default cycle's first two stages (support I, the
swing of leg 2) at N = 20, ≈0.15 s a plan, and helpers to write sweep files."""

from __future__ import annotations

from pathlib import Path

from ideal_drive import ideal_drive_text


def small_base_text(N: int = 20) -> str:
    head, *stages = ideal_drive_text().split("[[stages]]")
    text = head + "[[stages]]" + stages[0] + "[[stages]]" + stages[1]
    assert "\nN = 200 " in text and "\ngrid_check = true" in text
    # a coarse grid without the grid check's second plans (the sweep's own behaviour is tested)
    return text.replace("\nN = 200 ", f"\nN = {N} ", 1).replace("\ngrid_check = true", "\ngrid_check = false", 1)


def write_small_base(d: Path, name: str = "base.toml") -> Path:
    p = d / name
    p.write_text(small_base_text())
    return p


def write_sweep(d: Path, body: str, name: str = "sweep.toml", base: str = "base.toml") -> Path:
    """A sweep file in ``d`` over the small base (written beside it)."""
    write_small_base(d, base)
    p = d / name
    p.write_text(f'base = "{base}"\n' + body)
    return p
