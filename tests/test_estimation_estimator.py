"""OrientationEstimator: tracking, branch continuity, statuses, fault detection and isolation."""

import copy
import dataclasses
import math
import pickle

import numpy as np
import pytest
from scipy import optimize, stats

from shoulder_opt import so3
from shoulder_opt.errors import InputError
from shoulder_opt.estimation import (
    EstimateStatus,
    EstimatorSettings,
    FaultIsolator,
    OrientationEstimator,
    detectable_bias,
    detection_threshold,
)
from shoulder_opt.kinematics import forward_kinematics_lsq
from shoulder_opt.kinematics.robot import HydraulicShoulder

ROBOT = HydraulicShoulder()
LIM = ROBOT.geometry.workspace_limit
SIGMA = 1e-4
AMPLITUDE = math.radians(20.0)


def lissajous(n=1500, rate=200.0, amp=AMPLITUDE):
    """A moving trajectory through the workspace: (N, 3) angles [rad] and omega (N, 3) [rad/s]."""
    t = np.arange(n) / rate
    f = np.array([0.5, 0.7, 0.9])
    ph = np.array([0.0, 1.0, 2.0])
    A = amp * np.sin(2 * np.pi * f * t[:, None] + ph)
    return t, A


def noisy(L, seed):
    return L + SIGMA * np.random.default_rng(seed).standard_normal(L.shape)


def test_tracks_noisy_trajectory_without_branch_jumps():
    t, A = lissajous(2000)
    L = noisy(ROBOT.inverse_kinematics(A), 1)
    est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA))
    out = est.run(L)
    ang = np.array([e.angles for e in out])
    # independent reference: the least-squares fit per sample from the TRUE pose (no branch logic)
    ref = np.array([ROBOT.forward_kinematics_lsq(l, guess=a).angles for l, a in zip(L[::10], A[::10], strict=True)])
    assert np.max(np.abs(ang[::10] - ref)) < 1e-5
    # no jumps: consecutive estimates differ by motion + noise only
    step = np.max(np.abs(np.diff(ang, axis=0)), axis=1)
    true_step = np.max(np.abs(np.diff(A, axis=0)), axis=1)
    assert np.max(step - true_step) < 0.05
    assert np.max(np.abs(ang - A)) < 0.05
    # false alarms on healthy data at the nominal rate (binomial, one-sided 1e-4)
    n_fa = sum(e.fault_detected for e in out)
    assert n_fa <= stats.binom.ppf(1 - 1e-4, len(out), est.false_alarm_rate)
    assert all(e.faulty_leg is None for e in out)
    assert {e.status for e in out} <= {"ok", "fault_detected"}


def test_first_call_uses_workspace_branch_and_motion_prior_is_used():
    a = np.deg2rad([10.0, -15.0, 20.0])
    est = OrientationEstimator(ROBOT)
    e = est.update(ROBOT.inverse_kinematics(a))
    assert e.method == "closed_form" and e.valid
    assert np.max(np.abs(e.angles - a)) < 1e-9
    # closed form failing (fold, noise): least squares from the prediction with omega
    omega = np.array([0.3, -0.2, 0.1])
    e2 = est.update(ROBOT.inverse_kinematics(a) + 1e-5, omega=omega, dt=0.01)
    assert np.isfinite(e2.angles).all()


def test_inconsistent_lengths_fall_back_to_least_squares_from_the_previous_estimate():
    """Lengths far from any pose (a 2 cm error on one leg): the closed form's best branch misses
    them by far more than the noise, so the estimator starts from its history instead."""
    rng = np.random.default_rng(5)
    tested = 0
    for _ in range(60):
        a = rng.uniform(-LIM, LIM, 3)
        l = ROBOT.inverse_kinematics(a) + np.array([0.02, 0.0, 0.0, 0.0]) + SIGMA * rng.standard_normal(4)
        if ROBOT.forward_kinematics(l, tol=1.0).candidate_residuals.min() <= 50 * SIGMA:
            continue  # where n_1 is small the error is absorbed by the pose: not this case
        est = OrientationEstimator(ROBOT)
        est.update(ROBOT.inverse_kinematics(a + 0.002))  # history near the pose
        e = est.update(l)
        assert e.method == "least_squares" and e.fault_detected
        # a better four-leg fit than any closed-form branch (started from the history)
        cost = np.sum((ROBOT.inverse_kinematics(e.angles) - l) ** 2)
        fk = ROBOT.forward_kinematics(l, tol=1.0)
        assert cost <= min(np.sum((ROBOT.inverse_kinematics(c) - l) ** 2) for c in fk.candidates) + 1e-12
        tested += 1
    assert tested >= 10


