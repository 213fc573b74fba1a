"""Least-squares forward kinematics: exact recovery, noise statistics, batch, failure paths."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats
from scipy.optimize import least_squares

from helpers import compiled_and_python
from shoulder_opt.errors import InputError, KinematicsError
from shoulder_opt.estimation import _fast
from shoulder_opt.estimation import forward_kinematics_lsq_batch
from shoulder_opt.kinematics.robot import HydraulicShoulder
from shoulder_opt import so3

ROBOT = HydraulicShoulder()

#: every test of this module runs on the compiled Gauss-Newton kernel, then on the Python one
gn_path = compiled_and_python("gn_path", _fast, "compiled_kernels")
LIM = ROBOT.geometry.workspace_limit
angle = st.floats(-LIM, LIM)
pose = st.tuples(angle, angle, angle).map(np.array)
unit = st.tuples(*(st.floats(-1, 1),) * 3).map(np.array).filter(lambda v: np.linalg.norm(v) > 1e-3)


@settings(max_examples=60, deadline=None)
@given(pose)
def test_exact_data_default_start(a):
    res = ROBOT.forward_kinematics_lsq(ROBOT.inverse_kinematics(a))
    assert res.converged
    assert np.max(np.abs(res.angles - a)) < 1e-10
    assert res.residual < 1e-12


@settings(max_examples=60, deadline=None)
@given(pose, unit, st.floats(0.0, np.deg2rad(20.0)))
def test_exact_data_from_any_start_within_20_deg(a, axis, angle_off):
    # start rotated by angle_off about a random axis (geodesic distance <= 20 deg)
    R0 = so3.exp(axis / np.linalg.norm(axis) * angle_off) @ so3.rotation_from_angles(a)
    res = ROBOT.forward_kinematics_lsq(ROBOT.inverse_kinematics(a), guess=so3.angles_from_rotation(R0))
    assert res.converged
    assert np.max(np.abs(res.angles - a)) < 1e-10


def _noisy(n, sigma, seed):
    rng = np.random.default_rng(seed)
    A = rng.uniform(-LIM, LIM, (n, 3))
    L = ROBOT.inverse_kinematics(A)
    return A, L + sigma * rng.standard_normal(L.shape)


def test_noisy_error_not_larger_than_closed_form_and_covariance_matches():
    sigma, n = 1e-4, 1500
    A, Ln = _noisy(n, sigma, 11)
    lsq = ROBOT.forward_kinematics_lsq(Ln, sigma=sigma)
    assert lsq.converged.all()
    cf = ROBOT.forward_kinematics_batch(Ln, tol=1.0, on_failure="mask")
    ok = cf.valid & cf.in_workspace
    assert ok.mean() > 0.9
    err_lsq = np.abs(lsq.angles - A)[ok].mean()
    err_cf = np.abs(cf.angles - A)[ok].mean()
    assert err_lsq <= err_cf
    # Mahalanobis distances of the rotation error d (R_true = expm([d]x) R_hat) ~ chi2(3)
    Rt = so3.rotation_from_angles(A)
    Rh = so3.rotation_from_angles(lsq.angles)
    d = so3.log(Rt @ np.swapaxes(Rh, 1, 2))
    m2 = np.einsum("ni,nij,nj->n", d, np.linalg.inv(lsq.covariance), d)
    # mean of n chi2(3) has sd sqrt(6/n): a 4-sigma band; and a KS test at 1e-3
    assert abs(m2.mean() - 3.0) < 4.0 * np.sqrt(6.0 / n)
    assert stats.kstest(m2, stats.chi2(3).cdf).pvalue > 1e-3
    # normalised parity ~ N(0, 1) (the one redundant direction)
    z = lsq.parity / sigma
    assert abs(z.var() - 1.0) < 4.0 * np.sqrt(2.0 / n)


def test_matches_scipy_least_squares_on_ik_residual():
    A, Ln = _noisy(30, 1e-4, 3)
    for a, l in zip(A, Ln):
        ref = least_squares(lambda x: ROBOT.inverse_kinematics(x) - l, a, jac="3-point", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        res = ROBOT.forward_kinematics_lsq(l)
        # same minimiser (scipy's finite-difference Jacobian limits it to ~1e-9 rad) ...
        assert np.max(np.abs(res.angles - ref.x)) < 1e-8
        r = ROBOT.inverse_kinematics(res.angles) - l
        assert np.allclose(res.residuals, r, atol=1e-15)
        # ... no worse a cost, and stationary: J^T r = 0 with the library's own Jacobian
        assert res.cost <= 2.0 * ref.cost * (1 + 1e-10)
        assert np.linalg.norm(ROBOT.jacobian(res.angles).T @ r) < 1e-15


def test_weights_match_scipy_and_covariance_scales():
    A, Ln = _noisy(10, 1e-4, 4)
    w = np.array([1.0, 4.0, 0.25, 2.0])
    for a, l in zip(A, Ln):
        ref = least_squares(lambda x: np.sqrt(w) * (ROBOT.inverse_kinematics(x) - l), a, jac="3-point", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        res = ROBOT.forward_kinematics_lsq(l, weights=w, sigma=2e-4)
        assert np.max(np.abs(res.angles - ref.x)) < 1e-8
        r = ROBOT.inverse_kinematics(res.angles) - l
        assert np.linalg.norm(ROBOT.jacobian(res.angles).T @ (w * r)) < 1e-15
        J = ROBOT.jacobian(res.angles)
        assert np.allclose(res.covariance, np.linalg.inv(J.T @ (w[:, None] * J)) * 4e-8, rtol=1e-9)
        E = np.linalg.inv(so3.euler_rate_matrix(res.angles))
        assert np.allclose(res.angle_covariance, E @ res.covariance @ E.T, rtol=1e-9)


def test_batch_matches_single():
    A, Ln = _noisy(200, 1e-4, 5)
    b = forward_kinematics_lsq_batch(ROBOT, Ln, sigma=1e-4)
    for i in range(0, 200, 7):
        s = ROBOT.forward_kinematics_lsq(Ln[i], sigma=1e-4)
        assert np.max(np.abs(s.angles - b.angles[i])) < 1e-12
        assert abs(s.parity - b.parity[i]) < 1e-15
        assert np.allclose(s.covariance, b.covariance[i], rtol=1e-9)
    g = ROBOT.forward_kinematics_lsq(Ln[:3], guess=np.zeros(3))
    assert np.allclose(g.angles, b.angles[:3], atol=1e-10)


def test_far_lengths_return_best_fit_flagged():
    # all legs 0.39 m and one very short: no pose fits; best fit with a large residual
    l = np.array([0.39, 0.39, 0.39, 0.16])
    with pytest.raises(KinematicsError):
        ROBOT.forward_kinematics(l)
    res = ROBOT.forward_kinematics_lsq(l, max_iter=200)
    assert res.residual > 1e-3
    assert np.isfinite(res.angles).all()
    # no better fit nearby: the gradient J^T r vanishes at the returned point
    J = ROBOT.jacobian(res.angles)
    assert np.linalg.norm(J.T @ res.residuals) < 1e-10 or not res.converged
    short = ROBOT.forward_kinematics_lsq(l, max_iter=1)
    assert not short.converged


@pytest.mark.parametrize("bad", [[np.nan, 0.3, 0.3, 0.3], [np.inf, 0.3, 0.3, 0.3], [0.3, 0.3, 0.3], [0.3, -0.1, 0.3, 0.3], "x"])
def test_bad_lengths_raise(bad):
    with pytest.raises(KinematicsError):
        ROBOT.forward_kinematics_lsq(bad)


@pytest.mark.parametrize(
    "kw",
    [
        {"guess": [0.0, 0.0]},
        {"guess": [np.nan, 0.0, 0.0]},
        {"weights": [1.0, 1.0, 1.0]},
        {"weights": [1.0, -1.0, 1.0, 1.0]},
        {"weights": [1.0, 0.0, 0.0, 1.0]},
        {"weights": [1.0, np.inf, 1.0, 1.0]},
        {"sigma": 0.0},
        {"sigma": np.nan},
        {"sigma": "a"},
        {"xtol": -1.0},
        {"max_iter": 0},
        {"max_iter": 2.5},
    ],
)
def test_bad_options_raise(kw):
    l = ROBOT.inverse_kinematics(np.zeros(3))
    with pytest.raises(InputError):
        ROBOT.forward_kinematics_lsq(l, **kw)
    with pytest.raises(InputError):
        forward_kinematics_lsq_batch(ROBOT, l[None], **kw)


def test_batch_guess_shape_mismatch():
    L = ROBOT.inverse_kinematics(np.zeros((3, 3)))
    with pytest.raises(InputError):
        forward_kinematics_lsq_batch(ROBOT, L, guess=np.zeros((2, 3)))


def test_three_leg_weights_solve_square_system():
    a = np.array([0.1, -0.2, 0.15])
    l = ROBOT.inverse_kinematics(a)
    l_bad = l + np.array([0.0, 0.0, 5e-3, 0.0])
    res = ROBOT.forward_kinematics_lsq(l_bad, weights=[1.0, 1.0, 0.0, 1.0])
    assert np.max(np.abs(res.angles - a)) < 1e-10
    assert res.parity == 0.0
