"""The batch's one per-image worker, whatever executor runs it, and its report record.

Everything here runs in batch worker processes (``--jobs``), in Dask workers
(``--cluster``) and in the main process, so the task and its result are plain picklable
data: a :class:`~retarget.cli.plan.Task` in, a record ``dict`` (one line of the JSONL
report) out. Per-image failures never raise out of :func:`run_task`; they become a
record with ``status: "failed"`` and a one-line ``error``.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from retarget.cli.options import SINGLE_THREAD_ENV, RetargetOptions
from retarget.cli.plan import LocalFiles, Task, fill_name, make_record
from retarget.imageio import decode_image, encode_image

__all__ = [
    "LOCAL_FILES",
    "Executor",
    "Run",
    "committing",
    "describe_error",
    "is_committing",
    "load_mask",
    "prepare_worker",
    "reported",
    "retarget_remote",
    "run_local",
    "run_task",
]

#: Local paths only: ``--jobs`` and ``--server`` batches, ``retarget run``.
LOCAL_FILES = LocalFiles()


@dataclass(frozen=True)
class Run:
    """What every executor is given besides the tasks."""

    options: RetargetOptions
    jobs: int  # images at once
    debug: bool
    finish: Callable[[dict[str, Any]], None]  # takes every record once
    client: Any = None  # --server: a ServiceClient; --cluster: a distributed.Client
    stop: threading.Event = field(default_factory=threading.Event)  # --server: Ctrl-C


#: An executor runs :func:`run_task` on every task and finishes every record; it returns
#: False when interrupted. (The cluster's also finishes records found among the tasks.)
Executor = Callable[[Iterable[Task], Run], bool]


def describe_error(error: BaseException, source: str | None = None) -> str:
    """One line for a per-image failure (library messages are kept as they are)."""
    if isinstance(error, OSError) and error.strerror:
        where = f": {error.filename}" if error.filename else ""
        return f"{error.strerror}{where}"
    if isinstance(error, OSError):  # fsspec's bare OSErrors
        if isinstance(error, FileNotFoundError) and source is not None:
            return f"No such file or directory: {source}"
        return f"{type(error).__name__}: {error}"
    if isinstance(error, ValueError):
        return str(error)
    return f"internal error: {type(error).__name__}: {error}"


@lru_cache(maxsize=4)
def load_mask(source: str, files: LocalFiles = LOCAL_FILES) -> np.ndarray:
    """The ``--protect`` mask image, read once per process (never modified by callers)."""
    return decode_image(files.read(source)).image


def run_local(image: np.ndarray, options: RetargetOptions, *, threads: int | None,
              files: LocalFiles = LOCAL_FILES):
    """:func:`retarget.pipeline.retarget` with the command line's options."""
    from retarget.pipeline import retarget

    mask = load_mask(options.protect, files) if options.protect else None
    size = (image.shape[1], image.shape[0])
    return retarget(image, **options.pipeline_kwargs(size), protect_mask=mask, threads=threads)


def prepare_worker() -> None:
    """Set up a process that runs one image at a time: native pools at one thread
    (the variables for libraries not loaded yet, threadpoolctl for those loaded),
    OpenCV at one thread, the renderer compiled before the first image."""
    for variable, value in SINGLE_THREAD_ENV.items():
        os.environ.setdefault(variable, value)
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(1)
    threadpool_limits(1)
    from retarget import render

    warm_up = getattr(render, "warm_up", None)
    if warm_up is not None:
        warm_up()


# ------------------------------------------------------------------------------ tasks

_committing = False


@contextlib.contextmanager
def committing() -> Iterator[None]:
    """Mark the end of a task (writing its output, making its record) as not to be
    interrupted, until the caller calls :func:`reported`.

    The batch's signal handlers defer a cancellation meanwhile, so that an output on disk
    always has its report line. The mark outlives the block because the record still has
    to travel from :func:`run_task` to the report; an exception inside the block clears it
    (nothing was committed).
    """
    global _committing
    _committing = True
    try:
        yield
    except BaseException:
        _committing = False
        raise


def reported() -> None:
    """End the mark of :func:`committing`: the task's record has been handed on."""
    global _committing
    _committing = False


def is_committing() -> bool:
    """Whether this process has a committed output whose record is not yet handed on."""
    return _committing


