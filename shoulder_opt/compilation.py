"""Compile every numba kernel of the library ahead of use, in parallel processes.

The kernels are compiled on first use and cached on disk beside the sources (numba's
``cache=True``); every later process loads them in seconds. A fresh install therefore pays the
compilation once: about 4.5 minutes of one core on a slow machine, most of it in four groups
(kinematics, allocation, estimation, the physical plant). :func:`compile_kernels` runs the groups
in ``jobs`` processes at once, so that a fresh install, a CI run or a cluster node pays it once, in
parallel, before its first control step (``shoulder-opt compile``). With a warm cache it only
loads the kernels (seconds).

Each group warms the objects whose kernels it needs (their constructors and ``warm_up`` methods
call every kernel once, as the library does for its own objects); the groups overlap a little
(an allocation kernel inlines kinematics), which costs time, never correctness: numba writes
each cache file atomically.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from shoulder_opt._validation import as_integer
from shoulder_opt.errors import InputError, ShoulderOptError

__all__ = ["COSTS", "GROUPS", "cache_is_warm", "compile_group", "compile_kernels"]


def _module(name: str) -> Any:
    """Import ``shoulder_opt.<name>`` now: a group imports only its own layers (importing
    :mod:`shoulder_opt.allocation` compiles the allocation kernels, which another process does)."""
    return importlib.import_module(f"shoulder_opt.{name}")


def _kinematics() -> None:
    _module("kinematics").HydraulicShoulder().warm_up()
    _module("dynamics").PlatformDynamics().torque(np.zeros(3), np.zeros(3), np.zeros(3))


def _estimation() -> None:
    robot = _module("kinematics").HydraulicShoulder()
    estimation = _module("estimation")
    estimation.OrientationEstimator(robot)
    estimation.OrientationFilter(robot)


def _allocation() -> None:
    _module("allocation").ForceAllocator().warm_up()


def _control() -> None:
    _module("mpc").TrackingMPC(_module("kinematics").HydraulicShoulder())
    _module("studies.campaign").warm_up()  # closed loops: estimator, filter, MPC, allocation, limp leg


def _physical() -> None:
    if importlib.util.find_spec("mujoco") is None:  # the physics extra is not installed: nothing to warm
        return
    figure_eight = _module("trajectories").FigureEightTrajectory(math.radians(20), 4.0)
    physical = _module("simulation.physical")
    physical.run_physical(physical.PhysicalScenario(figure_eight, 0.01))  # plant, hydraulics, cascade, monitor


#: group name -> what it warms, in the order a process runs them (kinematics first: the others call
#: its kernels)
GROUPS: dict[str, Callable[[], None]] = {
    "kinematics": _kinematics,
    "allocation": _allocation,
    "estimation": _estimation,
    "physical": _physical,
    "control": _control,
}
#: compile time of each group from a cold cache, measured on one core of a 2-core AMD EPYC host
#: [s] (with the others' kernels cached): the weights that balance the processes
COSTS = {"kinematics": 50.0, "allocation": 90.0, "estimation": 80.0, "physical": 30.0, "control": 15.0}


#: a module that defines numba kernels (``@numba.njit(...)`` or ``_jit = numba.njit(...)``)
_KERNEL_MODULE = re.compile(r"^\s*(@numba\.njit|\w+ = numba\.njit)\(", re.MULTILINE)


def cache_is_warm(package: str | Path | None = None) -> bool:
    """True if every module with numba kernels under ``package`` (default this package) has a
    cache index newer than its source in its ``__pycache__`` (numba's default cache place; False
    whenever ``NUMBA_CACHE_DIR`` moves it). A cheap test (file names and times, nothing imported)
    of whether :func:`compile_kernels` has anything to do; a kernel edited since is compiled on
    first use as always."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return False
    root = Path(__file__).resolve().parent if package is None else Path(package)
    for source in root.rglob("*.py"):
        if not _KERNEL_MODULE.search(source.read_text(encoding="utf-8")):
            continue
        cache = source.parent / "__pycache__"
        built = source.stat().st_mtime
        if not any(index.stat().st_mtime >= built for index in cache.glob(f"{source.stem}.*.nbi")):
            return False
    return True


def compile_group(name: str) -> float:
    """Compile (or load) the kernels of group ``name`` (:data:`GROUPS`) in this process; the wall time [s]."""
    if name not in GROUPS:
        raise InputError(f"unknown kernel group {name!r}; expected one of {list(GROUPS)}")
    t0 = time.perf_counter()
    GROUPS[name]()
    return time.perf_counter() - t0


def _split(groups: Sequence[str], jobs: int) -> list[list[str]]:
    """Deal the groups out to at most ``jobs`` processes, longest first to the least loaded (by
    :data:`COSTS`); each process runs its groups in :data:`GROUPS` order."""
    lanes: list[list[str]] = [[] for _ in range(min(jobs, len(groups)))]
    load = [0.0] * len(lanes)
    for name in sorted(groups, key=lambda g: -COSTS[g]):
        k = load.index(min(load))
        lanes[k].append(name)
        load[k] += COSTS[name]
    order = list(GROUPS)
    return [sorted(lane, key=order.index) for lane in lanes]


def compile_kernels(
    jobs: int | None = None, groups: Sequence[str] | None = None, timeout: float = 1800.0
) -> dict[str, float]:
    """Compile (or load) the kernels of ``groups`` (default all of :data:`GROUPS`) in ``jobs``
    processes (default ``os.cpu_count()``, at most one per group); returns group -> wall time [s].

    Each process is ``python -m shoulder_opt.compilation GROUP ...`` with this interpreter, so the
    kernels land in the cache the library reads. Raises :class:`ShoulderOptError` if a process
    fails (its last output lines in the message) or does not finish within ``timeout`` [s].
    """
    names = list(GROUPS) if groups is None else list(groups)
    unknown = [g for g in names if g not in GROUPS]
    if unknown or not names:
        raise InputError(f"groups must be names of {list(GROUPS)}, got {list(names)}")
    jobs = (os.cpu_count() or 1) if jobs is None else as_integer(jobs, "jobs", 1)
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "shoulder_opt.compilation", *lane],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for lane in _split(names, jobs)
    ]
    times: dict[str, float] = {}
    deadline = time.monotonic() + timeout
    failures = []
    for proc in procs:
        try:
            out, _ = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            for p in procs:
                p.kill()
                p.wait()
            raise ShoulderOptError(f"compiling the kernels took more than {timeout:g} s") from None
        lines = out.strip().splitlines()
        if proc.returncode != 0:
            failures.append(" | ".join(lines[-3:]))
            continue
        for line in lines:
            if line.startswith("compiled "):
                _, name, seconds = line.split()
                times[name] = float(seconds)
    if failures:
        raise ShoulderOptError(f"compiling the kernels failed: {'; '.join(failures)}")
    return times


def _main(argv: list[str]) -> int:
    for name in argv:
        print(f"compiled {name} {compile_group(name):.3f}", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover - run by compile_kernels
    sys.exit(_main(sys.argv[1:]))
