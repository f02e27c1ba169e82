"""Small dense LU solves with a condition estimate, straight through LAPACK (no per-call copies)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack


class LU:
    """LU factorization of a square matrix, with its 1-norm condition estimate.

    ``LU(a)`` factors ``a``; :meth:`solve` solves ``a x = b``. A C-ordered ``a`` is
    factored as the Fortran-ordered transpose, so no copy is made.
    """

    def __init__(self, a: np.ndarray, transpose: bool = False):
        at = a.T if a.flags.c_contiguous else np.asfortranarray(a).T
        # ``at`` is the transpose of ``a`` in Fortran order: its LU factors a^T.
        self._lu, self._piv, info = lapack.dgetrf(at)
        self.singular = info > 0
        self._trans = 0 if transpose else 1  # solving a x = b uses (a^T)^T
        self._source = at

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x with ``a x = b`` (or ``a^T x = b`` when built with ``transpose=True``)."""
        x, info = lapack.dgetrs(self._lu, self._piv, b, trans=self._trans)
        return x

    def cond(self) -> float:
        """Estimated 1-norm condition number of ``a^T`` (= inf-norm condition of ``a``); inf if singular."""
        if self.singular:
            return float("inf")
        anorm = lapack.dlange("1", self._source)
        rcond, info = lapack.dgecon(self._lu, anorm)
        return float("inf") if rcond == 0.0 else 1.0 / float(rcond)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors; several times faster than np.cross at this size."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
