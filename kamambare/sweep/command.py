"""``kamambare sweep SWEEP.toml --out DIR``: plan every point of a sweep file (usage: ``docs/cli.md``).

The order of work, so that bad input costs nothing and a stopped sweep keeps what it did:

1. the sweep file is read and every point's scenario parsed (exit 2 on the first problem,
   naming the file and the axis; nothing is written or started);
2. DIR is created (an existing DIR is refused unless ``--resume``, which needs the same sweep
   file), with ``sweep.toml`` (the sweep file) and ``scenarios/NNNNN.toml`` (each point's
   whole scenario: ``kamambare plan --scenario DIR/scenarios/NNNNN.toml`` plans it again);
3. the points without a row run on Dask (:mod:`.engine`); each finished point is appended
   to ``rows.jsonl`` and the table (:mod:`.table`) is rewritten atomically every few seconds,
   and on the way out however the sweep ends (Ctrl-C: exit 130 with the table of what
   finished; ``--resume`` plans the rest);
4. ``plots/`` (:mod:`.plots`) and a summary on stdout.

Designs the planner refuses are rows (``infeasible``, ``not-converged``, ``error``): the exit
status is 0 when every point has a row, whatever the rows say.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .spec import SweepSpec

from ..errors import InputError

# the spec, table and engine modules (tomli_w, pyarrow, dask) are imported when a sweep runs,
# not when the command line builds its parser

PROG = "kamambare"


def _say(msg: str) -> None:
    print(f"{PROG}: {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- progress


class Progress:
    """Points done, failed (any status but ok) and the rate: a rich bar on a terminal, else a
    plain line at most every ``every_s`` seconds (and one at the end)."""

    def __init__(self, total: int, already: int, every_s: float = 5.0, tty: bool | None = None) -> None:
        self.total, self.done, self.failed = total, already, 0
        self.new = 0
        self.t0 = time.monotonic()
        self.every_s = every_s
        self._last = self.t0
        self._bar = None
        tty = sys.stderr.isatty() if tty is None else tty
        if tty:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress as RichProgress, TextColumn, \
                TimeElapsedColumn, TimeRemainingColumn

            self._bar = RichProgress(TextColumn("sweep"), BarColumn(), MofNCompleteColumn(),
                                     TextColumn("{task.fields[failed]} failed, {task.fields[rate]}"),
                                     TimeElapsedColumn(), TimeRemainingColumn(),
                                     console=Console(stderr=True), transient=False)
            self._task = self._bar.add_task("sweep", total=total, completed=already, failed=0, rate="…")
            self._bar.start()

    def rate(self) -> float:
        return self.new / max(time.monotonic() - self.t0, 1e-9)

    def line(self) -> str:
        return (f"sweep: {self.done}/{self.total} points, {self.failed} failed, {self.rate():.3g} plans/s, "
                f"{time.monotonic() - self.t0:.0f} s")

    def point(self, status: str) -> None:
        self.done += 1
        self.new += 1
        self.failed += status != "ok"
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done, failed=self.failed,
                             rate=f"{self.rate():.3g} plans/s")
        elif time.monotonic() - self._last >= self.every_s:
            self._last = time.monotonic()
            _say(self.line())

    def note(self, msg: str) -> None:
        if self._bar is not None:
            self._bar.console.print(f"{PROG}: {msg}")
        else:
            _say(msg)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        else:
            _say(self.line())


# --------------------------------------------------------------------------- the command


def _prepare(out: Path, sweep_file: Path, resume: bool) -> None:
    from .table import _atomic

    stored = out / "sweep.toml"
    text = sweep_file.read_text(encoding="utf-8")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a directory")
    if resume:
        if not stored.exists():
            raise InputError(f"--resume: {out} is not the output of a sweep (no {stored.name})")
        if stored.read_text(encoding="utf-8") != text:
            raise InputError(f"--resume: {out} was written by a different sweep file than {sweep_file} "
                             f"(compare with {stored})")
        return
    if out.exists() and any(out.iterdir()):
        raise InputError(f"output directory {out} exists (use --resume to finish that sweep, or another --out)")
    if not out.resolve().parent.is_dir():
        raise InputError(f"the parent directory of --out {out} does not exist")
    out.mkdir(exist_ok=True)
    _atomic(stored, lambda p: Path(p).write_text(text, encoding="utf-8"))


def _write_text(path: Path, text: str) -> None:
    from .table import _atomic

    _atomic(path, lambda p: Path(p).write_text(text, encoding="utf-8"))


def scenario_path(out: Path, index: int) -> Path:
    """Where point ``index``'s scenario is: DIR/scenarios/NNNNN.toml."""
    return out / "scenarios" / f"{index:05d}.toml"


