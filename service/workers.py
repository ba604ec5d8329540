"""The bounded worker pool: CPU-bound jobs off the event loop, with admission control.

Capacity. At most ``size`` jobs run at once (one per worker) and at most ``queue_size``
more wait for a worker. A request that finds ``size + queue_size`` jobs in flight is
refused at once with `Overloaded` (503 + ``Retry-After``), before anything is queued:
the server never holds more work than it can finish in reasonable time.

Time limit. ``run`` waits at most ``timeout`` seconds (queueing included) and then raises
`WorkTimeout` (504). A job that has not started yet is cancelled; one that is running
cannot be interrupted (neither a thread nor a pool process can be stopped safely in the
middle of a C call), so it runs to the end in the background and its result is dropped.
Its slot stays taken until it really finishes, so timed-out work still counts against
the capacity and a burst of slow requests cannot pile up unbounded background work.

Kinds. ``"process"`` (the default) runs each job in a spawned worker process: the
current renderer holds the GIL for much of its work (measured: two threads on two cores
run four 1 MP jobs *slower* than one thread does), so threads do not scale, processes do;
a job crosses the process boundary as bytes in, bytes out (a few ms for a 1 MP image).
``"thread"`` runs jobs in threads of the server process: no start-up cost and no copies,
which pays off once the renderer releases the GIL.

A lost worker loses only its own job. Each worker is an executor of its own (a
``ProcessPoolExecutor`` or ``ThreadPoolExecutor`` of one), and the pool hands a job to an
idle worker only, keeping the queue itself. A worker process that dies (killed for memory,
say) breaks its executor alone: that executor is replaced by a fresh one, which starts and
warms up at once, and the job that was on it is run again, ``retries`` times at most (jobs
are pure functions of their bytes), on whichever worker is idle first; then it fails with
`WorkerLost` (503). Jobs running on the other workers, and those queued, are untouched.
(One ``ProcessPoolExecutor`` of ``size`` would fail every pending job when one of its
processes dies.)
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import BrokenExecutor, Executor, Future
from dataclasses import dataclass
from functools import partial
from typing import Any, Literal, TypeVar

from . import jobs
from .errors import Overloaded, WorkerLost, WorkTimeout

__all__ = ["WorkerPool"]

logger = logging.getLogger("service.workers")

T = TypeVar("T")


#: Put in the idle queue by `WorkerPool.shutdown` for the jobs still waiting.
_SHUT_DOWN = -1


@dataclass
class _Attempt:
    """The future of a job's latest run in a worker (None before its first)."""

    future: Future[Any] | None = None


