"""``shoulder-opt track``: closed-loop trajectory tracking with the MPC, summary and plots."""

from __future__ import annotations

import argparse
import inspect
import math
from pathlib import Path
from typing import Any

from shoulder_opt.cli import arguments, physical
from shoulder_opt.cli.commands import HELP
from shoulder_opt.cli.legs import LEG_HELP, leg_number, library_leg
from shoulder_opt.errors import ControlError
from shoulder_opt.kinematics import HydraulicShoulder
from shoulder_opt.mpc import NonlinearMPC, TrackingMPC, TrackingProblem
from shoulder_opt.simulation import SENSOR_FAULTS, ClosedLoopSimulation, LegFailure, SensorFault
from shoulder_opt.simulation.physical import SETTLE_TIME, run_physical
from shoulder_opt.simulation.plots import plot_result
from shoulder_opt.trajectories import (
    ConeTrajectory,
    FigureEightTrajectory,
    SampledTrajectory,
    book_trajectory,
)


def register(subparsers: Any) -> None:
    """Add the ``track`` parser to ``subparsers`` (the parent parser's sub-parsers action)."""
    p = subparsers.add_parser("track", help=HELP["track"])
    p.add_argument(
        "--trajectory",
        default="figure8",
        metavar="NAME",
        help="figure8 | cone | book | csv:PATH (CSV: t [s], theta_x, theta_y, theta_z [rad]) (default figure8)",
    )
    p.add_argument(
        "--amplitude",
        type=arguments.float_in(0.0, unit="deg"),
        default=20.0,
        help="figure8/cone amplitude [deg] (default 20)",
    )
    p.add_argument("--period", type=arguments.finite_float, default=4.0, help="figure8/cone period [s] (default 4)")
    p.add_argument(
        "--controller",
        choices=("qp", "nmpc"),
        default="qp",
        help="qp: QP-based linear MPC (default); nmpc: CasADi nonlinear MPC",
    )
    p.add_argument("--solver", default=None, metavar="NAME", help="QP backend (default osqp) or ipopt/fatrop for nmpc")
    p.add_argument(
        "--fallback-solver",
        default=None,
        metavar="NAME",
        help="QP backend that re-solves a QP the --solver does not solve (e.g. qpsolvers:daqp)",
    )
    p.add_argument(
        "--max-iter",
        type=int,
        default=None,
        metavar="K",
        help="iteration limit of --solver (e.g. 400 with a fallback solver, for a bounded step time)",
    )
    p.add_argument(
        "--relinearisations",
        type=int,
        default=0,
        metavar="R",
        help="QP MPC: re-linearise and re-solve up to R times a sample whose plan, rolled out exactly, "
        "exceeds a limit (default 0: real-time iteration; docs/mpc.md)",
    )
    p.add_argument("--horizon", type=int, default=20, help="MPC horizon N (default 20)")
    p.add_argument("--dt", type=float, default=0.01, help="sample time [s] (default 0.01)")
    p.add_argument("--duration", type=float, default=4.0, help="simulated time [s] (default 4)")
    p.add_argument(
        "--noise",
        type=arguments.float_in(0.0, 1.0, "m"),
        default=0.0,
        metavar="SIGMA",
        help="length-sensor noise std [m] in [0, 1] (default 0)",
    )
    p.add_argument("--leg-rate-limit", type=float, default=None, metavar="V", help="leg-rate bound [m/s]")
    p.add_argument(
        "--fail-leg",
        type=leg_number,
        default=None,
        metavar="LEG",
        help=f"leg that fails at --fail-time ({LEG_HELP}; default none)",
    )
    p.add_argument(
        "--fail-mode",
        choices=("limp", "stuck"),
        default="limp",
        help=(
            "limp: the failed leg is passive and follows the platform; stuck: it is locked at its length (default limp)"
        ),
    )
    p.add_argument("--fail-time", type=float, default=1.0, help="failure time [s] (default 1)")
    p.add_argument("--allow-outside", action="store_true", help="accept a reference leaving the workspace (clipped)")
    p.add_argument("--seed", type=arguments.seed, default=0, help="random seed of the sensor noise (default 0)")
    arguments.add_output_directory(p, "write PNG plots there (default: no plots)")
    p.add_argument(
        "--json",
        type=arguments.output_file,
        default=None,
        metavar="PATH",
        help="write the summary as JSON there (keys name their units: tracking_rms_deg, ...; legs counted from 0)",
    )
    add_estimator_options(p)
    physical.add_arguments(p)
    p.set_defaults(func=run)
    arguments.remember_defaults(p, {*KINEMATIC_ONLY, *MUJOCO_ONLY, *NEEDS, *MPC_OPTIONS, *PERIODIC_ONLY})


