"""The shipped URDF: up to date, read alike by Pinocchio, yourdfpy and MuJoCo, and true to docs/conventions.md.

The conventions' numbers are typed in here again (mm, converted to m) so that these tests do not
trust :mod:`limbmodel.model.params`. Every placement is compared to 1e-9 m and 1e-9 rad.
"""

from __future__ import annotations

from pathlib import Path

import independent as ind
import mujoco
import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from limbmodel.model.params import PAPER
from limbmodel.model.urdf import URDF_NAME, build_urdf, shipped_urdf_paths

TOL = 1e-9  # m and rad
N_SAMPLES = 20

ANGLES = tuple(f"theta{i}" for i in range(1, 13))
TRANSLATIONS = ("hD", "r1x", "r1y")
JOINTS = ANGLES + TRANSLATIONS
# Half-range of the random samples: angles (rad) over a full turn, lengths (m) inside the URDF limits.
SAMPLE_RANGE = {**dict.fromkeys(ANGLES, np.pi), "hD": 0.05, "r1x": 0.5, "r1y": 0.5}

BODIES = ("humerus", "radius", "ulna", "loop1_robot", "loop2_ulna", "loop2_radius")
MASSIVE = {"humerus": "theta3", "radius": "theta6", "ulna": "theta8"}  # link -> the joint that carries it


PAPER_SUBJECT = ind.subject_from_toml("")  # the conventions' numbers, typed in once, in tests/independent.py
R3_AB, R3_AC, R3_2M = PAPER_SUBJECT.r3_AB, PAPER_SUBJECT.r3_AC, PAPER_SUBJECT.r3_2m
R7_BE, R7_3M, R15_4M = PAPER_SUBJECT.r7_BE, PAPER_SUBJECT.r7_3m, PAPER_SUBJECT.r15_4m
SEGMENTS = {  # link -> (mass in kg, mass centre in the link frame)
    "humerus": (PAPER_SUBJECT.m2_kg, R3_2M),
    "radius": (PAPER_SUBJECT.m3_kg, R7_3M),
    "ulna": (PAPER_SUBJECT.m4_kg, R15_4M),
}


# ---------------------------------------------------------------- rotations


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle (rad) of the rotation Ra^T Rb, accurate also near 0."""
    m = Ra.T @ Rb
    sin = 0.5 * np.linalg.norm([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    cos = 0.5 * (np.trace(m) - 1.0)
    return float(np.arctan2(sin, cos))


def assert_placements_close(actual: dict, expected: dict, what: str) -> None:
    """Both dicts map body -> (position (3,), rotation (3, 3)); compare every body of ``expected``."""
    for body, (p_ref, R_ref) in expected.items():
        p, R = actual[body]
        dp = float(np.linalg.norm(np.asarray(p) - p_ref))
        dr = rotation_angle(np.asarray(R), R_ref)
        assert dp < TOL and dr < TOL, f"{what}, {body}: position off by {dp:.3e} m, rotation by {dr:.3e} rad"


# ---------------------------------------------------------------- the tools


URDF_PATH = shipped_urdf_paths()[0]  # the installed package's copy
REPO = Path(__file__).resolve().parents[1]
SHIPPED_PATHS = [REPO / "limbmodel" / "data" / URDF_NAME, REPO / "urdf" / URDF_NAME]
"""The repository's two copies (the tests may run against a non-editable install, elsewhere)."""


def random_coordinates(seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    return {name: float(rng.uniform(-half, half)) for name, half in SAMPLE_RANGE.items()}


SAMPLES = [random_coordinates(seed) for seed in range(N_SAMPLES)]
SAMPLE_IDS = [f"seed{seed}" for seed in range(N_SAMPLES)]


@pytest.fixture(scope="module")
def pin_model() -> pin.Model:
    return pin.buildModelFromUrdf(str(URDF_PATH))


@pytest.fixture(scope="module")
def urdfpy_robot() -> yourdfpy.URDF:
    return yourdfpy.URDF.load(str(URDF_PATH), build_scene_graph=True, load_meshes=False)


@pytest.fixture(scope="module")
def mj_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(URDF_PATH))


def pinocchio_placements(model: pin.Model, coords: dict[str, float], bodies) -> dict:
    q = pin.neutral(model)
    for name, value in coords.items():
        q[model.idx_qs[model.getJointId(name)]] = value
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    out = {}
    for body in bodies:
        m = data.oMf[model.getFrameId(body, pin.FrameType.BODY)]
        out[body] = (m.translation.copy(), m.rotation.copy())
    return out


def yourdfpy_placements(robot: yourdfpy.URDF, coords: dict[str, float], bodies) -> dict:
    robot.update_cfg(coords)
    transforms = {body: robot.get_transform(body) for body in bodies}
    return {body: (t[:3, 3], t[:3, :3]) for body, t in transforms.items()}


