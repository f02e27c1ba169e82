"""Export the limb to OpenSim 4.x: a model file (``.osim``) and a motion file (``.mot``).

Both are written as text with the standard library: OpenSim is not needed to export.

The model mirrors :func:`limbmodel.model.urdf.build_urdf`. Its 15 coordinates carry the
package's names and signs (``theta1`` … ``theta12`` in rad, ``hD``, ``r1x``, ``r1y`` in m).
Every joint is a ``CustomJoint``. OpenSim applies its rotations as a body-fixed sequence
and its translations along the parent-side axes, and refuses collinear rotation axes in one
joint; so an anatomical joint takes one CustomJoint where that composes, two otherwise:

- ``shoulder`` ground → shoulder_link: θ1 about Z, θ2 about X; ``shoulder_rotation``
  shoulder_link → humerus: θ3 about Z (Z, X, Z in one joint would be collinear).
- ``humeroradial`` humerus → radius: θ4 about X, θ5 about Y, θ6 about Z, at J_B turned by R_3_4.
- ``humeroulnar`` humerus → ulna: θ7 about X, θ8 about Y, at J_C turned by R_3_13.
- ``radioulnar`` ulna → radioulnar_link: θ9 about Z, θ10 about Y, at J_Du; ``radioulnar_slide``
  radioulnar_link → loop2_ulna: hD along −Y (Ry(θ10) commutes with a slide along Y, so the
  result is frame 19).
- ``wrist`` radius → wrist_plane: θ11 about Z, θ12 about Y, at J_E, the body turned by
  Rx(−90°), since Rz(θ11) Ry(θ12) Rx(−90°) = Rz(θ11) Rx(−90°) Rz(θ12): frame 10;
  ``robot_plane`` wrist_plane → loop1_robot: r1x along −X10, r1y along −Y10.

The two loops are closed by ``WeldConstraint`` elements between the package's cut frames
(:data:`limbmodel.model.limb.LOOP_CUTS`): ``loop1_ground`` (the ground raised by r1z) ≡
``loop1_robot`` and ``loop2_radius`` ≡ ``loop2_ulna``. The bones carry the masses, centres
of mass and inertias of the Pinocchio model. The five links between them are massless in the
package; with zero mass Simbody's forward dynamics of this tree returns NaN (massless
bodies on their own mobilities leave the mass matrix singular), so they carry :data:`LINK_MASS_KG` and
:data:`LINK_INERTIA_KG_M2`, the bounds the URDF already gives MuJoCo. Kinematics (and so
assembly and inverse kinematics) do not depend on them.
"""

from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from limbmodel.errors import InvalidParameterError
from limbmodel.io.atomic import atomic_write_text
from limbmodel.model.params import PAPER, LimbParameters
from limbmodel.model.urdf import xml_number, xml_vector
from limbmodel.names import COORDINATES, TRANSLATIONS

if TYPE_CHECKING:
    from limbmodel.io.trial import Trial
    from limbmodel.model.limb import LimbModel
    from limbmodel.physics.kinematics import Motion

MODEL_FILE = "model.osim"
MOTION_FILE = "motion.mot"
OSIM_DOCUMENT_VERSION = "40000"
"""The file follows OpenSim 4.0's format (sockets and offset frames); 4.0 and later read it."""

LINK_MASS_KG = 1e-6
"""Mass given to the package's massless links, so that Simbody's forward dynamics is defined, kg."""
LINK_INERTIA_KG_M2 = 1e-10
"""Principal moments of inertia of those links, kg·m²."""

ANGLE_RANGE_RAD = 2.0 * math.pi
"""Each angle's range is ±this; ranges are not clamped."""
TRANSLATION_RANGE_M = {"hD": 0.05, "r1x": 2.0, "r1y": 2.0}
"""Each length's range is ± this, m (as in the URDF); not clamped."""

BONES = ("humerus", "radius", "ulna")
"""Bodies that carry a bone's mass (the names of the URDF links)."""

