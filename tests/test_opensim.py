"""The OpenSim export: the model OpenSim loads is the package's limb, and its motion closes the loops.

Checked with OpenSim itself (the ``opensim`` package of the ``test`` extra; those tests skip
without it): every body's pose against Pinocchio's at random postures, the subject's masses,
the exported motion's loop errors, and OpenSim's AssemblySolver, with the three inputs locked
and started from a perturbed posture, against :func:`limbmodel.solve_displacement` on a trial
made here (the demo trial's inputs, smoothly perturbed). The file formats and the command line
are checked without OpenSim.
"""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import limbmodel
from limbmodel import cli
from limbmodel.interop import MODEL_FILE, MOTION_FILE, build_osim, export_opensim, motion_table
from limbmodel.interop.opensim import BONES, LINK_MASS_KG
from limbmodel.io.trial import Trial
from limbmodel.model.limb import LOOP_CUTS, load
from limbmodel.names import COORDINATES, INPUTS, TRANSLATIONS

LOOP_TOL = 1e-8
ASSEMBLY_TOL = 1e-8

# OpenSim body -> the Pinocchio frame it must coincide with.
BODY_FRAMES = {
    "humerus": "humerus",
    "radius": "radius",
    "ulna": "ulna",
    "loop2_ulna": "loop2_ulna",
    "wrist_plane": "wrist_plane_link",
    "loop1_robot": "loop1_robot",
}


@pytest.fixture(scope="module")
def osim():
    osim = pytest.importorskip(
        "opensim", reason="OpenSim is not importable: pip install opensim (the test extra)", exc_type=ImportError
    )
    osim.Logger.removeFileSink()  # OpenSim would write opensim.log into the working directory
    osim.Logger.setLevelString("warn")
    return osim


def _trial(t_s: np.ndarray, inputs: np.ndarray, r1z_m: float = 0.0) -> Trial:
    n = len(t_s)
    r1 = np.column_stack([inputs[:, 0], inputs[:, 1], np.full(n, r1z_m)])
    return Trial(None, t_s, r1, inputs[:, 2].copy(), np.zeros((n, 3)), np.zeros((n, 3)))


@pytest.fixture(scope="module")
def unseen_trial(demo_trial):
    """A trial no file holds: every 20th demo frame, inputs perturbed smoothly (±8 mm, ±6 mm, ±4°)."""
    t = demo_trial.t_s[::20]
    phase = 2 * np.pi * t / t[-1]
    inputs = demo_trial.inputs[::20] + np.column_stack(
        [8e-3 * np.sin(1.5 * phase), -6e-3 * np.sin(phase + 0.3), np.deg2rad(4.0) * np.sin(2 * phase)]
    )
    return _trial(t, inputs)


@pytest.fixture(scope="module")
def unseen_motion(unseen_trial):
    motion = limbmodel.solve_displacement(load(), unseen_trial.inputs, unseen_trial.t_s)
    assert motion.ok.sum() >= 40
    return motion


@pytest.fixture(scope="module")
def exported(tmp_path_factory, unseen_trial):
    out = tmp_path_factory.mktemp("opensim")
    result = export_opensim(out, unseen_trial)
    assert result.frames_omitted == 0
    return result


def _set(model, state, values: dict[str, float]) -> None:
    coords = model.getCoordinateSet()
    for name, value in values.items():
        coords.get(name).setValue(state, float(value), False)


def _pose(frame, state) -> tuple[np.ndarray, np.ndarray]:
    x = frame.getTransformInGround(state)
    rot = np.array([[x.R().get(i, j) for j in range(3)] for i in range(3)])
    return rot, np.array([x.p().get(i) for i in range(3)])


def _qerr(state) -> float:
    return max(abs(state.getQErr().get(i)) for i in range(state.getNQErr()))


def _cut_error(osim, model, state) -> float:
    """Largest mismatch of the welded cut frames (LOOP_CUTS), m or rad (rotation: max-abs of R1ᵀR2 − I)."""
    worst = 0.0
    for weld, (_, frame1, body2) in zip(("loop1", "loop2"), LOOP_CUTS, strict=True):
        cut1 = osim.PhysicalFrame.safeDownCast(model.getComponent(f"/constraintset/{weld}/{frame1}"))
        r1, p1 = _pose(cut1, state)
        r2, p2 = _pose(model.getBodySet().get(body2), state)
        worst = max(worst, np.abs(p1 - p2).max(), np.abs(r1.T @ r2 - np.eye(3)).max())
    return worst


# --- with OpenSim -------------------------------------------------------------------------------


