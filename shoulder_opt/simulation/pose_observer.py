"""The allocation cascade's pose observer: Gauss-Newton on the measured lengths, a third-order
(extended-state) SO(3) observer, Euler's equation with the measured leg forces as its prediction,
and the projection a locked leg imposes on the velocity."""

from __future__ import annotations

import numba
import numpy as np

from shoulder_opt import so3
from shoulder_opt._validation import require_type
from shoulder_opt.errors import ControlError
from shoulder_opt.kinematics import HydraulicShoulder, legs
from shoulder_opt.simulation.gains import positive

__all__ = ["PoseObserver", "euler_prediction", "lock_velocity", "observer_step"]

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def observer_step(
    R: np.ndarray,
    omega: np.ndarray,
    disturbance: np.ndarray,
    lengths: np.ndarray,
    alpha: np.ndarray,
    m: np.ndarray,
    a: np.ndarray,
    dt: float,
    l1: float,
    l2: float,
    l3: float,
    J: np.ndarray,
    estimated_lengths: np.ndarray,
    null: np.ndarray,
) -> None:
    """One sample of the pose observer (class docstring of the cascade), in place: ``R`` (3, 3),
    ``omega`` (3,) [rad/s], ``disturbance`` (3,) [rad/s^2]; ``lengths`` (4,) [m] measured, ``alpha``
    (3,) [rad/s^2] the prediction input; fills ``J`` (4, 3), ``estimated_lengths`` (4,) and the unit
    null vector ``null`` (4,) at the new estimate."""
    Rp = np.empty((3, 3))
    so3.exp_left_into(omega[0] * dt, omega[1] * dt, omega[2] * dt, R, Rp)
    Rm = Rp.copy()
    T = np.empty((3, 3))
    for _ in range(2):  # Gauss-Newton on the lengths (J has full column rank in the workspace)
        legs.jacobian_into(Rm, m, a, estimated_lengths, J)
        A = J.T @ J
        b = J.T @ (lengths - estimated_lengths)
        d = np.linalg.solve(A, b)
        so3.exp_left_into(d[0], d[1], d[2], Rm, T)
        Rm[:, :] = T
    e0, e1, e2 = so3.log_of(Rm @ Rp.T)
    so3.exp_left_into(l1 * e0, l1 * e1, l1 * e2, Rp, R)
    for k, e in enumerate((e0, e1, e2)):
        omega[k] += (alpha[k] + disturbance[k]) * dt + l2 * e
        disturbance[k] += l3 * e
    legs.jacobian_into(R, m, a, estimated_lengths, J)
    legs.minors_null_into(J, np.empty(4), null)


@_jit
def lock_velocity(
    R: np.ndarray, inertia_body: np.ndarray, J: np.ndarray, leg: int, rate: float, omega: np.ndarray
) -> None:
    """``omega`` (3,) [rad/s] projected in place onto ``J_leg omega = rate`` [m/s] in the metric of
    the world inertia ``R I_B R^T`` (with ``rate`` 0 the impulse of a lock on leg ``leg``: a plastic
    impact)."""
    Iw = R @ inertia_body @ R.T
    Ji = J[leg].copy()
    v = np.linalg.solve(Iw, Ji)
    omega -= v * (Ji @ omega - rate) / (Ji @ v)


@_jit
def euler_prediction(
    R: np.ndarray,
    inertia_body: np.ndarray,
    first_moment: np.ndarray,
    gravity: np.ndarray,
    omega: np.ndarray,
    J: np.ndarray,
    forces: np.ndarray,
    locked: int,
    momentum_bandwidth: float,
    dt: float,
    momentum: np.ndarray,
    residual: np.ndarray,
    alpha: np.ndarray,
) -> None:
    """Euler's equation with the leg forces ``forces`` (4,) [N] about C: ``alpha`` (3,) [rad/s^2]
    ``= I_w^-1 (J^T f + (R c) x g - omega x I_w omega)``, with a lock on leg ``locked`` (>= 0; -1:
    none) the constrained one (its reaction keeps ``J_i alpha = 0``); and one step of the
    generalised-momentum observer ``dh/dt = J^T f + tau_g + r``, ``r = k_o (I_w omega - h)``
    (``momentum`` h and ``residual`` r (3,) [N m s, N m] updated in place)."""
    Iw = R @ inertia_body @ R.T
    tau = J.T @ forces + np.cross(R @ first_moment, gravity)
    h = Iw @ omega
    alpha[:] = np.linalg.solve(Iw, tau - np.cross(omega, h))
    if locked >= 0:
        Ji = J[locked].copy()
        v = np.linalg.solve(Iw, Ji)
        alpha -= v * (Ji @ alpha) / (Ji @ v)
    momentum += dt * (tau + residual)
    residual[:] = momentum_bandwidth * (h - momentum)


class PoseObserver:
    """Pose (R, omega) and an unexplained angular acceleration ``d`` from the measured lengths:
    Gauss-Newton + a third-order (extended-state) SO(3) observer."""

    def __init__(
        self, robot: HydraulicShoulder, angles: np.ndarray, dt: float, bandwidth: float, disturbance: float
    ) -> None:
        require_type(robot, HydraulicShoulder, "robot", ControlError)
        dt, bandwidth = positive(dt, "PoseObserver.dt", "s"), positive(bandwidth, "PoseObserver.bandwidth", "rad/s")
        disturbance = positive(disturbance, "PoseObserver.disturbance", "rad/s")
        self.m = np.ascontiguousarray(robot.moving_points, dtype=np.float64)
        self.a = np.ascontiguousarray(robot.base_points, dtype=np.float64)
        self.R = np.ascontiguousarray(so3.rotation_from_angles(angles), dtype=np.float64)
        self.omega = np.zeros(3)
        self.disturbance = np.zeros(3)
        self.dt = dt
        # characteristic polynomial (s^2 + 2 zeta w s + w^2)(s + w_d), zeta = 0.8
        w, wd, z = bandwidth, disturbance, 0.8
        self.l1, self.l2, self.l3 = (2 * z * w + wd) * dt, (w**2 + 2 * z * w * wd) * dt, w**2 * wd * dt
        self.J = np.empty((4, 3))
        self.lengths = np.empty(4)
        self.null = np.empty(4)  # unit null vector of J (J^T n = 0)

    def update(self, lengths: np.ndarray, alpha: np.ndarray) -> None:
        observer_step(
            self.R, self.omega, self.disturbance, lengths, alpha, self.m, self.a, self.dt,
            self.l1, self.l2, self.l3, self.J, self.lengths, self.null,
        )  # fmt: skip

    @property
    def angles(self) -> np.ndarray:
        return so3.vectors_batch(self.R[None])[0]
