"""``shoulder-opt estimate``: least-squares pose from four leg lengths, with a noise study.

    shoulder-opt estimate --lengths 0.2876 0.2876 0.2876 0.2876 [--lsq] [--sigma S]
    shoulder-opt estimate --noise 1e-4 --pose 10 -5 20 [--samples 1000 --seed 0]

Angles are printed in degrees. :func:`run_fk_lsq` is the entry point the ``fk`` command can
call for its ``--lsq`` / ``--noise`` options (same ``args`` attribute names).
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from shoulder_opt import so3
from shoulder_opt.cli import arguments
from shoulder_opt.cli.commands import HELP
from shoulder_opt.errors import InputError, ShoulderOptError
from shoulder_opt.kinematics import BatchLeastSquaresResult
from shoulder_opt.kinematics.robot import HydraulicShoulder


def register(subparsers: Any) -> None:
    """Add the ``estimate`` parser to ``subparsers`` (the parent parser's sub-parsers action)."""
    p = subparsers.add_parser("estimate", help=HELP["estimate"])
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options ``run_fk_lsq`` reads (the ``fk`` command may add the ones it lacks)."""
    p.add_argument("--lengths", nargs=4, type=float, metavar="L", help="measured leg lengths l1..l4 [m]")
    p.add_argument("--lsq", action="store_true", help="least squares on all four lengths (default for estimate)")
    p.add_argument("--sigma", type=float, default=None, help="length noise std for the covariance [m]")
    p.add_argument(
        "--noise", type=float, default=None, metavar="SIGMA", help="simulate noisy lengths of std SIGMA [m] at --pose"
    )
    p.add_argument(
        "--pose", nargs=3, type=arguments.finite_float, metavar=("TX", "TY", "TZ"), help="true pose for --noise [deg]"
    )
    p.add_argument(
        "--samples", type=arguments.sample_count, default=1000, help="noisy samples for --noise (default 1000)"
    )
    p.add_argument("--seed", type=arguments.seed, default=0, help="random seed for --noise (default 0)")
    arguments.remember_defaults(p, (*NOISE_STUDY, "sigma"))


#: the options of the noise study alone (dest -> flag)
NOISE_STUDY = {"pose": "--pose", "samples": "--samples", "seed": "--seed"}


def run(args: argparse.Namespace) -> int:
    return run_fk_lsq(args)


def run_fk_lsq(args: argparse.Namespace, robot: HydraulicShoulder | None = None) -> int:
    """Print the least-squares estimate for ``args.lengths`` or, with ``args.noise``, the error
    statistics of closed form and least squares against the true ``args.pose`` [deg]."""
    robot = robot or HydraulicShoulder()
    noise = getattr(args, "noise", None)
    if noise is not None:
        if getattr(args, "lengths", None) is not None:
            raise InputError("the noise study (--noise) simulates its lengths at --pose: drop the measured lengths")
        arguments.refuse_given(
            args, {"sigma": "--sigma"}, "the noise study's covariance uses --noise as the length std", InputError
        )
        return _noise_study(robot, args)
    if getattr(args, "lengths", None) is None:
        raise InputError("give --lengths l1 l2 l3 l4 [m], or --noise SIGMA --pose tx ty tz [deg]")
    arguments.refuse_given(args, NOISE_STUDY, "used only by the noise study (--noise SIGMA)", InputError)
    sigma = getattr(args, "sigma", None)
    res = robot.forward_kinematics_lsq(np.array(args.lengths), sigma=sigma)
    deg = np.rad2deg(res.angles)
    print(f"angles [deg]: {deg[0]:.6f} {deg[1]:.6f} {deg[2]:.6f}")
    print(f"residual [m]: {res.residual:.3e}   parity [m]: {res.parity:.3e}")
    print(f"iterations: {res.iterations}   converged: {res.converged}")
    if res.angle_covariance is not None:
        sd = np.rad2deg(np.sqrt(np.diag(res.angle_covariance)))
        print(f"std [deg]: {sd[0]:.4f} {sd[1]:.4f} {sd[2]:.4f}")
    arguments.print_pose_warnings(robot, res.angles, args.lengths, residual=float(res.residual), sigma=sigma)
    return 0 if res.converged else 1


def _noise_study(robot: HydraulicShoulder, args: argparse.Namespace) -> int:
    sigma = float(args.noise)
    if not np.isfinite(sigma) or sigma < 0:
        raise InputError(f"--noise must be a length std >= 0 [m], got {sigma}")
    if args.pose is None:
        raise InputError("--noise needs --pose tx ty tz [deg]")
    if args.samples < 1:
        raise InputError(f"--samples must be >= 1, got {args.samples}")
    a = np.deg2rad(np.array(args.pose))
    if not robot.in_workspace(a):
        raise InputError(
            f"--pose {args.pose} deg is outside the workspace "
            f"|theta| <= {np.rad2deg(robot.geometry.workspace_limit):g} deg"
        )
    rng = np.random.default_rng(args.seed)
    L = robot.inverse_kinematics(a) + sigma * rng.standard_normal((args.samples, 4))
    lsq = robot.forward_kinematics_lsq(L, sigma=sigma if sigma > 0 else None)
    if not isinstance(lsq, BatchLeastSquaresResult):
        raise ShoulderOptError(f"forward_kinematics_lsq of {args.samples} length samples did not return a batch")
    cf = robot.forward_kinematics_batch(L, tol=1.0, on_failure="mask")
    e_lsq = np.rad2deg(np.abs(lsq.angles - a))
    e_cf = np.rad2deg(np.abs(cf.angles[cf.valid] - a))
    print(
        f"true pose [deg]: {args.pose[0]:g} {args.pose[1]:g} {args.pose[2]:g}   "
        f"noise std: {sigma:g} m   samples: {args.samples}"
    )
    print(
        f"closed form:   mean |error| [deg] {_fmt(e_cf.mean(0))}   "
        f"max {e_cf.max() if e_cf.size else float('nan'):.4g}   failures {int((~cf.valid).sum())}"
    )
    print(
        f"least squares: mean |error| [deg] {_fmt(e_lsq.mean(0))}   max {e_lsq.max():.4g}   "
        f"not converged {int((~lsq.converged).sum())}"
    )
    if sigma > 0:
        if lsq.covariance is None:
            raise ShoulderOptError("forward_kinematics_lsq with sigma > 0 returned no covariance")
        E = np.linalg.inv(so3.euler_rate_matrix(a))
        pred = np.rad2deg(np.sqrt(np.diag(E @ lsq.covariance.mean(0) @ E.T)))
        print(f"least squares: std [deg] measured {_fmt(np.rad2deg(lsq.angles.std(0)))}   predicted {_fmt(pred)}")
    return 0


def _fmt(v: Any) -> str:
    return " ".join(f"{x:.4g}" for x in np.atleast_1d(v))
