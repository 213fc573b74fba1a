"""Ready-made closed-loop scenarios (nominal, sensor noise, reference outside the workspace,
actuator failure, length-sensor fault). Each returns a configured :class:`ClosedLoopSimulation`;
call ``run(duration)``."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from shoulder_opt.errors import ControlError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc import TrackingMPC
from shoulder_opt.simulation.closed_loop import ClosedLoopSimulation, LegFailure, SensorFault
from shoulder_opt.trajectories import FigureEightTrajectory, Trajectory

SCENARIOS = ("nominal", "noise", "outside_workspace", "leg_failure", "sensor_fault")


def make_scenario(
    name: str,
    controller_factory: Callable[[HydraulicShoulder], Any] | None = None,
    robot: HydraulicShoulder | None = None,
    trajectory: Trajectory | None = None,
    noise: float | None = None,
    failure_mode: str | None = None,
    sensor_fault: str | None = None,
    **kwargs: Any,
) -> ClosedLoopSimulation:
    """Build scenario ``name`` (one of :data:`SCENARIOS`).

    - ``nominal``: figure-eight 20 deg / 4 s, exact sensors.
    - ``noise``: the same with length noise ``noise`` [m] (default 20 um; given, ``noise`` is
      the length noise of every scenario).
    - ``outside_workspace``: a figure-eight of 40 deg amplitude (beyond the 30 deg box); the MPC
      clips the reference and its workspace constraints hold the platform on the boundary.
    - ``leg_failure``: leg 0 fails at t = 1 s (``failure_mode`` 'limp': removed / valve open, the
      platform follows the three healthy legs; 'stuck': locked), the controller is told at once.
    - ``sensor_fault``: 0.1 mm length noise and a fault of class ``sensor_fault`` (``"bias"``: 5 mm,
      ``"drift"``: 2 mm/s, ``"spikes"``: 5 mm, ``"stuck"``, ``"dropout"``) on the sensor of leg 1
      (0-based) at t = 1 s, estimated by the SO(3) filter (``estimator="filter"``).

    ``controller_factory(robot)`` builds the controller (default :class:`TrackingMPC`);
    ``kwargs`` go to :class:`ClosedLoopSimulation`.
    """
    robot = robot or HydraulicShoulder()
    factory = controller_factory or TrackingMPC
    if name not in SCENARIOS:
        raise ControlError(f"scenario must be one of {SCENARIOS}, got {name!r}")
    if trajectory is None:
        if name == "outside_workspace":
            trajectory = FigureEightTrajectory(math.radians(40), 4.0, workspace_limit=None)
        else:
            trajectory = FigureEightTrajectory(math.radians(20), 4.0)
    for option, value, scenario in (
        ("failure_mode", failure_mode, "leg_failure"),
        ("sensor_fault", sensor_fault, "sensor_fault"),
    ):
        if value is not None and name != scenario:
            raise ControlError(f"{option} is an option of the {scenario!r} scenario, not of {name!r}: drop it")
    if noise is not None:
        kwargs["noise"] = noise
    if name == "noise":
        kwargs.setdefault("noise", 2e-5)
    if name == "leg_failure":
        kwargs.setdefault("failure", LegFailure(0, failure_mode or "limp", 1.0, 0.0))
    if name == "sensor_fault":
        kind = sensor_fault or "bias"
        size = 2e-3 if kind == "drift" else 5e-3
        kwargs.setdefault("sensor_fault", SensorFault(kind, 1, size, 1.0))
        kwargs.setdefault("noise", 1e-4)
        kwargs.setdefault("estimator", "filter")
    return ClosedLoopSimulation(robot, trajectory, factory(robot), **kwargs)
