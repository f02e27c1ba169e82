"""MeshCat animation of a trial's solved motion: ``limbmodel view`` and ``limbmodel view --html``.

The bones are example-robot-data's human arm meshes laid on the subject's segments
(:func:`body_meshes`, :mod:`limbmodel.viz.meshes`), or, when those are not installed, the
primitive cylinders of the limb's URDF; the joints are the URDF's spheres. Pinocchio places them
at every shown frame of the displacement analysis. The scene also shows the torso medial to J_A,
a floor grid under the lowest point, the wrist path r1 on the robot plane and, optionally, the
multi-actuator joint forces as arrows at J_A, J_B, J_C and J_Dr (:data:`FORCE_SCALE_M_PER_N`)
with a :data:`SCALE_BAR_N` arrow for scale. A frame that did not solve holds the last solved pose
and is reported on stderr. Long trials are decimated to at most :data:`DEFAULT_MAX_FRAMES` frames.

MeshCat is an optional extra (``pip install "limbmodel[viz]"``), imported only when a viewer
is made. The HTML export needs no server: :class:`SceneRecorder` keeps the scene in memory
and packs it, with MeshCat's viewer script, into one self-contained file. The live viewer
runs a MeshCat server process bound to 127.0.0.1 only (ZMQ and web), see :class:`MeshcatServer`.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import html as html_lib
import io
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pinocchio as pin

from limbmodel.errors import InvalidParameterError, LimbModelError, OutputError, ResultsExistError
from limbmodel.io.atomic import atomic_write_text
from limbmodel.io.demo import demo_trial_path
from limbmodel.io.trial import Trial, read_trial
from limbmodel.model.limb import LimbModel, load
from limbmodel.model.params import PAPER, LimbParameters
from limbmodel.physics.kinematics import Motion, solve_displacement
from limbmodel.physics.results import MultiActuatorResult
from limbmodel.physics.sharing import multi_actuator
from limbmodel.status import Status
from limbmodel.viz.meshes import (
    HUMAN_TO_FRAME0,
    MESH_FILES,
    MESH_PACKAGE,
    TriangleMesh,
    along,
    human_mesh_dir,
    placed,
    read_stl,
)

MESHCAT_MISSING = "MeshCat is not installed: pip install 'limbmodel[viz]'"

ROOT = "limbmodel"
"""Top node of everything limbmodel draws in the MeshCat scene."""

FORCE_SCALE_M_PER_N = 2e-3
"""Length of a joint-force arrow: 2 mm per N."""

FORCE_POINTS: dict[str, tuple[str, int]] = {
    "12": ("humerus", 0xE377C2),  # J_A: ground on humerus
    "32": ("radius", 0x2CA02C),  # J_B: radius on humerus
    "42": ("ulna", 0x1F77B4),  # J_C: ulna on humerus
    "43": ("loop2_radius", 0x9467BD),  # J_Dr: ulna on radius
}
"""Joint -> (model frame whose origin is the point the force acts at, arrow colour 0xRRGGBB)."""

SCALE_BAR_N = 50.0
"""The grey scale arrow drawn with the force arrows: 50 N (100 mm)."""

DEFAULT_MAX_FRAMES = 2000
"""Longer trials are decimated to at most this many animation frames (about 5.5 MB of HTML with forces)."""

BONE_COLOR = 0xEDE3CC  # the URDF's "bone" material
MESHES_MISSING = (
    f"view: {MESH_PACKAGE}'s human meshes were not found (pip install {MESH_PACKAGE}); drawing primitive bones"
)

_ARROW_RADIUS_M = 0.004
_PATH_COLOR, _PLANE_COLOR, _JOINT_COLOR = 0xFF7F0E, 0x4C72B0, 0xBF4040
_TORSO_COLOR, _HAND_COLOR, _SCALE_BAR_COLOR = 0x8A9BB0, 0xD9B8A0, 0x606060
_JOINT_RADIUS_M = 0.0234  # the largest joint sphere of the URDF
_FLOOR_GAP_M = 0.01
_FLOOR_HALF_M, _FLOOR_STEP_M = 0.8, 0.1
_HAND_PER_FOREARM = 0.68  # hand length / forearm length in human_description (0.195 m / 0.287 m)
# human_description's placement of its torso mesh (its frame: X anterior, Y up, Z right), m:
_HUMAN_HUMERUS_M = 0.276  # shoulder to elbow
_HUMAN_RIGHT_SHOULDER_M = np.array([0.008, 0.101, 0.21])  # from the thorax frame
_HUMAN_TORSO_OFFSET_M = np.array([0.0, -0.3596, 0.0])  # the torso visual's origin in the thorax frame
_HUMAN_TORSO_SCALE = np.array([0.005783, 0.009093, 0.005783])  # m per mesh unit
_HIDDEN_SCALE = [1e-9, 1e-9, 1e-9]  # an arrow with no valid force on a frame shrinks to nothing
_SERVER_START_TIMEOUT_S = 30.0

# Runs meshcat's own server with its web (HTTP/websocket) side bound to 127.0.0.1 (meshcat binds
# ZMQ to 127.0.0.1 but the web server to every interface), and ends it when its stdin closes, i.e.
# when limbmodel exits in any way, even killed.
_SERVER_LAUNCHER = """\
import functools, os, sys, threading
import tornado.web
from meshcat.servers import zmqserver
threading.Thread(target=lambda: (sys.stdin.buffer.read(), os._exit(0)), daemon=True).start()
tornado.web.Application.listen = functools.partialmethod(tornado.web.Application.listen, address="127.0.0.1")
zmqserver.main()
"""


class ViewerError(LimbModelError):
    """The viewer cannot be made: MeshCat missing, server failure, or nothing to show."""


def import_meshcat() -> ModuleType:
    """The meshcat package (with its animation and geometry modules), or a ViewerError saying how to install it."""
    try:
        import meshcat
        import meshcat.animation
        import meshcat.geometry
    except ImportError:
        raise ViewerError(MESHCAT_MISSING) from None
    return meshcat


class SceneRecorder:
    """In-memory stand-in for meshcat's ``ViewerWindow``: records the scene; no server, no browser.

    Use it as ``meshcat.Visualizer(window=SceneRecorder())``. Like MeshCat's server, it keeps
    per scene node the last object, transform and animation and the properties set since the
    object, and :meth:`get_scene` packs them into the same self-contained HTML as
    ``meshcat.Visualizer().static_html()``.
    """

    def __init__(self):
        from meshcat.servers.tree import SceneTree

        self.tree = SceneTree()

    def send(self, command: Any) -> None:
        """Record one meshcat command (set_object, set_transform, set_property, set_animation)."""
        import umsgpack
        from meshcat.servers.tree import find_node

        data = command.lower()
        node = find_node(self.tree, [p for p in data["path"].split("/") if p])
        packed = umsgpack.packb(data)
        kind = data["type"]
        if kind == "set_object":
            node.object, node.properties = packed, []
        elif kind == "set_transform":
            node.transform = packed
        elif kind == "set_property":
            node.properties.append(packed)
        elif kind == "set_animation":
            node.animation = packed
        else:
            raise ViewerError(f"the HTML export cannot record a MeshCat '{kind}' command")

    def get_scene(self, overlay: str = "") -> str:
        """The recorded scene as one HTML page: MeshCat's viewer script plus every command, base64-inlined,
        and ``overlay`` (HTML, e.g. :func:`overlay_html`) over the view."""
        from meshcat.servers.tree import walk

        commands = []
        for node in walk(self.tree):
            blobs = [node.object, *node.properties, node.transform, node.animation]
            commands += [_command_js(b) for b in blobs if b is not None]
        script = (Path(import_meshcat().__file__).parent / "viewer" / "dist" / "main.min.js").read_text("utf-8")
        return _HTML_PAGE.format(script=script, commands="".join(commands), overlay=overlay)


def _command_js(blob: bytes) -> str:
    """JavaScript that feeds one msgpack-packed command to the viewer, as MeshCat's server does."""
    return (
        f'\nfetch("data:application/octet-binary;base64,{base64.b64encode(blob).decode("ascii")}")\n'
        "    .then(res => res.arrayBuffer())\n"
        "    .then(buffer => viewer.handle_command_bytearray(new Uint8Array(buffer)));\n"
    )


