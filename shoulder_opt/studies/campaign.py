"""Monte-Carlo campaigns: seeded closed-loop runs over a spec's scenarios, streamed to a Parquet dataset.

A campaign (:class:`~shoulder_opt.studies.spec.CampaignSpec`) is a list of tasks; :func:`run_task`
turns one task into one row of metrics by a closed-loop run on the kinematic plant
(:class:`~shoulder_opt.simulation.ClosedLoopSimulation`: estimator, MPC, force allocation).
:func:`run_campaign` runs the tasks through a :class:`~shoulder_opt.studies.execution.TaskRunner`
(serial, local Dask cluster or a scheduler address) and streams the rows to ``OUT/results/`` as
Parquet part files (each written to a temporary name, then renamed: a killed client leaves only
whole files). It is resumable: tasks whose ``task_id`` is already in the dataset are not rerun, and
each task is written once. It is reproducible: a task's noise seed is derived from its parameters
(:func:`~shoulder_opt.studies.spec.task_seed`), so the same task gives the same row on any worker
(apart from the timing columns ``step_ms_*``, ``wall_s`` and ``worker``).

Fault classes: ``limp`` / ``stuck`` (a leg fails in the plant at ``fault_time``; the controller is
told ``detection_delay`` later), and the length-sensor faults ``sensor_bias``, ``sensor_drift``,
``sensor_stuck``, ``sensor_spikes``, ``sensor_dropout`` (the faulty leg's sensor from ``fault_time``
on, of size ``fault_size``: a :class:`~shoulder_opt.simulation.SensorFault` injected by the
simulation, the same as ``shoulder-opt track --sensor-fault``). The estimator (``lsq`` or
``filter``) must detect and isolate it: the row gives the measured ``alarm_delay_s``,
``detection_delay_s``, the ``isolated_leg`` and the false alarms before the fault.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shoulder_opt._validation import as_finite_scalar, as_integer
from shoulder_opt.dynamics import PlatformDynamics, RigidBody
from shoulder_opt.errors import ShoulderOptError
from shoulder_opt.geometry import ShoulderGeometry
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc import TrackingMPC, TrackingProblem
from shoulder_opt.simulation import ClosedLoopSimulation, LegFailure, SensorFault, SimulationResult
from shoulder_opt.status import StatusEnum
from shoulder_opt.studies.errors import CampaignError, StudyError, require
from shoulder_opt.studies.execution import TaskRunner
from shoulder_opt.studies.spec import (
    PARAMETERS,
    SENSOR_FAULT_CLASSES,
    CampaignSpec,
    load_spec,
    task_id,
    task_seed,
)
from shoulder_opt.trajectories import ConeTrajectory, FigureEightTrajectory, Trajectory, book_trajectory

__all__ = [
    "METRIC_COLUMNS",
    "TIMING_COLUMNS",
    "TaskStatus",
    "TaskFailure",
    "CampaignResult",
    "read_results",
    "run_campaign",
    "run_task",
    "run_tasks",
    "warm_up",
]

#: metric columns of a row -> meaning (the parameters, ``replicate``, ``task_id`` and ``seed`` come first)
METRIC_COLUMNS = {
    "status": "ok, or error (the run raised a ShoulderOptError: see `error`)",
    "error": "error message ('' if ok)",
    "rms_error_deg": "RMS tracking error after settle_time [deg]",
    "max_error_deg": "largest tracking error after settle_time [deg]",
    "stroke_margin_m": "worst stroke margin (negative: violated) [m]",
    "leg_rate_margin_mps": "worst leg-rate margin of the healthy legs [m/s]",
    "workspace_margin_rad": "worst workspace margin [rad]",
    "max_abs_force_N": "largest allocated |f| [N]",
    "mpc_not_ok": "samples whose MPC status is not ok (fallbacks)",
    "mpc_soft": "samples solved with soft limits",
    "allocation_not_optimal": "samples whose allocation is not optimal",
    "alarm_delay_s": "sensor faults: onset to the estimator's first alarm [s] (NaN: none / no sensor fault)",
    "detection_delay_s": "sensor faults: onset to isolation of the faulty leg [s] (NaN: never / no sensor fault)",
    "isolated_leg": "first leg the estimator attributed a fault to, 1..4 (0: none)",
    "false_alarms": "samples with an estimator alarm before a sensor fault, or in the whole run without one "
    "(estimators lsq / filter; 0 for closed_form / truth)",
    "step_ms_median": "control step time, median [ms]",
    "step_ms_p99": "control step time, 99th percentile [ms]",
    "step_ms_max": "control step time, max [ms]",
    "wall_s": "wall time of the task [s]",
    "cpu_s": "CPU time of the thread that ran the task [s] (below wall_s: the task waited for the CPU or the GIL)",
    "worker": "host:pid that ran the task",
}
#: columns that differ between runs of the same task (timings, the worker)
TIMING_COLUMNS = ("step_ms_median", "step_ms_p99", "step_ms_max", "wall_s", "cpu_s", "worker")
_INT_METRICS = ("mpc_not_ok", "mpc_soft", "allocation_not_optimal", "isolated_leg", "false_alarms")
_STR_METRICS = ("status", "error", "worker")


class TaskStatus(StatusEnum, ok=("ok",)):
    """Outcome of one task (the ``status`` column): ``ok``, or ``error`` (the run raised a
    :class:`ShoulderOptError`; the row's metrics are NaN and ``error`` holds the message)."""

    OK = "ok"
    ERROR = "error"


#: estimator statuses that are not an alarm (the rest: a fault detected, isolated, compensated,
#: a spike rejected, a dropout, ... ; "" where the estimator gives no status)
QUIET_STATUSES = ("", "ok", "initialised")


def _trajectory(task: dict[str, Any]) -> Trajectory:
    amp, period = math.radians(task["amplitude_deg"]), task["period"]
    if task["trajectory"] == "figure8":
        return FigureEightTrajectory(amp, period)
    if task["trajectory"] == "cone":
        return ConeTrajectory(amp, period)
    return book_trajectory()


def _empty_metrics() -> dict[str, Any]:
    out: dict[str, Any] = {k: math.nan for k in METRIC_COLUMNS}
    out.update({k: 0 for k in _INT_METRICS})
    out.update({k: "" for k in _STR_METRICS})
    return out


def run_task(task: dict[str, Any], duration: float, settle_time: float = 0.5, campaign_seed: int = 0) -> dict[str, Any]:
    """One seeded closed-loop run reduced to a row (the task's values, ``task_id``, ``seed`` and
    :data:`METRIC_COLUMNS`). A run that raises a :class:`ShoulderOptError` gives ``status="error"``."""
    t_start, cpu_start = time.perf_counter(), time.thread_time()
    seed = task_seed(task, campaign_seed)
    row: dict[str, Any] = {**task, "task_id": task_id(task, campaign_seed), "seed": seed, **_empty_metrics()}
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    try:
        geometry = ShoulderGeometry(
            lb=task["lb"], lp=task["lp"], ld=task["ld"], lk=task["lk"], alpha=math.radians(task["alpha_deg"])
        )
        robot = HydraulicShoulder(geometry)
        problem = TrackingProblem(horizon=task["horizon"], dt=task["dt"], tracking_weight=task["tracking_weight"])
        mpc = TrackingMPC(robot, problem, solver=task["solver"])
        leg, fault = task["fault_leg"] - 1, task["fault"]
        failure = sensor = None
        if fault in ("limp", "stuck"):
            failure = LegFailure(leg, fault, task["fault_time"], task["detection_delay"])
        elif fault in SENSOR_FAULT_CLASSES:
            sensor = SensorFault(fault.removeprefix("sensor_"), leg, task["fault_size"], task["fault_time"], seed=seed)
        dynamics: Any = _payload_dynamics(task["payload_mass"]) if task["payload_mass"] > 0 else "auto"
        sim = ClosedLoopSimulation(
            robot, _trajectory(task), mpc, noise=task["noise"], estimator=task["estimator"], dynamics=dynamics,
            failure=failure, sensor_fault=sensor, seed=seed,
        )  # fmt: skip
        result = sim.run(duration)
    except ShoulderOptError as exc:
        row["status"], row["error"] = TaskStatus.ERROR.value, f"{type(exc).__name__}: {exc}"
        row["wall_s"], row["cpu_s"] = time.perf_counter() - t_start, time.thread_time() - cpu_start
        return row
    s = result.summary(settle_time)
    m = s["margins"]
    alloc = result.components.get("allocation_status", ())
    row.update(
        status=TaskStatus.OK.value,
        rms_error_deg=s["rms_error_deg"],
        max_error_deg=s["max_error_deg"],
        stroke_margin_m=m["stroke"],
        leg_rate_margin_mps=m["leg_rate"],
        workspace_margin_rad=m["workspace"],
        max_abs_force_N=s.get("max_abs_force_N", math.nan),
        mpc_not_ok=s["fallbacks"],
        mpc_soft=s["soft_solves"],
        allocation_not_optimal=int(sum(getattr(a, "value", a) != "optimal" for a in alloc)),
        step_ms_median=s["step_ms"]["median"],
        step_ms_p99=s["step_ms"]["p99"],
        step_ms_max=s["step_ms"]["max"],
    )
    row.update(_estimator_metrics(result, sensor))
    row["wall_s"], row["cpu_s"] = time.perf_counter() - t_start, time.thread_time() - cpu_start
    return row


def _estimator_metrics(result: SimulationResult, sensor: SensorFault | None) -> dict[str, Any]:
    """``alarm_delay_s``, ``detection_delay_s``, ``isolated_leg`` (1..4, 0: none) and ``false_alarms``
    from the estimator's per-sample statuses and faulty legs recorded by the simulation."""
    t = result.times
    alarm = np.array([s not in QUIET_STATUSES for s in result.estimator_status], dtype=bool)
    legs = result.estimator_faulty_leg
    if legs is None or len(alarm) != len(t):  # an estimator without statuses (closed_form, truth)
        return {}
    onset = len(t) if sensor is None else int(np.searchsorted(t, sensor.time - 1e-12))
    out: dict[str, Any] = {"false_alarms": int(alarm[:onset].sum())}
    named = np.flatnonzero(legs >= 0)
    out["isolated_leg"] = int(legs[named[0]]) + 1 if named.size else 0
    if sensor is not None:
        first_alarm = np.flatnonzero(alarm[onset:])
        out["alarm_delay_s"] = float(t[onset + first_alarm[0]] - sensor.time) if first_alarm.size else math.nan
        right = np.flatnonzero(legs[onset:] == sensor.leg)
        out["detection_delay_s"] = float(t[onset + right[0]] - sensor.time) if right.size else math.nan
    return out


def _payload_dynamics(mass: float) -> PlatformDynamics:
    """Default platform plus a point payload of ``mass`` [kg] 0.30 m above C."""
    return PlatformDynamics(payload=RigidBody(mass=mass, com=np.array([0.0, 0.0, 0.30]), inertia=np.zeros((3, 3))))


@dataclass(frozen=True)
class TaskFailure:
    """A task of a chunk that raised an exception that is not a :class:`ShoulderOptError` (a
    bug: not a row), with ``error`` as ``"Type: message"``."""

    task_id: str
    error: str


def run_tasks(
    tasks: list[dict[str, Any]], duration: float, settle_time: float, campaign_seed: int, task_retries: int = 0
) -> list[dict[str, Any] | TaskFailure]:
    """:func:`run_task` over a chunk of tasks (one Dask task per chunk keeps the overhead small):
    a row per task, or a :class:`TaskFailure` for a task that raised on each of its
    ``1 + task_retries`` attempts (the chunk's other tasks still give their rows)."""
    out: list[dict[str, Any] | TaskFailure] = []
    for t in tasks:
        for attempt in range(1 + task_retries):
            try:
                out.append(run_task(t, duration, settle_time, campaign_seed))
                break
            except Exception as exc:  # noqa: BLE001 - one task's bug must not take its chunk's rows with it
                if attempt == task_retries:
                    out.append(TaskFailure(task_id(t, campaign_seed), f"{type(exc).__name__}: {exc}"))
    return out


def warm_up() -> int:
    """Run a tiny task once so that every kernel a task uses is loaded (in a new process the first
    run costs seconds); returns the process id."""
    task = {k: p.default for k, p in PARAMETERS.items()} | {"replicate": 0, "fault": "sensor_bias"}
    run_task(task, duration=0.03, settle_time=0.0)
    run_task(task | {"estimator": "filter"}, duration=0.03, settle_time=0.0)
    run_task(task | {"fault": "limp", "fault_time": 0.0, "payload_mass": 1.0}, duration=0.03, settle_time=0.0)
    return os.getpid()


# --------------------------------------------------------------------------------- the dataset
def _columns() -> list[str]:
    return [*PARAMETERS, "replicate", "task_id", "seed", *METRIC_COLUMNS]


def _schema(pa: Any) -> Any:
    types = {"replicate": pa.int64(), "task_id": pa.string(), "seed": pa.int64()}
    for name, p in PARAMETERS.items():
        types[name] = pa.string() if p.kind is str else pa.int64() if p.kind is int else pa.float64()
    for name in METRIC_COLUMNS:
        types[name] = pa.string() if name in _STR_METRICS else pa.int64() if name in _INT_METRICS else pa.float64()
    return pa.schema([(c, types[c]) for c in _columns()])


def _results_dir(out: Path) -> Path:
    return out / "results"


def finished_task_ids(out: str | Path) -> set[str]:
    """``task_id`` of every row already in ``OUT/results`` (empty if there is none)."""
    rdir = _results_dir(Path(out))
    if not rdir.is_dir() or not any(rdir.glob("*.parquet")):
        return set()
    pq = require("pyarrow.parquet")
    ids: set[str] = set()
    for part in sorted(rdir.glob("*.parquet")):
        ids.update(pq.read_table(part, columns=["task_id"]).column("task_id").to_pylist())
    return ids


def read_results(out: str | Path) -> Any:
    """The campaign's rows as a ``pandas.DataFrame`` (reads ``OUT/results``, a Parquet dataset)."""
    rdir = _results_dir(Path(out))
    if not rdir.is_dir() or not any(rdir.glob("*.parquet")):
        raise CampaignError(f"no results in {str(rdir)!r} (run the campaign first)")
    require("pandas")
    # read with the current schema: parts written before a column was added read as NaN / null there
    pa, pq = require("pyarrow"), require("pyarrow.parquet")
    return pq.read_table(rdir, schema=_schema(pa)).to_pandas()


class _PartWriter:
    """Buffers rows and writes them as whole Parquet part files (temporary name, then rename)."""

    def __init__(self, out: Path, flush_rows: int, flush_seconds: float) -> None:
        self.pa, self.pq = require("pyarrow"), require("pyarrow.parquet")
        self.dir = _results_dir(out)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.schema = _schema(self.pa)
        self.rows: list[dict] = []
        self.flush_rows, self.flush_seconds = flush_rows, flush_seconds
        self.last = time.monotonic()
        self.session = uuid.uuid4().hex[:8]
        self.parts = 0

    def add(self, rows: list[dict]) -> None:
        self.rows.extend(rows)
        if len(self.rows) >= self.flush_rows or time.monotonic() - self.last >= self.flush_seconds:
            self.flush()

    def flush(self) -> None:
        self.last = time.monotonic()
        if not self.rows:
            return
        cols = _columns()
        table = self.pa.Table.from_pylist([{c: r[c] for c in cols} for r in self.rows], schema=self.schema)
        name = f"part-{time.strftime('%Y%m%dT%H%M%S')}-{self.session}-{self.parts:05d}.parquet"
        tmp = self.dir / f".{name}.tmp"
        self.pq.write_table(table, tmp)
        os.replace(tmp, self.dir / name)
        self.parts += 1
        self.rows = []


@dataclass(frozen=True)
class CampaignResult:
    """Outcome of :func:`run_campaign`.

    Attributes:
        out: the campaign directory. tasks: tasks in the spec. skipped: already in the dataset.
        ran: rows written by this call. failed: ``task_id`` -> error of tasks that raised an
            exception that is not a ShoulderOptError (a bug), or whose chunk failed on every retry
            (its worker died); not written, a rerun tries them again. wall_s: wall time [s]. workers: workers used.
    """

    out: Path
    tasks: int
    skipped: int
    ran: int
    failed: dict[str, str]
    wall_s: float
    run_s: float
    workers: int


def _save_spec(spec: CampaignSpec, out: Path) -> None:
    meta = out / "campaign.json"
    info = {"name": spec.name, "seed": spec.seed, "mode": spec.mode, "tasks": len(spec.tasks), "spec": spec.source,
            "varied": list(spec.varied), "duration": spec.duration, "settle_time": spec.settle_time}  # fmt: skip
    if meta.exists():
        old = json.loads(meta.read_text())
        if old.get("name") != spec.name or old.get("seed") != spec.seed:
            raise CampaignError(
                f"{out} holds campaign {old.get('name')!r} (seed {old.get('seed')}); use another --out for "
                f"{spec.name!r} (seed {spec.seed})"
            )
        # every row of the dataset was run with these: resuming under others would mix two campaigns
        changed = [
            f"{key} {old[key]!r} -> {getattr(spec, key)!r} s"
            for key in ("duration", "settle_time")
            if key in old and old[key] != getattr(spec, key)
        ]
        if changed:
            raise CampaignError(
                f"{out} holds the rows of campaign {spec.name!r} run with other settings ({', '.join(changed)}): "
                "they would not be rerun; use another --out (or remove the folder) to run with the new ones"
            )
        # the same for the parameters: the report reads every row of the folder, so a changed grid
        # would report the old spec's tasks beside the new one's
        source = json.loads(json.dumps(spec.source, default=str))
        if "spec" in old and old["spec"] != source:
            keys = sorted(
                f"{table}.{k}"
                for table in {*old["spec"], *source}
                for k in {*(old["spec"].get(table) or {}), *(source.get(table) or {})}
                if (old["spec"].get(table) or {}).get(k) != (source.get(table) or {}).get(k)
            )
            raise CampaignError(
                f"{out} holds the rows of campaign {spec.name!r} run from another spec (changed: {', '.join(keys)}): "
                "resuming would mix the two campaigns' tasks in one dataset and report; use another --out "
                "(or remove the folder) for the changed spec"
            )
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / ".campaign.json.tmp"
    tmp.write_text(json.dumps(info, indent=2, default=str))
    os.replace(tmp, meta)


def run_campaign(
    spec: CampaignSpec | str | Path,
    out: str | Path,
    scheduler: str | None = None,
    n_workers: int | None = None,
    serial: bool = False,
    chunk_size: int | None = None,
    retries: int = 2,
    progress: bool = False,
    flush_rows: int = 200,
    flush_seconds: float = 10.0,
    max_tasks: int | None = None,
    on_rows: Callable[[list[dict]], None] | None = None,
    start_method: str | None = None,
) -> CampaignResult:
    """Run the campaign's unfinished tasks and stream their rows to ``out/results`` (Parquet).

    Args:
        spec: a :class:`CampaignSpec` or the path of its TOML file (validated first).
        out: campaign directory (created; ``campaign.json`` records the spec).
        scheduler, n_workers, serial, retries, progress, start_method: see :class:`TaskRunner`.
        chunk_size: tasks per Dask task (default: about 8 chunks per worker, at most 50 tasks).
        flush_rows, flush_seconds: write a part file after this many rows or seconds.
        max_tasks: run at most this many of the unfinished tasks (the rest on a later call).
        on_rows: called with each chunk's rows after they are buffered (e.g. to interrupt in a test).
    Raises:
        SpecError: an invalid spec. CampaignError: ``out`` holds another campaign.
    """
    t0 = time.perf_counter()
    spec = spec if isinstance(spec, CampaignSpec) else load_spec(spec)
    for name, value in (("max_tasks", max_tasks), ("chunk_size", chunk_size)):
        if value is not None:
            as_integer(value, name, 1, what="or None", error=StudyError)
    as_integer(flush_rows, "flush_rows", 1, error=StudyError)
    if not as_finite_scalar(flush_seconds, "flush_seconds", "s", StudyError) > 0:
        raise StudyError(f"flush_seconds must be positive [s], got {flush_seconds!r}")
    if not isinstance(progress, bool):
        raise StudyError(f"progress must be True or False, got {progress!r}")
    # the runner's options are checked here, before anything is written (the cluster starts later)
    runner = TaskRunner(
        scheduler, n_workers, serial, retries, progress=False, warm_up=None if serial else warm_up,
        start_method=start_method,
    )  # fmt: skip
    out = Path(out)
    _save_spec(spec, out)
    done = finished_task_ids(out)
    todo = [t for t, i in zip(spec.tasks, spec.task_ids(), strict=True) if i not in done]
    skipped = len(spec.tasks) - len(todo)
    if max_tasks is not None:
        todo = todo[:max_tasks]
    if not todo:  # nothing to run: no cluster to start
        return CampaignResult(out, len(spec.tasks), skipped, 0, {}, time.perf_counter() - t0, 0.0, 0)
    writer = _PartWriter(out, flush_rows, flush_seconds)
    failed: dict[str, str] = {}
    written: set[str] = set()
    # the workers load the kernels before the first task (a serial run loads them in its first task)
    with runner:
        workers = runner.workers
        t_run = time.perf_counter()
        if chunk_size is None:
            # a scheduler may have no worker yet (an adaptive cluster before its jobs start)
            chunk_size = max(1, min(50, len(todo) // (8 * max(workers, 1)) if todo else 1))
        chunks = [todo[i : i + chunk_size] for i in range(0, len(todo), chunk_size)]
        bar = require("tqdm").tqdm(total=len(todo), desc=spec.name, unit="task") if progress else None
        # one client writes; a row is written once even if a retried chunk delivered it twice
        try:
            for i, rows, error in runner.map_unordered(
                run_tasks,
                chunks,
                duration=spec.duration,
                settle_time=spec.settle_time,
                campaign_seed=spec.seed,
                task_retries=retries,
            ):
                if bar is not None:
                    bar.update(len(chunks[i]))  # its rows, failed tasks and all
                if error is not None:  # the chunk itself failed (its worker died on every retry)
                    for t in chunks[i]:
                        failed[task_id(t, spec.seed)] = f"{type(error).__name__}: {error}"
                    continue
                failed.update((r.task_id, r.error) for r in rows if isinstance(r, TaskFailure))
                rows = [r for r in rows if not isinstance(r, TaskFailure)]
                fresh = [r for r in rows if r["task_id"] not in written and r["task_id"] not in done]
                written.update(r["task_id"] for r in fresh)
                writer.add(fresh)
                if on_rows is not None:
                    on_rows(fresh)
        finally:
            writer.flush()
            run_s = time.perf_counter() - t_run
            if bar is not None:
                bar.close()
    return CampaignResult(out, len(spec.tasks), skipped, len(written), failed, time.perf_counter() - t0, run_s, workers)
