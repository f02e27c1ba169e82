"""Multi-actuator force analysis: the load-sharing QP, on the model's own Pinocchio physics.

The problem and its conventions: docs/conventions.md, "Multi-actuator analysis".

Every joint direction is actuated. The 24 variables x are F12, T12, F32, T32, F42, T42,
F43, T43 (frame 0; N, N·m; :data:`limbmodel.names.QP_VARIABLES`). The objective is

    J = s1² w1 |F43|² + w2 |T12|² + w3 |T32|² + w4 |T43|² + w5 |T42|²   (SI units),

subject to the Newton–Euler equations of the three bones with loop 1 carrying nothing
(F13 = T13 = 0: the robot acts through F_d, T_d alone). Those equations are not written
here: with loop 1 free, the feasible set is exactly

    x = x0 + N y,    y = (F43, T43), the loop-2 wrench (frame 0, torque about J_Dr),

where x0 (24) are the joint wrenches of the cut tree from ``rnea`` with gravity, the robot
load and (optionally) inertia, and N (24, 6) is how the loop-2 wrench reaches each joint
(:meth:`limbmodel.physics.statics.Statics.open_tree_wrenches` and
:meth:`~limbmodel.physics.statics.Statics.loop_wrench_map`, the machinery of the
three-actuator statics). Masses, mass centres and inertias come from the loaded model only.

Without bounds the QP is a 6-variable weighted least-squares problem with an exact
solution (the normal equations, solved for all frames at once). With bounds
(``{'T32x_Nm': (lo, hi)}``), ProxSuite solves the 6-variable QP with the bounded rows of
x0 + N y as inequalities, warm-started from the previous frame, and a primal active-set
method ends at the exact optimum from its point. Equilibrium holds to round-off in both
cases, by construction; every frame's KKT conditions are verified at its final point, and a
frame is ``ok`` only where they hold (docs/qp.md).

Build a :class:`SharingProblem` with :class:`SharingProblemBuilder`, solve it with
:class:`LoadSharingSolver`; :func:`multi_actuator` does both for a trial.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from proxsuite import proxqp

from limbmodel.errors import InvalidParameterError
from limbmodel.model.limb import LimbModel
from limbmodel.names import MULTI_ACTUATOR_JOINTS, PAPER_S1_M
from limbmodel.names import QP_VARIABLES as VARIABLES
from limbmodel.physics.kinematics import Motion
from limbmodel.physics.results import JointWrenches, MultiActuatorResult, flag_non_finite
from limbmodel.physics.statics import (
    ForceAnalysisRun,
    OpenTree,
    Statics,
    as_one_frame,
    check_motion_closes,
    frame_chunks,
)
from limbmodel.status import Status

N_VARIABLES = len(VARIABLES)  # 24
N_LOOP = 6  # the loop-2 wrench y = (F43, T43)
RADIOULNAR_LOOP = "radioulnar"
_Y = VARIABLES.index("F43x_N")  # 18: F43, T43 = y are the last six variables


WEIGHT_RANGE = (1e-300, 1e290)
"""The range of each weight on |F43|² and on the torques: s1²·w1 and w2…w5 (dimensionless in SI)."""


@dataclass(frozen=True)
class SharingWeights:
    """Weights of the load-sharing objective J = s1² w1 |F43|² + w2 |T12|² + w3 |T32|² + w4 |T43|² + w5 |T42|².

    The paper's defaults are s1 = 0.01 m and w1…w5 = 1; every weight must be finite and > 0.

    Attributes
    ----------
    s1
        Scale of |F43|, m, so that s1·|F43| is comparable to a torque in N·m.
    w1, w2, w3, w4, w5
        Dimensionless weights of |F43|², |T12|², |T32|², |T43|² and |T42|².
    """

    s1: float = PAPER_S1_M
    w1: float = 1.0
    w2: float = 1.0
    w3: float = 1.0
    w4: float = 1.0
    w5: float = 1.0

    def __post_init__(self):
        for name in ("s1", "w1", "w2", "w3", "w4", "w5"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InvalidParameterError(
                    f"weight {name} must be a finite number > 0, got {v}; "
                    "with a zero weight the objective is no longer strictly convex on the feasible set"
                )
        exponent = 2.0 * math.log10(self.s1) + math.log10(self.w1)  # of s1²·w1, which may overflow itself
        if not math.log10(WEIGHT_RANGE[0]) <= exponent <= math.log10(WEIGHT_RANGE[1]):
            raise InvalidParameterError(
                f"s1 = {self.s1:g} m with w1 = {self.w1:g} makes the weight s1²·w1 on |F43|² 1e{exponent:.0f}, "
                f"outside what a QP can solve in double precision; keep s1²·w1 between {WEIGHT_RANGE[0]:g} and "
                f"{WEIGHT_RANGE[1]:g} "
                f"(the paper's s1 is {PAPER_S1_M:g} m)"
            )
        for name in ("w2", "w3", "w4", "w5"):  # the torque weights, as s1²·w1 is checked above
            v = getattr(self, name)
            if not WEIGHT_RANGE[0] <= v <= WEIGHT_RANGE[1]:
                raise InvalidParameterError(
                    f"weight {name} = {v:g} is outside what a QP can solve in double precision; "
                    f"keep w2…w5 between {WEIGHT_RANGE[0]:g} and {WEIGHT_RANGE[1]:g} (the paper's are 1)"
                )

    def hessian_diagonal(self) -> np.ndarray:
        """h (24,) with J = ½ Σ h_i x_i², in VARIABLES order."""
        diag = {"12": (0.0, self.w2), "32": (0.0, self.w3), "42": (0.0, self.w5), "43": (self.s1**2 * self.w1, self.w4)}
        return 2.0 * np.concatenate([np.repeat(diag[j], 3) for j in MULTI_ACTUATOR_JOINTS])

    def hessian(self) -> np.ndarray:
        """H (24, 24) with J = ½ xᵀ H x."""
        return np.diag(self.hessian_diagonal())


MAX_BOUND = 1e12
"""The largest magnitude of a finite bound (N or N·m): beyond it a bound is no physical limit, and its
squares overflow the objective; ``inf`` (or ``-inf``) says "no limit on this side"."""

BOUND_FORM = (
    "a bound reads NAME=LOW:HIGH in SI (N, N·m), LOW <= HIGH, each a number within ±1e12 or -inf/inf "
    "for no limit on that side (so not inf:inf nor -inf:-inf), e.g. T32x_Nm=-5:5"
)


def bound_mapping(
    bounds: Mapping[str, tuple[float, float]] | Iterable[tuple[str, tuple[float, float]]] | None,
) -> dict[str, tuple[float, float]] | None:
    """``{'T32x_Nm': (lo, hi)}`` from a mapping or from (name, (lo, hi)) pairs (as ``--bound`` gives them), checked.

    A name given twice is refused (rather than the last one winning), and every range is checked as
    :func:`bounds_arrays` does; None or empty: no bounds (None).
    """
    if not bounds:
        return None
    pairs = list(bounds.items()) if isinstance(bounds, Mapping) else list(bounds)
    out: dict[str, tuple[float, float]] = {}
    for pair in pairs:
        try:
            name, (lo, hi) = pair
        except (TypeError, ValueError):
            raise InvalidParameterError(f"bounds are (name, (low, high)) pairs; got {pair!r}; {BOUND_FORM}") from None
        if name in out:
            raise InvalidParameterError(f"{name} is bounded twice; give one bound per variable, e.g. {name}=-5:5")
        out[name] = (lo, hi)
    bounds_arrays(out)
    return out


def bounds_arrays(bounds: Mapping[str, tuple[float, float]] | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Lower and upper bounds (24,) from ``{'T32x_Nm': (-5, 5), ...}`` (SI); None if no bounds.

    The one check of a bound, for the API and the command line: a known variable; LOW <= HIGH, numbers
    (not NaN), not the same infinity at both ends (``inf:inf``, ``-inf:-inf`` are no range; ``-inf:inf`` is no
    bound), each finite end within ±:data:`MAX_BOUND`. Anything else raises
    :class:`~limbmodel.errors.InvalidParameterError`.
    """
    if not bounds:
        return None
    if not isinstance(bounds, Mapping):
        raise InvalidParameterError(f"bounds must be a mapping such as {{'T32x_Nm': (-5.0, 5.0)}}, got {bounds!r}")
    lower, upper = np.full(N_VARIABLES, -np.inf), np.full(N_VARIABLES, np.inf)
    for name, rng in bounds.items():
        if name not in VARIABLES:
            raise InvalidParameterError(f"unknown QP variable '{name}'; valid names are: {', '.join(VARIABLES)}")
        try:
            lo, hi = (float(v) for v in rng)
        except (TypeError, ValueError, OverflowError):  # not two numbers (a 400-digit integer overflows)
            raise InvalidParameterError(f"bound on {name}: {rng!r} is not a (low, high) pair; {BOUND_FORM}") from None
        reason = _bad_range(lo, hi)
        if reason:
            raise InvalidParameterError(f"bound on {name}: {reason}; {BOUND_FORM}")
        i = VARIABLES.index(name)
        lower[i], upper[i] = lo, hi
    return lower, upper


