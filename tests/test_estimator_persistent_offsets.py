"""OrientationEstimator (per sample) under a sensor offset below its per-sample test: the parity
CUSUM against a direct recursion over the estimator's own parity output, the status of the samples
whose four-leg fit absorbed the offset (their NEES against the truth), the end of the alarm, and
healthy sensors."""

import math

import numpy as np
import pytest
from sampled_motion import sampled_motion

from shoulder_opt import so3
from shoulder_opt.errors import InputError
from shoulder_opt.estimation import EstimatorSettings, FaultIsolator, OrientationEstimator
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.simulation import SensorFault
from shoulder_opt.trajectories import FigureEightTrajectory

ROBOT = HydraulicShoulder()
SIGMA = 1e-4
DT = 0.01
TRAJ = FigureEightTrajectory(math.radians(20), 4.0)
LIMIT = 16.27  # chi2_3 quantile 0.999


def _run(est, duration, fault=None, seed=0, drop=None):
    """The estimator along TRAJ (command: the exact rotation increment); per sample the estimate
    and its NEES against the truth. ``drop``: sample indices whose leg-3 reading is missing."""
    est.reset()
    t = np.arange(round(duration / DT)) * DT
    A = TRAJ.angles(t)
    R, W, L = sampled_motion(ROBOT, A, DT, SIGMA, seed)
    if fault is not None:
        L = fault.corrupt(t, L)
    if drop is not None:
        L[drop, 3] = np.nan
    rows = []
    for k in range(len(t)):
        e = est.update(L[k], W[k - 1] if k else None, DT)
        d = so3.log(R[k] @ so3.rotation_from_angles(np.asarray(e.angles)).T)
        nees = float(d @ np.linalg.solve(np.asarray(e.covariance), d)) if e.status != "invalid_input" else math.nan
        rows.append((e, nees))
    return t, rows


@pytest.fixture(scope="module")
def est():
    return OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA))


@pytest.mark.parametrize("leg", range(4))
def test_a_persistent_offset_is_flagged_where_the_recursion_says(est, leg):
    """A 0.3 mm bias (a third of what one sample detects): the first sample flagged after the onset
    is the first at which the two-sided CUSUM (reference 0.5, parity clipped to +-4) of the
    estimator's own parity output reaches 14, and every later sample is flagged."""
    t, rows = _run(est, 4.0, SensorFault("bias", leg, 3e-4, 1.0), seed=leg)
    gp = gn = 0.0
    first = None
    for k, (e, _) in enumerate(rows):
        z = min(4.0, max(-4.0, e.parity))
        gp, gn = min(28.0, max(0.0, gp + z - 0.5)), min(28.0, max(0.0, gn - z - 0.5))
        if first is None and max(gp, gn) >= 14.0:
            first = k
    assert first is not None and 1.0 < t[first] < 1.5
    assert all(rows[k][0].status.ok for k in range(first) if t[k] >= 0.2 and not rows[k][0].fault_detected)
    assert [k for k in range(first, len(rows)) if rows[k][0].status.ok] == []
    assert est.fault_unresolved


@pytest.mark.parametrize("leg", range(4))
def test_ok_samples_stay_inside_their_covariance(leg):
    """The same bias: without the CUSUM 36-44 of the 300 samples after the onset said ``ok`` at NEES
    above 16.3 (chi2_3 at 0.999); with it only those before the alarm (1-3 measured, all within 0.17 s
    of the onset)."""
    fault = SensorFault("bias", leg, 3e-4, 1.0)
    with_cusum = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA))
    without = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA, cusum_threshold=None))
    t, rows = _run(with_cusum, 4.0, fault, seed=leg)
    _, old = _run(without, 4.0, fault, seed=leg)
    after = t >= 1.0

    def outside(rs):
        return [t[k] for k, (e, v) in enumerate(rs) if after[k] and e.status.ok and v > LIMIT]

    assert len(outside(old)) >= 20
    assert len(outside(rows)) <= 5 and all(tk < 1.25 for tk in outside(rows))


def test_the_alarm_ends_soon_after_the_offset_does(est):
    """A 0.3 mm bias from 1 s to 3 s: no longer held within 1.1 s of its end (each side of the CUSUM
    is capped at 2h = 28 and falls by 0.5 per sample on average once the parity is back at zero
    mean: 56 samples and the noise; 0.50-1.01 s over seven seeds), and it stays ``ok``."""
    t, rows = _run(est, 6.0, SensorFault("bias", 1, 3e-4, 1.0, duration=2.0), seed=7)
    held = [t[k] for k, (e, _) in enumerate(rows) if not e.status.ok and not e.fault_detected]
    assert held and min(held) < 1.5
    assert 3.0 < max(held) < 4.1  # 0.37-0.95 s after the end over six seeds
    assert not est.fault_unresolved


