"""Barycentric coordinate functions on convex polygons: values and d/dzbar.

A point of the plane is a complex number. A polygon is a ``(n,)`` complex array of its
vertices ordered with positive signed area (counter-clockwise in the complex plane).
Every family evaluates many points at once::

    values = barycentric_coordinates(polygon, points, "mean_value")
    values, dzbar = barycentric_coordinates(polygon, points, "mls", derivatives=True)

``values[p, j]`` is ``B_j(points[p])`` and ``dzbar[p, j]`` is the Wirtinger derivative
``dB_j/dzbar = (dB_j/dx + i dB_j/dy) / 2``; since ``B_j`` is real,
``dB_j/dz = conj(dB_j/dzbar)``.

Families (the names the rest of the project uses):

``triangulated``
    Piecewise affine on the fan of diagonals from vertex 0 (the paper's T).
``wachspress``, ``laplace``, ``mean_value``
    The three-point coordinates (Floater, Hormann & Kos 2006) with p = 0, 2, 1;
    closed form values and derivatives. Their gamma form (paper eq. 9-10) is
    :func:`gamma_coordinates`.
``mls``
    Affine moving least squares fit to the boundary hat functions with weight
    ``|p - x|^-2`` along the boundary (Manson & Schaefer 2010), closed-form edge integrals.
``gordon_wixom``
    Average over all chords through x of the linear interpolation along the chord
    (Gordon & Wixom 1974).
``improved_gordon_wixom``
    Gordon-Wixom with each chord weighted by ``1 / (rho_plus * rho_minus)`` (Belyaev &
    Fayolle 2015). It reproduces harmonic quadratics, so its square matrix is the bilinear
    one (eigenvalue 1/3), not the paper's Table 1 row (0.355479); see the README.
``harmonic``
    Harmonic coordinates by P1 finite elements on a refined fan triangulation.

Derivatives are in closed form for the three-point families and ``triangulated``; the
Gordon-Wixom families integrate the closed-form derivative of their integrand; ``mls`` uses
a fourth-order central difference whose step shrinks with the distance to the boundary;
``harmonic`` is piecewise linear and its derivative is the gradient of the finite element
solution.
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING, Literal, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from retarget._validate import check_integer

if TYPE_CHECKING:  # scipy is imported by the harmonic reference alone (see p1_stiffness)
    import scipy.sparse as sp

__all__ = [
    "FAMILIES",
    "barycentric_coordinates",
    "edges_cross",
    "gamma_coordinates",
    "regular_polygon",
    "signed_area",
]

FAMILIES: tuple[str, ...] = (
    "triangulated",
    "wachspress",
    "laplace",
    "mean_value",
    "mls",
    "gordon_wixom",
    "improved_gordon_wixom",
    "harmonic",
)

#: The exponent p of each three-point family (paper eq. 10).
THREE_POINT_EXPONENT: dict[str, int] = {"wachspress": 0, "mean_value": 1, "laplace": 2}

ComplexArray = NDArray[np.complex128]
FloatArray = NDArray[np.float64]

# Points closer than this (relative to the polygon's size) to an edge are treated as on it.
_EDGE_TOLERANCE = 1e-12


def regular_polygon(n: int) -> ComplexArray:
    """The regular n-gon whose vertices are the n-th roots of unity (paper §4).

    Parameters
    ----------
    n : int
        Number of vertices, at least 3.

    Returns
    -------
    polygon : (n,) complex array
        ``exp(2 pi i k / n)`` for k = 0..n-1, counter-clockwise (positive area).
    """
    n = check_integer(n, "n", minimum=3)
    polygon = np.exp(2j * np.pi * np.arange(n) / n)
    # Snap the values that are exact in closed form (1, i, -1, ...) so symmetric
    # constructions stay symmetric to the last bit.
    polygon.real[np.abs(polygon.real) < 1e-15] = 0.0
    polygon.imag[np.abs(polygon.imag) < 1e-15] = 0.0
    return polygon


def signed_area(polygon: ArrayLike) -> float | FloatArray:
    """Signed area ``Im(sum_j conj(z_j) z_{j+1}) / 2`` of one or many polygons.

    Parameters
    ----------
    polygon : (..., n) complex array

    Returns
    -------
    area : float or (...) float array
        Positive for counter-clockwise vertex order.
    """
    z = np.asarray(polygon, dtype=np.complex128)
    return np.imag(np.conj(z) * np.roll(z, -1, axis=-1)).sum(axis=-1) / 2


def edges_cross(polygons: ArrayLike) -> NDArray[np.bool_]:
    """Whether two non-adjacent edges of each polygon cross or touch.

    A polygon whose edges cross is not simple: its signed area can still be positive and
    its interior angles still sum to ``(n - 2) pi`` (seen on squeezed hexagons of solved
    warps), and it then overlaps itself or its neighbours like a fold-over. Edges
    ``a -> b`` and ``c -> d`` meet when neither pair of endpoints lies strictly on one
    side of the other edge's line; collinear overlaps count, so a degenerate polygon is
    reported too. Triangles never cross.

    Parameters
    ----------
    polygons : (F, n) complex array

    Returns
    -------
    crossed : (F,) bool array
    """
    z = np.asarray(polygons, dtype=np.complex128)
    if z.ndim != 2:
        raise ValueError(f"polygons must have shape (F, n), got {z.shape}")
    sides = z.shape[1]
    pairs = [(i, j) for i in range(sides) for j in range(i + 2, sides)
             if not (i == 0 and j == sides - 1)]
    if not pairs:
        return np.zeros(z.shape[0], dtype=bool)
    first, second = (np.array(v, dtype=np.intp) for v in zip(*pairs, strict=True))
    a, b = z[:, first], z[:, (first + 1) % sides]
    c, d = z[:, second], z[:, (second + 1) % sides]

    def side(p: ComplexArray, q: ComplexArray, r: ComplexArray) -> FloatArray:
        return np.sign(((q - p).conj() * (r - p)).imag)  # of the cross product (q-p) x (r-p)

    meet = (side(a, b, c) * side(a, b, d) <= 0) & (side(c, d, a) * side(c, d, b) <= 0)
    return meet.any(axis=1)


@overload
def barycentric_coordinates(
    polygon: ArrayLike,
    points: ArrayLike,
    coordinates: str = ...,
    *,
    derivatives: Literal[False] = ...,
) -> FloatArray: ...


@overload
def barycentric_coordinates(
    polygon: ArrayLike,
    points: ArrayLike,
    coordinates: str = ...,
    *,
    derivatives: Literal[True],
) -> tuple[FloatArray, ComplexArray]: ...


def barycentric_coordinates(
    polygon: ArrayLike,
    points: ArrayLike,
    coordinates: str = "mean_value",
    *,
    derivatives: bool = False,
) -> FloatArray | tuple[FloatArray, ComplexArray]:
    """Evaluate barycentric coordinates of a convex polygon at many points.

    Parameters
    ----------
    polygon : (n,) complex array, or (P, n) for one polygon per point
        Vertices in counter-clockwise order (positive signed area), convex.
        ``harmonic`` takes a single ``(n,)`` polygon.
    points : (P,) complex array
        Where to evaluate. Points on the boundary are handled exactly (the coordinates
        are linear along edges); points outside get each family's extrapolation.
    coordinates : str
        One of :data:`FAMILIES`.
    derivatives : bool
        Also return ``dB_j/dzbar``.

    Returns
    -------
    values : (P, n) float array
    dzbar : (P, n) complex array, only if ``derivatives``
        On the boundary the derivative is the one-sided limit from inside.

    Raises
    ------
    ValueError
        If ``coordinates`` is unknown, ``polygon`` is not a convex polygon with positive
        area, or the shapes of ``polygon`` and ``points`` do not match.
    """
    if coordinates not in FAMILIES:
        raise ValueError(f"coordinates must be one of {FAMILIES}, got {coordinates!r}")
    poly, z = _validate(polygon, points, allow_batch=coordinates != "harmonic")
    if coordinates == "harmonic":
        return _harmonic(poly, z, derivatives)
    if coordinates == "triangulated":
        return _triangulated(poly, z, derivatives)
    if coordinates in THREE_POINT_EXPONENT:
        p = THREE_POINT_EXPONENT[coordinates]
        inside = _inside_points(poly, z)
        values, dzbar = _three_point(poly, inside, p, derivatives)
        values = _fix_boundary_values(poly, z, values)
        return (values, dzbar) if derivatives else values
    inside = _inside_points(poly, z)
    if coordinates == "mls":
        values = _fix_boundary_values(poly, z, _mls_values(poly, inside))
        if not derivatives:
            return values
        return values, _central_difference(_mls_values, poly, inside)
    raw, dzbar = _chord_average(
        poly, inside, improved=coordinates == "improved_gordon_wixom", derivatives=derivatives
    )
    values = _fix_boundary_values(poly, z, raw)
    return (values, dzbar) if derivatives else values


def gamma_coordinates(polygon: ArrayLike, points: ArrayLike, p: int) -> ComplexArray:
    """The gamma functions of the three-point coordinates (paper eq. 10).

    ``gamma_j(z) = e_j / Im(conj(r_j) r_{j+1}) * (|r_{j+1}|^p / r_{j+1} - |r_j|^p / r_j)``
    with ``r_j = z_j - z`` and ``e_j = z_{j+1} - z_j``. The coordinates follow from eq. 9,
    ``Bhat_j = gamma_j r_{j+1} / e_j - gamma_{j-1} r_{j-1} / e_{j-1}`` normalised to sum 1,
    and a barycentric map is ``f(z) = sum_j gamma_j S_j(z) / sum_j gamma_j`` with the edge
    similarities ``S_j(z) = f_j + (fhat_j / e_j)(z - z_j)`` (eq. 16).

    Parameters
    ----------
    polygon : (n,) or (P, n) complex array
    points : (P,) complex array
        Points strictly inside the polygon (the form is singular on the edge lines).
    p : int
        0 (Wachspress), 1 (mean value) or 2 (Laplace / discrete harmonic).

    Returns
    -------
    gamma : (P, n) complex array
        Not normalised; divide by ``gamma.sum(axis=1)`` for the weights of eq. 16.
    """
    if p not in (0, 1, 2):
        raise ValueError(f"p must be 0, 1 or 2, got {p!r}")
    poly, z = _validate(polygon, points, allow_batch=True)
    r = poly - z[:, None]
    r_next = np.roll(r, -1, axis=1)
    edges = np.roll(poly, -1, axis=-1) - poly
    cross = np.imag(np.conj(r) * r_next)
    return edges / cross * (np.abs(r_next) ** p / r_next - np.abs(r) ** p / r)


# --------------------------------------------------------------------------- validation


def _validate(
    polygon: ArrayLike, points: ArrayLike, *, allow_batch: bool
) -> tuple[ComplexArray, ComplexArray]:
    poly = np.asarray(polygon)
    if not np.iscomplexobj(poly) and not np.issubdtype(poly.dtype, np.number):
        raise ValueError("polygon must be a complex array of vertices")
    poly = poly.astype(np.complex128)
    z = np.asarray(points)
    if not np.issubdtype(z.dtype, np.number):
        raise ValueError("points must be a numeric (complex) array")
    z = np.atleast_1d(z.astype(np.complex128))
    if z.ndim != 1:
        raise ValueError(f"points must be one-dimensional, got shape {z.shape}")
    if poly.ndim == 2 and not allow_batch:
        raise ValueError("polygon must be a single (n,) polygon for this family")
    if poly.ndim not in (1, 2) or poly.shape[-1] < 3:
        raise ValueError(f"polygon must have shape (n,) or (P, n) with n >= 3, got {poly.shape}")
    if poly.ndim == 2 and poly.shape[0] != z.shape[0]:
        raise ValueError(
            f"polygon has {poly.shape[0]} rows but points has {z.shape[0]} entries"
        )
    if not (np.all(np.isfinite(poly)) and np.all(np.isfinite(z))):
        raise ValueError("polygon and points must be finite")
    edges = np.roll(poly, -1, axis=-1) - poly
    turns = np.imag(np.conj(edges) * np.roll(edges, -1, axis=-1))
    scale = np.max(np.abs(edges), axis=-1, keepdims=True) ** 2
    if np.any(turns <= 1e-12 * scale):
        raise ValueError(
            "polygon must be strictly convex with counter-clockwise vertices "
            "(positive signed area)"
        )
    return poly, z


def _polygon_scale(poly: ComplexArray) -> FloatArray:
    return np.max(np.abs(poly - poly.mean(axis=-1, keepdims=True)), axis=-1)


def _edge_distances(poly: ComplexArray, z: ComplexArray) -> FloatArray:
    """Signed distance of each point to each edge line, positive inside: (P, n)."""
    edges = np.roll(poly, -1, axis=-1) - poly
    return np.imag(np.conj(edges) * (z[:, None] - poly)) / np.abs(edges)


def _inside_points(poly: ComplexArray, z: ComplexArray) -> ComplexArray:
    """Points on (or numerically at) the boundary nudged a hair towards the centroid.

    The closed forms divide by the distance to the edges; a point on an edge gets the
    one-sided limit this way, and its values are then replaced by the exact edge values.
    """
    scale = _polygon_scale(poly)
    distance = _edge_distances(poly, z).min(axis=1)
    near = distance < 1e-9 * scale
    if not np.any(near):
        return z
    centroid = poly.mean(axis=-1)
    centroid = centroid[near] if poly.ndim == 2 else centroid
    s = scale[near] if poly.ndim == 2 else scale
    moved = z.copy()
    toward = centroid - z[near]
    moved[near] = z[near] + toward / np.abs(toward) * 1e-7 * s
    return moved


def _fix_boundary_values(poly: ComplexArray, z: ComplexArray, values: FloatArray) -> FloatArray:
    """Exact linear interpolation for points that lie on an edge."""
    n = poly.shape[-1]
    distance = _edge_distances(poly, z)
    scale = _polygon_scale(poly)
    scale = scale[:, None] if poly.ndim == 2 else scale
    on_edge = np.abs(distance) <= _EDGE_TOLERANCE * scale * 1e3
    rows, edge = np.nonzero(on_edge)
    if rows.size == 0:
        return values
    start = poly[rows, edge] if poly.ndim == 2 else poly[edge]
    stop = poly[rows, (edge + 1) % n] if poly.ndim == 2 else poly[(edge + 1) % n]
    t = np.real(np.conj(stop - start) * (z[rows] - start)) / np.abs(stop - start) ** 2
    inside = (t >= -1e-12) & (t <= 1 + 1e-12)
    rows, edge, t = rows[inside], edge[inside], np.clip(t[inside], 0.0, 1.0)
    values = values.copy()
    values[rows] = 0.0
    # A point on two edges is a vertex: both assignments agree on it.
    values[rows, edge] = 1.0 - t
    values[rows, (edge + 1) % n] = t
    return values


# ----------------------------------------------------------------------- triangulated


def _triangulated(
    poly: ComplexArray, z: ComplexArray, derivatives: bool
) -> FloatArray | tuple[FloatArray, ComplexArray]:
    """Piecewise affine on the fan of diagonals from vertex 0."""
    npts, n = z.shape[0], poly.shape[-1]
    poly2 = np.broadcast_to(poly, (npts, n))
    # Fan triangle k is (v0, v_{k+1}, v_{k+2}); pick the one whose wedge at v0 holds z.
    apex = poly2[:, :1]
    side = np.imag(np.conj(poly2[:, 1:] - apex) * (z[:, None] - apex))  # >0: left of ray
    k = np.clip(np.sum(side[:, 1:-1] >= 0, axis=1), 0, n - 3)  # rays v0->v2..v_{n-2}
    rows = np.arange(npts)
    a, b, c = poly2[:, 0], poly2[rows, k + 1], poly2[rows, k + 2]
    tri = np.stack([a, b, c], axis=1)
    values3, dzbar3 = _triangle_coordinates(tri, z)
    values = np.zeros((npts, n))
    dzbar = np.zeros((npts, n), dtype=np.complex128)
    for local, vertex in enumerate((np.zeros_like(k), k + 1, k + 2)):
        values[rows, vertex] = values3[:, local]
        dzbar[rows, vertex] = dzbar3[:, local]
    return (values, dzbar) if derivatives else values


def _triangle_coordinates(tri: ComplexArray, z: ComplexArray) -> tuple[FloatArray, ComplexArray]:
    """Moebius coordinates of (P, 3) triangles at (P,) points, and their d/dzbar."""
    opposite = np.roll(tri, -2, axis=1) - np.roll(tri, -1, axis=1)  # e_j = z_{j+2} - z_{j+1}
    area2 = np.imag(np.conj(tri[:, 1] - tri[:, 0]) * (tri[:, 2] - tri[:, 0]))
    # B_j = area(z, z_{j+1}, z_{j+2}) / area; grad of 2*area(z, a, b) is i (b - a).
    values = np.imag(np.conj(np.roll(tri, -1, axis=1) - z[:, None]) * (
        np.roll(tri, -2, axis=1) - z[:, None])) / area2[:, None]
    dzbar = 1j * opposite / (2 * area2[:, None])
    return values, dzbar


# ---------------------------------------------------------------------- three-point


def _three_point(
    poly: ComplexArray, z: ComplexArray, p: int, derivatives: bool
) -> tuple[FloatArray, ComplexArray | None]:
    """Floater-Hormann-Kos three-point coordinates with exponent p.

    ``w_j = (r_{j+1}^p A_{j-1} - r_j^p B_j + r_{j-1}^p A_j) / (A_{j-1} A_j)`` with
    ``A_j = area(z, v_j, v_{j+1})``, ``B_j = area(z, v_{j-1}, v_{j+1})``, ``r_j = |v_j - z|``.
    Each piece is differentiated in closed form: d/dzbar of ``2 area(z, a, b)`` is
    ``i (b - a) / 2`` and of ``r^p`` is ``p r^(p-2) (z - v) / 2``.
    """
    d = poly - z[:, None]  # v_j - z
    d_next, d_prev = np.roll(d, -1, axis=1), np.roll(d, 1, axis=1)
    area = np.imag(np.conj(d) * d_next) / 2  # A_j
    area_prev = np.roll(area, 1, axis=1)  # A_{j-1}
    spread = np.imag(np.conj(d_prev) * d_next) / 2  # B_j
    r = np.abs(d)
    rp = r**p
    numerator = np.roll(rp, -1, axis=1) * area_prev - rp * spread + np.roll(rp, 1, axis=1) * area
    denominator = area_prev * area
    weights = numerator / denominator
    total = weights.sum(axis=1, keepdims=True)
    values = weights / total
    if not derivatives:
        return values, None
    edges = np.roll(poly, -1, axis=-1) - poly
    edges = np.broadcast_to(edges, d.shape)
    d_area = 1j * edges / 4  # d A_j / dzbar
    d_area_prev = np.roll(d_area, 1, axis=1)
    d_spread = 1j * (np.roll(edges, 1, axis=1) + edges) / 4  # v_{j+1} - v_{j-1}
    d_rp = (p / 2) * r ** (p - 2) * (-d) if p else np.zeros_like(d)
    d_numerator = (
        np.roll(d_rp, -1, axis=1) * area_prev
        + np.roll(rp, -1, axis=1) * d_area_prev
        - d_rp * spread
        - rp * d_spread
        + np.roll(d_rp, 1, axis=1) * area
        + np.roll(rp, 1, axis=1) * d_area
    )
    d_denominator = d_area_prev * area + area_prev * d_area
    d_weights = (d_numerator * denominator - numerator * d_denominator) / denominator**2
    d_total = d_weights.sum(axis=1, keepdims=True)
    dzbar = (d_weights * total - weights * d_total) / total**2
    return values, dzbar


# ------------------------------------------------------------------------------- MLS


def _mls_values(poly: ComplexArray, z: ComplexArray) -> FloatArray:
    """Affine MLS fit of the boundary hat functions, weight ``|p - z|^-2`` on the boundary.

    Per point, ``M = int w q q^T ds`` and ``R_j = int w q phi_j ds`` with
    ``q = (p - z, 1)``; ``B_j = e_3^T M^-1 R_j`` (the fit's value at z). The integrals
    along each edge have closed forms in atan and log.
    """
    npts, n = z.shape[0], poly.shape[-1]
    start = np.broadcast_to(poly, (npts, n)) - z[:, None]  # d = v_k - z
    edge = np.broadcast_to(np.roll(poly, -1, axis=-1) - poly, (npts, n))
    length2 = np.abs(edge) ** 2
    t0 = -np.real(np.conj(start) * edge) / length2
    h = np.abs(np.imag(np.conj(start) * edge)) / length2
    h = np.maximum(h, 1e-300)
    i0 = (np.arctan((1 - t0) / h) + np.arctan(t0 / h)) / h
    log_term = 0.5 * (np.log((1 - t0) ** 2 + h**2) - np.log(t0**2 + h**2))
    i1 = log_term + t0 * i0
    i2 = 1 + 2 * t0 * log_term + (t0**2 - h**2) * i0
    scale = 1 / np.sqrt(length2)  # ds = L dt and |p - z|^2 = L^2 ((t - t0)^2 + h^2)
    i0, i1, i2 = i0 * scale, i1 * scale, i2 * scale
    u = np.stack([start.real, start.imag, np.ones_like(t0)], axis=-1)  # (P, n, 3)
    v = np.stack([edge.real, edge.imag, np.zeros_like(t0)], axis=-1)
    uu = u[..., :, None] * u[..., None, :]
    uv = u[..., :, None] * v[..., None, :]
    vv = v[..., :, None] * v[..., None, :]
    moment = (
        i0[..., None, None] * uu + i1[..., None, None] * (uv + uv.swapaxes(-1, -2))
        + i2[..., None, None] * vv
    ).sum(axis=1)
    # The fit's constant term: solve M y = e3 (M is symmetric).
    e3 = np.zeros((npts, 3, 1))
    e3[:, 2] = 1.0
    y = np.linalg.solve(moment, e3)[..., 0]  # (P, 3)
    yu = np.einsum("pkc,pc->pk", u, y)
    yv = np.einsum("pkc,pc->pk", v, y)
    to_start = (i0 - i1) * yu + (i1 - i2) * yv  # phi_k = 1 - t on edge k
    to_stop = i1 * yu + i2 * yv  # phi_{k+1} = t on edge k
    return to_start + np.roll(to_stop, 1, axis=1)


# --------------------------------------------------------------------- Gordon-Wixom

#: Gauss-Legendre nodes on each arc of directions between vertex (or antipode) directions.
_CHORD_NODES, _CHORD_WEIGHTS = np.polynomial.legendre.leggauss(12)


def _gordon_wixom_values(poly: ComplexArray, z: ComplexArray) -> FloatArray:
    return _chord_average(poly, z, improved=False, derivatives=False)[0]


def _improved_gordon_wixom_values(poly: ComplexArray, z: ComplexArray) -> FloatArray:
    return _chord_average(poly, z, improved=True, derivatives=False)[0]


def _chord_average(
    poly: ComplexArray, z: ComplexArray, *, improved: bool, derivatives: bool
) -> tuple[FloatArray, ComplexArray | None]:
    """Average over directions of the linear interpolation along the chord through z.

    For direction theta the chord meets the boundary at distances rho(theta) and
    rho(theta + pi); Gordon-Wixom gives the far end the weight of the near distance,
    ``B(z) = (1 / pi) int_0^2pi rho(theta + pi) phi(p(theta)) / (rho(theta) + rho(theta + pi))``
    (every chord is met twice over [0, 2 pi)). The improved scheme weights each chord by
    ``1 / (rho(theta) rho(theta + pi))`` and normalises. The integrand is smooth between
    the directions of the vertices and of their antipodes, so Gauss-Legendre runs on each
    of those 2n arcs. The integrand is continuous in z across the moving arc ends, so the
    derivative is the integral of the integrand's derivative, computed in closed form:
    with ``rho = D / cos`` (D the distance to the edge line hit, cos the ray's angle with
    its outward normal n), ``grad rho = -n / cos``.
    """
    npts, n = z.shape[0], poly.shape[-1]
    start = np.broadcast_to(poly, (npts, n))
    d = start - z[:, None]
    vertex_angle = np.mod(np.angle(d), 2 * np.pi)
    breaks = np.sort(
        np.concatenate([vertex_angle, np.mod(vertex_angle + np.pi, 2 * np.pi)], axis=1), axis=1
    )
    breaks = np.concatenate([breaks, breaks[:, :1] + 2 * np.pi], axis=1)  # (P, 2n + 1)
    lo, hi = breaks[:, :-1], breaks[:, 1:]
    half = (hi - lo) / 2
    mid = (lo + hi) / 2
    theta = mid[..., None] + half[..., None] * _CHORD_NODES  # (P, 2n, G)
    weight = half[..., None] * _CHORD_WEIGHTS
    edge = np.broadcast_to(np.roll(poly, -1, axis=-1) - poly, (npts, n))
    outward = -1j * edge / np.abs(edge)
    distance = np.real(np.conj(outward) * d)  # > 0 inside
    rows = np.arange(npts)[:, None]

    def leave(direction_mid: FloatArray, direction: ComplexArray):
        # The edge a ray leaves through is constant on each arc: find it at the middle.
        u_mid = np.exp(1j * direction_mid)
        facing = np.real(np.conj(outward)[:, None, :] * u_mid[..., None])  # (P, 2n, n)
        with np.errstate(divide="ignore", invalid="ignore"):
            reach = np.where(facing > 0, distance[:, None, :] / facing, np.inf)
        k = np.argmin(reach, axis=-1)  # (P, 2n)
        normal = outward[rows, k][..., None]
        cosine = np.real(np.conj(normal) * direction)
        return distance[rows, k][..., None] / cosine, -normal / cosine, k

    u = np.exp(1j * theta)
    rho_plus, grad_plus, k_plus = leave(mid, u)
    rho_minus, grad_minus, _ = leave(mid + np.pi, -u)
    kk = np.broadcast_to(k_plus[..., None], theta.shape)
    a, e = start[rows[..., None], kk], edge[rows[..., None], kk]
    length2 = np.abs(e) ** 2
    t = np.real(np.conj(e) * (z[:, None, None] + rho_plus * u - a)) / length2
    chord = rho_plus + rho_minus
    near_share = rho_minus / chord  # interpolation weight of the far end p(theta)
    if improved:
        density = weight / (rho_plus * rho_minus)
    else:
        density = weight / np.pi
    flat = (np.arange(npts)[:, None, None] * n + kk).ravel()
    nxt = (np.arange(npts)[:, None, None] * n + (kk + 1) % n).ravel()

    def scatter(to_start: NDArray, to_stop: NDArray) -> NDArray:
        # Sum node contributions into vertex k and k + 1 of the edge each ray leaves by.
        out = np.bincount(flat, to_start.real.ravel(), npts * n) + np.bincount(
            nxt, to_stop.real.ravel(), npts * n
        )
        if np.iscomplexobj(to_start):
            out = out + 1j * (
                np.bincount(flat, to_start.imag.ravel(), npts * n)
                + np.bincount(nxt, to_stop.imag.ravel(), npts * n)
            )
        return out.reshape(npts, n)

    mass = density * near_share
    values = scatter(mass * (1 - t), mass * t)
    total = density.sum(axis=(1, 2))[:, None] / 2 if improved else None
    if improved:
        values = values / total
    if not derivatives:
        return values, None
    grad_share = (rho_plus * grad_minus - rho_minus * grad_plus) / chord**2
    grad_t = (e + np.real(np.conj(e) * u) * grad_plus) / length2
    if improved:
        grad_density = -density * (grad_plus / rho_plus + grad_minus / rho_minus)
    else:
        grad_density = np.zeros_like(grad_plus)
    grad_mass = grad_density * near_share + density * grad_share
    gradient = scatter(grad_mass * (1 - t) - mass * grad_t, grad_mass * t + mass * grad_t)
    if improved:
        grad_total = grad_density.sum(axis=(1, 2))[:, None] / 2
        gradient = (gradient - values * grad_total) / total
    return values, gradient / 2  # d/dzbar = (d/dx + i d/dy) / 2 = complex gradient / 2


# ------------------------------------------------------------------------ derivatives

_DIFFERENCE_STEPS = np.array([-2.0, -1.0, 1.0, 2.0])
_DIFFERENCE_WEIGHTS = np.array([1.0, -8.0, 8.0, -1.0]) / 12.0


def _central_difference(evaluate, poly: ComplexArray, z: ComplexArray) -> ComplexArray:
    """d/dzbar by a fourth-order central difference with a step shrinking to the boundary."""
    distance = _edge_distances(poly, z).min(axis=1)
    scale = _polygon_scale(poly)
    step = 1e-3 * np.maximum(np.minimum(distance, scale), 1e-9 * scale) / 2.5
    npts = z.shape[0]
    shifts = np.concatenate([_DIFFERENCE_STEPS, 1j * _DIFFERENCE_STEPS])  # x then y
    shifted = (z[None, :] + shifts[:, None] * step[None, :]).ravel()
    batch = np.broadcast_to(poly, (shifts.size, npts, poly.shape[-1])).reshape(
        -1, poly.shape[-1]
    ) if poly.ndim == 2 else poly
    values = evaluate(batch, shifted).reshape(shifts.size, npts, -1)
    k = _DIFFERENCE_STEPS.size
    dx = np.einsum("s,spn->pn", _DIFFERENCE_WEIGHTS, values[:k]) / step[:, None]
    dy = np.einsum("s,spn->pn", _DIFFERENCE_WEIGHTS, values[k:]) / step[:, None]
    return (dx + 1j * dy) / 2


# ------------------------------------------------------------------------- harmonic

#: Subdivisions of each fan triangle for evaluating harmonic coordinates at points.
HARMONIC_EVALUATION_LEVEL = 48


def _harmonic(
    poly: ComplexArray, z: ComplexArray, derivatives: bool
) -> FloatArray | tuple[FloatArray, ComplexArray]:
    """Harmonic coordinates from a P1 finite element solution on a refined fan."""
    # Harmonic coordinates commute with similarities: solve once per polygon shape,
    # in a frame where vertex 0 sits at 1 and the centroid at 0.
    centroid = poly.mean()
    frame = poly[0] - centroid
    canonical = (poly - centroid) / frame
    key = tuple(np.round(canonical, 12).tolist())
    nodes, lattice, solution = _harmonic_solution(key, HARMONIC_EVALUATION_LEVEL)
    w = (z - centroid) / frame
    values, grads = _interpolate_p1(canonical, nodes, lattice, solution, w)
    values = _fix_boundary_values(canonical, w, values)
    if not derivatives:
        return values
    # d/dzbar transforms with the conjugate of the frame: z = c + frame * w.
    return values, grads / np.conj(frame)


def fan_mesh(
    polygon: ComplexArray, level: int
) -> tuple[ComplexArray, NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """Uniformly refined fan triangulation of a convex polygon about its vertex centroid.

    Parameters
    ----------
    polygon : (n,) complex array
    level : int
        Each fan triangle ``(centroid, v_j, v_{j+1})`` is cut into ``level**2`` triangles.

    Returns
    -------
    nodes : (N,) complex array
    triangles : (T, 3) int array, counter-clockwise
    boundary : (n * level,) int array
        Boundary nodes in order, starting at vertex 0; node ``boundary[j * level]`` is
        vertex j.
    lattice : (n, level + 1, level + 1) int array
        ``lattice[j, a, b]`` is the node ``c + (a (v_j - c) + b (v_{j+1} - c)) / level``
        (entries with ``a + b > level`` are unused); it locates points in O(1).
    """
    n, m = polygon.shape[0], level
    centre = polygon.mean()
    a_idx, b_idx = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
    keep = a_idx + b_idx <= m
    a_idx, b_idx = a_idx[keep], b_idx[keep]
    # Points with b == 0 lie on spoke j and are shared with fan triangle j - 1 (a == 0
    # there): they are numbered once, by spoke.
    interior = (a_idx >= 1) & (b_idx >= 1)
    n_interior = int(interior.sum())
    per_fan = m + n_interior
    lattice = np.zeros((n, m + 1, m + 1), dtype=np.intp)
    for j in range(n):  # a loop over the n fan triangles, not over faces or pixels
        idx = np.zeros(a_idx.shape, dtype=np.intp)
        on_own = (b_idx == 0) & (a_idx >= 1)
        idx[on_own] = 1 + j * per_fan + (a_idx[on_own] - 1)
        on_next = (a_idx == 0) & (b_idx >= 1)
        idx[on_next] = 1 + ((j + 1) % n) * per_fan + (b_idx[on_next] - 1)
        idx[interior] = 1 + j * per_fan + m + np.arange(n_interior)
        lattice[j, a_idx, b_idx] = idx
    nodes = np.zeros(1 + n * per_fan, dtype=np.complex128)
    nodes[0] = centre
    aa, bb = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    up, down = aa + bb <= m - 1, aa + bb <= m - 2
    a0, b0, a1, b1 = aa[up], bb[up], aa[down], bb[down]
    tris = []
    for j in range(n):
        vj, vk = polygon[j] - centre, polygon[(j + 1) % n] - centre
        nodes[lattice[j, a_idx, b_idx]] = centre + (a_idx * vj + b_idx * vk) / m
        grid = lattice[j]
        tris.append(np.stack([grid[a0, b0], grid[a0 + 1, b0], grid[a0, b0 + 1]], axis=1))
        tris.append(np.stack([grid[a1 + 1, b1], grid[a1 + 1, b1 + 1], grid[a1, b1 + 1]], axis=1))
    t = np.arange(m)
    boundary = np.concatenate([lattice[j, m - t, t] for j in range(n)])
    return nodes, np.concatenate(tris), boundary, lattice


def _locate_fan(
    polygon: ComplexArray, lattice: NDArray[np.intp], z: ComplexArray
) -> NDArray[np.intp]:
    """The three nodes of the fan-mesh triangle holding each point: (P, 3)."""
    m = lattice.shape[1] - 1
    centre = polygon.mean()
    spokes = polygon - centre
    nxt = np.roll(spokes, -1)
    det = np.imag(np.conj(spokes) * nxt)  # 2 area of each fan triangle
    w = z[:, None] - centre
    alpha = np.imag(np.conj(w) * nxt) / det  # w = alpha v_j + beta v_{j+1}
    beta = np.imag(np.conj(spokes) * w) / det
    fan = np.argmax(np.minimum(alpha, beta), axis=1)
    rows = np.arange(z.size)
    a = np.clip(alpha[rows, fan], 0.0, None) * m
    b = np.clip(beta[rows, fan], 0.0, None) * m
    a0 = np.clip(np.floor(a).astype(np.intp), 0, m - 1)
    b0 = np.clip(np.floor(b).astype(np.intp), 0, m - 1 - a0)
    upper = (a - a0) + (b - b0) > 1
    upper &= a0 + b0 <= m - 2
    corners = np.stack(
        [
            np.where(upper, lattice[fan, a0 + 1, b0], lattice[fan, a0, b0]),
            np.where(upper, lattice[fan, a0 + 1, b0 + 1], lattice[fan, a0 + 1, b0]),
            lattice[fan, a0, b0 + 1],
        ],
        axis=1,
    )
    return corners


def p1_stiffness(nodes: ComplexArray, triangles: NDArray[np.intp]) -> sp.csr_matrix:
    """Stiffness matrix ``int grad phi_a . grad phi_b`` of P1 elements, COO-assembled."""
    # Imported here: only the harmonic reference coordinates need scipy, and a batch's
    # parent process imports this module for FAMILIES alone.
    import scipy.sparse as sp

    z = nodes[triangles]
    opposite = np.roll(z, -2, axis=1) - np.roll(z, -1, axis=1)  # edge opposite each corner
    area = np.imag(np.conj(z[:, 1] - z[:, 0]) * (z[:, 2] - z[:, 0])) / 2
    local = np.real(opposite[:, :, None] * np.conj(opposite[:, None, :]))
    local /= 4 * area[:, None, None]
    rows = np.repeat(triangles, 3, axis=1).ravel()
    cols = np.tile(triangles, (1, 3)).ravel()
    return sp.coo_matrix((local.ravel(), (rows, cols)), shape=(nodes.size,) * 2).tocsr()


def harmonic_boundary_solve(
    nodes: ComplexArray,
    triangles: NDArray[np.intp],
    boundary: NDArray[np.intp],
    level: int,
) -> tuple[FloatArray, sp.csr_matrix]:
    """P1 harmonic extension of the polygon's boundary hat functions.

    Returns
    -------
    solution : (N, n) float array
        Column j is the discrete harmonic coordinate of vertex j at every node.
    stiffness : (N, N) sparse matrix
    """
    import scipy.sparse.linalg as spla

    n = boundary.size // level
    stiffness = p1_stiffness(nodes, triangles)
    # Hat function of vertex j on the boundary nodes: linear between j-1, j, j+1.
    t = np.arange(level) / level
    hats = np.zeros((boundary.size, n))
    for j in range(n):
        hats[j * level : (j + 1) * level, j] = 1 - t
        hats[j * level : (j + 1) * level, (j + 1) % n] = t
    is_free = np.ones(nodes.size, dtype=bool)
    is_free[boundary] = False
    free = np.flatnonzero(is_free)
    solution = np.zeros((nodes.size, n))
    solution[boundary] = hats
    k_ff = stiffness[free][:, free].tocsc()
    k_fb = stiffness[free][:, boundary]
    solution[free] = spla.splu(k_ff).solve(-(k_fb @ hats))
    return solution, stiffness


@lru_cache(maxsize=16)
def _harmonic_solution(
    canonical_key: tuple[complex, ...], level: int
) -> tuple[ComplexArray, NDArray[np.intp], FloatArray]:
    polygon = np.array(canonical_key, dtype=np.complex128)
    nodes, triangles, boundary, lattice = fan_mesh(polygon, level)
    solution, _ = harmonic_boundary_solve(nodes, triangles, boundary, level)
    for array in (nodes, lattice, solution):
        array.setflags(write=False)
    return nodes, lattice, solution


def _interpolate_p1(
    polygon: ComplexArray,
    nodes: ComplexArray,
    lattice: NDArray[np.intp],
    solution: FloatArray,
    z: ComplexArray,
) -> tuple[FloatArray, ComplexArray]:
    """Values and d/dzbar of a P1 field on a fan mesh at points."""
    corners = _locate_fan(polygon, lattice, z)
    weights, dzbar3 = _triangle_coordinates(nodes[corners], z)
    vals = solution[corners]  # (P, 3, n)
    return np.einsum("pk,pkn->pn", weights, vals), np.einsum("pk,pkn->pn", dzbar3, vals)
