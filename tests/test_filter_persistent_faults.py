"""OrientationFilter under faults that grow below its per-sample test: the parity CUSUM against a
direct recursion over the filter's own parity output, the status it gives to a persistent offset,
and the consistency (NEES against the trajectory's truth) of its ``ok`` samples once a slow drift
is isolated. Also: every entry of the kernel's parameter vector is set (the window test's switch
was once left uninitialised, which silently turned the sliding-window isolation off)."""

import math

import numpy as np
import pytest

from shoulder_opt import so3
from shoulder_opt.errors import InputError
from shoulder_opt.estimation import FILTER_PRESETS, OrientationFilter
from shoulder_opt.estimation import filter_model as fm
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.simulation import SensorFault
from shoulder_opt.trajectories import FigureEightTrajectory

ROBOT = HydraulicShoulder()
SIGMA = 1e-4
TRAJ = FigureEightTrajectory(math.radians(20), 4.0)
#: NEES bound of a consistent 3-dof estimate: chi2_3 exceeds 30 with probability 1.4e-6
NEES_BOUND = 30.0


def _run(f, fault, duration, seed=0, traj=TRAJ):
    """The filter along ``traj`` with the exact rotation increment as command; per sample the
    status, the fault leg, the parity and the NEES of the estimate against the truth."""
    f.reset()
    t = np.arange(round(duration / f.dt)) * f.dt
    A = traj.angles(t)
    R = so3.rotation_from_angles(A)
    W = np.zeros((len(t), 3))
    W[:-1] = so3.log(R[1:] @ np.swapaxes(R[:-1], 1, 2)) / f.dt
    L = ROBOT.inverse_kinematics(A) + SIGMA * np.random.default_rng(seed).standard_normal((len(t), 4))
    if fault is not None:
        L = fault.corrupt(t, L)
    rows = []
    for k in range(len(t)):
        e = f.update(L[k], W[k - 1] if k else None)
        d = so3.log(R[k] @ so3.rotation_from_angles(np.asarray(e.angles)).T)
        rows.append((e.status, e.faulty_leg, e.parity, float(d @ np.linalg.solve(np.asarray(e.covariance), d))))
    return t, rows


@pytest.fixture(scope="module")
def filt():
    return OrientationFilter(ROBOT, sigma=SIGMA, **FILTER_PRESETS[100])


@pytest.mark.parametrize("window", [100, None])
def test_every_kernel_parameter_is_set(window):
    f = OrientationFilter(ROBOT, sigma=SIGMA, window=window)
    assert not np.any(np.isnan(f._par)), np.flatnonzero(np.isnan(f._par))
    assert f._par[fm.P_WINDOW] == (0.0 if window is None else 1.0)
    off = OrientationFilter(ROBOT, sigma=SIGMA, cusum_threshold=None)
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
    off = OrientationFilter(ROBOT, sigma=SIGMA, cusum_threshold=None, **FILTER_PRESETS[100])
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
    f = OrientationFilter(ROBOT, sigma=SIGMA, **FILTER_PRESETS[1000])
    _, rows = _run(f, None, 12.0, seed=5)
    assert all(r[0].ok for r in rows)
    assert all(r[1] is None for r in rows)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, "14"])
def test_bad_cusum_threshold_is_rejected(bad):
    with pytest.raises(InputError, match="cusum_threshold"):
        OrientationFilter(ROBOT, sigma=SIGMA, cusum_threshold=bad)