def test_fold_noise_is_handled_by_the_closed_form():
    """Near cos(theta_3) = 0 noise pushes sin(theta_3) past 1; the clipped branch still fits within
    the noise and the refined estimate is as good as least squares from the truth."""
    rng = np.random.default_rng(7)
    dh = np.array([np.pi / 2, np.pi / 2 + 0.1, np.pi / 2])

    a = so3.angles_from_rotation(so3.rotation_from_dh(dh))
    clipped = 0
    for _ in range(200):
        l = ROBOT.inverse_kinematics(a) + SIGMA * rng.standard_normal(4)
        k = ROBOT.geometry.k
        q = l**2
        s2 = np.sqrt(1 - ((q[0] + q[1] - q[2] - q[3]) / (4 * k[1])) ** 2)
        clipped += abs((q.sum() / 4 - k[0]) / k[4] / s2) > 1
        e = OrientationEstimator(ROBOT).update(l)
        assert e.method == "closed_form" and e.valid
        assert np.max(np.abs(e.angles - ROBOT.forward_kinematics_lsq(l, guess=a).angles)) < 1e-6
    assert clipped > 20  # the case really occurred


@pytest.mark.parametrize("bad", [[np.nan, 0.3, 0.3, 0.3], [np.inf] * 4, [0.3, 0.3, -0.2, 0.3], [0.3, np.nan, -1, 0.3]])
def test_non_finite_input_returns_invalid_status(bad):
    est = OrientationEstimator(ROBOT)
    e0 = est.update(bad)  # nothing to start a three-leg estimate from: invalid whatever is missing
    assert e0.status == "invalid_input" and not e0.valid and np.isnan(e0.angles).all()
    a = np.array([0.1, 0.2, -0.1])
    est.update(ROBOT.inverse_kinematics(a))
    if np.sum(~(np.isfinite(bad) & (np.array(bad) > 0))) == 1:
        return  # one missing channel after a valid sample: a dropout (tests below)
    e = est.update(bad)
    assert e.status == "invalid_input" and e.method == "none" and not e.valid
    assert np.allclose(e.angles, a, atol=1e-9)
    assert np.isnan(e.covariance).all()


def _three_leg_pose(l, drop, start):
    """Independent oracle: scipy's least squares on the three remaining lengths."""

    def res(a):
        return np.delete(ROBOT.inverse_kinematics(a) - l, drop)

    return optimize.least_squares(res, start, xtol=1e-15, ftol=1e-15, gtol=1e-15).x


@pytest.mark.parametrize("missing", [np.nan, np.inf, -0.1, 0.0])
def test_one_missing_channel_gives_the_three_leg_pose(missing):
    t, A = lissajous(400)
    L = ROBOT.inverse_kinematics(A) + 1e-7 * np.random.default_rng(3).standard_normal((len(t), 4))
    drop = 2
    L[100:300, drop] = missing
    est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=1e-7))
    for k in range(len(t)):
        e = est.update(L[k])
        if 100 <= k < 300:
            DM = ROBOT.minor_determinants(A[k])
            if abs(DM[drop]) < 0.3 * np.abs(DM).max():
                continue  # near that leg's three-leg singularity: tested below
            assert e.status == "dropout" and e.valid and e.method == "three_leg" and e.faulty_leg is None
            ref = _three_leg_pose(L[k], drop, A[k] + 0.02)
            np.testing.assert_allclose(e.angles, ref, atol=1e-7)
            assert np.all(np.isfinite(e.covariance)) and e.parity == 0.0
        else:
            assert e.status == "ok" and e.method != "three_leg"
        np.testing.assert_allclose(e.angles, A[k], atol=1e-4)


def test_dropout_near_the_three_leg_singularity_is_flagged():
    a = np.array([0.1, -0.05, -LIM])  # theta_z = -30 deg: DM_1 = DM_3 = 0 (paper's numbering)
    DM = ROBOT.minor_determinants(a)
    drop = int(np.argmin(np.abs(DM)))
    assert abs(DM[drop]) < 1e-9 * np.abs(DM).max()
    est = OrientationEstimator(ROBOT)
    est.update(ROBOT.inverse_kinematics(a))
    l = ROBOT.inverse_kinematics(a)
    l[drop] = np.nan
    e = est.update(l)
    assert e.status == "three_leg_singular" and not e.valid
    l[(drop + 1) % 4] = np.nan  # two channels missing: nothing computed
    assert est.update(l).status == "invalid_input"


