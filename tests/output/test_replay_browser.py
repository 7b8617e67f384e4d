"""The replay page in a real browser: headless Chromium draws the robot, and the page's
embedded animation covers the whole cycle.

The page is written from a genuine small cycle built with the model (tests/conftest.py:
two swings with RNEA torques), served by http.server on 127.0.0.1 in a thread, and
screenshotted by headless Chromium (WebGL through SwiftShader; the flags are in the test below).
Skipped only when no chromium binary is installed.
"""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import tempfile
import threading

import numpy as np
import pinocchio as pin
import pytest

from kamambare.output.replay import make_server, write_replay
from kamambare.output.results import build_results
from kamambare.robot.model import URDF_DIR, URDF_PATH

pytestmark = pytest.mark.browser

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
LEG_ORANGE = np.array([0.95, 0.50, 0.10])  # urdf material "leg_orange"


@pytest.fixture(scope="module")
def page(synthetic_stages, synthetic_scenario, tmp_path_factory):
    results = build_results(synthetic_stages, synthetic_scenario)
    d = tmp_path_factory.mktemp("replay")
    write_replay(results, d / "replay.html")
    return d, results


def _commands(html: str) -> list[dict]:
    import umsgpack  # meshcat's own msgpack dependency

    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def test_embedded_animation_covers_the_whole_cycle(page):
    d, results = page
    html = (d / "replay.html").read_text()
    meta = json.loads(re.search(r'<script type="application/json" id="kamambare-replay">(.*?)</script>',
                                html, re.S).group(1))
    anims = [c for c in _commands(html) if c["type"] == "set_animation"]
    assert len(anims) == 1
    clips = anims[0]["animations"]
    assert clips, "no animated node"
    # The cycle's duration, summed here from the stages' own t_f (not from the page).
    t_cycle = sum(s["t_f"] for s in results["stages"])
    speed = meta["speedup"]
    for c in clips:
        fps = c["clip"]["fps"]
        for tr in c["clip"]["tracks"]:
            times = np.array([k["time"] for k in tr["keys"]], dtype=float) / fps * speed  # cycle time
            assert times[0] == 0.0
            assert times[-1] == pytest.approx(t_cycle, abs=speed / fps)
            assert np.all(np.diff(times) > 0)
            # every stage's span [t0, t1] holds frames at most one frame period apart
            t0 = 0.0
            for s in results["stages"]:
                t1 = t0 + s["t_f"]
                inside = times[(times >= t0 - 1e-9) & (times <= t1 + 1e-9)]
                assert inside[0] - t0 <= speed / fps + 1e-9 and t1 - inside[-1] <= speed / fps + 1e-9
                t0 = t1
    assert [s["name"] for s in meta["stages"]] == [s["name"] for s in results["stages"]]

    # The first and last keyframes are the plan's first and last configurations: compare the
    # swinging grippers' poses with Pinocchio's geometry placements computed here.
    model, _, visual = pin.buildModelsFromUrdf(str(URDF_PATH), [str(URDF_DIR)], pin.JointModelFreeFlyer())
    data, vdata = model.createData(), visual.createData()
    by_path = {c["path"]: c["clip"]["tracks"] for c in clips}
    moved = 0
    for which, q in (("first", results["stages"][0]["q"][0]), ("last", results["stages"][-1]["q"][-1])):
        pin.forwardKinematics(model, data, np.asarray(q))
        pin.updateGeometryPlacements(model, data, visual, vdata)
        for go in visual.geometryObjects:
            tracks = {t["name"]: t for t in by_path[f"/meshcat/kamambare/visuals/{go.name}"]}
            key = tracks[".position"]["keys"][0 if which == "first" else -1]
            np.testing.assert_allclose(key["value"], vdata.oMg[visual.getGeometryId(go.name)].translation,
                                       atol=1e-9, err_msg=f"{which} frame, {go.name}")
    swings = [s for s in results["stages"] if s["kind"] == "swing"]
    for s in swings:
        for leg in s["legs"]:
            keys = {t["name"]: t for t in by_path[f"/meshcat/kamambare/visuals/leg{leg}_gripper_0"]}
            pos = np.array([k["value"] for k in keys[".position"]["keys"]])
            moved += np.ptp(pos, axis=0).max() > 0.01
    assert moved == sum(len(s["legs"]) for s in swings)  # each swinging gripper moves
    # grip points: the 4 start grips and one per swing
    assert len(meta["grip_points"]) == 4 + sum(1 for s in results["stages"] if s["kind"] == "swing")


def _chromium(url: str, *flags: str) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={profile}", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
             "--window-size=800,600", "--virtual-time-budget=8000", *flags, url],
            capture_output=True, text=True, timeout=180)


@pytest.fixture
def served(page):
    d, _ = page
    server = make_server(d, 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    host, port = server.server_address[:2]
    try:
        yield f"http://{host}:{port}/replay.html"
    finally:
        server.shutdown()
        server.server_close()


def _leg_pixels(shot) -> int:
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)[..., :3]
    assert img.shape[:2] == (600, 800)
    orange = np.linalg.norm(img - LEG_ORANGE, axis=-1) < 0.25
    # the background has none of the legs' colour (corners: Meshcat's backdrop)
    for corner in (img[:40, -40:], img[-40:, -40:]):
        assert not (np.linalg.norm(corner - LEG_ORANGE, axis=-1) < 0.25).any()
    assert orange.sum() < 0.2 * orange.size
    return int(orange.sum())


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary (apt-get install chromium)")
def test_chromium_draws_the_robot(served, tmp_path):
    shot = tmp_path / "shot.png"
    p = _chromium(served, f"--screenshot={shot}")
    assert shot.exists(), p.stderr[-2000:]
    n_orange = _leg_pixels(shot)
    assert n_orange > 300, f"only {n_orange} leg-coloured pixels"  # the legs are drawn


