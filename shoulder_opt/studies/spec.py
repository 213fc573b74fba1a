"""Campaign specification (TOML), validated completely before anything runs.

A spec has a ``[campaign]`` table and a ``[parameters]`` table (format in ``docs/studies.md``)::

    [campaign]
    name = "noise-and-payload"
    mode = "grid"            # "grid": every combination; "random": `samples` draws
    seed = 0
    duration = 2.0           # simulated time per task [s]
    replicates = 1           # seeded repetitions of every grid point

    [parameters]
    noise = [0.0, 1e-4]                          # a list: grid values (random mode: a choice)
    amplitude_deg = { min = 10, max = 25, num = 4 }   # grid: a linspace
    payload_mass = { uniform = [0.0, 3.0] }      # random mode only: a distribution

Every parameter not given takes its default (:data:`PARAMETERS`). Unknown tables, keys or
parameters, empty grids, ranges with ``min > max``, values outside a parameter's domain and
geometries that :class:`~shoulder_opt.geometry.ShoulderGeometry` rejects all raise
:class:`~shoulder_opt.studies.errors.SpecError` from :func:`load_spec` / :func:`parse_spec`.

Each task is a dict of every parameter's value plus ``replicate``; its id and its seed are
derived from those values and the campaign seed (SHA-256 of their canonical JSON), so the same task
gets the same id and seed on any machine, in any order.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shoulder_opt._validation import as_integer
from shoulder_opt.errors import GeometryError, SolverNotFound
from shoulder_opt.geometry import ShoulderGeometry
from shoulder_opt.qp.registry import resolve
from shoulder_opt.simulation import SENSOR_FAULTS
from shoulder_opt.studies.errors import SpecError, require
from shoulder_opt.trajectories import MAX_TIME

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    tomllib = require("tomli")

__all__ = [
    "CAMPAIGN_KEYS",
    "PARAMETERS",
    "CampaignSpec",
    "Parameter",
    "load_spec",
    "parse_spec",
    "task_id",
    "task_seed",
]


@dataclass(frozen=True)
class Parameter:
    """One scenario parameter: kind (``float``, ``int``, ``str``), default, domain, meaning."""

    kind: type
    default: Any
    help: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    open_low: bool = False

    def check(self, name: str, value: Any) -> Any:
        """The value normalised to ``kind``; :class:`SpecError` outside the domain."""
        if self.kind is str:
            if not isinstance(value, str) or (self.choices is not None and value not in self.choices):
                raise SpecError(f"parameter {name!r}: expected one of {list(self.choices or ())}, got {value!r}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SpecError(f"parameter {name!r}: expected a number, got {value!r}")
        if self.kind is int:
            if float(value) != int(value):
                raise SpecError(f"parameter {name!r}: expected an integer, got {value!r}")
            value = int(value)
        else:
            value = float(value)
        if not math.isfinite(value):
            raise SpecError(f"parameter {name!r}: expected a finite number, got {value!r}")
        low_bad = self.low is not None and (value <= self.low if self.open_low else value < self.low)
        if low_bad or (self.high is not None and value > self.high):
            lo = "-inf" if self.low is None else f"{self.low:g}"
            hi = "inf" if self.high is None else f"{self.high:g}"
            raise SpecError(f"parameter {name!r}: {value!r} outside {'(' if self.open_low else '['}{lo}, {hi}]")
        return value


_G = ShoulderGeometry()
#: campaign fault names of the length-sensor faults (``sensor_<kind>``, kinds of
#: :class:`~shoulder_opt.simulation.SensorFault`)
SENSOR_FAULT_CLASSES = tuple(f"sensor_{kind}" for kind in SENSOR_FAULTS)
#: estimators that test the lengths for sensor faults
FAULT_DETECTING_ESTIMATORS = ("auto", "lsq", "filter")
#: every scenario parameter a spec may set (name -> Parameter); legs are 1..4 as in the paper
PARAMETERS: dict[str, Parameter] = {
    "trajectory": Parameter(str, "figure8", "reference: figure8, cone or book", choices=("figure8", "cone", "book")),
    "amplitude_deg": Parameter(float, 20.0, "figure8 / cone amplitude [deg]", 0.0, 30.0),
    "period": Parameter(float, 4.0, "figure8 / cone period [s]", 0.0, MAX_TIME, open_low=True),
    "payload_mass": Parameter(float, 0.0, "payload on the platform, 0.30 m above C [kg]", 0.0, 100.0),
    "noise": Parameter(float, 0.0, "length-sensor noise std [m]", 0.0, 0.01),
    "fault": Parameter(
        str,
        "none",
        "none; limp, stuck (leg failure in the plant); or a length-sensor fault " + ", ".join(SENSOR_FAULT_CLASSES),
        choices=("none", "limp", "stuck", *SENSOR_FAULT_CLASSES),
    ),
    "fault_leg": Parameter(int, 1, "faulty leg, 1..4", 1, 4),
    "fault_time": Parameter(float, 1.0, "fault onset [s]", 0.0, None),
    "fault_size": Parameter(
        float, 2e-3, "sensor faults: bias and spike height [m], drift rate [m/s] (stuck, dropout: unused)", -0.05, 0.05
    ),
    "detection_delay": Parameter(float, 0.0, "limp / stuck: delay before the controller is told [s]", 0.0, None),
    "lb": Parameter(float, _G.lb, "geometry: C to base points [m]", 0.0, 1.0, open_low=True),
    "lp": Parameter(float, _G.lp, "geometry: C to platform centre [m]", 0.0, 1.0, open_low=True),
    "ld": Parameter(float, _G.ld, "geometry: half distance of the moving points [m]", 0.0, 1.0, open_low=True),
    "lk": Parameter(float, _G.lk, "geometry: moving points below the platform centre [m]", 0.0, 1.0),
    "alpha_deg": Parameter(
        float, math.degrees(_G.alpha), "geometry: angle of C A_4 to y0 [deg]", 0.0, 90.0, open_low=True
    ),
    "horizon": Parameter(int, 20, "MPC horizon [samples]", 1, 200),
    "dt": Parameter(float, 0.01, "sample time [s]", 0.0, 1.0, open_low=True),
    "tracking_weight": Parameter(float, 1e3, "MPC tracking weight [1/rad^2]", 0.0, None, open_low=True),
    "solver": Parameter(str, "osqp", "QP backend of the MPC (any of shoulder_opt.qp)"),
    "estimator": Parameter(
        str,
        "auto",
        "auto (= lsq: per-sample least squares with parity test), filter (OrientationFilter), closed_form or truth",
        choices=("auto", "lsq", "filter", "closed_form", "truth"),
    ),
}
#: keys of the ``[campaign]`` table -> (kind, default, meaning)
CAMPAIGN_KEYS: dict[str, tuple[type, Any, str]] = {
    "name": (str, "campaign", "name of the campaign"),
    "mode": (str, "grid", "grid or random"),
    "samples": (int, 0, "random mode: number of tasks"),
    "seed": (int, 0, "campaign seed (mixed into every task's seed)"),
    "duration": (float, 2.0, "simulated time per task [s]"),
    "settle_time": (float, 0.5, "tracking error counted after this time [s]"),
    "replicates": (int, 1, "seeded repetitions of every grid point"),
}
_DISTRIBUTIONS = ("uniform", "loguniform", "integers")


def _canonical(values: dict[str, Any]) -> str:
    return json.dumps(values, sort_keys=True, separators=(",", ":"), default=float)


def task_id(task: dict[str, Any], campaign_seed: int) -> str:
    """Identity of a task: 16 hex digits of SHA-256 over its parameter values and the campaign seed."""
    return hashlib.sha256(f"{campaign_seed}|{_canonical(task)}".encode()).hexdigest()[:16]


def task_seed(task: dict[str, Any], campaign_seed: int) -> int:
    """Seed of a task's noise (a 63-bit integer derived from its parameters and the campaign seed)."""
    digest = hashlib.sha256(f"seed|{campaign_seed}|{_canonical(task)}".encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign: its settings and the full list of tasks.

    Attributes:
        name, mode ('grid' | 'random'), seed, duration [s], settle_time [s], replicates, samples.
        varied: names of the parameters the spec sets (the others are at their defaults).
        tasks: one dict per task (every parameter of :data:`PARAMETERS` plus ``replicate``).
        source: the spec as parsed (a dict), kept with the results.
    """

    name: str
    mode: str
    seed: int
    duration: float
    settle_time: float
    replicates: int
    samples: int
    varied: tuple[str, ...]
    tasks: tuple[dict[str, Any], ...]
    source: dict

    def __post_init__(self) -> None:
        # parse_spec builds it; built directly, it gets the same checks of its settings and tasks
        if not isinstance(self.name, str) or self.mode not in ("grid", "random"):
            raise SpecError(
                f"CampaignSpec: name must be a str and mode 'grid' or 'random', got {self.name!r}, {self.mode!r}"
            )
        for key, low in (("seed", 0), ("replicates", 1), ("samples", 0)):
            as_integer(getattr(self, key), f"CampaignSpec.{key}", low, error=SpecError)
        d, st = self.duration, self.settle_time
        if not (isinstance(d, float) and isinstance(st, float) and 0 <= st < d < math.inf):
            raise SpecError(f"CampaignSpec: need 0 <= settle_time < duration [s] (floats), got {st!r}, {d!r}")
        if not isinstance(self.tasks, tuple) or not self.tasks:
            raise SpecError("CampaignSpec.tasks must be a non-empty tuple of task dicts")
        keys = {*PARAMETERS, "replicate"}
        for i, task in enumerate(self.tasks):
            if not isinstance(task, dict) or set(task) != keys:
                raise SpecError(f"task {i}: a task is a dict of every parameter of PARAMETERS plus 'replicate'")
            for name, value in task.items():
                if name == "replicate":
                    as_integer(value, f"task {i}: replicate", 0, error=SpecError)
                elif PARAMETERS[name].check(name, value) != value:
                    raise SpecError(f"task {i}: parameter {name!r} must be stored normalised, got {value!r}")
            _check_task(task, i, d, st)

    def task_ids(self) -> list[str]:
        """:func:`task_id` of every task, in order."""
        return [task_id(t, self.seed) for t in self.tasks]


def _campaign(table: Any) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise SpecError("[campaign] must be a table")
    unknown = sorted(set(table) - set(CAMPAIGN_KEYS))
    if unknown:
        raise SpecError(f"unknown key(s) in [campaign]: {unknown}; expected some of {sorted(CAMPAIGN_KEYS)}")
    out = {}
    for key, (kind, default, _) in CAMPAIGN_KEYS.items():
        value = table.get(key, default)
        ok = isinstance(value, str) if kind is str else not isinstance(value, bool) and isinstance(value, (int, float))
        if ok and kind is int:
            ok = isinstance(value, int)
        if not ok or (kind is float and not math.isfinite(value)):
            raise SpecError(f"[campaign] {key}: expected {kind.__name__}, got {value!r}")
        out[key] = kind(value)
    if out["mode"] not in ("grid", "random"):
        raise SpecError(f"[campaign] mode: expected 'grid' or 'random', got {out['mode']!r}")
    if out["mode"] == "random" and out["samples"] < 1:
        raise SpecError(f"[campaign] samples: random mode needs samples >= 1, got {out['samples']}")
    if out["duration"] <= 0 or out["settle_time"] < 0:
        raise SpecError(f"[campaign] duration must be > 0 and settle_time >= 0 [s], got {out['duration']}, "
                        f"{out['settle_time']}")  # fmt: skip
    if out["settle_time"] >= out["duration"]:
        raise SpecError(
            f"[campaign] settle_time must be shorter than duration (the tracking error is taken after it), "
            f"got settle_time {out['settle_time']} s, duration {out['duration']} s"
        )
    if out["seed"] < 0:
        raise SpecError(f"[campaign] seed must be >= 0, got {out['seed']}")
    if out["replicates"] < 1:
        raise SpecError(f"[campaign] replicates must be >= 1, got {out['replicates']}")
    if out["mode"] == "grid" and "samples" in table:
        raise SpecError("[campaign] samples: the number of draws of random mode; a grid runs every combination")
    if out["mode"] == "random" and "replicates" in table:
        raise SpecError("[campaign] replicates: repetitions of grid points; random mode draws `samples` tasks")
    return out


#: parameters that do not act in a task, by the task's values: they are set to their defaults, so
#: that a grid over them does not run the same scenario several times
def _inapplicable(task: dict[str, Any]) -> tuple[str, ...]:
    out: list[str] = []
    if task["trajectory"] == "book":
        out += ["amplitude_deg", "period"]  # the book's waypoints are fixed
    fault = task["fault"]
    if fault == "none":
        out += ["fault_leg", "fault_time", "fault_size", "detection_delay"]
    elif fault in ("limp", "stuck"):
        out += ["fault_size"]
    else:  # a length-sensor fault: the estimator finds it, no delay is told
        out += ["detection_delay"]
        if fault in ("sensor_stuck", "sensor_dropout"):
            out += ["fault_size"]
    return tuple(out)


def _grid_values(name: str, value: Any) -> list[Any]:
    p = PARAMETERS[name]
    if isinstance(value, list):
        if not value:
            raise SpecError(f"parameter {name!r}: empty grid (give at least one value)")
        return [p.check(name, v) for v in value]
    if isinstance(value, dict):
        keys = set(value)
        if keys & set(_DISTRIBUTIONS):
            raise SpecError(f'parameter {name!r}: a distribution ({sorted(keys)}) needs mode = "random"')
        if keys != {"min", "max", "num"}:
            raise SpecError(f"parameter {name!r}: a range needs exactly min, max, num; got {sorted(keys)}")
        lo, hi, num = value["min"], value["max"], value["num"]
        if p.kind is str:
            raise SpecError(f"parameter {name!r}: a range needs a numeric parameter")
        p.check(name, lo)
        p.check(name, hi)
        as_integer(num, f"parameter {name!r}: num", 1, error=SpecError)
        if lo > hi:
            raise SpecError(f"parameter {name!r}: bad range, min {lo!r} > max {hi!r}")
        grid = np.linspace(lo, hi, num).tolist()
        if p.kind is int:
            grid = sorted({round(v) for v in grid})
        return [p.check(name, v) for v in grid]
    return [p.check(name, value)]


def _sampler(name: str, value: Any) -> Callable[[np.random.Generator], Any]:
    p = PARAMETERS[name]
    if isinstance(value, list):
        choices = _grid_values(name, value)
        return lambda rng: choices[int(rng.integers(len(choices)))]
    if isinstance(value, dict):
        if len(value) != 1 or next(iter(value)) not in _DISTRIBUTIONS:
            raise SpecError(
                f"parameter {name!r}: random mode takes a list (choice) or one of {list(_DISTRIBUTIONS)} = [low, high]"
                f", got {value!r}"
            )
        kind, bounds = next(iter(value.items()))
        if not (isinstance(bounds, list) and len(bounds) == 2):
            raise SpecError(f"parameter {name!r}: {kind} needs [low, high], got {bounds!r}")
        lo, hi = (p.check(name, b) for b in bounds)
        if p.kind is str:
            raise SpecError(f"parameter {name!r}: {kind} needs a numeric parameter")
        if lo > hi:
            raise SpecError(f"parameter {name!r}: bad range, low {lo!r} > high {hi!r}")
        if kind == "loguniform":
            if lo <= 0:
                raise SpecError(f"parameter {name!r}: loguniform needs low > 0, got {lo!r}")
            return lambda rng: p.check(name, float(math.exp(rng.uniform(math.log(lo), math.log(hi)))))
        if kind == "integers":
            if p.kind is not int:
                raise SpecError(f"parameter {name!r}: integers needs an integer parameter")
            return lambda rng: int(rng.integers(lo, hi + 1))
        return lambda rng: p.check(name, float(rng.uniform(lo, hi)))
    fixed = p.check(name, value)
    return lambda rng: fixed


def _check_task(task: dict[str, Any], index: int, duration: float, settle_time: float) -> None:
    # the run has floor(duration / dt) samples at k dt (the closed loop's count)
    last = (math.floor(duration / task["dt"] + 1e-9) - 1) * task["dt"]
    if last < settle_time - 1e-12:
        raise SpecError(
            f"task {index}: no sample after settle_time {settle_time:g} s (the last of the run of {duration:g} s at "
            f"dt {task['dt']:g} s is at {max(last, 0.0):g} s): the tracking error would be taken over the whole run"
        )
    if task["fault"] != "none" and not task["fault_time"] < last + 1e-12:
        raise SpecError(
            f"task {index}: fault {task['fault']} at fault_time {task['fault_time']:g} s is not within the run "
            f"(its last sample is at {max(last, 0.0):g} s of duration {duration:g} s): it would never act"
        )
    try:
        ShoulderGeometry(
            lb=task["lb"], lp=task["lp"], ld=task["ld"], lk=task["lk"], alpha=math.radians(task["alpha_deg"])
        )
    except GeometryError as exc:
        raise SpecError(f"task {index}: invalid geometry: {exc}") from None
    if task["fault"] in SENSOR_FAULT_CLASSES and task["estimator"] not in FAULT_DETECTING_ESTIMATORS:
        raise SpecError(
            f"task {index}: fault {task['fault']} needs an estimator that detects sensor faults "
            f"({', '.join(FAULT_DETECTING_ESTIMATORS)}), got {task['estimator']!r}"
        )
    try:
        resolve(task["solver"])
    except SolverNotFound as exc:
        raise SpecError(f"task {index}: {exc}") from None


def parse_spec(data: dict) -> CampaignSpec:
    """Validate a parsed spec (the dict of a TOML file) and expand its tasks; :class:`SpecError` if bad."""
    if not isinstance(data, dict):
        raise SpecError(f"a campaign spec must be a table, got {type(data).__name__}")
    unknown = sorted(set(data) - {"campaign", "parameters"})
    if unknown:
        raise SpecError(f"unknown table(s) {unknown}; a spec has [campaign] and [parameters]")
    camp = _campaign(data.get("campaign", {}))
    params = data.get("parameters", {})
    if not isinstance(params, dict):
        raise SpecError("[parameters] must be a table")
    bad = sorted(set(params) - set(PARAMETERS))
    if bad:
        raise SpecError(f"unknown parameter(s) {bad}; known: {sorted(PARAMETERS)}")
    defaults = {k: p.default for k, p in PARAMETERS.items()}
    tasks: list[dict[str, Any]] = []
    if camp["mode"] == "grid":
        names = list(params)
        axes = [_grid_values(n, params[n]) for n in names]
        for combo in itertools.product(*axes):
            for r in range(camp["replicates"]):
                tasks.append({**defaults, **dict(zip(names, combo, strict=True)), "replicate": r})
    else:
        samplers = {n: _sampler(n, v) for n, v in params.items()}
        rng = np.random.default_rng(camp["seed"])
        for i in range(camp["samples"]):
            tasks.append({**defaults, **{n: s(rng) for n, s in samplers.items()}, "replicate": i})
    ids = [task_id(t, camp["seed"]) for t in tasks]
    if len(set(ids)) != len(ids):
        raise SpecError("the spec gives duplicate tasks (a grid value listed twice?)")
    # parameters that do not act in a task take their defaults; the grid points that become the
    # same scenario then run once
    unique: dict[str, dict[str, Any]] = {}
    for t in tasks:
        normal = {**t, **{name: defaults[name] for name in _inapplicable(t)}}
        unique.setdefault(task_id(normal, camp["seed"]), normal)
    tasks = list(unique.values())
    return CampaignSpec(
        name=camp["name"],
        mode=camp["mode"],
        seed=camp["seed"],
        duration=camp["duration"],
        settle_time=camp["settle_time"],
        replicates=camp["replicates"],
        samples=camp["samples"],
        varied=tuple(params),
        tasks=tuple(tasks),
        source=data,
    )


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate the TOML spec at ``path`` (:class:`SpecError` if unreadable or invalid)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"cannot read spec {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise SpecError(f"spec {str(path)!r} is not UTF-8 text (a binary file?): {exc.reason}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML: {exc}") from None
    return parse_spec(data)