def run_task(task: Task, options: RetargetOptions, *, files: LocalFiles = LOCAL_FILES,
             threads: int | None = 1, client: Any = None, debug: bool = False,
             stop: threading.Event | None = None) -> dict[str, Any]:
    """Process one batch input; never raises for a per-image failure.

    The input is read and the output written through ``files``. With ``client`` (a
    :class:`retarget.cli.client.ServiceClient`) the work is sent to the service;
    otherwise it is computed here with ``threads`` OpenCV threads.
    """
    started = time.perf_counter()
    try:
        if client is not None:
            record = _remote(task, options, files, client, stop)
        else:
            record = _local(task, options, files, threads)
    except InterruptedError:  # the batch was interrupted while this image was waiting
        record = make_record(task.source, task.output, "cancelled")
    except Exception as error:  # a per-image failure: reported, the batch goes on
        record = make_record(task.source, task.output, "failed",
                             error=describe_error(error, task.source))
        if debug:
            record["traceback"] = traceback.format_exc()
    record["seconds"] = round(time.perf_counter() - started, 6)
    return record


def _output(task: Task, files: LocalFiles, width: int, height: int) -> str:
    if task.output is not None:
        return task.output
    return files.join(task.directory, fill_name(task.pattern, task.fields, width, height))


def _local(task: Task, options: RetargetOptions, files: LocalFiles,
           threads: int | None) -> dict[str, Any]:
    from retarget.sizes import target_size

    tic = time.perf_counter()
    decoded = decode_image(files.read(task.source))
    read_seconds = time.perf_counter() - tic
    in_size = [decoded.width, decoded.height]
    if task.output is None:
        width, height = target_size(decoded.width, decoded.height, aspect=options.aspect,
                                    size=options.size)
        output = _output(task, files, width, height)
        if files.exists(output) and not task.overwrite:
            return make_record(task.source, output, "skipped", input_size=in_size)
    result = run_local(decoded.image, options, threads=threads, files=files)
    rows, cols = result.image.shape[:2]
    output = _output(task, files, cols, rows)
    with committing():
        tic = time.perf_counter()
        files.write(output, encode_image(result.image, task.format,
                                         quality=options.quality_for(task.format)))
        timings = {"read": read_seconds, **result.timings, "write": time.perf_counter() - tic}
        return make_record(
            task.source, output, "ok", input_size=in_size, output_size=[cols, rows],
            timings=_rounded(timings), energy=result.energy, diagnostics=result.diagnostics,
            **_kept_lines(options, result_lines(result)),
        )


#: Output formats the service encodes; others are requested as PNG and transcoded here.
SERVICE_FORMATS = ("png", "jpeg", "webp")


def retarget_remote(client: Any, data: bytes, name: str, options: RetargetOptions,
                    fmt: str) -> tuple[bytes, Any]:
    """Retarget encoded bytes through the service; the output bytes in ``fmt`` and the reply.

    TIFF and BMP, which the service does not encode, come back as PNG and are re-encoded
    here (losslessly), so that ``--server`` writes what local processing would.
    """
    wanted = fmt if fmt in SERVICE_FORMATS else "png"
    mask = LOCAL_FILES.read(options.protect) if options.protect else None
    size = None
    if options.points and options.relative_points:
        from retarget.cli.client import probe_size

        size = probe_size(data)
    reply = client.retarget(data, name, options.form_fields(wanted, size), mask=mask)
    payload = reply.image
    if wanted != fmt:
        payload = encode_image(decode_image(payload).image, fmt)
    return payload, reply


def _remote(task: Task, options: RetargetOptions, files: LocalFiles, client: Any,
            stop: threading.Event | None) -> dict[str, Any]:
    from retarget.cli.client import probe_size

    data = files.read(task.source)
    payload, reply = retarget_remote(client, data, os.path.basename(task.source), options,
                                     task.format)
    if stop is not None and stop.is_set():
        return make_record(task.source, task.output, "cancelled")  # not written
    input_size = probe_size(data)
    output = _output(task, files, reply.width, reply.height)
    if task.output is None and files.exists(output) and not task.overwrite:
        return make_record(task.source, output, "skipped", input_size=input_size)
    with committing():
        tic = time.perf_counter()
        files.write(output, payload)
        timings = {**reply.timings, "request": reply.seconds,
                   "write": time.perf_counter() - tic}
        return make_record(
            task.source, output, "ok", input_size=input_size,
            output_size=[reply.width, reply.height], timings=_rounded(timings),
            energy=reply.energy, diagnostics=reply.diagnostics, attempts=reply.attempts,
            **_kept_lines(options, reply.lines),
        )


def result_lines(result: Any) -> list[list[float]]:
    """A result's kept segments as the service reports them: ``[x0, y0, x1, y1,
    bending]``, endpoints in input area coordinates, bending in output pixels."""
    from retarget.lines import line_table

    return line_table(result.lines, result.line_bending)


def _kept_lines(options: RetargetOptions, lines: list | None) -> dict[str, Any]:
    """The report's ``lines`` with ``--lines auto`` (a report without them is unchanged)."""
    return {"lines": list(lines or [])} if options.lines == "auto" else {}


def _rounded(timings: dict[str, float]) -> dict[str, float]:
    return {name: round(float(value), 6) for name, value in timings.items()}
