"""Read a trial input file (docs/guide/trials.md) into SI arrays.

This module imports NumPy but not Pinocchio, so checking a trial is quick.

Units live in the column names and are converted to SI here, at the file boundary only.

Row numbering: every ``row`` in a :class:`~limbmodel.errors.TrialFormatError` is the line
number of the file as an editor shows it, counting from 1: the header is row 1 (when it is
the first line) and the first data row is row 2. Blank lines are skipped but still counted.
A data row must be one line: a quote left open at its end is refused, naming that line and the
column where the quote opens, rather than read on into the following rows.
"""

from __future__ import annotations

import csv
import math
import os
import stat
from array import array
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

import numpy as np

from limbmodel.errors import TrialFormatError
from limbmodel.names import COORDINATES, INPUTS, TRANSLATIONS

if TYPE_CHECKING:
    from hashlib import _Hash

DEFAULT_R1Z_TOLERANCE_M = 1e-3
"""Largest spread (max − min) of r1z, a constant of the set-up measured with jitter, accepted by default, m."""

_LENGTH = {"mm": 1e-3, "m": 1.0}
_ANGLE = {"deg": math.pi / 180.0, "rad": 1.0}
TRIAL_QUANTITIES: dict[str, dict[str, float]] = {
    "t": {"s": 1.0},
    "r1x": _LENGTH,
    "r1y": _LENGTH,
    "r1z": _LENGTH,
    "theta11": _ANGLE,
    **{f"Fd{a}": {"N": 1.0} for a in "xyz"},
    **{f"Td{a}": {"Nm": 1.0} for a in "xyz"},
}
"""Required trial columns of a robot trial: quantity -> {accepted unit suffix: factor to SI}."""

COORDINATE_UNITS: dict[str, dict[str, float]] = {c: _LENGTH if c in TRANSLATIONS else _ANGLE for c in COORDINATES}
"""Each of the 15 coordinates an input column may carry -> {accepted unit suffix: factor to SI}: named as in
displacement.csv (``theta7_deg``, ``hD_mm``, ``r1x_mm``), or in SI (``theta7_rad``, ``hD_m``)."""

_QUANTITIES = TRIAL_QUANTITIES | COORDINATE_UNITS
_NOT_INPUTS = tuple(q for q in TRIAL_QUANTITIES if q not in INPUTS)
"""The columns every trial needs whatever its inputs: t, r1z (the plane height) and the loads."""


def _spelled(quantity: str) -> str:
    """The accepted column names of a quantity, e.g. 'r1x_mm|r1x_m'."""
    return "|".join(f"{quantity}_{unit}" for unit in _QUANTITIES[quantity])


_EXPECTED = ", ".join(_spelled(q) for q in TRIAL_QUANTITIES)


