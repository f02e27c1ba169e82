"""The displacement analysis: the 12 closure equations solved frame by frame for the free coordinates."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from limbmodel.errors import InvalidParameterError, UnknownCoordinateError
from limbmodel.model.limb import LimbModel
from limbmodel.names import COORDINATES, INPUTS
from limbmodel.physics.closure import ClosureEvaluator
from limbmodel.physics.linalg import LU
from limbmodel.status import Status


@dataclass(frozen=True)
class SolverSettings:
    """Newton solver settings; ``tolerance`` is on the max-abs closure residual (m / rad)."""

    tolerance: float = 1e-10
    max_iterations: int = 30
    max_backtracks: int = 20

    def __post_init__(self):
        if not (self.tolerance > 0 and self.max_iterations >= 1 and self.max_backtracks >= 0):
            raise InvalidParameterError(f"invalid solver settings: {self}")


@dataclass
class FrameSolution:
    """One frame's closure solve: q (Pinocchio order), max-abs residual, iterations, status."""

    q: np.ndarray
    residual: float
    iterations: int
    status: str


class DisplacementSolver:
    """Solves the closure for the free coordinates with 3 coordinates locked.

    Newton's method with a backtracking line search on the residual norm, and a
    damped least-squares (Levenberg-Marquardt) step where the Newton matrix is
    singular. With r1x and r1y locked, a wrist beyond the reach of humerus plus
    radius is reported 'unreachable' at once. The LU factors of the Newton matrix
    are kept from step to step and from frame to frame while they still contract
    the residual at least ``1 / REUSE_CONTRACTION`` times per step; otherwise the
    exact Jacobian is recomputed. ``locked`` may be any 3 of :data:`limbmodel.model.limb.COORDINATES`.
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
        self._wrist_xy = [self.locked.index(c) for c in ("r1x", "r1y")] if {"r1x", "r1y"} <= set(self.locked) else None
        self._lu: LU | None = None
        self._jf: np.ndarray | None = None

    def _refresh(self, q: np.ndarray) -> None:
        """Exact Newton matrix (free columns of the closure Jacobian) at q, and its LU factors."""
        self.evaluator.evaluate(q, with_jacobian=True)
        self._jf = self.evaluator.jacobian[:, self.free_idx]
        self._lu = LU(self._jf)

    def _step(self, r: np.ndarray) -> np.ndarray:
        if self._lu.singular:
            return self._damped_step(self._jf, r)
        return -self._lu.solve(r)

    def _try(self, q: np.ndarray, step: np.ndarray, alpha: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
        q_try = q.copy()
        q_try[self.free_idx] += alpha * step
        r_try = self.evaluator.evaluate(q_try)
        return q_try, r_try, float(r_try @ r_try)

    def solve(self, q_guess: np.ndarray, locked_values: np.ndarray) -> FrameSolution:
        """Solve one frame from ``q_guess`` with the locked coordinates set to ``locked_values``."""
        s = self.settings
        if np.shape(locked_values) != (3,):
            raise InvalidParameterError(
                f"locked_values must hold 3 values, for {', '.join(self.locked)}; got shape {np.shape(locked_values)}"
            )
        q = np.array(q_guess, dtype=float)
        q[self.locked_idx] = locked_values
        r = self.evaluator.evaluate(q).copy()
        if self._wrist_xy is not None:
            x, y = (locked_values[i] for i in self._wrist_xy)
            if x * x + y * y + self.limb.r1z_m**2 > self._reach_m**2:
                return FrameSolution(q, float(np.abs(r).max()), 0, Status.UNREACHABLE)
        norm2 = float(r @ r)
        for it in range(s.max_iterations + 1):
            err = float(np.abs(r).max())
            if not np.isfinite(err):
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
                if not n_try < norm2:
                    self._lu = None
                    return FrameSolution(q, err, it, Status.UNREACHABLE)
            q, r, norm2 = q_try, r_try.copy(), n_try
        self._lu = None
        return FrameSolution(q, float(np.abs(r).max()), s.max_iterations, Status.NO_CONVERGENCE)

    @staticmethod
    def _damped_step(jf: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Levenberg-Marquardt step, damping scaled to the residual."""
        g = jf.T @ r
        mu = max(1e-12, float(r @ r))
        return -np.linalg.solve(jf.T @ jf + mu * np.eye(jf.shape[1]), g)


