"""Design metrics (shoulder_opt.studies.metrics) against direct, independent computations at
sampled poses: minors and conditioning of a finite-difference Jacobian of the paper's vector loop,
the torque capacity and the preload test as LPs solved by scipy's linprog (HiGHS), segment
distances by brute force, leg speeds by finite differences of the lengths; and the design search's
front checked for non-domination by brute force."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from helpers import reference_lengths, reference_lengths_R, zyx_matrix
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from scipy.spatial.transform import Rotation

from shoulder_opt.actuators import HydraulicCylinder
from shoulder_opt.errors import ShoulderOptError
from shoulder_opt.geometry import ShoulderGeometry
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.studies.design import OBJECTIVES, optimise_design, write_design_outputs
from shoulder_opt.studies.errors import StudyError
from shoulder_opt.studies.metrics import MetricSettings, design_metrics, pose_metrics, segment_distance

GEOMETRIES = {
    "default": dict(lb=0.20, lp=0.25, ld=0.05, lk=0.01, alpha=math.pi / 6),
    "other": dict(lb=0.16, lp=0.28, ld=0.12, lk=0.04, alpha=math.radians(62.0)),
}
CYL = HydraulicCylinder(bore_diameter=0.02, rod_diameter=0.01)


def fd_jacobian(R: np.ndarray, lengths_of_R, h: float = 1e-6) -> np.ndarray:
    """Central differences of the lengths under R <- exp([w]x h) R (base-frame omega; scipy's exp)."""
    J = np.zeros((4, 3))
    for j in range(3):
        w = np.zeros(3)
        w[j] = h
        plus, minus = Rotation.from_rotvec(w).as_matrix(), Rotation.from_rotvec(-w).as_matrix()
        J[:, j] = (lengths_of_R(plus @ R) - lengths_of_R(minus @ R)) / (2 * h)
    return J


def _poses(n: int = 12, seed: int = 3) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-math.pi / 6, math.pi / 6, (n, 3))


@pytest.mark.parametrize("name", sorted(GEOMETRIES))
def test_minors_and_conditioning_match_a_finite_difference_jacobian(name):
    g = GEOMETRIES[name]
    robot = HydraulicShoulder(ShoulderGeometry(**g))
    q = _poses()
    pm = pose_metrics(robot, CYL, q)
    lengths = functools.partial(reference_lengths_R, **g)
    for k, a in enumerate(q):
        J = fd_jacobian(zyx_matrix(a), lengths)
        sv = np.linalg.svd(J, compute_uv=False)
        assert pm.inverse_condition[k] == pytest.approx(sv[-1] / sv[0], rel=1e-6)
        for i in range(4):
            rows = np.delete(J, i, axis=0)
            dm = np.linalg.det(rows)
            assert pm.minors[k, i] == pytest.approx(dm, rel=1e-5, abs=1e-12)
            hadamard = np.prod(np.linalg.norm(rows, axis=1))
            assert pm.normalised_minors[k, i] == pytest.approx(abs(dm) / hadamard, rel=1e-5, abs=1e-9)
        np.testing.assert_allclose(pm.lengths[k], reference_lengths(a, **g), rtol=1e-12)


