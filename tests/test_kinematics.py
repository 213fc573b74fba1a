"""Kinematic core against NOTES.md test vectors, the paper's equations, scipy and finite differences
(the oracles of ``reference_kinematics.py``)."""

import math
import warnings

import numpy as np
import pytest
from helpers import (
    LIMIT,
    angle_distance,
    dh_product,
    fd_jacobian,
    reference_lengths,
    workspace_angles,
    zyx_matrix,
)
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_kinematics import fk_branches, ik_lengths, minors, rotation

from shoulder_opt import (
    GeometryError,
    HydraulicShoulder,
    InputError,
    KinematicsError,
    ShoulderGeometry,
    ShoulderOptError,
    so3,
)
from shoulder_opt.kinematics import BatchForwardKinematicsResult, closed_form, forward_kinematics_lsq

ROBOT = HydraulicShoulder()
DEG = np.pi / 180


def test_warm_up_returns_true():
    assert ROBOT.warm_up() is True


# ------------------------------------------------------------------ NOTES.md test vectors
@pytest.mark.parametrize(
    "angles_deg, lengths",
    [((0, 0, 0), (0.287714,) * 4), ((30, 0, 0), (0.208640, 0.208640, 0.355906, 0.355906))],
)
def test_notes_test_vectors(angles_deg, lengths):
    got = ROBOT.inverse_kinematics(np.radians(angles_deg))
    np.testing.assert_allclose(got, lengths, atol=5e-7)  # table has six decimals
    fk = ROBOT.forward_kinematics(got)
    assert angle_distance(fk.angles, np.radians(angles_deg)) < 1e-9


def test_notes_workspace_statements():
    """NOTES.md: lengths within ~0.159..0.395 m and sigma_min/sigma_max within ~0.10..0.15."""
    ax = np.linspace(-LIMIT, LIMIT, 15)
    grid = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    l = ROBOT.inverse_kinematics(grid)
    assert 0.158 < l.min() < 0.160 and 0.394 < l.max() < 0.396
    c = ROBOT.conditioning(grid)
    inv = c.inverse_condition_number
    assert 0.09 < inv.min() < 0.11 and 0.14 < inv.max() < 0.16


# ------------------------------------------------------------------ rotations
@given(workspace_angles())
def test_dh_product_equals_eq7_and_zyx(angles):
    R = zyx_matrix(angles)
    t1, t2, t3 = so3.dh_from_rotation(R)
    np.testing.assert_allclose(dh_product(t1, t2, t3), R, atol=1e-12)
    np.testing.assert_allclose(so3.rotation_from_dh([t1, t2, t3]), R, atol=1e-12)
    # eq. (8): p = lp (c1 s2, c2, s1 s2) equals R (0, 0, lp)
    p = 0.25 * np.array([math.cos(t1) * math.sin(t2), math.cos(t2), math.sin(t1) * math.sin(t2)])
    np.testing.assert_allclose(p, R @ [0, 0, 0.25], atol=1e-14)


def test_dh_home_is_all_right_angles():
    np.testing.assert_allclose(so3.dh_from_rotation(np.eye(3)), [np.pi / 2] * 3, atol=1e-15)


