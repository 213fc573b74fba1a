"""The baseline a user would otherwise run: four independent leg-length servo loops.

Per leg, ``Q = A (ldot_r + k_p e + k_i int e)`` with ``e = l_r - l_m``, ``l_r`` / ``ldot_r`` from
the inverse kinematics of the reference, turned into a spool command by inverting the orifice law
at the measured pressure drops (:meth:`~shoulder_opt.simulation.force_control.NominalLeg.spool_for_flow`).
"""

from __future__ import annotations

import numpy as np

from shoulder_opt import so3
from shoulder_opt._validation import require_type
from shoulder_opt.errors import ControlError
from shoulder_opt.hydraulics import HydraulicLeg
from shoulder_opt.kinematics import HydraulicShoulder, legs
from shoulder_opt.simulation.force_control import ControlOutput, NominalLeg
from shoulder_opt.simulation.gains import ServoGains, positive
from shoulder_opt.trajectories import Trajectory

__all__ = ["IndependentServos"]


class IndependentServos:
    """Four independent leg-length PI servos with velocity feed-forward (the baseline).

    Args:
        robot: kinematics (for the inverse kinematics of the reference).
        trajectory: the reference. dt: control period [s].
        leg: nominal :class:`~shoulder_opt.hydraulics.HydraulicLeg`. gains: :class:`ServoGains`.
    """

    def __init__(
        self,
        robot: HydraulicShoulder,
        trajectory: Trajectory,
        dt: float = 1e-3,
        leg: HydraulicLeg | None = None,
        gains: ServoGains | None = None,
    ) -> None:
        require_type(robot, HydraulicShoulder, "robot", ControlError)
        require_type(trajectory, Trajectory, "trajectory", ControlError)
        leg = HydraulicLeg() if leg is None else leg
        gains = ServoGains() if gains is None else gains
        require_type(leg, HydraulicLeg, "leg", ControlError)
        require_type(gains, ServoGains, "gains", ControlError)
        self.robot, self.trajectory = robot, trajectory
        self.dt = positive(dt, "dt", "s")
        self.legs = NominalLeg(leg)
        self.gains = gains
        self.integral = np.zeros(4)
        self.m = np.ascontiguousarray(robot.moving_points, dtype=np.float64)
        self.a = np.ascontiguousarray(robot.base_points, dtype=np.float64)
        self.fault = None
        legs.jacobian_batch(so3.rotations_batch(np.zeros((1, 3))), self.m, self.a)  # load the kernel now

    def update(self, t: float, lengths: np.ndarray, pressures: np.ndarray) -> ControlOutput:
        """One control sample (see :meth:`~shoulder_opt.simulation.cascade.AllocationCascade.update`)."""
        sample = self.trajectory.evaluate(np.array([t]))
        q = np.ascontiguousarray(sample.angles.reshape(1, 3))
        w = np.asarray(sample.omega).reshape(3)
        R = so3.rotations_batch(q)
        lr, J = legs.jacobian_batch(R, self.m, self.a)
        e = lr[0] - lengths
        self.integral += e * self.dt
        g, L = self.gains, self.legs
        v = J[0] @ w + g.position_gain * e + g.integral_gain * self.integral
        u = np.empty(4)
        for i in range(4):
            u[i] = L.spool_for_flow(L.Ap * v[i], pressures[i, 0], pressures[i, 1])
        np.clip(u, -1.0, 1.0, out=u)
        return ControlOutput(u, np.full(4, np.nan), q[0], None, "none")
