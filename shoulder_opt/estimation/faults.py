"""Length-sensor fault detection and isolation from the one redundant leg.

Parity. Four lengths over-determine three angles; to first order the weighted least-squares
residual ``W^1/2 (l - l(R_hat))`` equals ``n_w n_w^T W^1/2 e`` for measurement error ``e``,
with ``n_w`` the unit null vector of ``(W^1/2 J)^T``. Its signed size, normalised by the noise
level, is the parity ``z = n_w^T W^1/2 (l - l(R_hat)) / sigma``: ``z ~ N(0, 1)`` on healthy
sensors (``Var(e_i) = sigma^2 / w_i``).

Detection (one sample). ``z^2 > chi2_1^-1(1 - alpha)`` flags an inconsistent set of lengths at
false-alarm rate ``alpha``. A bias ``b`` on leg i gives ``z = b a_i`` with sensitivity
``a_i = n_w,i sqrt(w_i) / sigma`` [1/m], so the bias detected with probability ``P_d`` at a pose
is ``|b| >= (z_{1-alpha/2} + z_{P_d}) sigma / (|n_w,i| sqrt(w_i))`` (:func:`detectable_bias`).
At the default geometry and unit weights ``|n_i| = 0.5`` at home, so with ``sigma = 1e-4 m``
and ``alpha = 1e-3`` a bias of about 1 mm is detected with 99 % probability there; but every
``n_i`` passes through zero inside the workspace (``n_i ~ DM_i``, the minor determinant of the
three-leg mechanism without leg i, paper section 5), and near those poses a fault on leg i is
invisible: its effect lies in the range of J and is absorbed into a wrong pose.

Isolation (a window of samples). In one snapshot every single-leg fault produces the same
parity direction, so one sample cannot say which leg is faulty. A persistent bias on leg i
gives ``z_k = b a_i(pose_k)`` over samples k. Under hypothesis j the least-squares bias
``b_j = sum a_j z / sum a_j^2`` leaves ``SSR_j = sum z^2 - (sum a_j z)^2 / sum a_j^2``, which is
``chi2(K - 1)`` for the true leg and larger for the others by about
``b^2 sum a_i^2 sin^2(angle between the vectors a_i and a_j over the window)``: the hypotheses
separate only when the ratios ``n_i / n_j`` change along the window, i.e. with motion. Without
motion (or along paths where the ratios stay constant) no number of samples isolates the leg.
The isolator (a generalised likelihood-ratio test over a sliding window) declares leg ``j*``
when (1) the bias under ``j*`` is significant, ``(sum a z)^2 / sum a^2 > chi2_1^-1(1 - alpha)``,
(2) the single-bias model explains the window, ``SSR_j* <= chi2_{K-1}^-1(1 - alpha)``, and
(3) every other hypothesis is worse by a margin, ``SSR_j - SSR_j* >= threshold`` (a
log-likelihood ratio of ``threshold / 2``; default 25, a wrong isolation has likelihood ratio
below ``exp(-12.5)``). For a 5 mm bias at ``sigma = 1e-4 m`` and ``|n_i| ~ 0.4`` the margin
grows like ``K (50 * 0.4)^2 sin^2``: over 100 samples a relative change of the ratios
``n_i / n_j`` of about 2.5 % suffices, a few degrees of motion in most of the workspace.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np
from numpy.typing import ArrayLike
from scipy import special

from shoulder_opt._validation import as_finite_scalar, as_integer, real_array
from shoulder_opt.errors import InputError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.kinematics.least_squares import check_sigma, check_weights

__all__ = ["FaultIsolator", "detectable_bias", "detection_threshold"]

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


def chi2_quantile(p: float | np.ndarray, dof: float | np.ndarray) -> np.ndarray:
    """Quantile ``p`` of the chi-square distribution with ``dof`` degrees of freedom (as
    scipy.stats' ``chi2.ppf``, through ``scipy.special``: importing scipy.stats costs seconds)."""
    return 2.0 * special.gammaincinv(np.asarray(dof, dtype=float) / 2.0, p)


def normal_quantile(p: float) -> float:
    """Quantile ``p`` of the standard normal distribution (scipy.stats' ``norm.ppf``)."""
    return float(special.ndtri(p))


def check_rate(rate: object, name: str) -> float:
    """A probability in (0, 0.5), else :class:`InputError`."""
    r = as_finite_scalar(rate, name, "1")
    if not 0.0 < r < 0.5:
        raise InputError(f"{name} must be a probability in (0, 0.5), got {r}")
    return r


def detection_threshold(false_alarm_rate: float = 1e-3) -> float:
    """Threshold on ``z^2`` (normalised parity squared) for a per-sample test at this rate."""
    return float(chi2_quantile(1.0 - check_rate(false_alarm_rate, "false_alarm_rate"), 1))


def detectable_bias(
    robot: HydraulicShoulder,
    angles: ArrayLike,
    sigma: float,
    false_alarm_rate: float = 1e-3,
    detection_probability: float = 0.99,
    weights: ArrayLike | None = None,
) -> np.ndarray:
    """Smallest bias on each leg detected with ``detection_probability`` in one sample.

    Args:
        robot: :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder`.
        angles: pose(s). Shape (3,) or (N, 3) [rad].
        sigma: length noise level [m].  weights: (4,) relative inverse variances (default 1).
    Returns:
        ``|b|_min`` per leg, shape (4,) or (N, 4) [m]; inf where ``n_i = 0`` (fault invisible).
    """
    s = check_sigma(sigma)
    if s is None:
        raise InputError("detectable_bias needs the length noise level sigma [m], got None")
    w = check_weights(weights)
    if np.any(w <= 0):
        raise InputError("detectable_bias needs four positive weights (no redundancy otherwise)")
    pd = as_finite_scalar(detection_probability, "detection_probability", "1")
    if not 0.5 <= pd < 1.0:
        raise InputError(f"detection_probability must lie in [0.5, 1), got {pd}")
    alpha = check_rate(false_alarm_rate, "false_alarm_rate")
    n = robot.null_vector(angles)
    nw = n / np.sqrt(w)
    nw = nw / np.linalg.norm(nw, axis=-1, keepdims=True)
    k = normal_quantile(1.0 - alpha / 2.0) + normal_quantile(pd)
    with np.errstate(divide="ignore"):
        return k * s / (np.abs(nw) * np.sqrt(w))


#: the two-sided parity CUSUM of :class:`~shoulder_opt.estimation.filter.OrientationFilter` and
#: :class:`~shoulder_opt.estimation.estimator.OrientationEstimator` (:func:`cusum_step`): its
#: reference [1] (each side accumulates ``z - CUSUM_REF`` of one sign: it grows under a persistent
#: parity offset above half a noise level and decays on healthy sensors), the cap of each side (a
#: multiple of the threshold) and the clip of the parity [1]
CUSUM_REF, CUSUM_CAP, CUSUM_CLIP = 0.5, 2.0, 4.0


@_jit
def cusum_step(g_pos: float, g_neg: float, z: float, cap: float) -> tuple[float, float]:
    """One sample of the two-sided CUSUM on the normalised parity ``z`` [1], clipped to
    ``+-CUSUM_CLIP`` (one outlier is the per-sample test's business, not a persistent offset), each
    side held at most at ``cap`` (so that it falls back to zero soon after an offset ends): the new
    ``(g+, g-)``."""
    z = min(CUSUM_CLIP, max(-CUSUM_CLIP, z))
    return min(cap, max(0.0, g_pos + z - CUSUM_REF)), min(cap, max(0.0, g_neg - z - CUSUM_REF))


#: layout of the isolator's state vector (:attr:`FaultIsolator.state`): samples held, index of the
#: oldest, pushes so far, window, min_samples, significance and margin thresholds, the running sums
#: per hypothesis (``sum a^2``, ``sum a^2 b``, ``sum a^2 b^2``; 4 each), the consistency bounds
#: ``chi2_{K-1}^-1(1 - alpha)`` for K = 0..window, then the ring buffer (window, 8): ``b_0..3, a_0..3``
I_N, I_HEAD, I_PUSHES, I_WIN, I_MIN, I_TBIAS, I_THR, I_S, I_TFIT = 0, 1, 2, 3, 4, 5, 6, 7, 19


def isolator_size(window: int) -> int:
    """Length of the state vector of a window of ``window`` samples."""
    return I_TFIT + window + 1 + 8 * window


@_jit
def isolator_reset(iso: np.ndarray) -> None:
    """Forget every sample (the settings stay)."""
    iso[I_N] = iso[I_HEAD] = iso[I_PUSHES] = 0.0
    for i in range(12):
        iso[I_S + i] = 0.0


@_jit
def _isolator_add(iso: np.ndarray, row: int, sign: float) -> None:
    """Add (sign 1) or remove (-1) buffer row ``row`` to the running sums."""
    at = I_TFIT + int(iso[I_WIN]) + 1 + 8 * row
    for j in range(4):
        b, a = iso[at + j], iso[at + 4 + j]
        w = sign * a * a
        iso[I_S + j] += w
        iso[I_S + 4 + j] += w * b
        iso[I_S + 8 + j] += w * b * b


@_jit
def isolator_push(iso: np.ndarray, item: np.ndarray) -> None:
    """Add one sample ``item`` = (bias implied on each leg (4) [m], sensitivities (4) [1/m])."""
    win, n, head = int(iso[I_WIN]), int(iso[I_N]), int(iso[I_HEAD])
    if n == win:  # full: the oldest leaves, its row takes the new sample
        _isolator_add(iso, head, -1.0)
        row = head
        iso[I_HEAD] = (head + 1) % win
    else:
        row = (head + n) % win
        iso[I_N] = n + 1
    at = I_TFIT + win + 1 + 8 * row
    for i in range(8):
        iso[at + i] = item[i]
    _isolator_add(iso, row, 1.0)
    iso[I_PUSHES] += 1.0
    if iso[I_PUSHES] % win == 0.0:  # refresh the running sums (no drift)
        for i in range(12):
            iso[I_S + i] = 0.0
        for r in range(int(iso[I_N])):
            _isolator_add(iso, r, 1.0)


@_jit
def isolator_statistics_into(iso: np.ndarray, ssr: np.ndarray, bias: np.ndarray) -> None:
    """``SSR_j`` (4,) and the bias under each hypothesis ``b_j`` (4,) [m] of the current window."""
    for j in range(4):
        s0, s1, s2 = iso[I_S + j], iso[I_S + 4 + j], iso[I_S + 8 + j]
        if s0 > 0.0:
            ssr[j] = max(s2 - s1 * s1 / s0, 0.0)
            bias[j] = s1 / s0
        else:
            ssr[j] = s2
            bias[j] = math.nan


@_jit
def isolator_decide(iso: np.ndarray, quick: bool) -> tuple[int, float, float]:
    """``(leg or -1, bias [m], margin)`` (:meth:`FaultIsolator.decide`); with ``quick`` it returns
    ``(-1, nan, 0)`` at once while no hypothesis has a significant bias (condition (1))."""
    K = int(iso[I_N])
    if K < iso[I_MIN]:
        return -1, math.nan, 0.0
    t = iso[I_TBIAS]
    if quick:
        any_significant = False
        for j in range(4):
            s0, s1 = iso[I_S + j], iso[I_S + 4 + j]
            if s0 > 0.0 and s1 * s1 / s0 > t:
                any_significant = True
        if not any_significant:
            return -1, math.nan, 0.0
    ssr, bias = np.empty(4), np.empty(4)
    isolator_statistics_into(iso, ssr, bias)
    j = 0
    for i in range(1, 4):
        if ssr[i] < ssr[j]:
            j = i
    second = math.inf
    for i in range(4):
        if i != j and ssr[i] < second:
            second = ssr[i]
    margin = second - ssr[j]
    s0, s1 = iso[I_S + j], iso[I_S + 4 + j]
    significant = s0 > 0.0 and s1 * s1 / s0 > t
    consistent = ssr[j] <= iso[I_TFIT + K - 1]
    if significant and consistent and margin >= iso[I_THR]:
        return j, bias[j], margin
    return -1, math.nan, margin


class FaultIsolator:
    """Sliding-window GLR isolation of a constant bias on one of the four legs.

    Args:
        window: samples kept (K) [1], >= 10.
        false_alarm_rate: ``alpha`` of the bias-significance and consistency tests.
        threshold: required margin ``SSR_j - SSR_j*`` over every other hypothesis [1].
        min_samples: samples needed before a decision (default ``window // 2``).

    Feed it with :meth:`push` (the bias implied on each leg and the four sensitivities ``a_j``
    [1/m]); :meth:`decide` returns ``(leg, bias [m], margin)`` or ``(None, nan, margin)``. The
    window lives in :attr:`state` (numba kernels :func:`isolator_push`, :func:`isolator_decide`:
    the filter's kernel runs them on the same vector).
    """

    def __init__(
        self, window: int = 100, false_alarm_rate: float = 1e-3, threshold: float = 25.0, min_samples: int | None = None
    ) -> None:
        self.window = as_integer(window, "window", 10, what="[samples]")
        if min_samples is None:
            min_samples = self.window // 2
        if (
            isinstance(min_samples, bool)
            or not isinstance(min_samples, (int, np.integer))
            or not 3 <= min_samples <= self.window
        ):
            raise InputError(f"min_samples must be an integer in [3, window], got {min_samples!r}")
        self.min_samples = int(min_samples)
        self.false_alarm_rate = check_rate(false_alarm_rate, "false_alarm_rate")
        self.threshold = as_finite_scalar(threshold, "threshold", "1")
        if self.threshold <= 0:
            raise InputError(f"threshold must be positive, got {self.threshold}")
        #: the window's state vector (layout ``I_*`` of this module), shape (``isolator_size(window)``,)
        self.state = np.zeros(isolator_size(self.window))
        st = self.state
        st[I_WIN], st[I_MIN], st[I_THR] = self.window, self.min_samples, self.threshold
        st[I_TBIAS] = chi2_quantile(1.0 - self.false_alarm_rate, 1)
        # consistency bound chi2_{K-1}^-1(1 - alpha) for every window fill K
        st[I_TFIT] = math.inf
        st[I_TFIT + 1 : I_TFIT + self.window + 1] = chi2_quantile(
            1.0 - self.false_alarm_rate, np.arange(1, self.window + 1)
        )
        self._item = np.zeros(8)
        # compile (first time ever) or load the kernels now, not in the first control sample
        isolator_push(self.state.copy(), self._item)
        isolator_decide(self.state, True)
        isolator_statistics_into(self.state, np.empty(4), np.empty(4))
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        isolator_reset(self.state)

    def __len__(self) -> int:
        return int(self.state[I_N])

    def push(self, biases: Sequence[float], a: Sequence[float]) -> None:
        """Add one sample: the bias ``b_j`` [m] implied on each leg j and sensitivities ``a_j``
        [1/m] (``b_j`` has std ``1 / |a_j|``; to first order ``b_j = z / a_j``)."""
        for name, value, unit, at in (("biases", biases, "m", slice(0, 4)), ("a", a, "1/m", slice(4, 8))):
            arr = real_array(value, name, "(4,)", unit, InputError)  # any reals: the kernels' own values
            if arr.shape != (4,):
                raise InputError(f"{name} must have shape (4,) [{unit}], got shape {arr.shape}")
            self._item[at] = arr
        isolator_push(self.state, self._item)

    def statistics(self) -> tuple[list[float], list[float]]:
        """``(SSR_j (4), bias_j (4) [m])`` of the current window under each hypothesis."""
        ssr, bias = np.empty(4), np.empty(4)
        isolator_statistics_into(self.state, ssr, bias)
        return ssr.tolist(), bias.tolist()

    def decide_leg(self) -> tuple[int | None, float]:
        """``(leg, bias [m])`` of :meth:`decide` without the margin (the per-sample path).

        Returns ``(None, nan)`` at once while no hypothesis has a significant bias (condition
        (1)), which is the usual case on healthy sensors; otherwise the same decision as
        :meth:`decide`.
        """
        leg, bias, _ = isolator_decide(self.state, True)
        return (None, math.nan) if leg < 0 else (leg, bias)

    def decide(self) -> tuple[int | None, float, float]:
        """``(leg, bias [m], margin)``: the isolated leg (0-based) or None, its bias, the margin."""
        leg, bias, margin = isolator_decide(self.state, False)
        return (None, math.nan, margin) if leg < 0 else (leg, bias, margin)
