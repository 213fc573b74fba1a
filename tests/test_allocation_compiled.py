"""The compiled (numba) exact path against the pure-Python exact path, and its input handling.

The two are independent implementations of the same maths (one on Python floats, one in numba
on arrays); they must give the same forces and statuses on every case, including the relaxed
ones (preload infeasible, rate limited) and those the kernels hand back (infeasible torque,
rank-deficient J). The references of the maths itself are in ``test_allocation_exact.py``.
"""

import pickle

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from shoulder_opt.actuators import ForceBounds
from shoulder_opt.allocation import AllocationResult, AllocationStatus, ForceAllocator, _compiled
from shoulder_opt.errors import AllocationError
from shoulder_opt.kinematics.robot import HydraulicShoulder

ROBOT = HydraulicShoulder()
LIM = ROBOT.geometry.workspace_limit
OBJECTIVES = ["min_norm", "preload", "max_margin", "min_max"]

needs_kernels = pytest.mark.skipif(not _compiled.available(), reason=f"compiled kernels unavailable: {_compiled.unavailable_reason()}")
pytestmark = needs_kernels

vec3 = st.tuples(*[st.floats(-1.0, 1.0)] * 3).map(np.array)
settings_kw = dict(objective=st.sampled_from(OBJECTIVES), preload=st.sampled_from([None, 50.0, 400.0, 2500.0]),
                   continuity=st.sampled_from([0.0, 1e-3, 1.0]), max_step=st.sampled_from([None, 2.0, 50.0]),
                   weights=st.sampled_from([None, (1.0, 2.0, 0.5, 1.0)]))


def pair(**kw):
    compiled, python = ForceAllocator(compiled=True, **kw), ForceAllocator(compiled=False, **kw)
    assert compiled.compiled and not python.compiled
    return compiled, python


def assert_same(a: AllocationResult, b: AllocationResult, scale: float = 1.0):
    assert a.status is b.status
    tol = 1e-9 * (1.0 + scale)
    np.testing.assert_allclose(a.forces, b.forces, rtol=0, atol=tol)
    np.testing.assert_allclose(a.torque_error, b.torque_error, rtol=0, atol=tol)
    np.testing.assert_allclose(a.null_vector, b.null_vector, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.minor_determinants, b.minor_determinants, rtol=1e-12, atol=0)
    for name in ("internal_force", "margin", "min_force"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), rel=0, abs=tol), name
    assert a.near_singular is b.near_singular
    assert a.solver == b.solver == "nullspace"


@settings(max_examples=150)
@given(st.fixed_dictionaries(settings_kw), vec3, vec3, st.floats(1.0, 400.0), st.booleans(),
       st.tuples(*[st.floats(-3000.0, 6000.0)] * 4).map(np.array))
def test_compiled_equals_python_over_the_workspace(kw, q, tau_dir, tau_scale, with_prev, prev):
    compiled, python = pair(**kw)
    angles, tau = q * LIM, tau_dir * tau_scale
    previous = prev if with_prev else None
    a = compiled.solve(angles, tau, previous=previous)
    b = python.solve(angles, tau, previous=previous)
    assert_same(a, b, scale=float(np.abs(b.forces).max()))
    J = ROBOT.jacobian(angles)
    assert_same(compiled.solve_jacobian(J, tau, previous=previous), b, scale=float(np.abs(b.forces).max()))


@pytest.mark.parametrize("obj", OBJECTIVES)
def test_every_status_is_reached_and_agrees(obj):
    """A sweep that produces optimal, preload-infeasible, rate-limited and infeasible samples."""
    rng = np.random.default_rng(5)
    seen = set()
    for max_step in (None, 40.0):  # a step bound that is hit takes precedence over the preload
        compiled, python = pair(objective=obj, preload=300.0, continuity=1e-3, max_step=max_step)
        prev_c = prev_p = None
        for _ in range(400):
            q = rng.uniform(-LIM, LIM, 3)
            tau = rng.normal(0.0, 120.0, 3)
            a = compiled.solve(q, tau, previous=prev_c)
            b = python.solve(q, tau, previous=prev_p)
            assert_same(a, b, scale=float(np.abs(b.forces).max()))
            seen.add(a.status)
            prev_c, prev_p = a, b
    assert {AllocationStatus.OPTIMAL, AllocationStatus.PRELOAD_INFEASIBLE, AllocationStatus.RATE_LIMITED,
            AllocationStatus.INFEASIBLE} <= seen


