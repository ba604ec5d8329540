"""``retarget batch --cluster ADDRESS``: the same batch on a Dask distributed cluster.

Needs the optional extra ``retarget[distributed]`` (``distributed`` and ``fsspec``).

How it runs:

- **Inputs and outputs** are local paths or fsspec URLs (``file://``, ``memory://``,
  ``s3://``, ...) that the *workers* can reach. The listing (folders, globs, files) is a
  generator over ``fs.walk``: it is never materialised; the driver keeps per input
  only a 16-byte digest of its output name and its source's name, for the collision
  check of :func:`plan_stream`. A first pass of the same generator counts the inputs
  for the progress bar and the summary.
- **Planning** is the local batch's (:func:`retarget.cli.plan.plan`) over
  :class:`~retarget.cli.plan.Files`: the output name from ``--name``, the format sniffed
  from the first bytes, existing outputs skipped, collisions refused; the small lookups
  it needs (16 bytes, one ``exists``) run in a few threads ahead of submission for
  remote filesystems.
- **Work** is :func:`process` on the workers: the local batch's
  :func:`retarget.cli.job.run_task` over the same ``Files`` (local paths: temp + rename;
  object stores: one put). It returns the local batch's report record and never raises
  for a per-image failure.
- **Submission** keeps at most ``4 x`` the cluster's threads futures in flight
  (:class:`distributed.as_completed`, new ones added as others finish) and releases each
  future once reported.
- **Lost workers**: the scheduler reruns the images a dead worker held elsewhere; after
  ``distributed.scheduler.allowed-failures`` deaths it gives up with ``KilledWorker``,
  and the image is submitted once more (it may only have been queued beside the
  culprit); a second ``KilledWorker`` fails it with a clear error. A lost connection
  (``CommClosedError``, cancelled by the scheduler) resubmits up to
  :data:`LOST_RESUBMITS` times.
- **Workers** are set up by :class:`WorkerSetup` (a ``WorkerPlugin`` calling
  :func:`retarget.cli.job.prepare_worker`, as the local batch's processes do). ``--cluster
  local:N`` starts a ``LocalCluster`` of N single-threaded worker processes on
  127.0.0.1, whose processes also start with the single-thread environment.

The records, the report, the progress and the summary are the local batch's, and so
are the exit statuses (0, 1 when some images failed, 2 usage, 130 interrupted).
"""

from __future__ import annotations

import argparse
import errno
import fnmatch
import logging
import os
import posixpath
import re
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from retarget.cli.job import (
    Executor,
    Run,
    describe_error,
    load_mask,
    prepare_worker,
    run_task,
)
from retarget.cli.options import (
    IMAGE_SUFFIXES,
    SINGLE_THREAD_ENV,
    RetargetOptions,
    UsageError,
)
from retarget.cli.plan import (
    Files,
    Found,
    Location,
    Task,
    inside,
    is_url,
    locate,
    make_record,
    plan,
)

__all__ = [
    "INSTALL_HINT",
    "WorkerSetup",
    "connect",
    "drive",
    "plan_stream",
    "process",
    "require_distributed",
    "run_cluster_batch",
    "run_on_cluster",
    "stream_inputs",
]

INSTALL_HINT = ("--cluster needs the optional dependencies: "
                "pip install 'retarget[distributed]'")
#: Futures in flight per worker thread of the cluster.
IN_FLIGHT_PER_THREAD = 4
#: Resubmissions of an image whose future was lost with a connection or cancelled.
LOST_RESUBMITS = 3
#: Resubmissions after ``KilledWorker`` (the scheduler already retried it on other workers).
KILLED_RESUBMITS = 1
#: Threads that do the planning lookups (sniff, exists) ahead on remote filesystems,
#: and how many inputs they may be ahead of submission.
PLANNING_THREADS = 8
PLANNING_AHEAD = 4 * PLANNING_THREADS
#: How long to try reaching a ``--cluster`` scheduler before giving up.
CONNECT_TIMEOUT = "30s"
#: ``distributed.scheduler.allowed-failures`` of a ``--cluster local:N`` scheduler.
LOCAL_ALLOWED_FAILURES = 2
_LOCAL = re.compile(r"local(?::(\d+))?")


