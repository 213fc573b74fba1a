"""The sliding-window isolation's hypotheses of a bias or a drift from an onset inside the window
(``FaultIsolator(drift=True)``, the per-sample estimator's) against a brute-force numpy oracle
(``reference_isolation.py``), and its input checks."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_isolation import decide as reference_decide

from shoulder_opt.errors import InputError
from shoulder_opt.estimation import FaultIsolator


def _sweep_case(rng, window):
    """A random window for the oracle sweep: iid sensitivities of either sign (some zero), a fault of
    a random kind, leg, onset and size, random increasing times."""
    n = window + int(rng.integers(0, 40))
    A = rng.uniform(0.2, 1.0, (n, 4)) * 5e3 * rng.choice([-1.0, 1.0], (n, 4))
    A[rng.random((n, 4)) < 0.02] = 0.0
    t = np.cumsum(rng.uniform(0.5, 1.5, n))
    kind = rng.choice(["none", "bias", "drift"])
    leg, onset = int(rng.integers(0, 4)), int(rng.integers(0, n))
    z = rng.standard_normal(n)
    if kind != "none":
        size = rng.uniform(-1e-3, 1e-3) if kind == "bias" else rng.uniform(-3e-5, 3e-5)
        f = np.where(np.arange(n) >= onset, size if kind == "bias" else size * (t - t[onset]), 0.0)
        z = z + A[:, leg] * f
    with np.errstate(divide="ignore", invalid="ignore"):
        B = np.where(A != 0.0, z[:, None] / A, 0.0)
    return B, A, t


def test_oracle_sweep_covers_both_exits_the_rate_and_onsets():
    """300 random windows (iid sensitivities, some zero; biases, drifts and none; onsets anywhere):
    the kernel's decision equals the oracle's in every case, and the sweep names legs with a
    constant and with a rate, from onsets inside the window, and names nothing in others."""
    rng = np.random.default_rng(2026)
    named_const = named_rate = inside = unnamed = 0
    for _ in range(300):
        window = int(rng.integers(12, 80))
        B, A, t = _sweep_case(rng, window)
        iso = FaultIsolator(window=window)
        for k in range(len(t)):
            iso.push(B[k], A[k], t[k])
        lo = len(t) - len(iso)
        leg, bias, rate, margin, fits, _ = reference_decide(
            B[lo:], A[lo:], t[lo:], iso.min_samples, iso.false_alarm_rate, iso.threshold
        )
        got = iso.decide()
        assert got[0] == leg
        assert got[3] == pytest.approx(margin, rel=1e-6, abs=1e-6)
        if leg is None:
            unnamed += 1
            continue
        assert got[1] == pytest.approx(bias, rel=1e-6, abs=1e-12)
        assert got[2] == pytest.approx(rate, rel=1e-6, abs=1e-15)
        named_rate += rate != 0.0
        named_const += rate == 0.0
        inside += fits[leg][6] > 0
    assert named_const >= 10 and named_rate >= 10 and inside >= 10 and unnamed >= 10


def _sequence(seed, n, kind, leg, onset, size):
    """n samples of implied biases [m] and sensitivities [1/m] with unit-variance parity noise and a
    fault of ``kind`` (None, 'bias', 'drift' [m/sample]) on ``leg`` from sample ``onset``; the
    sensitivities' ratios change along the sequence, as they do with motion."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    A = 5e3 * (0.6 + 0.4 * np.sin(0.05 * k[:, None] * rng.uniform(0.5, 1.5, 4) + rng.uniform(0, 6, 4)))
    A *= rng.choice([-1.0, 1.0], 4)
    z = rng.standard_normal(n)
    if kind is not None:
        f = np.where(k >= onset, size if kind == "bias" else size * (k - onset), 0.0)
        z = z + A[:, leg] * f
    return z[:, None] / A, A


#: seeds of ``_sequence`` whose window below passes every test but the veto (18 of the first 200: a
#: search with the oracle), and the first 12 others
RECENT_SEEDS = (17, 24, 35, 43, 52, 70, 88, 92, 112, 125, 130, 132, 148, 150, 171, 183, 186, 191, *range(12))


