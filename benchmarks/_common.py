"""Shared helpers of the benchmark scripts: timing, machine description, result files.

Every benchmark measures the library against its peer in the same run and reports ratios: the
machines are shared and noisy, absolute times drift.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))


def machine_info() -> dict:
    """Machine, Python and library versions, for the top of every report."""
    versions = {}
    for pkg in ("numpy", "scipy", "casadi", "qpsolvers", "osqp", "proxsuite", "clarabel", "daqp", "piqp",
                "quadprog", "highspy"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or "unknown"
    return {
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "machine": f"{platform.machine()}, {cpu}, {os.cpu_count()} logical cores",
        "python": platform.python_version(),
        "versions": versions,
    }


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
    v = ", ".join(f"{k} {val}" for k, val in info["versions"].items())
    return [
        f"# {title}",
        "",
        f"- date: {info['date']}",
        f"- machine: {info['machine']}",
        f"- python {info['python']}; {v}",
        "",
    ]


def write_results(name: str, lines: list[str], data: dict) -> tuple[Path, Path]:
    """Write ``benchmarks/results/<name>.md`` and ``<name>.json``."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    md, js = RESULTS / f"{name}.md", RESULTS / f"{name}.json"
    md.write_text("\n".join(lines) + "\n")
    js.write_text(json.dumps(data, indent=2, default=float) + "\n")
    return md, js


def us(seconds: float) -> str:
    return f"{seconds * 1e6:.1f} us"
