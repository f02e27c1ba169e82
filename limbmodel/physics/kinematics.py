"""The displacement analysis: the 12 closure equations solved frame by frame for the free coordinates.

Frames are followed along one assembly branch by continuation (:class:`BranchTracker`). Distances are
made unit-free with one characteristic length of the limb, ``L = |³r_AB| + |⁷r_BE|`` (humerus plus
radius, the reach; 0.58 m for the paper's limb): an angle counts in rad, a length in units of L, and
the size of a change is the largest of its unit-free components (the max-norm).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from limbmodel.errors import InvalidParameterError, ShapeError, UnknownCoordinateError
from limbmodel.model.kernel import kernel_array, kernel_module
from limbmodel.model.limb import NATURAL_POSTURE, LimbModel
from limbmodel.model.params import LimbParameters
from limbmodel.names import COORDINATES, INPUTS, TRANSLATIONS
from limbmodel.physics.results import FrameSeries
from limbmodel.status import status_counts

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class SolverSettings:
    """Newton and continuation settings of the displacement analysis.

    The continuation settings are unit-free (angles in rad, lengths in units of the limb's length L, see the
    module docstring).

    Attributes
    ----------
    tolerance
        Convergence threshold on the max-abs closure residual, m / rad.
    max_iterations
        Newton iterations allowed per solve.
    max_backtracks
        Halvings of a Newton step allowed by the line search.
    max_input_step
        Largest input change solved in one Newton solve; larger changes are walked in sub-steps.
    min_input_step
        Smallest sub-step tried before giving up.
    max_input_path
        Largest input change followed from one good frame to the next.
    max_deviation_ratio
        Largest allowed ratio of the posture's deviation from its first-order prediction to the input change
        (above it the solve landed on another branch).
    deviation_floor
        Absolute allowance for that deviation (solver precision).
    max_substeps
        Sub-step budget of one frame.
    """

    tolerance: float = 1e-10
    max_iterations: int = 30
    max_backtracks: int = 20
    max_input_step: float = 0.05
    min_input_step: float = 1e-5
    max_input_path: float = TWO_PI
    max_deviation_ratio: float = 1.0
    deviation_floor: float = 1e-6
    max_substeps: int = 500

    def __post_init__(self):
        if not (
            self.tolerance > 0
            and self.max_iterations >= 1
            and self.max_backtracks >= 0
            and 0 < self.min_input_step <= self.max_input_step <= self.max_input_path
            and self.max_deviation_ratio > 0
            and self.deviation_floor >= 0
            and self.max_substeps >= 1
        ):
            raise InvalidParameterError(f"invalid solver settings: {self}")


@dataclass
class FrameSolution:
    """One frame's closure solve: q (Pinocchio order), max-abs residual, iterations, status.

    ``cond`` is the unit-free conditioning of the closure at q (see :meth:`DisplacementSolver.conditioning`),
    NaN where not computed.
    """

    q: np.ndarray
    residual: float
    iterations: int
    status: str
    cond: float = float("nan")


class DisplacementSolver:
    """Solves the closure for the free coordinates with 3 coordinates locked.

    Newton's method with a backtracking line search on the residual norm, and a
    damped least-squares (Levenberg-Marquardt) step where the Newton matrix is
    singular. With r1x and r1y locked, a wrist beyond the reach of humerus plus
    radius is reported 'unreachable' at once; any other failure to close the loops
    is 'no_convergence'. The LU factors of the Newton matrix
    are kept from step to step (and, when :class:`BranchTracker` hands them over, from
    the last good frame) while they still contract the residual at least
    ``1 / 100`` times per step; otherwise the exact Jacobian is recomputed.
    ``locked`` may be any 3 of :data:`limbmodel.model.limb.COORDINATES`.

    This class sets up the unit-free scales; the solve itself runs in the compiled kernel
    (``limbmodel._kernel.Displacement``, ``cpp/displacement.hpp``), the only implementation.
    """

    def __init__(self, limb: LimbModel, locked: Sequence[str] = INPUTS, settings: SolverSettings | None = None):
        self.limb = limb
        self.locked = validate_coordinate_set(locked, "locked coordinates")
        self.settings = settings or SolverSettings()
        self.locked_idx = limb.indices(self.locked)
        self.free_idx = limb.other_indices(self.locked)
        # With r1x and r1y locked, a wrist farther from the shoulder than humerus + radius is out of reach.
        p = limb.params
        self.length_m = float(np.linalg.norm(p.r3_AB) + np.linalg.norm(p.r7_BE))
        """The characteristic length L of the limb (m): humerus + radius, also the reach."""
        wrist_xy = tuple(self.locked.index(c) for c in ("r1x", "r1y")) if {"r1x", "r1y"} <= set(self.locked) else None
        # unit-free scales: a change of q times ``q_scale`` is in rad or units of L
        names = {limb.index(n): n for n in COORDINATES}
        self.q_scale = np.array([1.0 / self.length_m if names[i] in TRANSLATIONS else 1.0 for i in range(limb.nq)])
        self.free_angle_idx = np.array([i for i in self.free_idx if names[i] not in TRANSLATIONS], dtype=int)
        # residual rows: loop 1 (linear m, angular rad), loop 2 (linear m, angular rad); columns: free coordinates
        row_scale = np.repeat([1.0 / self.length_m, 1.0, 1.0 / self.length_m, 1.0], 3)
        jacobian_scale = np.outer(row_scale, 1.0 / self.q_scale[self.free_idx])
        s = self.settings
        self.core = kernel_module().Displacement(
            limb.kernel, tuple(self.locked_idx.tolist()), tuple(self.free_idx.tolist()), self.q_scale,
            self.free_angle_idx.tolist(), jacobian_scale, wrist_xy, self.length_m, limb.r1z_m,
            s.tolerance, s.max_iterations, s.max_backtracks, s.max_input_step, s.min_input_step,
            s.max_input_path, s.max_deviation_ratio, s.deviation_floor, s.max_substeps,
        )  # fmt: skip
        """The kernel's solver: Newton, and the continuation state of :class:`BranchTracker`."""

    def reachable(self, locked_values: np.ndarray) -> bool:
        """False only when r1x and r1y are locked and put the wrist beyond humerus + radius."""
        return self.core.reachable(kernel_array(locked_values, "locked_values", (3,)))

    def closed_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(free, locked) columns of the closure Jacobian at a closed q.

        There the residual's Jacobian equals the relative-twist Jacobian (to the closure tolerance),
        which is cheaper to compute.
        """
        return self.core.closed_jacobian(kernel_array(q, "q", (self.limb.nq,)))

    def conditioning(self, jf: np.ndarray) -> float:
        """Unit-free condition number of free closure Jacobian columns ``jf`` (12, 12).

        The translational residual rows are divided by L and the length columns multiplied by L, so
        the number does not depend on units; it is the inf-norm condition number (inf if singular).
        """
        return self.core.conditioning(kernel_array(jf, "jf", (12, 12)))

    def solve(self, q_guess: np.ndarray, locked_values: np.ndarray) -> FrameSolution:
        """Solve one frame by Newton alone from ``q_guess``, the locked coordinates set to ``locked_values``."""
        values = kernel_array(locked_values, "locked_values", (3,), note=f"{', '.join(self.locked)}")
        return FrameSolution(*self.core.solve(kernel_array(q_guess, "q_guess", (self.limb.nq,)), values))


class BranchTracker:
    """Follows one assembly branch frame by frame (homotopy continuation).

    Each frame continues from the last good frame (its *anchor*) only: a frame that is not ``ok``
    leaves no state behind (no warm start, LU factors or history), so the frames after a bad sample
    come out exactly as if that sample were absent. From the anchor (q_a, v_a) the locked inputs are
    walked to the new values v in sub-steps of unit-free size at most ``max_input_step`` (one step on
    a smooth trial). Each sub-step starts from the first-order (tangent) prediction
    ``q_pred = q + dq/dv · Δv`` and is accepted only if its solution q satisfies the continuity test

        ‖q − q_pred‖ ≤ max_deviation_ratio · ‖Δv‖ + deviation_floor     (unit-free max-norms),

    i.e. the posture changed in proportion to the input change. On a smooth branch the deviation is
    second order in ‖Δv‖; a solve that lands on another assembly branch deviates by O(1). A failed
    sub-step is halved; below ``min_input_step`` the frame is ``branch_jump`` (it closed, on another
    branch) or ``no_convergence`` (it did not close, e.g. past a fold of the branch). Input changes
    beyond ``max_input_path`` (or beyond ``max_substeps``) are not followed: ``no_convergence``.
    Angles are reported continuously: each sub-step's solution is taken as the 2π copy nearest its
    prediction and never re-wrapped, so no angle winds by 360°, and a frame is within ±180° of the
    previous good one whenever the posture itself moved less than 180° in every angle (always on a
    smooth trial). The first anchor's angles are in [-180°, 180°]. Re-wrapping each frame against the
    previous one instead would report the frames after a 180°-plus excursion 360° away from the clean
    trial's.

    The tracker's state lives in its solver's kernel (``solver.core``): one tracker per solver.
    Before the first anchor, a frame is solved by Newton alone from ``q0``.
    """

    def __init__(self, solver: DisplacementSolver, q0: np.ndarray):
        self.solver = solver
        self.q0 = kernel_array(q0, "q0", (solver.limb.nq,))
        solver.core.reset(self.q0)

    def start_at(self, q_guess: np.ndarray, locked_values: np.ndarray) -> bool:
        """Make the closed posture near ``q_guess`` at ``locked_values`` the first anchor (the *home* posture).

        Every frame is then reached by continuation from home, the first one included, so a corrupted first
        sample cannot put the whole trial on another branch. False (and no anchor) if it does not close.
        """
        nq = self.solver.limb.nq
        return self.solver.core.start_at(
            kernel_array(q_guess, "q_guess", (nq,)), kernel_array(locked_values, "locked_values", (3,))
        )

    def step(self, locked_values: np.ndarray) -> FrameSolution:
        """Solve the next frame; on ``ok`` it becomes the anchor of the frames that follow."""
        return FrameSolution(*self.solver.core.step(kernel_array(locked_values, "locked_values", (3,))))

    def run(
        self, locked_values: np.ndarray, progress: Callable[[int, int], None] | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`step` over every row of ``locked_values`` (N, 3), in the kernel.

        Returns q (N, nq; NaN where not ok), residual (N,), status (N, str), iterations (N,) and cond (N,).
        ``progress(done, N)`` is called every few hundred frames and at the end.
        """
        core = self.solver.core
        values = kernel_array(locked_values, "locked_values", ("N", 3))
        q, residual, codes, iterations, cond = core.run(values, progress)
        return q, residual, np.array(kernel_module().STATUS_NAMES)[codes], iterations, cond


