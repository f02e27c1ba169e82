"""The names of a run's result files, and replacing the result set in an output directory as a unit.

A run's *result set* is every file it writes into ``--out`` (CSVs, figures, report.md, run.json).
:class:`ResultSet` replaces the previous one whole or not at all (docs/output-folders.md tells the
user's side of it):

1. Before any work: resolve ``out`` (a symbolic link is followed: its target is the folder that
   is replaced, the link stays); take the lock (:class:`OutputLock`: an exclusive ``flock`` on
   ``.{out}.limbmodel-lock`` beside ``out``, refused while a run writes into ``out``, into the
   folder holding it, or into a folder directly inside it); finish or remove what a killed run left
   (below); check that ``out`` is a directory or missing, writable (a folder without any write
   permission bit is read-only even for root), holds no mount point, that no planned file is in
   the way (a directory in its place), that ``--overwrite`` is given if ``out`` holds result
   files; create the staging directory ``.{out}.limbmodel-stage-{id}`` beside ``out``.
2. The run writes every file of its set into the staging directory.
3. :meth:`ResultSet.commit`: hard-link (or copy) every entry of ``out`` that is not a result file
   into the staging directory, write the completion marker ``.limbmodel-complete`` last (fsynced),
   rename the staging directory to ``.{out}.limbmodel-ready-{id}``, then swap it with ``out`` in one
   ``renameat2(RENAME_EXCHANGE)`` (Linux; ``rename`` if ``out`` does not exist). The directory now
   holding the old set is renamed to ``.{out}.limbmodel-trash-{id}`` (after moving back any entry
   a user added to ``out`` during the swap) and removed; the marker is removed from ``out``.

A kill at any instant therefore leaves ``out`` holding either the complete old set or the
complete new set, plus leftovers beside it that the next run into ``out`` removes. If ``out`` is
then missing (a kill inside the fallback swap below, or a user who deleted it), the next run
restores a ``ready`` directory only if it holds the completion marker (a complete new set: never
the old set that a ``ready`` name holds just after the exchange), else an ``old`` one (a complete
old set); a ``trash`` or ``stage`` directory is never restored. Where the exchange is unavailable
(not Linux, or a filesystem without it), ``out`` is renamed to ``.{out}.limbmodel-old-{id}`` and
the ready directory into its place.

Two cases cannot swap the directory: ``out`` is a mount point, or this process works inside it
(``--out .``: the swapped-out directory would be the process's working directory). There the
staging directory is ``out/.limbmodel-stage-{id}`` and :meth:`ResultSet.commit` moves the files
into place one ``os.replace`` at a time: every file is whole, but a kill during those renames
(milliseconds) can leave old and new files side by side. A shell whose working directory is a
swapped ``out`` sees the new set after ``cd .``. A folder holding a mount point is refused:
swapping it would move the mount with the old set, and removing that would empty the mounted
filesystem. Removal never descends into a mount point.

Old result files (any name :func:`is_result_file` recognises) are part of the old set: with
``--overwrite`` they are replaced or dropped, never left mixed with the new set. Every other
entry of ``out`` (hidden files and folders included) is carried over untouched.

Test hook: if the environment variable ``LIMBMODEL_TEST_KILL_AT`` names a step of the commit
(``staged``, ``ready``, ``swapped``, ``trash``), the process sends itself SIGKILL right after that
step, so the tests can check recovery from a kill at that instant; it has no other use.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import secrets
import shutil
import signal
import stat
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from limbmodel.errors import InvalidParameterError, OutputBusyError, OutputError, ResultsExistError

if TYPE_CHECKING:
    import numpy as np

    from limbmodel.pipeline import TrialAnalysis

_RESULT_NAME = re.compile(
    r"(displacement|velocities|accelerations|forces_(three|multi)_actuator(_k[0-9.e+-]+)?)\.csv|report\.md|run\.json"
    r"|model\.osim|motion\.mot|(muscles|forces_muscle_driven)(_k[0-9.e+-]+)?\.csv"
    r"|fig(1[3-9]|2[0-2])_[A-Za-z0-9_]+\.png|compare_three_vs_multi\.png|compare_static_vs_dynamic\.png"
    r"|muscle_activations\.png"
)
_RUN_ID = r"[0-9]+-[0-9a-f]{8}"
"""A run's id in the names of its staging directories: its process id and 8 random hex digits."""
_LEFTOVER_KINDS = ("stage", "ready", "old", "trash")
_IN_PLACE_STAGE = re.compile(rf"\.limbmodel-stage-{_RUN_ID}")
_LOCK_FILE = re.compile(r"\..+\.limbmodel-lock")
COMPLETE_MARKER = ".limbmodel-complete"
"""The file written last into a staged result set: a ``ready`` directory without it is not a complete set."""
TEST_KILL_HOOK = "LIMBMODEL_TEST_KILL_AT"


