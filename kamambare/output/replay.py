"""A self-contained Meshcat page that replays the planned cycle in a browser.

:func:`write_replay` draws the robot from its URDF (Pinocchio's MeshcatVisualizer), the
surface as a thin box under the grip points, and every grip point of the cycle (the start
grips and each swing's target) as a small sphere; it records the whole cycle as one
``meshcat.animation.Animation`` and writes ``viewer.static_html()`` -- one HTML file with
the three.js viewer and the scene inlined, that plays offline.

Time: the cycle (Σ t_f, some 100 s) is sped up by ``speedup`` so that it plays in about
``target_duration_s`` seconds, sampled at ``fps`` frames per second of playback; frame k
shows the planned state at cycle time t = k · speedup / fps, interpolated linearly in the
joint angles and the platform position between the planner's samples (the platform's
orientation: spherical linear interpolation of its quaternion).  The last frame is exactly
the end of the last stage.  A small JSON block ``<script type="application/json"
id="kamambare-replay">`` records the stage spans, the speed-up and the frame rate, for tools
and tests.

Creating ``meshcat.Visualizer()`` starts a local server process; it is killed before
:func:`write_replay` returns, whatever happens.
"""

from __future__ import annotations

import contextlib
import functools
import http.server
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..robot.model import URDF_DIR, URDF_PATH
from .results import stage_time_offsets

SURFACE_COLOR = 0x8FA8C0  # pale blue-grey
GRIP_COLOR = 0x2060E0  # blue spheres


def cycle_samples(results: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """All configurations of the cycle and their cycle times: (times (M,), q (M, 23)).

    Stages follow each other; a stage's first sample (its t = 0) is dropped when it repeats
    the previous stage's last time.
    """
    times, qs = [], []
    for t0, s in zip(stage_time_offsets(results), results["stages"]):
        q = np.asarray(s["q"], dtype=float)
        t = t0 + np.linspace(0.0, float(s["t_f"]), q.shape[0])
        if times and np.isclose(t[0], times[-1][-1]):
            t, q = t[1:], q[1:]
        times.append(t)
        qs.append(q)
    return np.concatenate(times), np.vstack(qs)


def interpolate_configuration(times: np.ndarray, qs: np.ndarray, t: float) -> np.ndarray:
    """q at cycle time t: linear in position and joints, slerp in the platform quaternion."""
    k = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2))
    dt = times[k + 1] - times[k]
    s = 0.0 if dt <= 0 else float(np.clip((t - times[k]) / dt, 0.0, 1.0))
    q0, q1 = qs[k], qs[k + 1]
    q = (1 - s) * q0 + s * q1
    quat = pin.Quaternion(q0[3:7]).slerp(s, pin.Quaternion(q1[3:7]))
    q[3:7] = quat.coeffs()
    return q


def grip_points(results: dict[str, Any], tol: float = 5e-3) -> np.ndarray:
    """Grip points of the cycle (world, m) as an (n, 3) array: the start grips and where each
    swing stage leaves its gripper (its last configuration, Pinocchio FK), keeping only the
    points on the surface.

    The surface is the plane with the scenario's normal n through the lowest start grip
    (min n·A_l); a point counts as a grip when n·p is within ``tol`` of it, so the end of a
    lift (a gripper left in the air) gets no sphere.
    """
    from ..robot.model import build_robot_model, leg_index

    scen = results.get("scenario", {})
    n = np.asarray(scen.get("surface_normal", [0.0, 0.0, 1.0]), dtype=float)
    pts = [np.asarray(v, dtype=float) for v in scen.get("start_grips", {}).values()]
    model = build_robot_model(_urdf_of(results))
    data = model.createData()
    for s in results["stages"]:
        if s["kind"] != "swing":
            continue
        pin.framesForwardKinematics(model, data, np.asarray(s["q"][-1], dtype=float))
        for leg in s["legs"]:
            pts.append(data.oMf[leg_index(model, leg).frame_A].translation.copy())
    if not pts:
        return np.zeros((0, 3))
    P = np.array(pts)
    if scen.get("start_grips"):
        level = min(float(n @ np.asarray(v, dtype=float)) for v in scen["start_grips"].values())
        P = P[np.abs(P @ n - level) <= tol]
    return P


def _urdf_of(results: dict[str, Any]) -> Path:
    u = results.get("scenario", {}).get("urdf", "")
    return Path(u) if u else URDF_PATH


def _surface_pose(points: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, tuple[float, float]]:
    """A frame on the surface: origin at the points' centroid, z along the normal; box size."""
    n = normal / np.linalg.norm(normal)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = a - n * (a @ n)
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    c = points.mean(axis=0)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, n, c
    rel = (points - c) @ np.stack([x, y], axis=1)
    size = (float(np.ptp(rel[:, 0]) + 0.6), float(np.ptp(rel[:, 1]) + 0.6))
    return T, size


