"""The campaign engine on Dask distributed: a cluster, one task per run, results as they end.

Without a scheduler address the engine starts a ``LocalCluster`` in this process: one
worker process per core, one thread each (a bench run is two busy processes already).
With ``tcp://HOST:PORT`` it connects to a running ``dask scheduler`` whose ``dask
worker`` processes have this package installed.

A worker lost mid-task (killed, out of memory, machine gone) is Dask's to handle: the
scheduler gives its tasks to another worker, up to ``distributed.scheduler.allowed-failures``
times (then the future raises ``KilledWorker``, recorded as an error). A run that fails
for a reason of its own (exit code 2 or 3) is a result, not an exception, so it is not
retried.
"""

from __future__ import annotations

import contextlib
import logging
import os
import uuid
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from dualarm_hil.host.campaign.bench import BenchReaper, BenchResult, Task, run_bench

log = logging.getLogger(__name__)


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _has_dashboard() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


@contextlib.contextmanager
def open_client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """A Dask client: of the cluster at ``scheduler``, or of a new in-process LocalCluster."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        with Client(scheduler, timeout="20s") as client:
            _register(client)
            yield client
        return
    cluster = LocalCluster(
        n_workers=workers or default_workers(), threads_per_worker=1, processes=True,
        host="127.0.0.1", dashboard_address="127.0.0.1:0",  # never on another interface
        silence_logs=logging.ERROR,
    )
    try:
        with Client(cluster) as client:
            _register(client)
            yield client
    finally:
        cluster.close()


def _register(client: Any) -> None:
    client.register_plugin(BenchReaper(), name=BenchReaper.name)


def dashboard_link(client: Any) -> str | None:
    """The cluster's dashboard address, None when it has none (bokeh not installed here)."""
    if not _has_dashboard():
        return None
    with contextlib.suppress(Exception):
        if "dashboard" in client.scheduler_info().get("services", {}):
            return str(client.dashboard_link)
    return None


def worker_threads(client: Any) -> int:
    """Threads over all workers of the cluster (runs at once)."""
    workers = client.scheduler_info().get("workers", {})
    return sum(int(w.get("nthreads", 1)) for w in workers.values())


def run_tasks(client: Any, tasks: Sequence[Task],
              on_result: Callable[[BenchResult], None]) -> None:
    """Submit every task and hand each result to ``on_result`` as it arrives.

    On an exception (Ctrl-C, SIGTERM, an ``on_result`` error) the unfinished tasks are
    cancelled before it propagates.
    """
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    futures = {client.submit(run_bench, task, key=f"bench-{task.key}-{token}", pure=False,
                             retries=0): task for task in tasks}
    try:
        for future in as_completed(futures):
            on_result(_outcome(future, futures[future]))
    finally:
        with contextlib.suppress(Exception):
            client.cancel([f for f in futures if not f.done()])


def _outcome(future: Any, task: Task) -> BenchResult:
    """The task's result, or an error result when its workers kept dying or it raised."""
    from distributed import KilledWorker

    try:
        result = future.result()
    except KilledWorker as error:
        return _error(task, f"worker lost while running it, too often: {error}")
    except Exception as error:  # the task itself raised (e.g. the worker lacks the package)
        return _error(task, f"task raised {type(error).__name__}: {error}")
    if not isinstance(result, BenchResult):
        return _error(task, f"task returned {type(result).__name__}")
    return result


def _error(task: Task, reason: str) -> BenchResult:
    return BenchResult(task.key, None, reason.splitlines()[0] if reason else reason, None, 0.0,
                       "", task.run_dir)
