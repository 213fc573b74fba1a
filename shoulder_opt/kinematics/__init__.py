"""Kinematics of the Hydraulic Shoulder: inverse, closed-form and least-squares forward, Jacobians, singularities."""

from shoulder_opt.kinematics.closed_form import (
    BatchForwardKinematicsResult,
    ForwardKinematicsResult,
    forward_kinematics,
    forward_kinematics_batch,
)
from shoulder_opt.kinematics.least_squares import (
    BatchLeastSquaresResult,
    LeastSquaresResult,
    forward_kinematics_lsq,
)
from shoulder_opt.kinematics.robot import (
    Conditioning,
    HydraulicShoulder,
    LegState,
    conditioning_from_jacobian,
    minor_determinants_from_jacobian,
    null_vector_from_jacobian,
)

__all__ = [
    "BatchForwardKinematicsResult",
    "BatchLeastSquaresResult",
    "Conditioning",
    "ForwardKinematicsResult",
    "HydraulicShoulder",
    "LeastSquaresResult",
    "LegState",
    "conditioning_from_jacobian",
    "forward_kinematics",
    "forward_kinematics_batch",
    "forward_kinematics_lsq",
    "minor_determinants_from_jacobian",
    "null_vector_from_jacobian",
]
