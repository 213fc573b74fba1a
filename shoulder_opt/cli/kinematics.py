"""Sub-commands ``ik``, ``fk``, ``jacobian`` and ``workspace``. Angles in degrees on the command line."""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from shoulder_opt.cli import arguments
from shoulder_opt.cli.arguments import format_vector
from shoulder_opt.cli.commands import HELP
from shoulder_opt.cli.estimation import NOISE_STUDY, run_fk_lsq
from shoulder_opt.errors import InputError, KinematicsError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.kinematics.workspace import plot_workspace_map, workspace_map


def register(sub: Any) -> None:
    """Add the ``ik``, ``fk``, ``jacobian`` and ``workspace`` parsers to ``sub``."""
    p = sub.add_parser("ik", help=HELP["ik"])
    p.add_argument(
        "angles", nargs=3, type=arguments.finite_float, metavar="ANGLE", help="theta_x theta_y theta_z [deg]"
    )
    p.set_defaults(func=run_ik)

    p = sub.add_parser("fk", help=HELP["fk"])
    p.add_argument("lengths", nargs="*", type=float, metavar="LENGTH", help="l1 l2 l3 l4 [m]")
    p.add_argument(
        "--tol", type=float, default=1e-6, help="residual bound for a valid closed-form branch [m] (default 1e-6)"
    )
    p.add_argument("--lsq", action="store_true", help="least squares on all four lengths instead of the closed form")
    p.add_argument("--sigma", type=float, default=None, help="length noise std for the least-squares covariance [m]")
    p.add_argument(
        "--noise",
        type=float,
        default=None,
        metavar="SIGMA",
        help="noise study: lengths of --pose plus noise of std SIGMA [m]; closed form vs least squares errors",
    )
    p.add_argument(
        "--pose",
        nargs=3,
        type=arguments.finite_float,
        metavar="DEG",
        help="true pose for --noise: theta_x theta_y theta_z [deg]",
    )
    p.add_argument(
        "--samples", type=arguments.sample_count, default=1000, help="noisy samples for --noise (default 1000)"
    )
    p.add_argument("--seed", type=arguments.seed, default=0, help="random seed for --noise (default 0)")
    p.set_defaults(func=run_fk)
    arguments.remember_defaults(p, (*NOISE_STUDY, "sigma", "tol"))

    p = sub.add_parser("jacobian", help=HELP["jacobian"])
    p.add_argument(
        "angles", nargs=3, type=arguments.finite_float, metavar="ANGLE", help="theta_x theta_y theta_z [deg]"
    )
    p.set_defaults(func=run_jacobian)

    p = sub.add_parser("workspace", help=HELP["workspace"])
    p.add_argument("--resolution", type=int, default=41, help="grid points per angle (default 41)")
    p.add_argument(
        "--out",
        type=arguments.png_file,
        default="out/workspace.png",
        help="PNG path; .png is appended to a name without a suffix (default out/workspace.png)",
    )
    p.add_argument("--no-plot", action="store_true", help="skip the PNG")
    p.set_defaults(func=run_workspace)
    arguments.remember_defaults(p, ("out",))


def run_ik(args: argparse.Namespace) -> int:
    robot = HydraulicShoulder()
    angles = np.radians(args.angles)
    l = robot.inverse_kinematics(angles)
    print(f"angles [deg]  {format_vector(args.angles, 3)}")
    print(f"lengths [m]   {format_vector(l)}")
    arguments.print_pose_warnings(robot, angles, l)
    return 0


def run_fk(args: argparse.Namespace) -> int:
    robot = HydraulicShoulder()
    if args.noise is None and len(args.lengths) != 4:
        raise InputError(f"fk needs four leg lengths l1 l2 l3 l4 [m], got {len(args.lengths)} value(s)")
    if args.noise is not None or args.lsq:
        arguments.refuse_given(
            args, {"tol": "--tol"}, "the closed form's branch bound, unused by --lsq and --noise", InputError
        )
        args.lengths = args.lengths or None
        return run_fk_lsq(args, robot)
    arguments.refuse_given(
        args, {"sigma": "--sigma"}, "used only by the least squares (--lsq), for its covariance", InputError
    )
    arguments.refuse_given(args, NOISE_STUDY, "used only by the noise study (--noise SIGMA)", InputError)
    try:
        res = robot.forward_kinematics(args.lengths, tol=args.tol)
    except KinematicsError as exc:  # the library's names in the CLI's words
        raise KinematicsError(_cli_words(str(exc))) from exc
    print(f"lengths [m]        {format_vector(args.lengths)}")
    print(
        f"best angles [deg]  {format_vector(np.degrees(res.angles), 6)}  residual {res.residual:.3e} m"
        f"  {'inside' if res.in_workspace else 'OUTSIDE'} the workspace"
    )
    print(f"{len(res.candidates)} branch(es) fit all four lengths within {args.tol:g} m:")
    for cand, r in zip(res.candidates, res.candidate_residuals, strict=False):
        inside = robot.in_workspace(cand)
        print(f"  {format_vector(np.degrees(cand), 4)} deg  residual {r:.3e} m  {'workspace' if inside else 'outside'}")
    return 0


