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
import contextvars
import copy
import dataclasses
import functools
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal, ParamSpec

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from retarget._lru import LockedLRU
from retarget._validate import DEFAULT_UPRIGHT, MAX_UPRIGHT, check_integer, check_upright
from retarget.constraints import (
    Constraints,
    combine_constraints,
    point_constraints,
    sliding_border,
    stretched_boundary,
)
from retarget.coordinates import FAMILIES, signed_area
from retarget.crop import (
    CUT_WEIGHT,
    GOOD_ENOUGH,
    LOST_LIMIT,
    LOST_WEIGHT,
    OBJECT_LEVEL,
    check_crop,
    cut_fractions,
    line_score,
    solid_mask,
    source_window,
    warp_score,
)
from retarget.energy import conformal_energy_matrix, rotation_energy_matrix
from retarget.images import check_image
from retarget.importance import (
    DEFAULT_GAMMA,
    PROTECT_WEIGHT,
    dilated_by_cell,
    face_weights,
    importance_layers,
    map_pixel_faces,
    mean_importance_per_face,
    reads_image,
    squeeze_floor,
    working_image,
    working_shape,
)
from retarget.lines import DEFAULT_MIN_LENGTH as DEFAULT_LINE_MIN_LENGTH
from retarget.lines import DEFAULT_WEIGHT as DEFAULT_LINE_WEIGHT
from retarget.lines import (
    MAX_LINES,
    OBJECT_BOOST,
    BendRows,
    check_lines,
    detection_side,
    find_segments,
    line_bending,
    outside_objects,
)
from retarget.mesh import MESH_KINDS, Mesh, locate, regular_mesh
from retarget.render import _check_sampling, render
from retarget.sizes import MAX_ASPECT, MAX_SCALE, MAX_SIDE, parse_aspect, target_size
from retarget.solve import CONDITION_LIMIT, UNCHANGED, ConformalSolver

__all__ = [
    "DEFAULT_UPRIGHT",
    "MAX_ASPECT",
    "MAX_POINTS",
    "MAX_SCALE",
    "MAX_SIDE",
    "MAX_UPRIGHT",
    "Handles",
    "RetargetResult",
    "base_face_weights",
    "check_points",
    "check_upright",
    "default_cell",
    "handle_constraints",
    "parse_aspect",
    "retarget",
    "target_size",
    "upright_term",
]

