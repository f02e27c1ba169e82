"""Multi-actuator force analysis: the load-sharing QP of spec §5, solved by ProxSuite.

Every joint direction is actuated. The 24 variables are F12, T12, F32, T32, F42,
T42, F43, T43 (frame 0; N, N·m); the 18 equality constraints are the equilibrium
equations (3)-(6), (25)-(26). The objective is

    J = s1² w1 |F43|² + w2 |T12|² + w3 |T32|² + w4 |T43|² + w5 |T42|²   (SI units).

Build a :class:`SharingProblem` per frame with :meth:`SharingProblemBuilder.build`,
then solve it with :class:`LoadSharingSolver`, which keeps one ProxSuite QP and
warm-starts it from the previous frame.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from proxsuite import proxqp

from limbmodel.errors import InvalidParameterError
from limbmodel.model.limb import LimbModel
from limbmodel.names import MULTI_ACTUATOR_JOINTS, PAPER_S1_M
from limbmodel.names import QP_VARIABLES as VARIABLES
from limbmodel.physics.kinematics import Motion
from limbmodel.physics.results import JointWrenches, MultiActuatorResult
from limbmodel.physics.statics import check_load_scale
from limbmodel.status import Status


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

    def hessian(self) -> np.ndarray:
        """H (24, 24) with J = ½ xᵀ H x."""
        diag = {"12": (0.0, self.w2), "32": (0.0, self.w3), "42": (0.0, self.w5), "43": (self.s1**2 * self.w1, self.w4)}
        d = np.concatenate([np.repeat(diag[j], 3) for j in MULTI_ACTUATOR_JOINTS])
        return np.diag(2.0 * d)


def bounds_arrays(bounds: Mapping[str, tuple[float, float]] | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Lower and upper bounds (24,) from ``{'T32x_Nm': (-5, 5), ...}``; None if no bounds."""
    if not bounds:
        return None
    lower, upper = np.full(24, -np.inf), np.full(24, np.inf)
    for name, (lo, hi) in bounds.items():
        if name not in VARIABLES:
            raise InvalidParameterError(f"unknown QP variable '{name}'; valid names are: {', '.join(VARIABLES)}")
        if not lo <= hi:
            raise InvalidParameterError(f"bound on {name}: lower {lo} > upper {hi}")
        i = VARIABLES.index(name)
        lower[i], upper[i] = lo, hi
    return lower, upper


def _cross(a: list[float], b: list[float]) -> tuple[float, float, float]:
    """Cross product of two 3-vectors given as plain floats."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@dataclass
class SharingProblem:
    """One frame's QP: minimise ½ xᵀHx subject to A x = b (and lower ≤ x ≤ upper)."""

    H: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None


