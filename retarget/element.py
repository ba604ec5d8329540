"""Conformal energy matrix of one regular polygon (paper eq. 12, §4, Tables 1-2).

For barycentric coordinates ``B_j`` on a polygon P, the conformal energy of the map
``f = sum_j B_j w_j`` is ``w* C w`` with

    C_jk = 2 * integral_P conj(dB_j/dzbar) * (dB_k/dzbar) dA,

the normalisation of the paper's Tables 1 and 2. The energy is invariant under
translation, rotation and scaling of P, so one matrix per (n, coordinates) serves every
cell of a mesh of identical regular polygons; :func:`conformal_matrix` caches it.

How each family is integrated:

* ``triangulated``: exactly, as the sum of the rank-one triangle matrices (eq. 8) of the
  fan of diagonals from vertex 0.
* ``harmonic``: P1 finite elements on uniformly refined fan triangulations, extrapolated
  (Richardson) over four refinements; :func:`harmonic_matrix_estimate` reports the
  estimated error.
* every other family: a tensor Gauss-Legendre rule on the cells cut out of P by its
  diagonals (Gordon-Wixom is only piecewise smooth across vertex-to-vertex lines), each
  cell split into triangles collapsed (Duffy) onto their corners with a cubic radial
  grading, so that the log-singular gradients of MLS at the vertices are integrated
  accurately. :func:`quadrature_error_estimate` compares two rule orders.
"""

from __future__ import annotations

from functools import cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from retarget._validate import check_integer
from retarget.coordinates import (
    FAMILIES,
    barycentric_coordinates,
    fan_mesh,
    harmonic_boundary_solve,
    regular_polygon,
)

__all__ = [
    "ELEMENT_SIDES",
    "conformal_matrix",
    "deform_polygon",
    "harmonic_matrix_estimate",
    "polygon_conformal_matrix",
    "quadrature_error_estimate",
    "spectral_matrix",
    "spectrum",
]

ELEMENT_SIDES: tuple[int, ...] = (3, 4, 6)

ComplexMatrix = NDArray[np.complex128]

#: Gauss-Legendre points per direction on each Duffy square.
QUADRATURE_ORDER = 12
#: Radial grading exponent towards each cell corner.
QUADRATURE_GRADING = 3
#: Fan refinements used for the harmonic matrix; the last is the finest.
HARMONIC_LEVELS: tuple[int, ...] = (24, 48, 96, 192)


def conformal_matrix(n: int, coordinates: str = "mean_value") -> ComplexMatrix:
    """The n x n conformal energy matrix of the regular n-gon (paper eq. 12).

    The polygon is the n-th roots of unity in counter-clockwise order; since the energy
    is similarity invariant, the matrix applies to every regular n-gon whose vertices
    are listed counter-clockwise, starting anywhere (the matrix is circulant).

    Parameters
    ----------
    n : int
        3, 4 or 6.
    coordinates : str
        One of :data:`retarget.coordinates.FAMILIES`.

    Returns
    -------
    matrix : (n, n) complex128 array
        Hermitian positive semi-definite, null space spanned by ``1`` and ``z``.
        Read-only: the same cached array is returned on every call.

    Raises
    ------
    ValueError
        If ``n`` or ``coordinates`` is not supported.
    """
    if n not in ELEMENT_SIDES:
        raise ValueError(f"n must be one of {ELEMENT_SIDES}, got {n!r}")
    if coordinates not in FAMILIES:
        raise ValueError(f"coordinates must be one of {FAMILIES}, got {coordinates!r}")
    return _cached_matrix(int(n), coordinates)


def polygon_conformal_matrix(
    polygon: ArrayLike, coordinates: str = "mean_value", *, order: int = QUADRATURE_ORDER
) -> ComplexMatrix:
    """The conformal energy matrix of any convex polygon, by quadrature.

    Parameters
    ----------
    polygon : (n,) complex array
        Counter-clockwise vertices of a strictly convex polygon.
    coordinates : str
        Any family except ``harmonic`` (use :func:`conformal_matrix` for regular polygons).
    order : int
        Gauss-Legendre points per direction on each quadrature cell.

    Returns
    -------
    matrix : (n, n) complex128 array
    """
    if coordinates not in FAMILIES or coordinates == "harmonic":
        allowed = tuple(f for f in FAMILIES if f != "harmonic")
        raise ValueError(f"coordinates must be one of {allowed}, got {coordinates!r}")
    order = check_integer(order, "order", minimum=2)
    poly = np.asarray(polygon, dtype=np.complex128)
    barycentric_coordinates(poly, poly[:1], coordinates)  # validates the polygon
    if coordinates == "triangulated":
        return _triangulated_matrix(poly)
    return _quadrature_matrix(poly, coordinates, order)


