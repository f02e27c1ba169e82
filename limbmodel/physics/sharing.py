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
x0 + N y as inequalities, warm-started from the previous frame. Equilibrium holds to
round-off in both cases, by construction.

Build a :class:`SharingProblem` with :class:`SharingProblemBuilder`, solve it with
:class:`LoadSharingSolver`; :func:`multi_actuator` does both for a trial.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from proxsuite import proxqp

from limbmodel.errors import InvalidParameterError
from limbmodel.model.limb import LimbModel
from limbmodel.names import MULTI_ACTUATOR_JOINTS, PAPER_S1_M
from limbmodel.names import QP_VARIABLES as VARIABLES
from limbmodel.physics.kinematics import Motion
from limbmodel.physics.results import JointWrenches, MultiActuatorResult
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


@dataclass(frozen=True)
class SharingWeights:
    """Weights of the load-sharing objective (paper defaults: s1 = 0.01, w1…w5 = 1).

    ``s1`` scales |F43| (m, so that s1·|F43| is comparable to a torque in N·m).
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
        if not -300.0 <= exponent <= 290.0:
            raise InvalidParameterError(
                f"s1 = {self.s1:g} m with w1 = {self.w1:g} makes the weight s1²·w1 on |F43|² 1e{exponent:.0f}, "
                "outside what a QP can solve in double precision; keep s1²·w1 between 1e-300 and 1e290 "
                f"(the paper's s1 is {PAPER_S1_M:g} m)"
            )

    def hessian_diagonal(self) -> np.ndarray:
        """h (24,) with J = ½ Σ h_i x_i², in VARIABLES order."""
        diag = {"12": (0.0, self.w2), "32": (0.0, self.w3), "42": (0.0, self.w5), "43": (self.s1**2 * self.w1, self.w4)}
        return 2.0 * np.concatenate([np.repeat(diag[j], 3) for j in MULTI_ACTUATOR_JOINTS])

    def hessian(self) -> np.ndarray:
        """H (24, 24) with J = ½ xᵀ H x."""
        return np.diag(self.hessian_diagonal())


def bounds_arrays(bounds: Mapping[str, tuple[float, float]] | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Lower and upper bounds (24,) from ``{'T32x_Nm': (-5, 5), ...}``; None if no bounds."""
    if not bounds:
        return None
    lower, upper = np.full(N_VARIABLES, -np.inf), np.full(N_VARIABLES, np.inf)
    for name, (lo, hi) in bounds.items():
        if name not in VARIABLES:
            raise InvalidParameterError(f"unknown QP variable '{name}'; valid names are: {', '.join(VARIABLES)}")
        if not lo <= hi:
            raise InvalidParameterError(f"bound on {name}: lower {lo} > upper {hi}")
        i = VARIABLES.index(name)
        lower[i], upper[i] = lo, hi
    return lower, upper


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


@dataclass
class SharingSolution:
    """Solutions of n frames: x (n, 24, SI), y = (F43, T43) (n, 6), objective J, status and residuals.

    ``primal_residual`` is the largest bound violation (N, N·m; 0 without bounds): equilibrium
    holds by construction. ``dual_residual`` is the max-abs stationarity residual on the
    feasible set, Nᵀ(H x + ν). ``bound_multipliers`` ν (n, 24; 0 off the bounded rows,
    > 0 at an active upper bound, < 0 at a lower one) or None without bounds.
    ``iterations`` are ProxSuite's (total inner) iterations, 0 for an exact solve.
    """

    x: np.ndarray
    y: np.ndarray
    objective: np.ndarray
    status: np.ndarray
    primal_residual: np.ndarray
    dual_residual: np.ndarray
    iterations: np.ndarray
    bound_multipliers: np.ndarray | None = None


class LoadSharingSolver:
    """Solves :class:`SharingProblem`: exactly without bounds, with one warm-started ProxSuite QP with bounds.

    With bounds each frame is the 6-variable QP in y, scaled by s = max(1, |x0|∞) so that
    ``eps_abs`` (ProxSuite's tolerance on that scaled problem) is relative for large loads.
    ``max_iter`` caps ProxSuite's outer iterations and ``max_iter_in`` the inner ones of
    each, so a frame costs at most ``max_iter · max_iter_in`` Newton steps. A frame starts
    from the previous frame's result, unless that frame was not ``ok`` or could not be
    solved (it then starts cold, from a fresh QP), or after :meth:`reset`.

    Status of a bounded frame: ``ok`` when ProxSuite meets its tolerance; ``infeasible``
    only for a proven infeasibility: ProxSuite's PRIMAL_INFEASIBLE (or closest feasible),
    a bound on a variable that no y moves (e.g. F12, fixed by gravity and the load) and
    that x0 violates, or, after the iteration cap, a linear program proving the bounds
    cannot be met; otherwise ``max_iterations``. ProxSuite's DUAL_INFEASIBLE (an objective
    unbounded below) cannot hold for this strictly convex objective and can only come
    from numerical failure, so it is reported as ``max_iterations``: not solved, not
    proven infeasible. A frame with a non-finite x0, N or solution is ``non_finite``.
    """

    _STATUS = {
        proxqp.QPSolverOutput.PROXQP_SOLVED: Status.OK,
        proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: Status.INFEASIBLE,
        proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: Status.INFEASIBLE,
        proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: Status.MAX_ITERATIONS,
        proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: Status.MAX_ITERATIONS,
    }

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
                status[k], y[k], multipliers[k], iterations[k] = self._solve_bounded(
                    problem.x0[k], problem.N[k], normal[i], gradient[i], y[k], problem.lower, problem.upper
                )
        with np.errstate(all="ignore"):
            x = problem.x(y)
            bad = ~finite | ~np.isfinite(x).all(axis=1)
            status[bad & (status == Status.OK)] = Status.NON_FINITE
            status[~finite] = Status.NON_FINITE
            stationarity = h * x if multipliers is None else h * x + multipliers
            dual = np.abs(np.matmul(problem.N.transpose(0, 2, 1), stationarity[..., None])[..., 0]).max(axis=1)
            primal = np.zeros(n)
            if problem.has_bounds:
                primal = np.maximum(np.maximum(problem.lower - x, x - problem.upper), 0.0).max(axis=1)
            objective = 0.5 * (h * x * x).sum(axis=1)
        failed = status != Status.OK
        x[failed], y[failed], objective[failed] = np.nan, np.nan, np.nan
        return SharingSolution(x, y, objective, status, primal, dual, iterations, multipliers)

    def _solve_bounded(self, x0, N, normal, gradient, y_free, lower, upper):
        """One bounded frame: (status, y, bound multipliers (24,), iterations); resets after a frame not ok."""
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
        status = self._STATUS.get(info.status, Status.MAX_ITERATIONS)
        if info.status == proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED and _proven_infeasible(C, lo, hi):
            status = Status.INFEASIBLE
        if status != Status.OK:
            self.reset()
            return status, scale * qp.results.x, nu, int(info.iter)
        y, z = _polish(normal, g, C, lo, hi, qp.results.x, qp.results.z)
        y = scale * y
        with np.errstate(all="ignore"):
            if not np.isfinite(x0 + N @ y).all():  # overflow: not ok, so no warm start from it
                self.reset()
                return Status.NON_FINITE, y, nu, int(info.iter)
        nu[free] = scale * z
        return status, y, nu, int(info.iter)