def test_missing_isolated_leg_is_the_three_leg_mode():
    est = OrientationEstimator(ROBOT)
    a = np.array([0.1, 0.2, -0.1])
    est.update(ROBOT.inverse_kinematics(a))
    est.faulty_leg = 1  # as after an isolation
    l = ROBOT.inverse_kinematics(a)
    l[1] = np.nan
    e = est.update(l)
    assert e.status == "ok" and e.method == "three_leg" and e.faulty_leg == 1
    l[0] = np.nan  # a second channel beside the isolated leg: two missing
    assert est.update(l).status == "invalid_input"


def test_unreachable_lengths_never_raise():
    est = OrientationEstimator(ROBOT)
    est.update(ROBOT.inverse_kinematics(np.zeros(3)))
    for l in ([0.39, 0.39, 0.39, 0.16], [1.0, 1.0, 1.0, 1.0], [1e-3, 1e-3, 1e-3, 1e-3], [0.3, 0.2, 0.3, 0.2]):
        e = est.update(l)
        assert np.isfinite(e.angles).all()
        assert not e.valid
        assert e.status in ("fault_detected", "not_converged")


def test_bad_arguments_raise():
    est = OrientationEstimator(ROBOT)
    with pytest.raises(InputError):
        est.update([0.3, 0.3, 0.3])
    with pytest.raises(InputError):
        est.update("abcd")
    est.update(ROBOT.inverse_kinematics(np.zeros(3)))
    with pytest.raises(InputError):
        est.update(ROBOT.inverse_kinematics(np.zeros(3)), omega=[0.0, 0.0], dt=0.01)
    with pytest.raises(InputError):
        est.update(ROBOT.inverse_kinematics(np.zeros(3)), omega=[0.0, 0.0, 0.0])
    with pytest.raises(InputError):
        est.update(ROBOT.inverse_kinematics(np.zeros(3)), omega=[0.0, 0.0, 0.0], dt=-1.0)
    for dt in (-5.0, 0.0, "abc"):  # checked without omega too (there it is unused)
        with pytest.raises(InputError, match="dt must be a positive time step"):
            est.update(ROBOT.inverse_kinematics(np.zeros(3)), dt=dt)
    assert est.update(ROBOT.inverse_kinematics(np.zeros(3)), dt=0.01).status.ok
    with pytest.raises(InputError):
        est.run(np.zeros((3, 3)))


@pytest.mark.parametrize("dt", ["0.01", True, np.bool_(True), math.nan, math.inf, -math.inf, 1j])
@pytest.mark.parametrize("omega", [None, [0.0, 0.0, 0.1]])
def test_a_dt_that_is_no_finite_real_number_is_refused(dt, omega):
    """``float(dt)`` took a string and a bool, and a NaN (or inf) dt silently dropped the
    prediction; each is now the caller's error, before the sample changes anything."""
    est = OrientationEstimator(ROBOT)
    l = ROBOT.inverse_kinematics(np.radians([10.0, -5.0, 15.0]))
    est.update(l)
    before = est.angles.copy()
    with pytest.raises(InputError, match="dt must be a positive time step"):
        est.update(l, omega=omega, dt=dt)
    np.testing.assert_array_equal(est.angles, before)
    assert est.update(l, omega=omega, dt=np.float64(0.01)).status == "ok"  # a numpy float is a number


@pytest.mark.parametrize(
    "kwargs",
    [
        {"sigma": 0.0},
        {"sigma": [1e-4] * 4},
        {"sigma": None},
        {"weights": [1, 1, 1, 0]},
        {"weights": [1, 1, 1]},
        {"false_alarm_rate": 0.0},
        {"window": 5},
        {"window": 200.0},
        {"isolation_threshold": -1.0},
        {"prior_sigma": -1.0},
        {"prior_sigma": math.inf},
        {"prior_sigma": 1e-300},  # its weight sigma^2 / prior_sigma^2 would overflow
        {"window": 2**40},
        {"detection_probability": 0.3},
        {"detection_probability": 1.0},
        {"singular_threshold": 1.5},
        {"xtol": 0.0},
        {"max_iter": 0},
        {"isolate": "yes"},
        {"workspace_margin": -0.01},
        {"confirm_samples": 0},
        {"hold_samples": -1},
        {"hold_samples": 2.5},
        {"confirm_samples": True},
        {"cusum_threshold": 0.0},
    ],
)
def test_bad_settings_are_rejected_naming_the_field(kwargs):
    name = list(kwargs)[-1]
    with pytest.raises(InputError, match=name):
        EstimatorSettings(**kwargs)
    with pytest.raises(InputError, match=name):
        EstimatorSettings().replace(**kwargs)  # a changed copy is validated again


