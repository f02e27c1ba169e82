"""Muscle-driven static optimization of one frame after another: a QP solved by ProxSuite, KKT-verified.

At each frame the variables are z = (a, λ, r): the activations a (nm), the radioulnar loop's wrench
λ (6, cut-frame components, as in :class:`limbmodel.physics.statics.ThreeActuatorSolver`) and the
reserve actuators r (one per coordinate that no muscle spans and that is not one of the radioulnar
loop's own joints, whose frictionless conditions the loop wrench meets; N·m, or N for a translation). Loop 1 (the robot
plane) carries nothing: the robot acts through its measured load alone, as in the multi-actuator
analysis. The problem is

    minimise  Σ aᵢ² + w Σ (r_j / r_opt)²
    subject to  A z = b:  R(q)ᵀ diag(F_max) a + J₂(q)ᵀ λ + S r = τ(q, q̇, q̈, load)   (every coordinate)
                0 ≤ a ≤ 1,

with R the moment arms (:mod:`limbmodel.muscles.geometry`), J₂ the loop's relative-twist Jacobian and τ
the cut tree's ``rnea`` with gravity, the robot load and (under dynamics) inertia: the closed-loop
equilibrium of the three- and multi-actuator analyses, muscles added. Rows that are zero whatever the
frame (the robot-plane chain, massless and spanned by nothing) are left out.

ProxSuite solves each frame, warm-started from the previous one. Its result is then made exact: the
KKT system of its active set is solved directly and kept only if :func:`kkt_residuals` verifies it
(primal feasibility, multiplier signs and stationarity, each to :data:`KKT_TOLERANCE` relative); a few
active-set corrections are tried before giving up. Status: ``ok`` (verified), ``infeasible`` (a linear
program proves that no activations within bounds meet equilibrium), ``max_iterations`` (neither), and
``reserve_dominated`` when a reserve carries more than :data:`DEFAULT_RESERVE_SHARE` of its coordinate's load.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from proxsuite import proxqp

from limbmodel.errors import InvalidParameterError
from limbmodel.status import Status

KKT_TOLERANCE = 1e-9
"""Relative tolerance of every KKT condition for a frame to be ``ok``."""
DEFAULT_RESERVE_WEIGHT = 1e4
"""w: the weight of Σ (r/r_opt)² against Σ a² (dimensionless)."""
DEFAULT_RESERVE_OPTIMAL = 1.0
"""r_opt: a reserve's normalising generalized force, N·m (N for a translation)."""
DEFAULT_RESERVE_SHARE = 0.5
"""A frame is ``reserve_dominated`` when a reserve carries more than this share of its coordinate's load,
|r| / (|r| + |Σ muscles' generalized force|) (reserves below the KKT tolerance are ignored)."""
N_LOOP = 6
_POLISH_ROUNDS = 25


