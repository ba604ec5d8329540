"""``retarget batch``: many images, planned once, run by one of four executors.

Plan, then run:

1. The inputs (files, folders, globs) become a list of files (:func:`discover`); a
   folder contributes its images (by extension; recursively with ``-r``, keeping the
   sub-folders under the output folder), skipping hidden files and anything inside the
   output folder.
2. :func:`retarget.cli.plan.plan` gives each file an output path from ``--name``;
   existing outputs are skipped unless ``--overwrite``, two inputs claiming one output is
   a failure of the second.
3. An executor runs :func:`retarget.cli.job.run_task` on every task; they differ only in
   where it runs:

   ==============  ======================  ========================================
   option          executor                ``run_task`` runs
   ==============  ======================  ========================================
   ``--jobs 1``    :func:`_run_here`       in this process, single-threaded
   ``--jobs N``    :func:`_run_processes`  in N spawned processes, single-threaded
   ``--server``    :func:`_run_threads`    in N threads, each sending its image
   ``--cluster``   ``_run_on_cluster``     on Dask workers (paths or fsspec URLs)
   ==============  ======================  ========================================

   They are :data:`EXECUTORS`, each called as ``executor(tasks, run)`` with a
   :class:`~retarget.cli.job.Run`; for the cluster, ``tasks`` is a lazy stream, listed
   and planned as it is consumed (:mod:`retarget.cli.cluster`).

Outputs are written with temp + rename, so an interrupted batch leaves only complete
files. Ctrl-C stops submitting, cancels what is queued, terminates the running workers
(their temporary files are removed), prints a summary and exits 130; rerunning the same
command resumes, since existing outputs are skipped. A batch started with SIGINT ignored
(a background job of a shell script) keeps ignoring it, whatever ``--jobs``.
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import json
import multiprocessing
import os
import re
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import (
    FIRST_COMPLETED,
    Future,
    ProcessPoolExecutor,
    ThreadPoolExecutor,
    wait,
)
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, TextIO

from retarget.cli.job import (
    LOCAL_FILES,
    Executor,
    Run,
    is_committing,
    load_mask,
    prepare_worker,
    reported,
    run_task,
)
from retarget.cli.options import (
    IMAGE_SUFFIXES,
    SINGLE_THREAD_ENV,
    RetargetOptions,
    UsageError,
    add_retarget_arguments,
    add_server_arguments,
)
from retarget.cli.plan import Found, Task, inside, make_record, plan
from retarget.cli.progress import Progress, format_duration

__all__ = ["Reporter", "add_parser", "run_batch"]

NAME_FIELDS = ("stem", "ext", "format", "aspect", "width", "height")
DEFAULT_NAME = "{stem}.{ext}"
#: Seconds granted to terminated workers before they are killed.
TERMINATE_GRACE = 5.0
_TEMP_FILE = re.compile(r"\.(?P<name>.+)\.[0-9a-f]{12}\.tmp")

DESCRIPTION = """\
Retarget many images. INPUTS are files, folders (their images; sub-folders too with -r)
and glob patterns ('photos/**/*.jpg' with -r). Outputs go to --out-dir, named by --name,
in the input's format unless --format; existing outputs are skipped unless --overwrite.
A failing image does not stop the batch: failures are listed at the end and the exit
status is 1 (0 when all succeeded, 2 for usage errors, 130 when interrupted)."""

EPILOG = """\
--name fields: {stem} (input name without extension), {ext} (the input's extension, or
the output format's when --format changes it), {format} (jpeg, png, ...), {aspect} (the
target, e.g. 16x9 or 800x600), {width} and {height} (output size in pixels).

