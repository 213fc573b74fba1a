"""Where study tasks run: in this process (serial), on a local Dask cluster, or on any Dask scheduler.

:class:`TaskRunner` is the one execution path of campaigns and of the design search::

    with TaskRunner(scheduler=None) as runner:          # LocalCluster, one worker process per core
        for index, result, error in runner.map_unordered(fn, items):
            ...

- ``serial=True``: no Dask at all, tasks run one after the other in this process;
- ``scheduler=None``: a ``dask.distributed.LocalCluster`` on 127.0.0.1, ``n_workers`` worker
  processes (default one per core), one thread each, no dashboard; closed on exit. On Linux with
  Python < 3.12 the worker processes are forked from this one after ``warm_up`` ran here, so they
  start with the package imported and its kernels loaded (about 1.5 s against 6-8 s for new
  interpreters on two cores, docs/studies.md); elsewhere (and on 3.12+, where forking a process
  with threads is deprecated) they are spawned. ``start_method`` chooses explicitly;
- ``scheduler="tcp://host:8786"``: a running scheduler (``dask scheduler`` / ``dask worker`` by
  hand, dask-jobqueue...); only the client is closed on exit.

Tasks that raise are retried ``retries`` times (Dask's ``retries=``); a task whose worker dies is
rescheduled on another worker by the scheduler (up to its ``allowed-failures``). Results arrive as
they complete, so the caller streams them to disk.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from shoulder_opt._validation import as_integer
from shoulder_opt.studies.errors import CampaignError, StudyError, require

__all__ = ["START_METHODS", "WORKER_CONFIG", "TaskRunner", "default_start_method"]

#: how the local cluster's worker processes start (``multiprocessing`` start methods)
START_METHODS = ("fork", "spawn", "forkserver")


def default_start_method() -> str:
    """``"fork"`` on Linux with Python < 3.12 (the workers inherit the loaded kernels), else ``"spawn"``.

    A forked child inherits only the forking thread; a lock another thread of the parent held at
    that moment stays locked in the child. CPython re-initialises its own locks and the package
    starts no thread pools (no parallel numba kernels), so campaigns run from a script or the CLI
    are fine; a process that runs threads of its own (a GUI, a server) should pass
    ``start_method="spawn"``. Python 3.12 deprecates forking a process with threads (the client's
    event loop is one) and 3.14 no longer forks by default, so from 3.12 on the workers are spawned.
    """
    return "fork" if sys.platform.startswith("linux") and sys.version_info < (3, 12) else "spawn"


#: Dask settings of the local cluster: the workers' statistical profiler (a stack sample every 10 ms)
#: and GIL monitor (every 1 ms) off; the event-loop tick (20 ms), the system monitor (500 ms, with disk
#: counters) and the memory monitor (100 ms) slowed to 1 s / 5 s / 1 s. All of them wake the event-loop
#: thread, which then takes the GIL from the task's thread: with them at their defaults the same
#: 2,000-task campaign took 8 % longer on two workers (docs/studies.md). They only feed diagnostics
#: (the dashboard, "event loop blocked" warnings); the memory limit is still enforced, checked every second.
WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.system-monitor.disk": False,
    "distributed.worker.memory.monitor-interval": "1s",
}


class TaskRunner:
    """Context manager running functions over items serially or on Dask (see the module docstring).

    Args:
        scheduler: address of a running Dask scheduler (``tcp://host:port``), or None for a local cluster.
        n_workers: local cluster size (default ``os.cpu_count()``); refused with ``scheduler`` or
            ``serial`` (a running scheduler has its own workers; a serial run has none).
        serial: run in this process, no Dask.
        retries: extra attempts of a task that raised (serial runs too).
        progress: show a tqdm progress bar on stderr.
        warm_up: a function without arguments run once on every worker (or here, when serial)
            before the first task, e.g. to load the numba kernels (seconds in a new process) so that
            no task pays for it; None: nothing. With ``start_method="fork"`` it runs here first, so
            the forked workers inherit what it loaded (and again on each worker: then it is cheap).
        start_method: ``"fork"``, ``"spawn"`` or ``"forkserver"`` for the local cluster's worker
            processes; None: :func:`default_start_method`. Refused with ``scheduler`` or ``serial``.
    """

    def __init__(
        self,
        scheduler: str | None = None,
        n_workers: int | None = None,
        serial: bool = False,
        retries: int = 2,
        progress: bool = False,
        warm_up: Callable[[], object] | None = None,
        start_method: str | None = None,
    ) -> None:
        if scheduler is not None and (not isinstance(scheduler, str) or "://" not in scheduler):
            raise StudyError(f"scheduler must be an address like tcp://host:8786, got {scheduler!r}")
        for name, flag in (("serial", serial), ("progress", progress)):
            if not isinstance(flag, bool):
                raise StudyError(f"{name} must be True or False, got {flag!r}")
        if serial and scheduler is not None:
            raise StudyError("serial=True and a scheduler address exclude each other")
        if n_workers is not None:
            as_integer(n_workers, "n_workers", 1, error=StudyError)
        as_integer(retries, "retries", 0, error=StudyError)
        if start_method is not None and start_method not in START_METHODS:
            raise StudyError(f"start_method must be one of {START_METHODS} or None, got {start_method!r}")
        local_only = [
            name for name, value in (("n_workers", n_workers), ("start_method", start_method)) if value is not None
        ]
        if local_only and (serial or scheduler is not None):
            where = "a serial run has no workers" if serial else "a running scheduler has its own workers"
            raise StudyError(f"{', '.join(local_only)} size and start the local cluster: {where}")
        if warm_up is not None and not callable(warm_up):
            raise StudyError(f"warm_up must be a function without arguments or None, got {type(warm_up).__name__}")
        self.scheduler, self.serial, self.retries, self.progress = scheduler, serial, retries, progress
        self.start_method = start_method or default_start_method()
        self.n_workers = n_workers or os.cpu_count() or 1
        self.warm_up = warm_up
        self.client: Any = None
        self.cluster: Any = None

    def __enter__(self) -> TaskRunner:
        if self.serial:
            if self.warm_up is not None:
                self.warm_up()
            return self
        distributed = require("distributed")
        dask = require("dask")
        try:
            if self.scheduler is None:
                if self.start_method == "fork" and self.warm_up is not None:
                    self.warm_up()  # before the cluster's threads exist; the forked workers inherit it
                # the workers' profiler, GIL monitor and frequent monitors slow these Python-heavy tasks
                # down measurably: off or slowed for the local cluster (a remote one keeps its config)
                config = {**WORKER_CONFIG, "distributed.worker.multiprocessing-method": self.start_method}
                with dask.config.set(config):
                    self.cluster = distributed.LocalCluster(
                        n_workers=self.n_workers,
                        threads_per_worker=1,
                        processes=True,
                        host="127.0.0.1",
                        # no dashboard; the scheduler's HTTP endpoints (health, metrics) it always
                        # serves go to a free loopback port, not :8787 (taken by any other cluster)
                        dashboard_address="127.0.0.1:0",
                        scheduler_kwargs={"dashboard": False},
                        silence_logs=40,
                    )
                self.client = distributed.Client(self.cluster)
            else:
                self.client = distributed.Client(self.scheduler, timeout=30)
        except (OSError, RuntimeError, TimeoutError) as exc:  # no scheduler there / workers did not start
            self.close()
            raise CampaignError(f"cannot reach the Dask scheduler {self.scheduler or '(local)'}: {exc}") from None
        if self.warm_up is not None:
            self.client.run(self.warm_up)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the client and the local cluster (not a remote scheduler)."""
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None

    @property
    def workers(self) -> int:
        """Number of workers now (1 when serial)."""
        if self.client is None:
            return 1
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    def map_unordered(
        self, fn: Callable[..., Any], items: Sequence[Any], description: str = "tasks", **kwargs: Any
    ) -> Iterator[tuple[int, Any, BaseException | None]]:
        """Yield ``(index, result, None)`` or ``(index, None, error)`` for ``fn(item, **kwargs)`` of every
        item, in completion order (an error only after every retry)."""
        bar = None
        if self.progress:
            tqdm = require("tqdm")
            bar = tqdm.tqdm(total=len(items), desc=description, unit="task", dynamic_ncols=True)
        try:
            if self.client is None:
                for i, item in enumerate(items):
                    for _attempt in range(1 + self.retries):  # as Dask's retries: extra attempts
                        try:
                            result, error = fn(item, **kwargs), None
                            break
                        except Exception as exc:  # reported to the caller after the last attempt, as Dask does
                            result, error = None, exc
                    if bar is not None:
                        bar.update(1)
                    yield i, result, error
                return
            distributed = require("distributed")
            futures = [self.client.submit(fn, item, pure=False, retries=self.retries, **kwargs) for item in items]
            index = {f.key: i for i, f in enumerate(futures)}
            for future in distributed.as_completed(futures):
                i = index[future.key]
                try:
                    result, error = future.result(), None
                except Exception as exc:  # the task raised on every attempt, or its workers died
                    result, error = None, exc
                future.release()
                futures[i] = None
                if bar is not None:
                    bar.update(1)
                yield i, result, error
        finally:
            if bar is not None:
                bar.close()
