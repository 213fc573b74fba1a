"""Design metrics of a shoulder geometry and its cylinders over the workspace (vectorised).

Everything is evaluated at once on a grid of ZYX angles (``resolution`` points per angle over
``[-limit, limit]``, default the geometry's workspace limit) through the batch kernels of
:class:`~shoulder_opt.kinematics.HydraulicShoulder` (legs, Jacobian, minors) and of the exact
force allocator (:class:`~shoulder_opt.allocation.ForceAllocator`, batch path).

Per pose (:func:`pose_metrics`):

- ``inverse_condition``: ``sigma_min / sigma_max`` of the 4x3 Jacobian J [1];
- ``normalised_minors``: ``|DM_i| / prod_{k != i} |J_k|`` (Hadamard's bound: 0 where the three-leg
  mechanism without leg i is singular, 1 when its three rows are orthogonal) [1], shape (N, 4);
- ``torque_capacity``: radius of the largest ball of torques the cylinders can produce at the pose,
  i.e. the largest ``|tau|`` holdable in *every* direction [N m]. The producible torques
  ``{J^T f : lower <= f <= upper}`` form a zonotope with generators ``J_i``; its facets have
  normals ``J_a x J_b`` and the support function ``h(v) = sum_i max(lower_i v.J_i, upper_i v.J_i)``,
  so the radius is ``min`` over the six normals and both signs of ``h(v) / |v|`` (the LP
  ``max r: r u in Z for all u``, solved exactly); ``torque_direction`` is the unit torque direction
  that attains it (the LP ``max s: J^T f = s u`` along it gives ``s = torque_capacity``);
- ``preload_ok``: the exact allocator (objective ``preload``) reaches every leg pushing with at
  least ``preload`` [N] within the force bounds for the torque of the payload's gravity plus the
  stated angular acceleration (status ``optimal``);
- ``leg_clearance``: the smallest distance between two legs that share no joint, legs as segments
  from ``a_i`` to ``c_i`` [m].

Over the grid and a reference trajectory (:func:`design_metrics`): worst and mean conditioning,
the smallest normalised minor per leg (the margin of each three-leg sub-mechanism from its
singularity: single-fault tolerance), the fraction of poses where the preload is reachable, the
smallest torque capacity, the leg-length range over the workspace and along the trajectory, the
peak leg speed along the trajectory, the smallest clearance, and the constraints (``<= 0``
feasible): stroke, leg speed against the cylinder's no-load speed, clearance, conditioning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import ArrayLike

from shoulder_opt._validation import (
    as_integer,
    as_positive_scalar,
    as_vector,
    as_vector_or_batch,
    read_only,
    require_type,
)
from shoulder_opt.actuators import HydraulicCylinder
from shoulder_opt.allocation import AllocationSpec, ForceAllocator
from shoulder_opt.dynamics import PlatformDynamics, RigidBody
from shoulder_opt.errors import GeometryError
from shoulder_opt.geometry import LEG_TO_MOVING_POINT, ShoulderGeometry
from shoulder_opt.kinematics import HydraulicShoulder, minor_determinants_from_jacobian
from shoulder_opt.studies.errors import StudyError
from shoulder_opt.trajectories import FigureEightTrajectory, Trajectory

__all__ = [
    "CONSTRAINTS",
    "LEG_PAIRS",
    "DesignMetrics",
    "MetricSettings",
    "PoseMetrics",
    "design_metrics",
    "pose_metrics",
    "segment_distance",
    "workspace_grid",
]

#: pairs of legs (0-based) that share no joint: legs 1, 2 share the moving point P1, legs 3, 4 share P2
LEG_PAIRS = tuple((i, j) for i in range(4) for j in range(i + 1, 4) if LEG_TO_MOVING_POINT[i] != LEG_TO_MOVING_POINT[j])
#: constraint name -> meaning (each value is ``<= 0`` when satisfied)
CONSTRAINTS = {
    "stroke_low": "stroke_min - shortest leg over the workspace [m]",
    "stroke_high": "longest leg over the workspace - stroke_max [m]",
    "leg_speed": "peak leg speed along the trajectory / cylinder no-load speed - 1 [1]",
    "clearance": "required clearance - smallest leg-to-leg distance over the workspace [m]",
    "conditioning": "min_conditioning - worst sigma_min/sigma_max over the workspace [1]",
}

_PAIR_A = np.array([p[0] for p in LEG_PAIRS])
_PAIR_B = np.array([p[1] for p in LEG_PAIRS])
#: the six pairs of Jacobian rows whose cross products are the facet normals of the torque zonotope
_ROW_PAIRS = tuple((i, j) for i in range(4) for j in range(i + 1, 4))


def _positive(value: object, name: str, unit: str) -> float:
    return as_positive_scalar(value, name, unit, error=StudyError)


def _nonneg(value: object, name: str, unit: str) -> float:
    return as_positive_scalar(value, name, unit, zero_ok=True, error=StudyError)


@dataclass(frozen=True)
class MetricSettings:
    """What the design metrics are evaluated on (validated, picklable).

    Attributes:
        resolution: grid points per angle (>= 2); the grid has ``resolution^3`` poses.
        limit: half-width of the grid [rad] (None: each geometry's workspace limit).
        preload: minimum push force of every leg for ``preload_fraction`` [N].
        payload_mass: payload carried by the platform [kg] (>= 0).
        payload_com: payload centre of mass relative to C in the platform frame. Shape (3,) [m].
        angular_acceleration: platform angular acceleration for the preload test, in the base frame.
            Shape (3,) [rad/s^2].
        trajectory: reference trajectory for the stroke and leg-speed metrics (default a figure-eight
            of 20 deg amplitude, 4 s period).
        trajectory_duration: time span sampled on the trajectory [s]; trajectory_dt: its sampling [s].
        clearance: required distance between legs that share no joint [m] (the rods' diameter plus
            a margin).
        min_conditioning: smallest admissible worst ``sigma_min/sigma_max`` (constraint) [1].
    """

    resolution: int = 9
    limit: float | None = None
    preload: float = 100.0
    payload_mass: float = 2.0
    payload_com: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.30]))
    angular_acceleration: np.ndarray = field(default_factory=lambda: np.array([5.0, 5.0, 5.0]))
    trajectory: Trajectory = field(default_factory=lambda: FigureEightTrajectory(math.radians(20.0), 4.0))
    trajectory_duration: float = 4.0
    trajectory_dt: float = 0.01
    clearance: float = 0.02
    min_conditioning: float = 0.0

    def __post_init__(self) -> None:
        r = self.resolution
        as_integer(r, "MetricSettings.resolution", 2, what="(points per angle)", error=StudyError)
        if self.limit is not None:
            lim = _positive(self.limit, "MetricSettings.limit", "rad")
            if lim >= math.pi / 2:
                raise StudyError(f"MetricSettings.limit must lie in (0, pi/2) [rad], got {lim}")
            object.__setattr__(self, "limit", lim)
        object.__setattr__(self, "preload", _nonneg(self.preload, "MetricSettings.preload", "N"))
        object.__setattr__(self, "payload_mass", _nonneg(self.payload_mass, "MetricSettings.payload_mass", "kg"))
        object.__setattr__(
            self, "payload_com", read_only(as_vector(self.payload_com, 3, "payload_com", "m", error=StudyError))
        )
        acc = as_vector(self.angular_acceleration, 3, "angular_acceleration", "rad/s^2", error=StudyError)
        object.__setattr__(self, "angular_acceleration", read_only(acc))
        if not isinstance(self.trajectory, Trajectory):
            raise StudyError(f"MetricSettings.trajectory must be a Trajectory, got {type(self.trajectory).__name__}")
        object.__setattr__(self, "trajectory_duration", _positive(self.trajectory_duration, "trajectory_duration", "s"))
        object.__setattr__(self, "trajectory_dt", _positive(self.trajectory_dt, "trajectory_dt", "s"))
        object.__setattr__(self, "clearance", _nonneg(self.clearance, "MetricSettings.clearance", "m"))
        object.__setattr__(self, "min_conditioning", _nonneg(self.min_conditioning, "min_conditioning", "1"))

    @property
    def dynamics(self) -> PlatformDynamics:
        """The platform (illustrative default of :mod:`shoulder_opt.dynamics`) plus the payload."""
        payload = None
        if self.payload_mass > 0:
            payload = RigidBody(mass=self.payload_mass, com=self.payload_com, inertia=np.zeros((3, 3)))
        return PlatformDynamics(payload=payload)


def workspace_grid(limit: float, resolution: int) -> np.ndarray:
    """Regular grid of ZYX angles over ``[-limit, limit]^3``. Shape (resolution^3, 3) [rad]."""
    axis = np.linspace(-limit, limit, int(resolution))
    return np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)


@dataclass(frozen=True)
class PoseMetrics:
    """Per-pose measures at N poses (see the module docstring).

    Attributes:
        angles: (N, 3) [rad]. lengths: (N, 4) [m]. inverse_condition: (N,) [1].
        minors: ``DM_i`` (N, 4) [m^3/rad^3]. normalised_minors: (N, 4) [1].
        torque_capacity: (N,) [N m]. torque_direction: (N, 3) unit vectors.
        preload_ok: (N,) bool. leg_clearance: (N,) [m].
    """

    angles: np.ndarray
    lengths: np.ndarray
    inverse_condition: np.ndarray
    minors: np.ndarray
    normalised_minors: np.ndarray
    torque_capacity: np.ndarray
    torque_direction: np.ndarray
    preload_ok: np.ndarray
    leg_clearance: np.ndarray


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Smallest distance between the segments ``p0 p1`` and ``q0 q1`` (batched over leading axes).

    Args:
        p0, p1, q0, q1: end points. Shape (..., 3) [m].
    Returns:
        Shape (...) [m].
    """
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("...i,...i", d1, d1)
    e = np.einsum("...i,...i", d2, d2)
    f = np.einsum("...i,...i", d2, r)
    c = np.einsum("...i,...i", d1, r)
    b = np.einsum("...i,...i", d1, d2)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-14 * a * e, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = (b * s + f) / e
        # t outside [0, 1]: clamp it and recompute s for that end of the second segment
        s = np.where(t < 0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1, np.clip((b - c) / a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    gap = (p0 + s[..., None] * d1) - (q0 + t[..., None] * d2)
    return np.sqrt(np.einsum("...i,...i", gap, gap))


def _torque_capacity(J: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inradius of the zonotope ``{J^T f : lower <= f <= upper}`` and its direction; J (N, 4, 3)."""
    n_pose = J.shape[0]
    best = np.full(n_pose, np.inf)
    direction = np.zeros((n_pose, 3))
    scale = np.linalg.norm(J, axis=2).max(axis=1)
    for i, j in _ROW_PAIRS:
        v = np.cross(J[:, i], J[:, j])
        norm = np.linalg.norm(v, axis=1)
        good = norm > 1e-12 * scale**2
        u = v / np.where(good, norm, 1.0)[:, None]
        proj = np.einsum("nk,nik->ni", u, J)  # u . J_i, (N, 4)
        for sign in (1.0, -1.0):
            h = np.sum(np.maximum(lower * sign * proj, upper * sign * proj), axis=1)
            better = good & (h < best)
            best = np.where(better, h, best)
            direction = np.where(better[:, None], sign * u, direction)
    # rank-deficient J (no facet normal at all): a flat zonotope holds no torque in some direction
    best = np.where(np.isfinite(best), np.maximum(best, 0.0), 0.0)
    return best, direction


def pose_metrics(
    robot: HydraulicShoulder,
    cylinder: HydraulicCylinder,
    angles: ArrayLike,
    settings: MetricSettings | None = None,
) -> PoseMetrics:
    """Per-pose design measures at ``angles`` (N, 3) [rad]; see :class:`PoseMetrics`."""
    require_type(robot, HydraulicShoulder, "robot", StudyError)
    require_type(cylinder, HydraulicCylinder, "cylinder", StudyError)
    settings = MetricSettings() if settings is None else settings
    require_type(settings, MetricSettings, "settings", StudyError)
    q = np.ascontiguousarray(as_vector_or_batch(angles, 3, "angles", "rad", error=StudyError)[0])
    return _pose_metrics(robot, cylinder, q, settings)


def _pose_metrics(
    robot: HydraulicShoulder, cylinder: HydraulicCylinder, q: np.ndarray, settings: MetricSettings
) -> PoseMetrics:
    state = robot.legs(q)
    J = state.J
    DM = minor_determinants_from_jacobian(J)
    row = np.linalg.norm(J, axis=2)  # (N, 4)
    others = np.stack([np.prod(np.delete(row, i, axis=1), axis=1) for i in range(4)], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        norm_minors = np.where(others > 0, np.abs(DM) / others, 0.0)
    sv = np.linalg.svd(J, compute_uv=False)
    inv_cond = sv[:, -1] / sv[:, 0]
    bounds = cylinder.force_bounds
    capacity, direction = _torque_capacity(J, bounds.lower, bounds.upper)
    zeros = np.zeros_like(q)
    tau = settings.dynamics.torque(q, zeros, np.broadcast_to(settings.angular_acceleration, q.shape))
    spec = AllocationSpec(objective="preload", preload=settings.preload, actuators=cylinder)
    alloc = ForceAllocator(robot, spec=spec, solver="nullspace").solve_batch(q, tau)
    a = np.asarray(robot.base_points)
    c = state.moving_points  # (N, 4, 3)
    gaps = segment_distance(a[_PAIR_A][None], c[:, _PAIR_A], a[_PAIR_B][None], c[:, _PAIR_B])
    return PoseMetrics(
        angles=q,
        lengths=state.lengths,
        inverse_condition=inv_cond,
        minors=DM,
        normalised_minors=norm_minors,
        torque_capacity=capacity,
        torque_direction=direction,
        preload_ok=alloc.ok,
        leg_clearance=gaps.min(axis=1),
    )


@dataclass(frozen=True)
class DesignMetrics:
    """Metrics of one design (geometry + cylinder) over the workspace grid and the trajectory.

    Attributes:
        valid: the geometry and cylinder were accepted (False: every metric NaN, ``reason`` says why).
        reason: why the design is invalid ('' if valid).
        conditioning_worst, conditioning_mean: of ``sigma_min/sigma_max`` over the grid [1].
        three_leg_margin: smallest normalised ``|DM_i|`` per leg over the grid. Shape (4,) [1].
        three_leg_margin_worst: ``min(three_leg_margin)`` [1] (0: some single limp leg leaves a
            singular mechanism somewhere in the workspace).
        preload_fraction: fraction of grid poses where the preload is reachable [1].
        torque_capacity: smallest torque capacity over the grid [N m].
        length_min, length_max: leg lengths over the grid [m].
        stroke_required: longest minus shortest leg length along the trajectory [m].
        peak_leg_speed: largest ``|ldot_i|`` along the trajectory [m/s].
        leg_clearance: smallest distance between legs that share no joint over the grid [m].
        piston_area: of the cylinder [m^2] (a size objective).
        constraints: :data:`CONSTRAINTS` name -> value, ``<= 0`` when satisfied.
        poses: number of grid poses.
    """

    valid: bool
    reason: str
    conditioning_worst: float
    conditioning_mean: float
    three_leg_margin: tuple[float, float, float, float]
    three_leg_margin_worst: float
    preload_fraction: float
    torque_capacity: float
    length_min: float
    length_max: float
    stroke_required: float
    peak_leg_speed: float
    leg_clearance: float
    piston_area: float
    constraints: dict[str, float]
    poses: int

    @property
    def feasible(self) -> bool:
        """Valid and every constraint ``<= 0``."""
        return self.valid and all(v <= 0 for v in self.constraints.values())

    def as_row(self) -> dict[str, float | bool | str]:
        """Flat dict (one column per number; the margins as ``three_leg_margin_1..4``, the
        constraints as ``g_<name>``)."""
        out: dict[str, float | bool | str] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "three_leg_margin":
                out.update({f"three_leg_margin_{i + 1}": float(v) for i, v in enumerate(value)})
            elif f.name == "constraints":
                out.update({f"g_{k}": float(v) for k, v in value.items()})
            else:
                out[f.name] = value
        out["feasible"] = self.feasible
        return out


def _invalid(reason: str, settings: MetricSettings) -> DesignMetrics:
    nan = math.nan
    return DesignMetrics(
        False, reason, nan, nan, (nan,) * 4, nan, nan, nan, nan, nan, nan, nan, nan, nan,
        {k: math.inf for k in CONSTRAINTS}, 0,
    )  # fmt: skip


def design_metrics(
    geometry: ShoulderGeometry | dict,
    cylinder: HydraulicCylinder | dict | None = None,
    settings: MetricSettings | None = None,
) -> DesignMetrics:
    """Metrics of a design over the workspace grid and the reference trajectory.

    Args:
        geometry: a :class:`ShoulderGeometry`, or a dict of its fields (an invalid one gives
            ``valid=False`` with the reason, and infinite constraint values).
        cylinder: a :class:`HydraulicCylinder` or a dict of its fields (default the default cylinder).
        settings: :class:`MetricSettings` (default ``MetricSettings()``).
    """
    settings = MetricSettings() if settings is None else settings
    if not isinstance(settings, MetricSettings):
        raise StudyError(f"settings must be MetricSettings, got {type(settings).__name__}")
    try:
        geo = geometry if isinstance(geometry, ShoulderGeometry) else ShoulderGeometry(**dict(geometry))
        cyl = (
            HydraulicCylinder()
            if cylinder is None
            else cylinder
            if isinstance(cylinder, HydraulicCylinder)
            else HydraulicCylinder(**dict(cylinder))
        )
    except GeometryError as exc:
        return _invalid(str(exc), settings)
    except (TypeError, ValueError) as exc:
        raise StudyError(
            "geometry must be a ShoulderGeometry or a dict of its fields, cylinder a HydraulicCylinder or a dict of "
            f"its fields: {exc}"
        ) from exc
    robot = HydraulicShoulder(geo)
    limit = geo.workspace_limit if settings.limit is None else settings.limit
    pm = _pose_metrics(robot, cyl, workspace_grid(limit, settings.resolution), settings)
    times = np.arange(0.0, settings.trajectory_duration + 0.5 * settings.trajectory_dt, settings.trajectory_dt)
    ref = settings.trajectory.evaluate(times)
    tstate = robot.legs(np.ascontiguousarray(ref.angles))
    ldot = np.einsum("nij,nj->ni", tstate.J, ref.omega)
    peak = float(np.max(np.abs(ldot)))
    lo_v, hi_v = cyl.velocity_bounds
    speed_ratio = float(np.max(np.where(ldot >= 0, ldot / hi_v, ldot / lo_v)))
    margins = tuple(float(v) for v in pm.normalised_minors.min(axis=0))
    cond_worst = float(pm.inverse_condition.min())
    clearance = float(pm.leg_clearance.min())
    lmin, lmax = float(pm.lengths.min()), float(pm.lengths.max())
    constraints = {
        "stroke_low": geo.stroke_min - lmin,
        "stroke_high": lmax - geo.stroke_max,
        "leg_speed": speed_ratio - 1.0,
        "clearance": settings.clearance - clearance,
        "conditioning": settings.min_conditioning - cond_worst,
    }
    return DesignMetrics(
        valid=True,
        reason="",
        conditioning_worst=cond_worst,
        conditioning_mean=float(pm.inverse_condition.mean()),
        three_leg_margin=margins,  # type: ignore[arg-type]
        three_leg_margin_worst=min(margins),
        preload_fraction=float(np.mean(pm.preload_ok)),
        torque_capacity=float(pm.torque_capacity.min()),
        length_min=lmin,
        length_max=lmax,
        stroke_required=float(np.max(tstate.lengths.max(axis=0) - tstate.lengths.min(axis=0))),
        peak_leg_speed=peak,
        leg_clearance=clearance,
        piston_area=cyl.piston_area,
        constraints=constraints,
        poses=len(pm.angles),
    )
