"""The displacement analysis: the 12 closure equations solved frame by frame for the free coordinates.

Frames are followed along one assembly branch by continuation (:class:`BranchTracker`). Distances are
made unit-free with one characteristic length of the limb, ``L = |³r_AB| + |⁷r_BE|`` (humerus plus
radius, the reach; 0.58 m for the paper's limb): an angle counts in rad, a length in units of L, and
the size of a change is the largest of its unit-free components (the max-norm).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from limbmodel.errors import InvalidParameterError, UnknownCoordinateError
from limbmodel.model.limb import NATURAL_POSTURE, LimbModel
from limbmodel.names import COORDINATES, INPUTS, TRANSLATIONS
from limbmodel.physics.closure import ClosureEvaluator
from limbmodel.physics.linalg import LU
from limbmodel.physics.results import FrameSeries
from limbmodel.status import Status, status_counts

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class SolverSettings:
    """Newton and continuation settings.

    ``tolerance`` is on the max-abs closure residual (m / rad). The continuation ones are unit-free
    (angles in rad, lengths in units of the limb's length L, see the module docstring):
    ``max_input_step`` is the largest input change solved in one Newton solve (larger changes are walked
    in sub-steps), ``min_input_step`` the smallest sub-step tried before giving up, ``max_input_path``
    the largest input change followed from one good frame to the next, ``max_deviation_ratio`` the
    largest allowed ratio of the posture's deviation from its first-order prediction to the input
    change (above it the solve landed on another branch), ``deviation_floor`` an absolute allowance
    for that deviation (solver precision), and ``max_substeps`` the sub-step budget of one frame.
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
    ``1 / REUSE_CONTRACTION`` times per step; otherwise the exact Jacobian is recomputed.
    ``locked`` may be any 3 of :data:`limbmodel.model.limb.COORDINATES`.
    """

    REUSE_CONTRACTION = 100.0

    def __init__(self, limb: LimbModel, locked: Sequence[str] = INPUTS, settings: SolverSettings | None = None):
        self.limb = limb
        self.locked = validate_coordinate_set(locked, "locked coordinates")
        self.settings = settings or SolverSettings()
        self.locked_idx = limb.indices(self.locked)
        self.free_idx = limb.other_indices(self.locked)
        self.evaluator = ClosureEvaluator(limb)
        # With r1x and r1y locked, a wrist farther from the shoulder than humerus + radius is out of reach.
        p = limb.params
        self._reach_m = float(np.linalg.norm(p.r3_AB) + np.linalg.norm(p.r7_BE))
        self.length_m = self._reach_m
        """The characteristic length L of the limb (m): humerus + radius."""
        self._wrist_xy = [self.locked.index(c) for c in ("r1x", "r1y")] if {"r1x", "r1y"} <= set(self.locked) else None
        # unit-free scales: a change of q times ``q_scale`` is in rad or units of L
        names = {limb.index(n): n for n in COORDINATES}
        self.q_scale = np.array([1.0 / self.length_m if names[i] in TRANSLATIONS else 1.0 for i in range(limb.nq)])
        self._input_scale = self.q_scale[self.locked_idx].tolist()
        self.free_angle_idx = np.array([i for i in self.free_idx if names[i] not in TRANSLATIONS], dtype=int)
        # residual rows: loop 1 (linear m, angular rad), loop 2 (linear m, angular rad); columns: free coordinates
        row_scale = np.repeat([1.0 / self.length_m, 1.0, 1.0 / self.length_m, 1.0], 3)
        self._jacobian_scale = np.outer(row_scale, 1.0 / self.q_scale[self.free_idx])
        self._lu: LU | None = None
        self._jf: np.ndarray | None = None

    def _refresh(self, q: np.ndarray) -> None:
        """Exact Newton matrix (free columns of the closure Jacobian) at q, and its LU factors."""
        self.evaluator.evaluate(q, with_jacobian=True)
        self._jf = self.evaluator.jacobian[:, self.free_idx]
        self._lu = LU(self._jf)

    def closed_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(free, locked) columns of the closure Jacobian at a closed q.

        There the residual's Jacobian equals the relative-twist Jacobian (to the closure tolerance),
        which is cheaper to compute.
        """
        jt = self.evaluator.twist_jacobian_at(q)
        return jt[:, self.free_idx], jt[:, self.locked_idx]

    def _step(self, r: np.ndarray) -> np.ndarray:
        if self._lu.singular:
            return self._damped_step(self._jf, r)
        return -self._lu.solve(r)

    def _try(self, q: np.ndarray, step: np.ndarray, alpha: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
        q_try = q.copy()
        q_try[self.free_idx] += step if alpha == 1.0 else alpha * step
        r_try = self.evaluator.evaluate(q_try)
        return q_try, r_try, float(r_try @ r_try)

    def reachable(self, locked_values: np.ndarray) -> bool:
        """False only when r1x and r1y are locked and put the wrist beyond humerus + radius."""
        if self._wrist_xy is None:
            return True
        x, y = locked_values[self._wrist_xy[0]], locked_values[self._wrist_xy[1]]
        return not (x * x + y * y + self.limb.r1z_m**2 > self._reach_m**2)

    def scaled_size(self, dq: np.ndarray) -> float:
        """Unit-free size of a change of q (nq,): the largest |angle change| (rad) or |length change| / L."""
        return float(np.abs(dq * self.q_scale).max())

    def input_size(self, dv: np.ndarray) -> float:
        """Unit-free size of a change of the locked values (3,), as :meth:`scaled_size`; NaN stays NaN."""
        (x, y, z), (a, b, c) = dv.tolist(), self._input_scale
        return max(abs(x) * a, abs(y) * b, abs(z) * c) if math.isfinite(x + y + z) else float("nan")

    def conditioning(self, jf: np.ndarray, lu: LU | None = None) -> float:
        """Unit-free condition number of free closure Jacobian columns ``jf`` (12, 12).

        The translational residual rows are divided by L and the length columns multiplied by L, so
        the number does not depend on units; it is the inf-norm condition number (inf if singular).
        ``lu``, the factors of ``jf`` when at hand, saves factoring the scaled matrix.
        """
        return (lu or LU(jf)).cond_of_scaled(self._jacobian_scale)

    def solve(self, q_guess: np.ndarray, locked_values: np.ndarray) -> FrameSolution:
        """Solve one frame from ``q_guess`` with the locked coordinates set to ``locked_values``."""
        if np.shape(locked_values) != (3,):
            raise InvalidParameterError(
                f"locked_values must hold 3 values, for {', '.join(self.locked)}; got shape {np.shape(locked_values)}"
            )
        q = np.array(q_guess, dtype=float)
        q[self.locked_idx] = locked_values
        if not self.reachable(locked_values):
            return FrameSolution(q, float(np.abs(self.evaluator.evaluate(q)).max()), 0, Status.UNREACHABLE)
        return self._newton(q)

    def _newton(self, q: np.ndarray) -> FrameSolution:
        """Newton from q (owned, locked coordinates already set; the wrist within reach)."""
        s = self.settings
        r = self.evaluator.evaluate(q).copy()
        norm2 = float(r @ r)
        for it in range(s.max_iterations + 1):
            err = float(np.abs(r).max())
            if not math.isfinite(err):
                self._lu = None
                return FrameSolution(q, err, it, Status.NO_CONVERGENCE)
            if err <= s.tolerance:
                return FrameSolution(q, err, it, Status.OK)
            if it == s.max_iterations:
                break
            accepted = False
            if self._lu is not None:  # reuse the factors while they contract the residual fast
                q_try, r_try, n_try = self._try(q, self._step(r))
                accepted = n_try * self.REUSE_CONTRACTION**2 <= norm2
            if not accepted:
                self._refresh(q)
                step, alpha = self._step(r), 1.0
                for _ in range(s.max_backtracks + 1):
                    q_try, r_try, n_try = self._try(q, step, alpha)
                    if n_try <= (1.0 - 1e-4 * alpha) * norm2:
                        accepted = True
                        break
                    alpha *= 0.5
            if not accepted:
                q_try, r_try, n_try = self._try(q, self._damped_step(self._jf, r))
                if not n_try < norm2:  # a stall (a reachable wrist, e.g. past a fold): not 'unreachable'
                    self._lu = None
                    return FrameSolution(q, err, it, Status.NO_CONVERGENCE)
            q, r, norm2 = q_try, r_try.copy(), n_try
        self._lu = None
        return FrameSolution(q, float(np.abs(r).max()), s.max_iterations, Status.NO_CONVERGENCE)

    @staticmethod
    def _damped_step(jf: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Levenberg-Marquardt step, damping scaled to the residual."""
        g = jf.T @ r
        mu = max(1e-12, float(r @ r))
        return -np.linalg.solve(jf.T @ jf + mu * np.eye(jf.shape[1]), g)


@dataclass
class _Anchor:
    """The last good frame: its closed q, locked values, and the exact Newton matrix there."""

    q: np.ndarray
    values: np.ndarray
    lu: LU
    jf: np.ndarray
    j_locked: np.ndarray
    cond: float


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
    """

    def __init__(self, solver: DisplacementSolver, q0: np.ndarray):
        self.solver = solver
        self.q0 = np.asarray(q0, dtype=float)
        self.anchor: _Anchor | None = None

    def start_at(self, q_guess: np.ndarray, locked_values: np.ndarray) -> bool:
        """Make the closed posture near ``q_guess`` at ``locked_values`` the first anchor (the *home* posture).

        Every frame is then reached by continuation from home, the first one included, so a corrupted first
        sample cannot put the whole trial on another branch. False (and no anchor) if it does not close.
        """
        self.anchor = None
        return self._first_anchor(q_guess, np.array(locked_values, dtype=float)).status == Status.OK

    def _first_anchor(self, q_guess: np.ndarray, v: np.ndarray) -> FrameSolution:
        """Newton alone from q_guess (no anchor yet); if it closes, the solution, angles in [-180°, 180°], anchors."""
        s = self.solver
        s._lu = s._jf = None
        sol = s.solve(q_guess, v)
        if sol.status == Status.OK:
            sol.q[s.free_angle_idx] -= TWO_PI * np.round(sol.q[s.free_angle_idx] / TWO_PI)
            self._set_anchor(sol.q, v)
        return sol

    def step(self, locked_values: np.ndarray) -> FrameSolution:
        """Solve the next frame; on ``ok`` it becomes the anchor of the frames that follow."""
        v = np.array(locked_values, dtype=float)
        if v.shape != (3,):
            raise InvalidParameterError(f"locked_values must hold 3 values, got shape {v.shape}")
        if not math.isfinite(float(v.sum())):
            return self._failed(Status.NO_CONVERGENCE)
        sol = self._first_anchor(self.q0, v) if self.anchor is None else self._continue(v)
        if sol.status != Status.OK:
            return self._failed(sol.status, sol.residual, sol.iterations)
        sol.cond = self.anchor.cond
        return sol

    def _failed(self, status: str, residual: float = float("nan"), iterations: int = 0):
        """A frame that is not ok: NaN numbers; the solver goes back to the anchor's state."""
        a = self.anchor
        self.solver._lu, self.solver._jf = (a.lu, a.jf) if a is not None else (None, None)
        if status == Status.BRANCH_JUMP:
            residual = float("nan")  # it closed, on another branch: no valid-looking residual
        q = np.full(self.solver.limb.nq, np.nan)
        return FrameSolution(q, residual, iterations, status)

    def _set_anchor(self, q: np.ndarray, v: np.ndarray) -> None:
        jf, jl = self.solver.closed_jacobian(q)
        lu = LU(jf)
        self.anchor = _Anchor(q, v, lu, jf, jl, self.solver.conditioning(jf, lu))
        self.solver._lu, self.solver._jf = lu, jf

    def _continue(self, v_b: np.ndarray) -> FrameSolution:
        s, st = self.solver, self.solver.settings
        a = self.anchor
        if not s.reachable(v_b):
            return s.solve(a.q, v_b)  # 'unreachable' at once, with the residual at the anchor's posture
        dv = v_b - a.values
        dist = s.input_size(dv)
        if not dist <= st.max_input_path:
            return FrameSolution(a.q, float("nan"), 0, Status.NO_CONVERGENCE)
        h_max = 1.0 if dist <= st.max_input_step else st.max_input_step / dist
        h_min = min(1.0, st.min_input_step / dist) if dist > 0 else 1.0
        h, t = h_max, 0.0
        q, v, lu, jf, jl = a.q, a.values, a.lu, a.jf, a.j_locked
        fa = s.free_angle_idx
        iterations = 0
        for _ in range(st.max_substeps):
            t_new = min(1.0, t + h)
            v_new = v_b if t_new == 1.0 else a.values + t_new * dv
            step_v = v_new - v
            pred = q.copy()
            if not lu.singular:  # first-order (tangent) prediction: dq_free = -Jf⁻¹ J_locked dv
                pred[s.free_idx] -= lu.solve(jl @ step_v)
            pred[s.locked_idx] = v_new
            s._lu, s._jf = lu, jf  # every attempt starts from the Newton matrix at q
            sol = s._newton(pred)
            iterations += sol.iterations
            closed = sol.status == Status.OK
            if closed:
                allowed = st.max_deviation_ratio * (t_new - t) * dist + st.deviation_floor  # (t_new - t) dist = |Δv|
                deviation = s.scaled_size(sol.q - pred)
                if deviation > allowed:  # perhaps the same posture with an angle 360° away
                    sol.q[fa] += TWO_PI * np.round((pred[fa] - sol.q[fa]) / TWO_PI)
                    deviation = s.scaled_size(sol.q - pred)
                if deviation <= allowed:
                    q, v, t = sol.q, v_new, t_new
                    if t == 1.0:
                        self._set_anchor(q, v_b)
                        return FrameSolution(q, sol.residual, iterations, Status.OK)
                    jf, jl = s.closed_jacobian(q)
                    lu = LU(jf)
                    h = min(2.0 * h, h_max)
                    continue
            if h <= h_min:
                status = Status.BRANCH_JUMP if closed else Status.NO_CONVERGENCE
                return FrameSolution(a.q, sol.residual, iterations, status)
            h = max(0.5 * h, h_min)
        return FrameSolution(a.q, float("nan"), iterations, Status.NO_CONVERGENCE)


def validate_coordinate_set(names: Sequence[str], what: str) -> tuple[str, str, str]:
    """Check that ``names`` (a sequence, or one comma-separated string) are 3 distinct coordinates; return a tuple."""
    if isinstance(names, str):  # "theta1,theta2,theta3", as on the command line
        names = names.split(",")
    names = tuple(str(n).strip() for n in names)
    for n in names:
        if n not in COORDINATES:
            raise UnknownCoordinateError(n, COORDINATES)
    if len(names) != 3 or len(set(names)) != 3:
        raise InvalidParameterError(f"{what} must be 3 distinct coordinates, got {', '.join(names) or 'none'}")
    return names  # type: ignore[return-value]


@dataclass(repr=False)
class Motion(FrameSeries):
    """The displacement analysis of a trial: per-frame coordinates in SI.

    ``q`` is (N, nq) in Pinocchio's order (see :meth:`LimbModel.index`); rows of
    frames whose status is not ``'ok'`` are NaN. ``motion['theta4']`` gives one
    coordinate (rad, or m for hD, r1x, r1y). ``closure_residual`` is the max-abs
    residual (m / rad) reached on each frame (NaN for 'branch_jump'); ``iterations`` the
    Newton iterations, summed over a frame's sub-steps; ``closure_cond`` the unit-free
    condition number of the closure's free Jacobian at the solution
    (:meth:`DisplacementSolver.conditioning`; NaN where not ok).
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


def natural_home(limb: LimbModel) -> tuple[np.ndarray, np.ndarray]:
    """The natural posture and the inputs (r1x m, r1y m, theta11 rad) it nearly closes at.

    The natural posture: docs/conventions.md, "The assembly branch".

    The wrist inputs are where the natural posture puts J_E = J_B + R_0_7 ⁷r_BE; theta11 is the posture's own.
    """
    q = limb.natural_posture(0.0, 0.0, NATURAL_POSTURE["theta11"])
    radius = limb.frame_placement(q, "radius")
    j_e = radius.translation + radius.rotation @ limb.params.r7_BE
    values = np.array([j_e[0], j_e[1], NATURAL_POSTURE["theta11"]])
    q[limb.indices(INPUTS)] = values
    return q, values


def solve_displacement(
    limb: LimbModel,
    locked_values: np.ndarray,
    t_s: np.ndarray | None = None,
    locked: Sequence[str] = INPUTS,
    q0: np.ndarray | None = None,
    settings: SolverSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Motion:
    """Solve the closure frame by frame, following one assembly branch (see :class:`BranchTracker`).

    ``locked_values`` is (N, 3): the values of the ``locked`` coordinates per frame
    (m or rad; by default r1x, r1y, theta11). By default (no ``q0``, the inputs locked) every frame is
    continued from the closed natural posture (:func:`natural_home`) or the last good frame. With ``q0``,
    or other locked coordinates, the first good frame is solved from ``q0`` (by default the natural
    posture) by Newton alone, and each later frame is continued from the last good one.
    """
    solver = DisplacementSolver(limb, locked, settings)
    values = np.asarray(locked_values, dtype=float)
    if values.ndim != 2 or values.shape[1] != 3 or values.shape[0] == 0:
        raise InvalidParameterError(f"locked_values must be (N, 3) with N >= 1, got shape {values.shape}")
    n = values.shape[0]
    home = None
    if q0 is None:
        guess_inputs = dict(zip(solver.locked, values[0], strict=True))
        q0 = limb.natural_posture(
            guess_inputs.get("r1x", 0.0), guess_inputs.get("r1y", 0.0), guess_inputs.get("theta11", np.deg2rad(-93.5))
        )
        if solver.locked == INPUTS:
            home = natural_home(limb)
    tracker = BranchTracker(solver, q0)
    if home is not None:
        tracker.start_at(
            *home
        )  # the anatomical branch is the one through the natural posture (docs/conventions.md, "The assembly branch")
    q_out = np.full((n, limb.nq), np.nan)
    res = np.full(n, np.nan)
    cond = np.full(n, np.nan)
    status = np.empty(n, dtype=object)
    iters = np.zeros(n, dtype=int)
    for k in range(n):
        sol = tracker.step(values[k])
        res[k], status[k], iters[k] = sol.residual, sol.status, sol.iterations
        if sol.status == Status.OK:
            q_out[k], cond[k] = sol.q, sol.cond
        if progress is not None:
            progress(k + 1, n)
    return Motion(
        t_s=np.arange(n, dtype=float) if t_s is None else np.asarray(t_s, float),
        q=q_out,
        closure_residual=res,
        status=status.astype(str),
        iterations=iters,
        locked=solver.locked,
        r1z_m=limb.r1z_m,
        _index={name: limb.index(name) for name in COORDINATES},
        closure_cond=cond,
    )
