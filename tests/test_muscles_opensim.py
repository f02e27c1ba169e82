"""The muscles in OpenSim: the exported model's path actuators have the package's lengths and moment arms.

Checked with OpenSim itself (skipped without the ``opensim`` package): each path actuator's length,
frame by frame along the demo motion, against :class:`limbmodel.muscles.geometry.MuscleGeometry` to 1e-9 m;
and OpenSim's ``computeMomentArm`` on the open tree (the loop constraints removed) against R = −∂L/∂q.
Also the command line ``analyze --muscles`` and ``export-opensim --muscles``.
"""

from __future__ import annotations

import csv
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from physics import sub_motion

from limbmodel import cli
from limbmodel.interop import build_osim
from limbmodel.io.demo import demo_trial_path
from limbmodel.muscles.geometry import MuscleGeometry
from limbmodel.muscles.muscleset import default_muscles
from limbmodel.names import COORDINATES


@pytest.fixture(scope="module")
def osim():
    osim = pytest.importorskip("opensim", reason="OpenSim is not importable", exc_type=ImportError)
    osim.Logger.removeFileSink()
    osim.Logger.setLevelString("warn")
    return osim


@pytest.fixture(scope="module")
def frames(demo_motion):
    return sub_motion(demo_motion, slice(0, None, 37))


def test_a_subjects_muscles_agree_with_opensim(osim, tmp_path, demo_trial):
    """A subject's limb: the exported muscles are carried onto its bones as the analysis carries them."""
    from limbmodel.model.limb import load
    from limbmodel.model.subject import subject_parameters
    from limbmodel.physics.kinematics import solve_displacement

    subject = load(subject_parameters({"upper_arm_scale": 1.08, "forearm_scale": 0.93, "mass_kg": 64.0}))
    motion = solve_displacement(subject, demo_trial.inputs[::60], demo_trial.t_s[::60])
    assert motion.ok.any()
    q = motion.q[motion.ok]
    muscles = default_muscles().for_limb(subject.params)
    model, state = _model(osim, tmp_path, subject)
    ours = MuscleGeometry(subject, muscles).evaluate(q).lengths_m
    forces = model.getForceSet()
    for t in range(len(q)):
        _set_posture(model, state, subject, q[t])
        theirs = [osim.PathActuator.safeDownCast(forces.get(m.name)).getLength(state) for m in muscles]
        assert np.abs(np.array(theirs) - ours[t]).max() < 1e-9
    optimal = [osim.PathActuator.safeDownCast(forces.get(m.name)).getOptimalForce() for m in muscles]
    np.testing.assert_allclose(optimal, muscles.max_forces_N, rtol=1e-12)


def _model(osim, tmp_path, limb, open_tree: bool = False):
    text = build_osim(limb=limb, muscles="default")
    if open_tree:
        text = re.sub(r"<ConstraintSet.*?</ConstraintSet>", "", text, flags=re.S)
    path = tmp_path / ("open.osim" if open_tree else "model.osim")
    path.write_text(text)
    model = osim.Model(str(path))
    return model, model.initSystem()


def _set_posture(model, state, limb, q):
    coords = model.getCoordinateSet()
    for name in COORDINATES:
        coords.get(name).setValue(state, float(q[limb.index(name)]), False)
    model.realizePosition(state)


def test_lengths_agree_with_opensim_along_the_motion(osim, tmp_path, limb, frames):
    muscles = default_muscles()
    model, state = _model(osim, tmp_path, limb)
    ours = MuscleGeometry(limb, muscles).evaluate(frames.q).lengths_m
    forces = model.getForceSet()
    worst = 0.0
    for t in range(len(frames)):
        _set_posture(model, state, limb, frames.q[t])
        theirs = [osim.PathActuator.safeDownCast(forces.get(m.name)).getLength(state) for m in muscles]
        worst = max(worst, float(np.abs(np.array(theirs) - ours[t]).max()))
    assert worst < 1e-9


def test_moment_arms_agree_with_opensim_on_the_open_tree(osim, tmp_path, limb, frames):
    muscles = default_muscles()
    model, state = _model(osim, tmp_path, limb, open_tree=True)
    ours = MuscleGeometry(limb, muscles).evaluate(frames.q[::3]).moment_arms
    forces, coords = model.getForceSet(), model.getCoordinateSet()
    worst = 0.0
    for t in range(len(ours)):
        _set_posture(model, state, limb, frames.q[::3][t])
        for i, m in enumerate(muscles):
            path = osim.PathActuator.safeDownCast(forces.get(m.name)).getGeometryPath()
            for name in ("theta1", "theta2", "theta3", "theta4", "theta5", "theta6", "theta7", "theta8"):
                arm = path.computeMomentArm(state, coords.get(name))
                worst = max(worst, abs(arm - ours[t, i, limb.index(name)]))
    assert worst < 1e-8  # m


def test_exported_actuators_carry_names_and_forces(limb):
    root = ET.fromstring(build_osim(limb=limb, muscles="default"))
    actuators = root.findall(".//ForceSet/objects/PathActuator")
    muscles = default_muscles()
    assert [a.get("name") for a in actuators] == list(muscles.names)
    for a, m in zip(actuators, muscles, strict=True):
        assert float(a.findtext("optimal_force")) == pytest.approx(m.max_isometric_force_N)
        assert len(a.findall(".//PathPoint")) == len(m.points)


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_cli_analyze_muscles_writes_both_files_per_load_scale(tmp_path):
    out = tmp_path / "out"
    code = cli.main(["analyze", str(demo_trial_path()), "--muscles", "--load-scale", "1,1.5", "--out", str(out),
                     "--quiet"])  # fmt: skip
    assert code in (0, 1)  # 1: the demo's three-actuator singular frames
    for name in ("muscles.csv", "forces_muscle_driven.csv", "muscles_k1.5.csv", "forces_muscle_driven_k1.5.csv"):
        assert (out / name).is_file(), name
    rows = _rows(out / "muscles.csv")
    assert len(rows) == 889 and {r["status"] for r in rows} == {"ok"}
    assert {"BIClong_force_N", "BIClong_activation", "BIClong_length_mm", "objective", "iterations"} <= set(rows[0])
    forces = _rows(out / "forces_muscle_driven_k1.5.csv")
    assert list(forces[0])[:2] == ["t_s", "F12x_N"] and list(forces[0])[-1] == "status"


def test_cli_bad_muscle_file_is_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[muscles]]\nname = "X"\nmax_isometric_force_N = 1\npoints = []\n')
    code = cli.main(["analyze", str(demo_trial_path()), "--muscles", str(bad), "--out", str(tmp_path / "o")])
    assert code == cli.EXIT_BAD_INPUT
    assert "bad.toml" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_cli_export_opensim_muscles(tmp_path):
    out = tmp_path / "osim"
    assert cli.main(["export-opensim", "--out", str(out), "--muscles", "--quiet"]) == 0
    root = ET.parse(out / "model.osim").getroot()
    assert len(root.findall(".//PathActuator")) == len(default_muscles())


def test_cli_batch_muscles(tmp_path):
    trial = tmp_path / "t.csv"
    trial.write_text("\n".join(demo_trial_path().read_text().splitlines()[:41]) + "\n")
    out = tmp_path / "batch"
    assert cli.main(["batch", str(trial), "--out", str(out), "--muscles", "--quiet"]) in (0, 1)
    rows = _rows(out / "t" / "muscles.csv")
    assert len(rows) == 40 and {r["status"] for r in rows} == {"ok"}
    assert (out / "t" / "forces_muscle_driven.csv").is_file()
