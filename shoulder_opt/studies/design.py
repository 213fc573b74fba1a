"""Multi-objective design search over the geometry (``lb, lp, ld, lk, alpha``) and the cylinder
(bore, rod), with pymoo's NSGA-II, every population evaluated through a
:class:`~shoulder_opt.studies.execution.TaskRunner` (serial, local Dask cluster or a scheduler).

Each design is scored by :func:`~shoulder_opt.studies.metrics.design_metrics`; the objectives are
chosen from :data:`OBJECTIVES` (each maximised or minimised as it says), the constraints are the
metrics' (stroke, leg speed, clearance, conditioning floor) plus a torque-capacity floor and the
validity of the geometry and cylinder (an invalid design violates every constraint). The result
(:class:`DesignResult`) holds every evaluated design, the feasible Pareto front and the default
design's metrics; :func:`write_design_outputs` writes ``pareto.csv``, ``evaluations.csv`` and plots
that place the default design among the front. :func:`verify_design` checks a design
independently: its minors on a fine grid and closed-loop runs with a limp leg on a workspace face.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shoulder_opt._plotting import pyplot, save_figure
from shoulder_opt._validation import as_finite_scalar, as_integer, real_array, require_type
from shoulder_opt.actuators import HydraulicCylinder
from shoulder_opt.allocation import AllocationSpec, AllocationStatus, ForceAllocator
from shoulder_opt.dynamics import PlatformDynamics, RigidBody
from shoulder_opt.geometry import ShoulderGeometry
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc import TrackingMPC, TrackingProblem
from shoulder_opt.simulation import ClosedLoopSimulation, LegFailure
from shoulder_opt.studies.errors import StudyError, require
from shoulder_opt.studies.execution import TaskRunner
from shoulder_opt.studies.metrics import MetricSettings, design_metrics, workspace_grid
from shoulder_opt.trajectories import FigureEightTrajectory

__all__ = [
    "DEFAULT_BOUNDS",
    "OBJECTIVES",
    "VARIABLES",
    "DesignBounds",
    "DesignResult",
    "Verification",
    "cylinder_of",
    "geometry_of",
    "evaluate_design",
    "optimise_design",
    "verify_design",
    "write_design_outputs",
]

#: design variables, in order: geometry fields [m, rad] and cylinder diameters [m]
VARIABLES = ("lb", "lp", "ld", "lk", "alpha", "bore", "rod")
#: objective name -> (metric column, +1 to maximise / -1 to minimise, label)
OBJECTIVES: dict[str, tuple[str, int, str]] = {
    "three_leg_margin": ("three_leg_margin_worst", 1, "worst normalised |DM_i| (single-fault margin) [1]"),
    "conditioning": ("conditioning_worst", 1, "worst sigma_min/sigma_max [1]"),
    "conditioning_mean": ("conditioning_mean", 1, "mean sigma_min/sigma_max [1]"),
    "torque_capacity": ("torque_capacity", 1, "torque holdable in every direction at every pose [N m]"),
    "preload_fraction": ("preload_fraction", 1, "fraction of the workspace with the preload reachable [1]"),
    "piston_area": ("piston_area", -1, "piston area of each cylinder [m^2]"),
    "peak_leg_speed": ("peak_leg_speed", -1, "peak leg speed on the reference trajectory [m/s]"),
    "stroke_required": ("stroke_required", -1, "leg stroke used by the reference trajectory [m]"),
}
DEFAULT_OBJECTIVES = ("three_leg_margin", "conditioning", "piston_area")
_CONSTRAINT_SCALE = {"stroke_low": 0.01, "stroke_high": 0.01, "leg_speed": 1.0, "clearance": 0.01, "conditioning": 0.1}


@dataclass(frozen=True)
class DesignBounds:
    """Box of the search: ``(low, high)`` per variable of :data:`VARIABLES` ([m], alpha [rad]), and
    the largest rod-to-bore ratio."""

    lb: tuple[float, float] = (0.12, 0.30)
    lp: tuple[float, float] = (0.18, 0.35)
    ld: tuple[float, float] = (0.02, 0.15)
    lk: tuple[float, float] = (0.0, 0.08)
    alpha: tuple[float, float] = (math.radians(10.0), math.radians(80.0))
    bore: tuple[float, float] = (0.016, 0.040)
    rod: tuple[float, float] = (0.008, 0.025)
    max_rod_ratio: float = 0.7

    def __post_init__(self) -> None:
        for name in VARIABLES:
            pair = getattr(self, name)
            if isinstance(pair, (str, bytes)) or not isinstance(pair, Sequence) or len(pair) != 2:
                raise StudyError(f"DesignBounds.{name} must be a pair (low, high), got {pair!r}")
            lo, hi = (as_finite_scalar(v, f"DesignBounds.{name}", "m or rad", StudyError) for v in pair)
            if not lo <= hi:
                raise StudyError(f"DesignBounds.{name} must be finite with low <= high, got {getattr(self, name)}")
            if name != "lk" and lo <= 0:
                raise StudyError(f"DesignBounds.{name} must be > 0, got low {lo}")
            object.__setattr__(self, name, (lo, hi))
        ratio = as_finite_scalar(self.max_rod_ratio, "DesignBounds.max_rod_ratio", "1", StudyError)
        object.__setattr__(self, "max_rod_ratio", ratio)
        if not 0 < ratio < 1:
            raise StudyError(f"DesignBounds.max_rod_ratio must lie in (0, 1), got {self.max_rod_ratio}")

    @property
    def low(self) -> np.ndarray:
        """Lower bounds in :data:`VARIABLES` order. Shape (7,)."""
        return np.array([getattr(self, n)[0] for n in VARIABLES])

    @property
    def high(self) -> np.ndarray:
        """Upper bounds in :data:`VARIABLES` order. Shape (7,)."""
        return np.array([getattr(self, n)[1] for n in VARIABLES])


DEFAULT_BOUNDS = DesignBounds()


def _design(x: Sequence[float], base: ShoulderGeometry) -> tuple[dict[str, float], dict[str, float]]:
    values = dict(zip(VARIABLES, (float(v) for v in x), strict=True))
    geo = {k: values[k] for k in ("lb", "lp", "ld", "lk", "alpha")}
    geo.update(stroke_min=base.stroke_min, stroke_max=base.stroke_max, workspace_limit=base.workspace_limit)
    return geo, {"bore_diameter": values["bore"], "rod_diameter": values["rod"]}


def evaluate_design(
    x: Sequence[float],
    settings: MetricSettings,
    min_torque_capacity: float = 0.0,
    max_rod_ratio: float = 0.7,
    base: ShoulderGeometry | None = None,
) -> dict[str, Any]:
    """Metrics row of the design ``x`` (:data:`VARIABLES` order): the variables, every metric
    (:meth:`~shoulder_opt.studies.metrics.DesignMetrics.as_row`), ``g_torque_capacity`` and
    ``g_rod_ratio`` (constraints, ``<= 0`` when met) and ``feasible``."""
    base = ShoulderGeometry() if base is None else base
    xa = real_array(x, "x", f"({len(VARIABLES)},)", "m, rad", StudyError)
    if xa.shape != (len(VARIABLES),) or not np.all(np.isfinite(xa)):
        raise StudyError(f"x must be {len(VARIABLES)} finite numbers ({', '.join(VARIABLES)}), got {xa.tolist()}")
    require_type(settings, MetricSettings, "settings", StudyError)
    x = xa.tolist()
    geo, cyl = _design(x, base)
    row: dict[str, Any] = dict(zip(VARIABLES, (float(v) for v in x), strict=True))
    m = design_metrics(geo, cyl, settings)
    row.update(m.as_row())
    ratio = row["rod"] / row["bore"] - max_rod_ratio
    cap = (min_torque_capacity - m.torque_capacity) / max(min_torque_capacity, 1.0) if m.valid else math.inf
    row["g_torque_capacity"], row["g_rod_ratio"] = cap, ratio
    row["feasible"] = bool(m.feasible and cap <= 0 and ratio <= 0)
    return row


def _evaluate_chunk(xs: list[list[float]], settings: MetricSettings, min_cap: float, ratio: float) -> list[dict]:
    return [evaluate_design(x, settings, min_cap, ratio) for x in xs]


def _warm_up() -> int:
    design_metrics(ShoulderGeometry(), HydraulicCylinder(), MetricSettings(resolution=2))
    return 0


def _constraint_names() -> list[str]:
    return [f"g_{k}" for k in _CONSTRAINT_SCALE] + ["g_torque_capacity", "g_rod_ratio"]


def _penalised(row: dict[str, Any], objectives: Sequence[str]) -> tuple[list[float], list[float]]:
    """pymoo's F (minimised) and G (``<= 0``) of a row; an invalid design gets large finite values."""
    F, G = [], []
    for name in objectives:
        col, sign, _ = OBJECTIVES[name]
        v = row[col]
        F.append(-sign * v if math.isfinite(v) else 1e6)
    for g in _constraint_names():
        v = row[g] / _CONSTRAINT_SCALE.get(g[2:], 1.0)
        G.append(v if math.isfinite(v) else 1e6)
    return F, G


