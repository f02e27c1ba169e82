"""Signal conditioning of a trial, the stage before the displacement: r1z, missing values, spikes, gaps, filter.

:func:`condition` takes a :class:`~limbmodel.io.trial.Trial` and returns the conditioned trial and a
:class:`ConditioningRecord` of what it did (docs/conditioning.md):

1. **r1z** is a constant of the set-up measured with jitter: a spread (max − min) up to the tolerance is
   accepted and the median is used on every row; beyond it the trial is refused.
2. **Missing values** (NaN: an empty cell in the file) are flagged sample by sample.
3. **Spikes**: the Hampel test of :mod:`limbmodel.signal.spikes`, on by default, on the 3 inputs
   (r1x, r1y, θ11, or whichever 3 coordinates the trial carries: ``Trial.input_names``) and the 6 loads
   (F_d, T_d).
4. **Gaps** (``fill_gaps`` N > 0): runs of up to N flagged samples inside a channel are bridged by a
   not-a-knot cubic spline through the channel's other samples; those samples become 'interpolated'.
5. **Low-pass** (optional): the zero-lag Butterworth of :mod:`limbmodel.signal.filters` on the inputs and
   the loads alike, at one cut-off (``lowpass_loads_hz`` may set another for the loads), or ``'auto'``:
   Winter's residual analysis per input channel, and the highest of the three for every channel.
   Flagged samples are bridged by the cubic spline for the filter only (a gap of more than
   :data:`BRIDGE_SAMPLES` splits the channel into runs filtered on their own) and stay flagged.

A frame whose input channel (r1x, r1y, θ11) is flagged gets that status in every result; one whose load
channel is flagged keeps its displacement and gets the status in both force results. 'missing_input'
wins over 'input_spike'; 'interpolated' is given only when nothing in the group is still flagged.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from limbmodel.errors import InvalidParameterError, ShapeError
from limbmodel.io.trial import DEFAULT_R1Z_TOLERANCE_M, Trial, check_r1z
from limbmodel.masks import contiguous_runs
from limbmodel.names import INPUTS
from limbmodel.signal.filters import (
    filter_sos,
    lowpass_design,
    residual_cutoff,
    sampling_frequency,
    validate_cutoff,
)
from limbmodel.signal.spikes import DEFAULT_SPIKE_THRESHOLD, hampel
from limbmodel.status import Status

INPUT_CHANNELS: tuple[str, ...] = INPUTS
"""The displacement's input channels of a robot trial (m, m, rad); a trial with other inputs has its own
(``Trial.input_names``, named so in the record)."""

LOAD_CHANNELS: tuple[str, ...] = ("Fdx", "Fdy", "Fdz", "Tdx", "Tdy", "Tdz")
"""The robot load's channels (N in frame 0, N·m in frame 7)."""

CHANNELS = INPUT_CHANNELS + LOAD_CHANNELS
"""The channels of a robot trial, in the order of :func:`condition`'s columns."""

BRIDGE_SAMPLES = 10
"""Longest run of flagged samples the filter bridges with the cubic spline; a longer one splits the channel."""


