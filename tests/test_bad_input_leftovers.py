"""Leftover API-review findings, each checked against an independent reference: force bounds and
pressures against hand formulae, rotations against their defining properties (orthonormal, the
axis fixed) and ``sin`` / ``cos`` of the angle, null vectors against the unscaled Jacobian's,
immutability by trying to write, physical ranges by constructing at and past their ends."""

from __future__ import annotations

import copy
import math
import pickle

import numpy as np
import pytest
import scipy.sparse as sp

from shoulder_opt import HydraulicShoulder, ShoulderGeometry, so3
from shoulder_opt.actuators import DIAMETER_RANGE, FLOW_RANGE, PRESSURE_RANGE, ForceBounds, HydraulicCylinder
from shoulder_opt.allocation import AllocationSpec, build_allocation_qp
from shoulder_opt.errors import AllocationError, GeometryError, InputError
from shoulder_opt.geometry import LENGTH_RANGE, STROKE_MAX
from shoulder_opt.kinematics import (
    conditioning_from_jacobian,
    minor_determinants_from_jacobian,
    null_vector_from_jacobian,
)
from shoulder_opt.qp import QPStatus, QuadraticProgram, available_solvers, make_solver

ROBOT = HydraulicShoulder()
ANGLES = np.array([0.1, -0.05, 0.2])
J = ROBOT.jacobian(ANGLES)


# ------------------------------------------------------------------ 1. ForceBounds, pressures
FB = ForceBounds(-10.0, [10.0, 20.0, 30.0, 40.0])


@pytest.mark.parametrize(
    "forces, match",
    [
        (np.zeros(3), r"forces must have shape \(4,\) or \(N, 4\) \[N\], got shape \(3,\)"),
        (np.zeros((2, 3)), r"shape \(4,\) or \(N, 4\) \[N\], got shape \(2, 3\)"),
        (np.zeros((2, 2, 4)), r"shape \(4,\) or \(N, 4\) \[N\], got shape \(2, 2, 4\)"),
        ([0.0, np.nan, 0.0, 0.0], r"forces must be finite \[N\]"),
        ([0.0, 0.0, np.inf, 0.0], r"forces must be finite \[N\]"),
        ("abcd", r"forces must be a real numeric array"),
    ],
)
def test_force_bounds_contains_and_margin_refuse_bad_forces(forces, match):
    """Wrong shapes gave raw numpy broadcast errors, or (2, 2, 4) an answer of shape (2, 2); NaN
    forces were 'not contained' with a NaN margin."""
    with pytest.raises(AllocationError, match=match):
        FB.contains(forces)
    with pytest.raises(AllocationError, match=match):
        FB.margin(forces)


@pytest.mark.parametrize(
    "tol, match", [(-1.0, r"tol must be >= 0 \[N\]"), (np.nan, "tol must be finite"), ("x", "real")]
)
def test_force_bounds_contains_refuses_a_bad_tolerance(tol, match):
    """A negative tol shrank the box, a NaN one made everything 'not contained'."""
    with pytest.raises(AllocationError, match=match):
        FB.contains(np.zeros(4), tol=tol)


def test_force_bounds_contains_and_margin_by_hand():
    f = np.array([[0.0, 0.0, 0.0, 0.0], [-10.5, 0.0, 0.0, 0.0], [0.0, 20.0, 0.0, 41.0]])
    assert FB.contains(f[0]) is True and FB.contains(f[1]) is False and FB.contains(f[1], tol=0.5) is True
    assert FB.contains(f).tolist() == [True, False, False]
    np.testing.assert_allclose(FB.margin(f), [10.0, -0.5, -1.0])  # min_i min(f - lo, hi - f)
    assert isinstance(FB.margin(f[0]), float) and FB.margin(f[0]) == 10.0


def test_force_bounds_equality_and_hash_are_by_value():
    """``==`` raised numpy's 'truth value of an array is ambiguous', hash() a TypeError."""
    same = ForceBounds([-10.0] * 4, np.array([10, 20, 30, 40]))
    assert FB == same and not FB != same and hash(FB) == hash(same)
    assert FB != ForceBounds(-10.0, 40.0) and FB != "bounds"
    assert ForceBounds(0.0, 1.0) == ForceBounds(-0.0, 1.0) and hash(ForceBounds(0.0, 1.0)) == hash(
        ForceBounds(-0.0, 1.0)
    )
    assert len({FB, same, HydraulicCylinder().force_bounds, HydraulicCylinder().force_bounds}) == 2


def test_force_bounds_copies_stay_read_only():
    for other in (pickle.loads(pickle.dumps(FB)), copy.deepcopy(FB), copy.copy(FB)):
        assert other == FB and not other.lower.flags.writeable and not other.upper.flags.writeable