def test_a_dropout_during_the_alarm_is_not_ok(est):
    """A dropout sample's three-leg fit can hold the biased leg: while the alarm holds it is
    ``fault_detected`` too."""
    drop = np.arange(250, 400, 10)  # 2.5-4 s, long after the alarm (1.1-1.4 s)
    t, rows = _run(est, 4.0, SensorFault("bias", 0, 3e-4, 1.0), seed=2, drop=drop)
    assert [rows[k][0].status.value for k in drop] == ["fault_detected"] * len(drop)


@pytest.mark.parametrize("seed", range(3))
def test_no_alarm_on_healthy_sensors(est, seed):
    """60 s (6000 samples) of healthy sensors along the figure-eight: the statuses are those without
    the CUSUM (the per-sample test's own false alarms, about 6 at its rate 1e-3); longer runs in the
    docs (no alarm in 4 x 600 s; the filter's identical recursion: one alarm in about 3.6 million
    samples)."""
    _, rows = _run(est, 60.0, seed=seed)
    _, plain = _run(OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA, cusum_threshold=None)), 60.0, seed=seed)
    assert [e.status for e, _ in rows] == [e.status for e, _ in plain]
    assert sum(not e.status.ok for e, _ in rows) < 30


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "14"])
def test_bad_cusum_threshold_is_rejected(bad):
    with pytest.raises(InputError, match="cusum_threshold"):
        OrientationEstimator(ROBOT, EstimatorSettings(cusum_threshold=bad))


def _nees_bad(t, rows, after=1.0):
    return sum(1 for k, (e, nees) in enumerate(rows) if e.status.ok and t[k] >= after and nees > LIMIT)


@pytest.mark.parametrize("leg", range(4))
def test_a_drift_is_named_and_its_bias_followed(est, leg):
    """A 1 mm/s drift from 1 s: the window's drift hypotheses name the leg; after the isolation the
    reported bias follows the drift (the fit to the leg's residuals against the three-leg pose) and
    the samples stay ``ok`` inside their covariance. The constant-bias hypotheses
    (``FaultIsolator(drift=False)`` swapped in; with the 100-sample window they named a wrong leg
    on every leg here) name it on no leg, and the samples stay ``fault_detected``."""
    fault = SensorFault("drift", leg, 1e-3, 1.0)
    t, rows = _run(est, 6.0, fault, seed=leg)
    named = [(k, e.faulty_leg) for k, (e, _) in enumerate(rows) if e.faulty_leg is not None]
    assert named and {x for _, x in named} == {leg}
    e_end = rows[-1][0]
    assert e_end.bias == pytest.approx(1e-3 * (t[-1] - 1.0), abs=2e-4)
    assert not est.fault_unresolved
    k0 = named[0][0]
    after = [e for e, _ in rows[k0 + 1 :]]
    assert sum(e.status.ok for e in after) >= 0.95 * len(after)
    assert _nees_bad(t, rows) <= 40

    plain = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA))
    plain.isolator = FaultIsolator(plain.isolator.window, drift=False)
    _, rows_plain = _run(plain, 6.0, fault, seed=leg)
    named_plain = {e.faulty_leg for e, _ in rows_plain if e.faulty_leg is not None}
    assert leg not in named_plain
    late = t >= 4.0
    ok_new = sum(e.status.ok for k, (e, _) in enumerate(rows) if late[k])
    ok_plain = sum(e.status.ok for k, (e, _) in enumerate(rows_plain) if late[k])
    assert ok_new >= 0.95 * late.sum() > 2 * ok_plain


def test_a_wrong_isolation_is_flagged_then_corrected():
    """Force the wrong leg: the constant-bias window (``drift=False``) names leg 3 for a 1 mm/s drift
    on leg 0. The isolated leg's residual against the three-leg pose then leaves its constant fit
    (the CUSUM alarms: ``fault_detected``), and the hypothesis that leg 0 drifts (residual
    ``n_0 / n_3`` times its fault) explains it better by four isolation thresholds and fits it
    (within twice the consistency bound: the relation holds to first order): leg 0 is isolated
    instead, its bias the drift's."""
    est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA))
    est.isolator = FaultIsolator(est.isolator.window, drift=False)
    t, rows = _run(est, 12.0, SensorFault("drift", 0, 1e-3, 1.0), seed=0)
    legs = [e.faulty_leg for e, _ in rows]
    first = next(k for k, x in enumerate(legs) if x is not None)
    assert legs[first] == 3
    switch = next(k for k in range(first, len(legs)) if legs[k] != 3)
    assert legs[switch] == 0 and all(x == 0 for x in legs[switch:])
    wrong = [e for e, _ in rows[first:switch]]
    assert sum(e.status == "fault_detected" for e in wrong) >= 0.5 * len(wrong)
    assert rows[-1][0].bias == pytest.approx(1e-3 * (t[-1] - 1.0), abs=3e-4)


