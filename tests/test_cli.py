"""The command line: one test per bad input (exit code, one-line message, nothing partial left),
the atomic output machinery, and a full plan.

Bad inputs run the CLI as a subprocess (``python -m kamambare.cli``).  The output machinery
(temporary sibling, rename, --force replacing only after success) is also tested in process
with a stand-in ``kamambare.gait`` module, so it does not depend on the planner; the tests
marked "real planner" need ``kamambare.gait.plan_cycle``.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import types
from pathlib import Path

import pytest
from ideal_drive import ideal_drive_text

from kamambare import cli
from kamambare.errors import InfeasibleError
from kamambare.gait.scenario import default_scenario_text
from kamambare.output.results import read_results

PY = sys.executable


def run(*args: str, cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "kamambare.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def listing(d: Path) -> set[str]:
    return {str(p.relative_to(d)) for p in d.rglob("*")}


def assert_clean_error(p: subprocess.CompletedProcess, code: int, pattern: str) -> str:
    assert p.returncode == code, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("kamambare: error: ")]
    assert len(errors) == 1, p.stderr
    assert re.search(pattern, errors[0]), errors[0]
    return errors[0]


def write_scenario(d: Path, text: str, name: str = "s.toml") -> Path:
    p = d / name
    p.write_text(text)
    return p


def edit_default(old: str, new: str) -> str:
    text = default_scenario_text()
    assert old in text, old
    return text.replace(old, new, 1)


# ----------------------------------------------------------------------------- bad input (exit 2)


def test_missing_scenario_file(tmp_path):
    before = listing(tmp_path)
    p = run("plan", "--scenario", "nope.toml", "--out", "out", cwd=tmp_path)
    assert_clean_error(p, 2, r"file nope\.toml: scenario file not found")
    assert listing(tmp_path) == before


def test_jobs_below_one_is_refused(tmp_path):
    before = listing(tmp_path)
    p = run("plan", "--jobs", "0", "--out", "out", cwd=tmp_path)
    assert_clean_error(p, 2, r"--jobs must be at least 1, got 0")
    assert listing(tmp_path) == before


def test_malformed_toml(tmp_path):
    s = write_scenario(tmp_path, 'schema = "kamambare.scenario/1"\n[start\n')
    before = listing(tmp_path)
    p = run("plan", "--scenario", str(s), "--out", "out", cwd=tmp_path)
    assert_clean_error(p, 2, rf"file {re.escape(str(s))}: malformed TOML.*line 2")
    assert listing(tmp_path) == before


def test_unknown_key(tmp_path):
    s = write_scenario(tmp_path, edit_default("N = 200", "N = 200\nn_samples = 50"))
    before = listing(tmp_path)
    p = run("plan", "--scenario", str(s), "--out", "out", cwd=tmp_path)
    assert_clean_error(p, 2, r"key optimizer\.n_samples: unknown key")
    assert listing(tmp_path) == before


def test_wrong_type_and_unit(tmp_path):
    s = write_scenario(tmp_path, edit_default("t_f = 40.0", 't_f = "40 s"'))
    p = run("plan", "--scenario", str(s), "--out", "out", cwd=tmp_path)
    assert_clean_error(p, 2, r"key stages\[0\]\.t_f: must be a number")
    assert not (tmp_path / "out").exists()


_OTHER_ROBOT = """<?xml version="1.0"?>
<robot name="other"><link name="base"/><link name="l1"/>
<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>
"""


@pytest.mark.parametrize("what, urdf, problem", [
    ("not URDF", "garbage.urdf", r"garbage\.urdf: not a URDF Pinocchio can read"),
    ("a directory", "robotdir", r"robotdir: is a directory, not a URDF file"),
    ("another robot", "other.urdf", r"other\.urdf: not the Kamambaré's URDF: no joints of leg 1"),
])
def test_a_bad_urdf_is_named_by_its_key(tmp_path, what, urdf, problem):
    """robot.urdf naming a file that is not the robot: one line naming the file and the key (it was a
    Pinocchio traceback, exit 1; for a directory "cannot write --out", blaming the output)."""
    (tmp_path / "garbage.urdf").write_text("garbage<robot")
    (tmp_path / "robotdir").mkdir()
    (tmp_path / "other.urdf").write_text(_OTHER_ROBOT)
    s = write_scenario(tmp_path, edit_default('urdf = ""', f'urdf = "{urdf}"'))
    before = listing(tmp_path)
    p = run("plan", "--scenario", str(s), "--out", "out", "--no-plots", "--no-replay", cwd=tmp_path)
    assert_clean_error(p, 2, rf"file {re.escape(str(s))}, key robot\.urdf: .*{problem}")
    assert listing(tmp_path) == before
    c = run("scenario", str(s), cwd=tmp_path)  # the check of a scenario file reads its URDF too
    assert_clean_error(c, 2, rf"file {re.escape(str(s))}, key robot\.urdf: .*{problem}")


def test_existing_out_without_force(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    before = listing(tmp_path)
    p = run("plan", "--out", str(out), cwd=tmp_path)
    assert_clean_error(p, 2, r"output directory .*out exists \(use --force")
    assert listing(tmp_path) == before
    assert (out / "mine.txt").read_text() == "keep me"


def test_scenario_default_prints_the_packaged_file(tmp_path):
    p = run("scenario", "--default", cwd=tmp_path)
    assert p.returncode == 0
    assert p.stdout == default_scenario_text()
    s = write_scenario(tmp_path, p.stdout)
    q = run("scenario", str(s), cwd=tmp_path)
    assert q.returncode == 0 and "valid" in q.stdout


def test_replay_without_results(tmp_path):
    p = run("replay", str(tmp_path), cwd=tmp_path)
    assert_clean_error(p, 2, r"results\.json.*not found")
    assert listing(tmp_path) == set()


def test_urdf_check_passes_on_the_committed_urdf(tmp_path):
    p = run("urdf", "--check", cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr


# ----------------------------------------------------------------------------- output machinery


@pytest.fixture
def fake_planner(monkeypatch, synthetic_stages):
    """A stand-in kamambare.gait whose plan_cycle returns the synthetic stages or raises."""
    mod = types.ModuleType("kamambare.gait")
    state = {"raise": None}

    def plan_cycle(scenario, progress=None, jobs=None, timing=None, on_result=None):
        if progress:
            progress("stand-in planner")
        if state["raise"] is not None:
            raise state["raise"]
        for k, s in enumerate(synthetic_stages):
            if on_result is not None:
                on_result(k, s)
        return synthetic_stages

    mod.plan_cycle = plan_cycle
    monkeypatch.setitem(sys.modules, "kamambare.gait", mod)
    return state


def test_plan_writes_everything_atomically(tmp_path, fake_planner, capsys):
    out = tmp_path / "out"
    assert cli.main(["plan", "--out", str(out)]) == 0
    assert listing(tmp_path) >= {"out", "out/results.json", "out/replay.html", "out/plots",
                                 "out/plots/currents.png", "out/plots/kinetic_energy.png"}
    assert {p.name for p in tmp_path.iterdir()} == {"out"}  # no temporary sibling left
    assert (out / "scenario.toml").read_text() == default_scenario_text()  # what was planned
    doc = read_results(out / "results.json")
    table = capsys.readouterr().out
    for s in doc["stages"]:
        assert s["name"] in table
    assert "II (l=2)" in table and "14.1" in table  # the thesis's column beside ours


def test_failure_leaves_nothing_and_force_keeps_old_until_success(tmp_path, fake_planner, capsys):
    out = tmp_path / "out"
    fake_planner["raise"] = InfeasibleError("grip target out of reach", stage="II (l=2)", leg=2)
    assert cli.main(["plan", "--out", str(out), "--no-plots", "--no-replay"]) == 3
    assert "stage II (l=2), leg 2: grip target out of reach" in capsys.readouterr().err
    assert listing(tmp_path) == set()

    out.mkdir()
    (out / "results.json").write_text("{}")  # (an earlier plan's output: --force may replace it)
    (out / "old.txt").write_text("old")
    assert cli.main(["plan", "--out", str(out), "--force", "--no-plots", "--no-replay"]) == 3
    assert listing(tmp_path) == {"out", "out/old.txt", "out/results.json"}  # the old output is untouched

    fake_planner["raise"] = None
    assert cli.main(["plan", "--out", str(out), "--force", "--no-plots", "--no-replay"]) == 0
    assert listing(tmp_path) == {"out", "out/results.json", "out/scenario.toml"}  # replaced, nothing else


def test_force_replaces_only_an_earlier_output_or_an_empty_directory(tmp_path, fake_planner, capsys):
    """``--out DIR --force`` on a directory of the user's own files (no results.json) is refused, exit 2,
    nothing touched; an empty directory is replaced."""
    out = tmp_path / "Documents"
    out.mkdir()
    (out / "thesis.tex").write_text("mine")
    assert cli.main(["plan", "--out", str(out), "--force", "--no-plots", "--no-replay"]) == 2
    assert "not an earlier plan's output" in capsys.readouterr().err
    assert listing(tmp_path) == {"Documents", "Documents/thesis.tex"}
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli.main(["plan", "--out", str(empty), "--force", "--no-plots", "--no-replay"]) == 0
    assert (empty / "results.json").is_file()


def test_unconverged_stage_is_exit_4_with_output(tmp_path, fake_planner, synthetic_stages, capsys,
                                                 monkeypatch):
    monkeypatch.setattr(synthetic_stages[1], "converged", False)
    assert cli.main(["plan", "--out", str(tmp_path / "o"), "--no-plots", "--no-replay"]) == 4
    err = capsys.readouterr().err
    assert "kamambare: error: stage(s) II (l=4) did not converge" in err
    assert (tmp_path / "o" / "results.json").exists()


def test_replay_subcommand_rewrites_the_page(tmp_path, fake_planner):
    out = tmp_path / "out"
    assert cli.main(["plan", "--out", str(out), "--no-plots", "--no-replay"]) == 0
    p = run("replay", str(out), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert (out / "replay.html").stat().st_size > 10_000
    assert {p.name for p in out.iterdir()} == {"results.json", "scenario.toml", "replay.html"}


# ----------------------------------------------------------------------------- real planner


def _unreachable_text() -> str:
    """The ideal cycle (tests/ideal_drive.py: the command line is the subject) with its first swing target moved 4 m away."""
    text, n = re.subn(r"grip_target = \[[^\]]*\]", "grip_target = [3.0, 3.0, 0.0]",
                      ideal_drive_text(), count=1)
    assert n == 1
    return text


def test_unreachable_grip_point(tmp_path):
    """Real planner: a grip target 4 m away is out of every leg's reach → exit 3."""
    text = _unreachable_text()
    assert "[3.0, 3.0, 0.0]" in text
    s = write_scenario(tmp_path, text)
    before = listing(tmp_path)
    p = run("plan", "--scenario", str(s), "--out", "out", cwd=tmp_path)
    assert_clean_error(p, 3, r"(?i)leg \d|l=\d|reach")
    assert listing(tmp_path) == before


