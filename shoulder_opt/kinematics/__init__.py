"""Kinematics of the Hydraulic Shoulder: inverse, closed-form forward, Jacobians, singularities."""

from shoulder_opt.kinematics.closed_form import (
    BatchForwardKinematicsResult,
    ForwardKinematicsResult,
    forward_kinematics,
    forward_kinematics_batch,
)
from shoulder_opt.kinematics.robot import Conditioning, HydraulicShoulder, LegState, null_vector_from_jacobian

__all__ = [
    "HydraulicShoulder",
    "LegState",
    "Conditioning",
    "ForwardKinematicsResult",
    "BatchForwardKinematicsResult",
    "forward_kinematics",
    "forward_kinematics_batch",
    "null_vector_from_jacobian",
]
