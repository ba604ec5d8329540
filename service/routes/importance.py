"""``POST /importance``: the importance map the retargeting would use, as a gray PNG."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, UploadFile
from fastapi.responses import Response

from ..jobs import ImportanceJob, run_importance
from ..schemas import (
    ImportanceMode,
    image_responses,
    problem_responses,
)
from .common import (
    ImportanceForm,
    ImportanceMapUpload,
    ImportanceModeForm,
    ProtectMaskUpload,
    StateDep,
    importance_option,
    read_upload,
    record,
    result_headers,
)

__all__ = ["router"]

router = APIRouter(tags=["retarget"])


@router.post(
    "/importance",
    response_class=Response,
    summary="Importance map of an image",
    description="The importance of every pixel of the uploaded image, in [0, 1], as an 8-bit "
    "gray PNG of the input's size (255 = most important), computed like `POST /retarget` "
    "does (`importance`, `importance_map`, `protect_mask`, `importance_mode`).",
    response_description="The importance map as a gray PNG.",
    responses={
        **image_responses(media_types=("image/png",), json_model=None,
                          description="The importance map, 8-bit gray PNG, input size."),
        **problem_responses(400, 413, 415, 422, 503, 504),
    },
)
async def importance_image(
    state: StateDep,
    image: Annotated[UploadFile, File(description="The image to analyse.")],
    importance: ImportanceForm = "auto",
    importance_mode: ImportanceModeForm = (
        ImportanceMode.add),
    importance_map: ImportanceMapUpload = None,
    protect_mask: ProtectMaskUpload = None,
) -> Response:
    """Compute one importance map in a worker."""
    settings = state.settings
    job = ImportanceJob(
        image=await image.read(),
        importance_map=await read_upload(importance_map),
        protect_mask=await read_upload(protect_mask),
        method=importance_option(importance),
        mode=importance_mode.value,
        max_pixels=settings.max_pixels,
        max_side=settings.max_side,
    )
    result, queued = await state.pool.run(run_importance, job, timeout=settings.request_timeout)
    record(state.metrics, result, queued)
    headers = result_headers(result, queued)
    headers["Content-Disposition"] = 'inline; filename="importance.png"'
    return Response(content=result.body, media_type=result.media_type, headers=headers)
