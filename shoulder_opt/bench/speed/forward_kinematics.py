"""Forward-kinematics speed and accuracy: closed form, least-squares FK and the estimator update
against ``scipy.optimize.least_squares``, at length noise 0, 1e-5, 1e-4, 1e-3 m on random poses.

The scipy peer is ``least_squares`` on ``robot.inverse_kinematics(x) - l`` (default method
"trf", 2-point finite-difference Jacobian), started from the closed-form branch computed
outside the timed region. Pairings at the same stopping accuracy:

* tight: ``forward_kinematics_lsq(l)`` (step tolerance 1e-12 rad) vs scipy with
  ``ftol = xtol = gtol = 1e-12`` (tighter gains scipy nothing: its finite-difference Jacobian
  limits it to ~1e-9 - 1e-8 rad from the minimiser);
* loose: ``forward_kinematics_lsq(l, xtol=1e-8)`` vs scipy's defaults (all 1e-8);
* user: the tight pairing with scipy started from the home pose (no closed form to start from).

Accuracy is measured against an independent reference minimiser (40 Gauss-Newton steps in ZYX
angles with the library's IK, velocity Jacobian and Euler-rate matrix, numpy least squares per
step). Times per call: medians; the ratio is the median of the per-pose ratios scipy / lsq, timed
in blocks (each method over all poses in turn) and interleaved (adjacent on each pose).
Writes ``<out_dir>/forward_kinematics.{md,json}`` (``forward_kinematics_quick`` with ``quick``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from shoulder_opt.bench.speed.timing import (
    SpeedReport,
    best_of,
    random_poses,
    write_benchmark_report,
)
from shoulder_opt.errors import KinematicsError
from shoulder_opt.estimation import EstimatorSettings, OrientationEstimator
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.so3 import euler_rate_matrix

NAME = "forward_kinematics"
SIGMAS = (0.0, 1e-5, 1e-4, 1e-3)
#: pairing -> (forward_kinematics_lsq keywords, least_squares keywords)
PAIRINGS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "tight": ({}, {"ftol": 1e-12, "xtol": 1e-12, "gtol": 1e-12}),
    "loose": ({"xtol": 1e-8}, {}),
    "user": ({}, {"ftol": 1e-12, "xtol": 1e-12, "gtol": 1e-12}),  # scipy from the home pose
}


def _per_call(fn: Callable[[Any], Any], items: Sequence[Any]) -> tuple[np.ndarray, list[Any]]:
    """Per-call times [s], shape (len(items),), and the outputs."""
    pc = time.perf_counter
    out, ts = [], np.empty(len(items))
    for k, x in enumerate(items):
        t0 = pc()
        out.append(fn(x))
        ts[k] = pc() - t0
    return ts, out


def reference_minimiser(robot: HydraulicShoulder, L: np.ndarray, A0: np.ndarray, steps: int = 40) -> np.ndarray:
    """Independent least-squares reference: Gauss-Newton in ZYX angles. Shape (N, 3) [rad]."""
    A = A0.copy()
    for _ in range(steps):
        r = robot.inverse_kinematics(A) - L
        Jx = robot.jacobian(A) @ euler_rate_matrix(A)  # dl/dangles
        A -= np.array([np.linalg.lstsq(j, ri, rcond=None)[0] for j, ri in zip(Jx, r, strict=False)])
    return A


def _paired(
    robot: HydraulicShoulder,
    Ll: Sequence[tuple[float, ...]],
    x0s: Sequence[np.ndarray],
    lsq_kw: dict[str, Any],
    sp_kw: dict[str, Any],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-pose times [s] of lsq and scipy and their angles, in blocks (all poses with lsq, then
    all with scipy: each with its own data in cache) and interleaved (adjacent on each pose,
    order alternating)."""
    pc = time.perf_counter
    las = [np.array(l) for l in Ll]

    def run_lsq(k: int) -> np.ndarray:
        return robot.forward_kinematics_lsq(Ll[k], **lsq_kw).angles

    def run_sp(k: int) -> np.ndarray:
        la = las[k]
        return least_squares(lambda x: robot.inverse_kinematics(x) - la, x0s[k], **sp_kw).x

    n = len(Ll)
    blk: dict[Callable[[int], np.ndarray], np.ndarray] = {run_lsq: np.empty(n), run_sp: np.empty(n)}
    out: dict[Callable[[int], np.ndarray], list[np.ndarray]] = {run_lsq: [], run_sp: []}
    for fn in (run_lsq, run_sp):
        for k in range(n):
            t0 = pc()
            out[fn].append(fn(k))
            blk[fn][k] = pc() - t0
    itl: dict[Callable[[int], np.ndarray], np.ndarray] = {run_lsq: np.empty(n), run_sp: np.empty(n)}
    for k in range(n):
        for fn in (run_lsq, run_sp) if k % 2 == 0 else (run_sp, run_lsq):
            t0 = pc()
            fn(k)
            itl[fn][k] = pc() - t0
    return blk[run_lsq], blk[run_sp], itl[run_lsq], itl[run_sp], np.array(out[run_lsq]), np.array(out[run_sp])


