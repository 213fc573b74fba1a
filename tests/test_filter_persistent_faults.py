"""OrientationFilter under faults that grow below its per-sample test: the parity CUSUM against a
direct recursion over the filter's own parity output, the status it gives to a persistent offset,
and the consistency (NEES against the trajectory's truth) of its ``ok`` samples once a slow drift
is isolated. Also: every entry of the kernel's parameter vector is set (the window test's switch
was once left uninitialised, which silently turned the sliding-window isolation off)."""

import math

import numpy as np
import pytest
from sampled_motion import sampled_motion

from shoulder_opt import so3
from shoulder_opt.errors import InputError
from shoulder_opt.estimation import FILTER_PRESETS, FilterSettings, OrientationFilter
from shoulder_opt.estimation import filter_model as fm
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.simulation import SensorFault
from shoulder_opt.trajectories import FigureEightTrajectory

ROBOT = HydraulicShoulder()
SIGMA = 1e-4
TRAJ = FigureEightTrajectory(math.radians(20), 4.0)
#: NEES bound of a consistent 3-dof estimate: chi2_3 exceeds 30 with probability 1.4e-6
NEES_BOUND = 30.0


def _run(f, fault, duration, seed=0, traj=TRAJ, command=True, drop=None):
    """The filter along ``traj`` with the exact rotation increment as command (or none); per sample
    the status, the fault leg, the parity and the NEES of the estimate against the truth. ``drop``:
    a boolean mask of the samples whose leg-2 reading is missing."""
    f.reset()
    t = np.arange(round(duration / f.dt)) * f.dt
    A = traj.angles(t)
    R, W, L = sampled_motion(ROBOT, A, f.dt, SIGMA, seed)
    if fault is not None:
        L = fault.corrupt(t, L)
    if drop is not None:
        L[drop(t), 2] = np.nan
    rows = []
    for k in range(len(t)):
        e = f.update(L[k], W[k - 1] if k and command else None)
        d = so3.log(R[k] @ so3.rotation_from_angles(np.asarray(e.angles)).T)
        rows.append((e.status, e.faulty_leg, e.parity, float(d @ np.linalg.solve(np.asarray(e.covariance), d))))
    return t, rows


@pytest.fixture(scope="module")
def filt():
    return OrientationFilter(ROBOT, FILTER_PRESETS[100].replace(sigma=SIGMA))


@pytest.mark.parametrize("window", [100, None])
def test_every_kernel_parameter_is_set(window):
    f = OrientationFilter(ROBOT, FilterSettings(sigma=SIGMA, window=window))
    assert not np.any(np.isnan(f._par)), np.flatnonzero(np.isnan(f._par))
    assert f._par[fm.P_WINDOW] == (0.0 if window is None else 1.0)
    off = OrientationFilter(ROBOT, FilterSettings(sigma=SIGMA, cusum_threshold=None))
    assert off._par[fm.P_CUSUM] == math.inf


def test_cusum_is_the_two_sided_recursion_on_the_parity(filt):
    """A 0.3 mm bias (a third of what one sample detects): the first flagged sample is the first at
    which the two-sided CUSUM (reference 0.5) of the filter's own parity output reaches 14."""
    t, rows = _run(filt, SensorFault("bias", 0, 3e-4, 1.0), 3.0)
    gp = gn = 0.0
    first = None
    for k, (_, _, z, _) in enumerate(rows):
        if k == 0:
            continue
        z = min(4.0, max(-4.0, z))  # the documented clip of the parity
        gp, gn = max(0.0, gp + z - 0.5), max(0.0, gn - z - 0.5)
        if max(gp, gn) >= 14.0:
            first = k
            break
    flagged = [k for k, r in enumerate(rows) if not r[0].ok]
    assert first is not None and t[first] > 1.0
    assert flagged and flagged[0] == first
    assert str(rows[first][0]) == "fault_detected"


def test_a_persistent_offset_is_not_reported_ok(filt):
    """The same 0.3 mm bias is below the per-sample test and, along this figure-eight, not
    attributable to a leg (the sensitivity ratios hardly change): the pose absorbs it. Half a second
    after the onset no sample says ``ok`` with an error outside its covariance; without the CUSUM
    the same samples are ``ok`` at NEES above 100."""
    t, rows = _run(filt, SensorFault("bias", 0, 3e-4, 1.0), 4.0)
    late = [r for k, r in enumerate(rows) if t[k] >= 1.5]
    assert all(r[3] <= NEES_BOUND for r in late if r[0].ok)
    assert sum(not r[0].ok for r in late) > 0.9 * len(late)
    off = OrientationFilter(ROBOT, FILTER_PRESETS[100].replace(sigma=SIGMA, cusum_threshold=None))
    t, rows = _run(off, SensorFault("bias", 0, 3e-4, 1.0), 4.0)
    late = [r for k, r in enumerate(rows) if t[k] >= 1.5]
    assert all(r[0].ok for r in late) and max(r[3] for r in late) > 100.0