def spectral_matrix(n: int, eigenvalues: ArrayLike) -> ComplexMatrix:
    """A circulant energy matrix with a chosen spectrum (paper eq. 13, §4.5).

    ``C = sum_{k=3..n} lambda_k phi_k phi_k^* / n`` with the Fourier vectors
    ``phi_k[j] = omega^((j-1)(k-1))``, so that ``phi_k`` is an eigenvector with eigenvalue
    ``lambda_k``; ``phi_1 = 1`` and ``phi_2 = z`` stay in the null space. With n = 4,
    ``eigenvalues = (large, 1)`` gives the parallelogram energy of Fig. 4 (the mode
    ``phi_3 = (1, -1, 1, -1)`` is forbidden, leaving affine maps) and ``(eps, 1)`` the
    crossgram energy (only ``conj(z)`` costs). The paper's §4.5 names the two cases the
    other way round; the spectrum decides, and the tests check the shapes.

    Parameters
    ----------
    n : int
        Number of vertices, at least 3.
    eigenvalues : (n - 2,) float array
        ``lambda_3, ..., lambda_n``, each positive.

    Returns
    -------
    matrix : (n, n) complex128 array
    """
    n = check_integer(n, "n", minimum=3)
    lam = np.asarray(eigenvalues, dtype=np.float64)
    if lam.shape != (n - 2,):
        raise ValueError(f"eigenvalues must have n - 2 = {n - 2} entries, got shape {lam.shape}")
    if not np.all(np.isfinite(lam)) or np.any(lam <= 0):
        raise ValueError("eigenvalues must be finite and positive")
    phi = _fourier_vectors(n)
    full = np.concatenate([[0.0, 0.0], lam])
    return (phi * full) @ phi.conj().T / n


def spectrum(matrix: ArrayLike) -> NDArray[np.float64]:
    """Eigenvalues of a circulant n x n matrix on its Fourier vectors, in Fourier order.

    Returns ``lambda_1..lambda_n`` with ``lambda_k = phi_k^* C phi_k / n``; for an exact
    conformal matrix ``lambda_1 = lambda_2 = 0`` and ``lambda_n = sin(2 pi / n)``.
    """
    c = np.asarray(matrix, dtype=np.complex128)
    if c.ndim != 2 or c.shape[0] != c.shape[1]:
        raise ValueError(f"matrix must be square, got shape {c.shape}")
    phi = _fourier_vectors(c.shape[0])
    return np.real(np.einsum("jk,jl,lk->k", phi.conj(), c, phi)) / c.shape[0]