@pytest.mark.parametrize("leg", range(4))
def test_a_bias_that_ends_readmits_its_leg(est, leg):
    """A 2 mm bias from 1 s to 4 s: the leg is isolated, and after the end its residual leaves the
    bias fit (``fault_detected``) and is consistent with no fault: after ``hold_samples`` such
    samples the leg is readmitted, four legs again, ``ok`` inside the covariance. No other leg is
    named on the way (the hypotheses of the other legs fit no step)."""
    t, rows = _run(est, 10.0, SensorFault("bias", leg, 2e-3, 1.0, duration=3.0), seed=leg)
    legs = [e.faulty_leg for e, _ in rows]
    assert {x for x in legs if x is not None} == {leg}
    end = int(np.searchsorted(t, 4.0))
    back = next(k for k in range(end, len(rows)) if legs[k] is None)
    assert back - end <= est.hold_samples + 20
    after = rows[back + 1 :]
    assert all(e.method != "three_leg" for e, _ in after)
    assert sum(e.status.ok for e, _ in after) >= 0.98 * len(after)
    assert _nees_bad(t[back + 1 :], after, after=0.0) <= 3


@pytest.mark.parametrize("leg", range(4))
def test_a_dropout_of_the_isolated_leg_is_no_reading(est, leg):
    """Three samples without the isolated leg's reading (NaN): nothing enters its residual check
    (the placeholder length of the three-leg mode once did, and re-isolated a healthy leg in that
    sample, in 4 of 4 legs: 228-299 samples after it `ok` up to 4.5 deg off or outside the
    workspace). The leg stays isolated, every later sample ``ok``."""
    est.reset()
    t = np.arange(800) * DT
    A = TRAJ.angles(t)
    R, W, L = sampled_motion(ROBOT, A, DT, SIGMA, leg)
    L[t >= 1.0, leg] += 2e-3
    L[(t >= 5.0) & (t < 5.03), leg] = np.nan
    out = [est.update(L[k], W[k - 1] if k else None, DT) for k in range(len(t))]
    assert {e.faulty_leg for e in out[int(np.searchsorted(t, 4.5)) :]} == {leg}
    assert all(e.status.ok for k, e in enumerate(out) if t[k] >= 5.03)
    assert out[-1].bias == pytest.approx(2e-3, abs=2e-4)


@pytest.mark.parametrize("leg", range(4))
def test_a_gross_bias_is_never_pinned_on_a_healthy_leg(est, leg):
    """A 20 mm bias: each hypothesis's exact bias is the three-leg pose's (Newton to convergence;
    two steps left the true leg's window inconsistent, SSR 34336, and a healthy leg was named on 2
    of 4 legs with ``ok`` estimates 31 deg off). A sample whose three-leg solution jumps to another
    branch leaves the window. The leg is named right or not at all, and the ``ok`` samples stay
    within the chance rate of their covariance (NEES above the 0.999 quantile: 0-2 of ~700 here)."""
    t, rows = _run(est, 8.0, SensorFault("bias", leg, 20e-3, 1.0), seed=70 + leg)
    assert {e.faulty_leg for e, _ in rows} <= {None, leg}
    assert _nees_bad(t, rows) <= 4
    assert max(nees for e, nees in rows if e.status.ok) < 100.0  # the misnamed runs: thousands


@pytest.mark.parametrize("leg", range(4))
def test_a_fast_drift_is_named_on_its_own_leg(est, leg):
    """A 15 mm/s drift from 1 s. Before the window may hypothesise its onset (``min_samples`` after
    it) every admissible hypothesis misfits the hinge, and one of them passed the tests: a healthy
    leg was named 0.3-0.4 s after the onset (legs 0 and 1 of these runs; 2-3 of 8 runs along the
    figure-eights, whose ``ok`` estimates then carried the drifting sensor, up to 26 deg off). Now
    a fault from a recent onset that fits better by the margin threshold holds the decision: the
    leg is named right and the ``ok`` samples stay inside their covariance."""
    t, rows = _run(est, 3.0, SensorFault("drift", leg, 15e-3, 1.0), seed=40 + leg)
    named = {e.faulty_leg for e, _ in rows} - {None}
    assert named == {leg}
    assert _nees_bad(t, rows) <= 4


