"""Result files (docs/guide/results.md, "Columns"): SI arrays converted to the files' units here."""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from limbmodel.io._rows import format_rows
from limbmodel.io.atomic import atomic_writer
from limbmodel.names import COORDINATES, MULTI_ACTUATOR_JOINTS, THREE_ACTUATOR_JOINTS, TRANSLATIONS

if TYPE_CHECKING:  # type names only: writing results does not import Pinocchio
    from limbmodel.physics.kinematics import Motion
    from limbmodel.physics.rates import Rates
    from limbmodel.physics.results import JointWrenches, MultiActuatorResult, ThreeActuatorResult

Column = tuple[str, np.ndarray, str]
"""One output column: (name, 1-D values, %-format such as '%.9f' or '%s')."""


_ROWS_PER_CHUNK = 4096
_NEEDS_QUOTING = re.compile(r'[,"\r\n]')


def _write_columns(path: str | os.PathLike[str], columns: Sequence[Column]) -> None:
    """Write the columns as one CSV (header first) with :func:`atomic_writer`, streamed in row chunks.

    The rows are formatted by the compiled ``limbmodel.io._rows`` (the same text as Python's
    ``%``-formatting of each value, to the digit), a chunk at a time, so memory stays bounded by the
    chunk size. No value or name may need CSV quoting (none of the result files' do); a ValueError says
    so rather than writing a file ``csv`` would read wrongly.
    """
    names = [name for name, _, _ in columns]
    arrays = [np.asarray(values) for _, values, _ in columns]
    formats = [fmt for _, _, fmt in columns]
    n = len(arrays[0]) if arrays else 0
    if any(len(a) != n for a in arrays):
        raise ValueError(f"columns of unequal length: {[len(a) for a in arrays]}")
    for name, a, fmt in zip(names, arrays, formats, strict=True):
        texts = [name] + ([fmt % v for v in set(a.tolist())] if fmt == "%s" else [])  # (np.unique imports numpy.ma)
        if any(_NEEDS_QUOTING.search(t) for t in texts):
            raise ValueError(f"column {name!r} holds a value that would need CSV quoting")
    with atomic_writer(path) as f:
        f.write((",".join(names) + "\n").encode("utf-8"))
        for start in range(0, n, _ROWS_PER_CHUNK):
            rows = slice(start, start + _ROWS_PER_CHUNK)
            chunk = [_column_chunk(a[rows], fmt) for a, fmt in zip(arrays, formats, strict=True)]
            f.write(format_rows(chunk, formats))


def _column_chunk(values: np.ndarray, fmt: str) -> np.ndarray | list[str]:
    """One column's rows as ``format_rows`` takes them: float64 for numbers, a list of str for ``%s``."""
    if fmt == "%s":
        return values.tolist() if values.dtype.kind == "U" else [fmt % v for v in values.tolist()]
    return np.ascontiguousarray(values, dtype=float)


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
    """Write displacement.csv atomically.

    It holds the solved coordinates (deg, mm) with each frame's residual, status, iterations and closure_cond; the
    columns are those of `displacement_columns` (docs/guide/results.md, "Columns").

    Parameters
    ----------
    path
        The file to write.
    motion
        The solved motion.
    """
    _write_columns(path, displacement_columns(motion))


