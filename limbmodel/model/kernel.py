"""The compiled per-frame kernel, ``limbmodel._kernel``, and the Pinocchio it was built against.

The kernel (C++ in ``cpp/``) links the ``libpinocchio_default.so`` of the pin wheel it was compiled
with; that library has no versioned ABI, so the kernel runs only with exactly that Pinocchio.
``pip install .`` pins it (``pin==`` in pyproject.toml); :func:`kernel_module` refuses any other.
"""

from __future__ import annotations

import contextlib
from types import ModuleType

import numpy as np
import pinocchio  # loads libpinocchio_default.so before the kernel, which links it

from limbmodel.errors import KernelMismatchError, ShapeError

_module: ModuleType | None = None


def kernel_module() -> ModuleType:
    """``limbmodel._kernel``, after checking that it was built against the installed Pinocchio."""
    global _module
    if _module is None:
        try:
            from limbmodel import _kernel
        except ImportError as exc:
            raise KernelMismatchError(
                f"limbmodel's compiled kernel cannot be loaded ({exc}). Reinstall limbmodel from its source "
                "folder with `pip install --force-reinstall .`; running it from a source checkout that is "
                "not installed does not work."
            ) from exc
        if pinocchio.__version__ != _kernel.PINOCCHIO_VERSION:
            raise KernelMismatchError(
                f"limbmodel's kernel was built against Pinocchio {_kernel.PINOCCHIO_VERSION}, but Pinocchio "
                f"{pinocchio.__version__} is installed. Install pin=={_kernel.PINOCCHIO_VERSION}, or rebuild "
                "limbmodel with `pip install --force-reinstall .`"
            )
        _module = _kernel
    return _module


def kernel_array(x, name: str, shape: tuple[int | str, ...], dtype: type = float, note: str = "") -> np.ndarray:
    """``x`` as the C-contiguous float64 (or, with ``dtype=bool``, boolean) array the kernel takes.

    ``shape`` gives each dimension: an int is required, a str (e.g. ``"N"``) takes any length. Anything else
    (another shape, a complex, string or non-numeric object array, a bool array where numbers are wanted) is a
    :class:`~limbmodel.errors.ShapeError` that names ``name`` and the shape expected (followed by ``note``,
    e.g. ``"one time per frame"``). Numbers of another real dtype, and non-contiguous arrays, are copied.
    """
    wanted = "(" + ", ".join(str(d) for d in shape) + ("," if len(shape) == 1 else "") + ")"
    if note:
        wanted += f" ({note})"
    a = np.asarray(x)
    kinds = "b" if dtype is bool else "iuf"
    if a.dtype.kind == "O":
        with contextlib.suppress(TypeError, ValueError):  # not numbers: refused below
            a = np.asarray(x, dtype=dtype)
    if a.dtype.kind not in kinds:
        what = "booleans" if dtype is bool else "real numbers"
        raise ShapeError(f"{name} must be an array of {what} of shape {wanted}, got dtype {a.dtype}")
    if a.ndim != len(shape) or any(isinstance(d, int) and a.shape[i] != d for i, d in enumerate(shape)):
        raise ShapeError(f"{name} must be an array of shape {wanted}, got {a.shape}")
    return np.ascontiguousarray(a, dtype=dtype)