examples:
  retarget batch photos/ -r --out-dir square/ --aspect 1:1
  retarget batch 'shots/*.png' --out-dir wide/ --aspect 16:9 --name '{stem}-{width}x{height}.{ext}'
  retarget batch photos/ --out-dir out/ --size 800x600 --report report.jsonl --jobs 4
  retarget batch photos/ --out-dir out/ --aspect 4:3 --server http://127.0.0.1:8000
  retarget batch s3://bucket/photos/ -r --out-dir s3://bucket/wide/ --aspect 16:9 \\
      --cluster tcp://scheduler:8786 --report report.jsonl
  retarget batch photos/ --out-dir out/ --aspect 1:1 --cluster local:4"""


def add_parser(commands: argparse._SubParsersAction, parents: list) -> None:
    """Register ``batch``."""
    parser = commands.add_parser(
        "batch", prog="retarget batch", parents=parents,
        help="retarget many images in parallel (files, folders, globs)",
        description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("inputs", nargs="+", metavar="INPUT",
                        help="image files, folders or glob patterns")
    parser.add_argument("--out-dir", "-O", required=True, metavar="DIR",
                        help="output folder (created if missing)")
    parser.add_argument("--name", default=DEFAULT_NAME, metavar="PATTERN",
                        help="output file name pattern (default: %(default)s)")
    parser.add_argument("-r", "--recursive", action="store_true",
                        help="descend into sub-folders of folder inputs ('**' in globs)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing outputs (default: skip those images)")
    parser.add_argument("--jobs", "-j", type=_jobs, default=None, metavar="N",
                        help="worker processes (1: in this process; with --server: "
                        "requests in flight); default: the number of cores "
                        f"({os.cpu_count() or 1})")
    parser.add_argument("--report", metavar="FILE.jsonl",
                        help="write a JSON line per image: input, output, status, sizes, "
                        "timings (seconds), energy, error")
    parser.add_argument("--quiet", action="store_true",
                        help="no per-image lines or progress bar, only the summary")
    add_retarget_arguments(parser, relative_points=True)
    add_server_arguments(parser)
    cluster = parser.add_argument_group("cluster processing (pip install "
                                        "'retarget[distributed]')")
    cluster.add_argument("--cluster", metavar="ADDRESS",
                         help="run on a Dask distributed cluster: the scheduler's address "
                         "(tcp://HOST:8786), or local:N for N worker processes on this "
                         "machine; INPUTs and --out-dir may then be fsspec URLs the workers "
                         "can reach (s3://bucket/photos/, file://..., memory://...)")
    parser.set_defaults(handler=run_batch)


def _jobs(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"jobs must be an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"jobs must be at least 1, got {value}")
    return value


# -------------------------------------------------------------------------- planning

def check_pattern(pattern: str) -> None:
    """Reject a ``--name`` pattern with unknown fields or that leaves the output folder."""
    sample = dict.fromkeys(NAME_FIELDS, "x")
    try:
        name = pattern.format(**sample)
    except KeyError as error:
        raise UsageError(f"--name: unknown field {{{error.args[0]}}}; the fields are "
                         + ", ".join("{" + f + "}" for f in NAME_FIELDS)) from None
    except (ValueError, IndexError) as error:
        raise UsageError(f"--name: bad pattern {pattern!r}: {error}") from None
    parts = Path(name).parts
    if not name or Path(name).is_absolute() or ".." in parts or name.endswith(("/", os.sep)):
        raise UsageError(f"--name must give a relative file name inside --out-dir, got "
                         f"{pattern!r}")


def discover(inputs: list[str], *, recursive: bool, out_dir: Path
             ) -> tuple[list[tuple[Path, Path]], list[dict[str, Any]]]:
    """Files to process as (file, sub-folder of the output), and records of bad inputs."""
    found: list[tuple[Path, Path]] = []
    missing: list[dict[str, Any]] = []
    seen: set[Path] = set()
    out_resolved = out_dir.resolve()

    def add(path: Path, relative: Path) -> None:
        key = path.resolve()
        if key not in seen:
            seen.add(key)
            found.append((path, relative))

    for text in inputs:
        path = Path(text)
        if path.is_dir():
            for file, relative in _folder_images(path, recursive, out_resolved):
                add(file, relative)
        elif path.exists():
            add(path, Path())
        elif glob.has_magic(text):
            matches = sorted(glob.glob(text, recursive=recursive))
            files = [Path(m) for m in matches
                     if Path(m).is_file() and Path(m).suffix.lower() in IMAGE_SUFFIXES]
            if not files:
                missing.append(make_record(text, None, "failed",
                                           error="no image files match this pattern"))
            for file in files:
                if not inside(file.resolve().as_posix(), out_resolved.as_posix()):
                    add(file, Path())
        else:
            missing.append(make_record(text, None, "failed",
                                       error="no such file or directory"))
    return found, missing


def _folder_images(folder: Path, recursive: bool, out_dir: Path) -> Iterator[tuple[Path, Path]]:
    candidates = folder.rglob("*") if recursive else folder.iterdir()
    for path in sorted(candidates):
        relative = path.relative_to(folder)
        if any(part.startswith(".") for part in relative.parts):
            continue
        if path.suffix.lower() not in IMAGE_SUFFIXES or not path.is_file():
            continue
        if inside(path.resolve().as_posix(), out_dir.as_posix()):
            continue
        yield path, relative.parent


# -------------------------------------------------------------------------- running


def run_batch(args: argparse.Namespace) -> int:
    """The ``batch`` command; returns the exit status."""
    options = RetargetOptions.from_args(args)
    check_pattern(args.name)
    if getattr(args, "cluster", None):
        from retarget.cli.cluster import require_distributed

        require_distributed()
        from retarget.cli.cluster import run_cluster_batch

        return run_cluster_batch(args, options, lambda total: Reporter(args, total),
                                 EXECUTORS["cluster"])
    out_dir = Path(args.out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"--out-dir {args.out_dir!r} is not a folder")
    if not args.server:
        return _run_local_listing(args, options, out_dir, None)
    from retarget.cli.client import ServiceClient

    with ServiceClient(args.server, timeout=args.timeout, retries=args.retries) as client:
        return _run_local_listing(args, options, out_dir, client)


def _run_local_listing(args: argparse.Namespace, options: RetargetOptions, out_dir: Path,
                       client: Any) -> int:
    """List, plan and run the inputs with one of :data:`EXECUTORS`."""
    stop = client.stop if client is not None else threading.Event()
    if options.protect:
        _check_mask(options.protect, remote=client is not None)
    found, bad = discover(args.inputs, recursive=args.recursive, out_dir=out_dir)
    if not found and not bad:
        raise ValueError("no images found in " + ", ".join(args.inputs))
    out_dir.mkdir(parents=True, exist_ok=True)
    items = [Found(str(path), relative.as_posix() if relative.parts else "")
             for path, relative in found]
    planned = list(plan(items, options, out_dir=str(out_dir), pattern=args.name,
                        overwrite=args.overwrite, files=LOCAL_FILES))
    tasks = [item for item in planned if isinstance(item, Task)]
    if client is not None and tasks:
        client.check_reachable()
    jobs = min(args.jobs or os.cpu_count() or 1, max(1, len(tasks)))

    reporter = Reporter(args, len(bad) + len(planned))
    run = Run(options, jobs, bool(args.debug), reporter.finish, client, stop)
    executor = EXECUTORS["server" if client is not None else "here" if jobs == 1
                         else "processes"]
    interrupted = False
    try:
        for record in [*bad, *(item for item in planned if not isinstance(item, Task))]:
            run.finish(record)
        interrupted = not executor(tasks, run)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        reporter.end()
    return reporter.close(interrupted=interrupted)


class Reporter:
    """Where a batch's records go: the JSONL report, the progress, the summary.

    :meth:`finish` takes each record once; :meth:`close` ends the progress, closes the
    report, prints the summary and gives the exit status (0, 1 if some failed, 130 if
    interrupted).
    """

    def __init__(self, args: argparse.Namespace, total: int) -> None:
        self.total = total
        self.debug = bool(getattr(args, "debug", False))
        self.report = open(args.report, "w", encoding="utf-8") if args.report else None
        self.progress = Progress(total, sys.stderr, bar=sys.stderr.isatty(),
                                 quiet=args.quiet)
        self.summary = Summary()
        self.started = time.perf_counter()
        self._closed = False

    def finish(self, record: dict[str, Any]) -> None:
        """Count, show and report one image."""
        self.summary.add(record)
        self.progress.update(record)
        if self.report is not None:
            self.report.write(json.dumps(record, default=_jsonable) + "\n")
            self.report.flush()
        if self.debug and record.get("traceback"):
            sys.stderr.write(record["traceback"])

    def end(self) -> None:
        """End the progress line and close the report (once; also on errors)."""
        if not self._closed:
            self._closed = True
            self.progress.close()
            if self.report is not None:
                self.report.close()

    def close(self, *, interrupted: bool) -> int:
        """End the batch and print the summary; the exit status."""
        self.end()
        self.summary.print(sys.stderr, time.perf_counter() - self.started, total=self.total,
                           interrupted=interrupted)
        if interrupted:
            return 130
        return 1 if self.summary.failed else 0


def _check_mask(path: str, *, remote: bool) -> None:
    """Fail early, once, on an unreadable ``--protect`` mask."""
    if remote:
        LOCAL_FILES.read(path)
    else:
        load_mask(path)


def _run_here(tasks: Iterable[Task], run: Run) -> bool:
    """``--jobs 1``: one image after the other in this process, single-threaded.

    Ctrl-C interrupts the running image (its temporary file is removed), except while
    its output is being committed: then it takes effect once the image is reported.
    """
    import cv2

    deferred: list[int] = []

    def on_sigint(signum: int, frame: Any) -> None:
        if is_committing():
            deferred.append(signum)
        else:
            raise KeyboardInterrupt

    # An ignored SIGINT stays ignored, as with --jobs N (_deferred_sigint).
    in_main = (threading.current_thread() is threading.main_thread()
               and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN)
    previous_handler = signal.signal(signal.SIGINT, on_sigint) if in_main else None
    previous = cv2.getNumThreads()
    cv2.setNumThreads(1)
    reported()  # no mark left by an earlier batch of this process defers the first image
    try:
        for task in tasks:
            run.finish(run_task(task, run.options, threads=1, debug=run.debug))
            reported()  # a Ctrl-C from the commit until here was deferred
            if deferred:
                raise KeyboardInterrupt
    finally:
        cv2.setNumThreads(previous)
        if in_main:
            signal.signal(signal.SIGINT, previous_handler)
    return True


def _run_threads(tasks: Iterable[Task], run: Run) -> bool:
    """``--server``: ``jobs`` requests in flight.

    On Ctrl-C, queued requests are cancelled, waits between retries end, and answers
    arriving afterwards are not written; requests already writing finish and are
    reported.
    """
    pending: dict[Future, Task] = {}
    with ThreadPoolExecutor(run.jobs, thread_name_prefix="retarget-client") as executor:
        def submit(task: Task) -> Future:
            return executor.submit(run_task, task, run.options, client=run.client,
                                   debug=run.debug, stop=run.stop)

        try:
            _drive(tasks, submit, run.jobs, run.finish, pending)
        except KeyboardInterrupt:
            run.stop.set()
            with _sigint_ignored():
                executor.shutdown(wait=True, cancel_futures=True)
                _finish_completed(pending, run.finish)
            return False
    return True


def _finish_completed(pending: dict[Future, Task],
                      finish: Callable[[dict[str, Any]], None]) -> bool:
    """Report the images that completed while the batch was being interrupted."""
    for future in pending:
        if future.done() and not future.cancelled() and future.exception() is None:
            record = future.result()
            if record["status"] != "cancelled":
                finish(record)
    return True


def _run_processes(tasks: Iterable[Task], run: Run) -> bool:
    """``jobs`` worker processes.

    A worker that dies (say, out of memory) breaks the pool: the images it was running
    with are retried once in a new pool, and an image present at two breakages fails.
    """
    context = multiprocessing.get_context("spawn")
    stop = context.Event()
    breakages: dict[str, int] = {}
    remaining = list(tasks)
    with _environment(SINGLE_THREAD_ENV):
        while remaining:
            executor = ProcessPoolExecutor(run.jobs, mp_context=context,
                                           initializer=_init_worker, initargs=(stop,))
            pending: dict[Future, Task] = {}

            def submit(task: Task, executor: ProcessPoolExecutor = executor) -> Future:
                with _deferred_sigint():  # workers start with Ctrl-C blocked
                    return executor.submit(_worker_task, task, run.options, run.debug)

            try:
                broken, unsubmitted = _drive(remaining, submit, run.jobs, run.finish, pending)
            except KeyboardInterrupt:
                with _sigint_ignored():
                    _terminate(executor, stop, pending, run.finish)
                return False
            executor.shutdown(wait=True)
            retry = []
            for task in broken:
                breakages[task.source] = breakages.get(task.source, 0) + 1
                if breakages[task.source] > 1:
                    run.finish(make_record(task.source, task.output, "failed",
                                       error="a worker process died while processing it "
                                       "(out of memory?)"))
                else:
                    retry.append(task)
            remaining = retry + unsubmitted
    return True


def _run_on_cluster(tasks: Iterable[Task | dict[str, Any]], run: Run) -> bool:
    """``--cluster``: :func:`retarget.cli.cluster.run_on_cluster` (imported on use:
    distributed is optional and slow to import)."""
    from retarget.cli.cluster import run_on_cluster

    return run_on_cluster(tasks, run)


#: The executors, by mode (see the module docstring): the same tasks, the same
#: ``run_task``, four places to run it.
EXECUTORS: dict[str, Executor] = {
    "here": _run_here, "processes": _run_processes, "server": _run_threads,
    "cluster": _run_on_cluster,
}


def _drive(tasks: Iterable[Task], submit: Callable[[Task], Future], jobs: int,
           finish: Callable[[dict[str, Any]], None],
           pending: dict[Future, Task]) -> tuple[list[Task], list[Task]]:
    """Keep ``2 * jobs`` tasks submitted until all are done.

    ``pending`` (filled here) holds the submitted, unfinished tasks, for the caller to
    clean up after an interruption. Returns the tasks a broken process pool failed and
    the tasks not submitted after it broke.
    """
    queue = deque(tasks)
    broken: list[Task] = []
    while queue or pending:
        while queue and len(pending) < 2 * jobs and not broken:
            task = queue.popleft()
            pending[submit(task)] = task
        finished, _ = wait(list(pending), return_when=FIRST_COMPLETED)
        with _deferred_sigint():  # a record taken from its future is reported before Ctrl-C
            for future in finished:
                task = pending.pop(future)
                try:
                    record = future.result()
                except BrokenProcessPool:
                    broken.append(task)
                    continue
                finish(record)
        if broken and not pending:
            break
    return broken, list(queue)


def _terminate(executor: ProcessPoolExecutor, stop: Any, pending: dict[Future, Task],
               finish: Callable[[dict[str, Any]], None]) -> None:
    """Stop a pool now: skip queued tasks, interrupt running ones, remove their temp files.

    The stop flag makes every queued task return at once; SIGTERM makes a running task
    unwind (``write_image`` removes its temporary file) unless it is committing its
    output; shutting down sends the workers their exit sentinel. A worker still alive
    after :data:`TERMINATE_GRACE` is killed. Images that were completed meanwhile are
    reported, so every output on disk has its report line.
    """
    stop.set()
    for future in pending:
        future.cancel()
    processes = list((getattr(executor, "_processes", None) or {}).values())
    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()  # SIGTERM: see _on_terminate
    executor.shutdown(wait=False, cancel_futures=True)
    deadline = time.monotonic() + TERMINATE_GRACE
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))
        if process.is_alive():
            process.kill()
            process.join(1.0)
    executor.shutdown(wait=True)
    _finish_completed(pending, finish)
    for task in pending.values():
        _remove_temp_files(task)


def _remove_temp_files(task: Task) -> None:
    """Remove temporary files a killed worker may have left for this task's output."""
    if task.output is None:
        return
    output = Path(task.output)
    with contextlib.suppress(OSError):
        for path in output.parent.glob(f".{glob.escape(output.name[:200])}.*.tmp"):
            if _TEMP_FILE.fullmatch(path.name):
                path.unlink()


