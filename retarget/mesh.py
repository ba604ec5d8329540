"""Meshes of identical regular polygons covering a rectangle (paper §5).

A mesh tiles the rectangle ``[0, width] x [0, height]`` (points ``x + iy`` in pixel units,
y down) with identical regular polygons of one edge length::

    mesh = regular_mesh("hexagon", 640, 480, edge=20)
    mesh = mesh_with_vertex_count("square", 640, 480, vertices=3000)

Layout
------
``square``
    Squares aligned with the axes. Vertex 0 of a face is its corner of least x and least
    y, then the corner of greatest x, so ``(x0, y0), (x1, y0), (x1, y1), (x0, y1)``.
``triangle``
    Equilateral triangles in rows: every row is a horizontal strip of height
    ``edge * sqrt(3) / 2`` of alternately "up" (apex at the smaller y, a point on screen)
    and "down" triangles, consecutive row lines shifted by half an edge.
``hexagon``
    Flat-topped hexagons (vertex 0 at angle 0, exactly ``centre + edge * regular_polygon(6)``,
    two horizontal edges) in offset columns: columns ``1.5 * edge`` apart, every other column
    shifted down by half a hexagon height.

Placement (overhang rule)
    The tiling is placed so that it is symmetric under the half turn about the centre of
    the rectangle: the overhang left equals the overhang right and the overhang at the top
    equals the one at the bottom. The half-turn centres of each tiling (vertices, face
    centres and edge midpoints) fall into four classes modulo translation; each is tried at
    the rectangle's centre and the one needing the fewest faces is kept, ties going to the
    layouts that are also mirror symmetric about both centre lines. For squares this gives
    the least number of columns and rows, and when ``width`` and ``height`` are multiples
    of ``edge`` the squares fit exactly with a vertex at ``(0, 0)``.
Which faces
    Exactly the faces whose interior meets the rectangle's: a face whose overlap with the
    rectangle is below ``1e-9`` of its area (it touches the rectangle along an edge or at
    a point, up to rounding) is left out, so the rectangle is covered up to such slivers.
Vertices
    Generated as integer lattice keys, deduplicated on those keys exactly, and only then
    converted to ``centre + key * unit``; they are numbered row by row (increasing y, then
    increasing x), so vertex 0 is the top-left-most vertex.
Boundary
    The loop of vertices on the edges used by one face only, starting at vertex 0 and
    running counter-clockwise in the complex plane, i.e. with the mesh on the left, the same
    orientation as the faces (on screen, with y down, that is clockwise: along the top to
    the right first).

Everything is vectorised over faces, vertices and points.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from retarget._validate import check_integer

__all__ = [
    "MAX_VERTICES",
    "MESH_KINDS",
    "BoundarySides",
    "Mesh",
    "boundary_sides",
    "edges",
    "face_areas",
    "locate",
    "mesh_with_vertex_count",
    "regular_mesh",
]

MESH_KINDS: tuple[str, ...] = ("triangle", "square", "hexagon")

#: Default largest number of vertices a mesh may have.
MAX_VERTICES: int = 2_000_000

_SQRT3 = math.sqrt(3.0)

# A face is kept when more than this fraction of its area lies inside the rectangle.
_MIN_INSIDE_FRACTION = 1e-9

# locate: points found in no face are retried moved by this many edge lengths.
_LOCATE_TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class Mesh:
    """A polygon mesh covering the rectangle ``[0, width] x [0, height]`` (moved by
    ``origin``).

    Attributes
    ----------
    vertices : (V,) complex array
        Vertex positions ``x + iy`` in pixel units (y down, image rows).
    faces : (F, n) int array
        Vertex indices of each face, ordered so that every face has positive signed area
        ``Im(sum_j conj(z_j) z_{j+1}) / 2``.
    boundary : (B,) int array
        The boundary vertices as one closed loop, in order (first not repeated).
    inside_fraction : (F,) float array
        Fraction of each face's area inside the rectangle, in (0, 1].
    kind : str
        ``"triangle"``, ``"square"`` or ``"hexagon"``.
    edge : float
        Edge length of every face.
    width, height : float
        The rectangle covered.
    origin : complex
        Its corner: the mesh covers ``origin + [0, width] x [0, height]``. 0, except for
        the mesh of a cropped :class:`~retarget.pipeline.RetargetResult`, which covers
        its window of the source.
    """

    vertices: NDArray[np.complex128]
    faces: NDArray[np.intp]
    boundary: NDArray[np.intp]
    inside_fraction: NDArray[np.float64]
    kind: str
    edge: float
    width: float
    height: float
    origin: complex = 0j

    @property
    def sides(self) -> int:
        """Vertices per face (3, 4 or 6)."""
        return int(self.faces.shape[1])

    @property
    def face_area(self) -> float:
        """Area of every face: the regular ``sides``-gon with edge ``edge``."""
        return _regular_area(self.sides, self.edge)


class BoundarySides(NamedTuple):
    """Which side of the rectangle each boundary vertex belongs to.

    Each field is a ``(B,)`` bool array aligned with ``mesh.boundary``; a corner vertex is
    on two sides, every other boundary vertex on exactly one.
    """

    left: NDArray[np.bool_]
    right: NDArray[np.bool_]
    top: NDArray[np.bool_]
    bottom: NDArray[np.bool_]


# ---------------------------------------------------------------------------------------
# Lattices
#
# Coarse integer keys per kind (x unit, y unit): square (edge, edge); triangle and hexagon
# (edge / 2, edge * sqrt(3) / 2). A cell is an anchor (X, Y) plus fixed vertex offsets.
# Positions use fine keys 2 * coarse - P, relative to the rectangle's centre, with units
# half the coarse ones; P (fine) is the half-turn centre of the tiling put at the centre.


@dataclass(frozen=True)
class _Lattice:
    sides: int
    unit: tuple[float, float]  # fine units in x and y, as multiples of the edge
    stride: tuple[int, int]  # coarse anchor step between neighbouring cell indices
    offsets: NDArray[np.int64]  # (types, sides, 2) coarse vertex offsets from the anchor
    centres: tuple[tuple[int, int], ...]  # candidate half-turn centres P, fine keys

    def anchors(
        self, a: NDArray[np.int64], b: NDArray[np.int64]
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """Coarse anchors and types of the cells with indices (a, b)."""
        if self.sides == 6:  # offset columns
            return 3 * a, 2 * b + (a & 1), np.zeros_like(a)
        if self.sides == 3:  # "up" (base on the row's upper line) when X + Y is even
            return a, b, (a + b) & 1
        return a, b, np.zeros_like(a)


_LATTICES: dict[str, _Lattice] = {
    "square": _Lattice(
        sides=4,
        unit=(0.5, 0.5),
        stride=(1, 1),
        offsets=np.array([[[0, 0], [1, 0], [1, 1], [0, 1]]], dtype=np.int64),
        centres=((0, 0), (1, 0), (0, 1), (1, 1)),
    ),
    "triangle": _Lattice(
        sides=3,
        unit=(0.25, _SQRT3 / 4),
        stride=(1, 1),
        offsets=np.array([[[0, 0], [2, 0], [1, 1]], [[1, 0], [2, 1], [0, 1]]], dtype=np.int64),
        # vertex, midpoint of a horizontal edge, midpoints of the two slanted edges
        centres=((0, 0), (2, 0), (1, 1), (-1, 1)),
    ),
    "hexagon": _Lattice(
        sides=6,
        unit=(0.25, _SQRT3 / 4),
        stride=(3, 2),
        offsets=np.array([[[2, 0], [1, 1], [-1, 1], [-2, 0], [-1, -1], [1, -1]]], dtype=np.int64),
        # face centre, midpoint of a horizontal edge, midpoints of the two slanted edges
        centres=((0, 0), (0, 2), (3, 1), (3, -1)),
    ),
}

# Vertices per unit area of each tiling with edge 1.
_VERTEX_DENSITY: dict[str, float] = {
    "square": 1.0,
    "triangle": 2.0 / _SQRT3,
    "hexagon": 4.0 / (3.0 * _SQRT3),
}


def _regular_area(sides: int, edge: float) -> float:
    if sides == 3:
        return _SQRT3 / 4 * edge * edge
    if sides == 4:
        return edge * edge
    return 1.5 * _SQRT3 * edge * edge


class _TooManyVertices(Exception):
    def __init__(self, count: float) -> None:
        super().__init__(count)
        self.count = count


# ---------------------------------------------------------------------------------------
# Public API


def regular_mesh(
    kind: str,
    width: float,
    height: float,
    edge: float,
    *,
    max_vertices: int = MAX_VERTICES,
) -> Mesh:
    """Tile the rectangle ``[0, width] x [0, height]`` with regular polygons.

    Parameters
    ----------
    kind : {"triangle", "square", "hexagon"}
    width, height : float
        The rectangle, in pixel units; positive and finite.
    edge : float
        Edge length of every polygon; positive and finite.
    max_vertices : int, optional
        Refuse (``ValueError`` naming ``edge``) a mesh with more vertices than this.

    Returns
    -------
    mesh : Mesh
        Faces covering the rectangle, each meeting its interior, placed symmetrically
        under the half turn about the rectangle's centre (see the module notes).

    Raises
    ------
    ValueError
        For an unknown ``kind``, a non-positive or non-finite ``width``, ``height`` or
        ``edge``, or an ``edge`` so small that the mesh would exceed ``max_vertices``.
    """
    kind = _check_kind(kind)
    width = _check_length("width", width)
    height = _check_length("height", height)
    edge = _check_length("edge", edge)
    max_vertices = _check_count("max_vertices", max_vertices)
    try:
        kx, ky, fraction = _layout(kind, width, height, edge, max_vertices)
        return _assemble(kind, width, height, edge, kx, ky, fraction, max_vertices)
    except _TooManyVertices as error:
        raise ValueError(
            f"edge={edge!r} is too small for a {width!r} x {height!r} {kind} mesh: about "
            f"{error.count:.3g} vertices, more than max_vertices={max_vertices}"
        ) from None


def mesh_with_vertex_count(
    kind: str,
    width: float,
    height: float,
    vertices: int,
    *,
    max_vertices: int = MAX_VERTICES,
) -> Mesh:
    """The mesh of :func:`regular_mesh` whose vertex count is closest to ``vertices``.

    The vertex count is a step function of the edge, decreasing on the whole; the edge is
    bracketed around the estimate ``sqrt(density * width * height / vertices)`` and
    bisected (in log scale) down to one step of the count, and the side of the step nearer
    to ``vertices`` is taken (the finer one on a tie). Counts below the coarsest possible
    mesh give the coarsest mesh.

    Parameters
    ----------
    kind : {"triangle", "square", "hexagon"}
    width, height : float
        The rectangle, in pixel units; positive and finite.
    vertices : int
        The vertex count wanted, from 1 to ``max_vertices``.
    max_vertices : int, optional
        Largest vertex count allowed.

    Returns
    -------
    mesh : Mesh
        Its ``edge`` attribute is the edge found.

    Raises
    ------
    ValueError
        For an unknown ``kind``, a bad ``width`` or ``height``, or ``vertices`` not an
        integer in ``[1, max_vertices]``.
    """
    kind = _check_kind(kind)
    width = _check_length("width", width)
    height = _check_length("height", height)
    max_vertices = _check_count("max_vertices", max_vertices)
    target = _check_count("vertices", vertices)
    if target > max_vertices:
        raise ValueError(f"vertices must be at most max_vertices={max_vertices}, got {target}")

    def count(edge: float) -> float:
        try:
            kx, ky, _ = _layout(kind, width, height, edge, max_vertices)
        except _TooManyVertices:
            return math.inf
        return float(_unique_keys(kx, ky)[0].size)

    coarsest = 4.0 * max(width, height)  # one or two cells cover the rectangle
    guess = math.sqrt(_VERTEX_DENSITY[kind] * width * height / target)
    lo, hi = min(guess / 1.5, coarsest), min(guess * 1.5, coarsest)
    count_lo, count_hi = count(lo), count(hi)
    while count_lo < target:
        lo /= 2
        count_lo = count(lo)
    while count_hi > target and hi < coarsest:
        hi = min(2 * hi, coarsest)
        count_hi = count(hi)
    if count_hi > target or lo >= hi:  # no mesh is as coarse as asked
        return regular_mesh(kind, width, height, hi, max_vertices=max_vertices)
    while count_lo != target and count_hi != target and hi / lo > 1 + 1e-7:
        mid = math.sqrt(lo * hi)
        count_mid = count(mid)
        if count_mid >= target:
            lo, count_lo = mid, count_mid
        else:
            hi, count_hi = mid, count_mid
    edge = lo if count_lo - target <= target - count_hi else hi
    return regular_mesh(kind, width, height, edge, max_vertices=max_vertices)


def face_areas(mesh: Mesh) -> NDArray[np.float64]:
    """Area of every face (all equal to ``mesh.face_area``).

    Parameters
    ----------
    mesh : Mesh

    Returns
    -------
    areas : (F,) float array
    """
    _check_mesh(mesh)
    return np.full(mesh.faces.shape[0], mesh.face_area)


def edges(mesh: Mesh) -> NDArray[np.intp]:
    """The undirected edges of the mesh, each once.

    Parameters
    ----------
    mesh : Mesh

    Returns
    -------
    edges : (E, 2) int array
        Vertex pairs ``(a, b)`` with ``a < b``, sorted.
    """
    _check_mesh(mesh)
    faces = np.asarray(mesh.faces, dtype=np.intp)
    a = faces.ravel()
    b = np.roll(faces, -1, axis=1).ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    n = np.intp(mesh.vertices.shape[0])
    keys = np.unique(lo * n + hi)
    return np.stack([keys // n, keys % n], axis=1).astype(np.intp)


def boundary_sides(mesh: Mesh) -> BoundarySides:
    """Classify the boundary vertices by the side of the rectangle they run along.

    Rule: the four corners are the boundary vertices extreme in the diagonal directions
    (least ``x + y`` top-left, least ``y - x`` top-right, greatest ``x + y`` bottom-right,
    greatest ``y - x`` bottom-left; the first in loop order on a tie). They are hull
    vertices, so they come in this order along the counter-clockwise loop, and they cut it
    into four chains: top-left to top-right is the top, then right, bottom and left. Each
    corner belongs to both chains it ends. For a mesh that fits the rectangle exactly these
    are the vertices on each side; for overhanging cells (zigzag outlines) every vertex of
    the outline goes to the side its chain runs along, whatever its distance to it.

    Parameters
    ----------
    mesh : Mesh

    Returns
    -------
    sides : BoundarySides
        Four ``(B,)`` bool masks aligned with ``mesh.boundary``.
    """
    _check_mesh(mesh)
    loop = np.asarray(mesh.boundary, dtype=np.intp)
    z = np.asarray(mesh.vertices)[loop]
    x, y = z.real, z.imag
    size = loop.size
    corners = np.array([np.argmin(x + y), np.argmin(y - x), np.argmax(x + y), np.argmax(y - x)])
    top_left = corners[0]
    rel = (np.arange(size) - top_left) % size
    # Corner positions along the loop from the top-left one (sorted in case of a tie).
    r_tr, r_br, r_bl = np.sort((corners[1:] - top_left) % size)
    return BoundarySides(
        left=(rel >= r_bl) | (rel == 0),
        right=(rel >= r_tr) & (rel <= r_br),
        top=rel <= r_tr,
        bottom=(rel >= r_br) & (rel <= r_bl),
    )


def locate(mesh: Mesh, points: ArrayLike) -> NDArray[np.intp]:
    """The face containing each point, found by lattice arithmetic in O(1) per point.

    A point on an edge or vertex shared by several faces gets one of them. A point outside
    every face gets -1, unless it is within ``1e-9 * edge`` of one (then that face).

    Parameters
    ----------
    mesh : Mesh
        A mesh made by :func:`regular_mesh` (axis-aligned lattice).
    points : (...) complex array
        Points ``x + iy``; not modified.

    Returns
    -------
    faces : (...) int array
        Face index per point, or -1.
    """
    _check_mesh(mesh)
    try:
        z = np.asarray(points, dtype=np.complex128)
    except (TypeError, ValueError):
        raise ValueError("points must be an array of complex numbers") from None
    flat = z.ravel()
    vertices = np.asarray(mesh.vertices)
    faces = np.asarray(mesh.faces, dtype=np.intp)
    edge = float(mesh.edge)
    if mesh.kind == "hexagon":
        reference = vertices[faces[0]].mean()
    else:
        reference = vertices[faces[0, 0]]
    # Table from cell keys (of the face centroids) to face indices.
    a, b = _cell_keys(mesh.kind, (vertices[faces].mean(axis=1) - reference) / edge)
    a_min, b_min = a.min(), b.min()
    shape = (int(a.max() - a_min) + 1, int(b.max() - b_min) + 1)
    table = np.full(shape, -1, dtype=np.intp)
    table[a - a_min, b - b_min] = np.arange(faces.shape[0])

    def lookup(w: NDArray[np.complex128]) -> NDArray[np.intp]:
        found = np.full(w.shape, -1, dtype=np.intp)
        # Points beyond the table's extent cannot be in it: keep the keys small and finite.
        limit = 16.0 * (max(shape) + 4)
        u = np.where(np.isfinite(w), w - reference, limit * edge) / edge
        near = (np.abs(u.real) < limit) & (np.abs(u.imag) < limit)
        ka, kb = _cell_keys(mesh.kind, u[near])
        ka, kb = ka - a_min, kb - b_min
        ok = (ka >= 0) & (ka < shape[0]) & (kb >= 0) & (kb < shape[1])
        hit = np.full(ka.shape, -1, dtype=np.intp)
        hit[ok] = table[ka[ok], kb[ok]]
        found[near] = hit
        return found

    result = lookup(flat)
    step = _LOCATE_TOLERANCE * edge
    for direction in (1 + 1j, 1 - 1j, -1 - 1j, -1 + 1j):
        missing = np.flatnonzero(result < 0)
        if missing.size == 0:
            break
        result[missing] = lookup(flat[missing] + step * direction / math.sqrt(2))
    return result.reshape(z.shape)


# ---------------------------------------------------------------------------------------
# Validation


def _check_kind(kind: object) -> str:
    if not isinstance(kind, str) or kind not in MESH_KINDS:
        raise ValueError(f"kind must be one of {MESH_KINDS}, got {kind!r}")
    return kind


def _check_length(name: str, value: object) -> float:
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    result = float(value)
    if not (math.isfinite(result) and result > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return result


def _check_count(name: str, value: object) -> int:
    return check_integer(value, name)


def _check_mesh(mesh: object) -> None:
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be a Mesh, got {type(mesh).__name__}")
    if mesh.kind not in MESH_KINDS:
        raise ValueError(f"mesh.kind must be one of {MESH_KINDS}, got {mesh.kind!r}")


# ---------------------------------------------------------------------------------------
# Construction


def _layout(
    kind: str, width: float, height: float, edge: float, max_vertices: int
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Fine vertex keys (F, n) and inside fractions (F,) of the chosen placement."""
    lattice = _LATTICES[kind]
    # Lower bounds of the vertex count: the area, and one row or column of cells.
    estimate = max(
        _VERTEX_DENSITY[kind] * (width / edge) * (height / edge),
        width / edge,
        height / edge,
    )
    if not estimate <= max_vertices:
        raise _TooManyVertices(estimate)
    # The border cells of every candidate placement are clipped in one batch: the clip is
    # a few dozen whole-array steps whatever the count (about 1 ms of a 1 MP mesh saved).
    candidates = [_cells(lattice, width, height, edge, centre) for centre in lattice.centres]
    if not candidates:  # pragma: no cover - every lattice has candidate centres
        raise RuntimeError("no placement")
    polygons = [c[4] for c in candidates]
    areas = np.split(
        _clipped_area(np.concatenate(polygons), np.concatenate([c[5] for c in candidates])),
        np.cumsum([p.shape[0] for p in polygons])[:-1],
    ) if sum(p.shape[0] for p in polygons) else [np.zeros(0)] * len(candidates)
    best: tuple[Any, ...] | None = None
    for (ax, ay, types, fraction, _, _, border, centre), area in zip(
            candidates, areas, strict=True):
        fraction = fraction.copy()
        fraction[border] = np.clip(area / _regular_area(lattice.sides, edge), 0.0, 1.0)
        keep = np.flatnonzero(fraction > _MIN_INSIDE_FRACTION)
        cells = ax[keep], ay[keep], types[keep], fraction[keep], centre
        if best is None or cells[0].size < best[0].size:
            best = cells
    ax, ay, types, fraction, (px, py) = best
    kx = 2 * (ax[:, None] + lattice.offsets[types, :, 0]) - px
    ky = 2 * (ay[:, None] + lattice.offsets[types, :, 1]) - py
    return kx, ky, fraction


