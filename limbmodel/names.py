"""The paper's names and the analyses' defaults, in plain Python.

Nothing here imports NumPy or Pinocchio, so the command line can parse its
arguments, and react to Ctrl-C, before the heavy libraries load.
"""

from __future__ import annotations

COORDINATES: tuple[str, ...] = (
    "theta1", "theta2", "theta3", "theta4", "theta5", "theta6", "theta7", "theta8",
    "theta9", "theta10", "theta11", "theta12", "hD", "r1x", "r1y",
)  # fmt: skip
"""The paper's 15 coordinates, in the paper's order. Angles in rad, hD, r1x, r1y in m."""

TRANSLATIONS: frozenset[str] = frozenset({"hD", "r1x", "r1y"})
"""Coordinates that are lengths (m); all others are angles (rad)."""

INPUTS: tuple[str, str, str] = ("r1x", "r1y", "theta11")
"""The measured inputs of the displacement analysis (the paper's choice)."""

DEFAULT_ACTUATORS: tuple[str, str, str] = ("theta1", "theta2", "theta3")
"""The paper's default three actuators: the shoulder."""

THREE_ACTUATOR_JOINTS: tuple[str, ...] = ("12", "32", "42", "43", "13")
"""Joints whose wrenches the three-actuator analysis reports, spec §7 order."""

MULTI_ACTUATOR_JOINTS: tuple[str, ...] = ("12", "32", "42", "43")
"""Joints whose wrenches the multi-actuator analysis reports (F13 = T13 = 0 there)."""

QP_VARIABLES: tuple[str, ...] = tuple(
    f"{kind}{joint}{axis}_{'N' if kind == 'F' else 'Nm'}"
    for joint in MULTI_ACTUATOR_JOINTS
    for kind in "FT"
    for axis in "xyz"
)
"""The 24 variables of the load-sharing QP, in order: F12x_N … T43z_Nm."""

DEFAULT_SINGULAR_COND = 1e4
"""Three-actuator frames whose frictionless-closure matrix has a condition number above this are singular.

The measure is the 1-norm condition number of the transposed 12×12 matrix in SI units;
on the demo trial it is about 1e3 away from the singularity and 1e5 at its peak
(θ11 ≈ −69.2°).
"""

PAPER_S1_M = 0.01
"""The paper's scale factor s1 on |F43| in the load-sharing objective, m."""