def scale_text(k: float) -> str:
    """Load scale ``k`` as the shortest decimal that reads back as k: '1', '1.5', '2', '1.5000001', '1e-05'."""
    return repr(float(k) + 0.0).removesuffix(".0")  # + 0.0: -0.0 is 0


def _scale_tag(k: float) -> str:
    """The file-name suffix of load scale ``k``: none for 1, else ``_k`` and :func:`scale_text` (``_k1.5``, ``_k2``).

    Distinct scales therefore always get distinct names, and the name reads back as the scale.
    """
    return "" if k == 1.0 else f"_k{scale_text(k)}"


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
    """File name -> writer for every result file; load scales other than 1 get a ``_k{K}`` suffix
    (K the shortest decimal that reads back as k)."""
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
    tags = [_scale_tag(k) for k in load_scales]
    if len(set(tags)) != len(tags):
        same = next(t for t in tags if tags.count(t) > 1)
        raise InvalidParameterError(
            f"load scales {', '.join(repr(float(k)) for k, t in zip(load_scales, tags, strict=True) if t == same)} "
            f"would share the result files forces_*_actuator{same}.csv: give each load scale once"
        )
    names += [f"forces_three_actuator{t}.csv" for t in tags]
    names += [f"forces_multi_actuator{t}.csv" for t in tags]
    if muscles:
        names += [f"{stem}{t}.csv" for t in tags for stem in ("muscles", "forces_muscle_driven")]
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


def _beside_error(out: Path, e: OSError) -> OutputError:
    """Creating something beside ``out`` failed: the folder holding it is the one that refused."""
    return OutputError(
        f"cannot write to output directory '{out}': its parent folder '{out.parent}', where the new set is "
        f"staged before it replaces '{out.name}', is not writable: {e.strerror or e}"
    )


def _test_point(step: str) -> None:
    """The test hook of the module docstring: SIGKILL right after commit step ``step`` if asked."""
    if os.environ.get(TEST_KILL_HOOK) == step:
        os.kill(os.getpid(), signal.SIGKILL)


def resolve_output(out: str | os.PathLike[str]) -> Path:
    """``out`` as an absolute path with symbolic links resolved: a link to a folder stands for its target."""
    path = Path(os.path.realpath(os.path.abspath(out)))
    if path.is_symlink():  # realpath stops at a loop
        raise OutputError(f"output '{out}' is a symbolic link that does not resolve (a loop)")
    return path


def _read_only(folder: Path) -> int | None:
    """The mode of ``folder`` if it is a directory this process must not write into, else None.

    A directory without any write permission bit (``chmod 555``) is read-only even for root, who
    could write into it anyway; otherwise the permission check of the system decides.
    """
    try:
        st = os.stat(folder)
    except OSError:
        return None
    if not stat.S_ISDIR(st.st_mode):
        return None
    if st.st_mode & 0o222 == 0 or not os.access(folder, os.W_OK | os.X_OK):
        return st.st_mode & 0o7777
    return None


def _mode_text(mode: int) -> str:
    """Why a folder of :func:`_read_only`'s ``mode`` is not written into."""
    return f"{'read-only' if mode & 0o222 == 0 else 'not writable by this user'} (mode {mode:o})"


def _mount_points() -> set[str]:
    """Every mount point this process sees (Linux: /proc/self/mountinfo, bind mounts included); else none."""
    try:
        with open("/proc/self/mountinfo", encoding="utf-8", errors="surrogateescape") as f:
            lines = f.read().splitlines()
    except OSError:
        return set()
    unescape = lambda s: re.sub(r"\\([0-7]{3})", lambda m: chr(int(m.group(1), 8)), s)  # noqa: E731
    return {unescape(fields[4]) for fields in (line.split() for line in lines) if len(fields) > 4}


def _is_mount(path: Path, mounts: set[str]) -> bool:
    return os.fspath(path) in mounts or os.path.ismount(path)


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


