"""Is an ``ok`` estimate of the OrientationFilter inside its covariance while a sensor drifts?

Seeded runs: a drift of 0.5-3 mm/s (random sign) on a random leg from a random onset in
0.5-1.5 s, 3 s at the preset's rate, along a figure-eight of 5-25 deg (80 %) or at a standstill,
0.1 mm length noise, open loop with the true rotation increment as the command. For each run the
NEES of every ``ok`` sample against the truth (``d^T P^-1 d``, ``d = log(R_true R_hat^T)``), split
into the samples before the leg is named (plus 0.1 s) and after. NEES above 16.27 (chi2_3 at
0.999) counts as outside the covariance.

    python examples/filter_drift_consistency.py --runs 100            # the default filter
    python examples/filter_drift_consistency.py --runs 100 --no-cusum # without the parity CUSUM
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from shoulder_opt import so3
from shoulder_opt.estimation import FILTER_PRESETS, OrientationFilter
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.simulation import SensorFault
from shoulder_opt.trajectories import FigureEightTrajectory

NOISE = 1e-4  # [m]
LIMIT = 16.27  # chi2_3 quantile 0.999
DURATION = 3.0  # [s]


def one_run(f: OrientationFilter, robot: HydraulicShoulder, rng: np.random.Generator) -> dict:
    leg = int(rng.integers(0, 4))
    rate = float(rng.choice([-1, 1]) * rng.uniform(5e-4, 3e-3))
    onset = float(rng.uniform(0.5, 1.5))
    t = np.arange(round(DURATION / f.dt)) * f.dt
    if rng.random() < 0.8:
        A = FigureEightTrajectory(math.radians(rng.uniform(5, 25)), float(rng.uniform(2, 6))).angles(t)
    else:
        A = np.tile(np.radians(rng.uniform(-10, 10, 3)), (len(t), 1))
    R = so3.rotation_from_angles(A)
    W = np.zeros((len(t), 3))
    W[:-1] = so3.increment_rates(R, f.dt)
    L = robot.inverse_kinematics(A) + NOISE * rng.standard_normal((len(t), 4))
    L = SensorFault("drift", leg, rate, onset, seed=int(rng.integers(1_000_000))).corrupt(t, L)
    f.reset()
    named_at = None
    before, after = [], []
    for k in range(len(t)):
        e = f.update(L[k], W[k - 1] if k else None)
        if named_at is None and e.faulty_leg is not None and t[k] >= onset:
            named_at = t[k]
        if not e.status.ok or k <= 20:
            continue
        d = so3.log(R[k] @ so3.rotation_from_angles(np.asarray(e.angles)).T)
        nees = float(d @ np.linalg.solve(np.asarray(e.covariance), d))
        (before if named_at is None or t[k] < named_at + 0.1 else after).append(nees)
    return {"leg": leg, "final_leg": f.faulty_leg, "before": np.array(before), "after": np.array(after)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=30, help="seeded runs (default 30)")
    ap.add_argument("--seed", type=int, default=1, help="seed block (default 1)")
    ap.add_argument("--rate", type=int, default=100, choices=sorted(FILTER_PRESETS), help="preset [Hz]")
    ap.add_argument("--no-cusum", action="store_true", help="switch the parity CUSUM off")
    args = ap.parse_args()
    robot = HydraulicShoulder()
    settings = FILTER_PRESETS[args.rate].replace(sigma=NOISE)
    if args.no_cusum:
        settings = settings.replace(cusum_threshold=None)
    f = OrientationFilter(robot, settings)
    runs = [one_run(f, robot, np.random.default_rng(50_000 + 1000 * args.seed + i)) for i in range(args.runs)]
    for name in ("before", "after"):
        bad = [r[name][r[name] > LIMIT] for r in runs]
        worst = max((float(b.max()) for b in bad if b.size), default=0.0)
        print(
            f"ok samples outside the covariance {name} the naming (+0.1 s): {sum(b.size for b in bad)} "
            f"in {sum(b.size > 0 for b in bad)} of {len(runs)} runs, worst NEES {worst:.0f}"
        )
    wrong = sum(r["final_leg"] is not None and r["final_leg"] != r["leg"] for r in runs)
    unnamed = sum(r["final_leg"] is None for r in runs)
    print(f"wrong leg at the end: {wrong}; no leg at the end: {unnamed}")


if __name__ == "__main__":
    main()
