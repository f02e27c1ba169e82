"""Subject files: one person's body mass, segment fractions and bone geometry, in TOML.

Every key is optional; an omitted key keeps the paper's value (:data:`limbmodel.model.params.PAPER`)::

    mass_kg = 62.0                  # body mass (paper: 75)
    upper_arm_mass_fraction = 0.028 # of body mass
    forearm_mass_fraction = 0.016   # of body mass
    radius_mass_share = 0.5         # share of the forearm mass carried by the radius (the rest: ulna)
    upper_arm_scale = 0.95          # multiplies r3_AB, r3_AC, r3_2m
    forearm_scale = 1.04            # multiplies r7_BD, r7_BE, r7_3m, r15_CD, r15_4m
    gravity_m_s2 = 9.81
    [points_mm]                     # explicit bone vectors (mm, in their bone frame), taken as given
    r3_AB = [23.85, 25.19, -297.21]

Valid values (:data:`RANGES`): 0 < mass_kg <= 1000; each fraction and share strictly between 0 and 1; each
scale 0 < s <= 10; 0 <= gravity_m_s2 <= 1000; every ``[points_mm]`` component within ±10 000 mm. Anything else
(a string, a boolean, NaN, inf, an integer too large for a float, a vector of another length) is a
:class:`~limbmodel.errors.SubjectFormatError` naming the key and its valid range.

The elbow axis R_3_4 follows from the resulting ³r_AB − ³r_AC, and the URDF's inertias from the
resulting bone lengths (:attr:`LimbParameters.segment_lengths_m`).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from limbmodel.errors import SubjectFormatError
from limbmodel.model.params import MM, PAPER, LimbParameters

UPPER_ARM_POINTS = ("r3_AB", "r3_AC", "r3_2m")
FOREARM_POINTS = ("r7_BD", "r7_BE", "r7_3m", "r15_CD", "r15_4m")
POINTS = UPPER_ARM_POINTS + FOREARM_POINTS
"""The names of the ``[points_mm]`` table: the bone vectors of docs/conventions.md, in their bone frame."""

POINTS_TABLE = "points_mm"


@dataclass(frozen=True)
class ValueRange:
    """The valid values of a subject key: from ``low`` to ``high``, each end open (excluded) or not."""

    low: float
    high: float
    low_open: bool
    high_open: bool
    unit: str = ""

    def __contains__(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def describe(self, key: str) -> str:
        """E.g. '0 < mass_kg <= 1000 kg'."""
        unit = f" {self.unit}" if self.unit else ""
        low, high = "<" if self.low_open else "<=", "<" if self.high_open else "<="
        return f"{self.low:g} {low} {key} {high} {self.high:g}{unit}"


MAX_MASS_KG = 1000.0
"""Largest body mass accepted, kg (the heaviest people recorded weighed about 600 kg)."""
MAX_SCALE = 10.0
"""Largest bone scale factor accepted (a 3 m humerus)."""
MAX_GRAVITY_M_S2 = 1000.0
"""Largest gravity accepted, m/s² (about 100 g)."""
MAX_POINT_MM = 10_000.0
"""Largest |component| of a ``[points_mm]`` vector accepted, mm (10 m)."""

RANGES: dict[str, tuple[ValueRange, str]] = {
    "mass": (ValueRange(0.0, MAX_MASS_KG, True, False, "kg"), f"must be positive and at most {MAX_MASS_KG:g} kg"),
    "fraction": (ValueRange(0.0, 1.0, True, True), "must lie strictly between 0 and 1"),
    "scale": (ValueRange(0.0, MAX_SCALE, True, False), f"must be positive and at most {MAX_SCALE:g}"),
    "gravity": (
        ValueRange(0.0, MAX_GRAVITY_M_S2, False, False, "m/s²"),
        f"must be zero or positive (gravity points down -Z0) and at most {MAX_GRAVITY_M_S2:g} m/s²",
    ),
}
"""kind -> (valid range, the rule in words) of the top-level keys."""

# key -> (LimbParameters field, kind, description); kind: a key of RANGES.
SUBJECT_KEYS: dict[str, tuple[str | None, str, str]] = {
    "mass_kg": ("operator_mass_kg", "mass", "body mass, kg"),
    "upper_arm_mass_fraction": ("upper_arm_fraction", "fraction", "upper-arm mass / body mass"),
    "forearm_mass_fraction": ("forearm_fraction", "fraction", "forearm mass / body mass"),
    "radius_mass_share": ("radius_mass_share", "fraction", "share of the forearm mass carried by the radius"),
    "upper_arm_scale": (None, "scale", "factor on r3_AB, r3_AC, r3_2m"),
    "forearm_scale": (None, "scale", "factor on r7_BD, r7_BE, r7_3m, r15_CD, r15_4m"),
    "gravity_m_s2": ("gravity_m_s2", "gravity", "magnitude of gravity, m/s² (down along -Z0)"),
}
"""The top-level keys of a subject file (plus the ``[points_mm]`` table)."""

# Vectors from a joint centre to another joint centre: a zero one would put two joints on one point.
_JOINT_VECTORS = ("r3_AB", "r3_AC", "r7_BD", "r7_BE", "r15_CD")


def valid_keys() -> str:
    """The valid keys of a subject file, as one line for an error message."""
    return f"{', '.join(SUBJECT_KEYS)} and a [{POINTS_TABLE}] table of {', '.join(POINTS)}"


def read_utf8(path: Path, error: type[Exception], kind: str) -> str:
    """The text of a UTF-8 file (a subject or muscle set TOML); ``error(path, message)`` for a missing file, a
    folder, an unreadable file or bytes that are not UTF-8, ``kind`` naming what the file should be."""
    try:
        return path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise error(path, f"no such {kind}") from None
    except IsADirectoryError:
        raise error(path, f"is a directory, not a {kind}") from None
    except OSError as e:
        raise error(path, f"cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise error(path, f"not UTF-8 text ({e.reason} at byte {e.start})") from None


def read_subject(path: str | Path) -> LimbParameters:
    """The limb parameters of the subject described by a TOML file (see the module docstring).

    Parameters
    ----------
    path
        The subject TOML file; every key is optional and keeps the paper's value.

    Returns
    -------
    LimbParameters
        The subject's geometry (m) and masses (kg).

    Raises
    ------
    SubjectFormatError
        Naming the file and the key, for a missing or unreadable file, a TOML syntax error (with its line), an
        unknown key, or a bad value.
    """
    path = Path(path)
    text = read_utf8(path, SubjectFormatError, "subject file")
    if sys.version_info >= (3, 11):  # imported here: a run without a subject file does not pay for it
        import tomllib
    else:  # pragma: no cover - exercised on Python 3.10 only
        import tomli as tomllib
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SubjectFormatError(path, f"not valid TOML: {e}") from None
    except ValueError:  # tomllib's int() of a number beyond Python's digit limit
        raise SubjectFormatError(path, "holds an integer of more than 4300 digits: no subject key takes one") from None
    except RecursionError:
        raise SubjectFormatError(path, "arrays or tables nested too deeply: no subject key takes one") from None
    return subject_parameters(table, source=str(path))


def subject_parameters(
    table: Mapping[str, Any], source: str = "<subject>", base: LimbParameters = PAPER
) -> LimbParameters:
    """The limb parameters from a parsed subject table; omitted keys keep ``base``'s values.

    ``source`` names the table in error messages (the file's path).
    """
    for key in table:
        if key not in SUBJECT_KEYS and key != POINTS_TABLE:
            raise SubjectFormatError(source, f"unknown key; valid keys are {valid_keys()}", key)
    changes: dict[str, Any] = {}
    scales = {"upper_arm_scale": 1.0, "forearm_scale": 1.0}
    for key, (field, kind, _) in SUBJECT_KEYS.items():
        if key not in table:
            continue
        valid, rule = RANGES[kind]
        value = _number(table[key], source, key, valid)
        if value not in valid:
            raise SubjectFormatError(source, f"{rule}; valid range {valid.describe(key)}; got {value:g}", key)
        if field is None:
            scales[key] = value
        else:
            changes[field] = value
    for name in UPPER_ARM_POINTS:
        changes[name] = _frozen(getattr(base, name) * scales["upper_arm_scale"])
    for name in FOREARM_POINTS:
        changes[name] = _frozen(getattr(base, name) * scales["forearm_scale"])
    points = table.get(POINTS_TABLE, {})
    if not isinstance(points, Mapping):
        raise SubjectFormatError(source, f"must be a table of {', '.join(POINTS)} (mm)", POINTS_TABLE)
    for name, value in points.items():
        key = f"{POINTS_TABLE}.{name}"
        if name not in POINTS:
            raise SubjectFormatError(source, f"unknown point; valid points are {', '.join(POINTS)}", key)
        changes[name] = _frozen(_vector_mm(value, source, key) * MM)
    params = dataclasses.replace(base, **changes)
    _check_geometry(params, source)
    return params


def _number(value: Any, source: str, key: str, valid: ValueRange) -> float:
    """``value`` as a finite float, or a SubjectFormatError naming the key and its valid range."""
    if not _is_real(value):
        raise SubjectFormatError(
            source, f"must be a number; valid range {valid.describe(key)}; got {_shown(value)}", key
        )
    number = _finite(value)
    if number is None:
        raise SubjectFormatError(
            source, f"must be a finite number; valid range {valid.describe(key)}; got {_shown(value)}", key
        )
    return number


def _is_real(value: Any) -> bool:
    """Whether ``value`` is a real number (a NumPy scalar too), not a boolean."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _finite(value: numbers.Real) -> float | None:
    """``value`` as a finite float, or None (NaN, ±inf, or an integer too large for a float)."""
    try:
        number = float(value)
    except OverflowError:
        return None
    return number if math.isfinite(number) else None


def _shown(value: Any, depth: int = 0) -> str:
    """A short description of a bad value for an error message (never hundreds of digits)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**15:
        sign = "a negative" if value < 0 else "an"
        try:
            return f"{sign} integer of {len(str(abs(value)))} digits"
        except ValueError:  # beyond Python's int-to-text digit limit
            return f"{sign} integer of about {int(abs(value).bit_length() * math.log10(2)) + 1} digits"
    if isinstance(value, list):
        if depth > 2:
            return "[...]"
        items = ", ".join(_shown(x, depth + 1) for x in value[:4])
        items = _clipped(f"[{items}{', ...' if len(value) > 4 else ''}]")
        return items if len(value) == 3 else f"a list of {len(value)}: {items}"
    if isinstance(value, (dict, str)):
        return f"{'a table' if isinstance(value, dict) else 'text'} {_clipped(repr(value))}"
    return _clipped(repr(value))


def _clipped(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _vector_mm(value: Any, source: str, key: str) -> np.ndarray:
    """A 3-vector of finite mm within ±MAX_POINT_MM, or a SubjectFormatError naming the key."""
    ok = isinstance(value, list) and len(value) == 3
    ok = ok and all(_is_real(x) and _finite(x) is not None for x in value)
    ok = ok and all(abs(x) <= MAX_POINT_MM for x in value)
    if not ok:
        raise SubjectFormatError(
            source, f"must be a vector of 3 finite numbers in mm, each within ±{MAX_POINT_MM:g} mm, e.g. "
            f"[23.85, 25.19, -297.21]; got {_shown(value)}", key,
        )  # fmt: skip
    return np.array(value, dtype=float)


def _frozen(v: np.ndarray) -> np.ndarray:
    v = np.array(v, dtype=float)
    v.setflags(write=False)
    return v


def _check_geometry(p: LimbParameters, source: str) -> None:
    """Reject geometry that puts two joint centres on one point (no elbow axis, no bone)."""
    for name in _JOINT_VECTORS:
        if np.linalg.norm(getattr(p, name)) < 1e-9:
            raise SubjectFormatError(source, "must not be zero: it joins two joint centres", f"{POINTS_TABLE}.{name}")
    if np.linalg.norm(p.r3_AB - p.r3_AC) < 1e-9:
        raise SubjectFormatError(
            source, "r3_AB and r3_AC must differ: their difference is the elbow axis", f"{POINTS_TABLE}.r3_AB"
        )
