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

No Meshcat server is started: the scene is recorded by :class:`SceneRecorder`, a stand-in
for meshcat's ``ViewerWindow`` that keeps the commands as meshcat's server would and writes
the same static page, so writing the page opens no socket and starts no process.  Over the
viewer the page draws its own panel (the stage's name and kind, the gripping legs, the cycle
time), a play/pause button and a slider in cycle seconds, and a legend; ``replay.html#t=40``
opens it paused at cycle time 40 s.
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
from ..optimise.time_grid import times_of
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
        t = t0 + times_of(s["t_f"], q.shape[0] - 1, s.get("dts"))  # a graded grid's own times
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
    temporary file next to ``path`` and renamed.  Opens no socket and starts no process.
    """
    import warnings

    with warnings.catch_warnings():  # meshcat's server module imports a deprecated zmq API
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
        import meshcat.geometry as g
        from meshcat.animation import Animation
        from pinocchio.visualize import MeshcatVisualizer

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
    grips = grip_points(results)
    normal = np.asarray(results.get("scenario", {}).get("surface_normal", [0.0, 0.0, 1.0]), dtype=float)

    viz = MeshcatVisualizer(model, None, visual)  # no collision meshes in the page
    scene = SceneRecorder()
    viewer = meshcat.Visualizer(window=scene)  # a window that records: no server, no socket
    viz.initViewer(viewer=viewer, loadModel=False)
    with contextlib.redirect_stdout(io.StringIO()):
        viz.loadViewerModel(rootNodeName="kamambare")
    # Meshcat's camera looks at the world origin: shift the whole scene (robot, surface,
    # grips) so that the middle of the platform's path sits there, the robot in view.
    centre = 0.5 * (qs[:, :3].min(axis=0) + qs[:, :3].max(axis=0))
    centre[2] = 0.0
    shift = _translation(-centre)
    viewer["kamambare"].set_transform(shift)
    # Meshcat's own grid is 20 m wide at the origin's height: seen from the robot's scale it
    # is a band of lines at the horizon.  Hide it; the surface carries its own grid.
    viewer["/Grid"].set_property("visible", False)
    viewer["/Axes"].set_property("visible", False)  # the world axes would sit inside the platform
    if len(grips):
        T, (sx, sy) = _surface_pose(grips, normal)
        T_box = T.copy()
        T_box[:3, 3] -= 0.005 * T[:3, 2]  # top face on the surface
        viewer["surface"].set_object(g.Box([sx, sy, 0.01]),
                                     g.MeshLambertMaterial(color=SURFACE_COLOR, opacity=0.9))
        viewer["surface"].set_transform(shift @ T_box)
        T_grid = T.copy()
        T_grid[:3, 3] += 0.0005 * T[:3, 2]  # just above the top face (no z-fighting)
        viewer["surface_grid"].set_object(_grid_lines(g, sx, sy, GRID_STEP_M))
        viewer["surface_grid"].set_transform(shift @ T_grid)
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
    html = scene.static_html()

    meta = {
        "cycle_time_s": t_cycle,
        "speedup": speedup,
        "fps": fps,
        "frames": n_frames,
        "stages": [{"name": s["name"], "kind": s["kind"], "legs": [int(x) for x in s["legs"]],
                    "grounded": [int(x) for x in s.get("grounded", [])],
                    "t_start_s": t0, "t_end_s": t0 + float(s["t_f"])}
                   for t0, s in zip(stage_time_offsets(results), results["stages"])],
        "grip_points": grips.tolist(),
    }
    block = ('<script type="application/json" id="kamambare-replay">'
             + json.dumps(meta).replace("</", "<\\/") + "</script>\n")
    title = "<title>kamambare replay</title>"
    html = html.replace("<title>MeshCat</title>", title, 1)
    head, body_end, tail = html.rpartition("</body>")  # the page's own (main.min.js holds others)
    html = head + block + _overlay(GRIP_COLOR) + body_end + tail
    _atomic_write(path, html)
    return path


GRID_STEP_M = 0.1  # the surface's grid: 10 cm squares


def _grid_lines(g: Any, sx: float, sy: float, step: float) -> Any:
    """Grid lines on the surface's top face (its own frame: x, y in the face), ``step`` apart."""
    pts = []
    for x in np.arange(-sx / 2, sx / 2 + 1e-9, step):
        pts += [[x, -sy / 2, 0.0], [x, sy / 2, 0.0]]
    for y in np.arange(-sy / 2, sy / 2 + 1e-9, step):
        pts += [[-sx / 2, y, 0.0], [sx / 2, y, 0.0]]
    return g.LineSegments(g.PointsGeometry(np.asarray(pts, dtype=np.float32).T),
                          g.LineBasicMaterial(color=0x5A6E82))


