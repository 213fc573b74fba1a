"""``shoulder-opt design``: multi-objective search (NSGA-II) over the geometry (lb, lp, ld, lk, alpha)
and the cylinder (bore, rod); writes the Pareto front as ``pareto.csv`` and plots that place the
default geometry on it. Every population is evaluated on a local Dask cluster by default, on a
running scheduler with ``--scheduler``, or in this process with ``--serial``."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from shoulder_opt.cli import arguments
from shoulder_opt.cli.commands import HELP
from shoulder_opt.studies.design import DEFAULT_OBJECTIVES, OBJECTIVES, optimise_design, write_design_outputs
from shoulder_opt.studies.errors import StudyError
from shoulder_opt.studies.metrics import MetricSettings


def register(subparsers: Any) -> None:
    """Add the ``design`` parser to ``subparsers``."""
    p = subparsers.add_parser("design", help=HELP["design"], description=__doc__)
    p.add_argument(
        "--objectives",
        default=",".join(DEFAULT_OBJECTIVES),
        metavar="A,B,...",
        help=f"comma-separated, two or more of: {', '.join(OBJECTIVES)} (default {','.join(DEFAULT_OBJECTIVES)})",
    )
    p.add_argument("--budget", type=int, default=2000, metavar="N", help="designs evaluated in all (default 2000)")
    p.add_argument("--population", type=int, default=40, metavar="P", help="NSGA-II population (default 40)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the search (default 0)")
    p.add_argument(
        "--resolution", type=int, default=9, metavar="R", help="workspace grid points per angle (default 9: 729 poses)"
    )
    p.add_argument(
        "--min-torque", type=float, default=20.0, metavar="T", help="torque every pose must hold in every direction "
        "[N m] (default 20)"
    )  # fmt: skip
    p.add_argument(
        "--preload", type=float, default=100.0, help="preload of the preload-fraction metric [N] (default 100)"
    )
    p.add_argument("--payload", type=float, default=2.0, metavar="KG", help="payload 0.30 m above C [kg] (default 2)")
    p.add_argument(
        "--clearance", type=float, default=0.02, metavar="M", help="required leg-to-leg distance [m] (default 0.02)"
    )
    arguments.add_output_directory(p, "output directory (default out/design)", default="out/design")
    p.add_argument(
        "--scheduler", default=None, metavar="ADDR", help="running Dask scheduler, e.g. tcp://host:8786 (default local)"
    )
    p.add_argument("--workers", type=int, default=None, metavar="N", help="local cluster size (default one per core)")
    p.add_argument("--serial", action="store_true", help="evaluate in this process, without Dask")
    p.set_defaults(func=run)


def _row_text(r: dict) -> str:
    return (
        f"lb {r['lb'] * 1e3:.1f} mm, lp {r['lp'] * 1e3:.1f} mm, ld {r['ld'] * 1e3:.1f} mm, lk {r['lk'] * 1e3:.1f} mm, "
        f"alpha {math.degrees(r['alpha']):.1f} deg, bore {r['bore'] * 1e3:.1f} mm, rod {r['rod'] * 1e3:.1f} mm: "
        f"three-leg margin {r['three_leg_margin_worst']:.4f}, conditioning {r['conditioning_worst']:.4f}, "
        f"torque capacity {r['torque_capacity']:.1f} N m, preload fraction {r['preload_fraction']:.3f}"
    )


def run(args: argparse.Namespace) -> int:
    objectives = [o.strip() for o in args.objectives.split(",") if o.strip()]
    settings = MetricSettings(
        resolution=args.resolution, preload=args.preload, payload_mass=args.payload, clearance=args.clearance
    )
    arguments.check_cluster_options(args, StudyError)
    res = optimise_design(
        objectives,
        budget=args.budget,
        settings=settings,
        min_torque_capacity=args.min_torque,
        population=args.population,
        seed=args.seed,
        scheduler=args.scheduler,
        n_workers=args.workers,
        serial=args.serial,
    )
    paths = write_design_outputs(res, Path(args.out))
    feas = sum(r["feasible"] for r in res.evaluations)
    print(
        f"shoulder-opt design: {len(res.evaluations)} designs evaluated, {feas} feasible, {len(res.pareto)} on the "
        f"Pareto front of {', '.join(res.objectives)}"
    )
    d = res.default
    print(f"default: {_row_text(d)}; {'dominated' if d['dominated'] else 'not dominated'} by the front")
    w = res.fault_tolerant()
    if w is None:
        print("no feasible design with a three-leg margin >= 0.01 and conditioning >= the default's was found")
    else:
        print(f"single-fault tolerant, conditioning >= default: {_row_text(w)}")
    print("wrote: " + ", ".join(str(p) for p in paths))
    return 0
