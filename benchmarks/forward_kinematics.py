"""Benchmark: closed form vs least-squares FK vs estimator update vs scipy least_squares.

Per-call time and accuracy at noise levels 0, 1e-5, 1e-4, 1e-3 m on random workspace poses,
all measured in the same run (the machine is shared: compare ratios). Writes
benchmarks/results/forward_kinematics.md and .json.

    python benchmarks/forward_kinematics.py [--poses 300] [--batch 100000]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from shoulder_opt.errors import KinematicsError  # noqa: E402
from shoulder_opt.estimation import OrientationEstimator  # noqa: E402
from shoulder_opt.kinematics.robot import HydraulicShoulder  # noqa: E402


def timed(fn, items):
    out = []
    t0 = time.perf_counter()
    for x in items:
        out.append(fn(x))
    return (time.perf_counter() - t0) / len(items), out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=300)
    ap.add_argument("--batch", type=int, default=100_000)
    ap.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "forward_kinematics"))
    args = ap.parse_args()
    robot = HydraulicShoulder()
    rng = np.random.default_rng(0)
    lim = robot.geometry.workspace_limit
    A = rng.uniform(-lim, lim, (args.poses, 3))
    L0 = robot.inverse_kinematics(A)
    # a smooth trajectory for the estimator (1 kHz Lissajous, 20 deg)
    t = np.arange(args.poses * 4) / 1000.0
    At = np.deg2rad(20.0) * np.sin(2 * np.pi * np.array([0.5, 0.7, 0.9]) * t[:, None] + np.array([0.0, 1.0, 2.0]))
    Lt0 = robot.inverse_kinematics(At)
    rows = []
    for sigma in (0.0, 1e-5, 1e-4, 1e-3):
        L = L0 + sigma * rng.standard_normal(L0.shape)
        Ll = [tuple(x) for x in L.tolist()]

        def cf(l):
            try:
                return robot.forward_kinematics(l, tol=1.0).angles
            except KinematicsError:
                return np.full(3, np.nan)

        t_cf, a_cf = timed(cf, Ll)
        t_lsq, r_lsq = timed(lambda l: robot.forward_kinematics_lsq(l), Ll)
        a_lsq = np.array([r.angles for r in r_lsq])

        def sp(l, x0):
            return least_squares(lambda x: robot.inverse_kinematics(x) - l, x0).x

        x0s = [r.angles if False else (c if np.all(np.isfinite(c)) else np.zeros(3)) for r, c in zip(r_lsq, a_cf)]
        t0 = time.perf_counter()
        a_sp = np.array([sp(np.array(l), x0) for l, x0 in zip(Ll, x0s)])
        t_sp = (time.perf_counter() - t0) / len(Ll)
        a_cf = np.array(a_cf)
        ok = np.all(np.isfinite(a_cf), axis=1)
        Lt = Lt0 + sigma * rng.standard_normal(Lt0.shape)
        est = OrientationEstimator(robot, sigma=max(sigma, 1e-6))
        Ltl = [tuple(x) for x in Lt.tolist()]
        t_up, est_out = timed(est.update, Ltl)
        a_up = np.array([e.angles for e in est_out])
        Lb = robot.inverse_kinematics(rng.uniform(-lim, lim, (args.batch, 3)))
        Lb += sigma * rng.standard_normal(Lb.shape)
        t0 = time.perf_counter()
        robot.forward_kinematics_lsq(Lb)
        t_b = time.perf_counter() - t0
        row = {
            "sigma_m": sigma,
            "closed_form_us": t_cf * 1e6,
            "lsq_us": t_lsq * 1e6,
            "update_us": t_up * 1e6,
            "scipy_us": t_sp * 1e6,
            "scipy_over_lsq": t_sp / t_lsq,
            "batch_samples_per_s": args.batch / t_b,
            "closed_form_mean_err_rad": float(np.abs(a_cf[ok] - A[ok]).mean()),
            "closed_form_failures": int((~ok).sum()),
            "lsq_mean_err_rad": float(np.abs(a_lsq - A).mean()),
            "scipy_mean_err_rad": float(np.abs(a_sp - A).mean()),
            "lsq_vs_scipy_max_rad": float(np.abs(a_lsq - a_sp).max()),
            "update_mean_err_rad": float(np.abs(a_up - At).mean()),
            "update_faults_flagged": int(sum(e.fault_detected for e in est_out)),
        }
        rows.append(row)
        print(
            f"sigma={sigma:g} m: closed form {row['closed_form_us']:.1f} us, lsq {row['lsq_us']:.1f} us, update {row['update_us']:.1f} us, "
            f"scipy {row['scipy_us']:.0f} us (scipy/lsq = {row['scipy_over_lsq']:.1f}x), batch {row['batch_samples_per_s']:.0f} /s; "
            f"mean err cf {row['closed_form_mean_err_rad']:.2e} lsq {row['lsq_mean_err_rad']:.2e} scipy {row['scipy_mean_err_rad']:.2e} rad"
        )
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"poses": args.poses, "batch": args.batch, "rows": rows}, indent=2))
    lines = [
        "# Forward kinematics benchmark",
        "",
        f"{args.poses} random workspace poses per noise level (estimator: {len(Lt0)}-sample 1 kHz trajectory); batch of {args.batch}.",
        "Times per call on a shared 2-core machine: compare the ratios measured in the same run.",
        "scipy = `scipy.optimize.least_squares` on `robot.inverse_kinematics(x) - l` from the closed-form start.",
        "",
        "| sigma [m] | closed form [us] | lsq [us] | update [us] | scipy [us] | scipy / lsq | batch [samples/s] | err cf [rad] | err lsq [rad] | err scipy [rad] | max lsq-scipy [rad] | err update [rad] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['sigma_m']:g} | {r['closed_form_us']:.1f} | {r['lsq_us']:.1f} | {r['update_us']:.1f} | {r['scipy_us']:.0f} | {r['scipy_over_lsq']:.1f} | "
            f"{r['batch_samples_per_s']:.0f} | {r['closed_form_mean_err_rad']:.2e} | {r['lsq_mean_err_rad']:.2e} | {r['scipy_mean_err_rad']:.2e} | "
            f"{r['lsq_vs_scipy_max_rad']:.1e} | {r['update_mean_err_rad']:.2e} |"
        )
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
