"""Control-loop timing: estimator, MPC, allocation per step; QP-MPC vs ipopt NMPC vs one-shot qpsolvers.

Run from the repository root: ``python benchmarks/control_loop.py [--quick]``. Writes
``benchmarks/results/control_loop.{md,json}``. Figure-eight 20 deg / 4 s, exact sensors.
The headline pair (QP MPC vs ipopt NMPC at N = 20) is measured in interleaved rounds (the
machine is shared; each round gives a paired ratio), plus a per-phase breakdown of the QP step.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shoulder_opt.kinematics import HydraulicShoulder  # noqa: E402
from shoulder_opt.mpc import NonlinearMPC, TrackingMPC  # noqa: E402
from shoulder_opt.simulation import ClosedLoopSimulation  # noqa: E402
from shoulder_opt.trajectories import FigureEightTrajectory  # noqa: E402


def stats(x):
    x = np.asarray(x) * 1e3
    return {"median_ms": float(np.median(x)), "p99_ms": float(np.percentile(x, 99)), "max_ms": float(np.max(x))}


def breakdown(robot, traj, dur):
    """Median time per phase of ``TrackingMPC.step`` (N = 20, OSQP) on the closed loop, by timing
    wrappers around its internal phases (adds ~1 us per phase; a separate run from the timed ones)."""
    import shoulder_opt.mpc.qp_mpc as qm
    from shoulder_opt.qp.parametric import ParametricSolver

    T = {}
    saved = []

    def wrap(obj, name, label):
        f = getattr(obj, name)
        saved.append((obj, name, f))

        def g(*a, **k):
            t0 = time.perf_counter()
            r = f(*a, **k)
            T.setdefault(label, []).append(time.perf_counter() - t0)
            return r

        setattr(obj, name, g)

    wrap(qm.TrackingMPC, "step", "step")
    wrap(qm, "Linearisation", "linearise (nominal plan, kinematics, SO(3))")
    wrap(qm.TrackingMPC, "_fill", "fill (QP values into the CSC data)")
    wrap(ParametricSolver, "update", "handle.update (QP layer + OSQP update)")
    wrap(ParametricSolver, "warm_start", "handle.warm_start")
    wrap(ParametricSolver, "solve", "handle.solve (QP layer + OSQP solve)")
    try:
        res = ClosedLoopSimulation(robot, traj, TrackingMPC(robot, horizon=20)).run(dur)
    finally:
        for obj, name, f in reversed(saved):
            setattr(obj, name, f)
    out = {k: float(np.median(v) * 1e6) for k, v in T.items()}
    out["rest of step (input checks, rotations, nominal, result)"] = out["step"] - sum(
        v for k, v in out.items() if k != "step")
    it = res.iterations
    out["osqp iterations median / p99 / max"] = (float(np.median(it)), float(np.percentile(it, 99)), int(it.max()))
    return out


def main(quick: bool = False) -> None:
    robot = HydraulicShoulder()
    traj = FigureEightTrajectory(math.radians(20), 4.0)
    dur = 1.0 if quick else 3.0
    rounds = 1 if quick else 3
    rows = {}
    # headline pair, interleaved rounds (shared machine: each round is a paired measurement)
    paired = []
    for r in range(rounds):
        qp = ClosedLoopSimulation(robot, traj, TrackingMPC(robot, horizon=20)).run(dur)
        nl = ClosedLoopSimulation(robot, traj, NonlinearMPC(robot, horizon=20)).run(dur)  # same run, same error window
        paired.append({"qp_mpc_median_ms": float(np.median(qp.mpc_time) * 1e3),
                       "qp_step_median_ms": float(np.median(qp.step_time) * 1e3),
                       "qp_step_p99_ms": float(np.percentile(qp.step_time, 99) * 1e3),
                       "nmpc_median_ms": float(np.median(nl.mpc_time) * 1e3),
                       "ratio": float(np.median(nl.mpc_time) / np.median(qp.mpc_time)),
                       "qp_rms_error_deg": qp.summary()["rms_error_deg"],
                       "nmpc_rms_error_deg": nl.summary()["rms_error_deg"]})
    for N in (10, 20, 40):
        # the run with the median MPC median of `rounds` runs (a real run: coherent columns)
        runs = sorted((ClosedLoopSimulation(robot, traj, TrackingMPC(robot, horizon=N)).run(dur) for _ in range(rounds)),
                      key=lambda r: float(np.median(r.mpc_time)))
        res = runs[len(runs) // 2]
        rows[f"qp osqp N={N}"] = {"estimator": stats(res.estimator_time), "mpc": stats(res.mpc_time),
                                  "allocation": stats(res.allocation_time), "step": stats(res.step_time),
                                  "rms_error_deg": res.summary()["rms_error_deg"], "components": res.components,
                                  "iterations_median": float(np.median(res.iterations))}
    for solver in ("osqp", "proxqp", "proxqp_sparse", "piqp", "clarabel", "daqp", "quadprog", "casadi:qpoases"):
        for form in ("sparse", "condensed"):
            key = f"qp {solver} {form} N=20"
            try:
                mpc = TrackingMPC(robot, horizon=20, solver=solver, formulation=form)
            except Exception as exc:  # noqa: BLE001
                rows[key] = {"error": str(exc)[:80]}
                continue
            res = ClosedLoopSimulation(robot, traj, mpc, estimator="truth", allocator=None, dynamics=None).run(
                0.5 if quick else 1.0)
            rows[key] = {"mpc": stats(res.mpc_time), "rms_error_deg": res.summary(settle_time=0.2)["rms_error_deg"]}
    res = ClosedLoopSimulation(robot, traj, NonlinearMPC(robot, horizon=20)).run(dur)  # same window as the QP rows
    rows["nmpc ipopt N=20"] = {"mpc": stats(res.mpc_time), "step": stats(res.step_time),
                               "rms_error_deg": res.summary()["rms_error_deg"]}
    # the same QP one-shot through qpsolvers (rebuilt each call, no warm start)
    try:
        import qpsolvers
        import scipy.sparse as sp

        mpc = TrackingMPC(robot, horizon=20)
        prob = mpc.build_qp(traj.angles(0.5), traj.horizon(0.5, 0.01, 20))
        P, q, A, b, C, l, u = prob.P, prob.q, prob.A, prob.b, prob.C, prob.l, prob.u
        G = sp.vstack((C, -C), format="csc")
        h = np.concatenate((u, -l))
        ts = []
        for _ in range(50 if quick else 200):
            t0 = time.perf_counter()
            qpsolvers.solve_qp(P, q, G, h, A, b, solver="osqp", eps_abs=1e-6, eps_rel=1e-6)
            ts.append(time.perf_counter() - t0)
        rows["qpsolvers.solve_qp osqp one-shot N=20"] = {"mpc": stats(ts)}
    except Exception as exc:  # noqa: BLE001
        rows["qpsolvers.solve_qp osqp one-shot N=20"] = {"error": str(exc)}
    # least disturbed of a few runs (smallest step median)
    parts = min((breakdown(robot, traj, dur) for _ in range(rounds)), key=lambda b: b["step"])
    qp20 = rows["qp osqp N=20"]["mpc"]["median_ms"]
    med = lambda key: float(np.median([p[key] for p in paired]))  # noqa: E731
    ratios = {
        f"nmpc_ipopt / qp_mpc (median MPC time, N=20; median of {rounds} paired rounds)": med("ratio"),
        "nmpc_ipopt / qp_mpc (median MPC time, N=20; table rows below)": rows["nmpc ipopt N=20"]["mpc"]["median_ms"] / qp20,
        "qpsolvers one-shot / qp_mpc handle (median, N=20)": rows["qpsolvers.solve_qp osqp one-shot N=20"].get(
            "mpc", {}).get("median_ms", float("nan")) / qp20,
    }
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "control_loop.json").write_text(json.dumps({"rows": rows, "ratios": ratios, "paired_rounds": paired,
                                                      "breakdown_us": parts}, indent=2))
    lines = ["# Control loop timing", "", f"figure-eight 20 deg / 4 s, {dur:g} s closed loop, 2-core shared machine; "
             f"rows 'qp osqp N=..': the median of {rounds} runs", "",
             "| case | MPC median / p99 / max [ms] | whole step median / p99 [ms] | RMS error [deg] |", "|---|---|---|---|"]
    for k, r in rows.items():
        m = r.get("mpc", {})
        s = r.get("step", {})
        lines.append(f"| {k} | {m.get('median_ms', float('nan')):.3f} / {m.get('p99_ms', float('nan')):.3f} / "
                     f"{m.get('max_ms', float('nan')):.3f} | {s.get('median_ms', float('nan')):.3f} / "
                     f"{s.get('p99_ms', float('nan')):.3f} | {r.get('rms_error_deg', float('nan')):.4f} |")
    lines += ["", "Ratios (same run):", ""] + [f"- {k}: {v:.1f}x" for k, v in ratios.items()]
    lines += ["", "Paired rounds (QP MPC N=20 then NMPC N=20, full loop: estimator + MPC + allocation hook):", "",
              "| round | QP MPC median [ms] | QP whole step median / p99 [ms] | NMPC median [ms] | NMPC / QP | "
              "RMS error QP / NMPC [deg] |", "|---|---|---|---|---|---|"]
    for i, p in enumerate(paired):
        lines.append(f"| {i + 1} | {p['qp_mpc_median_ms']:.3f} | {p['qp_step_median_ms']:.3f} / {p['qp_step_p99_ms']:.3f} | "
                     f"{p['nmpc_median_ms']:.3f} | {p['ratio']:.1f}x | {p['qp_rms_error_deg']:.4f} / "
                     f"{p['nmpc_rms_error_deg']:.4f} |")
    lines += ["", f"Breakdown of one QP MPC step (N = 20, OSQP, medians over the closed loop; separate runs, the "
              f"least disturbed of {rounds}):", ""]
    for k, v in parts.items():
        lines.append(f"- {k}: " + (f"{v:.1f} us" if isinstance(v, float) else " / ".join(f"{x:g}" for x in v)))
    (out / "control_loop.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