@dataclass(frozen=True)
class DesignResult:
    """Outcome of :func:`optimise_design`.

    Attributes:
        objectives: names (see :data:`OBJECTIVES`). evaluations: every evaluated design (rows).
        pareto: the feasible non-dominated rows, best first by the first objective.
        default: the default design's row (the library's geometry and cylinder), with ``dominated``.
        budget: evaluations asked for. bounds, settings, min_torque_capacity: the search set-up.
    """

    objectives: tuple[str, ...]
    evaluations: list[dict[str, Any]]
    pareto: list[dict[str, Any]]
    default: dict[str, Any]
    budget: int
    bounds: DesignBounds
    settings: MetricSettings
    min_torque_capacity: float
    seed: int = 0
    notes: list[str] = field(default_factory=list)

    def fault_tolerant(self, margin: float = 1e-2) -> dict[str, Any] | None:
        """The feasible design (of all evaluated) with ``three_leg_margin_worst >= margin`` and
        ``conditioning_worst`` at least the default's that has the largest three-leg margin, or None."""
        ref = self.default["conditioning_worst"]
        ok = [
            r for r in self.evaluations
            if r["feasible"] and r["three_leg_margin_worst"] >= margin and r["conditioning_worst"] >= ref
        ]  # fmt: skip
        return max(ok, key=lambda r: r["three_leg_margin_worst"]) if ok else None


