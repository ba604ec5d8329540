"""``POST /retarget``: an uploaded image at a new aspect ratio or size."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, Request, UploadFile
from fastapi.responses import Response

from retarget.crop import check_crop
from retarget.lines import DEFAULT_MIN_LENGTH, DEFAULT_WEIGHT, check_lines_mode
from retarget.pipeline import DEFAULT_UPRIGHT, MAX_SIDE

from ..jobs import RetargetJob, run_retarget
from ..preview import parse_points
from ..schemas import (
    CROP_DESCRIPTION,
    DEFAULT_COORDINATES,
    DEFAULT_MESH,
    IMAGE_MEDIA_TYPES,
    Boundary,
    ImportanceMode,
    OutputFormat,
    RetargetJSON,
    image_responses,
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
    wants_json,
)

__all__ = ["router"]

router = APIRouter(tags=["retarget"])

_DESCRIPTION = """\
Retarget an uploaded image (JPEG, PNG, WebP, TIFF or BMP; the format is read from the
bytes) to the aspect ratio ``aspect`` (``16:9``, ``4/3`` or a number: the output keeps
one side of the input and shortens the other) or to ``width`` x ``height``.

**Output format**: ``format`` if given, else the server default (``RETARGET_DEFAULT_FORMAT``,
by default the input's format, png for TIFF and BMP input). ``quality`` (1-100) applies to
jpeg and webp and is ignored for png.

**Alpha** is warped with the colours and kept in png and webp; jpeg has none, so a
transparent input is composited on white.

**Response**: the image bytes (``image/png``, ``image/jpeg`` or ``image/webp``), or with
``Accept: application/json`` a JSON object with the image in base64, the mesh and its
deformation, the energy, timings and diagnostics. Both carry ``X-Retarget-Width``,
``X-Retarget-Height``, ``X-Retarget-Timings`` and ``Server-Timing``.

``importance_map`` (any size; brighter = more important) and ``protect_mask`` (non-zero =
protect) are images too, decoded the same way and converted to gray (luminance, alpha
ignored).
"""


@router.post(
    "/retarget",
    response_class=Response,
    summary="Retarget an image",
    description=_DESCRIPTION,
    response_description="The retargeted image, or JSON with Accept: application/json.",
    responses={
        **image_responses(media_types=tuple(IMAGE_MEDIA_TYPES.values()),
                          json_model=RetargetJSON,
                          description="The retargeted image (or JSON)."),
        **problem_responses(400, 413, 415, 422, 503, 504),
    },
)
async def retarget_image(
    request: Request,
    state: StateDep,
    image: Annotated[UploadFile, File(description="The image to retarget.")],
    aspect: Annotated[str | None, Form(
        description="Target width:height, e.g. 16:9, 4/3 or 1.5 (or give width and height).",
        max_length=64)] = None,
    width: Annotated[int | None, Form(ge=2, le=MAX_SIDE,
                                      description="Output width (with height).")] = None,
    height: Annotated[int | None, Form(ge=2, le=MAX_SIDE,
                                       description="Output height (with width).")] = None,
    mesh: MeshForm = DEFAULT_MESH,
    coordinates: CoordinatesForm = (
        DEFAULT_COORDINATES),
    cell: CellForm = None,
    boundary: BoundaryForm = Boundary.sliding,
    importance: ImportanceForm = "auto",
    crop: Annotated[str, Form(max_length=16, description=CROP_DESCRIPTION)] = "auto",
    lines: LinesForm = "none",
    line_min_length: LineMinLengthForm = DEFAULT_MIN_LENGTH,
    line_weight: LineWeightForm = DEFAULT_WEIGHT,
    upright: UprightForm = DEFAULT_UPRIGHT,
    points: PointsForm = None,
    importance_mode: ImportanceModeForm = (
        ImportanceMode.add),
    importance_map: ImportanceMapUpload = None,
    protect_mask: ProtectMaskUpload = None,
    format: Annotated[OutputFormat | None, Form(
        description="Output format (default: the input's; png for tiff / bmp).")] = None,
    quality: Annotated[int | None, Form(ge=1, le=100,
                                        description="JPEG / WebP quality.")] = None,
) -> Response:
    """Retarget one image in a worker and answer with the encoded result."""
    settings = state.settings
    options: dict[str, object] = {
        "mesh": mesh.value, "coordinates": coordinates.value, "boundary": boundary.value,
        "importance": importance_option(importance), "importance_mode": importance_mode.value,
        "crop": check_crop(crop),  # the library's message (422), before a worker is taken
        "lines": check_lines_mode(lines), "line_min_length": line_min_length,
        "line_weight": line_weight, "upright": upright,
    }
    if cell is not None:
        options["cell"] = cell
    handles = parse_points(points)
    if handles is not None:
        options["points"] = handles
    options.update(target_option(aspect, width, height))
    as_json = wants_json(request.headers.get("accept"))
    job = RetargetJob(
        image=await image.read(),
        importance_map=await read_upload(importance_map),
        protect_mask=await read_upload(protect_mask),
        options=options,
        format=format.value if format is not None else None,
        default_format=settings.default_format,
        quality=quality if quality is not None else settings.default_quality,
        as_json=as_json,
        max_pixels=settings.max_pixels,
        max_side=settings.max_side,
    )
    result, queued = await state.pool.run(run_retarget, job, timeout=settings.request_timeout)
    record(state.metrics, result, queued)
    headers = result_headers(result, queued)
    if not as_json:
        headers["Content-Disposition"] = f'inline; filename="retargeted.{result.format}"'
    headers["Vary"] = "Accept"
    return Response(content=result.body, media_type=result.media_type, headers=headers)

