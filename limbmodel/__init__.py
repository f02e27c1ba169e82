"""limbmodel: the F_R-SUCr-S upper-limb model (Chiou et al., J. CSME 2018) on Pinocchio.

    import limbmodel
    trial = limbmodel.read_trial("trial.csv")
    result = limbmodel.analyze(trial, load_scales=(1.0,))

SI inside: m, rad, N, N·m. Units appear in names at the file and CLI boundary.
The public names below load their modules on first use, so that ``import limbmodel``
(and the command line's start-up) does not wait for Pinocchio.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

_EXPORTS: dict[str, str] = {
    "TrialAnalysis": "analysis",
    "analyze": "analysis",
    "InvalidParameterError": "errors",
    "LimbModelError": "errors",
    "OutputError": "errors",
    "TrialFormatError": "errors",
    "UnknownCoordinateError": "errors",
    "DisplacementSolver": "kinematics",
    "Motion": "kinematics",
    "SolverSettings": "kinematics",
    "closure_jacobian": "kinematics",
    "closure_residual": "kinematics",
    "solve_displacement": "kinematics",
    "LimbModel": "model",
    "load": "model",
    "COORDINATES": "names",
    "DEFAULT_ACTUATORS": "names",
    "INPUTS": "names",
    "PAPER": "params",
    "LimbParameters": "params",
    "JointWrenches": "results",
    "MultiActuatorResult": "results",
    "ThreeActuatorResult": "results",
    "SharingWeights": "sharing",
    "multi_actuator": "sharing",
    "three_actuator": "statics",
    "Trial": "trial",
    "read_trial": "trial",
}

__all__ = [
    "COORDINATES",
    "DEFAULT_ACTUATORS",
    "DisplacementSolver",
    "INPUTS",
    "InvalidParameterError",
    "JointWrenches",
    "LimbModel",
    "LimbModelError",
    "LimbParameters",
    "Motion",
    "MultiActuatorResult",
    "OutputError",
    "PAPER",
    "SharingWeights",
    "SolverSettings",
    "ThreeActuatorResult",
    "Trial",
    "TrialAnalysis",
    "TrialFormatError",
    "UnknownCoordinateError",
    "analyze",
    "closure_jacobian",
    "closure_residual",
    "load",
    "multi_actuator",
    "read_trial",
    "solve_displacement",
    "three_actuator",
]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'limbmodel' has no attribute '{name}'")
    value = getattr(importlib.import_module(f"limbmodel.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:
    from limbmodel.analysis import TrialAnalysis, analyze
    from limbmodel.errors import (
        InvalidParameterError,
        LimbModelError,
        OutputError,
        TrialFormatError,
        UnknownCoordinateError,
    )
    from limbmodel.kinematics import (
        DisplacementSolver,
        Motion,
        SolverSettings,
        closure_jacobian,
        closure_residual,
        solve_displacement,
    )
    from limbmodel.model import LimbModel, load
    from limbmodel.names import COORDINATES, DEFAULT_ACTUATORS, INPUTS
    from limbmodel.params import PAPER, LimbParameters
    from limbmodel.results import JointWrenches, MultiActuatorResult, ThreeActuatorResult
    from limbmodel.sharing import SharingWeights, multi_actuator
    from limbmodel.statics import three_actuator
    from limbmodel.trial import Trial, read_trial
