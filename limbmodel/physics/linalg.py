"""Small dense LU solves and condition numbers, straight through LAPACK (no per-call copies).

LAPACK is SciPy's own Fortran module (``scipy.linalg._flapack``, what ``scipy.linalg.lapack``
re-exports), loaded by itself: importing ``scipy.linalg`` costs 0.1–0.3 s of start-up, the module
alone about 3 ms. Should SciPy's layout ever change, the public ``scipy.linalg.lapack`` is used.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os

import numpy as np


def _load_lapack():
    """SciPy's LAPACK wrappers (``dgetrf``, ``dgetrs``, ...), without importing ``scipy.linalg``."""
    name = "scipy.linalg._flapack"
    spec = importlib.util.find_spec("scipy")  # finds the package without importing it
    folders = spec.submodule_search_locations if spec is not None else None
    for suffix in importlib.machinery.EXTENSION_SUFFIXES if folders else ():
        path = os.path.join(folders[0], "linalg", "_flapack" + suffix)
        if os.path.exists(path):
            loader = importlib.machinery.ExtensionFileLoader(name, path)
            module = importlib.util.module_from_spec(importlib.util.spec_from_file_location(name, path, loader=loader))
            loader.exec_module(module)
            return module
    from scipy.linalg import lapack as module  # noqa: PLC0415  (the slow public path)

    return module


lapack = _load_lapack()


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

    def inverse(self) -> np.ndarray:
        """``a^-T``, the inverse of the factored matrix ``a^T`` (only when not singular)."""
        inverse, info = lapack.dgetri(self._lu, self._piv)
        return inverse

    def cond_of_scaled(self, scale: np.ndarray) -> float:
        """1-norm condition number of ``(a ∘ scale)^T``; inf if singular.

        ``scale = outer(r, c)`` (r, c > 0) scales the rows of ``a`` by r and its columns by c; the
        inverse of ``(a ∘ scale)^T`` is then ``a^-T ∘ (1 / scale)``, so no second factorization is needed.
        """
        if self.singular:
            return float("inf")
        return float(lapack.dlange("1", self._source * scale.T) * lapack.dlange("1", self.inverse() / scale))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors; several times faster than np.cross at this size."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def norm_inf(a: np.ndarray) -> np.ndarray:
    """Inf-norm of a matrix, or of each of a stack of them (..., m, n): the largest absolute row sum."""
    return np.abs(a).sum(axis=-1).max(axis=-1)