def _write_marker(folder: Path) -> None:
    """Write :data:`COMPLETE_MARKER` into ``folder`` and fsync it and the folder (the set's last write)."""
    fd = os.open(folder / COMPLETE_MARKER, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        os.write(fd, b"limbmodel: every file of this result set is written\n")
        os.fsync(fd)
    finally:
        os.close(fd)
    _fsync_dir(folder)


def _is_internal(name: str) -> bool:
    """An entry of ``out`` that belongs to limbmodel's swap, never carried over as a user's entry."""
    return name == COMPLETE_MARKER or _IN_PLACE_STAGE.fullmatch(name) is not None


def _link_tree(src: Path, dst: Path, dev: int) -> None:
    """Recreate ``src`` (a file, symlink or folder) at ``dst`` with hard links, copying if links fail.

    ``dev`` is the device of the output folder: a folder on another device (a mount point) is
    refused. An entry that vanished meanwhile (its owner removed it) is skipped.
    """
    try:
        st = os.lstat(src)
        if stat.S_ISLNK(st.st_mode):
            os.symlink(os.readlink(src), dst)
        elif stat.S_ISDIR(st.st_mode):
            if st.st_dev != dev or os.path.ismount(src):
                raise OutputError(f"cannot replace the results in '{src.parent}': '{src}' is a mount point")
            os.mkdir(dst)
            for child in os.scandir(src):
                _link_tree(Path(child.path), dst / child.name, dev)
            shutil.copystat(src, dst)  # after its entries: a read-only folder's copy is filled first
        else:
            try:
                os.link(src, dst, follow_symlinks=False)
            except OSError:
                shutil.copy2(src, dst, follow_symlinks=False)
    except FileNotFoundError:
        if os.path.lexists(src):
            raise


def _remove(path: Path, mounts: set[str] | None = None) -> bool:
    """Remove a file, symlink or folder tree that limbmodel made; return whether ``path`` is gone.

    Never descends into a mount point (a mounted filesystem is left as it is, and so the folders
    holding it); a folder without owner rwx permission (a copied read-only folder) is made
    removable first.
    """
    mounts = _mount_points() if mounts is None else mounts
    try:
        st = os.lstat(path)
    except OSError:
        return not os.path.lexists(path)
    if stat.S_ISDIR(st.st_mode):
        if _is_mount(path, mounts):
            return False
        if st.st_mode & 0o700 != 0o700:
            with contextlib.suppress(OSError):
                os.chmod(path, st.st_mode | 0o700)
        with contextlib.suppress(OSError):
            for entry in os.scandir(path):
                _remove(Path(entry.path), mounts)
        with contextlib.suppress(OSError):
            os.rmdir(path)
    else:
        with contextlib.suppress(OSError):
            path.unlink()
    return not os.path.lexists(path)


def _lock_path(folder: Path) -> Path:
    return folder.with_name(f".{folder.name}.limbmodel-lock")


def _held(lock: Path) -> bool:
    """Whether a run holds the lock file ``lock`` (False if there is none: a killed run's file is not held)."""
    import fcntl

    try:
        fd = os.open(lock, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)  # and with it the shared lock just taken
    return False


class OutputLock:
    """The lock of an output folder: an exclusive ``flock`` on ``.{folder}.limbmodel-lock`` beside it.

    A run writing into a folder conflicts with another run writing into the same folder, into the
    folder holding it (that run swaps this folder with its own set) or into a folder directly inside it
    (this run would swap that folder away): :meth:`acquire` raises
    :class:`~limbmodel.errors.OutputBusyError` in each case. ``parent_locked`` says that this
    process holds the parent's lock itself (a batch holds its root while writing trial folders);
    ``check_inside=False`` leaves the folders inside to their own locks (a batch root, which is
    never swapped). Use as a context manager, or :meth:`acquire` and :meth:`release`.
    """

    def __init__(self, folder: str | os.PathLike[str], parent_locked: bool = False, check_inside: bool = True):
        self.folder = resolve_output(folder)
        self.parent_locked, self.check_inside = parent_locked, check_inside
        self._fd: int | None = None

    def __enter__(self) -> OutputLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def _busy(self, where: Path, lock: Path) -> OutputBusyError:
        return OutputBusyError(
            f"another limbmodel run is writing into '{where}' (lock file '{lock}'); "
            "wait for it to finish or choose another --out"
        )

    def acquire(self) -> None:
        """Take the lock, or raise OutputBusyError (a conflicting run) or OutputError (cannot create it)."""
        import fcntl

        out = self.folder
        if out.exists() and not out.is_dir():
            raise OutputError(f"output '{out}' exists and is not a directory")
        if not out.name:
            raise OutputError(f"output '{out}': the root directory cannot be an output directory")
        lock = _lock_path(out)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise _error("cannot write to output directory", out, e) from e
        mode = _read_only(out.parent)
        if mode is not None:
            e = OSError(errno.EACCES, f"it is {_mode_text(mode)}")
            raise _beside_error(out, e)
        try:
            while True:
                fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    os.close(fd)
                    raise self._busy(out, lock) from None
                try:
                    same = os.stat(lock).st_ino == os.fstat(fd).st_ino
                except FileNotFoundError:
                    same = False
                if same:  # not a lock file that its holder removed while we waited
                    self._fd = fd
                    break
                os.close(fd)
        except OSError as e:
            raise _beside_error(out, e) from e
        self._check_neighbours()

    def _check_neighbours(self) -> None:
        """Release and raise OutputBusyError if a run writes into the parent folder or into one inside."""
        out = self.folder
        parent_lock = _lock_path(out.parent)
        if not self.parent_locked and out.parent.name and _held(parent_lock):
            self.release()
            raise self._busy(out.parent, parent_lock)
        if self.check_inside:
            with contextlib.suppress(OSError):
                for entry in os.scandir(out):
                    if _LOCK_FILE.fullmatch(entry.name) and _held(Path(entry.path)):
                        self.release()
                        inner = out / entry.name[1 : -len(".limbmodel-lock")]
                        raise self._busy(inner, Path(entry.path))

    def release(self) -> None:
        """Remove the lock file and release the lock (nothing if not held)."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.unlink(_lock_path(self.folder))  # still held: no one else can be using it
            os.close(self._fd)
            self._fd = None


class ResultSet:
    """Exclusive, all-or-nothing replacement of the result set in ``out`` (see the module docstring).

    Use as a context manager around the whole run: files go into :attr:`stage`; :meth:`commit`
    swaps them in; leaving the ``with`` block without a commit removes the staging directory and
    leaves ``out`` as it was. ``cleaned`` lists what killed runs had left and was removed;
    ``committed`` says whether the new set is in ``out``. ``parent_locked``: this process holds the
    lock of the folder holding ``out`` (a batch's root).
    """

    def __init__(self, out: str | os.PathLike[str], names: Sequence[str], overwrite: bool, parent_locked: bool = False):
        self.out = resolve_output(out)
        self.names = list(names)
        self.overwrite = overwrite
        self.stage: Path | None = None
        self.cleaned: list[Path] = []
        self.committed = False
        self._lock = OutputLock(self.out, parent_locked=parent_locked)
        self._id = f"{os.getpid()}-{secrets.token_hex(4)}"
        self.in_place = False

    def _beside(self, kind: str, run_id: str) -> Path:
        return self.out.with_name(f".{self.out.name}.limbmodel-{kind}-{run_id}")

    def __enter__(self) -> ResultSet:
        try:
            self._lock.acquire()
            self._recover()
            cwd = Path(os.path.abspath(os.getcwd()))
            self.in_place = self.out.is_dir() and (os.path.ismount(self.out) or self.out in (cwd, *cwd.parents))
            self._check()
            self.stage = self.out / f".limbmodel-stage-{self._id}" if self.in_place else self._beside("stage", self._id)
            try:
                os.mkdir(self.stage)
            except OSError as e:
                self.stage = None  # not ours: mkdir failed
                if self.in_place:
                    raise _error("cannot write to output directory", self.out, e) from e
                raise _beside_error(self.out, e) from e
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self.stage is not None:
            _remove(self.stage)
            self.stage = None
        self._lock.release()

    # --- before the run ---------------------------------------------------------------------------------

    def leftovers(self) -> list[Path]:
        """Staging, ready, old and trash directories that killed runs left beside ``out`` (or inside it)."""
        beside = re.compile(rf"\.{re.escape(self.out.name)}\.limbmodel-({'|'.join(_LEFTOVER_KINDS)})-{_RUN_ID}")
        found = []
        with contextlib.suppress(OSError):
            found += [Path(e.path) for e in os.scandir(self.out.parent) if beside.fullmatch(e.name)]
        with contextlib.suppress(OSError):  # in-place staging directories
            found += [Path(e.path) for e in os.scandir(self.out) if _IN_PLACE_STAGE.fullmatch(e.name)]
        return sorted(found)

    def _recover(self) -> None:
        """Restore a missing ``out`` from a complete leftover (a marked ready set, else an old one); drop the rest.

        Only what was actually removed is listed in :attr:`cleaned`.
        """
        leftovers = self.leftovers()
        if not os.path.lexists(self.out):
            kind = lambda p: p.name.split(".limbmodel-")[1].split("-", 1)[0]  # noqa: E731
            ready = [p for p in leftovers if kind(p) == "ready" and (p / COMPLETE_MARKER).is_file()]
            for candidate in ready or [p for p in leftovers if kind(p) == "old"]:
                try:
                    os.rename(candidate, self.out)
                except OSError as e:
                    raise _error("cannot restore output directory", self.out, e) from e
                with contextlib.suppress(OSError):
                    os.unlink(self.out / COMPLETE_MARKER)
                leftovers.remove(candidate)
                break
        mounts = _mount_points()
        self.cleaned = [p for p in leftovers if _remove(p, mounts)]
        from limbmodel.io.atomic import stale_temporaries

        self.cleaned += [tmp for tmp in stale_temporaries(self.out) if _remove(tmp, mounts)]

    def existing_results(self) -> list[str]:
        """Result files already in ``out`` (planned ones first, in plan order)."""
        if not self.out.is_dir():
            return []
        present = sorted(e.name for e in os.scandir(self.out) if is_result_file(e.name))
        return [n for n in self.names if n in present] + [n for n in present if n not in self.names]

    def _mounts_inside(self) -> list[str]:
        """Mount points inside ``out`` (its own, if it is one, aside)."""
        inside = os.fspath(self.out) + os.sep
        return sorted(m for m in _mount_points() if m.startswith(inside))

    def _refuse_mounts(self) -> None:
        mounts = [] if self.in_place else self._mounts_inside()
        if mounts:
            raise OutputError(
                f"output directory '{self.out}' holds a mount point, '{mounts[0]}': replacing the folder would "
                "move the mounted filesystem out with the old set; unmount it or choose another --out"
            )

    def _check(self) -> None:
        if self.out.exists() and not self.out.is_dir():
            raise OutputError(f"output '{self.out}' exists and is not a directory")
        mode = _read_only(self.out)
        if mode is not None:
            raise OutputError(
                f"output directory '{self.out}' is {_mode_text(mode)}; make it writable or choose another --out"
            )
        self._refuse_mounts()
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
                self._refuse_mounts()  # one may have been mounted during the run
                st = os.stat(self.out)
                for entry in os.scandir(self.out):
                    if not is_result_file(entry.name) and not _is_internal(entry.name):
                        _link_tree(Path(entry.path), self.stage / entry.name, st.st_dev)
                with contextlib.suppress(OSError):  # the new folder keeps the old one's mode and owner
                    os.chmod(self.stage, st.st_mode & 0o7777)
                    os.chown(self.stage, st.st_uid, st.st_gid)
            _write_marker(self.stage)
            _test_point("staged")
            ready = self._beside("ready", self._id)
            os.rename(self.stage, ready)
            self.stage = None
            _test_point("ready")
            previous = None
            if not self.out.exists():
                os.rename(ready, self.out)
            elif _renameat2(ready, self.out, _RENAME_EXCHANGE):
                previous = ready
            else:
                previous = self._beside("old", self._id)
                os.rename(self.out, previous)
                os.rename(ready, self.out)
            self.committed = True
            _test_point("swapped")
            with contextlib.suppress(OSError):
                os.unlink(self.out / COMPLETE_MARKER)
            if previous is not None:  # the old set: never restorable once its removal starts
                trash = self._beside("trash", self._id)
                os.rename(previous, trash)
                _test_point("trash")
                self._carry_late_entries(trash)
                _remove(trash)
            _fsync_dir(self.out)
            _fsync_dir(self.out.parent)
        except OSError as e:
            if self.committed:  # the new set is in place; only the old one's removal failed
                return [self.out / n for n in self.names]
            raise _error("cannot replace the results in", self.out, e) from e
        return [self.out / n for n in self.names]

    def _commit_in_place(self) -> list[Path]:
        """Move the staged files into ``out`` one by one, then drop old result files not in the new set."""
        assert self.stage is not None
        try:
            _fsync_dir(self.stage)
            for name in os.listdir(self.stage):
                os.replace(self.stage / name, self.out / name)
            self.committed = True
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
            if not is_result_file(entry.name) and not _is_internal(entry.name) and not (self.out / entry.name).exists():
                with contextlib.suppress(OSError):
                    os.rename(entry.path, self.out / entry.name)