def _dominates(a: Sequence[float], b: Sequence[float]) -> bool:
    return all(x <= y for x, y in zip(a, b, strict=True)) and any(x < y for x, y in zip(a, b, strict=True))


def _front(rows: list[dict], objectives: Sequence[str]) -> list[dict]:
    feas = [r for r in rows if r["feasible"]]
    F = [_penalised(r, objectives)[0] for r in feas]
    out = [r for i, r in enumerate(feas) if not any(_dominates(F[j], F[i]) for j in range(len(feas)) if j != i)]
    # drop exact duplicates (the same design evaluated twice)
    seen, unique = set(), []
    for r in out:
        key = tuple(round(r[v], 12) for v in VARIABLES)
        if key not in seen:
            seen.add(key)
            unique.append(r)
    col, sign, _ = OBJECTIVES[objectives[0]]
    return sorted(unique, key=lambda r: -sign * r[col])


def _default_x() -> list[float]:
    g, c = ShoulderGeometry(), HydraulicCylinder()
    return [g.lb, g.lp, g.ld, g.lk, g.alpha, c.bore_diameter, c.rod_diameter]


def optimise_design(
    objectives: Sequence[str] = DEFAULT_OBJECTIVES,
    budget: int = 2000,
    bounds: DesignBounds = DEFAULT_BOUNDS,
    settings: MetricSettings | None = None,
    min_torque_capacity: float = 20.0,
    population: int = 40,
    seed: int = 0,
    runner: TaskRunner | None = None,
    scheduler: str | None = None,
    n_workers: int | None = None,
    serial: bool = False,
    progress: bool = False,
) -> DesignResult:
    """NSGA-II over :data:`VARIABLES` within ``bounds``, stopping after ``budget`` evaluations.

    Args:
        objectives: two or more names of :data:`OBJECTIVES`.
        budget: designs to evaluate (>= population); the search stops at the end of the generation
            that reaches it, so up to ``budget + population - 1`` are evaluated (all are kept).
        bounds: the search box. settings: how each design is scored (default ``MetricSettings()``).
        min_torque_capacity: constraint: torque holdable in every direction at every pose [N m].
        population: NSGA-II population size. seed: its random seed (the same seed, the same front).
        runner: an open :class:`TaskRunner` (then ``scheduler``, ``n_workers`` and ``serial`` are
            refused: the runner has them); else one is opened from those (default a local cluster)
            and closed at the end.
        progress: print one line per generation.
    """
    objectives = tuple(objectives)
    unknown = [o for o in objectives if o not in OBJECTIVES]
    if unknown or len(objectives) < 2 or len(set(objectives)) != len(objectives):
        raise StudyError(
            f"objectives must be two or more distinct names of {sorted(OBJECTIVES)}, got {list(objectives)}"
        )
    for name, value, low in (("budget", budget, 2), ("population", population, 2)):
        as_integer(value, name, low, error=StudyError)
    if budget < population:
        raise StudyError(f"budget ({budget}) must be at least the population ({population})")
    if not isinstance(bounds, DesignBounds):
        raise StudyError(f"bounds must be DesignBounds, got {type(bounds).__name__}")
    settings = MetricSettings() if settings is None else settings
    require_type(settings, MetricSettings, "settings", StudyError)
    min_torque_capacity = as_finite_scalar(min_torque_capacity, "min_torque_capacity", "N m", StudyError)
    if min_torque_capacity < 0:
        raise StudyError(f"min_torque_capacity must be >= 0 [N m], got {min_torque_capacity!r}")
    seed = as_integer(seed, "seed", 0, error=StudyError)
    if runner is not None:
        require_type(runner, TaskRunner, "runner", StudyError)
        given = [name for name, value in (("scheduler", scheduler), ("n_workers", n_workers)) if value is not None]
        if given or serial:
            raise StudyError(f"{', '.join(given + ['serial'] * serial)}: the runner given has its own")
    pymoo_problem = require("pymoo.core.problem")
    nsga2 = require("pymoo.algorithms.moo.nsga2")
    pymoo_optimize = require("pymoo.optimize")
    evaluations: list[dict[str, Any]] = []
    own = runner is None
    active: TaskRunner = TaskRunner(scheduler, n_workers, serial, warm_up=_warm_up) if runner is None else runner
    if own:
        active.__enter__()
    try:
        chunks_per_batch = max(1, 2 * active.workers)

        def evaluate(X: np.ndarray) -> list[dict]:
            xs = [list(map(float, x)) for x in X]
            size = max(1, math.ceil(len(xs) / chunks_per_batch))
            chunks = [xs[i : i + size] for i in range(0, len(xs), size)]
            rows: list[list[dict]] = [[] for _ in chunks]
            for i, result, error in active.map_unordered(
                _evaluate_chunk, chunks, settings=settings, min_cap=float(min_torque_capacity),
                ratio=bounds.max_rod_ratio,
            ):  # fmt: skip
                if error is not None:
                    raise StudyError(f"design evaluation failed: {type(error).__name__}: {error}")
                rows[i] = result
            flat = [r for chunk in rows for r in chunk]
            evaluations.extend(flat)
            return flat

        class _Problem(pymoo_problem.Problem):  # type: ignore[name-defined]
            def _evaluate(self, X: np.ndarray, out: dict, *args: Any, **kwargs: Any) -> None:
                rows = evaluate(X)
                FG = [_penalised(r, objectives) for r in rows]
                out["F"] = np.array([f for f, _ in FG])
                out["G"] = np.array([g for _, g in FG])
                if progress:
                    feas = sum(r["feasible"] for r in rows)
                    print(f"design: {len(evaluations)} / {budget} evaluated, {feas} / {len(rows)} feasible", flush=True)

        problem = _Problem(
            n_var=len(VARIABLES), n_obj=len(objectives), n_ieq_constr=len(_constraint_names()),
            xl=bounds.low, xu=bounds.high,
        )  # fmt: skip
        rng = np.random.default_rng(seed)
        x0 = np.clip(np.array(_default_x()), bounds.low, bounds.high)
        start = bounds.low + rng.random((population, len(VARIABLES))) * (bounds.high - bounds.low)
        start[0] = x0
        algorithm = nsga2.NSGA2(pop_size=population, sampling=start, eliminate_duplicates=True)
        pymoo_optimize.minimize(problem, algorithm, ("n_eval", budget), seed=seed, verbose=False)
    finally:
        if own:
            active.close()
    default = evaluate_design(_default_x(), settings, float(min_torque_capacity), bounds.max_rod_ratio)
    front = _front(evaluations, objectives)
    fd = _penalised(default, objectives)[0]
    default["dominated"] = any(_dominates(_penalised(r, objectives)[0], fd) for r in front)
    return DesignResult(
        objectives, evaluations, front, default, budget, bounds, settings, float(min_torque_capacity), seed
    )


