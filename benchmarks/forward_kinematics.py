"""Benchmark: closed form vs least-squares FK vs estimator update vs scipy least_squares.

Per-call time and accuracy at noise levels 0, 1e-5, 1e-4, 1e-3 m on random workspace poses,
all measured in the same run (the machine is shared: compare ratios). Writes
benchmarks/results/forward_kinematics.md and .json.

The scipy peer is ``scipy.optimize.least_squares`` on ``robot.inverse_kinematics(x) - l``
(default method "trf", 2-point finite-difference Jacobian), started from the closed-form
branch computed outside the timed region. Two stopping accuracies, each paired with the
library at the same one:

* tight: ``forward_kinematics_lsq(l)`` (step tolerance 1e-12 rad) vs scipy with
  ``ftol = xtol = gtol = 1e-12``; tighter scipy tolerances only add evaluations (its
  finite-difference Jacobian limits it to ~1e-9 - 1e-8 rad from the minimiser);
* loose: ``forward_kinematics_lsq(l, xtol=1e-8)`` vs scipy's defaults (all 1e-8).

Accuracy is measured against an independent reference minimiser (40 Gauss-Newton steps in ZYX
angles with the library's inverse kinematics, velocity Jacobian and Euler-rate matrix, numpy
least squares per step), not against the noise-free pose. Timings per call: median over the
poses of the per-call time, and the ratio is the median of the per-pose ratios scipy / lsq, timed in blocks (each method over
all poses in turn) and interleaved (adjacent on each pose). The batch and the estimator rows
are reported alongside (the estimator target is < 50 us per update).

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
from shoulder_opt import so3


def timed(fn, items):
    """Mean time per call over the loop [s] and the outputs."""
    out = []
    t0 = time.perf_counter()
    for x in items:
        out.append(fn(x))
    return (time.perf_counter() - t0) / len(items), out


def per_call(fn, items):
    """Per-call times [s] (robust medians on a shared machine) and the outputs."""
    pc = time.perf_counter
    out, ts = [], np.empty(len(items))
    for k, x in enumerate(items):
        t0 = pc()
        out.append(fn(x))
        ts[k] = pc() - t0
    return ts, out


def reference_minimiser(robot, L, A0, steps: int = 40):
    """Independent least-squares reference: Gauss-Newton in ZYX angles, (N, 3) [rad]."""
    A = A0.copy()
    for _ in range(steps):
        r = robot.inverse_kinematics(A) - L
        Jx = robot.jacobian(A) @ so3.euler_rate_matrix(A)  # dl/dangles
        A -= np.array([np.linalg.lstsq(j, ri, rcond=None)[0] for j, ri in zip(Jx, r)])
    return A


def paired(robot, Ll, x0s, lsq_kw, sp_kw):
    """Per-pose times [s] of lsq and scipy and their angles, measured two ways: in blocks
    (all poses with lsq, then all with scipy: each runs with its own data in cache, as in a
    loop that only estimates) and interleaved (lsq and scipy adjacent on each pose, order
    alternating: each finds the cache holding the other's data)."""
    pc = time.perf_counter
    las = [np.array(l) for l in Ll]

    def run_lsq(k):
        return robot.forward_kinematics_lsq(Ll[k], **lsq_kw).angles

    def run_sp(k):
        la = las[k]
        return least_squares(lambda x: robot.inverse_kinematics(x) - la, x0s[k], **sp_kw).x

    n = len(Ll)
    blk = {run_lsq: np.empty(n), run_sp: np.empty(n)}
    out = {run_lsq: [None] * n, run_sp: [None] * n}
    for fn in (run_lsq, run_sp):
        for k in range(n):
            t0 = pc()
            out[fn][k] = fn(k)
            blk[fn][k] = pc() - t0
    itl = {run_lsq: np.empty(n), run_sp: np.empty(n)}
    for k in range(n):
        for fn in ((run_lsq, run_sp) if k % 2 == 0 else (run_sp, run_lsq)):
            t0 = pc()
            fn(k)
            itl[fn][k] = pc() - t0
    return blk[run_lsq], blk[run_sp], itl[run_lsq], itl[run_sp], np.array(out[run_lsq]), np.array(out[run_sp])


PAIRINGS = {
    "tight": (dict(), dict(ftol=1e-12, xtol=1e-12, gtol=1e-12)),
    "loose": (dict(xtol=1e-8), dict()),
    # what a user writes instead: scipy from the home pose (no closed-form start), tight tolerances
    "user": (dict(), dict(ftol=1e-12, xtol=1e-12, gtol=1e-12)),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=300)
    ap.add_argument("--quick", action="store_true", help="60 poses, batch 10 000 (smoke run)")
    ap.add_argument("--batch", type=int, default=100_000)
    ap.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "forward_kinematics"))
    args = ap.parse_args()
    if args.quick:
        args.poses, args.batch = 60, 10_000
        args.out = args.out + "_quick"
    robot = HydraulicShoulder()
    robot.warm_up()  # compiled kernels (if numba is installed) loaded before any timing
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
        a_cf = np.array(a_cf)
        ok = np.all(np.isfinite(a_cf), axis=1)
        x0s = [c if np.all(np.isfinite(c)) else np.zeros(3) for c in a_cf]
        ref = reference_minimiser(robot, L, np.array(x0s))
        pair = {}
        for name, (lsq_kw, sp_kw) in PAIRINGS.items():
            starts = [np.zeros(3)] * len(Ll) if name == "user" else x0s
            t_l, t_s, i_l, i_s, a_l, a_s = paired(robot, Ll, starts, lsq_kw, sp_kw)
            pair[name] = {
                "lsq_us": float(np.median(t_l) * 1e6),
                "scipy_us": float(np.median(t_s) * 1e6),
                "scipy_over_lsq": float(np.median(t_s / t_l)),
                "interleaved_lsq_us": float(np.median(i_l) * 1e6),
                "interleaved_scipy_us": float(np.median(i_s) * 1e6),
                "interleaved_scipy_over_lsq": float(np.median(i_s / i_l)),
                "lsq_max_err_vs_ref_rad": float(np.abs(a_l - ref).max()),
                "scipy_max_err_vs_ref_rad": float(np.abs(a_s - ref).max()),
                "lsq_kwargs": lsq_kw,
                "scipy_kwargs": sp_kw,
            }
        Lt = Lt0 + sigma * rng.standard_normal(Lt0.shape)
        est = OrientationEstimator(robot, sigma=max(sigma, 1e-6))
        Ltl = [tuple(x) for x in Lt.tolist()]
        ts_up, est_out = per_call(est.update, Ltl)
        t_up = float(ts_up.mean())
        a_up = np.array([e.angles for e in est_out])
        Lb = robot.inverse_kinematics(rng.uniform(-lim, lim, (args.batch, 3)))
        Lb += sigma * rng.standard_normal(Lb.shape)
        t_b = np.inf
        for _ in range(3):  # best of three, like the other batch throughputs
            t0 = time.perf_counter()
            robot.forward_kinematics_lsq(Lb)
            t_b = min(t_b, time.perf_counter() - t0)
        row = {
            "sigma_m": sigma,
            "closed_form_us": t_cf * 1e6,
            "lsq_us": t_lsq * 1e6,
            "update_us": t_up * 1e6,
            "update_median_us": float(np.median(ts_up) * 1e6),
            "update_p90_us": float(np.percentile(ts_up, 90) * 1e6),
            "tight": pair["tight"],
            "loose": pair["loose"],
            "user": pair["user"],
            "batch_samples_per_s": args.batch / t_b,
            "closed_form_mean_err_rad": float(np.abs(a_cf[ok] - A[ok]).mean()),
            "closed_form_failures": int((~ok).sum()),
            "lsq_mean_err_rad": float(np.abs(a_lsq - A).mean()),
            "lsq_max_err_vs_ref_rad": float(np.abs(a_lsq - ref).max()),
            "update_mean_err_rad": float(np.abs(a_up - At).mean()),
            "update_faults_flagged": int(sum(e.fault_detected for e in est_out)),
        }
        rows.append(row)
        ti, lo = row["tight"], row["loose"]
        print(
            f"sigma={sigma:g} m: closed form {row['closed_form_us']:.1f} us, lsq {row['lsq_us']:.1f} us, "
            f"update mean {row['update_us']:.1f} us median {row['update_median_us']:.1f} us p90 {row['update_p90_us']:.1f} us, "
            f"batch {row['batch_samples_per_s']:.0f} /s\n"
            f"   tight: lsq {ti['lsq_us']:.1f} us, scipy {ti['scipy_us']:.0f} us, scipy/lsq = {ti['scipy_over_lsq']:.1f}x "
            f"(interleaved {ti['interleaved_scipy_over_lsq']:.1f}x), "
            f"max err vs ref lsq {ti['lsq_max_err_vs_ref_rad']:.1e} scipy {ti['scipy_max_err_vs_ref_rad']:.1e} rad\n"
            f"   loose: lsq {lo['lsq_us']:.1f} us, scipy {lo['scipy_us']:.0f} us, scipy/lsq = {lo['scipy_over_lsq']:.1f}x "
            f"(interleaved {lo['interleaved_scipy_over_lsq']:.1f}x), "
            f"max err vs ref lsq {lo['lsq_max_err_vs_ref_rad']:.1e} scipy {lo['scipy_max_err_vs_ref_rad']:.1e} rad"
        )
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"poses": args.poses, "batch": args.batch, "rows": rows}, indent=2))
    lines = [
        "# Forward kinematics benchmark",
        "",
        f"{args.poses} random workspace poses per noise level (estimator: {len(Lt0)}-sample 1 kHz trajectory); batch of {args.batch} (best of 3).",
        "Times per call on a shared 2-core machine: compare the ratios measured in the same run.",
        "",
        "scipy = `scipy.optimize.least_squares` on `robot.inverse_kinematics(x) - l` (trf, 2-point Jacobian) from the",
        "closed-form start (computed outside the timing; the library's time includes its own closed form).",
        "Pairings at the same stopping accuracy: **tight** = `forward_kinematics_lsq(l)` (xtol 1e-12 rad) vs scipy",
        "`ftol = xtol = gtol = 1e-12` (tighter gains scipy nothing: its finite-difference Jacobian limits it);",
        "**loose** = `forward_kinematics_lsq(l, xtol=1e-8)` vs scipy defaults (1e-8); **user** = the tight pairing with",
        "scipy started from the home pose, as a user writing it would (no closed form to start from). Errors: max over the poses of",
        "the distance to an independent reference minimiser (40 Gauss-Newton steps in ZYX angles with the library's",
        "IK, Jacobian and Euler-rate matrix). Times: medians of per-call times; ratio: median of the per-pose",
        "ratios scipy / lsq. *Block*: all poses with lsq, then all with scipy (each with its own data in cache);",
        "*interleaved*: lsq and scipy adjacent on each pose (each finds the other's data in cache; this penalises",
        "the small pure-Python lsq more than scipy). Target: scipy / lsq >= 20.",
        "",
        "| sigma [m] | pairing | lsq [us] | scipy [us] | scipy / lsq (block) | scipy / lsq (interleaved) | err lsq [rad] | err scipy [rad] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for name in ("tight", "loose", "user"):
            p = r[name]
            lines.append(
                f"| {r['sigma_m']:g} | {name} | {p['lsq_us']:.1f} | {p['scipy_us']:.0f} | {p['scipy_over_lsq']:.1f} | "
                f"{p['interleaved_scipy_over_lsq']:.1f} | {p['lsq_max_err_vs_ref_rad']:.1e} | {p['scipy_max_err_vs_ref_rad']:.1e} |"
            )
    lines += [
        "",
        "Other paths (same run; mean per call):",
        "",
        "| sigma [m] | closed form [us] | lsq [us] | update mean [us] (target < 50) | update median / p90 [us] | batch [samples/s] | err cf [rad] | err lsq [rad] | err update [rad] | update faults flagged |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['sigma_m']:g} | {r['closed_form_us']:.1f} | {r['lsq_us']:.1f} | {r['update_us']:.1f} | "
            f"{r['update_median_us']:.1f} / {r['update_p90_us']:.1f} | {r['batch_samples_per_s']:.0f} | "
            f"{r['closed_form_mean_err_rad']:.2e} | {r['lsq_mean_err_rad']:.2e} | {r['update_mean_err_rad']:.2e} | {r['update_faults_flagged']} |"
        )
    lines += ["", "err cf / lsq / update: mean |angles - true pose| (noise included)."]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
