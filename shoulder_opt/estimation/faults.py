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
from collections import deque
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy import special

from shoulder_opt._validation import as_finite_scalar
from shoulder_opt.errors import InputError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.kinematics.least_squares import check_sigma, check_weights

__all__ = ["FaultIsolator", "detectable_bias", "detection_threshold"]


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


class FaultIsolator:
    """Sliding-window GLR isolation of a constant bias on one of the four legs.

    Args:
        window: samples kept (K) [1], >= 10.
        false_alarm_rate: ``alpha`` of the bias-significance and consistency tests.
        threshold: required margin ``SSR_j - SSR_j*`` over every other hypothesis [1].
        min_samples: samples needed before a decision (default ``window // 2``).

    Feed it with :meth:`push` (the bias implied on each leg and the four sensitivities ``a_j``
    [1/m]); :meth:`decide` returns ``(leg, bias [m], margin)`` or ``(None, nan, margin)``.
    """

    def __init__(
        self, window: int = 100, false_alarm_rate: float = 1e-3, threshold: float = 25.0, min_samples: int | None = None
    ) -> None:
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 10:
            raise InputError(f"window must be an integer >= 10 samples, got {window!r}")
        self.window = int(window)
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
        self._t_bias = float(chi2_quantile(1.0 - self.false_alarm_rate, 1))
        # consistency bound chi2_{K-1}^-1(1 - alpha) for every window fill K
        self._t_fit = [math.inf] + list(chi2_quantile(1.0 - self.false_alarm_rate, np.arange(1, self.window + 1)))
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self._buf: deque = deque()
        self._s = [[0.0] * 4 for _ in range(3)]  # per hypothesis: sum a^2, sum a^2 b, sum a^2 b^2
        self._pushes = 0

    def __len__(self) -> int:
        return len(self._buf)

    def push(self, biases: Sequence[float], a: Sequence[float]) -> None:
        """Add one sample: the bias ``b_j`` [m] implied on each leg j and sensitivities ``a_j``
        [1/m] (``b_j`` has std ``1 / |a_j|``; to first order ``b_j = z / a_j``)."""
        b0, b1, b2, b3 = biases
        a0, a1, a2, a3 = a
        item = (b0, b1, b2, b3, a0, a1, a2, a3)
        self._buf.append(item)
        self._add(item, 1.0)
        if len(self._buf) > self.window:
            self._add(self._buf.popleft(), -1.0)
        self._pushes += 1
        if self._pushes % self.window == 0:  # refresh the running sums (no drift)
            self._s = [[0.0] * 4 for _ in range(3)]
            for it in self._buf:
                self._add(it, 1.0)

    def _add(self, item, sign: float) -> None:
        s0, s1, s2 = self._s
        b0, b1, b2, b3, a0, a1, a2, a3 = item
        w0, w1, w2, w3 = sign * a0 * a0, sign * a1 * a1, sign * a2 * a2, sign * a3 * a3
        s0[0] += w0
        s0[1] += w1
        s0[2] += w2
        s0[3] += w3
        w0, w1, w2, w3 = w0 * b0, w1 * b1, w2 * b2, w3 * b3
        s1[0] += w0
        s1[1] += w1
        s1[2] += w2
        s1[3] += w3
        s2[0] += w0 * b0
        s2[1] += w1 * b1
        s2[2] += w2 * b2
        s2[3] += w3 * b3

    def statistics(self) -> tuple[list[float], list[float]]:
        """``(SSR_j (4), bias_j (4) [m])`` of the current window under each hypothesis."""
        ssr, bias = [], []
        for s0, s1, s2 in zip(*self._s, strict=True):
            if s0 > 0.0:
                ssr.append(max(s2 - s1 * s1 / s0, 0.0))
                bias.append(s1 / s0)
            else:
                ssr.append(s2)
                bias.append(math.nan)
        return ssr, bias

    def decide_leg(self) -> tuple[int | None, float]:
        """``(leg, bias [m])`` of :meth:`decide` without the margin (the per-sample path).

        Returns ``(None, nan)`` at once while no hypothesis has a significant bias (condition
        (1)), which is the usual case on healthy sensors; otherwise the same decision as
        :meth:`decide`.
        """
        if len(self._buf) < self.min_samples:
            return None, math.nan
        (s00, s01, s02, s03), (s10, s11, s12, s13), _ = self._s
        t = self._t_bias
        # the significance test of decide(), (sum a z)^2 / sum a^2 > t, for each hypothesis
        if not (
            (s00 > 0.0 and s10 * s10 / s00 > t)
            or (s01 > 0.0 and s11 * s11 / s01 > t)
            or (s02 > 0.0 and s12 * s12 / s02 > t)
            or (s03 > 0.0 and s13 * s13 / s03 > t)
        ):
            return None, math.nan
        leg, bias, _ = self.decide()
        return leg, bias

    def decide(self) -> tuple[int | None, float, float]:
        """``(leg, bias [m], margin)``: the isolated leg (0-based) or None, its bias, the margin."""
        K = len(self._buf)
        if K < self.min_samples:
            return None, math.nan, 0.0
        ssr, bias = self.statistics()
        order = sorted(range(4), key=ssr.__getitem__)
        j = order[0]
        margin = ssr[order[1]] - ssr[j]
        s0, s1 = self._s[0][j], self._s[1][j]
        significant = s0 > 0.0 and s1 * s1 / s0 > self._t_bias
        consistent = ssr[j] <= self._t_fit[K - 1]
        if significant and consistent and margin >= self.threshold:
            return j, bias[j], margin
        return None, math.nan, margin
