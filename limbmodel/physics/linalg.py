"""Small dense LU solves and condition numbers, straight through LAPACK (no per-call copies)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack


class LU:
    """LU factorization of a square matrix, with its 1-norm condition number.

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
        """1-norm condition number of ``a^T`` (= the inf-norm condition number of ``a``); inf if singular.

        Exact, from the inverse: ``||a^T||_1 · ||a^-T||_1``.
        """
        if self.singular:
            return float("inf")
        inverse, info = lapack.dgetri(self._lu, self._piv)
        return float(lapack.dlange("1", self._source) * lapack.dlange("1", inverse))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors; several times faster than np.cross at this size."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
