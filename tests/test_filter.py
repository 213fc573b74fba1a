"""OrientationFilter: consistency (NEES in its chi-square band on runs drawn from the filter's own
model), fault classes on seeded runs (truth from the trajectory), onset isolation at standstill,
dropout against an independent three-leg solve (scipy), readmission, bad parameters, CLI --json."""

import copy
import json
import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sampled_motion import sampled_motion
from scipy import optimize, stats

from shoulder_opt import so3
from shoulder_opt.cli import main
from shoulder_opt.errors import InputError
from shoulder_opt.estimation import (
    FILTER_PRESETS,
    FaultIsolator,
    FilterSettings,
    FilterStatus,
    OrientationFilter,
    SensorFaultClass,
)
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.simulation import SensorFault, make_scenario
from shoulder_opt.simulation.plots import plot_result
from shoulder_opt.trajectories import FigureEightTrajectory

ROBOT = HydraulicShoulder()
SIGMA = 1e-4
TRAJ = FigureEightTrajectory(math.radians(20), 4.0)
STANDSTILL = np.radians([8.0, -6.0, -10.0])
CONFIRMED = {"fault_isolated", "bias_compensated", "drift_compensated", "stuck_excluded"}


@pytest.fixture(scope="module")
def filt():
    return OrientationFilter(ROBOT, FILTER_PRESETS[100].replace(sigma=SIGMA))


def _angle_error(est, truth):
    Re, Rt = so3.rotation_from_angles(est), so3.rotation_from_angles(truth)
    return so3.angle_between(Re, Rt)


def _run(f, fault=None, moving=True, duration=2.0, seed=0, noise=SIGMA):
    """Feed the filter along the figure-eight (or at a standstill), the command being the exact
    rotation increment; return truth, estimates, statuses, legs, faults."""
    f.reset()
    dt = f.dt
    t = np.arange(round(duration / dt)) * dt
    A = TRAJ.angles(t) if moving else np.tile(STANDSTILL, (len(t), 1))
    R, W, L = sampled_motion(ROBOT, A, dt, noise, seed)
    if fault is not None:
        L = fault.corrupt(t, L)
    out = [f.update(L[k], W[k - 1] if k else None) for k in range(len(t))]
    est = np.array([e.angles for e in out])
    return {
        "t": t,
        "err": _angle_error(est, A),
        "status": [str(e.status) for e in out],
        "leg": [e.faulty_leg for e in out],
        "fault": [e.fault for e in out],
        "out": out,
        "L": L,
        "A": A,
    }


# ------------------------------------------------------------------------------- consistency
@pytest.mark.parametrize("command", [True, False])
def test_nees_is_in_its_chi_square_band(command):
    """Truth drawn from the filter's own stochastic model (commanded omega + white error, or the
    constant-velocity random walk); NEES at the last sample of 40 independent runs, mean within the
    99 % band of chi2(3 n) / n."""
    dt, q, su = 0.01, 0.5**2, 0.005
    f = OrientationFilter(
        ROBOT, FilterSettings(sigma=SIGMA, dt=dt, accel_sigma=math.sqrt(q), command_sigma=su, window=None)
    )
    rng = np.random.default_rng(3)
    Lq = np.linalg.cholesky(q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]))
    values = []
    for _ in range(40):
        f.reset()
        R = so3.rotation_from_angles(rng.uniform(-0.2, 0.2, 3))
        w = rng.normal(0.0, 0.1, 3)
        phase = rng.uniform(0, 2 * np.pi, 3)
        u_prev = None
        for k in range(121):
            l = ROBOT.inverse_kinematics_from_rotation(R) + SIGMA * rng.standard_normal(4)
            e = f.update(l, u_prev)
            if k == 120:
                d = so3.log(R @ so3.rotation_from_angles(e.angles).T)
                values.append(d @ np.linalg.solve(e.covariance, d))
            if command:
                u_prev = 0.4 * np.sin(2 * np.pi * 0.5 * k * dt + phase)  # commanded over the next sample
                R = so3.exp((u_prev + su * rng.standard_normal(3)) * dt) @ R
            else:
                dth, dw = Lq @ rng.standard_normal((2, 3))
                R = so3.exp(w * dt + dth) @ R
                w = w + dw
    n = len(values)
    lo, hi = stats.chi2.ppf([0.005, 0.995], 3 * n) / n
    assert lo <= np.mean(values) <= hi, (np.mean(values), lo, hi)


