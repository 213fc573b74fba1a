"""Sub-command ``bench``: every benchmark from one place.

QP solver sets (generated from the library, seeded, saved in the versioned problem-set format,
run over every installed backend, cold and warm): ``allocation``, ``mpc``, ``diffik``, and the
external yardstick ``maros`` (shared Maros-Meszaros subset, cold). Speed benchmarks (the library
against external peers, ratios measured in the same run; modules of ``shoulder_opt.bench.speed``):
``kinematics``, ``fk``, ``allocation-speed``, ``loop``, ``qp-layer``, ``estimation``. ``all`` runs everything, one
benchmark after the other (never in parallel). Every set writes into ``--out``; ``--quick`` runs
write ``<name>_quick.*`` files.
"""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path
from typing import Any

from shoulder_opt.bench import SETTINGS, run_benchmark
from shoulder_opt.bench.env import default_out_dir, default_problem_dir, header
from shoulder_opt.bench.report import headline, read_csv
from shoulder_opt.bench.runner import SolveRecord
from shoulder_opt.bench.sets import get_problem_set
from shoulder_opt.bench.speed import SPEED_SETS
from shoulder_opt.cli import arguments
from shoulder_opt.cli.commands import HELP
from shoulder_opt.errors import InputError
from shoulder_opt.qp import available_solvers

QP_SETS = ("allocation", "mpc", "diffik", "maros")
ALL_SETS = (*QP_SETS, *SPEED_SETS)
QP_SETTINGS = tuple(SETTINGS)
QUICK_SETTINGS = ("default", "mid_accuracy")


def register(sub: Any) -> None:
    """Add the ``bench`` parser to ``sub`` (the parent parser's sub-parsers action)."""
    p = sub.add_parser(
        "bench",
        help=HELP["bench"],
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        choices=(*ALL_SETS, "all"),
        metavar="NAME",
        help=f"benchmark to run, repeatable: {', '.join(ALL_SETS)} or all (default mpc)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="smoke run: a small subset, two settings, fewer samples (under a minute per set)",
    )
    arguments.add_output_directory(
        p, "results directory for every set (default benchmarks/results of the checkout, else out/bench)"
    )
    p.add_argument("--solvers", nargs="+", metavar="NAME", help="QP sets: backends (default: every installed one)")
    p.add_argument(
        "--settings",
        nargs="+",
        choices=QP_SETTINGS,
        metavar="NAME",
        help=f"QP sets: accuracy settings {', '.join(QP_SETTINGS)} (default all four; --quick: "
        f"{', '.join(QUICK_SETTINGS)})",
    )
    p.add_argument(
        "--time-limit",
        type=float,
        default=0.2,
        metavar="S",
        help="QP sets: limit per solve [s] (default 0.2: 1000x a good solve of these QPs; slower is a "
        "failure for a controller)",
    )
    p.add_argument(
        "--problem-dir",
        default=None,
        metavar="DIR",
        help="QP sets: where generated problem sets are saved (default: OUT/problemsets with --out, else "
        "benchmarks/problemsets of the checkout, else out/problemsets)",
    )
    p.add_argument(
        "--regenerate", action="store_true", help="QP sets: generate the problem sets again even when saved ones exist"
    )
    p.add_argument(
        "--update",
        action="store_true",
        help="QP sets: re-run only --solvers (and --settings) and merge them into the set's report and "
        "every-solve CSV already in --out (the other solvers' rows are kept; same time limit)",
    )
    p.add_argument("--no-progress", action="store_true", help="QP sets: no progress bar")
    p.set_defaults(func=run)
    arguments.remember_defaults(p, ("solvers", "settings", "time_limit", "regenerate", "problem_dir"))


