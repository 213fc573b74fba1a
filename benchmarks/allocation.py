"""Force-allocation benchmark: exact null-space path per call and batched, the QP path per backend
through its persistent handle, and ``qpsolvers.solve_qp`` one-shot with the fastest installed solver,
all on the same poses and torques (objective ``min_norm`` with the default hydraulic bounds).

Targets (issue 5): exact path >= 5x faster per call than the qpsolvers call; batched >= 1e6/s.
Usage: ``python benchmarks/allocation.py [--quick]``; writes ``benchmarks/results/allocation_speed.md`` (``allocation.md`` is the solver report of the allocation QP set).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
import qpsolvers

from _common import best_of, header_lines, machine_info, per_call_times, us, write_results

from shoulder_opt import HydraulicShoulder
from shoulder_opt.allocation import ForceAllocator
from shoulder_opt.allocation.nullspace import solve_exact


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples (smoke run)")
    args = parser.parse_args(argv)
    n_call = 300 if args.quick else 3000
    n_qp = 50 if args.quick else 300
    n_batch = 20_000 if args.quick else 200_000
    robot = HydraulicShoulder()
    rng = np.random.default_rng(2026)
    lim = robot.geometry.workspace_limit
    A = rng.uniform(-lim, lim, (n_batch, 3))
    T = rng.normal(0.0, 20.0, (n_batch, 3))
    J = robot.jacobian(A)
    nv = robot.null_vector(A)
    alloc = ForceAllocator()
    lo, hi = alloc.bounds.lower, alloc.bounds.upper
    spec = alloc.spec
    Jl = [j.tolist() for j in J[:n_call]]
    Tl = [t.tolist() for t in T[:n_call]]

    # --- exact path per call
    calls_core = [(spec, j, t, None) for j, t in zip(Jl, Tl)]
    calls_jac = [(j, t) for j, t in zip(J[:n_call], T[:n_call])]
    calls_ang = [(a, t) for a, t in zip(A[:n_call], T[:n_call])]
    per_call_times(solve_exact, calls_core[:100])
    t_core = per_call_times(solve_exact, calls_core)
    t_jac = per_call_times(alloc.solve_jacobian, calls_jac)
    t_ang = per_call_times(alloc.solve, calls_ang)

    # --- qpsolvers one-shot (same problem: min 1/2 f'f s.t. J^T f = tau, lo <= f <= hi)
    P, q = np.eye(4), np.zeros(4)

    def one_shot(solver, Ji, ti):
        return qpsolvers.solve_qp(P, q, A=Ji.T, b=ti, lb=lo, ub=hi, solver=solver)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trial = {}
        for s in qpsolvers.available_solvers:
            try:
                trial[s] = float(np.median(per_call_times(lambda Ji, ti: one_shot(s, Ji, ti), calls_jac[:40])))
            except Exception as exc:  # noqa: BLE001 - a backend that cannot take the problem is skipped
                print(f"qpsolvers {s}: skipped ({type(exc).__name__})")
        fastest = min(trial, key=trial.get)
        t_qps = per_call_times(lambda Ji, ti: one_shot(fastest, Ji, ti), calls_jac)
        t_qps_kin = per_call_times(lambda a, ti: one_shot(fastest, robot.jacobian(a), ti), calls_ang)
        err_qps = max(np.abs(one_shot(fastest, Ji, ti) - alloc.solve_jacobian(Ji, ti).forces).max() for Ji, ti in calls_jac[:200])

    # --- QP path per backend (persistent handle)
    qp_rows = {}
    try:
        from shoulder_opt.qp import available_solvers

        backends = available_solvers()
    except ImportError:
        backends = []
    for s in backends:
        try:
            qa = ForceAllocator(solver=s)
        except Exception as exc:  # noqa: BLE001
            qp_rows[s] = dict(error=f"{type(exc).__name__}: {exc}")
            continue
        sub = calls_jac[: (n_qp // 10 if s == "proxqp" else n_qp)]
        per_call_times(qa.solve_jacobian, sub[:5])
        t0 = time.perf_counter()
        res = [qa.solve_jacobian(Ji, ti) for Ji, ti in sub]
        dt = (time.perf_counter() - t0) / len(sub)
        err = max(np.abs(r.forces - alloc.solve_jacobian(Ji, ti).forces).max() for r, (Ji, ti) in zip(res, sub))
        ok = sum(r.status.value == "optimal" for r in res)
        qp_rows[s] = dict(per_call_s=dt, max_force_diff_N=float(err), optimal=ok, samples=len(sub))

    # --- batched exact path
    batch = {}
    for obj in ("min_norm", "preload", "max_margin", "min_max"):
        al = ForceAllocator(objective=obj)
        b_pre = best_of(lambda: al.solve_batch_jacobian(J, T, nv), 3)
        b_jac = best_of(lambda: al.solve_batch_jacobian(J, T), 3)
        b_ang = best_of(lambda: al.solve_batch(A, T), 3)
        batch[obj] = dict(precomputed_J_n=n_batch / b_pre, precomputed_J=n_batch / b_jac, from_angles=n_batch / b_ang)
    Bt = alloc.solve_batch(A[:n_call], T[:n_call])
    err_batch = float(np.abs(Bt.forces - np.array([alloc.solve(a, t).forces for a, t in calls_ang])).max())

    med = dict(core=float(np.median(t_core)), solve_jacobian=float(np.median(t_jac)), solve=float(np.median(t_ang)),
               qpsolvers=float(np.median(t_qps)), qpsolvers_with_jacobian=float(np.median(t_qps_kin)))
    ratios = dict(core_vs_qpsolvers=med["qpsolvers"] / med["core"],
                  solve_jacobian_vs_qpsolvers=med["qpsolvers"] / med["solve_jacobian"],
                  solve_vs_qpsolvers_with_jacobian=med["qpsolvers_with_jacobian"] / med["solve"])
    data = dict(info=machine_info(), per_call_median_s=med, ratios=ratios, qpsolvers_fastest=fastest,
                qpsolvers_trial_median_s=trial, qpsolvers_max_force_diff_N=float(err_qps), qp_path=qp_rows,
                batch_n=n_batch, batch_per_second=batch, batch_vs_per_call_max_diff_N=err_batch)
    lines = header_lines("Force-allocation benchmark", data["info"]) + [
        f"Objective min_norm, default hydraulic bounds, {n_call} random poses in the workspace, torques N(0, 20 N m).",
        "",
        "| per call (median) | time | vs qpsolvers |",
        "|---|---|---|",
        f"| exact core `nullspace.solve_exact` (J given, forces + status) | {us(med['core'])} | {ratios['core_vs_qpsolvers']:.1f}x faster |",
        f"| `ForceAllocator.solve_jacobian` (J given, full AllocationResult) | {us(med['solve_jacobian'])} | {ratios['solve_jacobian_vs_qpsolvers']:.1f}x faster |",
        f"| `qpsolvers.solve_qp(..., solver='{fastest}')` one-shot (J given, x only) | {us(med['qpsolvers'])} | 1 |",
        f"| `ForceAllocator.solve` (angles: kinematics included) | {us(med['solve'])} | {ratios['solve_vs_qpsolvers_with_jacobian']:.1f}x faster |",
        f"| `robot.jacobian` + qpsolvers '{fastest}' | {us(med['qpsolvers_with_jacobian'])} | 1 |",
        "",
        f"Target: exact path >= 5x faster per call than qpsolvers. qpsolvers vs exact: max force difference {err_qps:.1e} N.",
        "qpsolvers trial (40 calls each, median): " + ", ".join(f"{k} {us(v)}" for k, v in sorted(trial.items(), key=lambda kv: kv[1])),
        "",
        "| QP path backend (persistent handle) | per call | vs exact solve_jacobian | max force diff [N] | optimal |",
        "|---|---|---|---|---|",
    ]
    for s, row in qp_rows.items():
        if "error" in row:
            lines.append(f"| {s} | - | - | {row['error']} | - |")
        else:
            lines.append(f"| {s} | {us(row['per_call_s'])} | {row['per_call_s'] / med['solve_jacobian']:.0f}x slower | "
                         f"{row['max_force_diff_N']:.1e} | {row['optimal']}/{row['samples']} |")
    lines += ["", f"| batched exact path, N = {n_batch} | J and n precomputed | J precomputed | from angles |", "|---|---|---|---|"]
    for obj, row in batch.items():
        lines.append(f"| {obj} | {row['precomputed_J_n']:,.0f}/s | {row['precomputed_J']:,.0f}/s | {row['from_angles']:,.0f}/s |")
    lines += ["", f"Target: >= 1,000,000 allocations per second batched. Batch vs per-call max difference {err_batch:.1e} N."]
    md, _ = write_results("allocation_speed_quick" if args.quick else "allocation_speed", lines, data)
    print("\n".join(lines[len(header_lines("", data["info"])):]))
    print(f"\nwrote {md}")
    return data


if __name__ == "__main__":
    main()