def test_fault_free_run_has_no_isolation_and_beats_the_per_sample_spread(filt):
    r = _run(filt, duration=10.0, seed=11)
    assert not CONFIRMED & set(r["status"])
    assert all(s in ("ok", "initialised") for s in r["status"])
    # per-sample least squares at the same lengths: the independent reference spread
    lsq = ROBOT.forward_kinematics_lsq(r["L"][100::10], guess=r["A"][100::10])
    e_lsq = _angle_error(lsq.angles, r["A"][100::10])
    assert np.sqrt(np.mean(r["err"][100:] ** 2)) < 0.5 * np.sqrt(np.mean(e_lsq**2))


# ------------------------------------------------------------------------------ fault classes
@pytest.mark.parametrize("moving", [True, False])
@pytest.mark.parametrize("size", [5e-3, 1e-3])
def test_bias_is_isolated_at_onset_and_compensated(filt, moving, size):
    r = _run(filt, SensorFault("bias", 1, size, 1.0), moving=moving)
    k0 = int(np.searchsorted(r["t"], 1.0 - 1e-9))
    assert r["status"][k0 - 1] == "ok" and r["leg"][k0 - 1] is None
    assert r["leg"][k0] == 1  # named at the onset sample (three-leg update)
    k = k0 + filt.confirm_samples - 1
    assert r["status"][k] == "bias_compensated" and r["fault"][k] is SensorFaultClass.BIAS
    assert set(r["status"][k:]) == {"bias_compensated"} and set(r["leg"][k:]) == {1}
    last = r["out"][-1]
    assert last.legs_used.all()  # the four legs stay in use
    assert abs(last.bias - size) < 4.0 * math.sqrt(filt.state_covariance[7, 7]) + 1e-5
    assert np.max(r["err"][k0:]) < math.radians(0.5)


def test_bias_at_1khz_with_its_preset():
    f = OrientationFilter(ROBOT, FILTER_PRESETS[1000].replace(sigma=SIGMA))
    r = _run(f, SensorFault("bias", 2, 1e-3, 1.0), duration=1.5)
    k0 = int(np.searchsorted(r["t"], 1.0 - 1e-9))
    assert all(s in ("ok", "initialised") for s in r["status"][:k0])
    assert r["leg"][k0] == 2
    k = k0 + f.confirm_samples - 1
    assert set(r["status"][k:]) == {"bias_compensated"} and set(r["leg"][k:]) == {2}
    assert np.max(r["err"][k0:]) < math.radians(0.5)
    s = slice(500, k0)
    lsq = ROBOT.forward_kinematics_lsq(r["L"][s], guess=r["A"][s])
    assert np.sqrt(np.mean(r["err"][s] ** 2)) < 0.25 * np.sqrt(np.mean(_angle_error(lsq.angles, r["A"][s]) ** 2))


def test_stuck_sensor_is_excluded_then_readmitted(filt):
    r = _run(filt, SensorFault("stuck", 2, 0.0, 1.0, duration=0.5))
    k0 = int(np.searchsorted(r["t"], 1.0 - 1e-9))
    stuck = [k for k, s in enumerate(r["status"]) if s == "stuck_excluded"]
    assert stuck and all(r["leg"][k] == 2 and r["fault"][k] is SensorFaultClass.STUCK for k in stuck)
    assert all(not r["out"][k].legs_used[2] for k in stuck)
    assert "readmitted" in r["status"][k0 + 50 :]
    assert r["status"][-1] == "ok" and r["out"][-1].legs_used.all()
    assert np.max(r["err"][k0:]) < math.radians(0.5)


def test_spikes_are_rejected_not_isolated(filt):
    fault = SensorFault("spikes", 0, 5e-3, 1.0, spike_probability=0.1, seed=4)
    r = _run(filt, fault)
    spiked = np.flatnonzero(np.abs(r["L"][:, 0] - ROBOT.inverse_kinematics(r["A"])[:, 0]) > 1e-3)
    assert len(spiked) >= 3
    for k in spiked:
        assert r["status"][k] in ("spike_rejected", "fault_isolated") and r["leg"][k] == 0
        assert not r["out"][k].legs_used[0]
    assert not {"bias_compensated", "drift_compensated", "stuck_excluded"} & set(r["status"])
    assert np.max(r["err"]) < math.radians(0.5)


