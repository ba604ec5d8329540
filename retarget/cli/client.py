"""A small client of the retarget HTTP service (``POST /retarget``), on httpx.

The request is a multipart form (the ``image`` file, an optional ``protect_mask`` file and
the option fields, encoded by httpx) sent with ``Accept: application/json``, so that the
answer carries the energy, timings and diagnostics beside the image (base64). One
``httpx.Client`` per :class:`ServiceClient` keeps its connections alive between requests
and is safe to share between threads (``--server`` with ``--jobs``). Overload (503, 429)
and gateway errors (502, 504) and refused or reset connections are retried a bounded
number of times, waiting what ``Retry-After`` says (capped) or an exponential backoff,
and a set ``stop`` event ends the wait. Any other error status becomes a
:class:`ServiceError` with the problem's ``detail``.
"""

from __future__ import annotations

import base64
import email.utils
import http
import io
import json
import random
import threading
import time
import urllib.parse
from dataclasses import dataclass, field
from typing import Any

import httpx

__all__ = ["Reply", "ServiceClient", "ServiceError", "probe_size"]

#: Statuses worth retrying: the request was not processed.
RETRY_STATUSES = frozenset({429, 502, 503, 504})
#: Longest wait between two attempts, whatever Retry-After says.
MAX_WAIT = 30.0


class ServiceError(ValueError):
    """The service refused or failed a request; ``status`` is the HTTP status (0: none)."""

    def __init__(self, message: str, status: int = 0) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class Reply:
    """A successful answer: the encoded image and what the service reported about it."""

    image: bytes
    width: int
    height: int
    format: str
    energy: float | None = None
    timings: dict[str, float] = field(default_factory=dict)  # seconds
    diagnostics: dict[str, Any] = field(default_factory=dict)
    mesh: dict[str, Any] | None = None
    #: The kept segments, ``[x0, y0, x1, y1, bending]`` each (``lines="auto"``).
    lines: list[list[float]] = field(default_factory=list)
    input_size: list[int] | None = None
    attempts: int = 1
    seconds: float = 0.0


class ServiceClient:
    """Send images to a retarget service.

    Parameters
    ----------
    url : str
        The service's base URL (``http://host:port``), or the full ``.../retarget`` URL.
    timeout : float
        Seconds per request.
    retries : int
        Further attempts after a retryable failure.
    stop : threading.Event, optional
        When set, waits between attempts end at once and no new attempt is made.
    """

    def __init__(self, url: str, *, timeout: float = 120.0, retries: int = 5,
                 stop: threading.Event | None = None) -> None:
        parsed = urllib.parse.urlsplit(url)
        if parsed.scheme not in ("http", "https") or not parsed.netloc:
            raise ValueError(f"server must be an http:// or https:// URL, got {url!r}")
        if timeout <= 0:
            raise ValueError(f"timeout must be positive, got {timeout!r}")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries!r}")
        path = parsed.path.rstrip("/")
        base = path[: -len("/retarget")] if path.endswith("/retarget") else path
        self.base = urllib.parse.urlunsplit((parsed.scheme, parsed.netloc, base, "", ""))
        self.endpoint = self.base + "/retarget"
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.stop = stop or threading.Event()
        self._http = httpx.Client(timeout=self.timeout)

    def close(self) -> None:
        """Close the kept-alive connections."""
        self._http.close()

    def __enter__(self) -> ServiceClient:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ------------------------------------------------------------------ public

    def check_reachable(self) -> None:
        """Raise :class:`ServiceError` if nothing answers at the URL (any status is fine)."""
        try:
            self._http.get(self.base + "/readyz", timeout=min(self.timeout, 10.0))
        except httpx.TransportError as error:
            raise ServiceError(f"cannot reach the retarget service at {self.base}: "
                               f"{_reason(error)}") from None

    def retarget(self, image: bytes, filename: str, fields: dict[str, str], *,
                 mask: bytes | None = None) -> Reply:
        """Retarget encoded image bytes; ``fields`` are the form's option fields."""
        files = {"image": (filename, image, "application/octet-stream")}
        if mask is not None:
            files["protect_mask"] = ("mask", mask, "application/octet-stream")
        started = time.perf_counter()
        attempt = 0
        while True:
            attempt += 1
            wait: float | None
            try:
                answer = self._http.post(self.endpoint, data=fields, files=files,
                                         headers={"Accept": "application/json"})
            except httpx.TimeoutException:
                raise ServiceError(f"no answer from {self.endpoint} within "
                                   f"{self.timeout:g} s") from None
            except httpx.TransportError as error:  # refused, reset, closed early
                if attempt > self.retries:
                    raise ServiceError(f"cannot reach the retarget service at {self.base}: "
                                       f"{_reason(error)}") from None
                wait = None
            else:
                if answer.status_code == 200:
                    return _reply(answer.content, attempt, time.perf_counter() - started)
                if answer.status_code not in RETRY_STATUSES or attempt > self.retries:
                    raise ServiceError(_problem_message(answer.status_code, answer.content,
                                                        attempt), answer.status_code)
                wait = _retry_after(answer.headers.get("Retry-After"))
            if wait is None:
                wait = min(0.25 * 2 ** (attempt - 1), 8.0) * (0.5 + random.random())
            if self.stop.wait(min(wait, MAX_WAIT)):
                raise InterruptedError("interrupted")


