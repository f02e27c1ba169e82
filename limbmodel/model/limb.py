"""Load the F_R-SUCr-S limb: the Pinocchio model, its two loop closures and its coordinates."""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass
from importlib import resources

import numpy as np
import pinocchio as pin

from limbmodel.errors import InvalidParameterError, UnknownCoordinateError
from limbmodel.model.kernel import kernel_array, kernel_module
from limbmodel.model.params import PAPER, LimbParameters
from limbmodel.model.subject import read_subject
from limbmodel.model.urdf import URDF_NAME, build_urdf
from limbmodel.names import COORDINATES as COORDINATES
from limbmodel.names import DEFAULT_ACTUATORS as DEFAULT_ACTUATORS
from limbmodel.names import INPUTS as INPUTS
from limbmodel.names import TRANSLATIONS as TRANSLATIONS

NATURAL_POSTURE: dict[str, float] = {
    **{
        f"theta{i + 1}": np.deg2rad(v)
        for i, v in enumerate((6.0, 91.1, -85.7, -95.8, 5.8, -9.6, -95.0, 10.3, -9.7, -4.6, -93.5, 91.0))
    },
    "hD": 0.64e-3,
}
"""The natural initial posture (docs/conventions.md), rad and m; theta11, r1x, r1y come from the trial."""

# Each loop cut: (name, frame on body 1, frame on body 2). FrameAnchor's residual is log6(c1Mc2).
LOOP_CUTS: tuple[tuple[str, str, str], ...] = (
    ("wrist_robot", "loop1_ground", "loop1_robot"),
    ("radioulnar", "loop2_radius", "loop2_ulna"),
)


def coordinate_unit(name: str) -> str:
    """SI unit of a coordinate.

    Parameters
    ----------
    name
        A paper coordinate, e.g. ``'theta4'`` or ``'hD'``.

    Returns
    -------
    str
        ``'m'`` for the translations hD, r1x, r1y; ``'rad'`` for the angles.
    """
    return "m" if name in TRANSLATIONS else "rad"


@dataclass
class LoopClosure:
    """One 6D loop closure: a Pinocchio FrameAnchor constraint between two cut frames."""

    name: str
    model: pin.FrameAnchorConstraintModel
    data: pin.FrameAnchorConstraintData
    frame1: str
    frame2: str


def _cut(cm: pin.FrameAnchorConstraintModel) -> tuple[int, np.ndarray, int, np.ndarray]:
    """A loop closure as the kernel takes it: (joint1 id, placement1 4×4, joint2 id, placement2 4×4)."""
    return cm.joint1_id, cm.joint1_placement.homogeneous, cm.joint2_id, cm.joint2_placement.homogeneous


