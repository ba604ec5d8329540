"""Render a deformed mesh: output pixels -> source positions -> sampled image.

Conventions. Points are complex ``x + iy`` in pixel units, x to the right, y down. Pixel
``(row r, column c)`` of an image has its centre at ``x = c, y = r``, in the source image
as in the output, which is also what :func:`cv2.remap` means by a map value. The mesh's
vertices live in source pixel coordinates, the deformed vertices in output pixel
coordinates.

For every output pixel centre ``w`` the renderer finds the deformed face holding it and
inverts that face's barycentric map (source = the mesh's face, target = its deformed
face; :func:`retarget.invert.invert_barycentric`), which gives the source position to
sample with :func:`cv2.remap`.

Two engines.

Compiled (``triangulated``, ``wachspress``, ``mean_value``, ``laplace``: the families of the
pipeline). :mod:`retarget._raster` (numba, parallel over faces) rasterises every deformed
face over its bounding box clipped to the output and inverts the face's map at every
covered pixel centre: Newton with the exact Jacobian, started from the neighbouring
pixel's solution (coherence), stopped at ``|f(z) - w| <= tol``; ``triangulated`` by the
exact affine inverse of the fan triangle. That is ``"exact"``, and ``"fast"`` for all but
``mean_value`` (the affine inverse of ``triangulated`` is cheap; the Wachspress and
Laplace maps of distorted faces have nearby poles and spurious preimages, on which a
lattice was seen to converge). ``"fast"`` for ``mean_value`` (the pipeline's default)
inverts each face's map only on a lattice every ``lattice_step`` output pixels (aligned to
the pixel grid, per face, so no interpolation crosses a deformed edge, where the inverse
has kinks), with its exact derivatives, and fills the face's pixels from a
quadratic-corrected bilinear interpolant of that lattice; lattice cells whose
a-posteriori error estimate exceeds :data:`REFINE_TOLERANCE` source pixels, that hold a
vertex of the face, or that have a non-converged corner are inverted pixel by pixel, and
strongly non-affine or non-convex faces entirely so (:mod:`retarget._raster`). The
covered pixel set is the same in both modes. The kernel compiles on the first call of a
process without a disk cache (about 20 s, once per machine: ``cache=True``); importing
this module does not compile or even import numba, and :func:`warm_up` compiles ahead (a
service calls it at startup).

NumPy (``mls``, ``gordon_wixom``, ``improved_gordon_wixom``, ``harmonic``: their
coordinates have no scalar closed form). Locating: the deformed faces are rasterised on a
lattice of points by enumerating the lattice points in each face's bounding box
(vectorised over all faces at once, in chunks). Accuracy:

``"exact"``
    Locate and invert at every output pixel.
``"fast"`` (default)
    Locate and invert on a lattice every ``lattice_step`` output pixels, padded by one
    lattice point beyond the output (the last pixel strictly inside the last cell), and
    upsample the lattice map bilinearly with :func:`cv2.resize` (exact arithmetic for an
    integer factor, unlike the 1/32-pixel fixed point of :func:`cv2.warpAffine`). Lattice
    points outside every face (the padding ring, holes) are extrapolated linearly from the
    nearest inverted lattice point with the exact Jacobian of the inverse there. The inverse
    is smooth inside a face but has a kink across every deformed edge (the barycentric maps
    of neighbouring faces have different derivatives there; even a uniform squeeze gives
    kinks of a few hundredths, a retarget solve more), which bilinear interpolation smears,
    and on a face distorted near a fold it is far from bilinear inside the face too. So
    every lattice cell is checked: the exact inverse at its centre (started from the
    bilinear value) is compared with the bilinear value, and where they differ by more than
    :data:`REFINE_TOLERANCE`, where a corner or the centre is uncovered, or where the check
    did not converge, every pixel of the cell is located (pixel-centre test) and inverted
    exactly, started from the bilinear value.

The pixel-centre test is the same in both engines (bit for bit): a crossing-number test
in which every edge's crossing is computed from its endpoints in a canonical order (lower
to upper endpoint in y, ties by x) with the half-open rule ``ylow <= y < yhigh``,
``x < crossing``, so a point on an edge shared by two faces lands in exactly one of them,
and non-convex (but positively oriented) faces are handled.

Coverage and defects. Output pixels that no (non-flipped) deformed face covers (by the
pixel-centre test; in the numpy ``"fast"`` mode only cells with an uncovered corner or
centre can hold such pixels, and those cells are always refined) are filled from the
nearest covered pixel and counted. Deformed faces with non-positive signed area
(fold-overs) are not rendered, their indices are reported and a :class:`RuntimeWarning`
is issued. Points where the inversion did not converge are counted. A pixel's source is
taken only inside its face's source polygon (a face's formula solved past the face is
not the warp there; Newton is seeded over the face again when it left it:
:mod:`retarget._raster`, :func:`retarget.invert.preimages_inside`); a point whose face
has no preimage for it there is left to another face claiming it, or filled (and counted)
as uncovered.

Threads. ``render`` sets :func:`cv2.setNumThreads` and, for the compiled engine,
:func:`numba.set_num_threads` (thread-local in numba) to ``threads`` for its duration (all
cores by default, for a single render; a service running one render per worker process
or thread should pass ``threads=1``) and restores the previous values.
"""

from __future__ import annotations

import itertools
import os
import warnings
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from retarget._validate import check_integer, is_integer
from retarget.coordinates import FAMILIES, edges_cross, signed_area
from retarget.images import check_image
from retarget.invert import (
    _coordinates,
    _newton,
    preimages_inside,
    reverse_map,
)
from retarget.mesh import Mesh

__all__ = [
    "ACCURACIES",
    "COMPILED_FAMILIES",
    "INTERPOLATIONS",
    "RenderResult",
    "draw_mesh",
    "render",
    "warm_up",
]

INTERPOLATIONS: dict[str, int] = {
    "nearest": cv2.INTER_NEAREST,
    "bilinear": cv2.INTER_LINEAR,
    "bicubic": cv2.INTER_CUBIC,
}
ACCURACIES: tuple[str, ...] = ("fast", "exact")
#: Families rendered by the compiled engine (:mod:`retarget._raster`).
COMPILED_FAMILIES: tuple[str, ...] = ("triangulated", "wachspress", "mean_value", "laplace")
#: Default inversion tolerance of ``"fast"`` and ``"exact"`` (output pixels).
FAST_TOLERANCE = 1e-3
EXACT_TOLERANCE = 1e-6

