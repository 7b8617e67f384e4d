"""The ``kamambare`` command line (usage: ``docs/cli.md``).

Subcommands:

* ``plan [--scenario FILE] [--out DIR] [--force] [--no-plots] [--no-replay]``: plan one gait
  cycle, print a table shaped like the thesis's table 6.4 and the totals, write
  ``DIR/results.json``, ``DIR/plots/*.png`` and ``DIR/replay.html``.  Everything is written
  into a temporary sibling of DIR and renamed into place at the end; an existing DIR is
  refused without ``--force`` and, with it, replaced only after success.
* ``scenario --default`` prints the packaged default scenario; ``scenario FILE`` checks one.
* ``replay DIR [--serve] [--port P]``: (re)write DIR/replay.html from DIR/results.json, or
  serve DIR on 127.0.0.1.
* ``sweep SWEEP.toml --out DIR [--resume] [--scheduler ADDRESS] ...``: a design sweep on Dask
  (:mod:`kamambare.sweep.command`).
* ``urdf [--check]``: regenerate urdf/kamambare.urdf from its xacro, or check it (exit 1 and
  the diff when stale).
* ``plots DIR``: (re)draw DIR/plots/*.png from DIR/results.json.
* ``--version``.

Exit codes: 0 done; 2 bad input (missing or malformed scenario, unknown key, wrong type or
unit, an existing output directory, an unwritable path); 3 infeasible (unreachable target,
limits no t_f meets); 4 not converged (raised by the planner, or a returned stage that is
not converged: the output is then still written, for inspection); 5 a xacro that cannot be
processed; 130 Ctrl-C, 143 SIGTERM, 129 SIGHUP (after the clean-up); 141 standard output
closed early.  Errors print one line ``kamambare: error: <message>`` on stderr and no
traceback; a genuine bug still shows one.

Subcommands are registered in :func:`build_parser`, one block each (``sub.add_parser``,
its arguments, ``set_defaults(func=cmd_x)``); a new one is a new block and a ``cmd_x``.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

from .errors import InputError, KamambareError, NotConvergedError

PROG = "kamambare"
DEFAULT_OUT = "kamambare-out"

#: Table 6.4 of the thesis, by (stage numeral, legs): iterations k, the "Potência [W]" row
#: (which reads as joules per stage, SPEC §6) and t_proc [s] (MATLAB R2008b, Core Duo T6400).
THESIS_TABLE_6_4: dict[tuple[str, tuple[int, ...]], tuple[int, float, float]] = {
    ("I", (1, 3)): (9, 154.1, 8.40),
    ("II", (2,)): (6, 14.1, 6.82),
    ("II", (4,)): (6, 13.9, 6.90),
    ("III", (1,)): (6, 11.04, 4.22),
    ("III", (3,)): (5, 14.75, 4.14),
    ("III", (2, 4)): (20, 114.3, 17.65),
    ("IV", (1,)): (5, 11.75, 4.01),
    ("IV", (3,)): (6, 11.785, 4.85),
}
THESIS_TOTALS = {"t_proc_s": 56.99, "cycle_time_s": 260.0, "mean_speed_y_m_s": 0.0026}


#: ``kamambare --help``'s last lines (docs/cli.md, *Exit codes*, says more of each)
EXIT_STATUSES = """exit status:
  0    done
  1    urdf --check: the URDF is stale
  2    bad input: the scenario (its file and key), an existing --out without --force,
       an unwritable path
  3    infeasible: an unreachable target, limits no t_f meets, a gripper's wrench;
       simulate: a stage missed a target
  4    not converged (the output is still written, for inspection)
  5    urdf: the xacro cannot be processed
  120  the output could not be flushed (a full disk)
  130  Ctrl-C (nothing new is left behind)
  141  standard output closed early (| head)
  143  SIGTERM; 129 SIGHUP (as Ctrl-C)

Commands, files and scenario keys: docs/cli.md; results.json: docs/results-schema.md."""


def _say(msg: str) -> None:
    print(f"{PROG}: {msg}", file=sys.stderr, flush=True)


def thesis_column(name: str, legs: Sequence[int]) -> tuple[int, float, float] | None:
    """The thesis's table 6.4 entry for a stage named like "II (l=2)" moving ``legs``."""
    numeral = name.split()[0].strip() if name.split() else ""
    return THESIS_TABLE_6_4.get((numeral, tuple(sorted(legs))))


