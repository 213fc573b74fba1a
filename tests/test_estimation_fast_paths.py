"""Fast paths of the per-sample estimation: scalar kernels against the library's kinematics and
finite differences, Newton against Gauss-Newton, the unchecked input paths against the
checked ones (same results, same rejections), lazy result fields against direct evaluation."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import compiled_and_python
from shoulder_opt.errors import InputError, KinematicsError
from shoulder_opt.estimation import FaultIsolator, OrientationEstimator, forward_kinematics_lsq_batch
from shoulder_opt.estimation import _fast
from shoulder_opt.kinematics.robot import HydraulicShoulder
from shoulder_opt import so3

ROBOT = HydraulicShoulder()

#: every test of this module runs on the compiled Gauss-Newton kernel, then on the Python one
gn_path = compiled_and_python("gn_path", _fast, "compiled_kernels")
MODEL = _fast.Model(ROBOT)
LIM = ROBOT.geometry.workspace_limit
angle = st.floats(-LIM, LIM)
pose = st.tuples(angle, angle, angle).map(np.array)


def _lengths_at(R, d=np.zeros(3)):
    """Leg lengths of ``expm([d]x) R`` from the library's inverse kinematics [m]."""
    return ROBOT.inverse_kinematics_from_rotation(so3.exp(d) @ R)