def test_limits_too_tight(tmp_path):
    """Real planner: 10 mA cannot hold the platform, whatever t_f → exit 3 naming the bound.

    (t_f may not grow: t_f_max_factor = 1.  A planner that needs more than 5 minutes to
    find out fails this test.  The ideal cycle: the limit check is the subject, not the drive.)"""
    text = re.sub(r"I_max_support_A = [0-9.]+", "I_max_support_A = 0.01", ideal_drive_text())
    text = re.sub(r"I_max_swing_A = [0-9.]+", "I_max_swing_A = 0.01", text)
    text = re.sub(r"t_f_max_factor = [0-9.]+", "t_f_max_factor = 1.0", text)
    s = write_scenario(tmp_path, text)
    before = listing(tmp_path)
    try:
        p = run("plan", "--scenario", str(s), "--out", "out", cwd=tmp_path, timeout=300)
    except subprocess.TimeoutExpired:
        pytest.fail("the planner did not report limits that no motion meets within 300 s")
    assert_clean_error(p, 3, r"(?i)current|I_max|limit")
    assert listing(tmp_path) == before


def test_full_plan_of_the_default_scenario(tmp_path):
    """Real planner: the default cycle (the RS-540 / 70103 drive, stage I's adaptive onset window: the one
    end-to-end command-line test of the packaged default) plans, every stage converged, complete output."""
    p = run("plan", "--out", "out", cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    out = tmp_path / "out"
    doc = read_results(out / "results.json")
    json.dumps(doc, allow_nan=False)
    assert all(s["converged"] for s in doc["stages"])
    assert [s["name"] for s in doc["stages"]] == [
        m for m in re.findall(r'^name = "([^"]+)"', default_scenario_text(), re.M)]
    assert len(list((out / "plots").glob("*.png"))) >= 9
    assert (out / "replay.html").stat().st_size > 10_000
    assert {q.name for q in tmp_path.iterdir()} == {"out"}
    for s in doc["stages"]:
        assert s["name"] in p.stdout


def test_ctrl_c_while_planning_stops_cleanly(tmp_path):
    """SIGINT to the whole process group (as Ctrl-C sends it) while the stages are being planned:
    exit 130, one line, no traceback from the parent or the workers, nothing left behind."""
    import os
    import signal

    p = subprocess.Popen([PY, "-m", "kamambare.cli", "plan", "--out", "out", "--jobs", "2"], cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    seen = []
    for line in p.stderr:  # type: ignore[union-attr]
        seen.append(line)
        if "stages on" in line or "stage 1/" in line:
            break
    os.killpg(p.pid, signal.SIGINT)
    out, err = p.communicate(timeout=120)
    err = "".join(seen) + err
    if p.returncode == 0:  # pragma: no cover - the plan finished before the signal arrived
        pytest.skip("the plan finished before the interrupt")
    assert p.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert "kamambare: interrupted" in err
    assert listing(tmp_path) == set()


# ----------------------------------------------------------------------------- a grid too fine for memory (exit 2)


def test_a_grid_too_large_for_memory_is_refused_with_its_estimate(tmp_path):
    """N = 10⁸: refused before anything is solved, naming optimizer.N and the banded solve's
    estimated size (bytes and GiB), not a MemoryError traceback."""
    s = write_scenario(tmp_path, re.sub(r"(?m)^N = \d+", "N = 100000000", default_scenario_text(), count=1))
    before = listing(tmp_path)
    p = run("plan", "--scenario", str(s), "--out", "out", "--jobs", "1", cwd=tmp_path, timeout=300)
    msg = assert_clean_error(p, 2, r"optimizer\.N")
    assert re.search(r"[\d,]+ B \([\d.]+ GiB\)", msg), msg
    assert listing(tmp_path) == before


def test_a_signal_a_library_wrapped_in_its_own_error_still_ends_as_the_signal(monkeypatch, capsys):
    """PIQP's loader, interrupted by Ctrl-C while it imports, raises "ImportError: initialization
    failed" from the KeyboardInterrupt (seen in CI: the signal during the planner's preload): the
    command still ends with one line and 130 (143 for a wrapped SIGTERM), while the same error with
    no signal behind it is not taken for one."""
    import signal

    def wrapped(signal_exc):  # type: ignore[no-untyped-def]
        def cmd(args):  # type: ignore[no-untyped-def]
            try:
                raise signal_exc
            except KeyboardInterrupt as exc:
                raise ImportError("initialization failed") from exc
        return cmd

    monkeypatch.setattr(cli, "cmd_plan", wrapped(KeyboardInterrupt()))
    assert cli.main(["plan"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["kamambare: interrupted"]
    monkeypatch.setattr(cli, "cmd_plan", wrapped(cli.Terminated(signal.SIGTERM)))
    assert cli.main(["plan"]) == 128 + signal.SIGTERM
    assert "terminated (SIGTERM)" in capsys.readouterr().err

    def plain(args):  # type: ignore[no-untyped-def]
        raise ImportError("initialization failed")

    monkeypatch.setattr(cli, "cmd_plan", plain)
    with pytest.raises(ImportError):
        cli.main(["plan"])