def test_drift_is_tracked_as_a_drift(filt):
    r = _run(filt, SensorFault("drift", 0, 2e-3, 1.0), duration=2.5)
    k0 = int(np.searchsorted(r["t"], 1.0 - 1e-9))
    named = [leg for leg in r["leg"][k0:] if leg is not None]
    assert named and set(named) == {0}
    assert r["status"][-1] == "drift_compensated" and r["fault"][-1] is SensorFaultClass.DRIFT
    drift_now = 2e-3 * (r["t"][-1] - 1.0)
    assert abs(r["out"][-1].bias - drift_now) < 0.3e-3
    assert np.max(r["err"][k0:]) < math.radians(0.5)


@pytest.mark.parametrize("onset", [0.5, 1.0, 1.5])
@pytest.mark.parametrize("leg", range(4))
def test_slow_drift_is_isolated_before_it_drags_the_pose(filt, leg, onset):
    """1 mm/s on any leg, starting anywhere on the first half of the figure-eight (below the
    per-sample test for the first ~0.5 s): attributed to that leg and the error against the
    trajectory never above 0.5 deg."""
    r = _run(filt, SensorFault("drift", leg, 1e-3, onset), duration=onset + 2.0)
    k0 = int(np.searchsorted(r["t"], onset - 1e-9))
    named = [x for x in r["leg"][k0:] if x is not None]
    assert named and set(named) == {leg}
    assert r["status"][-1] in ("bias_compensated", "drift_compensated")
    assert np.max(r["err"][k0:]) < math.radians(0.5)


def test_slow_drift_at_1khz_with_its_preset():
    f = OrientationFilter(ROBOT, FILTER_PRESETS[1000].replace(sigma=SIGMA))
    r = _run(f, SensorFault("drift", 1, 1e-3, 0.5), duration=2.0)
    k0 = int(np.searchsorted(r["t"], 0.5 - 1e-9))
    named = [x for x in r["leg"][k0:] if x is not None]
    assert named and set(named) == {1}
    assert np.max(r["err"][k0:]) < math.radians(0.5)


