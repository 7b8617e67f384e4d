"""The replay page in a real browser: headless Chromium draws the robot, and the page's
embedded animation covers the whole cycle.

The page is written from a genuine small cycle built with the model (tests/conftest.py:
two swings with RNEA torques), served by http.server on 127.0.0.1 in a thread, and
screenshotted by headless Chromium (flags: /work/shared/notes/headless-browser.md).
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


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary (apt-get install chromium)")
def test_chromium_draws_the_robot(page, tmp_path):
    d, _ = page
    server = make_server(d, 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    shot = tmp_path / "shot.png"
    try:
        host, port = server.server_address[:2]
        with tempfile.TemporaryDirectory() as profile:
            p = subprocess.run(
                [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 f"--user-data-dir={profile}", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
                 "--window-size=800,600", "--virtual-time-budget=8000", f"--screenshot={shot}",
                 f"http://{host}:{port}/replay.html"],
                capture_output=True, text=True, timeout=180)
    finally:
        server.shutdown()
        server.server_close()
    assert shot.exists(), p.stderr[-2000:]
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)[..., :3]
    assert img.shape[:2] == (600, 800)
    orange = np.linalg.norm(img - LEG_ORANGE, axis=-1) < 0.25
    n_orange = int(orange.sum())
    # the legs are drawn: a few hundred pixels of the legs' colour ...
    assert n_orange > 300, f"only {n_orange} leg-coloured pixels"
    # ... against the background, which has none of it (corners: Meshcat's backdrop)
    for corner in (img[:40, :40], img[-40:, :40], img[-40:, -40:]):
        assert not (np.linalg.norm(corner - LEG_ORANGE, axis=-1) < 0.25).any()
    assert n_orange < 0.2 * orange.size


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
