"""Scenario report of the orientation filter against the targets of issue 13 (seeded runs).

Open loop (the truth is the reference trajectory, the command the trajectory's angular velocity, as
an ideal controller would apply) for the estimator figures; closed loop (``ClosedLoopSimulation``
with the QP MPC) for the tracking error. Prints a Markdown table; ``--json PATH`` writes the numbers.

Usage: python examples/filter_scenarios.py [--quick] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shoulder_opt import so3  # noqa: E402
from shoulder_opt.estimation import FILTER_PRESETS, EstimatorSettings, OrientationEstimator, OrientationFilter  # noqa: E402
from shoulder_opt.kinematics import HydraulicShoulder  # noqa: E402
from shoulder_opt.mpc import TrackingMPC, TrackingProblem  # noqa: E402
from shoulder_opt.simulation import ClosedLoopSimulation, SensorFault  # noqa: E402
from shoulder_opt.trajectories import FigureEightTrajectory  # noqa: E402

ROBOT = HydraulicShoulder()
NOISE = 1e-4  # 0.1 mm
TRAJ = FigureEightTrajectory(math.radians(20), 4.0)
STANDSTILL = np.radians([8.0, -6.0, -10.0])


def angle_error(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """SO(3) angle between the estimates and the truth (K,) [rad]."""
    Re, Rt = so3.rotation_from_angles(est), so3.rotation_from_angles(truth)
    return so3.angle_between(Re, Rt)


def open_loop(
    rate: int,
    duration: float,
    fault: SensorFault | None = None,
    moving: bool = True,
    estimator: str = "filter",
    seed: int = 0,
) -> dict:
    """Run one estimator along the figure-eight (or at standstill) with 0.1 mm noise and ``fault``."""
    dt = 1.0 / rate
    t = np.arange(round(duration / dt)) * dt
    A = TRAJ.angles(t) if moving else np.tile(STANDSTILL, (len(t), 1))
    # the command over the sample before k: the rotation increment R_k R_(k-1)^T / dt (an ideal actuator)
    R = so3.rotation_from_angles(A)
    W = np.zeros((len(t), 3))
    W[:-1] = so3.increment_rates(R, dt)
    rng = np.random.default_rng(seed)
    L = ROBOT.inverse_kinematics(A) + NOISE * rng.standard_normal((len(t), 4))
    if fault is not None:
        L = fault.corrupt(t, L)
    est = np.empty_like(A)
    legs, status, times = np.full(len(t), -1), [], np.empty(len(t))
    if estimator == "filter":
        f = OrientationFilter(ROBOT, FILTER_PRESETS[rate].replace(sigma=NOISE))
        for k in range(len(t)):
            t0 = time.perf_counter()
            e = f.update(L[k], W[k - 1] if k > 0 else None)
            times[k] = time.perf_counter() - t0
            est[k] = e.angles
            legs[k] = -1 if e.faulty_leg is None else e.faulty_leg
            status.append(str(e.status))
    else:
        o = OrientationEstimator(ROBOT, EstimatorSettings(sigma=NOISE))
        for k in range(len(t)):
            t0 = time.perf_counter()
            e = o.update(L[k], W[k - 1], dt) if k > 0 else o.update(L[k])
            times[k] = time.perf_counter() - t0
            est[k] = e.angles
            legs[k] = -1 if e.faulty_leg is None else e.faulty_leg
            status.append(str(e.status))
    err = np.degrees(angle_error(np.nan_to_num(est), A))
    out = {"t": t, "err": err, "legs": legs, "status": status, "median_us": float(np.median(times) * 1e6)}
    if fault is not None:
        k0 = int(np.searchsorted(t, fault.time - 1e-12))
        named = np.flatnonzero(legs[k0:] >= 0)
        out["k0"] = k0
        out["isolated_leg"] = int(legs[k0 + named[0]]) if len(named) else None
        out["delay_samples"] = int(named[0]) if len(named) else None
        out["max_after_deg"] = float(np.max(err[k0:]))
    return out


def timing_rows(data: dict, rounds: int = 5, n: int = 2000) -> list[tuple]:
    """``update`` median [us] of the filter (100 Hz and 1 kHz presets) and of OrientationEstimator,
    interleaved sample by sample over ``rounds`` rounds (the machine is shared); the median round."""
    l0 = ROBOT.inverse_kinematics(np.radians([6.0, 3.0, -6.0]))
    L = l0 + NOISE * np.random.default_rng(1).standard_normal((n, 4))
    u = np.zeros(3)
    f100 = OrientationFilter(ROBOT, FILTER_PRESETS[100].replace(sigma=NOISE))
    f1k = OrientationFilter(ROBOT, FILTER_PRESETS[1000].replace(sigma=NOISE))
    est = OrientationEstimator(ROBOT, EstimatorSettings(sigma=NOISE))
    med: dict[str, list[float]] = {"filter_100": [], "filter_1000": [], "lsq": []}
    for _ in range(rounds):
        t = np.empty((3, n))
        for k in range(n):
            t0 = time.perf_counter()
            f100.update(L[k], u)
            t1 = time.perf_counter()
            f1k.update(L[k], u)
            t2 = time.perf_counter()
            est.update(L[k], u, 0.01)
            t[:, k] = t1 - t0, t2 - t1, time.perf_counter() - t2
        for name, row in zip(med, t, strict=True):
            med[name].append(float(np.median(row) * 1e6))
    mid = {name: float(np.median(v)) for name, v in med.items()}
    data["update_median_us"] = {"rounds": med, "median": mid}
    return [
        (f"update median, {rate} Hz preset", "< 30 us",
         f"{mid[f'filter_{rate}']:.1f} us (OrientationEstimator.update interleaved: {mid['lsq']:.1f} us)",
         mid[f"filter_{rate}"] < 30)
        for rate in (100, 1000)
    ]  # fmt: skip


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    ap.add_argument("--json", default=None, metavar="PATH", help="write the numbers as JSON")
    args = ap.parse_args()
    dur = 2.0 if args.quick else 4.0
    rows, data = [], {}

    # 1. fault-free accuracy, filter vs per-sample least squares, 100 Hz and 1 kHz
    for rate in (100, 1000):
        f = open_loop(rate, dur)
        q = open_loop(rate, dur, estimator="lsq")
        s = f["t"] >= 0.5
        ratio = rms(f["err"][s]) / rms(q["err"][s])
        target = 0.5 if rate == 100 else 0.25
        data[f"no_fault_{rate}"] = {"filter_rms_deg": rms(f["err"][s]), "lsq_rms_deg": rms(q["err"][s]), "ratio": ratio}
        rows.append(
            (f"no fault, {rate} Hz: filter / lsq RMS", f"<= {target}",
             f"{ratio:.3f} ({rms(f['err'][s]):.4f} / {rms(q['err'][s]):.4f} deg)", ratio <= target)
        )  # fmt: skip

    rows.extend(timing_rows(data))

    # 2. bias 5 mm / 1 mm at t = 1 s, moving and at standstill (100 Hz)
    base = {m: open_loop(100, dur, moving=m) for m in (True, False)}
    for size, limit in ((5e-3, 5), (1e-3, 20)):
        for moving in (True, False):
            if size == 1e-3 and not moving:
                continue
            fault = SensorFault("bias", 1, size, 1.0)
            r = open_loop(100, dur, fault, moving=moving)
            ok_leg = r["isolated_leg"] == 1
            delay = r["delay_samples"]
            k_conf = next(
                (k for k in range(r["k0"], len(r["status"])) if r["status"][k] == "bias_compensated"), len(r["status"])
            )
            after = slice(k_conf, None)
            level = rms(base[moving]["err"][after])
            back = rms(r["err"][after])
            name = f"bias {size * 1e3:g} mm, {'moving' if moving else 'standstill'}"
            data[name] = {"delay_samples": delay, "leg": r["isolated_leg"], "max_after_deg": r["max_after_deg"],
                          "rms_after_deg": back, "no_fault_rms_deg": level}  # fmt: skip
            leg_text = "none" if r["isolated_leg"] is None else f"{r['isolated_leg'] + 1} (of 1..4)"
            rows.append((f"{name}: isolated within", f"{limit} samples", f"{delay} samples, leg {leg_text}",
                         ok_leg and delay is not None and delay <= limit))  # fmt: skip
            rows.append((f"{name}: max error after onset", "<= 0.5 deg", f"{r['max_after_deg']:.3f} deg",
                         r["max_after_deg"] <= 0.5))  # fmt: skip
            if size == 5e-3:
                rows.append((f"{name}: RMS after isolation vs no fault", "within 0.05 deg",
                             f"{back:.4f} vs {level:.4f} deg", back - level <= 0.05))  # fmt: skip
    # 3. the other classes (100 Hz, moving)
    for kind, size in (("drift", 2e-3), ("stuck", 0.0), ("spikes", 5e-3), ("dropout", 0.0)):
        fault = SensorFault(kind, 2, size, 1.0)
        r = open_loop(100, dur, fault)
        st = sorted(set(r["status"][r["k0"] :]))
        data[f"class_{kind}"] = {"statuses": st, "leg": r["isolated_leg"], "max_after_deg": r["max_after_deg"]}
        rows.append((f"{kind} on leg 3: statuses after onset", "its status", ", ".join(st), True))
        named = "none" if r["isolated_leg"] is None else r["isolated_leg"] + 1
        got = f"{r['max_after_deg']:.3f} deg, leg {named}"
        rows.append((f"{kind}: max error after onset", "<= 0.5 deg", got,
                     r["max_after_deg"] <= 0.5 and r["isolated_leg"] == 2))  # fmt: skip
    # 3b. slow drifts, 1 mm/s on each leg (100 Hz, moving, 3 s)
    for leg in range(4):
        r = open_loop(100, 3.0, SensorFault("drift", leg, 1e-3, 1.0))
        data[f"drift_1mm_s_leg_{leg + 1}"] = {"leg": r["isolated_leg"], "delay_samples": r["delay_samples"],
                                              "max_after_deg": r["max_after_deg"]}  # fmt: skip
        named = "none" if r["isolated_leg"] is None else r["isolated_leg"] + 1
        got = f"{r['max_after_deg']:.3f} deg, leg {named} (of 1..4) after {r['delay_samples']} samples"
        rows.append((f"drift 1 mm/s on leg {leg + 1}: max error after onset", "<= 0.5 deg", got,
                     r["max_after_deg"] <= 0.5 and r["isolated_leg"] == leg))  # fmt: skip
    # 4. false isolations over 10 000 fault-free samples (100 Hz, 100 s of figure-eight)
    n = 2000 if args.quick else 10000
    r = open_loop(100, n / 100.0, seed=7)
    confirmed = sum(
        s in ("fault_isolated", "bias_compensated", "drift_compensated", "stuck_excluded") for s in r["status"]
    )
    spikes = sum(s == "spike_rejected" for s in r["status"])
    data["false"] = {"samples": n, "confirmed": confirmed, "spike_rejections": spikes}
    rows.append((f"false isolations, {n} fault-free samples", "none", f"{confirmed} (spike rejections: {spikes})",
                 confirmed == 0))  # fmt: skip
    # 5. closed loop: tracking error with each estimator (100 Hz, QP MPC)
    for est in ("lsq", "filter"):
        ctl = TrackingMPC(ROBOT, TrackingProblem(horizon=20, dt=0.01))
        res = ClosedLoopSimulation(ROBOT, TRAJ, ctl, noise=NOISE, estimator=est, allocator=None, dynamics=None).run(dur)
        js = res.json_summary()
        data[f"closed_loop_{est}"] = js
        rows.append((f"closed loop, {est}: tracking RMS / estimate RMS", "",
                     f"{js['tracking_rms_deg']:.4f} / {js['estimate_rms_deg']:.4f} deg", True))  # fmt: skip

    print("| scenario | target | measured | met |\n|---|---|---|---|")
    for name, target, measured, ok in rows:
        print(f"| {name} | {target} | {measured} | {'yes' if ok else 'NO'} |")
    if args.json:
        Path(args.json).write_text(json.dumps(data, indent=2, default=str))


if __name__ == "__main__":
    main()
