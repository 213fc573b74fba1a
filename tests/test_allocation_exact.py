"""Exact (null-space) force allocation against independent references.

References: a Jacobian from finite differences of inverse kinematics under small rotations
``R <- expm([w]x h) R``, its null space from an SVD, brute-force scans of the internal force
lambda, and scipy's trust-region bounded least squares for infeasible torques.

"""

import copy
import dataclasses
import pickle

import numpy as np
import pytest
import reference_allocation
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear
from scipy.spatial.transform import Rotation

from shoulder_opt.actuators import ForceBounds, HydraulicCylinder
from shoulder_opt.allocation import AllocationSpec, AllocationStatus, ForceAllocator
from shoulder_opt.errors import AllocationError
from shoulder_opt.kinematics.robot import HydraulicShoulder

ROBOT = HydraulicShoulder()
LIM = np.pi / 6
CYL = HydraulicCylinder()
LO, HI = CYL.force_bounds.lower, CYL.force_bounds.upper
OBJECTIVES = ["min_norm", "preload", "max_margin", "min_max"]
angles_ws = st.tuples(*[st.floats(-LIM, LIM)] * 3).map(np.array)
torques = st.tuples(*[st.floats(-60, 60)] * 3).map(np.array)


def make(robot=None, solver="nullspace", **spec):
    """An allocator for the problem ``AllocationSpec(**spec)``."""
    return ForceAllocator(robot, AllocationSpec(**spec), solver)


def R_of(angles):
    tx, ty, tz = angles
    return Rotation.from_euler("ZYX", [tz, ty, tx]).as_matrix()


def fd_jacobian(angles, h=1e-6):
    """ldot = J omega by central differences of IK along base-frame rotations."""
    R = R_of(angles)
    cols = []
    for e in np.eye(3):
        lp = ROBOT.inverse_kinematics_from_rotation(Rotation.from_rotvec(h * e).as_matrix() @ R)
        lm = ROBOT.inverse_kinematics_from_rotation(Rotation.from_rotvec(-h * e).as_matrix() @ R)
        cols.append((lp - lm) / (2 * h))
    return np.array(cols).T


def family(J, tau):
    """(f_p, n): least-squares particular solution and SVD null vector of J^T (sum(n) > 0)."""
    fp = np.linalg.lstsq(J.T, tau, rcond=None)[0]
    n = np.linalg.svd(J.T)[2][-1]
    return fp, n * np.sign(n.sum())


def objective_value(obj, f, lo=LO, hi=HI):
    """Value to MINIMISE for each objective (one row per candidate)."""
    f = np.atleast_2d(f)
    if obj in ("min_norm", "preload"):
        return np.einsum("ni,ni->n", f, f)
    if obj == "min_max":
        return np.abs(f).max(axis=1)
    return -np.minimum(f - lo, hi - f).min(axis=1)


def scan(obj, J, tau, preload=None, lo=LO, hi=HI, width=8000.0, num=400001):
    """Brute force over lambda: (best feasible value, feasible forces) or (None, None)."""
    fp, n = family(J, tau)
    lam = np.linspace(-width, width, num)
    F = fp + lam[:, None] * n
    ok = np.all((F >= lo) & (F <= hi), axis=1)
    if preload is not None:
        ok &= F.min(axis=1) >= preload
    if not ok.any():
        return None, None
    v = objective_value(obj, F[ok], lo, hi)
    return v.min(), F[ok]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(angles_ws, torques, st.sampled_from(OBJECTIVES))
def test_torque_bounds_and_optimality_against_brute_force(q, tau, obj):
    preload = 150.0 if obj == "preload" else None
    res = make(objective=obj, preload=preload).solve(q, tau)
    J = fd_jacobian(q)
    f = res.forces
    assert np.all(f >= LO) and np.all(f <= HI)
    best, _ = scan(obj, J, tau, preload)
    if res.status is AllocationStatus.OPTIMAL:
        np.testing.assert_allclose(J.T @ f, tau, atol=1e-6 * (1 + np.abs(f).max()))
        np.testing.assert_allclose(res.torque_error, J.T @ f - tau, atol=1e-6 * (1 + np.abs(f).max()))
        assert best is not None
        mine = objective_value(obj, f)[0]
        # no scanned lambda does better; the scan's best is within its grid resolution
        assert mine <= best + 1e-6 * (1 + abs(best))
        delta = 16000 / 400000  # grid step of the scan
        slack = 4 * delta * (1 + np.linalg.norm(f)) if obj in ("min_norm", "preload") else 2 * delta
        assert mine >= best - slack
        _, n = family(J, tau)
        assert res.internal_force == pytest.approx(n @ f, abs=1e-6 * (1 + np.abs(f).max()))
        np.testing.assert_allclose(res.null_vector, n, atol=1e-6)
    else:
        assert res.status is AllocationStatus.PRELOAD_INFEASIBLE and obj == "preload"
        assert best is None
    assert res.margin == pytest.approx(np.minimum(f - LO, HI - f).min())


