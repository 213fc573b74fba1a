"""The machine and library versions, for the top of every benchmark report; where results go."""

from __future__ import annotations

import os
import platform
import time
from importlib import metadata
from pathlib import Path

PACKAGES = (
    "shoulder_opt",
    "numpy",
    "scipy",
    "casadi",
    "qpsolvers",
    "osqp",
    "proxsuite",
    "clarabel",
    "daqp",
    "piqp",
    "quadprog",
    "highspy",
)


def machine_info() -> dict:
    """Date, CPU, core count, Python and the versions of the numerical packages installed."""
    versions = {}
    for pkg in PACKAGES:
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or "unknown CPU"
    return {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": f"{platform.machine()}, {cpu}, {os.cpu_count()} logical cores",
        "python": platform.python_version(),
        "versions": versions,
    }


def header(info: dict | None = None) -> list[str]:
    """Markdown lines describing ``info`` (default: this machine now)."""
    info = info or machine_info()
    v = ", ".join(f"{k} {val}" for k, val in info["versions"].items())
    return [f"- date: {info['date']}", f"- machine: {info['machine']}", f"- python {info['python']}; {v}"]


def checkout_root() -> Path | None:
    """The source checkout in use: the current directory or the one holding this package, when it
    has both ``shoulder_opt/`` and ``benchmarks/``; None for an installed package run elsewhere."""
    for base in (Path.cwd(), Path(__file__).resolve().parents[2]):
        if (base / "benchmarks").is_dir() and (base / "shoulder_opt" / "__init__.py").is_file():
            return base
    return None


def default_out_dir() -> Path:
    """``benchmarks/results`` of the checkout in use, else ``out/bench``."""
    root = checkout_root()
    return root / "benchmarks" / "results" if root is not None else Path("out/bench")


def default_problem_dir() -> Path:
    """``benchmarks/problemsets`` of the checkout in use, else ``out/problemsets``."""
    root = checkout_root()
    return root / "benchmarks" / "problemsets" if root is not None else Path("out/problemsets")
