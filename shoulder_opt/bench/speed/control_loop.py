"""Control-loop timing: estimator, MPC and allocation per step; the QP MPC against the ipopt NMPC
and against the same QP solved one-shot by ``qpsolvers.solve_qp``.

Figure-eight 20 deg / 4 s, exact sensors. The headline pair (QP MPC vs ipopt NMPC at N = 20) is
measured in interleaved rounds (the machine is shared; each round gives a paired ratio).
Writes ``<out_dir>/control_loop.{md,json}`` (``control_loop_quick`` with ``quick``).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import qpsolvers
import scipy.sparse as sp

from shoulder_opt.bench.speed.timing import (
    SpeedReport,
    native_output_silenced,
    write_benchmark_report,
)
from shoulder_opt.errors import ShoulderOptError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc import NonlinearMPC, TrackingMPC, TrackingProblem
from shoulder_opt.simulation import ClosedLoopSimulation
from shoulder_opt.trajectories import FigureEightTrajectory

NAME = "control_loop"
SOLVERS = ("osqp", "proxqp", "proxqp_sparse", "piqp", "clarabel", "daqp", "quadprog", "casadi:qpoases")
ONE_SHOT = "qpsolvers.solve_qp osqp one-shot N=20"


def _stats(times: Sequence[float] | np.ndarray) -> dict[str, float]:
    """Median, p99 and max of ``times`` [s], in milliseconds."""
    x = np.asarray(times) * 1e3
    return {"median_ms": float(np.median(x)), "p99_ms": float(np.percentile(x, 99)), "max_ms": float(np.max(x))}


def run(out_dir: Path, quick: bool = False) -> SpeedReport:
    """Measure, write ``<out_dir>/control_loop[_quick].{md,json}`` and print the tables."""
    robot = HydraulicShoulder()
    traj = FigureEightTrajectory(math.radians(20), 4.0)
    dur = 1.0 if quick else 3.0
    rounds = 1 if quick else 3
    rows: dict[str, dict] = {}
    paired = []
    for _ in range(rounds):
        qp = ClosedLoopSimulation(robot, traj, TrackingMPC(robot, TrackingProblem(horizon=20))).run(dur)
        nl = ClosedLoopSimulation(robot, traj, NonlinearMPC(robot, TrackingProblem(horizon=20))).run(dur)  # same window
        paired.append(
            {
                "qp_mpc_median_ms": float(np.median(qp.mpc_time) * 1e3),
                "qp_step_median_ms": float(np.median(qp.step_time) * 1e3),
                "qp_step_p99_ms": float(np.percentile(qp.step_time, 99) * 1e3),
                "nmpc_median_ms": float(np.median(nl.mpc_time) * 1e3),
                "ratio": float(np.median(nl.mpc_time) / np.median(qp.mpc_time)),
                "qp_rms_error_deg": qp.summary()["rms_error_deg"],
                "nmpc_rms_error_deg": nl.summary()["rms_error_deg"],
            }
        )
    for N in (10, 20, 40):
        # the run with the median MPC median of `rounds` runs (a real run: coherent columns)
        runs = sorted(
            (
                ClosedLoopSimulation(robot, traj, TrackingMPC(robot, TrackingProblem(horizon=N))).run(dur)
                for _ in range(rounds)
            ),
            key=lambda r: float(np.median(r.mpc_time)),
        )
        res = runs[len(runs) // 2]
        it = res.iterations
        rows[f"qp osqp N={N}"] = {
            "estimator": _stats(res.estimator_time),
            "mpc": _stats(res.mpc_time),
            "allocation": _stats(res.allocation_time),
            "step": _stats(res.step_time),
            "rms_error_deg": res.summary()["rms_error_deg"],
            "components": res.components,
            "iterations_median": float(np.median(it)),
            "iterations_p99": float(np.percentile(it, 99)),
            "iterations_max": int(np.max(it)),
        }
    for solver in SOLVERS:
        for form in ("sparse", "condensed"):
            key = f"qp {solver} {form} N=20"
            try:
                mpc = TrackingMPC(robot, TrackingProblem(horizon=20), solver=solver, formulation=form)
            except ShoulderOptError as exc:
                rows[key] = {"error": str(exc)[:80]}
                continue
            res = ClosedLoopSimulation(robot, traj, mpc, estimator="truth", allocator=None, dynamics=None).run(
                0.5 if quick else 1.0
            )
            rows[key] = {"mpc": _stats(res.mpc_time), "rms_error_deg": res.summary(settle_time=0.2)["rms_error_deg"]}
    res = ClosedLoopSimulation(robot, traj, NonlinearMPC(robot, TrackingProblem(horizon=20))).run(
        dur
    )  # same window as the QP rows
    rows["nmpc ipopt N=20"] = {
        "mpc": _stats(res.mpc_time),
        "step": _stats(res.step_time),
        "rms_error_deg": res.summary()["rms_error_deg"],
    }
    # the same QP one-shot through qpsolvers (rebuilt each call, no warm start)
    prob = TrackingMPC(robot, TrackingProblem(horizon=20)).build_qp(traj.angles(0.5), traj.horizon(0.5, 0.01, 20))
    if prob.C is None or prob.l is None or prob.u is None:
        raise ShoulderOptError("TrackingMPC.build_qp returned a QP without its inequality rows C, l, u")
    G = sp.vstack((prob.C, -prob.C), format="csc")
    h: np.ndarray = np.concatenate((prob.u, -prob.l))
    ts = []
    with warnings.catch_warnings(), native_output_silenced():
        warnings.simplefilter("ignore")
        for _ in range(50 if quick else 200):
            t0 = time.perf_counter()
            qpsolvers.solve_qp(prob.P, prob.q, G, h, prob.A, prob.b, solver="osqp", eps_abs=1e-6, eps_rel=1e-6)
            ts.append(time.perf_counter() - t0)
    rows[ONE_SHOT] = {"mpc": _stats(ts)}
    qp20 = rows["qp osqp N=20"]["mpc"]["median_ms"]
    ratios = {
        f"nmpc_ipopt / qp_mpc (median MPC time, N=20; median of {rounds} paired rounds)": float(
            np.median([p["ratio"] for p in paired])
        ),
        "nmpc_ipopt / qp_mpc (median MPC time, N=20; table rows below)": rows["nmpc ipopt N=20"]["mpc"]["median_ms"]
        / qp20,
        "qpsolvers one-shot / qp_mpc handle (median, N=20)": rows[ONE_SHOT]["mpc"]["median_ms"] / qp20,
    }
    data = {"rows": rows, "ratios": ratios, "paired_rounds": paired}
    nan = float("nan")
    body = [
        (
            f"figure-eight 20 deg / 4 s, {dur:g} s closed loop, shared machine; rows 'qp osqp N=..': the median of "
            f"{rounds} runs"
        ),
        "",
        "| case | MPC median / p99 / max [ms] | whole step median / p99 [ms] | RMS error [deg] |",
        "|---|---|---|---|",
    ]
    for k, r in rows.items():
        m, s = r.get("mpc", {}), r.get("step", {})
        if "error" in r:
            body.append(f"| {k} | {r['error']} | - | - |")
            continue
        body.append(
            f"| {k} | {m['median_ms']:.3f} / {m['p99_ms']:.3f} / {m['max_ms']:.3f} | "
            f"{s.get('median_ms', nan):.3f} / {s.get('p99_ms', nan):.3f} | {r.get('rms_error_deg', nan):.4f} |"
        )
    body += ["", "Ratios (same run):", ""] + [f"- {k}: {v:.1f}x" for k, v in ratios.items()]
    body += [
        "",
        "Paired rounds (QP MPC N=20 then NMPC N=20, full loop: estimator + MPC + allocation hook):",
        "",
        (
            "| round | QP MPC median [ms] | QP whole step median / p99 [ms] | NMPC median [ms] | NMPC / QP | "
            "RMS error QP / NMPC [deg] |"
        ),
        "|---|---|---|---|---|---|",
    ]
    for i, p in enumerate(paired):
        body.append(
            f"| {i + 1} | {p['qp_mpc_median_ms']:.3f} | {p['qp_step_median_ms']:.3f} / {p['qp_step_p99_ms']:.3f} | "
            f"{p['nmpc_median_ms']:.3f} | {p['ratio']:.1f}x | {p['qp_rms_error_deg']:.4f} / "
            f"{p['nmpc_rms_error_deg']:.4f} |"
        )
    r20 = rows["qp osqp N=20"]
    body += [
        "",
        (
            f"OSQP iterations per step (N = 20): median {r20['iterations_median']:g}, p99 {r20['iterations_p99']:g}, "
            f"max {r20['iterations_max']}."
        ),
        "",
        f"Regenerate: `shoulder-opt bench --set loop{' --quick' if quick else ''}`.",
    ]
    print("\n".join(body))
    return write_benchmark_report(out_dir, NAME, quick, "Control loop timing", body, data, ratios)