# ------------------------------------------------------------------ inverse kinematics
@given(workspace_angles())
def test_ik_equals_vector_loop_and_eq16(angles):
    l = ROBOT.inverse_kinematics(angles)
    np.testing.assert_allclose(l, reference_lengths(angles), atol=1e-14)
    # eq. (16)-(17) from the D-H angles
    t1, t2, t3 = so3.dh_from_rotation(zyx_matrix(angles))
    lb, lp, ld, lk, al = 0.20, 0.25, 0.05, 0.01, np.pi / 6
    k1 = lb**2 + ld**2 + (lp - lk) ** 2
    k2, k3 = 2 * lb * (lp - lk) * np.cos(al), -2 * lb * (lp - lk) * np.sin(al)
    k4, k5 = 2 * lb * ld * np.sin(al), -2 * lb * ld * np.cos(al)
    c1, s1, c2, s2, c3, s3 = np.cos(t1), np.sin(t1), np.cos(t2), np.sin(t2), np.cos(t3), np.sin(t3)
    X = s1 * c3 - c1 * c2 * s3
    eq16 = [
        k1 + k2 * c2 + k3 * c1 * s2 + k4 * X + k5 * s2 * s3,
        k1 + k2 * c2 - k3 * c1 * s2 - k4 * X + k5 * s2 * s3,
        k1 - k2 * c2 - k3 * c1 * s2 + k4 * X + k5 * s2 * s3,
        k1 - k2 * c2 + k3 * c1 * s2 - k4 * X + k5 * s2 * s3,
    ]
    np.testing.assert_allclose(l**2, eq16, atol=1e-14)


def test_batch_forms_equal_per_pose_forms():
    rng = np.random.default_rng(3)
    A = rng.uniform(-LIMIT, LIMIT, (50, 3))
    L = ROBOT.inverse_kinematics(A)
    J = ROBOT.jacobian(A)
    DM = ROBOT.minor_determinants(A)
    n = ROBOT.null_vector(A)
    fk = ROBOT.forward_kinematics_batch(L)
    for i, a in enumerate(A):
        np.testing.assert_allclose(L[i], ROBOT.inverse_kinematics(a), atol=1e-15)
        np.testing.assert_allclose(J[i], ROBOT.jacobian(a), atol=1e-15)
        np.testing.assert_allclose(DM[i], ROBOT.minor_determinants(a), atol=1e-18)
        np.testing.assert_allclose(n[i], ROBOT.null_vector(a), atol=1e-14)
        single = ROBOT.forward_kinematics(L[i])
        np.testing.assert_allclose(fk.angles[i], single.angles, atol=1e-11)
        assert fk.residual[i] == pytest.approx(single.residual, abs=1e-15)


# ------------------------------------------------------------------ forward kinematics
@settings(max_examples=150)
@given(workspace_angles())
def test_fk_round_trip_over_workspace(angles):
    fk = ROBOT.forward_kinematics(reference_lengths(angles))
    assert angle_distance(fk.angles, angles) < 1e-9
    assert fk.in_workspace
    assert fk.residual < 1e-12
    assert min(angle_distance(c, angles) for c in fk.candidates) < 1e-9
    # every candidate really fits all four lengths (checked with the independent vector loop)
    for cand in fk.candidates:
        np.testing.assert_allclose(reference_lengths(cand), reference_lengths(angles), atol=1e-9)


@settings(max_examples=100)
@given(workspace_angles())
def test_fk_finds_the_base_plane_mirror(angles):
    """Reflection through z = 0 keeps every length: the mirror pose must be among the branches."""
    R = zyx_matrix(angles)
    M = np.diag([1.0, 1.0, -1.0])
    # a reflection composed twice with a rotation: diag(1,1,-1) R diag(1,-1,1)... must be proper
    R_mirror = M @ R @ np.diag([-1.0, 1.0, 1.0])  # mirror the points, re-orthogonalise handedness
    l = reference_lengths(angles)
    fk = ROBOT.forward_kinematics(l)
    mirror_angles = so3.angles_from_rotation(R_mirror)
    np.testing.assert_allclose(reference_lengths(mirror_angles), l, atol=1e-12)
    assert min(angle_distance(c, mirror_angles) for c in fk.candidates) < 1e-8
    assert not ROBOT.in_workspace(mirror_angles)


