"""``limbmodel view``: the self-contained HTML export, the live MeshCat server, and MeshCat as an optional extra.

No test opens a browser window. Every MeshCat server a test starts is stopped in the test,
and the test checks that its process has exited. The Chromium test renders the exported HTML
headless into a PNG and is skipped when Chromium is not installed.
"""

from __future__ import annotations

import _thread
import base64
import builtins
import csv
import dataclasses
import importlib.metadata
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import urllib.request
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from limbmodel.cli import main
from limbmodel.io.demo import demo_trial_path
from limbmodel.io.trial import read_trial
from limbmodel.model.limb import load
from limbmodel.model.params import PAPER
from limbmodel.viz import meshcat_view as viz
from limbmodel.viz import meshes

meshcat = pytest.importorskip("meshcat", reason="MeshCat is the optional [viz] extra")
umsgpack = pytest.importorskip("umsgpack", reason="u-msgpack-python comes with MeshCat")

N_ROWS = 30
BLOB = re.compile(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)')
VISUALS = "/meshcat/limbmodel/limb/visuals"
BONES = "/meshcat/limbmodel/bones"
BONE_FRAMES = {"humerus": "humerus", "radius": "radius", "ulna": "ulna", "hand": "wrist_z_link"}
FORCES = "/meshcat/limbmodel/forces"
FRAME_OF_VISUAL = {"humerus_0": "humerus", "radius_0": "radius", "ulna_0": "ulna", "wrist_z_link_0": "wrist_z_link"}


def write_rows(path: Path, rows: list[list[str]]) -> Path:
    header = next(csv.reader(demo_trial_path().open(encoding="utf-8")))
    with path.open("w", newline="", encoding="utf-8") as f:
        csv.writer(f).writerows([header, *rows])
    return path


def demo_rows(n: int | None = N_ROWS) -> list[list[str]]:
    with demo_trial_path().open(encoding="utf-8") as f:
        return list(csv.reader(f))[1:] if n is None else list(csv.reader(f))[1 : n + 1]


@pytest.fixture
def short_trial(tmp_path: Path) -> Path:
    """The first 30 rows of the demo trial (0.29 s at 100 Hz), same header."""
    return write_rows(tmp_path / "short.csv", demo_rows())


def run(argv: list, capsys) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def scene_commands(html: str) -> list[dict]:
    """The MeshCat commands inlined in an exported page, decoded."""
    return [umsgpack.unpackb(base64.b64decode(b)) for b in BLOB.findall(html)]


def mesh_vertices(commands: list[dict], path: str) -> np.ndarray:
    """(V, 3) vertex positions of the object set at ``path`` (a TriangularMeshGeometry or a line), in its node frame."""
    (cmd,) = [c for c in commands if c["type"] == "set_object" and c["path"] == path]
    (geometry,) = cmd["object"]["geometries"]
    return np.frombuffer(geometry["data"]["attributes"]["position"]["array"].data, dtype="<f4").reshape(-1, 3)


def overlay_times(html: str) -> list[float]:
    """The trial time (s) of each animation frame, as the HTML's time readout knows them."""
    return [float(t) for t in re.search(r"var times = \[([^\]]*)\]", html).group(1).split(",")]


def animation_tracks(commands: list[dict]) -> dict[str, dict[str, list]]:
    """path -> track name ('.position', '.quaternion', '.scale') -> values per frame, checking one key per frame."""
    (cmd,) = [c for c in commands if c["type"] == "set_animation"]
    out = {}
    for anim in cmd["animations"]:
        out[anim["path"]] = {}
        for track in anim["clip"]["tracks"]:
            assert [k["time"] for k in track["keys"]] == list(range(len(track["keys"])))
            out[anim["path"]][track["name"]] = [k["value"] for k in track["keys"]]
    return out