#: the library's names in the closed form's errors -> the ``fk`` options
_FK_WORDS = {
    "raise tol or use forward_kinematics_lsq": "raise --tol or use --lsq",
    "more than tol = ": "more than --tol ",
    "within tol = ": "within --tol ",
}


def _cli_words(message: str) -> str:
    for library, cli in _FK_WORDS.items():
        message = message.replace(library, cli)
    return message


def run_jacobian(args: argparse.Namespace) -> int:
    robot = HydraulicShoulder()
    angles = np.radians(args.angles)
    J = robot.jacobian(angles)
    c = robot.conditioning(angles)
    print(f"angles [deg] {format_vector(args.angles, 3)}")
    arguments.print_pose_warnings(robot, angles)
    print("J [m/rad] (ldot = J omega, omega in the base frame):")
    for row in J:
        print("  " + "  ".join(f"{v:+.6f}" for v in row))
    print(f"minor determinants DM1..DM4 [m^3/rad^3] {format_vector(robot.minor_determinants(angles), 8)}")
    print(f"null vector of J^T (internal forces)    {format_vector(robot.null_vector(angles), 6)}")
    print(
        f"sigma_min {float(c.sigma_min):.6f} m/rad  sigma_max {float(c.sigma_max):.6f} m/rad  "
        f"det(J^T J) {float(c.det_JtJ):.4e}  condition number {float(c.condition_number):.3f}"
    )
    return 0


def run_workspace(args: argparse.Namespace) -> int:
    if args.no_plot:
        arguments.refuse_given(args, {"out": "--out"}, "the PNG's path, and --no-plot writes none", InputError)
    robot = HydraulicShoulder()
    g = robot.geometry
    t0 = time.perf_counter()
    wmap = workspace_map(robot, resolution=args.resolution)
    elapsed = time.perf_counter() - t0
    n = args.resolution**3
    lim = np.degrees(g.workspace_limit)
    print(
        f"Hydraulic Shoulder workspace map: |theta_x|, |theta_y|, |theta_z| <= {lim:.1f} deg, "
        f"{args.resolution}^3 = {n} poses in {elapsed * 1e3:.0f} ms"
    )
    print(f"geometry: lb={g.lb} m, lp={g.lp} m, ld={g.ld} m, lk={g.lk} m, alpha={np.degrees(g.alpha):.1f} deg")
    s = wmap.summary()
    print(f"{'measure':<28}{'min':>14}{'max':>14}")
    for name in ("lengths_min", "lengths_max", "sigma_min", "condition_number", "det_JtJ", "DM1", "DM2", "DM3", "DM4"):
        lo, hi = s[name]
        print(f"{name:<28}{lo:>14.5g}{hi:>14.5g}")
    inv = 1.0 / wmap.values["condition_number"]
    print(
        f"sigma_min/sigma_max ranges over [{inv.min():.3f}, {inv.max():.3f}]: the four-leg shoulder has "
        f"{'no singularity' if inv.min() > 1e-6 else 'a SINGULARITY'} in the workspace"
    )
    for i in range(4):
        dm = wmap.values[f"DM{i + 1}"]
        scale = np.abs(dm).max()
        near = np.abs(dm) <= 1e-9 * scale
        if near.any():
            tz = np.degrees(wmap.axis[np.unique(np.nonzero(near)[2])])
            print(
                f"DM{i + 1} = 0 (three legs without leg {i + 1} singular) at theta_z = {np.round(tz, 1).tolist()} deg"
            )
    strokes = (wmap.values["lengths_min"].min() >= g.stroke_min) and (wmap.values["lengths_max"].max() <= g.stroke_max)
    print(f"leg lengths within the stroke [{g.stroke_min}, {g.stroke_max}] m everywhere: {strokes}")
    if not args.no_plot:
        path = plot_workspace_map(wmap, args.out)
        print(f"wrote {path}")
    return 0