#: Most handles (``points``) of one call: each adds up to two rows to the solve.
MAX_POINTS = 64
#: Cells across the shorter side of the image by default.
CELLS_ACROSS = 32
#: Smallest default cell edge, in pixels.
MIN_CELL = 6.0
#: Fewest cells across the shorter side by default, and fewest a given ``cell`` may leave
#: there with the sliding border. That border constrains points of the image's sides
#: through the faces they cross; a mesh not much finer than the image leaves those rows
#: dependent, and the solve singular. Over 15,700 calls on images from 2 x 2 to 25 x 49
#: pixels (five aspects, each mesh kind), a cell of a quarter or a third of the shorter
#: side solved every one, a half failed 1-3 times, the former default (6 px whatever the
#: size) on 262 of 670 sliding calls (images under 24 px across); the fixed border never.
MIN_CELLS_ACROSS = 4
SLIDING_MIN_CELLS_ACROSS = 3
#: Working resolution of the importance map: at least this many map pixels per cell edge,
#: and at least 256 on the long side.
MAP_PIXELS_PER_CELL = 6.0
#: Radius, in cells, of the dilation of the importance map before the per-face means
#: (:func:`retarget.importance.dilated_by_cell`): keeps thin parts of objects stiff.
FACE_DILATION = 0.5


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
        The source mesh, in area coordinates (image ``[0, W] x [0, H]``); when cropped,
        it covers the kept window only (its ``origin`` the window's corner).
    deformed : (V,) complex array
        Deformed vertices, in area coordinates of the output (``[0, W'] x [0, H']``).
    weights : (F,) float array
        The per-face energy weights used.
    base_weights : (F,) float array
        The weights from the importance, before the fold-over stiffening: ``weights``
        differs from them after ``diagnostics["stiffening_rounds"]`` rounds
        (:class:`~retarget.interactive.Retargeter` replays the rounds from them).
    face_importance, face_protection : (F,) float arrays
        What ``base_weights`` come from (:func:`base_face_weights`): each face's mean
        importance (over the map dilated by half a cell) and its mean protection.
    energy : float
        Weighted conformal energy ``w* C w`` of the deformation (of the window, when
        cropped).
    crop_window : (x0, y0, x1, y1)
        The output's rectangle in output coordinates before cutting: the cut margins
        counted at the scale of the kept axis (``(0, 0, W', H')`` when nothing was cut;
        ``diagnostics["crop_source"]`` gives the kept source columns or rows).
    importance_lost : float
        Fraction of the importance (importance x area) cut away, in [0, 1].
    timings : dict
        Seconds per stage: ``importance``, ``mesh`` (the mesh, its boundary constraints
        and the face weights), ``solve`` (with ``lines="auto"``, including ``lines``: the
        segments' detection and bending term; and the crop candidates tried and not
        kept), ``crop`` (when cropped: the solves of the candidate windows, the one kept
        among them; ``solve`` is then the warp alone's), ``render``, ``total``. Unless
        ``threads=1`` the mesh is built while the importance is computed, so ``total`` is
        less than the sum.
    diagnostics : dict
        ``flipped_faces`` (count), ``overlapping_faces`` (count of faces of positive
        area that may overlap others: they intersect themselves, wind around a vertex or
        lie beside a face whose edges cross; folds the stiffening does not count, see
        :class:`retarget.render.RenderResult`), ``uncovered_pixels``,
        ``inverted_points``, ``not_converged``, ``mean_iterations``, ``max_iterations``,
        ``stiffening_rounds``,
        ``floor`` (the weight floor used), ``crop`` (the fraction of the squeezed axis
        cut), ``cell``, ``faces``, ``vertices``; ``shortcut`` (``"identity"``) when the
        output has the input's size and the identity map was returned without a solve
        and a render.
    lines : (N, 2) complex array
        The straight segments kept straight (``lines="auto"``): endpoints ``x + iy`` in
        area coordinates of the input, longest first; empty for ``lines="none"``.
    line_bending : (N,) float array
        Each segment's bending in the output: the largest distance, in output pixels, of
        its image from the chord between its end images
        (:func:`retarget.lines.line_bending`).
    """

    image: NDArray
    importance: NDArray[np.float32]
    mesh: Mesh
    deformed: NDArray[np.complex128]
    weights: NDArray[np.float64]
    energy: float
    timings: dict[str, float] = field(default_factory=dict)
    diagnostics: dict[str, Any] = field(default_factory=dict)
    crop_window: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    importance_lost: float = 0.0
    lines: NDArray[np.complex128] = field(default_factory=lambda: np.zeros((0, 2), complex))
    line_bending: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    base_weights: NDArray[np.float64] | None = None
    face_importance: NDArray[np.float64] | None = None
    face_protection: NDArray[np.float64] | None = None


#: Geometries (mesh, border constraints, face of each map pixel) kept for reuse: they
#: depend on the sizes only, and a batch, the service or the crop candidates of images of
#: one size ask for the same ones (9.5 ms of a 1 MP job, a third of what the warp alone
#: adds to the cues when threads=1).
GEOMETRY_CACHE_SIZE = 8


def _geometry(*size: Any) -> tuple[Mesh, Constraints, NDArray[np.intp]]:
    """:func:`_shared_geometry` of these arguments, as copies: a caller may change them
    without changing the next job's."""
    return copy.deepcopy(_shared_geometry(*size))


@functools.lru_cache(maxsize=GEOMETRY_CACHE_SIZE)
def _shared_geometry(
    kind: str,
    cols: int,
    rows: int,
    edge: float,
    out_width: int,
    out_height: int,
    coordinates: str,
    boundary: str,
    map_shape: tuple[int, int],
) -> tuple[Mesh, Constraints, NDArray[np.intp]]:
    """The mesh of the input (``kind``, ``cols`` x ``rows``, ``edge``), its border
    constraints onto the output (``boundary``, ``coordinates``) and the face of every
    pixel of a ``map_shape`` importance map; cached, shared: callers take
    :func:`_geometry`'s copies."""
    grid = regular_mesh(kind, float(cols), float(rows), edge)
    if boundary == "sliding":
        constraints = sliding_border(grid, float(out_width), float(out_height), coordinates)
    else:
        constraints = stretched_boundary(grid, float(out_width), float(out_height))
    return grid, constraints, map_pixel_faces(grid, map_shape)


def base_face_weights(
    mesh: Mesh,
    face_importance: NDArray[np.float64],
    face_protection: NDArray[np.float64],
    floor: float,
    gamma: float,
    *,
    keeps_lines: bool = False,
) -> NDArray[np.float64]:
    """The energy weight of every face before fold-over stiffening.

    ``floor + (1 - floor) importance^gamma`` (:func:`~retarget.importance.face_weights`),
    times the part of the face inside the image, times up to
    :data:`~retarget.importance.PROTECT_WEIGHT` where it is protected, times
    :data:`~retarget.lines.OBJECT_BOOST` on the faces of objects (importance at least
    :data:`~retarget.crop.OBJECT_LEVEL`) when ``keeps_lines``: the line term stiffens
    the background along every line, and the objects must stay stiffer than it.

    Parameters
    ----------
    mesh : Mesh
    face_importance, face_protection : (F,) float arrays in [0, 1]
    floor, gamma : float
        As :func:`retarget`.
    keeps_lines : bool
        Whether a line-bending term is part of the energy.

    Returns
    -------
    weights : (F,) float array
    """
    weights = face_weights(face_importance, floor=floor, gamma=gamma) * mesh.inside_fraction
    if face_protection.any():
        weights *= 1.0 + (PROTECT_WEIGHT - 1.0) * face_protection
    if keeps_lines:
        weights[face_importance >= OBJECT_LEVEL] *= OBJECT_BOOST
    return weights


def upright_term(mesh: Mesh, weights: NDArray[np.float64], floor: float, upright: float
                 ) -> sp.csr_matrix | None:
    """The turning term of the energy: :func:`~retarget.energy.rotation_energy_matrix`
    with the weights ``upright * (weight - floor * inside fraction)`` (what each face
    weighs above an unimportant one), or None when ``upright`` is 0.

    The conformal energy is the same for a region turned as a whole, and an important
    region squeezed more on one side than the other turns: a rocket leans, a face tilts,
    an upright cup sits askew (at 4:3 -> 9:16 the important faces of photos turned by
    8-13 degrees, 95th percentile). This term weighs the turn of each face as its
    importance weighs its shape, so important content keeps its orientation as well,
    while the unimportant background (weight 0 here) stays free to turn and flow around
    it. Zero on translations, uniform scalings and the plain stretch ``diag(sx, sy)``,
    and with a uniform importance (no face above the floor) zero altogether: such a call
    solves as without it. The term is real linear in the vertices (not Hermitian in
    complex form), so it needs the real solve of the sliding border, as the line term
    does.

    Parameters
    ----------
    mesh : Mesh
    weights : (F,) float array
        The faces' energy weights (:func:`base_face_weights`, without the line term's
        boost).
    floor : float
        The weight's floor.
    upright : float
        The term's weight, >= 0.

    Returns
    -------
    matrix : (2V, 2V) real sparse matrix or None
    """
    if upright == 0:
        return None
    above = np.maximum(weights - floor * mesh.inside_fraction, 0.0)
    return rotation_energy_matrix(mesh, upright * above)


class _TermSum:
    """``line + turning`` (the solver's extra term) with one stored pattern, the union of
    both with explicit zeros kept: scipy's sum drops entries that cancel, and the fold-over
    rounds scale a line term to zero, while every solve of a job must keep one pattern to
    refactorise numerically only. ``turning`` is fixed for the object's life; either
    term may be None."""

    def __init__(self, turning: sp.csr_matrix | None):
        self.turning = turning
        self._line_pattern: tuple[NDArray, NDArray] | None = None

    def __call__(self, line: sp.csr_matrix | None) -> sp.csr_matrix | None:
        turning = self.turning
        if line is None or turning is None:
            return turning if line is None else line
        if self._line_pattern is None or not (
                np.array_equal(line.indptr, self._line_pattern[0])
                and np.array_equal(line.indices, self._line_pattern[1])):
            self._union(line, turning)
        data = np.zeros(self._indices.size)
        data[self._line_slots] = line.data
        data[self._turning_slots] += turning.data
        total = sp.csr_matrix((data, self._indices.copy(), self._indptr.copy()),
                              shape=turning.shape)
        total.has_canonical_format = True
        return total

    def _union(self, line: sp.csr_matrix, turning: sp.csr_matrix) -> None:
        size = turning.shape[1]

        def keys(matrix: sp.csr_matrix) -> NDArray[np.int64]:
            rows = np.repeat(np.arange(matrix.shape[0], dtype=np.int64), np.diff(matrix.indptr))
            return rows * size + matrix.indices

        line_keys, turning_keys = keys(line), keys(turning)
        # Both are sorted (canonical CSR): a stable sort merges the two runs in linear
        # time, where np.union1d's hashing took 15-20 ms a line job at 640 px.
        both = np.concatenate([line_keys, turning_keys])
        both.sort(kind="stable")
        union = both[np.concatenate([[True], both[1:] != both[:-1]])]
        self._line_slots = np.searchsorted(union, line_keys)
        self._turning_slots = np.searchsorted(union, turning_keys)
        self._indices = (union % size).astype(turning.indices.dtype)
        self._indptr = np.searchsorted(union // size, np.arange(size + 1)).astype(
            turning.indptr.dtype)
        self._line_pattern = (line.indptr.copy(), line.indices.copy())


_Params = ParamSpec("_Params")


def _keeping_channel_axis(function: Callable[_Params, RetargetResult]
                          ) -> Callable[_Params, RetargetResult]:
    """:func:`retarget` with a ``(H, W, 1)`` input's channel axis kept in the output image
    (the stages work on the squeezed ``(H, W)``), as :func:`retarget.render.render` keeps
    it. The signature stays the function's, for type checkers too (ParamSpec)."""

    @functools.wraps(function)
    def keeping(*args: _Params.args, **kwargs: _Params.kwargs) -> RetargetResult:
        image = args[0] if args else kwargs.get("image")
        return _with_channel_axis(function(*args, **kwargs), _singleton_channel(image))

    return keeping


def _singleton_channel(image: ArrayLike) -> bool:
    """Whether ``image`` has a trailing channel axis of size 1 (which the stages squeeze)."""
    return np.ndim(image) == 3 and np.shape(image)[2] == 1


def _with_channel_axis(result: RetargetResult, singleton: bool) -> RetargetResult:
    """``result`` with a trailing axis of size 1 on its image if ``singleton``."""
    if singleton and result.image.ndim == 2:
        return dataclasses.replace(result, image=result.image[..., None])
    return result


@_keeping_channel_axis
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
    floor: float | Literal["auto"] = "auto",
    gamma: float = DEFAULT_GAMMA,
    upright: float = DEFAULT_UPRIGHT,
    interpolation: str = "bilinear",
    accuracy: str = "fast",
    threads: int | None = None,
    crop: str | float = "auto",
    lines: Literal["auto", "none"] = "none",
    line_min_length: float = DEFAULT_LINE_MIN_LENGTH,
    line_weight: float = DEFAULT_LINE_WEIGHT,
    points: PointsLike | None = None,
) -> RetargetResult:
    """Change an image's aspect ratio, keeping its important regions undistorted.

    Parameters
    ----------
    image : (H, W), (H, W, 1), (H, W, 3) or (H, W, 4) array
        uint8, uint16 or float32; gray, RGB or RGBA (alpha is warped like a colour). The
        output has the same layout (a ``(H, W, 1)`` image comes back ``(H', W', 1)``).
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
        (at least 6 px, at most the shorter side / 4), so the solve has about two
        thousand unknowns at any resolution. With the sliding border, at most the
        shorter side / 3 (:data:`SLIDING_MIN_CELLS_ACROSS`).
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
    floor : float or "auto"
        Weight of the least important face, in (0, 1]: the face weight is ``floor +
        (1 - floor) * importance ** gamma``. ``"auto"`` lowers it from
        :data:`~retarget.importance.DEFAULT_FLOOR` (0.02) as the aspect change grows
        (:func:`~retarget.importance.squeeze_floor`), so the background can absorb strong
        squeezes; the value used is in ``diagnostics["floor"]``.
    gamma : float
        Exponent of the face weight.
    upright : float
        Weight of the turning term, in [0, 1e4] (:data:`MAX_UPRIGHT`): the turn of each
        face costs ``upright`` times what the face weighs above the floor
        (:func:`upright_term`), so important content keeps its orientation as well as its
        shape; the background stays free to turn. The conformal energy alone (the
        paper's, ``upright=0``) turns an important region as a whole where it is
        squeezed unevenly: a rocket leans, a face tilts. Used with
        ``boundary="sliding"`` (the term needs the real solve); ``diagnostics["upright"]``
        is the weight used.
    interpolation : {"bilinear", "nearest", "bicubic"}
        Sampling of the source.
    accuracy : {"fast", "exact"}
        Rendering accuracy (see :func:`retarget.render.render`).
    crop : {"auto", "none"} or float
        May unimportant margins be cut where the content cannot fit? ``"none"``: never
        (the warp alone); a number in [0, 0.5]: at most that fraction of the squeezed
        axis; ``"auto"``: up to half, only where it measures better
        (:mod:`retarget.crop`: where the warp alone distorts or shrinks what is
        important, the windows of the source that lose the least importance without
        cutting through an object or a protected face are warped too, and the best
        scoring result is kept). ``crop_window`` and ``importance_lost`` of the result
        and ``diagnostics["crop"]`` say what was cut. With ``points``, ``"auto"`` does
        not crop (the handles say where content goes) and a number is refused.
    lines : {"auto", "none"}
        Keep long straight lines straight? ``"auto"``: segments of the input (detected
        at :func:`~retarget.lines.detection_side`) at least ``line_min_length`` long,
        outside important objects, get a bending penalty
        of weight ``line_weight`` in the energy (:mod:`retarget.lines`); the result's
        ``lines`` and ``line_bending`` report them. The term is real linear, so it needs
        the real solve of ``boundary="sliding"``: with ``"fixed"`` no lines are used.
        While lines are kept, the faces of objects weigh
        :data:`~retarget.lines.OBJECT_BOOST` times more (the term stiffens the
        background; see :func:`base_face_weights`). ``"none"`` by default: on
        ``bench/lines.py`` the term brings the lines of photos from 3-4 px of bending to
        under 1 px, but on its generated scenes (640 px, the warp alone) 7 of 144 drawn
        lines stay over 1 px (mostly at 4:3 -> 9:16, where the fold-over rounds bend
        them; 17 at 1 MP), 3 of 60 scenes have an object worse by over 0.01 in
        proportion (at most 0.044), and the call takes about 2 times as long (the
        issue's targets are 1 px, 0.01 and 15 %).
    line_min_length : float
        Shortest segment kept, as a fraction of the image's longer side, in (0, 1].
    line_weight : float
        Weight of the bending term, in [0, 1e4] (:data:`retarget.lines.MAX_WEIGHT`), on the
        scale of the face weights.
    points : sequence of ((x, y), (x', y')), optional
        Handles: the source pixel position ``(x, y)`` lands at the output position
        ``(x', y')``, up to the solve's accuracy (paper §5.1: in-face point constraints
        through the barycentric coordinates of the face holding the point). Pixel
        coordinates: pixel ``(row r, column c)`` is at ``(c, r)``; positions in between
        are allowed, from ``-0.5`` to ``W - 0.5``. One target coordinate may be ``None``
        (``(x', None)``): the point is pinned on the other axis only. At most
        :data:`MAX_POINTS`, no two in one mesh face.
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
        a bad option, NaN in a user map, or bad ``points`` (outside the input or the
        output, non-finite, more than :data:`MAX_POINTS`, two in one face, or
        contradicting the border).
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
    edge = default_cell(cols, rows) if cell is None else _check_cell(
        cell, cols, rows, sliding=boundary == "sliding")
    crop_mode = check_crop(crop)
    check_lines(lines, line_min_length, line_weight)
    upright = check_upright(upright)
    handles = check_points(points, (cols, rows), (out_width, out_height))
    if handles is not None:
        if crop_mode not in ("auto", "none"):
            raise ValueError(f"crop must be 'auto' or 'none' with points, got {crop!r}")
        crop_mode = "none"
    floor_option = floor
    if isinstance(floor, str):
        if floor != "auto":
            raise ValueError(f"floor must be a number in (0, 1] or 'auto', got {floor!r}")
        floor = squeeze_floor(out_width / cols, out_height / rows)
    threads = check_integer(threads, "threads", optional=True)
    timings: dict[str, float] = {}

    map_side = int(max(256, math.ceil(MAP_PIXELS_PER_CELL * max(rows, cols) / edge)))
    map_shape = working_shape(source.shape, map_side)

    def geometry() -> tuple[Mesh, Constraints, Constraints, NDArray[np.intp], float]:
        """The mesh, the boundary constraints (alone, and with the handles) and the face
        of every importance-map pixel: none of them depends on the importance values."""
        tic = time.perf_counter()
        grid, frame, pixel_faces = _geometry(
            mesh, cols, rows, edge, out_width, out_height, coordinates, boundary, map_shape)
        constraints = frame
        if handles is not None:
            constraints = combine_constraints(
                frame, handle_constraints(grid, handles, coordinates))
        return grid, frame, constraints, pixel_faces, time.perf_counter() - tic

    # With more than one thread, build the geometry (numpy, mostly holding the GIL) while
    # the image is shrunk and the importance cues run (OpenCV, which releases it): about
    # 10 ms of a 1 MP job. threads=1 (batch and service workers, one job per core) stays
    # sequential.
    overlap = threads is None or threads > 1
    with ThreadPoolExecutor(1, thread_name_prefix="retarget-geometry") if overlap else (
            contextlib.nullcontext()) as executor:
        pending = executor.submit(geometry) if executor is not None else None
        tic = time.perf_counter()
        use_lines = lines == "auto" and boundary == "sliding"
        # A crop candidate is given the segments found in the whole input (_cropped).
        given_lines = _GIVEN_SEGMENTS.get() if use_lines else None
        detect = use_lines and given_lines is None
        if detect or reads_image(importance, importance_mode):
            small, _ = working_image(source, map_side)
        else:
            # Only the map's shape is read (the user's map alone, and every crop
            # candidate): shrinking a 1 MP window took 2.7-4.2 ms a candidate.
            small = np.zeros(map_shape, dtype=np.uint8)
        # The line detector (OpenCV, releasing the GIL) runs in the geometry's thread too.
        found_lines = (executor.submit(_detected_segments, source, small, line_min_length)
                       if detect and executor is not None else None)
        layers = importance_layers(
            small, importance, user_map=importance_map, protect_mask=protect_mask,
            mode=importance_mode, threads=threads,
        )
        importance_small = layers.importance
        timings["importance"] = time.perf_counter() - tic
        grid, frame, constraints, pixel_faces, geometry_seconds = (
            pending.result() if pending is not None else geometry())

    tic = time.perf_counter()
    cell_pixels = edge * map_shape[1] / cols
    peak = dilated_by_cell(importance_small, cell_pixels, FACE_DILATION)
    per_face = mean_importance_per_face(grid, peak, pixel_faces)
    protected = np.zeros(grid.faces.shape[0])
    if layers.protected.any():
        protected = mean_importance_per_face(grid, layers.protected, pixel_faces)
    weights = base_face_weights(grid, per_face, protected, floor, gamma)
    timings["mesh"] = geometry_seconds + time.perf_counter() - tic

    tic = time.perf_counter()
    if found_lines is not None:
        found = found_lines.result()
    elif detect:
        found = _detected_segments(source, small, line_min_length)
    else:
        found = given_lines  # a crop candidate's, or None without lines
    segments = _line_segments(found, importance_small, grid, line_min_length)
    if (out_width, out_height) == (cols, rows) and handles is None:
        if lines == "auto":
            timings["lines"] = time.perf_counter() - tic
        # The identity keeps every line straight: reported as kept, bending 0 (a crop
        # that is the whole answer, too).
        return dataclasses.replace(
            _identity_result(source, grid, importance_small, weights, edge, float(floor),
                             upright if boundary == "sliding" else 0.0, timings, started,
                             interpolation, accuracy),
            face_importance=per_face, face_protection=protected, lines=segments,
            line_bending=np.zeros(segments.shape[0]))
    line_matrix = line_solver = remeasure = None
    keeps_lines = bool(segments.shape[0]) and line_weight > 0
    if boundary != "sliding":
        upright = 0.0  # the term is real linear: the fixed border's solve is complex
    # Of the weights before the line term's boost on objects. With it (objects' turns 16
    # times dearer) bench/lines.py's scene 21 at 4:3 -> 9:16 (1155 px) took 19 fold-over
    # rounds and ended with a line 36 px off straight (3 rounds and 1.1 px without); at
    # 640 px the rounds of the 168 scenes went from 287 to 252, the worst line 30 -> 17 px.
    # One sum for the line term's first solve and the main ones: the union of the two
    # patterns is made once.
    terms = _TermSum(upright_term(grid, weights, float(floor), upright))
    if keeps_lines:
        weights = base_face_weights(grid, per_face, protected, floor, gamma, keeps_lines=True)
        line_matrix, line_solver, remeasure = _measured_line_term(
            grid, segments, coordinates, line_weight, frame, weights, (out_width, out_height),
            terms)
    if lines == "auto":
        timings["lines"] = time.perf_counter() - tic
    base_weights = weights
    weighted_solve = _refactoring_solve(
        grid, coordinates, constraints, line_matrix,
        # The line term's first solve is of the border alone: with handles the
        # constraints differ, and a solver of its own is made.
        line_solver if handles is None else None,
        probe_key=(mesh, cols, rows, edge, out_width, out_height, coordinates,
                   boundary, upright) if handles is None else None,
        terms=terms)
    try:
        deformed, weights, matrix, rounds = _solve_without_foldovers(
            grid, coordinates, weights, constraints, float(out_width), float(out_height),
            line_matrix, weighted_solve, remeasure,
        )
    except ValueError as error:
        if handles is None:
            raise
        raise ValueError(f"points contradict each other or the border: {error}") from None
    weighted_solve.release()
    energy = float(np.real(np.vdot(deformed, matrix @ deformed)))
    bending = line_bending(grid, deformed, segments, coordinates)
    timings["solve"] = time.perf_counter() - tic

    if crop_mode != "none":
        tic = time.perf_counter()
        options = dict(mesh=mesh, coordinates=coordinates, cell=cell, boundary=boundary,
                       importance=importance, importance_mode=importance_mode,
                       floor=floor_option, gamma=gamma, upright=upright,
                       interpolation=interpolation,
                       accuracy=accuracy, threads=threads, lines=lines,
                       line_min_length=line_min_length, line_weight=line_weight)
        cropped = _cropped(source, crop_mode, grid, deformed, layers, pixel_faces,
                           (out_width, out_height), options, found,
                           (bending, _output_lengths(segments, grid, out_width, out_height)))
        seconds = time.perf_counter() - tic
        if cropped is not None:
            # The job's own stages (the whole input's importance and mesh, the warp
            # alone's solve), the candidates' solves, and the render of the window kept.
            render_seconds = cropped.timings["render"]
            cropped.timings.clear()
            cropped.timings.update(timings, crop=seconds - render_seconds,
                                   render=render_seconds,
                                   total=time.perf_counter() - started)
            return cropped
        timings["solve"] += seconds  # the crop candidates tried and not kept

    diagnostics: dict[str, Any] = {}
    output = None
    if not _SOLVE_ONLY.get():
        tic = time.perf_counter()
        output, diagnostics = _rendered(source, grid, deformed, (out_width, out_height),
                                        coordinates, interpolation, accuracy, threads)
        timings["render"] = time.perf_counter() - tic
    timings["total"] = time.perf_counter() - started

    diagnostics = {
        **diagnostics,
        "stiffening_rounds": rounds,
        "crop": 0.0,
        "floor": float(floor),
        "upright": upright,
        "cell": float(edge),
        "faces": int(grid.faces.shape[0]),
        "vertices": int(grid.vertices.shape[0]),
    }
    return RetargetResult(
        image=output, importance=importance_small, mesh=grid, deformed=deformed,
        weights=weights, energy=energy, timings=timings, diagnostics=diagnostics,
        crop_window=(0.0, 0.0, float(out_width), float(out_height)), importance_lost=0.0,
        lines=segments, line_bending=bending, base_weights=base_weights,
        face_importance=per_face, face_protection=protected,
    )


#: Set while :func:`_cropped` solves its candidate windows: :func:`retarget` then returns
#: before rendering (``image`` None), and only the window kept is rendered.
_SOLVE_ONLY: contextvars.ContextVar[bool] = contextvars.ContextVar(
    "retarget_solve_only", default=False)
#: Set while :func:`_cropped` solves a candidate with ``lines="auto"``: the segments the
#: whole input's detector found, clipped to the window (:func:`_window_segments`), in the
#: form :func:`_detected_segments` returns; the candidate does not detect again.
_GIVEN_SEGMENTS: contextvars.ContextVar[tuple[NDArray[np.complex128], tuple[int, int]] | None
                                        ] = contextvars.ContextVar(
    "retarget_given_segments", default=None)


def _rendered(
    source: NDArray,
    grid: Mesh,
    deformed: NDArray[np.complex128],
    out_size: tuple[int, int],
    coordinates: str,
    interpolation: str,
    accuracy: str,
    threads: int | None,
) -> tuple[NDArray, dict[str, Any]]:
    """The output image of a solved mesh and the render's diagnostics."""
    half = 0.5 + 0.5j  # area coordinates -> pixel-centre coordinates
    centred = dataclasses.replace(grid, vertices=grid.vertices - half)
    rendered = render(
        source, centred, deformed - half, (out_size[1], out_size[0]), coordinates,
        interpolation=interpolation, accuracy=accuracy, threads=threads,
    )
    return rendered.image, {
        "flipped_faces": int(rendered.flipped_faces.size),
        "overlapping_faces": int(rendered.overlapping_faces.size),
        "uncovered_pixels": int(rendered.uncovered_pixels),
        "inverted_points": int(rendered.inverted_points),
        "not_converged": int(rendered.not_converged),
        "mean_iterations": float(rendered.mean_iterations),
        "max_iterations": int(rendered.max_iterations),
    }


#: Most rounds of local stiffening before blending the weights towards uniform.
FOLDOVER_ROUNDS = 8
#: Rounds in a row that leave at least as many relevant folds as the fewest so far, after
#: which local stiffening without a line term stops (:func:`_solve_without_foldovers`).
#: At strong changes the rounds then only move the squeeze from one light row to the next
#: (the folds of ``coffee`` at 300 x 800 -> 16:9 went 30 30 25 29 30 36 53 52 43), and
#: every such round spreads stiffness into the faces the blends then squash. Against the
#: full eight rounds (``bench/folds.py``, ``lines="none"``): 10 photos of skimage.data at
#: 640 x 427 and 300 x 800 to 21:9, 16:9, 9:16, 1:3, 3:1 and 1:1, 524 -> 431 rounds, the
#: importance-weighted distortion and shrinking (:func:`retarget.crop.warp_score`)
#: 1.984 -> 1.860 on average (worst 9.52 -> 7.28; 20 of the 120 better by over 5 %, 4
#: worse); 96 generated scenes with known masks at 4:3 -> 1:3, 9:16 -> 16:9, 3:4 -> 21:9
#: and 1:1 -> 3:1, the worst object's proportion change 1.833 -> 1.572 with
#: ``crop="none"`` (worst 5.96 -> 4.92; 17 better by over 0.01, 3 worse) and
#: 1.186 -> 1.159 with ``crop="auto"`` (worst 4.88 -> 3.23; 3 better, 1 worse). Two
#: rounds made about four times as many scenes worse. Nothing changed at the moderate
#: changes of ``bench/objects.py`` and ``bench/pipeline.py`` (1 MP), whose folds never
#: stall that long. With a line term its passes keep every round: stopping them too took
#: the objects at 4:3 -> 1:3 from about 2.5 to 4.0 (the plain stretch's) in 28 of 108
#: generated cases, the blends then having to reach uniform weights.
FOLDOVER_STALL = 3
#: Factor on the weight of a folded face and its neighbours each round. A folded face
#: itself (negative area) also counts as about to fold, so it takes
#: :data:`FOLDOVER_NEAR_STIFFENING`; this is what its neighbours take. Over the 18 photos of
#: ``bench/pipeline.py --photos survey`` at the four aspect changes, 4 / 3 / 2 / 1.5 took
#: 186 / - / 171 / - rounds at 1 MP and 191 / 168 / 169 / 173 at 0.3 MP, with an
#: importance-weighted distortion and shrinking (:func:`retarget.crop.warp_score`) of
#: 0.51 / 0.47 / 0.44 / 0.44 on average at 0.3 MP (0.51 -> 0.43 at 1 MP, 36 photo cases
#: better by 5% or more, 3 worse): stiffening the neighbours hard pushed the squeeze into
#: the next ring and into the important faces.
FOLDOVER_STIFFENING = 2.0
#: Faces squeezed under this fraction of the plain stretch's area are about to fold.
FOLDOVER_NEAR_AREA = 0.25
#: Most a face about to fold is stiffened by in one round (by ``NEAR_AREA / area ratio``).
FOLDOVER_NEAR_STIFFENING = 4.0
#: Half width, in cell edges, of the band across the squeeze through each fold.
FOLDOVER_BAND = 3.0
#: Factor on the weight of the band's faces lighter than the band's median, each round.
#: Over the 18 photos of ``bench/pipeline.py --photos survey`` at the four aspect changes
#: (0.3 MP), 1.5 / 2.0 / 2.5 / 3.0 took 235 / 203 / 198 / 203 rounds, with an
#: importance-weighted face distortion of 1.00 / 0.97 / 1.03 / 1.04 times 1.5's on average
#: (bench/objects.py: the same).
FOLDOVER_BAND_STIFFENING = 2.0
#: Largest weight local stiffening may reach, relative to the largest original weight.
FOLDOVER_MAX_WEIGHT = 16.0
#: Factors on a line term for the passes of local stiffening that follow one that left
#: folds, each from the first weights (:func:`_solve_without_foldovers`). On 96 generated
#: scenes of ``bench/lines.py`` (640 px, seeds 12-35) two needed them; without the passes
#: their blends changed an object's proportions by up to 0.85 more than without lines,
#: with these passes by 0.08 (34 lines over 1 px against 32; one given up bends 25 px),
#: with the term given up at once by 0.08 too (35 lines), relaxed to 0.1 or 0.25 alone
#: (the blends following) by 0.22 or 0.37.
FOLDOVER_LINE_SCALES = (0.1, 0.0)
#: Exponents t of the fallback blend ``w^(1 - t) * mean(w)^t`` towards uniform weights.
FOLDOVER_BLENDS = (0.25, 0.5, 0.75, 1.0)
#: Largest spread ``max(w / w0) / min(w / w0)`` of a fold-over round's weights ``w`` over
#: the first solve's ``w0`` for which the refactorisation skips the condition probe (a
#: fifth of its time): the first system's probe then bounds this one's conditioning
#: (:meth:`ConformalSolver.refactor`). Well-posed pipeline systems measured a growth of at
#: most 5e8, singular ones 4e16 and more.
REWEIGHT_PROBE_SPREAD = 1e4

#: ``solve(weights, line_matrix) -> (deformed, matrix)``: the minimiser for these face
#: weights under the problem's constraints, and the energy matrix of the weights; with
#: ``line_matrix`` (None: the line term of the last call) as the line term.
WeightedSolve = Callable[[NDArray[np.float64], sp.csr_matrix | None],
                         tuple[NDArray[np.complex128], sp.csr_matrix]]


def _refactoring_solve(
    grid: Mesh,
    coordinates: str,
    constraints: Constraints,
    line_matrix: sp.csr_matrix | None = None,
    solver: ConformalSolver | None = None,
    probe_key: tuple | None = None,
    terms: _TermSum | None = None,
) -> _RefactoringSolve:
    """The default ``solve`` of :func:`_solve_without_foldovers`: one solver, factorised on
    the first call and refactorised numerically on the next ones.

    New weights keep the energy's sparsity pattern, so after the first call the solver's
    ordering and symbolic analysis stay (:meth:`ConformalSolver.refactor`). So does a
    given ``solver`` of the same mesh and ``constraints`` with a line term of
    ``line_matrix``'s pattern (the first solve of :func:`line_term`): the first call
    refactorises it with ``line_matrix``, probed, instead of making a new one.

    Parameters
    ----------
    grid : Mesh
    coordinates : str
        Barycentric family of the energy.
    constraints : Constraints
    line_matrix : (2V, 2V) real sparse matrix, optional
        The line-bending term (the solver's ``extra``).
    solver : ConformalSolver, optional
        A factorised solver of ``constraints`` to start from.
    probe_key : tuple, optional
        The geometry (mesh, border) of ``grid`` and ``constraints`` without handles: the
        first factorisation skips the condition probe when an earlier job of this
        geometry without a line term probed weights close enough (:func:`_needs_probe`).
        A line term is PSD: it only stiffens the energy, so the unknowns' response (what
        the probe reads with one) is at most the energy's alone. Without a line term or a
        given solver, it also names the pool the solver is taken from and given back to
        (:meth:`_RefactoringSolve.release`).
    terms : _TermSum, optional
        The sum of the line term and the turning term (:func:`upright_term`), every
        solve's extra term (one pattern); the turning term is fixed for the job, whatever
        the fold-over rounds do to the weights and the line term. None: no turning term.

    Returns
    -------
    solve : _RefactoringSolve
        ``solve(weights, line_matrix=None) -> (deformed, matrix)`` (a
        :data:`WeightedSolve`).
    """
    return _RefactoringSolve(grid, coordinates, constraints, line_matrix, solver, probe_key,
                             terms)


class _RefactoringSolve:
    """The callable :func:`_refactoring_solve` returns (see there).

    Without a line term, the first call takes a solver of the geometry ``probe_key`` that
    an earlier job gave back (:meth:`release`) and refactorises it for its weights,
    instead of building one: the constraints' products, norms, pattern keys and index maps
    are the geometry's, so only the numeric work is the job's (a 1 MP solver took
    6.5 ms to build and solve, 4.6 ms to refactorise and solve: about 2 ms a job, and as
    much a crop candidate). The refactorisation runs every check a new solver runs: the
    matrix's, the inertia test, the residual's, and the condition probe as
    :func:`_needs_probe` decides.
    """

    def __init__(self, grid: Mesh, coordinates: str, constraints: Constraints,
                 line_matrix: sp.csr_matrix | None, solver: ConformalSolver | None,
                 probe_key: tuple | None, terms: _TermSum | None = None):
        self._grid, self._coordinates, self._constraints = grid, coordinates, constraints
        self._line_matrix, self._solver, self._probe_key = line_matrix, solver, probe_key
        self._extra = terms if terms is not None else _TermSum(None)
        self._last_extra: sp.csr_matrix | None = None
        self._pooled = solver is None and line_matrix is None and probe_key is not None
        self._first: NDArray[np.float64] | None = None

    def __call__(self, weights: NDArray[np.float64], line_matrix: sp.csr_matrix | None = None
                 ) -> tuple[NDArray[np.complex128], sp.csr_matrix]:
        matrix = conformal_energy_matrix(self._grid, self._coordinates, weights)
        if line_matrix is not None:
            if self._line_matrix is None:
                raise ValueError("a line term for a solve made without one")
            self._line_matrix = line_matrix
        else:
            line_matrix = self._line_matrix
        extra = self._extra(line_matrix)
        probe_key = self._probe_key
        if self._first is None:
            probe = _needs_probe(probe_key, weights)
            if self._solver is None and self._pooled:
                self._solver = _take_solver(probe_key)
            if self._solver is None:
                self._solver = ConformalSolver(matrix, self._constraints, extra=extra,
                                               probe=probe)
            else:
                self._solver.refactor(matrix, extra=extra, probe=probe)
            if probe and line_matrix is None:
                # With a line term the probe reads the unknowns alone (another estimate).
                _remember_probe(probe_key, weights, self._solver.condition_estimate)
            self._first = weights
        else:
            # Other positive weights of the same energy: singular only if the first was,
            # and conditioned at most the weights' spread worse (ConformalSolver.refactor),
            # so the condition probe runs again only past REWEIGHT_PROBE_SPREAD. A line
            # term across other directions is PSD too: it cannot make it singular.
            ratio = weights / self._first
            # The same extra term as the last solve's (the turning term alone: a job
            # without lines) is not checked and gathered again.
            self._solver.refactor(matrix, extra=UNCHANGED if extra is self._last_extra
                                  else extra, probe=bool(
                                      ratio.max() > REWEIGHT_PROBE_SPREAD * ratio.min()))
        self._last_extra = extra
        return self._solver.solve(), matrix

    def release(self) -> None:
        """Give the solver back for the next job of its geometry (call when done with it,
        after a solve that succeeded). A solver that changed to SuperLU is not kept: the
        next job starts with LDL^T again."""
        solver, self._solver = self._solver, None
        if self._pooled and solver is not None and solver.method == "ldl":
            _give_back_solver(self._probe_key, solver)


#: Solvers given back per geometry (:class:`_RefactoringSolve`): one per job that may run
#: at once on it (the service's and a batch's workers run one job at a time).
SOLVERS_PER_GEOMETRY = 2
_SOLVERS: LockedLRU[list[ConformalSolver]] = LockedLRU(GEOMETRY_CACHE_SIZE)
_SOLVERS_LOCK = threading.Lock()


def _take_solver(key: tuple) -> ConformalSolver | None:
    """A solver given back for geometry ``key``, removed from the pool, or None."""
    with _SOLVERS_LOCK:
        free = _SOLVERS.get(key)
        return free.pop() if free else None


def _give_back_solver(key: tuple, solver: ConformalSolver) -> None:
    with _SOLVERS_LOCK:
        free = _SOLVERS.get(key)
        if free is None:
            free = []
            _SOLVERS.put(key, free)
        if len(free) < SOLVERS_PER_GEOMETRY:
            free.append(solver)


_PROBES: LockedLRU[tuple[NDArray[np.float64], float]] = LockedLRU(GEOMETRY_CACHE_SIZE)


def _needs_probe(key: tuple | None, weights: NDArray[np.float64]) -> bool:
    """Whether the first factorisation of a job of geometry ``key`` must run the condition
    probe: unless an earlier job of it probed weights ``w0`` (its estimate ``c0``) and
    ``c0 * max(w / w0) / min(w / w0)`` stays within the limit. The energy is a positively
    weighted sum of the same faces' PSD terms under the same constraints, so it is
    singular exactly when that job's was, and conditioned at most the weights' spread
    worse (the argument of the fold-over rounds' :data:`REWEIGHT_PROBE_SPREAD`). The
    probe took 1.6 ms of a 1 MP job; every job of a batch or the service has the
    geometry of the first of its size."""
    known = None if key is None else _PROBES.get(key)
    if known is None or known[0].shape != weights.shape:
        return True
    ratio = weights / known[0]
    return not known[1] * float(ratio.max() / ratio.min()) <= CONDITION_LIMIT


def _remember_probe(key: tuple | None, weights: NDArray[np.float64],
                    condition: float | None) -> None:
    """Keep a probed job's weights and condition estimate for :func:`_needs_probe`."""
    if key is not None and condition is not None:
        _PROBES.put(key, (weights.copy(), condition))


def _solve_without_foldovers(
    grid: Mesh,
    coordinates: str,
    weights: NDArray[np.float64],
    constraints: Constraints,
    target_width: float,
    target_height: float,
    line_matrix: sp.csr_matrix | None = None,
    solve: WeightedSolve | None = None,
    remeasure: LineRemeasure | None = None,
) -> tuple[NDArray[np.complex128], NDArray[np.float64], sp.csr_matrix, int]:
    """Solve; while deformed faces over the target fold over, stiffen them and retry.

    A linear conformal energy cannot forbid fold-overs, and a strong weight contrast
    pushes the whole squeeze into the unimportant cells, which may then fold. Only folds
    that can reach the output matter: the renderer skips folded faces and fills what no
    face covers from the nearest covered pixel, so a fold whose deformed bounding box
    misses the closed target rectangle ``[0, W'] x [0, H']`` is harmless and left alone
    (one folded over a side, its edge on the side where the border points stay, meets
    it).

    1. Local stiffening, up to :data:`FOLDOVER_ROUNDS` rounds (without a line term,
       fewer if :data:`FOLDOVER_STALL` rounds in a row leave no fewer folds than the
       fewest so far: the squeeze is then too strong for the light faces, and the blends
       of step 3 take over), up to :data:`FOLDOVER_MAX_WEIGHT` times the largest
       original weight (above the importance of any face: where unimportant cells cannot
       absorb a squeeze, important ones must share it). Each round multiplies the weight
       of

       - every relevant folded face and the faces sharing a vertex with it by
         :data:`FOLDOVER_STIFFENING`;
       - every face squeezed to less than :data:`FOLDOVER_NEAR_AREA` of the area the
         plain stretch gives it by ``FOLDOVER_NEAR_AREA / ratio``, at most
         :data:`FOLDOVER_NEAR_STIFFENING` (those fold next when the squeeze moves on);
       - the faces lighter than the median within :data:`FOLDOVER_BAND` cell edges of a
         fold across the main squeeze (the row of a fold when the width shrinks most) by
         :data:`FOLDOVER_BAND_STIFFENING`. The squeeze of a row can only go to the
         row's cells: stiffening a fold's neighbours alone hands it to the next light
         cell of the row, which folds in the next round (4:3 -> 9:16 at 1 MP took 9
         rounds that way, 2 with the band; the photos' importance-weighted distortion in
         ``bench/quality.py`` did not grow).

       Weights only grow, so a fold cured in one round does not come back when the
       squeeze moves elsewhere.
    2. With a line term, if folds remain: run the local stiffening again from the first
       weights with the term times each of :data:`FOLDOVER_LINE_SCALES` in turn (0 at
       last: the lines given up, the term's pattern kept), until no fold remains. Lines
       that cannot be held straight without folds then bend more, and the objects keep
       their weights, which the blend below would spread.
    3. If folds remain, blend the (stiffened) weights geometrically towards their mean,
       ``w^(1 - t) mean^t`` for t in :data:`FOLDOVER_BLENDS`, stopping at the first
       fold-free solution; at t = 1 the weights are uniform (up to the inside fractions)
       and the map is close to the plain stretch.

    A re-solve that fails (weights spread so widely that the system is too ill-conditioned
    to solve, though the first weights solved) ends the local stiffening, or is skipped
    among the blends; only the last blend's failure is raised. Rounds count the re-solves
    that solved.

    Every round keeps the sparsity pattern, so the solver refactorises numerically only.
    With ``remeasure`` (a line term), every re-solve measures the term across the lines'
    images in the solution before it (:func:`_measured_line_term`: the pattern stays). A
    round moves the squeeze, and lines turn with it: the term across their first
    directions then reads an uneven stretch along a turned line as a bend, and lets a
    real one pass. On the 60 generated scenes of ``bench/lines.py`` at 640 px this took
    the lines more than 1 px off straight from 22 to 16 of 183 (worst 6.2 -> 4.4 px),
    with ``crop="auto"`` from 15 to 11, at 1 MP from 50 to 45 of 144, and the objects'
    worst proportion change against ``lines="none"`` from +0.097 to +0.058 (+0.044 with
    the crop, +0.053 -> +0.041 at 1 MP), for no extra solve. After rounds, one more solve
    with the last weights measures the term on the answer itself (kept if it folds
    nothing over the target): 16 -> 12 at 640 px, 45 -> 41 at 1 MP (the crop's 11 and the
    objects the same). Without rounds that step changed nothing there.

    ``solve(weights, line_matrix) -> (deformed, matrix)`` (:data:`WeightedSolve`) makes
    every solve of the sequence, ``line_matrix`` None for the first (the term it was made
    with) and a remeasured term after: by default :func:`_refactoring_solve` of
    ``constraints`` and ``line_matrix`` (which serve only it);
    :class:`~retarget.interactive.Retargeter` passes one that reuses the factorisations
    it holds and solves for new constraint values, so an update runs exactly the rounds of
    a fresh call.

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
    if solve is None:
        solve = _refactoring_solve(grid, coordinates, constraints, line_matrix)
    # Area of each face under the plain stretch, and the coordinate across the squeeze.
    stretch = (target_width / grid.width) * (target_height / grid.height)
    plain_area = stretch * signed_area(grid.vertices[faces])
    centres = grid.vertices[faces].mean(axis=1)
    across = centres.imag if target_width / grid.width < target_height / grid.height else (
        centres.real)

    deformed: NDArray[np.complex128] | None = None
    term: sp.csr_matrix | None = None  # the line term of the last solve kept (None: first)
    start = weights  # never changed in place: every round makes new weights
    line_scale = 1.0  # the factor on the line term (FOLDOVER_LINE_SCALES)

    def attempt(trial: NDArray[np.float64]):
        """Solve with ``trial``, the line term measured on the last solution kept, times
        ``line_scale``; the solution, energy matrix, relevant folds and that term."""
        if line_scale == 0.0:
            measured = 0.0 * line_matrix  # its pattern: a numeric refactorisation
        else:
            measured = None if remeasure is None or deformed is None else remeasure(deformed)
            if line_scale != 1.0:
                measured = line_scale * (line_matrix if measured is None else measured)
        solved, matrix = solve(trial, measured)
        folds = _relevant_folds(solved[faces], target_width, target_height)
        return solved, matrix, folds, measured

    def finished() -> tuple[NDArray[np.complex128], NDArray[np.float64], sp.csr_matrix, int]:
        """The answer once the rounds are over; with a line term that the rounds measured
        on an earlier solution, one more solve with it measured on this one."""
        if remeasure is None or rounds == 0 or folded.any() or line_scale == 0.0:
            return deformed, weights, matrix, rounds
        try:
            again, again_matrix, again_folded, _ = attempt(weights)
        except ValueError:
            again_folded = None
        if again_folded is not None and not again_folded.any():
            return again, weights, again_matrix, rounds + 1
        # It folds (or did not solve): the answer stays, and the solve is made once more
        # with its own term, so that the solver (a Retargeter's held factorisations)
        # ends where the answer is.
        solve(weights, term)
        return deformed, weights, matrix, rounds

    def stiffen_locally() -> None:
        """Up to FOLDOVER_ROUNDS rounds of local stiffening from the current solution;
        without a line term, ended by FOLDOVER_STALL rounds in a row with no fewer folds
        than the fewest so far."""
        nonlocal deformed, matrix, folded, weights, term, rounds
        fewest, stalled = int(folded.sum()), 0
        for _ in range(FOLDOVER_ROUNDS):
            if not folded.any() or (line_matrix is None and stalled >= FOLDOVER_STALL):
                return
            stiffer = round_weights(weights, deformed, folded)
            try:
                deformed, matrix, folded, measured = attempt(stiffer)
            except ValueError:
                # The first weights solved, and these weigh the same faces' PSD terms
                # under the same constraints: singular only in floating point, their
                # spread having made the system too ill-conditioned (a line term's boosted
                # objects at 3:1, after eight rounds). Stiffen no further: blend from the
                # last that solved.
                return
            weights, term = stiffer, measured
            rounds += 1
            count = int(folded.sum())
            fewest, stalled = (count, 0) if count < fewest else (fewest, stalled + 1)

    def round_weights(weights: NDArray[np.float64], deformed: NDArray[np.complex128],
                      folded: NDArray[np.bool_]) -> NDArray[np.float64]:
        """The next round's weights after a solution with these folds (rule 1 above)."""
        factor = np.ones(faces.shape[0])
        band = _near_any(across, across[folded], FOLDOVER_BAND * grid.edge)
        light = band & (weights < np.median(weights[band]))
        factor[light] = FOLDOVER_BAND_STIFFENING
        ratio = signed_area(deformed[faces]) / plain_area
        near = ratio < FOLDOVER_NEAR_AREA
        factor[near] = np.maximum(factor[near], np.minimum(
            FOLDOVER_NEAR_AREA / np.maximum(ratio[near], 1e-12), FOLDOVER_NEAR_STIFFENING))
        touched = np.zeros(count, dtype=bool)
        touched[faces[folded].ravel()] = True
        around = touched[faces].any(axis=1)
        factor[around] = np.maximum(factor[around], FOLDOVER_STIFFENING)
        return np.minimum(weights * factor, np.maximum(ceiling, weights))

    deformed, matrix, folded, _ = attempt(weights)
    stiffen_locally()
    for scale in FOLDOVER_LINE_SCALES if line_matrix is not None else ():
        if not folded.any():
            break
        # The rounds could not place the squeeze with the lines held straight (a line term
        # makes the squeeze gather: 45 folds against 15 at first on a generated scene at
        # 4:3 -> 9:16, 9 left after eight rounds): relax the lines, then give them up,
        # each time from the first weights, rather than blend the weights towards uniform,
        # which squashed that scene's object from 1.01 to 1.87 in proportion. Lines given
        # up bend as they would without the term (line_bending reports it); the objects
        # keep their boost.
        line_scale = scale  # read by attempt()
        try:
            deformed, matrix, folded, term = attempt(start)
        except ValueError:
            continue  # the last answer stays
        weights = start
        rounds += 1
        stiffen_locally()
    if not folded.any():
        return finished()
    stiffened = weights
    mean = float(np.exp(np.log(stiffened).mean()))
    for t in FOLDOVER_BLENDS:
        trial = stiffened ** (1.0 - t) * mean**t * np.where(t == 1.0, grid.inside_fraction, 1)
        try:
            deformed, matrix, folded, measured = attempt(trial)
        except ValueError:
            if t == FOLDOVER_BLENDS[-1]:
                raise
            continue  # as above; the blends narrow the spread
        weights, term = trial, measured
        rounds += 1
        if not folded.any():
            break
    return finished()


def _cropped(
    source: NDArray,
    mode: str | float,
    grid: Mesh,
    deformed: NDArray[np.complex128],
    layers,
    pixel_faces: NDArray[np.intp],
    out_size: tuple[int, int],
    options: dict[str, Any],
    found: tuple[NDArray[np.complex128], tuple[int, int]] | None = None,
    lines: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> RetargetResult | None:
    """The best crop-and-warp result if it scores better than the warp alone (``grid``,
    ``deformed``), else None (:mod:`retarget.crop`). ``found``: the segments
    :func:`_detected_segments` found in the whole input (``lines="auto"``), which every
    candidate window takes its part of; ``lines``: the warp alone's kept segments'
    bending and output lengths, scored with every candidate's own
    (:func:`~retarget.crop.line_score`)."""
    rows, cols = source.shape[:2]
    out_width, out_height = out_size
    axis = 0 if out_width / cols < out_height / rows else 1
    scale = out_height / rows if axis == 0 else out_width / cols
    length, target = (cols, out_width) if axis == 0 else (rows, out_height)
    cuts = cut_fractions(mode, length * scale, target)
    importance = layers.importance
    if cuts.size == 0:
        return None
    best_score = warp_score(grid, deformed, mean_importance_per_face(
        grid, importance, pixel_faces), scale)
    if lines is not None:
        best_score += line_score(*lines)
    if best_score < GOOD_ENOUGH:
        return None
    solid = solid_mask(importance, layers.protected, grid.edge * importance.shape[1] / cols)
    profile = importance.sum(axis=axis).astype(np.float64)
    solid_lines = solid.any(axis=axis)
    map_length = importance.shape[1 - axis]
    margin = max(1, round(0.5 * grid.edge * map_length / length))
    best = None
    for cut in cuts:
        window = source_window(profile, solid_lines, max(1, round((1 - cut) * map_length)),
                               margin)
        if window is None or (mode == "auto" and window[1] > LOST_LIMIT):
            continue
        if LOST_WEIGHT * window[1] + CUT_WEIGHT * float(cut) >= best_score:
            continue  # its warp scores at least 0: this window cannot win, not solved
        start = round(window[0] * length / map_length)
        stop = min(length, start + round((1 - cut) * length))
        part = (slice(None), slice(start, stop)) if axis == 0 else (slice(start, stop),)
        # The window's part of the same importance map and protection: the cues are not
        # computed again, and every candidate is scored on the map the warp alone had.
        map_part = _map_window(importance.shape, part, (rows, cols))
        token = _SOLVE_ONLY.set(True)
        # The window's part of the whole input's segments, rather than the detector again
        # on the window (20-30 ms a candidate at 1 MP, and read at a coarser scale).
        given = _GIVEN_SEGMENTS.set(None if found is None else _window_segments(
            found, (rows, cols), axis, start, stop, options["line_min_length"]))
        try:
            result = retarget(
                source[part], size=out_size, crop="none",
                importance_map=importance[map_part],
                protect_mask=layers.protected[map_part] if layers.protected.any() else None,
                **{**options, "importance": "none", "importance_mode": "replace"},
            )
        finally:
            _GIVEN_SEGMENTS.reset(given)
            _SOLVE_ONLY.reset(token)
        score = (warp_score(result.mesh, result.deformed, mean_importance_per_face(
            result.mesh, result.importance), scale) + LOST_WEIGHT * window[1]
            + CUT_WEIGHT * float(cut)
            + line_score(result.line_bending, _output_lengths(
                result.lines, result.mesh, out_width, out_height)))
        if score < best_score:
            best_score, best = score, (result, start, stop, window[1])
    if best is None:
        return None
    result, start, stop, lost = best
    # Only the window kept is rendered (the candidates were solved only).
    part = (slice(None), slice(start, stop)) if axis == 0 else (slice(start, stop),)
    tic = time.perf_counter()
    output, rendered = _rendered(
        source[part], result.mesh, result.deformed, out_size, options["coordinates"],
        options["interpolation"], options["accuracy"], options["threads"])
    result = dataclasses.replace(
        result, image=output, diagnostics={**rendered, **result.diagnostics},
        timings={**result.timings, "render": time.perf_counter() - tic})
    offset = start * (1.0 if axis == 0 else 1j)
    shown = start * scale
    window_box = ((shown, 0.0, shown + out_width, float(out_height)) if axis == 0 else
                  (0.0, shown, float(out_width), shown + out_height))
    diagnostics = {**result.diagnostics, "crop": 1.0 - (stop - start) / length,
                   "crop_source": (start, stop)}
    return dataclasses.replace(
        result, importance=importance,
        mesh=dataclasses.replace(result.mesh, vertices=result.mesh.vertices + offset,
                                 origin=result.mesh.origin + offset),
        crop_window=window_box, importance_lost=float(lost), diagnostics=diagnostics,
        timings=dict(result.timings), lines=result.lines + offset,
    )


def _stretched_vectors(segments: NDArray[np.complex128], grid: Mesh, out_width: float,
                       out_height: float) -> NDArray[np.complex128]:
    """Each segment ``p -> q`` (an (N, 2) array) as ``q - p`` under the plain stretch of
    ``grid``'s rectangle onto the output."""
    vector = segments[:, 1] - segments[:, 0]
    return vector.real * out_width / grid.width + 1j * vector.imag * out_height / grid.height


def _output_lengths(segments: NDArray[np.complex128], grid: Mesh, out_width: float,
                    out_height: float) -> NDArray[np.float64]:
    """Each segment's length under the plain stretch onto the output, pixels."""
    return np.abs(_stretched_vectors(segments, grid, out_width, out_height))


def _window_segments(
    found: tuple[NDArray[np.complex128], tuple[int, int]],
    image_shape: tuple[int, int],
    axis: int,
    start: int,
    stop: int,
    min_length: float,
) -> tuple[NDArray[np.complex128], tuple[int, int]]:
    """The segments :func:`_detected_segments` found in an input of ``image_shape``,
    clipped to its window ``start:stop`` along ``axis`` (0: columns, 1: rows), in the
    window's pixel-centre coordinates with the window's shape: what the detector would
    return on the window, less lines it would find there alone. Parts shorter than
    ``min_length`` of the window's longer side are dropped, as the detector drops
    segments shorter than that; the rest stay longest first."""
    segments, shape = found
    rows, cols = image_shape
    area = _area_coordinates(segments, shape, (cols, rows))
    along = area.real if axis == 0 else area.imag
    low, high = along[:, 0], along[:, 1]
    span = high - low
    safe = np.where(span == 0, 1.0, span)
    # The part of each segment inside [start, stop] along the axis: t in [t0, t1].
    t_start, t_stop = (start - low) / safe, (stop - low) / safe
    t0 = np.where(span == 0, np.where((low >= start) & (low <= stop), 0.0, 1.0),
                  np.clip(np.minimum(t_start, t_stop), 0.0, 1.0))
    t1 = np.where(span == 0, np.where((low >= start) & (low <= stop), 1.0, 0.0),
                  np.clip(np.maximum(t_start, t_stop), 0.0, 1.0))
    vector = area[:, 1] - area[:, 0]
    clipped = np.stack([area[:, 0] + t0 * vector, area[:, 0] + t1 * vector], axis=1)
    shift = start if axis == 0 else 1j * start
    window = (rows, stop - start) if axis == 0 else (stop - start, cols)
    length = np.abs(clipped[:, 1] - clipped[:, 0])
    kept = (t1 > t0) & (length >= min_length * max(window))
    order = np.argsort(-length[kept], kind="stable")
    return clipped[kept][order] - shift - (0.5 + 0.5j), window


def _map_window(map_shape: tuple[int, int], part: tuple, image_shape: tuple[int, int]
                ) -> tuple[slice, ...]:
    """The slice of a map of ``map_shape`` covering the image window ``part``."""
    window = []
    for axis, piece in enumerate((*part, slice(None))[:2]):
        scale = map_shape[axis] / image_shape[axis]
        start = 0 if piece.start is None else round(piece.start * scale)
        stop = map_shape[axis] if piece.stop is None else round(piece.stop * scale)
        window.append(slice(start, max(start + 1, stop)))
    return tuple(window)


def _near_any(
    values: NDArray[np.float64], anchors: NDArray[np.float64], distance: float
) -> NDArray[np.bool_]:
    """Which values lie within ``distance`` of some anchor: (N,) bool."""
    anchors = np.sort(anchors)
    index = np.searchsorted(anchors, values)
    below = anchors[np.maximum(index - 1, 0)]
    above = anchors[np.minimum(index, anchors.size - 1)]
    return np.minimum(np.abs(values - below), np.abs(values - above)) <= distance


def _relevant_folds(
    polygons: NDArray[np.complex128], target_width: float, target_height: float
) -> NDArray[np.bool_]:
    """Faces with non-positive signed area whose bounding box meets the closed target."""
    folded = signed_area(polygons) <= 0
    x, y = polygons.real, polygons.imag
    meets = (
        (x.max(axis=1) >= 0) & (x.min(axis=1) <= target_width)
        & (y.max(axis=1) >= 0) & (y.min(axis=1) <= target_height)
    )
    return folded & meets


def default_cell(width: int, height: int) -> float:
    """Default cell edge: the shorter side / 32, at least 6 pixels, at most the shorter
    side / 4 (:data:`MIN_CELLS_ACROSS`: images under 24 pixels across)."""
    short = min(width, height)
    return min(max(MIN_CELL, short / CELLS_ACROSS), short / MIN_CELLS_ACROSS)


def _check_cell(cell: float, width: int, height: int, sliding: bool = True) -> float:
    if isinstance(cell, bool) or not isinstance(cell, int | float | np.integer | np.floating):
        raise ValueError(f"cell must be a number of pixels, got {cell!r}")
    value = float(cell)
    if not math.isfinite(value) or value < 2:
        raise ValueError(f"cell must be at least 2 pixels, got {cell!r}")
    if value > max(width, height):
        raise ValueError(f"cell must be at most the image's longer side, got {cell!r}")
    largest = min(width, height) / SLIDING_MIN_CELLS_ACROSS
    if sliding and value > largest:
        raise ValueError(
            f"cell must be at most the shorter side / {SLIDING_MIN_CELLS_ACROSS} "
            f"({largest:g} px) with the sliding border, got {cell!r}: a coarser mesh "
            "leaves the border's constraints dependent")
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
    floor: float,
    upright: float,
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
    none = ("flipped_faces", "overlapping_faces", "uncovered_pixels", "inverted_points",
            "not_converged", "max_iterations", "stiffening_rounds")
    diagnostics = {
        "shortcut": "identity", **dict.fromkeys(none, 0), "mean_iterations": 0.0,
        "crop": 0.0, "floor": floor, "upright": upright, "cell": float(edge),
        "faces": int(grid.faces.shape[0]),
        "vertices": int(grid.vertices.shape[0]),
    }
    return RetargetResult(
        image=image, importance=importance, mesh=grid, deformed=grid.vertices.copy(),
        weights=weights, energy=0.0, timings=timings, diagnostics=diagnostics,
        crop_window=(0.0, 0.0, float(grid.width), float(grid.height)), base_weights=weights,
    )


def _detected_segments(source: NDArray, small: NDArray, min_length: float
                       ) -> tuple[NDArray[np.complex128], tuple[int, int]]:
    """:func:`retarget.lines.find_segments` on the input shrunk to
    :func:`~retarget.lines.detection_side` (``small``, the working map's image, when that
    is no larger): the segments in its pixel-centre coordinates, and its shape."""
    side = detection_side(source.shape, max(small.shape[:2]))
    image = small if side <= max(small.shape[:2]) else working_image(source, side)[0]
    return find_segments(image, min_length), image.shape[:2]


def _line_segments(
    found: tuple[NDArray[np.complex128], tuple[int, int]] | None,
    importance: NDArray[np.float32],
    grid: Mesh,
    min_length: float,
) -> NDArray[np.complex128]:
    """The segments :func:`_detected_segments` found, outside objects
    (:func:`~retarget.lines.outside_objects` on the working map, ``min_length`` its
    shortest line outside them), at most :data:`~retarget.lines.MAX_LINES`, in area
    coordinates of the mesh; none when ``found`` is None (``lines="none"``)."""
    if found is None:
        return np.zeros((0, 2), np.complex128)
    segments, shape = found
    # The detector's pixel centres -> the map's (both grids span the input).
    map_rows, map_cols = importance.shape
    on_map = _area_coordinates(segments, shape, (map_cols, map_rows)) - (0.5 + 0.5j)
    found = outside_objects(on_map, importance, OBJECT_LEVEL, min_length)[:MAX_LINES]
    return _area_coordinates(found, importance.shape, (grid.width, grid.height))


def _area_coordinates(points: NDArray[np.complex128], shape: tuple[int, int],
                      size: tuple[float, float]) -> NDArray[np.complex128]:
    """Pixel centres of a ``shape`` (rows, cols) grid -> area coordinates of a rectangle
    of ``size`` (width, height) that the grid spans."""
    area = points + (0.5 + 0.5j)
    return area.real * (size[0] / shape[1]) + 1j * area.imag * (size[1] / shape[0])


def line_term(
    grid: Mesh,
    segments: NDArray[np.complex128],
    coordinates: str,
    weight: float,
    frame: Constraints,
    weights: NDArray[np.float64],
    out_size: tuple[int, int],
) -> sp.csr_matrix:
    """The bending term of ``segments`` measured across their images in the warp.

    :func:`~retarget.lines.line_energy_matrix` measures the bend across a fixed direction
    per line (the term stays quadratic): the lines' images under the plain stretch would
    leave a bow where the warp turns a line, since an uneven stretch along it is then
    partly across the measured direction. So the warp is solved once with that term
    (the border ``frame`` without handles, the ``weights`` before any fold-over round:
    what :class:`~retarget.interactive.Retargeter` has at hand for every update), and
    the term is made again across each line's image there, one Gauss-Newton step of
    straightness. On the 60 generated cases of ``bench/lines.py`` this took the lines
    more than 1 px off straight from 58 to 43 of 144, for one more solve. The fold-over
    rounds take a step each (:func:`_solve_without_foldovers`).

    Parameters
    ----------
    grid : Mesh
    segments : (N, 2) complex array
        Endpoints in area coordinates of the input.
    coordinates : str
    weight : float
        Of the term, > 0.
    frame : Constraints
        The border constraints onto the output.
    weights : (F,) float array
        Face weights of the first solve.
    out_size : (int, int)
        ``(W', H')``.

    Returns
    -------
    matrix : (2V, 2V) real sparse matrix
    """
    return _measured_line_term(grid, segments, coordinates, weight, frame, weights,
                               out_size)[0]


#: ``remeasure(deformed) -> matrix``: the line term across the segments' images under
#: ``deformed`` (:func:`_measured_line_term`).
LineRemeasure = Callable[[NDArray[np.complex128]], sp.csr_matrix]


def _measured_line_term(
    grid: Mesh,
    segments: NDArray[np.complex128],
    coordinates: str,
    weight: float,
    frame: Constraints,
    weights: NDArray[np.float64],
    out_size: tuple[int, int],
    terms: _TermSum | None = None,
) -> tuple[sp.csr_matrix, ConformalSolver, LineRemeasure]:
    """:func:`line_term`, the solver of its first solve, and the term's remeasure: the
    term across the segments' images in another solution. Every term they return has the
    same pattern (:class:`~retarget.lines.BendRows`), so a solver refactorises
    numerically for it (:func:`_refactoring_solve`). ``terms``: the sum with the turning
    term (:func:`upright_term`) the job's solves share, part of the first one's extra
    term too."""
    bends = BendRows(grid, segments, coordinates, weight)
    stretched = _stretched_vectors(segments, grid, *out_size)

    def remeasure(deformed: NDArray[np.complex128]) -> sp.csr_matrix:
        # A line squeezed to (nearly) a point has no direction of its own: the plain one.
        return bends.matrix(bends.directions(deformed, stretched))

    # Only the directions are read from this solve: the system solved with the result's
    # term has the same null space (the border's) and is probed and checked itself.
    solver = ConformalSolver(conformal_energy_matrix(grid, coordinates, weights), frame,
                             extra=(terms or _TermSum(None))(bends.matrix(stretched)),
                             probe=False)
    return remeasure(solver.solve()), solver, remeasure


# ------------------------------------------------------------------ handles (points)

#: ``[((x, y), (x', y')), ...]``, one target coordinate possibly None.
PointsLike = Any


@dataclass(frozen=True, eq=False)
class Handles:
    """Checked handles in area coordinates (pixel position + 0.5).

    Attributes
    ----------
    sources : (K,) complex array
        Source positions, inside ``[0, W] x [0, H]``.
    target_x, target_y : (K,) float arrays
        Target coordinates inside ``[0, W'] x [0, H']``; NaN where the axis is free.
    """

    sources: NDArray[np.complex128]
    target_x: NDArray[np.float64]
    target_y: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.sources.size)


def check_points(
    points: PointsLike | None, source_size: tuple[int, int], out_size: tuple[int, int]
) -> Handles | None:
    """Parse and check ``points`` of :func:`retarget` (pixel coordinates) into area ones.

    Parameters
    ----------
    points : sequence of ((x, y), (x', y')) or None
        ``x', y'`` may be None (one of them at most).
    source_size, out_size : (width, height)

    Returns
    -------
    handles : Handles or None
        None for no points (None or empty).

    Raises
    ------
    ValueError
        Naming ``points``: not pairs of pairs, non-finite, outside the input or output
        (pixel positions from -0.5 to size - 0.5), on the input's border with a target
        off that side of the output, both target coordinates None, or more than
        :data:`MAX_POINTS`.
    """
    if points is None:
        return None
    if isinstance(points, str | bytes) or not hasattr(points, "__len__"):
        raise ValueError(f"points must be a sequence of ((x, y), (x', y')) pairs, got {points!r}")
    if len(points) == 0:
        return None
    if len(points) > MAX_POINTS:
        raise ValueError(f"points must hold at most {MAX_POINTS} handles, got {len(points)}")
    values = np.full((len(points), 4), np.nan)
    for k, pair in enumerate(points):  # at most MAX_POINTS: not a hot loop
        try:
            (x, y), (tx, ty) = pair
            values[k] = [float(x), float(y), np.nan if tx is None else float(tx),
                         np.nan if ty is None else float(ty)]
            if tx is None and ty is None:
                raise ValueError("both target coordinates are None")
            if any(v is not None and not math.isfinite(float(v)) for v in (x, y, tx, ty)):
                raise ValueError("a coordinate is not finite")
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"points[{k}] must be ((x, y), (x', y')) with finite numbers and at most one "
                f"target coordinate None, got {pair!r} ({error})") from None
    values += 0.5  # pixel centres -> area coordinates
    for (width, height), (first, name) in ((source_size, (0, "input")),
                                           (out_size, (2, "output"))):
        x, y = values[:, first], values[:, first + 1]
        outside = (x < 0) | (x > width) | (y < 0) | (y > height)
        if outside.any():
            k = int(np.flatnonzero(outside)[0])
            raise ValueError(
                f"points[{k}] lies outside the {name} ({width} x {height}, pixel positions "
                f"from -0.5 to size - 0.5): {points[k]!r}")
    # The border slides along the output's sides: a point on it must stay on its side.
    for axis, (length, out_length) in enumerate(zip(source_size, out_size, strict=True)):
        source, target = values[:, axis], values[:, 2 + axis]
        for side, goal in ((0.0, 0.0), (float(length), float(out_length))):
            leaves = (source == side) & ~np.isnan(target) & (target != goal)
            if leaves.any():
                k = int(np.flatnonzero(leaves)[0])
                raise ValueError(
                    f"points[{k}] lies on the input's border, so its target must stay on "
                    f"that side of the output ({'xy'[axis]}' = {goal - 0.5:g}) or be None: "
                    f"{points[k]!r}")
    return Handles(sources=values[:, 0] + 1j * values[:, 1], target_x=values[:, 2],
                   target_y=values[:, 3])