def _polish(normal, g, C, lo, hi, y, z, slack: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """ProxSuite's (y, z) made exact: the KKT system of its active set, kept only if it verifies.

    The active rows (z ≠ 0, at the upper bound if z > 0; or outside a bound within ProxSuite's
    tolerance) become equalities; the solution of that KKT system is the QP's exact solution
    if it meets every bound (to ``slack``, scaled units) and its multipliers keep their signs
    (to ``slack`` times the gradient); otherwise ProxSuite's own result is kept.
    """
    cy = C @ y
    side = np.where(z > 0, 1.0, np.where(z < 0, -1.0, np.where(cy > hi, 1.0, np.where(cy < lo, -1.0, 0.0))))
    active = np.flatnonzero(side)
    if active.size == 0:
        return y, z
    side = side[active]
    m = active.size
    kkt = np.block([[normal, C[active].T], [C[active], np.zeros((m, m))]])
    rhs = np.concatenate([-g, np.where(side > 0, hi[active], lo[active])])
    try:
        sol = np.linalg.solve(kkt, rhs)
    except np.linalg.LinAlgError:  # degenerate active set (dependent rows): keep ProxSuite's result
        return y, z
    y_exact, mu = sol[:N_LOOP], sol[N_LOOP:]
    cy = C @ y_exact
    if (
        np.all(side * mu >= -slack * max(1.0, np.abs(g).max()))
        and np.all(cy >= lo - slack)
        and np.all(cy <= hi + slack)
    ):
        z_exact = np.zeros_like(z)
        z_exact[active] = mu
        return y_exact, z_exact
    return y, z


def _solve_normal_equations(normal: np.ndarray, gradient: np.ndarray) -> np.ndarray:
    """y (m, 6) with (Nᵀ H N) y = −Nᵀ H x0, for all frames at once, Jacobi-scaled (the weights span decades)."""
    if len(normal) == 0:
        return np.zeros((0, N_LOOP))
    d = 1.0 / np.sqrt(np.diagonal(normal, axis1=1, axis2=2))  # Nᵀ H N is positive definite: F43, T43 are weighted
    scaled = normal * d[:, :, None] * d[:, None, :]
    return d * np.linalg.solve(scaled, (-d * gradient)[..., None])[..., 0]


def _proven_infeasible(C: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """True if a linear program (HiGHS) proves that no y meets lo ≤ C y ≤ hi."""
    from scipy.optimize import linprog

    keep_hi, keep_lo = np.isfinite(hi), np.isfinite(lo)
    a = np.vstack([C[keep_hi], -C[keep_lo]])
    b = np.concatenate([hi[keep_hi], -lo[keep_lo]])
    lp = linprog(np.zeros(C.shape[1]), A_ub=a, b_ub=b, bounds=(None, None), method="highs")
    return lp.status == 2  # 2: infeasible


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

    ``Fd_N`` (N, 3) in frame 0 (N) and ``Td7_Nm`` (N, 3) in frame 7 (N·m) are scaled
    by ``load_scale``. ``bounds`` optionally bounds QP variables by name, in SI,
    e.g. ``{'T32x_Nm': (-5.0, 5.0)}`` for a physiological torque limit. ``velocities`` and
    ``accelerations`` (N, nv; Pinocchio order) add the bones' inertial wrenches (None: static).
    ``solver`` sets ProxSuite's tolerance and caps (default :class:`LoadSharingSolver`).
    Frames the displacement analysis did not solve keep their status. The motion must close this limb's
    loops (:func:`~limbmodel.physics.statics.check_motion_closes`): frames that do not get 'no_convergence',
    and a motion solved on another limb is refused.
    """
    motion = check_motion_closes(limb, motion)
    run = MultiActuatorRun(limb, motion, Fd_N, Td7_Nm, weights, load_scale, bounds, velocities, accelerations, solver)
    for rows, chunk_progress in frame_chunks(len(motion), progress):  # in chunks: memory bounded on long trials
        run.add(rows, run.cut_tree(rows, chunk_progress, with_jacobian=False))
    return run.result()