def test_settings_are_one_frozen_value_apart_from_the_estimator():
    s = EstimatorSettings(sigma=2e-4, weights=np.array([1.0, 2.0, 1.0, 1.0]), window=np.int64(150))
    assert s.weights == (1.0, 2.0, 1.0, 1.0) and type(s.window) is int and s.xtol is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.sigma = 1.0  # type: ignore[misc]
    assert s.replace(cusum_threshold=None).cusum_threshold is None and s.cusum_threshold == 14.0
    assert pickle.loads(pickle.dumps(s)) == s and hash(s) == hash(copy.copy(s))
    est = OrientationEstimator(ROBOT, s)
    assert est.settings is s and est.sigma == 2e-4 and est.hold_samples == 100 and est.isolate
    assert est.xtol == pytest.approx(2e-6) and est.isolator.window == est.window == 150
    assert est.isolator.threshold == est.isolation_threshold == 25.0 and est.detection_probability == 0.99
    np.testing.assert_array_equal(est.weights, [1.0, 2.0, 1.0, 1.0])
    assert not est.weights.flags.writeable
    assert OrientationEstimator(ROBOT).settings == EstimatorSettings()
    with pytest.raises(InputError, match="no setting sigmaa"):
        s.replace(sigmaa=1.0)
    with pytest.raises(InputError, match="settings must be an EstimatorSettings"):
        OrientationEstimator(ROBOT, {"sigma": 1e-4})  # type: ignore[arg-type]
    with pytest.raises(InputError, match="robot"):
        OrientationEstimator("robot")  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        OrientationEstimator(ROBOT, sigma=1e-4)  # type: ignore[call-arg]  # keywords are settings now


def test_covariance_matches_lsq():
    a = np.array([0.2, -0.1, 0.3])
    l = noisy(ROBOT.inverse_kinematics(a), 3)
    e = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA)).update(l)
    ref = ROBOT.forward_kinematics_lsq(l, sigma=SIGMA)
    assert np.allclose(e.covariance, ref.covariance, rtol=1e-4)


def test_per_sample_detection_rate_and_false_alarms_over_workspace():
    rng = np.random.default_rng(7)
    n = 2000
    A = rng.uniform(-LIM, LIM, (n, 3))
    L = noisy(ROBOT.inverse_kinematics(A), 8)
    alpha = 1e-3
    est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA, false_alarm_rate=alpha, isolate=False))
    fa = sum(est.update(l).fault_detected for l in L)
    # binomial bound on the false alarms (two-sided 1e-4)
    lo, hi = stats.binom.ppf([5e-5, 1 - 5e-5], n, alpha)
    assert lo <= fa <= hi
    c = math.sqrt(detection_threshold(alpha))
    N = np.abs(ROBOT.null_vector(A))
    for leg in range(4):
        # +5 mm on one leg: detected per sample over the workspace, except near n_leg = 0
        Lb = L.copy()
        Lb[:, leg] += 5e-3
        det = np.array([est.update(l).fault_detected for l in Lb])
        clear = N[:, leg] > 0.15  # away from the minor-determinant zeros: detected nearly always
        assert det[clear].mean() > 0.99
        assert det.mean() > 0.85
        # +0.5 mm (linear regime): rate = first-order prediction P(|z + b n_i / sigma| > c)
        Lb = L.copy()
        Lb[:, leg] += 5e-4
        det = np.array([est.update(l).fault_detected for l in Lb])
        zb = 5e-4 * N[:, leg] / SIGMA
        p = (stats.norm.sf(c - zb) + stats.norm.cdf(-c - zb)).mean()
        assert abs(det.mean() - p) < 4 * math.sqrt(p * (1 - p) / n)