#: Candidate (point, face) pairs tested per chunk by the rasteriser (bounds memory).
LOCATE_CHUNK = 1 << 21
#: Lattice points extrapolated farther than this many lattice steps take the nearest value.
EXTRAPOLATION_STEPS = 2.0
#: A lattice cell is inverted pixel by pixel when bilinear misses the exact inverse at its
#: centre by more than this (numpy engine, output pixels), or when its error estimate
#: exceeds it (compiled engine, source pixels).
REFINE_TOLERANCE = 0.01
#: Uncovered pixels whose nearest covered pixel is at most this far are filled by a search
#: of the offsets in order of distance (:func:`_nearest_covered`); the others tile by
#: tile, in windows of the tile padded by its size, when they fall in at most HOLE_WINDOWS
#: tiles.
HOLE_RADIUS = 4
HOLE_TILE = 32
HOLE_WINDOWS = 64


@dataclass(frozen=True, eq=False)
class RenderResult:
    """Output of :func:`render`.

    Attributes
    ----------
    image : (rows, cols[, channels]) array
        The rendered image, the dtype and channels of the input.
    source_map : (rows, cols, 2) float32 array
        Source position ``(x, y)`` sampled for each output pixel.
    uncovered_pixels : int
        Output pixels no deformed face covers (filled from the nearest covered pixel).
    flipped_faces : (k,) int array
        Faces whose deformed polygon has non-positive signed area (not rendered).
    inverted_points : int
        Points the inverter was run on: every covered pixel (``"exact"``, and the
        compiled ``"fast"`` but for ``mean_value``), or the lattice points plus the pixels
        inverted one by one (``"fast"``; the numpy engine's cell-centre checks not
        counted).
    not_converged : int
        Of those, the ones that did not reach ``tol`` or found no preimage inside their
        face (then not written by it).
    mean_iterations, max_iterations : float, int
        Newton steps per inverted point (0 for ``triangulated`` in the compiled engine:
        the affine inverse is exact).
    overlapping_faces : (m,) int array
        Faces of positive signed area that may overlap others: a fold the signed area
        does not show (the face intersects itself, or the faces around one of its
        vertices wind twice), and the faces whose bounding boxes meet a face whose edges
        cross. They are rendered, after the rest: where two faces claim a pixel the
        later one takes it, the same in every run.
    """

    image: NDArray
    source_map: NDArray[np.float32]
    uncovered_pixels: int
    flipped_faces: NDArray[np.intp]
    inverted_points: int
    not_converged: int
    mean_iterations: float
    max_iterations: int
    overlapping_faces: NDArray[np.intp] = field(
        default_factory=lambda: np.zeros(0, dtype=np.intp))


def render(
    image: ArrayLike,
    mesh: Mesh,
    deformed: ArrayLike,
    output_shape: tuple[int, int],
    coordinates: str = "mean_value",
    *,
    interpolation: str = "bilinear",
    accuracy: str = "fast",
    lattice_step: int = 5,
    tol: float | None = None,
    max_iter: int = 50,
    threads: int | None = None,
) -> RenderResult:
    """Render ``image`` warped by the deformation of ``mesh`` onto ``deformed``.

    Parameters
    ----------
    image : (H, W), (H, W, 1), (H, W, 3) or (H, W, 4) array of uint8, uint16 or float32
        Source image, gray, RGB or RGBA (alpha is warped like any channel), finite
        (:mod:`retarget.images`); pixel ``(r, c)`` is the point ``c + i r`` of the mesh's
        plane.
    mesh : Mesh
        Source mesh, vertices in source pixel coordinates.
    deformed : (V,) complex array
        Deformed vertex positions in output pixel coordinates.
    output_shape : (rows, cols)
        Size of the output image.
    coordinates : str
        Barycentric family of the map inside each face (as for the energy).
    interpolation : {"bilinear", "nearest", "bicubic"}
        How :func:`cv2.remap` samples the source.
    accuracy : {"fast", "exact"}
        Invert on a lattice and interpolate with error control, or invert at every
        pixel (module notes); also the default tolerance.
    lattice_step : int
        Lattice spacing of ``"fast"``, in output pixels, 2..64 (of the compiled
        families only ``mean_value`` uses it). The default 5 measured fastest on a 1 MP
        retarget warp (steps 4 and 6 took 8% and 2% longer) with the same accuracy
        (largest fast - exact deviation 0.021 px, against 0.027 px at step 4). A face
        squeezed along an axis so that its inverse stretches more than 1.5x along it gets
        a smaller step along that axis, down to 2
        (:func:`retarget._raster._face_step`).
    tol : float, optional
        Inversion tolerance ``|f(z) - w|`` in output pixels; default
        :data:`FAST_TOLERANCE` for ``"fast"``, :data:`EXACT_TOLERANCE` for ``"exact"``
        (:func:`cv2.remap` itself rounds source positions to 1/32 pixel).
    max_iter : int
        Newton steps per point.
    threads : int, optional
        OpenCV and numba threads during the call; all cores by default. A service that
        renders in several workers at once passes ``threads=1``.

    Returns
    -------
    result : RenderResult

    Raises
    ------
    ValueError
        Naming the parameter: ``image`` (shape, dtype, NaN), ``mesh``, ``deformed`` (not
        finite, or not one position per mesh vertex), ``output_shape``,
        ``coordinates``, ``interpolation``, ``accuracy``, ``lattice_step``, ``tol``,
        ``max_iter``, ``threads``.
    """
    return _render_checked(
        image, mesh, deformed, output_shape, coordinates, interpolation, accuracy,
        lattice_step, tol, max_iter, threads, engine="auto",
    )