def _bad_range(lo: float, hi: float) -> str | None:
    """Why LOW:HIGH is not a valid bound, or None if it is."""
    if math.isnan(lo) or math.isnan(hi):
        return f"{lo}:{hi} is not a number"
    if lo > hi:
        return f"lower {lo} > upper {hi}"
    if lo == hi and math.isinf(lo):
        return f"{lo}:{hi} is no range (no value meets it)"
    too_large = [v for v in (lo, hi) if math.isfinite(v) and abs(v) > MAX_BOUND]
    if too_large:
        return f"{too_large[0]:g} is beyond ±{MAX_BOUND:g}, no physical limit (inf is no limit)"
    return None


@dataclass(frozen=True)
class SharingProblem:
    """The load-sharing QP of n frames, on its feasible set: minimise ½ xᵀ diag(h) x over x = x0 + N y.

    ``x0`` (n, 24) and ``N`` (n, 24, 6) per frame (SI, VARIABLES order); ``hessian_diagonal``
    h (24,); ``lower``/``upper`` (24,) bounds on x, or None. A frame whose x0 or N is not
    finite (no configuration, or an absurd load) cannot be solved.
    """

    x0: np.ndarray
    N: np.ndarray
    hessian_diagonal: np.ndarray
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.x0)

    @property
    def H(self) -> np.ndarray:
        """H (24, 24) with J = ½ xᵀ H x."""
        return np.diag(self.hessian_diagonal)

    @property
    def has_bounds(self) -> bool:
        return self.lower is not None

    def x(self, y: np.ndarray) -> np.ndarray:
        """The joint wrenches x (n, 24) of loop-2 wrenches y (n, 6): every one meets equilibrium."""
        return self.x0 + np.matmul(self.N, y[..., None])[..., 0]


