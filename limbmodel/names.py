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
"""Joints whose wrenches the three-actuator analysis reports, in the result files' order."""

MULTI_ACTUATOR_JOINTS: tuple[str, ...] = ("12", "32", "42", "43")
"""Joints whose wrenches the multi-actuator analysis reports (F13 = T13 = 0 there)."""

QP_VARIABLES: tuple[str, ...] = tuple(
    f"{kind}{joint}{axis}_{'N' if kind == 'F' else 'Nm'}"
    for joint in MULTI_ACTUATOR_JOINTS
    for kind in "FT"
    for axis in "xyz"
)
"""The 24 variables of the load-sharing QP, in order: F12x_N … T43z_Nm."""

DEFAULT_SINGULAR_COND = 4.6e3
"""Three-actuator frames whose dimensionless singularity measure ``cond`` exceeds this are singular.

``cond`` is the 1-norm condition number of the transposed 12×12 frictionless-closure matrix
with lengths measured in humerus lengths (translational constraint rows divided by, prismatic
coordinates multiplied by |³r_AB|), so it does not depend on the length unit. On the demo trial
(default actuators θ1, θ2, θ3) its median is about 370 and it peaks at 4.7e4 at θ11 ≈ −69.2°;
4.6e3 flags the 14 frames t = 4.91–4.97 s and 8.35–8.41 s where the forces blow up.
"""

PAPER_S1_M = 0.01
"""The paper's scale factor s1 on |F43| in the load-sharing objective, m."""

DEFAULT_SPIKE_THRESHOLD = 6.0
"""Default threshold k of the Hampel spike test, in robust standard deviations (limbmodel.signal.spikes)."""