def share_of(spec: "SweepSpec", params: dict[str, Any]) -> str:
    """The points that may share stage problems: the same values of every axis that is not a
    stage's own key (``stages[...]...``).  Only where the engine puts points (one task): whether a
    stage is reused is decided by its exact key (:mod:`kamambare.gait.stage_memo`), never by this."""
    import json

    return json.dumps([params[a.key] for a in spec.axes if a.path[:1] != ("stages",)])


def run_sweep(spec: "SweepSpec", out: Path, *, sweep_file: Path, resume: bool = False,
              scheduler: str | None = None, workers: int | None = None, batch: int | None = None,
              keep_plans: bool = False, plots: bool = True, tty: bool | None = None,
              point_timeout: float | None = None, reuse: bool = True) -> dict[str, Any]:
    """The whole command but for argument parsing; returns {"counts", "rows", "planned", "reused"}
    (``reused``: the stages taken from another point's plan, :func:`share_of`)."""
    from .engine import dask_client, run_points, scheduler_address
    from .point import PointTask
    from .spec import expand
    from .table import SweepTable

    if point_timeout is not None and not point_timeout > 0:
        raise InputError(f"--point-timeout must be > 0 s, got {point_timeout}")
    points = expand(spec)  # every point validated before anything is written or started
    _prepare(out, sweep_file, resume)
    (out / "scenarios").mkdir(exist_ok=True)
    if keep_plans:
        (out / "plans").mkdir(exist_ok=True)
    for p, _ in points:
        path = scenario_path(out, p.index)
        if not path.exists():
            _write_text(path, p.scenario_text)
    table = SweepTable(out, spec.axes, {p.point_id: p.params for p, _ in points})
    already = table.load() if resume else 0
    todo = [p for p, _ in points if p.point_id not in table.rows]
    tasks = [PointTask(p.index, p.point_id, p.scenario_text, str(scenario_path(out, p.index)), keep_plans,
                       point_timeout, reuse=reuse, share=share_of(spec, p.params)) for p in todo]
    address = scheduler_address(scheduler)
    _say(f"{len(points)} points ({spec.combine} of {len(spec.axes)} axes), {already} already done, "
         f"{len(tasks)} to plan on " + (f"the cluster at {address}" if address else "a local Dask cluster"))
    progress = Progress(len(points), already, tty=tty)

    def on_row(row: dict[str, Any], plan_text: str | None) -> None:
        if plan_text is not None:
            _write_text(out / "plans" / f"{row['point']:05d}.json", plan_text)
        table.add(row)
        progress.point(row["status"])

    try:
        if tasks:
            with dask_client(address, workers) as client:
                run_points(client, tasks, on_row, batch,
                           on_batch=lambda n: progress.note(
                               f"{n} point{'s' if n > 1 else ''} a task"
                               + (" (or the points that share stage problems, up to 16)" if reuse else "")))
    finally:
        progress.close()
        table.close()
        table.write()
    rows = table.arrow().to_pylist()
    if plots:
        from .plots import draw_all

        draw_all(rows, spec.axes, out / "plots")
    counts = {s: sum(1 for r in rows if r["status"] == s) for s in ("ok", "infeasible", "not-converged", "error")}
    reused = sum(r.get("reused_stages") or 0 for r in rows)
    return {"counts": counts, "rows": rows, "planned": len(tasks), "reused": reused}


