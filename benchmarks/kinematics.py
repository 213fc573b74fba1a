"""Kinematics benchmark: IK, closed-form FK and Jacobian per call and in batch (N = 100 000),
against ``scipy.optimize.least_squares`` solving the same lengths with the library's own
inverse kinematics as residual (what a user would write instead of the closed form).

Targets (issue 2): per-call closed-form FK >= 100x faster than least_squares; batch FK >= 1e6/s.
Usage: ``python benchmarks/kinematics.py [--quick]``; writes ``benchmarks/results/kinematics.md``.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import least_squares

from _common import best_of, header_lines, machine_info, per_call_times, us, write_results

from shoulder_opt import HydraulicShoulder
from shoulder_opt.kinematics import closed_form


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples (smoke run)")
    args = parser.parse_args(argv)
    n_call = 300 if args.quick else 3000
    n_batch = 10_000 if args.quick else 100_000
    robot = HydraulicShoulder()
    rng = np.random.default_rng(2026)
    lim = robot.geometry.workspace_limit
    A = rng.uniform(-lim, lim, (n_batch, 3))
    L = robot.inverse_kinematics(A)
    calls_a = [(a,) for a in A[:n_call]]
    calls_l = [(l,) for l in L[:n_call]]
    n_lsq = min(n_call, 500)

    def lsq(l):
        return least_squares(lambda a: robot.inverse_kinematics(a) - l, np.zeros(3), xtol=1e-12, ftol=1e-12, gtol=1e-12)

    compiled = robot.warm_up()
    compiled_kernels = closed_form.compiled_kernels

    def python_path(fn, calls):
        closed_form.compiled_kernels = lambda: None
        try:
            return per_call_times(fn, calls)
        finally:
            closed_form.compiled_kernels = compiled_kernels

    # warm-up
    for f, c in ((robot.inverse_kinematics, calls_a), (robot.forward_kinematics, calls_l), (robot.jacobian, calls_a)):
        per_call_times(f, c[:50])
    python_path(robot.forward_kinematics, calls_l[:50])
    t_ik = per_call_times(robot.inverse_kinematics, calls_a)
    t_j = per_call_times(robot.jacobian, calls_a)
    # FK (default path, pure Python) and the scipy peer in interleaved rounds (shared machine)
    rounds = 1 if args.quick else 3
    fk_r, fkpy_r, lsq_r = [], [], []
    for _ in range(rounds):
        fk_r.append(per_call_times(robot.forward_kinematics, calls_l))
        fkpy_r.append(python_path(robot.forward_kinematics, calls_l))
        lsq_r.append(per_call_times(lsq, calls_l[:n_lsq]))
    t_fk, t_fk_py, t_lsq = np.concatenate(fk_r), np.concatenate(fkpy_r), np.concatenate(lsq_r)
    per_round = [float(np.median(b) / np.median(a)) for a, b in zip(fk_r, lsq_r)]
    per_round_py = [float(np.median(b) / np.median(a)) for a, b in zip(fkpy_r, lsq_r)]
    err_fk = max(np.max(np.abs(robot.forward_kinematics(l).angles - a)) for l, a in zip(L[:n_lsq], A[:n_lsq]))
    err_lsq = max(np.max(np.abs(lsq(l).x - a)) for l, a in zip(L[:100], A[:100]))

    b_ik = best_of(lambda: robot.inverse_kinematics(A))
    b_fk = best_of(lambda: robot.forward_kinematics_batch(L))
    b_j = best_of(lambda: robot.jacobian(A))
    err_batch = float(np.max(np.abs(robot.forward_kinematics_batch(L).angles - A)))

    times = dict(ik=t_ik, fk=t_fk, fk_python=t_fk_py, jac=t_j, lsq=t_lsq)
    med = {k: float(np.median(v)) for k, v in times.items()}
    ratio, ratio_py = med["lsq"] / med["fk"], med["lsq"] / med["fk_python"]
    kind = "compiled (numba)" if compiled else "pure Python (numba not installed)"
    data = dict(
        info=machine_info(),
        fk_default_path=kind,
        rounds=rounds,
        per_call_median_s=med,
        per_call_p90_s={k: float(np.percentile(v, 90)) for k, v in times.items()},
        fk_vs_least_squares_speedup=ratio,
        fk_vs_least_squares_speedup_per_round=per_round,
        fk_python_vs_least_squares_speedup=ratio_py,
        fk_python_vs_least_squares_speedup_per_round=per_round_py,
        batch_n=n_batch,
        batch_per_second=dict(ik=n_batch / b_ik, fk=n_batch / b_fk, jac=n_batch / b_j),
        max_angle_error_rad=dict(fk=float(err_fk), least_squares=float(err_lsq), fk_batch=err_batch),
    )
    lines = header_lines("Kinematics benchmark", data["info"]) + [
        f"Closed-form FK default path here: {kind}. FK and the scipy peer: {rounds} interleaved rounds, medians of all calls.",
        "",
        "| per call (median over %d poses) | time | p90 |" % n_call,
        "|---|---|---|",
        f"| inverse kinematics | {us(med['ik'])} | {us(data['per_call_p90_s']['ik'])} |",
        f"| closed-form forward kinematics | {us(med['fk'])} | {us(data['per_call_p90_s']['fk'])} |",
        f"| closed-form forward kinematics, pure Python | {us(med['fk_python'])} | {us(data['per_call_p90_s']['fk_python'])} |",
        f"| Jacobian | {us(med['jac'])} | {us(data['per_call_p90_s']['jac'])} |",
        f"| scipy least_squares FK (peer, {n_lsq} poses) | {us(med['lsq'])} | {us(data['per_call_p90_s']['lsq'])} |",
        "",
        f"**Closed-form FK is {ratio:.0f}x faster per call than scipy least_squares** ({min(per_round):.0f}-{max(per_round):.0f}x "
        f"over the rounds; target >= 100x); pure Python {ratio_py:.0f}x ({min(per_round_py):.0f}-{max(per_round_py):.0f}x). "
        f"Max angle error {err_fk:.1e} rad (closed form) vs {err_lsq:.1e} rad (least_squares, tol 1e-12).",
        "",
        f"| batch, N = {n_batch} | per second |",
        "|---|---|",
        f"| inverse kinematics | {n_batch / b_ik:,.0f} |",
        f"| closed-form forward kinematics | {n_batch / b_fk:,.0f} |",
        f"| Jacobian | {n_batch / b_j:,.0f} |",
        "",
        f"Batch FK target >= 1,000,000 per second; max angle error {err_batch:.1e} rad.",
    ]
    md, _ = write_results("kinematics_quick" if args.quick else "kinematics", lines, data)
    print("\n".join(lines[len(header_lines("", data["info"])):]))
    print(f"\nwrote {md}")
    return data


if __name__ == "__main__":
    main()
