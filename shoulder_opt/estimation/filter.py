"""Recursive orientation filter on SO(3) from the four leg lengths: :class:`OrientationFilter`.

An error-state EKF (iterated update) with the rotation, the angular velocity and four per-leg
sensor biases as its state (the model and the innovation test are in
:mod:`shoulder_opt.estimation.filter_model`). Per sample :meth:`OrientationFilter.update` checks
the shapes of its arguments and runs one numba kernel,
:func:`~shoulder_opt.estimation.filter_faults.filter_step`, on the filter's state vector: predict
from the commanded angular velocity when given, else a constant-velocity random walk; update on the
usable lengths; then the fault logic (isolation at onset, fault classes, readmission, the window
test of slow drifts). The result wraps the kernel's output buffer.

The per-sample least squares (``robot.forward_kinematics_lsq``, closed-form branch selection) is
the initialiser (the first sample whose four lengths pass the parity test), the re-initialiser
after a pose jump (a large innovation that no single leg explains and that lies in the range of
``J``), and the branch selector of both.

Statuses, never exceptions, on lengths of shape (4,) (:class:`FilterStatus`); a wrong shape or
type raises :class:`~shoulder_opt.errors.InputError`.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from shoulder_opt import so3
from shoulder_opt._validation import require_type, restore_state, state_of
from shoulder_opt.errors import KinematicsError
from shoulder_opt.estimation import faults as fi
from shoulder_opt.estimation import filter_faults as ff
from shoulder_opt.estimation import filter_model as fm
from shoulder_opt.estimation.estimator import fixed_shape, sample_sequences
from shoulder_opt.estimation.faults import FaultIsolator
from shoulder_opt.estimation.filter_faults import FilterStatus, SensorFaultClass
from shoulder_opt.estimation.settings import FilterSettings
from shoulder_opt.kinematics import HydraulicShoulder

__all__ = ["FilterEstimate", "FilterStatus", "OrientationFilter", "SensorFaultClass"]

_STATUSES = tuple(FilterStatus)
_FAULTS = tuple(SensorFaultClass)


class _Slice:
    """Read-only view ``data[start:start + size]`` of a :class:`FilterEstimate` (reshaped to
    ``shape`` when given)."""

    def __init__(self, start: int, size: int, doc: str, shape: tuple[int, ...] | None = None) -> None:
        self.start, self.stop, self.shape, self.__doc__ = start, start + size, shape, doc

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        if obj is None:
            return self
        v = obj.data[self.start : self.stop]
        return v if self.shape is None else v.reshape(self.shape)


class _Scalar:
    """Float ``data[index]`` of a :class:`FilterEstimate`."""

    def __init__(self, index: int, doc: str) -> None:
        self.index, self.__doc__ = index, doc

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        return self if obj is None else float(obj.data[self.index])


@dataclass(frozen=True)
class FilterEstimate:
    """One sample of :class:`OrientationFilter` (read-only; never aliases the filter's state).

    Stored: ``data`` (the kernel's output buffer, read-only); every attribute below is read from
    it (arrays: views).
    """

    data: np.ndarray

    angles = _Slice(fm.O_ANG, 3, "ZYX ``(theta_x, theta_y, theta_z)``. Shape (3,) [rad].")
    omega = _Slice(fm.O_OMEGA, 3, "Angular velocity in the base frame. Shape (3,) [rad/s].")
    covariance = _Slice(
        fm.O_COV, 9, "Rotation covariance in rotation-vector coordinates (``R_true = exp(d) R_hat``). "
        "Shape (3, 3) [rad^2].", (3, 3)
    )  # fmt: skip
    innovations = _Slice(
        fm.O_INNOV, 4, "``l_meas - l(R_pred) - b`` at the prediction, per leg (NaN: channel missing). Shape (4,) [m]."
    )
    normalised_innovations = _Slice(
        fm.O_NIS_LEG, 4, "``y_i^2 / S_ii`` per leg (~ chi2(1) on a healthy leg). Shape (4,) [1]."
    )
    biases = _Slice(
        fm.O_BIAS, 4, "Estimated sensor biases, subtracted from the readings (0 on legs without one). Shape (4,) [m]."
    )
    nis = _Scalar(fm.O_NIS, "Normalised innovation squared over the legs in use (~ chi2(m)) [1]; NaN when predicted.")
    parity = _Scalar(
        fm.O_PARITY, "Normalised parity of the innovation (~ N(0, 1) on healthy sensors) [1]; NaN without four legs."
    )
    process_noise_scale = _Scalar(
        fm.O_SCALE, "Factor on the process noise (``command_sigma^2``, ``accel_sigma^2``) of this sample's "
        "prediction: 1 as set up, raised by the process-noise test [1]."
    )  # fmt: skip

    @property
    def status(self) -> FilterStatus:
        """:class:`FilterStatus` of the sample."""
        return _STATUSES[int(self.data[fm.O_STATUS])]

    @property
    def fault(self) -> SensorFaultClass | None:
        """The fault class of ``faulty_leg``, or None."""
        code = int(self.data[fm.O_FAULT])
        return None if code < 0 else _FAULTS[code]

    @property
    def faulty_leg(self) -> int | None:
        """The leg (0-based) the fault is attributed to, or None."""
        leg = int(self.data[fm.O_FLEG])
        return None if leg < 0 else leg

    @property
    def valid(self) -> bool:
        """``status.ok``."""
        return self.status.ok

    @property
    def bias(self) -> float | None:
        """Estimated bias of ``faulty_leg`` [m] when its bias is compensated, else None."""
        leg = self.faulty_leg
        if leg is None or self.fault not in (SensorFaultClass.BIAS, SensorFaultClass.DRIFT):
            return None
        return float(self.data[fm.O_BIAS + leg])

    @property
    def legs_used(self) -> np.ndarray:
        """Legs whose lengths entered the update. Shape (4,) bool."""
        return self.data[fm.O_USED : fm.O_USED + 4] == 1.0

    @property
    def iterations(self) -> int:
        """Iterated-EKF iterations of the update (0: no update)."""
        return int(self.data[fm.O_IT])


class OrientationFilter:
    """Error-state EKF on SO(3): orientation, angular velocity and sensor biases from the lengths.

    Args:
        robot: :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder`.
        settings: :class:`~shoulder_opt.estimation.settings.FilterSettings` (None: the
            defaults, 100 Hz); ``FILTER_PRESETS`` holds them for 100 Hz and 1 kHz:
            ``OrientationFilter(robot, FilterSettings.preset(1000, sigma=2e-4))``.

    Every setting is also an attribute of the filter (``filter.dt``, ``filter.sigma``, ...;
    ``window_stride`` and ``xtol`` resolved), ``weights`` as an array. :meth:`update` only checks
    shapes.

    Attributes (besides the settings): ``history``, the tracker's events as ``(sample, event,
    leg, fault)`` tuples (``event`` one of ``suspect``, ``spike_cleared``, ``classified``,
    ``spikes``, ``readmitted``, ``window_isolated``; ``fault`` the class name or None).
    """

    def __init__(self, robot: HydraulicShoulder, settings: FilterSettings | None = None) -> None:
        require_type(robot, HydraulicShoulder, "robot")
        #: the settings (frozen)
        self.settings = settings = FilterSettings.checked(settings)
        w = settings.weight_array
        self.robot, self.sigma, self.weights = robot, settings.sigma, w
        self.dt = settings.dt
        self.accel_sigma, self.command_sigma = settings.accel_sigma, settings.command_sigma
        self.bias_sigma, self.drift_sigma = settings.bias_sigma, settings.drift_sigma
        self.initial_omega_sigma = settings.initial_omega_sigma
        self.false_alarm_rate, self.isolation_rate = settings.false_alarm_rate, settings.isolation_rate
        self.confirm_samples, self.readmit_samples = settings.confirm_samples, settings.readmit_samples
        self.isolator = (
            None
            if settings.window is None
            else FaultIsolator(settings.window, false_alarm_rate=self.isolation_rate, drift=False)
        )
        self.window_stride = settings.resolved_window_stride()
        self.cusum_threshold, self.process_threshold = settings.cusum_threshold, settings.process_threshold
        self.process_hold, self.process_window = settings.process_hold, settings.process_window
        self.process_hold_samples = max(1, round(self.process_hold / self.dt))
        self.xtol, self.max_iter = settings.resolved_xtol(), settings.max_iter
        self.thresholds = fm.thresholds(self.false_alarm_rate, self.isolation_rate)
        par = np.full(fm.PAR_LEN, math.nan)  # every entry is set below (tests check)
        t = self.thresholds
        par[fm.P_DT], par[fm.P_Q], par[fm.P_VAR_U] = self.dt, self.accel_sigma**2, self.command_sigma**2
        par[fm.P_T_ALARM4], par[fm.P_T_ALARM3] = t["alarm4"], t["alarm3"]
        par[fm.P_T_ISO], par[fm.P_T_SEP], par[fm.P_T_PARITY] = t["iso3"], t["alarm3"], t["parity"]
        par[fm.P_XTOL], par[fm.P_MAXIT], par[fm.P_SIGMA] = self.xtol, self.max_iter, self.sigma
        par[fm.P_VAR : fm.P_VAR + 4] = self.sigma**2 / w
        par[fm.P_SW : fm.P_SW + 4] = np.sqrt(w)
        par[fm.P_T_LEG], par[fm.P_CONFIRM], par[fm.P_READMIT] = t["leg"], self.confirm_samples, self.readmit_samples
        par[fm.P_STRIDE], par[fm.P_QBIAS], par[fm.P_QDRIFT] = (
            self.window_stride,
            self.bias_sigma**2,
            self.drift_sigma**2,
        )
        par[fm.P_M : fm.P_M + 12] = robot.moving_points.ravel()
        par[fm.P_A : fm.P_A + 12] = robot.base_points.ravel()
        par[fm.P_WINDOW] = 0.0 if self.isolator is None else 1.0
        par[fm.P_CUSUM] = math.inf if self.cusum_threshold is None else self.cusum_threshold
        par[fm.P_VAR_C] = (ff.SHADOW_CORRELATED * self.command_sigma) ** 2
        par[fm.P_ADAPT] = math.inf if self.process_threshold is None else self.process_threshold
        par[fm.P_ADAPT_HOLD] = self.process_hold_samples
        par[fm.P_BETA] = min(0.5, self.dt / self.process_window)
        par.flags.writeable = False
        self._par = par
        self._s = np.zeros(fm.state_size(self.confirm_samples))
        self._bind_views()
        self._no_u = np.zeros(3)
        self.reset()
        self._warm_up()

    def _bind_views(self) -> None:
        """The views of the state vector the Python side reads and writes (the kernel updates the
        vector in place), and the window's state."""
        s = self._s
        self._R = s[fm.S_R : fm.S_R + 9].reshape(3, 3)
        self._x = s[fm.S_X : fm.S_X + 7]
        self._P = s[fm.S_P : fm.S_P + fm.NX * fm.NX].reshape(fm.NX, fm.NX)
        self._iso = np.zeros(fi.isolator_size(10)) if self.isolator is None else self.isolator.state

    def __copy__(self) -> OrientationFilter:
        """A copy is a deep copy: the copy's state vector, window and history are its own (a shallow
        copy shared the state vector, so either one's updates moved the other)."""
        return copy.deepcopy(self)

    def __getstate__(self) -> dict[str, Any]:
        """Copies and pickles carry the state vector, not its views (rebound on the other side), and
        keep the read-only arrays read-only (the kernels' argument types)."""
        state = state_of(self)
        for view in ("_R", "_x", "_P", "_iso"):
            del state[view]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        restore_state(self, state)
        self._bind_views()

    def _warm_up(self) -> None:
        """Compile (first time ever) or load the kernels now, not in the first control sample."""
        self.robot.warm_up()
        l = self.robot.inverse_kinematics(np.zeros(3))
        self.update(l)
        self.update(l, np.zeros(3))
        self.update(l + np.array([0.01, 0.0, 0.0, 0.0]))
        self.update(np.array([math.nan, l[1], l[2], l[3]]))
        ff.note_unexplained(self._s)  # the re-initialisation's path when the lengths disagree
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget the history, the biases and every fault."""
        s = self._s
        s[:] = 0.0
        self._R[:] = np.eye(3)
        s[fm.T_LEG], s[fm.T_FAULT], s[fm.T_UNEXPL] = -1.0, ff.F_NONE, -1e9
        s[fm.T_SCALE] = 1.0
        if self.isolator is not None:
            self.isolator.reset()
        self.history: list[tuple[int, str, int, str | None]] = []

    @property
    def angles(self) -> np.ndarray:
        """Current estimate, ZYX. Shape (3,) [rad] (NaN before the first sample)."""
        return np.array(so3.angles_of(self._R)) if self._s[fm.S_STARTED] == 1.0 else np.full(3, np.nan)

    @property
    def rotation(self) -> np.ndarray:
        """Current rotation estimate (a copy). Shape (3, 3)."""
        return self._R.copy()

    @property
    def state_covariance(self) -> np.ndarray:
        """Covariance of the error state (rotation (3) [rad], omega (3) [rad/s], biases (4) [m]), a
        copy. Shape (10, 10)."""
        return self._P.copy()

    @property
    def process_noise_scale(self) -> float:
        """Current factor on the process noise (1: as set up; raised by the process-noise test
        when the prediction is biased, halved after ``process_hold`` quiet seconds) [1]."""
        return float(self._s[fm.T_SCALE])

    @property
    def faulty_leg(self) -> int | None:
        """The leg the tracker follows (suspect, compensated or stuck; 0-based), or None."""
        leg = int(self._s[fm.T_LEG])
        return None if leg < 0 else leg

    @property
    def fault(self) -> SensorFaultClass | None:
        """Class of the tracked fault once classified, or None."""
        code = int(self._s[fm.T_FAULT])
        return None if code < 0 else _FAULTS[code]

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
        l = fixed_shape(lengths, 4, "lengths", "m")
        u, has_u = (self._no_u, False) if omega is None else (fixed_shape(omega, 3, "omega", "rad/s"), True)
        out = np.empty(fm.OUT_LEN)
        todo = ff.filter_step(l, u, has_u, self._s, self._iso, self._par, out)
        if todo != ff.DONE:
            if todo == ff.TODO_INIT:
                return self._initialise(l, out, ff.ST_INIT)
            if todo == ff.TODO_JUMP:
                return self._initialise(l, out, ff.ST_REINIT)  # or the prediction, flagged
            self._log(out)
        out.setflags(write=False)
        return FilterEstimate(out)

    def _log(self, out: np.ndarray) -> None:
        fault = int(out[fm.O_EV_FAULT])
        self.history.append(
            (int(out[fm.O_SAMPLE]), ff.EVENTS[int(out[fm.O_EVENT])], int(out[fm.O_EV_LEG]),
             None if fault < 0 else _FAULTS[fault].value)
        )  # fmt: skip

    def _initialise(self, l: np.ndarray, out: np.ndarray, status: int) -> FilterEstimate:
        """Start (or restart) from the per-sample least squares: the closed-form branch nearest the
        current estimate among those inside the workspace (first sample: the workspace-preferred
        branch), refined on four legs (the compensated biases subtracted). The start and a
        restart need four lengths that agree among themselves (the parity test,
        ``thresholds["parity"]``); otherwise the sample is ``fault_detected``: a restart keeps the
        prediction, the first sample leaves the filter unstarted (angles NaN; the next sample
        tries again)."""
        robot, s = self.robot, self._s
        started = s[fm.S_STARTED] == 1.0
        if status == ff.ST_INIT:  # nothing computed yet (a jump: the kernel filled the prediction)
            out[:] = math.nan
            out[fm.O_LEG], out[fm.O_IT] = -1.0, 0.0
            out[fm.O_EVENT], out[fm.O_EV_LEG], out[fm.O_EV_FAULT] = 0.0, -1.0, ff.F_NONE
            out[fm.O_SAMPLE] = s[fm.T_SAMPLE]
        out[fm.O_SCALE] = s[fm.T_SCALE]
        out[fm.O_FAULT], out[fm.O_FLEG] = ff.F_NONE, -1.0
        if not (np.all(np.isfinite(l)) and np.all(l > 0.0)):
            out[: fm.O_STATUS] = math.nan
            out[fm.O_LEG], out[fm.O_IT] = -1.0, 0.0
            out[fm.O_USED : fm.O_USED + 4] = 0.0
            if started:
                self._fill(out, l)
            out[fm.O_STATUS] = ff.ST_PREDICTED
            out.setflags(write=False)
            return FilterEstimate(out)
        lc = l - self._x[3:7]  # the compensated biases subtracted (zero on the other legs)
        guess = None
        if started:
            try:
                cand = np.asarray(robot.forward_kinematics(lc, tol=1e-2).candidates)
                inside = np.asarray(robot.in_workspace(cand), dtype=bool)
                cand = cand[inside] if np.any(inside) else cand  # the workspace first, then the nearest
                near = np.einsum("kij,ij->k", so3.rotation_from_angles(cand), self._R)
                guess = cand[int(np.argmax(near))]
            except KinematicsError:
                guess = np.array(so3.angles_of(self._R))
        fit = robot.forward_kinematics_lsq(lc, guess=guess, weights=self.weights, sigma=self.sigma)
        s[fm.S_PREV : fm.S_PREV + 4] = l
        # (|p| / sigma <= sqrt(t), not (p / sigma)^2 <= t: a float square overflows on lengths of 1e300)
        consistent = bool(fit.converged) and abs(float(fit.parity)) <= self.sigma * math.sqrt(self.thresholds["parity"])
        if not (consistent or started):
            # the first four lengths disagree among themselves: no pose to start from (a fit
            # through them would be the prediction every later test compares with); stay unstarted
            out[fm.O_USED : fm.O_USED + 4] = 0.0
            out[fm.O_STATUS] = ff.ST_DETECTED
            out.setflags(write=False)
            return FilterEstimate(out)
        if not consistent:
            # the four lengths disagree among themselves too: no pose to restart from; keep the
            # prediction (the kernel filled ``out`` with it) and flag the sample
            ff.note_unexplained(s)
            out[fm.O_FAULT], out[fm.O_FLEG] = s[fm.T_FAULT], s[fm.T_LEG]
            out.setflags(write=False)
            return FilterEstimate(out)
        C = np.asarray(fit.covariance)
        self._R[:] = fit.rotation
        self._x[:3] = 0.0
        P = self._P
        P[:6, :] = 0.0
        P[:, :6] = 0.0  # the biases are kept
        P[:3, :3] = C if np.all(np.isfinite(C)) else np.eye(3) * (self.sigma / 0.01) ** 2
        P[3:6, 3:6] = np.eye(3) * self.initial_omega_sigma**2
        s[fm.S_STARTED] = 1.0
        s[fm.T_SHADOW] = 0.0  # a restart: the shadow pose dead-reckoned from before is stale
        ff.ewma_reset(s)  # and the process-noise test's means (its scale is kept: the command is the same)
        self._fill(out, l)
        out[fm.O_INNOV : fm.O_INNOV + 4] = math.nan
        out[fm.O_NIS_LEG : fm.O_NIS_LEG + 4] = math.nan
        out[fm.O_NIS] = out[fm.O_PARITY] = math.nan
        out[fm.O_USED : fm.O_USED + 4] = 1.0
        out[fm.O_IT] = fit.iterations
        out[fm.O_STATUS] = status
        out.setflags(write=False)
        return FilterEstimate(out)

    def _fill(self, out: np.ndarray, l: np.ndarray) -> None:
        m, a = self._par[fm.P_M : fm.P_M + 12].reshape(4, 3), self._par[fm.P_A : fm.P_A + 12].reshape(4, 3)
        fm.fill_state_into(self._R, self._x, self._P, l, m, a, out, np.empty(4))

    def run(self, lengths: object, omega: object = None) -> list[FilterEstimate]:
        """:meth:`update` over samples (N, 4) [m]; ``omega`` (N, 3) [rad/s] optional."""
        L, W = sample_sequences(lengths, omega)
        return [self.update(l, None if W is None else W[k]) for k, l in enumerate(L)]