def _fmt(x: Any, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def format_table(results: dict[str, Any]) -> str:
    """The per-stage table (table 6.4's shape, ours beside the thesis's) and the totals."""
    head = ("stage", "legs", "method", "k", "α", "t_proc[s]", "Joule[J]", "hold[J]", "peak i[A]",
            "conv", "thesis k", "thesis E[J]")
    rows = []
    for s in results["stages"]:
        th = thesis_column(s["name"], s["legs"])
        rows.append((
            # (a twin stage: its own SQP verified its twin's plans, k its iterations: kamambare.gait.twin)
            s["name"], ",".join(map(str, s["legs"])), s["method"] + (" ᵗ" if s.get("twin") else ""),
            str(s["iterations"]),
            _fmt(s["lipschitz_bound"], ".3g"), f"{s['t_proc_s']:.2f}", f"{s['joule_energy_J']:.3f}",
            f"{s['holding_joule_energy_J']:.3f}", f"{s['peak_current_A']:.3f}",
            "yes" if s["converged"] else "NO",
            str(th[0]) if th else "—", f"{th[1]:g}" if th else "—",
        ))
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    line = lambda cells: "  ".join(c.rjust(w) if i > 2 else c.ljust(w)  # noqa: E731
                                   for i, (c, w) in enumerate(zip(cells, widths)))
    out = [line(head), line(["-" * w for w in widths])] + [line(r) for r in rows]
    t = results["totals"]
    d = t["platform_displacement_m"]
    twins = [f"{s['name']} from {s['twin']['of']}" for s in results["stages"] if s.get("twin")]
    if twins:
        out += ["", "ᵗ twin: planned from its twin stage's plans, each verified by its own SQP's stop test there "
                f"(k: its SQP's; results.json: twin): {', '.join(twins)}"]
    out += [
        "",
        f"processing time   {t['t_proc_s']:.2f} s over the stages"
        + (f", {t['planning_wall_s']:.2f} s wall on {t['planning_jobs']} process"
           f"{'es' if t['planning_jobs'] > 1 else ''}" if "planning_wall_s" in t else "")
        + f"   (thesis {THESIS_TOTALS['t_proc_s']} s)",
        f"Joule loss        {t['joule_energy_J']:.3f} J moving + {t['holding_joule_energy_J']:.3f} J holding",
        f"electrical energy {t['electrical_energy_J']:.3f} J",
        f"charge            {t['charge_Ah'] * 1000:.4f} mAh = {100 * t['battery_share']:.4f} % "
        f"of the {t.get('battery_capacity_Ah', 14.0):g} Ah battery",
        f"displacement      [{d[0]:+.4f}, {d[1]:+.4f}, {d[2]:+.4f}] m, |d| = "
        f"{t['platform_displacement_norm_m']:.4f} m",
        f"cycle time        {t['cycle_time_s']:.1f} s   (thesis {THESIS_TOTALS['cycle_time_s']:g} s)",
        f"mean speed        {t['mean_speed_m_s']:.5f} m/s   (thesis {THESIS_TOTALS['mean_speed_y_m_s']} m/s along y)",
    ]
    return "\n".join(out)


# --------------------------------------------------------------------------- plan


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _writable(d: Path, what: Path) -> None:
    """Refuse at once a plan's directory this command cannot write into, naming what it writes (not
    the random name of a temporary file), before any work is done."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".kamambare-probe-", dir=d)
    except OSError as exc:
        raise InputError(f"cannot write {what}: {exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(probe)


def _load(args: argparse.Namespace) -> Any:
    from .gait.scenario import default_scenario, load_scenario

    scenario = default_scenario() if args.scenario is None else load_scenario(args.scenario)
    if scenario.goal is not None:  # a [goal]: the gait generator composes the stages
        from .gait.generator import expand_goal

        scenario = expand_goal(scenario, lambda msg: _say(msg), jobs=getattr(args, "jobs", None))
    return scenario


def _scenario_text(args: argparse.Namespace) -> str:
    from .gait.scenario import default_scenario_text

    return default_scenario_text() if args.scenario is None else Path(args.scenario).read_text(encoding="utf-8")


def _check_out(out: Path, force: bool) -> Path:
    """The parent directory --out will be renamed into; refuse what cannot be replaced."""
    if out.is_symlink() and not out.exists():
        raise InputError(f"--out {out} is a dangling symbolic link (remove it or choose another --out)")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file, not a directory: not replaced, even with --force "
                         "(remove it or choose another --out)")
    if out.exists() and not force:
        raise InputError(f"output directory {out} exists (use --force to replace it)")
    here = Path.cwd().resolve()
    if out.exists() and (out.resolve() == here or out.resolve() in here.parents):
        # (--force replaces DIR as a whole: here that deleted every file of the user's working directory)
        raise InputError(f"--out {out} is the directory this command runs in or holds it ({here}): not "
                         "replaced, even with --force (all in it would be deleted); choose a directory of its own")
    if out.exists() and not _is_replaceable_output(out):
        # (--force replaces DIR as a whole: a directory that is not an earlier output is someone's files)
        raise InputError(f"--out {out} is not an earlier plan's output (it has no results.json) and is not "
                         "empty: not replaced, even with --force (all in it would be deleted); choose a "
                         "directory of its own")
    parent = out.resolve().parent
    if not parent.is_dir():
        raise InputError(f"the parent directory of --out {out} does not exist")
    return parent


def _is_replaceable_output(out: Path) -> bool:
    """Whether ``--force`` may replace the directory ``out``: empty, or an earlier plan's output
    (its ``results.json`` there).  Unreadable: not replaceable."""
    try:
        return (out / "results.json").is_file() or not any(out.iterdir())
    except OSError:
        return False


def _progress_reporter() -> Any:
    """The listener of :mod:`kamambare.progress` the CLI installs: a line on stderr at least
    every few seconds while a stage is solved (KAMAMBARE_PROGRESS_S sets the interval, 0
    turns the lines off)."""
    from .progress import LineReporter

    try:
        interval = float(os.environ.get("KAMAMBARE_PROGRESS_S", "3"))
    except ValueError:
        raise InputError("KAMAMBARE_PROGRESS_S must be a number of seconds (0: no progress lines)") from None
    if interval <= 0:
        return None
    t_start = time.perf_counter()
    return LineReporter(lambda line: _say(f"[{time.perf_counter() - t_start:7.1f} s]   {line}"),
                        interval_s=interval)


#: perf_counter() when :func:`main` was entered (the start of a command's own time)
_T_MAIN: float | None = None
#: process_time() then
_C_MAIN = 0.0

#: Set by a command that has loaded the planner (``plan``): :func:`run` then ends the process by
#: ``os._exit`` once the streams are flushed, without the interpreter's teardown — freeing every
#: module and object one by one (numpy, scipy, Pinocchio's bindings: ≈ 0.1 s CPU, measured) for
#: nothing, since every file is written and closed, every worker ended, before main returns.
_FAST_EXIT = False
#: True in the console script's process (:func:`run`), not where a caller calls :func:`main`
_AS_SCRIPT = False


def _timing_line(timing: dict[str, float]) -> str:
    """The ``KAMAMBARE_TIMING=1`` line: where a plan's time went, in seconds (read by
    benchmarks/bench_cycle.py): the planner's modules' import, the build (scenario, model,
    start states), the stages' planning (worker processes included), the writing (results.json,
    scenario.toml, the rename; figures and replay page when asked) and the whole time in main; then
    the CPU time (user + system) of this process in each of those parts (``import_cpu`` …: on a
    shared machine they move less with the load than the wall times do) and ``workers_cpu``, the
    worker processes' (their stages; the figures' when drawn)."""
    keys = ("import", "build", "plan", "write", "main")
    keys += tuple(f"{k}_cpu" for k in keys) + ("workers_cpu",)
    return "timing: " + ", ".join(f"{k} {timing[k]:.3f} s" for k in keys if k in timing)


def _children_cpu() -> float:
    """User + system CPU seconds of this process's ended (waited-for) children."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def cmd_plan(args: argparse.Namespace) -> int:
    timing: dict[str, float] = {}
    t_import, c_import = time.perf_counter(), time.process_time()
    if _AS_SCRIPT and "numpy" not in sys.modules:
        # OpenBLAS (numpy's and scipy's, one each) started with one thread: every planning process
        # runs its BLAS on one thread anyway (kamambare.optimise.threads), and the pools the libraries
        # start as they load cost ≈ 0.1 s of the import (measured: import 0.51 → 0.40 s, medians of 6
        # interleaved plans under load; results.json the same). A user's own setting is kept.
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    # the collector off while the planner's modules load: its collections there walk the ever-growing
    # heap of module objects and find next to nothing (≈ 400 unreachable objects of ≈ 73 000), ≈ 6 % of
    # the import's CPU (perf) — measured ≈ 30-50 ms of ≈ 0.55 s; restored as it was right after
    gc_was_on = gc.isenabled()
    gc.disable()
    try:
        from ._lazy_imports import defer_numpy_submodules

        defer_numpy_submodules()  # numpy.f2py, numpy.testing, ... that scipy's array-API layer touches: on use only
        from . import progress as solver_progress
        from .gait import plan_cycle
        from .output.results import StageEncoder, build_results, write_results
        from .parallel import fork_map, worker_count
    finally:
        if gc_was_on:
            gc.enable()

    global _FAST_EXIT
    if _AS_SCRIPT:  # (not in a caller's process: a test's garbage would be frozen with the modules)
        # the modules' objects (numpy, scipy, Pinocchio, the package) moved out of the collector's
        # generations: its collections during the plan no longer walk them (measured at N = 100, one
        # process: ≈ 0.10 → 0.03 s of collection), and the forked workers inherit that
        gc.freeze()
        _FAST_EXIT = True  # (run(): past here the interpreter's own teardown is only cost)
    t_build, c_build = time.perf_counter(), time.process_time()
    timing["import"], timing["import_cpu"] = t_build - t_import, c_build - c_import
    children_cpu = _children_cpu()
    out = Path(args.out)
    parent = _check_out(out, args.force)  # (first: a goal's generator plans for seconds to minutes in _load)
    scenario = _load(args)
    scenario_text = _scenario_text(args)
    if args.jobs is not None and args.jobs < 1:
        raise InputError(f"--jobs must be at least 1, got {args.jobs}")
    timing["build"], timing["build_cpu"] = time.perf_counter() - t_build, time.process_time() - c_build

    t_start = time.perf_counter()

    def progress(msg: str) -> None:
        _say(f"[{time.perf_counter() - t_start:7.1f} s] {msg}")

    tmp: Path | None = None
    reporter = _progress_reporter()
    try:
        try:
            tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
        except OSError as exc:  # (mkdtemp's error names its random path, not the user's)
            raise InputError(f"cannot write --out {out}: {exc.strerror or exc} (in {parent})") from None
        progress(f"planning {len(scenario.stages)} stages from {scenario.source}")
        t_plan = time.perf_counter()
        # results.json's stage entries encoded as each stage arrives, while the workers plan the others
        encoder = StageEncoder(scenario)
        with solver_progress.listening(reporter):
            stages = plan_cycle(scenario, progress, jobs=args.jobs, timing=timing, on_result=encoder.add)
        if reporter is not None:
            reporter.close()
        planning = {"wall_s": time.perf_counter() - t_plan, "jobs": worker_count(len(stages), args.jobs)}
        t_write, c_write = time.perf_counter(), time.process_time()
        results = build_results(stages, scenario, planning=planning, encoder=encoder)
        write_results(tmp / "results.json", results, encoder)
        (tmp / "scenario.toml").write_text(scenario_text, encoding="utf-8")
        progress("wrote results.json and scenario.toml")
        # the figures and the replay page are independent: drawn at once on worker processes
        tasks: list = []
        if not args.no_plots:
            from .output.plots import figure_tasks

            tasks += figure_tasks(results, tmp / "plots")
        if not args.no_replay:
            from .output.replay import write_replay

            tasks.append(lambda: write_replay(results, tmp / "replay.html"))
        longest_first = list(range(len(tasks)))[::-1]  # the replay page (≈1 s) before the figures
        drawn = [path for _, path in fork_map(tasks, args.jobs, longest_first) if path is not None]
        if not args.no_plots:
            progress(f"drew {sum(1 for p in drawn if p.suffix == '.png')} plots")
        if not args.no_replay:
            progress("wrote replay.html")
        os.chmod(tmp, 0o755)  # mkdtemp makes it 0700
        final = out.resolve()
        if final.exists() or final.is_symlink():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=parent))
            os.replace(final, old / "previous")
            os.replace(tmp, final)
            _remove(old)
        else:
            os.replace(tmp, final)
        timing["write"], timing["write_cpu"] = time.perf_counter() - t_write, time.process_time() - c_write
        timing["workers_cpu"] = _children_cpu() - children_cpu
    except OSError as exc:
        if tmp is not None:
            _remove(tmp)
        if exc.filename and str(exc.filename).startswith(str(parent)):
            raise InputError(f"cannot write --out {out}: {exc.strerror or exc}") from None
        raise
    except BaseException:
        if tmp is not None:
            _remove(tmp)
        raise
    finally:
        if reporter is not None:
            reporter.close()
    if scenario.gait is not None:  # what the generator chose, before the planned table
        from .gait.generator import format_gait

        print(format_gait(scenario.gait) + "\n")
    print(format_table(results))
    _say(f"wrote {out}/ (results.json, scenario.toml{'' if args.no_plots else ', plots/'}"
         f"{'' if args.no_replay else ', replay.html'})")
    if os.environ.get("KAMAMBARE_TIMING", "") not in ("", "0"):
        if _T_MAIN is not None:
            timing["main"] = time.perf_counter() - _T_MAIN
            timing["main_cpu"] = time.process_time() - _C_MAIN
        _say(_timing_line(timing))
    bad = [s["name"] for s in results["stages"] if not s["converged"]]
    if bad:
        err = NotConvergedError(f"stage(s) {', '.join(bad)} did not converge; results written for inspection")
        _say(f"error: {err}")
        return err.exit_code
    return 0


