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
before the spline, for the rates only: the motion's q is not re-solved (filter the
trial before :func:`~limbmodel.physics.kinematics.solve_displacement` to analyse
filtered positions). It is a 2nd-order digital Butterworth run forwards and backwards
(``scipy.signal.filtfilt``): a **4th-order zero-lag** filter whose magnitude is the
square of the single pass, ``G(f) = 1 / (1 + (tan(π f/fs) / tan(π f_d/fs))^4)``, with
no phase shift. The design frequency ``f_d`` is corrected (Winter's correction for a
two-pass filter, done exactly in the digital domain) so that **``lowpass_hz`` is the
-3 dB frequency of the combined filter**: G(lowpass_hz) = 1/√2. Valid cut-offs are
0 < lowpass_hz < fs/2. At the ends of a trial the signal is padded by odd reflection
about the end sample (``filtfilt(padtype='odd')``: the padding keeps the end value and
slope, and flips the curvature) and the filter starts from its steady state for the
first padded value. The padding is as long as the filter's start-up transient takes to
decay 10⁶-fold (from its poles; 42 samples at 6 Hz and 100 Hz, see
:func:`lowpass_padding`) rather than filtfilt's default 9 samples, which on the demo
trial leaves start-up transients of ~1 rad/s² in the end accelerations; what remains at
the ends (~1e-2 rad/s² there) comes from the flipped curvature. A run must be longer
than the padding. The filter needs uniform sampling and refuses otherwise.

**Closed-loop rates.** With the relative-twist Jacobian J (12, nv) of both loops
(:meth:`~limbmodel.physics.closure.ClosureEvaluator.twist_jacobian_at`), the velocity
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
from limbmodel.model.kernel import kernel_module
from limbmodel.model.limb import LimbModel
from limbmodel.names import COORDINATES
from limbmodel.physics.kinematics import Motion
from limbmodel.physics.results import FrameSeries, flag_non_finite
from limbmodel.status import Status, status_counts

MIN_SPLINE_FRAMES = 4
"""Fewest consecutive samples the not-a-knot spline is fitted to (with 4 it is one cubic)."""

BUTTERWORTH_PASS_ORDER = 2
"""Order of each pass of the low-pass filter; forwards and backwards make 4th order, zero lag."""

TRANSIENT_DECAY = 1e-6
"""The low-pass padding lasts until the filter's start-up transient has decayed to this fraction."""

UNIFORM_SAMPLING_RTOL = 1e-4
"""Largest deviation of a time step from the median step, relative to it, that counts as uniform."""

_WINTER_CORRECTION = (2.0**0.5 - 1.0) ** (1.0 / (2 * BUTTERWORTH_PASS_ORDER))
"""Two passes of a Butterworth of order n are -3 dB where tan(π f/fs) = this × tan(π f_d/fs)."""


def sampling_frequency(t_s: np.ndarray) -> float:
    """Sampling frequency (Hz) of uniformly sampled times; InvalidParameterError if they are not uniform."""
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise InvalidParameterError(f"a sampling frequency needs at least 2 sample times, got {t.size}")
    dt = np.diff(t)
    step = float(np.median(dt))
    if not step > 0:
        raise InvalidParameterError("sample times must increase")
    worst = int(np.argmax(np.abs(dt - step)))
    if abs(dt[worst] - step) > UNIFORM_SAMPLING_RTOL * step:
        raise InvalidParameterError(
            f"the low-pass filter needs uniform sampling, but the step from t = {t[worst]:.9g} s to "
            f"{t[worst + 1]:.9g} s is {dt[worst]:.9g} s against a median step of {step:.9g} s; "
            "resample the trial uniformly or leave the filter off (the spline alone handles uneven sampling)"
        )
    return 1.0 / step


def validate_cutoff(lowpass_hz: float, fs_hz: float) -> float:
    """``lowpass_hz`` as a float if 0 < lowpass_hz < fs/2 (Nyquist), else InvalidParameterError.

    fs is known to :data:`UNIFORM_SAMPLING_RTOL`, so a cut-off that close to Nyquist is refused too.
    """
    nyquist = 0.5 * fs_hz
    try:
        cutoff = float(lowpass_hz)
    except (TypeError, ValueError):
        cutoff = float("nan")
    if not (0.0 < cutoff < nyquist * (1.0 - UNIFORM_SAMPLING_RTOL)):
        raise InvalidParameterError(
            f"lowpass_hz must be a number of Hz > 0 and below the Nyquist frequency: 0 < lowpass_hz < "
            f"{nyquist:g} Hz for this trial sampled at {fs_hz:g} Hz; got {lowpass_hz!r}"
        )
    return cutoff