def handle_constraints(grid: Mesh, handles: Handles, coordinates: str) -> Constraints:
    """Point constraints of the handles: complex rows where both target coordinates are
    given, real row constraints (one axis) where one is None.

    Raises
    ------
    ValueError
        Naming ``points``, if two handles lie in one face (they would fight over its
        shape; the rows may also be dependent).
    """
    face = locate(grid, handles.sources)
    shared = np.flatnonzero(np.bincount(face, minlength=grid.faces.shape[0]) > 1)
    if shared.size:
        index = np.flatnonzero(face == shared[0])[:2]
        raise ValueError(
            f"points[{index[0]}] and points[{index[1]}] lie in one mesh face; move them "
            f"apart by at least a cell ({grid.edge:.3g} px)")
    both = ~np.isnan(handles.target_x) & ~np.isnan(handles.target_y)
    full = point_constraints(
        grid, handles.sources[both],
        handles.target_x[both] + 1j * handles.target_y[both], coordinates)
    one = ~both
    if not one.any():
        return full
    rows = point_constraints(grid, handles.sources[one], handles.sources[one], coordinates)
    axes = np.isnan(handles.target_x[one]).astype(np.intp)  # 0: x given, 1: y given
    values = np.where(axes == 0, handles.target_x[one], handles.target_y[one])
    count = grid.vertices.shape[0]
    nothing = np.zeros(0, np.complex128)
    axis = Constraints(
        sp.csr_matrix((0, count), dtype=np.complex128), nothing, nothing,
        np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0), nothing,
        row_operator=rows.operator.real, row_axes=axes, row_values=values,
        row_points=handles.sources[one],
    )
    return combine_constraints(full, axis)