def test_force_from_pressures_checks_shapes_and_values():
    c = HydraulicCylinder()
    pA, pB = np.array([7e6, 2e5, 3e6]), np.array([2e5, 7e6, 1e6])
    np.testing.assert_allclose(c.force_from_pressures(pA, pB), pA * c.piston_area - pB * c.annulus_area)
    np.testing.assert_allclose(c.force_from_pressures(pA, 2e5), pA * c.piston_area - 2e5 * c.annulus_area)
    assert c.force_from_pressures(7e6, 2e5) == pytest.approx(c.max_push_force, rel=1e-12)
    with pytest.raises(AllocationError, match=r"same shape.*\(3,\) and \(4,\)"):
        c.force_from_pressures(pA, np.zeros(4))  # was a raw broadcast error
    with pytest.raises(AllocationError, match=r"same shape.*\(3,\) and \(3, 1\)"):
        c.force_from_pressures(pA, pB[:, None])  # was broadcast to (3, 3)
    with pytest.raises(AllocationError, match="finite"):
        c.force_from_pressures(np.nan, 1.0)  # was NaN
    with pytest.raises(AllocationError, match="real numeric"):
        c.force_from_pressures("a", 1.0)
    with pytest.raises(AllocationError, match="overflows"):
        HydraulicCylinder(bore_diameter=10.0, rod_diameter=0.0).force_from_pressures(1e307, 0.0)


# --------------------------------------------------------------- 3. physical ranges
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(bore_diameter=1e-200, rod_diameter=0.0), r"bore_diameter must lie in \[1e-05, 10\] \[m\]"),
        (dict(bore_diameter=11.0), r"bore_diameter must lie in \[1e-05, 10\]"),
        (dict(rod_diameter=1e-300), r"rod_diameter must be 0 or lie in \[1e-05, 10\]"),
        (dict(supply_pressure=1e12), r"supply_pressure must lie in \[1000, 1e\+09\] \[Pa\]"),
        (dict(supply_pressure=10.0, tank_pressure=0.0), r"supply_pressure must lie in"),
        (dict(rated_flow=1e-300), r"rated_flow must lie in \[1e-09, 10\] \[m\^3/s\]"),
        (dict(rated_flow=1e3), r"rated_flow must lie in"),
    ],
)
def test_cylinder_outside_its_physical_range_is_refused(kwargs, match):
    """A 1e-200 m bore raised a raw ZeroDivisionError (an annulus area of 0)."""
    with pytest.raises(GeometryError, match=match):
        HydraulicCylinder(**kwargs)


def test_cylinder_at_the_ends_of_its_ranges_is_finite():
    for bore in DIAMETER_RANGE:
        for supply in PRESSURE_RANGE:
            for flow in FLOW_RANGE:
                c = HydraulicCylinder(bore, 0.0, supply, 0.0, flow)
                values = (c.max_push_force, c.max_pull_force, *c.velocity_bounds)
                assert all(math.isfinite(v) and v != 0.0 for v in values)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(lb=1e200), r"lb must be a length in \[1e-06, 1000\] \[m\]"),  # was a raw OverflowError
        (dict(lb=1e-300), r"lb must be a length in \[1e-06, 1000\]"),  # was a zero / NaN Jacobian
        (dict(lp=2e3), r"lp must be a length in"),
        (dict(ld=1e-7), r"ld must be a length in"),
        (dict(stroke_max=1e5), r"stroke_max <= 10000 \[m\]"),
    ],
)
def test_geometry_outside_its_physical_range_is_refused(kwargs, match):
    with pytest.raises(GeometryError, match=match):
        ShoulderGeometry(**kwargs)


@pytest.mark.parametrize("lb", LENGTH_RANGE)
@pytest.mark.parametrize("lp", LENGTH_RANGE)
@pytest.mark.parametrize("ld", LENGTH_RANGE)
def test_geometry_at_the_corners_of_its_range_gives_finite_kinematics(lb, lp, ld):
    robot = HydraulicShoulder(ShoulderGeometry(lb=lb, lp=lp, ld=ld, lk=0.5 * lp, stroke_max=STROKE_MAX))
    state = robot.legs(ANGLES)
    DM, n, cond = robot.minor_determinants(ANGLES), robot.null_vector(ANGLES), robot.conditioning(ANGLES)
    for arr in (state.lengths, state.J, DM, n, cond.sigma_min, cond.det_JtJ):
        assert np.all(np.isfinite(arr)) and np.any(arr != 0.0)
    # these corners are ill-conditioned mechanisms (condition numbers up to ~1e9): a loose residual
    assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-12)
    assert np.abs(state.J.T @ n).max() <= 1e-6 * np.abs(state.J).max()


