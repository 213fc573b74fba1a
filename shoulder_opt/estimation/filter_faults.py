"""Fault logic of :class:`~shoulder_opt.estimation.filter.OrientationFilter`: statuses, fault
classes and the per-leg state machine (:class:`FaultTracker`).

Single-fault model: at most one leg is tracked at a time.

1. **Onset.** The kernel's innovation test isolates leg k at the sample where it becomes
   inconsistent with the prediction (``ISOLATED``: the three other legs agree with the prediction,
   every subset containing k does not); the sample is updated from the three others
   (``spike_rejected``) and k is left out while it is *suspect*.
2. **Spike or fault.** A suspect leg consistent again (``y_k^2 / S_kk <= chi2_1(1 - isolation_rate)``)
   on ``CLEAR_SAMPLES`` (2) consecutive samples before ``confirm_samples`` inconsistent ones was a
   spike (readmitted). Otherwise (``fault_isolated`` for
   ``confirm_samples - 1`` samples) it is classified: a reading frozen (bit-identical) over the
   whole suspicion is **stuck** (left out until it moves again and passes ``readmit_samples``
   consistency tests); offsets that scatter by more than five noise levels about their mean are
   **spikes** (the leg is used again); else a **bias**: the mean offset ``l_k - l_k(R_post)`` over the suspicion
   starts the leg's bias state (a random walk of density ``bias_sigma^2``) and the leg is used again,
   bias subtracted.
3. **Drift.** A compensated bias that moves by more than five standard deviations from its start,
   or that is re-isolated with a different value, is a **drift** (random-walk density
   ``drift_sigma^2``). Slow drifts below the per-sample test are found by the sliding-window test
   (:class:`~shoulder_opt.estimation.faults.FaultIsolator`) on the innovation parity of every
   ``window_stride``-th sample, as in
   :class:`~shoulder_opt.estimation.estimator.OrientationEstimator`; the isolated leg's bias starts
   at the window's estimate.
4. **Readmission.** A compensated leg re-isolated with an offset consistent with zero (bias gone) is
   readmitted (``readmitted``) and its bias state switched off.
5. **Dropout.** A missing channel (NaN, inf, <= 0) is left out of that sample (``dropout``).
"""

from __future__ import annotations

import math
from enum import Enum
from typing import Protocol

import numpy as np

from shoulder_opt.estimation import filter_model as fm
from shoulder_opt.estimation.faults import FaultIsolator
from shoulder_opt.status import StatusEnum

__all__ = ["FaultTracker", "FilterStatus", "SensorFaultClass"]


class FilterStatus(StatusEnum, ok=(
    "ok", "initialised", "reinitialised", "readmitted", "spike_rejected", "fault_isolated",
    "bias_compensated", "drift_compensated", "stuck_excluded", "dropout",
)):  # fmt: skip
    """Status of one :meth:`OrientationFilter.update`. ``.ok``: the estimate is a checked filter
    estimate (every status but ``fault_detected`` and ``predicted``).

    - ``ok``: four legs, consistent with the prediction; ``initialised`` / ``reinitialised``: the
      per-sample least squares started (restarted after a pose jump) the filter;
    - ``spike_rejected``: one leg inconsistent this sample, left out (three-leg update);
    - ``fault_isolated``: that leg stays inconsistent, left out while the fault is classified;
    - ``bias_compensated`` / ``drift_compensated``: its bias is estimated and subtracted (four legs);
    - ``stuck_excluded``: its reading is frozen while the pose moves, left out;
    - ``dropout``: a channel is missing (NaN, inf or <= 0) this sample, three-leg update;
    - ``readmitted``: the leg passed the readmission test and is used again;
    - ``fault_detected`` (not ok): the lengths disagree with the prediction and no single leg
      explains it (updated anyway, so possibly biased; grossly inconsistent lengths, and lengths
      that disagree among themselves after a pose jump, are not used: the prediction is kept);
    - ``predicted`` (not ok): fewer than three usable lengths, prediction only.
    """

    OK = "ok"
    INITIALISED = "initialised"
    REINITIALISED = "reinitialised"
    READMITTED = "readmitted"
    SPIKE_REJECTED = "spike_rejected"
    FAULT_ISOLATED = "fault_isolated"
    BIAS_COMPENSATED = "bias_compensated"
    DRIFT_COMPENSATED = "drift_compensated"
    STUCK_EXCLUDED = "stuck_excluded"
    DROPOUT = "dropout"
    FAULT_DETECTED = "fault_detected"
    PREDICTED = "predicted"


class SensorFaultClass(str, Enum):
    """Class of a length-sensor fault (``str`` enum: ``fault == "bias"`` works)."""

    BIAS = "bias"
    DRIFT = "drift"
    STUCK = "stuck"
    SPIKES = "spikes"
    DROPOUT = "dropout"

    def __str__(self) -> str:
        return str.__str__(self)