def lowpass_design_hz(lowpass_hz: float, fs_hz: float) -> float:
    """Design frequency (Hz) of each Butterworth pass so that both passes are -3 dB at ``lowpass_hz``."""
    warped = np.tan(np.pi * lowpass_hz / fs_hz) / _WINTER_CORRECTION
    return float(fs_hz / np.pi * np.arctan(warped))


def lowpass_gain(f_hz: np.ndarray, lowpass_hz: float, fs_hz: float) -> np.ndarray:
    """Amplitude gain of :func:`lowpass` at frequencies ``f_hz`` (1 at 0 Hz, 1/√2 at the cut-off)."""
    design = lowpass_design_hz(lowpass_hz, fs_hz)
    ratio = np.tan(np.pi * np.asarray(f_hz, float) / fs_hz) / np.tan(np.pi * design / fs_hz)
    return 1.0 / (1.0 + ratio ** (2 * BUTTERWORTH_PASS_ORDER))


def _lowpass_design(lowpass_hz: float, fs_hz: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Butterworth coefficients (b, a) of one pass and the padding (samples) for a cut-off."""
    from scipy.signal import butter  # scipy.signal and scipy.interpolate load on first use: they are slow

    b, a = butter(BUTTERWORTH_PASS_ORDER, lowpass_design_hz(lowpass_hz, fs_hz), fs=fs_hz)
    slowest_pole = float(np.abs(np.roots(a)).max())
    return b, a, int(np.ceil(np.log(TRANSIENT_DECAY) / np.log(slowest_pole)))


def lowpass_padding(lowpass_hz: float, fs_hz: float) -> int:
    """Samples each end is padded with: the filter's transient decays 10⁶-fold over them (42 at 6 Hz, 100 Hz)."""
    return _lowpass_design(validate_cutoff(lowpass_hz, fs_hz), fs_hz)[2]


def lowpass(t_s: np.ndarray, x: np.ndarray, lowpass_hz: float) -> np.ndarray:
    """4th-order zero-lag Butterworth low-pass of ``x`` (N, ...) along time, -3 dB at ``lowpass_hz``.

    See the module docstring for the filter, its cut-off convention and what it does at the ends.
    Needs uniform sampling and more samples than :func:`lowpass_padding`.
    """
    x = np.asarray(x, dtype=float)
    fs = sampling_frequency(t_s)
    b, a, padding = _lowpass_design(validate_cutoff(lowpass_hz, fs), fs)
    if x.shape[0] <= padding:
        raise InvalidParameterError(
            f"the low-pass filter at {lowpass_hz:g} Hz needs at least {padding + 1} consecutive samples at "
            f"{fs:g} Hz (it pads {padding} on each end); got {x.shape[0]}"
        )
    from scipy.signal import filtfilt

    return filtfilt(b, a, x, axis=0, padtype="odd", padlen=padding)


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
        c = np.ascontiguousarray
        return kernel_module().closed_loop_rates(
            self.limb.kernel, self._locked, self._free, c(q, dtype=float), c(locked_velocity, dtype=float),
            c(locked_acceleration, dtype=float),
        )  # fmt: skip

    def solve(self, q: np.ndarray, locked_velocity: np.ndarray, locked_acceleration: np.ndarray) -> FrameRates:
        """q̇ and q̈ at the closed configuration q with the locked coordinates' rates prescribed."""
        one = np.atleast_2d
        v, a, vr, ar = self.solve_frames(one(q), one(locked_velocity), one(locked_acceleration))
        return FrameRates(v[0], a[0], float(vr[0]), float(ar[0]))


@dataclass(repr=False)
class Rates(FrameSeries):
    """Closed-loop velocities and accelerations along a motion, SI, Pinocchio order.

    ``velocity`` and ``acceleration`` are (N, nv): rad/s and rad/s² (m/s, m/s² for hD,
    r1x, r1y). ``rates['theta4']`` gives that coordinate's (velocity, acceleration).
    ``velocity_residual`` is the max-abs J q̇ and ``acceleration_residual`` the max-abs
    J q̈ + J̇ q̇ of both loops per frame (m/s, rad/s; m/s², rad/s²). ``status`` is 'ok',
    'short_run', or the motion's status; frames that are not 'ok' are NaN.
    ``lowpass_hz`` is the cut-off the inputs were filtered with (None: unfiltered).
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


def ok_runs(ok: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of consecutive True values, stop exclusive."""
    padded = np.concatenate([[False], np.asarray(ok, bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def solve_rates(limb: LimbModel, motion: Motion, lowpass_hz: float | None = None) -> Rates:
    """Velocities and accelerations of every coordinate along a solved motion (see the module docstring).

    ``lowpass_hz`` (Hz, optional) low-passes the locked inputs before they are
    differentiated: 4th-order zero-lag Butterworth, -3 dB at ``lowpass_hz``; it needs
    uniform sampling and 0 < lowpass_hz < the Nyquist frequency.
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
    for start, stop in ok_runs(motion.ok):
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