@pytest.mark.parametrize(
    "angles", [[0.0, 0.0, 0.0], [0.3, -0.2, 0.45], [0.55, 0.1, -0.2], [-0.1, 0.6, 0.3], [0.2, 0.0, 0.0]]
)
def test_fk_candidates_are_every_root_of_the_four_lengths(angles):
    """Brute force (least squares from 100 starts over SO(3)) finds the same set of poses."""
    l = ik_lengths(angles)
    fk = ROBOT.forward_kinematics(l, tol=1e-9)
    roots = fk_branches(l)
    got = [so3.rotation_from_angles(c) for c in fk.candidates]
    assert len(got) == len(roots)
    for R in roots:
        assert min(np.linalg.norm(R - Q) for Q in got) < 1e-6
    np.testing.assert_allclose(so3.rotation_from_dh(fk.dh), rotation(fk.angles), atol=1e-12)
    assert fk.in_workspace == bool(np.all(np.abs(fk.angles) <= LIMIT + 1e-12))


def test_fk_dispatches_on_shape_like_the_least_squares():
    A = np.random.default_rng(2).uniform(-LIMIT, LIMIT, (5, 3))
    L = ROBOT.inverse_kinematics(A)
    res = ROBOT.forward_kinematics(L)
    assert isinstance(res, BatchForwardKinematicsResult)
    np.testing.assert_allclose(res.angles, A, atol=1e-9)
    assert type(ROBOT.forward_kinematics_lsq(L)).__name__ == "BatchLeastSquaresResult"
    assert type(ROBOT.forward_kinematics_lsq(L[0])).__name__ == "LeastSquaresResult"


def test_fk_near_the_c3_fold_is_exact():
    """theta_3 = pi/2 (c3 = 0) lies inside the workspace (e.g. the home pose): no sqrt(eps) loss."""
    dh_angles = np.array([[np.pi / 2, np.pi / 2, np.pi / 2 + d] for d in (0.0, 1e-9, 1e-6, 1e-4, 1e-3, -1e-5)])
    for dh in dh_angles:
        a = so3.angles_from_rotation(so3.rotation_from_dh(dh))
        fk = ROBOT.forward_kinematics(reference_lengths(a))
        assert angle_distance(fk.angles, a) < 1e-10
        assert angle_distance(fk.dh, dh) < 1e-10


def test_fk_batch_round_trip_and_masking():
    rng = np.random.default_rng(0)
    A = rng.uniform(-LIMIT, LIMIT, (2000, 3))
    L = np.array([reference_lengths(a) for a in A])
    res = ROBOT.forward_kinematics_batch(L)
    assert res.valid.all() and res.in_workspace.all()
    assert np.max(np.abs(res.angles - A)) < 1e-9
    L_bad = L.copy()
    L_bad[7] = [0.1, 0.2, 0.5, 0.3]
    with pytest.raises(KinematicsError, match="indices \\[7\\]"):
        ROBOT.forward_kinematics_batch(L_bad)
    masked = ROBOT.forward_kinematics_batch(L_bad, on_failure="mask")
    assert not masked.valid[7] and np.isnan(masked.angles[7]).all() and masked.valid.sum() == 1999


@pytest.mark.parametrize(
    "lengths, match",
    [
        ([np.nan, 0.28, 0.28, 0.28], "finite"),
        ([np.inf, 0.28, 0.28, 0.28], "finite"),
        ([0.28, 0.28, 0.28], "shape"),
        ([[0.28] * 4] * 2, "no real branch"),
        ([[[0.28] * 4]], "shape"),
        ([0.1, 0.2, 0.5, 0.3], "no real"),
        ([0.0, 0.28, 0.28, 0.28], "positive"),
        ([0.45, 0.45, 0.12, 0.12], "no real"),
        ("abcd", "numeric"),
    ],
)
def test_fk_error_paths(lengths, match):
    with pytest.raises(KinematicsError, match=match):
        ROBOT.forward_kinematics(lengths)


