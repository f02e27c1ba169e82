"""Viscous joint damping, the optional joint-friction model: τ = −b q̇ per coordinate, zero by default.

``b`` is in N·m·s/rad for the angles and N·s/m for hD, r1x and r1y. The damping torque
is a generalized force along each coordinate, acting on the distal body, in
Pinocchio's velocity order (see :meth:`limbmodel.model.limb.LimbModel.index`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from limbmodel.errors import InvalidParameterError, UnknownCoordinateError
from limbmodel.names import COORDINATES, TRANSLATIONS

if TYPE_CHECKING:
    from limbmodel.model.limb import LimbModel


def damping_unit(name: str) -> str:
    """Unit of a coordinate's damping coefficient.

    Parameters
    ----------
    name
        A paper coordinate.

    Returns
    -------
    str
        ``'N·s/m'`` for hD, r1x, r1y, else ``'N·m·s/rad'``.
    """
    return "N·s/m" if name in TRANSLATIONS else "N·m·s/rad"


@dataclass(frozen=True)
class DampingCoefficients:
    """Viscous damping coefficient b ≥ 0 per coordinate (SI, see :func:`damping_unit`); unlisted ones are 0.

    ``DampingCoefficients({"theta4": 0.02})`` or ``DampingCoefficients.parse("theta4=0.02,theta9=0.01")``;
    ``str()`` gives the parseable form back.
    """

    coefficients: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        checked: dict[str, float] = {}
        for name, value in dict(self.coefficients).items():
            if name not in COORDINATES:
                raise UnknownCoordinateError(name, COORDINATES)
            try:
                b = float(value)
            except (TypeError, ValueError):
                raise InvalidParameterError(f"damping of {name} must be a number, got {value!r}") from None
            if not (math.isfinite(b) and b >= 0.0):
                raise InvalidParameterError(
                    f"damping of {name} must be finite and >= 0 ({damping_unit(name)}), got {value!r}"
                )
            checked[name] = b
        object.__setattr__(self, "coefficients", {c: checked[c] for c in COORDINATES if c in checked})

    @classmethod
    def parse(cls, text: str) -> DampingCoefficients:
        """Parse the command line's form, e.g. ``"theta4=0.02,theta9=0.01"``.

        Parameters
        ----------
        text
            Comma-separated ``COORDINATE=VALUE`` items, SI (spaces allowed; an empty text is no damping).

        Returns
        -------
        DampingCoefficients
            The checked coefficients.

        Raises
        ------
        InvalidParameterError
            For a malformed item, a coordinate given twice, or a value that is not finite and ≥ 0.
        UnknownCoordinateError
            For a name that is not a coordinate.
        """
        values: dict[str, str] = {}
        for item in (part.strip() for part in str(text).split(",")):
            if not item:
                continue
            name, sep, value = (s.strip() for s in item.partition("="))
            if not sep or not name or not value:
                raise InvalidParameterError(
                    f"damping item '{item}' must be COORDINATE=VALUE, e.g. 'theta4=0.02,theta9=0.01'; "
                    f"coordinates are: {', '.join(COORDINATES)}"
                )
            if name in values:
                raise InvalidParameterError(f"damping of {name} is given twice")
            values[name] = value
        return cls(values)  # type: ignore[arg-type]  # __post_init__ converts and checks every value

    def __str__(self) -> str:
        return ",".join(f"{name}={b!r}" for name, b in self.coefficients.items())

    def __bool__(self) -> bool:
        """True when some coordinate is damped."""
        return any(b > 0.0 for b in self.coefficients.values())

    def vector(self, limb: LimbModel) -> np.ndarray:
        """The coefficients in Pinocchio's velocity order.

        Parameters
        ----------
        limb
            The model (its coordinates' order).

        Returns
        -------
        numpy.ndarray
            (nv,) b per coordinate (N·m·s/rad, N·s/m), 0 for undamped ones.
        """
        b = np.zeros(limb.model.nv)
        for name, value in self.coefficients.items():
            b[limb.index(name)] = value
        return b


def damping_torque(limb: LimbModel, damping: DampingCoefficients, velocity: np.ndarray) -> np.ndarray:
    """Viscous generalized forces τ = −b q̇, Pinocchio order.

    Parameters
    ----------
    limb
        The model (its coordinates' order).
    damping
        The coefficients b (N·m·s/rad, or N·s/m for hD, r1x, r1y).
    velocity
        q̇, (nv,) or (N, nv) in Pinocchio order (rad/s, m/s).

    Returns
    -------
    numpy.ndarray
        τ with the shape of ``velocity``: N·m, or N for hD, r1x, r1y.
    """
    v = np.asarray(velocity, dtype=float)
    if v.shape[-1:] != (limb.model.nv,) or v.ndim > 2:
        raise InvalidParameterError(f"velocity must be (nv,) or (N, nv) with nv = {limb.model.nv}, got {v.shape}")
    return -damping.vector(limb) * v
