"""Pose estimation from the four leg lengths: least-squares forward kinematics, the per-sample
orientation estimator for controllers, the recursive filter on SO(3), and sensor fault detection
and isolation."""

from shoulder_opt.estimation.estimator import (
    Estimate,
    EstimateStatus,
    OrientationEstimator,
)
from shoulder_opt.estimation.faults import (
    FaultIsolator,
    detectable_bias,
    detection_threshold,
)
from shoulder_opt.estimation.filter import (
    FilterEstimate,
    FilterStatus,
    OrientationFilter,
    SensorFaultClass,
)
from shoulder_opt.estimation.settings import FILTER_PRESETS, EstimatorSettings, FilterSettings
from shoulder_opt.kinematics.least_squares import (
    BatchLeastSquaresResult,
    LeastSquaresResult,
    forward_kinematics_lsq,
)

__all__ = [
    "FILTER_PRESETS",
    "BatchLeastSquaresResult",
    "Estimate",
    "EstimatorSettings",
    "EstimateStatus",
    "FaultIsolator",
    "FilterEstimate",
    "FilterSettings",
    "FilterStatus",
    "LeastSquaresResult",
    "OrientationEstimator",
    "OrientationFilter",
    "SensorFaultClass",
    "detectable_bias",
    "detection_threshold",
    "forward_kinematics_lsq",
]
