"""The compiled MPC linearisation against the numpy one, and the controller on both paths."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from shoulder_opt.errors import ControlError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc import TrackingMPC, qp_mpc
from shoulder_opt.mpc.formulation import Linearisation
from shoulder_opt.trajectories import FigureEightTrajectory

ROBOT = HydraulicShoulder()
KERNELS = qp_mpc._mpc_kernels()
pytestmark = pytest.mark.skipif(KERNELS is None, reason="compiled MPC kernel unavailable (numba missing or SHOULDER_OPT_NO_JIT)")
FIELDS = ("A", "B", "wbar", "R", "theta", "lengths", "J", "Minv", "phi")


def assert_same_linearisation(R0, wbar, Rref, dt=0.01):
    c = Linearisation(R0, wbar, Rref, dt, ROBOT, KERNELS)
    p = Linearisation(R0, wbar, Rref, dt, ROBOT, None)
    for name in FIELDS:
        np.testing.assert_allclose(getattr(c, name), getattr(p, name), rtol=0, atol=1e-11, err_msg=name)


@settings(max_examples=100)
@given(st.integers(0, 2**32 - 1), st.integers(1, 30), st.sampled_from([0.0, 1e-9, 1e-3, 1.0, 5.0]))
def test_compiled_linearisation_equals_numpy(seed, N, scale):
    rng = np.random.default_rng(seed)
    R0 = Rotation.from_rotvec(rng.normal(0.0, 0.3, 3)).as_matrix()
    wbar = rng.normal(0.0, scale, (N, 3))
    if N > 2:
        wbar[1] = 0.0  # exactly zero: the series branch
    Rref = Rotation.from_rotvec(rng.normal(0.0, 0.3, (N + 1, 3))).as_matrix()
    assert_same_linearisation(R0, wbar, Rref)


def test_tracking_error_near_pi_takes_the_numpy_log():
    N = 5
    R0 = np.eye(3)
    Rref = np.repeat(Rotation.from_rotvec([0.0, 0.0, math.pi - 1e-6]).as_matrix()[None], N + 1, axis=0)
    _, _, _, _, _, _, _, _, near_pi = KERNELS.linearise(R0, np.zeros((N, 3)), Rref, 0.01, ROBOT._m, ROBOT._a)
    assert near_pi
    assert_same_linearisation(R0, np.zeros((N, 3)), Rref)
    lin = Linearisation(R0, np.zeros((N, 3)), Rref, 0.01, ROBOT, KERNELS)
    np.testing.assert_allclose(np.abs(lin.phi[:, 2]), math.pi - 1e-6, atol=1e-9)


def test_read_only_input_takes_the_numpy_path():
    N = 4
    Rref = np.broadcast_to(np.eye(3), (N + 1, 3, 3))
    assert_same_linearisation(np.eye(3), np.zeros((N, 3)), Rref)


@pytest.mark.parametrize("formulation", ["sparse", "condensed"])
def test_controller_commands_agree_along_a_trajectory(formulation):
    traj = FigureEightTrajectory(math.radians(20), 3.0)
    mpcs = [TrackingMPC(ROBOT, horizon=15, formulation=formulation, compiled=c) for c in (True, False)]
    assert mpcs[0]._kernels is not None and mpcs[1]._kernels is None
    q = traj.angles(0.0) + np.radians([1.0, -1.0, 0.5])
    for k in range(40):
        ref = traj.horizon(0.01 * k, 0.01, 15)
        a, b = (m.step(q, ref) for m in mpcs)
        assert a.status == b.status
        np.testing.assert_allclose(a.omega, b.omega, rtol=0, atol=1e-6)
        q = ref[1]


def test_compiled_option_is_validated(monkeypatch):
    with pytest.raises(ControlError, match="compiled must be True, False or None"):
        TrackingMPC(ROBOT, compiled="yes")
    monkeypatch.setattr(qp_mpc, "_mpc_kernels", lambda: None)
    with pytest.raises(ControlError, match="compiled=True but the MPC kernel is unavailable"):
        TrackingMPC(ROBOT, compiled=True)
    assert TrackingMPC(ROBOT)._kernels is None