def test_html_export_is_self_contained_and_animates_the_solved_motion(short_trial: Path, tmp_path: Path, capsys):
    html_path = tmp_path / "arm.html"
    code, out, err = run(["view", short_trial, "--html", html_path], capsys)
    assert code == 0, err
    assert out == ""
    assert f"wrote {html_path}" in err and "displacement: 30 frames" in err
    html = html_path.read_text(encoding="utf-8")
    assert 0.5e6 < len(html) < 5e6  # MeshCat's viewer script (~0.85 MB) plus the scene
    # Self-contained: no external script, style, image or frame; the page only feeds inline data to the viewer.
    assert not re.search(r"<(script|link|img|iframe)\b[^>]*\b(src|href)\s*=", html, re.IGNORECASE)
    assert "new MeshCat.Viewer(" in html and ".connect(" not in html.split("new MeshCat.Viewer(")[1]
    commands = scene_commands(html)
    objects = {c["path"] for c in commands if c["type"] == "set_object"}
    assert {f"{VISUALS}/{v}" for v in FRAME_OF_VISUAL} <= objects  # the joint spheres
    # The bones are example-robot-data's meshes, in place of the URDF's cylinders.
    assert {f"{BONES}/{b}" for b in BONE_FRAMES} <= objects
    assert not {f"{VISUALS}/{v}" for v in ("humerus_1", "radius_1", "ulna_1")} & objects
    assert {f"/meshcat/limbmodel/{v}" for v in ("wrist_path", "robot_plane", "torso", "floor")} <= objects
    assert not any(p.startswith(FORCES) for p in objects)  # no --forces
    assert "not found" not in err  # no fallback notice

    # One frame per sample at the trial's rate; each joint sphere sits where Pinocchio puts the joint.
    (anim,) = [c for c in commands if c["type"] == "set_animation"]
    assert [a["clip"]["fps"] for a in anim["animations"]] == pytest.approx([100.0] * len(anim["animations"]))
    tracks = animation_tracks(commands)
    trial = read_trial(short_trial)
    limb, motion, _ = viz.solve_trial(trial, with_forces=False)
    assert motion.ok.all()
    for visual, frame in FRAME_OF_VISUAL.items():
        positions = np.array(tracks[f"{VISUALS}/{visual}"][".position"])
        assert positions.shape == (N_ROWS, 3)
        for k in (0, N_ROWS // 2, N_ROWS - 1):
            np.testing.assert_allclose(positions[k], limb.frame_placement(motion.q[k], frame).translation, atol=1e-12)
    # The wrist J_E follows the trial's r1 on the robot plane.
    np.testing.assert_allclose(np.array(tracks[f"{VISUALS}/wrist_z_link_0"][".position"]), trial.r1_m, atol=1e-9)
    # Each bone mesh moves with its body: its node sits at the body frame, turned as the body is.
    for bone, frame in BONE_FRAMES.items():
        for k in (0, N_ROWS - 1):
            placement = limb.frame_placement(motion.q[k], frame)
            np.testing.assert_allclose(tracks[f"{BONES}/{bone}"][".position"][k], placement.translation, atol=1e-12)
            x, y, z, w = tracks[f"{BONES}/{bone}"][".quaternion"][k]  # three.js order
            np.testing.assert_allclose(pin.Quaternion(w, x, y, z).matrix(), placement.rotation, atol=1e-6)
    # The floor lies under everything drawn, the torso included; the HTML carries the time readout and legend.
    floor = mesh_vertices(commands, "/meshcat/limbmodel/floor")
    torso = mesh_vertices(commands, "/meshcat/limbmodel/torso")
    assert np.ptp(floor[:, 2]) == 0 and floor[0, 2] == pytest.approx(torso[:, 2].min() - 0.01, abs=1e-6)
    assert 'id="limbmodel-time">t = 0.00 s<' in html and "viewer.animator.time" in html
    assert "bones (example-robot-data human meshes)" in html and "F12 at J_A" not in html
    assert overlay_times(html) == pytest.approx(trial.t_s, abs=5e-4)


def test_a_bone_mesh_spans_its_bone_exactly():
    """along() lays the mesh's long axis from p0 to p1 with the asked cross-section radius, without mirroring."""
    mesh = meshes.read_stl(meshes.human_mesh_dir() / "lowerarm_mesh.STL")
    p0, p1 = np.array([0.01, -0.02, 0.03]), np.array([0.03, 0.01, -0.25])
    laid = meshes.along(mesh, p0, p1, width=np.array([0.0, 1.0, 0.0]), radius_m=0.015)
    axis = (p1 - p0) / np.linalg.norm(p1 - p0)
    s = (laid.vertices - p0) @ axis
    assert s.min() == pytest.approx(0.0, abs=1e-9) and s.max() == pytest.approx(np.linalg.norm(p1 - p0), abs=1e-9)
    radial = laid.vertices - p0 - np.outer(s, axis)
    assert np.linalg.norm(radial, axis=1).max() == pytest.approx(0.015, rel=1e-9)  # the cross-section's radius
    raw = mesh.vertices

    # Orientation preserved: the signed volume keeps its sign (a mirrored mesh would turn inside out).
    def volume(v):
        a, b, c = (v[mesh.faces[:, i]] for i in range(3))
        return np.einsum("ij,ij->", a, np.cross(b, c)) / 6

    assert np.sign(volume(laid.vertices)) == np.sign(volume(raw)) != 0


def test_the_bone_meshes_follow_the_subjects_bones():
    """Each mesh spans its own bone of the subject: humerus J_A to the elbow midpoint, radius J_B -> J_E,
    ulna J_C -> J_D, in its body's frame; a longer forearm gives longer forearm meshes."""
    longer = dataclasses.replace(PAPER, r7_BE=PAPER.r7_BE * 1.2, r7_BD=PAPER.r7_BD * 1.2, r15_CD=PAPER.r15_CD * 1.2)
    for params in (PAPER, longer):
        limb = load(params)
        bodies = viz.body_meshes(limb, meshes.human_mesh_dir())
        assert {name: frame for name, (frame, _, _) in bodies.items()} == BONE_FRAMES
        bones = {"humerus": (params.r3_AB + params.r3_AC) / 2, "radius": params.r7_BE, "ulna": params.r15_CD}
        for name, bone in bones.items():
            s = bodies[name][1].vertices @ (bone / np.linalg.norm(bone))
            assert (s.min(), s.max()) == pytest.approx((0.0, np.linalg.norm(bone)), abs=1e-9)
    torso = viz.torso_mesh(load(PAPER), meshes.human_mesh_dir()).vertices
    assert torso[:, 0].max() < 0.0  # medial (-X0) to J_A, the right shoulder
    assert torso[:, 2].min() < -0.25 < 0.0 < 0.2 < torso[:, 2].max()  # from well below the shoulder to above it


def test_a_damaged_mesh_file_is_no_mesh(tmp_path: Path, monkeypatch):
    stl = tmp_path / "bad.STL"
    stl.write_bytes(b"solid ascii\nendsolid\n" + bytes(80))
    with pytest.raises(ValueError, match="not a binary STL file"):
        meshes.read_stl(stl)

    def damaged(path):
        raise ValueError(f"'{path}' is not a binary STL file")

    monkeypatch.setattr(meshes, "read_stl", damaged)
    assert meshes.human_mesh_dir() is None


def test_human_mesh_dir_is_none_without_example_robot_data(monkeypatch):
    assert meshes.human_mesh_dir() is not None and (meshes.human_mesh_dir() / "upperarm_mesh.STL").is_file()

    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(meshes.importlib.metadata, "distribution", missing)
    assert meshes.human_mesh_dir() is None


def test_without_the_meshes_the_bones_are_primitives_with_a_notice(
    short_trial: Path, tmp_path: Path, capsys, monkeypatch
):
    monkeypatch.setattr(viz, "human_mesh_dir", lambda: None)
    html_path = tmp_path / "plain.html"
    code, _, err = run(["view", short_trial, "--html", html_path], capsys)
    assert code == 0, err
    notice = [line for line in err.splitlines() if "not found" in line]
    assert notice == ["view: example-robot-data's human meshes were not found (pip install example-robot-data); "
                      "drawing primitive bones"]  # fmt: skip
    html = html_path.read_text()
    objects = {c["path"] for c in scene_commands(html) if c["type"] == "set_object"}
    assert {f"{VISUALS}/{v}" for v in ("humerus_1", "radius_1", "ulna_1", *FRAME_OF_VISUAL)} <= objects
    assert not any(p.startswith(BONES) for p in objects)
    assert {"/meshcat/limbmodel/torso", "/meshcat/limbmodel/floor"} <= objects
    assert "bones (primitive cylinders)" in html


def test_forces_are_arrows_at_the_joints_2_mm_per_N(short_trial: Path, tmp_path: Path, capsys):
    html_path = tmp_path / "forces.html"
    code, _, err = run(["view", short_trial, "--html", html_path, "--forces"], capsys)
    assert code == 0, err
    assert "2 mm per N" in err
    tracks = animation_tracks(scene_commands(html_path.read_text(encoding="utf-8")))
    trial = read_trial(short_trial)
    limb, motion, forces = viz.solve_trial(trial, with_forces=True)
    for joint, (frame, _) in viz.FORCE_POINTS.items():
        arrow = tracks[f"{FORCES}/F{joint}"]
        for k in (0, N_ROWS - 1):
            force = forces.wrenches.force_N[joint][k]
            np.testing.assert_allclose(arrow[".position"][k], limb.frame_placement(motion.q[k], frame).translation)
            assert arrow[".scale"][k] == pytest.approx([1.0, 2e-3 * np.linalg.norm(force), 1.0])
            x, y, z, w = arrow[".quaternion"][k]  # three.js order; the shaft's +Y must point along the force
            shaft = 2 * np.array([x * y - w * z, 0.5 - x * x - z * z, y * z + w * x])
            np.testing.assert_allclose(shaft, force / np.linalg.norm(force), atol=1e-6)


def test_unsolved_frames_hold_the_last_solved_pose_and_exit_1(tmp_path: Path, capsys):
    rows = demo_rows()
    for k in (10, 11, 12):
        rows[k][1] = "2000.0"  # r1x = 2 m: out of reach
    trial_path = write_rows(tmp_path / "unreachable.csv", rows)
    html_path = tmp_path / "held.html"
    code, _, err = run(["view", trial_path, "--html", html_path, "--quiet"], capsys)
    assert code == 1
    assert "3 of 30 frames did not solve" in err and "first at t = 0.100 s" in err
    positions = np.array(animation_tracks(scene_commands(html_path.read_text()))[f"{VISUALS}/radius_0"][".position"])
    assert len(positions) == N_ROWS
    for k in (10, 11, 12):
        np.testing.assert_array_equal(positions[k], positions[9])
    assert not np.allclose(positions[13], positions[9])


def test_held_poses_before_the_first_solved_frame_use_it(short_trial: Path):
    _, motion, _ = viz.solve_trial(read_trial(short_trial), with_forces=False)
    good_q = motion.q.copy()
    motion.status[[0, 1, 5]] = "no_convergence"
    motion.q[[0, 1, 5]] = np.nan
    held = viz.held_poses(motion)
    np.testing.assert_array_equal(held[[0, 1]], good_q[[2, 2]])
    np.testing.assert_array_equal(held[5], good_q[4])
    np.testing.assert_array_equal(held[6:], good_q[6:])
    motion.status[:] = "no_convergence"
    with pytest.raises(viz.ViewerError, match="no frame of the trial solved"):
        viz.held_poses(motion)


def test_html_export_refuses_to_overwrite(short_trial: Path, tmp_path: Path, capsys):
    html_path = tmp_path / "arm.html"
    html_path.write_text("keep me")
    code, _, err = run(["view", short_trial, "--html", html_path, "--quiet"], capsys)
    assert code == 2
    assert "already exists" in err and "--overwrite" in err
    assert html_path.read_text() == "keep me"
    code, _, err = run(["view", short_trial, "--html", html_path, "--quiet", "--overwrite"], capsys)
    assert code == 0, err
    assert html_path.read_text().startswith("<!DOCTYPE html>")
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary file left


@pytest.mark.parametrize("fps", ["0", "-5", "nan", "inf"])
def test_bad_fps_exits_2(short_trial: Path, tmp_path: Path, capsys, fps: str):
    code, _, err = run(["view", short_trial, "--html", tmp_path / "a.html", "--fps", fps], capsys)
    assert code == 2 and "--fps" in err
    assert not (tmp_path / "a.html").exists()


def test_fps_sets_the_animation_rate(short_trial: Path, tmp_path: Path, capsys):
    code, _, err = run(["view", short_trial, "--html", tmp_path / "a.html", "--fps", "25", "--quiet"], capsys)
    assert code == 0, err
    (anim,) = [c for c in scene_commands((tmp_path / "a.html").read_text()) if c["type"] == "set_animation"]
    assert {a["clip"]["fps"] for a in anim["animations"]} == {25.0}


def _hide_meshcat_from_sys_modules(monkeypatch):
    for name in [m for m in sys.modules if m == "meshcat" or m.startswith("meshcat.")]:
        monkeypatch.setitem(sys.modules, name, None)


def _hide_meshcat_from_import(monkeypatch):
    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "meshcat" or name.startswith("meshcat."):
            raise ModuleNotFoundError(f"No module named '{name}'", name=name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)


@pytest.mark.parametrize("hide", [_hide_meshcat_from_sys_modules, _hide_meshcat_from_import])
def test_missing_meshcat_is_a_clear_error_exit_2(hide, short_trial: Path, tmp_path: Path, capsys, monkeypatch):
    hide(monkeypatch)
    html_path = tmp_path / "arm.html"
    code, out, err = run(["view", short_trial, "--html", html_path], capsys)
    assert code == 2
    assert "MeshCat is not installed: pip install 'limbmodel[viz]'" in err
    assert out == "" and not html_path.exists()
    # The live viewer fails the same way, before starting anything.
    code, _, err = run(["view", short_trial, "--quiet"], capsys)
    assert code == 2 and "pip install 'limbmodel[viz]'" in err


def _listening_addresses(port: int) -> set[str]:
    """Local addresses (hex, as in /proc/net/tcp*) of the sockets listening on ``port``."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if os.path.exists(table):
            for line in Path(table).read_text().splitlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                address, _, hex_port = local.partition(":")
                if state == "0A" and int(hex_port, 16) == port:
                    found.add(address)
    return found


def test_live_view_serves_on_localhost_until_ctrl_c_then_stops_the_server(short_trial: Path, capsys, monkeypatch):
    seen = {}
    real_serve = viz.serve_until_interrupted

    def serve_then_ctrl_c(server: viz.MeshcatServer) -> None:
        seen["server"] = server
        assert server.process.poll() is None
        with urllib.request.urlopen(server.web_url, timeout=10) as page:
            assert page.status == 200 and b"MeshCat" in page.read()
        port = int(re.fullmatch(r"http://127\.0\.0\.1:(\d+)/static/", server.web_url).group(1))
        if os.path.exists("/proc/net/tcp"):
            assert _listening_addresses(port) == {"0100007F"}  # 127.0.0.1 only, not every interface
        threading.Timer(0.3, _thread.interrupt_main).start()  # Ctrl-C
        real_serve(server)

    monkeypatch.setattr(viz, "serve_until_interrupted", serve_then_ctrl_c)
    try:
        code, out, err = run(["view", short_trial, "--forces"], capsys)
    finally:
        if "server" in seen and seen["server"].process.poll() is None:
            seen["server"].close()
    assert code == 0, err
    assert out.splitlines() == [seen["server"].web_url]
    assert "press Ctrl-C" in err
    assert seen["server"].process.poll() is not None


def test_scene_recorder_matches_the_meshcat_server(short_trial: Path):
    """The server-free HTML export holds the same commands as MeshCat's own static_html()."""
    trial = read_trial(short_trial)
    limb, motion, forces = viz.solve_trial(trial, with_forces=True)

    class Tee:
        def __init__(self, *windows):
            self.windows = windows

        def send(self, command):
            for w in self.windows:
                w.send(command)

    recorder = viz.SceneRecorder()
    with viz.MeshcatServer() as server:
        tee = meshcat.Visualizer(window=Tee(recorder, server.visualizer.window))
        viz.build_scene(tee, limb, trial, motion, forces, fps=100.0, mesh_dir=meshes.human_mesh_dir())
        served = server.visualizer.static_html()
    assert server.process.poll() is not None
    assert scene_commands(recorder.get_scene()) == scene_commands(served)
    assert len(scene_commands(served)) > 20


def test_server_exits_when_limbmodel_goes_away():
    """The server ends when its stdin closes, as it does when limbmodel dies, even killed."""
    with viz.MeshcatServer() as server:
        assert server.process.poll() is None
        server.process.stdin.close()
        assert server.process.wait(timeout=20) == 0


@pytest.mark.parametrize(
    ("launcher", "message"),
    [
        ("import sys; print('no meshcat here', file=sys.stderr); sys.exit(3)", r"exited with code 3:\nno meshcat here"),
        ("import time; time.sleep(60)", r"did not start within 0.5 s"),
    ],
)
def test_server_failure_is_reported_and_the_process_stopped(launcher: str, message: str, monkeypatch):
    started = []
    real_popen = subprocess.Popen

    def recording_popen(*args, **kwargs):
        started.append(real_popen(*args, **kwargs))
        return started[-1]

    monkeypatch.setattr(viz, "_SERVER_LAUNCHER", launcher)
    monkeypatch.setattr(viz.subprocess, "Popen", recording_popen)
    with pytest.raises(viz.ViewerError, match=message):
        viz.MeshcatServer(timeout_s=0.5)
    assert len(started) == 1 and started[0].poll() is not None


def _chromium() -> str | None:
    return next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)