@pytest.mark.parametrize("obj", OBJECTIVES)
def test_batch_compiled_equals_numpy_batch_and_per_call(obj):
    rng = np.random.default_rng(11)
    q = rng.uniform(-LIM, LIM, (400, 3))
    tau = rng.normal(0.0, 80.0, (400, 3))  # some infeasible: the kernels hand them back
    compiled, python = pair(objective=obj, preload=200.0)
    bc, bp = compiled.solve_batch(q, tau), python.solve_batch(q, tau)
    assert not bc.all_optimal and set(bc.status) >= {"optimal", "infeasible"}
    np.testing.assert_array_equal(bc.status, bp.status)
    for name in ("forces", "torque_error", "internal_force", "margin", "min_force", "null_vectors"):
        np.testing.assert_allclose(getattr(bc, name), getattr(bp, name), rtol=0, atol=1e-7, err_msg=name)
    J = ROBOT.jacobian(q)
    bj = compiled.solve_batch_jacobian(J, tau)
    np.testing.assert_allclose(bj.forces, bc.forces, rtol=0, atol=1e-9)
    for i in range(0, 400, 37):
        one = compiled.solve(q[i], tau[i])
        assert one.status.value == bc.status[i]
        np.testing.assert_allclose(one.forces, bc.forces[i], rtol=0, atol=1e-9)


def test_rank_deficient_jacobian_is_handed_back():
    J = np.zeros((4, 3))
    compiled, python = pair()
    a, b = compiled.solve_jacobian(J, np.array([1.0, 0.0, 0.0])), python.solve_jacobian(J, np.array([1.0, 0.0, 0.0]))
    assert a.status is b.status is AllocationStatus.INFEASIBLE
    np.testing.assert_array_equal(a.forces, b.forces)
    assert np.all(np.isnan(a.null_vector)) and np.isnan(a.internal_force)
    batch = compiled.solve_batch_jacobian(np.zeros((3, 4, 3)), np.ones((3, 3)))
    assert list(batch.status) == ["infeasible"] * 3


def test_plain_force_bounds_agree():
    fb = ForceBounds(lower=[-500.0, -800.0, -300.0, -900.0], upper=[900.0, 1200.0, 700.0, 1500.0])
    rng = np.random.default_rng(2)
    for obj in OBJECTIVES:
        compiled, python = pair(actuators=fb, objective=obj, preload=20.0)
        for _ in range(50):
            q, tau = rng.uniform(-LIM, LIM, 3), rng.normal(0.0, 30.0, 3)
            assert_same(compiled.solve(q, tau), python.solve(q, tau), scale=1500.0)


def test_failed_actuators_use_the_python_three_leg_path():
    alloc = ForceAllocator(failed=[2], compiled=True)
    assert not alloc.compiled
    res = alloc.solve(np.zeros(3), np.array([1.0, 2.0, 0.5]))
    assert res.forces[2] == 0.0 and res.status is AllocationStatus.OPTIMAL


# ------------------------------------------------------------------ input through the fast path
GOOD_Q, GOOD_TAU = np.array([0.1, -0.2, 0.05]), np.array([5.0, -3.0, 2.0])


@pytest.mark.parametrize("convert", [
    lambda x: x.astype(np.float32), lambda x: x.tolist(), lambda x: tuple(x), lambda x: np.asfortranarray(x),
    lambda x: np.repeat(x, 2, axis=0)[::2], lambda x: _readonly(x), lambda x: np.round(x * 1000).astype(int),
], ids=["float32", "list", "tuple", "fortran", "strided", "readonly", "int"])
def test_other_input_types_give_the_same_answer(convert):
    """Whatever the fast path does not take goes through the checked path: same answers."""
    compiled, python = pair(objective="preload", continuity=1.0)
    q, tau, J = convert(GOOD_Q), convert(GOOD_TAU), convert(ROBOT.jacobian(GOOD_Q))
    prev = convert(np.array([100.0, 200.0, 300.0, 400.0]))
    for args in ((q, tau), (q, tau, prev)):
        assert_same(compiled.solve(*args), python.solve(*args), scale=1000.0)
    for args in ((J, tau), (J, tau, prev)):
        assert_same(compiled.solve_jacobian(*args), python.solve_jacobian(*args), scale=1000.0)


def _readonly(x):
    y = np.array(x)
    y.setflags(write=False)
    return y


def test_non_contiguous_jacobian():
    compiled, python = pair()
    J = np.ascontiguousarray(ROBOT.jacobian(GOOD_Q).T).T  # Fortran order
    assert not J.flags.c_contiguous
    assert_same(compiled.solve_jacobian(J, GOOD_TAU), python.solve_jacobian(J, GOOD_TAU), scale=1000.0)