def write_replay(results: dict[str, Any], path: str | Path, *, fps: float = 20.0,
                 target_duration_s: float = 20.0) -> Path:
    """Write the replay page for ``results`` (a results.json document) to ``path``.

    The page holds ceil(T_cycle / speedup · fps) + 1 frames with speedup = T_cycle /
    target_duration_s (at least 1: a short plan plays in real time).  Atomic: written to a
    temporary file next to ``path`` and renamed.
    """
    import warnings

    with warnings.catch_warnings():  # meshcat's server module imports a deprecated zmq API
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
        import meshcat.geometry as g
        from meshcat.animation import Animation

    path = Path(path)
    times, qs = cycle_samples(results)
    t_cycle = float(times[-1])
    speedup = max(1.0, t_cycle / target_duration_s)
    n_frames = int(np.ceil(t_cycle / speedup * fps)) + 1
    frame_times = np.minimum(np.arange(n_frames) * speedup / fps, t_cycle)
    frame_times[-1] = t_cycle

    urdf = _urdf_of(results)
    model, _, visual = pin.buildModelsFromUrdf(str(urdf), [str(URDF_DIR)],
                                                       pin.JointModelFreeFlyer())
    from pinocchio.visualize import MeshcatVisualizer

    grips = grip_points(results)
    normal = np.asarray(results.get("scenario", {}).get("surface_normal", [0.0, 0.0, 1.0]), dtype=float)

    viz = MeshcatVisualizer(model, None, visual)  # no collision meshes in the page
    viewer = None
    # meshcat's ViewerWindow keeps one zmq Context made when meshcat was imported; a zmq
    # context does not survive fork(), so a worker process forked after that import (the
    # CLI draws the page on one) would hang on it: give this call a context of its own.
    import zmq

    from meshcat.visualizer import ViewerWindow

    ViewerWindow.context = zmq.Context()
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its URL
            viewer = meshcat.Visualizer()
        viz.initViewer(viewer=viewer, loadModel=False)
        with contextlib.redirect_stdout(io.StringIO()):
            viz.loadViewerModel(rootNodeName="kamambare")
        # Meshcat's camera looks at the world origin: shift the whole scene (robot, surface,
        # grips) so that the middle of the platform's path sits there, the robot in view.
        centre = 0.5 * (qs[:, :3].min(axis=0) + qs[:, :3].max(axis=0))
        centre[2] = 0.0
        shift = _translation(-centre)
        viewer["kamambare"].set_transform(shift)
        if len(grips):
            T, (sx, sy) = _surface_pose(grips, normal)
            T_box = T.copy()
            T_box[:3, 3] -= 0.005 * T[:3, 2]  # top face on the surface
            viewer["surface"].set_object(g.Box([sx, sy, 0.01]),
                                         g.MeshLambertMaterial(color=SURFACE_COLOR, opacity=0.9))
            viewer["surface"].set_transform(shift @ T_box)
            for i, p in enumerate(grips):
                viewer[f"grips/{i}"].set_object(g.Sphere(0.015), g.MeshLambertMaterial(color=GRIP_COLOR))
                viewer[f"grips/{i}"].set_transform(_translation(p - centre))
        cam = _camera_position(qs[:, :3] - centre, grips - centre if len(grips) else grips)
        # three.js is y-up: the world (x, y, z) is (x, z, -y) under "/Cameras/default/rotated".
        viewer["/Cameras/default/rotated/<object>"].set_property("position", [cam[0], cam[2], -cam[1]])
        viz.display(qs[0])  # the pose shown before the animation starts
        anim = Animation(default_framerate=fps)
        for k, t in enumerate(frame_times):
            q = interpolate_configuration(times, qs, float(t))
            with anim.at_frame(viewer, k) as frame:
                viz.viewer = frame
                viz.display(q)
        viz.viewer = viewer
        viewer.set_animation(anim, play=True, repetitions=0)  # 0: loop for ever
        html = viewer.static_html()
    finally:
        if viewer is not None:
            _kill_server(viewer)

    meta = {
        "cycle_time_s": t_cycle,
        "speedup": speedup,
        "fps": fps,
        "frames": n_frames,
        "stages": [{"name": s["name"], "t_start_s": t0, "t_end_s": t0 + float(s["t_f"])}
                   for t0, s in zip(stage_time_offsets(results), results["stages"])],
        "grip_points": grips.tolist(),
    }
    block = ('<script type="application/json" id="kamambare-replay">'
             + json.dumps(meta).replace("</", "<\\/") + "</script>\n")
    title = "<title>kamambare replay</title>"
    html = html.replace("<title>MeshCat</title>", title, 1).replace("</body>", block + "</body>", 1)
    _atomic_write(path, html)
    return path


def _camera_position(platform: np.ndarray, grips: np.ndarray) -> np.ndarray:
    """A viewpoint from the front right, above, far enough to see the robot and the grips.

    Meshcat's camera looks at the world origin; the distance is 1.6 × the extent of what
    must be seen, measured from the origin.
    """
    pts = np.vstack([platform, grips]) if len(grips) else platform
    extent = float(np.max(np.linalg.norm(pts, axis=1))) + 0.5
    direction = np.array([0.8, -1.0, 0.75])
    return 1.6 * extent * direction / np.linalg.norm(direction)


def _translation(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _kill_server(viewer: Any) -> None:
    proc = getattr(getattr(viewer, "window", None), "server_proc", None)
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)
    with contextlib.suppress(Exception):
        viewer.window.zmq_socket.close(linger=0)


def _atomic_write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes it 0600; a web page is for reading
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def make_server(directory: str | Path, port: int = 0, host: str = "127.0.0.1") -> http.server.ThreadingHTTPServer:
    """An HTTP server for ``directory`` on ``host:port`` (port 0: any free port); not started."""
    handler = functools.partial(_QuietHandler, directory=str(directory))
    return http.server.ThreadingHTTPServer((host, port), handler)


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002
        pass


def serve_replay(directory: str | Path, port: int = 8000, host: str = "127.0.0.1") -> None:
    """Serve ``directory`` (holding replay.html) on http://host:port/replay.html until Ctrl-C."""
    import sys

    with make_server(directory, port, host) as httpd:
        h, p = httpd.server_address[:2]
        print(f"kamambare: serving http://{h}:{p}/replay.html (Ctrl-C to stop)", file=sys.stderr, flush=True)
        try:
            httpd.serve_forever()
        except KeyboardInterrupt:
            pass
