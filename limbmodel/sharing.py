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
from limbmodel.kinematics import STATUS_OK, Motion
from limbmodel.model import LimbModel
from limbmodel.results import MULTI_ACTUATOR_JOINTS, JointWrenches, MultiActuatorResult
from limbmodel.statics import check_load_scale

VARIABLES: tuple[str, ...] = tuple(
    f"{kind}{joint}{axis}_{'N' if kind == 'F' else 'Nm'}"
    for joint in MULTI_ACTUATOR_JOINTS
    for kind in "FT"
    for axis in "xyz"
)
"""The 24 QP variables, in order: F12x_N … T43z_Nm."""

STATUS_INFEASIBLE = "infeasible"
STATUS_MAX_ITER = "max_iterations"


@dataclass(frozen=True)
class SharingWeights:
    """Weights of the load-sharing objective (paper defaults: s1 = 0.01, w1…w5 = 1).

    ``s1`` scales |F43| (m, so that s1·|F43| is comparable to a torque in N·m).
    """

    s1: float = 0.01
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


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


@dataclass
class SharingProblem:
    """One frame's QP: minimise ½ xᵀHx subject to A x = b (and lower ≤ x ≤ upper)."""

    H: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None


class SharingProblemBuilder:
    """Builds the equilibrium constraints (3)-(6), (25)-(26) at a configuration from Pinocchio's frames."""

    # Column offsets of each variable block in x.
    F12, T12, F32, T32, F42, T42, F43, T43 = range(0, 24, 3)

    def __init__(self, limb: LimbModel, weights: SharingWeights | None = None, bounds=None):
        self.limb = limb
        self.weights = weights or SharingWeights()
        model = limb.model
        jid = model.getJointId
        self._j = {k: jid(n) for k, n in (("A", "theta3"), ("B", "theta4"), ("C", "theta7"), ("E", "theta11"))}
        self._radius, self._ulna, self._humerus = jid("theta6"), jid("theta8"), jid("theta3")
        self._r7_BD = limb.params.r7_BD
        p = limb.params
        g = p.gravity
        self._w2, self._w3, self._w4 = p.m2_kg * g, p.m3_kg * g, p.m4_kg * g
        self._com = {b: model.inertias[b].lever.copy() for b in (self._humerus, self._radius, self._ulna)}
        box = bounds_arrays(bounds)
        self.H = self.weights.hessian()
        self.lower, self.upper = box if box is not None else (None, None)
        eye = np.eye(3)
        a = np.zeros((18, 24))
        F12, T12, F32, T32, F42, T42, F43, T43 = range(0, 24, 3)
        for r, blocks in enumerate(
            (
                ((F12, 1), (F32, 1), (F42, 1)),  # humerus force (3)
                ((T12, 1), (T32, 1), (T42, 1)),  # humerus moment about J_A (4)
                ((F42, -1), (F43, -1)),  # ulna force (5)
                ((T42, -1), (T43, -1)),  # ulna moment about J_C (6)
                ((F32, -1), (F43, 1)),  # radius force (25)
                ((T32, -1), (T43, 1)),  # radius moment about J_B (26)
            )
        ):
            for c, s in blocks:
                a[3 * r : 3 * r + 3, c : c + 3] = s * eye
        self._A = a
        self._b = np.zeros(18)

    def build(self, q: np.ndarray, Fd_N: np.ndarray, Td7_Nm: np.ndarray) -> SharingProblem:
        """The QP at configuration q under the robot load (``Fd_N`` frame 0, N; ``Td7_Nm`` frame 7, N·m)."""
        model, data = self.limb.model, self.limb.data
        pin.forwardKinematics(model, data, q)
        oMi = data.oMi
        p_a = oMi[self._j["A"]].translation
        p_b = oMi[self._j["B"]].translation
        p_c = oMi[self._j["C"]].translation
        p_e = oMi[self._j["E"]].translation
        m_radius = oMi[self._radius]
        p_dr = m_radius.act(self._r7_BD)
        com2 = oMi[self._humerus].act(self._com[self._humerus]) - p_a
        com3 = m_radius.act(self._com[self._radius]) - p_b
        com4 = oMi[self._ulna].act(self._com[self._ulna]) - p_c
        td0 = m_radius.rotation @ Td7_Nm
        a, b = self._A, self._b
        a[3:6, self.F32 : self.F32 + 3] = _skew(p_b - p_a)
        a[3:6, self.F42 : self.F42 + 3] = _skew(p_c - p_a)
        a[9:12, self.F43 : self.F43 + 3] = -_skew(p_dr - p_c)
        s_bd, s_be = _skew(p_dr - p_b), _skew(p_e - p_b)
        a[15:18, self.F43 : self.F43 + 3] = s_bd
        b[0:3] = -self._w2
        b[3:6] = -_skew(com2) @ self._w2
        b[6:9] = -self._w4
        b[9:12] = -_skew(com4) @ self._w4
        b[12:15] = -Fd_N - self._w3
        b[15:18] = -td0 - s_be @ Fd_N - _skew(com3) @ self._w3
        return SharingProblem(self.H, a, b, self.lower, self.upper)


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
        proxqp.QPSolverOutput.PROXQP_SOLVED: STATUS_OK,
        proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: STATUS_INFEASIBLE,
        proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: STATUS_INFEASIBLE,
        proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: "dual_infeasible",
        proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: STATUS_MAX_ITER,
    }

    def __init__(self, has_bounds: bool = False, eps_abs: float = 1e-10, max_iter: int = 1000):
        self.has_bounds = has_bounds
        self.qp = proxqp.dense.QP(24, 18, 0, box_constraints=has_bounds)
        self.qp.settings.eps_abs = eps_abs
        self.qp.settings.eps_rel = 0.0
        self.qp.settings.max_iter = max_iter
        self.qp.settings.verbose = False
        self._initialized = False
        self._g = np.zeros(24)

    def solve(self, problem: SharingProblem) -> SharingSolution:
        """Solve one frame's QP, warm-started from the previous solution."""
        qp = self.qp
        if (problem.lower is not None) != self.has_bounds:
            raise InvalidParameterError("this solver was built with has_bounds=%s" % self.has_bounds)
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
        x = res.x.copy()
        status = self._STATUS.get(res.info.status, str(res.info.status))
        primal = float(np.max(np.abs(problem.A @ x - problem.b)))
        stationarity = problem.H @ x + problem.A.T @ res.y
        if self.has_bounds:
            stationarity += res.z
        dual = float(np.max(np.abs(stationarity)))
        return SharingSolution(x, 0.5 * float(x @ problem.H @ x), status, primal, dual, int(res.info.iter))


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
        if status[k] == STATUS_OK:
            sol = solver.solve(builder.build(motion.q[k], Fd[k], Td[k]))
            status[k] = sol.status
            objective[k], primal[k], dual[k], iterations[k] = (
                sol.objective, sol.primal_residual, sol.dual_residual, sol.iterations,
            )  # fmt: skip
            x_all[k] = sol.x
        if progress is not None:
            progress(k + 1, n)
    bad = status != STATUS_OK
    x_all[bad] = np.nan
    objective[bad] = np.nan
    blocks = x_all.reshape(n, len(MULTI_ACTUATOR_JOINTS), 2, 3)
    wrenches = JointWrenches(
        {j: blocks[:, i, 0] for i, j in enumerate(MULTI_ACTUATOR_JOINTS)},
        {j: blocks[:, i, 1] for i, j in enumerate(MULTI_ACTUATOR_JOINTS)},
    )
    return MultiActuatorResult(
        t_s=motion.t_s.copy(),
        wrenches=wrenches,
        objective=objective,
        primal_residual=primal,
        dual_residual=dual,
        iterations=iterations,
        status=status.astype(str),
        load_scale=float(load_scale),
    )
