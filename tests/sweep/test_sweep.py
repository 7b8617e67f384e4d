"""Sweeps end to end on Dask: a LocalCluster, a real `dask scheduler` with two `dask worker`
processes on 127.0.0.1 (one of them killed mid-sweep), the rows against single `kamambare plan`
runs, infeasible designs as rows, Ctrl-C and --resume."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from sweep_fixtures import small_base_text, write_sweep

from kamambare.output.results import read_results
from kamambare.sweep.command import run_sweep, scenario_path
from kamambare.sweep.point import FIGURES, PointTask, plan_point, summarise
from kamambare.sweep.spec import expand, load_sweep
from kamambare.sweep.table import read_table

PY = sys.executable
BIN = Path(sys.executable).parent
UNREACHABLE = "[3.0, 3.0, 0.0]"  # 4 m from the platform: no leg reaches it


def _grip_target() -> str:
    import tomllib

    return json.dumps(tomllib.loads(small_base_text())["stages"][1]["grip_target"])


def _children(me: psutil.Process) -> list[psutil.Process]:
    # multiprocessing's resource tracker is this process's own for its lifetime (started with the
    # first spawned child, it exits with us): not something the sweep left running
    return [c for c in me.children(recursive=True) if "multiprocessing.resource_tracker" not in " ".join(c.cmdline())]


def _nothing_left_behind() -> None:
    me = psutil.Process()
    deadline = time.monotonic() + 20
    while _children(me) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _children(me) == [], [c.cmdline() for c in _children(me)]
    listening = [c for c in me.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
    assert listening == []


def _same(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is b
    return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12)


def test_local_cluster_rows_equal_single_plans_and_infeasible_designs_are_rows(tmp_path):
    f = write_sweep(tmp_path, f"""