@pytest.mark.parametrize("leg", [0, 1, 2, 3])
def test_bias_is_isolated_on_a_moving_trajectory_and_three_leg_estimate_stays_accurate(leg):
    t, A = lissajous(1500)
    L = noisy(ROBOT.inverse_kinematics(A), 10 + leg)
    onset = 300
    L[onset:, leg] += 5e-3
    est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA))
    out = est.run(L)
    iso = next(k for k, e in enumerate(out) if e.faulty_leg is not None)
    assert onset < iso < onset + 400
    assert out[-1].faulty_leg == leg
    assert abs(out[-1].bias - 5e-3) < 5e-4
    after = out[iso + 1 :]
    assert all(e.method == "three_leg" for e in after)
    err = np.array([np.max(np.abs(e.angles - a)) for e, a in zip(after, A[iso + 1 :], strict=True)])
    ok = np.array([e.status == "ok" for e in after])
    # the three-leg estimate equals the exact three-leg fit (zero weight on the bad leg, no
    # prior, started at the truth) up to the weak prior's pull ...
    for k in range(0, len(after), 25):
        if ok[k]:
            w = np.ones(4)
            w[leg] = 0.0
            ref = ROBOT.forward_kinematics_lsq(L[iso + 1 + k], guess=A[iso + 1 + k], weights=w)
            assert np.max(np.abs(after[k].angles - ref.angles)) < 1e-3 * max(
                1.0, np.max(np.abs(ref.angles - A[iso + 1 + k])) / 1e-3
            )
    # ... and its error is consistent with its reported covariance: Mahalanobis ~ chi2(3)
    Rt = so3.rotation_from_angles(A[iso + 1 :][ok])
    Rh = so3.rotation_from_angles(np.array([e.angles for e in after])[ok])
    d = so3.log(Rt @ np.swapaxes(Rh, 1, 2))
    m2 = np.einsum("ni,nij,nj->n", d, np.linalg.inv(np.array([e.covariance for e in after])[ok]), d)
    m = len(m2)
    assert abs(m2.mean() - 3.0) < 4.0 * np.sqrt(6.0 / m)  # iid noise: mean of m chi2(3), 4-sigma band
    assert np.mean(err[ok]) < 0.01
    # three-leg status singular exactly where |n_leg| is small
    n_leg = np.abs(ROBOT.null_vector(A[iso + 1 :])[:, leg])
    assert np.all(n_leg[~ok] < 0.06)
    est.clear_fault()
    assert est.faulty_leg is None


def test_three_leg_singular_pose_is_flagged_and_finite():
    # a pose where DM_1 = 0 (n_0 = 0): the mechanism without leg 0 is singular
    a = np.deg2rad([0.0, 30.0, -30.0])
    assert abs(ROBOT.null_vector(a)[0]) < 1e-6
    est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA))
    est.update(ROBOT.inverse_kinematics(a + 0.01))
    est.faulty_leg = 0  # as if isolated earlier
    l = noisy(ROBOT.inverse_kinematics(a), 2)
    l[0] += 5e-3
    e = est.update(l)
    assert e.method == "three_leg"
    assert e.status == "three_leg_singular" and not e.valid
    assert np.isfinite(e.angles).all() and np.isfinite(e.covariance).all()
    # the reported covariance is large in the unobservable direction
    assert np.max(np.linalg.eigvalsh(e.covariance)) > 100 * np.max(
        np.linalg.eigvalsh(ROBOT.forward_kinematics_lsq(l, sigma=SIGMA).covariance)
    )


def test_no_isolation_without_motion():
    a = np.array([0.1, 0.2, -0.15])
    L = noisy(np.tile(ROBOT.inverse_kinematics(a), (600, 1)), 4)
    L[:, 2] += 5e-3
    est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA))
    out = est.run(L)
    assert sum(e.fault_detected for e in out) > 590
    assert all(e.faulty_leg is None for e in out)


def test_detectable_bias_and_isolator_validation():
    b = detectable_bias(ROBOT, np.zeros(3), SIGMA)
    # at home |n_i| = 0.5: (z_{1-a/2} + z_{0.99}) sigma / 0.5
    k = stats.norm.ppf(1 - 5e-4) + stats.norm.ppf(0.99)
    assert np.allclose(b, k * SIGMA / 0.5)
    with pytest.raises(InputError):
        FaultIsolator(window=3)
    with pytest.raises(InputError):
        FaultIsolator(window=20, min_samples=50)
    with pytest.raises(InputError):
        detection_threshold(0.7)


def test_statuses_are_string_enums_and_estimates_do_not_alias_state():
    assert {s.value for s in EstimateStatus} == {
        "ok",
        "fault_detected",
        "three_leg_singular",
        "not_converged",
        "outside_workspace",
        "dropout",
        "invalid_input",
    }
    ok = {EstimateStatus.OK, EstimateStatus.DROPOUT}
    assert all(s.ok for s in ok) and not any(s.ok for s in EstimateStatus if s not in ok)
    assert EstimateStatus("fault_detected") == "fault_detected" and {EstimateStatus.OK} <= {"ok"}
    est = OrientationEstimator(ROBOT)
    a = np.array([0.1, -0.2, 0.05])
    e = est.update(ROBOT.inverse_kinematics(a))
    assert e.status is EstimateStatus.OK and e.valid
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.angles = np.zeros(3)
    for arr in (e.angles, e.covariance):
        with pytest.raises(ValueError):
            arr[0] = 0.0
    got = est.angles
    got[:] = 0.0
    np.testing.assert_allclose(est.angles, a, atol=1e-9)


