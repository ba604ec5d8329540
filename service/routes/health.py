"""``GET /healthz`` (the process answers) and ``GET /readyz`` (it can do work)."""

from __future__ import annotations

from fastapi import APIRouter

from ..errors import NotReady
from ..schemas import Health, problem_responses
from .common import StateDep

__all__ = ["router"]

router = APIRouter(tags=["operations"])


@router.get("/healthz", response_model=Health, summary="Liveness")
async def healthz() -> Health:
    """Always ``{"status": "ok"}`` while the event loop runs (no work is queued for it)."""
    return Health(status="ok")


@router.get(
    "/readyz",
    response_model=Health,
    summary="Readiness",
    responses=problem_responses(503, descriptions={503: "Not started or warming up "
                                                   "(not-ready)."}),
)
async def readyz(state: StateDep) -> Health:
    """200 once the worker pool is started and every worker has warmed up, else 503."""
    pool = state.pool
    if not pool.ready:
        raise NotReady("the worker pool is starting or warming up")
    return Health(status="ready", workers=pool.size, pool=pool.kind)