def test_fk_inconsistent_lengths_pass_with_a_larger_tol_and_report_the_residual():
    l = reference_lengths(np.radians([10, -5, 20])) + np.array([2e-4, 0, 0, 0])
    with pytest.raises(KinematicsError, match="no branch consistent"):
        ROBOT.forward_kinematics(l)
    fk = ROBOT.forward_kinematics(l, tol=1e-3)
    np.testing.assert_allclose(np.max(np.abs(reference_lengths(fk.angles) - l)), fk.residual, rtol=1e-9)
    assert fk.residual > 1e-5


# ------------------------------------------------------------------ Jacobian
@settings(max_examples=40)
@given(workspace_angles())
def test_jacobian_against_finite_differences_on_SO3(angles):
    J = ROBOT.jacobian(angles)
    np.testing.assert_allclose(J, fd_jacobian(zyx_matrix(angles)), atol=1e-8)
    np.testing.assert_allclose(ROBOT.jacobian_from_rotation(zyx_matrix(angles)), J, atol=1e-15)
    st_ = ROBOT.legs(angles)
    np.testing.assert_allclose(st_.J, J, atol=1e-15)
    np.testing.assert_allclose(st_.lengths, reference_lengths(angles), atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(st_.unit_vectors, axis=1), 1.0, atol=1e-15)


@given(workspace_angles())
def test_jacobian_equals_Jl_times_Jp(angles):
    Jl, Jp = ROBOT.actuated_legs_jacobian(angles), ROBOT.passive_leg_jacobian(angles)
    assert Jl.shape == (4, 6) and Jp.shape == (6, 3)
    np.testing.assert_allclose(Jl @ Jp, ROBOT.jacobian(angles), atol=1e-14)
    # eq. (40) written from the D-H angles
    t1, t2, _ = so3.dh_from_rotation(zyx_matrix(angles))
    lp, s1, c1, s2, c2 = 0.25, np.sin(t1), np.cos(t1), np.sin(t2), np.cos(t2)
    top = np.array([[0, lp * s1 * s2, -lp * c2], [-lp * s1 * s2, 0, lp * c1 * s2], [lp * c2, -lp * c1 * s2, 0]])
    np.testing.assert_allclose(Jp[:3], top, atol=1e-14)


@settings(max_examples=30)
@given(
    workspace_angles(),
    st.tuples(*[st.floats(-1e4, 1e4)] * 4).map(np.array),
    st.tuples(*[st.floats(-3, 3)] * 3).map(np.array),
)
def test_virtual_work(angles, f, omega):
    J = ROBOT.jacobian(angles)
    tau = J.T @ f
    ldot = fd_jacobian(zyx_matrix(angles)) @ omega  # independent velocity map
    # power balance; FD Jacobian error is ~1e-10 m/rad, hence the scale of the bound
    assert tau @ omega == pytest.approx(f @ ldot, abs=1e-8 * (1 + np.abs(f).sum() * np.abs(omega).sum()))


@settings(max_examples=40)
@given(workspace_angles())
def test_minors_and_null_vector(angles):
    J = fd_jacobian(zyx_matrix(angles))
    DM = ROBOT.minor_determinants(angles)
    np.testing.assert_allclose(DM, minors(J), atol=1e-10)
    n = ROBOT.null_vector(angles)
    assert np.linalg.norm(n) == pytest.approx(1.0)
    np.testing.assert_allclose(J.T @ n, 0, atol=1e-8)
    sv = np.linalg.svd(J, compute_uv=False)
    c = ROBOT.conditioning(angles)
    assert float(c.sigma_min) == pytest.approx(sv[-1], rel=1e-6)
    assert float(c.det_JtJ) == pytest.approx(np.linalg.det(J.T @ J), rel=1e-5)
    assert float(c.condition_number) == pytest.approx(sv[0] / sv[-1], rel=1e-6)


