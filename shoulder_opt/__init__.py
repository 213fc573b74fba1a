"""shoulder_opt: optimisation-based control of the Hydraulic Shoulder.

A 3-DOF spherical parallel manipulator driven by four hydraulic linear actuators (Sadjadian &
Taghirad). Conventions: ``shared/reference/NOTES.md`` and the README.
"""

from shoulder_opt.errors import (
    AllocationError,
    ControlError,
    GeometryError,
    InputError,
    KinematicsError,
    ProblemError,
    QPError,
    ShoulderOptError,
    SolverError,
    SolverNotFound,
)
from shoulder_opt.geometry import ShoulderGeometry
from shoulder_opt.kinematics import ForwardKinematicsResult, HydraulicShoulder

__version__ = "0.1.0"

__all__ = [
    "HydraulicShoulder",
    "ShoulderGeometry",
    "ForwardKinematicsResult",
    "ShoulderOptError",
    "InputError",
    "GeometryError",
    "KinematicsError",
    "QPError",
    "ProblemError",
    "SolverNotFound",
    "SolverError",
    "AllocationError",
    "ControlError",
    "__version__",
]
