"""OrientationFilter when its command is not the motion: the process-noise test (the weighted mean
of the pose innovation, less what one faulty leg could explain) against an independent least-squares
computation, its behaviour under a command that lags the motion by one sample, on healthy sensors,
after a transient mismatch, and against the closed loop whose plant holds leg rates (the
``outside_workspace`` scenario, where the filter used to isolate a healthy leg)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sampled_motion import sampled_motion

from shoulder_opt import so3
from shoulder_opt.errors import InputError
from shoulder_opt.estimation import FILTER_PRESETS, FilterSettings, OrientationFilter
from shoulder_opt.estimation import filter_model as fm
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.kinematics.least_squares import parity_of
from shoulder_opt.simulation import make_scenario
from shoulder_opt.trajectories import FigureEightTrajectory

ROBOT = HydraulicShoulder()
SIGMA = 1e-4
TRAJ = FigureEightTrajectory(math.radians(20), 4.0)
LIMIT = 16.27  # chi2_3 quantile 0.999


def _run(f, duration, lag=0, seed=0, lag_until=math.inf, command=True):
    """The filter along TRAJ with the exact rotation increment as command, delayed by ``lag``
    samples until ``lag_until`` [s]; per sample the estimate and its NEES against the truth."""
    f.reset()
    t = np.arange(round(duration / f.dt)) * f.dt
    A = TRAJ.angles(t)
    R, W, L = sampled_motion(ROBOT, A, f.dt, SIGMA, seed)
    late = np.vstack([W[:1].repeat(lag, 0), W[: len(W) - lag]]) if lag else W
    W = np.where((t < lag_until)[:, None], late, W)
    out = []
    for k in range(len(t)):
        e = f.update(L[k], W[k - 1] if k and command else None)
        d = so3.log(R[k] @ so3.rotation_from_angles(np.asarray(e.angles)).T)
        out.append((e, float(d @ np.linalg.solve(np.asarray(e.covariance), d))))
    return t, out


def _oracle(J, y, P, var, bias_var):
    """Pose innovation, its covariance, the parity's variance and the largest fault ratio rho from
    numpy: the weighted least squares of ``J d = y`` (``d = G y``), ``Cov(d) = C + P + G B G^T``
    (``B`` the compensated biases' variances), the parity from the left null vector of ``V^-1/2 J``
    (``z = a^T y``, variance ``1 + sum a_i^2 B_i``)."""
    Vh = np.diag(1.0 / np.sqrt(var))
    d, *_ = np.linalg.lstsq(Vh @ J, Vh @ y, rcond=None)
    C = np.linalg.inv(J.T @ np.diag(1.0 / var) @ J)
    G = np.linalg.pinv(Vh @ J) @ Vh
    cov = C + P + G @ np.diag(bias_var) @ G.T
    n = np.linalg.svd((Vh @ J).T)[2][-1]  # unit left null vector of V^-1/2 J
    a = n @ Vh  # the normalised parity of a unit offset on each leg
    var_z = 1.0 + np.sum(a**2 * bias_var)
    rho = max(G[:, k] @ np.linalg.solve(cov, G[:, k]) * var_z / a[k] ** 2 for k in range(4))
    return d, cov, var_z, rho


def _innovation_covariance(J, P, var, bias_var):
    """``S = J P J^T + diag(bias variances) + V`` (no rotation-bias correlation)."""
    return J @ P @ J.T + np.diag(bias_var) + np.diag(var)


@settings(max_examples=40, deadline=None)
@given(
    angles=st.tuples(*[st.floats(-0.45, 0.45)] * 3),
    y=st.tuples(*[st.floats(-1e-3, 1e-3)] * 4),
    p=st.floats(1e-9, 1e-4),
    w=st.tuples(*[st.floats(0.25, 4.0)] * 4),
    bias=st.tuples(*[st.sampled_from([0.0, 1e-8, 1e-7])] * 4),
)
def test_pose_innovation_against_least_squares(angles, y, p, w, bias):
    f = OrientationFilter(ROBOT, FilterSettings(sigma=SIGMA, weights=np.array(w)))
    par = f._par
    J = np.asarray(ROBOT.jacobian(np.array(angles)))
    y = np.array(y)
    P = p * (np.eye(3) + 0.3 * np.ones((3, 3)))
    var, bias_var = par[fm.P_VAR : fm.P_VAR + 4], np.array(bias)
    out = np.full(fm.OUT_LEN, np.nan)
    nw = np.empty(4)
    parity_of(J, -y, par[fm.P_SW : fm.P_SW + 4], nw)
    out[fm.O_A : fm.O_A + 4] = nw * par[fm.P_SW : fm.P_SW + 4] / SIGMA
    fm._pose_innovation(J, y, _innovation_covariance(J, P, var, bias_var), par, out, np.zeros((5, fm.NX)))
    d, cov, var_z, rho = _oracle(J, y, P, var, bias_var)
    np.testing.assert_allclose(out[fm.O_DHAT : fm.O_DHAT + 3], d, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(out[fm.O_DCOV : fm.O_DCOV + 9].reshape(3, 3), cov, rtol=1e-7, atol=1e-16)
    assert out[fm.O_ZVAR] == pytest.approx(var_z, rel=1e-7)
    assert out[fm.O_RHO] == pytest.approx(rho, rel=1e-6)


@settings(max_examples=40, deadline=None)
@given(
    angles=st.tuples(*[st.floats(-0.45, 0.45)] * 3),
    leg=st.integers(0, 3),
    x=st.floats(-5e-3, 5e-3).filter(lambda v: abs(v) > 1e-6),
    drag=st.floats(0.0, 1.0),
)
def test_no_single_leg_fault_passes_the_test(angles, leg, x, drag):
    """The test's premise in one sample, on the kernel's own outputs: a fault ``x`` on one leg, the
    pose dragged along its direction by a fraction in [0, 1] of it, gives ``T_d <= rho T_z`` for
    every size (so ``D <= 0``). Over the weighted means, while the pose moves, it holds only
    approximately (the docstring of ``process_test``)."""
    f = OrientationFilter(ROBOT, FilterSettings(sigma=SIGMA))
    par = f._par
    J = np.asarray(ROBOT.jacobian(np.array(angles)))
    var = par[fm.P_VAR : fm.P_VAR + 4]
    Vh = np.diag(1.0 / np.sqrt(var))
    e = np.zeros(4)
    e[leg] = x
    g = np.linalg.lstsq(Vh @ J, Vh @ e, rcond=None)[0]
    y = e - drag * (J @ g)  # the prediction dragged by drag * (the pose the fault asks for)
    S = _innovation_covariance(J, 1e-8 * np.eye(3), var, np.zeros(4))
    out = np.full(fm.OUT_LEN, np.nan)
    nw = np.empty(4)
    z = parity_of(J, -y, par[fm.P_SW : fm.P_SW + 4], nw) / SIGMA
    out[fm.O_A : fm.O_A + 4] = nw * par[fm.P_SW : fm.P_SW + 4] / SIGMA
    fm._pose_innovation(J, y, S, par, out, np.zeros((5, fm.NX)))
    d = out[fm.O_DHAT : fm.O_DHAT + 3]
    T_d = d @ np.linalg.solve(out[fm.O_DCOV : fm.O_DCOV + 9].reshape(3, 3), d)
    assert T_d <= out[fm.O_RHO] * z * z * (1 + 1e-9) + 1e-12


@pytest.mark.parametrize("rate", [100, 1000])
def test_a_lagging_command_names_no_leg(rate):
    """The command one sample late (a controller that sends the previous sample's rate). Before
    the test the filter named every leg in turn at 100 Hz (worst ``ok`` NEES 3316, 1.4 deg off; at
    1 kHz 17821 of 20000 ``ok`` samples were outside the covariance); now no leg is named and the
    samples outside it are counted in the tens (measured: 8 at 100 Hz, 261 of 20000 at 1 kHz, all
    in the first 2 s while the scale rises)."""
    f = OrientationFilter(ROBOT, FILTER_PRESETS[rate].replace(sigma=SIGMA))
    t, out = _run(f, 20.0, lag=1)
    assert all(e.faulty_leg is None for e, _ in out)
    assert sum(not e.status.ok for e, _ in out) <= 2
    nees = np.array([v for e, v in out])
    late = t >= 2.0
    assert np.sum(nees[late] > LIMIT) <= 0.01 * late.sum()
    assert max(e.process_noise_scale for e, _ in out) > 1.0
    off = OrientationFilter(ROBOT, FILTER_PRESETS[rate].replace(sigma=SIGMA, process_threshold=None))
    _, old = _run(off, 20.0, lag=1)
    old_nees = np.array([v for e, v in old])
    assert np.sum(old_nees[late] > LIMIT) > 20 * max(1, np.sum(nees[late] > LIMIT))  # the test is what fixed it


def test_the_scale_returns_after_a_transient_lag():
    """A lag for the first 4 s, then the exact command: the scale is back at 1 within
    ``log2(scale)`` hold periods of it (plus the window), and stays there (a 1 s hold, so that the
    run covers the return from any scale up to 256)."""
    f = OrientationFilter(ROBOT, FILTER_PRESETS[100].replace(sigma=SIGMA, process_hold=1.0))
    t, out = _run(f, 20.0, lag=1, lag_until=4.0)
    scale = np.array([e.process_noise_scale for e, _ in out])
    top = scale[t < 4.0].max()
    assert 1.0 < top <= 256.0
    back = 4.0 + (math.log2(top) + 1) * f.process_hold + 1.0
    assert back < t[-1] - 1.0 and np.all(scale[t >= back] == 1.0)
    assert [h for h in f.history if h[1] == "process_noise_raised" and h[0] * f.dt > 4.5] == []


@pytest.mark.parametrize(("rate", "command"), [(100, True), (100, False), (1000, True)])
def test_no_raise_on_healthy_sensors(rate, command):
    """A consistent filter (exact command, or the motion model without one) never raises its
    process noise (the longer runs of the docs: none in 8 x 600 s at 100 Hz)."""
    f = OrientationFilter(ROBOT, FILTER_PRESETS[rate].replace(sigma=SIGMA))
    _run(f, 60.0 if rate == 100 else 20.0, command=command, seed=5)
    assert [h for h in f.history if h[1].startswith("process")] == []


def test_closed_loop_outside_the_workspace_names_no_healthy_leg():
    """The scenario whose MPC holds the platform on the workspace boundary at up to 2.4 rad/s: the
    kinematic plant holds the leg rates over the sample, so the realised rotation differs from the
    commanded angular velocity by up to 40 mrad/s. Before the test the filter dragged its pose
    0.76 deg off at NEES 1919 and isolated healthy leg 0 (785 samples ``fault_detected``)."""
    sim = make_scenario("outside_workspace", noise=1e-4, estimator="filter")
    res = sim.run(12.0)
    f = sim.estimator
    assert [h for h in f.history if h[2] >= 0] == []  # no leg named, ever
    err = np.degrees(
        so3.angle_between(so3.rotation_from_angles(res.angles), so3.rotation_from_angles(res.estimated_angles))
    )
    assert err[20:].max() < 0.4  # measured 0.30 deg (0.76 before)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, "30"])
def test_bad_process_settings_are_rejected(bad):
    with pytest.raises(InputError, match="process_threshold"):
        OrientationFilter(ROBOT, FilterSettings(process_threshold=bad))
    with pytest.raises(InputError, match="process_window"):
        OrientationFilter(ROBOT, FilterSettings(process_window=bad))
    with pytest.raises(InputError, match="process_hold"):
        OrientationFilter(ROBOT, FilterSettings(process_hold=bad))