# ---------------------------------------------------------------------- the workers

_RUNNING = False
_STARTING = False
_STOP: Any = None


class Cancelled(BaseException):
    """Raised in a worker's running task when the batch is interrupted."""


def _init_worker(stop: Any) -> None:
    """Set up a worker process: one thread, Ctrl-C left to the parent, SIGTERM cancels."""
    global _STOP, _STARTING
    _STOP = stop
    _STARTING = True
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_terminate)
    prepare_worker()
    _STARTING = False


def _on_terminate(signum: int, frame: Any) -> None:
    """SIGTERM from the parent: unwind the running task (its temp file is removed).

    A worker still starting has nothing to clean up and exits; an idle one ignores the
    signal and exits on the pool's shutdown sentinel.
    """
    if _RUNNING and not is_committing():
        raise Cancelled()
    if _STARTING:
        os._exit(143)


def _worker_task(task: Task, options: RetargetOptions, debug: bool) -> dict[str, Any]:
    """:func:`run_task` in a worker process, unless the batch was interrupted."""
    global _RUNNING
    if _STOP is not None and _STOP.is_set():
        return make_record(task.source, task.output, "cancelled")
    _RUNNING = True
    try:
        return run_task(task, options, threads=1, debug=debug)
    finally:
        _RUNNING = False  # SIGTERM is ignored from here on: the record goes to the parent
        reported()