@dataclass(frozen=True, eq=False)
class Trial:
    """One trial in SI, one row per sample (read-only arrays when made by `read_trial`).

    Attributes
    ----------
    path
        The file it was read from (None for a trial built in memory).
    t_s
        (N,) time, s.
    r1_m
        (N, 3) wrist position J_E in frame 0, m.
    theta11_rad
        (N,) forearm angle θ11, rad.
    Fd_N
        (N, 3) robot force on the wrist, frame 0, N.
    Td7_Nm
        (N, 3) robot torque on the wrist in frame-7 components, N·m.
    units
        Each quantity -> the unit its column had in the file (``{'r1x': 'mm', 'theta11': 'deg', ...}``; empty for a
        trial built in memory).
    input_names
        The 3 coordinates the trial carries as its displacement inputs (default the robot's r1x, r1y, θ11).
    input_values
        (N, 3) their values, m or rad, for a trial with other inputs than the robot's (None: the robot's, taken
        from ``r1_m`` and ``theta11_rad``). There ``r1_m`` still holds r1z; its r1x, r1y and ``theta11_rad``
        are NaN unless among the inputs.
    """

    path: Path | None
    t_s: np.ndarray
    r1_m: np.ndarray
    theta11_rad: np.ndarray
    Fd_N: np.ndarray
    Td7_Nm: np.ndarray
    units: Mapping[str, str] = field(default_factory=dict)
    input_names: tuple[str, str, str] = INPUTS
    input_values: np.ndarray | None = None

    def __repr__(self) -> str:
        name = self.path.name if self.path is not None else "in memory"
        span = f", t = {self.t_s[0]:g}..{self.t_s[-1]:g} s" if len(self) else ""
        inputs = f", inputs {', '.join(self.input_names)}" if self.input_values is not None else ""
        return f"Trial({name!r}, {len(self)} frames{span}, r1z = {self.r1z_m * 1e3:g} mm{inputs})"

    @property
    def inputs(self) -> np.ndarray:
        """(N, 3) displacement inputs, the coordinates ``input_names`` (m or rad): by default [r1x, r1y, theta11]."""
        if self.input_values is not None:
            return self.input_values
        return np.column_stack([self.r1_m[:, 0], self.r1_m[:, 1], self.theta11_rad])

    @property
    def r1z_m(self) -> float:
        """The constant height of the robot plane: the median of the column's values, m (NaN if it has none)."""
        z = self.r1_m[:, 2]
        z = z[np.isfinite(z)]
        return float(np.median(z)) if z.size else math.nan

    def __len__(self) -> int:
        return len(self.t_s)


MAX_TRIAL_BYTES = 1 << 30
"""Largest trial file read, bytes (1 GiB, about 7 million rows); counted while reading."""

MAX_LINE_BYTES = 1 << 20
"""Longest line of a trial file, bytes (1 MiB): a longer one is not a trial row."""

THETA11_LIMIT_RAD = 4.0 * math.pi
"""Largest |theta11| accepted, rad (720 deg: two turns of the forearm either way); the same bound holds for any
angle input (theta7_rad ...)."""

R1_LIMIT_M = 10.0
"""Largest |r1x|, |r1y|, |r1z| accepted from a column in metres, m: no wrist is 10 m from the shoulder, so such
values are millimetres under an ``_m`` name (the error says so)."""

_UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")
_DELIMITERS = {";": "';'", "\t": "a tab", "|": "'|'"}