def test_a_bias_near_a_fold_of_the_three_leg_mechanism_is_named_on_its_leg(est):
    """A 10 mm bias on leg 1 along a random sine that passes near leg 1's singular face (``|n_1|``
    0.06-0.3: the three legs without it near a fold). Each hypothesis's exact bias was solved from
    the four-leg fit, which the bias drags to the other side of the fold: the true hypothesis's bias
    came out near -7.5 mm for 0.3 s, leg 0 was named and the ``ok`` three-leg estimates (from the
    biased leg) were up to 19 deg off. Each hypothesis now follows its own three-leg pose from
    sample to sample, and the isolation starts the three-leg estimate from the named one's."""
    t = np.arange(400) * DT
    A = np.stack(
        [0.4 * np.sin(2 * np.pi * 0.3 * t), 0.3 * np.sin(2 * np.pi * 0.5 * t + 1), 0.45 * np.sin(2 * np.pi * 0.2 * t)],
        1,
    )
    R, W, L = sampled_motion(ROBOT, A, DT, SIGMA, 71)
    L = SensorFault("bias", 1, 10e-3, 1.0).corrupt(t, L)
    est.reset()
    named, worst = set(), 0.0
    for k in range(len(t)):
        e = est.update(L[k], W[k - 1] if k else None, DT)
        named.add(e.faulty_leg)
        if e.status.ok:
            worst = max(worst, so3.angle_between(R[k], so3.rotation_from_angles(np.asarray(e.angles))))
    assert named - {None} == {1}
    assert math.degrees(worst) < 5.0  # the three-leg estimate near the fold: up to 3.2 deg here


@pytest.mark.parametrize("sample", [110, 125, 140])
def test_a_dropout_before_the_isolation_leaves_the_hypotheses_poses_alone(est, sample):
    """A 20 mm bias on leg 3 from 1 s and one missing reading of leg 0 before the isolation: the
    dropout's three-leg estimate (with the biased leg in it, 29 deg off) had become every
    hypothesis's three-leg pose, the later solves started from it, and legs 2 and 0 were named
    with ``ok`` estimates up to 31 deg off. Now only hypothesis 0's pose is the dropout's estimate;
    the others move on by the motion."""
    t = np.arange(600) * DT
    R, W, L = sampled_motion(ROBOT, TRAJ.angles(t), DT, SIGMA, 3)
    L = SensorFault("bias", 3, 20e-3, 1.0).corrupt(t, L)
    L[sample, 0] = math.nan
    est.reset()
    named, worst = set(), 0.0
    for k in range(len(t)):
        e = est.update(L[k], W[k - 1] if k else None, DT)
        named.add(e.faulty_leg)
        if e.status.ok and t[k] >= 1.0:
            worst = max(worst, so3.angle_between(R[k], so3.rotation_from_angles(np.asarray(e.angles))))
    assert named - {None} == {3}
    assert math.degrees(worst) < 1.0


def test_a_re_isolation_starts_from_its_own_hypothesis_pose():
    """A 20 mm bias on leg 3 along the random sine: leg 1 is named first, then leg 3 (the residual
    check). The re-isolated three-leg solve started from the estimate without leg 1, which carries
    the biased leg, and reached another branch: 62 deg off for the remaining 10 s (all
    ``outside_workspace`` or ``three_leg_singular``). It now starts from hypothesis 3's pose."""
    t = np.arange(1200) * DT
    A = np.stack(
        [0.4 * np.sin(2 * np.pi * 0.3 * t), 0.3 * np.sin(2 * np.pi * 0.5 * t + 1), 0.45 * np.sin(2 * np.pi * 0.2 * t)],
        1,
    )
    R, W, L = sampled_motion(ROBOT, A, DT, SIGMA, 3)
    L = SensorFault("bias", 3, 20e-3, 1.0).corrupt(t, L)
    est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA))
    out = [est.update(L[k], W[k - 1] if k else None, DT) for k in range(len(t))]
    legs_named = [e.faulty_leg for e in out]
    k0 = next(k for k, x in enumerate(legs_named) if x == 3)
    assert 1 in legs_named[:k0]  # the first naming was wrong (the check corrects it)
    err = so3.angle_between(R[k0:], so3.rotation_from_angles(np.array([e.angles for e in out[k0:]])))
    assert np.median(np.degrees(err)) < 0.5
    assert sum(e.status.ok for e in out[k0:]) >= 0.75 * (len(t) - k0)
