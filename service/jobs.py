"""The work the service hands to its workers: decode, compute, encode.

Everything CPU-bound of a request runs here, in a worker of `service.workers.WorkerPool`
(a process or a thread): the job gets the raw uploaded bytes and returns the encoded
response body, so only bytes cross a process boundary and the event loop does no pixel
work. Jobs are plain functions of picklable dataclasses.

Errors are the library's: `retarget.imageio`'s decode errors and ``ValueError`` naming
the parameter; `service.errors` maps them to 415 / 422 problems.
"""

from __future__ import annotations

import base64
import json
import logging
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from retarget.imageio import decode_image, encode_image, media_type
from retarget.importance import importance_map as compute_importance_map
from retarget.lines import line_table
from retarget.pipeline import retarget

__all__ = [
    "ImportanceJob",
    "JobResult",
    "RetargetJob",
    "init_worker",
    "run_importance",
    "run_retarget",
    "worker_info",
]

logger = logging.getLogger("service.jobs")

#: Output formats of the service; other input formats (tiff, bmp) default to png.
OUTPUT_FORMATS = ("png", "jpeg", "webp")
#: Formats with a quality setting.
QUALITY_FORMATS = ("jpeg", "webp")
#: Stages reported by the library's pipeline, in order.
PIPELINE_STAGES = ("importance", "mesh", "solve", "render")

_initialised = threading.local()


@dataclass(frozen=True)
class RetargetJob:
    """One ``POST /retarget``: the uploads as bytes and the validated options."""

    image: bytes
    importance_map: bytes | None = None
    protect_mask: bytes | None = None
    options: dict[str, Any] = field(default_factory=dict)
    format: str | None = None
    default_format: str = "input"
    quality: int = 90
    as_json: bool = False
    max_pixels: int = 40_000_000
    max_side: int = 16384


@dataclass(frozen=True)
class ImportanceJob:
    """One ``POST /importance``."""

    image: bytes
    importance_map: bytes | None = None
    protect_mask: bytes | None = None
    method: str | dict[str, float] = "auto"
    mode: str = "add"
    max_pixels: int = 40_000_000
    max_side: int = 16384


@dataclass(frozen=True)
class JobResult:
    """The encoded response body and what the headers say about it."""

    body: bytes
    media_type: str
    format: str
    width: int
    height: int
    timings: dict[str, float]  # seconds per stage
    started: float  # time.monotonic() when the job began in its worker (system-wide clock)


# --------------------------------------------------------------------------------------
# worker set-up


def init_worker(warm: bool = True, process: bool = False, parent: int | None = None) -> None:
    """Prepare a worker: one native thread per library, compiled renderer, warm caches.

    Runs once per worker (the pool's initializer). In a worker *process* OpenCV gets one
    thread and the BLAS / OpenMP pools are capped at one thread (threadpoolctl, when it
    is installed; the environment variables `service` sets before numpy is imported
    also apply) and Ctrl-C is left to the server process. Worker *threads* share the
    server's process-wide settings, which `service.app` sets for the pool's lifetime.
    The renderer is passed ``threads=1`` in both. A failed warm-up is logged, not fatal.
    A worker process given its ``parent``'s pid exits when the parent is gone (killed
    without a chance to stop its pool).
    """
    if getattr(_initialised, "done", False):
        return
    if process:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if parent is not None:
            threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True,
                             name="parent-watch").start()
        cv2.setNumThreads(1)
        limit_native_threads()
    if warm:
        try:
            warm_up()
        except Exception:  # pragma: no cover - a warm-up failure must not kill the pool
            logger.exception("warm-up failed")
    _initialised.done = True


def _exit_with_parent(parent: int, interval: float = 1.0) -> None:
    """Poll the parent pid; leave at once when this process has been re-parented."""
    while os.getppid() == parent:
        time.sleep(interval)
    os._exit(0)