@settings(max_examples=25, deadline=None)
@given(angles_ws, torques)
def test_preload_feasibility_decided_like_the_scan(q, tau):
    preload = 900.0
    res = make(objective="preload", preload=preload).solve(q, tau)
    J = fd_jacobian(q)
    fp, n = family(J, tau)
    lam = np.linspace(-8000, 8000, 400001)
    F = fp + lam[:, None] * n
    ok = np.all((F >= LO) & (F <= HI), axis=1)
    best_min = F[ok].min(axis=1).max()  # largest achievable minimum force
    if best_min >= preload + 1.0:
        assert res.status is AllocationStatus.OPTIMAL and res.min_force >= preload - 1e-6
    elif best_min <= preload - 1.0:
        assert res.status is AllocationStatus.PRELOAD_INFEASIBLE
        assert res.min_force == pytest.approx(best_min, abs=0.1)
        np.testing.assert_allclose(J.T @ res.forces, tau, atol=1e-5)


# ---------------------------------------------------------------- workspace boundary
Q_DEG = np.radians([0.0, 30.0, 30.0])  # corner where n_2 = n_4 = 0: three-leg structures without legs 2, 4 singular


def test_boundary_pose_has_vanishing_null_components():
    n = make().solve(Q_DEG, np.zeros(3)).null_vector
    assert abs(n[1]) < 1e-9 and abs(n[3]) < 1e-9
    _, n_ref = family(fd_jacobian(Q_DEG), np.zeros(3))
    np.testing.assert_allclose(n, n_ref, atol=1e-6)


def test_preload_impossible_at_boundary_gives_best_available():
    J = ROBOT.jacobian(Q_DEG)
    f_target = np.array([500.0, -200.0, 500.0, 300.0])  # leg 2 cannot change: its n component is zero
    tau = J.T @ f_target
    res = make(objective="preload", preload=100.0).solve(Q_DEG, tau)
    assert res.status is AllocationStatus.PRELOAD_INFEASIBLE
    assert res.forces[1] == pytest.approx(-200.0, abs=1e-6)
    assert res.min_force == pytest.approx(-200.0, abs=1e-6)
    np.testing.assert_allclose(fd_jacobian(Q_DEG).T @ res.forces, tau, atol=1e-5)
    assert np.all(res.forces >= LO) and np.all(res.forces <= HI)
    # the same torque without a preload requirement is fine
    assert make().solve(Q_DEG, tau).status is AllocationStatus.OPTIMAL


def test_preload_impossible_near_boundary_is_limited_by_the_bounds():
    q = np.radians([0.0, 29.0, 29.0])  # n_2, n_4 small but nonzero: a big lambda would be needed
    J = ROBOT.jacobian(q)
    fp, n = family(fd_jacobian(q), J.T @ np.array([800.0, -600.0, 800.0, 200.0]))
    tau = J.T @ np.array([800.0, -600.0, 800.0, 200.0])
    res = make(objective="preload", preload=200.0).solve(q, tau)
    assert res.status is AllocationStatus.PRELOAD_INFEASIBLE
    lam = np.linspace(-20000, 20000, 800001)
    F = fp + lam[:, None] * n
    ok = np.all((F >= LO) & (F <= HI), axis=1)
    assert res.min_force == pytest.approx(F[ok].min(axis=1).max(), abs=0.2)
    assert np.all(res.forces >= LO) and np.all(res.forces <= HI)
    assert np.min(np.abs(HI - res.forces)) < 1e-6  # some leg saturated: the bounds are what limits it