def require_distributed() -> None:
    """Fail with one line (usage error) when the ``distributed`` extra is missing."""
    try:
        import distributed  # noqa: F401
        import fsspec  # noqa: F401
    except ImportError:
        raise UsageError(INSTALL_HINT) from None


#: Paths and fsspec URLs, on the driver and on the workers.
FILES = Files()


def _key(location: Location, path: str) -> str:
    """A listed file's identity, as listed (symbolic links are not followed)."""
    return location.key(path, resolve=False)


# -------------------------------------------------------------------------- listing


def _suffix(name: str) -> str:
    return posixpath.splitext(name)[1].lower()


@dataclass
class _Input:
    """One command-line input: a folder, a file, a glob pattern, or nothing."""

    text: str
    kind: str  # "dir", "file", "glob", "missing"
    root: Location | None = None
    pattern: tuple[str, ...] = ()

    def covers(self, key: str, out: Location, recursive: bool) -> bool:
        """Whether this input lists the file ``key`` (to list each file once)."""
        if self.root is None:
            return False
        prefix = _key(self.root, self.root.path)
        if self.kind == "file":
            return key == prefix
        if not key.startswith(prefix.rstrip("/") + "/"):
            return False
        parts = key[len(prefix.rstrip("/")) + 1:].split("/")
        if _suffix(parts[-1]) not in IMAGE_SUFFIXES:
            return False
        if inside(key, _key(out, out.path)):
            return False
        if self.kind == "dir":
            return (recursive or len(parts) == 1) and not any(p.startswith(".") for p in parts)
        return _match(parts, self.pattern, recursive)


def _match(parts: list[str], pattern: tuple[str, ...], recursive: bool) -> bool:
    """``glob.glob`` matching of path components (hidden names need a leading dot)."""
    if not pattern:
        return not parts
    head = pattern[0]
    if head == "**" and recursive:
        for index in range(len(parts) + 1):
            if index and parts[index - 1].startswith("."):
                return False
            if _match(parts[index:], pattern[1:], recursive):
                return True
        return False
    if not parts:
        return False
    name = parts[0]
    if name.startswith(".") and not head.startswith("."):
        return False
    return fnmatch.fnmatchcase(name, head) and _match(parts[1:], pattern[1:], recursive)


def _parse_input(text: str) -> _Input:
    import glob

    location = locate(text)
    if location.fs.isdir(location.path):
        return _Input(text, "dir", location)
    if location.fs.exists(location.path):
        return _Input(text, "file", location)
    if glob.has_magic(text):
        scheme, rest = text.split("://", 1) if "://" in text else ("", text)
        parts = rest.split("/")
        first_magic = next(i for i, part in enumerate(parts) if glob.has_magic(part))
        prefix = "/".join(parts[:first_magic])
        if scheme:
            prefix = f"{scheme}://{prefix}"
        elif not prefix and rest.startswith("/"):
            prefix = "/"
        root = locate(prefix or ".")
        if not prefix:
            root = Location("", root.fs, root.path)
        return _Input(text, "glob", root, tuple(p for p in parts[first_magic:] if p))
    return _Input(text, "missing")