@contextlib.contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables (inherited by spawned workers) and restore them."""
    saved = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


@contextlib.contextmanager
def _deferred_sigint() -> Iterator[None]:
    """Hold Ctrl-C during a submission or while records are reported, then deliver it.

    A submission may spawn a worker: SIGINT is blocked in this thread meanwhile, so the
    worker inherits the blocked signal, and a Ctrl-C at the terminal, sent to the whole
    process group, reaches only this process, which stops the workers itself. Blocking
    alone would not hold it: the kernel hands a process's signal to another thread (the
    pool's), and Python runs the handler in this one; the handler is swapped too.
    """
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is signal.SIG_IGN):
        yield  # ignored (a background job), and the workers inherit that
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore a second Ctrl-C while cleaning up (bounded by TERMINATE_GRACE)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


# -------------------------------------------------------------------------- summary


class Summary:
    """Counts and failures of a batch, and its closing lines."""

    def __init__(self) -> None:
        self.counts = {"ok": 0, "skipped": 0, "failed": 0, "cancelled": 0}
        self.failures: list[dict[str, Any]] = []

    @property
    def failed(self) -> int:
        """Images that failed."""
        return self.counts["failed"]

    def add(self, record: dict[str, Any]) -> None:
        """Count a finished image."""
        self.counts[record["status"]] = self.counts.get(record["status"], 0) + 1
        if record["status"] == "failed":
            self.failures.append(record)

    def print(self, stream: TextIO, seconds: float, *, total: int, interrupted: bool) -> None:
        """The summary line (and the failures, one per line)."""
        written = self.counts["ok"]
        rate = f" ({written / seconds:.2f} images/s)" if written and seconds > 0 else ""
        parts = [f"{written} written", f"{self.counts['skipped']} skipped",
                 f"{self.failed} failed"]
        if interrupted:
            finished = written + self.counts["skipped"] + self.failed
            parts.append(f"{total - finished} not processed")
        head = "retarget: interrupted: " if interrupted else "retarget: "
        took = f"{seconds:.1f} s" if seconds < 60 else format_duration(seconds)
        stream.write(f"{head}{', '.join(parts)} in {took}{rate}\n")
        for record in self.failures:
            stream.write(f"  failed: {record['input']}: {record['error']}\n")
        stream.flush()


def _jsonable(value: Any) -> Any:
    if hasattr(value, "item"):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
