"""Where window tasks run: in-process (default), Dask threads, a Dask ``LocalCluster`` or a cluster.

Results go to the block writer as they arrive. On Dask at most two tasks per worker are in
flight (so the writer's open blocks stay a bounded strip), failed tasks are retried, and a
worker lost mid-run only delays its window.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections import deque

from georay.errors import BadInput
from georay.reconstruct.worker import WindowTask, run_window, share_one_arena
from georay.reconstruct.writer import BlockWriter

RETRIES = 3


def _client(scheduler: str, workers: int | None):
    """A Dask distributed client for ``threads``, ``local`` or a scheduler address."""
    from distributed import Client, LocalCluster

    n = workers or os.cpu_count() or 1
    if scheduler == "threads":
        return Client(LocalCluster(processes=False, n_workers=1, threads_per_worker=n, dashboard_address=None))
    if scheduler == "local":
        return Client(local_cluster(n))
    if scheduler.startswith(("tcp://", "tls://", "ucx://")):
        try:
            return Client(scheduler, timeout="20s")
        except OSError as exc:
            raise BadInput(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc})") from None
    raise BadInput(f"--scheduler {scheduler!r}: choose local, threads or a scheduler address tcp://HOST:PORT")


def local_cluster(workers: int):
    """A Dask ``LocalCluster`` of ``workers`` single-threaded worker processes for window tasks.

    Dask's nanny starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536``, which also fixes glibc's mmap
    threshold: every large array of a window is then mapped and zeroed afresh (the Pleiades pair on two
    workers: 137 s, 141 s of it system time, against 54 s without). These workers start without it; the
    windows hand freed memory back themselves (:data:`georay.reconstruct.worker.TRIM_EVERY`).
    """
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)


def execute(tasks: list[WindowTask], blocks: dict, writer: BlockWriter, scheduler: str | None,
            workers: int | None, reporter, start: float = 0.1, end: float = 0.95) -> dict:
    """Run the window tasks and feed their results to the writer as they arrive.

    Args:
        tasks: the windows, in the order the writer prefers them.
        blocks: task index → the output blocks it touches.
        writer: receives every result.
        scheduler: None (in-process), ``threads``, ``local`` or a scheduler address.
        workers: workers of ``threads`` / ``local`` (None = the CPU cores); in-process, the
            threads that run windows side by side (None or 1: one window at a time, with torch's
            own threads).
        reporter: progress goes from ``start`` to ``end`` as windows finish.

    Returns:
        ``windows``, ``window_seconds`` (one per window), ``scheduler`` and, in-process, ``threads``
        or, on Dask, ``workers``.
    """
    stats = {"windows": len(tasks), "window_seconds": [], "scheduler": scheduler or "in-process"}

    def take(done: int, res) -> None:
        writer.add(res, blocks[res.index])
        stats["window_seconds"].append(res.seconds)
        reporter.progress(start + (end - start) * done / len(tasks), f"inference {done}/{len(tasks)}")

    if not scheduler:
        threads = max(1, min(workers or 1, len(tasks)))
        stats["threads"] = threads
        if threads == 1:
            for i, task in enumerate(tasks):
                take(i + 1, run_window(task))
            return stats
    if scheduler in (None, "threads", "local"):  # windows side by side: one torch thread each, the cores are theirs
        tasks = [dataclasses.replace(t, torch_threads=1) for t in tasks]
    if not scheduler:
        with _callers_torch_threads():
            _run_on_threads(tasks, take, threads)
        return stats
    client = _client(scheduler, workers)
    try:  # the "threads" cluster's tasks run in this process: they too leave its torch threads as they were
        with _callers_torch_threads():
            stats["workers"] = _run_on_dask(client, tasks, take, reporter)
    finally:
        cluster = getattr(client, "cluster", None)
        client.close()
        if cluster is not None and scheduler in ("threads", "local"):
            cluster.close()
    return stats


@contextlib.contextmanager
def _callers_torch_threads():
    """The calling process's torch threads as they were before, whatever its window tasks set."""
    import torch

    before = torch.get_num_threads()
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _run_on_threads(tasks: list[WindowTask], take, threads: int) -> None:
    """Windows on ``threads`` threads of this process (one model in memory; each task sets its
    thread's torch threads, ``WindowTask.torch_threads``).

    A window's many small tensor operations use a second core poorly; two windows at once use it
    fully. At most two windows per thread are in flight, and results reach the writer in task
    order, so the output does not depend on which thread finished first.
    """
    from concurrent.futures import ThreadPoolExecutor

    share_one_arena()
    with ThreadPoolExecutor(threads, thread_name_prefix="georay-window") as pool:
        queue, in_flight, done = deque(tasks), deque(), 0
        while queue or in_flight:
            while queue and len(in_flight) < 2 * threads:
                in_flight.append(pool.submit(run_window, queue.popleft()))
            res = in_flight.popleft().result()
            done += 1
            take(done, res)


def _run_on_dask(client, tasks: list[WindowTask], take, reporter) -> int:
    """Submit the tasks, two per worker in flight; ``take(done, result)`` each result. Returns the workers."""
    from distributed import as_completed

    n_workers = max(1, len(client.scheduler_info()["workers"]))
    reporter.log(f"Dask scheduler {client.scheduler.address} with {n_workers} worker(s)")
    queue = deque(tasks)
    in_flight = as_completed()
    for _ in range(min(len(queue), 2 * n_workers)):
        in_flight.add(client.submit(run_window, queue.popleft(), retries=RETRIES, pure=False))
    done = 0
    for fut in in_flight:
        res = fut.result()
        fut.release()
        done += 1
        take(done, res)
        if queue:
            in_flight.add(client.submit(run_window, queue.popleft(), retries=RETRIES, pure=False))
    return n_workers