class LimbModel:
    """The Pinocchio model of the limb, with its loop closures and named coordinates.

    ``model``/``data`` are the open tree; ``closures`` are the two 6D loop closures
    (loop 1 at the robot plane, loop 2 at the radioulnar joint J_D). Use
    :meth:`index` to find a paper coordinate in Pinocchio's configuration vector.
    ``kernel`` is the same tree and closures in the compiled kernel (``limbmodel._kernel.Limb``,
    built from the same URDF text), on which the per-frame solvers run.
    """

    def __init__(self, params: LimbParameters = PAPER, urdf_text: str | None = None, r1z_m: float = 0.0):
        self.params = params
        self.urdf_text = urdf_text if urdf_text is not None else build_urdf(params)
        self.model: pin.Model = pin.buildModelFromXML(self.urdf_text)
        self.model.gravity = pin.Motion(np.concatenate([params.gravity, np.zeros(3)]))
        self.data: pin.Data = self.model.createData()
        self._q_index = {name: self.model.idx_qs[self.model.getJointId(name)] for name in COORDINATES}
        self.closures: list[LoopClosure] = []
        for name, f1, f2 in LOOP_CUTS:
            fr1, fr2 = (self.model.frames[self.model.getFrameId(f)] for f in (f1, f2))
            cm = pin.FrameAnchorConstraintModel(
                self.model, fr1.parentJoint, fr1.placement, fr2.parentJoint, fr2.placement
            )
            cm.name = name
            self.closures.append(LoopClosure(name, cm, cm.createData(), f1, f2))
        self._ground_placement = self.closures[0].model.joint1_placement.copy()
        self.kernel = kernel_module().Limb(self.urdf_text, params.gravity, [_cut(c.model) for c in self.closures])
        self.r1z_m = 0.0
        self.set_r1z(r1z_m)

    @property
    def nq(self) -> int:
        """Size of the configuration vector (15)."""
        return self.model.nq

    def __repr__(self) -> str:
        p = self.params
        length = p.segment_lengths_m
        bones = "; ".join(
            f"{bone} {mass:.3g} kg, {length[bone] * 1e3:.4g} mm"
            for bone, mass in (("humerus", p.m2_kg), ("radius", p.m3_kg), ("ulna", p.m4_kg))
        )
        return (
            f"LimbModel(subject {p.operator_mass_kg:g} kg: {bones}; nq {self.nq}, {self.model.njoints - 1} joints, "
            f"{len(self.closures)} loop closures, r1z {self.r1z_m * 1e3:g} mm)"
        )

    def index(self, name: str) -> int:
        """Index of a paper coordinate in Pinocchio's q.

        Parameters
        ----------
        name
            A paper coordinate, e.g. ``'theta4'`` or ``'hD'``.

        Returns
        -------
        int
            Its index in q (and in v: every joint has one degree of freedom).

        Raises
        ------
        UnknownCoordinateError
            For a name that is not a coordinate; the message lists the valid ones.
        """
        try:
            return self._q_index[name]
        except KeyError:
            raise UnknownCoordinateError(name, COORDINATES) from None

    def indices(self, names) -> np.ndarray:
        """Indices in q of several coordinates, in the given order.

        Parameters
        ----------
        names
            Paper coordinates.

        Returns
        -------
        numpy.ndarray
            (len(names),) integer indices.
        """
        return np.array([self.index(n) for n in names], dtype=int)

    def other_indices(self, names) -> np.ndarray:
        """Indices in q of every coordinate not in ``names``, in q's order.

        Parameters
        ----------
        names
            Paper coordinates to leave out.

        Returns
        -------
        numpy.ndarray
            (nq − len(names),) integer indices.
        """
        chosen = set(self.indices(names).tolist())
        return np.array([i for i in range(self.nq) if i not in chosen], dtype=int)

    def set_r1z(self, r1z_m: float) -> None:
        """Set the height of the robot plane, r1z, a constant of the F_R joint, in place.

        Not thread-safe: do not call it while another thread analyses with this model (use :meth:`at_r1z`,
        which leaves this model alone, as :func:`limbmodel.pipeline.analyze` does). See docs/threads.md.

        Parameters
        ----------
        r1z_m
            Height of the robot plane above the shoulder J_A along Z0, m.
        """
        placement = self._ground_placement.copy()
        placement.translation = placement.translation + np.array([0.0, 0.0, float(r1z_m)])
        self.closures[0].model.joint1_placement = placement
        self.kernel.set_cut_placement1(0, placement.homogeneous)
        self.r1z_m = float(r1z_m)

    def at_r1z(self, r1z_m: float) -> LimbModel:
        """An independent copy of this model with the robot plane at another height; ``self`` is unchanged.

        The copy shares the Pinocchio model (never modified after construction) and has its own ``data`` and loop
        closures, so an analysis can set r1z and use it without touching the caller's.

        Parameters
        ----------
        r1z_m
            Height of the robot plane, m.

        Returns
        -------
        LimbModel
            The copy.
        """
        other = copy.copy(self)
        other.data = self.model.createData()
        other.kernel = self.kernel.copy()
        other.closures = []
        for c in self.closures:
            m = c.model
            cm = pin.FrameAnchorConstraintModel(
                self.model, m.joint1_id, m.joint1_placement, m.joint2_id, m.joint2_placement
            )
            cm.name = c.name
            other.closures.append(LoopClosure(c.name, cm, cm.createData(), c.frame1, c.frame2))
        other.set_r1z(r1z_m)
        return other

    def configuration(self, **coordinates: float) -> np.ndarray:
        """Pinocchio q from paper coordinates; unspecified ones are 0.

        Parameters
        ----------
        **coordinates
            Coordinate name -> value, rad (m for hD, r1x, r1y).

        Returns
        -------
        numpy.ndarray
            (nq,) configuration.
        """
        q = np.zeros(self.nq)
        for name, value in coordinates.items():
            q[self.index(name)] = value
        return q

    def natural_posture(self, r1x_m: float, r1y_m: float, theta11_rad: float) -> np.ndarray:
        """The natural initial posture (docs/conventions.md) as q, with the given inputs.

        Parameters
        ----------
        r1x_m, r1y_m
            The wrist position on the robot plane, m.
        theta11_rad
            The forearm angle θ11, rad.

        Returns
        -------
        numpy.ndarray
            (nq,) configuration; it closes the loops only approximately.
        """
        return self.configuration(**{**NATURAL_POSTURE, "r1x": r1x_m, "r1y": r1y_m, "theta11": theta11_rad})

    def frame_placement(self, q: np.ndarray, frame: str) -> pin.SE3:
        """World placement of a named frame at configuration q.

        Computed in a Data of its own, not ``self.data``, so that threads sharing this model do not race.

        Parameters
        ----------
        q
            (nq,) configuration, rad and m.
        frame
            A frame of the URDF, e.g. ``'loop1_robot'``.

        Returns
        -------
        pinocchio.SE3
            Its placement in frame 0, translation in m.
        """
        if not self.model.existFrame(frame):
            raise InvalidParameterError(f"the limb model has no frame named {frame!r}")
        data = self.model.createData()
        pin.forwardKinematics(self.model, data, kernel_array(q, "q", (self.nq,)))
        return pin.updateFramePlacement(self.model, data, self.model.getFrameId(frame)).copy()


def shipped_urdf_text() -> str:
    """The URDF shipped inside the package (``limbmodel/data/fr_sucr_s.urdf``), for the paper's limb."""
    return resources.files("limbmodel").joinpath("data", URDF_NAME).read_text()


def load(params: LimbParameters | str | os.PathLike[str] = PAPER, r1z_m: float = 0.0) -> LimbModel:
    """A ready model of the limb: Pinocchio tree plus the two loop closures.

    The paper's limb is read from the shipped URDF, other parameters are turned into URDF by
    [`build_urdf`][limbmodel.model.urdf.build_urdf].

    Parameters
    ----------
    params
        The geometry (m) and masses (kg), or the path of a subject TOML file (read by
        [`read_subject`][limbmodel.model.subject.read_subject]); default the paper's subject.
    r1z_m
        Height of the robot plane, m.

    Returns
    -------
    LimbModel
        The model, its data and the loop closures.
    """
    if isinstance(params, (str, os.PathLike)):
        params = read_subject(params)
    elif not isinstance(params, LimbParameters):
        raise InvalidParameterError(
            f"params must be LimbParameters or the path of a subject TOML file, got {type(params).__name__}"
        )
    text = shipped_urdf_text() if params == PAPER else build_urdf(params)
    return LimbModel(params, urdf_text=text, r1z_m=r1z_m)
