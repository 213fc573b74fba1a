"""Report of a campaign from its Parquet dataset: ``report.md`` with summary tables, and plots
(tracking error versus noise and payload, fault-detection delays, step times)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from shoulder_opt._plotting import pyplot, save_figure
from shoulder_opt.studies.campaign import read_results
from shoulder_opt.studies.spec import PARAMETERS

__all__ = ["campaign_report"]


def _table(df: Any, by: str) -> str:
    g = df.groupby(by)
    lines = [
        f"| {by} | tasks | errors | RMS error mean [deg] | max error max [deg] | MPC not ok |",
        "|---|---|---|---|---|---|",
    ]
    for key, sub in g:
        ok = sub[sub["status"] == "ok"]
        rms = ok["rms_error_deg"].mean() if len(ok) else math.nan
        mx = ok["max_error_deg"].max() if len(ok) else math.nan
        lines.append(
            f"| {key} | {len(sub)} | {int((sub['status'] != 'ok').sum())} | {rms:.4f} | {mx:.4f} | "
            f"{int(ok['mpc_not_ok'].sum())} |"
        )
    return "\n".join(lines)


def campaign_report(out: str | Path) -> list[Path]:
    """Write ``OUT/report.md`` and ``OUT/plots/*.png`` from ``OUT/results``; returns the paths.

    Raises:
        CampaignError: no results in ``OUT``.
    """
    out = Path(out)
    df = read_results(out)
    meta_path = out / "campaign.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    varied = [v for v in meta.get("varied", []) if v in PARAMETERS and df[v].nunique() > 1]
    plots = out / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    plt = pyplot()
    paths: list[Path] = []
    ok = df[df["status"] == "ok"]

    # tracking error versus noise (one line per payload), or versus the first varied number
    xcol = "noise" if "noise" in varied else next((v for v in varied if PARAMETERS[v].kind is not str), None)
    if xcol is not None and len(ok):
        fig, ax = plt.subplots(figsize=(6.4, 4.4), layout="constrained")
        groups = ok.groupby("payload_mass") if "payload_mass" in varied else [(None, ok)]
        for key, sub in groups:
            m = sub.groupby(xcol)["rms_error_deg"].agg(["mean", "max"])
            label = "all tasks" if key is None else f"payload {key:g} kg"
            ax.plot(m.index, m["mean"], "o-", label=f"{label}: mean")
            ax.plot(m.index, m["max"], "x--", color=ax.lines[-1].get_color(), alpha=0.6, label=f"{label}: max")
        ax.set_xlabel(f"{xcol} [{'m' if xcol == 'noise' else PARAMETERS[xcol].help.split('[')[-1].rstrip(']')}]")
        ax.set_ylabel("RMS tracking error [deg]")
        ax.set_title(f"tracking error versus {xcol}")
        ax.legend(fontsize=7)
        p = plots / f"error_vs_{xcol}.png"
        paths.append(save_figure(fig, p))

    sensor = ok[ok["fault"].str.startswith("sensor_")]
    detected = sensor["detection_delay_s"].dropna()
    if len(sensor):
        fig, ax = plt.subplots(figsize=(6.4, 4.4), layout="constrained")
        for i, (kind, sub) in enumerate(sensor.groupby("fault")):
            d = sub["detection_delay_s"].dropna()
            if len(d):
                ax.hist(d, bins=min(30, max(5, len(d) // 3)), color=f"C{i}", alpha=0.6, label=f"{kind} ({len(d)})")
        ax.set_xlabel("fault onset to isolation of the faulty sensor [s]")
        ax.set_ylabel("tasks")
        ax.set_title(f"sensor-fault isolation: {len(detected)} of {len(sensor)} isolated within the run")
        if len(detected):
            ax.legend(fontsize=8)
        p = plots / "detection_delay.png"
        paths.append(save_figure(fig, p))

    if len(ok):
        fig, ax = plt.subplots(figsize=(6.4, 4.4), layout="constrained")
        ax.hist(ok["step_ms_median"], bins=30, alpha=0.7, label="median per task")
        ax.hist(ok["step_ms_p99"], bins=30, alpha=0.7, label="99th percentile per task")
        ax.set_xscale("log")
        ax.set_xlabel("control step time (estimate + MPC + allocation) [ms]")
        ax.set_ylabel("tasks")
        ax.legend(fontsize=8)
        p = plots / "step_time.png"
        paths.append(save_figure(fig, p))

    lines = [
        f"# Campaign {meta.get('name', out.name)}",
        "",
        f"{len(df)} rows ({len(ok)} ok, {len(df) - len(ok)} errors) of {meta.get('tasks', '?')} tasks; "
        f"duration {meta.get('duration', '?')} s per task, seed {meta.get('seed', '?')}. "
        f"Varied: {', '.join(varied) or 'nothing'}.",
        "",
    ]
    if len(ok):
        q = np.percentile(ok["rms_error_deg"], [50, 90, 100])
        lines += [
            f"RMS tracking error [deg]: median {q[0]:.4f}, p90 {q[1]:.4f}, max {q[2]:.4f}. "
            f"Step time p99 [ms]: median over tasks {ok['step_ms_p99'].median():.3f}, "
            f"max {ok['step_ms_p99'].max():.3f}. Worst stroke margin {ok['stroke_margin_m'].min() * 1e3:+.2f} mm, "
            f"worst workspace margin {math.degrees(ok['workspace_margin_rad'].min()):+.3f} deg.",
            "",
        ]
    for kind, sub in sensor.groupby("fault"):
        d = sub["detection_delay_s"].dropna()
        wrong = int(((sub["isolated_leg"] > 0) & (sub["isolated_leg"] != sub["fault_leg"])).sum())
        lines += [
            f"Sensor fault {kind}: {len(d)} of {len(sub)} isolated; delay median "
            f"{d.median() if len(d) else math.nan:.3f} s; wrong leg named first in {wrong} tasks.",
            "",
        ]
    for v in varied:
        lines += [f"## By {v}", "", _table(df, v), ""]
    if (df["status"] != "ok").any():
        errs = df.loc[df["status"] != "ok", "error"].value_counts().head(5)
        lines += ["## Errors", ""] + [f"- {n} x {msg}" for msg, n in errs.items()] + [""]
    lines += ["## Plots", ""] + [f"![{p.stem}](plots/{p.name})" for p in paths] + [""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return [report, *paths]
