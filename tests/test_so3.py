"""shoulder_opt.so3 against scipy.spatial.transform and finite differences."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from shoulder_opt import HydraulicShoulder, so3
from shoulder_opt.errors import InputError

vec = st.tuples(*[st.floats(-3.0, 3.0)] * 3).map(np.array)
angles = st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1)).map(np.array)


def hat(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


@settings(max_examples=60)
@given(vec)
def test_exp_log_hat_against_scipy(w):
    np.testing.assert_allclose(so3.hat(w), hat(w), atol=0)
    np.testing.assert_allclose(so3.exp(w), expm(hat(w)), atol=1e-13)
    R = Rotation.from_rotvec(w).as_matrix()
    np.testing.assert_allclose(so3.log(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-9)


@pytest.mark.parametrize("theta", [0.0, 1e-12, 1e-8, 1e-6, 1e-3, np.pi - 1e-3, np.pi - 1e-5, np.pi - 1e-9, np.pi])
def test_log_near_zero_and_near_pi(theta):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R = Rotation.from_rotvec(theta * axis).as_matrix()
    w = so3.log(R)
    np.testing.assert_allclose(so3.exp(w), R, atol=1e-12)
    assert abs(np.linalg.norm(w) - theta) < 1e-8
    if theta < 1e-5:
        np.testing.assert_allclose(w, theta * axis, atol=1e-15)


@settings(max_examples=40)
@given(vec, vec)
def test_left_jacobian_by_finite_differences(w, d):
    """exp(w + h d) ~ exp(h J_l(w) d) exp(w)."""
    h = 1e-6
    R, Jl = so3.exp_and_left_jacobian(w)
    np.testing.assert_allclose(R, so3.exp(w), atol=1e-15)
    D = (so3.exp(w + h * d) - so3.exp(w - h * d)) / (2 * h) @ R.T  # = [J_l d]x
    np.testing.assert_allclose(np.array([D[2, 1], D[0, 2], D[1, 0]]), Jl @ d, atol=1e-6 * (1 + np.abs(d).sum()))
    np.testing.assert_allclose(so3.left_jacobian(w[None])[0], Jl, atol=0)


@settings(max_examples=60)
@given(angles)
def test_zyx_angles_against_scipy_and_round_trip(a):
    R = so3.rotation_from_angles(a)
    np.testing.assert_allclose(R, Rotation.from_euler("ZYX", a[::-1]).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(so3.rotation_from_angles(so3.angles_from_rotation(R)), R, atol=1e-9)


def test_gimbal_lock_angles_keep_the_rotation_and_rates_raise():
    for ty in (np.pi / 2, -np.pi / 2):
        R = so3.rotation_from_angles([0.3, ty, -0.4])
        a = so3.angles_from_rotation(R)
        assert a[0] == 0.0 and abs(abs(a[1]) - np.pi / 2) < 1e-7
        np.testing.assert_allclose(so3.rotation_from_angles(a), R, atol=1e-7)
        with pytest.raises(InputError, match="gimbal"):
            so3.euler_rate_inverse([0.3, ty, -0.4])
        with pytest.raises(InputError, match="gimbal"):
            so3.rates_from_angular_velocity([0.3, ty, -0.4], [0.0, 0.0, 1.0])


@settings(max_examples=40)
@given(st.tuples(st.floats(-3, 3), st.floats(-1.4, 1.4), st.floats(-3, 3)).map(np.array), vec)
def test_euler_rates_by_differentiation(a, rates):
    """omega = vee(Rdot R^T) with Rdot by central differences."""
    h = 1e-6
    Rdot = (so3.rotation_from_angles(a + h * rates) - so3.rotation_from_angles(a - h * rates)) / (2 * h)
    W = Rdot @ so3.rotation_from_angles(a).T
    omega = so3.angular_velocity_from_rates(a, rates)
    np.testing.assert_allclose(omega, [W[2, 1], W[0, 2], W[1, 0]], atol=1e-7 * (1 + np.abs(rates).sum()))
    np.testing.assert_allclose(so3.rates_from_angular_velocity(a, omega), rates, atol=1e-8 * (1 + np.abs(rates).sum()))
    np.testing.assert_allclose(so3.euler_rate_inverse(a) @ so3.euler_rate_matrix(a), np.eye(3), atol=1e-12)


def test_dh_round_trip_and_singularity():
    dh = np.array([1.2, 1.4, 1.9])
    R = so3.rotation_from_dh(dh)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(so3.dh_from_rotation(R), dh, atol=1e-12)
    with pytest.raises(InputError, match="D-H"):
        so3.dh_from_rotation(so3.rotation_from_dh([0.3, 0.0, 0.2]))


@pytest.mark.parametrize(
    "fn, bad",
    [
        (so3.exp, [0.0, 0.0]),
        (so3.exp, [np.nan, 0, 0]),
        (so3.log, np.eye(2)),
        (so3.log, np.full((3, 3), np.inf)),
        (so3.hat, "abc"),
        (so3.rotation_from_angles, [[0.0, 0.0, 0.0, 0.0]]),
        (so3.angles_from_rotation, None),
    ],
)
def test_bad_input_raises(fn, bad):
    with pytest.raises(InputError):
        fn(bad)


def test_matrices_that_are_not_rotations_are_refused_everywhere():
    """A scaled, sheared or reflected matrix has no angles, no log and no leg lengths: every entry
    that takes R refuses it (it returned numbers before); round-off of a product of rotations and a
    drift of 1e-9 are accepted."""
    robot = HydraulicShoulder()
    R = so3.rotation_from_angles([0.3, -0.2, 0.4])
    drifted = R + 1e-9 * np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    entries = (
        so3.log,
        so3.angles_from_rotation,
        robot.inverse_kinematics_from_rotation,
        robot.jacobian_from_rotation,
        robot.legs_from_rotation,
    )
    for fn in entries:
        fn(R @ R @ R.T)
        fn(drifted)
        for bad in (1.01 * R, R @ np.diag([1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, -1.0]), R + 1e-4):
            with pytest.raises(InputError, match="orthonormal with det"):
                fn(bad)
        with pytest.raises(InputError, match=r"matrix 1 of 2"):
            fn(np.stack([R, 2.0 * R]))
    # the checked value is the one used: angles of a drifted matrix agree with the clean one's
    np.testing.assert_allclose(so3.angles_from_rotation(drifted), [0.3, -0.2, 0.4], atol=1e-8)
    # not real numbers: a complex matrix lost its imaginary part (log(I + 1e-3j) was 0), a boolean
    # or text identity was read as I
    for fn in entries:
        for bad, what in ((R + 1e-3j, "complex"), (np.eye(3, dtype=bool), "boolean"), (np.eye(3).astype(str), "text")):
            with pytest.raises(InputError, match=f"rotation matrix must be a real numeric array.*{what}"):
                fn(bad)


def test_a_single_pose_pairs_with_an_empty_batch_of_rates():
    """(3,) with (0, 3) is an empty batch (numpy's broadcasting), either way round; it raised
    numpy's ValueError. A single pose with a batch of two rates: each row against central finite
    differences of the rotation, ``log(R(a + h r) R(a - h r)^T) / 2h``."""
    assert so3.angular_velocity_from_rates([0.1, 0.2, 0.3], np.zeros((0, 3))).shape == (0, 3)
    assert so3.rates_from_angular_velocity(np.zeros((0, 3)), [1.0, 0.0, 0.0]).shape == (0, 3)
    a, rates, h = np.array([0.1, 0.2, 0.3]), np.array([[1.0, 0.0, 0.0], [0.0, 2.0, -1.0]]), 1e-6
    batch = so3.angular_velocity_from_rates(a, rates)
    assert batch.shape == (2, 3)
    for omega, r in zip(batch, rates, strict=True):
        fd = so3.log(so3.rotation_from_angles(a + h * r) @ so3.rotation_from_angles(a - h * r).T) / (2 * h)
        np.testing.assert_allclose(omega, fd, rtol=0, atol=1e-8)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-3.0, 3.0)] * 3), min_size=2, max_size=6), st.floats(1e-4, 1.0))
def test_increment_rates_and_angle_between_against_scipy(vectors, dt):
    w = np.array(vectors)
    R = so3.exp(w)
    rates = so3.increment_rates(R, dt)
    ref = Rotation.from_matrix(R)
    expected = (ref[1:] * ref[:-1].inv()).as_rotvec() / dt
    np.testing.assert_allclose(rates, expected, atol=1e-9 / dt)
    angle = so3.angle_between(R[1:], R[:-1])
    np.testing.assert_allclose(angle, np.linalg.norm(expected, axis=1) * dt, atol=1e-9)
    assert so3.angle_between(R[0], R[0]) == pytest.approx(0.0, abs=1e-7)
    np.testing.assert_allclose(so3.angle_between(R[0], R), (ref[0] * ref.inv()).magnitude(), atol=1e-9)


@pytest.mark.parametrize("dt", [0.0, -1.0, math.nan, "0.01", True])
def test_increment_rates_rejects_bad_input(dt):
    with pytest.raises(InputError):
        so3.increment_rates(np.tile(np.eye(3), (3, 1, 1)), dt)
    with pytest.raises(InputError, match="increment_rates"):
        so3.increment_rates(np.eye(3), 0.01)
    with pytest.raises(InputError, match="as many"):
        so3.angle_between(np.tile(np.eye(3), (3, 1, 1)), np.tile(np.eye(3), (2, 1, 1)))


def test_increment_rates_refuses_a_step_that_overflows():
    R = so3.exp(np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]))
    with pytest.raises(InputError, match="too small"):
        so3.increment_rates(R, 1e-310)
