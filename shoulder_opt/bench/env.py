"""The machine and library versions, for the top of every benchmark report."""

from __future__ import annotations

import os
import platform
import time
from importlib import metadata

PACKAGES = ("shoulder_opt", "numpy", "scipy", "casadi", "qpsolvers", "osqp", "proxsuite", "clarabel", "daqp", "piqp",
            "quadprog", "highspy")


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