def validate_coordinate_set(names: Sequence[str], what: str) -> tuple[str, str, str]:
    """Check a set of 3 distinct coordinates.

    Parameters
    ----------
    names
        A sequence of coordinates, or one comma-separated string.
    what
        What they are, for the error message (e.g. 'actuators').

    Returns
    -------
    tuple of str
        The three names.

    Raises
    ------
    UnknownCoordinateError
        For a name that is not a coordinate.
    InvalidParameterError
        Unless there are exactly 3 distinct names.
    """
    if isinstance(names, str):  # "theta1,theta2,theta3", as on the command line
        names = names.split(",")
    names = tuple(str(n).strip() for n in names)
    for n in names:
        if n not in COORDINATES:
            raise UnknownCoordinateError(n, COORDINATES)
    if len(names) != 3 or len(set(names)) != 3:
        raise InvalidParameterError(f"{what} must be 3 distinct coordinates, got {', '.join(names) or 'none'}")
    return names  # type: ignore[return-value]


DETERMINING_COND = 1e12
"""A set of 3 locked coordinates whose free closure Jacobian at the closed natural posture has a unit-free
condition number above this leaves the closure a free motion: it does not determine the mechanism. Such sets
are singular structurally (cond 1e16 and more); a determining set's posture-dependent peaks stay far below."""


