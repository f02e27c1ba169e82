"""Input rates and closed-loop velocities and accelerations along a solved motion.

**Input rates.** The three locked coordinates (by default r1x, r1y in m and θ11 in rad)
are fitted with ``scipy.interpolate.CubicSpline(t_s, x)`` (not-a-knot ends) and the
spline is differentiated at the samples. Not-a-knot imposes no end condition: the third
derivative is continuous at the second and the last-but-one sample, so the first two
and the last two intervals are each one cubic, through the three end samples and joined
C² to the rest; the rates at the first and last samples are that cubic's. (The spline
would extrapolate that cubic beyond the trial, but it is only evaluated at the
samples.) The spline handles non-uniform sampling.

**Optional low-pass filter** (``lowpass_hz``, off by default), applied to the inputs
before the spline, for the rates only: the motion's q is not re-solved. This is for a motion
solved from unfiltered inputs; :func:`limbmodel.pipeline.analyze` filters the trial itself
before the displacement (:mod:`limbmodel.signal`), and then takes the rates from those filtered
inputs without filtering again. The filter is :func:`limbmodel.signal.filters.lowpass`: a
4th-order zero-lag Butterworth, -3 dB at ``lowpass_hz``, with odd end padding as long as its
start-up transient takes to decay 10⁶-fold (42 samples at 6 Hz and 100 Hz); a run must be longer
than the padding. It needs uniform sampling and refuses otherwise.

**Closed-loop rates.** With the relative-twist Jacobian J (12, nv) of both loops
(Pinocchio's, computed in the compiled kernel, ``cpp/rates.hpp``), the velocity
constraint is J q̇ = 0: J_free q̇_free = −J_locked q̇_locked. Its time derivative is
J q̈ + J̇ q̇ = 0. The drift J̇ q̇ comes from Pinocchio: after
``pin.forwardKinematics(model, data, q, q̇, q̈)``, ``FrameAnchorConstraintModel.calc``
gives ``constraint_velocity_error`` = J q̇ and ``constraint_acceleration_error`` =
J q̈ + J̇ q̇ (the time derivative of the c1-frame relative twist), so its value with the
free accelerations at zero is the right-hand side of J_free q̈_free = −(that). The
residuals at the solution are J q̇ and, J q̈ + J̇ q̇ being affine in q̈, that error plus
J_free q̈_free (the tests re-run Pinocchio at the solved (q, q̇, q̈) and find the same).

**Failed frames.** Frames whose motion is not ``ok`` are NaN and keep their status. The
spline needs contiguous good samples, so each run of consecutive ``ok`` frames is fitted
on its own; a run shorter than :data:`MIN_SPLINE_FRAMES` (with the filter: longer than
:func:`lowpass_padding`) gets ``short_run``. The rates next to a gap are the run's end rates,
as at the ends of a trial.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from limbmodel.errors import InvalidParameterError, UnknownCoordinateError
from limbmodel.masks import contiguous_runs
from limbmodel.model.kernel import kernel_array, kernel_module
from limbmodel.model.limb import LimbModel
from limbmodel.names import COORDINATES
from limbmodel.physics.kinematics import Motion
from limbmodel.physics.results import FrameSeries, flag_non_finite
from limbmodel.signal.filters import lowpass, lowpass_padding, sampling_frequency, validate_cutoff
from limbmodel.status import Status, status_counts

MIN_SPLINE_FRAMES = 4
"""Fewest consecutive samples the not-a-knot spline is fitted to (with 4 it is one cubic)."""


def input_rates(t_s: np.ndarray, x: np.ndarray, lowpass_hz: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """First and second time derivatives of ``x`` (N, k) at the samples ``t_s`` (N,), per second.

    Not-a-knot cubic spline of ``x`` (after :func:`lowpass` when ``lowpass_hz`` is given),
    differentiated at the samples. Needs at least :data:`MIN_SPLINE_FRAMES` samples.
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or x.shape[0] != t.size:
        raise InvalidParameterError(f"x must have one row per sample time: {x.shape[0]} rows, {t.size} times")
    if t.size < MIN_SPLINE_FRAMES:
        raise InvalidParameterError(
            f"input rates need at least {MIN_SPLINE_FRAMES} consecutive samples for the spline; got {t.size}"
        )
    if not np.all(np.diff(t) > 0):
        raise InvalidParameterError("sample times must increase strictly")
    if not np.all(np.isfinite(x)):
        raise InvalidParameterError("input values must be finite")
    if lowpass_hz is not None:
        x = lowpass(t, x, lowpass_hz)
    from scipy.interpolate import CubicSpline

    spline = CubicSpline(t, x, axis=0, bc_type="not-a-knot")
    return spline(t, 1), spline(t, 2)