def quadrature_error_estimate(n: int, coordinates: str) -> float:
    """Largest entry difference between the default rule and one of 1.5x the order."""
    polygon = regular_polygon(n)
    fine = _quadrature_matrix(polygon, coordinates, QUADRATURE_ORDER * 3 // 2)
    return float(np.max(np.abs(conformal_matrix(n, coordinates) - fine)))


def harmonic_matrix_estimate(
    n: int, levels: tuple[int, ...] = HARMONIC_LEVELS
) -> tuple[ComplexMatrix, float, list[ComplexMatrix]]:
    """Harmonic conformal matrix by P1 FEM and Richardson extrapolation.

    The P1 energy converges from above; on these fan meshes the error expands in
    ``h^2, h^3, h^4`` (``h^3`` from the ``r^(n/(n-2))`` corner singularity), so the four
    refinements fix those three terms. The error estimate is the largest entry difference
    between that extrapolation and the one from the three finest levels with ``h^2, h^3``.

    Returns
    -------
    matrix : (n, n) complex array
    error : float
        Estimated largest entry error.
    raw : list of (n, n) complex arrays
        The plain P1 matrix at each level, coarse to fine.
    """
    polygon = regular_polygon(n)
    raw = [_p1_harmonic_matrix(polygon, level) for level in levels]
    h = 1.0 / np.asarray(levels, dtype=np.float64)
    best = _richardson(raw, h, (2, 3, 4))
    check = _richardson(raw[1:], h[1:], (2, 3))
    return best, float(np.max(np.abs(best - check))), raw


# ---------------------------------------------------------------------------- internals


@cache
def _cached_matrix(n: int, coordinates: str) -> ComplexMatrix:
    polygon = regular_polygon(n)
    if coordinates == "harmonic":
        matrix = harmonic_matrix_estimate(n)[0]
    elif coordinates == "triangulated":
        matrix = _triangulated_matrix(polygon)
    else:
        matrix = _quadrature_matrix(polygon, coordinates, QUADRATURE_ORDER)
    matrix = (matrix + matrix.conj().T) / 2  # remove round-off asymmetry only
    matrix.setflags(write=False)
    return matrix


def _fourier_vectors(n: int) -> ComplexMatrix:
    j = np.arange(n)
    return np.exp(2j * np.pi * np.outer(j, j) / n)  # column k-1 is phi_k


def _triangulated_matrix(polygon: NDArray[np.complex128]) -> ComplexMatrix:
    """Sum of the triangle matrices of the fan of diagonals from vertex 0 (eq. 8)."""
    n = polygon.shape[0]
    k = np.arange(1, n - 1)
    corners = np.stack([np.zeros_like(k), k, k + 1], axis=1)  # (n - 2, 3)
    tri = polygon[corners]
    opposite = np.roll(tri, -2, axis=1) - np.roll(tri, -1, axis=1)
    area = np.imag(np.conj(tri[:, 1] - tri[:, 0]) * (tri[:, 2] - tri[:, 0])) / 2
    # dB_j/dzbar = i e_j / (4 A) on each triangle; C_jk = 2 A conj(D_j) D_k.
    local = np.conj(opposite)[:, :, None] * opposite[:, None, :] / (8 * area[:, None, None])
    matrix = np.zeros((n, n), dtype=np.complex128)
    np.add.at(
        matrix,
        (np.repeat(corners, 3, axis=1).ravel(), np.tile(corners, (1, 3)).ravel()),
        local.ravel(),
    )
    return matrix


def _quadrature_matrix(
    polygon: NDArray[np.complex128], coordinates: str, order: int
) -> ComplexMatrix:
    points, weights = polygon_quadrature(polygon, order)
    matrix = np.zeros((polygon.size,) * 2, dtype=np.complex128)
    for chunk in np.array_split(np.arange(points.size), max(1, points.size // 20000)):
        _, dzbar = barycentric_coordinates(polygon, points[chunk], coordinates, derivatives=True)
        matrix += 2 * (dzbar.conj() * weights[chunk, None]).T @ dzbar
    return matrix


def polygon_quadrature(
    polygon: NDArray[np.complex128], order: int = QUADRATURE_ORDER
) -> tuple[NDArray[np.complex128], NDArray[np.float64]]:
    """Quadrature points and weights on a convex polygon, graded towards every corner.

    The polygon is cut along all its diagonals; each convex cell is fanned from its
    centroid and every fan triangle ``(g, a, b)`` split at the midpoint m of ``ab`` into
    ``(a, m, g)`` and ``(b, g, m)``, each mapped from the unit square by a Duffy collapse
    onto its first corner with radial grading ``u = s^3``.

    Returns
    -------
    points : (Q,) complex array
    weights : (Q,) float array
        Sum to the polygon's area.
    """
    cells = _diagonal_cells(polygon)
    triangles = []
    for cell in cells:
        g = cell.mean()
        for a, b in zip(cell, np.roll(cell, -1), strict=True):
            m = (a + b) / 2
            triangles.append((a, m, g))
            triangles.append((b, g, m))
    tri = np.array(triangles)  # (T, 3): corner p0 is the collapse point
    nodes, node_weights = np.polynomial.legendre.leggauss(order)
    s = (nodes + 1) / 2
    ws = node_weights / 2
    q = QUADRATURE_GRADING
    u = s**q
    du = q * s ** (q - 1) * ws
    uu, vv = np.meshgrid(u, s, indexing="ij")
    wu, wv = np.meshgrid(du, ws, indexing="ij")
    p0, p1, p2 = tri[:, 0, None], tri[:, 1, None], tri[:, 2, None]
    uu, vv, wgt = uu.ravel()[None], vv.ravel()[None], (wu * wv).ravel()[None]
    points = p0 + uu * (p1 - p0) + uu * vv * (p2 - p1)
    area2 = np.abs(np.imag(np.conj(p1 - p0) * (p2 - p0)))
    weights = wgt * uu * area2
    return points.ravel(), weights.ravel()


def _diagonal_cells(polygon: NDArray[np.complex128]) -> list[NDArray[np.complex128]]:
    """The convex cells into which the diagonals of a convex polygon cut it."""
    n = polygon.size
    cells = [polygon]
    for i in range(n):  # geometry setup on a handful of lines, not a hot path
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue
            cells = [part for cell in cells for part in _split(cell, polygon[i], polygon[j])]
    return cells


def _split(
    cell: NDArray[np.complex128], a: complex, b: complex
) -> list[NDArray[np.complex128]]:
    """Cut a convex polygon by the line through a and b; drop slivers."""
    direction = b - a
    side = np.imag(np.conj(direction) * (cell - a)) / abs(direction)
    tol = 1e-12 * np.max(np.abs(cell - cell.mean()))
    side[np.abs(side) < tol] = 0.0
    if np.all(side >= 0) or np.all(side <= 0):
        return [cell]
    parts: list[list[complex]] = [[], []]
    m = cell.size
    for k in range(m):
        p, q = cell[k], cell[(k + 1) % m]
        sp_, sq = side[k], side[(k + 1) % m]
        if sp_ >= 0:
            parts[0].append(p)
        if sp_ <= 0:
            parts[1].append(p)
        if sp_ * sq < 0:
            x = p + (q - p) * sp_ / (sp_ - sq)
            parts[0].append(x)
            parts[1].append(x)
    return [np.array(part) for part in parts if len(part) >= 3]


def _p1_harmonic_matrix(polygon: NDArray[np.complex128], level: int) -> ComplexMatrix:
    nodes, triangles, boundary, _ = fan_mesh(polygon, level)
    solution, _ = harmonic_boundary_solve(nodes, triangles, boundary, level)
    z = nodes[triangles]
    opposite = np.roll(z, -2, axis=1) - np.roll(z, -1, axis=1)
    area = np.imag(np.conj(z[:, 1] - z[:, 0]) * (z[:, 2] - z[:, 0])) / 2
    gradient = 1j * opposite / (4 * area[:, None])  # d/dzbar of the hat of each corner
    dzbar = np.einsum("tk,tkn->tn", gradient, solution[triangles])
    return 2 * (dzbar.conj() * area[:, None]).T @ dzbar


def _richardson(
    values: list[ComplexMatrix], h: NDArray[np.float64], powers: tuple[int, ...]
) -> ComplexMatrix:
    """Fit ``value(h) = limit + sum_p c_p h^p`` exactly through the given levels."""
    design = np.column_stack([np.ones_like(h)] + [h**p for p in powers])
    stacked = np.stack(values).reshape(len(values), -1)
    coefficients = np.linalg.solve(design, stacked)
    return coefficients[0].reshape(values[0].shape)


def deform_polygon(
    matrix: ArrayLike, fixed: ArrayLike, targets: ArrayLike
) -> NDArray[np.complex128]:
    """The most conformal deformation of one polygon with some vertices fixed (Figs. 4-5).

    Minimises ``w* C w`` over the free vertices: ``w_free = -C_ff^-1 C_fc w_fixed``
    (paper eq. 15 on a single element).

    Parameters
    ----------
    matrix : (n, n) complex array
        An element energy matrix (:func:`conformal_matrix` or :func:`spectral_matrix`).
    fixed : (k,) int array
        Indices of the constrained vertices, k >= 2, distinct.
    targets : (k,) complex array
        Their positions.

    Returns
    -------
    deformed : (n,) complex array
        All vertex positions; ``deformed[fixed] == targets``.
    """
    c = np.asarray(matrix, dtype=np.complex128)
    if c.ndim != 2 or c.shape[0] != c.shape[1]:
        raise ValueError(f"matrix must be square, got shape {c.shape}")
    n = c.shape[0]
    idx = np.asarray(fixed)
    if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
        raise ValueError("fixed must be a one-dimensional integer array")
    if idx.size < 2 or np.unique(idx).size != idx.size or idx.min() < 0 or idx.max() >= n:
        raise ValueError(f"fixed must hold at least 2 distinct indices in [0, {n})")
    w = np.asarray(targets, dtype=np.complex128)
    if w.shape != idx.shape or not np.all(np.isfinite(w)):
        raise ValueError(f"targets must be {idx.size} finite positions, one per fixed index")
    free = np.setdiff1d(np.arange(n), idx)
    deformed = np.empty(n, dtype=np.complex128)
    deformed[idx] = w
    if free.size:
        deformed[free] = -np.linalg.solve(c[np.ix_(free, free)], c[np.ix_(free, idx)] @ w)
    return deformed
