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

Onsets and drifts (``FaultIsolator(drift=True)``, the per-sample estimator's). A fault that starts
inside the window, or a bias that changes (a drift), is no constant over the window: the true
leg's constant fit fails condition (2), and along smooth motion another leg's constant can fit
the ramp better (the constant hypotheses named a wrong leg for a 1 mm/s drift along the 20 deg
figure-eight on every leg). Each leg's hypothesis is then the best of: a fault from an onset at
any sample that leaves at least ``min_samples`` after it (the samples before it fault-free), and
after it a constant bias ``b``, or a bias and rate ``b + r t`` (t the samples' time, from the
newest) when that lowers the SSR by more than ``chi2_1^-1(1 - alpha)``, which its score also
carries (the rate's significance, an information-criterion penalty). Conditions (1)-(3) hold with
these scores: (1) the fit's reduction of ``sum z^2`` over ``chi2_d^-1(1 - alpha)``, d its
parameters (1 or 2), (2) against ``chi2_{K-d}``; and (4) no leg's fault from a recent onset
(``RECENT_ONSET`` to ``min_samples - 1`` samples after it) scores better than the best by the
margin threshold: such a fault began too recently for its onset to be a hypothesis, every
admissible one misfits it, and a fast one (a 10-15 mm/s drift) misfitted them by so much that a
healthy leg's passed (1)-(3) by chance; the decision waits until the onset is admissible. The
scan over onsets is one pass over the window per leg (numba). ``drift=False`` (the filter's
isolator) keeps the constant bias over the whole window, with the quick exit while no bias is
significant.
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


def detection_margin(false_alarm_rate: float, detection_probability: float) -> float:
    """The normalised parity mean ``z_{1 - alpha/2} + z_{P_d}`` [1] that the one-sample test at
    false-alarm rate ``alpha`` detects with probability ``P_d`` (of :func:`detectable_bias` and the
    estimator's protection level; inputs unchecked)."""
    return normal_quantile(1.0 - false_alarm_rate / 2.0) + normal_quantile(detection_probability)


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
    k = detection_margin(alpha, pd)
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
#: oldest, pushes so far, window, min_samples, the significance threshold of a bias (one parameter)
#: and of a bias and rate (two), the margin threshold, the hypotheses (0: a constant bias over the
#: window; 1: a bias or a drift from an onset inside it), the running sums per hypothesis over the
#: window (``sum a^2``, ``sum a^2 b``, ``sum a^2 b^2``; 4 each), the consistency bounds
#: ``chi2_d^-1(1 - alpha)`` for d = 0..window, then the ring buffer (window, 9): ``b_0..3, a_0..3, t``
I_N, I_HEAD, I_PUSHES, I_WIN, I_MIN, I_TBIAS, I_TRATE, I_THR, I_DRIFT, I_S, I_TFIT = (
    0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 21,
)  # fmt: skip
#: columns of a buffer row (and of :func:`isolator_push`'s item)
I_ROW = 9
#: the fewest samples after an onset that :func:`_onset_fits` fits for the veto of
#: :func:`isolator_decide` (a bias and a rate and one degree of freedom left)
RECENT_ONSET = 3


def isolator_size(window: int) -> int:
    """Length of the state vector of a window of ``window`` samples."""
    return I_TFIT + window + 1 + I_ROW * window


@_jit
def isolator_reset(iso: np.ndarray) -> None:
    """Forget every sample (the settings stay)."""
    iso[I_N] = iso[I_HEAD] = iso[I_PUSHES] = 0.0
    for i in range(12):
        iso[I_S + i] = 0.0


@_jit
def _isolator_add(iso: np.ndarray, row: int, sign: float) -> None:
    """Add (sign 1) or remove (-1) buffer row ``row`` to the running sums."""
    at = I_TFIT + int(iso[I_WIN]) + 1 + I_ROW * row
    for j in range(4):
        b, a = iso[at + j], iso[at + 4 + j]
        w = sign * a * a
        iso[I_S + j] += w
        iso[I_S + 4 + j] += w * b
        iso[I_S + 8 + j] += w * b * b


@_jit
def isolator_push(iso: np.ndarray, item: np.ndarray) -> None:
    """Add one sample ``item`` = (bias implied on each leg (4) [m], sensitivities (4) [1/m], the
    sample's time t [any unit, increasing; a drift's rate is per unit of t])."""
    win, n, head = int(iso[I_WIN]), int(iso[I_N]), int(iso[I_HEAD])
    if n == win:  # full: the oldest leaves, its row takes the new sample
        _isolator_add(iso, head, -1.0)
        row = head
        iso[I_HEAD] = (head + 1) % win
    else:
        row = (head + n) % win
        iso[I_N] = n + 1
    at = I_TFIT + win + 1 + I_ROW * row
    for i in range(I_ROW):
        iso[at + i] = item[i]
    _isolator_add(iso, row, 1.0)
    iso[I_PUSHES] += 1.0
    if iso[I_PUSHES] % win == 0.0:  # refresh the running sums (no drift)
        for i in range(12):
            iso[I_S + i] = 0.0
        for r in range(int(iso[I_N])):
            _isolator_add(iso, r, 1.0)


@_jit
def _fit(
    s0: float, s1: float, s2: float, t1: float, t2: float, u: float, pen: float, drift: bool
) -> tuple[float, float, float, float, float, int]:
    """One leg's fit to samples with sums ``sum a^2``, ``sum a^2 b``, ``sum a^2 b^2``, ``sum a^2 t``,
    ``sum a^2 t^2``, ``sum a^2 b t`` (t from the newest sample): ``(score, SSR, bias at the newest
    sample [m], rate [m per unit of t], reduction of sum z^2, parameters)``. A constant bias leaves
    ``SSR_c = s2 - s1^2 / s0``; with ``drift`` a bias and rate leaves ``SSR_c - C^2 / V`` (``V``,
    ``C``: the weighted spread of t and its covariance with the implied bias), taken when that gain
    exceeds ``pen``, which its score also carries."""
    if not s0 > 0.0:
        return s2, s2, math.nan, 0.0, 0.0, 1
    red = s1 * s1 / s0
    ssr = max(s2 - red, 0.0)
    if drift:
        v = t2 - t1 * t1 / s0
        if v > 1e-9 * t2:  # the times spread (else no rate can be told from a bias)
            c = u - t1 * s1 / s0
            gain = c * c / v
            if gain > pen:
                rate = c / v
                ssr_r = max(ssr - gain, 0.0)
                return ssr_r + pen, ssr_r, (s1 - rate * t1) / s0, rate, s2 - ssr_r, 2
    return ssr, ssr, s1 / s0, 0.0, red, 1


@_jit
def _onset_fits(iso: np.ndarray, fits: np.ndarray, recent_too: bool) -> None:
    """Each leg's best fault from an onset inside the window (at least ``min_samples`` samples
    after it, a bias or a drift): ``fits[j]`` = (score, SSR, bias, rate, reduction, parameters,
    recent score), the last the best score of an onset that leaves ``RECENT_ONSET`` to
    ``min_samples - 1`` samples after it (inf if none, or without ``recent_too``). Before the onset the samples count as
    fault-free, so an onset's SSR is the window's ``sum a_j^2 b_j^2`` less the fit's reduction over
    the samples after it (:func:`_fit`), and its score that less the rate's penalty: the scan keeps
    the largest reduction per leg and fits that onset once."""
    win, K, head = int(iso[I_WIN]), int(iso[I_N]), int(iso[I_HEAD])
    base = I_TFIT + win + 1
    newest = (head + K - 1) % win
    tn = iso[base + I_ROW * newest + 8]
    pen, m = iso[I_TBIAS], int(iso[I_MIN])
    for j in range(4):
        s0 = s1 = s2 = t1 = t2 = u = 0.0  # the sums over the samples after the onset
        top, b0, b1, b2, b3, b4, b5 = -math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        recent = -math.inf
        row = newest
        for n in range(1, K + 1):  # the onset at the n-th newest sample (buffer row ``row``)
            at = base + I_ROW * row
            row = row - 1 if row > 0 else win - 1
            b, a, t = iso[at + j], iso[at + 4 + j], iso[at + 8] - tn
            w = a * a
            wb, wt = w * b, w * t
            s0 += w
            s1 += wb
            s2 += wb * b
            t1 += wt
            t2 += wt * t
            u += wb * t
            if n < (RECENT_ONSET if recent_too else m) or not s0 > 0.0:
                continue
            inv = 1.0 / s0
            red = s1 * s1 * inv
            v = t2 - t1 * t1 * inv
            if v > 1e-9 * t2:  # as _fit
                c = u - t1 * s1 * inv
                if c * c > pen * v:  # the rate's gain c^2 / v over its penalty
                    red += c * c / v - pen
            if n < m:
                recent = max(recent, red)
            elif red > top:
                top, b0, b1, b2, b3, b4, b5 = red, s0, s1, s2, t1, t2, u
        fits[j, 6] = s2 - recent  # s2: the whole window's sum (inf when no recent onset)
        if top == -math.inf:  # no sensitivity anywhere after any onset: nothing explained
            fits[j, 0], fits[j, 1], fits[j, 2], fits[j, 3], fits[j, 4], fits[j, 5] = s2, s2, math.nan, 0.0, 0.0, 1.0
            continue
        score, ssr, bias, rate, red, dof = _fit(b0, b1, b2, b3, b4, b5, pen, True)
        before = max(s2 - b2, 0.0)  # the samples before the onset, fault-free (s2: whole window)
        fits[j, 0], fits[j, 1], fits[j, 2] = before + score, before + ssr, bias
        fits[j, 3], fits[j, 4], fits[j, 5] = rate, red, dof


@_jit
def _window_fits(iso: np.ndarray, fits: np.ndarray) -> None:
    """Each leg's constant bias over the whole window, as :func:`_onset_fits` lays it out."""
    for j in range(4):
        s0, s1, s2 = iso[I_S + j], iso[I_S + 4 + j], iso[I_S + 8 + j]
        score, ssr, bias, rate, red, dof = _fit(s0, s1, s2, 0.0, 0.0, 0.0, 0.0, False)
        fits[j, 0], fits[j, 1], fits[j, 2], fits[j, 3], fits[j, 4], fits[j, 5] = score, ssr, bias, rate, red, dof
        fits[j, 6] = math.inf


@_jit
def _fits(iso: np.ndarray, recent_too: bool) -> np.ndarray:
    fits = np.empty((4, 7))
    if iso[I_DRIFT] == 1.0:
        _onset_fits(iso, fits, recent_too)
    else:
        _window_fits(iso, fits)
    return fits


@_jit
def isolator_statistics_into(iso: np.ndarray, ssr: np.ndarray, bias: np.ndarray) -> None:
    """``SSR_j`` (4) and the bias under each hypothesis ``b_j`` (4) [m] of the current window (with
    onsets and drifts, of each leg's best fit: the bias at the newest sample)."""
    if int(iso[I_N]) == 0:
        for j in range(4):
            ssr[j], bias[j] = 0.0, math.nan
        return
    fits = _fits(iso, False)
    for j in range(4):
        ssr[j], bias[j] = fits[j, 1], fits[j, 2]


@_jit
def isolator_decide(iso: np.ndarray, quick: bool) -> tuple[int, float, float, float]:
    """``(leg or -1, bias [m], rate [m per unit of t], margin)`` (:meth:`FaultIsolator.decide`);
    with ``quick`` (constant biases over the window only) it returns ``(-1, nan, 0, 0)`` at once
    while no hypothesis has a significant bias (condition (1))."""
    K = int(iso[I_N])
    if K < iso[I_MIN]:
        return -1, math.nan, 0.0, 0.0
    t = iso[I_TBIAS]
    if quick and iso[I_DRIFT] == 0.0:
        any_significant = False
        for j in range(4):
            s0, s1 = iso[I_S + j], iso[I_S + 4 + j]
            if s0 > 0.0 and s1 * s1 / s0 > t:
                any_significant = True
        if not any_significant:
            return -1, math.nan, 0.0, 0.0
    fits = _fits(iso, False)  # the recent onsets' scores only when the rest would name a leg
    j = 0
    for i in range(1, 4):
        if fits[i, 0] < fits[j, 0]:
            j = i
    second = math.inf
    for i in range(4):
        if i != j and fits[i, 0] < second:
            second = fits[i, 0]
    margin = second - fits[j, 0]
    dof = int(fits[j, 5])
    significant = fits[j, 4] > (t if dof == 1 else iso[I_TRATE])
    consistent = fits[j, 1] <= iso[I_TFIT + K - dof]
    if significant and consistent and margin >= iso[I_THR]:
        recent = math.inf  # the best score of a fault that began too recently to be named
        if iso[I_DRIFT] == 1.0:
            with_recent = _fits(iso, True)
            for i in range(4):
                recent = min(recent, with_recent[i, 6])
        if recent > fits[j, 0] - iso[I_THR]:
            return j, fits[j, 2], fits[j, 3], margin
    return -1, math.nan, 0.0, margin


class FaultIsolator:
    """Sliding-window GLR isolation of a bias, or a bias and a rate (a drift), on one of the four legs.

    Args:
        window: samples kept (K) [1], >= 10.
        false_alarm_rate: ``alpha`` of the significance and consistency tests.
        threshold: required margin of the best leg's score over every other leg's [1].
        min_samples: samples needed before a decision, and with ``drift`` after an onset (default
            ``window // 2``; with ``drift`` ``window // 4``, at least 3).
        drift: also hypothesise a bias changing linearly in time on each leg (module docstring);
            False: constant biases only.

    Feed it with :meth:`push` (the bias implied on each leg, the four sensitivities ``a_j``
    [1/m] and the sample's time); :meth:`decide` returns ``(leg, bias [m], rate, margin)`` or
    ``(None, nan, 0, margin)``. The window lives in :attr:`state` (numba kernels
    :func:`isolator_push`, :func:`isolator_decide`: the filter's kernel runs them on the same
    vector).
    """

    def __init__(
        self,
        window: int = 100,
        false_alarm_rate: float = 1e-3,
        threshold: float = 25.0,
        min_samples: int | None = None,
        drift: bool = True,
    ) -> None:
        self.window = as_integer(window, "window", 10, what="[samples]")
        if not isinstance(drift, (bool, np.bool_)):
            raise InputError(f"drift must be True or False, got {drift!r}")
        self.drift = bool(drift)
        if min_samples is None:
            min_samples = max(3, self.window // 4) if self.drift else self.window // 2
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
        st[I_WIN], st[I_MIN], st[I_THR], st[I_DRIFT] = self.window, self.min_samples, self.threshold, self.drift
        st[I_TBIAS] = chi2_quantile(1.0 - self.false_alarm_rate, 1)
        st[I_TRATE] = chi2_quantile(1.0 - self.false_alarm_rate, 2)
        # consistency bound chi2_d^-1(1 - alpha) for every d = K - 1 or K - 2 of a window fill K
        st[I_TFIT] = math.inf
        st[I_TFIT + 1 : I_TFIT + self.window + 1] = chi2_quantile(
            1.0 - self.false_alarm_rate, np.arange(1, self.window + 1)
        )
        self._item = np.zeros(I_ROW)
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

    def push(self, biases: Sequence[float], a: Sequence[float], time: float | None = None) -> None:
        """Add one sample: the bias ``b_j`` [m] implied on each leg j, sensitivities ``a_j``
        [1/m] (``b_j`` has std ``1 / |a_j|``; to first order ``b_j = z / a_j``) and its time (any
        unit, increasing: the rate of :meth:`decide` is per unit of it; default: one more than the
        last sample's, 0 in an empty window)."""
        for name, value, unit, at in (("biases", biases, "m", slice(0, 4)), ("a", a, "1/m", slice(4, 8))):
            arr = real_array(value, name, "(4,)", unit, InputError)  # any reals: the kernels' own values
            if arr.shape != (4,):
                raise InputError(f"{name} must have shape (4,) [{unit}], got shape {arr.shape}")
            self._item[at] = arr
        if time is None:
            t = self._item[8] + 1.0 if len(self) else 0.0  # one per sample, after the last time
        else:
            t = as_finite_scalar(time, "time", "s")
            if len(self) and not t > self._item[8]:
                raise InputError(f"time must increase from sample to sample, got {t} after {self._item[8]}")
        self._item[8] = t
        isolator_push(self.state, self._item)

    def statistics(self) -> tuple[list[float], list[float]]:
        """``(SSR_j (4), bias_j (4) [m])`` of the current window under each leg's better model
        (the bias at the newest sample)."""
        ssr, bias = np.empty(4), np.empty(4)
        isolator_statistics_into(self.state, ssr, bias)
        return ssr.tolist(), bias.tolist()

    def decide_leg(self) -> tuple[int | None, float, float]:
        """``(leg, bias [m], rate)`` of :meth:`decide` without the margin (the per-sample path).

        Returns ``(None, nan, 0)`` at once while no hypothesis has a significant bias (condition
        (1)), which is the usual case on healthy sensors; otherwise the same decision as
        :meth:`decide`.
        """
        leg, bias, rate, _ = isolator_decide(self.state, True)
        return (None, math.nan, 0.0) if leg < 0 else (leg, bias, rate)

    def decide(self) -> tuple[int | None, float, float, float]:
        """``(leg, bias [m], rate [m per unit of time], margin)``: the isolated leg (0-based) or
        None, its bias at the newest sample, its rate (0 for a constant bias) and the margin."""
        leg, bias, rate, margin = isolator_decide(self.state, False)
        return (None, math.nan, 0.0, margin) if leg < 0 else (leg, bias, rate, margin)
