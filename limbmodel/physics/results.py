"""Result objects of the force analyses: joint wrenches in frame 0, per-frame status.

Every wrench is the one link *i* exerts on link *j* (``F_ij``, ``T_ij``), in frame-0
components, N and N·m; each torque about the point given in :data:`MOMENT_POINTS`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limbmodel.names import MULTI_ACTUATOR_JOINTS as MULTI_ACTUATOR_JOINTS
from limbmodel.names import THREE_ACTUATOR_JOINTS as THREE_ACTUATOR_JOINTS
from limbmodel.status import Status, status_counts

MOMENT_POINTS: dict[str, str] = {"12": "J_A", "32": "J_B", "42": "J_C", "43": "J_Dr", "13": "J_E"}
"""The point each joint torque is taken about (docs/conventions.md, "Joint wrenches and signs")."""


@dataclass(repr=False)
class JointWrenches:
    """Per-frame joint wrenches, frame 0.

    Attributes
    ----------
    force_N
        Joint ``ij`` -> (N, 3) force F_ij that link i exerts on link j, N; e.g. ``force_N['32']``.
    torque_Nm
        Joint ``ij`` -> (N, 3) torque T_ij about the joint's point, N·m.
    """

    force_N: dict[str, np.ndarray]
    torque_Nm: dict[str, np.ndarray]

    @classmethod
    def from_array(cls, values: np.ndarray, joints: tuple[str, ...]) -> JointWrenches:
        """Joint wrenches as views into one array.

        Parameters
        ----------
        values
            (N, len(joints), 6): per frame and joint, (F, T) in frame 0, N and N·m.
        joints
            The joints ``ij``, in the array's order.

        Returns
        -------
        JointWrenches
            Views into ``values`` (no copy).
        """
        forces = {j: values[:, i, :3] for i, j in enumerate(joints)}
        return cls(forces, {j: values[:, i, 3:] for i, j in enumerate(joints)})

    @property
    def joints(self) -> tuple[str, ...]:
        return tuple(self.force_N)

    def blank(self, mask: np.ndarray) -> None:
        """Set the frames in ``mask`` to NaN, in place, so a bad frame never carries valid-looking numbers.

        Parameters
        ----------
        mask
            (N,) boolean mask of the frames to blank.
        """
        for j in self.joints:
            self.force_N[j][mask] = np.nan
            self.torque_Nm[j][mask] = np.nan

    def __repr__(self) -> str:
        n = len(next(iter(self.force_N.values()))) if self.force_N else 0
        return f"JointWrenches({n} frames, joints {', '.join(self.joints)}; N, N·m, frame 0)"


def flag_non_finite(status: np.ndarray, *columns: np.ndarray) -> np.ndarray:
    """Make ``non_finite`` every ``ok`` frame with a number that is not finite; return the mask of those frames.

    ``status`` (n,) is changed in place; each of ``columns`` has the frames on its first axis, (n,) or
    (n, ...). This is the one rule that every number of an ``ok`` frame is finite: each analysis decides its
    frames' statuses with it, over every number it reports.
    """
    finite = np.ones(len(status), dtype=bool)
    with np.errstate(invalid="ignore"):
        for c in columns:
            finite &= np.isfinite(np.asarray(c, dtype=float)).reshape(len(status), -1).all(axis=1)
    flagged = ~finite & (status == Status.OK)
    status[flagged] = Status.NON_FINITE
    return flagged


class FrameSeries:
    """Base of every per-frame result (Motion, Rates, both force analyses): one ``t_s`` (s) and one
    ``status`` per frame."""

    t_s: np.ndarray
    status: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of the frames whose status is ``ok``."""
        return self.status == Status.OK


@dataclass(repr=False)
class ThreeActuatorResult(FrameSeries):
    """Three-actuator force analysis of a trial.

    Attributes
    ----------
    t_s
        (N,) time, s.
    wrenches
        Joint wrenches of 12, 32, 42, 43 and 13, frame 0 (N, N·m).
    actuators
        The 3 actuated coordinates.
    efforts
        (N, 3) the generalized force each actuator applies along its coordinate's positive direction, on the
        distal body (N·m for angles, N for hD, r1x, r1y); e.g. for θ1 it is T12·Z0.
    cond
        (N,) the dimensionless singularity measure: the 1-norm condition number of the transposed 12×12
        frictionless-closure matrix with lengths in units of the humerus length (the same in any unit system).
    cond_si
        (N,) the same condition number in SI (metres and radians), a diagnostic.
    singular
        (N,) frames where the actuator set cannot hold the mechanism: ``cond`` above ``singular_cond``, or the
        matrix singular to working precision.
    status
        (N,) ``ok``, ``singular``, ``non_finite``, or the displacement status of a frame that did not converge.
    load_scale
        The factor k on the robot load.
    singular_cond
        The threshold on ``cond``.
    """

    t_s: np.ndarray
    wrenches: JointWrenches
    actuators: tuple[str, str, str]
    efforts: np.ndarray
    cond: np.ndarray
    cond_si: np.ndarray
    singular: np.ndarray
    status: np.ndarray
    load_scale: float
    singular_cond: float

    def __repr__(self) -> str:
        return (
            f"ThreeActuatorResult({len(self)} frames, actuators {', '.join(self.actuators)}, k = {self.load_scale:g}, "
            f"singular_cond {self.singular_cond:g}; {status_counts(self.status)})"
        )

    def to_dataframe(self):
        """The frames as a pandas DataFrame: the columns of forces_three_actuator.csv, in its units (N, N·m)."""
        from limbmodel.io.dataframes import columns_to_dataframe
        from limbmodel.io.writers import three_actuator_columns

        return columns_to_dataframe(three_actuator_columns(self))


@dataclass(repr=False)
class MultiActuatorResult(FrameSeries):
    """Multi-actuator (load-sharing QP) force analysis of a trial.

    Attributes
    ----------
    t_s
        (N,) time, s.
    wrenches
        Joint wrenches of 12, 32, 42 and 43, frame 0 (N, N·m).
    objective
        (N,) the objective J of the paper's eq. (24), SI units.
    primal_residual
        (N,) the largest bound violation, N or N·m (0 without bounds: equilibrium holds by construction), from
        the final point (:func:`limbmodel.physics.sharing.kkt_residuals`).
    dual_residual
        (N,) the larger of the max-abs stationarity residual on the feasible set and any bound multiplier whose
        bound is not met, from the final point.
    iterations
        (N,) ProxSuite's iteration counts plus the active-set method's changes (0 for the exact solve without
        bounds).
    status
        (N,) ``ok`` where the KKT conditions hold to 1e-9 and every number is finite; ``infeasible`` where
        equilibrium and bounds cannot be met together; ``max_iterations`` where the KKT conditions do not hold;
        ``non_finite`` for an absurd load (a number overflowed); or the displacement status of a frame that
        has no configuration.
    load_scale
        The factor k on the robot load.
    """

    t_s: np.ndarray
    wrenches: JointWrenches
    objective: np.ndarray
    primal_residual: np.ndarray
    dual_residual: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    load_scale: float

    def __repr__(self) -> str:
        return f"MultiActuatorResult({len(self)} frames, k = {self.load_scale:g}; {status_counts(self.status)})"

    def to_dataframe(self):
        """The frames as a pandas DataFrame: the columns of forces_multi_actuator.csv, in its units (N, N·m)."""
        from limbmodel.io.dataframes import columns_to_dataframe
        from limbmodel.io.writers import multi_actuator_columns

        return columns_to_dataframe(multi_actuator_columns(self))
