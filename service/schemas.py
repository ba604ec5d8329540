"""Request enums, response models and the OpenAPI response descriptions of the routes."""

from __future__ import annotations

from enum import StrEnum
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from retarget.coordinates import FAMILIES
from retarget.importance import IMPORTANCE_METHODS
from retarget.mesh import MESH_KINDS

from .errors import PROBLEM_MEDIA_TYPE

__all__ = [
    "DEFAULT_COORDINATES",
    "DEFAULT_MESH",
    "IMAGE_MEDIA_TYPES",
    "IMPORTANCE_DESCRIPTION",
    "OUTPUT_FORMATS",
    "Boundary",
    "Coordinates",
    "Health",
    "ImportanceMode",
    "MeshJSON",
    "MeshKind",
    "OutputFormat",
    "Problem",
    "RetargetJSON",
    "image_responses",
    "problem_responses",
]

MeshKind = StrEnum("MeshKind", {kind: kind for kind in MESH_KINDS})
MeshKind.__doc__ = "Kind of mesh cells."
Coordinates = StrEnum("Coordinates", {family: family for family in FAMILIES})
Coordinates.__doc__ = "Barycentric coordinate family inside each cell."
DEFAULT_MESH = MeshKind("hexagon")
DEFAULT_COORDINATES = Coordinates("mean_value")
IMPORTANCE_DESCRIPTION = (
    "Automatic importance: auto (the default: salient objects, with contrast, edges and "
    "fine-grained saliency near them), classic (the blend before it), none (uniform: a "
    "plain resize unless "
    f"a map or mask is given), one of {', '.join(IMPORTANCE_METHODS)}, or a blend of "
    "those with weights, e.g. contrast:0.7,edges:0.3."
)


CROP_DESCRIPTION = (
    "Cut unimportant margins where the content cannot fit: auto (only where it measures "
    "better than the warp alone), none, or the most of the squeezed side that may be cut, "
    "0 to 0.5."
)

POINTS_DESCRIPTION = (
    "Handles as JSON: a list of [[x, y], [x2, y2]] pairs, the input pixel position (x, y) "
    "landing at (x2, y2) of the output (pixel (row r, column c) is at (c, r)); null for "
    "x2 or y2 leaves that axis free. At most 64, no two in one mesh cell; with handles, "
    "crop=auto does not crop."
)
POINTS_EXAMPLE = "[[[120, 80], [90, 80]], [[300, 40], [null, 40]]]"


LINES_DESCRIPTION = (
    "Keep long straight lines straight: auto (detected lines get a bending penalty in the "
    "energy) or none."
)
LINE_MIN_LENGTH_DESCRIPTION = (
    "With lines=auto, the shortest line kept straight, as a fraction of the image's longer "
    "side, in (0, 1]."
)
LINE_WEIGHT_DESCRIPTION = (
    "With lines=auto, the weight of the bending penalty: more keeps lines straighter and "
    "gives objects less room; 0 detects and reports the lines but keeps none."
)
UPRIGHT_DESCRIPTION = (
    "Weight of the turning term: important content keeps its orientation as well as its "
    "shape (a rocket does not lean); 0 for the paper's conformal energy alone."
)


class Boundary(StrEnum):
    """Boundary constraint: vertices slide along the target's sides, or are stretched."""

    sliding = "sliding"
    fixed = "fixed"


class ImportanceMode(StrEnum):
    """How a user importance map / protect mask combines with the automatic map."""

    add = "add"
    replace = "replace"


class OutputFormat(StrEnum):
    """Encoded output format."""

    png = "png"
    jpeg = "jpeg"
    webp = "webp"


OUTPUT_FORMATS: tuple[str, ...] = tuple(f.value for f in OutputFormat)
IMAGE_MEDIA_TYPES: dict[str, str] = {"png": "image/png", "jpeg": "image/jpeg",
                                     "webp": "image/webp"}


class Problem(BaseModel):
    """An RFC 9457 problem details object."""

    model_config = ConfigDict(extra="allow")

    type: str = Field(..., description="Stable URI of the cause, "
                      "https://retarget.dev/problems/<slug> (or about:blank).")
    title: str = Field(..., description="Short summary of the cause.")
    status: int = Field(..., description="The HTTP status code.")
    detail: str = Field(..., description="What went wrong with this request.")


class Health(BaseModel):
    """Liveness / readiness answer."""

    status: str = Field(..., description="ok or ready.")
    workers: int | None = Field(None, description="Worker pool size.")
    pool: str | None = Field(None, description="Worker kind: process or thread.")