class SharingProblemBuilder:
    """Builds :class:`SharingProblem` from the model's Pinocchio physics (one :class:`Statics`).

    x0 is :meth:`Statics.open_tree_wrenches` (rnea with gravity, the robot load and inertia);
    N is minus :meth:`Statics.loop_wrench_map` of the radioulnar loop: y = (F43, T43) is what
    the radius receives at J_Dr (c1's origin), the Cr chain's tip receives −y. The rows of
    F43, T43 are y itself (x0 = 0, N = I there).
    """

    def __init__(
        self,
        limb: LimbModel,
        weights: SharingWeights | None = None,
        bounds: Mapping[str, tuple[float, float]] | None = None,
    ):
        self.limb = limb
        self.weights = weights or SharingWeights()
        self.statics = Statics(limb)
        self.hessian_diagonal = self.weights.hessian_diagonal()
        self.hessian_diagonal.setflags(write=False)
        box = bounds_arrays(bounds)
        self.lower, self.upper = box if box is not None else (None, None)
        self._loop = [c.name for c in limb.closures].index(RADIOULNAR_LOOP)

    @property
    def H(self) -> np.ndarray:
        """H (24, 24) with J = ½ xᵀ H x."""
        return np.diag(self.hessian_diagonal)

    def build(
        self,
        q: np.ndarray,
        Fd_N: np.ndarray,
        Td7_Nm: np.ndarray,
        velocity: np.ndarray | None = None,
        acceleration: np.ndarray | None = None,
    ) -> SharingProblem:
        """The QP of one frame (n = 1) at configuration q under the robot load.

        ``Fd_N`` frame 0 (N); ``Td7_Nm`` frame 7 (N·m); optional joint ``velocity`` and
        ``acceleration`` (nv, Pinocchio order, rad/s, m/s and /s²; None = static).
        """
        one = as_one_frame
        return self.build_frames(one(q), one(Fd_N), one(Td7_Nm), one(velocity), one(acceleration))

    def build_frames(
        self,
        q: np.ndarray,
        Fd_N: np.ndarray,
        Td7_Nm: np.ndarray,
        velocities: np.ndarray | None = None,
        accelerations: np.ndarray | None = None,
        frames: np.ndarray | None = None,
        progress: Callable[[int, int], None] | None = None,
    ) -> SharingProblem:
        """The QP of every frame: q (n, nq), loads (n, 3), optional rates (n, nv).

        Only the frames in the boolean mask ``frames`` (default all) are built; the others
        are NaN. ``progress(done, n)`` is called after each chunk of frames.
        """
        n = len(q)
        x0, N = np.full((n, N_VARIABLES), np.nan), np.full((n, N_VARIABLES, N_LOOP), np.nan)
        for rows, chunk_progress in frame_chunks(n, progress):  # batched, in chunks: memory bounded
            v = None if velocities is None else velocities[rows]
            a = None if accelerations is None else accelerations[rows]
            run = None if frames is None else frames[rows]
            tree = self.statics.open_tree(q[rows], Fd_N[rows], Td7_Nm[rows], v, a, run, progress=chunk_progress)
            self._fill(tree, x0[rows], N[rows])
        return SharingProblem(x0, N, self.hessian_diagonal, self.lower, self.upper)

    def problem(self, tree: OpenTree) -> SharingProblem:
        """The QP of the frames of a cut tree (:meth:`Statics.open_tree`); NaN where it was not evaluated."""
        n = len(tree.wrenches)
        x0, N = np.empty((n, N_VARIABLES)), np.empty((n, N_VARIABLES, N_LOOP))
        self._fill(tree, x0, N)
        return SharingProblem(x0, N, self.hessian_diagonal, self.lower, self.upper)

    def _fill(self, tree: OpenTree, x0: np.ndarray, N: np.ndarray) -> None:
        """x0 (n, 24) and N (n, 24, 6) of the frames of ``tree``; NaN where it was not evaluated."""
        n = len(tree.wrenches)
        x0[:, :_Y] = tree.wrenches[:, :3].reshape(n, _Y)  # F12, T12, F32, T32, F42, T42: the VARIABLES order
        x0[:, _Y:] = 0.0
        maps = self.statics.loop_wrench_maps(self._loop, tree.placements)
        np.negative(maps[:, :3].reshape(n, _Y, N_LOOP), out=N[:, :_Y])
        # F43, T43 are y itself: what the radius receives at J_Dr (c1's origin), T43 about J_Dr
        # (docs/conventions.md, "Joint wrenches and signs").
        # (Statics reports the Cr joint's wrench about the ulna-side point, equal only on a closed loop.)
        N[:, _Y:] = np.eye(N_LOOP)
        x0[~tree.evaluated], N[~tree.evaluated] = np.nan, np.nan


