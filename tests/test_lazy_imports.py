"""What `kamambare plan --no-plots --no-replay` imports, and how its process ends.

* The command line's deferral of numpy submodules the planner does not use (kamambare._lazy_imports).
* A plan without figures and replay page loads none of the libraries only those (and the other
  commands) use: each would cost its import in every plan's start-up.
* The console script ends a plan by ``os._exit`` after flushing its streams (cli.run): the output
  is all there, the exit status is the plan's.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CODE = r"""
import importlib.util, sys
from kamambare._lazy_imports import defer_numpy_submodules
defer_numpy_submodules()
import kamambare.gait, kamambare.output.results  # what `kamambare plan` imports (scipy included)
lazy = sorted(n for n in ("numpy.f2py", "numpy.testing", "numpy.ma")
              if isinstance(sys.modules.get(n), importlib.util._LazyModule))
print(",".join(lazy))
import numpy as np
import numpy.testing as npt
npt.assert_allclose(np.polynomial.legendre.leggauss(2)[0], [-3 ** -0.5, 3 ** -0.5])
print(float(np.random.default_rng(0).standard_normal()), int(np.ma.masked_array([1, 2], mask=[0, 1]).sum()))
"""


def test_planner_import_leaves_unused_numpy_submodules_unexecuted() -> None:
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, check=True).stdout.split()
    # scipy's array-API layer would have executed all three (dir(numpy) + hasattr)
    assert out[0] == "numpy.f2py,numpy.ma,numpy.testing"
    # and each works on first use, as if imported eagerly
    assert abs(float(out[1]) - 0.1257302210933933) < 1e-12
    assert out[2] == "1"


#: Libraries `kamambare plan --no-plots --no-replay` must not import: the figures' (matplotlib, and
#: PIL through it), the replay page's (meshcat, yourdfpy), the URDF generator's (xacro), the sweep's
#: (dask, distributed, pyarrow, tomli_w, rich), scipy's parts the planner does not call (optimize:
#: the walk design and the goal generator only; integrate and stats: the checks), the tests' robots.
NOT_IMPORTED = ("matplotlib", "PIL", "meshcat", "yourdfpy", "trimesh", "xacro", "dask", "distributed", "pyarrow",
                "tomli_w", "rich", "scipy.optimize", "scipy.integrate", "scipy.stats", "example_robot_data")


def _small_cycle(tmp_path: Path) -> Path:
    """The ideal cycle's first two stages (a support stage, then a swing) at N = 16, no grid check:
    every kind of work a plan does, in about a second."""
    text = (ROOT / "examples" / "ideal-cycle.toml").read_text()
    text = re.sub(r"(?m)^N = 200\b.*$", "N = 16", text, count=1)
    text = re.sub(r"(?m)^grid_check = true\b.*$", "grid_check = false", text, count=1)
    head, *stages = text.split("[[stages]]")
    assert len(stages) >= 2
    path = tmp_path / "small.toml"
    path.write_text(head + "".join("[[stages]]" + re.sub(r"(?m)^N = \d+.*$", "", s) for s in stages[:2]))
    return path


PLAN_CODE = r"""
import sys
from kamambare.cli import main
code = main(["plan", "--no-plots", "--no-replay", "--scenario", sys.argv[1], "--out", sys.argv[2], "--jobs", "1"])
print("MODULES", " ".join(sorted(sys.modules)))
sys.exit(code)
"""


def test_plan_without_figures_or_replay_imports_none_of_their_libraries(tmp_path: Path) -> None:
    scen = _small_cycle(tmp_path)
    p = subprocess.run([sys.executable, "-c", PLAN_CODE, str(scen), str(tmp_path / "out")],
                       capture_output=True, text=True, cwd=tmp_path, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    mods = set(next(ln for ln in p.stdout.splitlines() if ln.startswith("MODULES ")).split()[1:])
    assert "kamambare.gait.planner" in mods and "pinocchio" in mods  # (it did plan)
    loaded = sorted(n for n in NOT_IMPORTED if n in mods or any(m.startswith(n + ".") for m in mods))
    assert loaded == [], f"`kamambare plan --no-plots --no-replay` imported {loaded}"


def test_console_script_plan_exits_with_its_output_flushed(tmp_path: Path) -> None:
    # stdout a pipe, block-buffered (PYTHONUNBUFFERED off): what os._exit would lose unless flushed first
    scen = _small_cycle(tmp_path)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    p = subprocess.run([sys.executable, "-m", "kamambare.cli", "plan", "--no-plots", "--no-replay",
                        "--scenario", str(scen), "--out", str(tmp_path / "out"), "--jobs", "1"],
                       capture_output=True, text=True, cwd=tmp_path, env=env, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.rstrip().splitlines()[-1].startswith("mean speed"), p.stdout[-500:]
    assert p.stderr.rstrip().splitlines()[-1].startswith("kamambare: wrote ")
    assert (tmp_path / "out" / "results.json").stat().st_size > 0


BLAS_CODE = r"""
import sys
from threadpoolctl import threadpool_info
import kamambare.cli as cli
cli._AS_SCRIPT = True  # (what cli.run sets: the console script's process)
code = cli.main(["plan", "--no-plots", "--no-replay", "--scenario", sys.argv[1], "--out", sys.argv[2], "--jobs", "1"])
print("BLAS", sorted({p["num_threads"] for p in threadpool_info() if p["internal_api"] == "openblas"}))
sys.stdout.flush()
cli.os._exit(code)
"""


def _blas_threads(tmp_path: Path, preset: str | None) -> list[int]:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if preset is not None:
        env["OPENBLAS_NUM_THREADS"] = preset
    out = tmp_path / f"out{preset}"
    p = subprocess.run([sys.executable, "-c", BLAS_CODE, str(_small_cycle(tmp_path)), str(out)],
                       capture_output=True, text=True, cwd=tmp_path, env=env, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    return eval(next(ln for ln in p.stdout.splitlines() if ln.startswith("BLAS ")).split(" ", 1)[1])


def test_plan_starts_openblas_with_one_thread_unless_the_user_says_otherwise(tmp_path: Path) -> None:
    if (os.cpu_count() or 1) < 2:  # (OpenBLAS starts one thread a core: on one core 1 proves nothing)
        pytest.skip("one CPU: OpenBLAS would start one thread without the setting")
    assert _blas_threads(tmp_path, None) == [1]  # numpy's and scipy's OpenBLAS, both
    assert _blas_threads(tmp_path, "2") == [2]  # (a user's own setting is kept)


class _FailingStream:
    """A stream whose flush fails with ``exc`` (a closed pipe, a full disk)."""

    def __init__(self, exc: BaseException) -> None:
        self.exc = exc

    def flush(self) -> None:
        raise self.exc


@pytest.mark.parametrize(("exc", "code", "expected"), [
    (BrokenPipeError(32, "Broken pipe"), 0, 141),
    (OSError(28, "No space left on device"), 0, 120),
    (OSError(28, "No space left on device"), 3, 3),  # (a failure's own status is kept)
    (None, 0, 0),
])
def test_the_fast_exit_reports_a_failed_flush(monkeypatch: pytest.MonkeyPatch, exc, code, expected) -> None:
    """cli._flushed: before os._exit skips the interpreter's exit, a flush that fails is a failure
    (141 for a closed pipe, 120 as Python's own exit gives), not a silent 0 with the table lost."""
    import io

    import kamambare.cli as cli

    monkeypatch.setattr(cli.sys, "stdout", _FailingStream(exc) if exc is not None else io.StringIO())
    assert cli._flushed(code) == expected


GC_CODE = r"""
import gc, os, sys
from kamambare.cli import main
gc.disable() if sys.argv[3] == "off" else gc.enable()
os.environ["KAMAMBARE_TIMING"] = "1"
code = main(["plan", "--no-plots", "--no-replay", "--scenario", sys.argv[1], "--out", sys.argv[2], "--jobs", "2"])
print("GC", gc.isenabled())
sys.exit(code)
"""


@pytest.mark.parametrize("before", ["on", "off"])
def test_plan_restores_the_collector_and_times_its_parts_in_cpu(tmp_path: Path, before: str) -> None:
    """cmd_plan switches the garbage collector off while the planner's modules load (its collections
    there are ≈ 6 % of the import's CPU) and back as it was: a caller of main() with the collector on
    has it on after (and off stays off); its KAMAMBARE_TIMING line has each part's CPU time too."""
    p = subprocess.run([sys.executable, "-c", GC_CODE, str(_small_cycle(tmp_path)), str(tmp_path / "out"), before],
                       capture_output=True, text=True, cwd=tmp_path, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    assert f"GC {before == 'on'}" in p.stdout.splitlines()
    line = next(ln for ln in p.stderr.splitlines() if "timing: " in ln)
    got = {k: float(v) for k, v in re.findall(r"(\w+) ([0-9.]+) s", line.split("timing: ", 1)[1])}
    for k in ("import", "build", "plan", "write", "main", "import_cpu", "build_cpu", "plan_cpu", "write_cpu",
              "main_cpu", "workers_cpu"):
        assert k in got, (k, line)
    assert 0 < got["import_cpu"] <= got["main_cpu"]
    assert got["workers_cpu"] > 0  # (two stages on two worker processes: their CPU, not this one's)


WORKER_CODE = r"""
import importlib.util, sys
import kamambare.parallel as par
from kamambare.gait import collision_check, planner
from kamambare.gait.scenario import load_scenario

def loaded():
    return {n for n, m in sys.modules.items() if not isinstance(m, importlib.util._LazyModule)}

run = par._run
def probe(k):  # in the worker: what its task loads that the parent had not, and whether it found the collision model
    before, had = loaded(), len(collision_check._CHECKERS)
    k, value = run(k)
    return k, (sorted(loaded() - before), had)

par._run = probe
orig = planner.fork_map
def fork_map(tasks, jobs=None, order=None):
    done = list(orig(tasks, jobs, order))  # (every task's probe first: the planner stops at the first fake result)
    for k, (new, had) in done:
        print("WORKER", k, had, ",".join(new))
    for k, _ in done:
        yield k, (None, None)
planner.fork_map = fork_map
try:
    planner.plan_cycle(load_scenario(sys.argv[1]), jobs=2)
except (AssertionError, AttributeError, TypeError):
    pass  # (the probe's results are not the stages': the continuity check after the workers fails on them)
"""


def test_what_every_stage_loads_is_loaded_before_the_workers_fork(tmp_path: Path) -> None:
    """planner._preload_for_workers: PIQP, QDLDL, the swing's closed-form load (rnea_trig), numpy.ma and
    numpy.polynomial, and the robot's self-collision model are loaded once in the planning process, so
    that no worker loads them again (each would pay it: ≈ 10 ms a worker together)."""
    from kamambare.gait import planner

    if planner.worker_count(2, 2) < 2:
        pytest.skip("one CPU: no worker processes")
    p = subprocess.run([sys.executable, "-c", WORKER_CODE, str(_small_cycle(tmp_path))],
                       capture_output=True, text=True, cwd=tmp_path, check=False)
    rows = [ln.split(" ", 3) for ln in p.stdout.splitlines() if ln.startswith("WORKER ")]
    assert len(rows) == 2, p.stdout + p.stderr[-2000:]
    for _, k, had, new in rows:
        watched = [m for m in new.split(",") if m.split(".")[0] in ("piqp", "qdldl", "numpy") or "rnea_trig" in m]
        assert watched == [], f"stage {k}'s worker imported {watched}"
        assert int(had) == 1, f"stage {k}'s worker built the collision model itself"
