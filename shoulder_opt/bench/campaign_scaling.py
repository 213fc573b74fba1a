"""Scaling benchmark of campaigns (a script, not a test): the same N-task campaign serially in this
process and on a local Dask cluster of W worker processes; prints wall times, the speed-up and the
overhead per task, and writes them as JSON.

    python -m shoulder_opt.bench.campaign_scaling --tasks 2000 --workers 2 --out out/bench/campaign_scaling

Definitions (all wall-clock): ``serial`` = the whole serial campaign (kernels loaded first, as the
cluster's workers are), run as two halves, one before and one after the parallel run (the second
resumes the first's dataset), so that a drift of the host's speed during the benchmark falls on
both sides alike; ``parallel`` = the whole campaign on the cluster, cluster start-up and the
workers' warm-up included; ``parallel_tasks`` = the same without start-up and warm-up (from the
first submission to the last row on disk). The overhead per task is
``(W * parallel_tasks - sum of the tasks' own wall times) / N``: what the engine (scheduling,
serialisation, Parquet streaming, idle workers at the end) costs beyond the tasks themselves,
compared with the median task time.

On a shared machine the numbers depend on the other load; three readings tell the machine's share
from the engine's: the tasks' own CPU time (``cpu_s``, the thread's CPU time: serial against on a
worker, the same code slower on the CPU when all cores are busy: clock, caches, the host), the
hypervisor's steal time over each run (``/proc/stat``, Linux guests), and with ``--ceiling`` the
engine-free bound: W plain processes, started together, each running its share of the tasks with
no Dask (what W cores give this campaign at best; the cluster's speed-up over this bound's is the
engine's efficiency).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import cast

import numpy as np

from shoulder_opt.studies.campaign import TaskFailure, read_results, run_campaign, run_tasks, warm_up
from shoulder_opt.studies.errors import StudyError
from shoulder_opt.studies.spec import CampaignSpec, parse_spec


def scaling_spec(tasks: int, duration: float) -> CampaignSpec:
    """A random campaign of ``tasks`` tasks (noise, payload, amplitude, faults) of ``duration`` [s]."""
    return parse_spec(
        {
            "campaign": {"name": "scaling", "mode": "random", "samples": tasks, "seed": 0, "duration": duration,
                         "settle_time": 0.0},
            "parameters": {
                "noise": {"loguniform": [1e-6, 1e-4]},
                "payload_mass": {"uniform": [0.0, 3.0]},
                "amplitude_deg": {"uniform": [5.0, 25.0]},
                "fault": ["none", "limp", "stuck", "sensor_bias"],
                "fault_leg": {"integers": [1, 4]},
                "fault_time": {"uniform": [0.0, duration]},
                "horizon": [10],
            },
        }
    )  # fmt: skip


def cpu_jiffies() -> tuple[int, int] | None:
    """``(steal, total)`` CPU jiffies of this machine from ``/proc/stat`` (None where there is none)."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (see the module docstring); returns 0."""
    p = argparse.ArgumentParser(prog="python -m shoulder_opt.bench.campaign_scaling", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--tasks", type=int, default=2000, help="number of tasks (default 2000)")
    p.add_argument("--workers", type=int, default=2, help="local cluster workers (default 2)")
    p.add_argument("--duration", type=float, default=0.1, help="simulated time per task [s] (default 0.1)")
    p.add_argument("--chunk-size", type=int, default=None, help="tasks per Dask task (default: automatic)")
    p.add_argument("--out", default="out/bench/campaign_scaling", help="output directory")
    p.add_argument("--ceiling", action="store_true", help="also time W plain processes sharing the tasks (no Dask)")
    p.add_argument("--share", type=int, nargs=2, metavar=("K", "W"), help=argparse.SUPPRESS)  # a ceiling process
    args = p.parse_args(argv)
    if args.share is not None:
        return _run_share(args.tasks, args.duration, *args.share)
    out = Path(args.out)
    spec = scaling_spec(args.tasks, args.duration)
    results: dict[str, object] = {"tasks": args.tasks, "workers": args.workers, "duration_s": args.duration,
                                  "cpu_count": os.cpu_count(), "load_average_start": os.getloadavg()}  # fmt: skip
    warm_up()  # the serial run starts with the kernels loaded, as the cluster's workers do
    runs: dict[str, dict] = {}
    for mode, part in (("serial", args.tasks // 2), ("parallel", None), ("serial", None)):
        d = out / mode
        if part is not None or mode == "parallel":
            shutil.rmtree(d, ignore_errors=True)
        t0, jiffies0 = time.perf_counter(), cpu_jiffies()
        res = run_campaign(
            spec, d, serial=mode == "serial", n_workers=None if mode == "serial" else args.workers,
            chunk_size=args.chunk_size, progress=True,
            max_tasks=part,
        )  # fmt: skip
        total, jiffies1 = time.perf_counter() - t0, cpu_jiffies()
        if res.failed:
            print(f"{mode}: {len(res.failed)} tasks failed", file=sys.stderr)
            return 1
        before = runs.get(mode, {"wall_s": 0.0, "run_s": 0.0, "halves_s": [], "steal": []})
        runs[mode] = {"wall_s": before["wall_s"] + total, "run_s": before["run_s"] + res.run_s,
                      "halves_s": [*before["halves_s"], total], "steal": [*before["steal"], _steal(jiffies0, jiffies1)],
                      "workers": res.workers}  # fmt: skip
    for mode, run in runs.items():
        df = read_results(out / mode)
        if len(df) != args.tasks or not df["task_id"].is_unique:
            print(f"{mode}: {len(df)} rows for {args.tasks} tasks", file=sys.stderr)
            return 1
        results[mode] = {
            "wall_s": run["wall_s"],
            "run_s": run["run_s"],
            "task_wall_sum_s": float(df["wall_s"].sum()),
            "task_wall_median_s": float(df["wall_s"].median()),
            "rows": len(df),
            "workers": run["workers"],
            "ok": int((df["status"] == "ok").sum()),
            "task_cpu_median_s": float(df["cpu_s"].median()),
            "task_cpu_sum_s": float(df["cpu_s"].sum()),
            "steal_fraction": float(np.mean(run["steal"])),
        }  # fmt: skip (NaN: unknown)
        if mode == "serial":
            cast(dict, results[mode])["halves_s"] = run["halves_s"]  # before and after the parallel run
    if args.ceiling:
        results["ceiling"] = _ceiling(args.tasks, args.duration, args.workers)
    ser, par = cast(dict, results["serial"]), cast(dict, results["parallel"])
    speedup = ser["wall_s"] / par["wall_s"]
    overhead = (args.workers * par["run_s"] - par["task_wall_sum_s"]) / args.tasks
    results.update(
        speedup=speedup,
        speedup_tasks_only=ser["run_s"] / par["run_s"],
        overhead_per_task_s=overhead,
        overhead_fraction_of_median_task=overhead / par["task_wall_median_s"],
        load_average_end=os.getloadavg(),
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "scaling.json").write_text(json.dumps(results, indent=2))
    print(json.dumps(results, indent=2))
    print(
        f"{args.tasks} tasks: serial {ser['wall_s']:.1f} s, {args.workers} workers {par['wall_s']:.1f} s "
        f"(speed-up {speedup:.2f}x; without start-up {ser['run_s']:.1f} s vs {par['run_s']:.1f} s: "
        f"{ser['run_s'] / par['run_s']:.2f}x); overhead per task {overhead * 1e3:.2f} ms = "
        f"{100 * overhead / par['task_wall_median_s']:.1f} % of the median task ({par['task_wall_median_s']:.3f} s)"
    )
    print(
        f"median task CPU time: serial {ser['task_cpu_median_s'] * 1e3:.1f} ms, on a worker "
        f"{par['task_cpu_median_s'] * 1e3:.1f} ms ({par['task_cpu_median_s'] / ser['task_cpu_median_s']:.2f}x); "
        f"tasks' wall / CPU time on the workers {par['task_wall_sum_s'] / par['task_cpu_sum_s']:.3f}; "
        f"steal time serial {_percent(ser['steal_fraction'])}, parallel {_percent(par['steal_fraction'])}; "
        f"serial halves {ser['halves_s'][0]:.1f} s before and {ser['halves_s'][1]:.1f} s after the parallel run"
    )
    if args.ceiling:
        ceil = cast(dict, results["ceiling"])
        print(
            f"engine-free bound: {args.workers} plain processes {ceil['wall_s']:.1f} s (speed-up "
            f"{ser['run_s'] / ceil['wall_s']:.2f}x over the serial tasks; the cluster's "
            f"{ser['run_s'] / par['run_s']:.2f}x without start-up is {ceil['wall_s'] / par['run_s']:.0%} of it)"
        )
    return 0


def _run_share(tasks: int, duration: float, k: int, workers: int) -> int:
    """A ceiling process: warm up, say ``ready``, wait for a line on stdin, run tasks ``k::workers``,
    print their wall time [s]."""
    spec = scaling_spec(tasks, duration)
    warm_up()
    print("ready", flush=True)
    sys.stdin.readline()
    t0 = time.perf_counter()
    rows = run_tasks(list(spec.tasks[k::workers]), spec.duration, spec.settle_time, spec.seed)
    elapsed = time.perf_counter() - t0
    failures = [r for r in rows if isinstance(r, TaskFailure)]
    if failures:  # a ceiling of tasks that did not run is no ceiling
        raise StudyError(f"{len(failures)} task(s) of the ceiling's share raised; first: {failures[0].error}")
    print(elapsed, flush=True)
    return 0


def _ceiling(tasks: int, duration: float, workers: int) -> dict[str, object]:
    """Wall time of ``workers`` plain processes started together, each running its share of the tasks."""
    cmd = [sys.executable, "-m", "shoulder_opt.bench.campaign_scaling", "--tasks", str(tasks), "--duration",
           str(duration), "--share"]  # fmt: skip
    procs = [
        subprocess.Popen([*cmd, str(k), str(workers)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        for k in range(workers)
    ]
    try:
        for proc in procs:
            if proc.stdout is None or proc.stdout.readline().strip() != "ready":
                raise RuntimeError("a ceiling process did not start")
        t0 = time.perf_counter()
        for proc in procs:
            if proc.stdin is not None:
                proc.stdin.write("go\n")
                proc.stdin.flush()
        shares = [float(proc.communicate()[0]) for proc in procs]
        wall = time.perf_counter() - t0
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
    return {"wall_s": wall, "shares_s": shares}


def _steal(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float:
    """Fraction of the machine's CPU time stolen by the hypervisor between two readings (NaN: unknown)."""
    if before is None or after is None or after[1] <= before[1]:
        return float(np.nan)
    return (after[0] - before[0]) / (after[1] - before[1])


def _percent(fraction: float) -> str:
    return "unknown" if np.isnan(fraction) else f"{100 * fraction:.1f} %"


if __name__ == "__main__":
    sys.exit(main())