# --------------------------------------------------------------------------- others


def cmd_scenario(args: argparse.Namespace) -> int:
    from .gait.scenario import default_scenario_text, load_scenario

    if getattr(args, "example", None):
        from .gait.examples import example_text

        if args.file or args.default:
            raise InputError("give one of --example NAME, --default or a FILE")
        sys.stdout.write(example_text(args.example))
        return 0
    if args.default:
        if args.file:
            raise InputError("give either --default or a FILE, not both")
        sys.stdout.write(default_scenario_text())
        return 0
    if not args.file:
        raise InputError("give --default (print the default scenario) or a FILE to check")
    s = load_scenario(args.file)
    if s.robot.urdf is not None:  # a URDF of the user's: read as the planner will (the packaged one is tested)
        from .gait.context import scenario_model

        scenario_model(s, s.robot.urdf)
    if s.goal is not None:
        g = s.goal
        print(f"{args.file}: valid goal scenario: {s.description}\n  goal: P by {list(g.displacement)} m, yaw "
              f"{g.yaw:g} rad, objective {g.objective} (the stages are composed by `kamambare plan`)")
        return 0
    print(f"{args.file}: valid {len(s.stages)}-stage scenario: {s.description}")
    for st in s.stages:
        what = (f"platform to {list(st.platform_target)} on legs {list(st.grounded)}" if st.kind == "support"
                else f"leg {st.leg} to {list(st.grip_target)}")
        print(f"  {st.name:12s} {st.kind:8s} t_f = {st.t_f:g} s  {what}")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from .output.replay import serve_replay, write_replay
    from .output.results import read_results

    d = Path(args.dir)
    if not d.is_dir():
        raise InputError(f"{d} is not a directory (give the output directory of `kamambare plan`)")
    page = d / "replay.html"
    _writable(d, page)
    # (also before serving: a page left from other results would be served as theirs)
    write_replay(read_results(d / "results.json"), page)
    _say(f"wrote {page}")
    if args.serve:
        serve_replay(d, args.port)
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from .check.simulation_report import simulate_directory

    if Path(args.dir).is_dir():  # (simulate_directory names a missing one)
        _writable(Path(args.dir), Path(args.dir) / "simulation.json")
    simulate_directory(args.dir, say=_say)
    _say(f"wrote {Path(args.dir) / 'simulation.json'} and {Path(args.dir) / 'plots' / 'simulation.png'}")
    return 0


