"""The MPC linearisation kernel against the slow reference (scipy + finite differences) and against
finite differences of the nonlinear prediction; the dual-shift index of the warm start."""

from __future__ import annotations

import math

import numpy as np
import reference_mpc as ref
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc.formulation import shift_index
from shoulder_opt.mpc.linearisation import linearise, predicted_angles

ROBOT = HydraulicShoulder()
M = np.array(ROBOT.moving_points)
A_PTS = np.array(ROBOT.base_points)
DT = 0.01
#: tolerances per array: exact maps to rounding, finite-difference derivatives to ~h^2 + eps/h
TOL = {"A": 1e-13, "R": 1e-12, "theta": 1e-10, "lengths": 1e-12, "phi": 1e-9, "B": 1e-10 * DT, "J": 1e-8, "Minv": 1e-8}


def _case(seed: int, N: int, scale: float):
    rng = np.random.default_rng(seed)
    R0 = Rotation.from_rotvec(rng.normal(0.0, 0.2, 3)).as_matrix()
    wbar = rng.normal(0.0, scale, (N, 3))
    if N > 2:
        wbar[1] = 0.0  # exactly zero: the series branch of Rodrigues / J_l
    Rref = Rotation.from_rotvec(rng.normal(0.0, 0.3, (N + 1, 3))).as_matrix()
    return R0, wbar, Rref


@settings(max_examples=15)
@given(st.integers(0, 2**32 - 1), st.integers(1, 8), st.sampled_from([0.0, 1e-7, 1.0, 5.0]))
def test_linearisation_matches_the_reference(seed, N, scale):
    R0, wbar, Rref = _case(seed, N, scale)
    lin = linearise(R0, wbar, Rref, DT, M, A_PTS)
    expect = ref.linearisation(R0, wbar, Rref, DT)
    for name, value in expect.items():
        np.testing.assert_allclose(getattr(lin, name), value, rtol=0, atol=TOL[name], err_msg=name)
    assert lin.wbar is wbar


def test_linear_dynamics_are_the_derivative_of_the_nonlinear_prediction():
    """``d_{k+1} = A_k d_k + B_k (omega_k - wbar_k)`` composed over the horizon equals the finite-difference
    Jacobian of ``log(R_k(omega) Rbar_k^T)`` with respect to the planned omegas."""
    R0, wbar, Rref = _case(7, 6, 2.0)
    lin = linearise(R0, wbar, Rref, DT, M, A_PTS)
    N = len(wbar)
    G = np.zeros((3 * N, 3 * N))
    for k in range(N):  # block (k, j) of d_{k+1} on omega_j: A_k ... A_{j+1} B_j
        for j in range(k + 1):
            blk = lin.B[j]
            for i in range(j + 1, k + 1):
                blk = lin.A[i] @ blk
            G[3 * k : 3 * k + 3, 3 * j : 3 * j + 3] = blk
    np.testing.assert_allclose(G, ref.prediction_jacobian_fd(R0, wbar, DT), rtol=0, atol=1e-9)


def test_tracking_error_near_pi():
    """log exact near pi (the kernel's log takes the axis from the symmetric part there)."""
    N = 3
    w = np.array([0.3, -0.2, 0.9])
    w *= (math.pi - 1e-7) / np.linalg.norm(w)
    Rref = np.repeat(Rotation.from_rotvec(w).as_matrix()[None], N + 1, axis=0)
    lin = linearise(np.eye(3), np.zeros((N, 3)), Rref, DT, M, A_PTS)
    # R Rref^T = exp(-w): the same rotation as exp(w') with |w'| = pi - 1e-7 (scipy's branch may differ in sign)
    for phi in lin.phi:
        assert abs(np.linalg.norm(phi) - (math.pi - 1e-7)) < 1e-9
        np.testing.assert_allclose(
            Rotation.from_rotvec(phi).as_matrix(), Rotation.from_rotvec(-w).as_matrix(), atol=1e-9
        )


def test_predicted_angles_are_the_perturbed_rotations():
    R0, wbar, _ = _case(3, 5, 1.0)
    Rbar = ref.rollout(R0, wbar, DT)
    d = np.random.default_rng(1).normal(0.0, 0.05, (5, 3))
    out = predicted_angles(d, Rbar)
    expect = [ref.zyx_angles(Rbar[0])] + [ref.zyx_angles(ref.rot(d[k]) @ Rbar[k + 1]) for k in range(5)]
    np.testing.assert_allclose(out, np.array(expect), atol=1e-12)


def test_shift_index_advances_each_block_by_one_sample():
    N = 4
    # two blocks: width 2 then width 1; entries labelled (block, sample, component)
    v = np.concatenate(([10 * k + j for k in range(N) for j in range(2)], [100 + k for k in range(N)]))
    out = v[shift_index([2, 1], N)]
    expect = np.concatenate(
        ([10 * min(k + 1, N - 1) + j for k in range(N) for j in range(2)], [100 + min(k + 1, N - 1) for k in range(N)])
    )
    np.testing.assert_array_equal(out, expect)
    np.testing.assert_array_equal(shift_index([3], 1), [0, 1, 2])
