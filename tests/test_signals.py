"""Whatever ends a command leaves nothing behind: SIGINT (Ctrl-C, to the process group) and
SIGTERM (``timeout``, to the command alone) at several moments -- while the stages are
planned, while the figures and the replay page are drawn, while ``kamambare replay`` writes
its page -- end it with 130 / 143, one line, no traceback, no process of its session left
(its forked workers, any server), no temporary file or directory, and an existing --out as
it was.  While the replay page is written the command's processes hold no listening socket.

Processes and sockets are read from /proc (Linux): the command runs in a session of its own,
so every process it started carries that session id, and a listening socket is one of
/proc/net/tcp{,6} in state LISTEN whose inode is among the fds of those processes.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kamambare import cli
from kamambare.gait import scenario as _scenario  # noqa: F401  (loaded before the stand-in planner replaces kamambare.gait)

PY = sys.executable
pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")


def session_pids(sid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[3]) == sid and fields[0] != "Z":  # (session is field 6; zombies are gone)
            out.append(int(d.name))
    return out


def listening_inodes() -> set[str]:
    inodes = set()
    for name in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            f = ln.split()
            if f[3] == "0A":  # TCP_LISTEN
                inodes.add(f[9])
    return inodes


def socket_inodes(pids: list[int]) -> set[str]:
    out = set()
    for pid in pids:
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                try:
                    link = os.readlink(f"/proc/{pid}/fd/{fd}")
                except OSError:
                    continue
                if link.startswith("socket:["):
                    out.add(link[8:-1])
        except OSError:
            continue
    return out


def start(args: list[str], cwd: Path) -> subprocess.Popen:
    env = dict(os.environ, KAMAMBARE_PROGRESS_S="0")
    return subprocess.Popen([PY, "-m", "kamambare.cli", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, env=env)


def wait_for(p: subprocess.Popen, marker: str, seen: list[str]) -> bool:
    for line in p.stderr:  # type: ignore[union-attr]
        seen.append(line)
        if marker in line:
            return True
    return False


def wait_for_handler(p: subprocess.Popen, sig: int, timeout_s: float = 60.0) -> None:
    """Until the command catches ``sig`` (its bit in /proc/PID/status's SigCgt): a signal sent before
    is met by the default action (the process killed, status −sig) — the interpreter's start-up, not
    the command's handling, under a loaded machine's slower start."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s and p.poll() is None:
        try:
            with open(f"/proc/{p.pid}/status") as f:
                mask = next(int(line.split()[1], 16) for line in f if line.startswith("SigCgt:"))
        except (OSError, StopIteration):
            return  # (no /proc: the delays alone)
        if mask >> (sig - 1) & 1:
            return
        time.sleep(0.005)


def send(p: subprocess.Popen, sig: int) -> None:
    if sig == signal.SIGINT:
        os.killpg(p.pid, sig)  # Ctrl-C: the whole foreground group
    else:
        os.kill(p.pid, sig)  # timeout(1), kill(1): the command alone


def assert_ended_cleanly(p: subprocess.Popen, sig: int, seen: list[str]) -> str:
    _, err = p.communicate(timeout=120)
    err = "".join(seen) + err
    if p.returncode == 0:  # pragma: no cover - it finished before the signal arrived
        pytest.skip("the command finished before the signal")
    assert p.returncode == 128 + sig, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert ("kamambare: interrupted" if sig == signal.SIGINT else "kamambare: terminated (SIGTERM)") in err
    deadline = time.monotonic() + 10
    while session_pids(p.pid) and time.monotonic() < deadline:  # workers exit as the pool ends
        time.sleep(0.1)
    assert session_pids(p.pid) == [], "processes of the command outlived it"
    return err


def listing(d: Path) -> set[str]:
    return {str(q.relative_to(d)) for q in d.rglob("*")}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_while_planning_leaves_the_old_out_untouched(tmp_path, sig):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.json").write_text("{}")  # (an earlier plan's output: what --force may replace)
    (out / "old.txt").write_text("old")
    p = start(["plan", "--out", "out", "--force", "--jobs", "2"], tmp_path)
    seen: list[str] = []
    assert wait_for(p, "stages on 2 processes", seen), "".join(seen)
    time.sleep(0.5)
    send(p, sig)
    assert_ended_cleanly(p, sig, seen)
    assert listing(tmp_path) == {"out", "out/old.txt", "out/results.json"}  # no .out.tmp-*, the old output as it was


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_while_drawing_figures_and_the_page(tmp_path, sig):
    """After results.json: the figures and the replay page are drawn on worker processes;
    at that moment no process of the command listens on a socket.  (The ideal drive, in a
    scenario file outside the listing: the plan before the drawing is not the subject.)"""
    from ideal_drive import write_ideal_drive_scenario

    scen = write_ideal_drive_scenario(tmp_path.parent)
    p = start(["plan", "--scenario", str(scen), "--out", "out", "--jobs", "2"], tmp_path)
    seen: list[str] = []
    assert wait_for(p, "wrote results.json", seen), "".join(seen)
    listening_seen, most = set(), 1
    t0 = time.monotonic()
    t_workers = None
    # sample while it draws: until the workers have been seen for 0.2 s (at most 2 s), then the signal —
    # not a fixed 2 s: a fast machine draws everything in less, and the test then skipped
    while time.monotonic() - t0 < 2.0 and p.poll() is None and (
            t_workers is None or time.monotonic() - t_workers < 0.2):
        pids = session_pids(p.pid)
        most = max(most, len(pids))
        if most >= 2 and t_workers is None:
            t_workers = time.monotonic()
        listening_seen |= socket_inodes(pids) & listening_inodes()
        time.sleep(0.05)
    assert most >= 2, "the drawing runs on worker processes"
    assert not listening_seen, "a process of the command listened on a socket"
    send(p, sig)
    assert_ended_cleanly(p, sig, seen)
    assert listing(tmp_path) == set()


@pytest.fixture
def planned(tmp_path, synthetic_stages, monkeypatch):
    """An output directory from the CLI with a stand-in planner (see tests/test_cli.py)."""
    import types

    mod = types.ModuleType("kamambare.gait")
    mod.plan_cycle = lambda scenario, progress=None, jobs=None, timing=None, on_result=None: synthetic_stages
    monkeypatch.setitem(sys.modules, "kamambare.gait", mod)
    out = tmp_path / "out"
    assert cli.main(["plan", "--out", str(out), "--no-plots", "--no-replay"]) == 0
    return out


@pytest.mark.parametrize("sig, delays_s", [(signal.SIGINT, (0.5, 0.3, 0.2, 0.12)),
                                           (signal.SIGTERM, (0.3, 0.2, 0.12, 0.08))])
def test_signal_while_replay_writes_its_page(planned, sig, delays_s):
    """``kamambare replay DIR`` killed while it builds the page: no server left (there is
    none: the page is built without meshcat's), no socket, no half-written page.  Each delay on a
    fresh copy until the signal lands before the page is done (a fixed 0.5 s let a fast machine finish
    first, and the test skipped)."""
    import shutil

    for k, after_s in enumerate(delays_s):
        d = shutil.copytree(planned, planned.parent / f"try{k}")
        before = listing(d)
        p = start(["replay", str(d)], planned.parent)
        wait_for_handler(p, sig)  # (the delay counts from there)
        listening_seen = set()
        t0 = time.monotonic()
        while time.monotonic() - t0 < after_s and p.poll() is None:  # sample while it works
            listening_seen |= socket_inodes(session_pids(p.pid)) & listening_inodes()
            time.sleep(0.02)
        if p.poll() == 0:  # finished first: a shorter delay
            p.communicate(timeout=120)
            continue
        send(p, sig)
        if p.wait(timeout=120) == 0:  # the signal came as it ended, the page complete: a shorter delay
            p.communicate(timeout=120)
            continue
        assert_ended_cleanly(p, sig, [])
        assert not listening_seen, "replay opened a listening socket"
        assert listing(d) == before  # no replay.html, no .replay.html.* temporary
        return
    pytest.skip(f"the replay finished within {delays_s[-1]} s every time")


def test_serve_binds_loopback_only_and_dies_with_the_command(planned):
    p = start(["replay", str(planned), "--serve", "--port", "0"], planned.parent)
    seen: list[str] = []
    assert wait_for(p, "serving http://127.0.0.1:", seen), "".join(seen)
    pids = session_pids(p.pid)
    mine = socket_inodes(pids) & listening_inodes()
    assert len(mine) == 1
    addrs = []
    for name in ("tcp", "tcp6"):
        for ln in Path(f"/proc/net/{name}").read_text().splitlines()[1:]:
            f = ln.split()
            if f[9] in mine:
                addrs.append(f[1].split(":")[0])
    assert addrs == ["0100007F"], addrs  # 127.0.0.1, not 0.0.0.0
    send(p, signal.SIGTERM)
    assert_ended_cleanly(p, signal.SIGTERM, seen)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 128 + 15)])
def test_a_signal_a_library_swallowed_still_ends_the_command_by_the_signal(tmp_path, monkeypatch, capsys, sig, code):
    """A library that catches the exception a signal raises and fails otherwise later (trimesh, which
    ``pinocchio.visualize`` imports: a Ctrl-C in its import became a TypeError — seen as a traceback and
    exit 1 from ``kamambare replay``): the command still ends as after the signal, one line and its
    status (seen failing without ``cli._SIGNALLED``: the TypeError's traceback)."""
    def swallowing(args):  # type: ignore[no-untyped-def]
        try:
            os.kill(os.getpid(), sig)
            time.sleep(1.0)  # (the handler runs here)
        except BaseException:  # noqa: BLE001 - the library's own catch-all, as trimesh's
            pass
        raise TypeError("unsupported operand type(s) for |: 'ExceptionWrapper' and 'NoneType'")

    monkeypatch.setattr(cli, "cmd_replay", swallowing)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # (main installs its handler over it)
    assert cli.main(["replay", str(tmp_path)]) == code
    err = capsys.readouterr().err
    assert ("kamambare: interrupted" if sig == signal.SIGINT else "kamambare: terminated (SIGTERM)") in err
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # (and puts Python's back)