def validate_coordinate_set(names: Sequence[str], what: str) -> tuple[str, str, str]:
    """Check that ``names`` are 3 distinct coordinates of the model; return them as a tuple."""
    names = tuple(str(n).strip() for n in names)
    for n in names:
        if n not in COORDINATES:
            raise UnknownCoordinateError(n, COORDINATES)
    if len(names) != 3 or len(set(names)) != 3:
        raise InvalidParameterError(f"{what} must be 3 distinct coordinates, got {', '.join(names) or 'none'}")
    return names  # type: ignore[return-value]


@dataclass
class Motion:
    """The displacement analysis of a trial: per-frame coordinates in SI.

    ``q`` is (N, nq) in Pinocchio's order (see :meth:`LimbModel.index`); rows of
    frames whose status is not ``'ok'`` are NaN. ``motion['theta4']`` gives one
    coordinate (rad, or m for hD, r1x, r1y). ``closure_residual`` is the max-abs
    residual (m / rad) reached on each frame.
    """

    t_s: np.ndarray
    q: np.ndarray
    closure_residual: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    locked: tuple[str, ...]
    r1z_m: float
    _index: dict = field(repr=False, default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._index:
            raise UnknownCoordinateError(name, COORDINATES)
        return self.q[:, self._index[name]]

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of the frames that converged."""
        return self.status == Status.OK

    def __len__(self) -> int:
        return len(self.t_s)


def solve_displacement(
    limb: LimbModel,
    locked_values: np.ndarray,
    t_s: np.ndarray | None = None,
    locked: Sequence[str] = INPUTS,
    q0: np.ndarray | None = None,
    settings: SolverSettings | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Motion:
    """Solve the closure frame by frame, continuing each frame from the previous ones.

    ``locked_values`` is (N, 3): the values of the ``locked`` coordinates per frame
    (m or rad; by default r1x, r1y, theta11). The first frame starts from ``q0``,
    by default the spec's natural posture; each later frame from a secant
    extrapolation of the last two good frames, or the last good frame.
    """
    solver = DisplacementSolver(limb, locked, settings)
    values = np.asarray(locked_values, dtype=float)
    if values.ndim != 2 or values.shape[1] != 3 or values.shape[0] == 0:
        raise InvalidParameterError(f"locked_values must be (N, 3) with N >= 1, got shape {values.shape}")
    n = values.shape[0]
    if q0 is None:
        guess_inputs = dict(zip(solver.locked, values[0], strict=True))
        q0 = limb.natural_posture(
            guess_inputs.get("r1x", 0.0), guess_inputs.get("r1y", 0.0), guess_inputs.get("theta11", np.deg2rad(-93.5))
        )
        for name, v in guess_inputs.items():
            q0[limb.index(name)] = v
    q_out = np.full((n, limb.nq), np.nan)
    res = np.full(n, np.nan)
    status = np.empty(n, dtype=object)
    iters = np.zeros(n, dtype=int)
    # ``last`` is the last good solution (or q0); ``before_last`` the good solution of the frame
    # before it, only when both frames were solved in a row: then the guess is their secant.
    last, before_last, previous_ok = np.asarray(q0, float), None, False
    for k in range(n):
        guess = last if before_last is None else 2.0 * last - before_last
        sol = solver.solve(guess, values[k])
        if sol.status != Status.OK and before_last is not None:
            sol = solver.solve(last, values[k])
        res[k], status[k], iters[k] = sol.residual, sol.status, sol.iterations
        if sol.status == Status.OK:
            q_out[k] = sol.q
            before_last = last if previous_ok else None
            last, previous_ok = sol.q, True
        else:
            before_last, previous_ok = None, False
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
    )
