"""One physical closed loop (MuJoCo rigid body + leg hydraulics): the allocation cascade on the
figure-eight with a 5 kg payload, then the same run with four independent leg servos.

    python examples/track_physical.py          (needs pip install "shoulder_opt[physics]")

The same from the command line:
    shoulder-opt track --plant mujoco --leg-control allocation --noise 1e-4 --json summary.json
"""

import math

from shoulder_opt.simulation.physical import PhysicalScenario, run_physical
from shoulder_opt.trajectories import FigureEightTrajectory

reference = FigureEightTrajectory(math.radians(20.0), 4.0)
scenario = PhysicalScenario(reference, 2.0, payload=5.0, length_noise=1e-4, pressure_noise=1e4)
for leg_control in ("allocation", "independent"):
    s = run_physical(scenario, leg_control).summary()
    print(
        f"{leg_control:12s} RMS {s['tracking_rms_deg']:.3f} deg, max {s['tracking_max_deg']:.3f} deg, "
        f"internal force mean {s['internal_force_mean_n']:.0f} N (max {s['internal_force_max_n']:.0f} N), "
        f"pressures {s['pressure_min_pa'] / 1e6:.2f}..{s['pressure_max_pa'] / 1e6:.2f} MPa, "
        f"sign changes {s['force_sign_changes']}, real-time factor {s['real_time_factor']:.2f}"
    )