def test_a_fault_from_a_recent_onset_holds_the_decision():
    """A large drift (0.04 noise levels per sample) from 10-39 samples before the newest, fewer than
    the 50 after an onset that a hypothesis needs: the kernel decides as the oracle does, and in 18
    windows the admissible hypotheses pass every other test but a fault from the recent onset fits
    better by the margin threshold, so nothing is named (without that veto a healthy leg was named
    in 14 of these 18)."""
    held = wrong = 0
    for seed in RECENT_SEEDS:
        n, leg = 240, seed % 4
        B, A = _sequence(seed, n, "drift", leg, n - (10 + seed % 30), 2e-4)
        iso = FaultIsolator(window=200)
        for k in range(n):
            iso.push(B[k], A[k], float(k))
        ref = reference_decide(B[-200:], A[-200:], np.arange(40.0, 240.0), 50, 1e-3, 25.0)
        got = iso.decide()
        assert got[0] == ref[0] and got[3] == pytest.approx(ref[3], rel=1e-6, abs=1e-6)
        if ref[5]:
            held += 1
            assert got[0] is None
            wrong += min(range(4), key=lambda j: ref[4][j][0]) != leg
    assert (held, wrong) == (18, 14)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    window=st.integers(12, 60),
    extra=st.integers(0, 40),
    kind=st.sampled_from([None, "bias", "drift"]),
    leg=st.integers(0, 3),
    onset_frac=st.floats(0.0, 1.0),
    size=st.floats(-2e-3, 2e-3),
)
def test_decision_and_statistics_against_the_oracle(seed, window, extra, kind, leg, onset_frac, size):
    n = window + extra
    onset = int(onset_frac * n)
    B, A = _sequence(seed, n, kind, leg, onset, size if kind == "bias" else size / 20)
    iso = FaultIsolator(window=window)
    t = 3.0 + 0.5 * np.arange(n)  # any increasing time: the rate is per unit of it
    for k in range(n):
        iso.push(B[k], A[k], t[k])
    lo = n - len(iso)
    leg_ref, bias_ref, rate_ref, margin_ref, fits, _ = reference_decide(
        B[lo:], A[lo:], t[lo:], iso.min_samples, iso.false_alarm_rate, iso.threshold
    )
    got_leg, got_bias, got_rate, got_margin = iso.decide()
    assert got_leg == leg_ref
    assert got_margin == pytest.approx(margin_ref, rel=1e-6, abs=1e-6)
    if leg_ref is not None:
        assert got_bias == pytest.approx(bias_ref, rel=1e-6, abs=1e-12)
        assert got_rate == pytest.approx(rate_ref, rel=1e-6, abs=1e-15)
    ssr, bias = iso.statistics()
    np.testing.assert_allclose(ssr, [f[1] for f in fits], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(bias, [f[2] for f in fits], rtol=1e-6, atol=1e-12)
    leg2, bias2, rate2 = iso.decide_leg()
    assert leg2 == got_leg
    if got_leg is not None:
        assert (bias2, rate2) == (got_bias, got_rate)


def test_a_drift_is_named_with_its_rate_where_constant_biases_name_other_legs():
    """A drift of 0.02 noise levels per sample from sample 50 (implied biases as above), each leg,
    three seeds: the drift hypotheses name the drifting leg every time, its rate within 20 %; the
    whole-window constant-bias hypotheses of the filter's isolator (``drift=False``) name another
    leg in 4 of these 12 runs (measured: the reason for the drift hypotheses)."""
    wrong_plain = 0
    for leg in range(4):
        for seed in range(3):
            B, A = _sequence(10 * leg + seed, 300, "drift", leg, 50, 2e-5)
            iso, plain = FaultIsolator(window=100), FaultIsolator(window=100, drift=False)
            named = named_plain = None
            for k in range(300):
                iso.push(B[k], A[k])
                plain.push(B[k], A[k])
                got = iso.decide()
                if got[0] is not None and named is None:
                    named = got
                if named_plain is None:
                    named_plain = plain.decide()[0]
            assert named is not None and named[0] == leg, (leg, seed, named)
            assert named[2] == pytest.approx(2e-5, rel=0.2)
            wrong_plain += named_plain is not None and named_plain != leg
    assert wrong_plain >= 4


def test_drift_false_keeps_the_constant_window():
    """``drift=False``: the whole window, a constant bias, the quick path (the filter's isolator)."""
    assert FaultIsolator(window=20, drift=False).min_samples == 10
    named = 0
    for seed in range(6):
        iso = FaultIsolator(window=40, drift=False)
        B, A = _sequence(seed, 120, "bias", 1, 40, 1e-3)
        for k in range(120):
            iso.push(B[k], A[k])
        ref = reference_decide(B[-40:], A[-40:], np.arange(40.0), 20, 1e-3, 25.0, drift=False)
        got = iso.decide()
        assert got[0] == ref[0] and got[2] == 0.0
        assert got[3] == pytest.approx(ref[3], rel=1e-9)
        if got[0] is not None:
            named += 1
            assert got[1] == pytest.approx(ref[1], rel=1e-9)
    assert named >= 1  # both exits (one of these six)


@pytest.mark.parametrize("bad", [1, "yes", None, 1.0])
def test_drift_must_be_a_bool(bad):
    with pytest.raises(InputError, match="drift"):
        FaultIsolator(drift=bad)


def test_time_must_increase_and_be_finite():
    iso = FaultIsolator(window=10)
    iso.push([0.0] * 4, [1.0] * 4, 1.0)
    for bad in (1.0, 0.5, math.nan, math.inf, "2"):
        with pytest.raises(InputError, match="time"):
            iso.push([0.0] * 4, [1.0] * 4, bad)
    assert len(iso) == 1
    iso.reset()
    iso.push([0.0] * 4, [1.0] * 4, 0.0)  # after a reset any time starts the window
    assert len(iso) == 1
