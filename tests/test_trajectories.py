"""Reference trajectories: derivatives against finite differences and rotation-matrix
differences, waypoints, workspace refusal, CSV reading."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shoulder_opt import so3
from shoulder_opt.errors import ControlError
from shoulder_opt.trajectories import (
    ConeTrajectory,
    CubicWaypointTrajectory,
    FigureEightTrajectory,
    MinimumJerkTrajectory,
    SampledTrajectory,
    book_trajectory,
)

D = math.radians


def _all():
    return [
        MinimumJerkTrajectory([0.1, -0.2, 0.05], [-0.3, 0.25, 0.4], 1.3),
        book_trajectory(),
        ConeTrajectory(D(20), 1.5, center=(0.0, 0.05, 0.1)),
        ConeTrajectory(D(20), 1.5, ramp=0.7),
        FigureEightTrajectory((D(25), D(15)), 2.0, ramp=0.5),
        SampledTrajectory(np.linspace(0, 2, 9), 0.3 * np.sin(np.linspace(0, 2, 9)[:, None] * [1, 2, 3])),
    ]


@pytest.mark.parametrize("traj", _all(), ids=lambda t: type(t).__name__)
def test_derivatives_match_finite_differences(traj):
    t = np.linspace(0.013, 1.9, 37)
    h = 1e-6
    s = traj.evaluate(t)
    fd_rate = (traj.sample(t + h) - traj.sample(t - h)) / (2 * h)
    np.testing.assert_allclose(s.angle_rates, fd_rate, atol=1e-6)
    fd_acc = (traj.evaluate(t + h).angle_rates - traj.evaluate(t - h).angle_rates) / (2 * h)
    np.testing.assert_allclose(s.angle_accelerations, fd_acc, atol=2e-5)
    # omega from rotation-matrix differences: R(t+h) R(t-h)^T = expm([omega]x 2h) (base frame)
    Rp, Rm = so3.rotation_from_angles(traj.sample(t + h)), so3.rotation_from_angles(traj.sample(t - h))
    omega_fd = so3.log(Rp @ np.swapaxes(Rm, 1, 2)) / (2 * h)
    np.testing.assert_allclose(s.omega, omega_fd, atol=1e-6)
    fd_wdot = (traj.angular_velocity(t + h) - traj.angular_velocity(t - h)) / (2 * h)
    np.testing.assert_allclose(s.omega_dot, fd_wdot, atol=2e-5)


def test_book_trajectory_waypoints_and_rest():
    b = book_trajectory()
    np.testing.assert_allclose(
        b.sample([0.0, 1.0, 2.0]), np.radians([[30, 0, 0], [0, 30, -30], [30, 0, 0]]), atol=1e-12
    )
    np.testing.assert_allclose(b.evaluate([0.0, 1.0, 2.0]).angle_rates, 0.0, atol=1e-12)
    # each segment is a cubic: the third difference of evenly spaced samples is constant
    t = np.linspace(0.1, 0.9, 9)
    d3 = np.diff(b.sample(t), 3, axis=0)
    np.testing.assert_allclose(d3, np.broadcast_to(d3[0], d3.shape), atol=1e-12)
    assert b.duration == 2.0


def test_minimum_jerk_endpoints_and_hold():
    a, e = np.array([0.1, 0.0, -0.1]), np.array([-0.2, 0.3, 0.2])
    m = MinimumJerkTrajectory(a, e, 0.8)
    np.testing.assert_allclose(m.angles(-1.0), a)
    np.testing.assert_allclose(m.angles(5.0), e)
    np.testing.assert_allclose(m.angles(0.4), (a + e) / 2, atol=1e-15)
    s = m.evaluate(np.array([0.0, 0.8, 3.0]))
    np.testing.assert_allclose(s.angle_rates, 0, atol=1e-15)
    np.testing.assert_allclose(s.angle_accelerations, 0, atol=1e-12)
    # peak speed of minimum jerk: 15/8 |e - a| / T at mid time
    np.testing.assert_allclose(m.evaluate(0.4).angle_rates, 15 / 8 * (e - a) / 0.8)


def test_periodic_shapes():
    c = ConeTrajectory(0.2, 2.0)
    q = c.sample(np.linspace(0, 2, 50))
    np.testing.assert_allclose(np.hypot(q[:, 0], q[:, 1]), 0.2, atol=1e-14)
    np.testing.assert_allclose(c.angles(0.3), c.angles(2.3), atol=1e-14)
    f = FigureEightTrajectory(0.2, 2.0)
    np.testing.assert_allclose(f.angles(0.0), 0.0, atol=1e-15)
    np.testing.assert_allclose(f.angles(1.0), 0.0, atol=1e-14)  # crosses the centre at half period
    r = ConeTrajectory(0.2, 2.0, ramp=1.0)
    np.testing.assert_allclose(r.angles(0.0), 0.0, atol=1e-15)
    np.testing.assert_allclose(r.evaluate(0.0).angle_rates, 0.0, atol=1e-15)


def test_horizon_and_sample_shapes():
    f = FigureEightTrajectory(0.2, 2.0)
    H = f.horizon(0.5, 0.01, 20)
    assert H.shape == (21, 3)
    np.testing.assert_allclose(H, f.sample(0.5 + 0.01 * np.arange(21)))
    assert f.angles(0.1).shape == (3,)
    assert f.evaluate(np.array([0.1, 0.2])).omega.shape == (2, 3)
    with pytest.raises(ControlError, match="non-negative integer"):
        f.horizon(0.0, 0.01, -1)
    with pytest.raises(ControlError, match="positive"):
        f.horizon(0.0, 0.0, 3)
    with pytest.raises(ControlError, match="finite"):
        f.sample([0.0, np.nan])
    with pytest.raises(ControlError, match="shape"):
        f.sample(np.zeros((2, 2)))


@settings(max_examples=25, deadline=None)
@given(amp=st.floats(0.0, 0.7), cx=st.floats(-0.3, 0.3), kind=st.sampled_from([ConeTrajectory, FigureEightTrajectory]))
def test_workspace_check_agrees_with_dense_sampling(amp, cx, kind):
    limit = math.pi / 6
    # the independent truth: a much denser grid over one period
    probe = kind(amp, 1.0, center=(cx, 0.0, 0.0), workspace_limit=None)
    worst = np.max(np.abs(probe.sample(np.linspace(0, 1, 20001))))
    if worst > limit + 1e-6:
        with pytest.raises(ControlError, match="leaves the workspace"):
            kind(amp, 1.0, center=(cx, 0.0, 0.0))
    elif worst < limit - 1e-6:
        kind(amp, 1.0, center=(cx, 0.0, 0.0))


def test_workspace_refusal_messages():
    with pytest.raises(ControlError, match=r"theta_y = 40\.000 deg"):
        MinimumJerkTrajectory([0, 0, 0], [0, D(40), 0], 1.0)
    # waypoints inside, but a spline overshoot between them is caught
    t = np.array([0.0, 0.5, 1.0, 1.5])
    q = np.zeros((4, 3))
    q[:, 0] = [0.0, D(29.9), D(29.9), 0.0]
    with pytest.raises(ControlError, match="leaves the workspace"):
        SampledTrajectory(t, q)
    CubicWaypointTrajectory(t, q)  # rest-to-rest cubics do not overshoot
    assert np.max(np.abs(ConeTrajectory(D(40), 1.0, workspace_limit=None).sample([0.0]))) > D(30)


def test_bad_construction_arguments():
    with pytest.raises(ControlError, match="duration"):
        MinimumJerkTrajectory([0, 0, 0], [0, 0, 0], 0.0)
    with pytest.raises(ControlError, match=r"shape \(3,\)"):
        MinimumJerkTrajectory([0, 0], [0, 0, 0], 1.0)
    with pytest.raises(ControlError, match="period"):
        ConeTrajectory(0.1, -1.0)
    with pytest.raises(ControlError, match="amplitude"):
        FigureEightTrajectory([0.1, 0.2, 0.3], 1.0)
    with pytest.raises(ControlError, match="increase strictly"):
        SampledTrajectory([0.0, 1.0, 1.0], np.zeros((3, 3)))
    with pytest.raises(ControlError, match="start at 0"):
        CubicWaypointTrajectory([0.5, 1.0], np.zeros((2, 3)))
    with pytest.raises(ControlError, match="ramp"):
        ConeTrajectory(0.1, 1.0, ramp=-1)


def test_csv_with_and_without_header(tmp_path):
    t = np.linspace(0, 1, 6)
    q = np.stack((0.2 * t, -0.1 * t**2, 0.05 * np.sin(t)), -1)
    body = "\n".join(",".join(f"{v:.17g}" for v in row) for row in np.column_stack((t, q)))
    p1, p2 = tmp_path / "a.csv", tmp_path / "b.csv"
    p1.write_text("# comment\ntime_s,theta_x_rad,theta_y_rad,theta_z_rad\n" + body + "\n")
    p2.write_text(body + "\n\n")
    for p in (p1, p2):
        tr = SampledTrajectory.from_csv(p)
        np.testing.assert_allclose(tr.sample(t), q, atol=1e-15)
        assert tr.duration == 1.0
    bad = tmp_path / "bad.csv"
    bad.write_text("0,0,0,0\n1,0,x,0\n")
    with pytest.raises(ControlError, match="line 2"):
        SampledTrajectory.from_csv(bad)
    bad.write_text("0,0,0\n1,0,0\n")
    with pytest.raises(ControlError, match="4 columns"):
        SampledTrajectory.from_csv(bad)
    with pytest.raises(ControlError, match="cannot read"):
        SampledTrajectory.from_csv(tmp_path / "missing.csv")
    bad.write_text("0,0,0,0\n1,1.0,0,0\n")  # 1 rad leaves the workspace
    with pytest.raises(ControlError, match="leaves the workspace"):
        SampledTrajectory.from_csv(bad)
