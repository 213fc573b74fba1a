"""The settings of :class:`~shoulder_opt.estimation.filter.OrientationFilter`: one frozen value,
validated once, apart from the filter that runs them (as ``TrackingProblem`` is for the MPC).

``FilterSettings()`` holds the defaults (100 Hz); :data:`FILTER_PRESETS` the tuned values for 100 Hz
and 1 kHz; ``FilterSettings.preset(1000, sigma=2e-4)`` or ``settings.replace(window=None)`` give a
changed copy, validated again. Settings that derive from others when None (``window_stride`` from
``dt``, ``xtol`` from ``sigma``) stay None here and are resolved by the filter
(:meth:`FilterSettings.resolved_window_stride`, :meth:`FilterSettings.resolved_xtol`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from shoulder_opt._validation import as_finite_scalar, as_integer
from shoulder_opt.errors import InputError
from shoulder_opt.estimation.faults import check_rate
from shoulder_opt.kinematics.least_squares import check_sigma, check_weights

__all__ = ["FILTER_PRESETS", "FilterSettings"]


def _positive(value: object, name: str, unit: str, zero_ok: bool = False) -> float:
    v = as_finite_scalar(value, name, unit)
    if v < 0.0 or (v == 0.0 and not zero_ok):
        raise InputError(f"{name} must be {'>= 0' if zero_ok else 'positive'} [{unit}], got {v}")
    return v


@dataclass(frozen=True)
class FilterSettings:
    """What :class:`~shoulder_opt.estimation.filter.OrientationFilter` assumes and how it decides.

    Raises :class:`~shoulder_opt.errors.InputError` naming the field on a bad value. Numbers are
    stored as ``float`` / ``int``, ``weights`` as a tuple of four floats.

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
            constant bias over the window), or None to switch it off. Default 100.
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
        sigma = check_sigma(self.sigma)
        if sigma is None:
            raise InputError("sigma must be a positive length noise level [m], got None")
        w = check_weights(self.weights)
        if np.any(w <= 0.0):
            raise InputError(
                f"weights must be four positive numbers (the redundant leg is the fault check), got {w.tolist()}"
            )
        checked: dict[str, Any] = {
            "sigma": sigma,
            "dt": _positive(self.dt, "dt", "s"),
            "weights": None if self.weights is None else tuple(float(x) for x in w),
            "accel_sigma": _positive(self.accel_sigma, "accel_sigma", "rad/s^2/sqrt(Hz)"),
            "command_sigma": _positive(self.command_sigma, "command_sigma", "rad/s"),
            "bias_sigma": _positive(self.bias_sigma, "bias_sigma", "m/sqrt(s)", zero_ok=True),
            "drift_sigma": _positive(self.drift_sigma, "drift_sigma", "m/sqrt(s)"),
            "initial_omega_sigma": _positive(self.initial_omega_sigma, "initial_omega_sigma", "rad/s"),
            "false_alarm_rate": check_rate(self.false_alarm_rate, "false_alarm_rate"),
            "isolation_rate": check_rate(self.isolation_rate, "isolation_rate"),
            "confirm_samples": as_integer(self.confirm_samples, "confirm_samples", 2, 1000),
            "readmit_samples": as_integer(self.readmit_samples, "readmit_samples", 1, 100000),
            "window": None if self.window is None else as_integer(self.window, "window", 10, what="[samples]"),
            "window_stride": None
            if self.window_stride is None
            else as_integer(self.window_stride, "window_stride", 1, 100000),
            "cusum_threshold": None
            if self.cusum_threshold is None
            else _positive(self.cusum_threshold, "cusum_threshold", "1"),
            "process_threshold": None
            if self.process_threshold is None
            else _positive(self.process_threshold, "process_threshold", "1"),
            "process_window": _positive(self.process_window, "process_window", "s"),
            "process_hold": _positive(self.process_hold, "process_hold", "s"),
            "xtol": None if self.xtol is None else _positive(self.xtol, "xtol", "rad"),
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

    def replace(self, **changes: Any) -> FilterSettings:
        """A copy with ``changes`` (validated); an unknown name is an :class:`InputError`."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise InputError(f"FilterSettings has no setting {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)

    @property
    def weight_array(self) -> np.ndarray:
        """``weights`` as a read-only array. Shape (4,) [1]."""
        w = np.ones(4) if self.weights is None else np.array(self.weights)
        w.flags.writeable = False
        return w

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
