"""Spike detection: a Hampel test on each input and load channel, along the neighbourhood's trend.

The neighbourhood of a sample is the ``2·HALF_WINDOW + 1`` samples centred on it (at the first and last
``HALF_WINDOW`` samples, the first or last full window). The sample is a spike when, in either of two versions
of its neighbourhood ``y``, it departs from the median of ``y`` by more than
``threshold × scale × (1 + |offset| / 2)``: ``y`` is the window as it is (Hampel's test), or the window less its
trend, ``y[j] = x[j] − s·(j − i)`` with ``s`` the slope between the medians of the window's two halves (so that
a sample on a fast movement is compared with the movement's line, not with values it has passed; the slope's
own error makes this version the weaker one where noise dominates, hence both). ``offset`` is how far the
sample is from the window's centre (0 but at the ends, where the trend is extrapolated). The scale is the
larger of

* the neighbourhood's spread, 1.4826 × the MAD of ``y`` (Hampel's scale: the standard deviation for Gaussian
  noise). A clean movement departs from its median by about 2 of it at most (a sharp turn, where the velocity
  reverses from one sample to the next; a smooth turning point, less than 1);
* the channel's white-noise level, estimated from the whole channel as 1.4826 × the MAD of its 4th differences
  over √70 (a 4th difference of white noise has variance 70 σ²; one of a smooth movement sampled at ≥ 50 Hz is
  negligible beside it): this keeps a window whose spread happens to be small from flagging noise;
* the data's resolution: the smallest step between successive distinct values that occurs at least 3 times (a
  channel written with few decimals moves by whole steps, and a constant stretch has a MAD of 0; a lone spike's
  two steps are not a resolution).

Two kinds of samples are not spikes without computing more: one whose neighbourhood is monotone (a spike
breaks the monotony, unless it is smaller than the movement's steps), and one with at least
``HALF_WINDOW + 1`` samples of its neighbourhood within ``threshold`` × the channel's floor (noise level,
resolution) of it. This makes the test O(n): the medians are computed only for the few other samples.

The default threshold, :data:`DEFAULT_SPIKE_THRESHOLD` = 6, puts a flag from Gaussian noise alone beyond
6 noise levels, a one-in-10⁸ event per sample, while any departure beyond 6 noise levels from the movement's
line (e.g. 2 mm on an r1 channel with 0.3 mm of noise) is caught. Up to ``HALF_WINDOW`` successive spikes in
one window are still caught: the medians ignore them.
"""

from __future__ import annotations

import numpy as np

from limbmodel.names import DEFAULT_SPIKE_THRESHOLD

HALF_WINDOW = 5
"""Samples on each side of the tested one in its neighbourhood (the window has 11)."""


MAD_TO_SIGMA = 1.4826
"""Standard deviation of Gaussian noise per unit of its median absolute deviation (for the noise level)."""

_DIFF4_NOISE = np.sqrt(70.0)
"""Standard deviation of the 4th difference of unit white noise."""


def noise_level(x: np.ndarray) -> float:
    """Robust white-noise standard deviation of the samples ``x`` (n,), in their unit (0 for n < 5)."""
    x = np.asarray(x, dtype=float)
    if x.size < 5:
        return 0.0
    d4 = np.diff(x, 4)
    return float(MAD_TO_SIGMA * np.median(np.abs(d4 - np.median(d4))) / _DIFF4_NOISE)


RESOLUTION_REPEATS = 3
"""A step counts as the data's resolution only if it occurs this often (a lone spike makes only two)."""


def resolution(x: np.ndarray) -> float:
    """The data's resolution: the smallest step between successive distinct values of ``x`` that occurs at
    least :data:`RESOLUTION_REPEATS` times (to 7 digits), or 0 (e.g. noisy data, whose steps all differ)."""
    steps = np.abs(np.diff(np.asarray(x, dtype=float))).astype(np.float32)
    values, counts = np.unique(steps[steps > 0], return_counts=True)
    repeated = values[counts >= RESOLUTION_REPEATS]
    return float(repeated[0]) if repeated.size else 0.0


def hampel(x: np.ndarray, threshold: float = DEFAULT_SPIKE_THRESHOLD) -> np.ndarray:
    """Spike flags (n, c) of the samples ``x`` (n, c), one column per channel, tested column by column
    (module docstring). Every value must be finite. A signal shorter than the window (11 samples) is not
    tested. NumPy alone, a few µs a frame for the 9 channels of a trial."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    n, c = x.shape
    h, width = HALF_WINDOW, 2 * HALF_WINDOW + 1
    flags = np.zeros(x.shape, dtype=bool)
    if n < width:
        return flags
    floor = np.array([max(noise_level(col), resolution(col)) for col in x.T])
    d = threshold * floor
    steps = np.diff(x, axis=0)
    rising = np.concatenate([np.zeros((1, c), int), np.cumsum(steps > 0, axis=0)])
    falling = np.concatenate([np.zeros((1, c), int), np.cumsum(steps < 0, axis=0)])
    inner = slice(h, n - h)
    monotone = ((rising[width - 1 :] - rising[: n - width + 1]) == 0) | (
        (falling[width - 1 :] - falling[: n - width + 1]) == 0
    )  # per window start, (n - 2h, c): the window centred on sample i starts at i - h
    near = np.ones((n - 2 * h, c), dtype=np.int8)  # the sample itself
    centre = x[inner]
    for k in range(1, h + 1):
        near += np.abs(centre - x[h - k : n - h - k]) <= d
        near += np.abs(centre - x[h + k : n - h + k]) <= d
    candidate = np.ones(x.shape, dtype=bool)  # the first and last h samples: always tested in full
    candidate[inner] = ~monotone & (near <= h)
    rows, cols = np.nonzero(candidate)
    start = np.clip(rows - h, 0, n - width)  # each sample's window: centred, or the first / last full one
    windows = np.lib.stride_tricks.sliding_window_view(x, width, axis=0)  # (n - width + 1, c, width)
    w = windows[start, cols]  # (candidates, width)
    allowance = threshold * (1.0 + 0.5 * np.abs(rows - start - h))
    value = x[rows, cols]
    # Hampel's test on the window as it is, and on the window less its trend (slope between its halves' medians)
    med = np.median(w, axis=1)
    scale = np.maximum(MAD_TO_SIGMA * np.median(np.abs(w - med[:, None]), axis=1), floor[cols])
    spike = np.abs(value - med) > allowance * scale
    slope = (np.median(w[:, h + 1 :], axis=1) - np.median(w[:, :h], axis=1)) / (h + 1)
    y = w - slope[:, None] * (np.arange(width)[None, :] + (start - rows)[:, None])  # detrended about the sample
    med = np.median(y, axis=1)
    scale = np.maximum(MAD_TO_SIGMA * np.median(np.abs(y - med[:, None]), axis=1), floor[cols])
    flags[rows, cols] = spike | (np.abs(value - med) > allowance * scale)
    return flags
