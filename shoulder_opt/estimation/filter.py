"""Recursive orientation filter on SO(3) from the four leg lengths: :class:`OrientationFilter`.

An error-state EKF (iterated update) with the rotation, the angular velocity and four per-leg
sensor biases as its state (the model and the innovation test are in
:mod:`shoulder_opt.estimation.filter_model`). Per sample :meth:`OrientationFilter.update` runs one
numba kernel (predict from the commanded angular velocity when given, else a constant-velocity
random walk; update on the usable lengths) and the fault logic of
:mod:`shoulder_opt.estimation.filter_faults` (isolation at onset, fault classes, readmission).

The per-sample least squares (``robot.forward_kinematics_lsq``, closed-form branch selection) is
the initialiser (first sample), the re-initialiser after a pose jump (a large innovation that no
single leg explains and that lies in the range of ``J``), and the branch selector of both.

Statuses, never exceptions, on lengths of shape (4,) (:class:`FilterStatus`); a wrong shape or
type raises :class:`~shoulder_opt.errors.InputError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from shoulder_opt import so3
from shoulder_opt._validation import as_finite_scalar
from shoulder_opt.errors import InputError, KinematicsError
from shoulder_opt.estimation import filter_model as fm
from shoulder_opt.estimation.faults import FaultIsolator, check_rate
from shoulder_opt.estimation.filter_faults import FaultTracker, FilterStatus, SensorFaultClass
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.kinematics.least_squares import check_sigma, check_weights

__all__ = ["FILTER_PRESETS", "FilterEstimate", "FilterStatus", "OrientationFilter", "SensorFaultClass"]


@dataclass(frozen=True)
class FilterEstimate:
    """One sample of :class:`OrientationFilter` (read-only; never aliases the filter's state).

    Stored: ``data`` (the kernel's output buffer, read-only), ``status``
    (:class:`FilterStatus`), ``fault`` (:class:`SensorFaultClass` or None), ``faulty_leg``
    (0-based or None: the leg the fault is attributed to). The arrays below are views of ``data``.
    """

    data: np.ndarray
    status: FilterStatus
    fault: SensorFaultClass | None
    faulty_leg: int | None

    @property
    def valid(self) -> bool:
        """``status.ok``."""
        return self.status.ok

    @property
    def angles(self) -> np.ndarray:
        """ZYX ``(theta_x, theta_y, theta_z)``. Shape (3,) [rad]."""
        return self.data[fm.O_ANG : fm.O_ANG + 3]

    @property
    def omega(self) -> np.ndarray:
        """Angular velocity in the base frame. Shape (3,) [rad/s]."""
        return self.data[fm.O_OMEGA : fm.O_OMEGA + 3]

    @property
    def covariance(self) -> np.ndarray:
        """Rotation covariance in rotation-vector coordinates (``R_true = exp(d) R_hat``). Shape (3, 3) [rad^2]."""
        return self.data[fm.O_COV : fm.O_COV + 9].reshape(3, 3)

    @property
    def innovations(self) -> np.ndarray:
        """``l_meas - l(R_pred) - b`` at the prediction, per leg (NaN: channel missing). Shape (4,) [m]."""
        return self.data[fm.O_INNOV : fm.O_INNOV + 4]

    @property
    def normalised_innovations(self) -> np.ndarray:
        """``y_i^2 / S_ii`` per leg (~ chi2(1) on a healthy leg). Shape (4,) [1]."""
        return self.data[fm.O_NIS_LEG : fm.O_NIS_LEG + 4]

    @property
    def biases(self) -> np.ndarray:
        """Estimated sensor biases, subtracted from the readings (0 on legs without one). Shape (4,) [m]."""
        return self.data[fm.O_BIAS : fm.O_BIAS + 4]

    @property
    def bias(self) -> float | None:
        """Estimated bias of ``faulty_leg`` [m] when its bias is compensated, else None."""
        if self.faulty_leg is None or self.fault not in (SensorFaultClass.BIAS, SensorFaultClass.DRIFT):
            return None
        return float(self.data[fm.O_BIAS + self.faulty_leg])

    @property
    def nis(self) -> float:
        """Normalised innovation squared over the legs in use (~ chi2(m)) [1]; NaN when predicted."""
        return float(self.data[fm.O_NIS])

    @property
    def parity(self) -> float:
        """Normalised parity of the innovation (~ N(0, 1) on healthy sensors) [1]; NaN without four legs."""
        return float(self.data[fm.O_PARITY])

    @property
    def legs_used(self) -> np.ndarray:
        """Legs whose lengths entered the update. Shape (4,) bool."""
        return self.data[fm.O_USED : fm.O_USED + 4] == 1.0

    @property
    def iterations(self) -> int:
        """Iterated-EKF iterations of the update (0: no update)."""
        return int(self.data[fm.O_IT])


#: parameter presets by sample rate [Hz] (keyword arguments of :class:`OrientationFilter`)
FILTER_PRESETS: dict[int, dict[str, Any]] = {
    100: {"dt": 0.01, "accel_sigma": 3.0, "command_sigma": 0.005, "confirm_samples": 3, "readmit_samples": 10},
    1000: {"dt": 0.001, "accel_sigma": 3.0, "command_sigma": 0.005, "confirm_samples": 5, "readmit_samples": 50},
}


def _positive(value: object, name: str, unit: str, zero_ok: bool = False) -> float:
    v = as_finite_scalar(value, name, unit)
    if v < 0.0 or (v == 0.0 and not zero_ok):
        raise InputError(f"{name} must be {'>= 0' if zero_ok else 'positive'} [{unit}], got {v}")
    return v


def _count(value: object, name: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise InputError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def _shape(value: object, width: int, name: str, unit: str) -> np.ndarray:
    """A float64 copy of ``value`` (writable and C-contiguous: one kernel signature) of shape (width,)."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must have shape ({width},) [{unit}], got {value!r}") from exc
    if arr.shape != (width,):
        raise InputError(f"{name} must have shape ({width},) [{unit}], got shape {arr.shape}")
    return arr


class OrientationFilter:
    """Error-state EKF on SO(3): orientation, angular velocity and sensor biases from the lengths.

    Args:
        robot: :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder`.
        sigma: length noise level [m] (leg i: ``sigma / sqrt(w_i)``). Default 1e-4 m.
        dt: sample time [s]. Default 0.01 s (100 Hz).
        weights: relative inverse variances, shape (4,), all positive. Default 1.
        accel_sigma: white angular-acceleration density of the motion model [rad/s^2/sqrt(Hz)]
            (the constant-velocity random walk). Default 3.
        command_sigma: std of the commanded angular velocity as a measure of the true one [rad/s]
            (used when ``update`` gets ``omega``). Default 0.005.
        bias_sigma: random-walk density of a compensated bias [m/sqrt(s)]. Default 1e-5.
        drift_sigma: the same once the bias is classified as a drift [m/sqrt(s)]. Default 1e-3.
        initial_omega_sigma: std of the angular velocity at (re)initialisation [rad/s]. Default 1.
        false_alarm_rate: per-sample rate of the innovation test (chi-square). Default 1e-5.
        isolation_rate: rate of the consistency tests of the isolation (a three-leg subset, a
            single leg) [1]. Default 1e-3.
        confirm_samples: consecutive inconsistent samples that make an outlier a fault. Default 3.
        readmit_samples: consecutive consistent samples that readmit a stuck leg. Default 10.
        window: samples of the sliding-window isolation of slow drifts (``FaultIsolator``), or None
            to switch it off. Default 100.
        window_stride: the window test sees every ``window_stride``-th sample (a slow drift does
            not need every sample; the per-sample cost is that of the filter alone on the others).
            Default ``max(1, round(0.05 s / dt))``: 5 at 100 Hz, 50 at 1 kHz.
        xtol: step tolerance of the iterated update [rad] (default ``1e-3 sigma / (1 m)``).
        max_iter: iterations of the update (>= 1). Default 3.

    :data:`FILTER_PRESETS` holds settings for 100 Hz and 1 kHz: ``OrientationFilter(robot,
    **FILTER_PRESETS[1000])``. Validation happens here; :meth:`update` only checks shapes.
    """

    def __init__(
        self,
        robot: HydraulicShoulder,
        sigma: float = 1e-4,
        dt: float = 0.01,
        weights: object = None,
        accel_sigma: float = 3.0,
        command_sigma: float = 0.005,
        bias_sigma: float = 1e-5,
        drift_sigma: float = 1e-3,
        initial_omega_sigma: float = 1.0,
        false_alarm_rate: float = 1e-5,
        isolation_rate: float = 1e-3,
        confirm_samples: int = 3,
        readmit_samples: int = 10,
        window: int | None = 100,
        window_stride: int | None = None,
        xtol: float | None = None,
        max_iter: int = 3,
    ) -> None:
        if not isinstance(robot, HydraulicShoulder):
            raise InputError(f"robot must be a HydraulicShoulder, got {type(robot).__name__}")
        self.robot = robot
        s = check_sigma(sigma)
        if s is None:
            raise InputError("sigma must be a positive length noise level [m], got None")
        self.sigma = s
        self.dt = _positive(dt, "dt", "s")
        w = check_weights(weights)
        if np.any(w <= 0.0):
            raise InputError(f"OrientationFilter needs four positive weights, got {w.tolist()}")
        w.flags.writeable = False
        self.weights = w
        self.accel_sigma = _positive(accel_sigma, "accel_sigma", "rad/s^2/sqrt(Hz)")
        self.command_sigma = _positive(command_sigma, "command_sigma", "rad/s")
        self.bias_sigma = _positive(bias_sigma, "bias_sigma", "m/sqrt(s)", zero_ok=True)
        self.drift_sigma = _positive(drift_sigma, "drift_sigma", "m/sqrt(s)")
        self.initial_omega_sigma = _positive(initial_omega_sigma, "initial_omega_sigma", "rad/s")
        self.false_alarm_rate = check_rate(false_alarm_rate, "false_alarm_rate")
        self.isolation_rate = check_rate(isolation_rate, "isolation_rate")
        self.confirm_samples = _count(confirm_samples, "confirm_samples", 2, 1000)
        self.readmit_samples = _count(readmit_samples, "readmit_samples", 1, 100000)
        self.isolator = None if window is None else FaultIsolator(window, false_alarm_rate=self.isolation_rate)
        stride = max(1, round(0.05 / self.dt)) if window_stride is None else window_stride
        self.window_stride = _count(stride, "window_stride", 1, 100000)
        self.xtol = 1e-3 * self.sigma if xtol is None else _positive(xtol, "xtol", "rad")
        self.max_iter = _count(max_iter, "max_iter", 1, 100)
        self.thresholds = fm.thresholds(self.false_alarm_rate, self.isolation_rate)
        par = np.empty(fm.PAR_LEN)
        t = self.thresholds
        par[fm.P_DT], par[fm.P_Q], par[fm.P_VAR_U] = self.dt, self.accel_sigma**2, self.command_sigma**2
        par[fm.P_T_ALARM4], par[fm.P_T_ALARM3] = t["alarm4"], t["alarm3"]
        par[fm.P_T_ISO], par[fm.P_T_SEP], par[fm.P_T_PARITY] = t["iso3"], t["alarm3"], t["parity"]
        par[fm.P_XTOL], par[fm.P_MAXIT], par[fm.P_SIGMA] = self.xtol, self.max_iter, self.sigma
        par[fm.P_VAR : fm.P_VAR + 4] = self.sigma**2 / w
        par[fm.P_SW : fm.P_SW + 4] = np.sqrt(w)
        par.flags.writeable = False
        self._par = par
        self._var = par[fm.P_VAR : fm.P_VAR + 4].tolist()
        self._m, self._a = robot.moving_points, robot.base_points
        self._no_u = np.zeros(3)
        self.reset()
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (first time ever) or load the kernels now, not in the first control sample."""
        self.robot.warm_up()
        l = self.robot.inverse_kinematics(np.zeros(3))
        self.update(l)
        self.update(l, np.zeros(3))
        self.update(l + np.array([0.01, 0.0, 0.0, 0.0]))
        self.update(np.array([math.nan, l[1], l[2], l[3]]))
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget the history, the biases and every fault."""
        self._R = np.eye(3)
        self._x = np.zeros(7)
        self._P = np.zeros((fm.NX, fm.NX))
        self._exclude = np.zeros(4, dtype=np.int64)
        self._qb = np.zeros(4)
        self._started = False
        self._last_lengths = [math.nan] * 4
        self.faults = FaultTracker(self)

    @property
    def angles(self) -> np.ndarray:
        """Current estimate, ZYX. Shape (3,) [rad] (NaN before the first sample)."""
        return np.array(so3.angles_of(self._R)) if self._started else np.full(3, np.nan)

    @property
    def rotation(self) -> np.ndarray:
        """Current rotation estimate (a copy). Shape (3, 3)."""
        return self._R.copy()

    @property
    def state_covariance(self) -> np.ndarray:
        """Covariance of the error state (rotation (3) [rad], omega (3) [rad/s], biases (4) [m]), a
        copy. Shape (10, 10)."""
        return self._P.copy()

    # ---------------------------------------------------------------- update
    def update(self, lengths: object, omega: object = None) -> FilterEstimate:
        """Filter one sample of the four lengths.

        Args:
            lengths: Shape (4,) [m]. A channel that is NaN, inf or <= 0 is missing this sample
                (``dropout``: three-leg update); fewer than three: ``predicted``.
            omega: the commanded angular velocity over the last ``dt`` (base frame), shape (3,)
                [rad/s], or None (constant-velocity model). Non-finite entries: ignored.
        Returns:
            :class:`FilterEstimate`.
        Raises:
            InputError: ``lengths`` or ``omega`` of the wrong shape or type.
        """
        l = _shape(lengths, 4, "lengths", "m")
        if omega is None:
            u, has_u = self._no_u, False
        else:
            u = _shape(omega, 3, "omega", "rad/s")
            u0, u1, u2 = u.tolist()
            has_u = math.isfinite(u0) and math.isfinite(u1) and math.isfinite(u2)
        out = np.empty(fm.OUT_LEN)
        if not self._started:
            return self._initialise(l, out, FilterStatus.INITIALISED)
        code = fm.step_into(
            l, u, has_u, self._R, self._x, self._P, self._exclude, self._qb, self._par, self._m, self._a, out
        )
        if code == fm.JUMP:
            return self._initialise(l, out, FilterStatus.REINITIALISED)  # or the prediction, flagged
        status, fault, leg = self.faults.after_step(code, l, out)
        self._last_lengths = l.tolist()
        out.flags.writeable = False
        return FilterEstimate(out, status, fault, leg)

    def _initialise(self, l: np.ndarray, out: np.ndarray, status: FilterStatus) -> FilterEstimate:
        """Start (or restart) from the per-sample least squares: the closed-form branch nearest the
        current estimate among those inside the workspace (first sample: the workspace-preferred
        branch), refined on four legs (the
        compensated biases subtracted). A restart needs four lengths that agree among themselves
        (parity test); otherwise the prediction is kept (``fault_detected``)."""
        robot = self.robot
        if not (np.all(np.isfinite(l)) and np.all(l > 0.0)):
            out[:] = math.nan
            out[fm.O_USED : fm.O_USED + 4] = 0.0
            if self._started:
                fm.fill_state_into(self._R, self._x, self._P, l, self._m, self._a, out)
            out.flags.writeable = False
            return FilterEstimate(out, FilterStatus.PREDICTED, None, None)
        lc = l - self._x[3:7]  # the compensated biases subtracted (zero on the other legs)
        guess = None
        if self._started:
            try:
                cand = np.asarray(robot.forward_kinematics(lc, tol=1e-2).candidates)
                inside = np.asarray(robot.in_workspace(cand), dtype=bool)
                cand = cand[inside] if np.any(inside) else cand  # the workspace first, then the nearest
                near = np.einsum("kij,ij->k", so3.rotation_from_angles(cand), self._R)
                guess = cand[int(np.argmax(near))]
            except KinematicsError:
                guess = np.array(so3.angles_of(self._R))
        fit = robot.forward_kinematics_lsq(lc, guess=guess, weights=self.weights, sigma=self.sigma)
        if self._started and not (fit.converged and (fit.parity / self.sigma) ** 2 <= self.thresholds["parity"]):
            # the four lengths disagree among themselves too: no pose to restart from; keep the
            # prediction (the kernel filled ``out`` with it) and flag the sample
            self._last_lengths = l.tolist()
            self.faults.unexplained()
            out.flags.writeable = False
            return FilterEstimate(out, FilterStatus.FAULT_DETECTED, self.faults.fault, self.faults.leg)
        C = np.asarray(fit.covariance)
        self._R = np.array(fit.rotation, dtype=np.float64)
        self._x[:3] = 0.0
        P = np.zeros((fm.NX, fm.NX))
        P[:3, :3] = C if np.all(np.isfinite(C)) else np.eye(3) * (self.sigma / 0.01) ** 2
        P[3:6, 3:6] = np.eye(3) * self.initial_omega_sigma**2
        P[6:, 6:] = self._P[6:, 6:]  # the biases are kept
        self._P = P
        self._started = True
        self._last_lengths = l.tolist()
        fm.fill_state_into(self._R, self._x, self._P, l, self._m, self._a, out)
        out[fm.O_INNOV : fm.O_INNOV + 4] = math.nan
        out[fm.O_NIS_LEG : fm.O_NIS_LEG + 4] = math.nan
        out[fm.O_NIS] = out[fm.O_PARITY] = math.nan
        out[fm.O_USED : fm.O_USED + 4] = 1.0
        out[fm.O_IT] = fit.iterations
        out.flags.writeable = False
        return FilterEstimate(out, status, None, None)

    def run(self, lengths: object, omega: object = None) -> list[FilterEstimate]:
        """:meth:`update` over samples (N, 4) [m]; ``omega`` (N, 3) [rad/s] optional."""
        L = np.asarray(lengths, dtype=float)
        if L.ndim != 2 or L.shape[1] != 4:
            raise InputError(f"lengths must have shape (N, 4) [m], got {L.shape}")
        W = None if omega is None else np.asarray(omega, dtype=float)
        if W is not None and W.shape != (len(L), 3):
            raise InputError(f"omega must have shape ({len(L)}, 3) [rad/s], got {W.shape}")
        return [self.update(l, None if W is None else W[k]) for k, l in enumerate(L)]

    # ------------------------------------------------- used by FaultTracker
    def set_bias(self, leg: int, value: float, variance: float, density: float) -> None:
        """Start (or restart) estimating the bias of ``leg`` at ``value`` [m] with ``variance``
        [m^2] and random-walk ``density`` [m^2/s]; the leg is used again."""
        i = 6 + leg
        self._P[i, :] = 0.0
        self._P[:, i] = 0.0
        self._P[i, i] = variance
        self._x[3 + leg] = value
        self._qb[leg] = density
        self._exclude[leg] = 0

    def clear_bias(self, leg: int) -> None:
        """Stop estimating the bias of ``leg`` (it is 0 again)."""
        self.set_bias(leg, 0.0, 0.0, 0.0)

    def set_excluded(self, leg: int, excluded: bool) -> None:
        """Leave ``leg`` out of the updates (or use it again)."""
        self._exclude[leg] = 1 if excluded else 0

    def release_rotation(self, leg: int) -> None:
        """Add the covariance of the three-leg solution without ``leg`` to the rotation covariance,
        so that the next updates move the pose (dragged by an undetected fault) onto the healthy
        legs at once."""
        J = self.robot.jacobian_from_rotation(self._R)
        Jh = np.delete(J, leg, axis=0) * np.sqrt(np.delete(self.weights, leg))[:, None]
        try:
            C = np.linalg.inv(Jh.T @ Jh) * self.sigma**2
        except np.linalg.LinAlgError:  # the three-leg mechanism is singular here: a generous isotropic term
            C = np.eye(3) * (self.sigma / 0.01) ** 2
        self._P[:3, :3] += C

    def bias_variance(self, leg: int) -> float:
        """Current variance of the bias estimate of ``leg`` [m^2]."""
        return float(self._P[6 + leg, 6 + leg])

    def leg_variance(self, leg: int) -> float:
        """Noise variance of the length of ``leg`` [m^2]."""
        return self._var[leg]

    def previous_lengths(self) -> list[float]:
        """The lengths of the previous sample [m]."""
        return self._last_lengths
