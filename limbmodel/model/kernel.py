"""The compiled per-frame kernel, ``limbmodel._kernel``, and the Pinocchio it was built against.

The kernel (C++ in ``cpp/``) links the ``libpinocchio_default.so`` of the pin wheel it was compiled
with; that library has no versioned ABI, so the kernel runs only with exactly that Pinocchio.
``pip install .`` pins it (``pin==`` in pyproject.toml); :func:`kernel_module` refuses any other.
"""

from __future__ import annotations

from types import ModuleType

import pinocchio  # loads libpinocchio_default.so before the kernel, which links it

from limbmodel.errors import KernelMismatchError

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
