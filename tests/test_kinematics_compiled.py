"""The compiled closed-form forward kinematics against the pure-Python closed form.

Two implementations of section 3.2 (one on Python floats, one in numba): same candidates in the
same order, same residuals, same D-H angles and workspace flag, and the same error (with the
pure-Python message) wherever one of them fails: over and beyond the workspace, with noise, at
the fold ``cos(theta_3) ~ 0`` (the home pose) and on bad input.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from shoulder_opt import HydraulicShoulder, KinematicsError
from shoulder_opt.kinematics import closed_form

ROBOT = HydraulicShoulder()
pytestmark = pytest.mark.skipif(closed_form.compiled_kernels() is None,
                                reason="compiled closed-form kernel unavailable (numba missing or SHOULDER_OPT_NO_JIT)")


def python_fk(lengths, tol=1e-6):
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(closed_form, "compiled_kernels", lambda: None)
        return ROBOT.forward_kinematics(lengths, tol=tol)


def both(lengths, tol=1e-6):
    """(compiled result or exception, python result or exception)."""
    out = []
    for fn in (lambda: ROBOT.forward_kinematics(lengths, tol=tol), lambda: python_fk(lengths, tol)):
        try:
            out.append(fn())
        except KinematicsError as exc:
            out.append(exc)
    return out


def assert_same(c, p):
    if isinstance(p, Exception):
        assert isinstance(c, KinematicsError) and str(c) == str(p)
        return
    assert not isinstance(c, Exception), c
    assert c.candidates.shape == p.candidates.shape
    np.testing.assert_allclose(c.candidates, p.candidates, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.angles, p.angles, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.candidate_residuals, p.candidate_residuals, rtol=0, atol=1e-15)
    np.testing.assert_allclose(c.dh, p.dh, rtol=0, atol=1e-12)
    assert c.residual == pytest.approx(p.residual, abs=1e-15)
    assert type(c.in_workspace) is bool and c.in_workspace is p.in_workspace


angle = st.floats(-math.radians(60), math.radians(60))
noise = st.sampled_from([0.0, 1e-9, 1e-6, 1e-4, 1e-3])


@settings(max_examples=300)
@given(st.tuples(angle, angle, angle).map(np.array), noise, st.integers(0, 2**32 - 1),
       st.sampled_from([1e-6, 1e-3, 1e-2]))
def test_compiled_equals_python(q, sigma, seed, tol):
    lengths = ROBOT.inverse_kinematics(q) + np.random.default_rng(seed).normal(0.0, sigma, 4)
    assert_same(*both(lengths, tol))


@pytest.mark.parametrize("q_deg", [(0, 0, 0), (0, 0, 1e-5), (1e-6, -1e-6, 0), (0.01, 0, 0), (30, 30, 30),
                                   (-30, 30, -30), (0, 30, -30), (29.9, -29.9, 0), (10, -5, 20)])
def test_special_poses(q_deg):
    q = np.radians(q_deg)
    assert_same(*both(ROBOT.inverse_kinematics(q)))
    res = ROBOT.forward_kinematics(ROBOT.inverse_kinematics(q))
    assert np.max(np.abs(res.angles - q)) < 1e-9


@pytest.mark.parametrize("lengths", [
    [0.2877, 0.2877, 0.2877, 0.9],     # no branch within tol
    [0.05, 0.05, 0.6, 0.6],            # |cos(theta_2)| > 1
    [0.3, 0.25, 0.31, 0.2],            # inconsistent
    [np.nan, 0.3, 0.3, 0.3], [0.3, np.inf, 0.3, 0.3], [0.3, 0.3, -0.3, 0.3], [0.0, 0.3, 0.3, 0.3],
])
def test_failures_raise_the_python_error(lengths):
    c, p = both(np.array(lengths, dtype=float))
    assert isinstance(p, KinematicsError)
    assert_same(c, p)


def test_other_array_kinds_take_the_python_path():
    l = ROBOT.inverse_kinematics(np.radians([10.0, -5.0, 20.0]))
    ro = l.copy()
    ro.setflags(write=False)
    for x in (ro, l.tolist(), l.astype(np.float32), np.repeat(l, 2)[::2]):
        c, p = both(x, tol=1e-5)
        assert_same(c, p)


def test_warm_up_and_result_arrays_are_independent():
    assert ROBOT.warm_up() is True
    l = ROBOT.inverse_kinematics(np.radians([10.0, -5.0, 20.0]))
    a = ROBOT.forward_kinematics(l)
    b = ROBOT.forward_kinematics(l + 1e-7)
    assert not np.shares_memory(a.angles, b.angles)
    assert a.angles.shape == (3,) and a.dh.shape == (3,) and a.candidates.shape[1] == 3
