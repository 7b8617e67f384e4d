"""One point of a sweep: a full plan of its scenario and the row that summarises it.

:func:`plan_point` is what a worker runs: :func:`kamambare.gait.plan_cycle` on one process
(``jobs=1``: a Dask worker is one process with one thread, and the planner holds BLAS to one
thread per plan) and :func:`kamambare.output.results.build_results`, the same two calls as
``kamambare plan``, so a row's figures are those of ``kamambare plan`` on the point's
scenario.  A design the planner refuses is a row too:

* ``ok``: every stage planned and converged;
* ``not-converged``: a stage was returned unconverged (the figures are there, for
  inspection), or the planner raised :class:`~kamambare.errors.NotConvergedError`;
* ``infeasible``: :class:`~kamambare.errors.InfeasibleError` (limits no t_f meets, an
  unreachable target, a singular stance), with its message;
* ``error``: any other error (its type and message): a bug or a bad input the scenario
  parser let through; the sweep goes on.

A point may be given a time limit (``timeout_s``, ``--point-timeout``): some designs make the
planner work for minutes (tight current limits: t_f extension after t_f extension, each an SQP
that ends infeasible), and one of them should not hold a sweep of thousands.  The limit is
checked at each solver iteration, through the solvers' progress hook (:mod:`kamambare.progress`),
and a point past it is ``not-converged`` with the message "stopped after ...".  The deadline is
kept per thread; with several threads per worker the hook is shared, so run workers with one
thread (``dask worker --nthreads 1``, as the LocalCluster does).

Row figures (SI; J, A h, A, V, s, m), over the whole cycle:

* ``electrical_energy_J``, ``joule_energy_J`` (moving motors), ``holding_joule_energy_J``,
  ``charge_Ah``: the totals of results.json;
* ``energy_per_metre_J_m`` = electrical_energy_J / |platform displacement|;
* ``peak_current_support_A`` / ``peak_current_swing_A``: max |i_a| over the moving motors of
  the support / swing stages; ``peak_total_current_A``: max over stages of max_t Σ|i_a|;
  ``peak_voltage_V``: max |V_a``|; ``peak_holding_current_A``: max |i| of the holding motors;
* ``binding_limit``: the scenario limit (``limits.*`` key) closest to its bound, and
  ``binding_utilisation`` = peak / bound of that limit (1 = at the bound);
* ``t_f_extensions``: how many times a stage's t_f was lengthened; ``t_f_added_s``: the time
  it added; ``extended_stages``: "stage: joint limit" of each last extension;
* ``cycle_time_s``, ``displacement_m`` (|d|), ``mean_speed_m_s``, ``planning_s`` (wall time
  of this point's plan on its worker).
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import progress
from ..errors import InfeasibleError, KamambareError, NotConvergedError

if TYPE_CHECKING:
    from ..gait.stage_memo import StageMemo

STATUSES = ("ok", "infeasible", "not-converged", "error")

#: The figures of a row, in table order, and their types ("f" float, "i" integer, "s" text).
FIGURES: tuple[tuple[str, str], ...] = (
    ("electrical_energy_J", "f"), ("joule_energy_J", "f"), ("holding_joule_energy_J", "f"),
    ("charge_Ah", "f"), ("energy_per_metre_J_m", "f"), ("peak_current_support_A", "f"),
    ("peak_current_swing_A", "f"), ("peak_total_current_A", "f"), ("peak_voltage_V", "f"),
    ("peak_holding_current_A", "f"), ("binding_limit", "s"), ("binding_utilisation", "f"),
    ("t_f_extensions", "i"), ("t_f_added_s", "f"), ("extended_stages", "s"), ("cycle_time_s", "f"),
    ("displacement_m", "f"), ("mean_speed_m_s", "f"), ("n_stages_not_converged", "i"),
)
#: Columns every row has besides the parameters and the figures.
META: tuple[tuple[str, str], ...] = (
    ("point", "i"), ("point_id", "s"), ("status", "s"), ("message", "s"), ("planning_s", "f"),
    ("worker", "s"), ("reused_stages", "i"), ("planning_cpu_s", "f"),
)


@dataclass(frozen=True)
class PointTask:
    """What a worker needs for one point (plain data: it travels to another machine)."""

    index: int
    point_id: str
    scenario_text: str
    source: str
    keep_plan: bool = False
    timeout_s: float | None = None
    #: plan the point's stages through its task's memo (False: every stage planned for this point)
    reuse: bool = True
    #: the points of one ``share`` (not ""): the same scenario but for stages' own keys; the engine
    #: gives them one task (where they share stage problems, the memo plans them once)
    share: str = ""


class PointTimeout(Exception):
    """A point's plan ran past its time limit (raised from the solvers' progress hook; not a
    KamambareError, so that no layer of the planner adds context to it or takes it for its own)."""


_deadline = threading.local()


def _check_deadline(event: object) -> None:
    """The progress listener of a timed point: raise PointTimeout past this thread's deadline."""
    limit = getattr(_deadline, "t", None)
    if limit is not None and time.perf_counter() > limit:
        raise PointTimeout


