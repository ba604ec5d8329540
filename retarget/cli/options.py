"""Options shared by ``retarget run`` and ``retarget batch``: parsing and validation.

Values are checked here only as far as argparse can do it cheaply (syntax, ranges, known
names), so that a typo is a usage error (exit status 2); everything else is left to the
library, whose ``ValueError`` becomes one line at the edge (exit status 1).
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from retarget._validate import (
    DEFAULT_LINE_MIN_LENGTH,
    DEFAULT_LINE_WEIGHT,
    DEFAULT_UPRIGHT,
    MAX_LINE_WEIGHT,
    MAX_UPRIGHT,
    check_line_min_length,
    check_line_weight,
    check_lines_mode,
    check_upright,
)
from retarget.coordinates import FAMILIES
from retarget.crop import check_crop
from retarget.imageio import FORMATS
from retarget.importance import IMPORTANCE_METHODS, parse_importance_method
from retarget.mesh import MESH_KINDS

__all__ = [
    "CANONICAL_EXTENSION",
    "EXTENSION_FORMATS",
    "IMAGE_SUFFIXES",
    "QUALITY_FORMATS",
    "SINGLE_THREAD_ENV",
    "RetargetOptions",
    "UsageError",
    "add_retarget_arguments",
    "add_server_arguments",
    "format_from_suffix",
]

#: File extensions (lower case, no dot) of the formats :mod:`retarget.imageio` handles.
EXTENSION_FORMATS: dict[str, str] = {
    "jpg": "jpeg", "jpeg": "jpeg", "jpe": "jpeg", "jfif": "jpeg", "png": "png",
    "webp": "webp", "tif": "tiff", "tiff": "tiff", "bmp": "bmp",
}
#: The usual extension of each format.
CANONICAL_EXTENSION: dict[str, str] = {
    "jpeg": "jpg", "png": "png", "webp": "webp", "tiff": "tif", "bmp": "bmp",
}
#: Formats that take a ``quality``.
QUALITY_FORMATS = ("jpeg", "webp")
#: The file suffixes a batch takes from folders and globs.
IMAGE_SUFFIXES = frozenset("." + ext for ext in EXTENSION_FORMATS)
#: Environment of processes that run one image at a time (batch and service workers):
#: native thread pools at one thread. Read by the libraries when they load, so it is
#: set before a worker process starts (threadpoolctl caps the pools already loaded).
SINGLE_THREAD_ENV = {
    "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1", "NUMEXPR_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
    "OPENCV_FOR_THREADS_NUM": "1",
}


class UsageError(Exception):
    """A bad combination of command-line arguments (exit status 2)."""


def format_from_suffix(suffix: str) -> str | None:
    """The format named by a file extension (``".JPG"`` -> ``"jpeg"``), or None."""
    return EXTENSION_FORMATS.get(suffix.lower().lstrip("."))


@dataclass(frozen=True)
class RetargetOptions:
    """What to do to each image: the pipeline's options and the output encoding.

    Picklable, so that batch workers receive it as is.
    """

    aspect: str | None = None
    size: tuple[int, int] | None = None
    mesh: str = "hexagon"
    coordinates: str = "mean_value"
    cell: float | None = None
    boundary: str = "sliding"
    importance: str = "auto"
    crop: str = "auto"
    lines: str = "none"
    line_min_length: float = DEFAULT_LINE_MIN_LENGTH
    line_weight: float = DEFAULT_LINE_WEIGHT
    upright: float = DEFAULT_UPRIGHT
    protect: str | None = None
    format: str | None = None
    quality: int | None = None
    #: Handles ``((x, y), (x', y'))`` of ``--point``; a target coordinate may be None.
    points: tuple = ()
    #: ``points`` are fractions of the width and height (``batch``), not pixels (``run``).
    relative_points: bool = False

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> RetargetOptions:
        """The options of a parsed command line (see :func:`add_retarget_arguments`)."""
        return cls(
            aspect=args.aspect, size=args.size, mesh=args.mesh, coordinates=args.coordinates,
            cell=args.cell, boundary=args.boundary, importance=args.importance,
            crop=args.crop, lines=args.lines, line_min_length=args.line_min_length,
            line_weight=args.line_weight, upright=args.upright, protect=args.protect,
            format=args.format, quality=args.quality, points=tuple(args.point or ()),
            relative_points=getattr(args, "relative_points", False),
        )

    @property
    def target_label(self) -> str:
        """The target as a file-name-safe text: ``"16x9"`` or ``"800x600"``."""
        if self.size is not None:
            return f"{self.size[0]}x{self.size[1]}"
        return re.sub(r"[:/]", "x", str(self.aspect)).replace(" ", "")

    def pipeline_kwargs(self, source_size: tuple[int, int] | None = None) -> dict[str, Any]:
        """Keyword arguments of :func:`retarget.pipeline.retarget` (without the mask).

        ``source_size`` (width, height) of the image is needed for relative points.
        """
        kwargs = {
            "aspect": self.aspect, "size": self.size, "mesh": self.mesh,
            "coordinates": self.coordinates, "cell": self.cell, "boundary": self.boundary,
            "importance": parse_importance_method(self.importance),
            "crop": check_crop(self.crop), "lines": check_lines_mode(self.lines),
            "line_min_length": check_line_min_length(self.line_min_length),
            "line_weight": check_line_weight(self.line_weight),
            "upright": check_upright(self.upright),
        }
        if self.points:
            kwargs["points"] = self.pixel_points(source_size)
        return kwargs

    def pixel_points(self, source_size: tuple[int, int] | None) -> list:
        """The handles in pixel coordinates of the image (``source_size``: width, height)
        and of its output; relative ones are fractions of the sides, 0 to 1 edge to edge."""
        if not self.relative_points:
            return [list(point) for point in self.points]
        if source_size is None:
            raise ValueError("points are relative: the image size is needed")
        from retarget.sizes import target_size

        width, height = source_size
        out_w, out_h = target_size(width, height, aspect=self.aspect, size=self.size)

        def scaled(value: float | None, length: int) -> float | None:
            return None if value is None else value * length - 0.5

        return [((scaled(x, width), scaled(y, height)), (scaled(tx, out_w), scaled(ty, out_h)))
                for (x, y), (tx, ty) in self.points]

    def quality_for(self, fmt: str) -> int | None:
        """The quality to encode ``fmt`` with: ``--quality`` for JPEG and WebP, else None."""
        return self.quality if fmt in QUALITY_FORMATS else None

    def form_fields(self, fmt: str, source_size: tuple[int, int] | None = None
                    ) -> dict[str, str]:
        """The service's form fields (``POST /retarget``) for an output format;
        ``source_size`` (width, height) as for :meth:`pipeline_kwargs`."""
        fields: dict[str, str] = {}
        if self.points:
            fields["points"] = json.dumps(self.pixel_points(source_size))
        if self.size is not None:
            fields["width"], fields["height"] = str(self.size[0]), str(self.size[1])
        else:
            fields["aspect"] = str(self.aspect)
        fields.update(mesh=self.mesh, coordinates=self.coordinates, boundary=self.boundary,
                      importance=self.importance, crop=self.crop, lines=self.lines,
                      line_min_length=repr(float(self.line_min_length)),
                      line_weight=repr(float(self.line_weight)),
                      upright=repr(float(self.upright)), format=fmt)
        if self.cell is not None:
            fields["cell"] = repr(float(self.cell))
        quality = self.quality_for(fmt)
        if quality is not None:
            fields["quality"] = str(quality)
        return fields


# ------------------------------------------------------------------------ argument types


def _aspect(text: str) -> str:
    from retarget.sizes import parse_aspect

    try:
        parse_aspect(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text


def _size(text: str) -> tuple[int, int]:
    match = re.fullmatch(r"\s*(\d+)\s*[xX:,]\s*(\d+)\s*", text)
    if not match:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT like 800x600, got {text!r}")
    width, height = int(match.group(1)), int(match.group(2))
    if width < 2 or height < 2:
        raise argparse.ArgumentTypeError(f"size must be at least 2x2 pixels, got {text!r}")
    return width, height


def _cell(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"cell must be a number of pixels, got {text!r}") from None
    if not value >= 2 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"cell must be at least 2 pixels, got {text!r}")
    return value


def _quality(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"quality must be an integer, got {text!r}") from None
    if not 1 <= value <= 100:
        raise argparse.ArgumentTypeError(f"quality must be 1 to 100, got {value}")
    return value


def _format(text: str) -> str:
    fmt = EXTENSION_FORMATS.get(text.lower().lstrip("."))
    if fmt is None:
        raise argparse.ArgumentTypeError(
            f"format must be one of {', '.join(FORMATS)}, got {text!r}"
        )
    return fmt


def _crop(text: str) -> str:
    try:
        check_crop(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text.strip().lower()


def _number(text: str) -> float:
    """``text`` as a float, NaN for what is not a number (the checks then refuse it)."""
    try:
        return float(text)
    except ValueError:
        return math.nan


def _checked_number(check: Callable[[float], float], wanted: str) -> Callable[[str], float]:
    """An argument type: the number ``check`` accepts, else a usage error saying it must
    be ``wanted``."""
    def parse(text: str) -> float:
        try:
            return check(_number(text))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{wanted}, got {text!r}") from None

    return parse


_upright = _checked_number(check_upright, f"upright must be a number in [0, {MAX_UPRIGHT:g}]")
_line_min_length = _checked_number(
    check_line_min_length, "line_min_length must be a fraction of the longer side in (0, 1]")
_line_weight = _checked_number(
    check_line_weight, f"line_weight must be a finite number in [0, {MAX_LINE_WEIGHT:g}]")


def _lines(text: str) -> str:
    try:
        return check_lines_mode(text.strip().lower())
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


_NUMBER = r"\s*([-+0-9.eE]+|nan|inf)\s*"
_TARGET = r"\s*([-+0-9.eE]+|nan|inf|_)\s*"


def _point(text: str) -> tuple[tuple[float, float], tuple[float | None, float | None]]:
    """``X,Y:X2,Y2``; ``_`` for a free target coordinate (``X,Y:X2,_``)."""
    match = re.fullmatch(f"{_NUMBER},{_NUMBER}:{_TARGET},{_TARGET}", text, flags=re.I)
    try:
        if not match:
            raise ValueError
        x, y, tx, ty = (None if group == "_" else float(group) for group in match.groups())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"point must be X,Y:X2,Y2 (numbers; _ for a free target coordinate), got {text!r}"
        ) from None
    if any(v is not None and not math.isfinite(v) for v in (x, y, tx, ty)):
        raise argparse.ArgumentTypeError(f"point must hold finite numbers, got {text!r}")
    if tx is None and ty is None:
        raise argparse.ArgumentTypeError(f"point must keep one target coordinate, got {text!r}")
    return (x, y), (tx, ty)


def _importance(text: str) -> str:
    try:
        parse_importance_method(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return text


# ------------------------------------------------------------------------ argument groups


def add_retarget_arguments(parser: argparse.ArgumentParser, *,
                           relative_points: bool = False) -> None:
    """The target and the pipeline's options, and the output encoding.

    ``relative_points``: ``--point`` takes fractions of the width and height (``batch``,
    where they must mean something for every image), else pixels.
    """
    target = parser.add_argument_group("target (one is required)")
    exclusive = target.add_mutually_exclusive_group(required=True)
    exclusive.add_argument(
        "--aspect", "-a", type=_aspect, metavar="W:H",
        help="target aspect ratio, e.g. 16:9, 4/3 or 1.5; one side of the input is kept "
        "and the other shortened",
    )
    exclusive.add_argument(
        "--size", "-s", type=_size, metavar="WxH",
        help="explicit output size in pixels, e.g. 800x600 (may enlarge)",
    )
    method = parser.add_argument_group("method")
    method.add_argument("--mesh", choices=MESH_KINDS, default="hexagon",
                        help="kind of mesh cells (default: %(default)s)")
    method.add_argument("--coordinates", choices=FAMILIES, default="mean_value",
                        metavar="FAMILY",
                        help="barycentric coordinates inside each cell: "
                        f"{', '.join(FAMILIES)} (default: %(default)s)")
    method.add_argument("--cell", type=_cell, metavar="PX",
                        help="cell edge in input pixels (default: shorter side / 32, >= 6; at most "
                        "the shorter side / 3 with the sliding boundary)")
    method.add_argument("--boundary", choices=("sliding", "fixed"), default="sliding",
                        help="boundary vertices slide along the sides, or are stretched into "
                        "place (default: %(default)s)")
    method.add_argument(
        "--importance", type=_importance, default="auto", metavar="METHOD",
        help="importance map: auto (salient objects, with detail near them), classic (the "
        "blend before it: contrast, edges, fine-grained), none, one of "
        f"{', '.join(IMPORTANCE_METHODS)}, or a blend like 'contrast:0.7,edges:0.3' "
        "(default: %(default)s)",
    )
    method.add_argument(
        "--crop", type=_crop, default="auto", metavar="CROP",
        help="cut unimportant margins where the content cannot fit: auto (only where it "
        "measures better), none (the warp alone) or the most of the squeezed side that may "
        "be cut, 0 to 0.5 (default: %(default)s)",
    )
    method.add_argument(
        "--lines", type=_lines, default="none", metavar="LINES",
        help="keep long straight lines straight: auto (detected lines get a bending "
        "penalty) or none (default: %(default)s)",
    )
    method.add_argument(
        "--line-min-length", type=_line_min_length, default=DEFAULT_LINE_MIN_LENGTH,
        metavar="FRACTION",
        help="with --lines auto, the shortest line kept straight, as a fraction of the "
        "longer side, in (0, 1] (default: %(default)s)",
    )
    method.add_argument(
        "--line-weight", type=_line_weight, default=DEFAULT_LINE_WEIGHT, metavar="WEIGHT",
        help="with --lines auto, the weight of the bending penalty: more keeps lines "
        "straighter and gives objects less room; 0 detects and reports the lines but "
        f"keeps none (0 to {MAX_LINE_WEIGHT:g}, default: %(default)g)",
    )
    method.add_argument(
        "--upright", type=_upright, default=DEFAULT_UPRIGHT, metavar="WEIGHT",
        help="weight of the turning term: important content keeps its orientation as well "
        "as its shape (a rocket does not lean); 0 for the paper's conformal energy alone "
        f"(0 to {MAX_UPRIGHT:g}, default: %(default)s)",
    )
    where = ("fractions of the width and height, 0 to 1 edge to edge" if relative_points
             else "pixels, pixel (row r, column c) at (c, r)")
    method.add_argument(
        "--point", type=_point, action="append", metavar="X,Y:X2,Y2",
        help=f"a handle: the input position X,Y lands at X2,Y2 of the output ({where}); "
        "_ for a target coordinate leaves that axis free; repeatable",
    )
    parser.set_defaults(relative_points=relative_points)
    method.add_argument("--protect", metavar="MASK",
                        help="image whose non-zero pixels mark regions to keep undistorted "
                        "(any size; resized to the input)")
    output = parser.add_argument_group("output encoding")
    output.add_argument("--format", "-f", type=_format, metavar="FORMAT",
                        help=f"output format: {', '.join(FORMATS)} (default: from the output "
                        "file name, else the input's format)")
    output.add_argument("--quality", "-q", type=_quality, metavar="1-100",
                        help="JPEG / WebP quality (default: 90; ignored for other formats)")


def add_server_arguments(parser: argparse.ArgumentParser) -> None:
    """``--server`` and the client's knobs."""
    remote = parser.add_argument_group("remote processing")
    remote.add_argument("--server", metavar="URL",
                        help="send the work to a running retarget service, e.g. "
                        "http://127.0.0.1:8000, instead of computing locally")
    remote.add_argument("--timeout", type=float, default=120.0, metavar="SECONDS",
                        help="per-request timeout with --server (default: %(default)g)")
    remote.add_argument("--retries", type=int, default=5, metavar="N",
                        help="retries of a request answered 503 / 429 / 502 / 504 or not "
                        "connected, honouring Retry-After (default: %(default)s)")