def _screenshot(html_path: Path, shot: Path, profile: Path) -> np.ndarray:
    """Render ``html_path`` in headless Chromium into ``shot`` (800 x 600); its pixels (N, 3), RGB 0..255."""
    from PIL import Image

    argv = [
        _chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-quic",
        "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
        f"--user-data-dir={profile}", f"--screenshot={shot}", "--window-size=800,600",
        "--virtual-time-budget=3000", html_path.as_uri(),
    ]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        log, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert shot.exists(), log.decode("utf-8", "replace")[-2000:]
    return np.asarray(Image.open(shot).convert("RGB")).astype(int).reshape(-1, 3)


def _bone_pixels(pixels: np.ndarray) -> int:
    """Pixels of the lit bone colour (cream: red > green > blue, red 15 to 70 above blue); MeshCat's background
    is blue, the joints red (far more red than blue), the torso grey-blue."""
    r, g, b = pixels.T
    return int(((r > 120) & (r >= g) & (g > b) & (r - b >= 15) & (r - b <= 70)).sum())


@pytest.mark.skipif(_chromium() is None, reason="Chromium is not installed (apt-get install chromium)")
@pytest.mark.slow
def test_exported_html_renders_the_arm_meshes_in_headless_chromium(
    short_trial: Path, tmp_path: Path, capsys, monkeypatch
):
    with_meshes, plain = tmp_path / "arm.html", tmp_path / "plain.html"
    code, _, err = run(["view", short_trial, "--html", with_meshes, "--forces", "--quiet"], capsys)
    assert code == 0, err
    pixels = _screenshot(with_meshes, tmp_path / "arm.png", tmp_path / "profile")
    assert len(np.unique(pixels, axis=0)) > 100  # not blank
    # MeshCat's background is a blue gradient (red < blue); the bones (cream) and joints (red) are warm.
    warm = (pixels[:, 0] > 150) & (pixels[:, 0] > pixels[:, 2] + 20)
    assert warm.sum() > 2000, f"only {warm.sum()} arm-coloured pixels in {tmp_path / 'arm.png'}"
    # The same view with primitive bones: the meshes, thicker than the cylinders, show far more bone.
    monkeypatch.setattr(viz, "human_mesh_dir", lambda: None)
    code, _, err = run(["view", short_trial, "--html", plain, "--forces", "--quiet"], capsys)
    assert code == 0, err
    plain_pixels = _screenshot(plain, tmp_path / "plain.png", tmp_path / "profile")
    bone, plain_bone = _bone_pixels(pixels), _bone_pixels(plain_pixels)
    assert bone > 1.5 * plain_bone > 0, f"{bone} bone pixels with meshes, {plain_bone} without"