def test_any_float_container_gives_the_same_estimates():
    t = np.arange(150) / 1000.0
    A = np.deg2rad(15.0) * np.sin(2 * np.pi * np.array([0.5, 0.7, 0.9]) * t[:, None])
    L = ROBOT.inverse_kinematics(A) + 1e-4 * np.random.default_rng(4).standard_normal((150, 4))
    L[100, 1] += 3e-3  # a glitch: the fault-detected path
    outs = []
    for conv in (np.asarray, lambda x: tuple(x.tolist()), lambda x: x.tolist(), lambda x: x.astype(object)):
        est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=1e-4))
        outs.append([est.update(conv(l)) for l in L])
    for other in outs[1:]:
        for e, f in zip(outs[0], other, strict=True):
            np.testing.assert_array_equal(e.angles, f.angles)
            assert (e.status, e.parity, e.iterations, e.residual) == (f.status, f.parity, f.iterations, f.residual)
    assert outs[0][100].fault_detected


def test_isolator_push_refuses_misshapen_or_text_input():
    iso = FaultIsolator(window=10)
    for biases, a in (([1.0, 2.0], [1.0] * 4), ("abcd", [1.0] * 4), ([0.0] * 4, [[1.0] * 4])):
        with pytest.raises(InputError, match="shape \\(4,\\)"):
            iso.push(biases, a)
    assert len(iso) == 0  # nothing entered the window
    iso.push([0.0] * 4, [1.0] * 4)
    assert len(iso) == 1


def test_isolator_quick_decision_equals_full_decision():
    """The constant window's quick exit (the filter's; with drift hypotheses there is none)."""
    rng = np.random.default_rng(9)
    iso = FaultIsolator(window=40, drift=False)
    found = 0
    for k in range(600):
        a = rng.uniform(0.1, 1.0, 4) * 1e4 * rng.choice([-1, 1], 4)
        z = rng.standard_normal() + (a[2] * 5e-4 if 200 <= k < 400 else 0.0)  # bias on leg 2
        iso.push([z / x for x in a], a)
        leg, bias, rate, _ = iso.decide()
        leg2, bias2, rate2 = iso.decide_leg()
        assert leg == leg2 and rate == rate2 and (bias == bias2 or (math.isnan(bias) and math.isnan(bias2)))
        found += leg is not None
    assert found > 50  # the test covers both exits


def _stuck_sensor_sequence(seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """The fuzz suite's finding (seed 0, long mode): leg 2's sensor sticks at sample 6 of a smooth
    motion sampled at 100 Hz with 0.6 mm noise. The isolation cannot attribute a stuck sensor's
    growing error to one leg, and now and then the four lengths fit another pose."""
    sigma = 5.977576223773097e-4
    amp = np.array([0.43505970946475914, 0.04577083235491679, 0.4260765755935761])
    freq = np.array([1.2532230309810177, 1.2409693603270266, 1.1265364503550073])
    phase = np.array([5.678151671544431, 0.6305632904353214, 0.5898255028027921])
    t = np.arange(289) * 0.01
    truth = amp * np.sin(2 * np.pi * freq * t[:, None] + phase)
    rng = np.random.default_rng(seed)
    L = ROBOT.inverse_kinematics(truth) + rng.normal(0.0, sigma, (len(t), 4))
    L[6:, 2] = ROBOT.inverse_kinematics(truth[6])[2]
    return truth, L, sigma


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_an_unisolated_confirmed_fault_is_not_cleared_by_one_consistent_sample(seed):
    truth, L, sigma = _stuck_sensor_sequence(seed)

    def wrong_oks(est):
        out = est.run(L)
        err = np.array([np.abs(e.angles - q).max() for e, q in zip(out, truth, strict=True)])
        ok = np.array([e.status == "ok" for e in out])
        return out, int(np.sum(ok & (err > 0.05)))

    # without the hold (a fault clears on the first consistent sample) and without the parity
    # CUSUM (which also flags these samples) the stuck sensor gives "ok" estimates far from the
    # truth: the case is the one the hold is for
    _, without = wrong_oks(
        OrientationEstimator(ROBOT, EstimatorSettings(sigma=sigma, hold_samples=1, cusum_threshold=None))
    )
    _, cusum_only = wrong_oks(OrientationEstimator(ROBOT, EstimatorSettings(sigma=sigma, hold_samples=1)))
    assert cusum_only == 0
    assert without > 0
    out, with_hold = wrong_oks(OrientationEstimator(ROBOT, EstimatorSettings(sigma=sigma)))
    assert with_hold == 0
    alarms = [e.fault_detected for e in out]
    assert any(all(alarms[k : k + 3]) for k in range(len(alarms) - 2))  # a fault was confirmed


def test_hold_clears_after_hold_samples_consistent_samples_and_ignores_single_spikes():
    est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=1e-4, confirm_samples=3, hold_samples=5))
    q = np.radians([5.0, -3.0, 8.0])
    clean = ROBOT.inverse_kinematics(q)
    spike = clean + np.array([0.0, 0.0, 0.01, 0.0])  # 100 sigma on one leg
    assert est.update(clean).status == "ok"
    # one spike: an alarm that sample only, no hold
    assert est.update(spike).status == "fault_detected"
    assert est.update(clean).status == "ok" and not est.fault_unresolved
    # three alarms in a row confirm; then five consistent samples are needed
    for _ in range(3):
        assert est.update(spike).status == "fault_detected"
    assert est.faulty_leg is None and est.fault_unresolved  # at rest the legs cannot be told apart
    held = [est.update(clean) for _ in range(5)]
    assert [e.status.value for e in held] == ["fault_detected"] * 4 + ["ok"]
    assert not any(e.fault_detected for e in held)  # the per-sample parity test was clean
    np.testing.assert_allclose(held[-1].angles, q, atol=1e-3)
    assert not est.fault_unresolved
    est.clear_fault()
    assert not est.fault_unresolved


