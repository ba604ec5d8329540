"""Service settings, read from environment variables prefixed ``RETARGET_``.

=================================  ===========  ==================================================
Variable                           Default      Meaning
=================================  ===========  ==================================================
``RETARGET_HOST``                  127.0.0.1    Interface ``retarget serve`` binds to.
``RETARGET_PORT``                  8000         TCP port of ``retarget serve``.
``RETARGET_WORKERS``               CPU count    Size of the worker pool (concurrent jobs).
``RETARGET_POOL``                  process      ``process`` (one process per worker) or
                                                ``thread`` (threads of the server process).
``RETARGET_QUEUE_SIZE``            16           Jobs admitted beyond the busy workers; the next
                                                request gets 503 with ``Retry-After``.
``RETARGET_MAX_BODY_BYTES``        31457280     Request body limit (30 MiB), enforced while
                                                the body streams in: 413 as soon as passed.
``RETARGET_MAX_PIXELS``            40000000     Largest ``width * height`` of an uploaded image
                                                (checked from the header, before decoding).
``RETARGET_MAX_SIDE``              16384        Largest width or height of an uploaded image.
``RETARGET_REQUEST_TIMEOUT``       60           Seconds from admission to result (queueing
                                                included); then 504.
``RETARGET_RETRY_AFTER``           1            Seconds sent in ``Retry-After`` with a 503.
``RETARGET_DEFAULT_FORMAT``        input        Output format when the request names none:
                                                ``input`` (the upload's format; png for tiff
                                                and bmp), ``png``, ``jpeg`` or ``webp``.
``RETARGET_DEFAULT_QUALITY``       90           JPEG / WebP quality when the request names none.
``RETARGET_PREVIEW_CACHE_BYTES``   536870912    Memory for prepared preview problems per worker
                                                (512 MiB; least recently used dropped first).
``RETARGET_LOG_LEVEL``             info         uvicorn log level for ``retarget serve``.
``RETARGET_STATIC_DIR``            (package)    Directory of the page's files (index.html,
                                                app.js, style.css); by default
                                                ``service/static`` next to the code.
=================================  ===========  ==================================================
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["Settings", "get_settings"]


def _cpu_count() -> int:
    """Cores this process may run on (the affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


class Settings(BaseSettings):
    """Configuration of the HTTP service; every field comes from ``RETARGET_<NAME>``."""

    model_config = SettingsConfigDict(env_prefix="RETARGET_", frozen=True, extra="ignore")

    host: str = Field("127.0.0.1", description="Interface `retarget serve` binds to.")
    port: int = Field(8000, ge=0, le=65535, description="TCP port of `retarget serve`.")
    workers: int = Field(
        default_factory=_cpu_count, ge=1, le=256, description="Worker pool size."
    )
    pool: Literal["process", "thread"] = Field(
        "process", description="Worker kind: separate processes or threads."
    )
    queue_size: int = Field(16, ge=0, le=10_000, description="Admitted jobs beyond the workers.")
    max_body_bytes: int = Field(30 * 1024 * 1024, ge=1, description="Request body limit.")
    max_pixels: int = Field(40_000_000, ge=1, description="Largest image width * height.")
    max_side: int = Field(16384, ge=1, description="Largest image width or height.")
    request_timeout: float = Field(60.0, gt=0, description="Seconds from admission to result.")
    retry_after: int = Field(1, ge=0, description="Retry-After seconds on 503.")
    default_format: Literal["input", "png", "jpeg", "webp"] = Field(
        "input", description="Output format when the request names none."
    )
    default_quality: int = Field(90, ge=1, le=100, description="Default JPEG / WebP quality.")
    preview_cache_bytes: int = Field(
        512 * 1024 * 1024, ge=1, description="Bytes of prepared preview problems per worker."
    )
    log_level: Literal["critical", "error", "warning", "info", "debug", "trace"] = Field(
        "info", description="uvicorn log level."
    )
    static_dir: Path | None = Field(None, description="Directory of the page's files.")


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The settings of this process, read from the environment once."""
    return Settings()