def run(args: argparse.Namespace) -> int:
    sets = args.sets or ["mpc"]
    if "all" in sets:
        sets = list(ALL_SETS)
    if not args.time_limit > 0:
        raise InputError(f"--time-limit must be > 0 [s], got {args.time_limit}")
    speed = [name for name in sets if name not in QP_SETS]
    if args.update and speed:
        raise InputError(
            f"--update merges re-run solvers into a QP set's report ({', '.join(QP_SETS)}); "
            f"{', '.join(speed)} {'is a speed benchmark' if len(speed) == 1 else 'are speed benchmarks'}: run it whole"
        )
    if args.update and not args.solvers:
        raise InputError("--update re-runs the solvers named by --solvers: name them")
    qp_options = {"solvers": "--solvers", "settings": "--settings", "time_limit": "--time-limit"}
    qp_options |= {"regenerate": "--regenerate", "problem_dir": "--problem-dir"}
    qp_only = [flag for dest, flag in qp_options.items() if arguments.given(args, dest)]
    if qp_only and not any(name in QP_SETS for name in sets):
        many = len(qp_only) > 1
        raise InputError(
            f"{' and '.join(qp_only)} {'apply' if many else 'applies'} to the QP sets ({', '.join(QP_SETS)}); "
            f"{', '.join(sets)} {'take' if len(sets) > 1 else 'takes'} none: drop {'them' if many else 'it'}"
        )
    out = Path(args.out) if args.out else default_out_dir()
    if args.problem_dir:
        problem_dir = Path(args.problem_dir)
    else:  # with --out nothing is written outside it (the generated sets are a cache: saved beside)
        problem_dir = out / "problemsets" if args.out else default_problem_dir()
    t_all = time.perf_counter()
    for name in sets:
        t0 = time.perf_counter()
        print(f"== bench {name}{' (quick)' if args.quick else ''}", flush=True)
        if name in QP_SETS:
            _run_qp_set(name, args, out, problem_dir)
        else:
            report = SPEED_SETS[name](out, args.quick)
            print("ratios against the peers (same run):")
            for key, value in report.ratios.items():
                print(f"  {key}: {value:.3g}")
            print("wrote " + ", ".join(str(p) for p in report.files))
        print(f"== bench {name}: {time.perf_counter() - t0:.1f} s", flush=True)
    print(f"all done in {time.perf_counter() - t_all:.1f} s; results in {out}")
    return 0


def _run_qp_set(name: str, args: argparse.Namespace, out: Path, problem_dir: Path) -> None:
    installed = available_solvers()
    solvers = args.solvers or installed
    unknown = [s for s in solvers if s not in installed]
    if unknown:
        raise InputError(f"unknown or uninstalled solvers {unknown}; installed: {installed}")
    pset, set_dir = get_problem_set(name, quick=args.quick, directory=problem_dir, regenerate=args.regenerate)
    settings = args.settings or list(QUICK_SETTINGS if args.quick else QP_SETTINGS)
    modes = ("cold",) if name == "maros" else ("cold", "warm")
    lines = header()
    previous: list[SolveRecord] = []
    if args.update:
        earlier, previous = _earlier_run(out, pset.name, args.time_limit, solvers, settings)
        lines += [
            f"- updated (`bench --update`): {', '.join(solvers)} at {', '.join(settings)} re-run at this date; "
            "every other row is from the earlier report:",
            *("  " + line for line in earlier),
        ]
    res = run_benchmark(
        pset,
        solvers,
        settings=settings,
        modes=modes,
        time_limit=args.time_limit,
        out_dir=out,
        header_lines=lines,
        progress=not args.no_progress,
        set_dir=set_dir,
        report_name=pset.name,
        previous=previous,
    )  # "<set>_quick" for quick runs
    for line in headline(res.summary):
        print(line)
    print("wrote " + ", ".join(str(p) for p in res.files))


_UPDATED = re.compile(r"- updated \(`bench --update`\): (.+) at (.+) re-run at this date; ")


def _earlier_run(
    out: Path, stem: str, time_limit: float, solvers: list[str], settings: list[str]
) -> tuple[list[str], list[SolveRecord]]:
    """The header lines and the records of the report ``<stem>.md`` / ``<stem>.csv.gz`` in ``out``
    (``--update``); its time limit must be ``time_limit`` [s] (the runtimes charged to failures).

    When the earlier report was itself an update whose solvers and settings are all among
    ``solvers`` and ``settings``, none of its own rows survives this run: its header gives way to the
    one it kept (so repeated updates of the same rows do not nest)."""
    md, csv_path = out / f"{stem}.md", out / f"{stem}.csv.gz"
    if not (md.is_file() and csv_path.is_file()):
        raise InputError(f"--update needs the earlier run's {md.name} and {csv_path.name} in {out}: run the whole set")
    text = md.read_text()
    found = re.search(r"time limit ([0-9.eE+-]+) s per solve", text)
    if found is None or float(found.group(1)) != time_limit:
        earlier = "not stated" if found is None else f"{found.group(1)} s"
        raise InputError(
            f"--update merges runs with one time limit: {md.name}'s is {earlier}, this run's {time_limit:g} s"
        )
    head: list[str] = []  # the list under the title: date, machine, versions (and earlier updates)
    for line in text.splitlines()[1:]:
        if line.startswith(("- ", "  ")):
            head.append(line)
        elif line.strip():
            break
    while len(head) > 3 and (match := _UPDATED.match(head[3])) is not None:
        rerun, at = match.group(1).split(", "), match.group(2).split(", ")
        if not (set(rerun) <= set(solvers) and set(at) <= set(settings)):
            break
        head = [line[2:] for line in head[4:] if line.startswith("  ")]
    return head, read_csv(csv_path)
