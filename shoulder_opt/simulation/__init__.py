"""Closed-loop simulation of the shoulder: plant, sensors, estimator, MPC, allocation."""

from shoulder_opt.simulation.closed_loop import (
    SENSOR_FAULTS,
    ClosedFormEstimator,
    ClosedLoopSimulation,
    LegFailure,
    SensorFault,
)
from shoulder_opt.simulation.plant import ShoulderPlant
from shoulder_opt.simulation.result import SimulationResult
from shoulder_opt.simulation.scenarios import SCENARIOS, make_scenario

__all__ = [
    "SCENARIOS",
    "SENSOR_FAULTS",
    "ClosedFormEstimator",
    "ClosedLoopSimulation",
    "LegFailure",
    "SensorFault",
    "ShoulderPlant",
    "SimulationResult",
    "make_scenario",
]
