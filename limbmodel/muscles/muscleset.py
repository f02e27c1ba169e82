"""Muscle sets: each muscle's name, maximum isometric force and path of points fixed in the bones.

A muscle set file is TOML (docs/muscles.md, "Muscle set file")::

    [[muscles]]
    name = "BRA"                      # letters, digits and '_', unique
    max_isometric_force_N = 1177.37
    points = [                        # two or more, in path order; straight segments between them
      { bone = "humerus", position_mm = [11.372, 18.202, -179.276] },
      { bone = "ulna", position_mm = [2.413, 3.751, -26.148] },
    ]

``bone`` is one of ``ground``, ``humerus``, ``radius``, ``ulna``; ``position_mm`` is the point in that
bone's frame (the paper's frames 0, 3, 7 and 15), mm. An optional ``[source]`` table of strings says
where the numbers come from. The shipped default set, :func:`default_muscles`, is ``data/muscles/holzbaur2005.toml``.

The points are given for the paper's limb. :meth:`MuscleSet.for_limb` carries them onto a subject's bones
(:mod:`limbmodel.muscles.registration`) and scales the forces by (body mass / 75 kg)^(2/3).
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from limbmodel.errors import MuscleFormatError
from limbmodel.model.params import MM, PAPER, LimbParameters
from limbmodel.model.subject import read_utf8
from limbmodel.muscles.registration import BONES, limb_to_limb

DEFAULT_SET = "default"
"""The name that stands for the shipped default set where a muscle set file's path is expected."""
DEFAULT_FILE = "holzbaur2005.toml"
"""The shipped default muscle set, in ``limbmodel/data/muscles/``."""

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_MUSCLE_KEYS = ("name", "max_isometric_force_N", "points")
_POINT_KEYS = ("bone", "position_mm")


@dataclass(frozen=True)
class PathPoint:
    """A point of a muscle's path, fixed in ``bone``; ``position_m`` in that bone's frame (m)."""

    bone: str
    position_m: np.ndarray


@dataclass(frozen=True)
class Muscle:
    """One muscle: an ideal force generator of at most ``max_isometric_force_N`` (N) along its path."""

    name: str
    max_isometric_force_N: float
    points: tuple[PathPoint, ...]

    @property
    def bones(self) -> tuple[str, ...]:
        """The bones its points are fixed in, in path order (repeats kept)."""
        return tuple(p.bone for p in self.points)


@dataclass(frozen=True)
class MuscleSet:
    """An ordered set of muscles for the limb ``params`` (their points are in its bone frames)."""

    muscles: tuple[Muscle, ...]
    source: Mapping[str, str] = field(default_factory=dict)
    params: LimbParameters = PAPER

    def __len__(self) -> int:
        return len(self.muscles)

    def __iter__(self):
        return iter(self.muscles)

    def __repr__(self) -> str:
        return f"MuscleSet({len(self)} muscles: {', '.join(self.names)})"

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.muscles)

    @property
    def max_forces_N(self) -> np.ndarray:
        """Maximum isometric forces (nm,), N."""
        return np.array([m.max_isometric_force_N for m in self.muscles])

    def for_limb(self, params: LimbParameters) -> MuscleSet:
        """This set on the bones of ``params``: points registered bone by bone, forces scaled by mass^(2/3).

        The identity when ``params`` is this set's own limb.
        """
        if params == self.params:
            return self
        transforms = limb_to_limb(self.params, params)
        factor = (params.operator_mass_kg / self.params.operator_mass_kg) ** (2.0 / 3.0)
        muscles = tuple(
            Muscle(
                m.name,
                m.max_isometric_force_N * factor,
                tuple(PathPoint(p.bone, transforms[p.bone].apply(p.position_m)) for p in m.points),
            )
            for m in self.muscles
        )
        return MuscleSet(muscles, self.source, params)


def default_muscles() -> MuscleSet:
    """The shipped default set (Holzbaur et al. 2005 via MoBL-ARMS, registered to the paper's bones)."""
    text = resources.files("limbmodel").joinpath("data", "muscles", DEFAULT_FILE).read_text(encoding="utf-8")
    return muscles_from_toml(text, f"<default muscle set {DEFAULT_FILE}>")