def test_window_statistics_against_a_direct_sum():
    """The isolator's running sums (ring buffer, periodic refresh) against the GLR statistics
    summed directly over the last ``window`` samples."""
    iso = FaultIsolator(window=20, drift=False)  # the filter's: a constant bias over the window
    rng = np.random.default_rng(8)
    items = []
    for k in range(75):
        a = rng.uniform(0.2, 1.0, 4) * 1e4 * rng.choice([-1, 1], 4)
        b = rng.normal(0.0, 1.0, 4) / a + (2e-4 if k > 40 else 0.0)
        iso.push(b, a)
        items.append((b, a))
        win = items[-20:]
        B, Aw = np.array([w[0] for w in win]), np.array([w[1] for w in win])
        s0, s1, s2 = (Aw**2).sum(0), (Aw**2 * B).sum(0), (Aw**2 * B**2).sum(0)
        ssr, bias = iso.statistics()
        assert len(iso) == len(win)
        np.testing.assert_allclose(ssr, np.maximum(s2 - s1**2 / s0, 0.0), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(bias, s1 / s0, rtol=1e-9)


def test_readmission_after_the_bias_disappears(filt):
    r = _run(filt, SensorFault("bias", 3, 5e-3, 1.0, duration=0.5))
    k1 = int(np.searchsorted(r["t"], 1.5 - 1e-9))
    assert r["status"][k1 - 1] == "bias_compensated"
    after = r["status"][k1:]
    assert "readmitted" in after[: filt.confirm_samples + 2]
    assert after[-1] == "ok" and r["leg"][-1] is None and np.all(r["out"][-1].biases == 0.0)
    assert np.max(r["err"]) < math.radians(0.5)


def test_pose_jump_reinitialises_from_the_per_sample_least_squares(filt):
    filt.reset()
    a0, a1 = STANDSTILL, STANDSTILL + np.radians([3.0, -2.0, 4.0])
    rng = np.random.default_rng(5)
    for _ in range(30):
        filt.update(ROBOT.inverse_kinematics(a0) + SIGMA * rng.standard_normal(4), np.zeros(3))
    l = ROBOT.inverse_kinematics(a1) + SIGMA * rng.standard_normal(4)
    e = filt.update(l, np.zeros(3))  # the platform moved although the command said it did not
    assert e.status == "reinitialised" and e.valid
    lsq = ROBOT.forward_kinematics_lsq(l)
    assert np.allclose(e.angles, lsq.angles, atol=1e-9)
    assert _angle_error(e.angles[None], a1[None])[0] < math.radians(0.5)
    e = filt.update(ROBOT.inverse_kinematics(a1) + SIGMA * rng.standard_normal(4), np.zeros(3))
    assert e.status == "ok"


@pytest.mark.parametrize("bias", [0.005, 0.05])
def test_a_first_sample_that_fails_the_parity_test_does_not_start_the_filter(filt, bias):
    """A biased leg in the first sample: the least squares through the four lengths is off by
    2-67 deg (it was ``initialised``, ok); no status is ok until four consistent lengths start it."""
    filt.reset()
    l = ROBOT.inverse_kinematics(STANDSTILL)
    lb = l.copy()
    lb[0] += bias
    assert _angle_error(ROBOT.forward_kinematics_lsq(lb).angles[None], STANDSTILL[None])[0] > math.radians(1.0)
    e = filt.update(lb)
    assert e.status == "fault_detected" and not e.valid and not np.any(e.legs_used)
    assert np.all(np.isnan(e.angles)) and np.all(np.isnan(filt.angles))
    e = filt.update(lb, np.zeros(3))  # the next sample tries again
    assert e.status == "fault_detected" and np.all(np.isnan(filt.angles))
    e = filt.update(l)
    assert e.status == "initialised" and _angle_error(e.angles[None], STANDSTILL[None])[0] < 1e-9
    for bad in ([10.0] * 4, [1e300] * 4, [1e-3] * 4):  # no pose has these lengths
        filt.reset()
        e = filt.update(np.array(bad))
        assert e.status == "fault_detected" and np.all(np.isnan(e.angles))


def _three_leg_scenario(case):
    """Lengths and commands of a seeded scenario in which a three-leg update meets a second bad leg:
    ``dropout`` (leg 0 missing, leg 1 +2 mm, at a standstill), ``stuck`` (leg 2 frozen from 1 s on
    the figure-eight, leg 0 +2 mm at samples 200-201), ``suspect`` (leg 2 +5 mm from a standstill,
    leg 0 +3 mm in the sample after its onset)."""
    rng = np.random.default_rng(23)
    if case == "stuck":
        t = np.arange(300) * 0.01
        _, W, L = sampled_motion(ROBOT, TRAJ.angles(t), 0.01, SIGMA, rng)
        L[100:, 2] = L[100, 2]
        L[200:202, 0] += 2e-3
        return L, W
    L = ROBOT.inverse_kinematics(STANDSTILL) + SIGMA * rng.standard_normal((60, 4))
    if case == "dropout":
        L[50:, 0], L[50:, 1] = math.nan, L[50:, 1] + 2e-3
    else:
        L[50:53, 2] += 5e-3
        L[51, 0] += 3e-3
    return L, np.zeros((len(L), 3))


@pytest.mark.parametrize("case", ["dropout", "stuck", "suspect"])
def test_a_three_leg_update_that_fails_the_innovation_test_is_not_ok(filt, case):
    """NIS over three legs above the chi-square(3) quantile (scipy) at ``false_alarm_rate``: no
    redundancy left to name a leg, so no ok status (was dropout / stuck_excluded / fault_isolated)."""
    L, W = _three_leg_scenario(case)
    filt.reset()
    out = [filt.update(L[k], W[k - 1] if k else None) for k in range(len(L))]
    limit = stats.chi2.isf(filt.false_alarm_rate, 3)
    # (an onset, spike_rejected, reports the four-leg NIS; its leave-one-out test checked the three)
    failed = [
        k for k, e in enumerate(out) if np.sum(e.legs_used) == 3 and e.nis > limit and e.status != "spike_rejected"
    ]
    before = {"dropout": {"ok"}, "stuck": {"stuck_excluded"}, "suspect": {"spike_rejected"}}[case]
    assert any(out[k - 1].status in before for k in failed)  # the scenario reaches the case
    for k in failed:
        assert out[k].status == "fault_detected" and not out[k].valid, (k, out[k].status)


def test_sensor_fault_scenario_uses_the_filter(tmp_path):
    pytest.importorskip("matplotlib")
    res = make_scenario("sensor_fault", allocator=None, dynamics=None, trajectory=TRAJ).run(1.3)
    assert res.components["estimator"] == "OrientationFilter"
    assert res.sensor_fault_isolation() == (1, 0.0)
    assert "bias_compensated" in res.estimator_status
    assert res.innovations is not None and np.nanmax(np.abs(res.innovations[:, 1])) > 4e-3  # the 5 mm onset
    paths = plot_result(res, tmp_path)
    assert tmp_path / "estimator.png" in paths and (tmp_path / "estimator.png").stat().st_size > 0


def test_copies_and_pickles_are_independent_filters(filt):
    """A copy (``copy.copy`` too: it shared the state vector), a deep copy and an unpickled filter
    continue exactly as the original on the same samples, and running them leaves the original
    untouched."""
    r = _run(filt, SensorFault("bias", 1, 5e-3, 0.3), duration=0.5)  # a compensated bias in the state
    L = r["L"][-1] + np.random.default_rng(6).standard_normal((30, 4)) * SIGMA
    twins = [copy.copy(filt), copy.deepcopy(filt), pickle.loads(pickle.dumps(filt))]
    before = filt.state_covariance
    outs = [[t.update(l, np.zeros(3)) for l in L] for t in twins]
    np.testing.assert_array_equal(filt.state_covariance, before)  # the copies share nothing with it
    ref = [filt.update(l, np.zeros(3)) for l in L]
    for out in outs:
        for a, b in zip(ref, out, strict=True):
            np.testing.assert_array_equal(a.data, b.data)
    assert filt.faulty_leg == 1 and all(t.faulty_leg == 1 for t in twins)


# ----------------------------------------------------------------------------------- dropout
def three_leg_pose(l, drop, start):
    """Independent three-leg forward kinematics: scipy least squares on the three lengths."""

    def res(a):
        return np.delete(ROBOT.inverse_kinematics(a) - l, drop)

    return optimize.least_squares(res, start, xtol=1e-15, ftol=1e-15, gtol=1e-15).x


def test_dropout_gives_the_three_leg_pose():
    # nearly exact sensors (sigma 1e-7 m), no command: the pose comes from the three lengths
    f = OrientationFilter(ROBOT, FilterSettings(sigma=1e-7, dt=0.01))
    t = np.arange(120) * 0.01
    A = TRAJ.angles(t)
    L = ROBOT.inverse_kinematics(A) + 1e-7 * np.random.default_rng(2).standard_normal((120, 4))
    L[60:80, 2] = np.nan
    for k in range(120):
        e = f.update(L[k])
        if 60 <= k < 80:
            assert e.status == "dropout" and e.faulty_leg == 2 and e.fault is SensorFaultClass.DROPOUT
            assert list(e.legs_used) == [True, True, False, True] and np.isnan(e.innovations[2])
            ref = three_leg_pose(L[k], 2, A[k] + 0.02)
            assert np.linalg.norm(so3.log(so3.rotation_from_angles(e.angles) @ so3.rotation_from_angles(ref).T)) < 2e-5
    assert e.status == "ok"


def test_two_missing_channels_predict_and_flag(filt):
    filt.reset()
    l = ROBOT.inverse_kinematics(STANDSTILL)
    filt.update(l)
    e = filt.update(np.array([math.nan, l[1], -1.0, l[3]]))
    assert e.status == "predicted" and not e.valid and not e.legs_used.any()
    assert np.all(np.isfinite(e.angles))
    assert filt.update(l).status.ok


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-1e6, 1e6) | st.sampled_from([math.nan, math.inf, -math.inf]), min_size=4, max_size=4),
    st.booleans(),
)
def test_any_sample_gives_a_status_and_the_filter_recovers(filt, bad, relative):
    """A sample of arbitrary numbers (absolute, or added to the true lengths) never raises; with
    truthful commands the next sane samples bring back an ok estimate near the truth."""
    filt.reset()
    l0 = ROBOT.inverse_kinematics(STANDSTILL)
    rng = np.random.default_rng(0)
    for _ in range(5):
        filt.update(l0 + SIGMA * rng.standard_normal(4), np.zeros(3))
    x = (l0 + 1e-3 * np.array(bad)) if relative else np.array(bad)
    e = filt.update(x, np.zeros(3))
    assert isinstance(e.status, FilterStatus)
    assert np.all(np.isfinite(e.angles)) or not e.valid
    for _ in range(6):
        e = filt.update(l0 + SIGMA * rng.standard_normal(4), np.zeros(3))
    assert e.valid and _angle_error(e.angles[None], STANDSTILL[None])[0] < math.radians(0.3)


