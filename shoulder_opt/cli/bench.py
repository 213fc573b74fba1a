"""Sub-command ``bench``: every benchmark from one place.

QP solver sets (generated from the library, seeded, saved in the versioned problem-set format,
run over every installed backend, cold and warm): ``allocation``, ``mpc``, ``diffik``, and the
external yardstick ``maros`` (shared Maros-Meszaros subset, cold). Speed benchmarks of the earlier
issues (scripts in ``benchmarks/`` of a checkout): ``kinematics``, ``fk``, ``allocation-speed``,
``loop``, ``qp-layer``. ``all`` runs everything, one benchmark after the other (never in parallel).
"""

from __future__ import annotations

import argparse
import runpy
import sys
import time
from pathlib import Path

from shoulder_opt.errors import InputError

QP_SETS = ("allocation", "mpc", "diffik", "maros")
SCRIPTS = {
    "kinematics": "kinematics.py",
    "fk": "forward_kinematics.py",
    "allocation-speed": "allocation.py",
    "loop": "control_loop.py",
    "qp-layer": "qp_layer.py",
}


def register(sub) -> None:
    p = sub.add_parser("bench", help="run the benchmarks (QP solver sets and speed benchmarks)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--set", dest="sets", action="append", choices=(*QP_SETS, *SCRIPTS, "all"),
                   help="benchmark to run (repeatable; default mpc)")
    p.add_argument("--quick", action="store_true", help="small subset, two settings (a smoke run, under a minute per set)")
    p.add_argument("--solvers", nargs="+", help="QP backends (default: every installed one)")
    p.add_argument("--settings", nargs="+", help="accuracy settings (default: all four; --quick: default, mid_accuracy)")
    p.add_argument("--time-limit", type=float, default=0.2,
                   help="per solve [s] (default 0.2: 1000x a good solve of these QPs; slower is a failure for a controller)")
    p.add_argument("--out", default=None, help="results directory (default benchmarks/results of the checkout, else out/bench)")
    p.add_argument("--problem-dir", default=None, help="where generated problem sets are saved (default benchmarks/problemsets)")
    p.add_argument("--regenerate", action="store_true", help="generate the problem sets again even when saved ones exist")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _checkout_benchmarks() -> Path | None:
    for base in (Path.cwd(), Path(__file__).resolve().parents[2]):
        if (base / "benchmarks" / "_common.py").is_file():
            return base / "benchmarks"
    return None


def run(args: argparse.Namespace) -> int:
    sets = args.sets or ["mpc"]
    if "all" in sets:
        sets = [*QP_SETS, *SCRIPTS]
    bench_dir = _checkout_benchmarks()
    out = Path(args.out) if args.out else (bench_dir / "results" if bench_dir else Path("out/bench"))
    problem_dir = Path(args.problem_dir) if args.problem_dir else (bench_dir / "problemsets" if bench_dir else Path("out/problemsets"))
    t_all = time.perf_counter()
    for name in sets:
        t0 = time.perf_counter()
        print(f"== bench {name}{' (quick)' if args.quick else ''}", flush=True)
        if name in QP_SETS:
            _run_qp_set(name, args, out, problem_dir)
        else:
            if bench_dir is None:
                raise InputError(f"benchmark {name!r} is a script in benchmarks/ of a source checkout: run from the checkout")
            script = bench_dir / SCRIPTS[name]
            if not script.is_file():
                raise InputError(f"benchmark script {script} is missing")
            argv = [str(script)] + (["--quick"] if args.quick else [])
            old_argv, old_path = sys.argv, list(sys.path)
            sys.argv = argv
            sys.path.insert(0, str(bench_dir))  # the scripts import their shared helpers (_common)
            try:
                runpy.run_path(str(script), run_name="__main__")
            finally:
                sys.argv, sys.path[:] = old_argv, old_path
        print(f"== bench {name}: {time.perf_counter() - t0:.1f} s", flush=True)
    print(f"all done in {time.perf_counter() - t_all:.1f} s; results in {out}")
    return 0


def _run_qp_set(name: str, args, out: Path, problem_dir: Path) -> None:
    from shoulder_opt.bench import run_benchmark
    from shoulder_opt.bench.sets import get_problem_set
    from shoulder_opt.qp import available_solvers

    pset, set_dir = get_problem_set(name, quick=args.quick, directory=problem_dir, regenerate=args.regenerate)
    solvers = args.solvers or available_solvers()
    unknown = [s for s in solvers if s not in available_solvers()]
    if unknown:
        raise InputError(f"unknown or uninstalled solvers {unknown}; installed: {available_solvers()}")
    settings = args.settings or (["default", "mid_accuracy"] if args.quick else ["default", "low_accuracy", "mid_accuracy", "high_accuracy"])
    modes = ("cold",) if name == "maros" else ("cold", "warm")
    from shoulder_opt.bench.env import header

    stem = pset.name  # "<set>_quick" for quick runs
    res = run_benchmark(pset, solvers, settings=settings, modes=modes, time_limit=args.time_limit, out_dir=out,
                        header_lines=header(), progress=not args.no_progress, set_dir=set_dir, report_name=stem)
    from shoulder_opt.bench.report import headline

    for line in headline(res.summary):
        print(line)
    print("wrote " + ", ".join(str(p) for p in res.files))