[axes]
"robot.gear_ratio" = [269.0, 719.0]
"stages[1].grip_target" = [{_grip_target()}, {UNREACHABLE}]
""")
    out = tmp_path / "out"
    res = run_sweep(load_sweep(f), out, sweep_file=f, workers=2, keep_plans=True, tty=False)
    _nothing_left_behind()  # the LocalCluster's processes and sockets are gone
    rows = read_table(out / "sweep.parquet")
    assert [r["point"] for r in rows] == [0, 1, 2, 3] and res["planned"] == 4
    assert [r["status"] for r in rows] == ["ok", "infeasible", "ok", "infeasible"]
    assert sorted(p.name for p in (out / "plots").iterdir()) == [
        "axis-robot.gear_ratio.png", "axis-stages_1_.grip_target.png", "pareto.png"]
    csv = (out / "sweep.csv").read_text().splitlines()
    assert len(csv) == 5 and csv[0].startswith('"point","point_id","robot.gear_ratio","stages[1].grip_target"')
    for r in rows:
        # each row is what `kamambare plan` gives for that point's scenario, written in DIR
        scen = scenario_path(out, r["point"])
        plan = tmp_path / f"plan{r['point']}"
        p = subprocess.run([PY, "-m", "kamambare.cli", "plan", "--scenario", str(scen), "--out", str(plan),
                            "--no-plots", "--no-replay"], capture_output=True, text=True, timeout=300)
        if r["status"] == "infeasible":
            assert p.returncode == 3, p.stderr
            assert f"kamambare: error: {r['message']}" in p.stderr
            assert "unreachable" in r["message"] or "reach" in r["message"], r["message"]
            assert r["electrical_energy_J"] is None
            continue
        assert p.returncode == 0, p.stderr
        single = read_results(plan / "results.json")
        expect = summarise(single)
        for name, _ in FIGURES:
            assert _same(r[name], expect[name]) if not isinstance(expect[name], str) else r[name] == expect[name], name
        assert _same(r["electrical_energy_J"], single["totals"]["electrical_energy_J"])
        assert _same(r["joule_energy_J"], single["totals"]["joule_energy_J"])
        assert _same(r["charge_Ah"], single["totals"]["charge_Ah"])
        # --keep-plans: the point's results.json, the same plan
        kept = json.loads((out / "plans" / f"{r['point']:05d}.json").read_text())
        assert kept["totals"]["electrical_energy_J"] == single["totals"]["electrical_energy_J"]
    # the lower gear ratio costs more (the motors hold the platform with more current)
    assert rows[0]["electrical_energy_J"] > rows[2]["electrical_energy_J"]


# --------------------------------------------------------------------------- a real cluster


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def dask_cluster(tmp_path):
    """`dask scheduler` and two `dask worker` (no nanny: a killed worker stays dead) on 127.0.0.1."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    # (every process's dask workspace in the test's own directory, not /tmp/dask-scratch-space: the killed
    # worker's lock files would stay there)
    env = dict(os.environ, DASK_TEMPORARY_DIRECTORY=str(tmp_path))
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)]
    try:
        for k in range(2):
            procs.append(subprocess.Popen(
                [str(BIN / "dask"), "worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny",
                 "--no-dashboard", "--name", f"w{k}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env))
        from distributed import Client

        deadline = time.monotonic() + 120
        while True:
            try:
                with Client(address, timeout="5s") as c:
                    c.wait_for_workers(2, timeout=60)
                break
            except (OSError, TimeoutError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        yield address, procs
    finally:
        for p in procs[::-1]:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_a_dask_cluster_and_a_worker_killed_mid_sweep(tmp_path, dask_cluster, monkeypatch):
    address, procs = dask_cluster
    f = write_sweep(tmp_path, """
[axes]
"robot.gear_ratio" = [269.0, 719.0]
"stages[1].t_f" = [40.0, 50.0, 60.0, 70.0]
""")
    spec = load_sweep(f)
    # through DASK_SCHEDULER_ADDRESS, as a lab's job script would set it
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", address)
    out = tmp_path / "out"
    run_sweep(spec, out, sweep_file=f, batch=1, plots=False, tty=False)
    rows = read_table(out / "sweep.parquet")
    assert len(rows) == 8 and all(r["status"] == "ok" for r in rows)
    pids = {p.pid for p in procs[1:]}
    used = {int(r["worker"].rpartition(":")[2]) for r in rows}
    assert used <= pids, (used, pids)

    # the same points again, one worker killed (SIGKILL) when the first point comes back
    from distributed import Client

    from kamambare.sweep.engine import run_points

    points = [p for p, _ in expand(spec)]
    tasks = [PointTask(p.index, p.point_id, p.scenario_text, f"point {p.index}") for p in points]
    got: list[dict] = []
    killed: list[int] = []

    def on_row(row, _text):
        got.append(row)
        if not killed:
            victim = int(row["worker"].rpartition(":")[2])
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    with Client(address) as client:
        run_points(client, tasks, on_row, batch=1)
    assert killed and sorted(r["point"] for r in got) == list(range(8))
    assert all(r["status"] == "ok" for r in got)
    after = [r for r in got[1:] if int(r["worker"].rpartition(":")[2]) != killed[0]]
    assert after, "the other worker planned the rest"
    first = {r["point"]: r for r in rows}
    for r in got:  # the same numbers, whichever worker planned them
        assert r["electrical_energy_J"] == first[r["point"]]["electrical_energy_J"]


# --------------------------------------------------------------------------- Ctrl-C, --resume


def _pgid(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except ProcessLookupError:
        return None


def _journal_lines(out: Path) -> int:
    j = out / "rows.jsonl"
    return len(j.read_text().splitlines()) if j.exists() else 0


def test_ctrl_c_leaves_a_consistent_table_and_resume_plans_the_rest(tmp_path):
    f = write_sweep(tmp_path, """
[axes]
"robot.gear_ratio" = [269.0, 719.0]
"stages[1].t_f" = [40.0, 50.0, 60.0, 70.0]
""")
    out = tmp_path / "out"
    cmd = [PY, "-m", "kamambare.cli", "sweep", str(f), "--out", str(out), "--workers", "1", "--batch", "1"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 240
    while _journal_lines(out) < 3 and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    os.killpg(p.pid, signal.SIGINT)  # as Ctrl-C: to the whole process group
    _, err = p.communicate(timeout=120)
    if p.returncode == 0:  # pragma: no cover - the sweep finished before the signal
        pytest.skip("the sweep finished before the interrupt")
    assert p.returncode == 130, err
    assert "Traceback" not in err and "kamambare: interrupted" in err, err
    # nothing of the sweep's process group is left (the workers may take a moment to exit)
    deadline = time.monotonic() + 20
    while (left := [q for q in psutil.process_iter(["pid"]) if _pgid(q.pid) == p.pid]) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert left == [], [q.cmdline() for q in left]
    rows = read_table(out / "sweep.parquet")
    n = len(rows)
    assert 3 <= n < 8 and n == _journal_lines(out)
    assert all(r["status"] == "ok" and r["electrical_energy_J"] > 0 for r in rows)
    assert len(list((out / "scenarios").iterdir())) == 8  # every point's scenario, for --resume

    # an existing DIR without --resume, or with another sweep file, is refused
    q = subprocess.run(cmd[:-4], capture_output=True, text=True, timeout=120)
    assert q.returncode == 2 and "exists (use --resume" in q.stderr, q.stderr
    g = tmp_path / "other.toml"
    g.write_text(f.read_text().replace("269.0", "270.0"))
    q = subprocess.run([PY, "-m", "kamambare.cli", "sweep", str(g), "--out", str(out), "--resume"],
                       capture_output=True, text=True, timeout=120)
    assert q.returncode == 2 and "different sweep file" in q.stderr, q.stderr

    # --resume plans only the missing points; the rows that were there stay as they were
    res = run_sweep(load_sweep(f), out, sweep_file=f, resume=True, workers=1, plots=False, tty=False)
    assert res["planned"] == 8 - n
    after = read_table(out / "sweep.parquet")
    assert [r["point"] for r in after] == list(range(8))
    assert all(r["status"] == "ok" for r in after)
    old = {r["point_id"]: r for r in rows}
    for r in after:
        if r["point_id"] in old:
            assert r == old[r["point_id"]]
    _nothing_left_behind()


def test_a_point_the_planner_refuses_is_a_row_not_a_crash():
    text = small_base_text().replace("N = 20", "N = 20", 1)
    import tomllib

    import tomli_w

    doc = tomllib.loads(text)
    doc["stages"][1]["grip_target"] = json.loads(UNREACHABLE)
    row, plan = plan_point(PointTask(7, "x", tomli_w.dumps(doc), "p.toml", keep_plan=True))
    assert row["status"] == "infeasible" and "II (l=2)" in row["message"] and plan is None
    row, _ = plan_point(PointTask(8, "y", "schema = 'nope'", "p.toml"))
    assert row["status"] == "error" and "schema" in row["message"]


def test_a_point_past_its_time_limit_is_stopped_and_a_row():
    text = small_base_text()
    full, _ = plan_point(PointTask(0, "a", text, "p.toml", timeout_s=600.0))
    assert full["status"] == "ok"
    plain, _ = plan_point(PointTask(0, "a", text, "p.toml"))
    assert plain["electrical_energy_J"] == full["electrical_energy_J"]  # a limit not reached changes nothing
    row, _ = plan_point(PointTask(1, "b", text, "p.toml", timeout_s=1e-3))
    assert row["status"] == "not-converged" and row["message"].startswith("stopped after ")
    assert row["planning_s"] < full["planning_s"]
    from kamambare import progress

    assert progress._listener is None  # the hook is left as it was


def test_the_local_cluster_leaves_no_scratch_directory(tmp_path, monkeypatch):
    """Dask's workers keep their spill and lock files under the temporary directory: the LocalCluster's
    are in a directory of its own, removed with it (/tmp/dask-scratch-space and its lock files were left
    after every sweep, and each worker's dirlock after Ctrl-C)."""
    import tempfile

    from kamambare.sweep.engine import dask_client

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))
    monkeypatch.setattr(tempfile, "tempdir", None)  # (gettempdir() reads TMPDIR again)
    with dask_client(None, workers=1) as client:
        assert client.submit(sum, [1, 2]).result() == 3
        assert list(scratch.iterdir()) != []  # (the test sees where the workers' files go)
    assert list(scratch.iterdir()) == []
    _nothing_left_behind()
