"""One vocabulary for the per-frame status of every analysis.

Plain Python (no NumPy, no Pinocchio). Each status is a ``str``, so arrays of
statuses compare with ``==`` and print in result files as their value (``'ok'``).
``docs/conventions.md`` explains each one.
"""

from __future__ import annotations

from enum import Enum


class Status(str, Enum):
    """Per-frame status of a displacement, force or rates analysis; its value is what files show."""

    OK = "ok"
    UNREACHABLE = "unreachable"
    NO_CONVERGENCE = "no_convergence"
    BRANCH_JUMP = "branch_jump"
    SINGULAR = "singular"
    INFEASIBLE = "infeasible"
    MAX_ITERATIONS = "max_iterations"
    NON_FINITE = "non_finite"
    SHORT_RUN = "short_run"
    INPUT_SPIKE = "input_spike"
    MISSING_INPUT = "missing_input"
    INTERPOLATED = "interpolated"
    RESERVE_DOMINATED = "reserve_dominated"

    def __str__(self) -> str:
        return self.value


STATUS_MEANINGS: dict[Status, str] = {
    Status.OK: "the frame was solved; its numbers are valid",
    Status.UNREACHABLE: "the wrist is farther from the shoulder than humerus + radius can reach",
    Status.NO_CONVERGENCE: "Newton did not close the loops to the tolerance (the residual reached is reported)",
    Status.BRANCH_JUMP: "the posture changed out of proportion to the input change (another assembly branch)",
    Status.SINGULAR: "three-actuator: the chosen actuators cannot hold the mechanism in this posture",
    Status.INFEASIBLE: "multi-actuator: equilibrium and the bounds cannot be met together",
    Status.MAX_ITERATIONS: "multi-actuator: the solvers stopped before the QP's KKT conditions held to 1e-9",
    Status.NON_FINITE: "the numbers overflowed or were not finite (an absurd load)",
    Status.SHORT_RUN: "rates: too few consecutive solved frames here to differentiate (4, more with a low-pass)",
    Status.INPUT_SPIKE: "an input or load sample of this frame departs from its neighbours (Hampel test); NaN",
    Status.MISSING_INPUT: "an input or load value of this frame is missing (an empty or NaN cell); NaN",
    Status.INTERPOLATED: "an input or load value was missing or a spike and is bridged by a cubic spline "
    "(--fill-gaps); the numbers are those of the bridged input",
    Status.RESERVE_DOMINATED: "muscle-driven: a reserve actuator carries more than half its coordinate's load",
}

VALID_STATUSES: frozenset[Status] = frozenset({Status.OK, Status.INTERPOLATED})
"""Statuses of frames that hold numbers ('interpolated' ones from bridged input)."""


def status_counts(statuses) -> str:
    """How many frames have each status, most frequent first (for reprs and summaries).

    Parameters
    ----------
    statuses
        The per-frame statuses (strings or `Status` members).

    Returns
    -------
    str
        E.g. ``'ok 880, singular 9'``.
    """
    counts: dict[str, int] = {}
    for s in statuses:
        counts[str(s)] = counts.get(str(s), 0) + 1
    return ", ".join(f"{name} {n}" for name, n in sorted(counts.items(), key=lambda item: (-item[1], item[0])))
