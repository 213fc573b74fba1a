"""Pose estimation from the four leg lengths: least-squares forward kinematics, the per-sample
orientation estimator for controllers, and sensor fault detection and isolation."""

from shoulder_opt.estimation.lsq import (
    BatchLeastSquaresResult,
    LeastSquaresResult,
    forward_kinematics_lsq,
    forward_kinematics_lsq_batch,
)

__all__ = [
    "LeastSquaresResult",
    "BatchLeastSquaresResult",
    "forward_kinematics_lsq",
    "forward_kinematics_lsq_batch",
]
