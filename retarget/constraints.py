"""Linear constraints on the deformed mesh vertices (paper §5.1, §5.3, Fig. 9).

Three kinds of constraint, collected in one :class:`Constraints` value:

Point constraints (complex)
    ``sum_j B_j(p) w_{face_j} = target``: the image of a source point p is prescribed.
    ``B_j(p)`` are the barycentric coordinates of p in the face containing it (the same
    family as the energy, so the constraint is on the very map whose energy is
    minimised); a point at a vertex gives the unit row of that vertex. Rows are stored as
    a sparse ``(K, V)`` operator with real entries (complex dtype) and ``(K,)`` targets.
Coordinate constraints (real)
    One real coordinate of one vertex is prescribed: ``Re w_j = value`` (axis 0, x) or
    ``Im w_j = value`` (axis 1, y). The sliding boundary is made of these; they are not
    complex linear, so a problem that has any is solved in the real ``2V`` form
    (:mod:`retarget.solve`).
Row constraints (real)
    One real coordinate of the image of a source point is prescribed:
    ``Re sum_j B_j(p) w_j = value`` (axis 0) or ``Im sum_j B_j(p) w_j = value`` (axis 1),
    a real row ``sum_j B_j(p) u_j`` (or ``v_j``) of the real ``2V`` form. The border
    sliding constraint (:func:`sliding_border`) is made of these.

Boundary sides. The boundary of a triangle or hexagon mesh is a zig-zag about the
rectangle ``[0, W] x [0, H]``, partly outside it. The sides are those of
:func:`retarget.mesh.boundary_sides`: the four corner vertices (extreme in the diagonal
directions) cut the boundary loop into the top, right, bottom and left chains, each corner
on both of its chains. For a target rectangle ``W' x H'``, a vertex ``x + iy`` of the left
or right chain keeps ``x' = x * W'/W`` and one of the top or bottom chain keeps
``y' = y * H'/H``; a corner keeps both. Every constrained coordinate is thus the one the
axis-aligned stretch ``(x, y) -> (x W'/W, y H'/H)`` gives it: the rectangle's sides map
onto the target rectangle's sides (vertices of a zig-zag off the rectangle stay off it by
their stretched offset) and the other coordinate of a side vertex is free to slide.

Border sliding (:func:`sliding_border`). Instead of the zig-zag vertices, points *on the
image border* are constrained: on ``x = 0`` and ``x = W`` the deformed point keeps
``x' = x W'/W`` (that is 0 or ``W'``), on ``y = 0`` and ``y = H`` it keeps ``y' = y H'/H``,
through the barycentric coordinates of the face holding the point. The zig-zag vertices
outside the image are then free, and the image border itself lands on the target
rectangle's sides: exactly at the sample points, and up to the (small, measured) wiggle
of the barycentric interpolant between them.

Sampling. On every side: the two corners, every crossing of the side with a mesh edge
(vertices on the side included), and between two consecutive such break points (a chord
of one face) equally spaced points about ``spacing`` apart (a third of an edge by
default), at most :data:`BORDER_INTERVALS_PER_CHORD` intervals per chord, and fewer where
the rows would be dependent. The cap is not arbitrary: by linear precision every row of a
point on the line ``x = c`` inside one face annihilates the face's vector ``x_j - c``, so
at most ``n - 1`` of them are independent (5 in a hexagon), and ``n - 1`` would lock the
face's x-coordinates to ``x' = c' + b (x - c)`` (a rigid border strip); 3 intervals
(4 rows) leave the hexagon's deviation from the side between the points at 0.3e-3 to
2e-3 of an edge (photos of ``bench/boundary.py``), against 0.6e-2 to 2.5e-2 with 2
intervals and 0.3 to 2 edges with the crossings alone. Where the map is linear along
the chord (triangles, bilinear squares, a chord along an edge) or symmetry makes one
point's row the mean of others (the midpoint of a square's chord under mean value
coordinates), the rows of the chord's points are tested (smallest singular value) and
the chord loses intervals until they are independent; for triangles the crossings alone
then hold the whole border exactly. So they do for ``triangulated`` coordinates, whose map
is linear on each triangle of a face's fan: the crossings with the fan's diagonals are
break points too. (Before, a chord across several fan triangles kept up to 4 points
whose rows passed the chord's test, but not together with the next chords': on 200 x
372 px all 131 rows of the vertical sides had rank 113, and 326 of 1,927 retargets of
small images, 8 to 300 px across, reported a singular system.) Of the crossings, those
that close a cycle of segments are left out (:func:`_spanning_crossings`): they are
implied. A break point within :data:`BORDER_SNAP` edge lengths of a vertex is snapped
to that vertex, which then gets a plain coordinate constraint (its stretched position);
for a square mesh that fits the rectangle exactly this gives back
:func:`sliding_boundary`.

Energy. The stretch ``(x, y) -> (x W'/W, y H'/H)`` meets every border constraint, so the
border-sliding energy is at most the stretch's. It is *not* ordered against
:func:`stretched_boundary`: that one pins the zig-zag vertices but leaves the image
border free to bow, and with the pipeline's weights (importance times inside fraction)
it can spend the squeeze in the barely weighted overhang cells. On photos with an
importance map border sliding is lower (0.80 to 0.99 of it); on uniform importance the
border-sliding minimiser is the stretch itself and the fixed boundary is lower.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
from numpy.typing import ArrayLike, NDArray

from retarget.coordinates import FAMILIES, barycentric_coordinates, regular_polygon
from retarget.mesh import Mesh, boundary_sides, edges, locate

__all__ = [
    "Constraints",
    "combine_constraints",
    "fixed_boundary",
    "point_constraints",
    "sliding_border",
    "sliding_boundary",
    "stretched_boundary",
    "vertex_constraints",
]

#: A barycentric coordinate this close to 1 makes a point constraint a vertex constraint.
VERTEX_TOLERANCE = 1e-12
#: Default spacing of border sample points, in edge lengths.
BORDER_SPACING = 1.0 / 3.0
#: Most intervals one face's chord of the border is cut into (see the module notes).
BORDER_INTERVALS_PER_CHORD = 3
#: Border break points this close to a vertex (in edge lengths) are snapped to it.
BORDER_SNAP = 1e-6


@dataclass(frozen=True, eq=False)
class Constraints:
    """Point and coordinate constraints on a mesh of V vertices.

    Attributes
    ----------
    operator : (K, V) complex scipy.sparse.csr_matrix
        Row k holds the barycentric weights of point k on its face's vertices.
    targets : (K,) complex array
        Prescribed image of each point.
    points : (K,) complex array
        Source position of each point (identifies duplicates).
    coordinate_vertices : (R,) int array
        Vertex of each coordinate constraint.
    coordinate_axes : (R,) int array
        0 to prescribe ``Re w`` (x), 1 to prescribe ``Im w`` (y).
    coordinate_values : (R,) float array
        The prescribed coordinate.
    coordinate_points : (R,) complex array
        Source position of each coordinate constraint's vertex.
    row_operator : (L, V) float scipy.sparse.csr_matrix, optional
        Real row constraints: row l holds the barycentric weights of point l.
    row_axes : (L,) int array, optional
        0 to prescribe ``Re`` of the row applied to ``w`` (x), 1 for ``Im`` (y).
    row_values : (L,) float array, optional
        The prescribed coordinate.
    row_points : (L,) complex array, optional
        Source position of each row constraint's point.
    """

    operator: sp.csr_matrix
    targets: NDArray[np.complex128]
    points: NDArray[np.complex128]
    coordinate_vertices: NDArray[np.intp]
    coordinate_axes: NDArray[np.intp]
    coordinate_values: NDArray[np.float64]
    coordinate_points: NDArray[np.complex128]
    row_operator: sp.csr_matrix | None = None
    row_axes: NDArray[np.intp] | None = None
    row_values: NDArray[np.float64] | None = None
    row_points: NDArray[np.complex128] | None = None

    def __post_init__(self) -> None:
        count = int(self.operator.shape[1])
        if self.row_operator is None:
            object.__setattr__(self, "row_operator", sp.csr_matrix((0, count)))
        else:
            object.__setattr__(self, "row_operator", sp.csr_matrix(self.row_operator, dtype=float))
        for name, dtype in (("row_axes", np.intp), ("row_values", np.float64),
                            ("row_points", np.complex128)):
            value = getattr(self, name)
            array = np.zeros(0, dtype) if value is None else np.array(value, dtype=dtype)
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @property
    def vertex_count(self) -> int:
        """Number of mesh vertices V the constraints refer to."""
        return int(self.operator.shape[1])

    @property
    def is_complex(self) -> bool:
        """True if there are only point constraints (complex linear problem)."""
        return self.coordinate_vertices.size == 0 and self.row_axes.size == 0

    def __len__(self) -> int:
        return int(self.operator.shape[0] + self.coordinate_vertices.size + self.row_axes.size)


def vertex_constraints(mesh: Mesh, vertices: ArrayLike, targets: ArrayLike) -> Constraints:
    """Prescribe the images of some mesh vertices.

    Parameters
    ----------
    mesh : Mesh
    vertices : (K,) int array
        Vertex indices.
    targets : (K,) complex array
        Their images.

    Returns
    -------
    constraints : Constraints
    """
    _check_mesh(mesh)
    count = mesh.vertices.shape[0]
    index = np.asarray(vertices)
    if index.ndim != 1 or not np.issubdtype(index.dtype, np.integer):
        raise ValueError(f"vertices must be a 1-d integer array, got {index.dtype} {index.shape}")
    if np.any(index < 0) or np.any(index >= count):
        raise ValueError(f"vertices must be in [0, {count}), the mesh's vertex indices")
    goal = _complex_vector(targets, "targets", index.size)
    operator = sp.csr_matrix(
        (np.ones(index.size, dtype=np.complex128), (np.arange(index.size), index)),
        shape=(index.size, count),
    )
    return _make(operator, goal, mesh.vertices[index])


def point_constraints(
    mesh: Mesh, points: ArrayLike, targets: ArrayLike, coordinates: str = "mean_value"
) -> Constraints:
    """Prescribe the images of arbitrary points of the mesh (paper §5.1, last paragraph).

    Each point is located in a face and expressed through that face's barycentric
    coordinates of the given family; a point at a vertex becomes that vertex's unit row.

    Parameters
    ----------
    mesh : Mesh
    points : (K,) complex array
        Source points, inside the mesh (on the boundary counts as inside).
    targets : (K,) complex array
        Their images.
    coordinates : str
        Barycentric family; use the same as the energy.

    Returns
    -------
    constraints : Constraints

    Raises
    ------
    ValueError
        If a point is outside every face, or the shapes disagree.
    """
    _check_mesh(mesh)
    if coordinates not in FAMILIES:
        raise ValueError(f"coordinates must be one of {FAMILIES}, got {coordinates!r}")
    source = _complex_vector(points, "points", None)
    goal = _complex_vector(targets, "targets", source.size)
    face = locate(mesh, source)
    if np.any(face < 0):
        outside = source[face < 0]
        raise ValueError(f"points must lie inside the mesh; outside: {outside[:5].tolist()}")
    corners = mesh.vertices[mesh.faces[face]]  # (K, n)
    centre = corners.mean(axis=1)
    reference = (source - centre) / (corners[:, 0] - centre)  # face -> roots of unity
    values = barycentric_coordinates(regular_polygon(mesh.sides), reference, coordinates)
    at_vertex = values.max(axis=1) >= 1 - VERTEX_TOLERANCE
    values[at_vertex] = np.where(
        values[at_vertex] == values[at_vertex].max(axis=1, keepdims=True), 1.0, 0.0
    )
    rows = np.repeat(np.arange(source.size), mesh.sides)
    operator = sp.csr_matrix(
        (values.ravel().astype(np.complex128), (rows, mesh.faces[face].ravel())),
        shape=(source.size, mesh.vertices.shape[0]),
    )
    operator.eliminate_zeros()
    return _make(operator, goal, source)


def fixed_boundary(mesh: Mesh, targets: ArrayLike) -> Constraints:
    """Prescribe the image of every boundary vertex (paper Fig. 9).

    Parameters
    ----------
    mesh : Mesh
    targets : (B,) complex array
        Images of ``mesh.boundary``, in that order.
    """
    _check_mesh(mesh)
    goal = _complex_vector(targets, "targets", mesh.boundary.size)
    return vertex_constraints(mesh, mesh.boundary, goal)


def stretched_boundary(mesh: Mesh, target_width: float, target_height: float) -> Constraints:
    """Fix every boundary vertex at its image under ``(x, y) -> (x W'/W, y H'/H)``.

    Parameters
    ----------
    mesh : Mesh
    target_width, target_height : float
        ``W'`` and ``H'``, positive.
    """
    _check_mesh(mesh)
    sx, sy = _stretch(mesh, target_width, target_height)
    z = mesh.vertices[mesh.boundary]
    return fixed_boundary(mesh, sx * z.real + 1j * sy * z.imag)


def sliding_boundary(mesh: Mesh, target_width: float, target_height: float) -> Constraints:
    """Boundary vertices slide along the sides of the target rectangle ``W' x H'``.

    Left and right vertices keep ``x' = x W'/W``, top and bottom ones ``y' = y H'/H``,
    corner vertices both (sides from :func:`retarget.mesh.boundary_sides`; see the module
    notes).

    Parameters
    ----------
    mesh : Mesh
    target_width, target_height : float
        ``W'`` and ``H'``, positive.

    Returns
    -------
    constraints : Constraints
        Coordinate constraints only; solved in the real 2V form.
    """
    _check_mesh(mesh)
    sx, sy = _stretch(mesh, target_width, target_height)
    sides = boundary_sides(mesh)
    z = mesh.vertices[mesh.boundary]
    fix_x = sides.left | sides.right
    fix_y = sides.top | sides.bottom
    vertices = np.concatenate([mesh.boundary[fix_x], mesh.boundary[fix_y]])
    axes = np.concatenate([np.zeros(fix_x.sum(), np.intp), np.ones(fix_y.sum(), np.intp)])
    values = np.concatenate([sx * z.real[fix_x], sy * z.imag[fix_y]])
    empty = sp.csr_matrix((0, mesh.vertices.shape[0]), dtype=np.complex128)
    nothing = np.zeros(0, np.complex128)
    return _make(empty, nothing, nothing, vertices, axes, values, mesh.vertices[vertices])


def sliding_border(
    mesh: Mesh,
    target_width: float,
    target_height: float,
    coordinates: str = "mean_value",
    spacing: float | None = None,
) -> Constraints:
    """Points of the image border slide along the sides of the target rectangle.

    Sample points on the border of ``[0, W] x [0, H]`` (see the module notes: corners,
    crossings with mesh edges, points about ``spacing`` apart in between) are constrained
    through the barycentric coordinates of their face: on ``x = 0`` and ``x = W`` the
    deformed point keeps ``x' = x W'/W``, on ``y = 0`` and ``y = H`` it keeps
    ``y' = y H'/H``, the four corners both. Points at a vertex become coordinate
    constraints of that vertex; the others are real row constraints.

    Parameters
    ----------
    mesh : Mesh
        A mesh made by :func:`retarget.mesh.regular_mesh`, covering the rectangle.
    target_width, target_height : float
        ``W'`` and ``H'``, positive.
    coordinates : str
        Barycentric family; use the same as the energy.
    spacing : float, optional
        Distance between sample points in pixels; ``mesh.edge / 3`` by default. At most
        :data:`BORDER_INTERVALS_PER_CHORD` intervals per face, so for long chords the
        spacing is larger.

    Returns
    -------
    constraints : Constraints
        Coordinate and row constraints; solved in the real 2V form.

    Raises
    ------
    ValueError
        Naming the parameter, for a non-mesh, an unknown family, a non-positive size or
        spacing.
    """
    _check_mesh(mesh)
    if coordinates not in FAMILIES:
        raise ValueError(f"coordinates must be one of {FAMILIES}, got {coordinates!r}")
    sx, sy = _stretch(mesh, target_width, target_height)
    if spacing is None:
        step = BORDER_SPACING * mesh.edge
    elif (
        isinstance(spacing, bool)
        or not isinstance(spacing, int | float | np.integer | np.floating)
        or not (np.isfinite(spacing) and spacing > 0)
    ):
        raise ValueError(f"spacing must be a finite positive number, got {spacing!r}")
    else:
        step = float(spacing)
    points, axes, snapped = _border_samples(mesh, step, coordinates)
    values = np.where(axes == 0, sx * points.real, sy * points.imag)
    count = mesh.vertices.shape[0]
    # Snapped break points are vertices: plain coordinate constraints at their stretch.
    at_vertex = snapped >= 0
    vertex_points = mesh.vertices[snapped[at_vertex]]
    vertex_values = np.where(
        axes[at_vertex] == 0, sx * vertex_points.real, sy * vertex_points.imag
    )
    inner = ~at_vertex
    source = points[inner]
    face = locate(mesh, source)
    if np.any(face < 0):  # cannot happen for a mesh covering the rectangle
        raise ValueError("mesh must cover the rectangle [0, width] x [0, height]")
    corners = mesh.vertices[mesh.faces[face]]  # (L, n)
    centre = corners.mean(axis=1)
    reference = (source - centre) / (corners[:, 0] - centre)
    weights = barycentric_coordinates(regular_polygon(mesh.sides), reference, coordinates)
    rows = np.repeat(np.arange(source.size), mesh.sides)
    operator = sp.csr_matrix(
        (weights.ravel(), (rows, mesh.faces[face].ravel())), shape=(source.size, count)
    )
    operator.eliminate_zeros()
    if coordinates == "triangulated":
        # A crossing's row is exactly 0 on its triangle's third vertex: round-off there
        # (1e-15) would hide the segment it lies on.
        operator.data[np.abs(operator.data) < _ROUND_OFF] = 0.0
        operator.eliminate_zeros()
        kept = _spanning_crossings(operator, axes[inner], count)
        operator, source = operator[kept], source[kept]
        inner = np.flatnonzero(inner)[kept]
    empty = sp.csr_matrix((0, count), dtype=np.complex128)
    nothing = np.zeros(0, np.complex128)
    return _make(
        empty, nothing, nothing, snapped[at_vertex], axes[at_vertex], vertex_values,
        vertex_points, operator, axes[inner], values[inner], source,
    )


def combine_constraints(*parts: Constraints) -> Constraints:
    """Concatenate constraint sets on the same mesh (duplicates are resolved by the solver).

    Parameters
    ----------
    *parts : Constraints
        At least one, all with the same vertex count.
    """
    if not parts or not all(isinstance(part, Constraints) for part in parts):
        raise ValueError("parts must be one or more Constraints")
    counts = {part.vertex_count for part in parts}
    if len(counts) != 1:
        raise ValueError(f"parts must refer to meshes of one vertex count, got {sorted(counts)}")
    return _make(
        sp.vstack([part.operator for part in parts], format="csr"),
        np.concatenate([part.targets for part in parts]),
        np.concatenate([part.points for part in parts]),
        np.concatenate([part.coordinate_vertices for part in parts]),
        np.concatenate([part.coordinate_axes for part in parts]),
        np.concatenate([part.coordinate_values for part in parts]),
        np.concatenate([part.coordinate_points for part in parts]),
        sp.vstack([part.row_operator for part in parts], format="csr"),
        np.concatenate([part.row_axes for part in parts]),
        np.concatenate([part.row_values for part in parts]),
        np.concatenate([part.row_points for part in parts]),
    )


# ---------------------------------------------------------------------------- internals


def _check_mesh(mesh: Mesh) -> None:
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be a retarget.mesh.Mesh, got {type(mesh).__name__}")


def _complex_vector(values: ArrayLike, name: str, size: int | None) -> NDArray[np.complex128]:
    try:
        array = np.array(values, dtype=np.complex128)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a complex array: {error}") from None
    array = np.atleast_1d(array)
    if array.ndim != 1 or (size is not None and array.size != size):
        expected = "(K,)" if size is None else f"({size},)"
        raise ValueError(f"{name} must have shape {expected}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    return array


def _stretch(mesh: Mesh, target_width: float, target_height: float) -> tuple[float, float]:
    for name, value in (("target_width", target_width), ("target_height", target_height)):
        if not np.isscalar(value) or not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return float(target_width) / mesh.width, float(target_height) / mesh.height


def _border_samples(
    mesh: Mesh, step: float, coordinates: str
) -> tuple[NDArray[np.complex128], NDArray[np.intp], NDArray[np.intp]]:
    """Border sample points, the axis each prescribes, and the vertex each is (or -1).

    The four sides in turn (a loop of four); everything per side is vectorised.
    """
    width, height, edge = mesh.width, mesh.height, mesh.edge
    pairs = edges(mesh)
    if coordinates == "triangulated":
        # The fan's diagonals are kinks of the map as the edges are: break points there,
        # and the map is linear on each chord between them.
        pairs = np.concatenate([pairs, _fan_diagonals(mesh)])
    ends = mesh.vertices[pairs]  # (E, 2)
    snap = BORDER_SNAP * edge
    points, axes, vertex_of = [], [], []
    # (axis prescribed, level of the side, length of the side); along = the other axis.
    for axis, level, length in ((0, 0.0, height), (0, width, height), (1, 0.0, width),
                                (1, height, width)):
        across = ends.real if axis == 0 else ends.imag  # (E, 2) coordinate across the side
        along = ends.imag if axis == 0 else ends.real
        offset = across - level
        near = np.abs(offset) <= snap  # vertex on the side (after snapping)
        # Proper crossings of an edge with the side's line, away from its end points.
        crossing = (offset[:, 0] * offset[:, 1] < 0) & ~near.any(axis=1)
        t = offset[crossing, 0] / (offset[crossing, 0] - offset[crossing, 1])
        cross_at = along[crossing, 0] + t * (along[crossing, 1] - along[crossing, 0])
        vertex_at = along[near]
        vertex_id = pairs[near]
        on_side = (vertex_at >= -snap) & (vertex_at <= length + snap)
        vertex_at, vertex_id = vertex_at[on_side], vertex_id[on_side]
        vertex_at, first = np.unique(vertex_at, return_index=True)
        vertex_id = vertex_id[first]
        cross_at = cross_at[(cross_at > 0) & (cross_at < length)]
        breaks = np.concatenate([[0.0, length], cross_at, vertex_at])
        ids = np.concatenate([[-1, -1], np.full(cross_at.size, -1), vertex_id])
        # Merge break points closer than the snap distance, preferring a vertex.
        order = np.argsort(breaks)
        breaks, ids = breaks[order], ids[order]
        cluster = np.concatenate([[0], np.cumsum(np.diff(breaks) > snap)])
        order = np.lexsort((-ids, cluster))
        keep = order[np.concatenate([[True], np.diff(cluster[order]) > 0])]
        breaks, ids = breaks[keep], ids[keep]
        start, stop = breaks[:-1], breaks[1:]
        parts = np.clip(np.ceil((stop - start) / step), 1, BORDER_INTERVALS_PER_CHORD)
        parts = _independent_parts(
            mesh, start, stop, parts.astype(np.intp), axis, level, coordinates
        )
        extra = parts - 1
        chord = np.repeat(np.arange(start.size), extra)
        k = np.arange(extra.sum()) - np.repeat(np.cumsum(extra) - extra, extra) + 1
        inner = start[chord] + (stop - start)[chord] * k / parts[chord]
        at = np.concatenate([breaks, inner])
        ids = np.concatenate([ids, np.full(inner.size, -1)])
        order = np.argsort(at, kind="stable")
        at, ids = at[order], ids[order]
        side = level + 1j * at if axis == 0 else at + 1j * level
        points.append(side)
        axes.append(np.full(at.size, axis, np.intp))
        vertex_of.append(ids)
    return np.concatenate(points), np.concatenate(axes), np.concatenate(vertex_of)


def _spanning_crossings(operator: sp.csr_matrix, axes: NDArray[np.intp], count: int
                        ) -> NDArray[np.bool_]:
    """The rows to keep of a piecewise linear map's border rows: all but the crossings
    that close a cycle.

    A crossing of a side with a segment (an edge or a fan diagonal) has a row on the
    segment's two vertices. Every row of a side annihilates the vector of its vertices'
    offsets from the side's line (linear precision), so on a connected graph of such
    segments the rows of a spanning tree span all of them: the others are implied and
    would make the constrained system singular (thin fan triangles around a vertex near
    the side close cycles). Per axis (the two sides of an axis share no vertices, or
    their graphs join harmlessly: a spanning forest of both). Rows on more than two
    vertices (the corners) are kept unless their vertices are in one tree.
    """
    kept = np.ones(operator.shape[0], dtype=bool)
    per_row = np.diff(operator.indptr)
    for axis in (0, 1):
        link = np.flatnonzero((per_row == 2) & (axes == axis))
        if link.size == 0:
            continue
        ends = operator.indices[operator.indptr[link][:, None] + np.arange(2)]
        # Weights 1, 2, ...: the tree keeps the first crossing of each cycle's segments.
        graph = sp.coo_matrix((np.arange(1, link.size + 1, dtype=np.float64),
                               (ends[:, 0], ends[:, 1])), shape=(count, count)).tocsr()
        tree = csgraph.minimum_spanning_tree(graph + graph.T).tocoo()
        tree_keys = (np.minimum(tree.row, tree.col).astype(np.int64) * count
                     + np.maximum(tree.row, tree.col))
        keys = ends.min(axis=1).astype(np.int64) * count + ends.max(axis=1)
        in_tree = np.isin(keys, tree_keys)
        # One crossing per tree segment (a segment crossed twice: one of its rows).
        first = np.zeros(link.size, dtype=bool)
        _, index = np.unique(keys[in_tree], return_index=True)
        first[np.flatnonzero(in_tree)[index]] = True
        kept[link[~first]] = False
        # A corner's row within one tree is implied too: the tree's rows span every row
        # on its vertices that annihilates their offsets.
        _, label = csgraph.connected_components(tree, directed=False)
        for row in np.flatnonzero((per_row > 2) & (axes == axis)):  # the corners
            support = operator.indices[operator.indptr[row]:operator.indptr[row + 1]]
            if np.unique(label[support]).size == 1 and np.isin(support, ends).all():
                kept[row] = False
    return kept


def _fan_diagonals(mesh: Mesh) -> NDArray[np.intp]:
    """The diagonals ``(v_0, v_k)``, ``2 <= k <= n - 2``, of every face's fan
    triangulation from its vertex 0 (that of the ``triangulated`` coordinates)."""
    faces = np.asarray(mesh.faces, dtype=np.intp)
    apex = np.repeat(faces[:, 0], max(faces.shape[1] - 3, 0))
    other = faces[:, 2:-1].ravel()
    return np.stack([apex, other], axis=1)


def _independent_parts(
    mesh: Mesh,
    start: NDArray[np.float64],
    stop: NDArray[np.float64],
    parts: NDArray[np.intp],
    axis: int,
    level: float,
    coordinates: str,
) -> NDArray[np.intp]:
    """Fewer intervals on the chords whose equally spaced points give dependent rows.

    The ``parts + 1`` points of a chord (its ends included) must have linearly
    independent barycentric rows in the chord's face, else the constrained system is
    singular. They are not where the map is linear along the chord (triangles, bilinear
    squares on an axis-aligned side, a chord along an edge: 2 points are all there is)
    nor where symmetry makes a point's row the mean of others (the midpoint of a square's
    chord under mean value coordinates). A chord failing the test loses an interval, down
    to 1 (its two ends, always independent). A loop over the few interval counts only.
    """
    parts = parts.copy()
    face = locate(mesh, (level + 1j * 0.5 * (start + stop)) if axis == 0
                  else (0.5 * (start + stop) + 1j * level))
    corners = mesh.vertices[mesh.faces[face]]  # (C, n)
    centre = corners.mean(axis=1)
    unit = corners[:, 0] - centre
    polygon = regular_polygon(mesh.sides)
    for count in range(int(parts.max(initial=1)), 1, -1):
        chord = np.flatnonzero(parts == count)
        if chord.size == 0:
            continue
        fractions = np.linspace(0.0, 1.0, count + 1)
        along = start[chord, None] + (stop - start)[chord, None] * fractions[None, :]
        z = level + 1j * along if axis == 0 else along + 1j * level
        reference = (z - centre[chord, None]) / unit[chord, None]
        values = barycentric_coordinates(polygon, reference.ravel(), coordinates)
        singular = np.linalg.svd(values.reshape(*z.shape, mesh.sides), compute_uv=False)
        dependent = singular[:, -1] <= _RANK_TOLERANCE * singular[:, 0]
        parts[chord[dependent]] = count - 1
    return parts


#: Smallest singular value, relative to the largest, of the rows of one chord's points.
_RANK_TOLERANCE = 1e-4
#: Barycentric weights below this are round-off (``triangulated`` rows on a segment).
_ROUND_OFF = 1e-12


def _make(
    operator: sp.csr_matrix,
    targets: NDArray[np.complex128],
    points: NDArray[np.complex128],
    coordinate_vertices: ArrayLike = (),
    coordinate_axes: ArrayLike = (),
    coordinate_values: ArrayLike = (),
    coordinate_points: ArrayLike = (),
    row_operator: sp.spmatrix | None = None,
    row_axes: ArrayLike = (),
    row_values: ArrayLike = (),
    row_points: ArrayLike = (),
) -> Constraints:
    arrays = [
        np.array(targets, dtype=np.complex128),
        np.array(points, dtype=np.complex128),
        np.array(coordinate_vertices, dtype=np.intp),
        np.array(coordinate_axes, dtype=np.intp),
        np.array(coordinate_values, dtype=np.float64),
        np.array(coordinate_points, dtype=np.complex128),
    ]
    for array in arrays:
        array.setflags(write=False)
    return Constraints(
        sp.csr_matrix(operator, dtype=np.complex128), *arrays,
        row_operator=row_operator, row_axes=row_axes, row_values=row_values,
        row_points=row_points,
    )