def stream_inputs(inputs: list[str], *, recursive: bool, out_dir: str
                  ) -> Iterator[Found | dict[str, Any]]:
    """The files of ``inputs`` as :class:`Found`, lazily, and records of bad inputs.

    The local batch's :func:`~retarget.cli.batch.discover`, as a generator over
    ``fs.walk``: folders give their images (by extension, recursively with ``-r``,
    hidden names skipped), globs their matching image files, files themselves; nothing
    inside ``out_dir`` is listed, and a file listed by an earlier input is not listed
    again (checked against the inputs, not a set of what was seen).
    """
    out = locate(out_dir)
    out_key = _key(out, out.path)
    parsed: list[_Input] = []
    for text in inputs:
        item = _parse_input(text)
        earlier = list(parsed)
        parsed.append(item)

        def fresh(key: str, earlier: list[_Input] = earlier) -> bool:
            return not any(e.covers(key, out, recursive) for e in earlier)

        if item.kind == "missing":
            yield make_record(text, None, "failed", error="no such file or directory")
        elif item.kind == "file":
            assert item.root is not None
            if fresh(_key(item.root, item.root.path)):
                yield Found(text, "")
        elif item.kind == "dir":
            yield from _walk_folder(item, recursive, out_key, fresh)
        else:
            matched = False
            for found in _walk_glob(item, recursive):
                matched = True
                assert item.root is not None
                key = _key(item.root, item.root.child_path(found.source))
                if not inside(key, out_key) and fresh(key):
                    yield Found(item.root.child(found.source), "")
            if not matched:
                yield make_record(text, None, "failed",
                                  error="no image files match this pattern")


def _walk_folder(item: _Input, recursive: bool, out_key: str,
                 fresh: Callable[[str], bool]) -> Iterator[Found]:
    root = item.root
    assert root is not None
    base = root.path.rstrip("/")
    for folder, dirs, files in root.fs.walk(root.path, maxdepth=None if recursive else 1):
        folder = folder.rstrip("/")
        relative = folder[len(base) + 1:] if folder != base else ""
        dirs[:] = sorted(d for d in dirs if not d.startswith(".")
                         and not inside(_key(root, f"{folder}/{d}"), out_key))
        for name in sorted(files):
            if not name or name.startswith(".") or _suffix(name) not in IMAGE_SUFFIXES:
                continue
            key = _key(root, f"{folder}/{name}")
            if inside(key, out_key) or not fresh(key):
                continue
            yield Found(root.child(posixpath.join(relative, name)), relative)


def _walk_glob(item: _Input, recursive: bool) -> Iterator[Found]:
    """Files matching a glob, as :class:`Found` whose ``source`` is relative to the root."""
    root = item.root
    assert root is not None
    deep = recursive and "**" in item.pattern
    base = root.path.rstrip("/")
    if not root.fs.isdir(root.path):
        return
    walk = root.fs.walk(root.path, maxdepth=None if deep else len(item.pattern))
    for folder, dirs, files in walk:
        folder = folder.rstrip("/")
        relative = folder[len(base) + 1:] if folder != base else ""
        dirs.sort()
        prefix = relative.split("/") if relative else []
        for name in sorted(files):
            if name and _suffix(name) in IMAGE_SUFFIXES \
                    and _match([*prefix, name], item.pattern, recursive):
                yield Found(posixpath.join(relative, name), "")


# ------------------------------------------------------------------------- planning


def plan_stream(found: Iterable[Found | dict[str, Any]], options: RetargetOptions, *,
                out_dir: str, pattern: str, overwrite: bool
                ) -> Iterator[Task | dict[str, Any]]:
    """:func:`retarget.cli.plan.plan` over paths and URLs; lookups ahead on remote ones."""
    threads = 1 if not is_url(out_dir) or locate(out_dir).local else PLANNING_THREADS
    return plan(found, options, out_dir=out_dir, pattern=pattern, overwrite=overwrite,
                files=FILES, threads=threads, ahead=PLANNING_AHEAD)


# -------------------------------------------------------------------- on the workers


def process(task: Task, options: RetargetOptions, debug: bool = False) -> dict[str, Any]:
    """One image on a worker: the local batch's record; never raises for its failure."""
    return run_task(task, options, files=FILES, threads=1, debug=debug)


try:
    from distributed import WorkerPlugin as _Plugin
