"""Helpers shared by the routes: app state access, uploads, headers, negotiation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, File, Form, Request, UploadFile

from retarget.importance import parse_importance_method
from retarget.lines import MAX_WEIGHT
from retarget.pipeline import MAX_SIDE, MAX_UPRIGHT, parse_aspect

from ..jobs import JobResult
from ..metrics import Metrics
from ..schemas import (
    IMPORTANCE_DESCRIPTION,
    LINE_MIN_LENGTH_DESCRIPTION,
    LINE_WEIGHT_DESCRIPTION,
    LINES_DESCRIPTION,
    POINTS_DESCRIPTION,
    POINTS_EXAMPLE,
    UPRIGHT_DESCRIPTION,
    Boundary,
    Coordinates,
    ImportanceMode,
    MeshKind,
)
from ..settings import Settings
from ..workers import WorkerPool

__all__ = [
    "BoundaryForm",
    "CellForm",
    "CoordinatesForm",
    "ImportanceForm",
    "ImportanceMapUpload",
    "ImportanceModeForm",
    "LineMinLengthForm",
    "LineWeightForm",
    "LinesForm",
    "MeshForm",
    "PointsForm",
    "ProtectMaskUpload",
    "ServiceState",
    "StateDep",
    "UprightForm",
    "importance_option",
    "read_upload",
    "record",
    "result_headers",
    "service_state",
    "target_option",
    "wants_json",
]

# The form fields several routes take, declared once (defaults stay in each route).
MeshForm = Annotated[MeshKind, Form(description="Kind of cells.")]
CoordinatesForm = Annotated[Coordinates, Form(description="Barycentric coordinates.")]
CellForm = Annotated[float | None, Form(ge=2, le=MAX_SIDE,
                                        description="Cell edge in input pixels.")]
BoundaryForm = Annotated[Boundary, Form(description="Boundary constraint.")]
ImportanceForm = Annotated[str, Form(max_length=200, description=IMPORTANCE_DESCRIPTION)]
ImportanceModeForm = Annotated[ImportanceMode, Form(
    description="Combine a user map / mask with the automatic map, or use it alone.")]
ImportanceMapUpload = Annotated[UploadFile | None, File(
    description="User importance image (gray; brighter = more important).")]
ProtectMaskUpload = Annotated[UploadFile | None, File(
    description="Mask image; non-zero pixels are protected.")]
PointsForm = Annotated[str | None, Form(max_length=10_000, description=POINTS_DESCRIPTION,
                                        examples=[POINTS_EXAMPLE])]
# Checked by the library (retarget.lines.check_lines_mode) for its message, not an enum.
LinesForm = Annotated[str, Form(max_length=16, description=LINES_DESCRIPTION)]
LineMinLengthForm = Annotated[float, Form(gt=0, le=1, allow_inf_nan=False,
                                          description=LINE_MIN_LENGTH_DESCRIPTION)]
LineWeightForm = Annotated[float, Form(ge=0, le=MAX_WEIGHT, allow_inf_nan=False,
                                       description=LINE_WEIGHT_DESCRIPTION)]
UprightForm = Annotated[float, Form(ge=0, le=MAX_UPRIGHT, allow_inf_nan=False,
                                    description=UPRIGHT_DESCRIPTION)]

#: Order of the stages in the timing headers.
STAGE_ORDER = ("queue", "decode", "importance", "mesh", "solve", "render", "pipeline",
               "encode", "work")


@dataclass
class ServiceState:
    """What the routes need: settings, the pool and the metrics (``app.state.service``)."""

    settings: Settings
    pool: WorkerPool
    metrics: Metrics


def service_state(request: Request) -> ServiceState:
    """The `ServiceState` of the application serving ``request``."""
    return request.app.state.service


#: A route parameter ``state: StateDep`` receives the app's `ServiceState`.
StateDep = Annotated[ServiceState, Depends(service_state)]


async def read_upload(upload: UploadFile | None) -> bytes | None:
    """The bytes of an optional upload (None when absent; the body limit bounds them)."""
    if upload is None:
        return None
    return await upload.read()


def importance_option(text: str) -> str | dict[str, float]:
    """``importance`` as the library takes it: a method name or a {cue: weight} blend."""
    return parse_importance_method(text)  # ValueError: 422 invalid-parameter


def target_option(aspect: str | None, width: int | None, height: int | None
                  ) -> dict[str, object]:
    """The library's ``aspect`` or ``size`` option from the form fields.

    Parameters
    ----------
    aspect : str or None
        The ``aspect`` field (``16:9``, ``4/3`` or a number).
    width, height : int or None
        The ``width`` and ``height`` fields.

    Returns
    -------
    option : dict
        ``{"aspect": aspect}`` or ``{"size": (width, height)}``.

    Raises
    ------
    ValueError
        (422) For both or neither of ``aspect`` and the size, one side alone, or an
        unusable aspect (the library's message, before a worker is taken).
    """
    if aspect is not None and (width is not None or height is not None):
        raise ValueError("give either aspect or width and height, not both")
    if aspect is not None:
        parse_aspect(aspect)
        return {"aspect": aspect}
    if width is None and height is None:
        raise ValueError("give aspect (e.g. 16:9) or width and height")
    if width is None or height is None:
        raise ValueError("width and height must be given together")
    return {"size": (width, height)}


def wants_json(accept: str | None) -> bool:
    """Whether ``Accept`` prefers ``application/json`` to an image (ties go to the image)."""
    if not accept:
        return False
    best_json, best_image = 0.0, 0.0
    for item in accept.split(","):
        parts = [p.strip() for p in item.split(";")]
        media = parts[0].lower()
        q = 1.0
        for param in parts[1:]:
            key, _, value = param.partition("=")
            if key.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        if media == "application/json":
            best_json = max(best_json, q)
        elif media.startswith("image/") or media == "*/*":
            best_image = max(best_image, q)
    return best_json > best_image


def result_headers(result: JobResult, queue_seconds: float) -> dict[str, str]:
    """X-Retarget-* and Server-Timing headers of a job result (milliseconds)."""
    timings = {"queue": queue_seconds, **result.timings}
    ordered = [name for name in STAGE_ORDER if name in timings]
    ordered += [name for name in timings if name not in ordered]
    return {
        "X-Retarget-Width": str(result.width),
        "X-Retarget-Height": str(result.height),
        "X-Retarget-Timings": ";".join(f"{n}={timings[n] * 1000:.1f}ms" for n in ordered),
        "Server-Timing": ", ".join(f"{n};dur={timings[n] * 1000:.1f}" for n in ordered),
    }


def record(metrics: Metrics, result: JobResult, queue_seconds: float) -> None:
    """Record a job's stage durations."""
    metrics.observe_stages({"queue": queue_seconds, **result.timings})