_PUBLICATION = (
    "Chiou, S.-T., Liou, H.-C., Ju, M.-S., Lin, C.-C. K. (2018). Displacement and force analyses of an upper limb "
    "driving a rehabilitation robot using F_R-SUCr-U model. J. Chinese Society of Mechanical Engineers 39(3)."
)
_EX, _EY, _EZ = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
_RX_MINUS_90_DEG = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class _Axis:
    """One of a CustomJoint's six transform axes: a coordinate (or none: held at 0) along ``axis``."""

    axis: tuple[float, float, float]
    coordinate: str | None = None


@dataclass(frozen=True)
class _JointSpec:
    name: str
    parent: str
    child: str
    rotations: tuple[_Axis, _Axis, _Axis]
    translations: tuple[_Axis, _Axis, _Axis]
    parent_offset: np.ndarray  # position of the joint frame in the parent body, m
    parent_rotation: np.ndarray  # orientation of the joint frame in the parent body
    child_rotation: np.ndarray  # orientation of the joint's moving frame in the child body


@dataclass(frozen=True)
class OpenSimExport:
    """What :func:`export_opensim` wrote: the files and the frames left out of the motion."""

    model_path: Path
    motion_path: Path | None
    frames_written: int
    frames_omitted: int


def body_fixed_xyz(rot: np.ndarray) -> np.ndarray:
    """Angles (a, b, c) with rot = Rx(a) Ry(b) Rz(c), rad: OpenSim's frame orientation."""
    r = np.asarray(rot, dtype=float)
    b = math.asin(max(-1.0, min(1.0, r[0, 2])))
    a = math.atan2(-r[1, 2], r[2, 2])
    c = math.atan2(-r[0, 1], r[0, 0])
    return np.array([a, b, c])


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrib: str) -> ET.Element:
    e = ET.SubElement(parent, tag, attrib)
    if text is not None:
        e.text = text
    return e


def _offset_frame(parent: ET.Element, name: str, socket_parent: str, translation, rotation) -> None:
    f = _sub(parent, "PhysicalOffsetFrame", name=name)
    _sub(f, "socket_parent", socket_parent)
    _sub(f, "translation", xml_vector(translation))
    _sub(f, "orientation", xml_vector(body_fixed_xyz(rotation)))


def _frame_path(body: str) -> str:
    return "/ground" if body == "ground" else f"/bodyset/{body}"


def _coordinate(parent: ET.Element, name: str, default: float) -> None:
    c = _sub(parent, "Coordinate", name=name)
    _sub(c, "default_value", xml_number(default))
    _sub(c, "default_speed_value", "0")
    lim = TRANSLATION_RANGE_M[name] if name in TRANSLATIONS else ANGLE_RANGE_RAD
    _sub(c, "range", xml_vector((-lim, lim)))
    _sub(c, "clamped", "false")
    _sub(c, "locked", "false")
    _sub(c, "prescribed", "false")


def _transform_axis(parent: ET.Element, name: str, ax: _Axis) -> None:
    t = _sub(parent, "TransformAxis", name=name)
    _sub(t, "coordinates", ax.coordinate or "")
    _sub(t, "axis", xml_vector(ax.axis))
    if ax.coordinate is None:
        f = _sub(t, "Constant", name="function")
        _sub(f, "value", "0")
    else:
        f = _sub(t, "LinearFunction", name="function")
        _sub(f, "coefficients", "1 0")


def _joint(parent: ET.Element, spec: _JointSpec, defaults: dict[str, float]) -> None:
    j = _sub(parent, "CustomJoint", name=spec.name)
    _sub(j, "socket_parent_frame", f"{spec.parent}_offset")
    _sub(j, "socket_child_frame", f"{spec.child}_offset")
    coords = _sub(j, "coordinates")
    for ax in (*spec.rotations, *spec.translations):
        if ax.coordinate is not None:
            _coordinate(coords, ax.coordinate, defaults[ax.coordinate])
    frames = _sub(j, "frames")
    _offset_frame(frames, f"{spec.parent}_offset", _frame_path(spec.parent), spec.parent_offset, spec.parent_rotation)
    _offset_frame(frames, f"{spec.child}_offset", _frame_path(spec.child), np.zeros(3), spec.child_rotation)
    st = _sub(j, "SpatialTransform")
    for i, ax in enumerate(spec.rotations, start=1):
        _transform_axis(st, f"rotation{i}", ax)
    for i, ax in enumerate(spec.translations, start=1):
        _transform_axis(st, f"translation{i}", ax)


