"""The grid check of every stage of a plan, as a table: the measured change to 2N beside the N/2 estimate.

    python scripts/grid_table.py [RESULTS_JSON] [--plan DIR] [--markdown]

Reads a ``kamambare plan`` results.json (default ``kamambare-out/results.json``; ``--plan DIR`` first
runs ``kamambare plan --no-plots --no-replay --out DIR`` on the packaged default and reads its file) and
prints per stage, from its ``grid_error_estimate`` (``kamambare.gait.grid.check_grid``): N, the N/2
estimate |E(N) − E(N/2)| / E(N) (``half_estimate``, where the N/2 plan was planned first), the change of
the reported (smooth drive model's) Joule loss from N to 2N, (E(2N) − E(N)) / E(2N), the exact switching
model's change for the same two motions (likewise), both plans' smoothing errors, the triangle bound |ΔE_x| + s(N) E_x(N) + s(2N) E_x(2N)
over E(2N) on the reported change, and whether the stage is within ``grid_tolerance``.  Under the packaged
default (``grid_reference = "double"``) the 2N figures are the 2N plans the planner solved: this is the
whole-default validation of the N/2 estimate against the 2N solve (docs/drive-and-grid.md, *Where it stands*).
Exit 1 when a stage is over the tolerance or a record is missing; 2 when RESULTS_JSON is missing or
malformed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from kamambare.errors import InputError, KamambareError


def pct(x: float | None, signed: bool = False) -> str:
    if x is None:
        return "—"
    return f"{100 * x:+.3f} %" if signed else f"{100 * x:.3f} %"


def rows(results: dict) -> list[list[str]]:
    out = []
    for s in results["stages"]:
        g = s.get("grid_error_estimate")
        if not g:
            out.append([s["name"], "—", "no grid_error_estimate", "", "", "", "", "NO"])  # (one cell a HEAD column)
            continue
        h = g.get("half_estimate") or {}
        x = g.get("exact_model") or {}
        if g["reference"] == "double":
            # signed, over E(2N): the denominator of relative_change (its magnitude)
            signed = (g["joule_reference_J"] - g["joule_J"]) / g["joule_reference_J"]
            signed_x = ((x["joule_reference_J"] - x["joule_J"]) / x["joule_reference_J"]) if x else None
            half = h.get("relative_change")
        else:  # (the N/2 plan is the reference: no 2N figure)
            signed = signed_x = None
            half = g["relative_change"]
        smooth = (f"{100 * x['smoothing_relative_error']:.3f} / {100 * x['smoothing_relative_error_reference']:.3f} %"
                  if x else "—")
        out.append([s["name"], str(g["N"]), pct(half), pct(signed, True), pct(signed_x, True), smooth,
                    pct(x.get("bound_on_relative_change")) if x else "—",
                    "yes" if g["within_tolerance"] else "NO"])
    return out


def read_plan(path: Path) -> dict:
    """results.json as far as the table needs it (its stages' records): read here, not validated
    whole, so that a record alone can be tabled; a missing or malformed file is an InputError."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("results file not found", file=str(path)) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", file=str(path)) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"malformed JSON: {exc}", file=str(path)) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("stages"), list):
        raise InputError("not a results.json of `kamambare plan` (no stages)", file=str(path))
    return doc


HEAD = ["stage", "N", "N/2 estimate", "change N→2N (reported)", "change N→2N (exact model)",
        "smoothing error N / 2N", "bound", "within tolerance"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="?", default="kamambare-out/results.json")
    ap.add_argument("--plan", metavar="DIR", default=None,
                    help="plan the packaged default into DIR first (kamambare plan --no-plots --no-replay)")
    ap.add_argument("--markdown", action="store_true", help="a Markdown table (the README's)")
    a = ap.parse_args()
    path = Path(a.results)
    if a.plan:
        cmd = [sys.executable, "-m", "kamambare.cli", "plan", "--no-plots", "--no-replay", "--force", "--out", a.plan]
        rc = subprocess.call(cmd)
        if rc not in (0, 4):  # (4: a stage not converged — the table says which)
            return rc
        path = Path(a.plan) / "results.json"
    results = read_plan(path)
    table = rows(results)
    if a.markdown:
        print("| " + " | ".join(HEAD) + " |")
        print("|" + "---|" * len(HEAD))
        for r in table:
            print("| " + " | ".join(r) + " |")
    else:
        w = [max(len(h), *(len(r[i]) for r in table)) for i, h in enumerate(HEAD)]
        print("  ".join(h.ljust(w[i]) for i, h in enumerate(HEAD)))
        for r in table:
            print("  ".join(c.ljust(w[i]) for i, c in enumerate(r)))
    tot = results.get("totals", {})
    if tot:
        print(f"\nJoule loss {tot.get('joule_energy_J', float('nan')):.3f} J moving + "
              f"{tot.get('holding_joule_energy_J', float('nan')):.3f} J holding, electrical "
              f"{tot.get('electrical_energy_J', float('nan')):.3f} J; planning {tot.get('planning_wall_s', float('nan')):.1f} s wall, "
              f"Σ stages {tot.get('t_proc_s', float('nan')):.1f} s")
    return 0 if all(r[-1] == "yes" for r in table) else 1


def run() -> int:
    """:func:`main` with the command line's manners: a missing or malformed results.json is one line
    and exit 2, a reader that has gone (``| head``) ends it quietly with 141."""
    try:
        code = main()
        sys.stdout.flush()  # (a closed pipe shows here, not at the interpreter's exit)
        return code
    except KamambareError as exc:
        print(f"grid_table: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # (the exit's flush: nowhere)
        return 141


if __name__ == "__main__":
    sys.exit(run())
