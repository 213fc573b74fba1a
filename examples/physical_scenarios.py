"""Issue-14 scenarios on the physical plant (MuJoCo + hydraulics): figure-eight 20 deg, 4 s period,
5 kg payload 0.25 m above C, floor mount, 0.1 mm length noise, 10 kPa pressure noise.

Runs the allocation cascade and the independent servos side by side, a stuck and a limp leg at
1 s (the stuck leg also with the cascade told to hold still once it detects the lock, and the two
compared), and a hold with each fault kind; prints a table and writes the JSON summaries.

    python examples/physical_scenarios.py [--duration 4] [--out results_dir]

(needs ``pip install "shoulder_opt[physics]"``; about 4-15 s of wall time per simulated second.)
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from shoulder_opt import so3
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.simulation.physical import PhysicalScenario, run_physical
from shoulder_opt.simulation.physical_plant import ActuatorFault
from shoulder_opt.trajectories import FigureEightTrajectory, MinimumJerkTrajectory

KEYS = (
    "tracking_rms_deg",
    "tracking_max_deg",
    "internal_force_mean_n",
    "internal_force_max_n",
    "min_leg_force_n",
    "force_tracking_rel_rms",
    "pressure_min_pa",
    "pressure_max_pa",
    "force_sign_changes",
    "supply_power_mean_w",
    "actuator_fault_leg",
    "actuator_fault_kind",
    "actuator_fault_delay_s",
    "tracking_rms_after_fault_deg",
    "real_time_factor",
    "step_median_ms",
    "step_p99_ms",
)


def stuck_bound(robot: HydraulicShoulder, reference: np.ndarray, leg: int, length: float) -> np.ndarray:
    """Smallest SO(3) distance [rad] from each reference pose to the poses with ``l_leg = length``
    (the best a leg locked at ``length`` allows), by constrained minimisation (SLSQP)."""
    out = np.empty(len(reference))
    x = reference[0].copy()
    for k, q in enumerate(reference):
        Rr = so3.rotation_from_angles(q)

        def dist(a, Rr=Rr):
            return float(np.sum(so3.log(so3.rotation_from_angles(a) @ Rr.T) ** 2))

        con = {"type": "eq", "fun": lambda a: robot.inverse_kinematics(a)[leg] - length}
        r = minimize(dist, x, constraints=[con], method="SLSQP", options={"ftol": 1e-12, "maxiter": 100})
        x = r.x
        out[k] = math.sqrt(max(r.fun, 0.0))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=4.0, help="simulated time per run [s]")
    ap.add_argument("--out", default=None, help="directory for the JSON summaries")
    args = ap.parse_args()
    traj = FigureEightTrajectory(math.radians(20.0), 4.0, workspace_limit=math.pi / 6)
    q_hold = np.radians([10.0, -8.0, 5.0])
    hold = MinimumJerkTrajectory(q_hold, q_hold, 1.0)
    # name -> (the scenario's trajectory and fault, run_physical's options)
    runs = {
        "allocation": (traj, None, {}),
        "independent": (traj, None, {"leg_control": "independent"}),
        "allocation_stuck_leg2": (traj, ActuatorFault(1, "stuck", 1.0), {}),
        "allocation_stuck_leg2_hold": (traj, ActuatorFault(1, "stuck", 1.0), {"fault_reaction": "hold"}),
        "allocation_limp_leg2": (traj, ActuatorFault(1, "limp", 1.0), {}),
        "hold": (hold, None, {}),
        "hold_limp_leg2": (hold, ActuatorFault(1, "limp", 0.5), {}),
        "hold_leaking_leg2": (hold, ActuatorFault(1, "leaking", 0.5), {}),
        "hold_bias_leg2": (hold, ActuatorFault(1, "sensor_bias", 0.5), {}),
    }
    robot = HydraulicShoulder()
    results, tracking_errors = {}, {}
    for name, (reference, fault, options) in runs.items():
        dur = args.duration if not name.startswith("hold") else min(args.duration, 1.5)
        scenario = PhysicalScenario(reference, dur, 5.0, 0.25, "floor", 1e-4, 1e4, fault)
        res = run_physical(scenario, **options)
        s = res.summary()
        tracking_errors[name] = res.tracking_error
        if name == "allocation_stuck_leg2_hold":  # the same run up to the detection, then holding still
            after = res.times >= 1.0
            worse = tracking_errors["allocation_stuck_leg2"][after] - res.tracking_error[after]
            s["stuck_tracking_worse_than_this_hold_max_deg"] = float(np.degrees(worse.max()))
        if name == "allocation_stuck_leg2":
            k1 = int(round(1.0 / (res.times[1] - res.times[0])))
            locked = robot.inverse_kinematics(res.angles[k1])[1]
            sel = np.r_[k1 : k1 + 100 : 2, k1 + 100 : len(res.times) : 20]  # 2 ms after the lock, then 20 ms
            bound = stuck_bound(robot, np.clip(res.reference[sel], -math.pi / 6, math.pi / 6), 1, locked)
            hold_err = so3.angle_between(
                so3.rotation_from_angles(res.angles[k1]), so3.rotation_from_angles(res.reference[sel])
            )
            err = res.tracking_error[sel]
            late = res.times[sel] >= 1.03
            s["stuck_excess_over_bound_max_deg"] = float(np.degrees((err - bound).max()))
            s["stuck_worse_than_holding_max_deg"] = float(np.degrees((err - hold_err).max()))
            s["stuck_excess_over_bound_from_30ms_deg"] = float(np.degrees((err - bound)[late].max()))
            s["stuck_worse_than_holding_from_30ms_deg"] = float(np.degrees((err - hold_err)[late].max()))
        results[name] = s
        print(
            name, {k: (round(v, 4) if isinstance(v, float) else v) for k, v in s.items() if k in KEYS or "stuck_" in k}
        )
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "physical_scenarios.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
