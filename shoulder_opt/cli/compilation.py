"""``shoulder-opt compile``: compile every numba kernel of the library now, in parallel processes
(a fresh install pays it once; later processes load the kernels from the disk cache)."""

from __future__ import annotations

import argparse
import time
from typing import Any

from shoulder_opt.cli.commands import HELP
from shoulder_opt.compilation import GROUPS, cache_is_warm, compile_kernels
from shoulder_opt.errors import InputError


def register(subparsers: Any) -> None:
    """Add the ``compile`` parser to ``subparsers``."""
    p = subparsers.add_parser("compile", help=HELP["compile"], description=__doc__)
    p.add_argument(
        "--jobs", type=int, default=None, metavar="N", help="processes compiling at once (default one per core)"
    )
    p.add_argument(
        "--groups",
        default=",".join(GROUPS),
        metavar="A,B,...",
        help=f"comma-separated kernel groups (default all: {','.join(GROUPS)})",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Compile (or load) the kernels of ``--groups`` in ``--jobs`` processes; print each group's time."""
    groups = [g.strip() for g in args.groups.split(",") if g.strip()]
    if args.jobs is not None and args.jobs < 1:
        raise InputError(f"--jobs must be >= 1, got {args.jobs}")
    warm = cache_is_warm()
    t0 = time.perf_counter()
    times = compile_kernels(jobs=args.jobs, groups=groups)
    print(f"shoulder-opt compile: {len(times)} kernel groups in {time.perf_counter() - t0:.1f} s "
          f"({'loaded from the cache' if warm else 'compiled where the cache missed them'})")  # fmt: skip
    for name in groups:
        print(f"  {name:12s} {times[name]:7.1f} s")
    return 0
