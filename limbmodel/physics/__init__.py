"""The analyses, all built on the Pinocchio model: closure, displacement, statics, load sharing."""

from limbmodel.physics.closure import ClosureEvaluator, closure_jacobian, closure_residual
from limbmodel.physics.kinematics import DisplacementSolver, Motion, SolverSettings, solve_displacement
from limbmodel.physics.results import JointWrenches, MultiActuatorResult, ThreeActuatorResult
from limbmodel.physics.sharing import SharingWeights, multi_actuator
from limbmodel.physics.statics import three_actuator

__all__ = [
    "ClosureEvaluator",
    "DisplacementSolver",
    "JointWrenches",
    "Motion",
    "MultiActuatorResult",
    "SharingWeights",
    "SolverSettings",
    "ThreeActuatorResult",
    "closure_jacobian",
    "closure_residual",
    "multi_actuator",
    "solve_displacement",
    "three_actuator",
]
