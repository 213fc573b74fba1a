"""Control-loop timing: estimator, MPC, allocation per step; QP-MPC vs ipopt NMPC vs one-shot qpsolvers.

Run from the repository root: ``python benchmarks/control_loop.py [--quick]``. Writes
``benchmarks/results/control_loop.{md,json}``. Figure-eight 20 deg / 4 s, exact sensors.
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


def main(quick: bool = False) -> None:
    robot = HydraulicShoulder()
    traj = FigureEightTrajectory(math.radians(20), 4.0)
    dur = 1.0 if quick else 3.0
    rows = {}
    for N in (10, 20, 40):
        res = ClosedLoopSimulation(robot, traj, TrackingMPC(robot, horizon=N)).run(dur)
        rows[f"qp osqp N={N}"] = {"estimator": stats(res.estimator_time), "mpc": stats(res.mpc_time),
                                  "allocation": stats(res.allocation_time), "step": stats(res.step_time),
                                  "rms_error_deg": res.summary()["rms_error_deg"], "components": res.components}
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
    res = ClosedLoopSimulation(robot, traj, NonlinearMPC(robot, horizon=20)).run(min(dur, 1.0))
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
    qp20 = rows["qp osqp N=20"]["mpc"]["median_ms"]
    ratios = {
        "nmpc_ipopt / qp_mpc (median MPC time, N=20)": rows["nmpc ipopt N=20"]["mpc"]["median_ms"] / qp20,
        "qpsolvers one-shot / qp_mpc handle (median, N=20)": rows["qpsolvers.solve_qp osqp one-shot N=20"].get(
            "mpc", {}).get("median_ms", float("nan")) / qp20,
    }
    out = Path(__file__).resolve().parent / "results"
    out.mkdir(exist_ok=True)
    (out / "control_loop.json").write_text(json.dumps({"rows": rows, "ratios": ratios}, indent=2))
    lines = ["# Control loop timing", "", f"figure-eight 20 deg / 4 s, {dur:g} s closed loop, 2-core shared machine", "",
             "| case | MPC median / p99 / max [ms] | whole step median / p99 [ms] | RMS error [deg] |", "|---|---|---|---|"]
    for k, r in rows.items():
        m = r.get("mpc", {})
        s = r.get("step", {})
        lines.append(f"| {k} | {m.get('median_ms', float('nan')):.3f} / {m.get('p99_ms', float('nan')):.3f} / "
                     f"{m.get('max_ms', float('nan')):.3f} | {s.get('median_ms', float('nan')):.3f} / "
                     f"{s.get('p99_ms', float('nan')):.3f} | {r.get('rms_error_deg', float('nan')):.4f} |")
    lines += ["", "Ratios (same run):", ""] + [f"- {k}: {v:.1f}x" for k, v in ratios.items()]
    (out / "control_loop.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