#: options of the kinematic plant alone (dest -> flag): refused with ``--plant mujoco``
KINEMATIC_ONLY = {
    "controller": "--controller", "fallback_solver": "--fallback-solver", "max_iter": "--max-iter",
    "relinearisations": "--relinearisations",
    "leg_rate_limit": "--leg-rate-limit", "fail_leg": "--fail-leg", "fail_mode": "--fail-mode",
    "estimator": "--estimator", "sensor_fault": "--sensor-fault", "sensor_fault_leg": "--sensor-fault-leg",
    "sensor_fault_size": "--sensor-fault-size", "sensor_fault_time": "--sensor-fault-time",
}  # fmt: skip
#: options of the MuJoCo plant alone (dest -> flag): refused with the kinematic plant
MUJOCO_ONLY = {
    "payload": "--payload", "payload_height": "--payload-height", "mount": "--mount",
    "leg_control": "--leg-control", "pressure_noise": "--pressure-noise", "actuator_fault": "--actuator-fault",
    "fault_leg": "--fault-leg", "fault_reaction": "--fault-reaction",
}  # fmt: skip
#: the cascade's options: refused with ``--plant mujoco --leg-control independent`` (no MPC there)
MPC_OPTIONS = {"solver": "--solver", "horizon": "--horizon", "dt": "--dt", "fault_reaction": "--fault-reaction"}
#: options that mean something only beside another one: dest -> (flag, the dests of which one is needed)
NEEDS = {
    "fail_mode": ("--fail-mode", ("fail_leg",)),
    "fail_time": ("--fail-time", ("fail_leg", "actuator_fault")),
    "sensor_fault_leg": ("--sensor-fault-leg", ("sensor_fault",)),
    "sensor_fault_size": ("--sensor-fault-size", ("sensor_fault",)),
    "sensor_fault_time": ("--sensor-fault-time", ("sensor_fault",)),
    "fault_leg": ("--fault-leg", ("actuator_fault",)),
    "fault_reaction": ("--fault-reaction", ("actuator_fault",)),
}
#: the sensor faults that have no ``--sensor-fault-size`` (:class:`SensorFault`: ``size`` unused)
SIZELESS_SENSOR_FAULTS = ("stuck", "dropout")
#: options of the periodic references alone (dest -> flag): refused with ``book`` and ``csv:PATH``
PERIODIC_ONLY = {"amplitude": "--amplitude", "period": "--period"}
_FLAGS = {**KINEMATIC_ONLY, **MUJOCO_ONLY, "fail_leg": "--fail-leg", "actuator_fault": "--actuator-fault"}


def check_options(args: argparse.Namespace) -> None:
    """ControlError for an option given (set to other than its default) where it would be ignored:
    an option of the other plant, or one that needs another option that is not given."""
    mujoco = args.plant == "mujoco"
    other = KINEMATIC_ONLY if mujoco else MUJOCO_ONLY
    plant = "the kinematic plant (--plant kinematic)" if mujoco else "--plant mujoco"
    arguments.refuse_given(
        args, other, f"used only by {plant}, not by --plant {args.plant} (or change --plant)", ControlError
    )
    if mujoco and args.leg_control == "independent":
        arguments.refuse_given(
            args,
            MPC_OPTIONS,
            "options of the allocation cascade (its MPC, its fault reaction), not of the independent servos "
            "(--leg-control)",
            ControlError,
        )
    if args.trajectory not in ("figure8", "cone"):
        arguments.refuse_given(
            args, PERIODIC_ONLY, f"used only by --trajectory figure8 and cone, not by {args.trajectory}", ControlError
        )
    if args.trajectory in ("figure8", "cone"):
        check_period(args)
    if args.sensor_fault in SIZELESS_SENSOR_FAULTS:
        arguments.refuse_given(
            args,
            {"sensor_fault_size": "--sensor-fault-size"},
            f"unused by --sensor-fault {args.sensor_fault} (only bias, drift and spikes have a size)",
            ControlError,
        )
    if mujoco:
        check_mujoco_duration(args.duration)
    for dest, (flag, needed) in NEEDS.items():
        usable = [d for d in needed if d not in other]  # the ones of this plant
        if arguments.given(args, dest) and not any(getattr(args, d) is not None for d in usable):
            names = " or ".join(_FLAGS[d] for d in usable)
            raise ControlError(f"{flag} is used only with {names} (--plant {args.plant}): give it or drop {flag}")
    faults = [("--fail-time", args.fail_time, (args.fail_leg if not mujoco else args.actuator_fault) is not None)]
    if not mujoco:
        faults.append(("--sensor-fault-time", args.sensor_fault_time, args.sensor_fault is not None))
    for flag, when, used in faults:
        if used and math.isfinite(args.duration) and when >= args.duration:
            raise ControlError(
                f"{flag} {when:g} s is not within the run (--duration {args.duration:g} s): the fault would never act"
            )


