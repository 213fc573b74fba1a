"""Scaling benchmark of campaigns (a script, not a test): the same N-task campaign serially in this
process and on a local Dask cluster of W worker processes; prints wall times, the speed-up and the
overhead per task, and writes them as JSON.

    python -m shoulder_opt.bench.campaign_scaling --tasks 2000 --workers 2 --out out/bench/campaign_scaling

Definitions (all wall-clock): ``serial`` = the whole serial campaign (kernels loaded first, as the
cluster's workers are); ``parallel`` = the whole campaign on the cluster, cluster start-up and the
workers' warm-up included; ``parallel_tasks`` = the same without start-up and warm-up (from the first
submission to the last row on disk). The overhead per task is
``(W * parallel_tasks - sum of the tasks' own wall times) / N``: what the engine (scheduling,
serialisation, Parquet streaming, idle workers at the end) costs beyond the tasks themselves,
compared with the median task time. On a shared machine the numbers depend on the other load.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import cast

from shoulder_opt.studies.campaign import read_results, run_campaign, warm_up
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


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (see the module docstring); returns 0."""
    p = argparse.ArgumentParser(prog="python -m shoulder_opt.bench.campaign_scaling", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--tasks", type=int, default=2000, help="number of tasks (default 2000)")
    p.add_argument("--workers", type=int, default=2, help="local cluster workers (default 2)")
    p.add_argument("--duration", type=float, default=0.1, help="simulated time per task [s] (default 0.1)")
    p.add_argument("--chunk-size", type=int, default=None, help="tasks per Dask task (default: automatic)")
    p.add_argument("--out", default="out/bench/campaign_scaling", help="output directory")
    args = p.parse_args(argv)
    out = Path(args.out)
    spec = scaling_spec(args.tasks, args.duration)
    results: dict[str, object] = {"tasks": args.tasks, "workers": args.workers, "duration_s": args.duration,
                                  "cpu_count": os.cpu_count(), "load_average_start": os.getloadavg()}  # fmt: skip
    warm_up()  # the serial run starts with the kernels loaded, as the cluster's workers do
    for mode in ("serial", "parallel"):
        d = out / mode
        shutil.rmtree(d, ignore_errors=True)
        t0 = time.perf_counter()
        res = run_campaign(
            spec, d, serial=mode == "serial", n_workers=args.workers, chunk_size=args.chunk_size, progress=True
        )
        total = time.perf_counter() - t0
        df = read_results(d)
        if len(df) != args.tasks or not df["task_id"].is_unique or res.failed:
            print(f"{mode}: {len(df)} rows for {args.tasks} tasks, {len(res.failed)} failed", file=sys.stderr)
            return 1
        results[mode] = {"wall_s": total, "run_s": res.run_s, "task_wall_sum_s": float(df["wall_s"].sum()),
                         "task_wall_median_s": float(df["wall_s"].median()), "rows": len(df),
                         "workers": res.workers, "ok": int((df["status"] == "ok").sum())}  # fmt: skip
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