@pytest.mark.parametrize("obj", OBJECTIVES)
def test_infeasible_torque_minimises_error_within_bounds(obj):
    J = ROBOT.jacobian(Q_DEG)
    tau = J.T @ np.array([500.0, -3000.0, 500.0, 300.0])  # leg 2 beyond its pull bound, cannot be helped
    res = make(objective=obj).solve(Q_DEG, tau)
    assert res.status is AllocationStatus.INFEASIBLE
    f = res.forces
    assert np.all(f >= LO) and np.all(f <= HI)
    ref = lsq_linear(J.T, tau, bounds=(LO, HI), method="trf", tol=1e-12)
    err_ref = np.linalg.norm(J.T @ ref.x - tau)
    assert np.linalg.norm(res.torque_error) == pytest.approx(err_ref, rel=1e-5, abs=1e-8)
    np.testing.assert_allclose(res.torque_error, J.T @ f - tau, atol=1e-9)
    assert np.linalg.norm(res.torque_error) > 1.0


@settings(max_examples=30, deadline=None)
@given(
    st.tuples(*[st.floats(-1.5, 1.5)] * 3).map(np.array),
    st.tuples(*[st.floats(-1e6, 1e6)] * 3).map(np.array),
    st.sampled_from(OBJECTIVES),
)
def test_never_raises_and_never_violates_bounds_on_finite_input(q, tau, obj):
    res = make(objective=obj, preload=50.0).solve(q, tau)
    assert res.status in set(AllocationStatus)
    assert np.all(res.forces >= LO) and np.all(res.forces <= HI)
    if res.status is not AllocationStatus.INFEASIBLE:
        J = ROBOT.jacobian(q)
        np.testing.assert_allclose(J.T @ res.forces, tau, atol=1e-6 * (1 + np.abs(res.forces).max()))


def test_weighted_min_norm_against_scan():
    q, tau = np.radians([10.0, -15.0, 20.0]), np.array([20.0, -10.0, 5.0])
    w = np.array([1.0, 4.0, 0.5, 2.0])
    res = make(weights=w).solve(q, tau)
    fp, n = family(fd_jacobian(q), tau)
    lam = np.linspace(-5000, 5000, 200001)
    F = fp + lam[:, None] * n
    best = F[np.argmin(np.einsum("ni,i,ni->n", F, w, F))]
    np.testing.assert_allclose(res.forces, best, atol=0.1)


def test_plain_force_bounds_and_asymmetric_legs():
    fb = ForceBounds([-100.0, -200.0, -300.0, -400.0], [400.0, 300.0, 200.0, 100.0])
    q, tau = np.radians([5.0, 10.0, -5.0]), np.array([3.0, -4.0, 2.0])
    for obj in OBJECTIVES:
        res = make(actuators=fb, objective=obj, preload=10.0).solve(q, tau)
        assert np.all(res.forces >= fb.lower) and np.all(res.forces <= fb.upper)
        best, _ = scan(obj, fd_jacobian(q), tau, 10.0 if obj == "preload" else None, fb.lower, fb.upper, 2000, 400001)
        if res.status is AllocationStatus.OPTIMAL and obj != "preload":
            assert objective_value(obj, res.forces, fb.lower, fb.upper)[0] <= best + 1e-6


def test_home_pose_preload_spreads_evenly():
    # at home n = (1/2, 1/2, 1/2, 1/2): zero torque with a preload is a pure internal force, all legs equal
    res = make(objective="preload", preload=300.0).solve(np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(res.forces, 300.0, atol=1e-9)
    assert res.internal_force == pytest.approx(600.0)


# ------------------------------------------------------------------ trajectory
def test_continuity_and_force_step_bound_along_a_trajectory():
    t = np.linspace(0, 1, 201)
    qs = np.radians(20) * np.stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t), 0.5 * np.sin(4 * np.pi * t)], 1)
    taus = 15 * np.stack([np.sin(6 * np.pi * t), np.cos(4 * np.pi * t), np.sin(2 * np.pi * t)], 1)
    step = 20.0
    for obj in OBJECTIVES:
        free = make(objective=obj, preload=100.0).solve_batch(qs, taus).forces
        assert np.abs(np.diff(free, axis=0)).max() > 1.5 * step  # without the bound the forces jump
        alloc = make(
            objective=obj, preload=100.0, continuity=1e-3 if obj in ("min_max", "max_margin") else 1.0, max_step=step
        )
        prev, F = None, []
        for q, tau in zip(qs, taus, strict=True):
            res = alloc.solve(q, tau, previous=prev)
            assert res.status in (AllocationStatus.OPTIMAL, AllocationStatus.PRELOAD_INFEASIBLE)
            np.testing.assert_allclose(fd_jacobian(q).T @ res.forces, tau, atol=1e-5)
            prev = res
            F.append(res.forces)
        F = np.array(F)
        assert np.abs(np.diff(F, axis=0)).max() <= step + 1e-6, obj


