"""Subject files (TOML): values, defaults, every bad input, the URDF and inertias they give, the CLI.

Also: the tests exercise the installed limbmodel, not a stray copy of the source tree.
"""

from __future__ import annotations

import importlib.metadata
import json
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np
import pinocchio as pin
import pytest

import limbmodel
from limbmodel.cli import main
from limbmodel.errors import LimbModelError, SubjectFormatError
from limbmodel.model.limb import load
from limbmodel.model.params import PAPER
from limbmodel.model.subject import POINTS, SUBJECT_KEYS, read_subject
from limbmodel.model.urdf import build_urdf

REPO = Path(__file__).resolve().parents[1]
DEMO_TRIAL = REPO / "limbmodel" / "data" / "paper_like_trial.csv"
EXAMPLE = """\
mass_kg = 62.0                  # body mass (paper: 75)
upper_arm_mass_fraction = 0.028 # of body mass
forearm_mass_fraction = 0.016   # of body mass
radius_mass_share = 0.5
upper_arm_scale = 0.95          # multiplies r3_AB, r3_AC, r3_2m
forearm_scale = 1.04            # multiplies r7_BD, r7_BE, r7_3m, r15_CD, r15_4m
gravity_m_s2 = 9.81
[points_mm]                     # explicit spec vectors, taken as given (not scaled)
r3_AB = [23.85, 25.19, -297.21]
"""
GYRATION = {"humerus": (0.285, 0.269, 0.158), "radius": (0.276, 0.265, 0.121), "ulna": (0.276, 0.265, 0.121)}