def displacement_columns(motion: Motion) -> list[Column]:
    """The columns of displacement.csv, in the file's order and units (deg, mm).

    ``closure_cond`` comes last, so that the leading columns (..., closure_residual, status) keep their places.

    Parameters
    ----------
    motion
        The solved motion.

    Returns
    -------
    list of Column
        (name, values, %-format) per column.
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
    return cols


def write_three_actuator(path: str | os.PathLike[str], result: ThreeActuatorResult) -> None:
    """Write forces_three_actuator.csv atomically.

    It holds joint wrenches (N, N·m), the actuators' efforts, cond, singular, status, cond_si; the columns are those
    of `three_actuator_columns` (docs/guide/results.md, "Columns").

    Parameters
    ----------
    path
        The file to write.
    result
        The three-actuator result.
    """
    _write_columns(path, three_actuator_columns(result))


def three_actuator_columns(result: ThreeActuatorResult) -> list[Column]:
    """The columns of forces_three_actuator.csv, in the file's order and units (N, N·m; ``singular`` as 'true'/'false').

    Parameters
    ----------
    result
        The three-actuator result.

    Returns
    -------
    list of Column
        (name, values, %-format) per column.
    """
    cols = [("t_s", result.t_s, "%.9f"), *_wrench_columns(result.wrenches, THREE_ACTUATOR_JOINTS)]
    for k, c in enumerate(result.actuators):
        cols.append((f"tau_{c}_{'N' if c in TRANSLATIONS else 'Nm'}", result.efforts[:, k], "%.9f"))
    cols += [
        ("cond", result.cond, "%.3e"),
        ("singular", np.where(np.asarray(result.singular, dtype=bool), "true", "false"), "%s"),
        ("status", result.status, "%s"),
        ("cond_si", result.cond_si, "%.3e"),  # after the documented columns: an extra diagnostic
    ]
    return cols


def write_multi_actuator(path: str | os.PathLike[str], result: MultiActuatorResult) -> None:
    """Write forces_multi_actuator.csv atomically.

    It holds joint wrenches (N, N·m), the objective, status, the QP's residuals and iterations; the columns are those
    of `multi_actuator_columns` (docs/guide/results.md, "Columns").

    Parameters
    ----------
    path
        The file to write.
    result
        The multi-actuator result.
    """
    _write_columns(path, multi_actuator_columns(result))


def multi_actuator_columns(result: MultiActuatorResult) -> list[Column]:
    """The columns of forces_multi_actuator.csv, in the file's order and units (N, N·m).

    Parameters
    ----------
    result
        The multi-actuator result.

    Returns
    -------
    list of Column
        (name, values, %-format) per column.
    """
    return [("t_s", result.t_s, "%.9f"), *_wrench_columns(result.wrenches, MULTI_ACTUATOR_JOINTS),
            *optimum_columns(result)]  # fmt: skip


def optimum_columns(result) -> list[Column]:
    """The closing columns of an optimisation's file: objective, status, the verified KKT residuals and the
    iterations (forces_multi_actuator.csv and muscles.csv alike)."""
    return [
        ("objective", result.objective, "%.9e"),
        ("status", result.status, "%s"),
        ("primal_residual", result.primal_residual, "%.3e"),
        ("dual_residual", result.dual_residual, "%.3e"),
        ("iterations", result.iterations, "%.0f"),
    ]


def rates_columns(rates: Rates, order: int) -> list[Column]:
    """The columns of velocities.csv (``order`` 1) or accelerations.csv (2), in the file's order and units (deg or mm
    per s or s²).

    Parameters
    ----------
    rates
        The rates of a dynamic analysis.
    order
        1 for the velocities, 2 for the accelerations.

    Returns
    -------
    list of Column
        (name, values, %-format) per column.
    """
    if order == 1:
        return _rates_columns(rates, 1, "s", "velocity_residual")
    return _rates_columns(rates, 2, "s2", "acceleration_residual")


def _rates_columns(rates: Rates, order: int, per: str, residual: str) -> list[Column]:
    """t_s, each coordinate's derivative of ``order`` 1 or 2 in COORDINATES order (deg or mm ``per``), residual,
    status."""
    cols: list[Column] = [("t_s", rates.t_s, "%.9f")]
    for c in COORDINATES:
        column = rates[c][order - 1]
        if c in TRANSLATIONS:
            cols.append((f"{c}_mm_{per}", column * 1e3, "%.9f"))
        else:
            cols.append((f"{c}_deg_{per}", np.rad2deg(column), "%.9f"))
    cols += [(residual, getattr(rates, residual), "%.3e"), ("status", rates.status, "%s")]
    return cols


def write_velocities(path: str | os.PathLike[str], rates: Rates) -> None:
    """Write velocities.csv atomically.

    It holds q̇ of every coordinate (deg/s, mm/s), the velocity residual and status; the columns are those of
    `rates_columns` (docs/guide/results.md, "Columns").

    Parameters
    ----------
    path
        The file to write.
    rates
        The rates of a dynamic analysis.
    """
    _write_columns(path, rates_columns(rates, 1))


def write_accelerations(path: str | os.PathLike[str], rates: Rates) -> None:
    """Write accelerations.csv atomically.

    It holds q̈ of every coordinate (deg/s², mm/s²), the acceleration residual and status; the columns are those of
    `rates_columns` (docs/guide/results.md, "Columns").

    Parameters
    ----------
    path
        The file to write.
    rates
        The rates of a dynamic analysis.
    """
    _write_columns(path, rates_columns(rates, 2))
