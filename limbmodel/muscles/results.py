"""The result of a muscle-driven analysis, and the columns of muscles.csv and forces_muscle_driven.csv."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limbmodel.io.writers import Column, _wrench_columns, _write_columns, optimum_columns
from limbmodel.names import MULTI_ACTUATOR_JOINTS, TRANSLATIONS
from limbmodel.physics.results import FrameSeries, JointWrenches
from limbmodel.status import status_counts

MUSCLES_FILE = "muscles.csv"
FORCES_FILE = "forces_muscle_driven.csv"


def reserve_column(coordinate: str) -> str:
    """``reserve_{coordinate}_Nm``, or ``_N`` for a translation."""
    return f"reserve_{coordinate}_{'N' if coordinate in TRANSLATIONS else 'Nm'}"


@dataclass(repr=False)
class MuscleDrivenResult(FrameSeries):
    """Muscle-driven static optimization of a trial, and the joint contact wrenches the muscles cause.

    Per frame: ``forces_N`` (N, nm) = ``activations`` · F_max; ``lengths_m`` (N, nm) the path lengths;
    ``reserves`` (N, nr) on ``reserve_coordinates`` (N·m, or N for hD); ``objective`` Σa² + w Σ(r/r_opt)²;
    ``primal_residual`` the largest equilibrium residual (N·m or N) or activation bound violation, and
    ``dual_residual`` the largest stationarity residual (objective units), of the KKT-verified solution;
    ``iterations`` ProxSuite's. ``wrenches`` F_ij, T_ij of joints 12, 32, 42, 43 in frame 0 (N, N·m; torques
    about J_A, J_B, J_C, J_Dr), with the muscle forces applied at their path points; F13 = T13 = 0.
    ``status``: 'ok', 'infeasible', 'max_iterations', 'reserve_dominated', 'non_finite' or the motion's.
    A frame that is not 'ok' or 'reserve_dominated' has NaN numbers.
    """

    t_s: np.ndarray
    muscle_names: tuple[str, ...]
    max_forces_N: np.ndarray
    activations: np.ndarray
    forces_N: np.ndarray
    lengths_m: np.ndarray
    reserve_coordinates: tuple[str, ...]
    reserves: np.ndarray
    wrenches: JointWrenches
    objective: np.ndarray
    primal_residual: np.ndarray
    dual_residual: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    load_scale: float

    def __repr__(self) -> str:
        return (
            f"MuscleDrivenResult({len(self)} frames, {len(self.muscle_names)} muscles, reserves on "
            f"{', '.join(self.reserve_coordinates) or 'none'}, k = {self.load_scale:g}; {status_counts(self.status)})"
        )

    def to_dataframe(self):
        """The frames as a pandas DataFrame: the columns of muscles.csv (N, mm, N·m)."""
        from limbmodel.io.dataframes import columns_to_dataframe

        return columns_to_dataframe(muscle_columns(self))

    def wrenches_dataframe(self):
        """The joint contact wrenches as a pandas DataFrame: the columns of forces_muscle_driven.csv."""
        from limbmodel.io.dataframes import columns_to_dataframe

        return columns_to_dataframe(contact_columns(self))


def muscle_columns(result: MuscleDrivenResult) -> list[Column]:
    """The columns of muscles.csv: t_s, per muscle force (N), activation and length (mm), reserves, checks."""
    cols: list[Column] = [("t_s", result.t_s, "%.9f")]
    for i, name in enumerate(result.muscle_names):
        cols += [
            (f"{name}_force_N", result.forces_N[:, i], "%.9f"),
            (f"{name}_activation", result.activations[:, i], "%.12f"),
            (f"{name}_length_mm", result.lengths_m[:, i] * 1e3, "%.9f"),
        ]
    for j, c in enumerate(result.reserve_coordinates):
        cols.append((reserve_column(c), result.reserves[:, j], "%.9f"))
    return cols + optimum_columns(result)


def contact_columns(result: MuscleDrivenResult) -> list[Column]:
    """The columns of forces_muscle_driven.csv: t_s, F12x_N … T43z_Nm, status."""
    return [
        ("t_s", result.t_s, "%.9f"),
        *_wrench_columns(result.wrenches, MULTI_ACTUATOR_JOINTS),
        ("status", result.status, "%s"),
    ]


def write_muscles(path, result: MuscleDrivenResult) -> None:
    """Write muscles.csv (atomically)."""
    _write_columns(path, muscle_columns(result))


def write_contact_forces(path, result: MuscleDrivenResult) -> None:
    """Write forces_muscle_driven.csv (atomically)."""
    _write_columns(path, contact_columns(result))
