"""Platform dynamics against independent computations (point masses, angular momentum, potential)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from shoulder_opt.dynamics import PlatformDynamics, RigidBody, angular_motion_from_rates, euler_rate_matrix_derivative
from shoulder_opt.errors import InputError

LIM = np.pi / 6
angles3 = st.tuples(*[st.floats(-LIM, LIM)] * 3).map(np.array)
vec3 = st.tuples(*[st.floats(-3, 3)] * 3).map(np.array)


def R_of(angles):
    tx, ty, tz = angles
    return Rotation.from_euler("ZYX", [tz, ty, tx]).as_matrix()


def point_cloud(seed=0):
    """Point masses (in {B}, relative to C) and the RigidBody they make (com, inertia about com)."""
    rng = np.random.default_rng(seed)
    m = rng.uniform(0.1, 1.0, 7)
    r = rng.normal([0, 0, 0.2], 0.08, (7, 3))
    M = m.sum()
    c = (m[:, None] * r).sum(0) / M
    d = r - c
    I = sum(mi * (di @ di * np.eye(3) - np.outer(di, di)) for mi, di in zip(m, d, strict=True))
    return m, r, RigidBody(M, c, I)


@settings(max_examples=30, deadline=None)
@given(angles3, vec3, vec3)
def test_torque_equals_newton_sum_over_point_masses(q, w, al):
    m, r, body = point_cloud()
    g = np.array([0.3, -9.0, -2.0])
    dyn = PlatformDynamics(platform=body, gravity=g)
    R = R_of(q)
    rw = r @ R.T  # positions in {A}
    acc = np.cross(al, rw) + np.cross(w, np.cross(w, rw))
    # actuators must supply d(H)/dt minus the moment of gravity: sum m r x (a - g)
    tau_ref = (m[:, None] * np.cross(rw, acc - g)).sum(0)
    np.testing.assert_allclose(dyn.torque(q, w, al), tau_ref, rtol=1e-9, atol=1e-12)


def test_payload_adds_like_one_combined_cloud():
    m, r, body = point_cloud(1)
    m2, r2, payload = point_cloud(2)
    M = np.concatenate((m, m2))
    Rr = np.concatenate((r, r2))
    c = (M[:, None] * Rr).sum(0) / M.sum()
    d = Rr - c
    I = sum(mi * (di @ di * np.eye(3) - np.outer(di, di)) for mi, di in zip(M, d, strict=True))
    a = PlatformDynamics(platform=body, payload=payload)
    b = PlatformDynamics(platform=RigidBody(M.sum(), c, I))
    q, w, al = np.array([0.2, -0.1, 0.4]), np.array([1.0, -2.0, 0.5]), np.array([3.0, 1.0, -2.0])
    np.testing.assert_allclose(a.torque(q, w, al), b.torque(q, w, al), rtol=1e-10)
    assert a.mass == pytest.approx(M.sum())


def test_inertial_torque_is_rate_of_angular_momentum_by_finite_differences():
    dyn = PlatformDynamics(
        gravity=(0, 0, 0),
        platform=RigidBody(2.0, (0.01, -0.02, 0.23), [[0.01, 0.001, 0], [0.001, 0.02, 0], [0, 0, 0.025]]),
    )
    q0, q1, q2 = np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.3, -0.7]), np.array([-1.0, 2.0, 0.4])
    q = lambda t: q0 + q1 * t + q2 * t**2  # noqa: E731
    h = 1e-5

    def omega(t):  # [w]x = Rdot R^T by central differences
        W = (R_of(q(t + h)) - R_of(q(t - h))) / (2 * h) @ R_of(q(t)).T
        return np.array([W[2, 1], W[0, 2], W[1, 0]])

    def H(t):
        return dyn.inertia_world(q(t)) @ omega(t)

    t, dt = 0.3, 1e-3
    dH = (H(t + dt) - H(t - dt)) / (2 * dt)
    alpha = (omega(t + dt) - omega(t - dt)) / (2 * dt)
    np.testing.assert_allclose(dyn.torque(q(t), omega(t), alpha), dH, rtol=1e-5, atol=1e-8)
    # the Euler-rate helper: omega = E qdot, alpha = E qddot + Edot qdot, against the same differences
    w2, a2 = angular_motion_from_rates(q(t), q1 + 2 * q2 * t, 2 * q2)
    np.testing.assert_allclose(w2, omega(t), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(a2, alpha, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(dyn.torque_from_rates(q(t), q1 + 2 * q2 * t, 2 * q2), dH, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("g", [(0, 0, -9.81), (0, -9.81, 0), (9.81, 0, 0)])
def test_static_torque_balances_gravity_potential(g):
    dyn = PlatformDynamics(gravity=g)
    q = np.array([0.3, -0.2, 0.1])
    R = R_of(q)
    mc = dyn.first_moment
    V = lambda Rm: -np.asarray(g) @ (Rm @ mc)  # noqa: E731  potential energy
    h = 1e-6
    # actuator torque about axis k = dV/d(eps_k) for R <- expm([e_k] eps) R
    dV = np.array(
        [
            (V(Rotation.from_rotvec(h * e).as_matrix() @ R) - V(Rotation.from_rotvec(-h * e).as_matrix() @ R)) / (2 * h)
            for e in np.eye(3)
        ]
    )
    np.testing.assert_allclose(dyn.torque(q, np.zeros(3), np.zeros(3)), dV, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(dyn.gravity_torque(q), -dV, rtol=1e-6, atol=1e-9)


def test_batch_matches_single_and_home_gravity_is_zero():
    """The per-sample path (Python floats) against the batch path (numpy), also with a payload,
    a wall mounting and list input (which takes the checked path)."""
    np.testing.assert_allclose(PlatformDynamics().torque(np.zeros(3), np.zeros(3), np.zeros(3)), 0.0, atol=1e-12)
    payload = RigidBody(
        mass=1.5, com=(0.03, -0.02, 0.3), inertia=((2e-3, 1e-4, 0.0), (1e-4, 3e-3, 2e-4), (0.0, 2e-4, 4e-3))
    )
    rng = np.random.default_rng(3)
    q, w, a = rng.uniform(-0.5, 0.5, (3, 5, 3))
    for dyn in (PlatformDynamics(), PlatformDynamics(payload=payload, gravity=(0.0, -9.81, 1.0))):
        T = dyn.torque(q, w, a)
        assert T.shape == (5, 3)
        for i in range(5):
            np.testing.assert_allclose(dyn.torque(q[i], w[i], a[i]), T[i], rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(
                dyn.torque(q[i].tolist(), w[i].tolist(), a[i].tolist()), T[i], rtol=1e-12, atol=1e-14
            )


def test_bad_inputs():
    with pytest.raises(InputError):
        RigidBody(mass=-1.0)
    for mass in (True, "2.5"):  # a flag or a text is no mass
        with pytest.raises(InputError, match="RigidBody.mass must be a real number"):
            RigidBody(mass=mass)
    with pytest.raises(InputError):
        RigidBody(inertia=np.diag([1.0, 1.0, 3.0]))  # violates triangle inequality
    with pytest.raises(InputError):
        RigidBody(inertia=[[1, 0.5, 0], [0, 1, 0], [0, 0, 1]])  # not symmetric
    with pytest.raises(InputError):
        RigidBody(com=(0, 0))
    with pytest.raises(InputError):
        PlatformDynamics(gravity=(0, 0, np.nan))
    with pytest.raises(InputError):
        PlatformDynamics(payload="box")
    dyn = PlatformDynamics()
    with pytest.raises(InputError):
        dyn.torque([0, 0, 0], [0, 0], [0, 0, 0])
    with pytest.raises(InputError):
        dyn.torque([0, 0, 0], [0, 0, np.nan], [0, 0, 0])
    with pytest.raises(InputError, match="same shape"):
        dyn.torque(np.zeros((2, 3)), np.zeros(3), np.zeros((2, 3)))
    # a vector beside a batch of one: the result's shape would follow the angles alone
    with pytest.raises(InputError, match=r"same shape .*omega \(1, 3\)"):
        dyn.torque(np.zeros(3), np.zeros((1, 3)), np.zeros(3))
    with pytest.raises(InputError, match=r"same shape .*angle_rates \(3,\)"):
        euler_rate_matrix_derivative(np.zeros((1, 3)), np.zeros(3))
    with pytest.raises(InputError, match="same shape"):
        dyn.torque_from_rates(np.zeros(3), np.zeros(3), np.zeros((1, 3)))