@dataclass(frozen=True)
class ConditioningOptions:
    """What :func:`condition` does.

    ``lowpass_hz``: the cut-off (Hz, -3 dB of the zero-lag filter), ``'auto'`` (residual analysis) or None
    (no filter); ``lowpass_loads_hz``: another cut-off for the loads (Hz, ``'auto'``), None: the same as the
    inputs'. ``spikes`` turns the Hampel test on, ``spike_threshold`` is its k. ``fill_gaps``: the longest
    run of flagged samples bridged (0: none). ``r1z_tolerance_m``: the largest spread of r1z accepted, m.
    """

    lowpass_hz: float | str | None = None
    lowpass_loads_hz: float | str | None = None
    spikes: bool = True
    spike_threshold: float = DEFAULT_SPIKE_THRESHOLD
    fill_gaps: int = 0
    r1z_tolerance_m: float = DEFAULT_R1Z_TOLERANCE_M

    def __post_init__(self):
        for name in ("lowpass_hz", "lowpass_loads_hz"):
            object.__setattr__(self, name, _cutoff_option(getattr(self, name), name))
        try:
            k = float(self.spike_threshold)
        except (TypeError, ValueError):
            k = math.nan
        if not (math.isfinite(k) and k > 0):
            raise InvalidParameterError(
                f"spike_threshold (--spike-threshold) must be a number > 0, got {self.spike_threshold!r}"
            )
        object.__setattr__(self, "spike_threshold", k)
        gaps = self.fill_gaps
        if isinstance(gaps, bool) or not isinstance(gaps, (int, np.integer)) or gaps < 0:
            raise InvalidParameterError(f"fill_gaps (--fill-gaps) must be a whole number >= 0, got {gaps!r}")
        tol = self.r1z_tolerance_m
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (math.isfinite(tol) and tol >= 0):
            raise InvalidParameterError(
                f"r1z_tolerance_m (--r1z-tolerance-mm) must be a length >= 0, got {self.r1z_tolerance_m!r}"
            )


def _cutoff_option(value: Any, name: str) -> float | str | None:
    """A cut-off option as a float > 0, 'auto' or None ('none' and None are no filter)."""
    flag = "--" + name.replace("_", "-")
    if value is None or (isinstance(value, str) and value.strip().lower() == "none"):
        return None
    if isinstance(value, str) and value.strip().lower() == "auto":
        return "auto"
    try:
        cutoff = float(value)
    except (TypeError, ValueError):
        cutoff = math.nan
    if isinstance(value, bool) or not (math.isfinite(cutoff) and cutoff > 0):
        raise InvalidParameterError(
            f"the low-pass cut-off {name} ({flag}) must be a number of Hz > 0, 'auto' or 'none'; got {value!r}"
        )
    return cutoff


@dataclass(repr=False)
class ConditioningRecord:
    """What :func:`condition` did to a trial.

    ``cutoff_hz`` maps each channel to its cut-off (Hz; None: unfiltered); ``residual_analysis_hz`` the
    per-channel result of the residual analysis (empty unless a cut-off was 'auto'). ``spikes``,
    ``missing`` and ``interpolated`` map each channel to the frame indices flagged so. ``input_status``
    and ``load_status`` (N,) are each frame's conditioning status for the displacement's inputs and for
    the loads ('' where nothing was flagged). ``r1z_m`` is the r1z used (median), ``r1z_spread_m`` its
    spread (max − min).
    """

    frames: int
    fs_hz: float | None
    cutoff_hz: dict[str, float | None]
    residual_analysis_hz: dict[str, float]
    spikes_tested: bool
    spike_threshold: float
    spikes: dict[str, np.ndarray]
    missing: dict[str, np.ndarray]
    interpolated: dict[str, np.ndarray]
    input_status: np.ndarray
    load_status: np.ndarray
    r1z_m: float
    r1z_spread_m: float
    fill_gaps: int = 0
    options: ConditioningOptions = field(default_factory=ConditioningOptions)
    input_channels: tuple[str, ...] = INPUT_CHANNELS
    """The trial's 3 input coordinates, the names of its input channels (the loads' are :data:`LOAD_CHANNELS`)."""

    def __repr__(self) -> str:
        return f"ConditioningRecord({self.summary()})"

    @property
    def input_valid(self) -> np.ndarray:
        """(N,) frames whose inputs hold numbers (not flagged, or interpolated)."""
        return np.isin(self.input_status, ("", Status.INTERPOLATED.value))

    def counts(self) -> dict[str, int]:
        """Samples flagged over all channels: {'spikes': n, 'missing': n, 'interpolated': n}."""
        return {k: int(sum(v.size for v in getattr(self, k).values())) for k in ("spikes", "missing", "interpolated")}

    def summary(self) -> str:
        """One line: the cut-offs, the flags, the r1z spread."""
        cut = sorted({c for c in self.cutoff_hz.values() if c is not None})
        filt = "unfiltered" if not cut else "low-pass " + "/".join(f"{c:.3g}" for c in cut) + " Hz"
        n = self.counts()
        test = f"{n['spikes']} spike samples" if self.spikes_tested else "spike test off"
        return (
            f"{filt}; {test}, {n['missing']} missing, {n['interpolated']} interpolated; "
            f"r1z spread {self.r1z_spread_m * 1e3:.3g} mm"
        )

    def to_json(self) -> dict[str, Any]:
        """The record as plain JSON (run.json's ``conditioning``): cut-offs in Hz, frame indices from 0."""

        def frames(d: dict[str, np.ndarray]) -> dict[str, list[int]]:
            return {c: v.tolist() for c, v in d.items() if v.size}

        o = self.options
        return {
            "inputs": list(self.input_channels),
            "lowpass_hz": o.lowpass_hz,
            "lowpass_loads_hz": o.lowpass_loads_hz,
            "cutoff_hz": dict(self.cutoff_hz),
            "cutoffs_differ": len(set(self.cutoff_hz.values())) > 1,
            "residual_analysis_hz": dict(self.residual_analysis_hz),
            "sampling_hz": self.fs_hz,
            "spike_test": {"on": self.spikes_tested, "threshold": self.spike_threshold},
            "counts": self.counts(),
            "spike_frames": frames(self.spikes),
            "missing_frames": frames(self.missing),
            "interpolated_frames": frames(self.interpolated),
            "fill_gaps": self.fill_gaps,
            "r1z_m": self.r1z_m,
            "r1z_spread_m": self.r1z_spread_m,
            "r1z_tolerance_m": o.r1z_tolerance_m,
        }