KKT_TOLERANCE = 1e-9
"""A frame is ``ok`` only where its KKT conditions hold to this, relative: every bound met to KKT_TOLERANCE times
max(1, |x0|∞) (N, N·m), stationarity and complementarity to KKT_TOLERANCE times the size of the terms that
stationarity sums: the largest of ||N|ᵀ|H x0|||∞, ||N|ᵀ|H x|||∞ and ||N|ᵀ|ν|||∞ (:func:`kkt_residuals`)."""

START_SLACK = 1e-6
"""How far (scaled units: |x0|∞) ProxSuite's point may miss a bound and still start the active-set method
(farther, a linear program finds a feasible start, or proves there is none); the bounds the start meets or
nears within it form the method's first working set."""


@dataclass
class SharingSolution:
    """Solutions of n frames: x (n, 24, SI), y = (F43, T43) (n, 6), objective J, status and residuals.

    ``primal_residual`` and ``dual_residual`` are :func:`kkt_residuals` of the final (x, ν), computed from
    that point, not taken from a solver's report. ``bound_multipliers`` ν (n, 24; 0 off the bounded rows,
    > 0 at an active upper bound, < 0 at a lower one) or None without bounds. ``iterations`` are
    ProxSuite's (total inner) iterations plus the active-set method's changes of its working set, 0 for an
    exact solve.
    """

    x: np.ndarray
    y: np.ndarray
    objective: np.ndarray
    status: np.ndarray
    primal_residual: np.ndarray
    dual_residual: np.ndarray
    iterations: np.ndarray
    bound_multipliers: np.ndarray | None = None


