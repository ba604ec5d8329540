"""A worker process killed (SIGKILL) mid-job loses only its own job; the warm-up.

In process: a `WorkerPool` of two real worker processes runs three jobs, one worker is
killed while it runs one; without retries exactly that job fails with `WorkerLost`, with
one retry it runs again and all three finish. Live: the same with a burst of three real
retargets against a uvicorn server, the jobs made long by a small cell.
"""

from __future__ import annotations

import asyncio
import os
import re
import signal
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx2 as httpx
import numpy as np
import pytest
from conftest import bench_module
from prometheus_client.parser import text_string_to_metric_families

from retarget.imageio import encode_image
from service import jobs
from service.errors import WorkerLost
from service.workers import WorkerPool

if TYPE_CHECKING:
    from conftest import LiveServer

#: The worker-process helpers (/proc) of bench/worker_loss.py.
WORKER_LOSS = bench_module("worker_loss")
needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")


def test_warm_up_runs_the_jobs_of_requests(monkeypatch: pytest.MonkeyPatch) -> None:
    results: list[jobs.JobResult] = []

    def spy(run: Any) -> Any:
        def wrapped(job: Any) -> jobs.JobResult:
            results.append(run(job))
            return results[-1]
        return wrapped

    monkeypatch.setattr(jobs, "run_retarget", spy(jobs.run_retarget))
    monkeypatch.setattr(jobs, "run_importance", spy(jobs.run_importance))
    jobs.warm_up()  # raises if a stage fails (a worker only logs it)
    assert [(r.format, r.media_type, r.width, r.height) for r in results] == [
        ("jpeg", "image/jpeg", 512, 288), ("webp", "application/json", 384, 512),
        ("png", "image/png", 512, 512)]
    assert all(results[0].timings[stage] > 0 for stage in jobs.PIPELINE_STAGES)


def pid_then_sleep(args: tuple[str, str, float]) -> int:
    """A job (module-level: pickled into spawned workers): note this pid, sleep, return it."""
    directory, tag, seconds = args
    Path(directory, tag).write_text(str(os.getpid()))
    time.sleep(seconds)
    return os.getpid()


