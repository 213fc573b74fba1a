"""Kinematic plant of the shoulder driven by commanded leg rates.

The four commanded leg rates over-determine the three-dimensional angular velocity. The plant
realises the omega whose leg rates are closest to the (actual) leg rates in the least-squares
sense, ``omega = argmin |J(R) omega - ldot|`` (``J`` has full column rank in the workspace:
sigma_min/sigma_max >= 0.10), and integrates ``R <- expm([omega]x h) R`` over ``substeps``
sub-intervals of each sample (J re-evaluated at each sub-step). Consistent commands
(``ldot = J omega``) are realised exactly.

Optional first-order actuator lag per leg: ``tau dldot_act/dt = ldot_cmd - ldot_act`` (exact
discretisation per sub-step).

Leg failures (what is modelled):

- ``"limp"``: the leg is passive (valve open, or the actuator removed). Its command is ignored;
  the platform follows the three healthy legs (``omega`` from their three rows; least squares,
  so near a singular three-leg pose the motion is the closest one) and the limp leg's length
  follows the platform.
- ``"stuck"``: the leg is locked at its length (``J_i omega = 0``); the platform moves with the
  omega closest to the healthy legs' rates inside that 2-D set.

Length sensors keep working in both cases.
"""

from __future__ import annotations

import math

import numpy as np

from shoulder_opt import so3
from shoulder_opt._validation import as_finite_scalar, as_integer, as_vector
from shoulder_opt.errors import ControlError
from shoulder_opt.kinematics import HydraulicShoulder, legs

FAILURE_MODES = ("limp", "stuck")


class ShoulderPlant:
    """True kinematic state of the shoulder.

    Args:
        robot: HydraulicShoulder.
        angles: initial ZYX angles. Shape (3,) [rad].
        actuator_lag: time constant ``tau`` [s] of every leg, or None (ideal tracking of the command).
        substeps: integration sub-steps per :meth:`advance` call.
    """

    def __init__(
        self, robot: HydraulicShoulder, angles: object, actuator_lag: float | None = None, substeps: int = 4
    ) -> None:
        if not isinstance(robot, HydraulicShoulder):
            raise ControlError(f"robot must be a HydraulicShoulder, got {type(robot).__name__}")
        self.robot = robot
        self._moving = np.array(robot.moving_points, dtype=np.float64)
        self._base = np.array(robot.base_points, dtype=np.float64)
        self.R = so3.rotation_from_angles(as_vector(angles, 3, "angles", "rad", error=ControlError))
        if actuator_lag is not None:
            actuator_lag = as_finite_scalar(actuator_lag, "actuator_lag", "s", ControlError)
            if not (actuator_lag > 0 and math.isfinite(actuator_lag)):
                raise ControlError(f"actuator_lag must be a positive time constant [s] or None, got {actuator_lag}")
        self.actuator_lag = actuator_lag
        self.substeps = as_integer(substeps, "substeps", 1, error=ControlError)
        self.leg_rates = np.zeros(4)  # actual (lagged) leg rates [m/s]
        self.omega = np.zeros(3)
        self.leg_rates_realised = np.zeros(4)  # realised leg rates at the end of the last advance [m/s]
        self._jacobian()  # compile / load the kernels now, not in the first sample
        legs.lengths_batch(self.R[None], self._moving, self._base)
        so3.rotations_batch(np.zeros((1, 3)), so3.ROTATION_VECTOR)
        so3.vectors_batch(self.R[None])  # the angles property
        self.failure: tuple[int, str] | None = None
        self._lock: tuple[int, float] | None = None  # a stuck leg and its locked length [m]

    @property
    def angles(self) -> np.ndarray:
        """True ZYX angles. Shape (3,) [rad]."""
        return so3.vectors_batch(self.R[None])[0]

    @property
    def lengths(self) -> np.ndarray:
        """True leg lengths. Shape (4,) [m]."""
        return legs.lengths_batch(self.R[None], self._moving, self._base)[0]

    def fail_leg(self, leg: int, mode: str) -> None:
        """Make leg ``leg`` (0..3) fail in ``mode`` ('limp' or 'stuck') from now on."""
        if mode not in FAILURE_MODES:
            raise ControlError(f"failure mode must be one of {FAILURE_MODES}, got {mode!r}")
        self.failure = (as_integer(leg, "leg", 0, 3, error=ControlError), mode)
        i = self.failure[0]
        self._lock = (i, float(self.lengths[i])) if mode == "stuck" else None

    def realised_omega(self, J: np.ndarray, ldot: np.ndarray) -> np.ndarray:
        """The omega the mechanism realises for actual leg rates ``ldot`` (4,) at Jacobian J (4, 3)."""
        if self.failure is None:
            return np.linalg.lstsq(J, ldot, rcond=None)[0]
        i, mode = self.failure
        keep = [j for j in range(4) if j != i]
        if mode == "limp":
            return np.linalg.lstsq(J[keep], ldot[keep], rcond=None)[0]
        # stuck: omega in the null space of row i
        _, _, Vt = np.linalg.svd(J[i : i + 1])
        Nb = Vt[1:].T  # (3, 2)
        z = np.linalg.lstsq(J[keep] @ Nb, ldot[keep], rcond=None)[0]
        return Nb @ z

    def _jacobian(self) -> np.ndarray:
        return legs.jacobian_batch(self.R[None], self._moving, self._base)[1][0]

    def advance(self, leg_rates_cmd: object, dt: float) -> None:
        """Integrate over ``dt`` [s] with the commanded leg rates (4,) [m/s] held constant.

        Raises:
            ControlError: ``leg_rates_cmd`` not four finite rates, ``dt`` not a finite time > 0
                (checked before the state changes).
        """
        cmd = as_vector(leg_rates_cmd, 4, "leg_rates_cmd", "m/s", ControlError)
        dt = as_finite_scalar(dt, "dt", "s", ControlError)
        if not dt > 0:
            raise ControlError(f"dt must be a time step > 0 [s], got {dt}")
        h = dt / self.substeps
        decay = 0.0 if self.actuator_lag is None else math.exp(-h / self.actuator_lag)
        for _ in range(self.substeps):
            if self.actuator_lag is None:
                self.leg_rates = cmd.copy()
            else:
                self.leg_rates = cmd + (self.leg_rates - cmd) * decay
            J = self._jacobian()
            ldot = self.leg_rates.copy()
            w = self.realised_omega(J, ldot)
            self.omega = w
            self.R = so3.rotations_batch(np.ascontiguousarray(w[None] * h), so3.ROTATION_VECTOR)[0] @ self.R
            if self._lock is not None:
                self._hold_lock(*self._lock)
        # realised leg rates (what the legs actually do; a limp leg follows the platform)
        J = self._jacobian()
        if self._lock is not None:  # the lock at the end of the step too: J_i omega = 0 there
            i = self._lock[0]
            self.omega = self.omega - J[i] * (J[i] @ self.omega) / (J[i] @ J[i])
        self.leg_rates_realised = J @ self.omega

    def _hold_lock(self, i: int, length: float) -> None:
        """Put the stuck leg back at its locked length (two Gauss-Newton steps along its row): the
        explicit sub-steps enforce ``J_i omega = 0`` at their start only and drifted by O(h^2) each
        (24.5 um over 2.5 s, the recorded rate up to 0.34 mm/s)."""
        for _ in range(2):
            J = self._jacobian()
            r = length - self.lengths[i]
            d = J[i] * (r / (J[i] @ J[i]))
            self.R = so3.rotations_batch(np.ascontiguousarray(d[None]), so3.ROTATION_VECTOR)[0] @ self.R