def cmd_sweep(args: argparse.Namespace) -> int:
    from .spec import load_sweep
    from .table import CSV, PARQUET

    sweep_file = Path(args.sweep)
    spec = load_sweep(sweep_file)
    out = Path(args.out)
    res = run_sweep(spec, out, sweep_file=sweep_file, resume=args.resume, scheduler=args.scheduler,
                    workers=args.workers, batch=args.batch, keep_plans=args.keep_plans, plots=not args.no_plots,
                    point_timeout=args.point_timeout, reuse=not args.no_reuse)
    c = res["counts"]
    print(f"{len(res['rows'])} points: {c['ok']} ok, {c['infeasible']} infeasible, "
          f"{c['not-converged']} not converged, {c['error']} error; {res['reused']} stage plans reused")
    good = [r for r in res["rows"] if r["status"] == "ok" and r["energy_per_metre_J_m"] is not None]
    if good:
        from .plots import pareto_front

        front = pareto_front([(r["mean_speed_m_s"], r["energy_per_metre_J_m"]) for r in good])
        print("non-dominated designs (mean speed, energy per metre):")
        for i in sorted(front, key=lambda i: good[i]["mean_speed_m_s"]):
            r = good[i]
            params = ", ".join(f"{a.key} = {r[a.key]}" for a in spec.axes)
            print(f"  point {r['point']:5d}: {r['mean_speed_m_s']:.5f} m/s, {r['energy_per_metre_J_m']:.1f} J/m "
                  f"({r['electrical_energy_J']:.1f} J, {r['cycle_time_s']:.0f} s)  {params}")
    _say(f"wrote {out}/ ({PARQUET}, {CSV}, scenarios/{', plots/' if not args.no_plots else ''}"
         f"{', plans/' if args.keep_plans else ''})")
    return 0


def add_parser(sub: Any) -> None:
    """Register ``sweep`` with the command line's subparsers."""
    sw = sub.add_parser("sweep", help="plan every point of a design sweep (on Dask) into one table and its plots")
    sw.add_argument("sweep", metavar="SWEEP.toml", help="the sweep file (format: docs/cli.md)")
    sw.add_argument("--out", metavar="DIR", required=True, help="output directory")
    sw.add_argument("--resume", action="store_true", help="finish the sweep in an existing DIR: plan only the "
                    "points that have no row")
    sw.add_argument("--scheduler", metavar="ADDRESS", default=None,
                    help="a Dask scheduler (tcp://host:8786) started with `dask scheduler`; default "
                         "$DASK_SCHEDULER_ADDRESS, else a local cluster")
    sw.add_argument("--workers", type=int, metavar="W", default=None,
                    help="worker processes of the local cluster (default: the CPUs available, less one "
                         "for the scheduler on more than 2)")
    sw.add_argument("--batch", type=int, metavar="B", default=None,
                    help="points per Dask task (default: from the measured time of a plan, ≈2 s a task)")
    sw.add_argument("--point-timeout", type=float, metavar="S", default=None,
                    help="stop a point's plan after S seconds (a not-converged row; default: no limit)")
    sw.add_argument("--no-reuse", action="store_true",
                    help="plan every stage of every point (default: points that pose a stage the same problem "
                         "plan it once, in one task; the rows are the same bit for bit)")
    sw.add_argument("--keep-plans", action="store_true", help="also write each point's DIR/plans/NNNNN.json "
                    "(results.json format)")
    sw.add_argument("--no-plots", action="store_true", help="do not draw DIR/plots/*.png")
    sw.set_defaults(func=cmd_sweep)