def test_three_leg_minors_vanish_on_the_theta_z_planes():
    """Section 5: each three-leg sub-mechanism has singular poses in the workspace (here the
    planes theta_z = -alpha for DM1, DM3 and +alpha for DM2, DM4), the four-leg one has none."""
    rng = np.random.default_rng(1)
    xy = rng.uniform(-LIMIT, LIMIT, (20, 2))
    for tz, zero in ((-np.pi / 6, (0, 2)), (np.pi / 6, (1, 3))):
        A = np.column_stack((xy, np.full(20, tz)))
        DM = ROBOT.minor_determinants(A)
        Jfd = np.array([fd_jacobian(zyx_matrix(a)) for a in A])
        for i in zero:
            assert np.all(np.abs(DM[:, i]) < 1e-15)
            assert np.all(np.abs(np.linalg.det(np.delete(Jfd, i, axis=1))) < 1e-9)
        assert np.all(ROBOT.conditioning(A).inverse_condition_number > 0.09)


# ------------------------------------------------------------------ errors and geometry
@pytest.mark.parametrize("bad", [[np.nan, 0, 0], [0, np.inf, 0], [0, 0], [[0, 0, 0, 0]], "x", None])
def test_angle_inputs_rejected(bad):
    for fn in (ROBOT.inverse_kinematics, ROBOT.jacobian, ROBOT.minor_determinants, ROBOT.conditioning):
        with pytest.raises(InputError):
            fn(bad)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"lb": -0.2}, "lb"),
        ({"lp": 0.0}, "lp"),
        ({"ld": float("nan")}, "finite"),
        ({"lk": 0.3}, "lk must be smaller than lp"),
        ({"alpha": np.pi / 2}, "alpha"),
        ({"alpha": 0.0}, "alpha"),
        ({"stroke_min": 0.5}, "stroke"),
        ({"workspace_limit": 2.0}, "workspace_limit"),
        ({"lb": "0.2"}, "real number"),
    ],
)
def test_invalid_geometry(kwargs, match):
    with pytest.raises(GeometryError, match=match):
        ShoulderGeometry(**kwargs)


def test_error_hierarchy():
    assert issubclass(KinematicsError, ShoulderOptError) and issubclass(KinematicsError, ValueError)
    assert issubclass(GeometryError, InputError) and issubclass(InputError, ValueError)
    with pytest.raises(InputError):
        HydraulicShoulder(geometry="default")


def test_other_geometry_round_trip():
    g = ShoulderGeometry(lb=0.3, lp=0.2, ld=0.07, lk=0.02, alpha=np.radians(40))
    robot = HydraulicShoulder(g)
    a = np.radians([12.0, -20.0, 7.0])
    l = reference_lengths(a, lb=0.3, lp=0.2, ld=0.07, lk=0.02, alpha=np.radians(40))
    np.testing.assert_allclose(robot.inverse_kinematics(a), l, atol=1e-14)
    assert angle_distance(robot.forward_kinematics(l).angles, a) < 1e-9


@pytest.mark.parametrize("angles", [[0.55, 0.1, -0.2], [-0.1, 0.6, 0.3], [0.3, -0.2, 0.7]])
def test_fk_outside_the_workspace_prefers_the_pose_above_the_base_plane(angles):
    """Both the pose and its mirror lie outside the cube there and fit equally well: the branch with
    the platform above the base (p_z > 0) must win, in the scalar and the batch form."""
    a = np.array(angles)
    l = reference_lengths(a)
    fk = ROBOT.forward_kinematics(l)
    assert not fk.in_workspace and angle_distance(fk.angles, a) < 1e-9
    assert (zyx_matrix(fk.angles) @ [0, 0, 0.25])[2] > 0
    batch = ROBOT.forward_kinematics_batch(l[None])
    assert angle_distance(batch.angles[0], a) < 1e-9


def test_lengths_whose_squares_overflow_have_no_branch():
    """1e300 m legs: the squared lengths overflow; no branch may come back (NaN angles marked valid
    before), single or batched."""
    robot = HydraulicShoulder()
    with pytest.raises(KinematicsError, match="no branch"):
        robot.forward_kinematics([1e300] * 4)
    res = robot.forward_kinematics_batch(
        np.array([[1e300] * 4, robot.inverse_kinematics(np.zeros(3))]), on_failure="mask"
    )
    assert res.valid.tolist() == [False, True] and not res.in_workspace[0]