class WorkerPool:
    """A fixed pool of workers with a bounded admission queue and per-job time limits.

    Parameters
    ----------
    size : int
        Number of workers (jobs running at once).
    queue_size : int
        Jobs admitted beyond the running ones.
    kind : {"process", "thread"}
        Worker processes or threads (see the module docstring).
    retry_after : int
        Seconds suggested to refused clients.
    warm : bool
        Run the warm-up job in every worker as it starts.
    retries : int
        Runs again of a job whose worker died under it, before `WorkerLost`.
    on_worker_lost : callable, optional
        Called (without arguments, from any thread) each time a worker dies.

    Notes
    -----
    A pool serves the event loop that calls `run` (the application's).
    """

    def __init__(self, size: int, queue_size: int, *, kind: Literal["process", "thread"],
                 retry_after: int = 1, warm: bool = True, retries: int = 1,
                 on_worker_lost: Callable[[], None] | None = None) -> None:
        if size < 1:
            raise ValueError(f"size must be at least 1, got {size}")
        if queue_size < 0:
            raise ValueError(f"queue_size must be non-negative, got {queue_size}")
        if retries < 0:
            raise ValueError(f"retries must be non-negative, got {retries}")
        if kind not in ("process", "thread"):
            raise ValueError(f"kind must be 'process' or 'thread', got {kind!r}")
        self.size = size
        self.queue_size = queue_size
        self.kind = kind
        self.retry_after = retry_after
        self.warm = warm
        self.retries = retries
        self.on_worker_lost = on_worker_lost
        self._workers: list[Executor] = []  # one executor of one worker each
        self._idle: asyncio.Queue[int] | None = None  # indices of idle workers
        self._loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()
        self._in_flight = 0
        self._ready = False

    # ----------------------------------------------------------------------------------
    # state

    @property
    def capacity(self) -> int:
        """Jobs admitted at most: running plus queued."""
        return self.size + self.queue_size

    @property
    def in_flight(self) -> int:
        """Jobs admitted and not finished (including timed-out ones still running)."""
        return self._in_flight

    @property
    def queued(self) -> int:
        """Admitted jobs waiting for a worker."""
        return max(0, self._in_flight - self.size)

    @property
    def started(self) -> bool:
        """Whether the workers' executors exist."""
        return bool(self._workers)

    @property
    def ready(self) -> bool:
        """Whether the pool is started and every worker has warmed up."""
        return self._ready and self.started

    # ----------------------------------------------------------------------------------
    # life cycle

    def start(self) -> None:
        """Create the executors (worker processes start on first use or in `warm_up`)."""
        with contextlib.suppress(RuntimeError):  # called outside a loop: bound in `run`
            self._loop = asyncio.get_running_loop()
        if self._workers:
            return
        self._workers = [self._new_executor(index) for index in range(self.size)]
        self._idle = asyncio.Queue()
        for index in range(self.size):
            self._idle.put_nowait(index)

    async def warm_up(self) -> None:
        """Start every worker, let it run its initializer (the warm-up), then be ready."""
        self.start()
        tic = time.perf_counter()
        futures = [worker.submit(jobs.worker_info) for worker in self._workers]
        infos = await asyncio.gather(*(asyncio.wrap_future(f) for f in futures))
        self._ready = True
        logger.info("%d %s workers ready in %.2f s: %s", self.size, self.kind,
                    time.perf_counter() - tic, infos)

    def shutdown(self) -> None:
        """Cancel queued jobs and stop the workers.

        Worker threads finish their current job. Worker processes are terminated (and
        killed after 2 s): the server calls this after uvicorn's graceful shutdown has
        let the requests in flight finish, and a pool process left behind would live on
        (it holds both ends of its task queue, so it never sees its parent go).
        """
        self._ready = False
        with self._lock:
            workers, self._workers = self._workers, []
        idle, self._idle = self._idle, None
        if idle is not None:  # wake the jobs waiting for a worker: they fail (WorkerLost)
            self._call_in_loop(lambda: [idle.put_nowait(_SHUT_DOWN)
                                        for _ in range(self.capacity)])
        _stop_executors(workers)

    def _new_executor(self, index: int) -> Executor:
        if self.kind == "process":
            return concurrent.futures.ProcessPoolExecutor(
                max_workers=1,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=jobs.init_worker,
                initargs=(self.warm, True, os.getpid()),  # (warm, process, parent)
            )
        return concurrent.futures.ThreadPoolExecutor(
            max_workers=1,
            thread_name_prefix=f"retarget-worker-{index}",
            initializer=partial(jobs.init_worker, self.warm),
        )

    def _replace_broken(self, index: int, broken: Executor) -> None:
        """Swap worker ``index``'s broken executor (its process died) for a fresh one."""
        with self._lock:
            if index >= len(self._workers) or self._workers[index] is not broken:
                return  # already replaced, or shut down
            fresh = self._new_executor(index)
            self._workers[index] = fresh
        logger.error("worker %d died; starting a new one", index)
        broken.shutdown(wait=False, cancel_futures=True)
        if self.on_worker_lost is not None:
            self.on_worker_lost()
        # spawn and warm up now, not at the next job
        fresh.submit(jobs.worker_info).add_done_callback(
            partial(_log_replaced, index, time.perf_counter()))

    def _call_in_loop(self, fn: Callable[[], Any]) -> None:
        """``fn()`` in the pool's event loop thread (now, when that is this thread)."""
        loop = self._loop
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if loop is None or loop is running or loop.is_closed():
            fn()
        else:
            loop.call_soon_threadsafe(fn)

    def _worker_done(self, index: int, worker: Executor, idle: asyncio.Queue[int],
                     future: Future[Any]) -> None:
        """A job left worker ``index`` (called in any thread): back on the loop's side."""
        loop = self._loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):  # the loop is closed: the pool is gone
                loop.call_soon_threadsafe(self._worker_idle, index, worker, idle, future)

    def _worker_idle(self, index: int, worker: Executor, idle: asyncio.Queue[int],
                     future: Future[Any]) -> None:
        """Replace worker ``index`` if it broke under ``future``; then it is idle.

        ``idle`` is the queue of the pool's life the job ran in (after a shutdown and a new
        start, an index of the old workers must not enter the new queue).
        """
        if not future.cancelled() and isinstance(future.exception(), BrokenExecutor):
            self._replace_broken(index, worker)
        idle.put_nowait(index)

    # ----------------------------------------------------------------------------------
    # work

    def _admit(self) -> None:
        with self._lock:
            if self._in_flight >= self.capacity:
                raise Overloaded(
                    f"all {self.size} workers are busy and the queue of {self.queue_size} is "
                    f"full; retry in {self.retry_after} s",
                    headers={"Retry-After": str(self.retry_after)},
                )
            self._in_flight += 1

    def _release(self, _future: Future[Any] | None = None) -> None:
        with self._lock:
            self._in_flight -= 1

    async def run(self, fn: Callable[[Any], T], job: Any, *, timeout: float) -> tuple[T, float]:
        """Run ``fn(job)`` in a worker; returns (result, seconds waited for a worker).

        Raises
        ------
        Overloaded
            At once, when ``size + queue_size`` jobs are in flight.
        WorkTimeout
            After ``timeout`` seconds (the job is cancelled if it has not started).
        WorkerLost
            The worker process died during the job, and during its retries.
        Exception
            Whatever ``fn`` raised (e.g. the library's ValueError).
        """
        self.start()
        self._loop = asyncio.get_running_loop()
        self._admit()
        submitted = time.monotonic()
        attempt = _Attempt()
        try:
            result = await asyncio.wait_for(self._execute(fn, job, attempt), timeout)
        except TimeoutError:
            raise WorkTimeout(
                f"processing took longer than the limit of {timeout:g} s"
            ) from None
        finally:
            # the slot is held until the work really ends (a timed-out job runs on)
            latest = attempt.future
            if latest is None or latest.done():
                self._release()
            else:
                latest.add_done_callback(self._release)
        started = getattr(result, "started", submitted)
        return result, max(0.0, started - submitted)

    async def _execute(self, fn: Callable[[Any], T], job: Any, attempt: _Attempt) -> T:
        """Wait for an idle worker, run the job there; again if the worker dies."""
        idle = self._idle
        assert idle is not None
        runs_left = self.retries
        while True:
            index = await idle.get()  # cancelled here, the job never starts
            if index == _SHUT_DOWN or index >= len(self._workers):
                raise WorkerLost("the worker pool is shut down")
            worker = self._workers[index]
            try:
                if _process_exited(worker):  # before its executor noticed (under load, 0.5 s)
                    raise BrokenExecutor("the worker process exited while idle")
                future = worker.submit(fn, job)
            except BrokenExecutor:  # it died while idle: a fresh one, the job not counted
                self._replace_broken(index, worker)
                idle.put_nowait(index)
                continue
            attempt.future = future
            future.add_done_callback(partial(self._worker_done, index, worker, idle))
            try:
                # a cancel (the time limit) only stops a job that has not started
                return await asyncio.wrap_future(future)
            except BrokenExecutor as exc:
                if runs_left == 0:
                    raise WorkerLost(f"a worker stopped during the job: {exc}") from exc
                runs_left -= 1
                logger.warning("worker %d died during a job; running it again", index)


