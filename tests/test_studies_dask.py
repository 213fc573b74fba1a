"""Campaigns on a real Dask cluster: a ``dask scheduler`` and two ``dask worker`` processes started
here on 127.0.0.1 (random free port), a campaign through the scheduler address (rows identical to
in-process runs of the same tasks), and one worker process killed mid-campaign (every task's row
exactly once, nothing failed). The processes are shut down at the end."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shoulder_opt.studies.campaign import TIMING_COLUMNS, read_results, run_campaign, run_task, warm_up
from shoulder_opt.studies.errors import StudyError
from shoulder_opt.studies.execution import WORKER_CONFIG, TaskRunner
from shoulder_opt.studies.spec import parse_spec

#: one test process runs both tests (with ``--dist loadgroup``), so the cluster below starts once
pytestmark = pytest.mark.xdist_group("dask")

distributed = pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    log = tmp_path_factory.mktemp("dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    env.update(DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED="False")  # as the local cluster (WORKER_CONFIG)
    env.update(DASK_DISTRIBUTED__ADMIN__SYSTEM_MONITOR__GIL__ENABLED="False")
    dask = [sys.executable, "-m", "dask"]
    procs = [
        subprocess.Popen(
            [*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=(log / "scheduler.log").open("w"),
            cwd=ROOT,
        )  # fmt: skip
    ]
    try:
        for i in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        *dask,
                        "worker",
                        address,
                        "--host",
                        "127.0.0.1",
                        "--nworkers",
                        "1",
                        "--nthreads",
                        "1",
                        "--no-dashboard",
                        "--name",
                        f"w{i}",
                    ],
                    env=env,
                    stdout=subprocess.DEVNULL,
                    stderr=(log / f"worker{i}.log").open("w"),
                    cwd=ROOT,
                )  # fmt: skip
            )
        with distributed.Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=120)
            client.run(warm_up)  # kernels compiled (a fresh cache) or loaded before any timed run
        yield address
    finally:
        for p in reversed(procs):
            _stop(p)


def _spec(n_noise: int, duration: float):
    noise = [1e-5 * (i + 1) for i in range(n_noise)]
    return parse_spec(
        {"campaign": {"name": "dask", "duration": duration, "settle_time": 0.0, "seed": 11},
         "parameters": {"noise": noise, "fault": ["none", "limp"], "fault_time": [0.05]}}
    )  # fmt: skip


def _equal(a, b):
    for k, v in b.items():
        if k in TIMING_COLUMNS:
            continue
        if isinstance(v, float) and math.isnan(v):
            assert math.isnan(a[k]), k
        else:
            assert a[k] == v, k


def test_campaign_through_a_scheduler_address(scheduler, tmp_path):
    spec = _spec(2, 0.1)
    res = run_campaign(spec, tmp_path / "c", scheduler=scheduler, chunk_size=1)
    assert res.failed == {} and res.ran == len(spec.tasks) and res.workers == 2
    df = read_results(tmp_path / "c")
    assert sorted(df["task_id"]) == sorted(spec.task_ids())
    rows = {r["task_id"]: r for r in df.to_dict("records")}
    # the same task gives the same row here as on the workers (seeds derived from the task)
    for t, tid in zip(spec.tasks, spec.task_ids(), strict=True):
        _equal(rows[tid], run_task(t, spec.duration, spec.settle_time, spec.seed))
    assert all(str(os.getpid()) != w.split(":")[-1] for w in df["worker"])


def test_killed_worker_costs_only_its_tasks(scheduler, tmp_path):
    spec = _spec(5, 0.3)
    killed: list[int] = []

    def kill_one(rows):
        if not killed and rows:
            pid = int(rows[0]["worker"].split(":")[-1])
            os.kill(pid, signal.SIGKILL)  # the worker process (its nanny starts a new one)
            killed.append(pid)

    t0 = time.perf_counter()
    res = run_campaign(spec, tmp_path / "c", scheduler=scheduler, chunk_size=1, on_rows=kill_one)
    assert killed and res.failed == {}, res.failed
    df = read_results(tmp_path / "c")
    assert len(df) == len(spec.tasks) and df["task_id"].is_unique
    assert sorted(df["task_id"]) == sorted(spec.task_ids())
    assert time.perf_counter() - t0 < 120


def _worker_settings() -> dict:
    import dask

    return {key: dask.config.get(key) for key in WORKER_CONFIG}


def _square(x: int) -> int:
    return x * x


def test_local_cluster_runs_tasks_with_the_quiet_worker_settings():
    # the default execution path (no scheduler address): a LocalCluster on 127.0.0.1; its workers
    # carry WORKER_CONFIG (profiler, GIL monitor off; tick and monitors slowed)
    with TaskRunner(n_workers=1) as runner:
        assert runner.workers == 1
        settings = runner.client.run(_worker_settings)
        assert list(settings.values()) == [WORKER_CONFIG]
        # its HTTP endpoints on a free loopback port, never the default :8787 another cluster holds
        link = runner.cluster.dashboard_link
        assert link.startswith("http://127.0.0.1:") and ":8787" not in link
        got = sorted((i, r) for i, r, e in runner.map_unordered(_square, [1, 2, 3]) if e is None)
    assert got == [(0, 1), (1, 4), (2, 9)]
    assert runner.client is None and runner.cluster is None  # closed on exit


#: changed by the test below in this (the parent) process: a forked worker sees the change, a spawned
#: one imports this module afresh
_MARK = "module default"


def _mark(_: object) -> tuple[str, int]:
    return _MARK, os.getpid()


@pytest.mark.parametrize("method", ["fork", "spawn"] if sys.platform.startswith("linux") else ["spawn"])
def test_local_cluster_start_methods(method, monkeypatch):
    # fork: warm-up runs here first and the worker inherits this process's state; spawn: a new
    # interpreter (the default on Python >= 3.12 and outside Linux), warmed up on the worker only
    monkeypatch.setattr(sys.modules[__name__], "_MARK", "set in the parent")
    warmed: list[int] = []
    with TaskRunner(n_workers=1, start_method=method, warm_up=lambda: warmed.append(os.getpid())) as runner:
        assert runner.start_method == method
        assert warmed == ([os.getpid()] if method == "fork" else [])
        ((_, (mark, pid), error),) = list(runner.map_unordered(_mark, [0]))
    assert error is None and pid != os.getpid()
    assert mark == ("set in the parent" if method == "fork" else "module default")


def test_bad_start_method_is_rejected():
    with pytest.raises(StudyError, match="start_method must be one of"):
        TaskRunner(start_method="thread")