_HTML_PAGE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>limbmodel: F_R-SUCr-S upper limb (MeshCat)</title></head>
<body>
<div id="meshcat-pane"></div>
<script>
{script}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
{commands}
</script>
{overlay}
<style>
body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
</style>
</body>
</html>
"""


FORCE_LABELS = {
    "12": "F12 at J_A (ground on humerus)",
    "32": "F32 at J_B (radius on humerus)",
    "42": "F42 at J_C (ulna on humerus)",
    "43": "F43 at J_Dr (ulna on radius)",
}


def legend_entries(info: SceneInfo) -> list[tuple[int, str]]:
    """(colour 0xRRGGBB, label) of everything the scene draws, in legend order."""
    bones = f"bones ({MESH_PACKAGE} human meshes)" if info.meshes else "bones (primitive cylinders)"
    entries = [
        (BONE_COLOR, bones),
        (_JOINT_COLOR, "joint centres J_A, J_B, J_C, J_E, J_D"),
        (_PATH_COLOR, "wrist path r1"),
        (_PLANE_COLOR, "robot plane z = r1z"),
        (_TORSO_COLOR, "torso (context only)"),
    ]
    if info.forces:
        entries += [(color, FORCE_LABELS[joint]) for joint, (_, color) in FORCE_POINTS.items()]
        per_mm = 1e-3 / FORCE_SCALE_M_PER_N
        entries.append((_SCALE_BAR_COLOR, f"scale arrow: {SCALE_BAR_N:g} N (arrows {per_mm:g} N per mm)"))
    return entries + list(info.muscles)


def overlay_html(info: SceneInfo) -> str:
    """The HTML export's overlay: the trial time of the frame on show (from MeshCat's animation clock)
    and the colour legend. Plain HTML and a few lines of script; nothing is fetched."""
    rows = "".join(
        f'<div><span style="background:#{color:06x}"></span>{html_lib.escape(label)}</div>'
        for color, label in legend_entries(info)
    )
    times = ",".join(f"{t:.3f}" for t in info.times_s)
    return f"""<div id="limbmodel-overlay">
