"""``shoulder-opt campaign run SPEC.toml`` / ``shoulder-opt campaign report DIR``: Monte-Carlo
campaigns of seeded closed-loop runs (spec format: docs/studies.md), on a local Dask cluster by
default or on a running scheduler (``--scheduler tcp://host:8786``), results in a Parquet dataset."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from shoulder_opt.cli import arguments
from shoulder_opt.cli.commands import HELP
from shoulder_opt.studies.campaign import run_campaign
from shoulder_opt.studies.errors import CampaignError
from shoulder_opt.studies.report import campaign_report
from shoulder_opt.studies.spec import load_spec


def register(subparsers: Any) -> None:
    """Add the ``campaign`` parser (sub-commands ``run`` and ``report``) to ``subparsers``."""
    p = subparsers.add_parser("campaign", help=HELP["campaign"], description=__doc__)
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    r = sub.add_parser("run", help="run (or resume) the campaign of a TOML spec", description=__doc__)
    r.add_argument("spec", metavar="SPEC.toml", help="campaign spec (TOML; see docs/studies.md)")
    arguments.add_output_directory(r, "campaign directory (default out/campaign/<name>); rerun to resume")
    r.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDR",
        help="address of a running Dask scheduler, e.g. tcp://host:8786 (default: a local cluster)",
    )
    r.add_argument(
        "--workers", type=int, default=None, metavar="N", help="local cluster size (default one worker per core)"
    )
    r.add_argument("--serial", action="store_true", help="run in this process, without Dask")
    r.add_argument("--retries", type=int, default=2, help="extra attempts of a task that raised (default 2)")
    r.add_argument(
        "--chunk-size",
        type=int,
        default=None,
        metavar="K",
        help="tasks per Dask task (default: about 8 chunks per worker, at most 50 tasks each)",
    )
    r.add_argument("--max-tasks", type=int, default=None, metavar="K", help="run at most K unfinished tasks now")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--no-report", action="store_true", help="do not write the report at the end")
    r.set_defaults(func=run)
    rep = sub.add_parser("report", help="write report.md and plots from a campaign directory", description=__doc__)
    rep.add_argument("dir", metavar="DIR", help="campaign directory (holds results/)")
    rep.set_defaults(func=report)


def run(args: argparse.Namespace) -> int:
    spec = load_spec(args.spec)  # validated before anything runs
    arguments.check_cluster_options(args, CampaignError)
    out = Path(args.out) if args.out else Path("out") / "campaign" / spec.name
    res = run_campaign(
        spec,
        out,
        scheduler=args.scheduler,
        n_workers=args.workers,
        serial=args.serial,
        chunk_size=args.chunk_size,
        retries=args.retries,
        progress=not args.no_progress,
        max_tasks=args.max_tasks,
    )
    where = "serial" if args.serial else (args.scheduler or "local cluster")
    print(
        f"shoulder-opt campaign: {spec.name}: {res.tasks} tasks, {res.skipped} already done, {res.ran} run now "
        f"on {res.workers} worker(s) ({where}) in {res.wall_s:.1f} s; results in {out / 'results'}"
    )
    if res.failed:
        first = next(iter(res.failed.values()))
        print(f"{len(res.failed)} task(s) failed on every retry (rerun to try again); first: {first}")
    if not args.no_report and (res.ran or res.skipped):
        print("report: " + ", ".join(str(p) for p in campaign_report(out)[:1]))
    return 1 if res.failed else 0


def report(args: argparse.Namespace) -> int:
    out = Path(args.dir)
    if not out.is_dir():
        raise CampaignError(f"no campaign directory {str(out)!r}")
    paths = campaign_report(out)
    print("shoulder-opt campaign report: " + ", ".join(str(p) for p in paths))
    return 0