class SharingProblemBuilder:
    """Builds the equilibrium constraints (3)-(6), (25)-(26) at a configuration from Pinocchio's frames.

    ``A`` has constant identity blocks and four moment-arm blocks ``[r]×`` that change
    with the configuration; :meth:`build` rewrites only those in its template and
    returns a problem with its own copies.
    """

    # Column offset of each variable block in x: F12, T12, F32, T32, F42, T42, F43, T43.
    _COL = {name: 3 * i for i, name in enumerate(("F12", "T12", "F32", "T32", "F42", "T42", "F43", "T43"))}
    # Each equation block: (first row, [(variable block, sign)]), spec eqs. (3)-(6), (25), (26).
    _IDENTITY_BLOCKS = (
        (0, (("F12", 1), ("F32", 1), ("F42", 1))),  # humerus force (3)
        (3, (("T12", 1), ("T32", 1), ("T42", 1))),  # humerus moment about J_A (4)
        (6, (("F42", -1), ("F43", -1))),  # ulna force (5)
        (9, (("T42", -1), ("T43", -1))),  # ulna moment about J_C (6)
        (12, (("F32", -1), ("F43", 1))),  # radius force (25)
        (15, (("T32", -1), ("T43", 1))),  # radius moment about J_B (26)
    )
    # Moment-arm blocks sign·[r]×: r_AB×F32, r_AC×F42 in (4); −(J_Dr−J_C)×F43 in (6); r_BD×F43 in (26).
    _ARM_BLOCKS = ((3, "F32", 1.0), (3, "F42", 1.0), (9, "F43", -1.0), (15, "F43", 1.0))
    # The off-diagonal entries of [r]×, row by row: (0,1) = -z, (0,2) = y, (1,0) = z, (1,2) = -x, ...
    _SKEW_ROWS = np.array([0, 0, 1, 1, 2, 2])
    _SKEW_COLS = np.array([1, 2, 0, 2, 0, 1])

    def __init__(self, limb: LimbModel, weights: SharingWeights | None = None, bounds=None):
        self.limb = limb
        self.weights = weights or SharingWeights()
        model = limb.model
        self._humerus, self._radius, self._ulna = (model.getJointId(n) for n in ("theta3", "theta6", "theta8"))
        p = limb.params
        # Vectors fixed in the radius frame 7: J_B -> J_Dr, J_B -> J_E, J_B -> radius COM.
        self._radius_local = np.array([p.r7_BD, p.r7_BE, model.inertias[self._radius].lever])
        self._com2_local = model.inertias[self._humerus].lever.copy()
        self._com4_local = model.inertias[self._ulna].lever.copy()
        g = p.gravity
        self._weights = np.array([p.m2_kg * g, p.m4_kg * g, p.m3_kg * g])  # humerus, ulna, radius weights, N
        self._weights_f = self._weights.tolist()
        box = bounds_arrays(bounds)
        self.H = self.weights.hessian()
        self.lower, self.upper = box if box is not None else (None, None)
        a = np.zeros((18, 24))
        for row, blocks in self._IDENTITY_BLOCKS:
            for var, sign in blocks:
                c = self._COL[var]
                a[row : row + 3, c : c + 3] = sign * np.eye(3)
        self._A = a
        self._arm_flat = np.concatenate(
            [(row + self._SKEW_ROWS) * 24 + self._COL[var] + self._SKEW_COLS for row, var, _ in self._ARM_BLOCKS]
        )
        self._arm_block_signs = [sign for _, _, sign in self._ARM_BLOCKS]
        self._b = np.zeros(18)
        self._b[0:3] = -self._weights[0]
        self._b[6:9] = -self._weights[1]

    def build(self, q: np.ndarray, Fd_N: np.ndarray, Td7_Nm: np.ndarray) -> SharingProblem:
        """The QP at configuration q under the robot load (``Fd_N`` frame 0, N; ``Td7_Nm`` frame 7, N·m)."""
        model, data = self.limb.model, self.limb.data
        pin.forwardKinematics(model, data, q)
        m_humerus, m_radius, m_ulna = data.oMi[self._humerus], data.oMi[self._radius], data.oMi[self._ulna]
        p_a, p_b, p_c = m_humerus.translation, m_radius.translation, m_ulna.translation
        r07 = m_radius.rotation
        r_bd, r_be, r_b3m = self._radius_local @ r07.T  # J_B -> J_Dr, J_B -> J_E, J_B -> COM3 in frame 0
        r_a2m = m_humerus.rotation @ self._com2_local
        r_c4m = m_ulna.rotation @ self._com4_local
        pa, pb, pc, bd = p_a.tolist(), p_b.tolist(), p_c.tolist(), r_bd.tolist()
        arms = (  # r_AB, r_AC, J_Dr - J_C, r_BD
            (pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]),
            (pc[0] - pa[0], pc[1] - pa[1], pc[2] - pa[2]),
            (pb[0] + bd[0] - pc[0], pb[1] + bd[1] - pc[1], pb[2] + bd[2] - pc[2]),
            bd,
        )
        values = []
        for (x, y, z), s in zip(arms, self._arm_block_signs, strict=True):
            values += (-s * z, s * y, s * z, -s * x, -s * y, s * x)  # s·[r]× row by row, off-diagonal
        self._A.flat[self._arm_flat] = values
        # The right-hand side in plain floats: at this size, several times faster than NumPy calls.
        w2, w4, w3 = self._weights_f
        fd = Fd_N.tolist()
        td0 = (r07 @ Td7_Nm).tolist()
        m2, m4 = _cross(r_a2m.tolist(), w2), _cross(r_c4m.tolist(), w4)
        me, m3 = _cross(r_be.tolist(), fd), _cross(r_b3m.tolist(), w3)
        b = self._b
        b[3:6] = (-m2[0], -m2[1], -m2[2])
        b[9:12] = (-m4[0], -m4[1], -m4[2])
        b[12:15] = (-fd[0] - w3[0], -fd[1] - w3[1], -fd[2] - w3[2])
        b[15:18] = (-td0[0] - me[0] - m3[0], -td0[1] - me[1] - m3[1], -td0[2] - me[2] - m3[2])
        return SharingProblem(self.H, self._A.copy(), b.copy(), self.lower, self.upper)


@dataclass
class SharingSolution:
    """One frame's QP solution: x (24, SI), objective J, status, residuals, iterations."""

    x: np.ndarray
    objective: float
    status: str
    primal_residual: float
    dual_residual: float
    iterations: int