def run(out_dir: Path, quick: bool = False) -> SpeedReport:
    """Measure, write ``<out_dir>/forward_kinematics[_quick].{md,json}`` and print the rows."""
    poses, batch = (60, 10_000) if quick else (300, 100_000)
    robot, A, rng = random_poses(poses, 0)
    lim = robot.geometry.workspace_limit
    L0 = robot.inverse_kinematics(A)
    # a smooth trajectory for the estimator (1 kHz Lissajous, 20 deg)
    t = np.arange(poses * 4) / 1000.0
    At = np.deg2rad(20.0) * np.sin(2 * np.pi * np.array([0.5, 0.7, 0.9]) * t[:, None] + np.array([0.0, 1.0, 2.0]))
    Lt0 = robot.inverse_kinematics(At)

    def cf(l: tuple[float, ...]) -> np.ndarray:
        try:
            return robot.forward_kinematics(l, tol=1.0).angles
        except KinematicsError:
            return np.full(3, np.nan)

    rows: list[dict[str, Any]] = []  # JSON records, one per noise level
    for sigma in SIGMAS:
        L = L0 + sigma * rng.standard_normal(L0.shape)
        Ll = [tuple(x) for x in L.tolist()]
        t_cf, cf_out = _per_call(cf, Ll)
        t_lsq, r_lsq = _per_call(robot.forward_kinematics_lsq, Ll)
        a_lsq = np.array([r.angles for r in r_lsq])
        a_cf = np.array(cf_out)
        ok = np.all(np.isfinite(a_cf), axis=1)
        x0s = [c if np.all(np.isfinite(c)) else np.zeros(3) for c in a_cf]
        ref = reference_minimiser(robot, L, np.array(x0s))
        pair: dict[str, dict[str, Any]] = {}
        for name, (lsq_kw, sp_kw) in PAIRINGS.items():
            starts = [np.zeros(3)] * len(Ll) if name == "user" else x0s
            t_l, t_s, i_l, i_s, a_l, a_s = _paired(robot, Ll, starts, lsq_kw, sp_kw)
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
        est = OrientationEstimator(robot, EstimatorSettings(sigma=max(sigma, 1e-6)))
        ts_up, est_out = _per_call(est.update, [tuple(x) for x in Lt.tolist()])
        a_up = np.array([e.angles for e in est_out])
        Lb = robot.inverse_kinematics(rng.uniform(-lim, lim, (batch, 3)))
        Lb += sigma * rng.standard_normal(Lb.shape)
        t_b = best_of(partial(robot.forward_kinematics_lsq, Lb), 3)
        row: dict[str, Any] = {
            "sigma_m": sigma,
            "closed_form_us": float(t_cf.mean() * 1e6),
            "lsq_us": float(t_lsq.mean() * 1e6),
            "update_us": float(ts_up.mean() * 1e6),
            "update_median_us": float(np.median(ts_up) * 1e6),
            "update_p90_us": float(np.percentile(ts_up, 90) * 1e6),
            **pair,
            "batch_samples_per_s": batch / t_b,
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
            f"update median {row['update_median_us']:.1f} us, batch {row['batch_samples_per_s']:.0f} /s; "
            f"scipy/lsq tight {ti['scipy_over_lsq']:.1f}x (interleaved {ti['interleaved_scipy_over_lsq']:.1f}x), "
            f"loose {lo['scipy_over_lsq']:.1f}x (interleaved {lo['interleaved_scipy_over_lsq']:.1f}x), "
            f"user {row['user']['scipy_over_lsq']:.1f}x",
            flush=True,
        )
    data = {"poses": poses, "batch": batch, "rows": rows}
    body = [
        (
            f"{poses} random workspace poses per noise level (estimator: {len(Lt0)}-sample 1 kHz trajectory); "
            f"batch of {batch} (best of 3). Times per call on a shared machine: compare the ratios "
            "measured in the same run."
        ),
        "",
        "scipy = `scipy.optimize.least_squares` on `robot.inverse_kinematics(x) - l` (trf, 2-point Jacobian) from the",
        "closed-form start (computed outside the timing; the library's time includes its own closed form).",
        "Pairings at the same stopping accuracy: **tight** = `forward_kinematics_lsq(l)` (xtol 1e-12 rad) vs scipy",
        "`ftol = xtol = gtol = 1e-12` (tighter gains scipy nothing: its finite-difference Jacobian limits it);",
        (
            "**loose** = `forward_kinematics_lsq(l, xtol=1e-8)` vs scipy defaults (1e-8); **user** = the "
            "tight pairing with"
        ),
        "scipy started from the home pose, as a user writing it would (no closed form to start from). Errors: max over",
        "the poses of the distance to an independent reference minimiser (40 Gauss-Newton steps in ZYX angles with the",
        (
            "library's IK, Jacobian and Euler-rate matrix). Times: medians of per-call times; ratio: "
            "median of the per-pose"
        ),
        "ratios scipy / lsq. *Block*: all poses with lsq, then all with scipy (each with its own data in cache);",
        (
            "*interleaved*: lsq and scipy adjacent on each pose (each finds the other's data in cache). "
            "Target: scipy / lsq >= 20."
        ),
        "",
        (
            "| sigma [m] | pairing | lsq [us] | scipy [us] | scipy / lsq (block) | scipy / lsq "
            "(interleaved) | err lsq [rad] | err scipy [rad] |"
        ),
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for name in PAIRINGS:
            p = r[name]
            body.append(
                f"| {r['sigma_m']:g} | {name} | {p['lsq_us']:.1f} | {p['scipy_us']:.0f} | {p['scipy_over_lsq']:.1f} | "
                f"{p['interleaved_scipy_over_lsq']:.1f} | {p['lsq_max_err_vs_ref_rad']:.1e} | "
                f"{p['scipy_max_err_vs_ref_rad']:.1e} |"
            )
    body += [
        "",
        "Other paths (same run; mean per call):",
        "",
        (
            "| sigma [m] | closed form [us] | lsq [us] | update mean [us] (target < 50) | update median / p90 [us] | "
            "batch [samples/s] | err cf [rad] | err lsq [rad] | err update [rad] | update faults flagged |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        body.append(
            f"| {r['sigma_m']:g} | {r['closed_form_us']:.1f} | {r['lsq_us']:.1f} | {r['update_us']:.1f} | "
            f"{r['update_median_us']:.1f} / {r['update_p90_us']:.1f} | {r['batch_samples_per_s']:.0f} | "
            f"{r['closed_form_mean_err_rad']:.2e} | {r['lsq_mean_err_rad']:.2e} | {r['update_mean_err_rad']:.2e} | "
            f"{r['update_faults_flagged']} |"
        )
    body += [
        "",
        "err cf / lsq / update: mean |angles - true pose| (noise included).",
        "",
        f"Regenerate: `shoulder-opt bench --set fk{' --quick' if quick else ''}`.",
    ]
    ratios: dict[str, float] = {}
    for r in rows:
        for name in PAIRINGS:
            ratios[f"sigma={r['sigma_m']:g} {name}: scipy / lsq (block)"] = r[name]["scipy_over_lsq"]
            ratios[f"sigma={r['sigma_m']:g} {name}: scipy / lsq (interleaved)"] = r[name]["interleaved_scipy_over_lsq"]
    return write_benchmark_report(out_dir, NAME, quick, "Forward kinematics benchmark", body, data, ratios)