# ------------------------------------------------------------------------------- verification
@dataclass(frozen=True)
class Verification:
    """Independent check of a design (:func:`verify_design`).

    Attributes:
        resolution: grid points per angle of the fine grid. minors_min: smallest ``|DM_i|`` per leg
            on it [m^3/rad^3], shape (4,); normalised_min: the same normalised [1], shape (4,);
            sign_changes: per leg, whether ``DM_i`` takes both signs on the grid (a zero inside).
        runs: one dict per closed-loop run: leg (1..4), face_deg, rms_error_deg / max_error_deg,
            mpc_not_ok, torque_not_produced (of samples), max_abs_force_N.
    """

    resolution: int
    minors_min: tuple[float, ...]
    normalised_min: tuple[float, ...]
    sign_changes: tuple[bool, ...]
    runs: list[dict[str, Any]]


def _limp_run(
    geometry: ShoulderGeometry, cylinder: HydraulicCylinder, leg: int, face: float, duration: float, payload: float
) -> dict[str, Any]:
    robot = HydraulicShoulder(geometry)
    limit = geometry.workspace_limit
    center = (0.0, 0.0, math.copysign(limit - math.radians(0.5), face))
    ref = FigureEightTrajectory(math.radians(15.0), 4.0, center=center)
    mpc = TrackingMPC(robot, TrackingProblem(horizon=20, dt=0.01, actuators=cylinder))
    # the leg is limp from the start and the allocator knows it: the three others must hold the platform
    spec = AllocationSpec(objective="min_norm", failed=[leg], actuators=cylinder)
    allocator = ForceAllocator(robot, spec=spec, solver="nullspace")
    body = RigidBody(mass=payload, com=np.array([0.0, 0.0, 0.30]), inertia=np.zeros((3, 3)))
    dynamics = PlatformDynamics(payload=body if payload > 0 else None)
    sim = ClosedLoopSimulation(
        robot, ref, mpc, allocator=allocator, dynamics=dynamics, failure=LegFailure(leg, "limp", 0.0, 0.0), seed=0
    )
    res = sim.run(duration)
    s = res.summary(0.5)
    statuses = res.components["allocation_status"]
    lost = sum(not AllocationStatus(st).torque_produced for st in statuses)
    return {"leg": leg + 1, "face_deg": math.degrees(center[2]), "rms_error_deg": s["rms_error_deg"],
            "max_error_deg": s["max_error_deg"], "mpc_not_ok": s["fallbacks"], "torque_not_produced": lost,
            "samples": len(statuses), "max_abs_force_N": s.get("max_abs_force_N", math.nan)}  # fmt: skip


