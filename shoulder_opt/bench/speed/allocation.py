"""Force-allocation speed: the exact path per call and batched, the QP path per backend through
its persistent handle, and ``qpsolvers.solve_qp`` one-shot with the fastest installed solver, all
on the same poses and torques (objective ``min_norm`` with the default hydraulic bounds).

Targets (issue 5): exact path >= 5x faster per call than the qpsolvers call; batched >= 1e6/s.
Writes ``<out_dir>/allocation_speed.{md,json}`` (``allocation_speed_quick`` with ``quick``);
``allocation.md`` is the solver report of the allocation QP set.
"""

from __future__ import annotations

import time
import warnings
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import qpsolvers

from shoulder_opt.allocation import AllocationSpec, ForceAllocator
from shoulder_opt.bench.speed.timing import (
    SpeedReport,
    best_of,
    native_output_silenced,
    per_call_times,
    us,
    write_benchmark_report,
)
from shoulder_opt.errors import ShoulderOptError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.qp import available_solvers

NAME = "allocation_speed"
OBJECTIVES = ("min_norm", "preload", "max_margin", "min_max")


def run(out_dir: Path, quick: bool = False) -> SpeedReport:
    """Measure, write ``<out_dir>/allocation_speed[_quick].{md,json}`` and print the tables."""
    n_call = 300 if quick else 3000
    n_qp = 50 if quick else 300
    n_batch = 20_000 if quick else 200_000
    robot = HydraulicShoulder()
    rng = np.random.default_rng(2026)
    lim = robot.geometry.workspace_limit
    A = rng.uniform(-lim, lim, (n_batch, 3))
    T = rng.normal(0.0, 20.0, (n_batch, 3))
    J = robot.jacobian(A)
    alloc = ForceAllocator(robot)
    lo, hi = alloc.bounds.lower, alloc.bounds.upper
    P, q = np.eye(4), np.zeros(4)

    def one_shot(solver, Ji, ti):
        return qpsolvers.solve_qp(P, q, A=Ji.T, b=ti, lb=lo, ub=hi, solver=solver)

    calls_jac = [(j, t) for j, t in zip(J[:n_call], T[:n_call], strict=False)]
    calls_ang = [(a, t) for a, t in zip(A[:n_call], T[:n_call], strict=False)]
    trial: dict[str, float] = {}
    skipped: dict[str, str] = {}
    with warnings.catch_warnings(), native_output_silenced():
        warnings.simplefilter("ignore")
        for s in qpsolvers.available_solvers:
            try:
                trial[s] = float(np.median(per_call_times(lambda Ji, ti, s=s: one_shot(s, Ji, ti), calls_jac[:40])))
            except Exception as exc:  # noqa: BLE001 - a peer that cannot take the problem is skipped
                skipped[s] = type(exc).__name__
        # the peer is daqp when installed (the fastest in every full run so far): a peer picked by a
        # 40-call trial changes between runs on a shared machine and makes ratios incomparable
        fastest = "daqp" if "daqp" in trial else min(trial, key=lambda name: trial[name])
        err_qps = max(
            np.abs(one_shot(fastest, Ji, ti) - alloc.solve_jacobian(Ji, ti).forces).max() for Ji, ti in calls_jac[:200]
        )
    methods = {
        "qpsolvers": (lambda Ji, ti: one_shot(fastest, Ji, ti), calls_jac),
        "qpsolvers_with_jacobian": (lambda a, ti: one_shot(fastest, robot.jacobian(a), ti), calls_ang),
        "solve_jacobian": (alloc.solve_jacobian, calls_jac),
        "solve": (alloc.solve, calls_ang),
    }
    times: dict[str, list] = {k: [] for k in methods}
    rounds = 2 if quick else 5
    with warnings.catch_warnings(), native_output_silenced():
        warnings.simplefilter("ignore")
        for fn, calls in methods.values():
            per_call_times(fn, calls[:50])  # warm up
        for _ in range(rounds):
            for k, (fn, calls) in methods.items():
                times[k].append(per_call_times(fn, calls))
    med = {k: float(np.median(np.concatenate(v))) for k, v in times.items()}

    def ratio(peer, mine):
        per_round = [float(np.median(p) / np.median(m)) for p, m in zip(times[peer], times[mine], strict=False)]
        return {"pooled": med[peer] / med[mine], "round_min": min(per_round), "round_max": max(per_round)}

    ratios = {
        "solve_jacobian_vs_qpsolvers": ratio("qpsolvers", "solve_jacobian"),
        "solve_vs_qpsolvers_with_jacobian": ratio("qpsolvers_with_jacobian", "solve"),
    }
    by_objective = {}
    for obj in OBJECTIVES:
        al = ForceAllocator(robot, AllocationSpec(objective=obj))
        per_call_times(al.solve_jacobian, calls_jac[:50])
        by_objective[obj] = float(np.median(per_call_times(al.solve_jacobian, calls_jac)))

    # --- QP path per backend (persistent handle)
    qp_rows: dict[str, dict[str, Any]] = {}  # JSON record per backend
    for s in available_solvers():
        try:
            qa = ForceAllocator(robot, solver=s)
        except ShoulderOptError as exc:
            qp_rows[s] = {"error": f"{type(exc).__name__}: {exc}"}
            continue
        sub = calls_jac[: (n_qp // 10 if s == "proxqp" else n_qp)]
        per_call_times(qa.solve_jacobian, sub[:5])
        t0 = time.perf_counter()
        res = [qa.solve_jacobian(Ji, ti) for Ji, ti in sub]
        dt = (time.perf_counter() - t0) / len(sub)
        err = max(
            np.abs(r.forces - alloc.solve_jacobian(Ji, ti).forces).max() for r, (Ji, ti) in zip(res, sub, strict=False)
        )
        ok = sum(r.status == "optimal" for r in res)
        qp_rows[s] = {"per_call_s": dt, "max_force_diff_N": float(err), "optimal": int(ok), "samples": len(sub)}

    # --- batched exact path
    batch: dict[str, dict[str, float]] = {}
    for obj in OBJECTIVES:
        al = ForceAllocator(robot, AllocationSpec(objective=obj))
        al.solve_batch(A[:100], T[:100])
        batch[obj] = {
            "from_angles": n_batch / best_of(partial(al.solve_batch, A, T), 3),
            "precomputed_J": n_batch / best_of(partial(al.solve_batch_jacobian, J, T), 3),
        }
    Bt = alloc.solve_batch(A[:n_call], T[:n_call])
    err_batch = float(np.abs(Bt.forces - np.array([alloc.solve(a, t).forces for a, t in calls_ang])).max())

    data = {
        "rounds": rounds,
        "per_call_median_s": med,
        "ratios": ratios,
        "per_call_by_objective_s": by_objective,
        "qpsolvers_fastest": fastest,
        "qpsolvers_trial_median_s": trial,
        "qpsolvers_skipped": skipped,
        "qpsolvers_max_force_diff_N": float(err_qps),
        "qp_path": qp_rows,
        "batch_n": n_batch,
        "batch_per_second": batch,
        "batch_vs_per_call_max_diff_N": err_batch,
    }

    def rr(key):
        r = ratios[key]
        return f"**{r['pooled']:.1f}x** faster ({r['round_min']:.1f}-{r['round_max']:.1f}x over {rounds} rounds)"

    body = [
        f"Objective min_norm, default hydraulic bounds, {n_call} random poses in the workspace, torques N(0, 20 N m).",
        f"Per-call timings: {rounds} interleaved rounds over the same calls; medians of all calls, ratios of medians.",
        "",
        "| per call (median) | time | vs its qpsolvers peer |",
        "|---|---|---|",
        (
            "| `ForceAllocator.solve_jacobian` (J given, full AllocationResult) | "
            f"{us(med['solve_jacobian'])} | {rr('solve_jacobian_vs_qpsolvers')} |"
        ),
        f"| `qpsolvers.solve_qp(..., solver='{fastest}')` one-shot (J given, x only) | {us(med['qpsolvers'])} | 1 |",
        (
            f"| `ForceAllocator.solve` (angles: kinematics included) | {us(med['solve'])} | "
            f"{rr('solve_vs_qpsolvers_with_jacobian')} |"
        ),
        f"| `robot.jacobian` + qpsolvers '{fastest}' | {us(med['qpsolvers_with_jacobian'])} | 1 |",
        "",
        (
            "Target: exact path >= 5x faster per call than qpsolvers. qpsolvers vs exact: max force "
            f"difference {err_qps:.1e} N."
        ),
        "qpsolvers trial (40 calls each, median): "
        + ", ".join(f"{k} {us(v)}" for k, v in sorted(trial.items(), key=lambda kv: kv[1]))
        + ("; skipped: " + ", ".join(f"{k} ({v})" for k, v in skipped.items()) if skipped else ""),
        "",
        "| `solve_jacobian` per call by objective | time |",
        "|---|---|",
        *[f"| {obj} | {us(t)} |" for obj, t in by_objective.items()],
        "",
        "| QP path backend (persistent handle) | per call | vs exact solve_jacobian | max force diff [N] | optimal |",
        "|---|---|---|---|---|",
    ]
    for s, row in qp_rows.items():
        if "error" in row:
            body.append(f"| {s} | - | - | {row['error']} | - |")
        else:
            body.append(
                f"| {s} | {us(row['per_call_s'])} | {row['per_call_s'] / med['solve_jacobian']:.0f}x slower | "
                f"{row['max_force_diff_N']:.1e} | {row['optimal']}/{row['samples']} |"
            )
    body += ["", f"| batched exact path, N = {n_batch} [1/s] | from angles | J given |", "|---|---|---|"]
    body += [f"| {obj} | {row['from_angles']:,.0f} | {row['precomputed_J']:,.0f} |" for obj, row in batch.items()]
    body += [
        "",
        f"Target: >= 1,000,000 allocations per second batched. Batch vs per-call max difference {err_batch:.1e} N.",
        "",
        f"Regenerate: `shoulder-opt bench --set allocation-speed{' --quick' if quick else ''}`.",
    ]
    print("\n".join(body))
    headline = {
        "qpsolvers / solve_jacobian per call": ratios["solve_jacobian_vs_qpsolvers"]["pooled"],
        "(jacobian + qpsolvers) / solve per call": ratios["solve_vs_qpsolvers_with_jacobian"]["pooled"],
    }
    return write_benchmark_report(out_dir, NAME, quick, "Force-allocation benchmark", body, data, headline)