except ImportError:  # pragma: no cover - the extra is not installed
    _Plugin = object


class WorkerSetup(_Plugin):
    """Set a worker up for images: native pools at one thread, the renderer warmed up."""

    name = "retarget-worker-setup"

    def setup(self, worker: Any = None) -> None:
        prepare_worker()


# -------------------------------------------------------------------------- driving


def connect(address: str) -> tuple[Any, Any]:
    """A ``distributed.Client`` for ``--cluster`` and the ``LocalCluster`` it started."""
    import dask
    from distributed import Client, LocalCluster

    match = _LOCAL.fullmatch(address.strip())
    cluster = None
    if match:
        workers = int(match.group(1) or os.cpu_count() or 1)
        if workers < 1:
            raise UsageError(f"--cluster local:N needs N >= 1, got {address!r}")
        environ = {**dask.config.get("distributed.nanny.pre-spawn-environ", {}),
                   **SINGLE_THREAD_ENV}
        allowed = dask.config.get("distributed.scheduler.allowed-failures")
        config = {"distributed.nanny.pre-spawn-environ": environ,
                  "distributed.scheduler.allowed-failures":
                      min(int(allowed), LOCAL_ALLOWED_FAILURES)}
        with dask.config.set(config):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=":0",
                                   silence_logs=logging.CRITICAL)
        address = cluster.scheduler_address
    elif "://" not in address:
        address = f"tcp://{address}"
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT)
    except OSError as error:
        if cluster is not None:
            cluster.close()
        # (errno, strerror): the command line prints strerror as the one-line message.
        raise ConnectionError(errno.EHOSTUNREACH,
                              f"cannot reach the Dask scheduler at {address}: {error}") from None
    try:
        client.register_plugin(WorkerSetup(), name=WorkerSetup.name)
    except BaseException:
        client.close()
        if cluster is not None:
            cluster.close()
        raise
    return client, cluster


def _threads(client: Any) -> int:
    return sum(client.nthreads().values())


def drive(client: Any, items: Iterable[Task | dict[str, Any]],
          finish: Callable[[dict[str, Any]], None], *,
          submit: Callable[[Task], Any], in_flight: int | None = None,
          on_submit: Callable[[int], None] | None = None) -> None:
    """Run the tasks of ``items`` on the cluster and ``finish`` every record.

    ``items`` is consumed lazily: at most ``in_flight`` futures (default
    :data:`IN_FLIGHT_PER_THREAD` x the cluster's threads, refreshed every second) are
    pending at once. ``on_submit`` is called with the number pending after each
    submission (for tests). Records in ``items`` are finished as they come.
    """
    from distributed import as_completed

    try:
        from distributed.comm.core import CommClosedError
        from distributed.scheduler import KilledWorker
    except ImportError:  # pragma: no cover
        CommClosedError = KilledWorker = type("_Never", (Exception,), {})

    from concurrent.futures import CancelledError

    pending: dict[Any, tuple[Task, int, int]] = {}
    # with_results: the results are fetched on the client's event loop as the futures
    # finish, not one round trip at a time here.
    # loop=client.loop: by default as_completed tracks futures on the *default* client's
    # loop, which is another client's when several exist in the process (they never finish).
    completed = as_completed(loop=client.loop, with_results=True, raise_errors=False)
    limit = in_flight or max(1, IN_FLIGHT_PER_THREAD * _threads(client))
    checked = time.monotonic()

    def add(task: Task, lost: int = 0, killed: int = 0) -> None:
        future = submit(task)
        pending[future] = (task, lost, killed)
        completed.add(future)
        if on_submit is not None:
            on_submit(len(pending))

    def outcome(future: Any, result: Any) -> dict[str, Any]:
        if future.status == "finished":
            return result
        error = result[1] if isinstance(result, tuple) else result  # (type, error, tb)
        raise error

    def collect() -> None:
        future, result = next(completed)
        task, lost, killed = pending.pop(future)
        try:
            record = outcome(future, result)
        except KilledWorker:
            if killed < KILLED_RESUBMITS:
                add(task, lost, killed + 1)
                return
            record = make_record(task.source, task.output, "failed",
                                 error="workers kept dying while processing it (out of "
                                 "memory? a crash in native code?)")
        except (CommClosedError, CancelledError) as error:
            if lost < LOST_RESUBMITS:
                add(task, lost + 1, killed)
                return
            record = make_record(task.source, task.output, "failed",
                                 error=f"lost by the cluster {lost + 1} times: "
                                 f"{describe_error(error)}")
        except Exception as error:  # raised outside run_task: e.g. cannot unpickle
            record = make_record(task.source, task.output, "failed",
                                 error=describe_error(error))
        finally:
            future.release()
        finish(record)

    try:
        for item in items:
            if not isinstance(item, Task):
                finish(item)
                continue
            if in_flight is None and time.monotonic() - checked > 1.0:
                threads = _threads(client)
                if threads:
                    limit = IN_FLIGHT_PER_THREAD * threads
                checked = time.monotonic()
            while len(pending) >= limit:
                collect()
            add(item)
        while pending:
            collect()
    except KeyboardInterrupt:
        # Report what finished meanwhile; the rest is cancelled (an image already
        # running may still be written, whole: rerunning the batch skips it).
        for future in list(pending):
            if future.status == "finished":
                finish(future.result())
        client.cancel(list(pending))
        raise