def verify_design(
    geometry: ShoulderGeometry,
    cylinder: HydraulicCylinder | None = None,
    resolution: int = 41,
    legs: Sequence[int] = (0, 2),
    face: float = -1.0,
    duration: float = 4.0,
    payload: float = 2.0,
) -> Verification:
    """Minors of ``geometry`` on a fine ``resolution^3`` grid over its workspace, and closed-loop runs
    (figure-eight of 15 deg about ``theta_z = +-(limit - 0.5 deg)``, ``face`` giving the sign; ``payload``
    [kg] 0.30 m above C) with each of ``legs`` (0..3) limp from the start: the MPC and the allocator
    (``min_norm`` on the three healthy ``cylinder`` legs) know it; a run reports the tracking error,
    the samples whose torque the three legs cannot produce within their bounds, and the largest force."""
    cylinder = HydraulicCylinder() if cylinder is None else cylinder
    if not isinstance(geometry, ShoulderGeometry):
        raise StudyError(f"geometry must be a ShoulderGeometry, got {type(geometry).__name__}")
    resolution = as_integer(resolution, "resolution", 2, error=StudyError)
    robot = HydraulicShoulder(geometry)
    q = workspace_grid(geometry.workspace_limit, resolution)
    # the minors by LU determinants of the three-row sub-Jacobians (not the closed-form kernel of the search)
    J = robot.jacobian(q)
    DM = np.stack([np.linalg.det(np.delete(J, i, axis=1)) for i in range(4)], axis=1)
    rows = np.linalg.norm(J, axis=2)
    hadamard = np.stack([np.prod(np.delete(rows, i, axis=1), axis=1) for i in range(4)], axis=1)
    normalised = np.abs(DM) / hadamard
    runs = [_limp_run(geometry, cylinder, leg, face, duration, payload) for leg in legs]
    return Verification(
        resolution=int(resolution),
        minors_min=tuple(float(v) for v in np.abs(DM).min(axis=0)),
        normalised_min=tuple(float(v) for v in normalised.min(axis=0)),
        sign_changes=tuple(bool(DM[:, i].min() < 0 < DM[:, i].max()) for i in range(4)),
        runs=runs,
    )


