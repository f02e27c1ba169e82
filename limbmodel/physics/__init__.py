"""The analyses, all built on the Pinocchio model: closure, displacement, rates, statics, load sharing."""

from limbmodel.physics.closure import ClosureEvaluator, closure_jacobian, closure_residual
from limbmodel.physics.damping import DampingCoefficients, damping_torque
from limbmodel.physics.kinematics import DisplacementSolver, Motion, SolverSettings, solve_displacement
from limbmodel.physics.rates import Rates, solve_rates
from limbmodel.physics.results import JointWrenches, MultiActuatorResult, ThreeActuatorResult
from limbmodel.physics.sharing import SharingWeights, multi_actuator
from limbmodel.physics.statics import three_actuator

__all__ = [
    "ClosureEvaluator",
    "DampingCoefficients",
    "DisplacementSolver",
    "JointWrenches",
    "Motion",
    "MultiActuatorResult",
    "Rates",
    "SharingWeights",
    "SolverSettings",
    "ThreeActuatorResult",
    "closure_jacobian",
    "closure_residual",
    "damping_torque",
    "multi_actuator",
    "solve_displacement",
    "solve_rates",
    "three_actuator",
]