def _control_dt() -> float:
    """The physical loop's control period [s] (``run_physical``'s, which ``track`` does not change)."""
    return float(inspect.signature(run_physical).parameters["control_dt"].default)


def check_mujoco_duration(duration: float) -> None:
    """ControlError for a ``--duration`` too short for the physical loop's summary, whose metrics
    are taken after the first SETTLE_TIME (it failed only after the whole run)."""
    dt = _control_dt()
    shortest = SETTLE_TIME + dt  # the run's last sample, at floor(duration / dt - 1) * dt, must reach it
    if math.isfinite(duration) and duration + 1e-9 < shortest:  # inf and NaN: the library refuses them
        raise ControlError(
            f"--duration {duration:g} s: with --plant mujoco it must exceed {SETTLE_TIME:g} s (the summary's "
            f"metrics are taken after the first {SETTLE_TIME:g} s; at least {shortest:g} s)"
        )


def check_period(args: argparse.Namespace) -> None:
    """ControlError for a ``--period`` not longer than two sample times: sampled at ``--dt`` (the
    MPC's; the servos' control period with ``--leg-control independent``), such a reference aliases
    (a period of dt or a divisor of it puts every sample on the reference's zero: RMS 0.000 deg)."""
    if args.plant == "mujoco" and args.leg_control == "independent":
        dt, name = _control_dt(), "the servos' control period"
    else:
        dt, name = args.dt, "--dt"
    if not (math.isfinite(dt) and dt > 0):
        return  # the MPC refuses it, naming dt
    if not args.period > 2 * dt:
        raise ControlError(
            f"--period {args.period:g} s must be longer than 2 * {name} ({dt:g} s) = {2 * dt:g} s: "
            f"sampled every {dt:g} s, a faster reference aliases (give a longer --period"
            + (" or a shorter --dt)" if name == "--dt" else ")")
        )


def add_estimator_options(p: argparse.ArgumentParser) -> None:
    """The ``--estimator`` and ``--sensor-fault*`` options of ``track``."""
    p.add_argument(
        "--estimator",
        choices=("lsq", "filter"),
        default="lsq",
        help="lsq: per-sample least squares (OrientationEstimator, default); filter: the SO(3) filter "
        "(OrientationFilter)",
    )
    p.add_argument(
        "--sensor-fault",
        choices=SENSOR_FAULTS,
        default=None,
        help="inject a length-sensor fault at --sensor-fault-time (default none)",
    )
    p.add_argument(
        "--sensor-fault-leg",
        type=leg_number,
        default=1,
        metavar="I",
        help=f"leg of the sensor fault ({LEG_HELP}; default 1)",
    )
    p.add_argument(
        "--sensor-fault-size",
        type=float,
        default=0.005,
        metavar="M",
        help="bias / spike size [m], drift rate [m/s] (default 0.005; unused by stuck and dropout)",
    )
    p.add_argument("--sensor-fault-time", type=float, default=1.0, metavar="S", help="fault onset [s] (default 1)")