def test_rate_limited_when_step_bound_impossible():
    alloc = make(objective="preload", preload=100.0, max_step=1.0)
    q = np.radians([10.0, 5.0, 0.0])
    first = alloc.solve(q, np.zeros(3))
    res = alloc.solve(q, np.array([30.0, 0.0, 0.0]), previous=first)  # needs big force changes
    assert res.status is AllocationStatus.RATE_LIMITED
    fp, n = family(fd_jacobian(q), np.array([30.0, 0.0, 0.0]))
    lam = np.linspace(-8000, 8000, 800001)
    F = fp + lam[:, None] * n
    ok = np.all((F >= LO) & (F <= HI), axis=1)
    best_step = np.abs(F[ok] - first.forces).max(axis=1).min()
    assert np.abs(res.forces - first.forces).max() == pytest.approx(best_step, abs=0.05)


def test_continuity_weight_pulls_towards_previous():
    q, tau = np.radians([5.0, -5.0, 10.0]), np.array([5.0, 5.0, -5.0])
    prev = np.array([800.0, 900.0, 700.0, 850.0])
    rho = 2.0
    res = make(continuity=rho).solve(q, tau, previous=prev)
    fp, n = family(fd_jacobian(q), tau)
    lam = np.linspace(-5000, 5000, 400001)
    F = fp + lam[:, None] * n
    cost = 0.5 * np.einsum("ni,ni->n", F, F) + 0.5 * rho * np.einsum("ni,ni->n", F - prev, F - prev)
    np.testing.assert_allclose(res.forces, F[np.argmin(cost)], atol=0.05)


# ---------------------------------------------------------------------- batch
@pytest.mark.parametrize("obj", OBJECTIVES)
def test_batch_equals_per_sample(obj):
    rng = np.random.default_rng(7)
    q = rng.uniform(-LIM, LIM, (300, 3))
    tau = rng.normal(0, 30, (300, 3))
    tau[:5] *= 1e3  # some infeasible samples
    alloc = make(objective=obj, preload=400.0)
    B = alloc.solve_batch(q, tau)
    B2 = alloc.solve_batch_jacobian(ROBOT.jacobian(q), tau)
    for i in range(300):
        r = alloc.solve(q[i], tau[i])
        np.testing.assert_allclose(B.forces[i], r.forces, atol=1e-7)
        np.testing.assert_allclose(B2.forces[i], r.forces, atol=1e-7)
        assert B.statuses[i] is r.status and B2.statuses[i] is r.status
        assert B.status_names[i] == r.status.value and B.near_singular[i] == r.near_singular
        np.testing.assert_allclose(B.torque_error[i], r.torque_error, atol=1e-7)
        np.testing.assert_allclose(B.minor_determinants[i], r.minor_determinants, rtol=1e-12)
    assert (B.status == AllocationStatus.INFEASIBLE.code).sum() >= 5
    assert np.all(B.forces >= LO) and np.all(B.forces <= HI)
    assert B.margin.shape == (300,) and B.torque_error.shape == (300, 3)


# ----------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "call",
    [
        lambda a: a.solve([0, 0, 0], [np.nan, 0, 0]),
        lambda a: a.solve([0, 0, 0], [0, 0]),
        lambda a: a.solve([0, 0], [0, 0, 0]),
        lambda a: a.solve([0, 0, np.inf], [0, 0, 0]),
        lambda a: a.solve([0, 0, 0], [0, 0, 0], previous=[1, 2, 3]),
        lambda a: a.solve([0, 0, 0], "abc"),
        lambda a: a.solve_jacobian(np.zeros((3, 4)), [0, 0, 0]),
        lambda a: a.solve_batch(np.zeros((4, 3)), np.zeros((3, 3))),
        lambda a: a.solve_batch(np.zeros(3), np.zeros(3)),
    ],
)
def test_malformed_per_sample_input_raises(call):
    with pytest.raises(AllocationError):
        call(make())