class MeshJSON(BaseModel):
    """The mesh and its deformation, in area coordinates.

    Points are ``[x, y]`` with x to the right and y down; pixel (row r, column c) of the
    input covers ``[c, c + 1] x [r, r + 1]``, so the input is ``[0, W] x [0, H]`` and the
    output ``[0, width] x [0, height]``.
    """

    kind: MeshKind = Field(..., description="Kind of cells.")
    edge: float = Field(..., description="Cell edge length in input pixels.")
    vertices: list[list[float]] = Field(..., description="Undeformed vertices [[x, y], ...].")
    faces: list[list[int]] = Field(..., description="Vertex indices of each face.")
    deformed: list[list[float]] = Field(..., description="Deformed vertices [[x, y], ...].")


class RetargetJSON(BaseModel):
    """The retargeted image with the mesh and the figures of the solve."""

    width: int = Field(..., description="Output width in pixels.")
    height: int = Field(..., description="Output height in pixels.")
    format: OutputFormat = Field(..., description="Format of image_base64.")
    media_type: str = Field(..., description="Media type of image_base64.")
    image_base64: str = Field(..., description="The encoded output image, base64.")
    energy: float | None = Field(..., description="Weighted conformal energy of the solution.")
    timings: dict[str, float] = Field(
        ..., description="Milliseconds per stage of the job: decode, importance, mesh, "
        "solve, render, pipeline (the library call), encode and work (all of the job). The "
        "wait for a worker is in the Server-Timing and X-Retarget-Timings headers (queue).")
    diagnostics: dict[str, float | str | None] = Field(
        ..., description="The library's diagnostics: counts and measures, and `shortcut` "
        "(\"identity\") when the output has the input's size and the image came back "
        "unsolved and unrendered.")
    crop_window: list[float] = Field(
        ..., min_length=4, max_length=4,
        description="The output's rectangle (x0, y0, x1, y1) in output coordinates before "
        "cutting; (0, 0, width, height) when nothing was cut.")
    importance_lost: float = Field(
        ..., description="Fraction of the importance cut away with the margins, in [0, 1].")
    lines: list[list[float]] = Field(
        default_factory=list,
        description="The straight segments kept straight (lines=auto), each [x0, y0, x1, y1, "
        "bending]: endpoints in input area coordinates, and the largest deviation of its "
        "image from a straight line, in output pixels.")
    mesh: MeshJSON


_HEADERS = {
    "X-Retarget-Width": {"description": "Output width in pixels.",
                         "schema": {"type": "integer"}, "required": True},
    "X-Retarget-Height": {"description": "Output height in pixels.",
                          "schema": {"type": "integer"}, "required": True},
    "X-Retarget-Timings": {
        "description": "Milliseconds per stage, e.g. `decode=1.2ms;importance=12.1ms;...`.",
        "schema": {"type": "string"}, "required": True,
    },
    "Server-Timing": {"description": "The same stages as a W3C Server-Timing header.",
                      "schema": {"type": "string"}, "required": True},
}

_BINARY = {"schema": {"type": "string", "format": "binary"}}

_PROBLEM_DESCRIPTIONS = {
    400: "The body is not a readable multipart form (malformed-request).",
    413: "The body is larger than the limit (payload-too-large).",
    415: "An uploaded file is not JPEG, PNG, WebP, TIFF or BMP (unsupported-media-type).",
    422: "A parameter is invalid (invalid-parameter), or an upload is too large "
         "(image-too-large) or corrupt (corrupt-image).",
    503: "Overloaded, with Retry-After (overloaded), or a worker died (worker-lost).",
    504: "The job took longer than the request time limit (timeout).",
}


def problem_responses(*statuses: int, descriptions: dict[int, str] | None = None
                      ) -> dict[int | str, dict[str, Any]]:
    """OpenAPI responses entries for problem+json errors.

    The ``Problem`` schema is added to the components by `service.app` (FastAPI adds only
    the models of ``response_model``, and would document them as application/json).
    """
    out: dict[int | str, dict[str, Any]] = {}
    for status in statuses:
        entry: dict[str, Any] = {
            "description": (descriptions or {}).get(status) or _PROBLEM_DESCRIPTIONS[status],
            "content": {PROBLEM_MEDIA_TYPE: {"schema": {"$ref": "#/components/schemas/Problem"}}},
        }
        if status == 503:
            entry["headers"] = {"Retry-After": {
                "description": "Seconds to wait before retrying (when overloaded).",
                "schema": {"type": "integer"}}}
        out[status] = entry
    return out


def image_responses(*, media_types: tuple[str, ...], json_model: type[BaseModel] | None,
                    description: str) -> dict[int | str, dict[str, Any]]:
    """OpenAPI entry of a 200 answered with image bytes (and optionally JSON)."""
    content: dict[str, Any] = {}
    if json_model is not None:  # first: generated clients model the first media type
        content["application/json"] = {
            "schema": {"$ref": f"#/components/schemas/{json_model.__name__}"}}
    content.update({media: _BINARY for media in media_types})
    return {200: {"description": description, "content": content, "headers": _HEADERS}}