# ------------------------------------------------------------------------------------ outputs
def geometry_of(row: dict[str, Any], base: ShoulderGeometry | None = None) -> ShoulderGeometry:
    """The :class:`ShoulderGeometry` of a design row (stroke and workspace from ``base``)."""
    base = ShoulderGeometry() if base is None else base
    missing = [v for v in VARIABLES if v not in row] if isinstance(row, dict) else list(VARIABLES)
    if missing:
        raise StudyError(f"a design row needs {', '.join(VARIABLES)}; missing {', '.join(missing)}")
    return ShoulderGeometry(**_design([row[v] for v in VARIABLES], base)[0])


def cylinder_of(row: dict[str, Any]) -> HydraulicCylinder:
    """The :class:`HydraulicCylinder` of a design row (bore and rod; the other fields default)."""
    return HydraulicCylinder(bore_diameter=float(row["bore"]), rod_diameter=float(row["rod"]))


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    cols = list(rows[0]) if rows else list(VARIABLES)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in r.items()})


def write_design_outputs(result: DesignResult, out: str | Path) -> list[Path]:
    """Write ``pareto.csv`` (one row per Pareto design: the five dimensions [m, rad], bore, rod [m],
    every objective and metric), ``evaluations.csv``, ``default.csv`` and the plots
    ``pareto_<a>_<b>.png`` (each pair of objectives: every evaluated feasible design, the front, the
    default design as a star); returns the paths."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise StudyError(f"out must be a directory, and {str(out)!r} is a file")
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, rows in (("pareto", result.pareto), ("evaluations", result.evaluations), ("default", [result.default])):
        p = out / f"{name}.csv"
        _write_csv(p, rows)
        paths.append(p)
    plt = pyplot()
    objs = result.objectives
    feas = [r for r in result.evaluations if r["feasible"]]
    for a in range(len(objs)):
        for b in range(a + 1, len(objs)):
            ca, cb = OBJECTIVES[objs[a]][0], OBJECTIVES[objs[b]][0]
            fig, ax = plt.subplots(figsize=(6.4, 4.8), layout="constrained")
            ax.scatter([r[ca] for r in feas], [r[cb] for r in feas], s=8, c="0.75", label="feasible designs")
            ax.scatter([r[ca] for r in result.pareto], [r[cb] for r in result.pareto], s=18, c="C0",
                       label="Pareto front (all objectives)")  # fmt: skip
            d = result.default
            ax.scatter([d[ca]], [d[cb]], marker="*", s=220, c="C3", edgecolors="k", zorder=5,
                       label="default geometry and cylinder")  # fmt: skip
            ax.set_xlabel(OBJECTIVES[objs[a]][2])
            ax.set_ylabel(OBJECTIVES[objs[b]][2])
            ax.set_title(f"design search: {len(result.evaluations)} evaluations, {len(result.pareto)} on the front")
            ax.legend(fontsize=8)
            p = out / f"pareto_{objs[a]}_{objs[b]}.png"
            paths.append(save_figure(fig, p))
    return paths