def write(tmp_path: Path, text: str, name: str = "subject.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_empty_file_is_the_paper(tmp_path):
    p = read_subject(write(tmp_path, "# nothing: the paper's subject\n"))
    for name in POINTS:
        np.testing.assert_array_equal(getattr(p, name), getattr(PAPER, name))
    assert (p.m2_kg, p.m3_kg, p.m4_kg, p.gravity_m_s2) == (PAPER.m2_kg, PAPER.m3_kg, PAPER.m4_kg, 9.81)
    assert build_urdf(p) == build_urdf(PAPER)


def test_example_values(tmp_path):
    p = read_subject(write(tmp_path, EXAMPLE))
    assert p.m2_kg == pytest.approx(0.028 * 62.0, abs=1e-15)
    assert p.m3_kg == pytest.approx(0.5 * 0.016 * 62.0, abs=1e-15) and p.m4_kg == p.m3_kg
    np.testing.assert_allclose(p.r3_AB, np.array([23.85, 25.19, -297.21]) * 1e-3, rtol=0, atol=1e-15)  # as given
    for name in ("r3_AC", "r3_2m"):
        np.testing.assert_allclose(getattr(p, name), 0.95 * getattr(PAPER, name), rtol=0, atol=1e-15)
    for name in ("r7_BD", "r7_BE", "r7_3m", "r15_CD", "r15_4m"):
        np.testing.assert_allclose(getattr(p, name), 1.04 * getattr(PAPER, name), rtol=0, atol=1e-15)
    # R_3_4 follows from the new r3_AB - r3_AC: X4 points from J_B to J_C
    e = (p.r3_AB - p.r3_AC) / np.linalg.norm(p.r3_AB - p.r3_AC)
    np.testing.assert_allclose(p.elbow_rotation[:, 0], -e, atol=1e-14)
    assert not np.allclose(p.elbow_rotation, PAPER.elbow_rotation, atol=1e-3)


def test_radius_mass_share_splits_the_forearm(tmp_path):
    p = read_subject(write(tmp_path, "mass_kg = 80\nforearm_mass_fraction = 0.02\nradius_mass_share = 0.6\n"))
    assert p.m3_kg == pytest.approx(0.6 * 0.02 * 80, abs=1e-14)
    assert p.m4_kg == pytest.approx(0.4 * 0.02 * 80, abs=1e-14)


def test_load_builds_the_subject_with_de_leva_inertias(tmp_path):
    """Masses, mass centres and inertias in Pinocchio follow the subject: I = m (k L)², L the scaled bone."""
    path = write(tmp_path, "mass_kg = 70\nupper_arm_scale = 1.1\nforearm_scale = 0.9\nradius_mass_share = 0.45\n")
    p = read_subject(path)
    for limb in (load(params=p), load(path), limbmodel.load(params=limbmodel.read_subject(path))):
        model = limb.model
        lengths = {"humerus": np.linalg.norm(1.1 * PAPER.r3_AB), "radius": np.linalg.norm(0.9 * PAPER.r7_BE),
                   "ulna": np.linalg.norm(0.9 * PAPER.r15_CD)}  # fmt: skip
        bodies = {"humerus": ("theta3", p.m2_kg, 1.1 * PAPER.r3_2m), "radius": ("theta6", p.m3_kg, 0.9 * PAPER.r7_3m),
                  "ulna": ("theta8", p.m4_kg, 0.9 * PAPER.r15_4m)}  # fmt: skip
        for body, (joint, mass, com) in bodies.items():
            inertia = model.inertias[model.getJointId(joint)]
            assert inertia.mass == pytest.approx(mass, abs=1e-14)
            np.testing.assert_allclose(inertia.lever, com, atol=1e-14)
            expected = np.diag([mass * (k * lengths[body]) ** 2 for k in GYRATION[body]])
            np.testing.assert_allclose(inertia.inertia, expected, rtol=1e-12, atol=1e-16)
        assert np.allclose(model.gravity.linear, [0, 0, -9.81])


def test_load_rejects_something_else():
    with pytest.raises(LimbModelError, match="LimbParameters or the path"):
        load(params=75.0)


BAD = {
    "unknown key": ("mass = 62\n", "mass", "valid keys are mass_kg, upper_arm_mass_fraction"),
    "unknown point": ("[points_mm]\nr3_AX = [1, 2, 3]\n", "points_mm.r3_AX", "valid points are r3_AB"),
    "zero mass": ("mass_kg = 0\n", "mass_kg", "must be positive"),
    "negative mass": ("mass_kg = -62\n", "mass_kg", "must be positive"),
    "zero scale": ("forearm_scale = 0.0\n", "forearm_scale", "must be positive"),
    "negative scale": ("upper_arm_scale = -1\n", "upper_arm_scale", "must be positive"),
    "fraction of 1": ("upper_arm_mass_fraction = 1.0\n", "upper_arm_mass_fraction", "strictly between 0 and 1"),
    "fraction of 0": ("forearm_mass_fraction = 0\n", "forearm_mass_fraction", "strictly between 0 and 1"),
    "share above 1": ("radius_mass_share = 1.5\n", "radius_mass_share", "strictly between 0 and 1"),
    "nan": ("mass_kg = nan\n", "mass_kg", "finite"),
    "inf": ("gravity_m_s2 = inf\n", "gravity_m_s2", "finite"),
    "negative gravity": ("gravity_m_s2 = -9.81\n", "gravity_m_s2", "zero or positive"),
    "string": ('mass_kg = "62"\n', "mass_kg", "must be a number"),
    "boolean": ("forearm_scale = true\n", "forearm_scale", "must be a number"),
    "2-vector": ("[points_mm]\nr7_BE = [1.0, 2.0]\n", "points_mm.r7_BE", "3 finite numbers"),
    "vector of text": ('[points_mm]\nr7_BE = [1.0, "2", 3.0]\n', "points_mm.r7_BE", "3 finite numbers"),
    "vector with nan": ("[points_mm]\nr7_BE = [1.0, nan, 3.0]\n", "points_mm.r7_BE", "3 finite numbers"),
    "scalar point": ("[points_mm]\nr7_BE = 280.0\n", "points_mm.r7_BE", "3 finite numbers"),
    "points not a table": ("points_mm = 3\n", "points_mm", "must be a table"),
    "zero bone": ("[points_mm]\nr15_CD = [0, 0, 0]\n", "points_mm.r15_CD", "must not be zero"),
    "no elbow axis": ("[points_mm]\nr3_AB = [1, 2, -300]\nr3_AC = [1, 2, -300]\n", "points_mm.r3_AB", "elbow axis"),
    "syntax error": ("mass_kg = 62\nforearm_scale = = 1\n", None, "line 2"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_subject_is_a_clear_error(tmp_path, case):
    text, key, message = BAD[case]
    path = write(tmp_path, text)
    with pytest.raises(SubjectFormatError, match=message) as info:
        read_subject(path)
    assert str(path) in str(info.value) and info.value.key == key
    if key is not None:
        assert f"key '{key}'" in str(info.value)


def test_unknown_key_lists_every_valid_key(tmp_path):
    with pytest.raises(SubjectFormatError) as info:
        read_subject(write(tmp_path, "height_m = 1.8\n"))
    for key in (*SUBJECT_KEYS, *POINTS, "[points_mm]"):
        assert key in str(info.value)


def test_missing_subject_file(tmp_path):
    with pytest.raises(SubjectFormatError, match="no such subject file"):
        read_subject(tmp_path / "nobody.toml")


@pytest.mark.parametrize("command", ["analyze", "demo", "view", "model"])
def test_cli_bad_subject_exits_2_and_writes_nothing(tmp_path, capsys, command):
    subject = write(tmp_path, "mass_kg = 62\nbogus = 1\n")
    out = tmp_path / "out"
    argv = {
        "analyze": ["analyze", str(DEMO_TRIAL), "--out", str(out)],
        "demo": ["demo", "--out", str(out)],
        "view": ["view", "--html", str(out / "x.html")],
        "model": ["model", "--urdf", str(out / "x.urdf")],
    }[command]
    assert main([*argv, "--subject", str(subject)]) == 2
    err = capsys.readouterr().err
    assert f"{subject}, key 'bogus': unknown key; valid keys are mass_kg" in err and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())


def test_model_command_writes_the_urdf_atomically_and_refuses_to_replace_it(tmp_path, capsys):
    subject = write(tmp_path, EXAMPLE)
    urdf = tmp_path / "subject.urdf"
    assert main(["model", "--subject", str(subject), "--urdf", str(urdf)]) == 0
    out = capsys.readouterr().out
    p = read_subject(subject)
    assert urdf.read_text() == build_urdf(p)
    assert f"humerus (m2): {p.m2_kg:.6g} kg, length |r3_AB| {np.linalg.norm(p.r3_AB) * 1e3:.6g} mm" in out
    assert f"radius (m3): {p.m3_kg:.6g} kg, length |r7_BE| {np.linalg.norm(p.r7_BE) * 1e3:.6g} mm" in out
    assert f"ulna (m4): {p.m4_kg:.6g} kg, length |r15_CD| {np.linalg.norm(p.r15_CD) * 1e3:.6g} mm" in out
    model = pin.buildModelFromUrdf(str(urdf))
    assert model.inertias[model.getJointId("theta3")].mass == pytest.approx(p.m2_kg, abs=1e-12)
    assert [f.name for f in tmp_path.iterdir() if f.name.startswith(".")] == []  # no temporary file left

    urdf.write_text("keep me")
    assert main(["model", "--subject", str(subject), "--urdf", str(urdf)]) == 2
    assert "pass --overwrite" in capsys.readouterr().err and urdf.read_text() == "keep me"
    assert main(["model", "--subject", str(subject), "--urdf", str(urdf), "--overwrite"]) == 0
    assert urdf.read_text() == build_urdf(p)


def test_model_command_without_subject_prints_the_paper(capsys):
    assert main(["model"]) == 0
    assert f"humerus (m2): {PAPER.m2_kg:.6g} kg" in capsys.readouterr().out


def test_short_subject_cannot_reach_the_wrist_path(tmp_path):
    """Frames beyond the subject's reach |r3_AB| + |r7_BE| are 'unreachable', with no numbers."""
    subject = write(tmp_path, "upper_arm_scale = 0.68\nforearm_scale = 0.68\n")
    p = read_subject(subject)
    out = tmp_path / "out"
    assert main(["analyze", str(DEMO_TRIAL), "--subject", str(subject), "--out", str(out), "--quiet"]) == 1
    d = np.genfromtxt(out / "displacement.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    t = np.genfromtxt(DEMO_TRIAL, delimiter=",", names=True)
    distance = np.sqrt(t["r1x_mm"] ** 2 + t["r1y_mm"] ** 2 + t["r1z_mm"] ** 2) * 1e-3
    beyond = distance > np.linalg.norm(p.r3_AB) + np.linalg.norm(p.r7_BE)
    assert 0 < beyond.sum() < len(beyond)
    assert (d["status"][beyond] == "unreachable").all()
    assert np.isnan(d["theta1_deg"][beyond]).all() and np.isnan(d["hD_mm"][beyond]).all()
    f3 = np.genfromtxt(out / "forces_three_actuator.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert (f3["status"][beyond] != "ok").all() and np.isnan(f3["F12x_N"][beyond]).all()


def test_viewer_solves_the_subject(tmp_path):
    from limbmodel.io.trial import read_trial
    from limbmodel.viz.meshcat_view import solve_trial

    p = read_subject(write(tmp_path, "forearm_scale = 1.02\n"))
    trial = read_trial(DEMO_TRIAL)
    limb, motion, _ = solve_trial(trial, False, params=p)
    assert limb.params is p and motion.ok[:20].all()
    assert motion.q[0] != pytest.approx(solve_trial(trial, False)[1].q[0], abs=1e-6)


def _file_url_path(url: str) -> Path:
    return Path(unquote(urlparse(url).path)).resolve()


def test_tests_exercise_the_installed_package():
    """limbmodel must be imported from where it is installed, not from a source tree on sys.path.

    An editable install imports from its source directory; any other install from site-packages.
    Plain ``pytest`` keeps the current directory off sys.path; ``python -m pytest`` puts it on.
    """
    imported = Path(limbmodel.__file__).resolve().parent
    # An installer writes INSTALLER (pip, uv...); a source tree's limbmodel.egg-info is no install.
    installed = [d for d in importlib.metadata.distributions(name="limbmodel") if d.read_text("INSTALLER")]
    if not installed:
        pytest.fail(f"limbmodel is imported from {imported} but is not installed: pip install it first")
    dist = installed[0]
    direct = json.loads(dist.read_text("direct_url.json") or "{}")
    if direct.get("dir_info", {}).get("editable"):
        expected = _file_url_path(direct["url"]) / "limbmodel"
        how = f"an editable install of {expected.parent}"
    else:
        expected = Path(dist.locate_file("limbmodel")).resolve()
        how = f"installed (not editable) at {expected}"
    assert imported == expected, (
        f"limbmodel was imported from {imported}, but the installed distribution is {how}: "
        "run plain `pytest` (not `python -m pytest`) so the tests exercise the installed package"
    )
    assert dist.version == limbmodel.__version__
