"""``GET /metrics``: Prometheus text exposition."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import Response
from prometheus_client import generate_latest

from ..metrics import CONTENT_TYPE
from .common import StateDep

__all__ = ["router"]

router = APIRouter(tags=["operations"])


@router.get(
    "/metrics",
    response_class=Response,
    summary="Prometheus metrics",
    responses={200: {"description": "Prometheus text format 0.0.4.",
                     "content": {"text/plain": {"schema": {"type": "string"}}}}},
)
async def metrics(state: StateDep) -> Response:
    """Requests, durations by stage, queue depth and rejections (see `service.metrics`)."""
    return Response(generate_latest(state.metrics.registry), media_type=CONTENT_TYPE)