def mujoco_placements(model: mujoco.MjModel, coords: dict[str, float], bodies) -> dict:
    data = mujoco.MjData(model)
    for name, value in coords.items():
        data.qpos[model.joint(name).qposadr[0]] = value
    mujoco.mj_kinematics(model, data)
    return {body: (data.body(body).xpos.copy(), data.body(body).xmat.reshape(3, 3).copy()) for body in bodies}


# ---------------------------------------------------------------- 1. shipped files


def test_both_shipped_copies_exist_in_the_expected_places():
    assert all(p.is_file() for p in SHIPPED_PATHS)
    assert (
        URDF_PATH.name == URDF_NAME and URDF_PATH.parent.name == "data" and URDF_PATH.parent.parent.name == "limbmodel"
    )
    assert URDF_PATH.read_text() == SHIPPED_PATHS[0].read_text(), "the installed package's URDF is not the repository's"


@pytest.mark.parametrize("path", SHIPPED_PATHS, ids=lambda p: p.parent.name)
def test_shipped_urdf_is_build_urdf_of_paper(path: Path):
    assert path.read_text() == build_urdf(PAPER), f"{path} is stale: run `python -m limbmodel.model`"


# ---------------------------------------------------------------- 2. the three tools load it


@pytest.mark.parametrize("path", SHIPPED_PATHS, ids=lambda p: p.parent.name)
def test_pinocchio_loads_the_file(path: Path):
    model = pin.buildModelFromUrdf(str(path))
    assert model.nq == model.nv == len(JOINTS)
    kinds = {name: model.joints[model.getJointId(name)].shortname() for name in JOINTS}
    assert all(kinds[n].startswith("JointModelR") for n in ANGLES), kinds
    assert all(kinds[n].startswith("JointModelP") for n in TRANSLATIONS), kinds
    for body in (*BODIES, "loop1_ground"):
        assert model.existFrame(body, pin.FrameType.BODY), body


@pytest.mark.parametrize("path", SHIPPED_PATHS, ids=lambda p: p.parent.name)
def test_yourdfpy_loads_the_file(path: Path):
    robot = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=False)
    assert robot.validate()
    assert robot.base_link == "ground"
    assert sorted(robot.actuated_joint_names) == sorted(JOINTS)
    kinds = {name: robot.joint_map[name].type for name in JOINTS}
    assert kinds == {**dict.fromkeys(ANGLES, "revolute"), **dict.fromkeys(TRANSLATIONS, "prismatic")}
    assert {*BODIES, "loop1_ground"} <= set(robot.link_map)


@pytest.mark.parametrize("path", SHIPPED_PATHS, ids=lambda p: p.parent.name)
def test_mujoco_loads_the_file(path: Path):
    model = mujoco.MjModel.from_xml_path(str(path))
    assert model.nq == model.nv == model.njnt == len(JOINTS)
    hinge, slide = mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE
    kinds = {name: int(model.jnt_type[model.joint(name).id]) for name in JOINTS}
    assert kinds == {**dict.fromkeys(ANGLES, hinge), **dict.fromkeys(TRANSLATIONS, slide)}
    # fusestatic="false": the fixed-joint links survive as bodies of their own.
    for body in (*BODIES, "loop1_ground"):
        assert model.body(body).name == body
    # boundmass: the massless links got the bound, the bones keep the subject's masses.
    masses = {model.body(i).name: float(model.body_mass[i]) for i in range(1, model.nbody)}
    for body, mass in masses.items():
        expected = SEGMENTS[body][0] if body in SEGMENTS else 1e-6
        assert mass == pytest.approx(expected, rel=1e-12), body


# ---------------------------------------------------------------- 3. the three tools agree


def _all_links(robot: yourdfpy.URDF) -> tuple[str, ...]:
    links = tuple(robot.link_map)
    assert set(BODIES) <= set(links)
    return links


@pytest.mark.parametrize("coords", SAMPLES, ids=SAMPLE_IDS)
def test_forward_kinematics_agree_across_tools(coords, pin_model, urdfpy_robot, mj_model):
    links = _all_links(urdfpy_robot)
    reference = pinocchio_placements(pin_model, coords, links)
    assert_placements_close(yourdfpy_placements(urdfpy_robot, coords, links), reference, "yourdfpy vs Pinocchio")
    assert_placements_close(mujoco_placements(mj_model, coords, links), reference, "MuJoCo vs Pinocchio")


def test_forward_kinematics_comparison_is_sensitive(pin_model, mj_model):
    """A perturbed coordinate must be caught, so the agreement above is not vacuous."""
    coords = SAMPLES[0]
    reference = pinocchio_placements(pin_model, coords, BODIES)
    for name in JOINTS:
        moved = mujoco_placements(mj_model, {**coords, name: coords[name] + 1e-7}, BODIES)
        with pytest.raises(AssertionError):
            assert_placements_close(moved, reference, name)


# ---------------------------------------------------------------- 4. the file encodes the conventions' frames