def test_opensim_places_every_body_where_pinocchio_does(osim, tmp_path):
    """Names, signs, axes and offsets: all bodies agree with the package's frames at random postures."""
    limb = load()
    path = tmp_path / MODEL_FILE
    path.write_text(build_osim(limb=limb))
    model = osim.Model(str(path))
    state = model.initSystem()
    assert sorted(model.getCoordinateSet().get(i).getName() for i in range(15)) == sorted(COORDINATES)
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, limb.nq)
        _set(model, state, {c: q[limb.index(c)] for c in COORDINATES})
        model.realizePosition(state)
        for body, frame in BODY_FRAMES.items():
            rot, pos = _pose(model.getBodySet().get(body), state)
            expected = limb.frame_placement(q, frame)
            np.testing.assert_allclose(rot, expected.rotation, atol=1e-12, err_msg=body)
            np.testing.assert_allclose(pos, expected.translation, atol=1e-12, err_msg=body)


def test_subject_masses_centres_and_inertias_reach_opensim(osim, tmp_path):
    """A subject other than the paper's: OpenSim's bodies carry the Pinocchio model's bone inertias."""
    params = limbmodel.LimbParameters(operator_mass_kg=62.0, upper_arm_fraction=0.03)
    limb = load(params)
    path = tmp_path / MODEL_FILE
    path.write_text(build_osim(params))
    model = osim.Model(str(path))
    state = model.initSystem()
    expected = {"humerus": params.m2_kg, "radius": params.m3_kg, "ulna": params.m4_kg}
    for bone in BONES:
        body = model.getBodySet().get(bone)
        inertia = limb.model.inertias[limb.model.frames[limb.model.getFrameId(bone)].parentJoint]
        assert body.getMass() == pytest.approx(expected[bone], rel=1e-15)
        com = body.getMassCenter()
        np.testing.assert_allclose([com.get(i) for i in range(3)], inertia.lever, atol=1e-15)
        moments, products = body.getInertia().getMoments(), body.getInertia().getProducts()
        np.testing.assert_allclose([moments.get(i) for i in range(3)], np.diag(inertia.inertia), rtol=1e-14)
        np.testing.assert_allclose([products.get(i) for i in range(3)], 0.0, atol=1e-15)
    links = model.getBodySet().getSize() - len(BONES)
    assert model.getTotalMass(state) == pytest.approx(sum(expected.values()) + links * LINK_MASS_KG, rel=1e-14)


def test_default_posture_is_closed_and_dynamics_is_defined(osim, tmp_path):
    """The coordinates' defaults close both loops; the links' small masses make forward dynamics finite."""
    path = tmp_path / MODEL_FILE
    path.write_text(build_osim())
    model = osim.Model(str(path))
    state = model.initSystem()
    model.realizePosition(state)
    assert _qerr(state) < LOOP_TOL
    assert _cut_error(osim, model, state) < LOOP_TOL
    model.realizeAcceleration(state)
    udot = [state.getUDot().get(i) for i in range(state.getNU())]
    assert len(udot) == 15 and np.all(np.isfinite(udot))


def test_exported_motion_closes_both_loops_in_opensim(osim, exported, unseen_motion):
    """Each row of motion.mot, read and converted to radians by OpenSim, satisfies the two welds."""
    model = osim.Model(str(exported.model_path))
    state = model.initSystem()
    storage = osim.Storage(str(exported.motion_path))
    assert storage.isInDegrees()
    model.getSimbodyEngine().convertDegreesToRadians(storage)
    labels = [storage.getColumnLabels().get(i) for i in range(storage.getColumnLabels().getSize())]
    assert labels == ["time", *COORDINATES]
    assert storage.getSize() == int(unseen_motion.ok.sum())
    for row in range(storage.getSize()):
        data = storage.getStateVector(row).getData()
        values = dict(zip(COORDINATES, (data.get(i) for i in range(data.getSize())), strict=True))
        k = np.flatnonzero(unseen_motion.ok)[row]
        np.testing.assert_allclose(list(values.values()), [unseen_motion[c][k] for c in COORDINATES], atol=1e-13)
        _set(model, state, values)
        model.realizePosition(state)
        assert _qerr(state) < LOOP_TOL, f"row {row}"
        assert _cut_error(osim, model, state) < LOOP_TOL, f"row {row}"


