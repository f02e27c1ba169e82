"""limbmodel: the F_R-SUCr-S upper-limb model (Chiou et al., J. CSME 2018) on Pinocchio.

    import limbmodel
    trial = limbmodel.read_trial("trial.csv")
    result = limbmodel.analyze(trial, load_scales=(1.0, 1.5))
    limbmodel.write_results(result, "results")   # the CSV files of `limbmodel analyze`, all or nothing
    df = result.motion.to_dataframe()            # displacement.csv as a pandas DataFrame (pandas optional)

SI inside: m, rad, N, N·m. Units appear in names at the file and CLI boundary.
The public names below load their modules on first use, so that ``import limbmodel``
(and the command line's start-up) does not wait for Pinocchio.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.4.0"

_EXPORTS: dict[str, str] = {
    "TrialAnalysis": "pipeline",
    "analyze": "pipeline",
    "write_results": "pipeline",
    "MissingDependencyError": "errors",
    "InvalidParameterError": "errors",
    "LimbModelError": "errors",
    "OutputError": "errors",
    "SubjectFormatError": "errors",
    "TrialFormatError": "errors",
    "UnknownCoordinateError": "errors",
    "DisplacementSolver": "physics.kinematics",
    "Motion": "physics.kinematics",
    "SolverSettings": "physics.kinematics",
    "solve_displacement": "physics.kinematics",
    "LimbModel": "model.limb",
    "load": "model.limb",
    "COORDINATES": "names",
    "DEFAULT_ACTUATORS": "names",
    "INPUTS": "names",
    "PAPER": "model.params",
    "LimbParameters": "model.params",
    "read_subject": "model.subject",
    "JointWrenches": "physics.results",
    "MultiActuatorResult": "physics.results",
    "ThreeActuatorResult": "physics.results",
    "SharingWeights": "physics.sharing",
    "multi_actuator": "physics.sharing",
    "three_actuator": "physics.statics",
    "Status": "status",
    "Trial": "io.trial",
    "demo_trial_path": "io.demo",
    "DampingCoefficients": "physics.damping",
    "damping_torque": "physics.damping",
    "Rates": "physics.rates",
    "solve_rates": "physics.rates",
    "closure_jacobian": "physics.closure",
    "closure_residual": "physics.closure",
    "read_trial": "io.trial",
    "MuscleFormatError": "errors",
    "read_muscles": "muscles.muscleset",
    "muscle_driven": "muscles.analysis",
    "BatchReport": "batch",
    "run_batch": "batch",
}

__all__ = [
    "BatchReport",
    "COORDINATES",
    "DEFAULT_ACTUATORS",
    "DampingCoefficients",
    "DisplacementSolver",
    "INPUTS",
    "InvalidParameterError",
    "JointWrenches",
    "LimbModel",
    "LimbModelError",
    "LimbParameters",
    "MissingDependencyError",
    "MuscleFormatError",
    "Motion",
    "MultiActuatorResult",
    "OutputError",
    "PAPER",
    "Rates",
    "SharingWeights",
    "SolverSettings",
    "Status",
    "SubjectFormatError",
    "ThreeActuatorResult",
    "Trial",
    "TrialAnalysis",
    "TrialFormatError",
    "UnknownCoordinateError",
    "analyze",
    "closure_jacobian",
    "closure_residual",
    "damping_torque",
    "demo_trial_path",
    "load",
    "multi_actuator",
    "muscle_driven",
    "read_muscles",
    "read_subject",
    "read_trial",
    "run_batch",
    "solve_displacement",
    "solve_rates",
    "three_actuator",
    "write_results",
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
    from limbmodel.batch import BatchReport, run_batch
    from limbmodel.errors import (
        InvalidParameterError,
        LimbModelError,
        MissingDependencyError,
        MuscleFormatError,
        OutputError,
        SubjectFormatError,
        TrialFormatError,
        UnknownCoordinateError,
    )
    from limbmodel.io.trial import Trial, read_trial
    from limbmodel.model.limb import LimbModel, load
    from limbmodel.model.params import PAPER, LimbParameters
    from limbmodel.model.subject import read_subject
    from limbmodel.muscles.analysis import muscle_driven
    from limbmodel.muscles.muscleset import read_muscles
    from limbmodel.names import COORDINATES, DEFAULT_ACTUATORS, INPUTS
    from limbmodel.physics.closure import closure_jacobian, closure_residual
    from limbmodel.physics.damping import DampingCoefficients, damping_torque
    from limbmodel.physics.kinematics import DisplacementSolver, Motion, SolverSettings, solve_displacement
    from limbmodel.physics.rates import Rates, solve_rates
    from limbmodel.physics.results import JointWrenches, MultiActuatorResult, ThreeActuatorResult
    from limbmodel.physics.sharing import SharingWeights, multi_actuator
    from limbmodel.physics.statics import three_actuator
    from limbmodel.pipeline import TrialAnalysis, analyze, write_results
