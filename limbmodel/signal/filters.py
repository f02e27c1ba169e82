"""Zero-lag Butterworth low-pass filtering and Winter's residual analysis of its cut-off.

**The filter.** A 2nd-order digital Butterworth (``scipy.signal.butter``, second-order sections) run
forwards and backwards (``scipy.signal.sosfiltfilt``): a **4th-order zero-lag** filter whose magnitude is
the square of the single pass, ``G(f) = 1 / (1 + (tan(π f/fs) / tan(π f_d/fs))^4)``, with no phase shift.
The design frequency ``f_d`` of each pass is corrected (Winter's correction for a two-pass filter, done
exactly in the digital domain) so that **the stated cut-off is the -3 dB frequency of the combined
filter**: G(cut-off) = 1/√2. (Without the correction, the two passes would be -6 dB at f_d and -3 dB
at about 0.80 f_d.) Valid cut-offs are 0 < cut-off < fs/2 (Nyquist).

At the ends of a signal it is padded by odd reflection about the end sample (``padtype='odd'``: the
padding keeps the end value and slope, and flips the curvature) and the filter starts from its steady
state for the first padded value. The padding lasts until the filter's start-up transient has decayed
10⁶-fold (from its poles; 42 samples at 6 Hz and 100 Hz, see :func:`lowpass_padding`), capped at the
signal's length minus one. The filter needs uniform sampling and refuses otherwise.

**Residual analysis** (Winter, *Biomechanics and Motor Control of Human Movement*, §3.4.4.3). The RMS
residual R(f) between a signal and its filtered version falls as the cut-off f rises. Where only noise
is left to remove, it falls along a straight line; that line's value at f = 0 estimates the RMS of the
noise, and the chosen cut-off is the lowest f whose residual is at most that value: below it the filter
starts to remove signal as well as noise. The line is fitted over the upper half of the candidate
cut-offs (from fs/4 to 0.45 fs), where a human movement has no content at the sampling rates of a
robot (≥ 50 Hz).
"""

from __future__ import annotations

import numpy as np

from limbmodel.errors import InvalidParameterError

BUTTERWORTH_PASS_ORDER = 2
"""Order of each pass of the low-pass filter; forwards and backwards make 4th order, zero lag."""

TRANSIENT_DECAY = 1e-6
"""The low-pass padding lasts until the filter's start-up transient has decayed to this fraction."""

UNIFORM_SAMPLING_RTOL = 1e-4
"""Largest deviation of a time step from the median step, relative to it, that counts as uniform."""

NYQUIST_RTOL = 1e-9
"""A cut-off within this fraction of Nyquist counts as Nyquist (the sampling frequency comes from rounded times)."""

RESIDUAL_CANDIDATES = 90
"""Number of candidate cut-offs of the residual analysis, evenly spaced from 0.5 % to 45 % of fs."""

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


