"""Force allocation along the book trajectory (NOTES.md), for every objective.

Cubic segments (zero velocity at the knots) through (30, 0, 0) deg at t = 0, (0, 30, -30) deg at
t = 1 s and back to (30, 0, 0) deg at t = 2 s; the platform torque comes from the rigid-body
dynamics (illustrative mass properties, gravity along -z of the base); the forces from
ForceAllocator with the default hydraulic cylinders. Writes allocation_trajectory.png.

Usage: python examples/allocation_along_trajectory.py [out_dir]   (default out/)
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from shoulder_opt.actuators import HydraulicCylinder  # noqa: E402
from shoulder_opt.allocation import AllocationSpec, ForceAllocator  # noqa: E402
from shoulder_opt.dynamics import PlatformDynamics  # noqa: E402


def cubic_segments(t, knots_t, knots_q):
    """Position, velocity, acceleration of cubics with zero velocity at each knot. Shapes (N, 3)."""
    q, qd, qdd = (np.zeros((len(t), 3)) for _ in range(3))
    for k in range(len(knots_t) - 1):
        t0, t1 = knots_t[k], knots_t[k + 1]
        m = (t >= t0) & (t <= t1)
        T, s = t1 - t0, (t[m] - t0) / (t1 - t0)
        d = knots_q[k + 1] - knots_q[k]
        q[m] = knots_q[k] + d * (3 * s**2 - 2 * s**3)[:, None]
        qd[m] = d * ((6 * s - 6 * s**2) / T)[:, None]
        qdd[m] = d * ((6 - 12 * s) / T**2)[:, None]
    return q, qd, qdd


def main(out_dir="out"):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = np.linspace(0.0, 2.0, 401)
    knots = np.radians([[30.0, 0.0, 0.0], [0.0, 30.0, -30.0], [30.0, 0.0, 0.0]])
    q, qd, qdd = cubic_segments(t, [0.0, 1.0, 2.0], knots)
    tau = PlatformDynamics().torque_from_rates(q, qd, qdd)  # (N, 3) [N m]
    cyl = HydraulicCylinder()

    fig, ax = plt.subplots(4, 4, figsize=(16, 11), sharex=True)
    for col, obj in enumerate(["min_norm", "preload", "max_margin", "min_max"]):
        alloc = ForceAllocator(spec=AllocationSpec(actuators=cyl, objective=obj, preload=200.0 if obj == "preload" else None,
                                                    continuity=1e-3 if obj in ("max_margin", "min_max") else 0.0,
                                                    max_step=200.0))
        prev, rows = None, []
        for qi, ti in zip(q, tau):  # sequential: continuity and the force-step bound use the previous sample
            prev = alloc.solve(qi, ti, previous=prev)
            rows.append(prev)
        F = np.array([r.forces for r in rows])
        lam = np.array([r.internal_force for r in rows])
        margin = np.array([r.margin for r in rows])
        pA, pB = alloc.chamber_pressures(F)
        bad = [r.status.value for r in rows if r.status.value != "optimal"]
        print(f"{obj:10s} max |f| {np.abs(F).max():7.1f} N  min margin {margin.min():7.1f} N  "
              f"max |J^T f - tau| {max(np.abs(r.torque_error).max() for r in rows):.1e} N m  non-optimal samples {len(bad)}")
        ax[0, col].plot(t, F)
        ax[0, col].set_title(f"{obj}: forces [N]")
        ax[1, col].plot(t, lam)
        ax[1, col].set_title("internal force lambda [N]")
        ax[2, col].plot(t, pA / 1e6)
        ax[2, col].plot(t, pB / 1e6, "--")
        ax[2, col].set_title("pressure [MPa]: piston -, rod --")
        ax[3, col].plot(t, margin)
        ax[3, col].set_title("margin to the force bounds [N]")
        ax[3, col].set_xlabel("t [s]")
    ax[0, 0].legend(["leg 1", "leg 2", "leg 3", "leg 4"])
    fig.tight_layout()
    fig.savefig(out / "allocation_trajectory.png", dpi=90)
    print(f"torque range [N m] {tau.min():.2f} .. {tau.max():.2f}; wrote {out / 'allocation_trajectory.png'}")


if __name__ == "__main__":
    main(*sys.argv[1:2])