class SceneRecorder:
    """Stands in for meshcat's ``ViewerWindow``: keeps the scene as meshcat's server would
    (its ``SceneTree``, the same caching of objects, properties and animations) and writes
    the server's static page from it, without a server, a socket or a process.

    ``send`` stores each command's msgpack bytes on its node; :meth:`static_html` emits them
    in the server's order (object, properties, transform, animation, depth first), inlined
    as data URIs next to meshcat's own ``main.min.js``: the page is self-contained.
    """

    web_url = ""

    def __init__(self) -> None:
        from meshcat.servers.tree import SceneTree

        self._new_tree = SceneTree
        self.tree = SceneTree()

    def send(self, command: Any) -> None:
        import umsgpack
        from meshcat.servers.tree import find_node

        data = command.lower()
        blob = umsgpack.packb(data)
        kind = data["type"]
        path = [p for p in data.get("path", "").split("/") if p]
        node = find_node(self.tree, path)
        if kind == "set_transform":
            node.transform = blob
        elif kind == "set_object":
            node.object = blob
            node.properties = []
        elif kind == "set_property":
            node.properties.append(blob)
        elif kind == "set_animation":
            node.animation = blob
        elif kind == "delete":
            if path:
                find_node(self.tree, path[:-1]).pop(path[-1], None)
            else:
                self.tree = self._new_tree()
        else:
            raise ValueError(f"meshcat command {kind!r} has no place in a static page")

    def static_html(self) -> str:
        import base64

        import meshcat
        from meshcat.servers.tree import walk

        cmds = []
        for node in walk(self.tree):
            for blob in ([node.object] if node.object is not None else []) + list(node.properties) + \
                    [b for b in (node.transform, node.animation) if b is not None]:
                cmds.append('fetch("data:application/octet-binary;base64,%s")\n'
                            "    .then(res => res.arrayBuffer())\n"
                            "    .then(buffer => viewer.handle_command_bytearray(new Uint8Array(buffer)));\n"
                            % base64.b64encode(blob).decode("ascii"))
        js = (Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js").read_text(encoding="utf-8")
        return _PAGE.replace("{mainminjs}", js).replace("{commands}", "".join(cmds))


# meshcat.servers.zmqserver's static page (get_scene), kept apart so that no server is needed.
_PAGE = """<!DOCTYPE html>
<html>
    <head> <meta charset=utf-8> <title>MeshCat</title> </head>
    <body>
        <div id="meshcat-pane">
        </div>
        <script>
            {mainminjs}
        </script>
        <script>
            var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
            {commands}
        </script>
         <style>
            body {margin: 0; }
            #meshcat-pane {
                width: 100vw;
                height: 100vh;
                overflow: hidden;
            }
        </style>
        <script id="embedded-json"></script>
    </body>
</html>
"""


def _overlay(grip_color: int) -> str:
    """The page's own controls and labels, over meshcat's viewer: the stage's name and kind,
    the gripping legs, the cycle time; play/pause and a time slider in cycle seconds; the
    legend.  ``#t=SECONDS`` in the address opens the page paused at that cycle time."""
    return (_OVERLAY_HTML.replace("GRIP_COLOR", f"#{grip_color:06x}"))


_OVERLAY_HTML = """
<style>
  #kr-info, #kr-legend, #kr-bar { position: fixed; z-index: 10; font: 15px/1.35 system-ui, sans-serif;
    color: #102030; background: rgba(255, 255, 255, 0.88); border-radius: 6px; padding: 8px 12px;
    box-shadow: 0 1px 4px rgba(0, 0, 0, 0.25); }
  #kr-info { left: 10px; top: 10px; max-width: 46vw; }
  #kr-stage { font-size: 18px; font-weight: 600; }
  #kr-legend { left: 10px; bottom: 66px; font-size: 13px; }
  #kr-legend .dot { display: inline-block; width: 12px; height: 12px; border-radius: 50%;
    background: GRIP_COLOR; vertical-align: -1px; margin-right: 6px; }
  #kr-bar { left: 10px; right: 10px; bottom: 10px; display: flex; align-items: center; gap: 12px; }
  #kr-play { font-size: 16px; min-width: 84px; padding: 4px 10px; cursor: pointer; }
  #kr-slider { flex: 1; }
  #kr-time { font-variant-numeric: tabular-nums; min-width: 150px; text-align: right; }
</style>
<div id="kr-info">
  <div id="kr-stage">loading the replay…</div>
  <div id="kr-kind"></div>
  <div id="kr-grip"></div>
</div>
<div id="kr-legend"><span class="dot"></span>grip point: a start grip or a swing's target on the surface
  <br><span style="display:inline-block;width:12px;height:2px;background:#5a6e82;vertical-align:4px;margin-right:6px"></span>surface grid: 10 cm squares</div>
<div id="kr-bar">
  <button id="kr-play" type="button">❚❚ pause</button>
  <input id="kr-slider" type="range" min="0" value="0" step="0.1" list="kr-stage-starts" aria-label="cycle time [s]">
  <datalist id="kr-stage-starts"></datalist>
  <span id="kr-time">t = 0.0 s</span>
</div>
<script>
(function () {
  var meta = JSON.parse(document.getElementById("kamambare-replay").textContent);
  var T = meta.cycle_time_s, speed = meta.speedup;
  var slider = document.getElementById("kr-slider"), button = document.getElementById("kr-play");
  slider.max = T.toFixed(3);
  meta.stages.forEach(function (st) {  // the slider's ticks: where each stage starts
    var o = document.createElement("option"); o.value = st.t_start_s.toFixed(3);
    document.getElementById("kr-stage-starts").appendChild(o);
  });
  var dragging = false, opened = null;
  var m = /[#&]t=([0-9.]+)/.exec(location.hash);
  if (m) { opened = Math.min(T, parseFloat(m[1])); }
  function legs(a) { return a.length ? (a.length > 1 ? "legs " : "leg ") + a.join(", ") : "none"; }
  function stageAt(t) {
    for (var k = 0; k < meta.stages.length; k++) { if (t < meta.stages[k].t_end_s) { return k; } }
    return meta.stages.length - 1;
  }
  function show(t) {
    var k = stageAt(t), s = meta.stages[k];
    document.getElementById("kr-stage").textContent = "Stage " + (k + 1) + "/" + meta.stages.length + ": " + s.name;
    document.getElementById("kr-kind").textContent = s.kind === "swing"
      ? "swing: " + legs(s.legs) + " in the air"
      : "support: the platform moves on its gripping legs";
    document.getElementById("kr-grip").textContent = "gripping: " + legs(s.grounded);
    document.getElementById("kr-time").textContent = "t = " + t.toFixed(1) + " s of " + T.toFixed(1) + " s";
    if (!dragging) { slider.value = t.toFixed(3); }
  }
  function animator() { return (window.viewer && viewer.animator && viewer.animator.actions.length) ? viewer.animator : null; }
  function seek(a, t) { a.seek(t / speed); a.display_progress(t / speed); show(t); }
  function label(a) { button.textContent = a.playing ? "❚❚ pause" : "▶ play"; }
  button.onclick = function () {
    var a = animator(); if (!a) { return; }
    if (a.playing) { a.pause(); } else { a.play(); }
    label(a);
  };
  slider.oninput = function () {
    dragging = true; var a = animator();
    if (a) { seek(a, parseFloat(slider.value)); }
  };
  slider.onchange = function () { dragging = false; };
  show(0);
  (function tick() {
    var a = animator();
    if (a) {
      if (opened !== null) { a.pause(); seek(a, opened); opened = null; }
      if (a.playing) { show(Math.min(T, a.time * speed)); }
      label(a);
    }
    requestAnimationFrame(tick);
  })();
})();
</script>
"""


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

    try:
        httpd_ = make_server(directory, port, host)
    except OSError as exc:
        from ..errors import InputError

        raise InputError(f"cannot serve on {host}:{port}: {exc.strerror or exc} "
                         "(choose another --port)") from None
    with httpd_ as httpd:
        h, p = httpd.server_address[:2]
        print(f"kamambare: serving http://{h}:{p}/replay.html (Ctrl-C to stop)", file=sys.stderr, flush=True)
        try:
            httpd.serve_forever()
        except KeyboardInterrupt as exc:  # Ctrl-C: the usual end of a server
            if type(exc) is not KeyboardInterrupt:  # SIGTERM (the CLI's subclass): reported as such
                raise