def _redraw_simulation(d: Path, results: dict[str, Any], plots: Path) -> list[Path]:
    """simulation.png again from DIR/simulation.json when `kamambare simulate` wrote one (the
    plots directory is replaced as a whole, and the replay's figure belongs in it)."""
    path = d / "simulation.json"
    if not path.exists():
        return []
    import json

    from .check.simulation_report import plot_simulation

    try:
        sim = json.loads(path.read_text())
        names = [s["name"] for s in sim["stages"]]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"{path}: not a simulation.json of `kamambare simulate` ({e}); run `kamambare simulate "
                         f"{d}` again or remove it") from None
    if names != [s["name"] for s in results["stages"]]:
        raise InputError(f"{path}: its stages {names} are not results.json's; run `kamambare simulate {d}` again")
    return [plot_simulation(sim, results, plots / "simulation.png")]


def cmd_plots(args: argparse.Namespace) -> int:
    from .output.plots import write_plots
    from .output.results import read_results

    d = Path(args.dir)
    if not d.is_dir():
        raise InputError(f"{d} is not a directory (give the output directory of `kamambare plan`)")
    results = read_results(d / "results.json")
    target = d / "plots"
    if target.exists() and not target.is_dir():
        raise InputError(f"{target} is a file, not a directory: not replaced")
    try:
        tmp = Path(tempfile.mkdtemp(prefix=".plots.tmp-", dir=d))
    except OSError as exc:  # (mkdtemp's error names its random path, not the user's)
        raise InputError(f"cannot write {target}: {exc.strerror or exc}") from None
    try:
        files = write_plots(results, tmp, jobs=args.jobs)
        files += _redraw_simulation(d, results, tmp)
        os.chmod(tmp, 0o755)
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=".plots.old-", dir=d))
            os.replace(target, old / "previous")
            os.replace(tmp, target)
            _remove(old)
        else:
            os.replace(tmp, target)
    except BaseException:
        _remove(tmp)
        raise
    _say(f"drew {len(files)} plots in {target}/")
    return 0


