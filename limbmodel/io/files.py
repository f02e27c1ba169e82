"""The names of a run's result files, and replacing the result set in an output directory as a unit.

A run's *result set* is every file it writes into ``--out`` (CSVs, figures, report.md, run.json).
:class:`ResultSet` replaces the previous one whole or not at all:

1. Before any work: take an exclusive ``flock`` on the lock file ``.{out}.limbmodel-lock`` beside
   ``out`` (a second run into the same folder gets :class:`~limbmodel.errors.OutputBusyError`);
   finish or remove what a killed run left (below); check that ``out`` is a directory or missing,
   that no planned file is in the way (a directory in its place), that ``--overwrite`` is given
   if ``out`` holds result files; create the staging directory ``.{out}.limbmodel-stage-{id}``
   beside ``out`` (this is the writability check).
2. The run writes every file of its set into the staging directory.
3. :meth:`ResultSet.commit`: hard-link (or copy) every entry of ``out`` that is not a result file
   into the staging directory, rename it to ``.{out}.limbmodel-ready-{id}``, then swap it with
   ``out`` in one ``renameat2(RENAME_EXCHANGE)`` (Linux; ``rename`` if ``out`` does not exist).
   The old set, now at the ready path, is removed, after moving back any entry a user added to
   ``out`` during the swap.

A kill at any instant therefore leaves ``out`` holding either the complete old set or the
complete new set, plus leftovers beside it that the next run into ``out`` removes. Where the
exchange is unavailable (not Linux, or a filesystem without it), ``out`` is renamed to
``.{out}.limbmodel-old-{id}`` and the ready directory into its place: a kill between those two
renames leaves ``out`` missing for an instant, and the next run rolls forward (ready → ``out``)
or back (old → ``out``) before anything else.

Two cases cannot swap the directory: ``out`` is a mount point, or this process works inside it
(``--out .``: the swapped-out directory would be the process's working directory). There the
staging directory is ``out/.limbmodel-stage-{id}`` and :meth:`ResultSet.commit` moves the files
into place one ``os.replace`` at a time: every file is whole, but a kill during those renames
(milliseconds) can leave old and new files side by side. A shell whose working directory is a
swapped ``out`` sees the new set after ``cd .``.

Old result files (any name :func:`is_result_file` recognises) are part of the old set: with
``--overwrite`` they are replaced or dropped, never left mixed with the new set. Every other
entry of ``out`` (hidden files and folders included) is carried over untouched.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import secrets
import shutil
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from limbmodel.errors import OutputBusyError, OutputError, ResultsExistError

if TYPE_CHECKING:
    import numpy as np

    from limbmodel.pipeline import TrialAnalysis

_RESULT_NAME = re.compile(
    r"(displacement|velocities|accelerations|forces_(three|multi)_actuator(_k[0-9.e+-]+)?)\.csv|report\.md|run\.json"
    r"|model\.osim|motion\.mot|(muscles|forces_muscle_driven)(_k[0-9.e+-]+)?\.csv"
    r"|fig(1[3-9]|2[0-2])_[A-Za-z0-9_]+\.png|compare_three_vs_multi\.png|compare_static_vs_dynamic\.png"
    r"|muscle_activations\.png"
)
_LEFTOVER = ("stage", "ready", "old")


def _scale_tag(k: float) -> str:
    return "" if k == 1.0 else f"_k{k:g}"


def _outputs(result: TrialAnalysis) -> dict[str, tuple[Callable[[Path, Any], None], Any]]:
    """File name -> (its writer, the result it writes) for every result file, in :func:`planned_files` order."""
    from limbmodel.io.writers import (
        write_accelerations,
        write_displacement,
        write_multi_actuator,
        write_three_actuator,
        write_velocities,
    )

    items: list[tuple[Callable[[Path, Any], None], Any]] = [(write_displacement, result.motion)]
    rates = result.rates
    if rates is not None:
        items += [(write_velocities, rates), (write_accelerations, rates)]
    items += [(write_three_actuator, r) for r in result.three.values()]
    items += [(write_multi_actuator, r) for r in result.multi.values()]
    muscles = getattr(result, "muscles", None)  # (a result from an older worker has none)
    if muscles:
        from limbmodel.muscles.results import write_contact_forces, write_muscles

        items += [(w, r) for r in muscles.values() for w in (write_muscles, write_contact_forces)]
    # analyze() runs every force analysis at the same load scales, in the order planned_files names them.
    names = planned_files(list(result.three), dynamics=rates is not None, muscles=bool(muscles))
    return dict(zip(names, items, strict=True))


def output_writers(result: TrialAnalysis) -> dict[str, Callable[[Path], None]]:
    """File name -> writer for every result file; load scales other than 1 get a ``_k{K}`` suffix."""
    return {name: (lambda p, w=write, r=res: w(p, r)) for name, (write, res) in _outputs(result).items()}


def output_statuses(result: TrialAnalysis) -> dict[str, np.ndarray]:
    """File name -> the per-frame ``status`` column each result file carries (for run.json's counts)."""
    return {name: res.status for name, (_, res) in _outputs(result).items()}


def planned_files(load_scales: Sequence[float], dynamics: bool = False, muscles: bool = False) -> list[str]:
    """Names of the result files an analysis at these load scales writes (with the rates when ``dynamics``,
    the muscle-driven analysis's with ``muscles``)."""
    names = ["displacement.csv"]
    if dynamics:
        names += ["velocities.csv", "accelerations.csv"]
    names += [f"forces_three_actuator{_scale_tag(k)}.csv" for k in load_scales]
    names += [f"forces_multi_actuator{_scale_tag(k)}.csv" for k in load_scales]
    if muscles:
        names += [f"{stem}{_scale_tag(k)}.csv" for k in load_scales for stem in ("muscles", "forces_muscle_driven")]
    return names


def is_result_file(name: str) -> bool:
    """Whether ``name`` is a file limbmodel writes into an output directory (any load scale)."""
    return _RESULT_NAME.fullmatch(name) is not None


def write_results(result: TrialAnalysis, out: Path, before_each: Callable[[str], None] | None = None) -> list[Path]:
    """Write every result file atomically into ``out`` (a staging directory); return their paths.

    ``before_each`` is called with each file's name before it is written (the CLI checks for
    Ctrl-C there).
    """
    paths = []
    for name, write in output_writers(result).items():
        if before_each is not None:
            before_each(name)
        write(out / name)
        paths.append(out / name)
    return paths


def _error(what: str, path: Path, e: OSError) -> OutputError:
    return OutputError(f"{what} '{path}': {e.strerror or e}")


def _renameat2(src: Path, dst: Path, flags: int) -> bool:
    """renameat2(2) with ``flags``; False if this system or filesystem does not have it."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    if fn(at_fdcwd, os.fsencode(src), at_fdcwd, os.fsencode(dst), ctypes.c_uint(flags)) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(src))


_RENAME_EXCHANGE = 2


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _link_tree(src: Path, dst: Path) -> None:
    """Recreate ``src`` (a file, symlink or folder) at ``dst`` with hard links, copying if links fail."""
    if src.is_symlink():
        os.symlink(os.readlink(src), dst)
    elif src.is_dir():
        os.mkdir(dst)
        shutil.copystat(src, dst)
        for child in os.scandir(src):
            _link_tree(Path(child.path), dst / child.name)
    else:
        try:
            os.link(src, dst, follow_symlinks=False)
        except OSError:
            shutil.copy2(src, dst, follow_symlinks=False)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(OSError):
            path.unlink()


class ResultSet:
    """Exclusive, all-or-nothing replacement of the result set in ``out`` (see the module docstring).

    Use as a context manager around the whole run: files go into :attr:`stage`; :meth:`commit`
    swaps them in; leaving the ``with`` block without a commit removes the staging directory and
    leaves ``out`` as it was. ``cleaned`` lists what killed runs had left and was removed.
    """

    def __init__(self, out: str | os.PathLike[str], names: Sequence[str], overwrite: bool):
        self.out = Path(os.path.abspath(out))
        self.names = list(names)
        self.overwrite = overwrite
        self.stage: Path | None = None
        self.cleaned: list[Path] = []
        self._lock_fd: int | None = None
        self._id = f"{os.getpid()}-{secrets.token_hex(4)}"
        self.in_place = False

    def _beside(self, kind: str, run_id: str | None = None) -> Path:
        return self.out.with_name(f".{self.out.name}.limbmodel-{kind}" + (f"-{run_id}" if run_id else ""))

    def __enter__(self) -> ResultSet:
        try:
            self._acquire()
            self._recover()
            self._check()
            cwd = Path(os.path.abspath(os.getcwd()))
            self.in_place = self.out.is_dir() and (os.path.ismount(self.out) or self.out in (cwd, *cwd.parents))
            self.stage = self.out / f".limbmodel-stage-{self._id}" if self.in_place else self._beside("stage", self._id)
            try:
                os.mkdir(self.stage)
            except OSError as e:
                self.stage = None  # not ours: mkdir failed
                raise _error("cannot write to output directory", self.out, e) from e
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self.stage is not None:
            _remove(self.stage)
            self.stage = None
        self._release()

    # --- locking --------------------------------------------------------------------------------------

    def _acquire(self) -> None:
        import fcntl

        if self.out.exists() and not self.out.is_dir():
            raise OutputError(f"output '{self.out}' exists and is not a directory")
        if not self.out.name:
            raise OutputError(f"output '{self.out}': the root directory cannot be an output directory")
        lock = self._beside("lock")
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            while True:
                fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    os.close(fd)
                    raise OutputBusyError(
                        f"another limbmodel run is writing into '{self.out}' (lock file '{lock}'); "
                        "wait for it to finish or choose another --out"
                    ) from None
                try:
                    same = os.stat(lock).st_ino == os.fstat(fd).st_ino
                except FileNotFoundError:
                    same = False
                if same:  # not a lock file that its holder removed while we waited
                    self._lock_fd = fd
                    return
                os.close(fd)
        except OSError as e:
            if isinstance(e, OutputError):
                raise
            raise _error("cannot write to output directory", self.out, e) from e

    def _release(self) -> None:
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                os.unlink(self._beside("lock"))  # still held: no one else can be using it
            os.close(self._lock_fd)
            self._lock_fd = None

    # --- before the run ---------------------------------------------------------------------------------

    def leftovers(self) -> list[Path]:
        """Staging, ready and old directories (and lone temporary files) that killed runs left beside ``out``."""
        prefix = f".{self.out.name}.limbmodel-"
        found = []
        with contextlib.suppress(OSError):
            for entry in os.scandir(self.out.parent):
                kind = entry.name[len(prefix) :].split("-", 1)[0] if entry.name.startswith(prefix) else ""
                if kind in _LEFTOVER:
                    found.append(Path(entry.path))
        with contextlib.suppress(OSError):  # in-place staging directories
            found += [Path(e.path) for e in os.scandir(self.out) if e.name.startswith(".limbmodel-stage-")]
        return sorted(found)

    def _recover(self) -> None:
        """Roll an interrupted fallback swap forward or back, then remove every leftover."""
        leftovers = self.leftovers()
        if not self.out.exists():
            for kind in ("ready", "old"):  # a complete new set first, else the old one back
                candidates = [p for p in leftovers if p.name.split("limbmodel-")[1].startswith(kind)]
                if candidates:
                    try:
                        os.rename(candidates[0], self.out)
                    except OSError as e:
                        raise _error("cannot restore output directory", self.out, e) from e
                    leftovers.remove(candidates[0])
                    break
        for p in leftovers:
            _remove(p)
        self.cleaned = leftovers
        from limbmodel.io.atomic import stale_temporaries

        for tmp in stale_temporaries(self.out):
            _remove(tmp)
            self.cleaned.append(tmp)

    def existing_results(self) -> list[str]:
        """Result files already in ``out`` (planned ones first, in plan order)."""
        if not self.out.is_dir():
            return []
        present = sorted(e.name for e in os.scandir(self.out) if is_result_file(e.name))
        return [n for n in self.names if n in present] + [n for n in present if n not in self.names]

    def _check(self) -> None:
        if self.out.exists() and not self.out.is_dir():
            raise OutputError(f"output '{self.out}' exists and is not a directory")
        in_the_way = [n for n in self.names if (self.out / n).exists() and not (self.out / n).is_file()]
        if in_the_way:
            raise OutputError(
                f"cannot write '{self.out / in_the_way[0]}': it is a "
                f"{'directory' if (self.out / in_the_way[0]).is_dir() else 'special file'}, not a result file"
            )
        existing = self.existing_results()
        if existing and not self.overwrite:
            raise ResultsExistError(
                f"output directory '{self.out}' already holds {', '.join(existing)}; "
                "choose another --out or pass --overwrite to replace them"
            )

    # --- the swap ---------------------------------------------------------------------------------------

    def commit(self) -> list[Path]:
        """Swap the staged set into ``out``; return the result files' paths in ``out``."""
        if self.stage is None:
            raise RuntimeError("commit outside the with block, or twice")
        missing = [n for n in self.names if not (self.stage / n).is_file()]
        if missing:
            raise RuntimeError(f"result set incomplete, not committed: {', '.join(missing)}")
        if self.in_place:
            return self._commit_in_place()
        try:
            if self.out.is_dir():
                for entry in os.scandir(self.out):
                    if not is_result_file(entry.name):
                        _link_tree(Path(entry.path), self.stage / entry.name)
                st = os.stat(self.out)  # the new folder keeps the old one's mode and owner
                with contextlib.suppress(OSError):
                    os.chmod(self.stage, st.st_mode & 0o7777)
                    os.chown(self.stage, st.st_uid, st.st_gid)
            _fsync_dir(self.stage)
            ready = self._beside("ready", self._id)
            os.rename(self.stage, ready)
            self.stage = None
            if not self.out.exists():
                os.rename(ready, self.out)
            elif _renameat2(ready, self.out, _RENAME_EXCHANGE):
                self._carry_late_entries(ready)
                _remove(ready)
            else:
                old = self._beside("old", self._id)
                os.rename(self.out, old)
                os.rename(ready, self.out)
                self._carry_late_entries(old)
                _remove(old)
            _fsync_dir(self.out.parent)
        except OSError as e:
            raise _error("cannot replace the results in", self.out, e) from e
        return [self.out / n for n in self.names]

    def _commit_in_place(self) -> list[Path]:
        """Move the staged files into ``out`` one by one, then drop old result files not in the new set."""
        assert self.stage is not None
        try:
            _fsync_dir(self.stage)
            for name in os.listdir(self.stage):
                os.replace(self.stage / name, self.out / name)
            for entry in os.scandir(self.out):
                if is_result_file(entry.name) and entry.name not in self.names and entry.is_file():
                    os.unlink(entry.path)
            _fsync_dir(self.out)
        except OSError as e:
            raise _error("cannot replace the results in", self.out, e) from e
        _remove(self.stage)
        self.stage = None
        return [self.out / n for n in self.names]

    def _carry_late_entries(self, old: Path) -> None:
        """Move into ``out`` what a user put into the old ``out`` while the new set was being linked."""
        for entry in os.scandir(old):
            if not is_result_file(entry.name) and not (self.out / entry.name).exists():
                with contextlib.suppress(OSError):
                    os.rename(entry.path, self.out / entry.name)