def test_jacobian_helpers_refuse_non_finite_and_handle_a_zero_jacobian():
    from shoulder_opt.kinematics import (
        conditioning_from_jacobian,
        minor_determinants_from_jacobian,
        null_vector_from_jacobian,
    )

    J = ROBOT.jacobian(np.radians([10.0, -5.0, 20.0]))
    sv = np.linalg.svd(J, compute_uv=False)  # the independent reference
    assert conditioning_from_jacobian(J).inverse_condition_number == pytest.approx(sv[-1] / sv[0], rel=1e-12)
    bad = J.copy()
    bad[2, 1] = np.nan
    for f in (conditioning_from_jacobian, minor_determinants_from_jacobian, null_vector_from_jacobian):
        with pytest.raises(InputError, match="J must be finite"):
            f(bad)
        with pytest.raises(InputError, match="J must be finite"):
            f(np.stack([J, bad]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # 0 / 0 must not warn
        assert conditioning_from_jacobian(np.zeros((4, 3))).inverse_condition_number == 0.0


def test_workspace_and_stroke_tests_refuse_a_bad_tolerance():
    q = np.radians([10.0, -5.0, 20.0])
    l = ROBOT.inverse_kinematics(q)
    for bad in (float("nan"), "x", -1e-3, float("inf")):
        with pytest.raises(InputError, match="tol"):
            ROBOT.in_workspace(q, tol=bad)
        with pytest.raises(InputError, match="tol"):
            ROBOT.within_stroke(l, tol=bad)
    assert ROBOT.in_workspace(q, tol=0.0) and ROBOT.within_stroke(l, tol=0.0)


@pytest.mark.parametrize(
    "fn", [closed_form.forward_kinematics, closed_form.forward_kinematics_batch, forward_kinematics_lsq]
)
@pytest.mark.parametrize("lengths", [[0.3] * 4, [[0.3] * 4] * 2])
def test_module_functions_refuse_a_robot_that_is_not_one(fn, lengths):
    """The module functions take the robot first; a swapped or wrong argument is the package's error
    naming what was expected (it was an AttributeError from inside the function)."""
    for robot in ("x", None, ROBOT.geometry):
        with pytest.raises(InputError, match=r"robot must be a HydraulicShoulder .*got "):
            fn(robot, lengths)


def test_workspace_map_is_a_read_only_value_and_its_functions_check_their_input(tmp_path):
    from shoulder_opt.kinematics.workspace import plot_workspace_map, workspace_map

    wmap = workspace_map(ROBOT, 3)
    with pytest.raises(ValueError, match="read-only"):
        wmap.axis[0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        wmap.values["DM1"][0, 0, 0] = 1.0
    with pytest.raises(TypeError):
        wmap.values["DM1"] = None  # the mapping itself is read-only
    with pytest.raises(InputError, match="robot must be a HydraulicShoulder"):
        workspace_map("robot", 3)
    png = tmp_path / "w.png"
    for kwargs, match in (
        ({"wmap": "x"}, "wmap must be a WorkspaceMap"),
        ({"path": 5}, "path must be a file path"),
        ({"measures": ()}, "measures must be a non-empty sequence"),
        ({"z_slices_deg": ()}, "z_slices_deg must be a non-empty list"),
        ({"z_slices_deg": (math.nan,)}, "z_slices_deg must be a non-empty list"),
        ({"z_slices_deg": "ab"}, "z_slices_deg"),
    ):
        args = {"wmap": wmap, "path": png, **kwargs}
        with pytest.raises(InputError, match=match):
            plot_workspace_map(**args)
    assert not png.exists()
