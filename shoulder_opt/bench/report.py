"""Aggregate benchmark records into qpbenchmark-style tables, a CSV of every solve, and plots."""

from __future__ import annotations

import csv
import gzip
import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import asdict, fields
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np

from shoulder_opt._plotting import pyplot, save_figure
from shoulder_opt.bench.metrics import SETTINGS, SHIFT, charged_runtime, shgeom
from shoulder_opt.bench.runner import SolveRecord

#: (settings, mode, solver) -> JSON-like record of aggregate metrics (see :func:`summarise`).
Summary = dict[tuple[str, str, str], dict[str, Any]]


def _group(records: Iterable[SolveRecord], *keys: str) -> dict[tuple[Any, ...], list[SolveRecord]]:
    out: defaultdict[tuple[Any, ...], list[SolveRecord]] = defaultdict(list)
    for r in records:
        out[tuple(getattr(r, k) for k in keys)].append(r)
    return out


def summarise(records: list[SolveRecord], time_limit: float) -> Summary:
    """(settings, mode, solver) -> aggregate metrics (absolute, not yet relative to the best)."""
    out: Summary = {}
    for (settings, mode, solver), recs in _group(records, "settings", "mode", "solver").items():
        ok = [r.success for r in recs]
        times_us = [charged_runtime(r.runtime, r.found, time_limit) * 1e6 for r in recs]
        with_x = [r for r in recs if math.isfinite(r.primal_residual)]
        wall_ok = [r.runtime for r in recs if r.success]
        overhead = [
            r.runtime / r.solver_time for r in recs if r.success and math.isfinite(r.solver_time) and r.solver_time > 0
        ]
        its = [r.iterations for r in recs if r.success and math.isfinite(r.iterations)]
        out[(settings, mode, solver)] = dict(
            n=len(recs),
            success_rate=100.0 * float(np.mean(ok)),
            runtime_shm_us=shgeom(times_us),
            primal_shm=shgeom([r.primal_residual for r in with_x]) if with_x else math.nan,
            dual_shm=shgeom([r.dual_residual for r in with_x]) if with_x else math.nan,
            gap_shm=shgeom([abs(r.duality_gap) for r in with_x]) if with_x else math.nan,
            median_us=float(np.median(wall_ok)) * 1e6 if wall_ok else math.nan,
            p90_us=float(np.percentile(wall_ok, 90)) * 1e6 if wall_ok else math.nan,
            median_overhead=float(np.median(overhead)) if overhead else math.nan,
            median_iterations=float(np.median(its)) if its else math.nan,
            errors=sorted({r.error.split(":")[0] for r in recs if r.error})[:3],
        )
    return out


def _rel(values: dict[str, float]) -> dict[str, float]:
    finite = [v for v in values.values() if math.isfinite(v)]
    best = min(finite) if finite else math.nan
    return {
        k: (v / best if best and math.isfinite(v) and best > 0 else (1.0 if v == best else math.nan))
        for k, v in values.items()
    }


def _f(v: float | None, fmt: str = "{:.1f}") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def _solvers(summary: Summary, settings: str) -> list[str]:
    """The solvers with a row under ``settings`` (either mode), sorted."""
    return sorted({k[2] for k in summary if k[0] == settings})