# ------------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "kwargs",
    [
        {"sigma": -1e-4},
        {"sigma": math.nan},
        {"dt": 0.0},
        {"weights": [1, 1, 0, 1]},
        {"accel_sigma": -1.0},
        {"command_sigma": 0.0},
        {"drift_sigma": math.inf},
        {"false_alarm_rate": 0.7},
        {"confirm_samples": 1},
        {"readmit_samples": 2.5},
        {"window": 5},
        {"window": 10**12},  # (was accepted; the construction then ran out of memory)
        {"max_iter": 0},
        {"xtol": -1.0},
        {"window": None, "window_stride": 7},  # a stride of no window: it would do nothing
    ],
)
def test_bad_parameters_are_rejected(kwargs):
    with pytest.raises(InputError, match=list(kwargs)[-1]):
        FilterSettings(**kwargs)
    with pytest.raises(InputError, match=list(kwargs)[-1]):
        FilterSettings().replace(**kwargs)  # a changed copy is validated again


def test_settings_are_one_frozen_value_apart_from_the_filter():
    s = FilterSettings.preset(1000, sigma=2e-4, weights=np.array([1.0, 2.0, 1.0, 1.0]))
    assert s.dt == 0.001 and s.confirm_samples == 5 and s.sigma == 2e-4
    assert s.weights == (1.0, 2.0, 1.0, 1.0) and isinstance(s.confirm_samples, int)
    with pytest.raises(AttributeError):
        s.sigma = 1.0  # type: ignore[misc]
    assert FILTER_PRESETS[1000].sigma == 1e-4  # presets are not changed by a copy
    assert s.replace(window=None).window is None and s.window == 100
    assert pickle.loads(pickle.dumps(s)) == s and hash(s) == hash(copy.copy(s))
    f = OrientationFilter(ROBOT, s)
    assert f.settings is s and f.dt == 0.001 and f.sigma == 2e-4 and f.window_stride == 50
    np.testing.assert_array_equal(f.weights, [1.0, 2.0, 1.0, 1.0])
    assert f.xtol == pytest.approx(2e-7) and f.isolator is not None and f.isolator.window == 100
    assert OrientationFilter(ROBOT).settings == FilterSettings()
    with pytest.raises(InputError, match="no setting sigmaa"):
        s.replace(sigmaa=1.0)
    with pytest.raises(InputError, match="preset"):
        FilterSettings.preset(500)
    with pytest.raises(InputError, match="settings must be a FilterSettings"):
        OrientationFilter(ROBOT, {"sigma": 1e-4})  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        OrientationFilter(ROBOT, sigma=1e-4)  # type: ignore[call-arg]  # keywords are settings now