def cmd_urdf(args: argparse.Namespace) -> int:
    from .robot import model

    if args.check:
        diff = model.urdf_staleness(model.XACRO_PATH, model.URDF_PATH)
        if diff:
            print(diff)
            _say(f"error: {model.URDF_PATH} is stale: regenerate it with `kamambare urdf`")
            return 1
        _say(f"{model.URDF_PATH} matches its xacro")
        return 0
    _say(f"wrote {model.generate_urdf(model.XACRO_PATH, model.URDF_PATH)}")
    return 0


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("kamambare")
    except PackageNotFoundError:  # run from a checkout that was never installed
        return "(not installed: no version metadata)"


class _VersionAction(argparse.Action):
    """``--version``: the installed version, read from the package's metadata only when asked
    (importlib.metadata and the read cost ≈ 15 ms of every command's start-up otherwise)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS, **kw: Any) -> None:
        super().__init__(option_strings, dest=dest, nargs=0, default=argparse.SUPPRESS,
                         help="show program's version number and exit", **kw)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        parser._print_message(f"{parser.prog} {_version()}\n", sys.stdout)
        parser.exit()


class _Parser(argparse.ArgumentParser):
    """argparse's parser with its own output (``--help``, ``--version``, usage errors) flushed as it is
    written: a reader that has gone (``kamambare --help | head -1``) is then a BrokenPipeError, which
    :func:`main` ends quietly with 141. (argparse's ``_print_message`` swallows the error, and the
    interpreter's last flush then failed: exit 120 and "Exception ignored … BrokenPipeError".)"""

    def _print_message(self, message: str, file: Any = None) -> None:
        if message:
            file = file or sys.stderr
            file.write(message)
            file.flush()


def _port(text: str) -> int:
    """``--port``: a TCP port number, 0..65535 (0: any free port, the one chosen is printed)."""
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number 0..65535 (0: any free port), got {text}")
    return port


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Minimum-Joule-loss gait planning for the Kamambaré.",
                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EXIT_STATUSES)
    p.add_argument("--version", action=_VersionAction)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    pl = sub.add_parser("plan", help="plan one gait cycle and write results.json, plots and a replay")
    pl.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: the packaged one)")
    pl.add_argument("--out", metavar="DIR", default=DEFAULT_OUT, help=f"output directory (default ./{DEFAULT_OUT})")
    pl.add_argument("--force", action="store_true", help="replace an existing DIR, an earlier plan's output or an empty directory (after success only)")
    pl.add_argument("--no-plots", action="store_true", help="do not draw DIR/plots/*.png")
    pl.add_argument("--no-replay", action="store_true", help="do not write DIR/replay.html")
    pl.add_argument("--jobs", type=int, metavar="J", default=None,
                    help="stages planned at once, in worker processes (default: the CPUs available; "
                         "1: in order, in this process); the plan is the same for any J")
    pl.set_defaults(func=cmd_plan)

    sc = sub.add_parser("scenario", help="print the default scenario, or check a scenario file")
    sc.add_argument("--default", action="store_true", help="print the packaged default scenario TOML")
    sc.add_argument("--example", metavar="NAME", help="print a shipped example scenario (walk-1m, turn-90, "
                    "wall-climb-0.5m, incline-30, ...; `--example list` lists them)")
    sc.add_argument("file", nargs="?", metavar="FILE", help="a scenario file to check")
    sc.set_defaults(func=cmd_scenario)

    rp = sub.add_parser("replay", help="(re)write DIR/replay.html from DIR/results.json, or serve it")
    rp.add_argument("dir", metavar="DIR", help="the output directory of `kamambare plan`")
    rp.add_argument("--serve", action="store_true", help="serve DIR on http://127.0.0.1:PORT/replay.html")
    rp.add_argument("--port", type=_port, default=8000, metavar="P",
                    help="port for --serve (default 8000; 0: any free port)")
    rp.set_defaults(func=cmd_replay)

    sm = sub.add_parser("simulate", help="replay DIR/results.json through Pinocchio's constrained dynamics")
    sm.add_argument("dir", metavar="DIR", help="the output directory of `kamambare plan`")
    sm.set_defaults(func=cmd_simulate)

    ur = sub.add_parser("urdf", help="regenerate urdf/kamambare.urdf from its xacro, or --check it")
    ur.add_argument("--check", action="store_true", help="exit 1 with a diff when the URDF is stale")
    ur.set_defaults(func=cmd_urdf)

    pt = sub.add_parser("plots", help="(re)draw DIR/plots/*.png from DIR/results.json")
    pt.add_argument("dir", metavar="DIR", help="the output directory of `kamambare plan`")
    pt.add_argument("--jobs", type=int, metavar="J", default=None,
                    help="figures drawn at once, in worker processes (default: the CPUs available)")
    pt.set_defaults(func=cmd_plots)

    from .sweep.command import add_parser as add_sweep_parser  # design sweeps: kamambare/sweep/

    add_sweep_parser(sub)
    return p


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where the command is so that it cleans up as after Ctrl-C."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