def _cells(
    lattice: _Lattice, width: float, height: float, edge: float, centre: tuple[int, int]
) -> tuple[Any, ...]:
    """The cells meeting the rectangle with the half-turn centre ``centre`` at its centre.

    Returns coarse anchors ``ax, ay`` (C,), cell types (C,), inside fractions (C,) (1 or
    0, to be set at the border cells), the border cells' polygons (B, n) complex and
    clipping boxes (B, 4) for :func:`_clipped_area`, the border cells' indices (B,) and
    ``centre``. Cells with too small a part inside are dropped by the caller.
    """
    ux, uy = lattice.unit[0] * edge, lattice.unit[1] * edge
    px, py = centre
    half_x, half_y = width / 2 / ux, height / 2 / uy  # rectangle half sizes, fine units
    offsets = lattice.offsets
    # Coarse extents of the rectangle, then the cell index ranges with a margin.
    sx, sy = lattice.stride
    x_lo, x_hi = (px - half_x) / 2, (px + half_x) / 2
    y_lo, y_hi = (py - half_y) / 2, (py + half_y) / 2
    a = np.arange(math.floor(x_lo / sx) - 2, math.ceil(x_hi / sx) + 3, dtype=np.int64)
    b = np.arange(math.floor(y_lo / sy) - 2, math.ceil(y_hi / sy) + 3, dtype=np.int64)
    bb, aa = np.meshgrid(b, a, indexing="ij")  # row-major: b (rows) outer
    ax, ay, types = lattice.anchors(aa.ravel(), bb.ravel())
    # Bounding boxes in fine keys from the per-type offset extents.
    fx0 = 2 * (ax + offsets[:, :, 0].min(axis=1)[types]) - px
    fx1 = 2 * (ax + offsets[:, :, 0].max(axis=1)[types]) - px
    fy0 = 2 * (ay + offsets[:, :, 1].min(axis=1)[types]) - py
    fy1 = 2 * (ay + offsets[:, :, 1].max(axis=1)[types]) - py
    meets = (fx0 < half_x) & (fx1 > -half_x) & (fy0 < half_y) & (fy1 > -half_y)
    inside = (fx0 >= -half_x) & (fx1 <= half_x) & (fy0 >= -half_y) & (fy1 <= half_y)
    border = np.flatnonzero(meets & ~inside)
    kx = 2 * (ax[border, None] + offsets[types[border], :, 0]) - px
    ky = 2 * (ay[border, None] + offsets[types[border], :, 1]) - py
    fraction = inside.astype(np.float64)
    # Clip in coordinates local to each cell's first vertex, for accuracy.
    rx, ry = kx[:, :1], ky[:, :1]
    local = (kx - rx) * ux + 1j * ((ky - ry) * uy)
    bounds = np.concatenate(
        [
            -width / 2 - rx * ux,
            width / 2 - rx * ux,
            -height / 2 - ry * uy,
            height / 2 - ry * uy,
        ],
        axis=1,
    )
    return ax, ay, types, fraction, local, bounds, border, centre