def _error(angles, truth):
    return so3.angle_between(so3.rotation_from_angles(angles), so3.rotation_from_angles(truth))


def test_a_dropout_sample_during_the_hold_is_not_ok():
    """A confirmed, unisolated 5 mm bias on leg 2 at rest, then leg 0 drops out: the three-leg
    estimate carries the bias (about 2 deg off the truth), so the hold covers it (it was
    ``dropout``, valid); after the hold ends, a dropout of a healthy leg is ``dropout`` again."""
    est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA, hold_samples=5, cusum_threshold=None))
    q = np.radians([10.0, -5.0, 15.0])
    rng = np.random.default_rng(0)
    clean = ROBOT.inverse_kinematics(q)
    for _ in range(20):
        est.update(clean + SIGMA * rng.standard_normal(4))
    biased = clean + np.array([0.0, 0.0, 5e-3, 0.0])
    for _ in range(10):
        est.update(biased + SIGMA * rng.standard_normal(4))
    assert est.fault_unresolved and est.faulty_leg is None
    l = biased + SIGMA * rng.standard_normal(4)
    l[0] = math.nan
    e = est.update(l)
    assert _error(e.angles, q) > math.radians(1.0)  # why it must not be ok
    assert e.status == "fault_detected" and not e.valid
    held = [est.update(clean + SIGMA * rng.standard_normal(4)) for _ in range(5)]
    assert [h.status.value for h in held] == ["fault_detected"] * 4 + ["ok"]  # the dropout cleared nothing
    l = clean + SIGMA * rng.standard_normal(4)
    l[0] = math.nan
    e = est.update(l)
    assert e.status == "dropout" and e.valid and _error(e.angles, q) < math.radians(0.1)


@pytest.mark.parametrize("seed", [0, 1, 2, 4, 8])
def test_a_two_mm_bias_is_never_blamed_on_another_leg(seed):
    """A 2 mm bias on one leg from sample 100, random sinusoidal motion, 0.1 mm noise. The
    isolation window weighted the exact bias implied under each hypothesis with the four-leg fit's
    sensitivity, not the three-leg pose's: wrong hypotheses' SSR came out about 0.36 of their true
    value, and in 7 of these 20 runs another leg was named, then every later estimate ('ok',
    three-leg) was 6-8 deg off. And the sample that isolated the leg returned its four-leg fit,
    'ok' while 2 deg off. Now a named leg is the biased one, and every 'ok' estimate from the
    isolating sample on is within four of its own standard deviations (the covariance's largest
    eigenvalue: 0.5 deg in the three-leg mode's weak direction here) of the true pose, a rotation
    integrated independently (scipy's)."""
    from scipy.spatial.transform import Rotation

    isolated = 0
    for leg in range(4):
        rng = np.random.default_rng(seed)
        q0, amp, phase = rng.uniform(-0.3, 0.3, 3), rng.normal(size=3) * 0.3, rng.uniform(0, 6, 3)
        est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA))
        R, w_prev, named = so3.rotation_from_angles(q0), None, None
        for k in range(500):
            w = amp * np.sin(2 * np.pi * 0.3 * k * 0.01 + phase)
            lengths = ROBOT.inverse_kinematics_from_rotation(R) + rng.normal(size=4) * SIGMA
            if k >= 100:
                lengths[leg] += 2e-3
            out = est.update(lengths, w_prev, 0.01 if w_prev is not None else None)
            if out.faulty_leg is not None:
                named = out.faulty_leg if named is None else named
                assert out.faulty_leg == leg, (seed, leg, k)
                if out.status.ok:
                    err = Rotation.from_matrix(R @ so3.rotation_from_angles(out.angles).T).magnitude()
                    std = math.sqrt(np.linalg.eigvalsh(out.covariance).max())
                    assert err < 4.0 * std, (seed, leg, k, math.degrees(err), math.degrees(std))
            R = Rotation.from_rotvec(w * 0.01).as_matrix() @ R
            w_prev = w
        isolated += named is not None
    assert isolated >= 1  # the test isolates at all (per seed: 1-4 of the 4 legs here)