def warm_up() -> float:
    """Compile (or load from the disk cache) the package's numba kernels with tiny calls:
    the compiled engine and the fine-grained saliency of :mod:`retarget.importance`.

    A service calls it once at startup so no request pays the JIT cost.

    Returns
    -------
    seconds : float
        Wall time taken (about 20 s when compiling, ~0.1 s from the cache).
    """
    import time

    from retarget.mesh import regular_mesh

    start = time.perf_counter()
    mesh = regular_mesh("hexagon", 12.0, 10.0, 4.0)
    image = np.zeros((10, 12), dtype=np.uint8)
    deformed = mesh.vertices * 0.9
    for family in ("mean_value", "triangulated"):  # one kernel (compiled); both code paths
        render(image, mesh, deformed, (9, 11), family, lattice_step=4, threads=1)
    from retarget.importance import fine_grained_saliency

    fine_grained_saliency(image)
    return time.perf_counter() - start


def _render_checked(
    image: ArrayLike,
    mesh: Mesh,
    deformed: ArrayLike,
    output_shape: tuple[int, int],
    coordinates: str,
    interpolation: str,
    accuracy: str,
    lattice_step: int,
    tol: float | None,
    max_iter: int,
    threads: int | None,
    *,
    engine: str,
) -> RenderResult:
    """:func:`render` with the engine chosen: ``"auto"``, ``"compiled"`` or ``"numpy"``."""
    # 1 x 1 is a valid source; a (rows, cols, 1) image keeps its channel axis.
    source = np.ascontiguousarray(check_image(image, min_size=1, squeeze=False))
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be a retarget.mesh.Mesh, got {type(mesh).__name__}")
    moved = _check_deformed(deformed, mesh)
    rows, cols = _check_shape(output_shape)
    if coordinates not in FAMILIES:
        raise ValueError(f"coordinates must be one of {FAMILIES}, got {coordinates!r}")
    _check_sampling(interpolation, accuracy)
    lattice_step = check_integer(lattice_step, "lattice_step", minimum=2, maximum=64)
    if tol is None:
        tol = FAST_TOLERANCE if accuracy == "fast" else EXACT_TOLERANCE
    if not (
        isinstance(tol, int | float | np.floating)
        and not isinstance(tol, bool)
        and np.isfinite(tol)
        and tol > 0
    ):
        raise ValueError(f"tol must be a positive finite number, got {tol!r}")
    max_iter = check_integer(max_iter, "max_iter")
    threads = check_integer(threads, "threads", optional=True)
    if engine == "auto":
        engine = "compiled" if coordinates in COMPILED_FAMILIES else "numpy"
    if engine == "compiled" and coordinates not in COMPILED_FAMILIES:
        raise ValueError(f"the compiled engine renders {COMPILED_FAMILIES}, not {coordinates!r}")

    count = threads if threads is not None else (os.cpu_count() or 1)
    previous_threads = cv2.getNumThreads()
    cv2.setNumThreads(count)
    try:
        if engine == "compiled":
            return _render_compiled(
                source, mesh, moved, rows, cols, coordinates, INTERPOLATIONS[interpolation],
                float(tol), max_iter, lattice_step if accuracy == "fast" else 0, count,
            )
        return _render(
            source, mesh, moved, rows, cols, coordinates, INTERPOLATIONS[interpolation],
            accuracy, lattice_step, float(tol), max_iter,
        )
    finally:
        cv2.setNumThreads(previous_threads)


def draw_mesh(
    image: ArrayLike,
    vertices: ArrayLike,
    faces: ArrayLike,
    *,
    color: tuple[float, ...] | float | None = None,
    thickness: int = 1,
) -> NDArray:
    """Draw the edges of a mesh over a copy of an image (for debugging and figures).

    Parameters
    ----------
    image : (H, W), (H, W, 1), (H, W, 3) or (H, W, 4) array of uint8, uint16 or float32
    vertices : (V,) complex array
        Vertex positions in the image's pixel coordinates (``x + iy``, y down).
    faces : (F, n) int array
        Vertex indices of each polygon.
    color : float or tuple, optional
        Line colour per channel; by default red (RGB order) at the dtype's full scale
        (white for gray), opaque for RGBA.
    thickness : int
        Line width in pixels.

    Returns
    -------
    drawn : array
        Same shape and dtype as ``image``; all polygons drawn in one
        :func:`cv2.polylines` call, anti-aliased for uint8.
    """
    canvas = check_image(image, min_size=1, squeeze=False).copy()
    points = np.asarray(vertices)
    if not np.issubdtype(points.dtype, np.number) or points.ndim != 1:
        raise ValueError("vertices must be a one-dimensional complex array")
    points = points.astype(np.complex128)
    if not np.all(np.isfinite(points)):
        raise ValueError("vertices must be finite")
    polygons = np.asarray(faces)
    if (
        polygons.ndim != 2
        or polygons.shape[1] < 3
        or not np.issubdtype(polygons.dtype, np.integer)
        or (polygons.size and (polygons.min() < 0 or polygons.max() >= points.size))
    ):
        raise ValueError("faces must be an (F, n) int array of vertex indices, n >= 3")
    thickness = check_integer(thickness, "thickness")
    full = 1.0 if canvas.dtype == np.float32 else float(np.iinfo(canvas.dtype).max)
    channels = 1 if canvas.ndim == 2 else canvas.shape[2]
    if color is None:
        color = (full,) if channels == 1 else (full, 0.0, 0.0, full)[:channels]
    colour = tuple(float(c) for c in np.atleast_1d(np.asarray(color, dtype=float)))
    shift = 4
    corners = points[polygons] * (1 << shift)
    pts = np.stack([corners.real, corners.imag], axis=-1)
    pts = np.clip(np.round(pts), -(2**30), 2**30).astype(np.int32)
    line = cv2.LINE_AA if canvas.dtype == np.uint8 else cv2.LINE_8
    cv2.polylines(canvas, list(pts), True, colour, thickness, line, shift)
    return canvas


# ---------------------------------------------------------------------------- pipeline


def _flipped_faces(targets: NDArray[np.complex128]) -> tuple[NDArray[np.intp], NDArray]:
    """Faces with non-positive signed area (warned about) and the usable mask."""
    usable = signed_area(targets) > 0
    flipped = np.flatnonzero(~usable)
    if flipped.size:
        warnings.warn(
            f"{flipped.size} deformed faces have non-positive signed area (fold-over) and "
            "are not rendered; see RenderResult.flipped_faces",
            RuntimeWarning,
            stacklevel=5,
        )
    return flipped, usable