def _panel(dom: str) -> dict[str, str]:
    out = {}
    for key in ("kr-stage", "kr-kind", "kr-grip", "kr-time", "kr-play", "kr-legend"):
        end = "div" if key == "kr-legend" else "(?:div|span|button)"
        m = re.search(rf'id="{key}"[^>]*>(.*?)</{end}>', dom, re.S)
        assert m, f"no #{key} in the page"
        out[key] = re.sub(r"<[^>]+>", "", m.group(1)).strip()
    m = re.search(r'id="kr-slider"[^>]*>', dom)
    assert m, "no time slider"
    out["slider"] = m.group(0)
    return out


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary (apt-get install chromium)")
def test_the_page_names_the_stage_at_two_moments(served, page, tmp_path):
    """``replay.html#t=T`` opens paused at cycle time T: at the middle of the first and the
    second stage the panel names that stage, its kind and gripping legs and the cycle time;
    the controls (play, slider in cycle seconds) and the legend are on the page, not in a
    menu.  Screenshots of both moments are kept in the test's directory for a person."""
    _, results = page
    stages = results["stages"]
    t_cycle = sum(s["t_f"] for s in stages)
    moments = [0.5 * stages[0]["t_f"], stages[0]["t_f"] + 0.5 * stages[1]["t_f"]]
    seen = []
    for k, t in enumerate(moments):
        url = f"{served}#t={t:.3f}"
        dom = _chromium(url, "--dump-dom").stdout
        panel = _panel(dom)
        s = stages[k]
        assert panel["kr-stage"] == f"Stage {k + 1}/{len(stages)}: {s['name']}", panel
        assert panel["kr-kind"].startswith(s["kind"]), panel
        gripping = ", ".join(map(str, s["grounded"]))
        assert panel["kr-grip"].endswith(gripping), panel
        assert panel["kr-time"] == f"t = {t:.1f} s of {t_cycle:.1f} s", panel
        assert "play" in panel["kr-play"]  # paused there: the button offers to play
        assert "grip point" in panel["kr-legend"]
        assert f'max="{t_cycle:.3f}"' in panel["slider"]  # the slider runs in cycle seconds
        shot = tmp_path / f"moment{k}.png"
        _chromium(url, f"--screenshot={shot}")
        assert _leg_pixels(shot) > 300
        seen.append(panel["kr-stage"])
    assert seen[0] != seen[1]


def test_writing_the_page_opens_no_socket_and_starts_no_process(synthetic_stages, synthetic_scenario,
                                                                tmp_path, monkeypatch):
    """The page is built without meshcat's server: any socket (Python's or ZeroMQ's) or child
    process asked for while writing it fails the test."""
    import socket

    import zmq

    def refuse(*a, **k):
        raise AssertionError("write_replay asked for a socket or a process")

    monkeypatch.setattr(socket.socket, "__init__", refuse)
    monkeypatch.setattr(zmq.Context, "socket", refuse)
    monkeypatch.setattr(subprocess.Popen, "__init__", refuse)
    results = build_results(synthetic_stages, synthetic_scenario)
    out = write_replay(results, tmp_path / "replay.html")
    html = out.read_text()
    assert "MeshCat.Viewer" in html and 'id="kr-slider"' in html
    assert "http://" not in html.split("<script>")[0]  # nothing fetched from a network: self-contained
    # meshcat's big grid is hidden, the surface has its own
    cmds = _commands(html)
    assert any(c["type"] == "set_property" and c["path"] == "/Grid" and c["property"] == "visible"
               and c["value"] is False for c in cmds)
    assert any(c["type"] == "set_object" and c["path"].endswith("surface_grid") for c in cmds)


def test_interpolation_hits_the_samples_and_keeps_unit_quaternions():
    from kamambare.output.replay import interpolate_configuration

    times = np.array([0.0, 1.0, 3.0])
    qs = np.zeros((3, 23))
    rots = [pin.utils.rpyToMatrix(0.0, 0.0, a) for a in (0.0, 0.4, 1.0)]
    for k, R in enumerate(rots):
        qs[k, 3:7] = pin.Quaternion(R).coeffs()
        qs[k, :3] = [k, 2 * k, 0.0]
        qs[k, 7:] = 0.1 * k
    for k, t in enumerate(times):
        np.testing.assert_allclose(interpolate_configuration(times, qs, t), qs[k], atol=1e-12)
    q = interpolate_configuration(times, qs, 2.0)  # halfway between samples 1 and 2
    np.testing.assert_allclose(q[:3], [1.5, 3.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(q[3:7]), 1.0)
    yaw = pin.rpy.matrixToRpy(pin.Quaternion(q[3:7]).toRotationMatrix())[2]
    assert yaw == pytest.approx(0.7)  # slerp about one axis: halfway in angle