#: The signal that reached this ``main`` (None: none yet): a library may catch the exception a signal
#: raises and fail otherwise later (trimesh, imported by ``pinocchio.visualize``, keeps a
#: KeyboardInterrupt that lands in its import as a stand-in class, then raises a TypeError), so the
#: command's end is decided by whether a signal came, not only by the exception that ends it.
_SIGNALLED: int | None = None


def _raise_terminated(signum: int, frame: object) -> None:
    global _SIGNALLED
    _SIGNALLED = signum
    raise Terminated(signum)


def _raise_interrupt(signum: int, frame: object) -> None:
    """Python's own Ctrl-C handler (KeyboardInterrupt), the signal remembered."""
    global _SIGNALLED
    _SIGNALLED = signum
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status.

    Whatever ends a command -- an error, Ctrl-C (exit 130), SIGTERM or SIGHUP (128 + the
    signal's number, after the same clean-up) -- its temporary files and worker processes
    go with it.  A closed standard output (``kamambare scenario FILE | head``) ends it
    quietly with 141, the shell's code for SIGPIPE.
    """
    import signal

    global _T_MAIN, _C_MAIN, _SIGNALLED
    _T_MAIN, _C_MAIN = time.perf_counter(), time.process_time()
    _SIGNALLED = None
    saved = {}
    for sig, handler in ((signal.SIGTERM, _raise_terminated), (signal.SIGHUP, _raise_terminated),
                         (signal.SIGINT, _raise_interrupt)):
        try:
            if sig == signal.SIGINT and signal.getsignal(sig) is not signal.default_int_handler:
                continue  # (Ctrl-C ignored or handled by whoever called main: leave it so)
            saved[sig] = signal.signal(sig, handler)
        except (ValueError, OSError):  # not the main thread (a test calling main): leave it
            pass
    try:
        # parsing is inside: a Ctrl-C that lands while it runs (--version reads the package's
        # metadata from disk) is the same one line and exit 130, not a traceback
        args = build_parser().parse_args(argv)
        code = int(args.func(args))
        sys.stdout.flush()  # a closed pipe shows here, not at the interpreter's exit
        return code
    except BrokenPipeError:
        return _broken_pipe()
    except KamambareError as exc:
        _say(f"error: {exc}")
        return exc.exit_code
    except OSError as exc:  # unwritable output, a vanished file, ...
        where = f"{exc.filename}: " if exc.filename else ""
        _say(f"error: {where}{exc.strerror or exc}")
        return InputError.exit_code
    except MemoryError as exc:  # a last resort: the planner refuses too-large problems up front
        _say(f"error: out of memory ({exc or 'no detail'}); a smaller [optimizer] N or fewer --jobs needs less")
        return InputError.exit_code
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM / SIGHUP (Terminated)
        return _interrupted(exc)
    except Exception as exc:
        # a library that turns the signal into its own error still ended by the signal: PIQP's
        # loader, interrupted while it imports, raises "ImportError: initialization failed" from
        # the KeyboardInterrupt (seen: Ctrl-C just as the planner preloads it for its workers)
        signal_exc = _signal_behind(exc)
        if signal_exc is None and _SIGNALLED is not None:  # (a library swallowed it and failed after)
            signal_exc = KeyboardInterrupt() if _SIGNALLED == signal.SIGINT else Terminated(_SIGNALLED)
        if signal_exc is None:
            raise
        return _interrupted(signal_exc)
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def _signal_behind(exc: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt (Ctrl-C, or :class:`Terminated`) among ``exc``'s causes and contexts."""
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, KeyboardInterrupt):
            return cur
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return None