def test_assembly_solver_reproduces_the_displacement(osim, exported, unseen_motion):
    """OpenSim's AssemblySolver, inputs locked, from a perturbed posture, lands on the package's solution."""
    model = osim.Model(str(exported.model_path))
    state = model.initSystem()
    coords = model.getCoordinateSet()
    solver = osim.AssemblySolver(model, osim.SimTKArrayCoordinateReference())
    solver.setAccuracy(1e-10)
    rng = np.random.default_rng(3)
    for k in np.flatnonzero(unseen_motion.ok):
        solution = {c: float(unseen_motion[c][k]) for c in COORDINATES}
        for c in INPUTS:
            coords.get(c).setLocked(state, False)
        kick = {c: (5e-4 if c in TRANSLATIONS else 0.03) * rng.uniform(-1, 1) for c in COORDINATES if c not in INPUTS}
        _set(model, state, {c: v + kick.get(c, 0.0) for c, v in solution.items()})
        for c in INPUTS:
            coords.get(c).setLocked(state, True)
        model.realizePosition(state)
        assert _qerr(state) > 1e-4  # really perturbed
        solver.assemble(state)
        got = np.array([coords.get(c).getValue(state) for c in COORDINATES])
        np.testing.assert_allclose(got, list(solution.values()), rtol=0, atol=ASSEMBLY_TOL, err_msg=f"frame {k}")


# --- without OpenSim ----------------------------------------------------------------------------


def test_model_file_names_the_package_coordinates_and_cut_frames():
    root = ET.fromstring(build_osim())
    names = [c.get("name") for c in root.iter("Coordinate")]
    assert sorted(names) == sorted(COORDINATES)
    welds = {w.get("name"): w for w in root.iter("WeldConstraint")}
    assert sorted(welds) == ["loop1", "loop2"]
    # The welds join the package's cut frames, in LOOP_CUTS order: frame1 on the ground / radius.
    for weld, (_, frame1, frame2) in zip(welds.values(), LOOP_CUTS, strict=True):
        assert weld.findtext("socket_frame1") == frame1
        assert weld.findtext("socket_frame2") == f"/bodyset/{frame2}"


def test_loop1_ground_frame_is_raised_by_the_trials_r1z():
    limb = load(r1z_m=0.0125)
    root = ET.fromstring(build_osim(limb=limb))
    frame = next(f for f in root.iter("PhysicalOffsetFrame") if f.get("name") == "loop1_ground")
    assert [float(x) for x in frame.findtext("translation").split()] == [0.0, 0.0, 0.0125]


def test_motion_file_is_opensim_storage_in_degrees_and_metres(unseen_motion):
    text, omitted = motion_table(unseen_motion)
    head, body = text.split("endheader\n")
    assert head.splitlines() == ["motion", "version=1", f"nRows={int(unseen_motion.ok.sum())}", "nColumns=16",
                                 "inDegrees=yes"]  # fmt: skip
    lines = body.splitlines()
    assert lines[0].split("\t") == ["time", *COORDINATES]
    table = np.array([[float(x) for x in line.split("\t")] for line in lines[1:]])
    ok = unseen_motion.ok
    assert omitted == int((~ok).sum())
    np.testing.assert_array_equal(table[:, 0], unseen_motion.t_s[ok])
    for j, c in enumerate(COORDINATES, start=1):
        expected = unseen_motion[c][ok] if c in TRANSLATIONS else np.rad2deg(unseen_motion[c][ok])
        np.testing.assert_array_equal(table[:, j], expected, err_msg=c)


def test_frames_that_do_not_solve_are_left_out_with_a_warning(tmp_path, unseen_trial):
    inputs = unseen_trial.inputs[:6].copy()
    inputs[3, 0] = 2.0  # 2 m from the shoulder: out of reach
    trial = _trial(unseen_trial.t_s[:6], inputs)
    with pytest.warns(UserWarning, match="1 of 6 frames did not solve"):
        result = export_opensim(tmp_path, trial)
    assert (result.frames_written, result.frames_omitted) == (5, 1)
    lines = result.motion_path.read_text().split("endheader\n")[1].splitlines()[1:]
    assert [float(line.split("\t")[0]) for line in lines] == [t for i, t in enumerate(trial.t_s) if i != 3]


def _demo_slice(tmp_path: Path, rows: int = 5) -> Path:
    lines = limbmodel.demo_trial_path().read_text().splitlines()[: rows + 1]
    path = tmp_path / "trial.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_cli_exports_model_and_motion_and_keeps_existing_files(tmp_path, capsys):
    trial, out = _demo_slice(tmp_path), tmp_path / "out"
    assert cli.main(["export-opensim", str(trial), "--out", str(out)]) == cli.EXIT_OK
    assert sorted(p.name for p in out.iterdir()) == [MODEL_FILE, MOTION_FILE]
    assert "nRows=5" in (out / MOTION_FILE).read_text()
    before = (out / MODEL_FILE).read_bytes()
    assert cli.main(["export-opensim", str(trial), "--out", str(out)]) == cli.EXIT_BAD_INPUT
    assert "--overwrite" in capsys.readouterr().err
    assert (out / MODEL_FILE).read_bytes() == before
    assert cli.main(["export-opensim", str(trial), "--out", str(out), "--overwrite"]) == cli.EXIT_OK


