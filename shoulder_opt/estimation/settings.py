"""The settings of the estimation layer's two estimators, each one frozen value validated once,
apart from the estimator that runs it (as ``TrackingProblem`` is for the MPC):
:class:`EstimatorSettings` for :class:`~shoulder_opt.estimation.estimator.OrientationEstimator`
and :class:`FilterSettings` for :class:`~shoulder_opt.estimation.filter.OrientationFilter`.

``FilterSettings()`` holds the defaults (100 Hz); :data:`FILTER_PRESETS` the tuned values for 100 Hz
and 1 kHz; ``FilterSettings.preset(1000, sigma=2e-4)`` or ``settings.replace(window=None)`` give a
changed copy, validated again. Settings that derive from others when None (``window_stride`` from
``dt``, ``xtol`` from ``sigma``) stay None here and are resolved by the estimator
(``resolved_window_stride()``, ``resolved_xtol()``).

A bad value raises :class:`~shoulder_opt.errors.InputError` naming the field; numbers are stored as
``float`` / ``int``, ``weights`` as a tuple of four floats (None: equal weights).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from shoulder_opt._validation import as_finite_scalar, as_integer, as_positive_scalar, require_type
from shoulder_opt.errors import InputError
from shoulder_opt.estimation.faults import check_rate
from shoulder_opt.kinematics.least_squares import check_sigma, check_weights

__all__ = ["FILTER_PRESETS", "EstimatorSettings", "FilterSettings"]


class _Settings:
    """What both settings values share: validated copies and the weights as an array."""

    weights: tuple[float, float, float, float] | None

    @classmethod
    def checked(cls, settings: object) -> Any:
        """``settings``, or the defaults for None; :class:`InputError` for another type."""
        if settings is None:
            return cls()
        require_type(settings, cls, "settings")
        return settings

    def replace(self, **changes: Any) -> Any:
        """A copy with ``changes`` (validated); an unknown name is an :class:`InputError`."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})  # type: ignore[arg-type]
        if unknown:
            raise InputError(f"{type(self).__name__} has no setting {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    @property
    def weight_array(self) -> np.ndarray:
        """``weights`` as a read-only array. Shape (4,) [1]."""
        w = np.ones(4) if self.weights is None else np.array(self.weights)
        w.flags.writeable = False
        return w


def _sensor_model(sigma: object, weights: object) -> tuple[float, tuple[float, float, float, float] | None]:
    """``(sigma [m], weights)`` of an estimator of the four lengths: a positive noise level and
    four positive weights (the redundant leg is the fault check), or None for equal weights."""
    s = check_sigma(sigma)
    if s is None:
        raise InputError("sigma must be a positive length noise level [m], got None")
    w = check_weights(weights)
    if np.any(w <= 0.0):
        raise InputError(
            f"weights must be four positive numbers (the redundant leg is the fault check), got {w.tolist()}"
        )
    return s, None if weights is None else (float(w[0]), float(w[1]), float(w[2]), float(w[3]))


def _optional(value: object, name: str, unit: str) -> float | None:
    return None if value is None else as_positive_scalar(value, name, unit)


@dataclass(frozen=True)
class EstimatorSettings(_Settings):
    """What :class:`~shoulder_opt.estimation.estimator.OrientationEstimator` assumes and how it decides.

    Validated as the module says.

    Attributes:
        sigma: length noise level [m] (leg i: ``sigma / sqrt(w_i)``). Default 1e-4 m.
        weights: relative inverse variances, four positive numbers (None: 1 each).
        false_alarm_rate: per-sample rate of the parity test, also the isolation tests' [1].
            Default 1e-3.
        window: isolation window, 10..100000 [samples]. Default 200: along the 20 deg figure-eight at
            100 Hz, 0.1 mm noise, a 100-sample window named a 0.5 mm/s drift in 7 of 12 runs and a
            1 mm bias in none; 200 samples named every run of 0.5-5 mm/s drifts and 1-5 mm biases,
            the median 1.1-3.0 s after the onset.
        isolation_threshold: GLR margin of the isolation
            (:class:`~shoulder_opt.estimation.faults.FaultIsolator`'s ``threshold``) [1]. Default 25.
        prior_sigma: std of the three-leg prior about the prediction, in [1e-6, 10] [rad]. Default 0.1.
        singular_threshold: ``|n_faulty|`` below which the three-leg estimate is flagged, in
            [0, 1) [1]. Default 0.05.
        xtol: Newton step tolerance [rad]; None (default): ``0.01 sigma / (1 m)``, about a
            thousandth of the estimate's standard deviation (``~ sigma / sigma_min(J)``, with
            ``sigma_min(J) ~ 0.01 - 0.03 m/rad`` here).
        max_iter: Newton iteration limit (>= 1). Default 20.
        isolate: run the isolation (False: detection only, four legs always). Default True.
        workspace_margin: an estimate farther than this outside the workspace cube
            ``|theta_i| <= workspace_limit`` is ``"outside_workspace"``, not ``"ok"`` [rad] (>= 0).
            Default 0.05 rad (~3 deg, tens of standard deviations at 1e-4 m noise).
        confirm_samples: parity alarms in a row that confirm a fault [samples] (default 3: with the
            default false-alarm rate three in a row by chance have probability 1e-9; a one-sample
            spike is not confirmed).
        hold_samples: consistent samples in a row that clear a confirmed, unisolated fault, and
            that readmit an isolated leg whose residual left its fit (the fault ended) [samples].
            Default 100.
        cusum_threshold: threshold ``h`` of the two-sided CUSUM on the normalised parity of the
            four-leg samples (reference 0.5, parity clipped to +-4, each side capped at 2h; the
            filter's, :func:`~shoulder_opt.estimation.faults.cusum_step`) [1], or None to switch it
            off. A parity offset that persists below the per-sample test (a bias of a third of what
            one sample detects) is absorbed into the four-leg fit, which then leaves its
            covariance: from the threshold until the CUSUM is back at zero such samples are
            ``"fault_detected"`` (``fault_unresolved``), dropout samples too; so are bursts of
            frequent spikes (10 % of the samples). After an isolation the same CUSUM checks the
            isolated leg's residuals against their fit (None: no such check and no readmission,
            which waits for its alarm; the re-isolation stays). Default 14: on healthy sensors
            whose noise is ``sigma`` one alarm in about 3.6 million samples (simulated); the rate
            assumes a right ``sigma``: at 1.1 / 1.2 / 1.3 times it one in 5.3e5 / 6.6e4 / 1.8e4.
        detection_probability: the probability, in [0.5, 1), with which the bias behind each
            sample's ``protection_level`` is detected by its parity test [1]. Default 0.99 (as
            :func:`~shoulder_opt.estimation.faults.detectable_bias`).
    """

    sigma: float = 1e-4
    weights: tuple[float, float, float, float] | None = None
    false_alarm_rate: float = 1e-3
    window: int = 200
    isolation_threshold: float = 25.0
    prior_sigma: float = 0.1
    singular_threshold: float = 0.05
    xtol: float | None = None
    max_iter: int = 20
    isolate: bool = True
    workspace_margin: float = 0.05
    confirm_samples: int = 3
    hold_samples: int = 100
    cusum_threshold: float | None = 14.0
    detection_probability: float = 0.99

    def __post_init__(self) -> None:
        sigma, weights = _sensor_model(self.sigma, self.weights)
        if not isinstance(self.isolate, (bool, np.bool_)):
            raise InputError(f"isolate must be True or False, got {self.isolate!r}")
        singular = as_finite_scalar(self.singular_threshold, "singular_threshold", "1")
        if not 0.0 <= singular < 1.0:
            raise InputError(f"singular_threshold must lie in [0, 1) [1], got {singular}")
        prior = as_finite_scalar(self.prior_sigma, "prior_sigma", "rad")
        if not 1e-6 <= prior <= 10.0:  # the prior's weight sigma^2 / prior_sigma^2 must be a number
            raise InputError(f"prior_sigma must lie in [1e-6, 10] [rad], got {prior}")
        detection = as_finite_scalar(self.detection_probability, "detection_probability", "1")
        if not 0.5 <= detection < 1.0:
            raise InputError(f"detection_probability must lie in [0.5, 1) [1], got {detection}")
        checked: dict[str, Any] = {
            "sigma": sigma,
            "weights": weights,
            "false_alarm_rate": check_rate(self.false_alarm_rate, "false_alarm_rate"),
            "window": as_integer(self.window, "window", 10, 100_000, what="[samples]"),
            "isolation_threshold": as_positive_scalar(self.isolation_threshold, "isolation_threshold", "1"),
            "prior_sigma": prior,
            "singular_threshold": singular,
            "xtol": _optional(self.xtol, "xtol", "rad"),
            "max_iter": as_integer(self.max_iter, "max_iter", 1, what="[iterations]"),
            "isolate": bool(self.isolate),
            "workspace_margin": as_positive_scalar(self.workspace_margin, "workspace_margin", "rad", zero_ok=True),
            "confirm_samples": as_integer(self.confirm_samples, "confirm_samples", 1, what="[samples]"),
            "hold_samples": as_integer(self.hold_samples, "hold_samples", 1, what="[samples]"),
            "cusum_threshold": _optional(self.cusum_threshold, "cusum_threshold", "1"),
            "detection_probability": detection,
        }
        for name, value in checked.items():
            object.__setattr__(self, name, value)  # the frozen dataclass's own normalisation

    def resolved_xtol(self) -> float:
        """``xtol``, or its default from ``sigma`` [rad]."""
        return 0.01 * self.sigma if self.xtol is None else self.xtol


@dataclass(frozen=True)
class FilterSettings(_Settings):
    """What :class:`~shoulder_opt.estimation.filter.OrientationFilter` assumes and how it decides.

    Validated as the module says.

    Attributes:
        sigma: length noise level [m] (leg i: ``sigma / sqrt(w_i)``). Default 1e-4 m.
        dt: sample time [s]. Default 0.01 s (100 Hz).
        weights: relative inverse variances, four positive numbers (None: 1 each).
        accel_sigma: white angular-acceleration density of the motion model [rad/s^2/sqrt(Hz)]
            (the constant-velocity random walk). Default 3.
        command_sigma: std of the commanded angular velocity as a measure of the true one [rad/s]
            (used when ``update`` gets ``omega``). Default 0.003.
        bias_sigma: random-walk density of a compensated bias [m/sqrt(s)]. Default 1e-5.
        drift_sigma: the same once the bias is classified as a drift [m/sqrt(s)]. Default 1e-3.
        initial_omega_sigma: std of the angular velocity at (re)initialisation [rad/s]. Default 1.
        false_alarm_rate: per-sample rate of the innovation test (chi-square). Default 1e-5.
        isolation_rate: rate of the consistency tests of the isolation (a three-leg subset, a
            single leg) [1]. Default 1e-3.
        confirm_samples: consecutive inconsistent samples that make an outlier a fault. Default 3.
        readmit_samples: consecutive consistent samples that readmit a stuck leg. Default 10.
        window: samples of the sliding-window isolation of slow drifts (``FaultIsolator``, a
            constant bias over the window), 10..100000, or None to switch it off. Default 100.
        window_stride: the window test sees every ``window_stride``-th sample (a slow drift does
            not need every sample). None (default): ``max(1, round(0.05 s / dt))``, 5 at 100 Hz,
            50 at 1 kHz.
        cusum_threshold: threshold ``h`` of the two-sided CUSUM on the normalised parity (reference
            0.5, parity clipped to +-4) [1], or None to switch it off. It flags an offset of the
            parity that persists below the per-sample test (a slow drift absorbed into the pose:
            ``fault_detected`` from the threshold until the CUSUM is back at zero or a leg is
            isolated, against the shadow pose dead-reckoned from before the drag), and classifies
            a leg isolated after such an offset as a drift (the pose was dragged, so the rotation
            covariance is released). Default 14: on healthy sensors whose noise is ``sigma`` one
            alarm in about 3.6 million samples (simulated), an hour at 1 kHz; at 1.2 times ``sigma``
            one in 6.6e4.
        process_threshold: threshold of the process-noise test [1], or None for a fixed process
            noise. The test compares the exponentially weighted mean of the pose innovation (the
            four-leg least-squares rotation the innovations ask for) with its covariance (~ chi2_3 on
            a consistent filter), less what a fault on one leg could explain given the mean parity.
            At the threshold the process noise (``command_sigma^2``, or ``accel_sigma^2`` without a
            command) is multiplied by 4 (at most 1e4) and the rotation covariance released by one
            four-leg solution's covariance: a command that is not the motion (a lag, a scale error,
            leg rates held over the sample instead of the angular velocity) no longer drags the pose
            outside its covariance and onto a healthy leg. Default 30.
        process_window: time constant of the test's weighted means [s]. Default 0.2.
        process_hold: the raised scale is halved after this long with the test's statistic below
            half its threshold [s]. Default 5.
        xtol: step tolerance of the iterated update [rad]; None (default): ``1e-3 sigma / (1 m)``.
        max_iter: iterations of the update (>= 1). Default 3.
    """

    sigma: float = 1e-4
    dt: float = 0.01
    weights: tuple[float, float, float, float] | None = None
    accel_sigma: float = 3.0
    command_sigma: float = 0.003
    bias_sigma: float = 1e-5
    drift_sigma: float = 1e-3
    initial_omega_sigma: float = 1.0
    false_alarm_rate: float = 1e-5
    isolation_rate: float = 1e-3
    confirm_samples: int = 3
    readmit_samples: int = 10
    window: int | None = 100
    window_stride: int | None = None
    cusum_threshold: float | None = 14.0
    process_threshold: float | None = 30.0
    process_window: float = 0.2
    process_hold: float = 5.0
    xtol: float | None = None
    max_iter: int = 3

    def __post_init__(self) -> None:
        sigma, weights = _sensor_model(self.sigma, self.weights)
        checked: dict[str, Any] = {
            "sigma": sigma,
            "dt": as_positive_scalar(self.dt, "dt", "s"),
            "weights": weights,
            "accel_sigma": as_positive_scalar(self.accel_sigma, "accel_sigma", "rad/s^2/sqrt(Hz)"),
            "command_sigma": as_positive_scalar(self.command_sigma, "command_sigma", "rad/s"),
            "bias_sigma": as_positive_scalar(self.bias_sigma, "bias_sigma", "m/sqrt(s)", zero_ok=True),
            "drift_sigma": as_positive_scalar(self.drift_sigma, "drift_sigma", "m/sqrt(s)"),
            "initial_omega_sigma": as_positive_scalar(self.initial_omega_sigma, "initial_omega_sigma", "rad/s"),
            "false_alarm_rate": check_rate(self.false_alarm_rate, "false_alarm_rate"),
            "isolation_rate": check_rate(self.isolation_rate, "isolation_rate"),
            "confirm_samples": as_integer(self.confirm_samples, "confirm_samples", 2, 1000),
            "readmit_samples": as_integer(self.readmit_samples, "readmit_samples", 1, 100000),
            "window": None if self.window is None else as_integer(self.window, "window", 10, 100_000, what="[samples]"),
            "window_stride": None
            if self.window_stride is None
            else as_integer(self.window_stride, "window_stride", 1, 100000),
            "cusum_threshold": _optional(self.cusum_threshold, "cusum_threshold", "1"),
            "process_threshold": _optional(self.process_threshold, "process_threshold", "1"),
            "process_window": as_positive_scalar(self.process_window, "process_window", "s"),
            "process_hold": as_positive_scalar(self.process_hold, "process_hold", "s"),
            "xtol": _optional(self.xtol, "xtol", "rad"),
            "max_iter": as_integer(self.max_iter, "max_iter", 1, 100),
        }
        if checked["window"] is None and checked["window_stride"] is not None:
            raise InputError("window_stride sets the isolation window's sampling: it needs a window")
        for name, value in checked.items():
            object.__setattr__(self, name, value)  # the frozen dataclass's own normalisation

    @classmethod
    def preset(cls, rate: int, **changes: Any) -> FilterSettings:
        """:data:`FILTER_PRESETS` ``[rate]`` [Hz] with ``changes`` (validated)."""
        if rate not in FILTER_PRESETS:
            raise InputError(f"no filter preset for {rate!r} Hz; presets: {sorted(FILTER_PRESETS)}")
        return FILTER_PRESETS[rate].replace(**changes)

    def resolved_window_stride(self) -> int:
        """``window_stride``, or its default from ``dt`` [samples]."""
        return max(1, round(0.05 / self.dt)) if self.window_stride is None else self.window_stride

    def resolved_xtol(self) -> float:
        """``xtol``, or its default from ``sigma`` [rad]."""
        return 1e-3 * self.sigma if self.xtol is None else self.xtol


#: the settings tuned for 100 Hz and 1 kHz [Hz] (``OrientationFilter(robot, FILTER_PRESETS[1000])``;
#: ``FilterSettings.preset(1000, sigma=...)`` for a changed copy)
FILTER_PRESETS: dict[int, FilterSettings] = {
    100: FilterSettings(dt=0.01, accel_sigma=3.0, command_sigma=0.003, confirm_samples=3, readmit_samples=10),
    1000: FilterSettings(dt=0.001, accel_sigma=3.0, command_sigma=0.003, confirm_samples=5, readmit_samples=50),
}