def probe_size(data: bytes) -> list[int] | None:
    """An image's upright (width, height) from its header, without decoding; None if unknown."""
    try:
        from PIL import Image

        with Image.open(io.BytesIO(data)) as im:
            width, height = im.size
            orientation = im.getexif().get(0x0112, 1)
            if im.format == "TIFF":  # recent Pillow reports a TIFF's size upright already
                width, height = im.tag_v2.get(256, width), im.tag_v2.get(257, height)
    except Exception:
        return None
    return [height, width] if orientation in (5, 6, 7, 8) else [width, height]


# ---------------------------------------------------------------------- helpers


def _retry_after(value: str | None) -> float | None:
    """Seconds from a Retry-After header (delta-seconds or an HTTP date), or None."""
    if not value:
        return None
    value = value.strip()
    if value.isdigit():
        return float(value)
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


def _problem_message(status: int, payload: bytes, attempts: int) -> str:
    detail = ""
    try:
        problem = json.loads(payload)
        if isinstance(problem, dict):
            detail = str(problem.get("detail") or problem.get("title") or "")
    except (ValueError, UnicodeDecodeError):
        detail = payload[:200].decode("utf-8", "replace").strip()
    try:
        phrase = http.HTTPStatus(status).phrase
    except ValueError:
        phrase = "error"
    tries = f" (after {attempts} attempts)" if attempts > 1 else ""
    return f"server answered {status} {phrase}{tries}" + (f": {detail}" if detail else "")


def _reply(payload: bytes, attempts: int, seconds: float) -> Reply:
    try:
        answer = json.loads(payload)
        image = base64.b64decode(answer["image_base64"], validate=True)
        width, height = int(answer["width"]), int(answer["height"])
    except (ValueError, KeyError, TypeError) as error:
        raise ServiceError(f"the service's answer is not the expected JSON: {error}") from None
    timings = {name: float(ms) / 1000.0 for name, ms in (answer.get("timings") or {}).items()}
    return Reply(
        image=image, width=width, height=height, format=str(answer.get("format", "")),
        energy=answer.get("energy"), timings=timings,
        diagnostics=dict(answer.get("diagnostics") or {}), mesh=answer.get("mesh"),
        lines=list(answer.get("lines") or []), attempts=attempts, seconds=seconds,
    )


def _reason(error: BaseException) -> str:
    """The operating system's words for a transport error, e.g. "Connection refused"."""
    cause: BaseException | None = error
    while cause is not None:
        if isinstance(cause, OSError) and cause.strerror:
            return cause.strerror
        cause = cause.__cause__ or cause.__context__
    return str(error) or type(error).__name__
