"""The sub-commands of ``shoulder-opt``: the module of :mod:`shoulder_opt.cli` that registers each and
its one-line help (light: ``--help`` and ``--version`` import nothing else)."""

from __future__ import annotations

#: sub-command -> module of :mod:`shoulder_opt.cli` that registers it, in ``--help`` order
MODULE = {
    "ik": "kinematics",
    "fk": "kinematics",
    "jacobian": "kinematics",
    "workspace": "kinematics",
    "estimate": "estimation",
    "allocate": "allocation",
    "track": "track",
    "bench": "bench",
    "campaign": "campaign",
    "design": "design",
    "compile": "compilation",
}
#: sub-command -> one-line help
HELP = {
    "ik": "leg lengths [m] at ZYX angles [deg]",
    "fk": "forward kinematics for four leg lengths [m]: closed form (every branch), "
    "--lsq least squares, --noise SIGMA --pose ... a noise study",
    "jacobian": "4x3 Jacobian, minor determinants and conditioning at ZYX angles [deg]",
    "workspace": "singularity map over the workspace: prints min/max, writes a PNG",
    "estimate": "least-squares forward kinematics and its accuracy under length noise",
    "allocate": "actuator forces [N] for a platform torque [N m] at ZYX angles [deg]",
    "track": "closed-loop trajectory tracking with the MPC (summary + PNG plots)",
    "bench": "run the benchmarks (QP solver sets and speed benchmarks)",
    "campaign": "Monte-Carlo campaign of closed-loop runs from a TOML spec (run / report), on Dask",
    "design": "multi-objective geometry and cylinder search (NSGA-II, on Dask): Pareto front CSV + plots",
    "compile": "compile every numba kernel now, in parallel processes (first use after an install)",
}
