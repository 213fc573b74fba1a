"""Least-squares forward kinematics: exact recovery, noise statistics, batch, failure paths."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_estimation import cost_hessian, length_jacobian, lsq_fit
from scipy import stats
from scipy.optimize import least_squares

from shoulder_opt import so3
from shoulder_opt.errors import InputError, KinematicsError
from shoulder_opt.kinematics import least_squares as lsq_kernels
from shoulder_opt.kinematics.robot import HydraulicShoulder

ROBOT = HydraulicShoulder()
LIM = ROBOT.geometry.workspace_limit
angle = st.floats(-LIM, LIM)
pose = st.tuples(angle, angle, angle).map(np.array)
unit = st.tuples(*(st.floats(-1, 1),) * 3).map(np.array).filter(lambda v: np.linalg.norm(v) > 1e-3)


@settings(max_examples=40, deadline=None)
@given(pose)
def test_exact_data_default_start(a):
    res = ROBOT.forward_kinematics_lsq(ROBOT.inverse_kinematics(a))
    assert res.converged
    assert np.max(np.abs(res.angles - a)) < 1e-10
    assert res.residual < 1e-12


@settings(max_examples=40, deadline=None)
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
    A, Ln = _noisy(15, 1e-4, 3)
    for a, l in zip(A, Ln, strict=True):
        ref = least_squares(
            lambda x, l=l: ROBOT.inverse_kinematics(x) - l, a, jac="3-point", xtol=1e-15, ftol=1e-15, gtol=1e-15
        )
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
    for a, l in zip(A, Ln, strict=True):
        ref = least_squares(
            lambda x, l=l: np.sqrt(w) * (ROBOT.inverse_kinematics(x) - l),
            a,
            jac="3-point",
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
        )
        res = ROBOT.forward_kinematics_lsq(l, weights=w, sigma=2e-4)
        assert np.max(np.abs(res.angles - ref.x)) < 1e-8
        r = ROBOT.inverse_kinematics(res.angles) - l
        assert np.linalg.norm(ROBOT.jacobian(res.angles).T @ (w * r)) < 1e-15
        J = ROBOT.jacobian(res.angles)
        assert np.allclose(res.covariance, np.linalg.inv(J.T @ (w[:, None] * J)) * 4e-8, rtol=1e-9)
        E = np.linalg.inv(so3.euler_rate_matrix(res.angles))
        assert np.allclose(res.angle_covariance, E @ res.covariance @ E.T, rtol=1e-9)


def test_batch_rows_are_the_single_results():
    A, Ln = _noisy(200, 1e-3, 5)
    b = ROBOT.forward_kinematics_lsq(Ln, sigma=1e-4)
    for i in range(0, 200, 7):
        s = ROBOT.forward_kinematics_lsq(Ln[i], sigma=1e-4)
        for f in dataclasses.fields(s):
            np.testing.assert_array_equal(getattr(s, f.name), getattr(b, f.name)[i])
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


@pytest.mark.parametrize(
    "bad", [[np.nan, 0.3, 0.3, 0.3], [np.inf, 0.3, 0.3, 0.3], [0.3, 0.3, 0.3], [0.3, -0.1, 0.3, 0.3], "x"]
)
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
        ROBOT.forward_kinematics_lsq(l[None], **kw)


def test_batch_guess_shape_mismatch():
    L = ROBOT.inverse_kinematics(np.zeros((3, 3)))
    with pytest.raises(InputError):
        ROBOT.forward_kinematics_lsq(L, guess=np.zeros((2, 3)))


def test_three_leg_weights_solve_square_system():
    a = np.array([0.1, -0.2, 0.15])
    l = ROBOT.inverse_kinematics(a)
    l_bad = l + np.array([0.0, 0.0, 5e-3, 0.0])
    res = ROBOT.forward_kinematics_lsq(l_bad, weights=[1.0, 1.0, 0.0, 1.0])
    assert np.max(np.abs(res.angles - a)) < 1e-10
    assert res.parity == 0.0


@pytest.mark.parametrize("noise", [0.0, 1e-4, 2e-3])
def test_minimiser_cost_and_covariance_against_scipy_and_finite_differences(noise):
    """Optimum = scipy's least squares on the vector loop; cost and residuals = direct evaluation;
    covariance = sigma^2 (J^T W J)^-1 with J by finite differences, and at exact data the
    Gauss-Newton matrix is half the finite-difference Hessian of the cost."""
    rng = np.random.default_rng(int(noise * 1e5) + 1)
    w = np.array([1.0, 2.0, 0.5, 1.5])
    for a in rng.uniform(-LIM, LIM, (4, 3)):
        l = ROBOT.inverse_kinematics(a) + noise * rng.standard_normal(4)
        res = ROBOT.forward_kinematics_lsq(l, weights=w, sigma=2e-4)
        R_ref = lsq_fit(l, so3.rotation_from_angles(a), w)
        assert np.linalg.norm(so3.log(res.rotation @ R_ref.T)) < 1e-8
        np.testing.assert_allclose(res.rotation, so3.rotation_from_angles(res.angles), atol=1e-14)
        r = ROBOT.inverse_kinematics(res.angles) - l
        np.testing.assert_allclose(res.residuals, r, atol=1e-15)
        assert res.residual == pytest.approx(np.abs(r).max(), abs=1e-15)
        assert res.cost == pytest.approx(float(w @ r**2), rel=1e-9, abs=1e-30)
        Jfd = length_jacobian(res.rotation)
        np.testing.assert_allclose(res.covariance, np.linalg.inv(Jfd.T @ (w[:, None] * Jfd)) * 4e-8, rtol=1e-6)
        if noise == 0.0:
            H = cost_hessian(res.rotation, l, w)
            np.testing.assert_allclose(res.covariance, np.linalg.inv(H / 2) * 4e-8, rtol=1e-4)
        # parity: the residual along the whitened null vector of (W^1/2 J)^T (J^T n = 0 by lstsq)
        n = np.linalg.svd(Jfd.T)[2][-1] / np.sqrt(w)
        n *= np.sign(n.sum()) / np.linalg.norm(n)
        assert res.parity == pytest.approx(-float(n @ (np.sqrt(w) * r)), abs=1e-10)


def _full(v):
    """The symmetric 3x3 matrix of its packed upper triangle (6,)."""
    return v[[0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3)


@settings(max_examples=30, deadline=None)
@given(pose, st.floats(0.0, 5e-3), st.integers(0, 2**31))
def test_newton_kernel_derivatives_against_finite_differences(a, noise, seed):
    """evaluate_into: r, J, A = J^T W J, g = J^T W r and A + S = half the exact Hessian."""
    rng = np.random.default_rng(seed)
    R = so3.rotation_from_angles(a)
    lm = ROBOT.inverse_kinematics(a) + noise * rng.standard_normal(4)
    w = rng.uniform(0.5, 2.0, 4)
    r, J, A, g, S = np.empty(4), np.empty((4, 3)), np.empty(6), np.empty(3), np.empty(6)
    cost = lsq_kernels.evaluate_into(
        R, lm, w, ROBOT.moving_points, ROBOT.base_points, r, J, A, g, S, np.empty(4), np.empty((4, 3)), np.empty((4, 3))
    )
    Jfd = length_jacobian(R)
    np.testing.assert_allclose(J, Jfd, atol=1e-9)
    np.testing.assert_allclose(r, ROBOT.inverse_kinematics(a) - lm, atol=1e-15)
    assert cost == pytest.approx(float(w @ r**2), rel=1e-12, abs=1e-30)
    np.testing.assert_allclose(_full(A), J.T @ (w[:, None] * J), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(g, J.T @ (w * r), atol=1e-16)
    H = cost_hessian(R, lm, w)
    np.testing.assert_allclose(_full(A) + _full(S), H / 2, atol=1e-5 * np.abs(H).max())


def test_results_are_frozen_read_only_and_accept_any_float_container():
    l = ROBOT.inverse_kinematics(np.array([0.1, 0.0, -0.1])) + 1e-4
    ref = ROBOT.forward_kinematics_lsq(l, sigma=1e-4)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ref.angles = np.zeros(3)
    for arr in (ref.angles, ref.rotation, ref.residuals, ref.covariance, ref.angle_covariance):
        with pytest.raises(ValueError):
            arr[0] = 1.0
    for x in (tuple(l.tolist()), l.tolist(), l.astype(object)):
        np.testing.assert_array_equal(ROBOT.forward_kinematics_lsq(x, sigma=1e-4).angles, ref.angles)
    assert ROBOT.forward_kinematics_lsq(l).covariance is None
    assert ROBOT.forward_kinematics_lsq(l).angle_covariance is None
    with pytest.raises(KinematicsError):
        ROBOT.forward_kinematics_lsq([1, 2, "x", 3])