#: Angle sums (radians) farther than this from their regular values mark a face that
#: may overlap others (:func:`_overlap_suspects`).
ANGLE_SUM_TOLERANCE = 1e-6


def _overlap_suspects(
    faces: NDArray[np.intp], source: NDArray[np.complex128], targets: NDArray[np.complex128]
) -> NDArray[np.bool_]:
    """Deformed faces that may overlap another: (F,) bool.

    A mesh of positively oriented simple faces whose interior vertices keep an angle sum
    of 2 pi is locally injective, so only these can overlap: a face whose interior angles
    do not sum to ``(n - 2) pi`` (self-intersecting, or flipped), every face around an
    interior vertex (one whose source angle sum is 2 pi) whose deformed angle sum is not
    2 pi (the faces around it wind twice), and a face whose edges cross although its
    angles sum to ``(n - 2) pi`` (a hexagon squeezed on a 1 MP warp crossed two edges so,
    and overlapped both neighbours of its crossing), with every face whose deformed
    bounding box meets that face's. Angles are taken in [0, 2 pi).
    """
    sides = targets.shape[1]

    def corner_angles(polygons: NDArray[np.complex128]) -> NDArray[np.float64]:
        before = np.roll(polygons, 1, axis=1) - polygons
        after = np.roll(polygons, -1, axis=1) - polygons
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.mod(np.angle(before / after), 2 * np.pi)

    angles = corner_angles(targets)
    bad = np.abs(angles.sum(axis=1) - (sides - 2) * np.pi) > ANGLE_SUM_TOLERANCE
    bad |= ~np.isfinite(angles).all(axis=1)
    count = int(faces.max()) + 1
    at_vertex = np.bincount(faces.ravel(), weights=np.nan_to_num(angles).ravel(),
                            minlength=count)
    regular = np.bincount(faces.ravel(), weights=corner_angles(source).ravel(),
                          minlength=count)
    interior = np.abs(regular - 2 * np.pi) <= ANGLE_SUM_TOLERANCE
    winding = interior & (np.abs(at_vertex - 2 * np.pi) > ANGLE_SUM_TOLERANCE)
    crossed = edges_cross(targets)
    return bad | winding[faces].any(axis=1) | _boxes_meet(targets, crossed)


def _boxes_meet(polygons: NDArray[np.complex128], chosen: NDArray[np.bool_]
                ) -> NDArray[np.bool_]:
    """Polygons whose bounding box meets that of a chosen one (the chosen included)."""
    if not chosen.any():
        return chosen
    x, y = polygons.real, polygons.imag
    x0, x1, y0, y1 = x.min(axis=1), x.max(axis=1), y.min(axis=1), y.max(axis=1)
    index = np.flatnonzero(chosen)  # a handful: (F, k) is small
    return ((x0[:, None] <= x1[index]) & (x0[index] <= x1[:, None])
            & (y0[:, None] <= y1[index]) & (y0[index] <= y1[:, None])).any(axis=1)


def _disjoint_groups(
    targets: NDArray[np.complex128], chosen: NDArray[np.bool_]
) -> list[NDArray[np.bool_]]:
    """The chosen faces split into groups whose deformed bounding boxes are pairwise
    disjoint, greedily in face order: a list of (F,) masks (none if nothing is chosen).
    Only the few faces that may overlap others are chosen, so the loop over them is short.
    """
    index = np.flatnonzero(chosen)
    if index.size == 0:
        return []
    x, y = targets[index].real, targets[index].imag
    x0, x1, y0, y1 = x.min(axis=1), x.max(axis=1), y.min(axis=1), y.max(axis=1)
    meets = ((x0[:, None] <= x1[None, :]) & (x0[None, :] <= x1[:, None])
             & (y0[:, None] <= y1[None, :]) & (y0[None, :] <= y1[:, None]))
    group = np.full(index.size, -1)
    for i in range(index.size):
        taken = np.zeros(index.size + 1, dtype=bool)
        taken[group[meets[i] & (group >= 0)]] = True
        group[i] = int(np.argmin(taken))
    masks = []
    for g in range(int(group.max()) + 1):
        mask = np.zeros(chosen.shape, dtype=bool)
        mask[index[group == g]] = True
        masks.append(mask)
    return masks


