"""Kinematics speed: IK, closed-form FK and Jacobian per call and in batch, against
``scipy.optimize.least_squares`` solving the same lengths with the library's own inverse
kinematics as residual (what a user would write instead of the closed form).

Targets (issue 2): per-call closed-form FK >= 100x faster than least_squares; batch FK >= 1e6/s.
Writes ``<out_dir>/kinematics.{md,json}`` (``kinematics_quick`` with ``quick``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from shoulder_opt.bench.speed.timing import (
    SpeedReport,
    best_of,
    per_call_times,
    random_poses,
    us,
    write_benchmark_report,
)

NAME = "kinematics"


def run(out_dir: Path, quick: bool = False) -> SpeedReport:
    """Measure, write ``<out_dir>/kinematics[_quick].{md,json}`` and print the table."""
    n_call = 300 if quick else 3000
    n_batch = 10_000 if quick else 100_000
    robot, A, _ = random_poses(n_batch, 2026)
    L = robot.inverse_kinematics(A)
    calls_a = [(a,) for a in A[:n_call]]
    calls_l = [(l,) for l in L[:n_call]]
    n_lsq = min(n_call, 500)

    def lsq(l):
        return least_squares(lambda a: robot.inverse_kinematics(a) - l, np.zeros(3), xtol=1e-12, ftol=1e-12, gtol=1e-12)

    for f, c in ((robot.inverse_kinematics, calls_a), (robot.forward_kinematics, calls_l), (robot.jacobian, calls_a)):
        per_call_times(f, c[:50])  # warm-up
    t_ik = per_call_times(robot.inverse_kinematics, calls_a)
    t_j = per_call_times(robot.jacobian, calls_a)
    # FK and the scipy peer in interleaved rounds (shared machine)
    rounds = 1 if quick else 3
    fk_r, lsq_r = [], []
    for _ in range(rounds):
        fk_r.append(per_call_times(robot.forward_kinematics, calls_l))
        lsq_r.append(per_call_times(lsq, calls_l[:n_lsq]))
    t_fk, t_lsq = np.concatenate(fk_r), np.concatenate(lsq_r)
    per_round = [float(np.median(b) / np.median(a)) for a, b in zip(fk_r, lsq_r, strict=False)]
    err_fk = max(
        np.max(np.abs(robot.forward_kinematics(l).angles - a)) for l, a in zip(L[:n_lsq], A[:n_lsq], strict=False)
    )
    err_lsq = max(np.max(np.abs(lsq(l).x - a)) for l, a in zip(L[:100], A[:100], strict=False))

    b_ik = best_of(lambda: robot.inverse_kinematics(A))
    b_fk = best_of(lambda: robot.forward_kinematics_batch(L))
    b_j = best_of(lambda: robot.jacobian(A))
    err_batch = float(np.max(np.abs(robot.forward_kinematics_batch(L).angles - A)))

    times = {"ik": t_ik, "fk": t_fk, "jac": t_j, "lsq": t_lsq}
    med = {k: float(np.median(v)) for k, v in times.items()}
    p90 = {k: float(np.percentile(v, 90)) for k, v in times.items()}
    ratio = med["lsq"] / med["fk"]
    data = {
        "rounds": rounds,
        "per_call_median_s": med,
        "per_call_p90_s": p90,
        "fk_vs_least_squares_speedup": ratio,
        "fk_vs_least_squares_speedup_per_round": per_round,
        "batch_n": n_batch,
        "batch_per_second": {"ik": n_batch / b_ik, "fk": n_batch / b_fk, "jac": n_batch / b_j},
        "max_angle_error_rad": {"fk": float(err_fk), "least_squares": float(err_lsq), "fk_batch": err_batch},
    }
    body = [
        f"FK and the scipy peer: {rounds} interleaved rounds, medians of all calls.",
        "",
        f"| per call (median over {n_call} poses) | time | p90 |",
        "|---|---|---|",
        f"| inverse kinematics | {us(med['ik'])} | {us(p90['ik'])} |",
        f"| closed-form forward kinematics | {us(med['fk'])} | {us(p90['fk'])} |",
        f"| Jacobian | {us(med['jac'])} | {us(p90['jac'])} |",
        f"| scipy least_squares FK (peer, {n_lsq} poses) | {us(med['lsq'])} | {us(p90['lsq'])} |",
        "",
        (
            f"**Closed-form FK is {ratio:.0f}x faster per call than scipy least_squares** ({min(per_round):.0f}-"
            f"{max(per_round):.0f}x over the rounds; target >= 100x). Max angle error {err_fk:.1e} rad "
            "(closed form) vs "
            f"{err_lsq:.1e} rad (least_squares, tol 1e-12)."
        ),
        "",
        f"| batch, N = {n_batch} | per second |",
        "|---|---|",
        f"| inverse kinematics | {n_batch / b_ik:,.0f} |",
        f"| closed-form forward kinematics | {n_batch / b_fk:,.0f} |",
        f"| Jacobian | {n_batch / b_j:,.0f} |",
        "",
        f"Batch FK target >= 1,000,000 per second; max angle error {err_batch:.1e} rad.",
        "",
        f"Regenerate: `shoulder-opt bench --set kinematics{' --quick' if quick else ''}`.",
    ]
    print("\n".join(body))
    ratios = {"least_squares / fk per call": ratio}
    return write_benchmark_report(out_dir, NAME, quick, "Kinematics benchmark", body, data, ratios)