async def _wait_for(predicate: Any, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        await asyncio.sleep(0.02)


def test_shutdown_fails_the_jobs_waiting_for_a_worker() -> None:
    async def scenario() -> None:
        pool = WorkerPool(1, 2, kind="thread", warm=False)
        pool.start()
        running = asyncio.create_task(pool.run(time.sleep, 0.3, timeout=10))
        waiting = asyncio.create_task(pool.run(time.sleep, 0.3, timeout=10))
        await _wait_for(lambda: pool.in_flight == 2)
        await asyncio.sleep(0.05)
        tic = time.monotonic()
        pool.shutdown()
        with pytest.raises(WorkerLost, match="shut down"):
            await waiting
        assert time.monotonic() - tic < 0.2  # at once, not at its time limit
        await running  # a worker thread finishes its job
        assert pool.in_flight == 0

    asyncio.run(scenario())


@pytest.mark.slow
@needs_proc
def test_pool_a_killed_worker_fails_or_retries_only_its_job(tmp_path: Path) -> None:
    lost: list[int] = []

    async def burst(pool: WorkerPool, phase: str) -> tuple[int, list[Any]]:
        directory = tmp_path / phase
        directory.mkdir()
        tags = [f"job{n}" for n in range(3)]
        tasks = [asyncio.create_task(pool.run(pid_then_sleep, (str(directory), tag, 1.5),
                                              timeout=60)) for tag in tags]
        await _wait_for(lambda: len(list(directory.iterdir())) == 2)  # both workers busy
        victim = int((directory / next(p.name for p in sorted(directory.iterdir()))).read_text())
        os.kill(victim, signal.SIGKILL)
        return victim, await asyncio.gather(*tasks, return_exceptions=True)

    async def scenario() -> None:
        pool = WorkerPool(2, 2, kind="process", warm=False, retries=0,
                          on_worker_lost=lambda: lost.append(1))
        try:
            await pool.warm_up()
            victim, results = await burst(pool, "no-retry")
            failed = [r for r in results if isinstance(r, BaseException)]
            assert len(failed) == 1 and isinstance(failed[0], WorkerLost), results
            pids = [r[0] for r in results if not isinstance(r, BaseException)]
            assert len(pids) == 2 and victim not in pids  # the others finished elsewhere
            assert lost == [1] and pool.in_flight == 0

            pool.retries = 1
            victim, results = await burst(pool, "retry")
            assert not [r for r in results if isinstance(r, BaseException)], results
            assert victim not in [r[0] for r in results]
            assert lost == [1, 1] and pool.in_flight == 0
            again, _ = await pool.run(pid_then_sleep, (str(tmp_path), "after", 0.0),
                                      timeout=60)
            assert again != victim

            # a worker dying while idle costs no job, even without retries
            os.kill(again, signal.SIGKILL)
            await asyncio.sleep(0.5)  # it has exited (its executor may not know yet)
            pool.retries = 0
            results = await asyncio.gather(*(
                pool.run(pid_then_sleep, (str(tmp_path), f"idle{n}", 0.0), timeout=60)
                for n in range(2)))
            assert again not in [pid for pid, _ in results]
            assert lost == [1, 1, 1] and pool.in_flight == 0
        finally:
            pool.shutdown()

    asyncio.run(scenario())


# --------------------------------------------------------------------------------- live


def _sample(server: LiveServer, name: str) -> float:
    for family in text_string_to_metric_families(server.metrics()):
        for sample in family.samples:
            if sample.name == name and not sample.labels:
                return sample.value
    raise AssertionError(f"no sample {name}")


@pytest.fixture
def two_worker_server(server_logs: Path) -> Any:
    from conftest import start_server, stop_server

    server = start_server(server_logs, "worker-loss", {"RETARGET_WORKERS": "2",
                                                       "RETARGET_QUEUE_SIZE": "4"})
    yield server
    stop_server(server)


@pytest.mark.slow
@needs_proc
def test_live_sigkill_during_a_burst_loses_no_request(two_worker_server: LiveServer,
                                                      astronaut: np.ndarray) -> None:
    from conftest import small

    server = two_worker_server
    fields = {"aspect": "16:9", "cell": "3"}  # a fine mesh: a long solve
    for side in (256, 512, 1024):  # the smallest photo whose job lasts a second here
        data = encode_image(small(astronaut, side), "png")
        probe = httpx.post(server.url + "/retarget", files={"image": ("a.png", data)},
                           data=fields, timeout=120)
        assert probe.status_code == 200, probe.text
        work = re.search(r"work=([0-9.]+)ms", probe.headers["x-retarget-timings"])
        if work is not None and float(work.group(1)) > 1000:
            break
    width, height = probe.headers["x-retarget-width"], probe.headers["x-retarget-height"]

    def call(_: int) -> tuple[httpx.Response, float]:
        response = httpx.post(server.url + "/retarget", files={"image": ("a.png", data)},
                              data=fields, timeout=60)
        return response, time.monotonic()

    workers = WORKER_LOSS.children(server.process.pid)
    assert len(workers) == 2, workers
    with ThreadPoolExecutor(3) as threads:
        answers = [threads.submit(call, n) for n in range(3)]
        deadline = time.monotonic() + 20
        while _sample(server, "retarget_jobs_in_flight") < 3:
            assert time.monotonic() < deadline, "the burst did not arrive"
            time.sleep(0.02)
        before = {pid: WORKER_LOSS.cpu_ticks(pid) for pid in workers}
        time.sleep(0.3)
        busy = [pid for pid in workers if WORKER_LOSS.cpu_ticks(pid) > before[pid]]
        assert busy, "no worker is computing: make the jobs longer"
        os.kill(busy[0], signal.SIGKILL)
        killed = time.monotonic()
        results = [answer.result() for answer in answers]

    for response, _ in results:
        assert response.status_code == 200, response.text
        assert response.headers["x-retarget-width"] == width
        assert response.headers["x-retarget-height"] == height
    # the job run again on another worker gives the same bytes as the others
    assert {response.content for response, _ in results} == {probe.content}
    assert _sample(server, "retarget_workers_lost_total") == 1
    assert _sample(server, "retarget_jobs_in_flight") == 0
    log = server.log.read_text()
    assert "died during a job; running it again" in log, log
    print(f"answers {[round(done - killed, 2) for _, done in results]} s after the kill")
    deadline = time.monotonic() + 30  # the replacement warms up, the pool is whole again
    while len(WORKER_LOSS.children(server.process.pid)) != 2 or "replaced, warm in" not in log:
        assert time.monotonic() < deadline, log
        time.sleep(0.1)
        log = server.log.read_text()
    assert busy[0] not in WORKER_LOSS.children(server.process.pid)