<div id="limbmodel-time">t = {info.times_s[0]:.2f} s</div>
<div id="limbmodel-legend">{rows}</div>
</div>
<style>
#limbmodel-overlay {{ position: fixed; left: 10px; top: 10px; font: 13px/1.45 sans-serif; color: #222;
  background: rgba(255, 255, 255, 0.82); padding: 6px 10px; border-radius: 4px; pointer-events: none; }}
#limbmodel-time {{ font-size: 16px; font-weight: bold; font-variant-numeric: tabular-nums; }}
#limbmodel-legend span {{ display: inline-block; width: 12px; height: 12px; margin-right: 6px;
  vertical-align: -1px; border: 1px solid #888; }}
</style>
<script>
(function () {{
  var times = [{times}], fps = {info.fps!r}, shown = document.getElementById("limbmodel-time");
  function tick() {{
    var k = Math.min(times.length - 1, Math.max(0, Math.round(viewer.animator.time * fps)));
    shown.textContent = "t = " + times[k].toFixed(2) + " s";
    requestAnimationFrame(tick);
  }}
  requestAnimationFrame(tick);
}})();
</script>"""


class MeshcatServer:
    """A MeshCat server process listening on 127.0.0.1 only, and a ``meshcat.Visualizer`` connected to it.

    A context manager: the process is killed and reaped on exit, whatever happened.
    ``web_url`` is the address to open in a browser.
    """

    def __init__(self, timeout_s: float = _SERVER_START_TIMEOUT_S):
        meshcat = import_meshcat()
        self.visualizer = None
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 -- the server's stderr, open as long as it runs
        self.process = subprocess.Popen(
            [sys.executable, "-u", "-c", _SERVER_LAUNCHER],
            stdin=subprocess.PIPE,  # never written: closes when limbmodel exits
            stdout=subprocess.PIPE,
            stderr=self._log,
            start_new_session=True,  # Ctrl-C reaches limbmodel only; limbmodel stops the server
        )
        try:
            zmq_url, self.web_url = self._read_urls(timeout_s)
            with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints the URL; limbmodel prints it itself
                self.visualizer = meshcat.Visualizer(zmq_url=zmq_url)
        except BaseException:
            self.close()
            raise

    def _read_urls(self, timeout_s: float) -> tuple[str, str]:
        """The server's ZMQ and web URLs, from the first lines it prints; ViewerError if it does not start."""
        urls: dict[str, str] = {}

        def read() -> None:
            for raw in self.process.stdout:
                key, _, value = raw.decode("utf-8", "replace").strip().partition("=")
                if key in ("zmq_url", "web_url"):
                    urls[key] = value
                if len(urls) == 2:
                    return

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        reader.join(timeout_s)
        if len(urls) < 2:
            if not reader.is_alive():  # its stdout closed: the server has exited or is exiting
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self.process.wait(timeout=5.0)
            code = self.process.poll()
            state = f"exited with code {code}" if code is not None else f"did not start within {timeout_s:g} s"
            self._log.seek(0)
            log = self._log.read().decode("utf-8", "replace").strip()[-2000:]
            raise ViewerError(f"the MeshCat server {state}" + (f":\n{log}" if log else ""))
        return urls["zmq_url"], urls["web_url"]

    def close(self) -> None:
        """Stop the server process and release its pipes and the ZMQ socket."""
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait()
        self.process.stdin.close()
        self.process.stdout.close()
        self._log.close()
        if self.visualizer is not None:
            self.visualizer.window.zmq_socket.close(linger=0)

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve_until_interrupted(server: MeshcatServer, poll_s: float = 0.2) -> None:
    """Block until Ctrl-C (KeyboardInterrupt); a ViewerError if the server process dies first."""
    try:
        while True:
            try:
                code = server.process.wait(timeout=poll_s)
            except subprocess.TimeoutExpired:
                continue
            raise ViewerError(f"the MeshCat server stopped unexpectedly (exit code {code})")
    except KeyboardInterrupt:
        return


