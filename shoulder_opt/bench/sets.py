"""The benchmark problem sets, generated reproducibly from the library itself.

- ``mpc``: the QPs :class:`~shoulder_opt.mpc.TrackingMPC` solves along closed-loop runs of the
  figure-eight, cone and book reference trajectories at horizons 10, 20 and 40, one sequence per
  (trajectory, horizon), in solve order (same sparsity pattern within a sequence);
- ``diffik``: the same closed loops with horizon 1 (one-step velocity QPs);
- ``allocation``: force-allocation QPs (poses across the workspace x torques x objectives,
  including poses near the three-leg singular planes where a preload is infeasible) plus sweeps
  along the book trajectory, one sequence per objective;
- ``maros``: the shared Maros-Meszaros subset (external yardstick, cold start only).

The closed loops use a kinematically exact plant (``R <- expm([omega dt]x) R``) with seeded
length noise through the estimator-free true pose, so the sets depend only on the library and
the seed. Sets are saved in the versioned format of :mod:`shoulder_opt.bench.problemset` and
loaded back when their generator version matches.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from shoulder_opt import so3
from shoulder_opt.bench.allocation_set import (
    build_allocation_set as build_allocation_qps,
)
from shoulder_opt.bench.maros import load_maros_meszaros
from shoulder_opt.bench.problemset import (
    BenchProblem,
    ProblemSet,
    load_problem_set,
    save_problem_set,
)
from shoulder_opt.errors import InputError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc import TrackingMPC, TrackingProblem
from shoulder_opt.trajectories import (
    ConeTrajectory,
    FigureEightTrajectory,
    book_trajectory,
)

#: bump when a generator changes, so saved sets are regenerated
GENERATOR_VERSION = 2
SEED = 2026
MPC_HORIZONS = (10, 20, 40)
DT = 0.01


def _trajectories(quick: bool):
    deg = np.pi / 180
    trajs = {
        "figure8": FigureEightTrajectory(amplitude=20 * deg, period=4.0),
        "cone": ConeTrajectory(amplitude=15 * deg, period=3.0),
        "book": book_trajectory(),
    }
    return {"figure8": trajs["figure8"]} if quick else trajs


def _closed_loop_qps(robot, trajectory, horizon: int, steps: int, rng, solver: str = "osqp") -> list:
    """QPs solved by a TrackingMPC along ``steps`` samples of a closed loop on ``trajectory``."""
    mpc = TrackingMPC(robot, TrackingProblem(horizon=horizon, dt=DT), solver=solver, record_qps=True)
    angles = trajectory.angles(0.0) + rng.normal(scale=2e-3, size=3)  # start slightly off the reference
    for k in range(steps):
        ref = trajectory.horizon(k * DT, DT, horizon)
        step = mpc.step(angles, ref)
        R = so3.exp(np.asarray(step.omega) * DT) @ so3.rotation_from_angles(angles)
        angles = so3.angles_from_rotation(R) + rng.normal(scale=1e-5, size=3)  # estimation noise
    return list(mpc.recorded_qps)


def build_mpc_set(
    quick: bool = False, horizons: Sequence[int] | None = None, name: str = "mpc", seed: int = SEED
) -> ProblemSet:
    """The ``mpc`` set (``diffik`` with ``horizons=(1,)``): the TrackingMPC QPs along closed loops,
    one sequence per (trajectory, horizon); ``quick``: figure-eight only, horizons 10 and 20."""
    robot = HydraulicShoulder()
    horizons = horizons or ((10, 20) if quick else MPC_HORIZONS)
    steps = 15 if quick else 100
    problems = []
    for ti, (tname, traj) in enumerate(_trajectories(quick).items()):
        for horizon in horizons:
            rng = np.random.default_rng([seed, ti, horizon])
            for k, qp in enumerate(_closed_loop_qps(robot, traj, horizon, steps, rng)):
                seq = f"{tname}_H{horizon}"
                problems.append(
                    BenchProblem(
                        f"{seq}_{k:04d}", seq, k, qp, {"trajectory": tname, "horizon": horizon, "step": k, "t": k * DT}
                    )
                )
    kind = "one-step velocity QPs (horizon 1)" if name == "diffik" else f"tracking-MPC QPs at horizons {list(horizons)}"
    return ProblemSet(
        name,
        tuple(problems),
        f"The {kind} solved along closed-loop runs ({steps} samples at {DT * 1e3:.0f} ms) of the "
        f"{', '.join(_trajectories(quick))} references, in solve order.",
        f"shoulder_opt.bench.sets.build_mpc_set v{GENERATOR_VERSION}",
        seed,
    )


def build_diffik_set(quick: bool = False, seed: int = SEED) -> ProblemSet:
    return build_mpc_set(quick, horizons=(1,), name="diffik", seed=seed)


def build_allocation_set(quick: bool = False, seed: int = SEED) -> ProblemSet:
    return build_allocation_qps(
        quick=quick, seed=seed, generator=f"shoulder_opt.bench.sets.build_allocation_set v{GENERATOR_VERSION}"
    )


BUILDERS: dict[str, Callable[..., ProblemSet]] = {
    "mpc": build_mpc_set,
    "diffik": build_diffik_set,
    "allocation": build_allocation_set,
}


def get_problem_set(
    name: str, quick: bool = False, directory: str | Path | None = None, regenerate: bool = False
) -> tuple[ProblemSet, Path | None]:
    """The problem set ``name``: loaded from ``directory`` when saved there by the same generator
    version, else generated (and saved when ``directory`` is given). Returns ``(set, saved_dir)``."""
    if name == "maros":
        pset = load_maros_meszaros()
        if quick:  # the problems with at most 50 variables
            pset = ProblemSet(
                f"{pset.name}_quick",
                tuple(p for p in pset.problems if p.problem.n <= 50),
                pset.description,
                pset.generator,
                pset.seed,
            )
        return pset, None
    if name not in BUILDERS:
        raise InputError(f"unknown problem set {name!r}; expected one of {['maros', *BUILDERS]}")
    stem = f"{name}_quick" if quick else name
    target = Path(directory) / stem if directory is not None else None
    if target is not None and not regenerate and (target / "manifest.json").is_file():
        manifest = json.loads((target / "manifest.json").read_text())
        if manifest.get("generator", "").endswith(f"v{GENERATOR_VERSION}") and manifest.get("seed") == SEED:
            return load_problem_set(target), target
    pset = BUILDERS[name](quick=quick)
    if quick:
        pset = ProblemSet(stem, pset.problems, pset.description, pset.generator, pset.seed)
    if target is not None:
        save_problem_set(pset, target)
    return pset, target
