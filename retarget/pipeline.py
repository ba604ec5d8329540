"""``retarget(image, aspect=...)``: the whole method, stage by stage (paper §5.3, Fig. 9).

1. Importance map at a working resolution fine enough for the cells (:mod:`importance`).
2. A mesh of regular polygons over the image (:func:`retarget.mesh.regular_mesh`); each
   face weighted by the mean importance over its part inside the image, times that part's
   area fraction (the energy integrates over the image only).
3. The weighted conformal energy (:mod:`energy`) minimised under boundary constraints that
   make the outline the target rectangle (:mod:`constraints`, :mod:`solve`).
4. Rendering by inverting every deformed polygon's barycentric map (:mod:`render`).

Geometry. The solve works in *area* coordinates: the image is the rectangle
``[0, W] x [0, H]`` whose pixel ``(r, c)`` is the unit square with centre
``(c + 0.5, r + 0.5)``, and the target is ``[0, W'] x [0, H']``. That is the convention
of :func:`cv2.resize` (``x' + 0.5 = (x + 0.5) W'/W``), so a uniform importance gives a
plain resize. The renderer uses pixel-centre coordinates; the pipeline shifts both meshes
by half a pixel before rendering.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import re
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from retarget._validate import check_integer
from retarget.constraints import Constraints, sliding_border, stretched_boundary
from retarget.coordinates import FAMILIES, signed_area
from retarget.energy import conformal_energy_matrix
from retarget.images import check_image
from retarget.importance import (
    DEFAULT_FLOOR,
    DEFAULT_GAMMA,
    PROTECT_WEIGHT,
    face_weights,
    importance_layers,
    map_pixel_faces,
    mean_importance_per_face,
    working_image,
    working_shape,
)
from retarget.mesh import MESH_KINDS, Mesh, regular_mesh
from retarget.render import _check_sampling, render
from retarget.solve import ConformalSolver

__all__ = [
    "MAX_ASPECT",
    "MAX_SCALE",
    "MAX_SIDE",
    "RetargetResult",
    "default_cell",
    "parse_aspect",
    "retarget",
    "target_size",
]

#: Widest or tallest aspect ratio accepted, for the input and the output.
MAX_ASPECT = 20.0
#: The most an axis may be enlarged or shrunk by.
MAX_SCALE = 8.0
#: Largest output side in pixels.
MAX_SIDE = 16384
#: Cells across the shorter side of the image by default.
CELLS_ACROSS = 32
#: Smallest default cell edge, in pixels.
MIN_CELL = 6.0
#: Working resolution of the importance map: at least this many map pixels per cell edge,
#: and at least 256 on the long side.
MAP_PIXELS_PER_CELL = 6.0


@dataclass(frozen=True, eq=False)
class RetargetResult:
    """Everything :func:`retarget` computed.

    Attributes
    ----------
    image : (H', W'[, channels]) array
        The retargeted image, the input's dtype and channels.
    importance : (h, w) float32 array
        The importance map at its working resolution (covering the whole input).
    mesh : Mesh
        The source mesh, in area coordinates (image ``[0, W] x [0, H]``).
    deformed : (V,) complex array
        Deformed vertices, in area coordinates of the output (``[0, W'] x [0, H']``).
    weights : (F,) float array
        The per-face energy weights used.
    energy : float
        Weighted conformal energy ``w* C w`` of the deformation.
    timings : dict
        Seconds per stage: ``importance``, ``mesh`` (the mesh, its boundary constraints
        and the face weights), ``solve``, ``render``, ``total``. Unless ``threads=1`` the
        mesh is built while the importance is computed, so ``total`` is less than the sum.
    diagnostics : dict
        ``flipped_faces`` (count), ``uncovered_pixels``, ``inverted_points``,
        ``not_converged``, ``mean_iterations``, ``max_iterations``, ``cell``, ``faces``,
        ``vertices``; ``shortcut`` (``"identity"``) when the output has the input's size
        and the identity map was returned without a solve and a render.
    """

    image: NDArray
    importance: NDArray[np.float32]
    mesh: Mesh
    deformed: NDArray[np.complex128]
    weights: NDArray[np.float64]
    energy: float
    timings: dict[str, float] = field(default_factory=dict)
    diagnostics: dict[str, Any] = field(default_factory=dict)


def retarget(
    image: ArrayLike,
    *,
    aspect: float | str | None = None,
    size: tuple[int, int] | None = None,
    mesh: str = "hexagon",
    coordinates: str = "mean_value",
    cell: float | None = None,
    boundary: Literal["sliding", "fixed"] = "sliding",
    importance: str | dict[str, float] = "auto",
    importance_map: ArrayLike | None = None,
    protect_mask: ArrayLike | None = None,
    importance_mode: Literal["add", "replace"] = "add",
    floor: float = DEFAULT_FLOOR,
    gamma: float = DEFAULT_GAMMA,
    interpolation: str = "bilinear",
    accuracy: str = "fast",
    threads: int | None = None,
) -> RetargetResult:
    """Change an image's aspect ratio, keeping its important regions undistorted.

    Parameters
    ----------
    image : (H, W), (H, W, 3) or (H, W, 4) array
        uint8, uint16 or float32; gray, RGB or RGBA (alpha is warped like a colour).
    aspect : float or str, optional
        Target width:height, e.g. ``1.0``, ``"16:9"`` or ``"1.5"``. The output keeps one
        side of the input and shortens the other, so no pixels are invented.
    size : (width, height), optional
        An explicit output size instead of ``aspect``; enlarging is allowed.
    mesh : {"hexagon", "square", "triangle"}
        Kind of cells.
    coordinates : str
        Barycentric family inside each cell (:data:`retarget.FAMILIES`).
    cell : float, optional
        Cell edge in input pixels. Default: :func:`default_cell`, the shorter side / 32
        (at least 6 px), so the solve has about two thousand unknowns at any resolution.
    boundary : {"sliding", "fixed"}
        ``"sliding"``: the image border slides along the target rectangle's sides
        (:func:`retarget.constraints.sliding_border`: border points, not the zig-zag
        vertices, keep x' or y', so the rectangle maps onto the target along its edges);
        ``"fixed"``: every boundary vertex is stretched into place (the paper's Fig. 9).
    importance : str or dict
        Method of :func:`retarget.importance.importance_map` (``"auto"``, ``"none"``, a
        method name or a weighted mapping).
    importance_map, protect_mask : arrays, optional
        A user importance image and/or a mask of regions to protect, any size.
    importance_mode : {"add", "replace"}
        Combine the user's map with the automatic one (pixelwise maximum) or use it alone.
    floor, gamma : float
        Face weight ``floor + (1 - floor) * importance ** gamma``.
    interpolation : {"bilinear", "nearest", "bicubic"}
        Sampling of the source.
    accuracy : {"fast", "exact"}
        Rendering accuracy (see :func:`retarget.render.render`).
    threads : int, optional
        Threads of the call: OpenCV and the compiled renderer use this many, and with more
        than one the mesh is built in a second thread while the importance is computed.
        All cores by default; ``threads=1`` runs everything in the calling thread (for
        workers that run one job per core).

    Returns
    -------
    result : RetargetResult

    Raises
    ------
    ValueError
        Naming the parameter, for a non-image ``image``, an image under 2 x 2 pixels, an
        aspect or size beyond the documented limits (:data:`MAX_ASPECT`,
        :data:`MAX_SCALE`, :data:`MAX_SIDE`), both or neither of ``aspect`` and ``size``,
        a bad option, or NaN in a user map.
    """
    started = time.perf_counter()
    source = _check_image(image)
    rows, cols = source.shape[:2]
    out_width, out_height = target_size(cols, rows, aspect=aspect, size=size)
    if mesh not in MESH_KINDS:
        raise ValueError(f"mesh must be one of {MESH_KINDS}, got {mesh!r}")
    if coordinates not in FAMILIES:
        raise ValueError(f"coordinates must be one of {FAMILIES}, got {coordinates!r}")
    if boundary not in ("sliding", "fixed"):
        raise ValueError(f"boundary must be 'sliding' or 'fixed', got {boundary!r}")
    edge = default_cell(cols, rows) if cell is None else _check_cell(cell, cols, rows)
    threads = check_integer(threads, "threads", optional=True)
    timings: dict[str, float] = {}

    map_side = int(max(256, math.ceil(MAP_PIXELS_PER_CELL * max(rows, cols) / edge)))
    map_shape = working_shape(source.shape, map_side)

    def geometry() -> tuple[Mesh, Constraints, NDArray[np.intp], float]:
        """The mesh, the boundary constraints and the face of every importance-map pixel:
        none of them depends on the importance values."""
        tic = time.perf_counter()
        grid = regular_mesh(mesh, float(cols), float(rows), edge)
        if boundary == "sliding":
            constraints = sliding_border(grid, float(out_width), float(out_height),
                                         coordinates)
        else:
            constraints = stretched_boundary(grid, float(out_width), float(out_height))
        pixel_faces = map_pixel_faces(grid, map_shape)
        return grid, constraints, pixel_faces, time.perf_counter() - tic

    # With more than one thread, build the geometry (numpy, mostly holding the GIL) while
    # the image is shrunk and the importance cues run (OpenCV, which releases it): about
    # 10 ms of a 1 MP job. threads=1 (batch and service workers, one job per core) stays
    # sequential.
    overlap = threads is None or threads > 1
    with ThreadPoolExecutor(1, thread_name_prefix="retarget-geometry") if overlap else (
            contextlib.nullcontext()) as executor:
        pending = executor.submit(geometry) if executor is not None else None
        tic = time.perf_counter()
        small, _ = working_image(source, map_side)
        layers = importance_layers(
            small, importance, user_map=importance_map, protect_mask=protect_mask,
            mode=importance_mode,
        )
        importance_small = layers.importance
        timings["importance"] = time.perf_counter() - tic
        grid, constraints, pixel_faces, geometry_seconds = (
            pending.result() if pending is not None else geometry())

    tic = time.perf_counter()
    per_face = mean_importance_per_face(grid, importance_small, pixel_faces)
    weights = face_weights(per_face, floor=floor, gamma=gamma) * grid.inside_fraction
    if layers.protected.any():
        protected = mean_importance_per_face(grid, layers.protected, pixel_faces)
        weights *= 1.0 + (PROTECT_WEIGHT - 1.0) * protected
    timings["mesh"] = geometry_seconds + time.perf_counter() - tic
    if (out_width, out_height) == (cols, rows):
        return _identity_result(source, grid, importance_small, weights, edge, timings,
                                started, interpolation, accuracy)

    tic = time.perf_counter()
    deformed, weights, matrix, rounds = _solve_without_foldovers(
        grid, coordinates, weights, constraints, float(out_width), float(out_height)
    )
    energy = float(np.real(np.vdot(deformed, matrix @ deformed)))
    timings["solve"] = time.perf_counter() - tic

    tic = time.perf_counter()
    half = 0.5 + 0.5j  # area coordinates -> pixel-centre coordinates
    centred = dataclasses.replace(grid, vertices=grid.vertices - half)
    rendered = render(
        source, centred, deformed - half, (out_height, out_width), coordinates,
        interpolation=interpolation, accuracy=accuracy, threads=threads,
    )
    timings["render"] = time.perf_counter() - tic
    timings["total"] = time.perf_counter() - started

    diagnostics = {
        "flipped_faces": int(rendered.flipped_faces.size),
        "uncovered_pixels": int(rendered.uncovered_pixels),
        "inverted_points": int(rendered.inverted_points),
        "not_converged": int(rendered.not_converged),
        "mean_iterations": float(rendered.mean_iterations),
        "max_iterations": int(rendered.max_iterations),
        "stiffening_rounds": rounds,
        "cell": float(edge),
        "faces": int(grid.faces.shape[0]),
        "vertices": int(grid.vertices.shape[0]),
    }
    return RetargetResult(
        image=rendered.image, importance=importance_small, mesh=grid, deformed=deformed,
        weights=weights, energy=energy, timings=timings, diagnostics=diagnostics,
    )


#: Most rounds of local stiffening before blending the weights towards uniform.
FOLDOVER_ROUNDS = 8
#: Factor on the weight of a folded face and its neighbours each round.
FOLDOVER_STIFFENING = 4.0
#: Largest weight local stiffening may reach, relative to the largest original weight.
FOLDOVER_MAX_WEIGHT = 16.0
#: Exponents t of the fallback blend ``w^(1 - t) * mean(w)^t`` towards uniform weights.
FOLDOVER_BLENDS = (0.25, 0.5, 0.75, 1.0)


def _solve_without_foldovers(
    grid: Mesh,
    coordinates: str,
    weights: NDArray[np.float64],
    constraints: Constraints,
    target_width: float,
    target_height: float,
) -> tuple[NDArray[np.complex128], NDArray[np.float64], sp.csr_matrix, int]:
    """Solve; while deformed faces over the target fold over, stiffen them and retry.

    A linear conformal energy cannot forbid fold-overs, and a strong weight contrast
    pushes the whole squeeze into the unimportant cells, which may then fold. Only folds
    that can reach the output matter: the renderer skips folded faces and fills what no
    face covers from the nearest covered pixel, so a fold whose deformed bounding box
    misses the target rectangle ``(0, W') x (0, H')`` is harmless and left alone.

    1. Local stiffening, up to :data:`FOLDOVER_ROUNDS` rounds: multiply the weight of
       every relevant folded face and of the faces sharing a vertex with it by
       :data:`FOLDOVER_STIFFENING`, up to :data:`FOLDOVER_MAX_WEIGHT` times the largest
       original weight (above the importance of any face: where unimportant cells cannot
       absorb a squeeze, important ones must share it). Weights only grow, so a fold
       cured in one round does not come back when the squeeze moves elsewhere.
    2. If folds remain, blend the (stiffened) weights geometrically towards their mean,
       ``w^(1 - t) mean^t`` for t in :data:`FOLDOVER_BLENDS`, stopping at the first
       fold-free solution; at t = 1 the weights are uniform (up to the inside fractions)
       and the map is close to the plain stretch.

    Returns
    -------
    deformed, weights, matrix, rounds
        The solution, the weights and energy matrix it minimises, and the number of
        re-solves after the first.
    """
    faces = grid.faces
    count = grid.vertices.shape[0]
    ceiling = FOLDOVER_MAX_WEIGHT * float(weights.max())
    weights = weights.copy()
    rounds = 0

    def attempt(trial: NDArray[np.float64]):
        matrix = conformal_energy_matrix(grid, coordinates, trial)
        deformed = ConformalSolver(matrix, constraints).solve()
        return deformed, matrix, _relevant_folds(deformed[faces], target_width, target_height)

    deformed, matrix, folded = attempt(weights)
    while folded.any() and rounds < FOLDOVER_ROUNDS:
        touched = np.zeros(count, dtype=bool)
        touched[faces[folded].ravel()] = True
        around = touched[faces].any(axis=1)
        weights[around] = np.minimum(weights[around] * FOLDOVER_STIFFENING, ceiling)
        deformed, matrix, folded = attempt(weights)
        rounds += 1
    if not folded.any():
        return deformed, weights, matrix, rounds
    stiffened = weights
    mean = float(np.exp(np.log(stiffened).mean()))
    for t in FOLDOVER_BLENDS:
        weights = stiffened ** (1.0 - t) * mean**t * np.where(t == 1.0, grid.inside_fraction, 1)
        deformed, matrix, folded = attempt(weights)
        rounds += 1
        if not folded.any():
            break
    return deformed, weights, matrix, rounds


def _relevant_folds(
    polygons: NDArray[np.complex128], target_width: float, target_height: float
) -> NDArray[np.bool_]:
    """Faces with non-positive signed area whose bounding box meets the open target."""
    folded = signed_area(polygons) <= 0
    x, y = polygons.real, polygons.imag
    meets = (
        (x.max(axis=1) > 0) & (x.min(axis=1) < target_width)
        & (y.max(axis=1) > 0) & (y.min(axis=1) < target_height)
    )
    return folded & meets


def parse_aspect(aspect: float | str) -> float:
    """Width:height ratio from ``1.5``, ``"1.5"``, ``"16:9"`` or ``"16/9"``.

    Raises
    ------
    ValueError
        Naming ``aspect``, for anything else, non-positive values, or a ratio beyond
        :data:`MAX_ASPECT` either way.
    """
    if isinstance(aspect, bool):
        raise ValueError(f"aspect must be a number or 'W:H', got {aspect!r}")
    if isinstance(aspect, int | float | np.floating | np.integer):
        value = float(aspect)
    elif isinstance(aspect, str):
        match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(?:[:/x]\s*([0-9]*\.?[0-9]+)\s*)?",
                             aspect)
        if not match:
            raise ValueError(f"aspect must be a number or 'W:H' like '16:9', got {aspect!r}")
        numerator = float(match.group(1))
        denominator = float(match.group(2)) if match.group(2) else 1.0
        if denominator == 0:
            raise ValueError(f"aspect must not divide by zero, got {aspect!r}")
        value = numerator / denominator
    else:
        raise ValueError(f"aspect must be a number or 'W:H', got {type(aspect).__name__}")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"aspect must be positive and finite, got {aspect!r}")
    if not 1 / MAX_ASPECT <= value <= MAX_ASPECT:
        raise ValueError(
            f"aspect must be between 1:{MAX_ASPECT:g} and {MAX_ASPECT:g}:1, got {aspect!r}"
        )
    return value


def target_size(
    width: int, height: int, *, aspect: float | str | None = None,
    size: tuple[int, int] | None = None,
) -> tuple[int, int]:
    """Output (width, height) for an input size and an aspect ratio or explicit size.

    With ``aspect`` the output keeps the input's height and narrows (when the target is
    narrower than the input) or keeps its width and lowers (when wider).
    """
    if (aspect is None) == (size is None):
        raise ValueError("give exactly one of aspect and size")
    if aspect is not None:
        ratio = parse_aspect(aspect)
        if ratio <= width / height:
            out = (max(1, round(height * ratio)), height)
        else:
            out = (width, max(1, round(width / ratio)))
    else:
        try:
            out_w, out_h = size  # type: ignore[misc]
        except (TypeError, ValueError):
            raise ValueError(f"size must be a (width, height) pair, got {size!r}") from None
        if any(isinstance(v, bool) or not isinstance(v, int | np.integer) for v in (out_w, out_h)):
            raise ValueError(f"size must hold two integers, got {size!r}")
        out = (int(out_w), int(out_h))
    out_w, out_h = out
    if min(out_w, out_h) < 2:
        raise ValueError(f"size must be at least 2 x 2 pixels, got {out_w} x {out_h}")
    if max(out_w, out_h) > MAX_SIDE:
        raise ValueError(f"size must be at most {MAX_SIDE} pixels a side, got {out_w} x {out_h}")
    if not 1 / MAX_ASPECT <= out_w / out_h <= MAX_ASPECT:
        raise ValueError(f"size has an aspect ratio beyond {MAX_ASPECT:g}:1: {out_w} x {out_h}")
    scales = (out_w / width, out_h / height)
    if max(scales) > MAX_SCALE or min(scales) < 1 / MAX_SCALE:
        raise ValueError(
            f"size changes an axis by more than {MAX_SCALE:g}x: {width} x {height} -> "
            f"{out_w} x {out_h}"
        )
    return out_w, out_h


def default_cell(width: int, height: int) -> float:
    """Default cell edge: the shorter side / 32, at least 6 pixels."""
    return max(MIN_CELL, min(width, height) / CELLS_ACROSS)


def _check_cell(cell: float, width: int, height: int) -> float:
    if isinstance(cell, bool) or not isinstance(cell, int | float | np.integer | np.floating):
        raise ValueError(f"cell must be a number of pixels, got {cell!r}")
    value = float(cell)
    if not math.isfinite(value) or value < 2:
        raise ValueError(f"cell must be at least 2 pixels, got {cell!r}")
    if value > max(width, height):
        raise ValueError(f"cell must be at most the image's longer side, got {cell!r}")
    if (width / value) * (height / value) > 250_000:
        raise ValueError(f"cell {cell!r} gives more than 250,000 cells; use a larger cell")
    return value


def _check_image(image: ArrayLike) -> NDArray:
    array = check_image(image)
    if not 1 / MAX_ASPECT <= array.shape[1] / array.shape[0] <= MAX_ASPECT:
        raise ValueError(f"image has an aspect ratio beyond {MAX_ASPECT:g}:1: {array.shape[:2]}")
    return array


def _identity_result(
    source: NDArray,
    grid: Mesh,
    importance: NDArray[np.float32],
    weights: NDArray[np.float64],
    edge: float,
    timings: dict[str, float],
    started: float,
    interpolation: str,
    accuracy: str,
) -> RetargetResult:
    """The result for an output of the input's size: the identity map, neither solved nor
    rendered.

    The identity is conformal, so its energy is 0, the least (the energy is positive
    semi-definite), and it meets either boundary's constraints when no side moves: the
    solve would return it (to rounding), and the render would sample every pixel at its
    own centre, giving the image back. Skipping both saves about 40% of a 512 x 512 call.
    """
    _check_sampling(interpolation, accuracy)  # still refused, though nothing is sampled
    tic = time.perf_counter()
    image = source.copy()
    timings["solve"] = 0.0
    timings["render"] = time.perf_counter() - tic
    timings["total"] = time.perf_counter() - started
    none = ("flipped_faces", "uncovered_pixels", "inverted_points", "not_converged",
            "max_iterations", "stiffening_rounds")
    diagnostics = {
        "shortcut": "identity", **dict.fromkeys(none, 0), "mean_iterations": 0.0,
        "cell": float(edge), "faces": int(grid.faces.shape[0]),
        "vertices": int(grid.vertices.shape[0]),
    }
    return RetargetResult(
        image=image, importance=importance, mesh=grid, deformed=grid.vertices.copy(),
        weights=weights, energy=0.0, timings=timings, diagnostics=diagnostics,
    )