def _clipped_area(
    polygons: NDArray[np.complex128], bounds: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Area of convex polygons (F, n) clipped to boxes (F, 4) = xmin, xmax, ymin, ymax.

    Sutherland-Hodgman on all polygons at once; a row is padded with its first point,
    which leaves the shoelace area unchanged.
    """
    x, y = polygons.real.copy(), polygons.imag.copy()
    for side in range(4):
        limit = bounds[:, side : side + 1]
        if side == 0:
            s = x - limit
        elif side == 1:
            s = limit - x
        elif side == 2:
            s = y - limit
        else:
            s = limit - y
        xn, yn, sn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1), np.roll(s, -1, axis=1)
        keep = s >= 0
        cross = keep != (sn >= 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(cross, s / (s - sn), 0.0)
        cx, cy = x + t * (xn - x), y + t * (yn - y)
        if side < 2:
            cx = np.where(cross, np.broadcast_to(limit, cx.shape), cx)
        else:
            cy = np.where(cross, np.broadcast_to(limit, cy.shape), cy)
        # Interleave: point k (if inside), then the crossing on edge k (if any).
        px = np.stack([x, cx], axis=2).reshape(x.shape[0], -1)
        py = np.stack([y, cy], axis=2).reshape(x.shape[0], -1)
        valid = np.stack([keep, cross], axis=2).reshape(x.shape[0], -1)
        order = np.argsort(~valid, axis=1, kind="stable")
        count = valid.sum(axis=1)
        columns = max(int(count.max()), 1)
        order = order[:, :columns]
        px = np.take_along_axis(px, order, axis=1)
        py = np.take_along_axis(py, order, axis=1)
        tail = np.arange(columns) >= count[:, None]
        x = np.where(tail, px[:, :1], px)
        y = np.where(tail, py[:, :1], py)
    return (x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(axis=1) / 2


def _unique_keys(
    kx: NDArray[np.int64], ky: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.intp], int, int, int]:
    """Distinct (kx, ky) pairs in row-major order and the inverse map."""
    x_min, y_min = int(kx.min()), int(ky.min())
    span = int(kx.max()) - x_min + 1
    keys = (ky - y_min) * span + (kx - x_min)
    unique, inverse = np.unique(keys.ravel(), return_inverse=True)
    return unique, inverse.astype(np.intp), x_min, y_min, span


def _assemble(
    kind: str,
    width: float,
    height: float,
    edge: float,
    kx: NDArray[np.int64],
    ky: NDArray[np.int64],
    fraction: NDArray[np.float64],
    max_vertices: int,
) -> Mesh:
    unique, inverse, x_min, y_min, span = _unique_keys(kx, ky)
    if unique.size > max_vertices:
        raise _TooManyVertices(unique.size)
    lattice = _LATTICES[kind]
    vx = unique % span + x_min
    vy = unique // span + y_min
    vertices = (width / 2 + vx * (lattice.unit[0] * edge)) + 1j * (
        height / 2 + vy * (lattice.unit[1] * edge)
    )
    faces = inverse.reshape(kx.shape)
    return Mesh(
        vertices=vertices,
        faces=faces,
        boundary=_boundary_loop(faces, unique.size),
        inside_fraction=fraction,
        kind=kind,
        edge=edge,
        width=width,
        height=height,
    )


def _boundary_loop(faces: NDArray[np.intp], n_vertices: int) -> NDArray[np.intp]:
    """Vertices of the edges used by one face, chained into the loop from the least one.

    The faces are consistently oriented, so an interior edge appears once in each
    direction and the directed boundary edges run with the mesh on their left. The loop
    is ordered by list ranking (pointer jumping), O(B log B) without a loop over vertices.
    """
    n = np.intp(n_vertices)
    tail = faces.ravel()
    head = np.roll(faces, -1, axis=1).ravel()
    directed = np.sort(tail * n + head)
    reverse = head * n + tail
    position = np.minimum(np.searchsorted(directed, reverse), directed.size - 1)
    lone = directed[position] != reverse
    start, end = tail[lone], head[lone]
    size = start.size
    if np.unique(start).size != size:
        raise RuntimeError("mesh boundary touches itself at a vertex")
    local = np.full(n_vertices, -1, dtype=np.intp)
    local[start] = np.arange(size)
    successor = local[end]
    first = int(np.argmin(start))
    last = int(np.flatnonzero(successor == first)[0])
    successor[last] = last
    steps = (np.arange(size) != last).astype(np.intp)  # distance to `last`
    for _ in range(max(size - 1, 1).bit_length() + 1):
        if np.all(successor == last):
            break
        steps = steps + steps[successor]
        successor = successor[successor]
    if not np.all(successor == last):
        raise RuntimeError("mesh boundary is not a single loop")
    loop = np.empty(size, dtype=np.intp)
    loop[size - 1 - steps] = start
    return loop


# ---------------------------------------------------------------------------------------
# Point location


def _cell_keys(kind: str, u: NDArray[np.complex128]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Integer keys of the cell containing each point ``u`` (in edge units, relative to a
    lattice vertex for squares and triangles, to a face centre for hexagons)."""
    x, y = u.real, u.imag
    if kind == "square":
        return np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    if kind == "triangle":
        t = y / (_SQRT3 / 2)
        row = np.floor(t)
        t = t - row
        parity = np.mod(row, 2)
        a = 2 * x - parity  # lattice vertices of the row's upper line at even a
        k = np.floor(a / 2 + 0.5)
        around_vertex = np.abs(a - 2 * k) < t  # the triangle with its apex at vertex 2k
        start = np.where(around_vertex, 2 * k - 1, 2 * np.floor(a / 2)) + parity
        return start.astype(np.int64), row.astype(np.int64)
    # Hexagon: axial coordinates of flat-topped cells, rounded in cube coordinates.
    q = 2 / 3 * x
    r = -x / 3 + y / _SQRT3
    s = -q - r
    rq, rr, rs = np.round(q), np.round(r), np.round(s)
    dq, dr, ds = np.abs(rq - q), np.abs(rr - r), np.abs(rs - s)
    fix_q = (dq > dr) & (dq > ds)
    fix_r = ~fix_q & (dr > ds)
    rq = np.where(fix_q, -rr - rs, rq)
    rr = np.where(fix_r, -rq - rs, rr)
    return rq.astype(np.int64), rr.astype(np.int64)