def kkt_residuals(
    problem: SharingProblem, x: np.ndarray, nu: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(primal, dual, primal tolerance, dual tolerance) (n,) of the KKT conditions at x (n, 24), ν (n, 24) or None.

    ``primal`` is the largest bound violation (N, N·m; 0 without bounds): equilibrium x = x0 + N y holds by
    construction. ``dual`` is the largest of the stationarity residual on the feasible set |Nᵀ(H x + ν)|∞
    and the |ν_i| of every multiplier whose bound x does not meet within the primal tolerance (complementarity:
    ν_i > 0 needs x_i at its upper bound, ν_i < 0 at its lower one, so a multiplier of the wrong sign counts).
    The tolerances are :data:`KKT_TOLERANCE`'s; the KKT conditions hold where both residuals are within them.
    """
    h = problem.hessian_diagonal
    nt = problem.N.transpose(0, 2, 1)
    nu = np.zeros_like(x) if nu is None else nu

    def size(v: np.ndarray) -> np.ndarray:  # ||N|ᵀ |v||∞ per frame: the size of the terms Nᵀ v sums
        return np.matmul(np.abs(nt), np.abs(v)[..., None])[..., 0].max(axis=1)

    stationarity = np.abs(np.matmul(nt, (h * x + nu)[..., None])[..., 0]).max(axis=1)
    primal_tol = KKT_TOLERANCE * np.maximum(1.0, np.abs(problem.x0).max(axis=1))
    dual_tol = KKT_TOLERANCE * np.maximum(np.maximum(size(h * problem.x0), size(h * x)), size(nu))
    primal, complementarity = np.zeros(len(x)), np.zeros(len(x))
    if problem.has_bounds:
        primal = np.maximum(np.maximum(problem.lower - x, x - problem.upper), 0.0).max(axis=1)
        tol = primal_tol[:, None]
        loose = ((nu > 0) & (problem.upper - x > tol)) | ((nu < 0) & (x - problem.lower > tol))
        complementarity = np.where(loose, np.abs(nu), 0.0).max(axis=1)
    return primal, np.maximum(stationarity, complementarity), primal_tol, dual_tol


class LoadSharingSolver:
    """Solves :class:`SharingProblem`: exactly without bounds; with bounds, ProxSuite then an active-set method.

    With bounds each frame is the 6-variable QP in y, scaled by s = max(1, |x0|∞) so that
    ``eps_abs`` (ProxSuite's tolerance on that scaled problem) is relative for large loads.
    ``max_iter`` caps ProxSuite's outer iterations and ``max_iter_in`` the inner ones of
    each, so a frame costs at most ``max_iter · max_iter_in`` Newton steps. A frame starts
    from the previous frame's result, unless that frame was not solved by ProxSuite (it then
    starts cold, from a fresh QP), or after :meth:`reset`. From ProxSuite's point (or, if that
    misses a bound by more than :data:`START_SLACK`, a feasible point from a linear program), a
    primal active-set method (:func:`_active_set`, exact KKT systems) ends at the exact optimum.

    Every frame's KKT conditions are then verified at its final point (:func:`kkt_residuals`);
    a frame is ``ok`` only where they hold to :data:`KKT_TOLERANCE` and all its numbers are
    finite. Otherwise: ``infeasible`` only for a proven infeasibility: a bound on a variable that
    no y moves (e.g. F12, fixed by gravity and the load) and that x0 violates, or a linear program
    (HiGHS) proving the bounds cannot be met, run wherever ProxSuite did not report SOLVED (its
    PRIMAL_INFEASIBLE verdict alone is not taken as proof: on a thin feasible set it can be wrong);
    ``non_finite`` for a frame with a non-finite x0, N, solution, objective or residual;
    ``max_iterations`` where the KKT conditions do not hold (the solvers stopped short).
    ProxSuite's DUAL_INFEASIBLE (an objective unbounded below) cannot hold for this strictly convex
    objective and can only come from numerical failure: the active-set method starts from a
    feasible point then.
    """

    def __init__(self, eps_abs: float = 1e-10, max_iter: int = 200, max_iter_in: int = 50):
        if not (np.isfinite(eps_abs) and eps_abs > 0):
            raise InvalidParameterError(f"eps_abs must be a finite number > 0, got {eps_abs}")
        if not (max_iter >= 1 and max_iter_in >= 1):
            raise InvalidParameterError(f"max_iter and max_iter_in must be >= 1, got {max_iter}, {max_iter_in}")
        self.eps_abs = float(eps_abs)
        self.max_iter = int(max_iter)
        self.max_iter_in = int(max_iter_in)
        self._qp: proxqp.dense.QP | None = None  # None: the next bounded frame starts cold

    def reset(self) -> None:
        """Make the next bounded frame start cold."""
        self._qp = None

    def solve(self, problem: SharingProblem) -> SharingSolution:
        """Solve every frame of ``problem``, in order."""
        n = len(problem)
        h = problem.hessian_diagonal
        finite = np.isfinite(problem.x0).all(axis=1) & np.isfinite(problem.N).all(axis=(1, 2))
        y = np.full((n, N_LOOP), np.nan)
        with np.errstate(all="ignore"):  # an absurd load overflows; its frame becomes non_finite
            hn = h[:, None] * problem.N[finite]  # H N
            normal = np.matmul(problem.N[finite].transpose(0, 2, 1), hn)  # Nᵀ H N (m, 6, 6)
            gradient = np.matmul(hn.transpose(0, 2, 1), problem.x0[finite][..., None])[..., 0]  # Nᵀ H x0
            ok_normal = np.isfinite(normal).all(axis=(1, 2)) & np.isfinite(gradient).all(axis=1)
            finite[np.flatnonzero(finite)[~ok_normal]] = False
            normal, gradient = normal[ok_normal], gradient[ok_normal]
            y[finite] = _solve_normal_equations(normal, gradient)
        ok_y = np.isfinite(y[finite]).all(axis=1)  # an overflow in the solve: not solvable either
        finite[np.flatnonzero(finite)[~ok_y]] = False
        normal, gradient = normal[ok_y], gradient[ok_y]
        status = np.full(n, Status.OK, dtype=object)
        iterations = np.zeros(n, dtype=int)
        multipliers = None
        if problem.has_bounds:
            multipliers = np.zeros((n, N_VARIABLES))
            row = np.cumsum(finite) - 1  # frame k's row in normal, gradient
            for k in range(n):
                if not finite[k]:
                    self.reset()  # nothing to warm-start from
                    continue
                i = row[k]
                with np.errstate(all="ignore"):  # an overflow is the frame's non_finite status
                    status[k], y[k], multipliers[k], iterations[k] = self._solve_bounded(
                        problem.x0[k], problem.N[k], normal[i], gradient[i], y[k], problem.lower, problem.upper
                    )
        with np.errstate(all="ignore"):
            x = problem.x(y)
            objective = 0.5 * (h * x * x).sum(axis=1)
            primal, dual, primal_tol, dual_tol = kkt_residuals(problem, x, multipliers)
        status[~finite] = Status.NON_FINITE
        flag_non_finite(status, x, objective, primal, dual)
        status[(status == Status.OK) & ~((primal <= primal_tol) & (dual <= dual_tol))] = Status.MAX_ITERATIONS
        failed = status != Status.OK
        x[failed], y[failed], objective[failed] = np.nan, np.nan, np.nan
        return SharingSolution(x, y, objective, status, primal, dual, iterations, multipliers)

    def _solve_bounded(self, x0, N, normal, gradient, y_free, lower, upper):
        """One bounded frame: (status, y, bound multipliers ν (24,), iterations); ``ok`` is verified by :meth:`solve`.

        Resets the warm start after a frame ProxSuite did not solve.
        """
        nu = np.zeros(N_VARIABLES)
        rows = np.flatnonzero(np.isfinite(lower) | np.isfinite(upper))
        scale = max(1.0, float(np.abs(x0).max()))
        tol = self.eps_abs * scale
        fixed = rows[~N[rows].any(axis=1)]  # variables no loop-2 wrench moves: x = x0 whatever y
        if np.any(x0[fixed] < lower[fixed] - tol) or np.any(x0[fixed] > upper[fixed] + tol):
            self.reset()
            return Status.INFEASIBLE, y_free, nu, 0
        free = rows[N[rows].any(axis=1)]
        if free.size == 0:
            return Status.OK, y_free, nu, 0
        C = N[free]
        lo, hi = (lower[free] - x0[free]) / scale, (upper[free] - x0[free]) / scale
        g = gradient / scale
        qp = self._qp
        if qp is None or qp.model.n_in != free.size:
            qp = proxqp.dense.QP(N_LOOP, 0, free.size)
            qp.settings.eps_abs = self.eps_abs
            qp.settings.eps_rel = 0.0
            qp.settings.max_iter = self.max_iter
            qp.settings.max_iter_in = self.max_iter_in
            qp.settings.verbose = False
            qp.init(H=normal, g=g, C=C, l=lo, u=hi)
            qp.solve()
            # Only once a first result exists: warm-starting from none crashes ProxSuite 0.8.
            qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self._qp = qp
        else:
            qp.update(H=normal, g=g, C=C, l=lo, u=hi)
            qp.solve()
        info = qp.results.info
        iterations = int(info.iter)
        start, z = np.array(qp.results.x), np.array(qp.results.z)
        if info.status != proxqp.QPSolverOutput.PROXQP_SOLVED:  # capped, or (maybe wrongly) infeasible
            self.reset()  # not a point to warm-start from
            proven, point = _phase_one(C, lo, hi)
            if proven:
                return Status.INFEASIBLE, scale * start, nu, iterations
            if not (np.isfinite(start).all() and _violation(C, lo, hi, start) <= START_SLACK):
                if point is None:  # the linear program failed too: nothing to start from
                    return Status.MAX_ITERATIONS, scale * start, nu, iterations
                start, z = point, np.zeros_like(z)
        found = _active_set(normal, g, C, lo, hi, start, z)
        if found is None:
            return Status.MAX_ITERATIONS, scale * start, nu, iterations
        y, z, changes = found
        nu[free] = scale * z
        return Status.OK, scale * y, nu, iterations + changes


def _violation(C: np.ndarray, lo: np.ndarray, hi: np.ndarray, y: np.ndarray) -> float:
    """The largest amount by which C y misses lo ≤ C y ≤ hi (0 if it meets them)."""
    cy = C @ y
    return float(np.maximum(np.maximum(lo - cy, cy - hi), 0.0).max())


def _active_set(
    A: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray, hi: np.ndarray, y: np.ndarray, z: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """The exact optimum of min ½ yᵀ A y + gᵀ y s.t. lo ≤ C y ≤ hi, by a primal active-set method from (y, z).

    (A (6, 6) positive definite, C (m, 6); a row with lo = hi is an equality.) The working set W starts
    with the equalities and the rows whose bound y meets, misses or nears within :data:`START_SLACK` (a
    multiplier of ProxSuite's on a row away from its bound is no evidence: a bound is active only where it
    is met), kept linearly independent, the largest |z| first. Each step solves the KKT system of W
    exactly (:func:`_equality_qp`) and moves towards its solution as far as the other bounds allow: a bound
    that blocks joins W; at W's own optimum, the bound whose multiplier has the wrong sign leaves W, and with
    none the point is the optimum. Returns (y, z, number of changes of W), z the multipliers (m,) of the rows,
    or None if the steps did not end (degenerate bounds) within a cap of 4 (m + 6) + 10.
    """
    m = len(lo)
    equality = lo == hi
    cy = C @ y
    to_hi, to_lo = hi - cy, cy - lo  # how far y is from each bound (negative: past it)
    at_hi = (to_hi <= START_SLACK) & (to_hi <= to_lo)
    side = np.where(equality | at_hi, 1, np.where(to_lo <= START_SLACK, -1, 0))
    # Keep W linearly independent: equalities first, then by |z|, then by how far y misses the bound.
    kept = list(np.flatnonzero(side))
    if len(kept) > 1 and np.linalg.matrix_rank(C[kept]) < len(kept):  # dependent rows: keep them one by one
        order = sorted(kept, key=lambda i: (not equality[i], -abs(z[i]), -abs(cy[i])))
        kept = []
        for i in order:
            if np.linalg.matrix_rank(C[[*kept, i]]) == len(kept) + 1:
                kept.append(i)
    working = np.zeros(m, dtype=int)
    working[kept] = side[kept]
    changes = 0
    row_size = np.abs(C).max(axis=1)
    for _ in range(4 * (m + 6) + 10):
        rows = np.flatnonzero(working)
        target = np.where(working[rows] > 0, hi[rows], lo[rows])
        solved = _equality_qp(A, g, C[rows], target)
        if solved is None:
            return None
        y_w, mu = solved
        p = y_w - y
        cp, cy = C @ p, C @ y
        # Rows outside W that the step moves towards a bound (a step along a row's level set moves no bound).
        moving = (working == 0) & (np.abs(cp) > 1e-14 * row_size * max(np.abs(p).max(), 1e-300))
        up, down = moving & (cp > 0), moving & (cp < 0)
        reach = np.full(m, np.inf)  # the step fraction at which each row reaches its bound
        reach[up], reach[down] = (hi[up] - cy[up]) / cp[up], (lo[down] - cy[down]) / cp[down]
        reach = np.maximum(reach, 0.0)  # a row already at (or within round-off past) its bound blocks at once
        j = int(np.argmin(reach))
        if reach[j] < 1.0:
            y = y + reach[j] * p
            working[j] = 1 if cp[j] > 0 else -1
            changes += 1
            continue
        y = y_w
        signed = np.where(equality[rows], np.inf, working[rows] * mu)  # >= 0 where the sign is right
        worst = int(np.argmin(signed)) if rows.size else -1
        scale = max(float(np.abs(g).max()), float((np.abs(A) @ np.abs(y)).max()), 1e-300)  # stationarity's terms
        if worst < 0 or signed[worst] >= -1e-3 * KKT_TOLERANCE * scale:
            z_out = np.zeros(m)
            z_out[rows] = mu
            return y, z_out, changes
        working[rows[worst]] = 0
        changes += 1
    return None


def _equality_qp(A: np.ndarray, g: np.ndarray, Cw: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(y, μ) of min ½ yᵀ A y + gᵀ y s.t. Cw y = b: the KKT system A y + g + Cwᵀ μ = 0, Cw y = b, solved exactly
    (Jacobi-scaled: the weights span decades); None if it is singular."""
    d = 1.0 / np.sqrt(np.diagonal(A))
    k = len(b)
    cw = Cw * d
    kkt = np.zeros((N_LOOP + k, N_LOOP + k))
    kkt[:N_LOOP, :N_LOOP] = A * d[:, None] * d[None, :]
    kkt[:N_LOOP, N_LOOP:], kkt[N_LOOP:, :N_LOOP] = cw.T, cw
    try:
        sol = np.linalg.solve(kkt, np.concatenate([-d * g, b]))
    except np.linalg.LinAlgError:
        return None
    return d * sol[:N_LOOP], sol[N_LOOP:]