def sensor_fault_from_args(args: argparse.Namespace) -> SensorFault | None:
    """The :class:`SensorFault` of the ``--sensor-fault*`` options, or None."""
    if args.sensor_fault is None:
        return None
    if not (math.isfinite(args.sensor_fault_time) and args.sensor_fault_time >= 0):
        raise ControlError(f"--sensor-fault-time must be a finite time >= 0 [s], got {args.sensor_fault_time}")
    if not math.isfinite(args.sensor_fault_size):
        raise ControlError(f"--sensor-fault-size must be finite [m], got {args.sensor_fault_size}")
    return SensorFault(
        args.sensor_fault, library_leg(args.sensor_fault_leg), args.sensor_fault_size, args.sensor_fault_time
    )


def make_trajectory(name: str, amplitude_deg: float, period: float, allow_outside: bool = False) -> Any:
    """The reference trajectory ``name`` (figure8, cone, book or csv:PATH); amplitude [deg], period [s]."""
    lim = None if allow_outside else math.pi / 6
    try:
        if name == "figure8":
            return FigureEightTrajectory(math.radians(amplitude_deg), period, workspace_limit=lim)
        if name == "cone":
            return ConeTrajectory(math.radians(amplitude_deg), period, ramp=min(1.0, period / 2), workspace_limit=lim)
        if name == "book":
            return book_trajectory(workspace_limit=lim)
        if name.startswith("csv:"):
            return SampledTrajectory.from_csv(name[4:], workspace_limit=lim)
    except ControlError as exc:  # the library's advice in the CLI's words
        advice = "(pass workspace_limit=None to allow it and let the controller clip)"
        if advice not in str(exc):
            raise
        raise ControlError(str(exc).replace(advice, "(--allow-outside accepts it; the controller clips)")) from exc
    raise ControlError(f"--trajectory must be figure8, cone, book or csv:PATH, got {name!r}")


def run(args: argparse.Namespace) -> int:
    robot = HydraulicShoulder()
    check_options(args)
    traj = make_trajectory(args.trajectory, args.amplitude, args.period, args.allow_outside)
    if args.plant == "mujoco":
        return physical.run(args, traj)
    problem = TrackingProblem(
        horizon=args.horizon, dt=args.dt, leg_rate_limit=args.leg_rate_limit, relinearisations=args.relinearisations
    )
    ctl: TrackingMPC | NonlinearMPC
    if args.controller == "qp":
        settings = None if args.max_iter is None else {"max_iter": args.max_iter}
        ctl = TrackingMPC(
            robot, problem, solver=args.solver or "osqp", fallback_solver=args.fallback_solver, solver_settings=settings
        )
    else:
        if args.fallback_solver is not None or args.max_iter is not None or args.relinearisations:
            raise ControlError(
                "--fallback-solver, --max-iter and --relinearisations are for the QP MPC (--controller qp)"
            )
        ctl = NonlinearMPC(robot, problem, solver=args.solver or "ipopt")
    failure = None if args.fail_leg is None else LegFailure(library_leg(args.fail_leg), args.fail_mode, args.fail_time)
    sensor_fault = sensor_fault_from_args(args)
    sim = ClosedLoopSimulation(
        robot,
        traj,
        ctl,
        noise=args.noise,
        failure=failure,
        seed=args.seed,
        estimator=args.estimator,
        sensor_fault=sensor_fault,
    )
    res = sim.run(args.duration)
    lo, hi = res.leg_rate_bounds
    print(
        f"shoulder-opt track: {args.trajectory}, {args.controller} MPC, horizon {args.horizon}, dt "
        f"{args.dt * 1e3:g} ms, "
        f"noise {args.noise * 1e6:g} um, leg-rate bounds [{lo.min():.3f}, {hi.max():.3f}] m/s"
        + (f", leg {args.fail_leg} (of 1..4) {args.fail_mode} at {args.fail_time:g} s" if failure else "")
        + f", estimator {args.estimator}"
        + (
            f", sensor fault {args.sensor_fault} on leg {args.sensor_fault_leg} (of 1..4) at "
            f"{args.sensor_fault_time:g} s"
            if sensor_fault
            else ""
        )
    )
    print(res.format_summary())
    if args.json:
        arguments.write_json(res.json_summary(), args.json, ControlError)
        print(f"summary: {args.json}")
    if args.out:
        paths = plot_result(res, Path(args.out))
        print("plots: " + ", ".join(str(p) for p in paths))
    return 0