def _check_shapes(trial: Trial) -> None:
    """Every array of ``trial`` holds one row per time: t_s (N,), r1_m (N, 3), theta11_rad (N,), Fd_N (N, 3),
    Td7_Nm (N, 3), of real numbers; anything else is a :class:`~limbmodel.errors.ShapeError` naming the array."""
    t = np.asarray(trial.t_s)
    n = len(t) if t.ndim == 1 else None
    for name, shape in (("t_s", ()), ("r1_m", (3,)), ("theta11_rad", ()), ("Fd_N", (3,)), ("Td7_Nm", (3,))):
        a = np.asarray(getattr(trial, name))
        wanted = "(" + ", ".join(["N", *map(str, shape)]) + ("," if not shape else "") + ")"
        if a.dtype.kind not in "iuf":
            raise ShapeError(f"trial.{name} must be an array of real numbers of shape {wanted}, got dtype {a.dtype}")
        if n is None or a.shape != (n, *shape):
            got = f"{a.shape}" if n is None else f"{a.shape} for N = {n} times"
            raise ShapeError(f"trial.{name} must be an array of shape {wanted}, one row per time, got {got}")
    if trial.input_values is None and tuple(trial.input_names) != INPUTS:
        raise ShapeError(f"trial.input_names {', '.join(trial.input_names)} need their values: trial.input_values "
                         "must be an array of shape (N, 3), one row per time")  # fmt: skip
    if trial.input_values is not None:
        a = np.asarray(trial.input_values)
        if a.dtype.kind not in "iuf" or n is None or a.shape != (n, 3):
            raise ShapeError(f"trial.input_values must be an array of real numbers of shape (N, 3), one row per time "
                             f"(N = {n}), got {a.shape} of dtype {a.dtype}")  # fmt: skip


def _channels(trial: Trial) -> np.ndarray:
    """(N, 9) the trial's channels, SI: its 3 inputs (``trial.input_names``), then the loads (:data:`LOAD_CHANNELS`)."""
    return np.column_stack([trial.inputs, trial.Fd_N, trial.Td7_Nm])


def _bridge(t: np.ndarray, x: np.ndarray, good: np.ndarray, runs: list[tuple[int, int]]) -> np.ndarray:
    """``x`` with the samples of ``runs`` (inside the good samples) replaced by the cubic spline through ``good``."""
    out = x.copy()
    if not runs or good.sum() < 2:
        return out
    from scipy.interpolate import CubicSpline  # loaded on first use

    bc = "not-a-knot" if good.sum() >= 4 else "natural"
    spline = CubicSpline(t[good], x[good], bc_type=bc)
    for start, stop in runs:
        out[start:stop] = spline(t[start:stop])
    return out


