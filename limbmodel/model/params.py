"""The paper's numbers (docs/conventions.md, "Geometry and masses"), converted once to SI.

Every length is in metres, every mass in kilograms. Vectors are given in the
body frame named by their prefix: ``r3_AB`` is ³r_AB, in the humerus frame 3.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

MM = 1e-3  # metres per millimetre
GRAVITY_M_S2 = 9.81


def _mm(x: float, y: float, z: float) -> np.ndarray:
    v = np.array([x, y, z], dtype=float) * MM
    v.setflags(write=False)
    return v


@dataclass(frozen=True)  # keeps the __eq__ below (the generated one cannot compare arrays)
class LimbParameters:
    """Geometry and masses of the F_R-SUCr-S limb (Garner & Pandy 1999 bone data).

    Each vector is in the frame named by its prefix (docs/conventions.md, "Geometry and masses"), m. A
    subject's parameters are read from a TOML file by [`read_subject`][limbmodel.model.subject.read_subject].

    Attributes
    ----------
    r3_AB, r3_AC
        J_A to J_B and J_A to J_C in the humerus frame 3, m.
    r3_2m
        J_A to the humerus's centre of mass, frame 3, m.
    r7_BD, r7_BE
        J_B to the radius-side point J_Dr and J_B to the wrist J_E in the radius frame 7, m.
    r7_3m
        J_B to the radius's centre of mass, frame 7, m.
    r15_CD
        J_C to the ulna-side point J_Du in the ulna frame 15, m.
    r15_4m
        J_C to the ulna's centre of mass, frame 15, m.
    operator_mass_kg
        Body mass, kg; it scales the segment masses through the fractions below.
    upper_arm_fraction
        Humerus mass as a fraction of the body mass.
    forearm_fraction
        Forearm (radius + ulna) mass as a fraction of the body mass.
    radius_mass_share
        The radius's share of the forearm mass; the ulna carries the rest.
    gravity_m_s2
        Magnitude of gravity, m/s² (along −Z0).
    """

    r3_AB: np.ndarray = field(default_factory=lambda: _mm(23.85, 25.19, -297.21))
    r3_AC: np.ndarray = field(default_factory=lambda: _mm(0.81, 25.18, -303.29))
    r3_2m: np.ndarray = field(default_factory=lambda: _mm(-5.47, 8.88, -125.73))
    r7_BD: np.ndarray = field(default_factory=lambda: _mm(-18.34, -0.34, -278.11))
    r7_BE: np.ndarray = field(default_factory=lambda: _mm(16.65, 6.33, -283.46))
    r7_3m: np.ndarray = field(default_factory=lambda: _mm(-6.12, 9.79, -152.91))
    r15_CD: np.ndarray = field(default_factory=lambda: _mm(-19.63, -0.35, -282.94))
    r15_4m: np.ndarray = field(default_factory=lambda: _mm(7.08, -12.51, -89.33))
    operator_mass_kg: float = 75.0
    upper_arm_fraction: float = 0.028
    forearm_fraction: float = 0.016
    radius_mass_share: float = 0.5
    gravity_m_s2: float = GRAVITY_M_S2

    def __eq__(self, other: object) -> bool:
        """Equal numbers, field by field (the vectors compared element by element with ``np.array_equal``)."""
        if other.__class__ is not self.__class__:
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    @property
    def m2_kg(self) -> float:
        """Humerus (upper arm) mass, kg."""
        return self.upper_arm_fraction * self.operator_mass_kg

    @property
    def m3_kg(self) -> float:
        """Radius share of the forearm mass, kg."""
        return self.radius_mass_share * self.forearm_fraction * self.operator_mass_kg

    @property
    def m4_kg(self) -> float:
        """Ulna share of the forearm mass, kg."""
        return (1.0 - self.radius_mass_share) * self.forearm_fraction * self.operator_mass_kg

    @property
    def segment_lengths_m(self) -> dict[str, float]:
        """Bone lengths, m: humerus |³r_AB|, radius |⁷r_BE|, ulna |¹⁵r_CD| (the URDF's inertia lengths)."""
        return {
            "humerus": float(np.linalg.norm(self.r3_AB)),
            "radius": float(np.linalg.norm(self.r7_BE)),
            "ulna": float(np.linalg.norm(self.r15_CD)),
        }

    @property
    def gravity(self) -> np.ndarray:
        """Gravity vector in frame 0 (Z0 up), m/s²."""
        return np.array([0.0, 0.0, -self.gravity_m_s2])

    @property
    def elbow_rotation(self) -> np.ndarray:
        """R_3_4 = R_3_13 (docs/conventions.md, "Frames"): X4 points from J_B to J_C, Z4 ≈ Z3."""
        e = self.r3_AB - self.r3_AC
        e = e / np.linalg.norm(e)
        x = np.array([1.0, 0.0, 0.0])
        axis = np.cross(x, e)
        s, c = np.linalg.norm(axis), float(x @ e)
        if s < 1e-12:
            a = np.eye(3) if c > 0 else np.diag([-1.0, -1.0, 1.0])
        else:
            k = axis / s
            kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            a = np.eye(3) + s * kx + (1 - c) * kx @ kx
        rz180 = np.diag([-1.0, -1.0, 1.0])
        return a @ rz180


PAPER = LimbParameters()
"""The paper's operator: 75 kg, Garner & Pandy bone geometry."""
