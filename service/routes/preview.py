"""``POST /retarget/preview``: re-solve a prepared image for moved handles (the page)."""

from __future__ import annotations

import dataclasses
import hashlib
import re
from typing import Annotated, Literal

from fastapi import APIRouter, File, Form, Request, UploadFile
from fastapi.responses import Response

from retarget.lines import DEFAULT_MIN_LENGTH, DEFAULT_WEIGHT, check_lines_mode
from retarget.pipeline import DEFAULT_UPRIGHT, MAX_SIDE

from ..preview import (
    DIGEST_LENGTH,
    PreviewJob,
    UploadStore,
    parse_points,
    run_preview,
)
from ..schemas import (
    DEFAULT_COORDINATES,
    DEFAULT_MESH,
    Boundary,
    ImportanceMode,
    problem_responses,
)
from .common import (
    BoundaryForm,
    CellForm,
    CoordinatesForm,
    ImportanceForm,
    ImportanceMapUpload,
    ImportanceModeForm,
    LineMinLengthForm,
    LinesForm,
    LineWeightForm,
    MeshForm,
    PointsForm,
    ProtectMaskUpload,
    StateDep,
    UprightForm,
    importance_option,
    read_upload,
    record,
    result_headers,
    target_option,
)

__all__ = ["router"]

router = APIRouter(tags=["preview"])

#: The server process keeps uploads within 1 / UPLOAD_SHARE of a worker's cache budget.
UPLOAD_SHARE = 8

_DESCRIPTION = """\
A quick render for interactive editing. The first request sends the ``image`` (and its
SHA-256 ``digest``, or the server computes it); the worker prepares the problem
(importance, mesh, weights, factorisation) and keeps it in its memory-bounded LRU cache.
Later requests send the ``digest`` without the image, with new ``points`` and target
size: a re-solve and a render at ``preview`` pixels on the longer side.

The server keeps the uploaded bytes as well and hands them to the worker with the job
(``resent`` in the answer); a worker that has not prepared the image yet prepares it
(``cache: prepared``), so after one preparation per worker every request is a hit. When
the server does not hold them either (evicted, restarted, another replica) it answers
409 ``image-not-held``: send the same request again with the image. The masks and the mesh
and importance options are part of what is held: changing them is a new preparation.

The answer is JSON: the preview image in base64, where each handle landed (output
pixels of the full size), the mesh and its deformation (for an overlay), the cache state
(``hit`` or ``prepared``) and timings. The final image at full size is ``POST /retarget``
with the same ``points``.
"""


@router.post(
    "/retarget/preview",
    response_class=Response,
    summary="Preview a retargeting with handles",
    description=_DESCRIPTION,
    response_description="JSON with the preview image and the handles' positions.",
    responses={200: {"content": {"application/json": {}}},
               **problem_responses(400, 409, 413, 415, 422, 503, 504, descriptions={
                   409: "This worker does not hold the digest: send the request again "
                        "with the image (image-not-held)."})},
)
async def preview_image(
    request: Request,
    state: StateDep,
    digest: Annotated[str | None, Form(
        description="SHA-256 of the image bytes, in hex (required without image).",
        min_length=DIGEST_LENGTH, max_length=DIGEST_LENGTH)] = None,
    image: Annotated[UploadFile | None, File(
        description="The image, on the first request or after a 409.")] = None,
    points: PointsForm = None,
    aspect: Annotated[str | None, Form(
        description="Target width:height (or give width and height).", max_length=64)] = None,
    width: Annotated[int | None, Form(ge=2, le=MAX_SIDE, description="Output width.")] = None,
    height: Annotated[int | None, Form(ge=2, le=MAX_SIDE,
                                       description="Output height.")] = None,
    preview: Annotated[int, Form(ge=16, le=4096, description=(
        "Longer side of the rendered preview, in pixels (the solve is at full size)."))] = 512,
    draft: Annotated[bool, Form(description=(
        "A frame of a drag: one solve with the weights the last answer ended with, "
        "without the fold-over rounds (fast; folds may remain, see folded_faces). "
        "Send the last position again without it when the drag ends."))] = False,
    mesh: MeshForm = DEFAULT_MESH,
    coordinates: CoordinatesForm = (
        DEFAULT_COORDINATES),
    cell: CellForm = None,
    boundary: BoundaryForm = Boundary.sliding,
    importance: ImportanceForm = "auto",
    importance_mode: ImportanceModeForm = (
        ImportanceMode.add),
    importance_map: ImportanceMapUpload = None,
    protect_mask: ProtectMaskUpload = None,
    lines: LinesForm = "none",
    line_min_length: LineMinLengthForm = DEFAULT_MIN_LENGTH,
    line_weight: LineWeightForm = DEFAULT_WEIGHT,
    upright: UprightForm = DEFAULT_UPRIGHT,
    format: Annotated[Literal["jpeg", "png", "webp"], Form(
        description="Format of the preview image.")] = "jpeg",
    quality: Annotated[int, Form(ge=1, le=100, description="JPEG / WebP quality.")] = 80,
) -> Response:
    """Answer from this worker's prepared problem, or prepare it from the image."""
    settings = state.settings
    data = await read_upload(image)
    if digest is not None and not re.fullmatch(r"[0-9a-fA-F]{64}", digest):
        raise ValueError("digest must be 64 hexadecimal digits (SHA-256)")
    if data is not None:
        uploaded = hashlib.sha256(data).hexdigest()
        if digest is not None and digest.lower() != uploaded:
            raise ValueError("digest must be the SHA-256 (hex) of the uploaded image")
        digest = uploaded
    elif digest is None:
        raise ValueError("give the image, or the digest of an image sent before")
    prepare: dict[str, object] = {
        "mesh": mesh.value, "coordinates": coordinates.value, "boundary": boundary.value,
        "importance": importance_option(importance), "importance_mode": importance_mode.value,
        "lines": check_lines_mode(lines), "line_min_length": line_min_length,
        "line_weight": line_weight, "upright": upright,
    }
    if cell is not None:
        prepare["cell"] = cell
    job = PreviewJob(
        digest=digest.lower(), image=data, importance_map=await read_upload(importance_map),
        protect_mask=await read_upload(protect_mask), prepare=prepare,
        target=target_option(aspect, width, height), points=parse_points(points),
        preview=preview, draft=draft,
        format=format, quality=quality, cache_bytes=settings.preview_cache_bytes,
        max_pixels=settings.max_pixels, max_side=settings.max_side,
    )
    uploads = _uploads(request, settings.preview_cache_bytes // UPLOAD_SHARE)
    if data is not None:
        uploads.put(job.digest, data)
    else:
        # Any idle worker takes the job: give it the bytes, which it decodes only if it
        # has not prepared this image yet (a few hundred kB through a pipe, ~1 ms).
        held = uploads.get(job.digest)
        if held is not None:
            job = dataclasses.replace(job, image=held, resent=True)
    result, queued = await state.pool.run(run_preview, job, timeout=settings.request_timeout)
    record(state.metrics, result, queued)
    headers = result_headers(result, queued)
    headers["Cache-Control"] = "no-store"
    return Response(content=result.body, media_type=result.media_type, headers=headers)


def _uploads(request: Request, limit_bytes: int) -> UploadStore:
    """The application's store of uploaded images (made on first use)."""
    store = getattr(request.app.state, "preview_uploads", None)
    if store is None:
        store = request.app.state.preview_uploads = UploadStore(limit_bytes)
    return store