def test_dropout_near_the_three_leg_singularity_is_flagged_not_ok():
    """Leg 1 missing at standstill, 0.1 mm noise. At (25, -28, 28) deg |n_1| is 0.023 at the true
    pose, inside the singular band (0.05), but the estimate scatters along the weak direction and
    the flag was evaluated at the estimate: 6 % of the samples were 'dropout' (ok) with NEES 8 and
    errors up to 4.3 deg. The test is now on |n_1| less two of its standard deviations (delta
    method). Away from the singularity, at (25, -28, 20) deg, every sample stays 'dropout' and its
    covariance is honest (mean NEES in the chi-square band of the 3000 samples)."""
    from scipy.spatial.transform import Rotation

    for tz, band in ((28.0, None), (20.0, (2.8, 3.2))):
        truth = np.radians([25.0, -28.0, tz])
        l0, R0 = ROBOT.inverse_kinematics(truth), so3.rotation_from_angles(truth)
        rng = np.random.default_rng(1)
        est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=SIGMA))
        est.update(l0 + SIGMA * rng.standard_normal(4))
        ok, nees = 0, []
        for _ in range(3000):
            lengths = l0 + SIGMA * rng.standard_normal(4)
            lengths[1] = np.nan
            out = est.update(lengths)
            if out.status is EstimateStatus.DROPOUT:
                ok += 1
                d = Rotation.from_matrix(R0 @ so3.rotation_from_angles(out.angles).T).as_rotvec()
                nees.append(d @ np.linalg.solve(out.covariance, d))
        if band is None:
            assert ok <= 30, ok  # of 3000 (187 before)
        else:
            assert ok >= 2990 and band[0] <= np.mean(nees) <= band[1], (ok, np.mean(nees))


def test_protection_level_is_the_worst_pose_error_of_a_just_detectable_bias():
    """The protection level against a second method: at 40 random poses (weights unequal), bias
    each leg in turn by its ``detectable_bias`` (numpy, from the null vector) and solve the four
    lengths by ``forward_kinematics_lsq``; the largest of the four pose errors is the estimator's
    protection level of the unbiased sample (first order: sigma 1e-7 m keeps the biases small).
    On three legs and for a detected fault it is inf, for invalid input NaN."""
    sigma, w = 1e-7, np.array([1.0, 2.0, 0.5, 1.5])
    est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=sigma, weights=w, detection_probability=0.999))
    rng = np.random.default_rng(7)
    for q in rng.uniform(-0.45, 0.45, (40, 3)):
        l0 = ROBOT.inverse_kinematics(q)
        est.reset()
        e = est.update(l0)
        b = detectable_bias(ROBOT, q, sigma, est.false_alarm_rate, 0.999, w)
        errors = []
        for i in range(4):
            fit = forward_kinematics_lsq(ROBOT, l0 + b[i] * np.eye(4)[i], guess=q, weights=w)
            errors.append(so3.angle_between(so3.rotation_from_angles(fit.angles), so3.rotation_from_angles(q)))
        assert e.protection_level == pytest.approx(max(errors), rel=2e-3)
        assert e.protection_level > math.sqrt(np.linalg.eigvalsh(e.covariance).max())  # beyond the noise
    est.reset()
    est.update(ROBOT.inverse_kinematics(np.zeros(3)))
    biased = est.update(ROBOT.inverse_kinematics(np.zeros(3)) + np.array([0.0, 1e-3, 0.0, 0.0]))
    assert biased.status == "fault_detected" and biased.protection_level == math.inf  # no bound
    drop = ROBOT.inverse_kinematics(np.zeros(3))
    drop[2] = math.nan
    assert est.update(drop).protection_level == math.inf  # a dropout: three legs, no test left
    drop[1] = math.nan
    assert math.isnan(est.update(drop).protection_level)