class LoadSharingSolver:
    """One ProxSuite dense QP kept across a trial and warm-started from the previous frame.

    ``eps_abs`` is ProxSuite's absolute tolerance on the primal and dual residuals
    (N, N·m).
    """

    _STATUS = {
        proxqp.QPSolverOutput.PROXQP_SOLVED: Status.OK,
        proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: Status.INFEASIBLE,
        proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: Status.INFEASIBLE,
        proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: "dual_infeasible",
        proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: Status.MAX_ITERATIONS,
    }

    INFEASIBLE_RESIDUAL = 1e-6
    """A frame that stops at the iteration limit with a primal residual above this (N, N·m) is infeasible."""

    def __init__(self, has_bounds: bool = False, eps_abs: float = 1e-10, max_iter: int = 200, max_iter_in: int = 50):
        self.has_bounds = has_bounds
        self.qp = proxqp.dense.QP(24, 18, 0, has_bounds, proxqp.dense.HessianType.Diagonal)
        self.qp.settings.eps_abs = eps_abs
        self.qp.settings.eps_rel = 0.0
        self.qp.settings.max_iter = max_iter
        self.qp.settings.max_iter_in = max_iter_in  # bounds ProxSuite's total work on an infeasible frame
        self.qp.settings.verbose = False
        self._initialized = False
        self._g = np.zeros(24)

    def solve(self, problem: SharingProblem) -> SharingSolution:
        """Solve one frame's QP, warm-started from the previous solution."""
        qp = self.qp
        if (problem.lower is not None) != self.has_bounds:
            raise InvalidParameterError(f"this solver was built with has_bounds={self.has_bounds}")
        box = {"l_box": problem.lower, "u_box": problem.upper} if self.has_bounds else {}
        if not self._initialized:
            qp.init(H=problem.H, g=self._g, A=problem.A, b=problem.b, **box)
            qp.solve()
            # Only once a first result exists: warm-starting from none crashes ProxSuite 0.8.
            qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self._initialized = True
        else:
            qp.update(A=problem.A, b=problem.b, **box)
            qp.solve()
        res = qp.results
        info = res.info
        status = self._STATUS.get(info.status, str(info.status))
        # ProxSuite's residuals are max-abs norms on the unscaled problem: equilibrium and bounds
        # (primal), stationarity H x + A^T y + z (dual). The tests recheck KKT independently.
        primal, dual = float(info.pri_res), float(info.dua_res)
        if status == Status.MAX_ITERATIONS and primal > self.INFEASIBLE_RESIDUAL:
            status = Status.INFEASIBLE  # equilibrium and bounds cannot be met together
        return SharingSolution(res.x.copy(), float(info.objValue), status, primal, dual, int(info.iter))


def multi_actuator(
    limb: LimbModel,
    motion: Motion,
    Fd_N: np.ndarray,
    Td7_Nm: np.ndarray,
    weights: SharingWeights | None = None,
    load_scale: float = 1.0,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> MultiActuatorResult:
    """Multi-actuator (load-sharing) analysis of a solved motion.

    ``Fd_N`` (N, 3) in frame 0 (N) and ``Td7_Nm`` (N, 3) in frame 7 (N·m) are scaled
    by ``load_scale``. ``bounds`` optionally bounds QP variables by name, in SI,
    e.g. ``{'T32x_Nm': (-5.0, 5.0)}`` for a physiological torque limit.
    """
    check_load_scale(load_scale)
    builder = SharingProblemBuilder(limb, weights, bounds)
    solver = LoadSharingSolver(has_bounds=builder.lower is not None)
    n = len(motion)
    x_all = np.full((n, 24), np.nan)
    objective = np.full(n, np.nan)
    primal, dual = np.full(n, np.nan), np.full(n, np.nan)
    iterations = np.zeros(n, dtype=int)
    status = np.array(motion.status, dtype=object)
    Fd = load_scale * np.asarray(Fd_N, float)
    Td = load_scale * np.asarray(Td7_Nm, float)
    for k in range(n):
        if status[k] == Status.OK:
            sol = solver.solve(builder.build(motion.q[k], Fd[k], Td[k]))
            status[k] = sol.status if np.isfinite(sol.x).all() else Status.NON_FINITE
            objective[k], primal[k], dual[k], iterations[k] = (
                sol.objective, sol.primal_residual, sol.dual_residual, sol.iterations,
            )  # fmt: skip
            x_all[k] = sol.x
        if progress is not None:
            progress(k + 1, n)
    bad = status != Status.OK
    x_all[bad] = np.nan
    objective[bad] = np.nan
    return MultiActuatorResult(
        t_s=motion.t_s.copy(),
        wrenches=JointWrenches.from_array(x_all.reshape(n, len(MULTI_ACTUATOR_JOINTS), 6), MULTI_ACTUATOR_JOINTS),
        objective=objective,
        primal_residual=primal,
        dual_residual=dual,
        iterations=iterations,
        status=status.astype(str),
        load_scale=float(load_scale),
    )