@dataclass(frozen=True)
class SOSettings:
    """Options of the muscle-driven static optimization (see the module docstring)."""

    reserve_weight: float = DEFAULT_RESERVE_WEIGHT
    reserve_optimal: float = DEFAULT_RESERVE_OPTIMAL
    reserve_share: float = DEFAULT_RESERVE_SHARE
    exponent: float = 2.0
    eps_abs: float = 1e-9
    max_iter: int = 1000

    def __post_init__(self):
        if self.exponent != 2.0:
            raise InvalidParameterError(
                f"exponent {self.exponent:g}: this version solves Σ aᵢ^p with p = 2 only (a QP); other exponents "
                "need a nonlinear solver"
            )
        for name in ("reserve_weight", "reserve_optimal", "eps_abs"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InvalidParameterError(f"{name} must be a finite number > 0, got {v}")
        if not 0.0 < self.reserve_share <= 1.0:
            raise InvalidParameterError(f"reserve_share must be in (0, 1], got {self.reserve_share}")
        if self.max_iter < 1:
            raise InvalidParameterError(f"max_iter must be >= 1, got {self.max_iter}")


@dataclass
class FrameSolution:
    """One frame's solution: z = (a, λ, r), equality multipliers y, bound multipliers ν (nm), and checks."""

    status: Status
    z: np.ndarray
    y: np.ndarray
    nu: np.ndarray
    objective: float
    primal_residual: float
    dual_residual: float
    iterations: int


def kkt_residuals(H, A, b, z, y, nu, nm: int) -> tuple[float, float, float, float, float]:
    """Absolute and relative KKT residuals of z, y, ν for min ½zᵀHz s.t. Az = b, 0 ≤ z[:nm] ≤ 1.

    Returns (primal, dual, primal_rel, dual_rel, complementarity_rel): primal = max(|Az − b|∞, bound
    violation); dual = |Hz + Aᵀy + [ν; 0]|∞; complementarity = the largest multiplier of the wrong sign
    or on a bound that is not active. Relative ones divide by the size of the terms they balance.
    """
    a = z[:nm]
    eq = A @ z - b
    bound = max(0.0, float(np.max(-a, initial=0.0)), float(np.max(a - 1.0, initial=0.0)))
    primal = max(float(np.abs(eq).max(initial=0.0)), bound)
    scale_p = max(1.0, float(np.abs(b).max(initial=0.0)), float(np.abs(A * z).max(initial=0.0)))
    hz, aty = H @ z, A.T @ y
    station = hz + aty
    station[:nm] += nu
    dual = float(np.abs(station).max(initial=0.0))
    scale_d = max(1.0, float(np.abs(hz).max(initial=0.0)), float(np.abs(aty).max(initial=0.0)))
    tol = KKT_TOLERANCE
    wrong = np.where(nu > 0, nu * (a < 1.0 - tol), 0.0) + np.where(nu < 0, -nu * (a > tol), 0.0)
    comp = float(np.abs(wrong).max(initial=0.0)) / scale_d
    return primal, dual, max(float(np.abs(eq).max(initial=0.0)) / scale_p, bound), dual / scale_d, comp


def kkt_ok(residuals) -> bool:
    """Whether :func:`kkt_residuals`' relative residuals all meet :data:`KKT_TOLERANCE`."""
    _, _, p, d, c = residuals
    return p <= KKT_TOLERANCE and d <= KKT_TOLERANCE and c <= KKT_TOLERANCE


def _active_set_solve(H, A, b, nm, lower, upper):
    """The equality-constrained QP with the activations in ``lower``/``upper`` fixed at 0/1: (z, y, ν) or None."""
    n = H.shape[0]
    fixed = lower | upper
    fixed_full = np.zeros(n, bool)
    fixed_full[:nm] = fixed
    free = ~fixed_full
    z = np.zeros(n)
    z[:nm][upper] = 1.0
    nf, m = int(free.sum()), A.shape[0]
    kkt = np.zeros((nf + m, nf + m))
    kkt[:nf, :nf] = H[np.ix_(free, free)]
    kkt[:nf, nf:] = A[:, free].T
    kkt[nf:, :nf] = A[:, free]
    rhs = np.concatenate([-(H[free] @ z), b - A @ z])
    try:
        sol = np.linalg.solve(kkt, rhs)
    except np.linalg.LinAlgError:
        return None
    if not np.isfinite(sol).all():
        return None
    z[free] = sol[: free.sum()]
    y = sol[free.sum() :]
    nu = np.zeros(nm)
    g = H @ z + A.T @ y
    nu[fixed] = -g[:nm][fixed]
    return z, y, nu


class MuscleQP:
    """The per-frame QP of the module docstring, solved frame after frame with warm starts (:meth:`solve`).

    ``hessian_diagonal`` (n,) is ½-scaled (J = ½ zᵀ diag(h) z); ``nm`` activations come first.
    """

    def __init__(self, hessian_diagonal: np.ndarray, nm: int, n_eq: int, settings: SOSettings):
        self.h, self.nm, self.n_eq, self.settings = np.asarray(hessian_diagonal, float), nm, n_eq, settings
        self.H = np.diag(self.h)
        n = len(self.h)
        self.C = np.zeros((nm, n))
        self.C[np.arange(nm), np.arange(nm)] = 1.0
        self._qp: proxqp.dense.QP | None = None

    def reset(self) -> None:
        """Make the next frame start cold."""
        self._qp = None

    def solve(self, A: np.ndarray, b: np.ndarray) -> FrameSolution:
        """One frame: ProxSuite, then the exact KKT solution of its active set (module docstring)."""
        nm, n = self.nm, len(self.h)
        if not (np.isfinite(A).all() and np.isfinite(b).all()):
            self.reset()
            return self._failed(Status.NON_FINITE, n)
        lo, hi = np.zeros(nm), np.ones(nm)
        g = np.zeros(n)
        qp = self._qp
        if qp is None:
            qp = proxqp.dense.QP(n, self.n_eq, nm)
            s = qp.settings
            s.eps_abs, s.eps_rel, s.max_iter, s.verbose = self.settings.eps_abs, 0.0, self.settings.max_iter, False
            qp.init(H=self.H, g=g, A=A, b=b, C=self.C, l=lo, u=hi)
            qp.solve()
            qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self._qp = qp
        else:
            qp.update(A=A, b=b)
            qp.solve()
        info = qp.results.info
        iterations = int(info.iter)
        z0, y0, nu0 = qp.results.x.copy(), qp.results.y.copy(), qp.results.z.copy()
        best = self._polish(A, b, z0, nu0)
        if best is None:
            residuals = kkt_residuals(self.H, A, b, z0, y0, nu0, nm)
            if kkt_ok(residuals):
                best = (z0, y0, nu0, residuals)
        if best is not None:
            z, y, nu, (primal, dual, *_) = best
            return FrameSolution(Status.OK, z, y, nu, 0.5 * float(self.h @ (z * z)), primal, dual, iterations)
        self.reset()
        status = Status.INFEASIBLE if _proven_infeasible(A, b, nm) else Status.MAX_ITERATIONS
        primal, dual, *_ = kkt_residuals(self.H, A, b, z0, y0, nu0, nm)
        return FrameSolution(status, z0, y0, nu0, np.nan, primal, dual, iterations)

    def _polish(self, A, b, z, nu):
        """Primal-dual active-set corrections from ProxSuite's result: the first verified (z, y, ν, its
        :func:`kkt_residuals`), or None."""
        nm = self.nm
        a = z[:nm]
        tol = 1e-7
        lower = (a <= tol) & (nu <= 0)
        upper = (a >= 1.0 - tol) & (nu >= 0)
        tried = set()
        for _ in range(_POLISH_ROUNDS):
            key = (lower.tobytes(), upper.tobytes())
            if key in tried:
                return None
            tried.add(key)
            out = _active_set_solve(self.H, A, b, nm, lower, upper)
            if out is None:
                return None
            zz, yy, nn = out
            residuals = kkt_residuals(self.H, A, b, zz, yy, nn, nm)
            if kkt_ok(residuals):
                return zz, yy, nn, residuals
            aa = zz[:nm]
            # release bounds whose multipliers have the wrong sign; fix variables that left their bounds
            lower = (lower & (nn <= 0)) | (~upper & (aa < 0))
            upper = (upper & (nn >= 0)) | (~lower & (aa > 1))
        return None

    def _failed(self, status: Status, n: int) -> FrameSolution:
        nan = np.full(n, np.nan)
        y, nu = np.full(self.n_eq, np.nan), np.full(self.nm, np.nan)
        return FrameSolution(status, nan, y, nu, np.nan, np.nan, np.nan, 0)


def _proven_infeasible(A: np.ndarray, b: np.ndarray, nm: int) -> bool:
    """True if a linear program (HiGHS) proves that no z with 0 ≤ z[:nm] ≤ 1 meets A z = b."""
    from scipy.optimize import linprog

    n = A.shape[1]
    bounds = [(0.0, 1.0)] * nm + [(None, None)] * (n - nm)
    lp = linprog(np.zeros(n), A_eq=A, b_eq=b, bounds=bounds, method="highs")
    return lp.status == 2
