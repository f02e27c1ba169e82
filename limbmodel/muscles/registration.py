"""Carry muscle points between two descriptions of the same bones, by the joint centres and axes they share.

Each bone of the limb is described by three landmarks in its own frame (:class:`BoneLandmarks`): its
proximal joint centre (the origin), its distal joint centre and a secondary direction across the bone.
A point fixed in the bone goes from one description to the other by the similarity transform
(rotation, uniform scale, translation) that maps the first description's landmarks onto the second's:
the long axes (proximal → distal centre) coincide, the secondary directions lie in the same plane
through them, and the bone's length sets the scale. docs/muscles.md, "Registration".

The limb's landmarks (:func:`limb_landmarks`), in the paper's bone frames:

- ``humerus`` (frame 3): J_A, the elbow centre (J_B + J_C)/2, and the elbow axis e (lateral);
- ``radius`` (frame 7): J_B, the wrist J_E, and the direction to the radius-side radioulnar point J_Dr;
- ``ulna`` (frame 15): J_C, the ulna-side radioulnar point J_Du, and X15 (medial, −e at θ8 = 0);
- ``ground`` (frame 0): the humerus's landmarks at θ1 = θ2 = θ3 = 0 (arm hanging, R_0_3 = I), so that
  a point of the shoulder girdle follows the humerus's registration in that reference posture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limbmodel.model.params import LimbParameters

BONES: tuple[str, ...] = ("ground", "humerus", "radius", "ulna")
"""The bone frames a muscle point may be fixed in."""


@dataclass(frozen=True)
class BoneLandmarks:
    """A bone's proximal centre, distal centre (m) and secondary direction (unit-free), in its frame."""

    proximal: np.ndarray
    distal: np.ndarray
    secondary: np.ndarray

    def triad(self) -> np.ndarray:
        """Orthonormal axes (3, 3) as columns: the long axis, the secondary one made normal to it, their cross."""
        u = self.distal - self.proximal
        u = u / np.linalg.norm(u)
        v = self.secondary - (self.secondary @ u) * u
        v = v / np.linalg.norm(v)
        return np.column_stack([u, v, np.cross(u, v)])

    @property
    def length(self) -> float:
        """Distance from the proximal to the distal centre (m)."""
        return float(np.linalg.norm(self.distal - self.proximal))


@dataclass(frozen=True)
class Similarity:
    """p ↦ offset + scale · rotation · p, from one bone description to another (m)."""

    rotation: np.ndarray
    scale: float
    offset: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """The transformed points (..., 3), m."""
        return self.offset + self.scale * np.asarray(points, float) @ self.rotation.T


def similarity(source: BoneLandmarks, target: BoneLandmarks) -> Similarity:
    """The similarity transform that maps ``source``'s landmarks onto ``target``'s (see the module docstring)."""
    rotation = target.triad() @ source.triad().T
    scale = target.length / source.length
    return Similarity(rotation, scale, target.proximal - scale * rotation @ source.proximal)


def limb_landmarks(params: LimbParameters) -> dict[str, BoneLandmarks]:
    """The landmarks of each bone of the limb ``params`` in the paper's bone frames (module docstring), m."""
    zero = np.zeros(3)
    elbow_centre = 0.5 * (params.r3_AB + params.r3_AC)
    lateral = params.r3_AB - params.r3_AC
    humerus = BoneLandmarks(zero, elbow_centre, lateral)
    return {
        "ground": humerus,
        "humerus": humerus,
        "radius": BoneLandmarks(zero, np.asarray(params.r7_BE, float), np.asarray(params.r7_BD, float)),
        "ulna": BoneLandmarks(zero, np.asarray(params.r15_CD, float), np.array([1.0, 0.0, 0.0])),
    }


def limb_to_limb(source: LimbParameters, target: LimbParameters) -> dict[str, Similarity]:
    """Per bone, the transform that carries a point from limb ``source``'s bone frames to ``target``'s.

    For a subject whose bones are the paper's scaled by ``upper_arm_scale`` and ``forearm_scale`` it is
    that scale (ground and humerus points: the upper-arm scale; radius and ulna: the forearm's).
    """
    a, b = limb_landmarks(source), limb_landmarks(target)
    return {bone: similarity(a[bone], b[bone]) for bone in BONES}
