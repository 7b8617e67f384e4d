"""Everyday use of the command line: --version, a closed pipe, --out that names a file or
cannot be written, a bad xacro, ``plots DIR``, the progress lines, and [optimizer]
max_iterations reaching the coupled SQP."""

from __future__ import annotations

import errno
import json
import os
import re
import subprocess
import sys
import types
from pathlib import Path

import pytest
from optimiser_swing import swing_problem

from kamambare import cli, progress
from kamambare.gait import scenario as _scenario  # noqa: F401  (loaded before the stand-in planner)
from kamambare.gait.scenario import default_scenario_text

PY = sys.executable


def run(*args: str, cwd: Path, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "kamambare.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300, **kw)


def listing(d: Path) -> set[str]:
    return {str(p.relative_to(d)) for p in d.rglob("*")}


@pytest.fixture
def fake_planner(monkeypatch, synthetic_stages):
    mod = types.ModuleType("kamambare.gait")
    mod.plan_cycle = lambda scenario, progress=None, jobs=None, timing=None, on_result=None: synthetic_stages
    monkeypatch.setitem(sys.modules, "kamambare.gait", mod)


def test_running_out_of_memory_is_one_line_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    import numpy as np

    def plan_cycle(scenario, progress=None, jobs=None, timing=None, on_result=None):
        return np.zeros((100_000, 100_000, 1000))  # 80 TB: numpy's own MemoryError, as with N = 100000

    mod = types.ModuleType("kamambare.gait")
    mod.plan_cycle = plan_cycle
    monkeypatch.setitem(sys.modules, "kamambare.gait", mod)
    assert cli.main(["plan", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("kamambare: error: out of memory") and "[optimizer] N" in err[-1]
    assert listing(tmp_path) == set()


def test_version(tmp_path):
    from importlib.metadata import version

    p = run("--version", cwd=tmp_path)
    assert p.returncode == 0
    assert p.stdout.strip() == f"kamambare {version('kamambare')}"


def test_a_closed_pipe_ends_quietly(tmp_path):
    """`kamambare scenario --default | head -1`: no "Broken pipe" message, exit 141 (SIGPIPE's)."""
    for _ in range(3):
        p = subprocess.run(f"'{PY}' -m kamambare.cli scenario --default | head -1; exit ${{PIPESTATUS[0]}}",
                           shell=True, executable="/bin/bash", cwd=tmp_path, capture_output=True, text=True,
                           timeout=120)
        assert p.stderr == "", p.stderr
        assert p.stdout == default_scenario_text().splitlines(keepends=True)[0]
        assert p.returncode in (0, 141)  # 0 when all of it fitted in the pipe before head left


@pytest.mark.parametrize("args", [["--help"], ["plan", "--help"], ["sweep", "--help"], ["--version"]])
def test_help_and_version_into_a_closed_pipe_end_quietly(tmp_path, args):
    """argparse's own output into a reader that has gone: exit 141 and nothing on stderr, as for the
    commands' output (it was 120 with "Exception ignored ... BrokenPipeError" from the interpreter's
    last flush; with PYTHONUNBUFFERED set, argparse swallowed the error and the exit was 0)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    for unbuffered in ({}, {"PYTHONUNBUFFERED": "1"}):
        cmd = " ".join([f"'{PY}'", "-m", "kamambare.cli", *args])
        p = subprocess.run(f"{cmd} | (exec 0<&-; sleep 1); exit ${{PIPESTATUS[0]}}", shell=True,
                           executable="/bin/bash", cwd=tmp_path, capture_output=True, text=True, timeout=120,
                           env={**env, **unbuffered})
        assert (p.returncode, p.stderr) == (141, ""), (unbuffered, p.returncode, p.stderr)


@pytest.mark.parametrize("out", [".", "..", "../proj"])
def test_force_does_not_replace_the_directory_the_command_runs_in(tmp_path, fake_planner, monkeypatch, capsys, out):
    """`kamambare plan --out . --force` replaced the working directory with the plan: every file of the
    user's in it was deleted (`--out ..` would have taken its parent)."""
    proj = tmp_path / "proj"
    proj.mkdir()
    (proj / "notes.txt").write_text("precious")
    monkeypatch.chdir(proj)
    before = listing(tmp_path)
    assert cli.main(["plan", "--out", out, "--force", "--no-plots", "--no-replay"]) == 2
    err = capsys.readouterr().err
    assert f"kamambare: error: --out {out} is the directory this command runs in or holds it" in err, err
    assert listing(tmp_path) == before and (proj / "notes.txt").read_text() == "precious"


def test_an_existing_out_is_refused_before_a_goal_is_composed(tmp_path, monkeypatch, capsys):
    """The output directory is checked first: a goal's gait generator plans its duration ladder before the
    stages (38 s on the wall example under load), and only then was an existing --out refused."""
    from kamambare.gait import generator
    from kamambare.gait.examples import example_text

    monkeypatch.setattr(generator, "expand_goal", lambda *a, **kw: pytest.fail("composed the walk first"))
    s = tmp_path / "walk.toml"
    s.write_text(example_text("walk-1m"))
    (tmp_path / "out").mkdir()
    assert cli.main(["plan", "--scenario", str(s), "--out", str(tmp_path / "out")]) == 2
    assert "exists (use --force to replace it)" in capsys.readouterr().err


def test_help_names_the_exit_statuses_and_every_argument(capsys):
    """`kamambare --help` ends with the exit statuses (they were only in docs/cli.md), and every
    positional DIR says what it is (replay, simulate and plots showed a bare "DIR")."""
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    top = capsys.readouterr().out
    for code in ("0 ", "1 ", "2 ", "3 ", "4 ", "5 ", "130", "143", "141"):
        assert f"\n  {code}" in top, code
    for command in ("replay", "simulate", "plots"):
        with pytest.raises(SystemExit):
            cli.main([command, "--help"])
        assert "the output directory of `kamambare plan`" in capsys.readouterr().out, command


def test_out_naming_a_file_is_refused_even_with_force(tmp_path, fake_planner, capsys):
    f = tmp_path / "results"
    f.write_text("my notes")
    assert cli.main(["plan", "--out", str(f), "--force", "--no-plots", "--no-replay"]) == 2
    assert f"--out {f} is a file, not a directory" in capsys.readouterr().err
    assert f.read_text() == "my notes" and listing(tmp_path) == {"results"}


def test_unwritable_out_is_named_as_given(tmp_path, fake_planner, monkeypatch, capsys):
    """A read-only file system: the message names --out, not its hidden temporary sibling."""
    import tempfile

    def read_only(prefix="", dir=None, **kw):
        raise OSError(errno.EROFS, "Read-only file system", f"{dir}/{prefix}abc123")

    monkeypatch.setattr(tempfile, "mkdtemp", read_only)
    out = tmp_path / "out"
    assert cli.main(["plan", "--out", str(out), "--no-plots", "--no-replay"]) == 2
    err = capsys.readouterr().err
    assert f"kamambare: error: cannot write --out {out}: Read-only file system" in err
    assert ".tmp-" not in err and "abc123" not in err


def test_plots_replay_and_simulate_name_an_unwritable_dir_as_given(tmp_path, fake_planner, monkeypatch, capsys):
    """A plan's directory that cannot be written: the error names what the command writes, not the random
    name of its temporary file (".plots.tmp-…", ".replay.html.…"), and `simulate` says so before it
    simulates (it ran the whole simulation, a minute on the default, and then failed to write)."""
    import tempfile

    out = tmp_path / "out"
    assert cli.main(["plan", "--out", str(out), "--no-plots", "--no-replay"]) == 0

    def read_only(*a, prefix="", dir=None, **kw):
        raise OSError(errno.EROFS, "Read-only file system", f"{dir}/{prefix}abc123")

    monkeypatch.setattr(tempfile, "mkdtemp", read_only)
    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    import kamambare.check.simulation_report as report

    monkeypatch.setattr(report, "simulate_results", lambda *a, **kw: pytest.fail("simulated an unwritable plan"))
    for command, what in (("plots", out / "plots"), ("replay", out / "replay.html"),
                          ("simulate", out / "simulation.json")):
        capsys.readouterr()
        assert cli.main([command, str(out)]) == 2, command
        err = capsys.readouterr().err
        assert f"kamambare: error: cannot write {what}: Read-only file system" in err, err
        assert ".tmp-" not in err and "abc123" not in err, err


BAD_XACROS = {
    "mismatched tag": ('<?xml version="1.0"?>\n<robot name="r" xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
                       '  <link name="a">\n  </lnk>\n</robot>\n', 4, r"mismatched tag"),
    "undefined property": ('<?xml version="1.0"?>\n<robot name="r" xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
                           '  <xacro:property name="m" value="1"/>\n  <link name="a">\n'
                           '    <inertial><mass value="${m_base}"/></inertial>\n  </link>\n</robot>\n',
                           5, r"m_base"),
}


@pytest.mark.parametrize("what", sorted(BAD_XACROS))
def test_urdf_check_on_a_bad_xacro_is_one_line_and_its_own_code(tmp_path, monkeypatch, capsys, what):
    from kamambare.robot import model

    text, line, pattern = BAD_XACROS[what]
    x = tmp_path / "kamambare.urdf.xacro"
    x.write_text(text)
    monkeypatch.setattr(model, "XACRO_PATH", x)
    monkeypatch.setattr(model, "URDF_PATH", tmp_path / "kamambare.urdf")
    for argv in (["urdf", "--check"], ["urdf"]):
        assert cli.main(argv) == 5  # not 1 ("stale"), not 2 (the user's scenario)
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, err
        assert lines[0].startswith(f"kamambare: error: {x}:{line}: "), lines[0]
        assert re.search(pattern, lines[0]), lines[0]
    assert listing(tmp_path) == {"kamambare.urdf.xacro"}  # nothing written


def test_plots_redraws_the_figures_from_results(tmp_path, fake_planner):
    out = tmp_path / "out"
    assert cli.main(["plan", "--out", str(out), "--no-plots", "--no-replay"]) == 0
    p = run("plots", str(out), "--jobs", "1", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    pngs = sorted(q.name for q in (out / "plots").glob("*.png"))
    assert "currents.png" in pngs and "gripper_path.png" in pngs and len(pngs) >= 9
    assert {q.name for q in out.iterdir()} == {"results.json", "scenario.toml", "plots"}  # no temporaries
    # a `kamambare simulate` figure is redrawn from simulation.json, not lost with the old plots/
    doc = json.loads((out / "results.json").read_text())
    sim = {"stages": [{"name": s["name"], "gripper_wrench": {}, "tracking_error_max_rad": 1e-4,
                       "feedback_rms_share": 0.01, "joule_simulated_J": 1.0, "joule_planned_J": 1.0}
                      for s in doc["stages"]]}
    (out / "simulation.json").write_text(json.dumps(sim))
    assert run("plots", str(out), "--jobs", "1", cwd=tmp_path).returncode == 0
    assert (out / "plots" / "simulation.png").stat().st_size > 0
    (out / "simulation.json").write_text(json.dumps({"stages": sim["stages"][1:]}))
    q = run("plots", str(out), cwd=tmp_path)
    assert q.returncode == 2 and "simulation.json" in q.stderr and "Traceback" not in q.stderr, q.stderr
    (out / "simulation.json").unlink()
    (out / "plots" / "simulation.png").unlink()
    (out / "results.json").write_text("{not json")
    q = run("plots", str(out), cwd=tmp_path)
    assert q.returncode == 2 and "Traceback" not in q.stderr, q.stderr
    assert sorted(r.name for r in (out / "plots").glob("*.png")) == pngs  # the old figures kept
    assert {r.name for r in out.iterdir()} == {"results.json", "scenario.toml", "plots"}


def test_replay_serve_names_a_busy_port(tmp_path, fake_planner):
    import socket

    out = tmp_path / "out"
    assert cli.main(["plan", "--out", str(out), "--no-plots", "--no-replay"]) == 0
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        p = run("replay", str(out), "--serve", "--port", str(port), cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    assert f"kamambare: error: cannot serve on 127.0.0.1:{port}: " in p.stderr
    assert "--port" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.parametrize("port", ["99999", "-1"])
def test_replay_serve_refuses_a_port_out_of_range(tmp_path, fake_planner, port):
    """A port past 65535 was an OverflowError traceback from bind() (exit 1), after the page was rewritten."""
    out = tmp_path / "out"
    assert cli.main(["plan", "--out", str(out), "--no-plots", "--no-replay"]) == 0
    p = run("replay", str(out), "--serve", "--port", port, cwd=tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert f"argument --port: must be a port number 0..65535 (0: any free port), got {port}" in p.stderr
    assert not (out / "replay.html").exists()  # refused before anything is done


def test_replay_serve_refuses_a_corrupted_results_json(tmp_path, fake_planner):
    out = tmp_path / "out"
    assert cli.main(["plan", "--out", str(out), "--no-plots"]) == 0
    (out / "results.json").write_text("{")
    p = run("replay", str(out), "--serve", "--port", "0", cwd=tmp_path)
    assert p.returncode == 2 and "results.json" in p.stderr and "serving" not in p.stderr, p.stderr


# ----------------------------------------------------------------------------- progress lines


def test_progress_lines_at_most_every_interval_and_every_milestone():
    now = [0.0]
    lines: list[str] = []
    r = progress.LineReporter(lines.append, interval_s=3.0, clock=lambda: now[0], heartbeat=False)
    with progress.listening(r):
        for k in range(1, 41):  # an iteration every 0.5 s for 20 s
            now[0] = 0.5 * k
            progress.solver_step("I", "coupled-sqp", k, 1.0 / k)
        progress.stage_event("I", "t_f 40 s → 50 s: leg1_q3 at 3.7 A > 3.5 A")
    steps = [ln for ln in lines if "iteration" in ln]
    assert 5 <= len(steps) <= 7  # 20 s / 3 s
    assert steps[0] == "stage I: coupled-sqp, iteration 6, residual 0.167 (2.5 s on this stage)"
    assert lines[-1] == "stage I: t_f 40 s → 50 s: leg1_q3 at 3.7 A > 3.5 A"


def test_progress_heartbeat_covers_a_slow_iteration():
    import time

    lines: list[str] = []
    r = progress.LineReporter(lines.append, interval_s=0.3)
    with progress.listening(r):
        progress.solver_step("III (l=2,4)", "fixed-point", 1, 2e-3)
        time.sleep(1.0)  # one iteration that lasts three intervals
        progress.stage_solved("III (l=2,4)")
        n = len(lines)
        time.sleep(0.5)  # a stage that has returned is not reported as in progress
    r.close()
    assert n >= 2 and all("III (l=2,4): fixed-point, iteration 1" in ln and "still working" in ln
                          for ln in lines[:n])
    assert len(lines) == n


def test_the_cli_prints_progress_while_a_stage_is_solved(tmp_path):
    """Real planner, one process: with a 0.2 s interval each stage reports its iterations (the
    ideal drive: the progress lines are the subject, not the drive's second solve of each stage)."""
    import os

    from ideal_drive import write_ideal_drive_scenario

    env = dict(os.environ, KAMAMBARE_PROGRESS_S="0.2")
    s = write_ideal_drive_scenario(tmp_path)
    p = run("plan", "--scenario", str(s), "--out", "out", "--jobs", "1", "--no-plots", "--no-replay", cwd=tmp_path,
            env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    lines = [ln for ln in p.stderr.splitlines() if re.search(r"stage .*: (coupled-sqp|fixed-point), iteration \d+", ln)]
    assert lines, p.stderr
    assert all(re.search(r"residual [0-9.e+-]+", ln) for ln in lines)
    assert re.search(r"stage 8/8: ", p.stderr)  # the per-stage lines are kept


# ----------------------------------------------------------------------------- optimiser keys


def test_max_iterations_reaches_the_coupled_sqp():
    """solve_stage's coupled_max_iterations caps the SQP: with 2 steps it stops unconverged
    (NotConvergedError naming max_iterations), with the default it converges in more."""
    from kamambare.errors import KamambareError
    from kamambare.mechanics.loads import SwingLoad
    from kamambare.optimise.method import solve_stage

    problem = swing_problem(J_m=5e-6)
    full = solve_stage(problem, SwingLoad(2), method="coupled")
    assert full.converged and full.iterations > 2
    steps: list = []
    with progress.listening(steps.append), pytest.raises(KamambareError) as info:
        solve_stage(problem, SwingLoad(2), method="coupled", coupled_max_iterations=2)
    assert "max_iterations" in str(info.value) or "iterations" in str(info.value)
    assert max(e.iteration for e in steps if isinstance(e, progress.SolverStep)) == 2


def test_stage_passes_the_scenario_max_iterations_to_both_methods(monkeypatch):
    from kamambare.gait import stage

    seen = {}

    def fake_solve_stage(problem, load, **kw):
        seen.update(kw)
        return "solution"

    monkeypatch.setattr(stage, "solve_stage", fake_solve_stage)
    ctx = types.SimpleNamespace(scenario=types.SimpleNamespace(optimizer=types.SimpleNamespace(
        method="auto", xi=1e-7, max_iterations=17, formulation="banded")))
    assert stage._solve(types.SimpleNamespace(name="I"), None, ctx) == "solution"
    assert seen["max_iterations"] == 17 and seen["coupled_max_iterations"] == 17