def _interior(runs: list[tuple[int, int]], n: int, longest: int) -> list[tuple[int, int]]:
    """The runs of at most ``longest`` samples that have a sample on both sides."""
    return [(a, b) for a, b in runs if a > 0 and b < n and b - a <= longest]


def condition(trial: Trial, options: ConditioningOptions | None = None) -> tuple[Trial, ConditioningRecord]:
    """The conditioned trial and the record of what was done (module docstring).

    The conditioned trial holds NaN at the flagged samples that were not bridged, and r1z's median on
    every row. Raises :class:`~limbmodel.errors.InvalidParameterError` for an r1z spread beyond the
    tolerance, an input or load channel without a single value, or a cut-off at or above Nyquist.
    """
    o = options or ConditioningOptions()
    _check_shapes(trial)
    n = len(trial)
    t = np.asarray(trial.t_s, dtype=float)
    r1z_m, spread = check_r1z(trial, o.r1z_tolerance_m)
    x = _channels(trial)
    channels = (*trial.input_names, *LOAD_CHANNELS)
    missing = ~np.isfinite(x)
    for j in np.flatnonzero(missing.all(axis=0)):
        raise InvalidParameterError(f"the trial has no value of {channels[j]}: every sample is missing")
    spikes = np.zeros_like(missing)
    if o.spikes and n:
        filled = x.copy()
        for j in np.flatnonzero(missing.any(axis=0)):  # the test needs finite windows: bridge linearly
            ok = ~missing[:, j]
            filled[~ok, j] = np.interp(t[~ok], t[ok], x[ok, j])
        spikes = hampel(filled, o.spike_threshold) & ~missing
    flagged = missing | spikes
    interpolated = np.zeros_like(flagged)
    out = x.copy()
    out[flagged] = np.nan
    if o.fill_gaps:
        for j in np.flatnonzero(flagged.any(axis=0)):
            runs = _interior(contiguous_runs(flagged[:, j]), n, o.fill_gaps)
            out[:, j] = _bridge(t, out[:, j], ~flagged[:, j], runs)
            for a, b in runs:
                interpolated[a:b, j] = True
    flagged &= ~interpolated
    cutoff: dict[str, float | None] = dict.fromkeys(channels)
    residual: dict[str, float] = {}
    fs = None
    if o.lowpass_hz is not None or o.lowpass_loads_hz is not None:
        fs = sampling_frequency(t)
        inputs_hz = _resolve_cutoff(o.lowpass_hz, out, flagged, t, fs, channels, range(3), residual, "lowpass_hz")
        loads = o.lowpass_loads_hz if o.lowpass_loads_hz is not None else inputs_hz
        loads_hz = _resolve_cutoff(loads, out, flagged, t, fs, channels, range(3, 9), residual, "lowpass_loads_hz")
        cutoff = {name: inputs_hz if j < 3 else loads_hz for j, name in enumerate(channels)}
        for hz in {inputs_hz, loads_hz} - {None}:
            sos, padding = lowpass_design(hz, fs)
            columns = [j for j, name in enumerate(channels) if cutoff[name] == hz]
            whole = [j for j in columns if not flagged[:, j].any()]  # filtered together, in one call
            if whole:
                out[:, whole] = filter_sos(sos, padding, out[:, whole])
            for j in set(columns) - set(whole):
                out[:, j] = _filtered(t, out[:, j], flagged[:, j], sos, padding)
    record = ConditioningRecord(
        frames=n, fs_hz=fs, cutoff_hz=cutoff, residual_analysis_hz=residual, spikes_tested=bool(o.spikes),
        spike_threshold=o.spike_threshold,
        spikes={c: np.flatnonzero(spikes[:, j]) for j, c in enumerate(channels)},
        missing={c: np.flatnonzero(missing[:, j]) for j, c in enumerate(channels)},
        interpolated={c: np.flatnonzero(interpolated[:, j]) for j, c in enumerate(channels)},
        input_status=_group_status(missing[:, :3], spikes[:, :3], interpolated[:, :3]),
        load_status=_group_status(missing[:, 3:], spikes[:, 3:], interpolated[:, 3:]),
        r1z_m=r1z_m, r1z_spread_m=spread, fill_gaps=int(o.fill_gaps), options=o,
        input_channels=tuple(trial.input_names),
    )  # fmt: skip
    if trial.input_values is None:  # the robot's inputs
        r1 = np.column_stack([out[:, 0], out[:, 1], np.full(n, r1z_m)])
        conditioned = dataclasses.replace(trial, r1_m=r1, theta11_rad=out[:, 2], Fd_N=out[:, 3:6],
                                          Td7_Nm=out[:, 6:9])  # fmt: skip
        return conditioned, record
    column = {c: out[:, k] for k, c in enumerate(trial.input_names)}
    nan = np.full(n, np.nan)
    r1 = np.column_stack([column.get("r1x", nan), column.get("r1y", nan), np.full(n, r1z_m)])
    conditioned = dataclasses.replace(trial, r1_m=r1, theta11_rad=column.get("theta11", nan).copy(), Fd_N=out[:, 3:6],
                                      Td7_Nm=out[:, 6:9], input_values=out[:, :3].copy())  # fmt: skip
    return conditioned, record