def limit_native_threads() -> Any:
    """Cap BLAS / OpenMP pools at one thread (threadpoolctl); the limiter, or None.

    ``limiter.restore_original_limits()`` undoes it.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # the environment variables set by `service` still apply
        return None
    return threadpool_limits(limits=1)


def warm_up() -> None:
    """Compile the renderer, then run the jobs of requests once, so the first is not slower.

    The render kernels are compiled (or loaded from numba's cache) by ``render.warm_up``.
    Then a real photo, scikit-image's astronaut (512 x 512, with a face for the importance
    cues), goes through the very functions requests run: `run_retarget` from JPEG to 16:9
    as an image, from PNG to 3:4 as JSON with WebP output, and `run_importance`; so the
    decoders, every importance cue, the mesh, the solve with its fold-over rounds, the
    render and the encoders have all run once at a typical size.
    """
    from skimage import data

    from retarget import render

    hook = getattr(render, "warm_up", None)
    if callable(hook):
        hook()
    photo = np.ascontiguousarray(data.astronaut())
    jpeg = encode_image(photo, "jpeg", quality=90)
    run_retarget(RetargetJob(image=jpeg, options={"aspect": "16:9"}))
    run_retarget(RetargetJob(image=encode_image(photo, "png"), options={"aspect": "3:4"},
                             format="webp", as_json=True))
    run_importance(ImportanceJob(image=jpeg))


def worker_info() -> dict[str, Any]:
    """A no-op job that makes sure a worker exists and has run its initializer."""
    return {"pid": os.getpid(), "thread": threading.current_thread().name}


# --------------------------------------------------------------------------------------
# jobs


def run_retarget(job: RetargetJob) -> JobResult:
    """Decode, retarget and encode one upload (runs in a worker)."""
    started = time.monotonic()
    tic = time.perf_counter()
    timings: dict[str, float] = {}
    decoded = decode_image(job.image, max_pixels=job.max_pixels, max_side=job.max_side)
    user_map = _decode_map(job.importance_map, "importance_map", job)
    mask = _decode_map(job.protect_mask, "protect_mask", job)
    timings["decode"] = time.perf_counter() - tic

    result = retarget(decoded.image, importance_map=user_map, protect_mask=mask, threads=1,
                      **job.options)
    for stage in PIPELINE_STAGES:
        timings[stage] = float(result.timings.get(stage, 0.0))
    timings["pipeline"] = float(result.timings.get("total", 0.0))

    fmt = job.format or _default_format(job.default_format, decoded.format)
    tic = time.perf_counter()
    quality = job.quality if fmt in QUALITY_FORMATS else None
    encoded = encode_image(result.image, fmt, quality=quality)
    timings["encode"] = time.perf_counter() - tic
    out_height, out_width = result.image.shape[:2]
    timings["work"] = time.monotonic() - started

    if not job.as_json:
        return JobResult(encoded, media_type(fmt), fmt, out_width, out_height, timings, started)
    payload = {
        "width": out_width,
        "height": out_height,
        "format": fmt,
        "media_type": media_type(fmt),
        "image_base64": base64.b64encode(encoded).decode("ascii"),
        "energy": _finite(result.energy),
        "timings": {name: round(seconds * 1000.0, 3) for name, seconds in timings.items()},
        "diagnostics": {name: value if isinstance(value, str) else _finite(value)
                        for name, value in result.diagnostics.items()
                        if isinstance(value, int | float | str)},
        "crop_window": [float(v) for v in result.crop_window],
        "importance_lost": float(result.importance_lost),
        "lines": line_table(result.lines, result.line_bending),
        "mesh": {
            "kind": result.mesh.kind,
            "edge": float(result.mesh.edge),
            "vertices": _points(result.mesh.vertices),
            "faces": result.mesh.faces.tolist(),
            "deformed": _points(result.deformed),
        },
    }
    body = json.dumps(payload, allow_nan=False, separators=(",", ":")).encode()
    return JobResult(body, "application/json", fmt, out_width, out_height, timings, started)


def run_importance(job: ImportanceJob) -> JobResult:
    """Decode one upload and encode its importance map as an 8-bit gray PNG."""
    started = time.monotonic()
    tic = time.perf_counter()
    decoded = decode_image(job.image, max_pixels=job.max_pixels, max_side=job.max_side)
    user_map = _decode_map(job.importance_map, "importance_map", job)
    mask = _decode_map(job.protect_mask, "protect_mask", job)
    timings = {"decode": time.perf_counter() - tic}
    tic = time.perf_counter()
    values = compute_importance_map(decoded.image, job.method, user_map=user_map,
                                    protect_mask=mask, mode=job.mode)  # type: ignore[arg-type]
    timings["importance"] = time.perf_counter() - tic
    tic = time.perf_counter()
    gray = np.rint(np.clip(values, 0.0, 1.0) * 255.0).astype(np.uint8)
    body = encode_image(gray, "png")
    timings["encode"] = time.perf_counter() - tic
    timings["work"] = time.monotonic() - started
    return JobResult(body, "image/png", "png", decoded.width, decoded.height, timings, started)


# --------------------------------------------------------------------------------------
# helpers


def _default_format(default: str, source: str) -> str:
    if default != "input":
        return default
    return source if source in OUTPUT_FORMATS else "png"


def _decode_map(data: bytes | None, name: str, job: RetargetJob | ImportanceJob
                ) -> np.ndarray | None:
    """A user map or mask upload as a gray array (luminance; alpha ignored)."""
    if data is None:
        return None
    try:
        decoded = decode_image(data, max_pixels=job.max_pixels, max_side=job.max_side)
    except ValueError as exc:  # same class (415 / 422), message naming the field
        raise type(exc)(f"{name}: {exc}") from exc
    pixels = decoded.image
    if pixels.ndim == 3:
        pixels = cv2.cvtColor(np.ascontiguousarray(pixels[:, :, :3]), cv2.COLOR_RGB2GRAY)
    if pixels.dtype == np.uint16:
        return (pixels.astype(np.float32) / 65535.0).astype(np.float32)
    return pixels


def _points(values: np.ndarray) -> list[list[float]]:
    z = np.asarray(values, dtype=np.complex128)
    return np.column_stack([z.real, z.imag]).round(4).tolist()


def _finite(value: Any) -> float | int | None:
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, int | np.integer):
        return int(value)
    number = float(value)
    return number if math.isfinite(number) else None
