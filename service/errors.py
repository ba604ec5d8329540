"""Errors as RFC 9457 problem details (``application/problem+json``).

Every error response of the service is a problem object ``{type, title, status, detail}``
whose ``type`` is a stable URI naming the cause, ``https://retarget.dev/problems/<slug>``;
clients should switch on ``type``, not on ``detail`` (a human-readable message, e.g. the
library's ValueError text). The causes:

======================  ======  ===========================================================
slug                    status  cause
======================  ======  ===========================================================
malformed-request       400     the body is not a readable multipart form
not-found               404     no such route
method-not-allowed      405     the route exists, not with this method
image-not-held          409     a preview names an image its worker does not hold: send it
payload-too-large       413     the body passed ``RETARGET_MAX_BODY_BYTES``
unsupported-media-type  415     an upload is not JPEG, PNG, WebP, TIFF or BMP
invalid-parameter       422     a form field is missing or invalid (the library's message)
image-too-large         422     an upload declares more pixels than allowed
corrupt-image           422     an upload is truncated or corrupt
internal-error          500     a bug; the detail says nothing about it
overloaded              503     pool and queue are full; retry after ``Retry-After`` seconds
worker-lost             503     a worker process died (e.g. out of memory) during the job
not-ready               503     ``/readyz`` before the pool is started and warmed up
timeout                 504     the job took longer than ``RETARGET_REQUEST_TIMEOUT``
======================  ======  ===========================================================
"""

from __future__ import annotations

import logging
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from retarget.imageio import CorruptImageError, ImageTooLargeError, UnsupportedImageError

__all__ = [
    "PROBLEM_BASE",
    "PROBLEM_MEDIA_TYPE",
    "PROBLEM_SCOPE_KEY",
    "ApiError",
    "NotReady",
    "Overloaded",
    "ProblemResponse",
    "WorkTimeout",
    "WorkerLost",
    "install_error_handlers",
    "problem_for_exception",
    "problem_response",
    "problem_type",
]

PROBLEM_BASE = "https://retarget.dev/problems/"
PROBLEM_MEDIA_TYPE = "application/problem+json"
#: Scope key under which the handlers record the slug of the problem they answered with
#: (read by the metrics middleware for ``retarget_rejections_total``).
PROBLEM_SCOPE_KEY = "retarget.problem"

logger = logging.getLogger("service.errors")


def problem_type(slug: str) -> str:
    """The stable ``type`` URI of a problem slug."""
    return PROBLEM_BASE + slug


class ProblemResponse(JSONResponse):
    """A JSON response with the ``application/problem+json`` media type."""

    media_type = PROBLEM_MEDIA_TYPE


def problem_response(
    status: int,
    slug: str | None,
    detail: str,
    *,
    title: str | None = None,
    headers: dict[str, str] | None = None,
    extra: dict[str, Any] | None = None,
) -> ProblemResponse:
    """Build a problem+json response; ``slug=None`` gives the generic ``about:blank``."""
    body: dict[str, Any] = {
        "type": problem_type(slug) if slug else "about:blank",
        "title": title or HTTPStatus(status).phrase,
        "status": status,
        "detail": detail,
    }
    if extra:
        body.update(extra)
    return ProblemResponse(body, status_code=status, headers=headers)


class ApiError(Exception):
    """An error the service answers with a given status and problem slug."""

    status = 500
    slug = "internal-error"
    title: str | None = None

    def __init__(self, detail: str, *, headers: dict[str, str] | None = None) -> None:
        super().__init__(detail)
        self.detail = detail
        self.headers = headers or {}


class Overloaded(ApiError):
    """The pool and its admission queue are full."""

    status = 503
    slug = "overloaded"
    title = "Service overloaded"


class WorkerLost(ApiError):
    """A worker process died while running the job."""

    status = 503
    slug = "worker-lost"
    title = "Worker lost"


class NotReady(ApiError):
    """The pool is not started or not warmed up yet."""

    status = 503
    slug = "not-ready"
    title = "Not ready"


class WorkTimeout(ApiError):
    """The job did not finish within the request time limit."""

    status = 504
    slug = "timeout"
    title = "Processing timed out"


#: Library exceptions by class: (status, slug, title). Order matters: subclasses first.
_LIBRARY_ERRORS: tuple[tuple[type[Exception], int, str, str], ...] = (
    (UnsupportedImageError, 415, "unsupported-media-type", "Unsupported image format"),
    (ImageTooLargeError, 422, "image-too-large", "Image too large"),
    (CorruptImageError, 422, "corrupt-image", "Corrupt image"),
    (ValueError, 422, "invalid-parameter", "Invalid parameter"),
)


def problem_for_exception(exc: Exception) -> tuple[int, str, str | None] | None:
    """(status, slug, title) of a library or service exception, None for anything else."""
    if isinstance(exc, ApiError):
        return exc.status, exc.slug, exc.title
    for cls, status, slug, title in _LIBRARY_ERRORS:
        if isinstance(exc, cls):
            return status, slug, title
    return None


_HTTP_SLUGS = {400: "malformed-request", 404: "not-found", 405: "method-not-allowed",
               413: "payload-too-large"}


async def _api_error(request: Request, exc: Exception) -> ProblemResponse:
    mapped = problem_for_exception(exc)
    if mapped is None:  # pragma: no cover - only registered for mapped classes
        return await _unhandled(request, exc)
    status, slug, title = mapped
    headers = exc.headers if isinstance(exc, ApiError) else None
    request.scope[PROBLEM_SCOPE_KEY] = slug
    return problem_response(status, slug, str(exc), title=title, headers=headers)


async def _http_error(request: Request, exc: Exception) -> ProblemResponse:
    assert isinstance(exc, StarletteHTTPException)
    detail = exc.detail if isinstance(exc.detail, str) else HTTPStatus(exc.status_code).phrase
    slug = _HTTP_SLUGS.get(exc.status_code)
    request.scope[PROBLEM_SCOPE_KEY] = slug or str(exc.status_code)
    return problem_response(exc.status_code, slug, detail, headers=exc.headers)


async def _validation_error(request: Request, exc: Exception) -> ProblemResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [
        {
            "loc": [str(part) for part in error.get("loc", ())],
            "msg": str(error.get("msg", "")),
            "type": str(error.get("type", "")),
        }
        for error in exc.errors()
    ]
    detail = "; ".join(
        f"{'.'.join(e['loc'][1:] or e['loc'])}: {e['msg']}" for e in errors
    ) or "invalid request"
    request.scope[PROBLEM_SCOPE_KEY] = "invalid-parameter"
    return problem_response(422, "invalid-parameter", detail, title="Invalid parameter",
                            extra={"errors": errors})


async def _unhandled(request: Request, exc: Exception) -> ProblemResponse:
    logger.error("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    request.scope[PROBLEM_SCOPE_KEY] = "internal-error"
    return problem_response(500, "internal-error", "the server failed to process the request",
                            title="Internal error")


def install_error_handlers(app: FastAPI) -> None:
    """Answer every error of ``app`` with a problem+json body."""
    app.add_exception_handler(ApiError, _api_error)
    app.add_exception_handler(ValueError, _api_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(Exception, _unhandled)
