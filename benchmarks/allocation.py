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

    # --- exact path per call, interleaved with the qpsolvers peer in rounds (shared, noisy machine)
    P, q = np.eye(4), np.zeros(4)

    def one_shot(solver, Ji, ti):
        return qpsolvers.solve_qp(P, q, A=Ji.T, b=ti, lb=lo, ub=hi, solver=solver)

    calls_jac = [(j, t) for j, t in zip(J[:n_call], T[:n_call])]
    calls_ang = [(a, t) for a, t in zip(A[:n_call], T[:n_call])]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trial = {}
        for s in qpsolvers.available_solvers:
            try:
                trial[s] = float(np.median(per_call_times(lambda Ji, ti: one_shot(s, Ji, ti), calls_jac[:40])))
            except Exception as exc:  # noqa: BLE001 - a backend that cannot take the problem is skipped
                print(f"qpsolvers {s}: skipped ({type(exc).__name__})")
        fastest = min(trial, key=trial.get)
        err_qps = max(np.abs(one_shot(fastest, Ji, ti) - alloc.solve_jacobian(Ji, ti).forces).max() for Ji, ti in calls_jac[:200])
    py = ForceAllocator(compiled=False)
    compiled = alloc.compiled
    methods = {
        "qpsolvers": (lambda Ji, ti: one_shot(fastest, Ji, ti), calls_jac),
        "qpsolvers_with_jacobian": (lambda a, ti: one_shot(fastest, robot.jacobian(a), ti), calls_ang),
        "solve_jacobian": (alloc.solve_jacobian, calls_jac),
        "solve": (alloc.solve, calls_ang),
        "python_solve_jacobian": (py.solve_jacobian, calls_jac),
        "python_solve": (py.solve, calls_ang),
        "python_core": (solve_exact, [(spec, j, t, None) for j, t in zip(Jl, Tl)]),
    }
    times = {k: [] for k in methods}
    rounds = 2 if args.quick else 5
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for fn, calls in methods.values():
            per_call_times(fn, calls[:50])  # warm up
        for _ in range(rounds):
            for k, (fn, calls) in methods.items():
                times[k].append(per_call_times(fn, calls))
    med = {k: float(np.median(np.concatenate(v))) for k, v in times.items()}

    def ratio(peer, mine):
        per_round = [float(np.median(p) / np.median(m)) for p, m in zip(times[peer], times[mine])]
        return dict(pooled=med[peer] / med[mine], round_min=min(per_round), round_max=max(per_round))

    ratios = dict(solve_jacobian_vs_qpsolvers=ratio("qpsolvers", "solve_jacobian"),
                  solve_vs_qpsolvers_with_jacobian=ratio("qpsolvers_with_jacobian", "solve"),
                  python_solve_jacobian_vs_qpsolvers=ratio("qpsolvers", "python_solve_jacobian"),
                  python_core_vs_qpsolvers=ratio("qpsolvers", "python_core"),
                  compiled_vs_python_solve_jacobian=ratio("python_solve_jacobian", "solve_jacobian"))
    by_objective = {}
    for obj in ("min_norm", "preload", "max_margin", "min_max"):
        pair = (ForceAllocator(objective=obj), ForceAllocator(objective=obj, compiled=False))
        row = []
        for al in pair:
            per_call_times(al.solve_jacobian, calls_jac[:50])
            row.append(float(np.median(per_call_times(al.solve_jacobian, calls_jac))))
        by_objective[obj] = dict(compiled=row[0], python=row[1])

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

    # --- batched exact path: compiled kernels and the numpy path
    batch = {}
    for obj in ("min_norm", "preload", "max_margin", "min_max"):
        row = {}
        for label, al in (("compiled", ForceAllocator(objective=obj)), ("numpy", ForceAllocator(objective=obj, compiled=False))):
            if label == "compiled" and not al.compiled:
                continue
            al.solve_batch(A[:100], T[:100])
            row[f"{label}_from_angles"] = n_batch / best_of(lambda: al.solve_batch(A, T), 3)
            row[f"{label}_precomputed_J"] = n_batch / best_of(lambda: al.solve_batch_jacobian(J, T), 3)
        row["numpy_precomputed_J_n"] = n_batch / best_of(lambda: al.solve_batch_jacobian(J, T, nv), 3)
        batch[obj] = row
    Bt = alloc.solve_batch(A[:n_call], T[:n_call])
    err_batch = float(np.abs(Bt.forces - np.array([alloc.solve(a, t).forces for a, t in calls_ang])).max())

    data = dict(info=machine_info(), compiled=compiled, rounds=rounds, per_call_median_s=med, ratios=ratios,
                per_call_by_objective_s=by_objective, qpsolvers_fastest=fastest, qpsolvers_trial_median_s=trial,
                qpsolvers_max_force_diff_N=float(err_qps), qp_path=qp_rows, batch_n=n_batch, batch_per_second=batch,
                batch_vs_per_call_max_diff_N=err_batch)

    def rr(key):
        r = ratios[key]
        return f"**{r['pooled']:.1f}x** faster ({r['round_min']:.1f}-{r['round_max']:.1f}x over {rounds} rounds)"

    kind = "compiled (numba)" if compiled else "pure Python (numba not installed)"
    lines = header_lines("Force-allocation benchmark", data["info"]) + [
        f"Objective min_norm, default hydraulic bounds, {n_call} random poses in the workspace, torques N(0, 20 N m).",
        f"Per-call timings: {rounds} interleaved rounds over the same calls; medians of all calls, ratios of medians.",
        f"Default exact path here: {kind}.",
        "",
        "| per call (median) | time | vs its qpsolvers peer |",
        "|---|---|---|",
        f"| `ForceAllocator.solve_jacobian` (J given, full AllocationResult) | {us(med['solve_jacobian'])} | {rr('solve_jacobian_vs_qpsolvers')} |",
        f"| `qpsolvers.solve_qp(..., solver='{fastest}')` one-shot (J given, x only) | {us(med['qpsolvers'])} | 1 |",
        f"| `ForceAllocator.solve` (angles: kinematics included) | {us(med['solve'])} | {rr('solve_vs_qpsolvers_with_jacobian')} |",
        f"| `robot.jacobian` + qpsolvers '{fastest}' | {us(med['qpsolvers_with_jacobian'])} | 1 |",
        f"| pure Python `solve_jacobian` (`compiled=False`) | {us(med['python_solve_jacobian'])} | {rr('python_solve_jacobian_vs_qpsolvers')} |",
        f"| pure Python `solve` (`compiled=False`) | {us(med['python_solve'])} | - |",
        f"| pure Python core `nullspace.solve_exact` (forces + status only) | {us(med['python_core'])} | {rr('python_core_vs_qpsolvers')} |",
        "",
        f"Target: exact path >= 5x faster per call than qpsolvers. qpsolvers vs exact: max force difference {err_qps:.1e} N.",
        "qpsolvers trial (40 calls each, median): " + ", ".join(f"{k} {us(v)}" for k, v in sorted(trial.items(), key=lambda kv: kv[1])),
        "",
        "| `solve_jacobian` per call by objective | compiled | pure Python |",
        "|---|---|---|",
    ]
    for obj, row in by_objective.items():
        lines.append(f"| {obj} | {us(row['compiled'])} | {us(row['python'])} |")
    lines += [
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
    lines += ["", f"| batched exact path, N = {n_batch} [1/s] | compiled, from angles | compiled, J given | numpy, from angles | numpy, J given | numpy, J and n given |",
              "|---|---|---|---|---|---|"]
    for obj, row in batch.items():
        cells = [row.get(k) for k in ("compiled_from_angles", "compiled_precomputed_J", "numpy_from_angles", "numpy_precomputed_J", "numpy_precomputed_J_n")]
        lines.append(f"| {obj} | " + " | ".join("-" if c is None else f"{c:,.0f}" for c in cells) + " |")
    lines += ["", f"Target: >= 1,000,000 allocations per second batched. Batch vs per-call max difference {err_batch:.1e} N."]
    md, _ = write_results("allocation_speed_quick" if args.quick else "allocation_speed", lines, data)
    print("\n".join(lines[len(header_lines("", data["info"])):]))
    print(f"\nwrote {md}")
    return data


if __name__ == "__main__":
    main()
