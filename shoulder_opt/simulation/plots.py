"""PNG plots of a :class:`SimulationResult` (matplotlib, Agg backend; degrees in the labels)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from shoulder_opt._plotting import pyplot
from shoulder_opt.simulation.result import SimulationResult


def plot_result(res: SimulationResult, out: str | Path) -> list[Path]:
    """Write angles vs reference, leg lengths with stroke, leg rates with bounds, forces, the
    step-time histogram and (when the estimator reports them) its innovations and the sensor-fault
    timeline into ``out``; return the file paths."""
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
    if res.innovations is not None or any(res.estimator_status):
        save(estimator_figure(plt, res), "estimator.png")
    return paths


def estimator_figure(plt: Any, res: SimulationResult) -> Any:
    """Estimate error, innovations per leg (when recorded) and the fault timeline: the leg the
    estimator attributes a fault to and its status, with the injected fault's onset."""
    t = res.times
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    ax[0].semilogy(t, np.maximum(np.degrees(res.estimate_error), 1e-6))
    ax[0].set_ylabel("estimate error [deg]")
    if res.innovations is not None:
        for i in range(4):
            ax[1].plot(t, res.innovations[:, i] * 1e3, f"C{i}", lw=0.8, label=f"leg {i + 1}")
        ax[1].legend(loc="upper right", ncol=4)
    ax[1].set_ylabel("innovation [mm]")
    statuses = sorted({s for s in res.estimator_status if s})
    code = {s: j for j, s in enumerate(statuses)}
    y = np.array([code.get(s, -1) for s in res.estimator_status], dtype=float)
    ax[2].plot(t, y, "k.", ms=2, label="status")
    ax[2].set_yticks(range(len(statuses)), statuses)
    if res.estimator_faulty_leg is not None:
        legs = np.where(res.estimator_faulty_leg >= 0, res.estimator_faulty_leg + 1.0, np.nan)
        twin = ax[2].twinx()
        twin.plot(t, legs, "C3.", ms=3)
        twin.set_ylim(0.5, 4.5)
        twin.set_yticks([1, 2, 3, 4])
        twin.set_ylabel("faulty leg (1..4, red)")
    f = res.sensor_fault
    if f is not None:
        for a in ax:
            a.axvline(f.time, color="C3", ls="--", lw=0.8)
        ax[0].set_title(f"sensor fault {f.kind} on leg {f.leg + 1} at {f.time:g} s (dashed)")
    ax[2].set_xlabel("time [s]")
    return fig
