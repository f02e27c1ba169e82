"""limbmodel: the F_R-SUCr-S upper-limb model (Chiou et al., J. CSME 2018) on Pinocchio.

    import limbmodel
    limb = limbmodel.load()
    trial = limbmodel.read_trial("trial.csv")
    result = limbmodel.analyze(trial, load_scales=(1.0,))

SI inside: m, rad, N, N·m. Units appear in names at the file and CLI boundary.
"""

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
from limbmodel.model import COORDINATES, DEFAULT_ACTUATORS, INPUTS, LimbModel, load
from limbmodel.params import PAPER, LimbParameters
from limbmodel.results import JointWrenches, MultiActuatorResult, ThreeActuatorResult
from limbmodel.sharing import SharingWeights, multi_actuator
from limbmodel.statics import three_actuator
from limbmodel.trial import Trial, read_trial

__version__ = "0.1.0"

__all__ = [
    "COORDINATES",
    "DEFAULT_ACTUATORS",
    "INPUTS",
    "PAPER",
    "DisplacementSolver",
    "InvalidParameterError",
    "JointWrenches",
    "LimbModel",
    "LimbModelError",
    "LimbParameters",
    "Motion",
    "MultiActuatorResult",
    "OutputError",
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