def _joint_specs(p: LimbParameters) -> list[_JointSpec]:
    eye, zero = np.eye(3), np.zeros(3)
    none = (_Axis(_EX), _Axis(_EY), _Axis(_EZ))

    def rot(*axes: tuple[tuple[float, float, float], str | None]) -> tuple[_Axis, _Axis, _Axis]:
        return tuple(_Axis(a, c) for a, c in axes)  # type: ignore[return-value]

    neg_x, neg_y = (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0)
    return [
        _JointSpec("shoulder", "ground", "shoulder_link",
                   rot((_EZ, "theta1"), (_EX, "theta2"), (_EY, None)), none, zero, eye, eye),
        _JointSpec("shoulder_rotation", "shoulder_link", "humerus",
                   rot((_EZ, "theta3"), (_EX, None), (_EY, None)), none, zero, eye, eye),
        _JointSpec("humeroradial", "humerus", "radius",
                   rot((_EX, "theta4"), (_EY, "theta5"), (_EZ, "theta6")), none, p.r3_AB, p.elbow_rotation, eye),
        _JointSpec("humeroulnar", "humerus", "ulna",
                   rot((_EX, "theta7"), (_EY, "theta8"), (_EZ, None)), none, p.r3_AC, p.elbow_rotation, eye),
        _JointSpec("radioulnar", "ulna", "radioulnar_link",
                   rot((_EZ, "theta9"), (_EY, "theta10"), (_EX, None)), none, p.r15_CD, eye, eye),
        _JointSpec("radioulnar_slide", "radioulnar_link", "loop2_ulna",
                   none, rot((neg_y, "hD"), (_EX, None), (_EZ, None)), zero, eye, eye),
        _JointSpec("wrist", "radius", "wrist_plane",
                   rot((_EZ, "theta11"), (_EY, "theta12"), (_EX, None)), none, p.r7_BE, eye, _RX_MINUS_90_DEG.T),
        _JointSpec("robot_plane", "wrist_plane", "loop1_robot",
                   none, rot((neg_x, "r1x"), (neg_y, "r1y"), (_EZ, None)), zero, eye, eye),
    ]  # fmt: skip


def _bone_inertias(limb: LimbModel) -> dict[str, tuple[float, np.ndarray, np.ndarray]]:
    """Mass (kg), centre of mass (m) and inertia about it (kg·m²) of each bone, in its body frame."""
    out = {}
    for bone in BONES:
        frame = limb.model.frames[limb.model.getFrameId(bone)]
        inertia = frame.placement.actInv(limb.model.inertias[frame.parentJoint])
        out[bone] = (float(inertia.mass), np.array(inertia.lever), np.array(inertia.inertia))
    return out


def _body(parent: ET.Element, name: str, mass: float, com: np.ndarray, inertia: np.ndarray) -> None:
    b = _sub(parent, "Body", name=name)
    _sub(b, "mass", xml_number(mass))
    _sub(b, "mass_center", xml_vector(com))
    i = inertia
    _sub(b, "inertia", xml_vector((i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2])))


def _weld(parent: ET.Element, name: str, frame1: str, body1: str, offset1: np.ndarray, body2: str) -> None:
    """A loop closure: frame ``frame1`` (``offset1`` in ``body1``, parallel to it) welded to ``body2``'s frame."""
    w = _sub(parent, "WeldConstraint", name=name)
    _sub(w, "isEnforced", "true")
    _sub(w, "socket_frame1", frame1)
    _sub(w, "socket_frame2", _frame_path(body2))
    _offset_frame(_sub(w, "frames"), frame1, _frame_path(body1), offset1, np.eye(3))