def check_determines(limb: LimbModel, locked: Sequence[str], what: str = "the inputs") -> tuple[str, str, str]:
    """``locked`` (3 coordinates, checked) if locking them determines the mechanism, else an
    :class:`~limbmodel.errors.InvalidParameterError` naming the determining sets that share two of them.

    The test: the free columns of the closure Jacobian at the closed natural posture have full rank
    (unit-free cond below :data:`DETERMINING_COND`).
    """
    names = validate_coordinate_set(locked, what)
    q_home, inputs = natural_home(limb)
    home = DisplacementSolver(limb, INPUTS).solve(q_home, inputs)
    q = home.q if home.status == "ok" else q_home

    def determines(s: Sequence[str]) -> bool:
        solver = DisplacementSolver(limb, s)
        return bool(solver.conditioning(solver.closed_jacobian(q)[0]) < DETERMINING_COND)

    if determines(names):
        return names
    alternatives = [
        ",".join(s) for k in range(3) for c in COORDINATES
        if c not in names and determines(s := tuple(c if j == k else n for j, n in enumerate(names)))
    ]  # fmt: skip
    shown = "; ".join(alternatives[:12]) + (" ..." if len(alternatives) > 12 else "")
    raise InvalidParameterError(
        f"{what} {', '.join(names)} do not determine the mechanism (with them locked the closure keeps a free "
        f"motion); sets that do and share two of them: {shown or 'none'}; the robot's: {','.join(INPUTS)}"
    )