class FilterHost(Protocol):
    """What :class:`FaultTracker` needs of the filter."""

    isolator: FaultIsolator | None
    thresholds: dict[str, float]
    confirm_samples: int
    readmit_samples: int
    window_stride: int
    bias_sigma: float
    drift_sigma: float

    def set_bias(self, leg: int, value: float, variance: float, density: float) -> None: ...
    def clear_bias(self, leg: int) -> None: ...
    def set_excluded(self, leg: int, excluded: bool) -> None: ...
    def release_rotation(self, leg: int) -> None: ...
    def bias_variance(self, leg: int) -> float: ...
    def leg_variance(self, leg: int) -> float: ...
    def previous_lengths(self) -> list[float]: ...


_SUSPECT, _STUCK, _COMPENSATED = 1, 2, 3
#: consecutive consistent samples that clear a suspect leg (a spike); a slowly growing fault at the
#: noise edge passes one test now and then
CLEAR_SAMPLES = 2
_S = FilterStatus
_F = SensorFaultClass
#: what the tracker returns per sample: (status, fault class, faulty leg)
Outcome = tuple[FilterStatus, SensorFaultClass | None, int | None]


class FaultTracker:
    """Per-sample fault state of one filter (module docstring). ``leg``: the tracked leg or None;
    ``fault``: its class once classified; ``history``: ``(sample, event, leg, fault)`` tuples of
    every isolation, classification and readmission."""

    def __init__(self, host: FilterHost) -> None:
        self.host = host
        self.leg: int | None = None
        self.fault: SensorFaultClass | None = None
        self.history: list[tuple[int, str, int, str | None]] = []
        self._phase = 0
        self._count = 0
        self._offsets: list[float] = []
        self._frozen = True
        self._rebias = False
        self._clean = 0
        self._ok_run = 0
        self._b0 = self._v0 = 0.0
        self._sample = 0
        self._unexplained = -(10**9)  # last sample with an unexplained inconsistency
        self._t_leg = host.thresholds["leg"]

    def unexplained(self) -> None:
        """Note a sample whose lengths no single-leg fault and no pose explain (kept out of the
        update by the filter)."""
        self._sample += 1
        self._unexplained = self._sample

    def _log(self, event: str, leg: int) -> None:
        self.history.append((self._sample, event, leg, None if self.fault is None else self.fault.value))

    def after_step(self, code: int, l: np.ndarray, out: np.ndarray) -> Outcome:
        """``(status, fault, faulty_leg)`` of a sample after the kernel's step ``code``; adjusts the
        filter (exclusions, bias states). ``l``: the lengths (4,) [m]; ``out``: the kernel output."""
        self._sample += 1
        lv = l.tolist()
        if code == fm.PREDICTED:
            return _S.PREDICTED, self.fault, self.leg
        if code == fm.GROSS_OUTLIER:
            self._unexplained = self._sample
            return _S.FAULT_DETECTED, self.fault, self.leg
        missing = -1
        for i in range(4):
            if not (lv[i] > 0.0 and lv[i] < math.inf):
                missing = i
        k = self.leg
        if k is None:
            if code == fm.ISOLATED:
                j = int(out[fm.O_LEG])
                self._suspect(j, out, lv, False)
                return _S.SPIKE_REJECTED, _F.SPIKES, j
            if missing >= 0:
                return _S.DROPOUT, _F.DROPOUT, missing
            if self.host.isolator is not None and self._sample % self.host.window_stride == 0:
                found = self._window(out)
                if found is not None:
                    return _S.BIAS_COMPENSATED, _F.BIAS, found
            if code == fm.UPDATED:
                return _S.OK, None, None
            self._unexplained = self._sample
            return _S.FAULT_DETECTED, None, None
        if self._phase == _SUSPECT:
            return self._on_suspect(k, out, lv)
        if self._phase == _STUCK:
            consistent = out[fm.O_NIS_LEG + k] <= self._t_leg
            moved = lv[k] != self.host.previous_lengths()[k]
            self._ok_run = self._ok_run + 1 if (consistent and moved) else 0
            if self._ok_run >= self.host.readmit_samples:
                return self._readmit(k)
            return _S.STUCK_EXCLUDED, _F.STUCK, k
        # compensated bias / drift
        if code == fm.ISOLATED:
            j = int(out[fm.O_LEG])
            if j == k:
                self._suspect(k, out, lv, True)
            return _S.SPIKE_REJECTED, _F.SPIKES, j
        if missing >= 0:
            return _S.DROPOUT, _F.DROPOUT, missing
        if self.fault is _F.BIAS:
            b = out[fm.O_BIAS + k]
            if abs(b - self._b0) > 5.0 * math.sqrt(self._v0 + self.host.bias_variance(k)):
                self._to_drift(k, b)
        if code == fm.UNEXPLAINED:
            self._unexplained = self._sample
            return _S.FAULT_DETECTED, self.fault, k
        return (_S.BIAS_COMPENSATED if self.fault is _F.BIAS else _S.DRIFT_COMPENSATED), self.fault, k

    # ------------------------------------------------------------------ steps
    def _suspect(self, k: int, out: np.ndarray, lv: list[float], rebias: bool) -> None:
        self.leg, self._phase, self._count, self._rebias = k, _SUSPECT, 1, rebias
        self._offsets = [out[fm.O_POST + k] + out[fm.O_BIAS + k]]
        self._frozen = True
        self._clean = 0
        self._last = lv[k]
        self.host.set_excluded(k, True)
        self._log("suspect", k)

    def _on_suspect(self, k: int, out: np.ndarray, lv: list[float]) -> Outcome:
        x = lv[k]
        if not (x > 0.0 and x < math.inf):
            return _S.DROPOUT, _F.DROPOUT, k
        if out[fm.O_NIS_LEG + k] <= self._t_leg:
            self._clean += 1
            if self._clean < CLEAR_SAMPLES:
                return _S.FAULT_ISOLATED, self.fault, k
            # consistent again: the outlier was a spike (or a short burst): use the leg again
            self.host.set_excluded(k, False)
            self._log("spike_cleared", k)
            if self._rebias:
                self._phase = _COMPENSATED
                return (_S.BIAS_COMPENSATED if self.fault is _F.BIAS else _S.DRIFT_COMPENSATED), self.fault, k
            self.leg, self._phase, self.fault = None, 0, None
            return _S.OK, None, None
        self._clean = 0
        self._count += 1
        self._offsets.append(out[fm.O_POST + k] + out[fm.O_BIAS + k])
        self._frozen = self._frozen and x == self._last
        self._last = x
        if self._count < self.host.confirm_samples:
            return _S.FAULT_ISOLATED, self.fault, k
        return self._classify(k)

    def _classify(self, k: int) -> Outcome:
        host = self.host
        n = len(self._offsets)
        mean = sum(self._offsets) / n
        var = 2.0 * host.leg_variance(k) / n
        if self._frozen:
            if self._rebias:
                host.clear_bias(k)
                host.set_excluded(k, True)
            self._phase, self.fault, self._ok_run = _STUCK, _F.STUCK, 0
            self._log("classified", k)
            return _S.STUCK_EXCLUDED, _F.STUCK, k
        if max(abs(o - mean) for o in self._offsets) > 5.0 * math.sqrt(2.0 * host.leg_variance(k)):
            # offsets that no single bias explains (outliers of both signs): spikes, rejected
            host.set_excluded(k, False)
            self._log("spikes", k)
            if self._rebias:
                self._phase = _COMPENSATED
            else:
                self.leg, self._phase, self.fault = None, 0, None
            return _S.SPIKE_REJECTED, _F.SPIKES, k
        if self._rebias and abs(mean) <= 4.0 * math.sqrt(var):
            return self._readmit(k)
        if self._rebias:  # a compensated bias that changed: a drift (or a new bias; the drift covers both)
            host.set_bias(k, self._offsets[-1], host.leg_variance(k), host.drift_sigma**2)
            host.release_rotation(k)
            self._phase, self.fault = _COMPENSATED, _F.DRIFT
            self._log("classified", k)
            return _S.DRIFT_COMPENSATED, _F.DRIFT, k
        host.set_bias(k, mean, var, host.bias_sigma**2)
        if self._sample - self._unexplained <= 2 * host.confirm_samples + 10:
            host.release_rotation(k)  # the fault grew before it was isolated: the pose was dragged
        self._b0, self._v0 = mean, var
        self._phase, self.fault = _COMPENSATED, _F.BIAS
        self._log("classified", k)
        return _S.BIAS_COMPENSATED, _F.BIAS, k

    def _to_drift(self, k: int, b: float) -> None:
        self.host.set_bias(k, b, max(self.host.bias_variance(k), self.host.leg_variance(k)), self.host.drift_sigma**2)
        self.host.release_rotation(k)
        self.fault = _F.DRIFT
        self._log("classified", k)

    def _readmit(self, k: int) -> Outcome:
        self.host.clear_bias(k)
        self._log("readmitted", k)
        self.leg, self.fault, self._phase = None, None, 0
        if self.host.isolator is not None:
            self.host.isolator.reset()
        return _S.READMITTED, None, None

    def _window(self, out: np.ndarray) -> int | None:
        """Feed the sliding-window isolation with this sample's parity; the leg it isolates, if any."""
        iso = self.host.isolator
        if iso is None:
            return None
        z = out[fm.O_PARITY]
        a = out[fm.O_A : fm.O_A + 4].tolist()
        if not (
            math.isfinite(z)
            and math.isfinite(a[0])
            and math.isfinite(a[1])
            and math.isfinite(a[2])
            and math.isfinite(a[3])
        ):
            return None
        iso.push([z / ai if ai != 0.0 else 0.0 for ai in a], a)
        leg, bias = iso.decide_leg()
        if leg is None:
            return None
        iso.reset()
        v = self.host.leg_variance(leg)
        self.host.set_bias(leg, bias, v, self.host.bias_sigma**2)
        self.host.release_rotation(leg)
        self.leg, self._phase, self.fault = leg, _COMPENSATED, _F.BIAS
        self._b0, self._v0 = bias, v
        self._log("window_isolated", leg)
        return leg