def markdown_report(title: str, header: list[str], summary: Summary, description: str) -> list[str]:
    """The Markdown lines of the report: settings, per-mode tables, warm vs cold, overhead, errors."""
    lines = [f"# {title}", "", *header, "", description, ""]
    settings_present = [s for s in SETTINGS if any(k[0] == s for k in summary)]
    lines += ["## Settings", "", "| settings | tolerance (primal, dual, gap) | solver asked for |", "|---|---|---|"]
    for s in settings_present:
        st = SETTINGS[s]
        lines.append(f"| {s} | {st.tolerance:g} | {st.solver_settings or 'solver defaults'} |")
    lines += [
        "",
        f"Shifted geometric means use shift {SHIFT:g} (runtimes in microseconds); the runtime column is "
        "relative to the best solver (1.0 = best), residuals and gap are absolute; solves that return no solution "
        "are charged the time limit "
        "(qpbenchmark's rule). Success: the layer's accuracy contract is met (found; the solver gets the tolerance "
        "translated to its own settings, docs/qp.md) and its residuals and gap are within the tolerance.",
        "",
    ]
    for mode, mode_title in (
        ("cold", "cold start (set-up every solve)"),
        ("warm", "sequence mode (persistent handle, warm started)"),
    ):
        for s in settings_present:
            keys = sorted(k[2] for k in summary if k[0] == s and k[1] == mode)
            if not keys:
                continue
            rows = {solver: summary[(s, mode, solver)] for solver in keys}
            rel = {"runtime_shm_us": _rel({k: v["runtime_shm_us"] for k, v in rows.items()})}
            lines += [
                f"### {s}, {mode_title}",
                "",
                (
                    "| solver | success (%) | runtime (shm, 1 = best) | primal residual (shm) | dual residual (shm) "
                    "| duality gap (shm) | median time of successes | p90 |"
                ),
                "|---|---:|---:|---:|---:|---:|---:|---:|",
            ]
            for solver in sorted(
                keys, key=lambda k: rel["runtime_shm_us"][k] if math.isfinite(rel["runtime_shm_us"][k]) else 1e300
            ):
                r = rows[solver]
                lines.append(
                    f"| {solver} | {_f(r['success_rate'])} | {_f(rel['runtime_shm_us'][solver])} "
                    f"| {_f(r['primal_shm'], '{:.1e}')} | {_f(r['dual_shm'], '{:.1e}')} | {_f(r['gap_shm'], '{:.1e}')} "
                    f"| {_f(r['median_us'])} us | {_f(r['p90_us'])} us |"
                )
            lines.append("")
    # warm vs cold and overhead
    lines += [
        "## Warm start versus cold start",
        "",
        (
            "| settings | solver | cold median | warm median | speed-up | cold iterations | warm iterations "
            "| warm success (%) |"
        ),
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for s in settings_present:
        for solver in _solvers(summary, s):
            c, w = summary.get((s, "cold", solver)), summary.get((s, "warm", solver))
            if not c or not w:
                continue
            sp_ = (
                c["median_us"] / w["median_us"]
                if math.isfinite(c["median_us"]) and math.isfinite(w["median_us"]) and w["median_us"] > 0
                else math.nan
            )
            lines.append(
                f"| {s} | {solver} | {_f(c['median_us'])} us | {_f(w['median_us'])} us | {_f(sp_, '{:.2f}x')} "
                f"| {_f(c['median_iterations'], '{:.0f}')} | {_f(w['median_iterations'], '{:.0f}')} "
                f"| {_f(w['success_rate'])} |"
            )
    lines += [
        "",
        "## Layer overhead",
        "",
        "Median of (wall time of the layer call) / (time the solver reports for set-up + solve), successes only.",
        "",
        "| settings | solver | cold | warm |",
        "|---|---|---:|---:|",
    ]
    for s in settings_present:
        for solver in _solvers(summary, s):
            c, w = summary.get((s, "cold", solver), {}), summary.get((s, "warm", solver), {})
            lines.append(
                f"| {s} | {solver} | {_f(c.get('median_overhead'), '{:.2f}x')} "
                f"| {_f(w.get('median_overhead'), '{:.2f}x')} |"
            )
    errs = {k: v["errors"] for k, v in summary.items() if v["errors"]}
    if errs:
        lines += ["", "## Errors recorded", ""]
        for (s, m, solver), e in sorted(errs.items()):
            lines.append(f"- {solver} ({s}, {m}): {', '.join(e)}")
    return lines


def _open(path: str | Path, mode: Literal["r", "w"]) -> IO[str]:
    """Text file handle; ``.gz`` paths are gzip-compressed (a full run is ~10^5 solves)."""
    if str(path).endswith(".gz"):
        return gzip.open(path, "rt" if mode == "r" else "wt", newline="")
    return open(path, mode, newline="")


def write_csv(records: list[SolveRecord], path: str | Path) -> Path:
    """One row per solve (every field of :class:`SolveRecord`); ``.csv.gz`` for gzip."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = [f.name for f in fields(SolveRecord)]
    with _open(path, "w") as fh:
        w = csv.DictWriter(fh, fieldnames=names)
        w.writeheader()
        for r in records:
            w.writerow(asdict(r))
    return path


def read_csv(path: str | Path) -> list[SolveRecord]:
    """The records written by :func:`write_csv` (``.csv`` or ``.csv.gz``)."""
    types = {f.name: f.type for f in fields(SolveRecord)}
    out = []
    with _open(path, "r") as fh:
        for row in csv.DictReader(fh):
            kw: dict[str, Any] = {}
            for k, v in row.items():
                t = types[k]
                if t in ("int", int):
                    kw[k] = int(v)
                elif t in ("float", float):
                    kw[k] = float(v)
                elif t in ("bool", bool):
                    kw[k] = v == "True"
                else:
                    kw[k] = v
            out.append(SolveRecord(**kw))
    return out


def plot_report(records: list[SolveRecord], summary: Summary, stem: str | Path) -> list[Path]:
    """Box plots of runtime per solver (cold and warm, per settings) and success rate vs tolerance."""
    plt = pyplot()

    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    settings_present = [s for s in SETTINGS if any(k[0] == s for k in summary)]
    solvers = sorted({k[2] for k in summary})
    fig, axes = plt.subplots(
        len(settings_present),
        1,
        figsize=(max(8, 0.9 * len(solvers) + 3), 3.4 * len(settings_present)),
        squeeze=False,
        layout="constrained",
    )
    for ax, s in zip(axes[:, 0], settings_present, strict=False):
        data, labels, colors = [], [], []
        for solver in solvers:
            for mode, color in (("cold", "tab:blue"), ("warm", "tab:orange")):
                t = [
                    r.runtime * 1e6
                    for r in records
                    if r.settings == s and r.mode == mode and r.solver == solver and r.success
                ]
                if t:
                    data.append(t)
                    labels.append(f"{solver}\n{mode}")
                    colors.append(color)
        if data:
            bp = ax.boxplot(data, showfliers=False, patch_artist=True)
            for patch, c in zip(bp["boxes"], colors, strict=False):
                patch.set_facecolor(c)
                patch.set_alpha(0.5)
            ax.set_xticks(range(1, len(labels) + 1), labels, rotation=60, fontsize=7)
            ax.set_yscale("log")
        ax.set_ylabel("time per solve [us]")
        ax.set_title(f"{s}: wall time of successful solves (blue cold, orange warm)")
    p = stem.with_name(stem.name + "_runtime.png")
    paths.append(save_figure(fig, p))

    fig, ax = plt.subplots(figsize=(7, 4.5), layout="constrained")
    acc = [s for s in ("low_accuracy", "mid_accuracy", "high_accuracy") if s in settings_present]
    if acc:
        tol = [SETTINGS[s].tolerance for s in acc]
        for solver in solvers:
            for mode, ls in (("cold", "-"), ("warm", "--")):
                rates = [summary.get((s, mode, solver), {}).get("success_rate", math.nan) for s in acc]
                if any(math.isfinite(r) for r in rates):
                    ax.plot(tol, rates, ls, marker="o", label=f"{solver} ({mode})")
        ax.set_xscale("log")
        ax.invert_xaxis()
        ax.set_xlabel("tolerance on primal residual, dual residual and gap")
        ax.set_ylabel("success rate [%]")
        ax.set_ylim(-5, 105)
        ax.legend(fontsize=6, ncol=2)
        ax.set_title("Success rate versus requested accuracy")
    p = stem.with_name(stem.name + "_success.png")
    paths.append(save_figure(fig, p))
    return paths


def headline(summary: Summary, top: int = 3) -> list[str]:
    """One line per (settings, mode): the fastest solvers among those with the best success rate."""
    lines = []
    for s in SETTINGS:
        for mode in ("cold", "warm"):
            rows = {k[2]: v for k, v in summary.items() if k[0] == s and k[1] == mode}
            if not rows:
                continue
            best_rate = max(v["success_rate"] for v in rows.values())
            good = {k: v for k, v in rows.items() if v["success_rate"] >= best_rate - 1e-9}
            ranked = sorted(good, key=lambda k: good[k]["runtime_shm_us"])
            base = good[ranked[0]]["runtime_shm_us"]
            parts = [
                f"{k} ({good[k]['median_us']:.0f} us median, x{good[k]['runtime_shm_us'] / base:.2f})"
                for k in ranked[:top]
            ]
            lines.append(f"{s:>13} {mode}: success {best_rate:.0f}% -> " + ", ".join(parts))
    return lines
