"""Sub-command ``allocate``: actuator forces for a torque at a pose (angles in degrees)."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from shoulder_opt.actuators import HydraulicCylinder
from shoulder_opt.allocation import AllocationSpec, ForceAllocator, Objective
from shoulder_opt.cli import arguments
from shoulder_opt.cli.arguments import format_vector
from shoulder_opt.cli.commands import HELP
from shoulder_opt.cli.legs import LEG_HELP, leg_number, library_leg


def register(sub: Any) -> None:
    """Add the ``allocate`` parser to ``sub`` (the parent parser's sub-parsers action)."""
    p = sub.add_parser("allocate", help=HELP["allocate"])
    p.add_argument(
        "--angles",
        nargs=3,
        type=arguments.finite_float,
        required=True,
        metavar="DEG",
        help="theta_x theta_y theta_z [deg]",
    )
    p.add_argument(
        "--torque", nargs=3, type=float, required=True, metavar="NM", help="Tx Ty Tz about C, base frame [N m]"
    )
    objectives = [o.value for o in Objective]
    p.add_argument(
        "--objective",
        default="min_norm",
        choices=objectives,
        metavar="NAME",
        help=f"allocation objective: {', '.join(objectives)} (default min_norm)",
    )
    p.add_argument(
        "--preload", type=float, default=None, help="minimum push of every leg [N] (default 100 for 'preload')"
    )
    p.add_argument(
        "--solver", default="nullspace", help="'nullspace' (exact, default) or a QP backend, e.g. qpsolvers:daqp"
    )
    p.add_argument(
        "--failed",
        type=leg_number,
        nargs="+",
        default=None,
        metavar="LEG",
        help=f"failed actuators, removed (zero force): {LEG_HELP}",
    )
    p.add_argument("--supply", type=float, default=7.0, help="supply pressure [MPa] (default 7)")
    p.add_argument("--tank", type=float, default=0.2, help="tank pressure [MPa] (default 0.2)")
    p.add_argument("--bore", type=float, default=25.0, help="bore diameter [mm] (default 25)")
    p.add_argument("--rod", type=float, default=12.0, help="rod diameter [mm] (default 12)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cyl = HydraulicCylinder(
        bore_diameter=args.bore * 1e-3,
        rod_diameter=args.rod * 1e-3,
        supply_pressure=args.supply * 1e6,
        tank_pressure=args.tank * 1e6,
    )
    failed = None if args.failed is None else [library_leg(n) for n in args.failed]
    spec = AllocationSpec(actuators=cyl, objective=args.objective, preload=args.preload, failed=failed)
    alloc = ForceAllocator(spec=spec, solver=args.solver)
    res = alloc.solve(np.radians(args.angles), np.array(args.torque))
    print(f"angles [deg]        {format_vector(args.angles, 3)}")
    arguments.print_pose_warnings(alloc.robot, np.radians(args.angles))
    print(f"torque [N m]        {format_vector(args.torque, 3)}")
    if args.failed:
        print(f"failed legs         {', '.join(map(str, args.failed))} (numbered 1..4)")
    print(f"objective / solver  {alloc.objective.value} / {res.solver}   status: {res.status.value}")
    print(
        f"forces [N]          {format_vector(res.forces, 2)}   (push > 0; bounds [{-cyl.max_pull_force:.1f}, "
        f"{cyl.max_push_force:.1f}])"
    )
    print(f"internal force [N]  {res.internal_force:.2f}   along n = {format_vector(res.null_vector, 4)}")
    print(f"margin [N]          {res.margin:.2f}   min force [N] {res.min_force:.2f}")
    print(f"torque error [N m]  {format_vector(res.torque_error, 6)}")
    if np.all(np.isfinite(res.forces)):
        pA, pB = alloc.chamber_pressures(res.forces)
        print(f"piston side [MPa]   {format_vector(pA / 1e6, 3)}")
        print(f"rod side [MPa]      {format_vector(pB / 1e6, 3)}")
    if res.near_singular:
        print("warning: the remaining three-leg structure is near singular")
    return 0 if res.torque_produced else 1