def held_poses(motion: Motion) -> np.ndarray:
    """(N, nq) configurations to show: a frame that did not solve holds the last solved pose
    (frames before the first solved one show that one). ViewerError if no frame solved."""
    ok = motion.ok
    if not ok.any():
        raise ViewerError("no frame of the trial solved; there is no motion to show")
    last = np.maximum.accumulate(np.where(ok, np.arange(len(ok)), -1))
    last[last < 0] = np.flatnonzero(ok)[0]
    return motion.q[last]


def _add_arrow(meshcat: ModuleType, node: Any, color: int) -> None:
    """A 1 m shaft along +Y from ``node``'s origin; scale the node's Y to size it.

    MeshCat cylinders are centred on their Y axis, so the shaft is a child node lifted by 0.5 m.
    Joint forces run mostly along the bones, so the shaft is drawn over them (no depth test;
    transparent objects are drawn after the opaque bones).
    """
    material = meshcat.geometry.MeshLambertMaterial(color=color, transparent=True, opacity=0.95, depthTest=False)
    node["shaft"].set_object(meshcat.geometry.Cylinder(1.0, _ARROW_RADIUS_M), material)
    lift = np.eye(4)
    lift[1, 3] = 0.5
    node["shaft"].set_transform(lift)


def _arrow_pose(point_m: np.ndarray, force_N: np.ndarray) -> tuple[np.ndarray, list[float]]:
    """Transform (4, 4) and scale of the arrow of ``force_N`` (N) at ``point_m`` (m)."""
    length = float(np.linalg.norm(force_N)) * FORCE_SCALE_M_PER_N
    pose = np.eye(4)
    pose[:3, 3] = point_m
    if not np.isfinite(length) or length <= 0.0:
        return pose, _HIDDEN_SCALE
    pose[:3, :3] = pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]), force_N / np.linalg.norm(force_N)).matrix()
    return pose, [1.0, length, 1.0]


def _add_robot_plane(meshcat: ModuleType, vis: Any, trial: Trial) -> None:
    """The wrist path r1 as a line, on a translucent patch of the robot plane z = r1z."""
    mg = meshcat.geometry
    path = np.asarray(trial.r1_m, dtype=np.float32).T
    line = mg.LineBasicMaterial(color=_PATH_COLOR, transparent=True, depthTest=False)  # drawn over the wrist
    vis[f"{ROOT}/wrist_path"].set_object(mg.Line(mg.PointsGeometry(path), line))
    lo, hi = trial.r1_m.min(axis=0) - 0.08, trial.r1_m.max(axis=0) + 0.08
    thickness = 0.002
    plane = mg.Box([hi[0] - lo[0], hi[1] - lo[1], thickness])
    vis[f"{ROOT}/robot_plane"].set_object(plane, mg.MeshLambertMaterial(color=_PLANE_COLOR, opacity=0.25))
    centre = np.eye(4)
    centre[:3, 3] = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, trial.r1z_m - thickness]
    vis[f"{ROOT}/robot_plane"].set_transform(centre)


def _centre_view(meshcat: ModuleType, vis: Any, centre_m: np.ndarray) -> None:
    """Shift the drawing so that ``centre_m`` (m, frame 0) sits where MeshCat's camera orbits, and aim the camera.

    MeshCat 0.3's camera always orbits the scene origin, so the limb moves instead. Frame 0 is drawn as a
    triad at the shoulder J_A; MeshCat's own axes, which would no longer mark it, are hidden.
    """
    shift = np.eye(4)
    shift[:3, 3] = -np.asarray(centre_m)
    vis[ROOT].set_transform(shift)
    vis[f"{ROOT}/frame0"].set_object(meshcat.geometry.triad(0.1))
    vis["/Axes"].set_property("visible", False)
    offset = np.array([0.36, -0.33, 0.33])  # camera from the centre, m, frame 0 (Z up): lateral, behind, above
    vis["/Cameras/default/rotated/<object>"].set_property("position", [offset[0], offset[2], -offset[1]])


