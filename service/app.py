"""The FastAPI application: ``create_app(settings)`` and the module-level ``app``.

Run it with ``retarget serve`` or ``uvicorn service.app:app``; settings come from the
``RETARGET_*`` environment variables (`service.settings`). At start-up the worker pool
is created and warmed up in the background: ``/healthz`` answers at once, ``/readyz``
once every worker is ready. Requests arriving earlier are served, only slower.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from typing import Any

import cv2
from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from prometheus_client import CollectorRegistry
from pydantic.json_schema import models_json_schema

from retarget import __version__

from . import jobs
from .errors import install_error_handlers
from .metrics import Metrics
from .middleware import BodyLimitMiddleware, RequestMetricsMiddleware
from .routes import health, importance, metrics, page, preview, retarget
from .routes.common import ServiceState
from .schemas import Health, Problem, RetargetJSON
from .settings import Settings, get_settings
from .workers import WorkerPool

__all__ = ["app", "create_app"]

logger = logging.getLogger("service")

_DESCRIPTION = """\
Content-aware image retargeting: change an image's aspect ratio and keep what matters
undistorted (conformal maps of regular polygon meshes, Chen & Gotsman).

Errors are RFC 9457 problem details (`application/problem+json`) whose `type` is a stable
URI `https://retarget.dev/problems/<slug>`: malformed-request (400), payload-too-large
(413), unsupported-media-type (415), invalid-parameter, image-too-large, corrupt-image
(422), overloaded (503, with Retry-After), worker-lost (503), timeout (504).
"""


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the application for ``settings`` (default: from the environment)."""
    settings = settings or get_settings()
    registry = CollectorRegistry()  # this app's metrics only, not the process-global one
    service_metrics = Metrics(registry)
    pool = WorkerPool(settings.workers, settings.queue_size, kind=settings.pool,
                      retry_after=settings.retry_after,
                      on_worker_lost=service_metrics.workers_lost.inc)
    state = ServiceState(settings=settings, pool=pool, metrics=service_metrics)

    @contextlib.asynccontextmanager
    async def lifespan(application: FastAPI) -> AsyncIterator[None]:
        limiter, cv2_threads = None, cv2.getNumThreads()
        if settings.pool == "thread":  # the workers share this process's native pools
            cv2.setNumThreads(1)
            limiter = jobs.limit_native_threads()
        pool.start()
        warming = asyncio.create_task(pool.warm_up())
        try:
            yield
        finally:
            warming.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await warming
            pool.shutdown()
            if settings.pool == "thread":
                cv2.setNumThreads(cv2_threads)
                if limiter is not None:
                    limiter.restore_original_limits()

    application = FastAPI(
        title="retarget",
        version=__version__,
        description=_DESCRIPTION,
        lifespan=lifespan,
        generate_unique_id_function=_operation_id,
    )
    application.state.service = state
    install_error_handlers(application)
    routers = [module.router
               for module in (retarget, preview, importance, health, metrics, page)]
    for router in routers:
        application.include_router(router)
    application.mount("/static", StaticFiles(directory=page.static_dir(settings.static_dir),
                                              check_dir=False), name="static")

    # outermost last: metrics see everything, including the body limit's 413
    application.add_middleware(BodyLimitMiddleware, max_body_bytes=settings.max_body_bytes)
    # the routers' own routes first: FastAPI (0.16x) wraps included routers in objects
    # without a path, so a request refused before routing would count as "unmatched"
    application.add_middleware(RequestMetricsMiddleware, metrics=service_metrics,
                               routes=lambda: [*(route for router in routers
                                                 for route in router.routes),
                                               *application.router.routes])

    service_metrics.gauge("retarget_queue_depth", "Jobs waiting for a worker.",
                          lambda: pool.queued)
    service_metrics.gauge("retarget_jobs_in_flight", "Jobs admitted and not finished.",
                          lambda: pool.in_flight)
    service_metrics.gauge("retarget_pool_workers", "Size of the worker pool.",
                          lambda: pool.size)
    service_metrics.gauge("retarget_queue_capacity", "Jobs admitted beyond the workers.",
                          lambda: pool.queue_size)
    service_metrics.gauge("retarget_ready", "1 when the pool is started and warmed up.",
                          lambda: float(pool.ready))

    def openapi() -> dict[str, Any]:
        if application.openapi_schema is None:
            schema = get_openapi(title=application.title, version=application.version,
                                 description=application.description,
                                 routes=application.routes)
            _, definitions = models_json_schema(
                [(model, "serialization") for model in (Problem, RetargetJSON, Health)],
                ref_template="#/components/schemas/{model}",
            )
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            for name, definition in definitions.get("$defs", {}).items():
                components.setdefault(name, definition)
            for name, definition in components.items():
                if name.startswith("Body_"):
                    _form_fields_without_null(definition)
            application.openapi_schema = schema
        return application.openapi_schema

    application.openapi = openapi  # type: ignore[method-assign]
    return application


def _operation_id(route: APIRoute) -> str:
    """The operationId of a route: its function's name (``retarget_image``), unique here.

    FastAPI's default appends the path and method (``retarget_image_retarget_post``), which
    generated clients then carry in every function and form-model name.
    """
    return route.name


def _form_fields_without_null(body: dict[str, Any]) -> None:
    """Describe optional form fields as their type, not ``anyOf [type, null]``.

    In a multipart form an optional field is simply left out; there is no null value
    to send (the string "null" is not accepted), and a file part is a file part.
    """
    for name, field in body.get("properties", {}).items():
        options = field.get("anyOf")
        if not isinstance(options, list):
            continue
        kept = [option for option in options if option.get("type") != "null"]
        if len(kept) == 1 and len(kept) < len(options):
            del field["anyOf"]
            body["properties"][name] = {**kept[0], **field}


app = create_app()