@pytest.mark.parametrize("leg", range(4))
def test_an_isolated_slow_drift_gives_consistent_ok_samples(filt, leg):
    """0.7 mm/s from 1 s: once the leg is named (plus 0.1 s for the released covariance to settle)
    every ``ok`` sample is consistent with its covariance, and the leg is right. Before the CUSUM
    (the drift was classified a bias against the dragged pose) these samples reached NEES 50-290."""
    t, rows = _run(filt, SensorFault("drift", leg, 7e-4, 1.0), 3.0, seed=leg)
    named = [k for k, r in enumerate(rows) if r[1] is not None and t[k] >= 1.0]
    assert named and {rows[k][1] for k in named} == {leg}
    after = [r for k, r in enumerate(rows) if t[k] >= t[named[0]] + 0.1]
    assert after and all(r[3] <= NEES_BOUND for r in after if r[0].ok)
    assert str(after[-1][0]) == "drift_compensated"


def test_no_flag_on_healthy_sensors_at_1khz():
    f = OrientationFilter(ROBOT, FILTER_PRESETS[1000].replace(sigma=SIGMA))
    _, rows = _run(f, None, 12.0, seed=5)
    assert all(r[0].ok for r in rows)
    assert all(r[1] is None for r in rows)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, "14"])
def test_bad_cusum_threshold_is_rejected(bad):
    with pytest.raises(InputError, match="cusum_threshold"):
        OrientationFilter(ROBOT, FilterSettings(sigma=SIGMA, cusum_threshold=bad))


def test_the_drifting_leg_is_named_against_the_shadow_pose(filt):
    """The review's case (drawn as its fuzz script draws it: ``default_rng(1011)``): 0.705 mm/s on
    leg index 1 from 0.90 s. Once the drift has dragged the prediction its leave-one-out test named
    leg 3 (the largest |n_j|) and compensated it, 0.49 deg off at NEES 3600; against the pose
    dead-reckoned from before the drag (the shadow) leg 1 is named. Its peak error is 0.29 deg
    (0.14 deg with a shadow that took command errors as white, which at 1 kHz with correlated
    command errors named wrong legs more often: the bound 0.35 deg is that trade's, the right leg
    is the point)."""
    rng = np.random.default_rng(1011)
    leg = int(rng.integers(0, 4))
    rng.choice([-1, 1]), rng.uniform(1e-3, 8e-3)
    rate = rng.choice([-1, 1]) * rng.uniform(5e-4, 3e-3)
    rng.uniform(2e-3, 8e-3)
    onset = float(rng.uniform(0.5, 1.5))
    rng.random()
    t = np.arange(300) * 0.01
    A = FigureEightTrajectory(math.radians(rng.uniform(5, 25)), float(rng.uniform(2, 6))).angles(t)
    assert leg == 1 and abs(rate + 7.05e-4) < 1e-6 and abs(onset - 0.90) < 0.01
    R, W, L = sampled_motion(ROBOT, A, 0.01, SIGMA, rng)
    L = SensorFault("drift", leg, rate, onset, seed=int(rng.integers(1e6))).corrupt(t, L)
    filt.reset()
    out = [filt.update(L[k], W[k - 1] if k else None) for k in range(len(t))]
    named = {e.faulty_leg for e in out if e.faulty_leg is not None}
    assert named == {1}
    Rhat = so3.rotation_from_angles([e.angles for e in out])
    err = np.degrees(so3.angle_between(R, Rhat))
    assert np.max(err[t >= onset]) < 0.35
    assert str(out[-1].status) == "drift_compensated"


