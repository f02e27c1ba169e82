"""Spike detection: a Hampel test on each input and load channel.

A sample is a spike when it departs from the median of its neighbourhood (the ``2·HALF_WINDOW + 1``
samples centred on it; at the ends of a run, the first or last full window) by more than
``threshold × scale``. The scale is the larger of

* the neighbourhood's own spread, 1.4826 × its median absolute deviation (the Hampel filter's MAD
  scale, which is the standard deviation for Gaussian noise): on a clean movement it is of the order
  of the samples' step, so a smooth signal never departs by more than about 1.4 of it (at a turning point);
* the channel's white-noise level, estimated from the whole channel as 1.4826 × the MAD of its
  4th differences over √70 (a 4th difference of white noise has variance 70 σ²; one of a smooth
  movement sampled at ≥ 50 Hz is negligible beside it): this keeps an 11-sample window whose MAD
  happens to be small from flagging noise;
* the data's resolution: the smallest step between successive distinct values that occurs at least
  3 times (a channel written with few decimals moves by whole steps, and a constant stretch has a MAD
  of 0; a lone spike's two steps are not a resolution).

The default threshold, :data:`DEFAULT_SPIKE_THRESHOLD` = 6, makes a flag from Gaussian noise alone a
one-in-10⁸ event per sample, while any departure beyond 6 noise levels (e.g. 2 mm on an r1 channel
with 0.3 mm of noise) is caught. Up to ``HALF_WINDOW`` successive spikes in one window are still
caught: the median ignores them.
"""

from __future__ import annotations

import numpy as np

from limbmodel.names import DEFAULT_SPIKE_THRESHOLD

HALF_WINDOW = 5
"""Samples on each side of the tested one in its neighbourhood (the window has 11)."""


MAD_TO_SIGMA = 1.4826
"""Standard deviation of Gaussian noise per unit of its median absolute deviation."""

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
    """Spike flags (n, c) of the samples ``x`` (n, c), one column per channel, tested column by column.

    Every value must be finite. A signal shorter than the window (11 samples) is not tested.

    The window's median and MAD are computed only for the samples that can be flagged, found in O(n): a
    monotone window's median is its middle sample (the tested one, inside the signal), and a sample with at
    least ``HALF_WINDOW + 1`` of its window within d of it is within d of the median (the median is the
    (HALF_WINDOW + 1)-th order statistic), d being ``threshold`` × the channel's floor (noise level,
    resolution), below which nothing is flagged. NumPy alone, a few µs a frame for the 9 channels.
    """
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
    # each sample's window: centred, or the first / last full one at the ends
    start = np.clip(rows - h, 0, n - width)
    windows = np.lib.stride_tricks.sliding_window_view(x, width, axis=0)  # (n - width + 1, c, width)
    w = windows[start, cols]  # (candidates, width)
    median = np.median(w, axis=-1)
    mad = np.median(np.abs(w - median[:, None]), axis=-1)
    departure = np.abs(x[rows, cols] - median)
    flags[rows, cols] = departure > threshold * np.maximum(MAD_TO_SIGMA * mad, floor[cols])
    return flags
