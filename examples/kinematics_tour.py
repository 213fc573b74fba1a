"""Kinematics tour: inverse and closed-form forward kinematics, Jacobian conditioning and the
three-leg minor determinants along a sweep of theta_z (the axis on which DM_i vanish at +-30 deg).

    python examples/kinematics_tour.py [OUT_DIR]      # writes OUT_DIR/kinematics_tour.png (default out/)
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing
from shoulder_opt import HydraulicShoulder  # noqa: E402

out = Path(sys.argv[1] if len(sys.argv) > 1 else "out")
out.mkdir(parents=True, exist_ok=True)
robot = HydraulicShoulder()

# a sweep of theta_z with a fixed tilt, inside the workspace
tz = np.radians(np.linspace(-30, 30, 241))
angles = np.column_stack((np.full_like(tz, np.radians(10)), np.full_like(tz, np.radians(-15)), tz))
lengths = robot.inverse_kinematics(angles)                 # (N, 4) [m]
fk = robot.forward_kinematics_batch(lengths)               # closed form, vectorised
print(f"closed-form FK round trip over {len(tz)} poses: max error {np.abs(fk.angles - angles).max():.1e} rad")

DM = robot.minor_determinants(angles)                      # (N, 4)
cond = robot.conditioning(angles)
fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True, layout="constrained")
deg = np.degrees(tz)
ax[0].plot(deg, lengths)
ax[0].axhline(robot.geometry.stroke_min, color="k", ls=":")
ax[0].axhline(robot.geometry.stroke_max, color="k", ls=":")
ax[0].set_ylabel("leg length [m]")
ax[0].legend([f"leg {i + 1}" for i in range(4)], ncol=4, fontsize=8)
ax[1].plot(deg, DM * 1e3)
ax[1].axhline(0, color="k", lw=0.5)
ax[1].set_ylabel("DM_i [1e-3 m^3/rad^3]")
ax[1].legend([f"DM{i + 1} (leg {i + 1} removed)" for i in range(4)], fontsize=8)
ax[2].plot(deg, cond.condition_number)
ax[2].set_ylabel("condition number of J [1]")
ax[2].set_xlabel("theta_z [deg]  (theta_x = 10 deg, theta_y = -15 deg)")
fig.suptitle("Hydraulic Shoulder: a theta_z sweep")
fig.savefig(out / "kinematics_tour.png", dpi=90)
print(f"smallest |DM_i| on the sweep: {np.abs(DM).min(axis=0)}; wrote {out / 'kinematics_tour.png'}")
