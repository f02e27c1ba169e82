"""Result files (docs/conventions.md, "Result files"): SI arrays converted to the files' units here."""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from limbmodel.io.atomic import atomic_write_text
from limbmodel.names import COORDINATES, MULTI_ACTUATOR_JOINTS, THREE_ACTUATOR_JOINTS, TRANSLATIONS

if TYPE_CHECKING:  # type names only: writing results does not import Pinocchio
    from limbmodel.physics.kinematics import Motion
    from limbmodel.physics.results import JointWrenches, MultiActuatorResult, ThreeActuatorResult

Column = tuple[str, np.ndarray, str]
"""One output column: (name, 1-D values, %-format such as '%.9f' or '%s')."""


def _write_columns(path: str | os.PathLike[str], columns: Sequence[Column]) -> None:
    """Write the columns as one CSV (header first) with :func:`atomic_write_text`."""
    cells = [[fmt % v for v in np.asarray(values).tolist()] for _, values, fmt in columns]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([name for name, _, _ in columns])
    writer.writerows(zip(*cells, strict=True))
    atomic_write_text(path, buf.getvalue())


def _wrench_columns(wrenches: JointWrenches, joints: Sequence[str]) -> list[Column]:
    """F{ij}x_N .. T{ij}z_Nm for each joint, frame 0."""
    cols: list[Column] = []
    for j in joints:
        for kind, unit, values in (("F", "N", wrenches.force_N[j]), ("T", "Nm", wrenches.torque_Nm[j])):
            cols += [(f"{kind}{j}{a}_{unit}", values[:, k], "%.9f") for k, a in enumerate("xyz")]
    return cols


DISPLACEMENT_COORDINATES: tuple[str, ...] = tuple(c for c in COORDINATES if c not in ("r1x", "r1y"))
"""Coordinates in displacement.csv: theta1..theta12 and hD (r1x, r1y are the trial's inputs)."""


def write_displacement(path: str | os.PathLike[str], motion: Motion) -> None:
    """Write displacement.csv: t_s, theta1_deg..theta12_deg, hD_mm, closure_residual, status, iterations, closure_cond.

    ``closure_cond`` is the unit-free condition number of the closure's free Jacobian (see ``Motion``); it
    comes last so the spec's leading columns (..., closure_residual, status) keep their places.
    """
    cols: list[Column] = [("t_s", motion.t_s, "%.9f")]
    for c in DISPLACEMENT_COORDINATES:
        if c in TRANSLATIONS:
            cols.append((f"{c}_mm", motion[c] * 1e3, "%.9f"))
        else:
            cols.append((f"{c}_deg", np.rad2deg(motion[c]), "%.9f"))
    cols += [
        ("closure_residual", motion.closure_residual, "%.3e"),
        ("status", motion.status, "%s"),
        ("iterations", motion.iterations, "%.0f"),
        ("closure_cond", motion.closure_cond, "%.3e"),
    ]
    _write_columns(path, cols)


def write_three_actuator(path: str | os.PathLike[str], result: ThreeActuatorResult) -> None:
    """Write forces_three_actuator.csv: t_s, wrenches (N, N·m), tau per actuator, cond, singular, status."""
    cols = [("t_s", result.t_s, "%.9f"), *_wrench_columns(result.wrenches, THREE_ACTUATOR_JOINTS)]
    for k, c in enumerate(result.actuators):
        cols.append((f"tau_{c}_{'N' if c in TRANSLATIONS else 'Nm'}", result.efforts[:, k], "%.9f"))
    cols += [
        ("cond", result.cond, "%.3e"),
        ("singular", np.where(np.asarray(result.singular, dtype=bool), "true", "false"), "%s"),
        ("status", result.status, "%s"),
    ]
    _write_columns(path, cols)


def write_multi_actuator(path: str | os.PathLike[str], result: MultiActuatorResult) -> None:
    """Write forces_multi_actuator.csv: t_s, wrenches (N, N·m), objective, status, QP residuals, iterations."""
    cols = [("t_s", result.t_s, "%.9f"), *_wrench_columns(result.wrenches, MULTI_ACTUATOR_JOINTS)]
    cols += [
        ("objective", result.objective, "%.9e"),
        ("status", result.status, "%s"),
        ("primal_residual", result.primal_residual, "%.3e"),
        ("dual_residual", result.dual_residual, "%.3e"),
        ("iterations", result.iterations, "%.0f"),
    ]
    _write_columns(path, cols)
