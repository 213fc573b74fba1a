"""Per-sample estimation speed: ``OrientationFilter.update`` against its peer, the per-sample
``OrientationEstimator.update``, in the same run.

Figure-eight 20 deg / 4 s with 0.1 mm length noise, fault-free, at 100 Hz and 1 kHz (the filter with
``FILTER_PRESETS[rate]``); both get the commanded angular velocity (the exact rotation increment
of the sample, as an ideal controller applies it). The two are interleaved sample by sample (the
machine is shared: each round gives a paired ratio) over ``rounds`` rounds of ``n`` samples; per
round the median time of each, the headline is the median round. The estimate errors of the same
runs come with it (RMS against the trajectory, after the first 0.5 s).

Target (issue 13): filter ``update`` median under 30 us. Writes
``<out_dir>/estimation.{md,json}`` (``estimation_quick`` with ``quick``).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from shoulder_opt import so3
from shoulder_opt.bench.env import default_out_dir
from shoulder_opt.bench.speed.timing import SpeedReport, us, write_benchmark_report
from shoulder_opt.estimation import FILTER_PRESETS, EstimatorSettings, OrientationEstimator, OrientationFilter
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.trajectories import FigureEightTrajectory

NAME = "estimation"
NOISE = 1e-4
RATES = (100, 1000)
TARGET_US = 30.0


def _samples(robot: HydraulicShoulder, rate: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Truth (n, 3) [rad], noisy lengths (n, 4) [m] and the command over the sample before each
    (n, 3) [rad/s] along the figure-eight at ``rate`` [Hz]."""
    dt = 1.0 / rate
    A = FigureEightTrajectory(math.radians(20), 4.0).angles(np.arange(n) * dt)
    R = so3.rotation_from_angles(A)
    W = np.zeros((n, 3))
    W[1:] = so3.increment_rates(R, dt)
    L = robot.inverse_kinematics(A) + NOISE * np.random.default_rng(seed).standard_normal((n, 4))
    return A, L, W


def _angle_error(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    Re, Rt = so3.rotation_from_angles(est), so3.rotation_from_angles(truth)
    return so3.angle_between(Re, Rt)


def _round(
    filt: OrientationFilter, est: OrientationEstimator, A: np.ndarray, L: np.ndarray, W: np.ndarray, dt: float
) -> dict[str, Any]:
    """One interleaved pass over the samples: per-sample times [s] and estimates of both."""
    filt.reset()
    est.reset()
    n = len(L)
    t = np.empty((2, n))
    ang = np.empty((2, n, 3))
    pc = time.perf_counter
    for k in range(n):
        w = W[k] if k else None
        t0 = pc()
        e = filt.update(L[k], w)
        t1 = pc()
        g = est.update(L[k], w, dt) if k else est.update(L[k])
        t2 = pc()
        t[0, k], t[1, k] = t1 - t0, t2 - t1
        ang[0, k], ang[1, k] = e.angles, g.angles
    skip = min(int(round(0.5 / dt)), n // 2)
    rms = [float(np.sqrt(np.mean(_angle_error(np.nan_to_num(a[skip:]), A[skip:]) ** 2))) for a in ang]
    return {
        "median_s": [float(np.median(x[1:])) for x in t],  # the first sample initialises
        "p90_s": [float(np.percentile(x[1:], 90)) for x in t],
        "rms_rad": rms,
    }


def run(out_dir: Path, quick: bool = False) -> SpeedReport:
    """Measure, write ``<out_dir>/estimation[_quick].{md,json}`` and print the table."""
    robot = HydraulicShoulder()
    robot.warm_up()
    rounds = 2 if quick else 5
    n = 500 if quick else 2000
    data: dict[str, Any] = {"rounds": rounds, "samples": n, "noise_m": NOISE}
    ratios: dict[str, float] = {}
    rows = []
    for rate in RATES:
        A, L, W = _samples(robot, rate, n, seed=rate)
        filt = OrientationFilter(robot, FILTER_PRESETS[rate].replace(sigma=NOISE))
        est = OrientationEstimator(robot, EstimatorSettings(sigma=NOISE))
        per = [_round(filt, est, A, L, W, 1.0 / rate) for _ in range(rounds)]
        med_f = [p["median_s"][0] for p in per]
        med_e = [p["median_s"][1] for p in per]
        ratio_rounds = [f / e for f, e in zip(med_f, med_e, strict=True)]
        mid = int(np.argsort(med_f)[len(med_f) // 2])  # the median round (by the filter's median)
        best = per[mid]
        ratio = best["median_s"][0] / best["median_s"][1]
        data[f"{rate}_hz"] = {"rounds": per, "median_round": mid, "filter_over_estimator": ratio_rounds}
        ratios[f"filter / estimator update median, {rate} Hz"] = ratio
        rows.append(
            f"| {rate} Hz | {us(best['median_s'][0])} | {us(best['p90_s'][0])} | {us(best['median_s'][1])} "
            f"| {us(best['p90_s'][1])} | {ratio:.2f} ({min(ratio_rounds):.2f}-{max(ratio_rounds):.2f}) "
            f"| {math.degrees(best['rms_rad'][0]):.4f} / {math.degrees(best['rms_rad'][1]):.4f} deg |"
        )
    body = [
        f"Figure-eight 20 deg, {NOISE * 1e3:g} mm noise, commanded angular velocity given; filter and "
        f"estimator interleaved sample by sample, {rounds} rounds of {n} samples, the median round.",
        "",
        "| rate | filter median | filter p90 | estimator median | estimator p90 "
        "| filter / estimator (rounds) | RMS error filter / estimator |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Target: `OrientationFilter.update` median < {TARGET_US:g} us.",
        "",
        f"Regenerate: `python -m shoulder_opt.bench.speed.estimation{' --quick' if quick else ''}`.",
    ]
    print("\n".join(body))
    return write_benchmark_report(out_dir, NAME, quick, "Estimation speed benchmark", body, data, ratios)


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m shoulder_opt.bench.speed.estimation [--quick] [--out DIR]``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--quick", action="store_true", help="fewer, shorter rounds")
    ap.add_argument("--out", type=Path, default=None, help="directory of the report (default: the bench directory)")
    args = ap.parse_args(argv)
    run(args.out if args.out is not None else default_out_dir(), args.quick)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
