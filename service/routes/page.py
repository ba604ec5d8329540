"""``GET /``: a small page to try the service (static HTML + JS in `service/static`).

``GET /favicon.ico`` answers with the page's icon, an SVG (browsers and tools ask for it).
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

from .common import StateDep

__all__ = ["STATIC_DIR", "router", "static_dir"]

#: The page's files next to the code (``RETARGET_STATIC_DIR`` overrides).
STATIC_DIR = Path(__file__).resolve().parent.parent / "static"

router = APIRouter()


def static_dir(configured: Path | None) -> Path:
    """The directory the page is served from."""
    return configured if configured is not None else STATIC_DIR


@router.get("/", include_in_schema=False)
async def index(state: StateDep) -> FileResponse:
    """The page: upload, pick an aspect, see input, importance and output side by side."""
    page = static_dir(state.settings.static_dir) / "index.html"
    if not page.is_file():
        raise HTTPException(404, "the page's files are not installed (RETARGET_STATIC_DIR)")
    return FileResponse(page, media_type="text/html")


@router.get("/favicon.ico", include_in_schema=False)
async def favicon(state: StateDep) -> FileResponse:
    """The icon of the page (SVG, whatever the path's suffix says)."""
    icon = static_dir(state.settings.static_dir) / "favicon.svg"
    if not icon.is_file():
        raise HTTPException(404, "the page's files are not installed (RETARGET_STATIC_DIR)")
    return FileResponse(icon, media_type="image/svg+xml",
                        headers={"Cache-Control": "public, max-age=86400"})