@dataclass(repr=False)
class Motion(FrameSeries):
    """The displacement analysis of a trial: per-frame coordinates in SI.

    ``motion['theta4']`` gives one coordinate (N,): rad, or m for hD, r1x, r1y. Rows of frames whose status is
    not ``ok`` are NaN.

    Attributes
    ----------
    t_s
        (N,) time, s.
    q
        (N, nq) configuration in Pinocchio's order (see `LimbModel.index`), rad and m.
    closure_residual
        (N,) max-abs closure residual reached on each frame, m / rad (NaN for ``branch_jump``).
    status
        (N,) per-frame status.
    iterations
        (N,) Newton iterations, summed over a frame's sub-steps.
    locked
        The 3 locked coordinates.
    r1z_m
        Height of the robot plane, m.
    closure_cond
        (N,) unit-free ∞-norm condition number of the closure's free Jacobian at the solution (NaN where not ok).
    """

    t_s: np.ndarray
    q: np.ndarray
    closure_residual: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    locked: tuple[str, ...]
    r1z_m: float
    _index: dict = field(repr=False, default_factory=dict)
    closure_cond: np.ndarray | None = None
    closure_digest: str | None = field(default=None, repr=False)
    """:func:`closure_digest` of the limb it was solved on and of ``q`` (None: not known). The force analyses
    re-check the closure of a motion only when it does not match (``statics.check_motion_closes``)."""

    def __post_init__(self):
        if self.closure_cond is None:
            self.closure_cond = np.full(len(self.t_s), np.nan)

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._index:
            raise UnknownCoordinateError(name, COORDINATES)
        return self.q[:, self._index[name]]

    def __repr__(self) -> str:
        res = self.closure_residual[self.ok]
        worst = f", max closure residual {res.max():.1e}" if res.size else ""
        span = f", t = {self.t_s[0]:g}..{self.t_s[-1]:g} s" if len(self) else ""
        return f"Motion({len(self)} frames{span}, locked {', '.join(self.locked)}; {status_counts(self.status)}{worst})"

    def to_dataframe(self):
        """The frames as a pandas DataFrame: the columns of displacement.csv, in its units (deg, mm)."""
        from limbmodel.io.dataframes import columns_to_dataframe
        from limbmodel.io.writers import displacement_columns

        return columns_to_dataframe(displacement_columns(self))