def _interrupted(exc: KeyboardInterrupt) -> int:
    """One line and the shell's status for a signal: 130 after Ctrl-C, 128 + n after signal n."""
    import signal

    if isinstance(exc, Terminated):
        _say(f"terminated ({signal.Signals(exc.signum).name})")
        return 128 + exc.signum
    _say("interrupted")
    return 130


def _broken_pipe() -> int:
    # Python would report the lost pipe again when it flushes stdout at exit: point stdout
    # at /dev/null first, so the command ends quietly, as `cat` or `grep` do.
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    return 141


def run() -> None:
    """The console script: :func:`main`, then exit with its status.

    After Ctrl-C, SIGTERM or SIGHUP (every clean-up already done inside ``main``) the process
    ends by ``os._exit``: CPython remembers a KeyboardInterrupt that passed through C code
    running Python (``PyRun_*``, as extension modules do while they import) and, even when the
    program caught it, kills itself with SIGINT at exit — the status would then be −2, not 130.
    So does a ``plan`` (:data:`_FAST_EXIT`), to skip the interpreter's teardown.
    """
    global _AS_SCRIPT
    _AS_SCRIPT = True
    code = main()
    # (under coverage the teardown writes its data file: the normal exit then)
    if code in (130, 128 + 15, 128 + 1):
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)
    if _FAST_EXIT and "coverage" not in sys.modules:
        os._exit(_flushed(code))
    sys.exit(code)


def _flushed(code: int) -> int:
    """``code`` once Python's and C's standard streams are flushed, as the interpreter's own exit
    would: a flush that fails turns a success into 141 (a closed pipe) or 120 (Python's status for
    a failed flush at exit: a full disk, a quota), so that ``os._exit`` loses no output unsaid."""
    import ctypes

    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except BrokenPipeError:
        return code or 141
    except (OSError, ValueError):
        return code or 120
    with contextlib.suppress(Exception):  # what C code printed (stdio buffers of the extensions)
        ctypes.CDLL(None).fflush(None)
    return code


if __name__ == "__main__":
    run()