def closed_default_posture(limb: LimbModel) -> dict[str, float] | None:
    """A closed posture near the natural one, rad and m (None if it does not solve).

    The natural posture: docs/conventions.md, "The assembly branch".

    The inputs are the natural posture's own: θ11, and r1x, r1y of its wrist J_E.
    """
    from limbmodel.physics.kinematics import natural_home, solve_displacement

    _, inputs = natural_home(limb)
    motion = solve_displacement(limb, inputs[np.newaxis, :])
    if not motion.ok[0]:
        return None
    return {c: float(motion[c][0]) for c in COORDINATES}


def build_osim(
    params: LimbParameters = PAPER,
    limb: LimbModel | None = None,
    default_posture: dict[str, float] | None = None,
    muscles=None,
) -> str:
    """The OpenSim 4.x model of the limb, as XML text.

    ``muscles`` (a :class:`~limbmodel.muscles.muscleset.MuscleSet`, a muscle set file's path or ``"default"``;
    None: none) adds each muscle as a ``PathActuator`` of the same name, with the same path points carried
    onto the limb's bones, ``optimal_force`` = F_max and controls in [0, 1] (the activation).

    Geometry and masses come from ``limb`` (by default ``limbmodel.load(params)``); the limb's
    r1z (m) raises the ground side of loop 1. ``default_posture`` gives the coordinates' default
    values (rad, m); by default :func:`closed_default_posture`, else the natural posture.
    """
    from limbmodel.model.limb import NATURAL_POSTURE, load

    limb = limb or load(params)
    p = limb.params
    if default_posture is None:
        default_posture = closed_default_posture(limb) or {}
    unknown = set(default_posture) - set(COORDINATES)
    if unknown:
        raise InvalidParameterError(f"unknown coordinates {sorted(unknown)}; valid: {', '.join(COORDINATES)}")
    defaults = {name: 0.0 for name in COORDINATES} | NATURAL_POSTURE | default_posture

    doc = ET.Element("OpenSimDocument", Version=OSIM_DOCUMENT_VERSION)
    model = _sub(doc, "Model", name="fr_sucr_s")
    _sub(model, "credits", "Generated by limbmodel.interop.build_osim; do not edit by hand")
    _sub(model, "publications", _PUBLICATION)
    _sub(model, "length_units", "meters")
    _sub(model, "force_units", "N")
    _sub(model, "gravity", xml_vector(p.gravity))
    _sub(model, "Ground", name="ground")
    bodies = _sub(_sub(model, "BodySet", name="bodyset"), "objects")
    for bone, (mass, com, inertia) in _bone_inertias(limb).items():
        _body(bodies, bone, mass, com, inertia)
    for link in ("shoulder_link", "radioulnar_link", "loop2_ulna", "wrist_plane", "loop1_robot"):
        _body(bodies, link, LINK_MASS_KG, np.zeros(3), LINK_INERTIA_KG_M2 * np.eye(3))
    joints = _sub(_sub(model, "JointSet", name="jointset"), "objects")
    for spec in _joint_specs(p):
        _joint(joints, spec, defaults)
    constraints = _sub(_sub(model, "ConstraintSet", name="constraintset"), "objects")
    _weld(constraints, "loop1", "loop1_ground", "ground", np.array([0.0, 0.0, limb.r1z_m]), "loop1_robot")
    _weld(constraints, "loop2", "loop2_radius", "radius", p.r7_BD, "loop2_ulna")
    if muscles is not None:
        _path_actuators(model, muscles, limb)
    ET.indent(doc, space="  ")
    return '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(doc, encoding="unicode") + "\n"