def _solve_normal_equations(normal: np.ndarray, gradient: np.ndarray) -> np.ndarray:
    """y (m, 6) with (Nᵀ H N) y = −Nᵀ H x0, for all frames at once, Jacobi-scaled (the weights span decades)."""
    if len(normal) == 0:
        return np.zeros((0, N_LOOP))
    d = 1.0 / np.sqrt(np.diagonal(normal, axis1=1, axis2=2))  # Nᵀ H N is positive definite: F43, T43 are weighted
    scaled = normal * d[:, :, None] * d[:, None, :]
    rhs = (-d * gradient)[..., None]
    try:
        return d * np.linalg.solve(scaled, rhs)[..., 0]
    except np.linalg.LinAlgError:  # a frame's matrix singular to working precision (weights 1e590 apart)
        y = np.full(gradient.shape, np.nan)  # that frame's y stays NaN: it is non_finite
        for i in range(len(scaled)):
            with contextlib.suppress(np.linalg.LinAlgError):
                y[i] = d[i] * np.linalg.solve(scaled[i], rhs[i])[:, 0]
        return y


def _phase_one(C: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[bool, np.ndarray | None]:
    """(proven infeasible, a y with lo ≤ C y ≤ hi or None) from a linear program (HiGHS)."""
    from scipy.optimize import linprog

    keep_hi, keep_lo = np.isfinite(hi), np.isfinite(lo)
    a = np.vstack([C[keep_hi], -C[keep_lo]])
    b = np.concatenate([hi[keep_hi], -lo[keep_lo]])
    lp = linprog(np.zeros(C.shape[1]), A_ub=a, b_ub=b, bounds=(None, None), method="highs")
    return lp.status == 2, (lp.x if lp.status == 0 else None)  # 2: infeasible; 0: solved


class MultiActuatorRun(ForceAnalysisRun):
    """A multi-actuator analysis of a solved motion, fed chunk by chunk (see
    :class:`~limbmodel.physics.statics.ForceAnalysisRun`).

    The arguments are :func:`multi_actuator`'s; a tree with or without the Jacobian will do. Chunks must
    be added in order: a bounded QP's warm start runs across them.
    """

    def __init__(
        self,
        limb: LimbModel,
        motion: Motion,
        Fd_N: np.ndarray,
        Td7_Nm: np.ndarray,
        weights: SharingWeights | None = None,
        load_scale: float = 1.0,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        velocities: np.ndarray | None = None,
        accelerations: np.ndarray | None = None,
        solver: LoadSharingSolver | None = None,
    ):
        super().__init__(motion, Fd_N, Td7_Nm, load_scale, limb.model.nv, velocities, accelerations)
        self.builder = SharingProblemBuilder(limb, weights, bounds)
        self.statics = self.builder.statics
        self.solver = solver or LoadSharingSolver()
        self.solver.reset()
        n = len(motion)
        self._x, self._objective = np.full((n, N_VARIABLES), np.nan), np.full(n, np.nan)
        self._primal, self._dual = np.full(n, np.nan), np.full(n, np.nan)
        self._iterations = np.zeros(n, dtype=int)

    def add(self, rows: slice, tree: OpenTree) -> None:
        """Solve the frames ``rows`` from their cut tree."""
        problem = self.builder.problem(tree)
        sol = self.solver.solve(problem)  # a skipped frame is NaN: the solver starts the next one cold
        part = self.frames[rows]
        self.status[rows][part] = sol.status[part]
        self._x[rows], self._objective[rows], self._iterations[rows] = sol.x, sol.objective, sol.iterations
        self._primal[rows] = np.where(part, sol.primal_residual, np.nan)
        self._dual[rows] = np.where(part, sol.dual_residual, np.nan)

    def result(self) -> MultiActuatorResult:
        """The analysis of every frame added, with each frame's status."""
        n, status, x_all, objective = len(self.motion), self.status, self._x, self._objective
        bad = status != Status.OK
        x_all[bad], objective[bad] = np.nan, np.nan
        return MultiActuatorResult(
            t_s=self.motion.t_s.copy(),
            wrenches=JointWrenches.from_array(x_all.reshape(n, len(MULTI_ACTUATOR_JOINTS), 6), MULTI_ACTUATOR_JOINTS),
            objective=objective,
            primal_residual=self._primal,
            dual_residual=self._dual,
            iterations=self._iterations,
            status=status.astype(str),
            load_scale=self.load_scale,
        )


def multi_actuator(
    limb: LimbModel,
    motion: Motion,
    Fd_N: np.ndarray,
    Td7_Nm: np.ndarray,
    weights: SharingWeights | None = None,
    load_scale: float = 1.0,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    progress: Callable[[int, int], None] | None = None,
    velocities: np.ndarray | None = None,
    accelerations: np.ndarray | None = None,
    solver: LoadSharingSolver | None = None,
) -> MultiActuatorResult:
    """Multi-actuator (load-sharing) analysis of a solved motion.

    Frames the displacement analysis did not solve keep their status.
    The motion must close this limb's loops
    ([`check_motion_closes`][limbmodel.physics.statics.check_motion_closes]): frames that do not get
    ``no_convergence``, and a motion solved on another limb is refused.

    Parameters
    ----------
    limb
        The model the motion was solved on.
    motion
        The solved motion.
    Fd_N
        (N, 3) robot force on the wrist, frame 0, N; multiplied by ``load_scale``.
    Td7_Nm
        (N, 3) robot torque on the wrist in frame-7 components, N·m; multiplied by ``load_scale``.
    weights
        The objective's weights (default the paper's: s1 = 0.01 m, w1…w5 = 1).
    load_scale
        Factor k ≥ 0 on the robot load (gravity is not scaled).
    bounds
        QP variable name -> (low, high) in SI, e.g. ``{'T32x_Nm': (-5.0, 5.0)}`` for a physiological torque limit;
        None: unbounded (solved exactly as a least-squares problem).
    progress
        ``progress(done, total)``, called after each chunk of frames.
    velocities, accelerations
        (N, nv) q̇ and q̈ in Pinocchio's order: add the bones' inertial wrenches (None: static).
    solver
        ProxSuite's tolerance and caps (default [`LoadSharingSolver`][limbmodel.physics.sharing.LoadSharingSolver]).

    Returns
    -------
    MultiActuatorResult
        Joint wrenches F12 … T43 (frame 0, N and N·m), the objective, the QP's residuals and iterations, and each
        frame's status.
    """
    motion = check_motion_closes(limb, motion)
    run = MultiActuatorRun(limb, motion, Fd_N, Td7_Nm, weights, load_scale, bounds, velocities, accelerations, solver)
    for rows, chunk_progress in frame_chunks(len(motion), progress):  # in chunks: memory bounded on long trials
        run.add(rows, run.cut_tree(rows, chunk_progress, with_jacobian=False))
    return run.result()