@pytest.mark.parametrize("call", [
    lambda a: a.solve(GOOD_Q, np.array([np.nan, 0.0, 0.0])),
    lambda a: a.solve(np.array([np.inf, 0.0, 0.0]), GOOD_TAU),
    lambda a: a.solve(GOOD_Q, np.zeros(4)),
    lambda a: a.solve(np.zeros(2), GOOD_TAU),
    lambda a: a.solve(GOOD_Q, GOOD_TAU, previous=np.array([np.inf, 0.0, 0.0, 0.0])),
    lambda a: a.solve(GOOD_Q, GOOD_TAU, previous=np.zeros(3)),
    lambda a: a.solve_jacobian(np.zeros((3, 4)), GOOD_TAU),
    lambda a: a.solve_jacobian(np.full((4, 3), np.nan), GOOD_TAU),
    lambda a: a.solve_jacobian(ROBOT.jacobian(GOOD_Q), np.array([0.0, np.inf, 0.0])),
    lambda a: a.solve_jacobian(np.zeros((4, 3, 1)), GOOD_TAU),
    lambda a: a.solve(np.array(["a", "b", "c"]), GOOD_TAU),
], ids=["nan-torque", "inf-angle", "torque-4", "angles-2", "inf-previous", "previous-3", "J-3x4", "nan-J",
        "inf-torque-J", "J-3d", "str-angles"])
def test_bad_input_raises_the_same_error_on_both_paths(call):
    compiled, python = pair()
    with pytest.raises(AllocationError) as exc_c:
        call(compiled)
    with pytest.raises(AllocationError) as exc_p:
        call(python)
    assert str(exc_c.value) == str(exc_p.value)


def test_nan_previous_means_no_previous_on_both_paths():
    compiled, python = pair(continuity=1.0, max_step=1.0)
    prev = np.array([np.nan, 1.0, 2.0, 3.0])
    a = compiled.solve(GOOD_Q, GOOD_TAU, previous=prev)
    assert_same(a, python.solve(GOOD_Q, GOOD_TAU, previous=prev), scale=1000.0)
    assert_same(a, compiled.solve(GOOD_Q, GOOD_TAU), scale=1000.0)


def test_compiled_option_is_validated(monkeypatch):
    with pytest.raises(AllocationError, match="compiled must be True, False or None"):
        ForceAllocator(compiled="yes")
    with pytest.raises(AllocationError, match="exact 'nullspace' path"):
        ForceAllocator(solver="osqp", compiled=True)
    monkeypatch.setattr(_compiled, "load", lambda: None)
    monkeypatch.setattr(_compiled, "unavailable_reason", lambda: "numba is not installed (test)")
    with pytest.raises(AllocationError, match="numba is not installed"):
        ForceAllocator(compiled=True)
    assert not ForceAllocator().compiled  # the default falls back quietly


def test_result_is_immutable_picklable_and_consistent():
    res = ForceAllocator(compiled=True).solve(GOOD_Q, GOOD_TAU)
    with pytest.raises(AttributeError, match="immutable"):
        res.status = AllocationStatus.INFEASIBLE
    with pytest.raises(AttributeError):
        res.new_field = 1
    back = pickle.loads(pickle.dumps(res))
    assert_same(back, res)
    assert back.solve_time == res.solve_time and back.iterations == 0
    assert "optimal" in repr(res) and "forces=" in repr(res)
    # the public constructor builds the same thing from fields
    again = AllocationResult(res.forces, res.status, res.internal_force, res.torque_error, res.margin, res.min_force,
                             res.null_vector, res.minor_determinants, res.near_singular, res.solve_time, res.solver)
    assert_same(again, res)
    J = ROBOT.jacobian(GOOD_Q)
    np.testing.assert_allclose(J.T @ res.forces - GOOD_TAU, res.torque_error, atol=1e-12)
    assert res.internal_force == pytest.approx(res.null_vector @ res.forces, abs=1e-12)


def test_allocator_pickles_with_its_path():
    for compiled in (True, False):
        alloc = ForceAllocator(objective="max_margin", preload=50.0, compiled=compiled)
        back = pickle.loads(pickle.dumps(alloc))
        assert back.compiled is compiled
        assert_same(back.solve(GOOD_Q, GOOD_TAU), alloc.solve(GOOD_Q, GOOD_TAU), scale=1000.0)