def test_design_search_box_lies_inside_the_ranges():
    from shoulder_opt.studies.design import DEFAULT_BOUNDS

    lo, hi = LENGTH_RANGE
    for name in ("lb", "lp", "ld"):
        assert lo <= getattr(DEFAULT_BOUNDS, name)[0] <= getattr(DEFAULT_BOUNDS, name)[1] <= hi
    for name in ("bore", "rod"):
        assert DIAMETER_RANGE[0] <= getattr(DEFAULT_BOUNDS, name)[0] <= getattr(DEFAULT_BOUNDS, name)[1]


# -------------------------------------------------------------------- 4. so3.exp
@pytest.mark.parametrize("e", [100, 200, 300, 329])
@pytest.mark.parametrize("axis", [(0.6, 0.8, 0.0), (0.0, -0.8, 0.6), (0.8, 0.0, -0.6)])
def test_exp_of_a_huge_rotation_vector_is_the_rotation_about_its_axis(e, axis):
    """Up to the bound (1e100 rad) Rodrigues' formula is exact: R is the rotation by ``t`` about
    the unit axis, J_l ~ n n^T (sin t / t and (1 - cos t) / t ~ 0). ``|w| = 5 2^e`` exactly."""
    n = np.array(axis)
    t = 5.0 * 2.0**e
    w = n * t  # (3, 4, 0) 2^e and permutations: exact
    R = so3.exp(w)
    K = so3.hat(n)
    expected = np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * K @ K  # Rodrigues on the unit axis
    np.testing.assert_allclose(R, expected, atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    R2, Jl = so3.exp_and_left_jacobian(w)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(Jl, np.outer(n, n), atol=1e-12)
    np.testing.assert_allclose(so3.left_jacobian(w), Jl, atol=0)


@pytest.mark.parametrize("norm", [1.1e100, 5.6e102, 1.3e154, 1.7e308])
def test_exp_refuses_a_norm_beyond_its_bound(norm):
    """exp of |w| ~ 1.3e154 was NaN (|w|^2 overflows), J_l the identity from ~5.6e102 on (|w|^3
    overflows): beyond 1e100 rad, where the angle modulo 2 pi has long lost every digit, the
    public exponentials refuse the vector, naming the bound (rows of a batch by their index)."""
    w = np.array([0.6, -0.8, 0.0]) * norm
    with pytest.raises(InputError, match="norm of at most 1e.100 rad"):
        so3.exp(w)
    with pytest.raises(InputError, match=r"\(row 1\)"):
        so3.exp_and_left_jacobian(np.array([[0.3, -0.2, 0.1], w]))
    with pytest.raises(InputError, match="norm of at most"):
        so3.left_jacobian(w)


@pytest.mark.parametrize("bad", [[np.nan, 0.0, 0.0], [np.inf, 0.0, 0.0], [[0.0, 0.0, 0.0], [0.0, -np.inf, 0.0]]])
def test_exp_refuses_non_finite_vectors(bad):
    with pytest.raises(InputError, match="rotation_vector must be finite"):
        so3.exp(bad)
    with pytest.raises(InputError, match="rotation_vector must be finite"):
        so3.exp_and_left_jacobian(bad)


# ----------------------------------------------------- 5. Jacobian helpers at any scale
@pytest.mark.parametrize("scale", [1e-300, 1e-200, 1e-100, 1e100, 1e200, 1e300])
def test_null_vector_is_scale_free(scale):
    """A full-rank J scaled by 1e200 (or 1e-200) gave NaN: its minors overflowed (underflowed)."""
    n = null_vector_from_jacobian(J)
    np.testing.assert_allclose(null_vector_from_jacobian(J * scale), n, atol=1e-15)
    np.testing.assert_allclose(null_vector_from_jacobian(np.stack([J * scale, J])), [n, n], atol=1e-15)


def test_null_vector_of_a_rank_deficient_jacobian_is_refused():
    with pytest.raises(InputError, match=r"J has rank below 3.*no unique unit null vector"):
        null_vector_from_jacobian(np.zeros((4, 3)))
    with pytest.raises(InputError, match=r"rank below 3 \(sample 1 of 2\)"):
        null_vector_from_jacobian(np.stack([J, np.ones((4, 3))]))


def test_minor_determinants_scale_as_the_cube_or_are_refused():
    DM = minor_determinants_from_jacobian(J)
    np.testing.assert_array_equal(DM, ROBOT.minor_determinants(ANGLES))
    for scale in (2.0**300, 2.0**-300):  # powers of two: exact
        np.testing.assert_array_equal(minor_determinants_from_jacobian(J * scale), DM * scale**3)
    for scale in (1e150, 1e200):  # the minors (~1e450) exceed float64: were NaN / inf
        with pytest.raises(InputError, match=r"J too large: its minor determinants exceed float64"):
            minor_determinants_from_jacobian(J * scale)


def test_conditioning_of_a_huge_jacobian_is_refused_not_inf():
    ref = conditioning_from_jacobian(J)
    for scale in (1e-100, 1e40):
        c = conditioning_from_jacobian(J * scale)
        assert c.condition_number == pytest.approx(ref.condition_number, rel=1e-12)
        assert c.det_JtJ == pytest.approx(ref.det_JtJ * scale**6, rel=1e-12)
    with pytest.raises(InputError, match=r"J too large \(sample 1 of 2\): det\(J\^T J\)"):
        conditioning_from_jacobian(np.stack([J, J * 1e100]))  # det(J^T J) was inf


# -------------------------------------------------------- 2. sparse problems are values
def _sparse_problem() -> QuadraticProgram:
    return QuadraticProgram(
        sp.csc_matrix(np.diag([2.0, 1.0, 3.0])),
        np.ones(3),
        A=sp.csc_matrix(np.ones((1, 3))),
        b=[1.0],
        C=sp.csc_matrix(np.eye(3)),
        l=-np.ones(3),
        u=np.ones(3),
    )


def test_sparse_matrices_of_a_problem_are_read_only():
    """Their data was writable (the problem changed under a solver's handle), dense ones not."""
    prob = _sparse_problem()
    for other in (prob, pickle.loads(pickle.dumps(prob)), copy.deepcopy(prob), prob.replace(q=np.zeros(3))):
        for M in (other.P, other.A, other.C):
            for arr in (M.data, M.indices, M.indptr):
                assert not arr.flags.writeable
                with pytest.raises(ValueError, match="read-only"):
                    arr[0] = 0
        assert not other.q.flags.writeable
    dense = pickle.loads(pickle.dumps(prob.to_dense()))  # a pickled dense array came back writable
    assert not dense.P.flags.writeable and not dense.q.flags.writeable


@pytest.mark.parametrize("solver", available_solvers())
def test_every_backend_solves_a_read_only_sparse_problem(solver):
    """qpsolvers:piqp refused the read-only arrays ("array is not writeable"): the qpsolvers route
    hands its solvers writable copies now. Reference: min 1/2 x'Px + 1'x s.t. sum(x) = 1 with
    P = diag(2, 1, 3) (bounds inactive) is x = (3, 6, 2) / 11."""
    prob = _sparse_problem()
    handle = make_solver(prob, solver)
    for _ in range(2):  # set up, then an update with the problem's own read-only matrix
        sol = handle.solve()
        assert sol.status is QPStatus.SOLVED, sol.status
        np.testing.assert_allclose(sol.x, np.array([3.0, 6.0, 2.0]) / 11.0, atol=1e-5)
        handle.update(P=prob.P, C=prob.C)


def test_a_caller_s_sparse_matrix_is_not_frozen_with_the_problem():
    P = sp.csc_matrix(np.diag([2.0, 1.0, 3.0]))
    QuadraticProgram(P, np.ones(3))
    P.data[0] = 4.0  # still the caller's: the problem holds a copy
    assert P[0, 0] == 4.0


# ------------------------------------------------------ 6. build_allocation_qp regularization
TAU = np.array([4.0, 2.0, -1.0])


@pytest.mark.parametrize("objective", ["min_norm", "preload"])
@pytest.mark.parametrize("regularization", [0.0, 1e-6, 1.0])
def test_regularization_of_a_quadratic_objective_is_refused(objective, regularization):
    """It was ignored: min_norm / preload minimise 1/2 f'Wf, with no tie-break to weight."""
    spec = AllocationSpec(objective=objective)
    with pytest.raises(AllocationError, match=r"regularization is the tie-break of the linear objectives"):
        build_allocation_qp(J, TAU, spec, regularization=regularization)
    assert build_allocation_qp(J, TAU, spec).P[0, 0] == pytest.approx(spec.weights[0])


@pytest.mark.parametrize("objective", ["min_max", "max_margin"])
def test_regularization_of_a_linear_objective_is_its_tie_break(objective):
    spec = AllocationSpec(objective=objective)
    default = build_allocation_qp(J, TAU, spec)
    np.testing.assert_allclose(np.diag(default.P), 1e-6 * np.r_[spec.weights, 1.0])
    np.testing.assert_allclose(
        np.diag(build_allocation_qp(J, TAU, spec, regularization=1e-3).P), 1e-3 * np.r_[spec.weights, 1.0]
    )
    for bad, match in ((-1.0, ">= 0"), (np.nan, "finite"), ("x", "real number"), (True, "real number")):
        with pytest.raises(AllocationError, match=f"regularization must be (a )?{match}"):
            build_allocation_qp(J, TAU, spec, regularization=bad)
