"""Runs of True in a per-frame boolean mask: the one helper the analyses, the conditioning and the figures share.

Plain NumPy (no Pinocchio), so every layer can import it.
"""

from __future__ import annotations

import numpy as np


def contiguous_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The index ranges of the runs of True in a 1-D boolean mask.

    Parameters
    ----------
    mask
        (N,) boolean mask (any array that converts to one).

    Returns
    -------
    list of tuple
        (start, stop) of each run, stop exclusive, in order, as Python ints.
    """
    m = np.asarray(mask, dtype=bool).astype(np.int8)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m, [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]