def _stop_executors(workers: list[Executor]) -> None:
    """Shut the executors down, terminate their processes (kill those left after 2 s) and
    wait for the process executors' manager threads to end."""
    processes = [process for worker in workers
                 for process in (getattr(worker, "_processes", None) or {}).values()]
    # shutdown(wait=False) forgets a process executor's manager thread without joining
    # it, and that thread holds the executor's queues until it ends. Their named
    # semaphores must be freed before the server ends: uvicorn ends it by the SIGTERM it
    # re-raises, which runs no finalizers, and the resource tracker then warned of 5-10
    # "leaked semaphore objects" at every stop after jobs had run.
    managers = [thread for worker in workers
                if (thread := getattr(worker, "_executor_manager_thread", None)) is not None]
    for worker in workers:
        worker.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=2)
        if process.is_alive():  # pragma: no cover - a worker ignoring SIGTERM
            process.kill()
            process.join(timeout=1)
    for thread in managers:  # it ends once it sees the processes gone
        thread.join(timeout=5)


def _process_exited(worker: Executor) -> bool:
    """Whether a process worker's process has exited (its executor may not know yet)."""
    processes = getattr(worker, "_processes", None) or {}
    return any(not process.is_alive() for process in list(processes.values()))


def _log_replaced(index: int, tic: float, started: Future[Any]) -> None:
    if not started.cancelled() and started.exception() is None:
        logger.warning("worker %d replaced, warm in %.2f s", index, time.perf_counter() - tic)
