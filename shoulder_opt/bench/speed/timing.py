"""Shared pieces of the speed benchmarks: timing loops, the report header, result files.

Every speed benchmark measures the library against an external peer in the same run and reports
ratios: the machines are shared and noisy, absolute times drift.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shoulder_opt.bench.env import header, machine_info
from shoulder_opt.kinematics import HydraulicShoulder

__all__ = [
    "SpeedReport",
    "best_of",
    "header_lines",
    "native_output_silenced",
    "per_call_times",
    "us",
    "write_benchmark_report",
    "write_report",
]


@dataclass(frozen=True)
class SpeedReport:
    """What a speed benchmark measured and wrote.

    Attributes:
        name: file stem of the report (``"kinematics"``, ``"kinematics_quick"``, ...).
        data: everything measured (the JSON file's content).
        ratios: the headline ratios against the external peers (peer time / library time,
            except where the key says otherwise), measured in the same run.
        files: the Markdown and JSON files written.
    """

    name: str
    data: dict[str, Any]
    ratios: dict[str, float]
    files: tuple[Path, ...]


@contextmanager
def native_output_silenced() -> Iterator[None]:
    """Send file descriptors 1 and 2 to the null device for the block.

    For the external peers the benchmarks call directly (``qpsolvers.solve_qp``): HiGHS prints
    its banner from C whenever a ``Highs`` object is made, whatever ``verbose`` says. Wrap
    whole timing loops, not single calls (two ``dup2`` per block).
    """
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


def random_poses(n: int, seed: int) -> tuple[HydraulicShoulder, np.ndarray, np.random.Generator]:
    """A warmed-up default robot, ``n`` uniform ZYX poses in its workspace (n, 3) [rad] and the
    generator that drew them (for further draws)."""
    robot = HydraulicShoulder()
    robot.warm_up()
    rng = np.random.default_rng(seed)
    lim = robot.geometry.workspace_limit
    return robot, rng.uniform(-lim, lim, (n, 3)), rng


def per_call_times(fn: Callable[..., Any], args_list: Sequence[tuple], repeat: int = 1) -> np.ndarray:
    """Wall time of each call ``fn(*args)`` [s]. Shape (len(args_list) * repeat,)."""
    out = []
    clock = time.perf_counter
    for _ in range(repeat):
        for args in args_list:
            t0 = clock()
            fn(*args)
            out.append(clock() - t0)
    return np.asarray(out)


def best_of(fn: Callable[[], Any], repeat: int = 5) -> float:
    """Smallest wall time of ``repeat`` calls of ``fn()`` [s] (for batch timings)."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def header_lines(title: str, info: dict | None = None) -> list[str]:
    """Markdown title and machine description (``info`` from :func:`machine_info`, default now)."""
    return [f"# {title}", "", *header(info or machine_info()), ""]


def write_report(out_dir: Path, name: str, lines: Sequence[str], data: dict, ratios: dict[str, float]) -> SpeedReport:
    """Write ``out_dir/<name>.md`` (``lines``) and ``out_dir/<name>.json`` (``data``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / f"{name}.md", out / f"{name}.json"
    md.write_text("\n".join(lines) + "\n")
    js.write_text(json.dumps(data, indent=2, default=float) + "\n")
    return SpeedReport(name, data, dict(ratios), (md, js))


def write_benchmark_report(
    out_dir: Path,
    name: str,
    quick: bool,
    title: str,
    body: Sequence[str],
    data: dict[str, Any],
    ratios: dict[str, float],
) -> SpeedReport:
    """:func:`write_report` of one speed benchmark: file stem ``name`` (``<name>_quick`` with
    ``quick``), the Markdown ``title`` and this machine's description followed by ``body``; the
    JSON is ``data`` with the description under ``"info"``."""
    stem = f"{name}_quick" if quick else name
    info = machine_info()
    return write_report(out_dir, stem, [*header_lines(title, info), *body], {"info": info, **data}, ratios)


def us(seconds: float) -> str:
    """``seconds`` formatted in microseconds."""
    return f"{seconds * 1e6:.1f} us"
