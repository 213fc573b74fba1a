"""Verify the single-fault-tolerant design of a design search independently of the search.

Run `shoulder-opt design --budget 2000 --out out/design` first; this picks, from
out/design/evaluations.csv, the feasible design with the largest worst three-leg margin among those
whose worst four-leg conditioning is at least the default's, then for it and for the default geometry:

- the minors DM_i on a fine 41^3 grid over the +-30 deg workspace (LU determinants of the three-row
  sub-Jacobians, not the search's closed-form kernel): smallest |DM_i|, normalised, sign changes;
- closed-loop runs (QP MPC, estimator, allocation on the three healthy legs, 2 kg payload) along a
  figure-eight about theta_z = -29.5 deg, next to the face where the default's DM1 = DM3 = 0, with
  leg 1 or leg 3 limp; each design with its own cylinders.

    python examples/verify_design.py [out/design/evaluations.csv]
"""

import csv
import sys

from shoulder_opt.actuators import HydraulicCylinder
from shoulder_opt.geometry import ShoulderGeometry
from shoulder_opt.studies.design import VARIABLES, cylinder_of, geometry_of, verify_design


def main(path: str = "out/design/evaluations.csv") -> None:
    with open(path, newline="") as fh:
        rows = [
            {k: (float(v) if k in VARIABLES or k.startswith(("three", "cond")) else v) for k, v in r.items()}
            for r in csv.DictReader(fh)
        ]
    with open(path.replace("evaluations.csv", "default.csv"), newline="") as fh:
        ref = float(next(csv.DictReader(fh))["conditioning_worst"])
    ok = [r for r in rows if r["feasible"] == "True" and r["conditioning_worst"] >= ref]
    best = max(ok, key=lambda r: r["three_leg_margin_worst"])
    print(
        "winner:",
        {v: round(best[v], 5) for v in VARIABLES},
        f"margin {best['three_leg_margin_worst']:.4f}, conditioning {best['conditioning_worst']:.4f} "
        f"(default {ref:.4f})",
    )
    designs = (("default", ShoulderGeometry(), HydraulicCylinder()), ("winner", geometry_of(best), cylinder_of(best)))
    for name, geo, cyl in designs:
        v = verify_design(geo, cyl, resolution=41, legs=(0, 2), face=-1.0, duration=4.0, payload=2.0)
        print(
            f"{name}: fine grid {v.resolution}^3: min |DM_i| [m^3/rad^3] {[f'{x:.3g}' for x in v.minors_min]}, "
            f"normalised {[f'{x:.4f}' for x in v.normalised_min]}, DM_i changes sign {list(v.sign_changes)}"
        )
        for run in v.runs:
            print(
                f"  leg {run['leg']} limp, figure-eight about theta_z = {run['face_deg']:.1f} deg, 2 kg payload: RMS "
                f"{run['rms_error_deg']:.3f} deg, max {run['max_error_deg']:.3f} deg, MPC not ok {run['mpc_not_ok']}, "
                f"torque not producible on {run['torque_not_produced']} of {run['samples']} samples, "
                f"max |f| {run['max_abs_force_N']:.0f} N"
            )


if __name__ == "__main__":
    main(*sys.argv[1:])
