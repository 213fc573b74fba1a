"""Shared helpers of the benchmark scripts: timing, machine description, result files.

Every benchmark measures the library against its peer in the same run and reports ratios: the
machines are shared and noisy, absolute times drift.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))

from shoulder_opt.bench.env import header, machine_info  # noqa: E402  (after the path set-up)

__all__ = ["ROOT", "RESULTS", "machine_info", "header_lines", "per_call_times", "best_of", "write_results", "us"]


def per_call_times(fn, args_list, repeat: int = 1) -> np.ndarray:
    """Wall time of each call ``fn(*args)`` [s], one entry per element of ``args_list`` x repeat."""
    out = []
    clock = time.perf_counter
    for _ in range(repeat):
        for args in args_list:
            t0 = clock()
            fn(*args)
            out.append(clock() - t0)
    return np.asarray(out)


def best_of(fn, repeat: int = 5) -> float:
    """Smallest wall time of ``repeat`` calls of ``fn()`` [s] (for batch timings)."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def header_lines(title: str, info: dict) -> list[str]:
    return [f"# {title}", "", *header(info), ""]


def write_results(name: str, lines: list[str], data: dict) -> tuple[Path, Path]:
    """Write ``benchmarks/results/<name>.md`` and ``<name>.json``."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    md, js = RESULTS / f"{name}.md", RESULTS / f"{name}.json"
    md.write_text("\n".join(lines) + "\n")
    js.write_text(json.dumps(data, indent=2, default=float) + "\n")
    return md, js


def us(seconds: float) -> str:
    return f"{seconds * 1e6:.1f} us"
