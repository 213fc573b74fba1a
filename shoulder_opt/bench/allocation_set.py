"""The ``allocation`` benchmark set: force-allocation QPs of :func:`~shoulder_opt.allocation.build_allocation_qp`.

Sequences (each in solve order, one sparsity pattern per sequence):

- ``sweep_<objective>``: the book trajectory of NOTES.md at 50 Hz, torques from
  :class:`~shoulder_opt.dynamics.PlatformDynamics` (gravity along -z of the base), with a
  continuity term against the previous sample's forces: what a controller solves every sample;
- ``scatter_<objective>``: random poses across the workspace (a third of them on the faces
  ``theta_z = +-30 deg``, where one three-leg minor vanishes and a preload can become
  impossible) x random torques. Where the required preload is impossible, the QP asks for the
  largest achievable minimum force (what the exact allocator reports), so every QP is feasible.

Objectives: ``min_norm``, ``preload`` (200 N), ``max_margin`` and ``min_max``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from shoulder_opt.allocation import AllocationSpec, ForceAllocator, build_allocation_qp
from shoulder_opt.bench.problemset import BenchProblem, ProblemSet
from shoulder_opt.dynamics import PlatformDynamics
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.qp import QuadraticProgram
from shoulder_opt.trajectories import book_trajectory

OBJECTIVES = ("min_norm", "preload", "max_margin", "min_max")
PRELOAD = 200.0  # [N]
TORQUE_SCALE = 30.0  # [N m], std of the random torques
CONTINUITY = 1e-3  # weight of 1/2 |f - previous|^2 in the sweeps


def _preload_for(allocator, angles, torque) -> float:
    """The preload the QP can ask for: the required one, or the largest achievable minimum force
    (negative where the torque needs a leg to pull)."""
    res = allocator.solve(angles, torque)
    status = str(getattr(res.status, "value", res.status))
    if status == "preload_infeasible":
        return float(res.min_force) - 1e-6 * max(1.0, abs(float(res.min_force)))
    return PRELOAD


def _allocation_qp(J, tau, objective, preload, previous=None, continuity=0.0) -> QuadraticProgram:
    """``build_allocation_qp`` with ``preload`` as the legs' lower force bound [N], also where it is
    negative (a torque that needs a pull: AllocationSpec refuses a negative preload, so the QP is
    built at 0 and its bound moved)."""
    spec = AllocationSpec(
        objective=objective, preload=None if preload is None else max(preload, 0.0), continuity=continuity
    )
    qp = build_allocation_qp(J, tau, spec, previous=previous)
    if preload is not None and preload < 0.0:
        qp = dataclasses.replace(qp, lb=np.full(np.shape(J)[0], preload))
    return qp


def build_allocation_set(quick: bool = False, seed: int = 2026, generator: str = "") -> ProblemSet:
    robot = HydraulicShoulder()
    rng = np.random.default_rng([seed, 5])
    lim = robot.geometry.workspace_limit
    n_scatter = 12 if quick else 60
    angles = rng.uniform(-lim, lim, (n_scatter, 3))
    angles[: n_scatter // 3, 2] = rng.choice([-lim, lim], n_scatter // 3)  # DM_i = 0 faces
    torques = rng.normal(scale=TORQUE_SCALE, size=(n_scatter, 3))
    traj = book_trajectory()
    times = np.arange(0.0, 2.0, 0.02)[: 12 if quick else None]  # 50 Hz over the whole trajectory
    sample = traj.evaluate(times)
    dyn = PlatformDynamics()
    sweep_tau = np.array(
        [dyn.torque(a, w, al) for a, w, al in zip(sample.angles, sample.omega, sample.omega_dot, strict=False)]
    )
    exact_preload = ForceAllocator(robot, AllocationSpec(objective="preload", preload=PRELOAD))
    problems = []
    for objective in OBJECTIVES:
        needs_preload = objective == "preload"
        # scatter: independent poses and torques
        for k, (a, tau) in enumerate(zip(angles, torques, strict=False)):
            pre = _preload_for(exact_preload, a, tau) if needs_preload else None
            qp = _allocation_qp(robot.jacobian(a), tau, objective, pre)
            problems.append(
                BenchProblem(
                    f"scatter_{objective}_{k:04d}",
                    f"scatter_{objective}",
                    k,
                    qp,
                    {"angles": a.tolist(), "torque": tau.tolist(), "objective": objective, "preload": pre},
                )
            )
        # sweep: a trajectory with continuity against the previous forces
        allocator = ForceAllocator(
            robot,
            AllocationSpec(objective=objective, preload=PRELOAD if needs_preload else None, continuity=CONTINUITY),
        )
        previous = None
        for k, (a, tau) in enumerate(zip(sample.angles, sweep_tau, strict=False)):
            pre = _preload_for(exact_preload, a, tau) if needs_preload else None
            prev = previous if previous is not None else np.zeros(4)
            qp = _allocation_qp(robot.jacobian(a), tau, objective, pre, prev, CONTINUITY)
            problems.append(
                BenchProblem(
                    f"sweep_{objective}_{k:04d}",
                    f"sweep_{objective}",
                    k,
                    qp,
                    {
                        "angles": a.tolist(),
                        "torque": tau.tolist(),
                        "objective": objective,
                        "preload": pre,
                        "t": float(times[k]),
                    },
                )
            )
            previous = allocator.solve(a, tau, previous=previous).forces
    return ProblemSet(
        "allocation",
        tuple(problems),
        "Force-allocation QPs: book-trajectory sweeps with continuity (warm-start sequences) and random "
        "poses x torques including the theta_z = +-30 deg faces, for the objectives "
        f"{', '.join(OBJECTIVES)}.",
        generator,
        seed,
    )
