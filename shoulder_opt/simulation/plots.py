"""PNG plots of a :class:`SimulationResult` (matplotlib, Agg backend; degrees in the labels)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from shoulder_opt._plotting import pyplot
from shoulder_opt.simulation.result import SimulationResult


def plot_result(res: SimulationResult, out: str | Path) -> list[Path]:
    """Write angles vs reference, leg lengths with stroke, leg rates with bounds, forces and the
    step-time histogram into ``out``; return the file paths."""
    plt = pyplot()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t = res.times
    paths = []

    def save(fig: Any, name: str) -> None:
        p = out / name
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for i, c in enumerate("xyz"):
        ax[0].plot(t, np.degrees(res.angles[:, i]), f"C{i}", label=f"theta_{c}")
        ax[0].plot(t, np.degrees(res.reference[:, i]), f"C{i}--", lw=0.8)
    lim = np.degrees(res.workspace_limit)
    ax[0].axhline(lim, color="k", lw=0.5)
    ax[0].axhline(-lim, color="k", lw=0.5)
    ax[0].set_ylabel("angle [deg] (dashed: reference)")
    ax[0].legend(loc="upper right")
    ax[1].semilogy(t, np.maximum(np.degrees(res.tracking_error), 1e-6))
    ax[1].set_ylabel("tracking error [deg]")
    ax[1].set_xlabel("time [s]")
    save(fig, "angles.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, res.lengths)
    for v in res.stroke:
        ax.axhline(v, color="k", ls="--", lw=0.8)
    ax.set(xlabel="time [s]", ylabel="leg length [m]", title="leg lengths (dashed: stroke limits)")
    save(fig, "lengths.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, res.leg_rates)
    lo, hi = res.leg_rate_bounds
    ax.axhline(lo.min(), color="k", ls="--", lw=0.8)
    ax.axhline(hi.max(), color="k", ls="--", lw=0.8)
    ax.set(xlabel="time [s]", ylabel="leg rate [m/s]", title="realised leg rates (dashed: valve bounds)")
    save(fig, "leg_rates.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    if res.forces is not None:
        ax.plot(t, res.forces)
        ax.set(ylabel="force [N]", title="allocated leg forces")
    else:
        ax.text(0.5, 0.5, "no force allocator", ha="center", transform=ax.transAxes)
    ax.set_xlabel("time [s]")
    save(fig, "forces.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.hist(res.step_time * 1e3, bins=50, label="whole step")
    ax.hist(res.mpc_time * 1e3, bins=50, alpha=0.6, label="MPC")
    ax.set(xlabel="time [ms]", ylabel="samples", title="control step time")
    ax.legend()
    save(fig, "step_time.png")
    return paths