@pytest.mark.parametrize(
    "kwargs",
    [
        {"objective": "fastest"},
        {"actuators": (5.0, 1.0)},
        {"actuators": "strong"},
        {"singular_tol": -1.0},
        {"weights": [1, 1, 0, 1]},
        {"weights": [1, 1]},
        {"continuity": -1.0},
        {"max_step": 0.0},
        {"preload": np.nan},
        {"preload": -50.0},  # a pull limit is a force bound, not a preload
        {"objective": "preload", "preload": -1e-3},
        {"failed": [4]},
        {"failed": [0, 1, 2, 3]},
        {"failed": {1: np.nan}},
        {"robot": "shoulder"},
        {"constraints": (np.eye(4), np.zeros(4), np.ones(4))},
        {"torque_weight": 1.0},
        {"solver": 3},
        {"torque_weight": [1.0, -1.0, 1.0]},
        {"constraints": (np.ones((1, 3)), [0.0], [1.0])},
        {"failed": "leg"},
    ],
)
def test_bad_settings_raise(kwargs):
    with pytest.raises(AllocationError):
        make(**kwargs)


def test_unknown_objective_message_lists_choices():
    with pytest.raises(AllocationError, match="min_norm, preload, max_margin, min_max"):
        make(objective="cheapest")


# ------------------------------------------------------------ failed actuators
@settings(max_examples=20, deadline=None)
@given(angles_ws, torques, st.integers(0, 3), st.sampled_from([None, 250.0, -400.0]))
def test_failed_actuator_uses_remaining_three(q, tau, leg, locked):
    failed = {leg: locked}
    res = make(failed=failed).solve(q, tau)
    J = fd_jacobian(q)
    fixed = 0.0 if locked is None else locked
    assert res.forces[leg] == fixed
    work = [i for i in range(4) if i != leg]
    Jw = J[work]
    inv_cond = np.linalg.svd(Jw, compute_uv=False)
    inv_cond = inv_cond[-1] / inv_cond[0]
    assert res.near_singular == (inv_cond < 1e-3) or abs(inv_cond - 1e-3) < 1e-5
    if inv_cond > 1e-2:
        unique = np.linalg.solve(Jw.T, tau - J[leg] * fixed)
        if np.all(unique >= LO[work]) and np.all(unique <= HI[work]):
            assert res.status is AllocationStatus.OPTIMAL
            np.testing.assert_allclose(res.forces[work], unique, rtol=1e-4, atol=1e-3)
        else:
            assert res.status is AllocationStatus.INFEASIBLE
    assert np.all(res.forces[work] >= LO[work]) and np.all(res.forces[work] <= HI[work])


def test_failed_actuator_near_singular_three_leg_structure_is_reported():
    J = ROBOT.jacobian(Q_DEG)
    res0 = make().solve(Q_DEG, np.zeros(3))
    assert abs(res0.minor_determinants[1]) < 1e-12  # DM_2 = 0: without leg 2 the mechanism is singular
    tau = J.T @ np.array([400.0, 0.0, 300.0, 200.0])  # producible without leg 2
    res = make(failed=[1]).solve(Q_DEG, tau)
    assert res.near_singular
    assert res.forces[1] == 0.0
    np.testing.assert_allclose(J.T @ res.forces, tau, atol=1e-6)
    # a torque the singular three-leg structure cannot make
    tau2 = J.T @ np.array([400.0, 300.0, 300.0, 200.0])
    res2 = make(failed=[1]).solve(Q_DEG, tau2)
    assert res2.status is AllocationStatus.INFEASIBLE and res2.near_singular
    ref = lsq_linear(J[[0, 2, 3]].T, tau2, bounds=(LO[:3], HI[:3]), method="trf", tol=1e-12)
    assert np.linalg.norm(res2.torque_error) == pytest.approx(np.linalg.norm(J[[0, 2, 3]].T @ ref.x - tau2), rel=1e-5)
    # well away from the boundary the same failure is harmless
    assert not make(failed=[1]).solve(np.zeros(3), np.zeros(3)).near_singular


def test_failed_actuator_out_of_bounds_is_infeasible_with_least_error():
    q = np.radians([10.0, -10.0, 5.0])
    J = ROBOT.jacobian(q)
    tau = np.array([300.0, -200.0, 100.0])
    res = make(failed={3: 100.0}).solve(q, tau)
    assert res.status is AllocationStatus.INFEASIBLE and res.forces[3] == 100.0
    ref = lsq_linear(J[:3].T, tau - J[3] * 100.0, bounds=(LO[:3], HI[:3]), method="trf", tol=1e-12)
    assert np.linalg.norm(res.torque_error) == pytest.approx(
        np.linalg.norm(J[:3].T @ ref.x - (tau - J[3] * 100.0)), rel=1e-5
    )
    assert res.margin >= 0