def tiled_trial(path: Path, repeats: int) -> Path:
    """The demo trial played forwards, backwards, forwards ... ``repeats`` times (a continuous path), at 100 Hz."""
    rows = demo_rows(n=None)
    played = [r for i in range(repeats) for r in (rows if i % 2 == 0 else rows[::-1])]
    for k, row in enumerate(played):
        played[k] = [f"{0.01 * k:.4f}", *row[1:]]
    return write_rows(path, played)


@pytest.mark.slow
@pytest.mark.slow
def test_a_long_trial_is_decimated_and_its_html_stays_under_10_MB(tmp_path: Path, capsys):
    trial_path = tiled_trial(tmp_path / "long.csv", repeats=12)  # 10 668 samples, 107 s
    html_path = tmp_path / "long.html"
    code, _, err = run(["view", trial_path, "--html", html_path, "--forces"], capsys)
    assert code == 0, err
    assert "showing one sample in 6 of 10668 (at most 2000 frames; see --max-frames)" in err
    html = html_path.read_text()
    assert html_path.stat().st_size < 10e6
    commands = scene_commands(html)
    (anim,) = [c for c in commands if c["type"] == "set_animation"]
    fps = [a["clip"]["fps"] for a in anim["animations"]]
    assert fps == pytest.approx([100.0 / 6] * len(fps))  # still real time
    tracks = animation_tracks(commands)
    trial = read_trial(trial_path)
    assert len(tracks[f"{BONES}/humerus"][".position"]) == len(range(0, 10668, 6)) == 1778
    assert overlay_times(html) == pytest.approx(trial.t_s[::6], abs=5e-4)
    # The shown frames are the samples 0, 6, 12 ...: the wrist sits at their r1.
    np.testing.assert_allclose(np.array(tracks[f"{VISUALS}/wrist_z_link_0"][".position"]), trial.r1_m[::6], atol=1e-9)


def test_max_frames_decimates_and_a_bad_value_exits_2(short_trial: Path, tmp_path: Path, capsys):
    code, _, err = run(["view", short_trial, "--html", tmp_path / "a.html", "--max-frames", "10"], capsys)
    assert code == 0, err
    assert "showing one sample in 3 of 30" in err
    html = (tmp_path / "a.html").read_text()
    assert len(animation_tracks(scene_commands(html))[f"{BONES}/ulna"][".position"]) == 10
    assert overlay_times(html) == pytest.approx(read_trial(short_trial).t_s[::3], abs=5e-4)
    code, _, err = run(["view", short_trial, "--html", tmp_path / "b.html", "--max-frames", "1"], capsys)
    assert code == 2 and "--max-frames must be a whole number of at least 2, got 1" in err
    assert not (tmp_path / "b.html").exists()