def _resolve_cutoff(
    option: float | str | None, x: np.ndarray, flagged: np.ndarray, t: np.ndarray, fs: float,
    channels: tuple[str, ...], columns: range, residual: dict[str, float], name: str,
) -> float | None:  # fmt: skip
    """A cut-off option as Hz (checked against Nyquist) or None; 'auto' runs the residual analysis on the
    ``columns`` of ``x`` (named ``channels[j]``; writing each result into ``residual``) and takes the highest."""
    if option is None:
        return None
    if option != "auto":
        return validate_cutoff(float(option), fs, name, "--" + name.replace("_", "-"))
    varying = []
    for j in columns:
        good = ~flagged[:, j]
        if np.ptp(x[good, j]) > 0:  # a constant channel carries nothing to choose a cut-off by
            varying.append(j)
    if not varying:
        return None
    n = len(t)
    bridged = np.column_stack(
        [_bridge(t, x[:, j], ~flagged[:, j], _interior(contiguous_runs(flagged[:, j]), n, n)) for j in varying]
    )
    start, stop = max(contiguous_runs(np.isfinite(bridged).all(axis=1)), key=lambda r: r[1] - r[0])
    found = residual_cutoff(bridged[start:stop], fs)
    residual.update({channels[j]: float(f) for j, f in zip(varying, found, strict=True)})
    return float(found.max())


def _filtered(t: np.ndarray, x: np.ndarray, flagged: np.ndarray, sos: np.ndarray, padding: int) -> np.ndarray:
    """One channel low-passed (second-order sections ``sos``, ``padding`` samples); flagged samples (NaN) are
    bridged for the filter and stay NaN (module docstring)."""
    gaps = contiguous_runs(flagged)
    bridged = _bridge(t, x, ~flagged, _interior(gaps, len(x), BRIDGE_SAMPLES))
    out = np.full_like(x, np.nan)
    for start, stop in contiguous_runs(np.isfinite(bridged)):
        out[start:stop] = filter_sos(sos, padding, bridged[start:stop])
    out[flagged] = np.nan
    return out


def _group_status(missing: np.ndarray, spikes: np.ndarray, interpolated: np.ndarray) -> np.ndarray:
    """(N,) per frame: 'missing_input', 'input_spike', 'interpolated' or '' over a group of channels."""
    status = np.full(missing.shape[0], "", dtype=object)
    status[interpolated.any(axis=1)] = Status.INTERPOLATED.value
    status[(spikes & ~interpolated).any(axis=1)] = Status.INPUT_SPIKE.value
    status[(missing & ~interpolated).any(axis=1)] = Status.MISSING_INPUT.value
    return status
