"""One exception tree: every error limbmodel raises is a :class:`LimbModelError`."""

from __future__ import annotations

from collections.abc import Iterable


class LimbModelError(Exception):
    """Base class of every error raised by limbmodel."""


class TrialFormatError(LimbModelError, ValueError):
    """A trial file that cannot be read: names the file, the row and the column."""

    def __init__(self, path: str, message: str, row: int | None = None, column: str | None = None):
        self.path, self.row, self.column = str(path), row, column
        where = self.path
        if row is not None:
            where += f", row {row}"
        if column is not None:
            where += f", column '{column}'"
        super().__init__(f"{where}: {message}")


class UnknownCoordinateError(LimbModelError, ValueError):
    """A coordinate name that the model does not have; lists the valid names."""

    def __init__(self, name: str, valid: Iterable[str]):
        self.name, self.valid = name, tuple(valid)
        super().__init__(f"unknown coordinate '{name}'; valid coordinates are: {', '.join(self.valid)}")


class InvalidParameterError(LimbModelError, ValueError):
    """An analysis parameter outside its valid range (weights, load scale, actuator set...)."""


class OutputError(LimbModelError, OSError):
    """A result file or directory that cannot be written."""


class SubjectFormatError(LimbModelError, ValueError):
    """A subject file that cannot be read: names the file and, where there is one, the key."""

    def __init__(self, path: str, message: str, key: str | None = None):
        self.path, self.key = str(path), key
        where = self.path if key is None else f"{self.path}, key '{key}'"
        super().__init__(f"{where}: {message}")


class OutputBusyError(LimbModelError):
    """Another run holds the lock on the output directory: nothing was changed."""


class ResultsExistError(LimbModelError):
    """The output directory already holds result files and replacing them was not asked for."""


class MissingDependencyError(LimbModelError, ImportError):
    """An optional dependency that a call needs is not installed; the message gives the install command."""


class KernelMismatchError(LimbModelError, ImportError):
    """The compiled kernel was built against another Pinocchio than the one installed; says how to rebuild."""


class ShapeError(InvalidParameterError):
    """An array argument of the wrong shape, size or element type: names the argument and the shape it must have."""


class MuscleFormatError(LimbModelError, ValueError):
    """A muscle set file that cannot be read: names the file and, where there are, the muscle and the key."""

    def __init__(self, path: str, message: str, muscle: str | None = None, key: str | None = None):
        self.path, self.muscle, self.key = str(path), muscle, key
        where = self.path
        if muscle is not None:
            where += f", muscle '{muscle}'"
        if key is not None:
            where += f", key '{key}'"
        super().__init__(f"{where}: {message}")