def test_bad_shapes_raise_and_odd_values_give_statuses(filt):
    with pytest.raises(InputError, match="lengths"):
        filt.update(np.ones(3))
    with pytest.raises(InputError, match="omega"):
        filt.update(ROBOT.inverse_kinematics(STANDSTILL), np.zeros(2))
    with pytest.raises(InputError, match="robot"):
        OrientationFilter("robot")  # type: ignore[arg-type]
    filt.reset()
    l = ROBOT.inverse_kinematics(STANDSTILL)
    assert filt.update(np.full(4, np.nan)).status == "predicted"  # before the first sample: nothing
    assert filt.update(l).status == "initialised"
    e = filt.update(l, np.array([math.nan, 0.0, 0.0]))  # non-finite command: ignored
    assert e.status == "ok"
    assert FilterStatus("ok").ok and not FilterStatus("fault_detected").ok


# ------------------------------------------------------------------------------------- CLI
def test_track_json_with_the_filter_and_a_sensor_fault(tmp_path, capsys):
    path = tmp_path / "summary.json"
    argv = ["track", "--duration", "0.4", "--horizon", "5", "--noise", "1e-4", "--estimator", "filter"]
    argv += ["--sensor-fault", "bias", "--sensor-fault-leg", "2", "--sensor-fault-size", "0.005"]
    argv += ["--sensor-fault-time", "0.2", "--json", str(path)]
    assert main(argv) == 0
    assert "sensor fault bias on leg 2 (of 1..4)" in capsys.readouterr().out
    js = json.loads(path.read_text())
    keys = {"tracking_rms_deg", "tracking_max_deg", "step_median_ms", "step_p99_ms", "fallbacks"}
    keys |= {"estimate_rms_deg", "estimate_max_deg", "sensor_fault_leg", "sensor_fault_delay_s"}
    assert keys <= set(js)
    assert js["sensor_fault_leg"] == 1 and 0.0 <= js["sensor_fault_delay_s"] <= 0.05
    assert js["estimate_max_deg"] < 0.5


@pytest.mark.parametrize("argv", [["--sensor-fault-leg", "5"], ["--sensor-fault", "melt"], ["--estimator", "x"]])
def test_track_sensor_fault_usage_errors(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["track", *argv])
    assert exc.value.code == 2