@settings(max_examples=40, deadline=None)
@given(pose, st.floats(0.0, 5e-3), st.integers(0, 2**31))
def test_kernels_match_inverse_kinematics_jacobian_and_finite_differences(a, noise, seed):
    rng = np.random.default_rng(seed)
    R = np.asarray(_fast.rotation_from_angles(*a)).reshape(3, 3)
    lm = tuple((ROBOT.inverse_kinematics(a) + noise * rng.standard_normal(4)).tolist())
    w = tuple(rng.uniform(0.5, 2.0, 4).tolist())
    Rt = tuple(R.ravel().tolist())
    cost, r, Js, A, g = _fast.evaluate(MODEL, Rt, lm, w)
    cost2, r2, Js2, A2, g2, S = _fast.evaluate_newton(MODEL, Rt, lm, w)
    assert (cost, r, Js, A, g) == (cost2, r2, Js2, A2, g2)
    assert _fast.normal_equations_newton(MODEL, Rt, lm, w) == (cost, None, None, A, g, S)
    W = np.diag(w)
    r_ref = ROBOT.inverse_kinematics(a) - np.array(lm)
    J_ref = ROBOT.jacobian(a)  # velocity Jacobian: dl = J omega dt, base frame
    np.testing.assert_allclose(r, r_ref, atol=1e-15)
    np.testing.assert_allclose(Js, J_ref, atol=1e-14)
    assert cost == pytest.approx(float(r_ref @ W @ r_ref), rel=1e-12, abs=1e-30)
    Af = J_ref.T @ W @ J_ref
    np.testing.assert_allclose(np.array(A), Af[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(g, J_ref.T @ W @ r_ref, atol=1e-16)
    # second-order term: central differences of the gradient J(d)^T W r(d) along expm([d]x) R
    h = 1e-6
    Hfd = np.empty((3, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        gp = _fast.evaluate(MODEL, tuple((so3.exp(e) @ R).ravel().tolist()), lm, w)[4]
        gm = _fast.evaluate(MODEL, tuple((so3.exp(-e) @ R).ravel().tolist()), lm, w)[4]
        Hfd[:, k] = (np.array(gp) - np.array(gm)) / (2 * h)
    Hfd = 0.5 * (Hfd + Hfd.T)  # the symmetric part (the exponential's connection term is antisymmetric)
    H = np.array(A) + np.array(S)
    H = H[[0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3)
    np.testing.assert_allclose(H, Hfd, atol=1e-7 * np.abs(Hfd).max())


@settings(max_examples=40, deadline=None)
@given(pose, st.sampled_from([1e-5, 1e-4, 1e-3, 3e-3]), st.integers(0, 2**31))
def test_newton_and_gauss_newton_reach_the_same_minimiser(a, noise, seed):
    rng = np.random.default_rng(seed)
    lm = tuple((ROBOT.inverse_kinematics(a) + noise * rng.standard_normal(4)).tolist())
    R0 = _fast.rotation_from_angles(*(a + 0.02 * rng.standard_normal(3)))
    w = (1.0, 1.0, 1.0, 1.0)
    Rn, itn, cn, *_ = _fast.gauss_newton(MODEL, R0, lm, w, 1e-13, 200, second_order=True)
    Rg, itg, cg, *_ = _fast.gauss_newton(MODEL, R0, lm, w, 1e-13, 200)
    assert cn and cg
    np.testing.assert_allclose(Rn, Rg, rtol=0, atol=1e-12)
    # stationary with the library's own Jacobian
    an = np.array(_fast.angles_from_rotation(Rn))
    r = ROBOT.inverse_kinematics(an) - np.array(lm)
    assert np.linalg.norm(ROBOT.jacobian(an).T @ r) < 1e-15


def test_newton_needs_fewer_iterations_on_noisy_data():
    rng = np.random.default_rng(8)
    A = rng.uniform(-LIM, LIM, (100, 3))
    L = ROBOT.inverse_kinematics(A) + 1e-3 * rng.standard_normal((100, 4))
    its = np.zeros((100, 2))
    for k, (a, l) in enumerate(zip(A, L)):
        R0 = _fast.rotation_from_angles(*a)
        for j, second in enumerate((True, False)):
            its[k, j] = _fast.gauss_newton(MODEL, R0, tuple(l.tolist()), (1.0,) * 4, 1e-12, 200, second_order=second)[1]
    assert its[:, 0].mean() < 0.75 * its[:, 1].mean()


def _containers(l):
    return [np.array(l, dtype=float), tuple(float(x) for x in l), [float(x) for x in l]]


@settings(max_examples=25, deadline=None)
@given(pose, st.integers(0, 2**31))
def test_lsq_fast_input_paths_equal_checked_path(a, seed):
    l = ROBOT.inverse_kinematics(a) + 1e-4 * np.random.default_rng(seed).standard_normal(4)
    ref = ROBOT.forward_kinematics_lsq(l.reshape(1, 4), sigma=1e-4)  # checked (batch) path, one row
    checked = ROBOT.forward_kinematics_lsq(l.astype(object), sigma=1e-4)  # object array: the checked single path
    for x in _containers(l):
        res = ROBOT.forward_kinematics_lsq(x, sigma=1e-4)
        np.testing.assert_array_equal(res.angles, checked.angles)
        assert res.iterations == checked.iterations and res.converged == checked.converged
        np.testing.assert_allclose(res.angles, ref.angles[0], atol=1e-12)
        assert abs(res.parity - ref.parity[0]) < 1e-15
        np.testing.assert_allclose(res.covariance, ref.covariance[0], rtol=1e-9)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 0.0, -0.1])
@pytest.mark.parametrize("kind", range(3))
def test_lsq_fast_input_paths_reject_like_checked_path(bad, kind):
    l = ROBOT.inverse_kinematics(np.zeros(3)).tolist()
    l[2] = bad
    with pytest.raises(KinematicsError):
        ROBOT.forward_kinematics_lsq(_containers(l)[kind])
    with pytest.raises(KinematicsError):  # wrong shapes, same containers
        ROBOT.forward_kinematics_lsq(_containers(l[:3])[kind])


def test_lsq_integer_and_float32_inputs_take_the_checked_path():
    l = ROBOT.inverse_kinematics(np.array([0.1, 0.0, -0.1]))
    r64 = ROBOT.forward_kinematics_lsq(l.astype(np.float32).astype(np.float64))
    r32 = ROBOT.forward_kinematics_lsq(l.astype(np.float32))
    np.testing.assert_array_equal(r32.angles, r64.angles)
    with pytest.raises(KinematicsError):
        ROBOT.forward_kinematics_lsq([1, 2, "x", 3])


def test_lsq_lazy_fields_equal_direct_evaluation_and_are_frozen():
    rng = np.random.default_rng(2)
    a = np.array([0.2, -0.3, 0.1])
    w = np.array([1.0, 2.0, 0.5, 1.5])
    l = ROBOT.inverse_kinematics(a) + 3e-4 * rng.standard_normal(4)
    res = ROBOT.forward_kinematics_lsq(l, weights=w, sigma=2e-4)
    r = ROBOT.inverse_kinematics(res.angles) - l
    np.testing.assert_allclose(res.residuals, r, atol=1e-15)
    assert res.residual == pytest.approx(np.abs(r).max(), abs=1e-15)
    assert res.cost == pytest.approx(float(w @ r**2), rel=1e-10)
    np.testing.assert_allclose(res.rotation, so3.rotation_from_angles(res.angles), atol=1e-14)
    J = ROBOT.jacobian(res.angles)
    np.testing.assert_allclose(res.covariance, np.linalg.inv(J.T @ (w[:, None] * J)) * 4e-8, rtol=1e-9)
    # parity: the residual along the whitened null vector of (W^1/2 J)^T, from the library
    n = ROBOT.null_vector(res.angles) / np.sqrt(w)
    n /= np.linalg.norm(n)
    assert res.parity == pytest.approx(-float(n @ (np.sqrt(w) * r)), abs=1e-12)
    assert res.residuals is res.residuals  # cached
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.angles = np.zeros(3)
    b = forward_kinematics_lsq_batch(ROBOT, l[None], weights=w, sigma=2e-4)
    assert abs(res.parity - b.parity[0]) < 1e-15
    assert ROBOT.forward_kinematics_lsq(l).covariance is None
    assert ROBOT.forward_kinematics_lsq(l).angle_covariance is None


def test_estimator_fast_input_paths_equal_checked_path():
    t = np.arange(300) / 1000.0
    A = np.deg2rad(15.0) * np.sin(2 * np.pi * np.array([0.5, 0.7, 0.9]) * t[:, None])
    L = ROBOT.inverse_kinematics(A) + 1e-4 * np.random.default_rng(4).standard_normal((300, 4))
    L[100, 1] += 3e-3  # a glitch: the fault-detected path
    outs = []
    for conv in (np.asarray, lambda x: tuple(x.tolist()), lambda x: x.tolist(), lambda x: x.astype(object)):
        est = OrientationEstimator(ROBOT, sigma=1e-4)
        outs.append([est.update(conv(l)) for l in L])
    for other in outs[1:]:
        for e, f in zip(outs[0], other):
            np.testing.assert_array_equal(e.angles, f.angles)
            assert (e.status, e.parity, e.iterations, e.residual) == (f.status, f.parity, f.iterations, f.residual)
            np.testing.assert_array_equal(e.covariance, f.covariance)
    assert outs[0][100].fault_detected


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 0.0, -1.0])
def test_estimator_fast_paths_flag_bad_values_like_checked_path(bad):
    l = ROBOT.inverse_kinematics(np.zeros(3)).tolist()
    l[0] = bad
    for x in (np.array(l), tuple(l), l, np.array(l, dtype=object)):
        est = OrientationEstimator(ROBOT)
        e = est.update(x)
        assert e.status == "invalid_input" and not e.valid and np.isnan(e.angles).all()
    for x in (np.zeros(3), (0.3, 0.3, 0.3), np.zeros((2, 4)), "abcd"):
        with pytest.raises(InputError):
            OrientationEstimator(ROBOT).update(x)


def test_isolator_fast_decision_equals_full_decision():
    rng = np.random.default_rng(9)
    iso = FaultIsolator(window=40)
    found = 0
    for k in range(600):
        a = rng.uniform(0.1, 1.0, 4) * 1e4 * rng.choice([-1, 1], 4)
        z = rng.standard_normal() + (a[2] * 5e-4 if 200 <= k < 400 else 0.0)  # bias on leg 2
        iso.push([z / x for x in a], a)
        leg, bias, _ = iso.decide()
        leg2, bias2 = iso.decide_leg()
        assert leg == leg2 and (bias == bias2 or (math.isnan(bias) and math.isnan(bias2)))
        found += leg is not None
    assert found > 50  # the test covers both exits


@pytest.mark.parametrize("noise", [1e-5, 1e-4, 1e-3, 3e-3])
def test_lsq_reaches_an_independent_minimiser_to_round_off(noise):
    # reference: Gauss-Newton in ZYX angles with the library's IK, velocity Jacobian and
    # Euler-rate matrix (numpy least squares per step), 40 steps from the true pose

    rng = np.random.default_rng(int(noise * 1e6))
    A = rng.uniform(-LIM, LIM, (60, 3))
    L = ROBOT.inverse_kinematics(A) + noise * rng.standard_normal((60, 4))
    ref = A.copy()
    for _ in range(40):
        r = ROBOT.inverse_kinematics(ref) - L
        Jx = ROBOT.jacobian(ref) @ so3.euler_rate_matrix(ref)
        ref -= np.array([np.linalg.lstsq(j, ri, rcond=None)[0] for j, ri in zip(Jx, r)])
    got = np.array([ROBOT.forward_kinematics_lsq(l).angles for l in L])
    inside = np.all(np.abs(ref) <= LIM, axis=1)  # same (workspace) branch as the default start
    assert inside.mean() > 0.9
    assert np.abs(got - ref)[inside].max() < 1e-13


@settings(max_examples=300, deadline=None)
@given(st.tuples(*(st.floats(-1.2 * LIM, 1.2 * LIM),) * 3), st.sampled_from([0.0, 1e-12, 1e-9, 1e-6]))
def test_clearly_inside_implies_in_workspace(a, nudge):
    # near the faces too: snap one angle to the limit (+- a nudge)
    a = np.array(a)
    k = int(abs(a[0]) * 1e6) % 3
    a[k] = np.sign(a[k] or 1.0) * (LIM - nudge)
    R = _fast.rotation_from_angles(*a)
    if _fast.clearly_inside(MODEL, R):
        assert _fast.in_workspace(MODEL, R)
    if np.all(np.abs(a) < LIM - 1e-8):
        assert _fast.clearly_inside(MODEL, R)