def _path_actuators(model: ET.Element, muscles, limb: LimbModel) -> None:
    """A ForceSet of one PathActuator per muscle (straight segments between its points, in the bone frames)."""
    from limbmodel.muscles.analysis import as_muscle_set

    forces = _sub(_sub(model, "ForceSet", name="forceset"), "objects")
    for m in as_muscle_set(muscles).for_limb(limb.params):
        actuator = _sub(forces, "PathActuator", name=m.name)
        path = _sub(actuator, "GeometryPath", name="geometrypath")
        points = _sub(_sub(path, "PathPointSet", name="pathpointset"), "objects")
        for k, point in enumerate(m.points, start=1):
            pp = _sub(points, "PathPoint", name=f"{m.name}-P{k}")
            _sub(pp, "socket_parent_frame", _frame_path(point.bone))
            _sub(pp, "location", xml_vector(point.position_m))
        _sub(actuator, "optimal_force", xml_number(m.max_isometric_force_N))
        _sub(actuator, "min_control", "0")
        _sub(actuator, "max_control", "1")


def motion_table(motion: Motion, name: str = "motion") -> tuple[str, int]:
    """The solved frames of ``motion`` as an OpenSim storage (``.mot``) text, and how many were left out.

    Columns: ``time`` (s), then the 15 coordinates: angles in degrees (``inDegrees=yes``),
    hD, r1x, r1y in m. Frames whose status is not ``ok`` have no posture and are left out.
    """
    keep = np.flatnonzero(motion.ok)
    cols = np.column_stack(
        [motion.t_s[keep]]
        + [motion[c][keep] if c in TRANSLATIONS else np.rad2deg(motion[c][keep]) for c in COORDINATES]
    )
    header = [name, "version=1", f"nRows={len(keep)}", f"nColumns={1 + len(COORDINATES)}", "inDegrees=yes", "endheader"]
    lines = header + ["\t".join(("time", *COORDINATES))]
    lines += ["\t".join(f"{x:.17g}" for x in row) for row in cols]
    return "\n".join(lines) + "\n", len(motion) - len(keep)


def export_opensim(
    out: str | Path,
    trial: Trial | None = None,
    params: LimbParameters = PAPER,
    limb: LimbModel | None = None,
    overwrite: bool = False,
    muscles=None,
) -> OpenSimExport:
    """Write ``out/model.osim`` and, with a trial, ``out/motion.mot`` (its solved displacement).

    ``limb`` defaults to ``limbmodel.load(params)``; with a trial, a copy of it at the trial's r1z is used.
    The model's default posture is the trial's first solved frame (else the natural posture).
    Frames that do not solve are left out of the motion, with a warning naming how many.
    ``muscles`` adds the muscles as path actuators (:func:`build_osim`).
    The files replace an earlier export as a set (:class:`limbmodel.io.files.ResultSet`); existing ones
    raise :class:`~limbmodel.errors.ResultsExistError` unless ``overwrite``.
    """
    from limbmodel.io.files import ResultSet
    from limbmodel.model.limb import load
    from limbmodel.physics.kinematics import solve_displacement

    out = Path(out)
    names = [MODEL_FILE] + ([MOTION_FILE] if trial is not None else [])
    with ResultSet(out, names, overwrite) as result_set:
        limb = limb or load(params)
        posture = None
        motion_text, omitted = None, 0
        if trial is not None:
            limb = limb.at_r1z(trial.r1z_m)
            motion = solve_displacement(limb, trial.inputs, trial.t_s, trial.input_names)
            motion_text, omitted = motion_table(motion)
            if motion.ok.any():
                first = motion.q[np.flatnonzero(motion.ok)[0]]
                posture = {c: float(first[limb.index(c)]) for c in COORDINATES}
            if omitted:
                warnings.warn(
                    f"{omitted} of {len(motion)} frames did not solve and are left out of {MOTION_FILE}",
                    stacklevel=2,
                )
        text = build_osim(limb=limb, default_posture=posture, muscles=muscles)
        atomic_write_text(result_set.stage / MODEL_FILE, text)
        if motion_text is not None:
            atomic_write_text(result_set.stage / MOTION_FILE, motion_text)
        result_set.commit()
    model_path = out / MODEL_FILE
    motion_path = out / MOTION_FILE if motion_text is not None else None
    written = 0 if trial is None else len(trial) - omitted
    return OpenSimExport(model_path, motion_path, written, omitted)