def elbow_rotation() -> np.ndarray:
    """R_3_4 = R_3_13 = A Rz(180°), A the smallest rotation from X onto e = unit(³r_AB − ³r_AC)."""
    return ind.elbow_rotation(R3_AB, R3_AC)


def spec_placements(c: dict[str, float]) -> dict:
    """World placements of the link frames from docs/conventions.md (J_A at the origin), by tests/independent.py."""
    R = ind.frames(PAPER_SUBJECT, c)
    x = ind.bone_points(PAPER_SUBJECT, np.zeros(3), R["3"], R["7"], R["15"])
    J_E, R0_10 = x["E"], R["10"]
    return {
        "loop1_ground": (np.zeros(3), np.eye(3)),
        "humerus": (np.zeros(3), R["3"]),
        "radius": (x["B"], R["7"]),
        "ulna": (x["C"], R["15"]),
        "loop2_ulna": (ind.slider_origin(x["Du"], R["17"], c["hD"]), R["19"]),
        "loop2_radius": (x["Dr"], R["7"]),
        "wrist_z_link": (J_E, R["9"]),
        "wrist_plane_link": (J_E, R0_10),
        "loop1_robot": (J_E - c["r1x"] * R0_10[:, 0] - c["r1y"] * R0_10[:, 1], R0_10),
    }


def test_spec_elbow_rotation_is_as_described():
    """Self-check of the test's own R_3_4: X4 = −e points from J_B to J_C, and Z4 ≈ Z3."""
    R34 = elbow_rotation()
    np.testing.assert_allclose(R34.T @ R34, np.eye(3), atol=1e-15)
    assert np.linalg.det(R34) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(R34[:, 0], (R3_AC - R3_AB) / np.linalg.norm(R3_AC - R3_AB), atol=1e-15)
    # Smallest rotation: A keeps its axis X × e fixed; Z4 tilts from Z3 by the angle between X and e (~15°).
    axis = np.cross([1.0, 0.0, 0.0], R3_AB - R3_AC)
    np.testing.assert_allclose(R34 @ ind.Rz(np.pi) @ axis, axis, atol=1e-15)
    assert np.cos(np.deg2rad(15.0)) < R34[2, 2] < np.cos(np.deg2rad(14.0))


@pytest.mark.parametrize("coords", SAMPLES, ids=SAMPLE_IDS)
def test_pinocchio_frames_follow_the_spec(coords, pin_model):
    expected = spec_placements(coords)
    assert_placements_close(pinocchio_placements(pin_model, coords, expected), expected, "Pinocchio vs spec")


def test_spec_frames_at_zero_configuration(pin_model):
    """At q = 0 the joint centres sit at the conventions' ³r_AB, ³r_AC and the wrist at ³r_AB + R_3_4 ⁷r_BE."""
    placements = pinocchio_placements(pin_model, dict.fromkeys(JOINTS, 0.0), ("radius", "ulna", "loop1_robot"))
    np.testing.assert_allclose(placements["radius"][0], R3_AB, atol=TOL)
    np.testing.assert_allclose(placements["ulna"][0], R3_AC, atol=TOL)
    np.testing.assert_allclose(placements["loop1_robot"][0], R3_AB + elbow_rotation() @ R7_BE, atol=TOL)


# ---------------------------------------------------------------- 5. masses and mass centres


@pytest.mark.parametrize("link", sorted(SEGMENTS))
def test_segment_mass_and_mass_centre(link, pin_model):
    mass, com = SEGMENTS[link]
    jid = pin_model.getJointId(MASSIVE[link])
    # The link is the joint's child, and its frame is the joint frame.
    frame = pin_model.frames[pin_model.getFrameId(link, pin.FrameType.BODY)]
    assert frame.parentJoint == jid
    assert frame.placement.isIdentity(1e-15)
    inertia = pin_model.inertias[jid]
    assert inertia.mass == pytest.approx(mass, rel=1e-12)
    np.testing.assert_allclose(inertia.lever, com, atol=1e-12)
    principal = np.linalg.eigvalsh(inertia.inertia)
    assert principal.min() > 0.0, principal
    # A real body: each principal moment is at most the sum of the other two.
    assert 2.0 * principal.max() <= principal.sum(), principal


def test_every_other_link_is_massless(pin_model, urdfpy_robot):
    carriers = {pin_model.getJointId(j) for j in MASSIVE.values()}
    for jid in range(pin_model.njoints):
        if jid not in carriers:
            assert pin_model.inertias[jid].mass == 0.0, pin_model.names[jid]
    # Per link, not per lumped joint body: only the three bones carry an <inertial>.
    with_inertial = {name for name, link in urdfpy_robot.link_map.items() if link.inertial is not None}
    assert with_inertial == set(SEGMENTS)
    total = sum(mass for mass, _ in SEGMENTS.values())
    assert pin.computeTotalMass(pin_model) == pytest.approx(total, rel=1e-12)
    assert total == pytest.approx(3.3, rel=1e-12)
