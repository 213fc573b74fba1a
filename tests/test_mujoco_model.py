"""The MuJoCo model against the library: kinematics, moments, dynamics and statics (1e-10)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("mujoco")

from shoulder_opt.allocation import AllocationSpec, ForceAllocator  # noqa: E402
from shoulder_opt.dynamics import PlatformDynamics, RigidBody  # noqa: E402
from shoulder_opt.errors import InputError  # noqa: E402
from shoulder_opt.kinematics import HydraulicShoulder  # noqa: E402
from shoulder_opt.simulation.mujoco_model import (  # noqa: E402
    MujocoOptions,
    MujocoShoulder,
    mount_gravity,
    shoulder_mjcf,
)

ROBOT = HydraulicShoulder()
PAYLOAD = RigidBody(5.0, np.array([0.0, 0.0, 0.25]), np.diag([5e-3, 5e-3, 5e-3]))


def random_states(n, seed):
    rng = np.random.default_rng(seed)
    lim = ROBOT.geometry.workspace_limit
    return rng.uniform(-lim, lim, (n, 3)), rng.normal(0, 1.0, (n, 3))


@pytest.fixture(scope="module")
def sim():
    return MujocoShoulder(ROBOT, PlatformDynamics(payload=PAYLOAD))


def test_lengths_rates_jacobian_and_torque_equal_the_library(sim):
    rng = np.random.default_rng(3)
    for q, w in zip(*random_states(40, 1), strict=True):
        sim.set_state(q, w)
        assert np.allclose(sim.angles, q, atol=1e-12, rtol=0)
        assert np.allclose(sim.omega, w, atol=1e-12, rtol=0)
        J = ROBOT.jacobian(q)
        assert np.abs(sim.lengths - ROBOT.inverse_kinematics(q)).max() < 1e-10
        assert np.abs(sim.jacobian() - J).max() < 1e-10
        assert np.abs(sim.leg_rates - J @ w).max() < 1e-10
        f = rng.uniform(-500, 500, 4)
        sim.set_leg_forces(f)
        sim.forward()
        assert np.abs(sim.actuator_torque() - J.T @ f).max() < 1e-10


def test_moment_arms_are_the_derivative_of_the_lengths(sim):
    """MuJoCo's tendon moments against central differences of MuJoCo's own lengths."""
    q, _ = random_states(1, 7)
    q = q[0]
    sim.set_state(q, np.zeros(3))
    J = sim.jacobian()
    R0 = sim.rotation
    h = 1e-6
    fd = np.empty((4, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        ls = []
        for s in (1, -1):
            R = Rotation.from_rotvec(s * e).as_matrix() @ R0
            ang = Rotation.from_matrix(R).as_euler("ZYX")[::-1]
            sim.set_state(ang, np.zeros(3))
            ls.append(sim.lengths)
        fd[:, k] = (ls[0] - ls[1]) / (2 * h)
    assert np.abs(fd - J).max() < 1e-8


@pytest.mark.parametrize("mount", ["floor", "wall", "ceiling"])
def test_free_dynamics_is_eulers_equation(mount):
    """qacc from MuJoCo equals I^-1 (J^T f + tau_g - omega x I omega) of PlatformDynamics."""
    dyn = PlatformDynamics(payload=PAYLOAD, gravity=mount_gravity(mount))
    sim = MujocoShoulder(ROBOT, dyn, options=MujocoOptions(stroke_stops=False))
    rng = np.random.default_rng(11)
    for q, w in zip(*random_states(10, 5), strict=True):
        sim.set_state(q, w)
        f = rng.uniform(-300, 300, 4)
        sim.set_leg_forces(f)
        sim.forward()
        alpha = sim.angular_acceleration
        J = ROBOT.jacobian(q)
        # PlatformDynamics: tau = I alpha + w x I w - tau_g must equal J^T f
        assert np.abs(dyn.torque(q, w, alpha) - J.T @ f).max() < 1e-9


@pytest.mark.parametrize("mount", ["floor", "wall", "ceiling"])
def test_allocated_forces_hold_the_payload_still(mount):
    dyn = PlatformDynamics(payload=PAYLOAD, gravity=mount_gravity(mount))
    sim = MujocoShoulder(ROBOT, dyn)
    alloc = ForceAllocator(ROBOT, AllocationSpec(objective="preload", preload=150.0))
    for q in random_states(8, 9)[0]:
        tau = dyn.torque(q, np.zeros(3), np.zeros(3))
        res = alloc.solve(q, tau)
        assert res.torque_produced  # (the preload may be unreachable near the workspace corners)
        sim.set_state(q, np.zeros(3))
        sim.set_leg_forces(res.forces)
        sim.forward()
        assert np.abs(sim.angular_acceleration).max() < 1e-9
        sim.set_leg_forces(np.zeros(4))  # and without them it falls (the test can fail)
        sim.forward()
        assert np.abs(sim.angular_acceleration).max() > 1.0


def test_stroke_stop_and_lock():
    sim = MujocoShoulder(ROBOT, PlatformDynamics(gravity=np.zeros(3)))
    q0 = np.zeros(3)
    sim.set_state(q0, np.zeros(3))
    L = sim.lengths.copy()
    sim.lock_leg(2)
    J = sim.jacobian()
    sim.set_leg_forces(300.0 * np.sign(J[:, 0]))  # pushes about x: leg 2 must stay
    for _ in range(400):
        sim.step()
    assert abs(sim.angles[0]) > 0.02  # the platform moved ...
    assert abs(sim.lengths[2] - L[2]) < 5e-4  # ... leg 2 did not (soft lock: sub-millimetre)
    sim.unlock_leg(2)
    # stroke stop: drive leg 0 outwards hard; its length stays near stroke_max
    sim.set_state(np.array([0.0, 0.0, 0.0]), np.zeros(3))
    sim.set_leg_forces([3000.0, -3000.0, -3000.0, 3000.0])
    top = 0.0
    for _ in range(4000):
        sim.step()
        top = max(top, sim.lengths.max())
    assert top < ROBOT.geometry.stroke_max + 0.01


def test_bad_arguments():
    with pytest.raises(InputError):
        mount_gravity("roof")
    with pytest.raises(InputError):
        MujocoOptions(timestep=-1.0)
    with pytest.raises(InputError):
        MujocoOptions(joint_damping=-0.1)
    with pytest.raises(InputError):
        shoulder_mjcf(ROBOT, PlatformDynamics(platform=RigidBody(0.0)))
    xml = shoulder_mjcf(ROBOT, PlatformDynamics(), MujocoOptions(joint_damping=0.5, joint_friction=0.1))
    assert 'damping="0.5"' in xml and 'frictionloss="0.10000000000000001"' in xml