# ------------------------------------------------------- against scipy's optimisers
@settings(max_examples=30, deadline=None)
@given(angles_ws, torques, st.sampled_from(["min_norm", "preload", "min_max", "max_margin"]))
def test_kernel_against_scipy_optimisers(q, tau, obj):
    J = ROBOT.jacobian(q)
    res = make(objective=obj, preload=150.0 if obj == "preload" else None).solve_jacobian(J, tau)
    f = res.forces
    if obj in ("min_norm", "preload"):
        ref = reference_allocation.min_norm(J, tau, LO, HI, preload=150.0 if obj == "preload" else None)
        if ref is None:  # infeasible (by the LP): the preload is relaxed, or the torque cannot be made
            assert res.status in (AllocationStatus.PRELOAD_INFEASIBLE, AllocationStatus.INFEASIBLE)
            return
        assert res.status is AllocationStatus.OPTIMAL
        np.testing.assert_allclose(f, ref, atol=1e-3 * (1 + np.abs(ref).max()))
        return
    ref = (reference_allocation.min_max_value if obj == "min_max" else reference_allocation.max_margin_value)(
        J, tau, LO, HI
    )
    assert ref is not None and res.status is AllocationStatus.OPTIMAL
    mine = np.abs(f).max() if obj == "min_max" else np.minimum(f - LO, HI - f).min()
    assert mine == pytest.approx(ref, abs=1e-6 * (1 + abs(ref)))
    np.testing.assert_allclose(J.T @ f, tau, atol=1e-8 * (1 + np.abs(f).max()))


@pytest.mark.parametrize("failed", [None, [1]])
def test_torque_beyond_any_force_is_infeasible_not_optimal(failed):
    """A finite torque so large that the unconstrained forces overflow (1e308 N m) cannot be produced:
    the status says infeasible and the forces are finite and within the bounds (reported optimal
    with NaN forces before), with four legs and with a failed one."""
    alloc = ForceAllocator(spec=AllocationSpec(failed=failed))
    for tau in ([1e308, 0.0, 0.0], [1e200, -1e200, 3.0]):
        res = alloc.solve(np.zeros(3), tau)
        assert res.status is AllocationStatus.INFEASIBLE and not res.torque_produced
        assert np.all(np.isfinite(res.forces))
        assert np.all(res.forces >= alloc.bounds.lower - 1e-9) and np.all(res.forces <= alloc.bounds.upper + 1e-9)
    batch = ForceAllocator().solve_batch(np.zeros((2, 3)), np.array([[1e308, 0.0, 0.0], [1.0, 2.0, 3.0]]))
    assert batch.status_names.tolist() == ["infeasible", "optimal"] and np.all(np.isfinite(batch.forces))


def test_result_is_frozen_and_read_only_also_after_pickle_and_copy():
    res = ForceAllocator(ROBOT).solve(np.radians([10.0, -5.0, 20.0]), [5.0, -3.0, 2.0])
    for r in (res, pickle.loads(pickle.dumps(res)), copy.deepcopy(res), copy.copy(res)):
        assert r.status is res.status and r.solver == res.solver
        np.testing.assert_array_equal(r.data, res.data)
        for arr in (r.data, r.forces, r.torque_error, r.null_vector):
            assert not arr.flags.writeable
            with pytest.raises(ValueError):
                arr[0] = 1.0
        with pytest.raises(dataclasses.FrozenInstanceError):
            r.status = AllocationStatus.INFEASIBLE  # type: ignore[misc]
    # the torque the stored forces produce is the one asked for (the buffer was not shuffled)
    np.testing.assert_allclose(ROBOT.jacobian(np.radians([10.0, -5.0, 20.0])).T @ res.forces, [5, -3, 2], atol=1e-9)


def test_chamber_pressures_refuse_text_and_misshapen_forces():
    alloc = ForceAllocator(ROBOT, AllocationSpec())
    for bad in (["a"] * 4, np.zeros(3), np.zeros((2, 2, 4))):
        with pytest.raises(AllocationError, match="forces"):
            alloc.chamber_pressures(bad)
    piston, rod = alloc.chamber_pressures(np.array([100.0, -100.0, 0.0, 50.0]))
    assert piston.shape == rod.shape == (4,)