def _render_compiled(
    image: NDArray,
    mesh: Mesh,
    deformed: NDArray[np.complex128],
    rows: int,
    cols: int,
    coordinates: str,
    interpolation: int,
    tol: float,
    max_iter: int,
    step: int,
    threads: int,
) -> RenderResult:
    """The compiled engine: :func:`retarget._raster.render_faces`, then one remap."""
    import numba

    from retarget import _raster

    faces = np.asarray(mesh.faces, dtype=np.intp)
    source = np.asarray(mesh.vertices, dtype=np.complex128)[faces]
    targets = deformed[faces]
    flipped, usable = _flipped_faces(targets)
    source_map = np.empty((rows, cols, 2), dtype=np.float32)
    covered = np.zeros((rows, cols), dtype=np.uint8)
    stats = np.zeros((faces.shape[0], 4), dtype=np.int64)
    # Faces that may overlap others are rendered after the rest, in groups of faces whose
    # bounding boxes are disjoint: a pixel two faces claim goes to the later group, the
    # same in every run (within one parallel pass the winner would depend on the
    # threads' timing). Pass 0: not rendered; 1: the rest; 2, 3, ...: the groups.
    overlapping = usable & _overlap_suspects(faces, source, targets)
    passes = np.where(usable & ~overlapping, 1, 0)
    for group, chosen in enumerate(_disjoint_groups(targets, overlapping), start=2):
        passes[chosen] = group
    arrays = (np.ascontiguousarray(source.real), np.ascontiguousarray(source.imag),
              np.ascontiguousarray(targets.real), np.ascontiguousarray(targets.imag))
    previous = numba.get_num_threads()
    workers = max(1, min(threads, numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(workers)
    try:
        _raster.render_faces(
            *arrays, passes, _raster.FAMILY_CODES[coordinates], tol, max_iter, step,
            REFINE_TOLERANCE, source_map, covered, stats, workers,
        )
    finally:
        numba.set_num_threads(previous)
    inside = covered.view(bool)
    uncovered = rows * cols - int(np.count_nonzero(inside))
    if uncovered == rows * cols:
        source_map[:] = 0.0
    elif uncovered:
        _fill_nearest_map(source_map, inside)
    output = cv2.remap(
        image, source_map, None, interpolation, borderMode=cv2.BORDER_REPLICATE
    )
    if image.ndim == 3 and output.ndim == 2:
        output = output[..., None]
    inverted = int(stats[:, 0].sum())
    return RenderResult(
        image=output,
        source_map=source_map,
        uncovered_pixels=uncovered,
        flipped_faces=flipped,
        inverted_points=inverted,
        not_converged=int(stats[:, 3].sum()),
        mean_iterations=float(stats[:, 1].sum() / inverted) if inverted else 0.0,
        max_iterations=int(stats[:, 2].max()) if inverted else 0,
        overlapping_faces=np.flatnonzero(overlapping),
    )


def _render(
    image: NDArray,
    mesh: Mesh,
    deformed: NDArray[np.complex128],
    rows: int,
    cols: int,
    coordinates: str,
    interpolation: int,
    accuracy: str,
    step: int,
    tol: float,
    max_iter: int,
) -> RenderResult:
    faces = np.asarray(mesh.faces, dtype=np.intp)
    source_vertices = np.asarray(mesh.vertices, dtype=np.complex128)
    targets = deformed[faces]
    flipped, usable = _flipped_faces(targets)
    usable = np.flatnonzero(usable)
    if accuracy == "exact":
        x0 = y0 = 0.0
        step = 1
        nx, ny = cols, rows
    else:
        pad = step // 2
        x0 = y0 = 0.5 * step - 0.5 - pad
        # The last pixel strictly inside the last cell: when it fell on the last lattice
        # line (odd steps, (cols - 1) a multiple of step), it was in no cell, never
        # refined, and interpolated along that line only (up to 7 px off at the border).
        nx = int(np.floor((cols - 1 - x0) / step)) + 2
        ny = int(np.floor((rows - 1 - y0) / step)) + 2
    labels = _locate_on_lattice(targets[usable], x0, y0, step, nx, ny)
    inside = np.flatnonzero(labels >= 0)
    face = usable[labels.ravel()[inside]]
    w = (x0 + step * (inside % nx)) + 1j * (y0 + step * (inside // nx))
    lattice = np.full(ny * nx, np.nan + 0j)
    iterations = np.zeros(0, dtype=np.intp)
    not_converged = 0
    inverted = int(inside.size)
    if inside.size:
        src = source_vertices[faces[face]]
        tgt = targets[face]
        start = reverse_map(src, tgt, w, coordinates)
        result = _newton(src, tgt, w, coordinates, start, tol, max_iter)
        points, converged, within = preimages_inside(src, tgt, w, coordinates, result, tol,
                                                     max_iter)
        lattice[inside] = points
        iterations = result.iterations
        not_converged = int(np.count_nonzero(~converged | ~within))
        # A point whose face has no preimage for it inside: as if no face held it.
        np.put(labels, inside[~within], -1)
        lattice[inside[~within]] = np.nan
    covered = labels >= 0
    if accuracy == "exact":
        source_map = np.empty((rows, cols, 2), dtype=np.float32)
        values = lattice.reshape(rows, cols)
        if inside.size:
            _fill_nearest(values, covered)
        else:
            values[:] = 0.0
        source_map[..., 0] = values.real
        source_map[..., 1] = values.imag
        uncovered = int(np.count_nonzero(~covered))
    else:
        values = lattice.reshape(ny, nx)
        if inside.size and not np.all(covered):
            _extrapolate(values, covered, x0, y0, step, source_vertices, faces, targets,
                         labels, usable, coordinates)
        elif not inside.size:
            values[:] = 0.0
        coarse = np.stack([values.real, values.imag], axis=-1).astype(np.float32)
        fine = cv2.resize(coarse, (nx * step, ny * step), interpolation=cv2.INTER_LINEAR)
        pad = step // 2
        source_map = fine[pad : pad + rows, pad : pad + cols]
        rough = _rough_cells(
            labels, values, x0, y0, step, source_vertices, faces, targets, usable,
            coordinates, tol, max_iter,
        )
        pixels, pixel_face = _locate_in_cells(
            targets[usable], x0, y0, step, rough, rows, cols
        )
        hit = pixel_face >= 0
        uncovered = int(np.count_nonzero(~hit))
        if np.any(hit):
            idx, face_r = pixels[hit], usable[pixel_face[hit]]
            w_r = (idx % cols) + 1j * (idx // cols)
            start = source_map[idx // cols, idx % cols]
            start = start[:, 0].astype(np.float64) + 1j * start[:, 1]
            src_r, tgt_r = source_vertices[faces[face_r]], targets[face_r]
            result = _newton(src_r, tgt_r, w_r, coordinates, start, tol, max_iter)
            points, converged, within = preimages_inside(
                src_r, tgt_r, w_r, coordinates, result, tol, max_iter)
            source_map[idx // cols, idx % cols, 0] = points.real
            source_map[idx // cols, idx % cols, 1] = points.imag
            iterations = np.concatenate([iterations, result.iterations])
            inverted += int(idx.size)
            not_converged += int(np.count_nonzero(~converged | ~within))
            # A pixel whose face has no preimage for it inside is filled as uncovered.
            lost = np.flatnonzero(hit)[~within]
            hit[lost] = False
            uncovered += int(lost.size)
        if uncovered:
            source_map = np.ascontiguousarray(source_map)
            mask = np.ones((rows, cols), dtype=bool)
            mask.ravel()[pixels[~hit]] = False
            _fill_nearest_map(source_map, mask)
    output = cv2.remap(
        image, source_map, None, interpolation, borderMode=cv2.BORDER_REPLICATE
    )
    if image.ndim == 3 and output.ndim == 2:  # cv2 drops a single channel axis
        output = output[..., None]
    return RenderResult(
        image=output,
        source_map=source_map,
        uncovered_pixels=uncovered,
        flipped_faces=flipped,
        inverted_points=inverted,
        not_converged=not_converged,
        mean_iterations=float(iterations.mean()) if iterations.size else 0.0,
        max_iterations=int(iterations.max()) if iterations.size else 0,
        overlapping_faces=np.flatnonzero(
            (signed_area(targets) > 0) & _overlap_suspects(faces, source_vertices[faces],
                                                            targets)),
    )


def _locate_on_lattice(
    polygons: NDArray[np.complex128], x0: float, y0: float, step: float, nx: int, ny: int
) -> NDArray[np.int32]:
    """Index of the polygon holding each lattice point ``x0 + step i + 1j (y0 + step j)``.

    Returns
    -------
    labels : (ny, nx) int32 array
        Row of ``polygons`` holding the point, -1 where none does. Where polygons
        overlap (only after a fold-over) the last one wins.
    """
    labels = np.full(ny * nx, -1, dtype=np.int32)
    count = polygons.shape[0]
    if count == 0:
        return labels.reshape(ny, nx)
    gx = (polygons.real - x0) / step
    gy = (polygons.imag - y0) / step
    i0 = np.clip(np.ceil(gx.min(axis=1)), 0, nx).astype(np.int64)
    i1 = np.clip(np.floor(gx.max(axis=1)), -1, nx - 1).astype(np.int64)
    j0 = np.clip(np.ceil(gy.min(axis=1)), 0, ny).astype(np.int64)
    j1 = np.clip(np.floor(gy.max(axis=1)), -1, ny - 1).astype(np.int64)
    width = np.maximum(i1 - i0 + 1, 0)
    height = np.maximum(j1 - j0 + 1, 0)
    candidates = width * height
    ends = np.cumsum(candidates)
    # Chunks of whole faces with about LOCATE_CHUNK candidates each.
    cuts = np.searchsorted(ends, np.arange(LOCATE_CHUNK, ends[-1], LOCATE_CHUNK))
    bounds = np.unique(np.concatenate([[0], cuts + 1, [count]]))
    for lo, hi in itertools.pairwise(bounds):
        chunk = np.arange(lo, hi)
        sizes = candidates[chunk]
        total = int(sizes.sum())
        if total == 0:
            continue
        owner = np.repeat(chunk, sizes)
        first = np.repeat(np.cumsum(sizes) - sizes, sizes)
        local = np.arange(total) - first
        span = width[owner]
        ii = i0[owner] + local % span
        jj = j0[owner] + local // span
        px = x0 + step * ii
        py = y0 + step * jj
        hit = _inside_polygons(polygons, owner, px, py)
        labels[(jj * nx + ii)[hit]] = owner[hit]
    return labels.reshape(ny, nx)


def _inside_polygons(
    polygons: NDArray[np.complex128],
    owner: NDArray[np.int64],
    px: NDArray[np.float64],
    py: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """Crossing-number test of points against their own polygon ``polygons[owner]``.

    Each edge is taken from its lower to its upper endpoint (in y, ties by x), so the
    two faces sharing an edge compute the identical crossing abscissa, and the
    half-open rule ``ylow <= py < yhigh``, ``px < crossing`` puts a point on the edge in
    exactly one of them.
    """
    n = polygons.shape[1]
    parity = np.zeros(px.shape, dtype=bool)
    for k in range(n):  # a loop over the n sides of a polygon, vectorised over points
        a = polygons[:, k]
        b = polygons[:, (k + 1) % n]
        swap = (a.imag > b.imag) | ((a.imag == b.imag) & (a.real > b.real))
        low = np.where(swap, b, a)
        high = np.where(swap, a, b)
        lx, ly, hx, hy = low.real, low.imag, high.real, high.imag
        dy = hy - ly
        slope = np.divide(hx - lx, dy, out=np.zeros_like(dy), where=dy != 0)
        ly_p, hy_p = ly[owner], hy[owner]
        span = (py >= ly_p) & (py < hy_p)
        crossing = lx[owner] + (py - ly_p) * slope[owner]
        parity ^= span & (px < crossing)
    return parity


def _rough_cells(
    labels: NDArray[np.int32],
    values: NDArray[np.complex128],
    x0: float,
    y0: float,
    step: int,
    source_vertices: NDArray[np.complex128],
    faces: NDArray[np.intp],
    targets: NDArray[np.complex128],
    usable: NDArray[np.intp],
    coordinates: str,
    tol: float,
    max_iter: int,
) -> NDArray[np.bool_]:
    """Lattice cells where the bilinear upsample may miss the exact map by too much.

    A cell with an uncovered corner is rough. Every other cell is checked at its centre:
    rough if the centre is uncovered, its inversion did not converge, or the bilinear
    value there is more than :data:`REFINE_TOLERANCE` from the exact inverse. That holds
    cells inside one face too: the inverse is smooth there, but on a face distorted near
    a fold not close to bilinear (the cells of one convex face were taken as never rough
    before; on ten MLS and Gordon-Wixom warps of small photos at strong aspect changes
    checking them took the pixels off by more than 0.05 px from 902 to 84, for no
    measurable time).

    Returns
    -------
    rough : (ny - 1, nx - 1) bool array
    """
    c00, c01, c10, c11 = labels[:-1, :-1], labels[:-1, 1:], labels[1:, :-1], labels[1:, 1:]
    open_corner = (c00 < 0) | (c01 < 0) | (c10 < 0) | (c11 < 0)
    rough = open_corner.copy()
    check = ~open_corner
    if not np.any(check):
        return rough
    ny, nx = labels.shape
    centre_labels = _locate_on_lattice(
        targets[usable], x0 + step / 2, y0 + step / 2, step, nx - 1, ny - 1
    )
    cj, ci = np.nonzero(check)
    centre_face = centre_labels[cj, ci]
    rough[cj[centre_face < 0], ci[centre_face < 0]] = True
    keep = centre_face >= 0
    cj, ci, face = cj[keep], ci[keep], usable[centre_face[keep]]
    predicted = (
        values[cj, ci] + values[cj, ci + 1] + values[cj + 1, ci] + values[cj + 1, ci + 1]
    ) / 4
    w = (x0 + step * (ci + 0.5)) + 1j * (y0 + step * (cj + 0.5))
    result = _newton(
        source_vertices[faces[face]], targets[face], w, coordinates, predicted, tol, max_iter
    )
    bad = ~result.converged | (np.abs(result.points - predicted) > REFINE_TOLERANCE)
    rough[cj[bad], ci[bad]] = True
    return rough


def _locate_in_cells(
    polygons: NDArray[np.complex128],
    x0: float,
    y0: float,
    step: int,
    rough: NDArray[np.bool_],
    rows: int,
    cols: int,
) -> tuple[NDArray[np.int64], NDArray[np.int32]]:
    """Locate every output pixel of the rough cells (pixel-centre test).

    Cell ``(j, i)`` holds the pixels ``c = i step + k``, ``r = j step + l``,
    ``0 <= k, l < step``. Each polygon is tested against the pixels of the rough cells
    its bounding box meets.

    Returns
    -------
    pixels : (M,) int array
        Flat output index ``r * cols + c`` of every pixel of a rough cell.
    face : (M,) int32 array
        Row of ``polygons`` holding it, -1 if none.
    """
    ncy, ncx = rough.shape
    cj, ci = np.nonzero(rough)
    k = np.arange(step)
    pc = (ci[:, None, None] * step + k[None, None, :])
    pr = (cj[:, None, None] * step + k[None, :, None])
    pc, pr = np.broadcast_arrays(pc, pr)
    valid = (pc < cols) & (pr < rows)
    pixels = (pr * cols + pc)[valid]
    face = np.full(pixels.size, -1, dtype=np.int32)
    if pixels.size == 0 or polygons.shape[0] == 0:
        return pixels, face
    position = np.full(rows * cols, -1, dtype=np.int64)  # pixel -> index in `pixels`
    position[pixels] = np.arange(pixels.size)
    cell_of = np.full((ncy, ncx), False)
    cell_of[cj, ci] = True
    gx = (polygons.real - x0) / step
    gy = (polygons.imag - y0) / step
    i0 = np.clip(np.floor(gx.min(axis=1)), 0, ncx).astype(np.int64)
    i1 = np.clip(np.floor(gx.max(axis=1)), -1, ncx - 1).astype(np.int64)
    j0 = np.clip(np.floor(gy.min(axis=1)), 0, ncy).astype(np.int64)
    j1 = np.clip(np.floor(gy.max(axis=1)), -1, ncy - 1).astype(np.int64)
    width = np.maximum(i1 - i0 + 1, 0)
    sizes = width * np.maximum(j1 - j0 + 1, 0)
    owner = np.repeat(np.arange(polygons.shape[0]), sizes)
    local = np.arange(owner.size) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    pair_i = i0[owner] + local % width[owner]
    pair_j = j0[owner] + local // width[owner]
    keep = cell_of[pair_j, pair_i]
    owner, pair_i, pair_j = owner[keep], pair_i[keep], pair_j[keep]
    per_chunk = max(1, LOCATE_CHUNK // (step * step))
    for lo in range(0, owner.size, per_chunk):
        o = owner[lo : lo + per_chunk]
        c = (pair_i[lo : lo + per_chunk, None, None] * step + k[None, None, :])
        r = (pair_j[lo : lo + per_chunk, None, None] * step + k[None, :, None])
        c, r = np.broadcast_arrays(c, r)
        oo = np.broadcast_to(o[:, None, None], c.shape)
        ok = (c < cols) & (r < rows)
        c, r, oo = c[ok], r[ok], oo[ok]
        hit = _inside_polygons(polygons, oo, c.astype(np.float64), r.astype(np.float64))
        face[position[(r * cols + c)[hit]]] = oo[hit]
    return pixels, face


def _extrapolate(
    values: NDArray[np.complex128],
    covered: NDArray[np.bool_],
    x0: float,
    y0: float,
    step: int,
    source_vertices: NDArray[np.complex128],
    faces: NDArray[np.intp],
    targets: NDArray[np.complex128],
    labels: NDArray[np.int32],
    usable: NDArray[np.intp],
    coordinates: str,
) -> None:
    """Fill uncovered lattice points in place by first-order extrapolation.

    ``g(q) ~ g(p) + Dg(p) (q - p)`` from the nearest covered lattice point p, with the
    inverse's derivative ``dz = (conj(f_z) dw - f_zbar conj(dw)) / (|f_z|^2 - |f_zbar|^2)``
    from the exact Jacobian of the face's map at ``g(p)``. Beyond
    :data:`EXTRAPOLATION_STEPS` lattice steps the nearest value is taken as it is.
    """
    nx = covered.shape[1]
    holes, nearest = _nearest_covered(covered)
    flat = values.ravel()
    anchors, back = np.unique(nearest, return_inverse=True)
    face = usable[labels.ravel()[anchors]]
    z = flat[anchors]
    src = source_vertices[faces[face]]
    tgt = targets[face]
    _, dzbar = _coordinates(src, z, coordinates, derivatives=True)
    f_z = np.einsum("pj,pj->p", np.conj(dzbar), tgt)
    f_zbar = np.einsum("pj,pj->p", dzbar, tgt)
    jacobian = np.abs(f_z) ** 2 - np.abs(f_zbar) ** 2
    dw = (holes % nx - nearest % nx) * step + 1j * ((holes // nx - nearest // nx) * step)
    f_z, f_zbar, jacobian = f_z[back], f_zbar[back], jacobian[back]
    with np.errstate(divide="ignore", invalid="ignore"):
        dz = (np.conj(f_z) * dw - f_zbar * np.conj(dw)) / jacobian
    far = (np.abs(dw) > EXTRAPOLATION_STEPS * step) | ~np.isfinite(dz)
    dz[far] = 0.0
    flat[holes] = z[back] + dz


def _nearest_covered(covered: NDArray[np.bool_]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Flat indices of the pixels not ``covered`` and of the nearest covered pixel of each.

    A warp leaves a few holes, where overlapping cells leave a gap, mostly a pixel or two
    wide. Each hole first looks at the offsets within :data:`HOLE_RADIUS`, ring by ring
    (one squared length at a time, all holes at once): the first ring with a covered
    pixel holds a nearest one, since every shorter offset was looked at (2 holes on a 1 MP
    map: 0.12 ms in all, where the windows below took 1.0-1.5 ms). The holes left (none found
    that near) go to distance transforms: a transform of the whole map took 25 ms for 2
    holes (half the render at 16:9 -> 1:1), so the holes of each tile of
    :data:`HOLE_TILE` pixels are done in a window of the tile padded by as much; the answer
    is exact when every hole's nearest covered pixel is within the padding (anything
    outside the window is farther), which is checked. Otherwise, or with holes in more
    than :data:`HOLE_WINDOWS` tiles, the whole map is transformed.
    """
    rows, cols = covered.shape
    holes = np.flatnonzero(~covered.ravel())
    if holes.size in (0, covered.size):
        return holes, holes  # nothing to fill, or nothing to fill from: left as it is
    nearest = np.empty_like(holes)
    hole_r, hole_c = np.divmod(holes, cols)
    left = np.arange(holes.size)  # holes not placed yet
    for dy, dx in _HOLE_RINGS:
        r = hole_r[left, None] + dy
        c = hole_c[left, None] + dx
        inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
        hit = np.zeros(r.shape, dtype=bool)
        hit[inside] = covered[r[inside], c[inside]]
        found = hit.any(axis=1)
        first = hit[found].argmax(axis=1)
        nearest[left[found]] = r[found, first] * cols + c[found, first]
        left = left[~found]
        if left.size == 0:
            return holes, nearest
    nearest[left] = _nearest_by_transform(covered, holes[left])
    return holes, nearest


def _offset_rings(radius: int) -> list[tuple[NDArray[np.intp], NDArray[np.intp]]]:
    """The offsets ``(dy, dx)`` with ``0 < dy^2 + dx^2 <= radius^2`` as ``(dy, dx)``
    arrays, one per squared length, nearest first."""
    span = range(-radius, radius + 1)
    offsets = sorted((dy * dy + dx * dx, dy, dx) for dy in span for dx in span
                     if 0 < dy * dy + dx * dx <= radius * radius)
    rings = [list(ring) for _, ring in itertools.groupby(offsets, key=lambda o: o[0])]
    return [(np.array([o[1] for o in ring]), np.array([o[2] for o in ring]))
            for ring in rings]


_HOLE_RINGS = _offset_rings(HOLE_RADIUS)


def _nearest_by_transform(
    covered: NDArray[np.bool_], holes: NDArray[np.intp]
) -> NDArray[np.intp]:
    """The nearest covered pixel of each of ``holes`` (flat indices), by distance
    transforms of windows or of the whole map (:func:`_nearest_covered`)."""
    # Imported here: scipy.ndimage took 0.23 s to import (it parses its docstrings), a
    # fifth of a batch's fixed cost, for holes the rings above rarely leave.
    import scipy.ndimage as ndi

    rows, cols = covered.shape
    tile_cols = -(-cols // HOLE_TILE)
    tiles, tile_of_hole = np.unique(
        (holes // cols // HOLE_TILE) * tile_cols + holes % cols // HOLE_TILE,
        return_inverse=True)
    if tiles.size <= HOLE_WINDOWS:
        nearest = np.empty_like(holes)
        for index, tile in enumerate(tiles.tolist()):
            top, left = tile // tile_cols * HOLE_TILE, tile % tile_cols * HOLE_TILE
            r0, c0 = max(0, top - HOLE_TILE), max(0, left - HOLE_TILE)
            r1, c1 = min(rows, top + 2 * HOLE_TILE), min(cols, left + 2 * HOLE_TILE)
            window = ~covered[r0:r1, c0:c1]
            if window.all():
                break
            distance, (near_r, near_c) = ndi.distance_transform_edt(
                window, return_indices=True)
            mine = tile_of_hole == index
            local_r, local_c = holes[mine] // cols - r0, holes[mine] % cols - c0
            if distance[local_r, local_c].max() > HOLE_TILE:
                break
            nearest[mine] = ((near_r[local_r, local_c] + r0) * cols
                             + near_c[local_r, local_c] + c0)
        else:
            return nearest
    _, (near_r, near_c) = ndi.distance_transform_edt(~covered, return_indices=True)
    return (near_r.ravel() * cols + near_c.ravel())[holes]


def _fill_nearest(values: NDArray[np.complex128], covered: NDArray[np.bool_]) -> None:
    """Replace values where not ``covered`` by the nearest covered one, in place."""
    holes, nearest = _nearest_covered(covered)
    flat = values.reshape(-1)
    flat[holes] = flat[nearest]


def _fill_nearest_map(source_map: NDArray[np.float32], covered: NDArray[np.bool_]) -> None:
    holes, nearest = _nearest_covered(covered)
    flat = source_map.reshape(-1, source_map.shape[-1])
    flat[holes] = flat[nearest]


# -------------------------------------------------------------------------- validation


def _check_sampling(interpolation: str, accuracy: str) -> None:
    """The options :func:`retarget.pipeline.retarget` passes on unchecked (also when it
    skips the render)."""
    if interpolation not in INTERPOLATIONS:
        raise ValueError(
            f"interpolation must be one of {tuple(INTERPOLATIONS)}, got {interpolation!r}"
        )
    if accuracy not in ACCURACIES:
        raise ValueError(f"accuracy must be one of {ACCURACIES}, got {accuracy!r}")


def _check_deformed(deformed: ArrayLike, mesh: Mesh) -> NDArray[np.complex128]:
    moved = np.asarray(deformed)
    if not np.issubdtype(moved.dtype, np.number) or np.issubdtype(moved.dtype, np.bool_):
        raise ValueError(f"deformed must be a complex array, got dtype {moved.dtype}")
    count = np.asarray(mesh.vertices).shape[0]
    if moved.shape != (count,):
        raise ValueError(
            f"deformed must have one position per mesh vertex, shape ({count},), "
            f"got {moved.shape}"
        )
    moved = moved.astype(np.complex128)
    if not np.all(np.isfinite(moved)):
        raise ValueError("deformed must be finite")
    return moved


def _check_shape(output_shape: tuple[int, int]) -> tuple[int, int]:
    try:
        rows, cols = output_shape
    except (TypeError, ValueError):
        raise ValueError(f"output_shape must be (rows, cols), got {output_shape!r}") from None
    for size in (rows, cols):
        if not is_integer(size):
            raise ValueError(f"output_shape must be two positive integers, got {output_shape!r}")
    if rows * cols > 2**31 - 1 or max(rows, cols) >= 32767:
        raise ValueError(f"output_shape is too large for cv2.remap, got {output_shape!r}")
    return int(rows), int(cols)