def read_muscles(path: str | Path) -> MuscleSet:
    """The muscle set of the TOML file ``path`` (module docstring), on the paper's limb.

    Raises :class:`~limbmodel.errors.MuscleFormatError` naming the file, the muscle and the key for a
    missing or unreadable file, a TOML syntax error, an unknown key, a bad name, force, bone or point.
    """
    path = Path(path)
    return muscles_from_toml(read_utf8(path, MuscleFormatError, "muscle set file"), str(path))


def muscles_from_toml(text: str, source: str) -> MuscleSet:
    """The muscle set of TOML ``text``; ``source`` names it in error messages."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10 only
        import tomli as tomllib
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise MuscleFormatError(source, f"not valid TOML: {e}") from None
    return muscles_from_table(table, source)


def muscles_from_table(table: Mapping[str, Any], source: str = "<muscles>") -> MuscleSet:
    """The muscle set of a parsed TOML table (module docstring)."""
    for key in table:
        if key not in ("muscles", "source"):
            raise MuscleFormatError(source, "unknown key; valid keys are 'muscles' and 'source'", key=key)
    info = table.get("source", {})
    if not isinstance(info, Mapping) or not all(isinstance(v, str) for v in info.values()):
        raise MuscleFormatError(source, "must be a table of strings", key="source")
    entries = table.get("muscles")
    if not isinstance(entries, list) or not entries:
        raise MuscleFormatError(source, "needs at least one [[muscles]] entry", key="muscles")
    muscles, seen = [], set()
    for i, entry in enumerate(entries):
        muscle = _muscle(entry, source, i)
        if muscle.name in seen:
            raise MuscleFormatError(source, "appears twice; muscle names must be unique", muscle=muscle.name)
        seen.add(muscle.name)
        muscles.append(muscle)
    return MuscleSet(tuple(muscles), dict(info))


def _muscle(entry: Any, source: str, index: int) -> Muscle:
    label = f"#{index + 1}"
    if not isinstance(entry, Mapping):
        raise MuscleFormatError(source, "must be a table", muscle=label)
    name = entry.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise MuscleFormatError(
            source, f"needs a name of letters, digits and '_' starting with a letter, got {name!r}", muscle=label
        )
    for key in entry:
        if key not in _MUSCLE_KEYS:
            raise MuscleFormatError(source, f"unknown key; valid keys are {', '.join(_MUSCLE_KEYS)}", name, key)
    force = entry.get("max_isometric_force_N")
    if isinstance(force, bool) or not isinstance(force, (int, float)) or not (math.isfinite(force) and force > 0):
        message = f"must be a finite number > 0 (N), got {force!r}"
        raise MuscleFormatError(source, message, name, "max_isometric_force_N")
    points = entry.get("points")
    if not isinstance(points, list) or len(points) < 2:
        raise MuscleFormatError(source, "must be a list of two or more points", name, "points")
    path = tuple(_point(p, source, name, k) for k, p in enumerate(points))
    for k in range(len(path) - 1):
        a, b = path[k], path[k + 1]
        if a.bone == b.bone and np.linalg.norm(a.position_m - b.position_m) < 1e-9:
            raise MuscleFormatError(source, f"points {k + 1} and {k + 2} coincide: a segment needs length", name)
    if len(set(path_bone for path_bone in (p.bone for p in path))) < 2:
        raise MuscleFormatError(source, "all its points are on one bone: it would pull on nothing", name, "points")
    return Muscle(name, float(force), path)


def _point(value: Any, source: str, muscle: str, k: int) -> PathPoint:
    key = f"points[{k + 1}]"
    if not isinstance(value, Mapping) or set(value) != set(_POINT_KEYS):
        raise MuscleFormatError(source, "must be a table { bone = ..., position_mm = [x, y, z] }", muscle, key)
    bone = value["bone"]
    if bone not in BONES:
        raise MuscleFormatError(source, f"unknown bone {bone!r}; valid bones are {', '.join(BONES)}", muscle, key)
    xyz = value["position_mm"]
    ok = isinstance(xyz, Sequence) and not isinstance(xyz, str) and len(xyz) == 3
    ok = ok and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in xyz)
    if not ok:
        raise MuscleFormatError(source, f"position_mm must be 3 finite numbers (mm), got {xyz!r}", muscle, key)
    v = np.array(xyz, dtype=float) * MM
    v.setflags(write=False)
    return PathPoint(str(bone), v)