@dataclass
class FrameRates:
    """One frame's rates: q̇ (nv,) and q̈ (nv,) in Pinocchio order, max-abs constraint residuals (SI)."""

    velocity: np.ndarray
    acceleration: np.ndarray
    velocity_residual: float
    acceleration_residual: float


class RatesSolver:
    """Velocity and acceleration of the closed loops at closed configurations, given the locked rates.

    ``locked`` are 3 coordinates, as in the displacement analysis. The per-frame solve runs in the
    compiled kernel (``cpp/rates.hpp``): Pinocchio's relative-twist Jacobian and, after
    forward kinematics at (q, q̇, q̈), FrameAnchor's ``constraint_acceleration_error``.
    """

    def __init__(self, limb: LimbModel, locked: tuple[str, ...]):
        self.limb = limb
        self.locked_idx = limb.indices(locked)
        self.free_idx = limb.other_indices(locked)
        self._locked = tuple(self.locked_idx.tolist())
        self._free = tuple(self.free_idx.tolist())

    def solve_frames(
        self, q: np.ndarray, locked_velocity: np.ndarray, locked_acceleration: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """q̇, q̈ (n, nv) and the max-abs velocity and acceleration residuals (n,) at closed q (n, nq).

        ``locked_velocity`` and ``locked_acceleration`` (n, 3) are the locked coordinates' rates (SI).
        """
        q = kernel_array(q, "q", ("N", self.limb.nq))
        n = len(q)
        v = kernel_array(locked_velocity, "locked_velocity", (n, 3), note="one row per configuration")
        a = kernel_array(locked_acceleration, "locked_acceleration", (n, 3), note="one row per configuration")
        return kernel_module().closed_loop_rates(self.limb.kernel, self._locked, self._free, q, v, a)

    def solve(self, q: np.ndarray, locked_velocity: np.ndarray, locked_acceleration: np.ndarray) -> FrameRates:
        """q̇ and q̈ at the closed configuration q with the locked coordinates' rates prescribed."""
        q = kernel_array(q, "q", (self.limb.nq,))[None]
        lv = kernel_array(locked_velocity, "locked_velocity", (3,))[None]
        v, a, vr, ar = self.solve_frames(q, lv, kernel_array(locked_acceleration, "locked_acceleration", (3,))[None])
        return FrameRates(v[0], a[0], float(vr[0]), float(ar[0]))


@dataclass(repr=False)
class Rates(FrameSeries):
    """Closed-loop velocities and accelerations along a motion, SI, Pinocchio order.

    ``rates['theta4']`` gives that coordinate's (velocity, acceleration). Frames that are not ``ok`` are NaN.

    Attributes
    ----------
    t_s
        (N,) time, s.
    velocity
        (N, nv) q̇: rad/s (m/s for hD, r1x, r1y).
    acceleration
        (N, nv) q̈: rad/s² (m/s² for hD, r1x, r1y).
    velocity_residual
        (N,) max-abs J q̇ of both loops (m/s, rad/s).
    acceleration_residual
        (N,) max-abs J q̈ + J̇ q̇ of both loops (m/s², rad/s²).
    status
        (N,) ``ok``, ``short_run``, or the motion's status.
    locked
        The 3 locked coordinates whose rates come from the spline.
    lowpass_hz
        The cut-off the inputs were filtered with, Hz (None: unfiltered).
    """

    t_s: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    velocity_residual: np.ndarray
    acceleration_residual: np.ndarray
    status: np.ndarray
    locked: tuple[str, ...]
    lowpass_hz: float | None
    _index: dict = field(repr=False, default_factory=dict)

    def __getitem__(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        if name not in self._index:
            raise UnknownCoordinateError(name, COORDINATES)
        i = self._index[name]
        return self.velocity[:, i], self.acceleration[:, i]

    def __repr__(self) -> str:
        lowpass = "unfiltered" if self.lowpass_hz is None else f"low-pass {self.lowpass_hz:g} Hz"
        return f"Rates({len(self)} frames, {lowpass}; {status_counts(self.status)})"

    def to_dataframe(self):
        """The frames as a pandas DataFrame: velocities.csv's columns then accelerations.csv's (deg, mm per s, s²).

        ``t_s`` and ``status`` appear once (the two files share them).
        """
        from limbmodel.io.dataframes import columns_to_dataframe
        from limbmodel.io.writers import rates_columns

        velocity, acceleration = rates_columns(self, 1), rates_columns(self, 2)
        return columns_to_dataframe(velocity + [c for c in acceleration if c[0] not in ("t_s", "status")])


def solve_rates(limb: LimbModel, motion: Motion, lowpass_hz: float | None = None) -> Rates:
    """Velocities and accelerations of every coordinate along a solved motion (see the module docstring).

    Parameters
    ----------
    limb
        The model the motion was solved on.
    motion
        The solved motion; its three locked inputs are fitted with a not-a-knot cubic spline.
    lowpass_hz
        Optional cut-off (Hz) of a 4th-order zero-lag Butterworth applied to the locked inputs before they are
        differentiated (−3 dB at ``lowpass_hz``); it needs uniform sampling and 0 < lowpass_hz < the Nyquist
        frequency.

    Returns
    -------
    Rates
        q̇ (rad/s, m/s) and q̈ (rad/s², m/s²) per frame, the constraints' residuals and each frame's status
        (``short_run`` where too few consecutive frames were solved).
    """
    n = len(motion)
    if motion.q.shape != (n, limb.nq):
        raise InvalidParameterError(f"motion.q must be ({n}, {limb.nq}) for this limb, got {motion.q.shape}")
    if abs(motion.r1z_m - limb.r1z_m) > 1e-12:
        raise InvalidParameterError(
            f"the motion was solved with r1z = {motion.r1z_m} m but the limb has r1z = {limb.r1z_m} m"
        )
    if n < MIN_SPLINE_FRAMES:
        raise InvalidParameterError(
            f"a trial of {n} samples is too short for rates: the spline needs at least {MIN_SPLINE_FRAMES}"
        )
    t = np.asarray(motion.t_s, dtype=float)
    if not np.all(np.diff(t) > 0):
        raise InvalidParameterError("the motion's sample times must increase strictly")
    shortest = MIN_SPLINE_FRAMES
    if lowpass_hz is not None:
        fs = sampling_frequency(t)
        lowpass_hz = validate_cutoff(lowpass_hz, fs)
        shortest = lowpass_padding(lowpass_hz, fs) + 1
        if n < shortest:
            raise InvalidParameterError(
                f"a trial of {n} samples is too short for the low-pass filter at {lowpass_hz:g} Hz: "
                f"it needs at least {shortest} samples at {fs:g} Hz (it pads {shortest - 1} on each end)"
            )
    solver = RatesSolver(limb, motion.locked)
    velocity, acceleration = np.full((n, limb.nq), np.nan), np.full((n, limb.nq), np.nan)
    vel_res, acc_res = np.full(n, np.nan), np.full(n, np.nan)
    status = np.asarray(motion.status, dtype=object).copy()
    for start, stop in contiguous_runs(motion.ok):
        if stop - start < shortest:
            status[start:stop] = Status.SHORT_RUN
            continue
        run = slice(start, stop)
        xd, xdd = input_rates(t[run], motion.q[run][:, solver.locked_idx], lowpass_hz)
        v, a, vr, ar = solver.solve_frames(motion.q[run], xd, xdd)
        finite = ~flag_non_finite(status[start:stop], v, a, vr, ar)  # a run's frames are all ok so far
        keep = np.flatnonzero(finite) + start
        velocity[keep], acceleration[keep], vel_res[keep], acc_res[keep] = v[finite], a[finite], vr[finite], ar[finite]
    return Rates(
        t_s=t.copy(),
        velocity=velocity,
        acceleration=acceleration,
        velocity_residual=vel_res,
        acceleration_residual=acc_res,
        status=np.array([str(s) for s in status]),
        locked=tuple(motion.locked),
        lowpass_hz=lowpass_hz,
        _index={name: limb.index(name) for name in COORDINATES},
    )