def natural_home(limb: LimbModel, near_theta11_rad: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The natural posture and the inputs (r1x m, r1y m, theta11 rad) it nearly closes at.

    The natural posture: docs/conventions.md, "The assembly branch". The wrist inputs are where the natural
    posture puts J_E = J_B + R_0_7 ⁷r_BE; theta11 is the posture's own.

    The wrist inputs are where the natural posture puts J_E = J_B + R_0_7 ⁷r_BE; theta11 is the posture's own,
    or with ``near_theta11_rad`` (a trial's first θ11) the posture's own plus the whole turns (2π k) that bring
    it nearest that value. θ11 is a revolute angle, so a whole turn changes no body's placement: the posture is
    the same, and a trial given at θ11 + 360° (or 720°) continues from it exactly as the unshifted trial does.

    Parameters
    ----------
    limb
        The model.
    near_theta11_rad
        A trial's first θ11, rad; None: the posture's own θ11.

    Returns
    -------
    tuple
        (q (nq,), rad and m; the inputs (3,): r1x m, r1y m, theta11 rad).
    """
    theta11 = NATURAL_POSTURE["theta11"]
    if near_theta11_rad is not None and math.isfinite(near_theta11_rad):
        theta11 += 2.0 * math.pi * round((near_theta11_rad - theta11) / (2.0 * math.pi))
    q = limb.natural_posture(0.0, 0.0, theta11)
    radius = limb.frame_placement(q, "radius")
    j_e = radius.translation + radius.rotation @ limb.params.r7_BE
    values = np.array([j_e[0], j_e[1], theta11])
    q[limb.indices(INPUTS)] = values
    return q, values


def closure_digest(params: LimbParameters, r1z_m: float, q: np.ndarray) -> str:
    """SHA-256 (hex) of what the loop closure of postures ``q`` depends on: the bone vectors, r1z (m) and q."""
    h = hashlib.sha256()
    for f in dataclasses.fields(params):
        if f.name[:1] == "r" and f.name[1:2].isdigit():
            h.update(np.ascontiguousarray(getattr(params, f.name), dtype=float).tobytes())
    h.update(np.float64(r1z_m).tobytes())
    h.update(np.ascontiguousarray(q, dtype=float).tobytes())
    return h.hexdigest()


HOME_TURN_FRAMES = 5
"""The whole turns added to the natural posture's θ11 are chosen from the median θ11 of this many first frames,
so that one corrupted first sample cannot choose them."""


def _opening_theta11(theta11_rad: np.ndarray) -> float | None:
    """The median of the first :data:`HOME_TURN_FRAMES` finite θ11 values, rad (None if there is none)."""
    first = theta11_rad[np.isfinite(theta11_rad)][:HOME_TURN_FRAMES]
    return float(np.median(first)) if first.size else None


def solve_displacement(
    limb: LimbModel,
    locked_values: np.ndarray,
    t_s: np.ndarray | None = None,
    locked: Sequence[str] = INPUTS,
    q0: np.ndarray | None = None,
    settings: SolverSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Motion:
    """Solve the closure frame by frame, following one assembly branch (see `BranchTracker`).

    By default (no ``q0``, the inputs locked) every frame is continued from the closed natural posture
    ([`natural_home`][limbmodel.physics.kinematics.natural_home], its θ11 shifted by the whole turns that bring
    it nearest the trial's opening θ11: a trial at θ11 + 360° solves as the unshifted one, with θ11 as given)
    or the last good frame. With ``q0``, or other locked coordinates, the first good frame is solved from
    ``q0`` (by default the natural posture) by Newton alone, and each later frame is continued from the last
    good one. Arrays of another shape, or not of real numbers, are a :class:`~limbmodel.errors.ShapeError`.

    Parameters
    ----------
    limb
        The model, with the robot plane at the trial's r1z.
    locked_values
        (N, 3): the values of the ``locked`` coordinates per frame, m or rad (by default r1x, r1y, θ11).
    t_s
        (N,) time of each frame, s (default 0, 1, ...).
    locked
        The 3 locked coordinates (default the inputs r1x, r1y, theta11).
    q0
        (nq,) start configuration (rad, m) of the first frame; None: the natural posture.
    settings
        The solver's tolerances and limits (default [`SolverSettings()`][limbmodel.physics.kinematics.SolverSettings]).
    progress
        ``progress(done, total)``, called every 256 frames and at the end.

    Returns
    -------
    Motion
        Every coordinate per frame (rad, m), with each frame's status, residual (max-abs, m and rad),
        iterations and ``closure_cond``; frames that are not ``ok`` are NaN.
    """
    solver = DisplacementSolver(limb, locked, settings)
    values = kernel_array(locked_values, "locked_values", ("N", 3), note=", ".join(solver.locked))
    n = values.shape[0]
    if n == 0:
        raise ShapeError(f"locked_values must be (N, 3) with N >= 1, got shape {values.shape}")
    times = np.arange(n, dtype=float) if t_s is None else kernel_array(t_s, "t_s", (n,), note="one time per frame")
    if q0 is not None:
        q0 = kernel_array(q0, "q0", (limb.nq,))
    home = None
    if q0 is None:
        guess_inputs = dict(zip(solver.locked, values[0], strict=True))
        q0 = limb.natural_posture(
            guess_inputs.get("r1x", 0.0), guess_inputs.get("r1y", 0.0),
            guess_inputs.get("theta11", NATURAL_POSTURE["theta11"]),
        )
        if solver.locked == INPUTS:
            home = natural_home(limb, near_theta11_rad=_opening_theta11(values[:, 2]))
    tracker = BranchTracker(solver, q0)
    if home is not None:
        tracker.start_at(
            *home
        )  # the anatomical branch is the one through the natural posture (docs/conventions.md, "The assembly branch")
    q_out, res, status, iters, cond = tracker.run(values, progress)
    return Motion(
        t_s=times,
        q=q_out,
        closure_residual=res,
        status=status,
        iterations=iters,
        locked=solver.locked,
        r1z_m=limb.r1z_m,
        _index={name: limb.index(name) for name in COORDINATES},
        closure_cond=cond,
        closure_digest=closure_digest(limb.params, limb.r1z_m, q_out),
    )
