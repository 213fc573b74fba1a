"""Slow, readable oracle of the sliding-window isolation (no package code): each hypothesis fitted
by numpy least squares over every admissible onset, the decision rule of ``faults.py`` written out
with scipy's chi-square quantiles."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats


def leg_fit(b, a, t, onset, penalty):
    """One leg's fault from sample ``onset`` on (earlier samples fault-free): ``(score, ssr, bias at
    the newest sample, rate, reduction, parameters, onset)``. Weighted least squares of the implied bias
    ``b`` (weights ``a^2``) on a constant, and on a constant and ``t - t_newest`` (taken when it
    lowers the SSR by more than ``penalty``, which its score carries)."""
    w = a[onset:] ** 2
    y = b[onset:]
    total = float(np.sum(a**2 * b**2))
    before = total - float(np.sum(w * y**2))
    if not np.sum(w) > 0:
        return total, total, math.nan, 0.0, 0.0, 1, onset
    sw = np.sqrt(w)
    X1 = sw[:, None] * np.ones((len(y), 1))
    c1, *_ = np.linalg.lstsq(X1, sw * y, rcond=None)
    ssr1 = float(np.sum((X1 @ c1 - sw * y) ** 2))
    red1 = float(np.sum(w * y**2)) - ssr1
    tt = t[onset:] - t[-1]
    X2 = sw[:, None] * np.stack([np.ones(len(y)), tt], 1)
    if len(y) >= 2 and np.ptp(tt) > 0:
        c2, *_ = np.linalg.lstsq(X2, sw * y, rcond=None)
        ssr2 = float(np.sum((X2 @ c2 - sw * y) ** 2))
        if ssr1 - ssr2 > penalty:
            return (
                before + ssr2 + penalty,
                before + ssr2,
                float(c2[0]),
                float(c2[1]),
                float(np.sum(w * y**2)) - ssr2,
                2,
                onset,
            )
    return before + ssr1, before + ssr1, float(c1[0]), 0.0, red1, 1, onset


#: the fewest samples after an onset of the recent faults (the veto below)
RECENT = 3


def decide(B, A, t, min_samples, alpha, threshold, drift=True):
    """``(leg or None, bias, rate, margin, fits, vetoed)`` over the window ``B``, ``A`` (K, 4) at times ``t``
    (K,): with ``drift`` every onset leaving at least ``min_samples`` samples, else the whole window
    with a constant bias. With ``drift`` nothing is named while a fault from a recent onset (``RECENT``
    to ``min_samples - 1`` samples after it, on any leg) scores better than the best by
    ``threshold``: a fault that began too recently for its onset to be a hypothesis (``vetoed``: the
    other conditions held)."""
    K = len(t)
    penalty = stats.chi2.ppf(1 - alpha, 1)
    fits, recent = [], math.inf
    for j in range(4):
        if drift:
            cands = [leg_fit(B[:, j], A[:, j], t, K - n, penalty) for n in range(min_samples, K + 1)]
            fits.append(min(cands, key=lambda f: f[0]))
            for n in range(RECENT, min(min_samples, K + 1)):
                if np.sum(A[K - n :, j] ** 2) > 0:
                    recent = min(recent, leg_fit(B[:, j], A[:, j], t, K - n, penalty)[0])
        else:
            f = leg_fit(B[:, j], A[:, j], t, 0, math.inf)
            fits.append(f)
    if K < min_samples:
        return None, math.nan, 0.0, 0.0, fits, False
    order = sorted(range(4), key=lambda j: fits[j][0])
    best = order[0]
    margin = fits[order[1]][0] - fits[best][0]
    _, ssr, bias, rate, red, dof, _ = fits[best]
    significant = red > stats.chi2.ppf(1 - alpha, dof)
    consistent = ssr <= (stats.chi2.ppf(1 - alpha, K - dof) if K - dof > 0 else math.inf)
    settled = recent > fits[best][0] - threshold
    if significant and consistent and margin >= threshold:
        if settled:
            return best, bias, rate, margin, fits, False
        return None, math.nan, 0.0, margin, fits, True
    return None, math.nan, 0.0, margin, fits, False