def validate_cutoff(lowpass_hz: float, fs_hz: float, what: str = "lowpass_hz", flag: str | None = None) -> float:
    """``lowpass_hz`` as a float if 0 < lowpass_hz < fs/2 (Nyquist), else InvalidParameterError naming ``what``
    (and the command line's ``flag``, if given)."""
    nyquist = 0.5 * fs_hz
    try:
        cutoff = float(lowpass_hz)
    except (TypeError, ValueError):
        cutoff = float("nan")
    if not (0.0 < cutoff < nyquist * (1.0 - NYQUIST_RTOL)):
        raise InvalidParameterError(
            f"the low-pass cut-off must be a number of Hz > 0 and below the Nyquist frequency: "
            f"0 < {what} < {nyquist:g} Hz for this trial sampled at {fs_hz:g} Hz; got {lowpass_hz!r}"
            + ("" if flag is None else f" ({flag} on the command line)")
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


def lowpass_design(lowpass_hz: float, fs_hz: float) -> tuple[np.ndarray, int]:
    """Second-order sections of one pass and the padding (samples) for a valid cut-off."""
    from scipy.signal import butter  # scipy.signal loads on first use: it is slow to import

    sos = butter(BUTTERWORTH_PASS_ORDER, lowpass_design_hz(lowpass_hz, fs_hz), fs=fs_hz, output="sos")
    slowest_pole = max(float(np.abs(np.roots(section[3:])).max()) for section in sos)
    return sos, int(np.ceil(np.log(TRANSIENT_DECAY) / np.log(slowest_pole)))


def lowpass_padding(lowpass_hz: float, fs_hz: float) -> int:
    """Samples each end is padded with: the filter's transient decays 10⁶-fold over them (42 at 6 Hz, 100 Hz)."""
    return lowpass_design(validate_cutoff(lowpass_hz, fs_hz), fs_hz)[1]


def filter_sos(sos: np.ndarray, padding: int, x: np.ndarray) -> np.ndarray:
    """``x`` (N, ...) filtered forwards and backwards along axis 0 with odd padding of ``padding`` samples
    (at most N - 1); a single sample is returned as it is."""
    x = np.asarray(x, dtype=float)
    if x.shape[0] < 2:
        return x.copy()
    from scipy.signal import sosfiltfilt

    return sosfiltfilt(sos, x, axis=0, padtype="odd", padlen=min(padding, x.shape[0] - 1))


def lowpass(t_s: np.ndarray, x: np.ndarray, lowpass_hz: float) -> np.ndarray:
    """4th-order zero-lag Butterworth low-pass of ``x`` (N, ...) along time, -3 dB at ``lowpass_hz``.

    See the module docstring for the filter, its cut-off convention and what it does at the ends.
    Needs uniform sampling and more samples than :func:`lowpass_padding`.
    """
    x = np.asarray(x, dtype=float)
    fs = sampling_frequency(t_s)
    sos, padding = lowpass_design(validate_cutoff(lowpass_hz, fs), fs)
    if x.shape[0] <= padding:
        raise InvalidParameterError(
            f"the low-pass filter at {lowpass_hz:g} Hz needs at least {padding + 1} consecutive samples at "
            f"{fs:g} Hz (it pads {padding} on each end); got {x.shape[0]}"
        )
    return filter_sos(sos, padding, x)


def residual_curve(x: np.ndarray, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(candidate cut-offs f (F,), Hz; RMS residuals R(f) (F, ...) between ``x`` (N, ...) and ``x`` filtered at
    f, per column), for :data:`RESIDUAL_CANDIDATES` values of f from 0.005 fs to 0.45 fs."""
    x = np.asarray(x, dtype=float)
    cutoffs = np.round(np.linspace(0.005 * fs_hz, 0.45 * fs_hz, RESIDUAL_CANDIDATES), 9)
    residuals = np.empty((cutoffs.size, *x.shape[1:]))
    for i, f in enumerate(cutoffs):
        sos, padding = lowpass_design(float(f), fs_hz)
        residuals[i] = np.sqrt(np.mean((x - filter_sos(sos, padding, x)) ** 2, axis=0))
    return cutoffs, residuals


def residual_cutoff(x: np.ndarray, fs_hz: float) -> np.ndarray:
    """Winter's residual-analysis cut-off (Hz) of each column of ``x`` (N, ...), uniformly sampled at ``fs_hz``.

    See the module docstring. A signal without noise (its residual line meets the axis at or below
    zero) gets the highest candidate cut-off, 0.45 fs.
    """
    cutoffs, residuals = residual_curve(x, fs_hz)
    flat = residuals.reshape(cutoffs.size, -1)
    tail = cutoffs >= 0.25 * fs_hz
    slope, intercept = np.polyfit(cutoffs[tail], flat[tail], 1)
    chosen = np.full(flat.shape[1], cutoffs[-1])
    for j in range(flat.shape[1]):
        below = np.flatnonzero(flat[:, j] <= intercept[j])
        if intercept[j] > 0 and below.size:
            chosen[j] = cutoffs[below[0]]
    return chosen.reshape(residuals.shape[1:])