def test_cli_without_a_trial_writes_the_model_only(tmp_path):
    out = tmp_path / "out"
    assert cli.main(["export-opensim", "--out", str(out)]) == cli.EXIT_OK
    assert [p.name for p in out.iterdir()] == [MODEL_FILE]


def test_cli_reports_unsolved_frames_with_exit_1(tmp_path, capsys):
    trial = _demo_slice(tmp_path)
    lines = trial.read_text().splitlines()
    fields = lines[3].split(",")
    fields[1] = "2000"  # r1x_mm: out of reach
    lines[3] = ",".join(fields)
    trial.write_text("\n".join(lines) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the CLI reports the count itself, no Python warning leaks
        code = cli.main(["export-opensim", str(trial), "--out", str(tmp_path / "out")])
    assert code == cli.EXIT_FRAMES_FAILED
    assert "1 frames did not solve" in capsys.readouterr().err
    assert "nRows=4" in (tmp_path / "out" / MOTION_FILE).read_text()


def test_cli_bad_trial_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,r1x_mm\n0,1\n")
    out = tmp_path / "out"
    assert cli.main(["export-opensim", str(bad), "--out", str(out)]) == cli.EXIT_BAD_INPUT
    assert "limbmodel: error:" in capsys.readouterr().err
    assert not out.exists()


SUBJECT_TOML = "mass_kg = 62.0\nupper_arm_mass_fraction = 0.03\nupper_arm_scale = 0.9\nforearm_scale = 1.1\n"


def test_cli_subject_reaches_the_exported_model_in_opensim(osim, tmp_path):
    """``export-opensim --subject``: OpenSim reads the subject's bone masses and the scaled joint offsets."""
    subject = tmp_path / "s.toml"
    subject.write_text(SUBJECT_TOML)
    params = limbmodel.read_subject(subject)
    trial, out = _demo_slice(tmp_path), tmp_path / "out"
    assert cli.main(["export-opensim", str(trial), "--subject", str(subject), "--out", str(out), "--quiet"]) == 0
    model = osim.Model(str(out / MODEL_FILE))
    model.initSystem()
    expected = {"humerus": params.m2_kg, "radius": params.m3_kg, "ulna": params.m4_kg}
    assert expected["humerus"] == pytest.approx(0.03 * 62.0) and expected["radius"] != limbmodel.PAPER.m3_kg
    for bone, mass in expected.items():
        assert model.getBodySet().get(bone).getMass() == pytest.approx(mass, rel=1e-15)
    offsets = {"humeroradial": params.r3_AB, "humeroulnar": params.r3_AC, "radioulnar": params.r15_CD,
               "wrist": params.r7_BE}  # fmt: skip
    np.testing.assert_allclose(params.r3_AB, 0.9 * limbmodel.PAPER.r3_AB, atol=1e-15)
    for joint, offset in offsets.items():
        frame = osim.PhysicalOffsetFrame.safeDownCast(model.getJointSet().get(joint).getParentFrame())
        translation = frame.get_translation()
        np.testing.assert_allclose([translation.get(i) for i in range(3)], offset, atol=1e-15, err_msg=joint)
    # the motion was solved on the subject's limb: its first frame closes the subject's loops
    motion = limbmodel.solve_displacement(load(params), limbmodel.read_trial(trial).inputs)
    rows = (out / MOTION_FILE).read_text().split("endheader\n")[1].splitlines()
    names, first = rows[0].split("\t"), [float(x) for x in rows[1].split("\t")]
    assert first[names.index("hD")] == pytest.approx(float(motion["hD"][0]), abs=1e-12)
    paper = limbmodel.solve_displacement(load(), limbmodel.read_trial(trial).inputs)
    assert abs(float(paper["hD"][0]) - float(motion["hD"][0])) > 1e-6


def test_cli_export_bad_subject_exits_2_and_writes_nothing(tmp_path, capsys):
    subject = tmp_path / "s.toml"
    subject.write_text("mass_kg = -1\n")
    out = tmp_path / "out"
    assert cli.main(["export-opensim", "--subject", str(subject), "--out", str(out)]) == cli.EXIT_BAD_INPUT
    assert "key 'mass_kg'" in capsys.readouterr().err
    assert not out.exists()


def test_cli_export_help_lists_subject_and_debug(capsys):
    assert cli.main(["export-opensim", "--help"]) == cli.EXIT_OK
    out = capsys.readouterr().out
    assert "--subject" in out and "--debug" in out