def decimation_step(n_frames: int, max_frames: int) -> int:
    """Show every step-th sample so that at most ``max_frames`` of ``n_frames`` are animated."""
    if not (isinstance(max_frames, int) and max_frames >= 2):
        raise InvalidParameterError(f"--max-frames must be a whole number of at least 2, got {max_frames!r}")
    return max(1, -(-n_frames // max_frames))


def body_meshes(limb: LimbModel, mesh_dir: Path) -> dict[str, tuple[str, TriangleMesh, int]]:
    """The human_description meshes laid on the subject's bones: node name -> (model frame the mesh is
    fixed to, mesh in that frame (m), colour 0xRRGGBB).

    Humerus J_A -> midpoint of J_B and J_C; radius J_B -> J_E (its thick end distal); ulna J_C -> J_D
    (thick end proximal); the hand from J_E along the forearm, its width along the handle (Y9, vertical).
    """
    p = limb.params
    upper, lower, hand = (read_stl(mesh_dir / name) for name in MESH_FILES[:3])
    zero, anterior = np.zeros(3), np.array([0.0, 1.0, 0.0])  # Y3, Y7, Y15 are anterior in the bone frames
    elbow = (p.r3_AB + p.r3_AC) / 2
    forearm_m = float(np.linalg.norm(p.r7_BE))
    hand_m = _HAND_PER_FOREARM * forearm_m
    return {
        "humerus": ("humerus", along(upper, zero, elbow, anterior, 0.026), BONE_COLOR),
        "radius": ("radius", along(lower, p.r7_BE, zero, anterior, 0.015), BONE_COLOR),
        "ulna": ("ulna", along(lower, zero, p.r15_CD, anterior, 0.015), BONE_COLOR),
        "hand": ("wrist_z_link", along(hand, zero, [0.0, 0.0, -hand_m], [1.0, 0.0, 0.0]), _HAND_COLOR),
    }


def torso_mesh(limb: LimbModel, mesh_dir: Path) -> TriangleMesh:
    """The human_description torso in frame 0, medial to J_A, placed and scaled as in its own URDF
    (scaled again by the subject's humerus length)."""
    size = float(np.linalg.norm((limb.params.r3_AB + limb.params.r3_AC) / 2)) / _HUMAN_HUMERUS_M
    torso = read_stl(mesh_dir / MESH_FILES[3])
    origin = HUMAN_TO_FRAME0 @ (_HUMAN_TORSO_OFFSET_M - _HUMAN_RIGHT_SHOULDER_M) * size
    return placed(torso, HUMAN_TO_FRAME0, _HUMAN_TORSO_SCALE * size, origin)


def _add_mesh(meshcat: ModuleType, node: Any, mesh: TriangleMesh, color: int, opacity: float = 1.0) -> None:
    material = meshcat.geometry.MeshLambertMaterial(color=color, opacity=opacity, transparent=opacity < 1.0)
    node.set_object(meshcat.geometry.TriangularMeshGeometry(mesh.vertices, mesh.faces), material)


def _add_context(meshcat: ModuleType, vis: Any, limb: LimbModel, mesh_dir: Path | None) -> float:
    """The torso (mesh, or a box in the fallback) medial to J_A; returns its lowest point z (m, frame 0)."""
    if mesh_dir is not None:
        torso = torso_mesh(limb, mesh_dir)
        _add_mesh(meshcat, vis[f"{ROOT}/torso"], torso, _TORSO_COLOR, opacity=0.45)
        return float(torso.vertices[:, 2].min())
    size = np.array([0.32, 0.2, 0.5])  # m: a box for the upper torso, its lateral face 5 cm medial to J_A
    material = meshcat.geometry.MeshLambertMaterial(color=_TORSO_COLOR, opacity=0.45, transparent=True)
    vis[f"{ROOT}/torso"].set_object(meshcat.geometry.Box(size), material)
    pose = np.eye(4)
    pose[:3, 3] = [-0.05 - size[0] / 2, 0.0, 0.05 - size[2] / 2]
    vis[f"{ROOT}/torso"].set_transform(pose)
    return float(pose[2, 3] - size[2] / 2)


def _add_scale_bar(meshcat: ModuleType, vis: Any, trial: Trial) -> None:
    """A grey arrow of SCALE_BAR_N along +X0 at the near corner of the robot plane (its length is in its geometry)."""
    length = SCALE_BAR_N * FORCE_SCALE_M_PER_N
    lo = trial.r1_m.min(axis=0) - 0.08
    mg = meshcat.geometry
    material = mg.MeshLambertMaterial(color=_SCALE_BAR_COLOR, transparent=True, opacity=0.95, depthTest=False)
    node = vis[f"{ROOT}/forces/scale_bar"]
    node.set_object(mg.Cylinder(length, _ARROW_RADIUS_M), material)
    pose = np.eye(4)
    pose[:3, :3] = [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # the cylinder's Y axis along +X0
    pose[:3, 3] = [lo[0] + length / 2, lo[1], trial.r1z_m]
    node.set_transform(pose)


def _add_floor(meshcat: ModuleType, vis: Any, centre_xy_m: np.ndarray, z_m: float) -> None:
    """A floor grid of 0.1 m squares, 1.6 m wide, at height ``z_m`` (m, frame 0) under the scene; it replaces
    MeshCat's own grid, which lies at the origin of MeshCat's world (the shifted limb's centre)."""
    ticks = np.arange(-_FLOOR_HALF_M, _FLOOR_HALF_M + 1e-9, _FLOOR_STEP_M)
    h = _FLOOR_HALF_M
    segments = [p for t in ticks for p in ((t, -h), (t, h), (-h, t), (h, t))]  # a line along Y and one along X
    xy = np.array(segments) + np.asarray(centre_xy_m)
    points = np.column_stack([xy, np.full(len(xy), z_m)]).astype(np.float32).T
    mg = meshcat.geometry
    vis[f"{ROOT}/floor"].set_object(mg.LineSegments(mg.PointsGeometry(points), mg.LineBasicMaterial(color=0x707070)))
    vis["/Grid"].set_property("visible", False)


@dataclass(frozen=True)
class SceneInfo:
    """What a built scene shows: the trial time (s) of each animation frame, the playback rate (frames/s),
    whether the bones are meshes, and whether force arrows are drawn."""

    times_s: np.ndarray
    fps: float
    meshes: bool
    forces: bool
    muscles: list = field(default_factory=list)
    """Legend entries (colour, label) of the muscle paths' activation bands; empty without ``--muscles``."""


def build_scene(
    vis: Any,
    limb: LimbModel,
    trial: Trial,
    motion: Motion,
    forces: MultiActuatorResult | None = None,
    fps: float = 30.0,
    progress: Callable[[str, int, int], None] | None = None,
    max_frames: int | None = None,
    mesh_dir: Path | None = None,
    muscle_paths=None,
) -> SceneInfo:
    """Load the bones, the torso, the robot plane and the wrist path into ``vis`` and animate the motion.

    The bones are ``mesh_dir``'s human_description meshes (:func:`body_meshes`) or, with ``mesh_dir``
    None, the URDF's primitive cylinders. One animation frame per sample, or per step-th sample when
    the trial has more than ``max_frames`` (:func:`decimation_step`), played at ``fps`` (frames/s).
    With ``forces`` the joint forces F12, F32, F42, F43 (N) are drawn as arrows at J_A, J_B, J_C,
    J_Dr, with a grey SCALE_BAR_N arrow for scale. With ``muscle_paths``
    (:class:`limbmodel.viz.muscle_paths.MusclePaths`) the muscles are drawn, coloured by activation.
    MeshCat's floor grid is moved under the lowest point of the scene.
    """
    meshcat = import_meshcat()
    from pinocchio.visualize import MeshcatVisualizer

    # The joints are the primitive visuals of the URDF the model was built from; the bones too, without meshes.
    visual_model = pin.buildGeomFromUrdfString(limb.model, limb.urdf_text, pin.GeometryType.VISUAL)
    bodies = body_meshes(limb, mesh_dir) if mesh_dir is not None else {}
    if bodies:
        for g in list(visual_model.geometryObjects):
            if type(g.geometry).__name__ == "Cylinder":
                visual_model.removeGeometryObject(g.name)
    viz = MeshcatVisualizer(limb.model, None, visual_model)
    viz.initViewer(viewer=vis)
    viz.loadViewerModel(rootNodeName=f"{ROOT}/limb")
    for name, (_, mesh, color) in bodies.items():
        _add_mesh(meshcat, vis[f"{ROOT}/bones/{name}"], mesh, color)
    poses = held_poses(motion)
    step = decimation_step(len(poses), max_frames if max_frames is not None else DEFAULT_MAX_FRAMES)
    shown = np.arange(0, len(poses), step)
    viz.display(poses[0])
    _add_robot_plane(meshcat, vis, trial)
    lowest_z = min(_add_context(meshcat, vis, limb, mesh_dir), trial.r1z_m)
    if forces is not None:
        for joint, (_, color) in FORCE_POINTS.items():
            _add_arrow(meshcat, vis[f"{ROOT}/forces/F{joint}"], color)
        _add_scale_bar(meshcat, vis, trial)
    if muscle_paths is not None:
        from limbmodel.viz import muscle_paths as mp

        mp.add_muscle_nodes(meshcat, vis, ROOT, muscle_paths)
    model, data, gdata = viz.model, viz.data, viz.visual_data
    nodes = [viz.getViewerNodeName(g, pin.GeometryType.VISUAL) for g in visual_model.geometryObjects]
    frame_ids = {joint: model.getFrameId(frame) for joint, (frame, _) in FORCE_POINTS.items()}
    body_ids = {name: model.getFrameId(frame) for name, (frame, _, _) in bodies.items()}
    anim = meshcat.animation.Animation(default_framerate=fps)
    for i, k in enumerate(shown):
        pin.framesForwardKinematics(model, data, poses[k])
        pin.updateGeometryPlacements(model, data, visual_model, gdata)
        frame = anim.at_frame(vis, i)
        for node, placement in zip(nodes, gdata.oMg, strict=True):
            frame[node].set_transform(placement.homogeneous)
            lowest_z = min(lowest_z, placement.translation[2] - _JOINT_RADIUS_M)
        for name, fid in body_ids.items():
            oMf = data.oMf[fid]
            frame[f"{ROOT}/bones/{name}"].set_transform(oMf.homogeneous)
            lowest_z = min(lowest_z, float((bodies[name][1].vertices @ oMf.rotation[2] + oMf.translation[2]).min()))
        if forces is not None:
            for joint, fid in frame_ids.items():
                pose, scale = _arrow_pose(data.oMf[fid].translation, forces.wrenches.force_N[joint][k])
                frame[f"{ROOT}/forces/F{joint}"].set_transform(pose)
                frame[f"{ROOT}/forces/F{joint}"].set_property("scale", "vector3", scale)
        if muscle_paths is not None:
            mp.animate_muscles(frame, ROOT, muscle_paths, k)
        if progress is not None:
            progress("animation", i + 1, len(shown))
    pin.framesForwardKinematics(model, data, poses[0])
    points = np.vstack([trial.r1_m, *(data.oMf[fid].translation for fid in frame_ids.values())])
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    _centre_view(meshcat, vis, centre)
    _add_floor(meshcat, vis, centre[:2], lowest_z - _FLOOR_GAP_M)
    vis.set_animation(anim, play=True, repetitions=1)
    legend = [] if muscle_paths is None else mp.legend(muscle_paths)
    return SceneInfo(trial.t_s[shown], fps, bool(bodies), forces is not None, legend)


def solve_trial(
    trial: Trial,
    with_forces: bool,
    progress: Callable[[str, int, int], None] | None = None,
    params: LimbParameters = PAPER,
) -> tuple[LimbModel, Motion, MultiActuatorResult | None]:
    """The limb of ``params`` (default the paper's), the trial's displacement analysis and, if asked,
    its multi-actuator forces (k = 1)."""
    limb = load(params, r1z_m=trial.r1z_m)

    def stage(name: str) -> Callable[[int, int], None] | None:
        return None if progress is None else (lambda k, n: progress(name, k, n))

    motion = solve_displacement(limb, trial.inputs, trial.t_s, trial.input_names, progress=stage("displacement"))
    forces = None
    if with_forces:
        forces = multi_actuator(limb, motion, trial.Fd_N, trial.Td7_Nm, progress=stage("multi-actuator k=1"))
    return limb, motion, forces


def _frames_without_result(motion: Motion, forces: MultiActuatorResult | None) -> int:
    """Report on stderr the frames shown with a held pose or without force arrows; return how many."""
    skipped = ~motion.ok
    if skipped.any():
        statuses, counts = np.unique(motion.status[skipped], return_counts=True)
        reasons = ", ".join(f"{s}: {c}" for s, c in zip(statuses, counts, strict=True))
        first = motion.t_s[np.flatnonzero(skipped)[0]]
        print(
            f"view: {int(skipped.sum())} of {len(motion)} frames did not solve ({reasons}; first at t = {first:.3f} s);"
            " the limb holds its last solved pose there",
            file=sys.stderr,
        )
    bad = skipped.copy()
    if forces is not None:
        no_force = (forces.status != Status.OK) & motion.ok
        if no_force.any():
            print(
                f"view: {int(no_force.sum())} solved frames have no multi-actuator forces; no arrows there",
                file=sys.stderr,
            )
        bad |= no_force
    return int(bad.sum())


def animation_fps(trial: Trial, fps: float | None, step: int = 1) -> float:
    """Frame rate (frames/s): ``fps`` if given, else real time: one frame per ``step`` samples at the
    trial's median time step."""
    if fps is None:
        dt = np.diff(trial.t_s)
        return float(1.0 / (np.median(dt) * step)) if dt.size else 30.0
    if not (np.isfinite(fps) and fps > 0):
        raise InvalidParameterError(f"--fps must be a positive number of frames per second, got {fps:g}")
    return float(fps)


def _check_html_target(path: Path, overwrite: bool) -> None:
    """Refuse before any work an HTML path that cannot be written or exists (unless ``overwrite``)."""
    if path.is_dir():
        raise OutputError(f"'{path}' is a directory; --html needs a file name")
    if path.exists() and not overwrite:
        raise ResultsExistError(f"'{path}' already exists; pass --overwrite to replace it")
    if not path.parent.is_dir():
        raise OutputError(f"cannot write '{path}': directory '{path.parent}' does not exist")


def view_trial(
    trial_path: Path | None = None,
    html: Path | None = None,
    fps: float | None = None,
    forces: bool = False,
    overwrite: bool = False,
    quiet: bool = False,
    progress: Callable[[str, int, int], None] | None = None,
    params: LimbParameters = PAPER,
    max_frames: int | None = None,
    muscles=None,
    inputs: str | None = None,
) -> int:
    """Animate a trial's solved motion, live in MeshCat or exported to a self-contained ``html`` file.

    ``trial_path`` defaults to the demo trial; ``params`` is the subject's limb (default the paper's,
    see :func:`limbmodel.model.subject.read_subject`). A trial of more than ``max_frames`` samples is
    decimated to every step-th sample (:func:`decimation_step`; None: :data:`DEFAULT_MAX_FRAMES`);
    ``fps`` (frames/s) defaults to real time. ``forces`` adds the multi-actuator joint-force arrows;
    ``muscles`` (a muscle set, a file's path or ``"default"``) the muscle paths coloured by the activations
    of the muscle-driven analysis (k = 1). ``inputs`` names the trial's 3 input coordinates where its file
    is ambiguous (:func:`~limbmodel.io.trial.read_trial`).
    The bones are example-robot-data's human meshes, or primitives with a notice when those are not
    installed. The HTML export carries a time readout and a colour legend. Returns the number of
    frames shown without a result (held pose or no arrows), counted over all samples. The live
    viewer prints its URL on stdout and serves until Ctrl-C.
    """
    meshcat = import_meshcat()
    if html is not None:
        _check_html_target(html, overwrite)
    trial = read_trial(trial_path if trial_path is not None else demo_trial_path(), inputs=inputs)
    max_frames = DEFAULT_MAX_FRAMES if max_frames is None else max_frames
    step = decimation_step(len(trial.t_s), max_frames)
    fps = animation_fps(trial, fps, step)
    mesh_dir = human_mesh_dir()
    limb, motion, force_result = solve_trial(trial, forces, progress, params)
    if trial.input_values is not None:  # other inputs than the robot's: the wrist path drawn is the solved one
        wrist = np.column_stack([motion["r1x"], motion["r1y"], np.full(len(trial), trial.r1z_m)])
        solved = np.isfinite(wrist).all(axis=1)
        if solved.any():  # frames without a solution: on the path between their neighbours
            for j in (0, 1):
                wrist[~solved, j] = np.interp(trial.t_s[~solved], trial.t_s[solved], wrist[solved, j])
        trial = dataclasses.replace(trial, r1_m=wrist)
    failed = _frames_without_result(motion, force_result)
    paths = None
    if muscles is not None:
        from limbmodel.muscles.analysis import as_muscle_set, muscle_driven
        from limbmodel.viz.muscle_paths import muscle_paths

        muscle_set = as_muscle_set(muscles).for_limb(limb.params)
        result = muscle_driven(limb, motion, trial.Fd_N, trial.Td7_Nm, muscle_set)
        paths = muscle_paths(limb, held_poses(motion), result, muscle_set)
    if not quiet:
        if mesh_dir is None:
            print(MESHES_MISSING, file=sys.stderr)
        if step > 1:
            print(
                f"view: showing one sample in {step} of {len(trial.t_s)} (at most {max_frames} frames; "
                "see --max-frames)",
                file=sys.stderr,
            )
        if force_result is not None:
            print(f"view: force arrows are {FORCE_SCALE_M_PER_N * 1e3:g} mm per N", file=sys.stderr)
    if html is not None:
        recorder = SceneRecorder()
        vis = meshcat.Visualizer(window=recorder)
        info = build_scene(vis, limb, trial, motion, force_result, fps, progress, max_frames, mesh_dir, paths)
        atomic_write_text(html, recorder.get_scene(overlay_html(info)))
        if not quiet:
            print(f"wrote {html}", file=sys.stderr)
        return failed
    with MeshcatServer() as server:
        info = build_scene(
            server.visualizer, limb, trial, motion, force_result, fps, progress, max_frames, mesh_dir, paths
        )
        print(server.web_url, flush=True)
        if not quiet:  # the live page is MeshCat's own: the legend goes to stderr
            legend = "; ".join(f"#{color:06x} {label}" for color, label in legend_entries(info))
            print(f"view: colours: {legend}", file=sys.stderr)
            print("view: serving the animation; press Ctrl-C to stop", file=sys.stderr)
        serve_until_interrupted(server)
    return 0
