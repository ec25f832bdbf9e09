"""Where batch items run: a local process pool, or Dask distributed (imported only here).

Both take the items as plain payloads and yield each item's manifest entry as it finishes, in
finishing order; :meth:`stop` ends the work promptly (Ctrl-C, SIGTERM), leaving finished items
finished and unfinished ones untouched (the pipeline writes all or nothing).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from ..errors import ConfigError
from .manifest import failed_entry, one_line

Payload = dict[str, Any]


# The driver hands workers these two by name, so it never imports the pipeline itself (numpy's
# linear algebra, scipy: 0.37 s here, before any worker could start); the workers import it.
def run_item(payload: Payload) -> dict[str, Any]:
    """:func:`fmc_pipeline.batch.worker.run_item`, imported in the worker."""
    from .worker import run_item as run

    return run(payload)


def init_local_worker() -> None:
    """:func:`fmc_pipeline.batch.worker.init_local_worker`, imported in the worker."""
    from .worker import init_local_worker as init

    init()


def core_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class LocalPool:
    """A pool of worker processes on this machine.

    Workers are forked from a forkserver that has imported the pipeline once, so each starts in
    milliseconds and none inherits the driver's threads. A worker that dies (killed for memory)
    breaks a ``ProcessPoolExecutor``; its unfinished items then get one more try on a new pool,
    and fail if they break that one too. Each worker's BLAS gets one thread
    (worker.init_local_worker), so the workers never ask for more threads than there are cores.
    """

    name = "local"

    def __init__(self, workers: int):
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None

    def _new_pool(self, size: int) -> ProcessPoolExecutor:
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(["fmc_pipeline.batch.worker"])
        return ProcessPoolExecutor(max_workers=size, mp_context=context,
                                   initializer=init_local_worker)

    def run(self, payloads: list[Payload]) -> Iterator[dict[str, Any]]:
        tries = {p["name"]: 0 for p in payloads}
        waiting = list(payloads)
        while waiting:
            self._pool = self._new_pool(max(1, min(self.workers, len(waiting))))
            futures = {self._pool.submit(run_item, p): p for p in waiting}
            waiting = []
            while futures:
                done, _ = wait(futures, return_when=FIRST_COMPLETED)
                for future in done:
                    payload = futures.pop(future)
                    try:
                        yield future.result()
                    except BrokenProcessPool:
                        tries[payload["name"]] += 1
                        if tries[payload["name"]] < 2:
                            waiting.append(payload)
                        else:
                            yield failed_entry(payload, "the worker process died twice running "
                                                        "this item (out of memory?)")
            self._pool.shutdown(wait=True)
            self._pool = None

    def stop(self) -> None:
        if self._pool is None:
            return
        self._pool.shutdown(wait=False, cancel_futures=True)
        # Workers turn SIGTERM into a clean stop of their item (worker.init_local_worker).
        for child in multiprocessing.active_children():
            child.terminate()
        for child in multiprocessing.active_children():
            child.join(timeout=30)
        self._pool = None


# Dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536 (to hand freed memory back
# sooner). Setting it turns off glibc's adaptive mmap threshold, so every array over 128 KiB is
# mapped and unmapped afresh: a clone's temporaries then ran 1.45x slower in a Dask worker than
# in a pool worker (2.0 vs 1.37 s an item, benchmarks.batch's targets). Workers of the
# LocalCluster made here start without it; workers of a farm's cluster: see README "Build farm".
NANNY_TRIM = "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"
# Dask's defaults suit a dashboard and many short tasks; a batch's items take seconds each.
# * Each worker's profiler samples the running task's stack every 10 ms: on benchmarks.batch's
#   20 targets it cost 1.3-1.5 s of the workers' CPU and 0.8 s of the wall (15.3 vs 16.1 s,
#   four alternating runs), so it is off (the dashboard's profile page stays empty).
# * The LocalCluster's scheduler and nannies live in the driver's process and share the cores
#   with the workers: a tick every 20 ms in every process, system metrics every 0.5 s, each
#   worker's memory every 0.1 s, work stealing every 0.1 s. Polling less cut the driver's CPU
#   from 1.6 to 1.25 s on the same batch.
QUIET_LOCAL_CLUSTER = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "500ms",
    "distributed.scheduler.work-stealing": False,
}


class DaskExecutor:
    """Items as Dask futures: on the scheduler at ``scheduler``, or on a LocalCluster of
    ``workers`` processes. Dask does the scheduling, the retries of items whose worker died, and
    the matching of ``resources`` to workers started with ``--resources``."""

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int | None = None,
                 retries: int = 1, resources: dict[str, float] | None = None):
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise ConfigError("the Dask executor needs dask[distributed]",
                              field="executor.dask",
                              hint="pip install 'fmc-pipeline[dask]'") from None
        self.scheduler = scheduler
        self.workers = workers or core_count()
        self.retries = retries
        self.resources = resources or None
        self._client = None
        self._cluster = None
        self._futures: list = []

    def _connect(self):
        from distributed import Client, LocalCluster

        if self.scheduler:
            self._client = Client(self.scheduler)
        else:
            import dask

            # no dashboard: it would need bokeh and a free port on a shared machine
            with dask.config.set({NANNY_TRIM: None, **QUIET_LOCAL_CLUSTER}):
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                             processes=True, dashboard_address=None,
                                             scheduler_port=0)
            self._client = Client(self._cluster)
        return self._client

    def run(self, payloads: list[Payload]) -> Iterator[dict[str, Any]]:
        from distributed import as_completed

        client = self._connect()
        try:
            by_key = {}
            for payload in payloads:
                # The key names the item and its inputs: a dashboard shows what runs, and two
                # batches on one scheduler never share a key.
                key = f"fmc-{payload['name']}-{payload['config_hash'][:8]}-{os.getpid()}"
                future = client.submit(run_item, payload, key=key, pure=False,
                                       retries=self.retries, resources=self.resources)
                by_key[future.key] = payload
                self._futures.append(future)
            for future in as_completed(self._futures):
                payload = by_key[future.key]
                try:
                    yield future.result()
                except Exception as error:  # noqa: BLE001 - KilledWorker after the retries, ...
                    yield failed_entry(payload, f"dask: {one_line(error)}")
        finally:
            self.stop()

    def stop(self) -> None:
        if self._client is not None:
            if self._futures:
                self._client.cancel(self._futures)
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None
        self._futures = []
