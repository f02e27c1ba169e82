"""Atomic file writes: a temporary file in the target's directory, then ``os.replace``.

The temporary file is named ``.{name}.{12 hex}.tmp``. A process killed by a signal that cannot be
caught (SIGKILL) leaves it behind; :func:`stale_temporaries` finds such leftovers so that the next
run can remove them (the CLI writes into a staging directory, so its leftovers go with that).
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from limbmodel.errors import OutputError

_TEMPORARY = re.compile(r"^\..+\.[0-9a-f]{12}\.tmp$")


def _temporary_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")


@contextlib.contextmanager
def atomic_writer(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """A binary file that becomes ``path`` only when the ``with`` block ends without an exception.

    Data is streamed to a temporary file in the same directory, fsynced, then os.replace'd onto
    ``path``. On any exception (KeyboardInterrupt included) the temporary file is removed and an
    existing ``path`` is left as it was. OS errors are raised as :class:`~limbmodel.errors.OutputError`.
    """
    path = Path(path)
    tmp = _temporary_path(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as e:
        raise OutputError(f"cannot write '{path}': {e.strerror or e}") from e
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError) and not isinstance(e, OutputError):
            raise OutputError(f"cannot write '{path}': {e.strerror or e}") from e
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` all at once with :func:`atomic_writer`."""
    with atomic_writer(path) as f:
        f.write(data)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` as UTF-8 (newlines as given) with :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode("utf-8"))


def stale_temporaries(directory: str | os.PathLike[str]) -> list[Path]:
    """Temporary files that :func:`atomic_writer` left in ``directory`` (a killed process's)."""
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return []
    return [Path(e.path) for e in entries if _TEMPORARY.match(e.name) and e.is_file(follow_symlinks=False)]