def run_on_cluster(tasks: Iterable[Task | dict[str, Any]], run: Run) -> bool:
    """The ``--cluster`` executor: :func:`process` on the workers of ``run.client`` (a
    ``distributed.Client``), through :func:`drive`; False when interrupted."""
    client = run.client

    def submit(task: Task) -> Any:
        return client.submit(process, task, run.options, run.debug, pure=False,
                             key=f"retarget-{os.urandom(8).hex()}")

    try:
        drive(client, tasks, run.finish, submit=submit)
    except KeyboardInterrupt:
        return False
    return True


def run_cluster_batch(args: argparse.Namespace, options: RetargetOptions,
                      reporter_factory: Callable[[int], Any],
                      executor: Executor = run_on_cluster) -> int:
    """``retarget batch --cluster``; returns the exit status.

    ``reporter_factory(total)`` gives the batch's report / progress / summary object
    (:class:`retarget.cli.batch.Reporter`); ``executor`` runs the planned stream.
    """
    require_distributed()
    if args.server:
        raise UsageError("--cluster and --server cannot be used together")
    if args.jobs is not None:
        raise UsageError("--jobs does not apply with --cluster: the cluster's worker "
                         "threads set how many images run at once")
    out = locate(args.out_dir)
    if out.fs.exists(out.path) and not out.fs.isdir(out.path):
        raise UsageError(f"--out-dir {args.out_dir!r} is not a folder")
    if options.protect:
        load_mask(options.protect, FILES)  # fail early, once, on an unreadable mask

    def listing() -> Iterator[Found | dict[str, Any]]:
        return stream_inputs(args.inputs, recursive=args.recursive, out_dir=args.out_dir)

    total = sum(1 for _ in listing())
    if not total:
        raise ValueError("no images found in " + ", ".join(args.inputs))
    if out.local:
        Path(out.path).mkdir(parents=True, exist_ok=True)
    else:
        out.fs.makedirs(out.path, exist_ok=True)

    client, cluster = connect(args.cluster)
    try:
        reporter = reporter_factory(total)
        items = plan_stream(listing(), options, out_dir=args.out_dir, pattern=args.name,
                            overwrite=args.overwrite)
        run = Run(options, _threads(client), bool(args.debug), reporter.finish, client)
        try:
            interrupted = not executor(items, run)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            reporter.end()
        return reporter.close(interrupted=interrupted)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