def _open_regular(path: Path) -> BinaryIO:
    """The file opened for binary reading, or a TrialFormatError if it is not a regular file.

    FIFOs, sockets and devices are refused from ``stat`` alone, and the file is opened with
    O_NONBLOCK and checked again with ``fstat``, so a FIFO swapped in meanwhile cannot hang the open.
    """
    try:
        st = os.stat(path)
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError
        if not stat.S_ISREG(st.st_mode):
            raise TrialFormatError(path, f"is a {_file_kind(st.st_mode)}, not a regular trial file")
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise TrialFormatError(path, "no such file") from None
    except IsADirectoryError:
        raise TrialFormatError(path, "is a directory, not a trial file") from None
    except OSError as e:
        raise TrialFormatError(path, f"cannot read the file: {e.strerror or e}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise TrialFormatError(path, f"is a {_file_kind(mode)}, not a regular trial file")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def _file_kind(mode: int) -> str:
    for test, kind in ((stat.S_ISFIFO, "FIFO"), (stat.S_ISCHR, "character device"), (stat.S_ISBLK, "block device")):
        if test(mode):
            return kind
    return "socket" if stat.S_ISSOCK(mode) else "special file"


def _text_lines(path: Path, f: BinaryIO, digest: _Hash | None = None) -> Iterator[str]:
    """The file's lines as text (UTF-8, optional BOM, line ends kept), checked while reading.

    ``digest`` (if given) is updated with every byte read.

    Raises a TrialFormatError for a NUL byte, invalid UTF-8, a line over MAX_LINE_BYTES or a file
    over MAX_TRIAL_BYTES, naming the line. Only one line is held at a time.
    """
    total, line_no = 0, 0
    while True:
        raw = f.readline(MAX_LINE_BYTES + 1)
        if not raw:
            return
        if digest is not None:
            digest.update(raw)
        line_no += 1
        total += len(raw)
        if line_no == 1 and raw.startswith(_UTF16_BOMS):
            raise TrialFormatError(
                path, "UTF-16 text (it starts with a UTF-16 byte-order mark); save it as UTF-8", row=line_no
            )
        if len(raw) > MAX_LINE_BYTES:
            raise TrialFormatError(path, f"line longer than {MAX_LINE_BYTES} bytes: not a trial row", row=line_no)
        if total > MAX_TRIAL_BYTES:
            raise TrialFormatError(path, f"file larger than {MAX_TRIAL_BYTES} bytes", row=line_no)
        if b"\x00" in raw:
            if 2 * raw.count(0) >= len(raw) - 2:  # ASCII as UTF-16: every other byte is NUL
                raise TrialFormatError(
                    path, "UTF-16 text (NUL bytes between the characters); save it as UTF-8", line_no
                )
            raise TrialFormatError(path, "binary data (NUL byte), not CSV text", row=line_no)
        try:
            text = raw.decode("utf-8-sig" if line_no == 1 else "utf-8")
        except UnicodeDecodeError as e:
            raise TrialFormatError(path, f"not UTF-8 text (byte 0x{raw[e.start]:02x})", row=line_no) from None
        yield text


def _parse_header(
    path: Path, names: list[str], line: int, inputs: Iterable[str] | str | None = None
) -> tuple[dict[str, tuple[int, str, float]], tuple[str, str, str]]:
    """(each column read -> (field index, column name, factor to SI), the 3 input coordinates).

    The columns are in the row layout of :func:`_read_values`: TRIAL_QUANTITIES order for the robot's inputs,
    else t, the 3 inputs, r1z, the loads. The inputs are ``inputs`` if given, else the file's coordinate
    columns, which must then be exactly 3 (:func:`_choose_inputs`).
    """
    _check_layout(path, names, line)
    if all(_is_number(n) for n in names):
        raise TrialFormatError(path, f"no header: the first row holds numbers; expected columns {_EXPECTED}", row=line)
    found: dict[str, tuple[int, str, float]] = {}
    seen: set[str] = set()
    for i, name in enumerate(names):
        if not name:
            raise TrialFormatError(path, f"empty column name (field {i + 1} of the header)", row=line)
        if not name.isprintable():
            raise TrialFormatError(path, f"unprintable column name {name[:40]!r} (field {i + 1})", row=line)
        if name in seen:
            raise TrialFormatError(path, "duplicate column", row=line, column=name)
        seen.add(name)
        quantity, _, unit = name.rpartition("_")
        if name in _QUANTITIES:
            quantity, unit = name, ""
        if quantity not in _QUANTITIES:
            continue  # an extra column: ignored
        units = _QUANTITIES[quantity]
        if unit not in units:
            what = f"unknown unit '{unit}'" if unit else "no unit"
            raise TrialFormatError(path, f"{what}; accepted: {_spelled(quantity).replace('|', ', ')}", line, name)
        if quantity in found:
            raise TrialFormatError(path, f"duplicate column: {found[quantity][1]} is already there", line, name)
        found[quantity] = (i, name, units[unit])
    chosen = _choose_inputs(path, found, line, inputs)
    missing = [_spelled(q) for q in TRIAL_QUANTITIES if q not in found and (q in _NOT_INPUTS or chosen is None)]
    if missing:
        raise TrialFormatError(path, f"missing column {', '.join(missing)}; expected columns {_EXPECTED}", row=line)
    assert chosen is not None
    if chosen == INPUTS:
        return {q: found[q] for q in TRIAL_QUANTITIES}, chosen
    return {q: found[q] for q in ("t", *chosen, *_NOT_INPUTS[1:])}, chosen


def _choose_inputs(
    path: Path, found: Mapping[str, object], line: int, inputs: Iterable[str] | str | None
) -> tuple[str, str, str] | None:
    """The trial's 3 input coordinates among the coordinate columns ``found`` (None: the robot's inputs are
    incomplete, for the missing-column error), in the robot's order r1x, r1y, θ11 for those, else in the
    paper's order (or in the order of ``inputs`` if given); a TrialFormatError for a file whose inputs are
    ambiguous (more than 3 coordinate columns, not all of the robot's, and no ``inputs``), too few or a set that
    is not 3 coordinates. A file with all of the robot's inputs is the robot's trial, as before other inputs
    were read: its other coordinate columns are ignored unless ``inputs`` names another set."""
    candidates = [c for c in COORDINATES if c in found]
    spelled = ", ".join(str(found[c][1]) for c in candidates) or "none"  # type: ignore[index]
    hint = ("name any 3 of the 15 coordinates, unit-suffixed like displacement.csv's columns (theta7_deg, hD_mm, "
            "r1x_mm), or the robot's r1x, r1y, theta11")  # fmt: skip
    if inputs is not None:
        from limbmodel.errors import LimbModelError
        from limbmodel.physics.kinematics import validate_coordinate_set  # loaded only for a set named here

        try:
            chosen = validate_coordinate_set(inputs, "the inputs (--inputs)")
        except LimbModelError as e:
            raise TrialFormatError(path, f"{e}; {hint}", row=line) from None
        absent = [_spelled(c) for c in chosen if c not in found]
        if absent:
            raise TrialFormatError(
                path, f"missing input column {', '.join(absent)} (--inputs {','.join(chosen)}); the file's "
                f"coordinate columns: {spelled}", row=line,
            )  # fmt: skip
        return INPUTS if set(chosen) == set(INPUTS) else chosen
    if len(candidates) > 3 and set(INPUTS) <= set(candidates):
        return INPUTS  # the robot's trial, with output-like columns beside (ignored, as they always were)
    if len(candidates) > 3:
        raise TrialFormatError(
            path, f"ambiguous inputs: {len(candidates)} coordinate columns ({spelled}); name the 3 that are the "
            "displacement's inputs with --inputs a,b,c (e.g. --inputs " + ",".join(candidates[:3]) + "; in Python "
            "read_trial(path, inputs=(...)))", row=line,
        )  # fmt: skip
    if len(candidates) < 3 and set(candidates) <= set(INPUTS):
        return None  # the robot's inputs, incomplete: the missing-column error names them
    if len(candidates) < 3:
        raise TrialFormatError(
            path, f"too few input columns: {len(candidates)} coordinate column(s) ({spelled}); a trial needs 3 "
            f"inputs: {hint}", row=line,
        )  # fmt: skip
    return INPUTS if set(candidates) == set(INPUTS) else tuple(candidates)  # type: ignore[return-value]


def _check_layout(path: Path, names: list[str], line: int) -> None:
    """A TrialFormatError that names the likely mistake for a header that is a comment, an Excel ``sep=`` line,
    or a single field split by another delimiter."""
    _check_comment(path, names, line, header=True)
    first = names[0]
    if first.lower().startswith("sep="):
        # 'sep=,' is split by the comma itself; 'sep=\t' arrives stripped of its tab
        delimiter = first[4:] or ("," if len(names) > 1 else "\t")
        if delimiter == ",":
            raise TrialFormatError(path, "'sep=,' is Excel's delimiter line, not the header: remove that line", line)
        shown = _DELIMITERS.get(delimiter, repr(delimiter))
        line_text = "sep=" + ("\\t" if delimiter == "\t" else delimiter)
        raise TrialFormatError(
            path, f"Excel's '{line_text}' line: this file seems to use {shown} as the delimiter; limbmodel reads "
            "comma-separated files (save as CSV with ',' between the fields and no 'sep=' line)", line,
        )  # fmt: skip
    if len(names) == 1:
        for delimiter, shown in _DELIMITERS.items():
            if delimiter in first:
                raise TrialFormatError(
                    path, f"this file seems to use {shown} as the delimiter; limbmodel reads comma-separated files "
                    "(save as CSV with ',' between the fields)", line,
                )  # fmt: skip


def _check_comment(path: Path, fields: list[str], line: int, header: bool = False) -> None:
    """A TrialFormatError naming a comment line (first field starting with '#')."""
    if fields and fields[0].startswith("#"):
        text = ",".join(fields)
        shown = text if len(text) <= 40 else text[:37] + "..."
        where = " (the header must be the first line)" if header else ""
        raise TrialFormatError(
            path, f"comment line {shown!r}: limbmodel does not skip comments; remove it{where}", line
        )


def _is_number(text: str) -> bool:
    """Whether ``text`` parses as a float."""
    try:
        float(text)
    except ValueError:
        return False
    return True


def _parse_value(path: Path, text: str, line: int, column: str, missing_ok: bool = False) -> float:
    """A finite float, or a TrialFormatError naming the row and column; with ``missing_ok``, an empty or NaN
    cell is NaN (a missing value, flagged frame by frame by the conditioning)."""
    if not text:
        if missing_ok:
            return math.nan
        raise TrialFormatError(path, "empty value", line, column)
    try:
        value = float(text)
    except ValueError:
        raise TrialFormatError(path, f"not a number: {text[:40]!r}", line, column) from None
    if math.isnan(value):
        if missing_ok:
            return math.nan
        raise TrialFormatError(path, "value is NaN", line, column)
    if math.isinf(value):
        raise TrialFormatError(path, "value is infinite", line, column)
    return value


def read_trial(
    path: str | os.PathLike[str],
    digest: _Hash | None = None,
    r1z_tolerance_m: float | None = None,
    inputs: Iterable[str] | str | None = None,
) -> Trial:
    """Read a trial CSV (docs/guide/trials.md) and convert it to SI.

    Column order is free, extra columns are ignored, whitespace around names and values is tolerated. An empty
    or NaN cell of any other column than the time is a missing value: NaN in the arrays, flagged by the
    conditioning (:mod:`limbmodel.signal`). The file is streamed: memory grows by 88 bytes per row, not with
    its text.

    Parameters
    ----------
    path
        The trial CSV file.
    digest
        A ``hashlib`` object, optional, updated with the exact bytes read: after a successful read, the whole
        file as it was read (run.json records its SHA-256).
    r1z_tolerance_m
        If given, an r1z whose spread exceeds it (m) is refused here ([`check_r1z`][limbmodel.io.trial.check_r1z];
        the analysis checks it anyway, with its own tolerance).
    inputs
        The 3 coordinates that are the displacement's inputs (a tuple or ``"theta7,r1x,r1y"``; command line:
        ``--inputs``), needed only where the file has more than 3 coordinate columns. None: the file's 3
        coordinate columns (docs/guide/trials.md, "Other inputs than the robot's").

    Returns
    -------
    Trial
        Time (s), wrist position r1 (m), θ11 (rad), the robot force (N, frame 0) and torque (N·m, frame 7).

    Raises
    ------
    TrialFormatError
        For any bad input, naming the file, the row (file line number, header = 1) and the column: among
        them a file that is not a regular file (FIFO, device), larger than MAX_TRIAL_BYTES, |theta11|
        beyond THETA11_LIMIT_RAD, and a column without a single value.
    """
    path = Path(path)
    with _open_regular(path) as f:
        values, units, chosen = _read_values(path, _records(path, _text_lines(path, f, digest)), inputs)
    a = np.frombuffer(values, dtype=float).reshape(-1, len(TRIAL_QUANTITIES))
    a.setflags(write=False)
    if chosen == INPUTS:
        trial = Trial(path, a[:, 0], a[:, 1:4], a[:, 4], a[:, 5:8], a[:, 8:11], units=units)
    else:  # layout t, the 3 inputs, r1z, the loads; r1x, r1y, theta11 copied from the inputs if among them
        nan = np.full(len(a), np.nan)
        column = {c: a[:, 1 + k] for k, c in enumerate(chosen)}
        r1 = np.column_stack([column.get("r1x", nan), column.get("r1y", nan), a[:, 4]])
        theta11 = column.get("theta11", nan).copy()
        for b in (r1, theta11):
            b.setflags(write=False)
        trial = Trial(path, a[:, 0], r1, theta11, a[:, 5:8], a[:, 8:11], units=units, input_names=chosen,
                      input_values=a[:, 1:4])  # fmt: skip
    if r1z_tolerance_m is not None:
        check_r1z(trial, r1z_tolerance_m)
    return trial


def _read_values(
    path: Path, lines: Iterator[tuple[int, list[str]]], inputs: Iterable[str] | str | None = None
) -> tuple[array, dict[str, str], tuple[str, str, str]]:
    """The data rows in SI, in the layout of :func:`_parse_header`, as one flat array of doubles (8 bytes a
    value); the columns' units; the 3 input coordinates."""
    first = next(lines, None)
    if first is None:
        raise TrialFormatError(path, "empty file: no header, no data")
    header_line, header = first
    columns, chosen = _parse_header(path, header, header_line, inputs)
    names = [name for _, name, _ in columns.values()]
    units = {q: name[len(q) + 1 :] for q, (_, name, _) in columns.items()}
    metres = [i for i, q in enumerate(columns) if q.startswith("r1") and units[q] == "m"]
    angles = [(i, q) for i, q in enumerate(columns) if q in COORDINATE_UNITS and q not in TRANSLATIONS]
    fast = [(i, factor) for i, _, factor in columns.values()]
    values = array("d")
    previous: list[float] = []
    for line, fields in lines:
        _check_comment(path, fields, line)
        if len(fields) != len(header):
            raise TrialFormatError(path, f"{len(fields)} fields, but the header has {len(header)}", row=line)
        try:  # the common case at C speed; any doubt goes through _parse_value, which names the problem
            row = [float(fields[i]) * factor for i, factor in fast]
            clean = all(map(math.isfinite, row))
        except ValueError:
            clean = False
        if not clean:  # every column but the time may hold a missing value
            row = [
                _parse_value(path, fields[i], line, name, missing_ok=k > 0) * factor
                for k, (i, name, factor) in enumerate(columns.values())
            ]
        for i, q in angles:
            if abs(row[i]) > THETA11_LIMIT_RAD:
                message = f"|{q}| = {math.degrees(abs(row[i])):.6g} deg is beyond the 720 deg bound"
                if units[q] == "rad":
                    message += f" ({abs(row[i]):.6g} rad): {q}_rad values look like degrees; did you mean {q}_deg?"
                raise TrialFormatError(path, message, line, names[i])
        for i in metres:
            if abs(row[i]) > R1_LIMIT_M:
                q = names[i][:-2]
                message = (
                    f"|{q}| = {abs(row[i]):.6g} m is beyond {R1_LIMIT_M:g} m from the shoulder: {names[i]} values "
                    f"look like millimetres; did you mean {q}_mm?"
                )
                raise TrialFormatError(path, message, line, names[i])
        if previous:
            _check_time(path, row, previous, line, names)
        values.extend(row)
        previous = row
    if not previous:
        raise TrialFormatError(path, "no data rows after the header")
    a = np.frombuffer(values, dtype=float).reshape(-1, len(TRIAL_QUANTITIES))
    for j in np.flatnonzero(np.isnan(a).all(axis=0)):
        raise TrialFormatError(path, "every value of the column is missing", column=names[j])
    return values, units, chosen


def _records(path: Path, lines: Iterable[str]) -> Iterator[tuple[int, list[str]]]:
    """(file line where it starts, stripped fields) of each non-blank CSV record of ``lines``.

    The CSV is read strictly, so that a stray quote cannot silently merge or truncate rows: a data record must
    end on the line it starts on (a quoted field left open there is refused, naming the line and the column
    where the quote opens), and a closing quote must be followed by ',' or the line end. Only the header may
    hold a quoted line break (it is then refused as an unprintable column name).
    """
    header: list[str] | None = None
    pending: tuple[int, str] | None = None  # (line number, text) of a line whose record has not ended yet

    def feed() -> Iterator[str]:
        nonlocal pending
        for number, text in enumerate(lines, start=1):
            if pending is not None and header is not None:
                raise _open_quote_error(path, *pending, header)
            if pending is None:
                pending = (number, text)
            yield text

    reader = csv.reader(feed(), strict=True, skipinitialspace=True)
    try:
        for fields in reader:
            start = pending[0] if pending is not None else reader.line_num  # pending: set by the record's first line
            pending = None
            fields = [f.strip() for f in fields]
            if fields not in ([], [""]):
                if header is None:
                    header = fields
                yield start, fields
    except csv.Error as e:
        number, text = pending if pending is not None else (reader.line_num, "")
        if "unexpected end of data" in str(e):
            raise _open_quote_error(path, number, text, header or []) from None
        if "expected after" in str(e):
            raise TrialFormatError(
                path, "malformed CSV: text after the closing quote of a quoted field (a quoted value must be "
                "followed by ',' or the end of the line)", row=number,
            ) from None  # fmt: skip
        if "new-line character" in str(e):
            what = "a carriage return (CR) inside the line"
            if text.rstrip("\r\n").count("\r") > 1:
                what = "lines that end in a carriage return alone (old Mac line ends): save it with LF or CRLF ends"
            raise TrialFormatError(path, f"malformed CSV: {what}", row=number) from None
        raise TrialFormatError(path, f"malformed CSV: {e}", row=number) from None


def _open_quote_error(path: Path, line: int, text: str, header: list[str]) -> TrialFormatError:
    """The error for a record that line ``line`` (``text``) starts and does not end: a quote it leaves open."""
    field, in_quotes, at_start, opened = 0, False, True, 0
    for ch in text.rstrip("\r\n"):
        if in_quotes:
            in_quotes = ch != '"'  # a doubled quote closes and at once reopens: same state
        elif ch == ",":
            field, at_start = field + 1, True
        elif ch == '"' and at_start:
            in_quotes, opened = True, field
        elif not ch.isspace():
            at_start = False
    column = header[opened] if opened < len(header) else None
    where = "" if column is not None else f" (field {opened + 1})"
    return TrialFormatError(
        path, f"unclosed quote: the quoted field{where} that opens on this line does not close on it; a trial row "
        "is one line, and the rows after it would be read into this field; remove the stray '\"' or close it",
        line, column,
    )  # fmt: skip


def _check_time(path: Path, row: list[float], previous: list[float], line: int, names: list[str]) -> None:
    """Time strictly increases (rows in SI, TRIAL_QUANTITIES order)."""
    t = row[0]
    if not t > previous[0]:
        raise TrialFormatError(
            path, f"time {t!r} s does not increase (previous row: {previous[0]!r} s)", line, names[0]
        )


def check_r1z(trial: Trial, tolerance_m: float = DEFAULT_R1Z_TOLERANCE_M) -> tuple[float, float]:
    """(r1z used, m: the median; its spread max − min, m) if the spread is within ``tolerance_m``.

    Beyond it, a :class:`~limbmodel.errors.TrialFormatError` (a trial read from a file: naming the row of the
    value farthest from the median) or an :class:`~limbmodel.errors.InvalidParameterError` (in memory), with
    the spread in the column's own unit.
    """
    from limbmodel.errors import InvalidParameterError

    z = np.asarray(trial.r1_m[:, 2], dtype=float)
    finite = np.isfinite(z)
    if not finite.any():
        raise InvalidParameterError("r1z has no value: every sample is missing")
    median = float(np.median(z[finite]))
    spread = float(np.ptp(z[finite]))
    if not spread <= tolerance_m:
        unit = trial.units.get("r1z", "m")
        scale = 1e3 if unit == "mm" else 1.0
        worst = int(np.nanargmax(np.abs(z - median)))
        message = (
            f"r1z, a constant of the set-up, varies by {spread * scale:.6g} {unit} over the trial (from "
            f"{np.nanmin(z) * scale:.6g} to {np.nanmax(z) * scale:.6g} {unit}), beyond the tolerance of "
            f"{tolerance_m * scale:.6g} {unit}; raise it with --r1z-tolerance-mm (r1z_tolerance_m) if that is jitter"
        )
        if trial.path is not None:
            raise TrialFormatError(trial.path, message, column=f"r1z_{unit}")
        raise InvalidParameterError(message + f" (frame {worst}, counted from 0, is the farthest from the median)")
    return median, spread


METRES_UNDER_MM = 5e-3
"""Wrist coordinates all within this (m) of the shoulder under ``_mm`` names look like metres: no arm folds so far."""

WRIST_MOVES_M = 0.02
"""A wrist path longer than this (m, tens of millimetres) with θ11 all within ±2π under ``_deg`` makes θ11 look
like radians: a real forearm turns by degrees as the wrist moves."""


def unit_hints(trial: Trial, most_failed: bool = False) -> list[str]:
    """Likely unit mistakes in a trial that still solves (values plausible in another unit), naming the column.

    The unambiguous cases (``_m`` values beyond :data:`R1_LIMIT_M`, ``_rad`` values beyond
    :data:`THETA11_LIMIT_RAD`) are already refused by :func:`read_trial`. Hinted, whatever the frames' status,
    for the trial's inputs (:attr:`Trial.input_names`): r1x, r1y under ``_mm`` all within
    :data:`METRES_UNDER_MM` of the shoulder (metres); an angle (theta11, theta7, ...) under ``_rad`` beyond 2π
    (degrees); an angle under ``_deg`` all within ±2π deg while the wrist moves by more than
    :data:`WRIST_MOVES_M` (r1x, r1y among the inputs), or when ``most_failed`` (most frames' displacement
    failed): radians. Missing values (NaN) are ignored.
    """
    hints: list[str] = []
    u = trial.units
    x = np.asarray(trial.inputs, dtype=float)
    names = trial.input_names
    if not u:
        return hints
    wrist = [k for k, c in enumerate(names) if c in ("r1x", "r1y")]
    mm = [k for k in wrist if u.get(names[k]) == "mm" and np.isfinite(x[:, k]).any()]
    if mm and len(mm) == len(wrist):
        r_mm = float(np.nanmax(np.abs(x[:, mm]))) * 1e3
        if r_mm < METRES_UNDER_MM * 1e3:
            given = ", ".join(f"{names[k]}_mm" for k in mm)
            meant = ", ".join(f"{names[k]}_m" for k in mm)
            hints.append(f"{given} values look like metres (all within {r_mm:.3g} mm); did you mean {meant}?")
    path_m = 0.0
    if len(wrist) == 2:
        r1 = x[:, wrist]
        finite = np.isfinite(r1).all(axis=1)
        path_m = float(np.linalg.norm(np.ptp(r1[finite], axis=0))) if finite.any() else 0.0
    for k, c in enumerate(names):
        if c in TRANSLATIONS or not np.isfinite(x[:, k]).any():
            continue
        th_max = float(np.nanmax(np.abs(x[:, k])))
        if u.get(c) == "rad" and th_max > 2.0 * math.pi:
            hints.append(f"{c}_rad values look like degrees (up to {th_max:.4g}); did you mean {c}_deg?")
        if u.get(c) == "deg" and math.degrees(th_max) <= 2.0 * math.pi and (path_m > WRIST_MOVES_M or most_failed):
            moving = f" while the wrist moves by {path_m * 1e3:.0f} mm" if path_m > WRIST_MOVES_M else ""
            hints.append(f"{c}_deg values look like radians (all within {math.degrees(th_max):.3g}{moving}); did "
                         f"you mean {c}_rad?")  # fmt: skip
    return hints