@pytest.mark.parametrize("scale", [1.0, 16.0])
def test_shadow_dead_reckoning_against_scipy_rotations(scale):
    """The shadow kernel against an independent composition of the commanded rotations
    (scipy.spatial.transform) and the covariance recursion ``E P E^T + Q_k``, the white part of
    ``Q_k`` times the filter's process-noise scale."""
    from scipy.spatial.transform import Rotation

    from shoulder_opt.estimation import filter_faults as ff

    f = OrientationFilter(ROBOT, FILTER_PRESETS[100].replace(sigma=SIGMA))
    s, par = np.zeros_like(f._s), f._par
    rng = np.random.default_rng(3)
    R0 = Rotation.from_rotvec(rng.normal(0.0, 0.3, 3))
    P0 = np.diag([1e-6, 2e-6, 3e-6])
    s[fm.S_R : fm.S_R + 9] = R0.as_matrix().ravel()
    s[fm.S_P : fm.S_P + 3] = P0[0]
    s[fm.S_P + fm.NX : fm.S_P + fm.NX + 3] = P0[1]
    s[fm.S_P + 2 * fm.NX : fm.S_P + 2 * fm.NX + 3] = P0[2]
    ff.shadow_reset(s)
    s[fm.T_SCALE] = scale
    ws = np.zeros((3, fm.NX))
    Rref, Pref, h = R0, P0.copy(), par[fm.P_DT]
    for k in range(50):
        u = rng.normal(0.0, 1.0, 3)
        ff.shadow_predict(s, u, True, par, ws)
        E = Rotation.from_rotvec(u * h)
        Rref = E * Rref
        # white command error, plus a constant one whose integral's variance grows as age^2
        q = scale * par[fm.P_VAR_U] * h**2 + par[fm.P_VAR_C] * (((k + 1) * h) ** 2 - (k * h) ** 2)
        Pref = E.as_matrix() @ Pref @ E.as_matrix().T + q * np.eye(3)
    np.testing.assert_allclose(s[fm.S_RS : fm.S_RS + 9].reshape(3, 3), Rref.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(s[fm.S_PS : fm.S_PS + 9].reshape(3, 3), Pref, rtol=1e-10, atol=1e-20)
    ff.shadow_predict(s, np.zeros(3), False, par, ws)
    assert s[fm.T_SHADOW] == 0.0  # no command, no dead reckoning


@pytest.mark.parametrize("run", range(6))
def test_without_a_command_a_dragged_prediction_names_no_leg(filt, run):
    """No command, so no shadow pose: a review found 29 of 40 drifts first named on a wrong leg
    (the dragged prediction's leave-one-out test), then compensated at NEES up to 14693. During the
    alarm no leg is named now, and no ``ok`` sample is far outside its covariance (worst 34 over the
    review's 20 runs; these six are within 60)."""
    rng = np.random.default_rng(run)
    leg = int(rng.integers(0, 4))
    rate = float(rng.choice([-1, 1]) * rng.uniform(3e-4, 3e-3))
    onset = float(rng.uniform(0.5, 1.5))
    traj = FigureEightTrajectory(math.radians(rng.uniform(5, 25)), float(rng.uniform(1.5, 6)))
    t, rows = _run(filt, SensorFault("drift", leg, rate, onset), 4.0, seed=run, traj=traj, command=False)
    assert {r[1] for k, r in enumerate(rows) if t[k] >= onset} <= {leg, None}
    assert max(r[3] for k, r in enumerate(rows) if k > 20 and r[0].ok) <= 2 * NEES_BOUND


def test_a_dropout_during_an_alarm_is_not_ok(filt):
    """A 0.3 mm bias (flagged by the CUSUM from about 1.3 s) and leg 2 missing every tenth sample
    from 2 s: those samples are ``fault_detected`` too, not ``dropout`` (ok) at NEES 70-190."""
    t, rows = _run(
        filt, SensorFault("bias", 0, 3e-4, 1.0), 4.0, drop=lambda t: (t >= 2.0) & (np.arange(len(t)) % 10 == 0)
    )
    dropped = [r for k, r in enumerate(rows) if t[k] >= 2.0 and k % 10 == 0]
    assert dropped and all(str(r[0]) == "fault_detected" for r in dropped)


def test_the_alarm_ends_soon_after_the_offset_does(filt):
    """A 0.3 mm bias for 3 s (never attributed along this path): once it is gone the alarm holds at
    most until the capped CUSUM is back at zero, then the released pose is consistent again (an
    uncapped CUSUM held the alarm for about twice the fault's duration)."""
    t, rows = _run(filt, SensorFault("bias", 0, 3e-4, 1.0, duration=3.0), 7.0)
    assert not rows[int(np.searchsorted(t, 3.9))][0].ok
    after = [r for k, r in enumerate(rows) if t[k] >= 4.0 + 1.0]
    assert all(r[0].ok and r[3] <= NEES_BOUND for r in after)