def summarise(results: dict[str, Any]) -> dict[str, Any]:
    """The row's figures from a results.json document (see the module docstring)."""
    t = results["totals"]
    lim = results["limits"]
    stages = results["stages"]
    peak = {"support": 0.0, "swing": 0.0}
    util: dict[str, float] = {}
    v_peak = hold_peak = 0.0
    ext = 0
    added = 0.0
    extended = []
    for s in stages:
        cur = np.array([j["current"] for j in s["joints"]], dtype=float)
        volt = np.array([j["voltage"] for j in s["joints"]], dtype=float)
        i_peak = float(np.max(np.abs(cur))) if cur.size else 0.0
        peak[s["kind"]] = max(peak[s["kind"]], i_peak)
        v_peak = max(v_peak, float(np.max(np.abs(volt))) if volt.size else 0.0)
        if s.get("holding_current") is not None and np.size(s["holding_current"]):
            hold_peak = max(hold_peak, float(np.max(np.abs(np.asarray(s["holding_current"], float)))))
        i_key = "I_max_support_A" if s["kind"] == "support" else "I_max_swing_A"
        cap_key = "total_current_stage_A" if s["kind"] == "support" else "total_current_swing_leg_A"
        for key, value in ((i_key, i_peak), (cap_key, float(s["peak_total_current_A"]))):
            util[key] = max(util.get(key, 0.0), value / float(lim[key]))
        exts = s["t_f_extensions"]
        ext += len(exts)
        if exts:
            added += float(s["t_f"]) - float(exts[0].get("t_f_from", s["t_f"]))
            last = exts[-1]
            extended.append(f"{s['name']}: {last.get('joint', '?')} {last.get('limit', '?')}")
    util["V_max_V"] = v_peak / float(lim["V_max_V"])
    binding = max(util, key=util.__getitem__)
    d = float(t["platform_displacement_norm_m"])
    e = float(t["electrical_energy_J"])
    return {
        "electrical_energy_J": e,
        "joule_energy_J": float(t["joule_energy_J"]),
        "holding_joule_energy_J": float(t["holding_joule_energy_J"]),
        "charge_Ah": float(t["charge_Ah"]),
        "energy_per_metre_J_m": e / d if d > 0 else None,
        "peak_current_support_A": peak["support"],
        "peak_current_swing_A": peak["swing"],
        "peak_total_current_A": max(float(s["peak_total_current_A"]) for s in stages),
        "peak_voltage_V": v_peak,
        "peak_holding_current_A": hold_peak,
        "binding_limit": f"limits.{binding}",
        "binding_utilisation": util[binding],
        "t_f_extensions": ext,
        "t_f_added_s": added,
        "extended_stages": "; ".join(extended),
        "cycle_time_s": float(t["cycle_time_s"]),
        "displacement_m": d,
        "mean_speed_m_s": float(t["mean_speed_m_s"]),
        "n_stages_not_converged": sum(1 for s in stages if not s["converged"]),
    }


def _status_of(exc: BaseException) -> str:
    if isinstance(exc, InfeasibleError):
        return "infeasible"
    if isinstance(exc, NotConvergedError):
        return "not-converged"
    return "error"


def plan_point(task: PointTask, memo: "StageMemo | None" = None) -> tuple[dict[str, Any], str | None]:
    """Plan one point; return its row (meta columns and figures; no parameters) and, when
    ``keep_plan``, its results.json text.  Never raises for a design the planner refuses.
    ``memo``: the stages other points of the task planned (used unless ``task.reuse`` is False)."""
    from ..gait.planner import plan_cycle
    from ..gait.scenario import parse_scenario
    from ..output.results import build_results

    row: dict[str, Any] = {"point": task.index, "point_id": task.point_id,
                           "worker": f"{socket.gethostname()}:{os.getpid()}"}
    plan_text = None
    memo = memo if task.reuse else None
    if memo is not None:
        memo.take_hits()  # (this point's hits from here)
    t0, c0 = time.perf_counter(), time.process_time()
    _deadline.t = None if task.timeout_s is None else t0 + task.timeout_s
    try:
        scenario = parse_scenario(task.scenario_text, task.source)
        with progress.listening(_check_deadline if task.timeout_s is not None else None):
            stages = plan_cycle(scenario, None, jobs=1, memo=memo)
        wall = time.perf_counter() - t0
        results = build_results(stages, scenario, planning={"wall_s": wall, "jobs": 1})
        if memo is not None:  # (beside planning_wall_s: what was not planned for this point)
            results["totals"]["planning_reused_stages"] = list(memo.hit_names)
        row.update(summarise(results))
        bad = [s["name"] for s in results["stages"] if not s["converged"]]
        row["status"] = "not-converged" if bad else "ok"
        row["message"] = f"stage(s) {', '.join(bad)} did not converge" if bad else ""
        if task.keep_plan:
            plan_text = json.dumps(results, allow_nan=False, separators=(",", ":"))
    except PointTimeout:
        row["status"] = "not-converged"
        row["message"] = f"stopped after {time.perf_counter() - t0:.1f} s: the point's time limit is {task.timeout_s:g} s"
    except KamambareError as exc:
        row["status"], row["message"] = _status_of(exc), str(exc)
    except Exception as exc:  # noqa: BLE001 - a row, not a crash of the sweep (the type says what)
        row["status"], row["message"] = "error", f"{type(exc).__name__}: {exc}"
    finally:
        _deadline.t = None
    row["planning_s"] = time.perf_counter() - t0
    row["planning_cpu_s"] = time.process_time() - c0
    row["reused_stages"] = len(memo.take_hits()) if memo is not None else 0
    return row, plan_text


def plan_batch(tasks: list[PointTask]) -> list[tuple[dict[str, Any], str | None]]:
    """A Dask task: several points planned one after the other (tasks of one plan each would
    spend more on scheduling than on planning when plans are short), through one
    :class:`~kamambare.gait.stage_memo.StageMemo`: a stage problem two of them share is planned
    once.  The memo lives as long as the task (nothing is shared between tasks or workers)."""
    from ..gait.stage_memo import StageMemo

    memo = StageMemo()
    return [plan_point(t, memo) for t in tasks]
