"""The MPC's batched SO(3) helpers against scipy's Rotation, finite differences and a plain loop."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from shoulder_opt.mpc.formulation import shift_index
from shoulder_opt.mpc.so3 import angles_batch, chain, exp_and_left_jacobian, exp_batch, log_batch, skew_batch

# rotation vectors up to 3 rad (below pi: log is unique there), with exact zeros and tiny angles
_finite = st.floats(-1.7, 1.7, allow_nan=False, width=64)
_vecs = arrays(np.float64, st.tuples(st.integers(1, 12), st.just(3)), elements=_finite)


def _with_small(w: np.ndarray) -> np.ndarray:
    w = w.copy()
    w[0] = 0.0
    if len(w) > 1:
        w[1] *= 1e-9  # inside the series branch
    return w


@settings(max_examples=60, deadline=None)
@given(_vecs)
def test_exp_and_log_match_scipy(w):
    w = _with_small(w)
    R, _ = exp_and_left_jacobian(w)
    ref = Rotation.from_rotvec(w).as_matrix()
    np.testing.assert_allclose(R, ref, atol=1e-14)
    np.testing.assert_allclose(exp_batch(w), ref, atol=1e-14)
    np.testing.assert_allclose(log_batch(ref), Rotation.from_matrix(ref).as_rotvec(), atol=1e-9)
    np.testing.assert_allclose(skew_batch(w) @ w[:, :, None], 0.0, atol=1e-15)  # [w]x w = 0
    np.testing.assert_allclose(np.swapaxes(skew_batch(w), 1, 2), -skew_batch(w), atol=0)


def test_log_near_pi_and_identity():
    w = np.array([[np.pi - 1e-6, 0.0, 0.0], [0.0, 0.0, 0.0], [1e-8, -2e-8, 0.0], [0.0, 3.0, 0.1]])
    R = Rotation.from_rotvec(w).as_matrix()
    np.testing.assert_allclose(log_batch(R), w, atol=1e-7)


@settings(max_examples=40, deadline=None)
@given(_vecs)
def test_left_jacobian_by_finite_differences(w):
    """``expm([w + h e_i]x) expm([w]x)^T ~ expm([h J_l e_i]x)`` (central differences through scipy)."""
    w = _with_small(w)
    _, Jl = exp_and_left_jacobian(w)
    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        Rp, Rm = Rotation.from_rotvec(w + e), Rotation.from_rotvec(w - e)
        col = ((Rp * Rotation.from_rotvec(w).inv()).as_rotvec() - (Rm * Rotation.from_rotvec(w).inv()).as_rotvec()) / (2 * h)
        np.testing.assert_allclose(Jl[:, :, i], col, atol=1e-7)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 40), st.integers(0, 2**31 - 1))
def test_chain_is_the_sequential_product(n, seed):
    rng = np.random.default_rng(seed)
    A = Rotation.random(n, random_state=rng).as_matrix()
    R0 = Rotation.random(random_state=rng).as_matrix()
    R = chain(A, R0)
    expect = [R0]
    for k in range(n):
        expect.append(A[k] @ expect[-1])
    np.testing.assert_allclose(R, np.array(expect), atol=1e-13)


def test_shift_index_advances_each_block_by_one_sample():
    N = 4
    # two blocks: width 2 then width 1; entries labelled (block, sample, component)
    v = np.concatenate(([10 * k + j for k in range(N) for j in range(2)], [100 + k for k in range(N)]))
    out = v[shift_index([2, 1], N)]
    expect = np.concatenate(([10 * min(k + 1, N - 1) + j for k in range(N) for j in range(2)],
                             [100 + min(k + 1, N - 1) for k in range(N)]))
    np.testing.assert_array_equal(out, expect)
    np.testing.assert_array_equal(shift_index([3], 1), [0, 1, 2])


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 12), st.just(3)), elements=st.floats(-1.4, 1.4, width=64)))
def test_angles_batch_inverts_the_zyx_rotation(a):
    """ZYX angles with |theta_y| < pi/2 back from scipy's rotation matrices."""
    R = Rotation.from_euler("ZYX", a[:, ::-1]).as_matrix()
    np.testing.assert_allclose(angles_batch(R), a, atol=1e-9)