def _lp_max_scale(J: np.ndarray, u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """max s : J^T f = s u, lo <= f <= hi (variables f, s), by HiGHS through scipy."""
    A_eq = np.hstack([J.T, -u[:, None]])
    res = linprog(np.r_[np.zeros(4), -1.0], A_eq=A_eq, b_eq=np.zeros(3),
                  bounds=[*zip(lo, hi, strict=True), (0, None)], method="highs")  # fmt: skip
    assert res.status == 0
    return float(res.x[-1])


@pytest.mark.parametrize("name", sorted(GEOMETRIES))
def test_torque_capacity_is_the_lp_inradius(name):
    robot = HydraulicShoulder(ShoulderGeometry(**GEOMETRIES[name]))
    q = _poses(8, seed=5)
    pm = pose_metrics(robot, CYL, q)
    J = robot.jacobian(q)
    lo, hi = CYL.force_bounds.lower, CYL.force_bounds.upper
    rng = np.random.default_rng(0)
    for k in range(len(q)):
        cap = pm.torque_capacity[k]
        # along the reported direction the LP reaches exactly the capacity (the nearest facet) ...
        assert _lp_max_scale(J[k], pm.torque_direction[k], lo, hi) == pytest.approx(cap, rel=1e-7)
        # ... and no direction holds less
        for u in rng.normal(size=(25, 3)):
            assert _lp_max_scale(J[k], u / np.linalg.norm(u), lo, hi) >= cap * (1 - 1e-9)


def test_preload_reachability_matches_an_lp():
    robot = HydraulicShoulder()
    settings = MetricSettings(preload=400.0, payload_mass=3.0, angular_acceleration=[20.0, -10.0, 5.0])
    q = np.vstack([_poses(30, seed=9), [[0.0, 0.0, -math.pi / 6], [0.3, -0.2, math.pi / 6]]])
    pm = pose_metrics(robot, CYL, q, settings)
    tau = settings.dynamics.torque(q, np.zeros_like(q), np.tile(settings.angular_acceleration, (len(q), 1)))
    J = robot.jacobian(q)
    lo, hi = CYL.force_bounds.lower, CYL.force_bounds.upper
    checked = 0
    for k in range(len(q)):
        # the largest achievable smallest leg force t: max t, J^T f = tau, t <= f, lo <= f <= hi
        A_ub = np.hstack([-np.eye(4), np.ones((4, 1))])
        res = linprog(np.r_[np.zeros(4), -1.0], A_ub=A_ub, b_ub=np.zeros(4), A_eq=np.hstack([J[k].T, np.zeros((3, 1))]),
                      b_eq=tau[k], bounds=[*zip(lo, hi, strict=True), (None, None)], method="highs")  # fmt: skip
        assert res.status == 0
        best = -res.fun
        if abs(best - settings.preload) > 1e-6 * hi.max():
            assert bool(pm.preload_ok[k]) == (best >= settings.preload), (k, best)
            checked += 1
    assert checked >= 25
    assert 0 < pm.preload_ok.sum() < len(q)  # both outcomes occur


@settings(max_examples=40)
@given(st.lists(st.floats(-1, 1, allow_nan=False), min_size=12, max_size=12))
def test_segment_distance_matches_brute_force(coords):
    p0, p1, q0, q1 = np.array(coords).reshape(4, 3)
    if min(np.linalg.norm(p1 - p0), np.linalg.norm(q1 - q0)) < 1e-3:
        return
    d = float(segment_distance(p0, p1, q0, q1))
    s = np.linspace(0, 1, 401)
    P = p0 + s[:, None] * (p1 - p0)
    Q = q0 + s[:, None] * (q1 - q0)
    brute = np.min(np.linalg.norm(P[:, None] - Q[None], axis=2))
    step = 1.5 / 400 * (np.linalg.norm(p1 - p0) + np.linalg.norm(q1 - q0))
    assert d <= brute + 1e-12
    assert d >= brute - step


def test_design_metrics_stroke_and_speed_from_finite_differences():
    settings = MetricSettings(resolution=5, trajectory_duration=4.0, trajectory_dt=0.01)
    m = design_metrics(ShoulderGeometry(), CYL, settings)
    t = np.arange(0.0, 4.0 + 0.005, 0.01)
    h = 1e-6
    q = settings.trajectory.angles(t)
    qp, qm = settings.trajectory.angles(t + h), settings.trajectory.angles(t - h)
    L = np.array([reference_lengths(a) for a in q])
    ldot = np.array([(reference_lengths(a) - reference_lengths(b)) / (2 * h) for a, b in zip(qp, qm, strict=True)])
    assert m.peak_leg_speed == pytest.approx(np.abs(ldot).max(), rel=1e-5)
    assert m.stroke_required == pytest.approx(np.max(L.max(axis=0) - L.min(axis=0)), rel=1e-12)
    lo_v, hi_v = CYL.velocity_bounds
    ratio = np.max(np.where(ldot >= 0, ldot / hi_v, ldot / lo_v))
    assert m.constraints["leg_speed"] == pytest.approx(ratio - 1.0, rel=1e-5, abs=1e-6)


def test_default_geometry_is_not_single_fault_tolerant_and_alpha_60_is():
    # paper section 5: DM1 = DM3 = 0 on the face theta_z = -30 deg, DM2 = DM4 = 0 on +30 deg
    s = MetricSettings(resolution=7)
    default = design_metrics(ShoulderGeometry(), None, s)
    assert default.valid and max(default.three_leg_margin) < 1e-12
    g = ShoulderGeometry(ld=0.15, alpha=math.radians(60.0))
    other = design_metrics(g, None, s)
    assert other.three_leg_margin_worst > 0.1
    # independent check on the same grid: no minor changes sign
    axis = np.linspace(-math.pi / 6, math.pi / 6, 7)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    lengths = functools.partial(reference_lengths_R, lb=g.lb, lp=g.lp, ld=g.ld, lk=g.lk, alpha=g.alpha)
    jacobians = [fd_jacobian(zyx_matrix(a), lengths) for a in grid]
    dets = np.array([[np.linalg.det(np.delete(J, i, 0)) for i in range(4)] for J in jacobians])
    assert np.all(dets.min(axis=0) * dets.max(axis=0) > 0)


def test_invalid_designs_and_bad_settings():
    m = design_metrics({"lk": 0.3, "lp": 0.25})
    assert not m.valid and "lk" in m.reason and not m.feasible
    for bad in ({"lq": 0.3}, "abc", 5):
        with pytest.raises(StudyError, match="geometry must be a ShoulderGeometry or a dict of its fields"):
            design_metrics(bad)
    with pytest.raises(StudyError, match="resolution"):
        MetricSettings(resolution=1)
    with pytest.raises(ShoulderOptError, match="payload_mass"):
        MetricSettings(payload_mass=-1.0)


def test_design_search_front_is_feasible_and_non_dominated(tmp_path):
    pytest.importorskip("pymoo")
    res = optimise_design(budget=40, population=20, settings=MetricSettings(resolution=3), serial=True, seed=1)
    assert len(res.evaluations) >= 40 and res.pareto
    F = [[-OBJECTIVES[o][1] * r[OBJECTIVES[o][0]] for o in res.objectives] for r in res.pareto]
    for i, a in enumerate(F):
        assert all(r["feasible"] for r in res.pareto)
        for j, b in enumerate(F):
            assert i == j or not (all(x <= y for x, y in zip(b, a, strict=True)) and b != a)
    paths = write_design_outputs(res, tmp_path)
    header = (tmp_path / "pareto.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["lb", "lp", "ld", "lk", "alpha", "bore", "rod"]
    assert {OBJECTIVES[o][0] for o in res.objectives} <= set(header)
    assert any(p.suffix == ".png" for p in paths)
    with pytest.raises(StudyError, match="objectives"):
        optimise_design(["nope", "conditioning"], serial=True)
