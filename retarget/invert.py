"""Inverse of barycentric maps of polygons (paper §6).

A barycentric map of a source polygon ``z_j`` onto a target polygon ``f_j`` is
``f(z) = sum_j B_j(z) f_j`` with ``B_j`` the barycentric coordinates of the SOURCE
polygon. Rendering a deformed mesh needs the inverse: for a point ``w`` of the target,
the ``z`` of the source with ``f(z) = w``. :func:`invert_barycentric` solves it for many
points (and one polygon pair per point) at once.

The iteration is the paper's (§6.2), with the corrected Newton step of eq. 17 (the
printed form lacks a conjugate, see ``DESIGN.md``)::

    e = w - f(z)
    d = (conj(f_z) e - f_zbar conj(e)) / (|f_z|^2 - |f_zbar|^2)
    z <- z + d

started at the *reverse map* of ``w`` (the barycentric map with source and target
exchanged). For the three-point families (``wachspress``, ``mean_value``, ``laplace``) the
derivatives come from the gamma form (eq. 16, 18): with ``a_j = fhat_j / e_j`` the ratio
of target to source edge ``j`` and ``gamma_j`` the gamma functions of the source polygon,

    f(z)  = sum_j gamma_j S_j(z) / sum_j gamma_j,   S_j(z) = f_j + a_j (z - z_j),
    f_z  ~= sum_j gamma_j a_j / sum_j gamma_j,      f_zbar ~= 0,

so the step is ``d = e / f_z`` and one evaluation of the gamma functions gives both the
residual and the step. The first identity is exact (checked to 1e-13 in the tests);
the second is approximation 18, good when ``f`` is close to conformal.

Safeguards, per point:

* where approximation 18 stalls (the residual shrinks by less than half in a step), or
  the gamma form is not finite (a point on an edge line), the point switches to Newton
  with the exact Jacobian ``f_z = sum f_j conj(dB_j/dzbar)``,
  ``f_zbar = sum f_j dB_j/dzbar`` from :func:`retarget.coordinates.barycentric_coordinates`,
  damped by backtracking on ``|e|`` (halve the step until the residual decreases);
* the other families use the exact Jacobian from the start;
* a point stops when ``|f(z) - w| <= tol`` (converged), after ``max_iter`` steps, or when
  backtracking cannot decrease its residual; the result keeps the best iterate and says
  which points converged. Nothing is reported as converged that was not checked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from retarget._validate import check_integer
from retarget.coordinates import (
    FAMILIES,
    THREE_POINT_EXPONENT,
    barycentric_coordinates,
    regular_polygon,
    signed_area,
)

__all__ = [
    "FIG10_TARGET",
    "InversionResult",
    "fig10_statistics",
    "inversion_statistics",
    "invert_barycentric",
    "preimages_inside",
    "reverse_map",
    "smooth_warp",
]

ComplexArray = NDArray[np.complex128]
FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

#: A point leaves approximation 18 for the exact Jacobian when a step shrinks its
#: residual by less than this factor.
STALL_RATIO = 0.5
#: Step halvings tried by the damped exact Newton before a point is given up.
MAX_BACKTRACKS = 12

#: How far outside its source polygon a rendered pixel's preimage may lie (source
#: units): the polygon's formula extended past it is not the mesh's map there, while
#: within the margin it differs from the neighbouring polygon's map by a fraction of
#: the margin (the two agree on their edge). Used by :func:`preimages_inside` and by
#: the compiled renderer (:mod:`retarget._raster`).
INSIDE_MARGIN = 0.02
#: Fractions of the way from the centroid to each vertex and edge midpoint at which
#: :func:`preimages_inside` seeds Newton again.
SEED_FRACTIONS = (0.3, 0.6, 0.9)
#: Seeds of least forward residual tried, best first.
SEED_TRIES = 4


@dataclass(frozen=True)
class InversionResult:
    """Result of :func:`invert_barycentric`.

    Attributes
    ----------
    points : (P,) complex array
        The source points ``z`` found (the best iterate where not converged).
    iterations : (P,) int array
        Newton steps taken per point (0 if the start already met ``tol``).
    converged : (P,) bool array
        ``|f(points) - w| <= tol``.
    residuals : (P,) float array
        ``|f(points) - w|``, in the units of the target.
    """

    points: ComplexArray
    iterations: IntArray
    converged: NDArray[np.bool_]
    residuals: FloatArray


def invert_barycentric(
    source: ArrayLike,
    target: ArrayLike,
    points: ArrayLike,
    coordinates: str = "mean_value",
    *,
    tol: float = 1e-9,
    max_iter: int = 50,
) -> InversionResult:
    """Invert the barycentric map of a source polygon onto a target polygon.

    Parameters
    ----------
    source : (n,) or (P, n) complex array
        Source polygon(s), strictly convex, counter-clockwise (positive signed area);
        one row per point for a batch.
    target : (n,) or (P, n) complex array
        Target polygon(s), vertex ``j`` the image of source vertex ``j``.
    points : (P,) complex array
        Points ``w`` of the target to pull back, normally inside the target polygon.
    coordinates : str
        One of :data:`retarget.coordinates.FAMILIES`. The slow families
        (``gordon_wixom``, ``improved_gordon_wixom``, ``harmonic``) are fine for a few
        thousand points.
    tol : float
        Absolute tolerance on ``|f(z) - w|``, in the units of the target (pixels for a
        deformed mesh). Positive and finite.
    max_iter : int
        Newton steps per point, at least 1.

    Returns
    -------
    result : InversionResult
        ``points`` (P,) complex, ``iterations`` (P,) int, ``converged`` (P,) bool,
        ``residuals`` (P,) float.

    Raises
    ------
    ValueError
        Naming ``coordinates``, ``source``, ``target``, ``points``, ``tol`` or
        ``max_iter`` when invalid.

    Examples
    --------
    >>> import numpy as np
    >>> from retarget.coordinates import regular_polygon
    >>> hexagon = regular_polygon(6)
    >>> result = invert_barycentric(hexagon, 2 * hexagon + 1, np.array([1.5 + 0.2j]))
    >>> bool(abs(result.points[0] - (0.25 + 0.1j)) < 1e-9)
    True
    """
    if coordinates not in FAMILIES:
        raise ValueError(f"coordinates must be one of {FAMILIES}, got {coordinates!r}")
    tol = _check_tol(tol)
    max_iter = check_integer(max_iter, "max_iter")
    w = _complex_array(points, "points")
    if w.ndim != 1:
        raise ValueError(f"points must be one-dimensional, got shape {w.shape}")
    src = _polygon_rows(source, "source", w.size)
    tgt = _polygon_rows(target, "target", w.size)
    if src.shape[1] != tgt.shape[1]:
        raise ValueError(
            f"target must have as many vertices as source ({src.shape[1]}), got {tgt.shape[1]}"
        )
    if not np.all(_strictly_convex(src)):
        raise ValueError(
            "source must be strictly convex with counter-clockwise vertices "
            "(positive signed area)"
        )
    if w.size == 0:
        empty = np.zeros(0)
        return InversionResult(
            empty.astype(np.complex128), empty.astype(np.intp), empty.astype(bool), empty
        )
    start = reverse_map(src, tgt, w, coordinates)
    return _newton(src, tgt, w, coordinates, start, tol, max_iter)


def reverse_map(
    source: ComplexArray, target: ComplexArray, points: ComplexArray, coordinates: str
) -> ComplexArray:
    """The paper's starting guess: the barycentric map of the target onto the source.

    Uses the same family for ``triangulated`` (then it is the exact inverse) and the
    three-point families, mean value coordinates for the slow families; rows whose
    target is not strictly convex (the coordinates are not defined there) start from
    the least-squares affine map of the target vertices onto the source vertices.

    Parameters
    ----------
    source, target : (P, n) complex array
    points : (P,) complex array

    Returns
    -------
    start : (P,) complex array
    """
    family = coordinates if coordinates in ("triangulated", *THREE_POINT_EXPONENT) else (
        "mean_value"
    )
    start = np.empty(points.shape, dtype=np.complex128)
    convex = _strictly_convex(target)
    if np.any(convex):
        values = barycentric_coordinates(target[convex], points[convex], family)
        start[convex] = np.einsum("pj,pj->p", values, source[convex])
    if not np.all(convex):
        other = ~convex
        start[other] = _affine_fit(target[other], source[other], points[other])
    return start


# ------------------------------------------------------------------------------ Newton


def _newton(
    source: ComplexArray,
    target: ComplexArray,
    w: ComplexArray,
    coordinates: str,
    start: ComplexArray,
    tol: float,
    max_iter: int,
    *,
    safeguard: bool = True,
) -> InversionResult:
    """The safeguarded iteration; trusts its inputs (all (P, n) / (P,), P > 0).

    With ``safeguard=False`` (three-point families only) it is the paper's plain
    iteration with approximation 18 and no fallback, for reproducing Fig. 10.
    """
    count = w.size
    z = start.astype(np.complex128, copy=True)
    best = z.copy()
    best_residual = np.full(count, np.inf)
    previous = np.full(count, np.inf)
    iterations = np.zeros(count, dtype=np.intp)
    converged = np.zeros(count, dtype=bool)
    stopped = np.zeros(count, dtype=bool)  # given up: no further progress possible
    gamma_form = coordinates in THREE_POINT_EXPONENT
    exponent = THREE_POINT_EXPONENT.get(coordinates, 1)
    exact = np.full(count, not gamma_form)  # uses the damped exact Jacobian
    if gamma_form:
        ratio, offset = _edge_similarities(source, target)
        closed = np.concatenate([source, source[:, :1]], axis=1)
    active = np.arange(count)
    for step in range(max_iter + 1):
        move = step < max_iter
        approx = active[~exact[active]]
        if approx.size:
            f, f_z = _gamma_map(
                closed[approx], ratio[approx], offset[approx], z[approx], exponent
            )
            e = w[approx] - f
            res = np.abs(e)
            finite = np.isfinite(res) & np.isfinite(f_z) & (f_z != 0)
            res = np.where(finite, res, np.inf)
            _keep_best(approx, res, z, best, best_residual)
            done = res <= tol
            converged[approx[done]] = True
            if safeguard:
                stalled = ~done & (~finite | (res > STALL_RATIO * previous[approx]))
                exact[approx[stalled]] = True
                go = ~done & ~stalled
            else:
                stopped[approx[~finite]] = True
                go = ~done & finite
            previous[approx] = res
            if move:
                z[approx[go]] += e[go] / f_z[go]
                iterations[approx[go]] += 1
        strict = active[exact[active]]
        if strict.size:
            _exact_step(
                source, target, w, coordinates, z, strict, best, best_residual, converged,
                stopped, iterations, tol, move=move,
            )
        active = active[~converged[active] & ~stopped[active]]
        if active.size == 0:
            break
    # Report the exact residual of the best iterate of every unconverged point.
    idx = np.flatnonzero(~converged)
    if idx.size:
        res = np.abs(_forward(source[idx], target[idx], best[idx], coordinates) - w[idx])
        res = np.where(np.isfinite(res), res, np.inf)
        best_residual[idx] = res
        converged[idx] = res <= tol
    return InversionResult(best, iterations, converged, best_residual)


def preimages_inside(
    source: ComplexArray,
    target: ComplexArray,
    w: ComplexArray,
    coordinates: str,
    result: InversionResult,
    tol: float,
    max_iter: int,
) -> tuple[ComplexArray, NDArray[np.bool_], NDArray[np.bool_]]:
    """Preimages of ``w`` inside their source polygons, from a first inversion.

    A polygon's formula extended past the polygon is not the mesh's map there, and on a
    strongly distorted target Newton can converge to such a spurious preimage outside the
    polygon, or stall. Every point of ``result`` outside its (convex) source polygon by
    more than :data:`INSIDE_MARGIN`, or not converged, runs Newton again from seeds
    spread over the polygon (the centroid ``c`` and ``c + a (s - c)`` for every vertex
    and edge midpoint ``s``, ``a`` in :data:`SEED_FRACTIONS`), the :data:`SEED_TRIES` of
    least forward residual in turn, until it converges inside.

    Parameters
    ----------
    source, target : (P, n) complex array
        One polygon pair per point, the source convex.
    w : (P,) complex array
    coordinates : str
    result : InversionResult
        The first inversion of ``w``.
    tol : float
    max_iter : int

    Returns
    -------
    points : (P,) complex array
        The first inversion's points where they were inside and converged; else the
        first converged solution inside, else the inside one of least residual, else the
        first inversion's point.
    converged : (P,) bool array
        ``|f(points) - w| <= tol``.
    inside : (P,) bool array
        ``points`` within :data:`INSIDE_MARGIN` of the source polygon.
    """
    points = result.points.copy()
    converged = result.converged.copy()
    inside = _inside_polygon(source, points)
    retry = np.flatnonzero(~(inside & converged))
    if retry.size == 0:
        return points, converged, inside
    src, tgt, target_points = source[retry], target[retry], w[retry]
    centre = src.mean(axis=1)
    # Vertices and edge midpoints: the seeds lie on the spokes to them.
    spokes = np.concatenate([src, 0.5 * (src + np.roll(src, -1, axis=1))], axis=1)
    fractions = np.asarray(SEED_FRACTIONS)
    seeds = np.concatenate([
        centre[:, None],
        (centre[:, None, None] + fractions[None, None, :] * (
            spokes - centre[:, None])[:, :, None]).reshape(retry.size, -1),
    ], axis=1)
    count = seeds.shape[1]
    images = _forward(np.repeat(src, count, axis=0), np.repeat(tgt, count, axis=0),
                      seeds.ravel(), coordinates).reshape(retry.size, count)
    residual = np.abs(images - target_points[:, None])
    ranked = np.argsort(np.where(np.isfinite(residual), residual, np.inf), axis=1)
    best_residual = np.where(inside[retry], result.residuals[retry], np.inf)
    searching = np.ones(retry.size, dtype=bool)  # not yet converged inside
    for attempt in range(min(SEED_TRIES, count)):
        rows = np.flatnonzero(searching)
        if rows.size == 0:
            break
        start = seeds[rows, ranked[rows, attempt]]
        again = _newton(src[rows], tgt[rows], target_points[rows], coordinates, start, tol,
                        max_iter)
        within = _inside_polygon(src[rows], again.points)
        better = within & (again.residuals < best_residual[rows])
        chosen = rows[better]
        best_residual[chosen] = again.residuals[better]
        points[retry[chosen]] = again.points[better]
        converged[retry[chosen]] = again.converged[better]
        inside[retry[chosen]] = True
        searching[chosen[again.converged[better]]] = False
    return points, converged, inside


def _inside_polygon(polygons: ComplexArray, z: ComplexArray) -> NDArray[np.bool_]:
    """Whether each ``z`` lies in its convex polygon (either orientation), or within
    :data:`INSIDE_MARGIN` of it; NaN is outside."""
    edges = np.roll(polygons, -1, axis=1) - polygons
    cross = np.imag(np.conj(edges) * (z[:, None] - polygons)) / np.abs(edges)
    orientation = np.sign(signed_area(polygons))
    return np.all(orientation[:, None] * cross >= -INSIDE_MARGIN, axis=1)


def _keep_best(
    idx: IntArray, res: FloatArray, z: ComplexArray, best: ComplexArray, best_residual: FloatArray
) -> None:
    better = res < best_residual[idx]
    best[idx[better]] = z[idx[better]]
    best_residual[idx[better]] = res[better]


def _exact_step(
    source: ComplexArray,
    target: ComplexArray,
    w: ComplexArray,
    coordinates: str,
    z: ComplexArray,
    idx: IntArray,
    best: ComplexArray,
    best_residual: FloatArray,
    converged: NDArray[np.bool_],
    stopped: NDArray[np.bool_],
    iterations: IntArray,
    tol: float,
    *,
    move: bool,
) -> None:
    """Evaluate points ``idx`` and take one damped exact Newton step (arrays in place).

    The step is halved until ``|e|`` decreases; a point no step length improves is
    marked ``stopped``.
    """
    src, tgt, zi = source[idx], target[idx], z[idx]
    values, dzbar = _coordinates(src, zi, coordinates, derivatives=True)
    e = w[idx] - np.einsum("pj,pj->p", values, tgt)
    res = np.abs(e)
    res = np.where(np.isfinite(res), res, np.inf)
    _keep_best(idx, res, z, best, best_residual)
    done = res <= tol
    converged[idx[done]] = True
    if not move:
        return
    keep = ~done & np.isfinite(res)
    stopped[idx[~done & ~keep]] = True
    idx, src, tgt, zi, e, res = idx[keep], src[keep], tgt[keep], zi[keep], e[keep], res[keep]
    dzbar = dzbar[keep]
    f_z = np.einsum("pj,pj->p", np.conj(dzbar), tgt)
    f_zbar = np.einsum("pj,pj->p", dzbar, tgt)
    jacobian = np.abs(f_z) ** 2 - np.abs(f_zbar) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        d = (np.conj(f_z) * e - f_zbar * np.conj(e)) / jacobian
    # Singular Jacobian: the steepest descent direction of |e|^2 / 2 instead.
    singular = ~np.isfinite(d)
    d[singular] = (np.conj(f_z) * e + f_zbar * np.conj(e))[singular]
    length = np.ones(idx.size)
    pending = np.arange(idx.size)
    for _ in range(MAX_BACKTRACKS):
        if pending.size == 0:
            break
        trial = zi[pending] + length[pending] * d[pending]
        forward = _forward(src[pending], tgt[pending], trial, coordinates)
        trial_res = np.abs(w[idx[pending]] - forward)
        good = np.isfinite(trial_res) & (trial_res < res[pending])
        z[idx[pending[good]]] = trial[good]
        iterations[idx[pending[good]]] += 1
        pending = pending[~good]
        length[pending] *= 0.5
    stopped[idx[pending]] = True


def _edge_similarities(
    source: ComplexArray, target: ComplexArray
) -> tuple[ComplexArray, ComplexArray]:
    """``a_j = fhat_j / e_j`` and ``c_j = f_j - a_j z_j``, so ``S_j(z) = c_j + a_j z``."""
    ratio = (np.roll(target, -1, axis=1) - target) / (np.roll(source, -1, axis=1) - source)
    return ratio, target - ratio * source


def _gamma_map(
    source: ComplexArray,
    ratio: ComplexArray,
    offset: ComplexArray,
    z: ComplexArray,
    exponent: int,
) -> tuple[ComplexArray, ComplexArray]:
    """``f(z)`` (exact) and ``f_z`` (approximation 18) from the gamma form.

    ``gamma_j = e_j / Im(conj(r_j) r_{j+1}) (|r_{j+1}|^p / r_{j+1} - |r_j|^p / r_j)``,
    ``r_j = z_j - z`` (as :func:`retarget.coordinates.gamma_coordinates`). ``source`` is
    ``(P, n + 1)``, its first vertex repeated at the end, so the cyclic shifts are views.
    """
    r = source - z[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        if exponent == 1:
            q = np.conj(r) / np.abs(r)
        elif exponent == 0:
            q = 1 / r
        else:
            q = np.conj(r)
        here, after = r[:, :-1], r[:, 1:]
        cross = here.real * after.imag - here.imag * after.real
        gamma = (after - here) / cross * (q[:, 1:] - q[:, :-1])
        total = gamma.sum(axis=1)
        f_z = np.einsum("pj,pj->p", gamma, ratio) / total
        f = np.einsum("pj,pj->p", gamma, offset) / total + f_z * z
    return f, f_z


def _forward(
    source: ComplexArray, target: ComplexArray, z: ComplexArray, coordinates: str
) -> ComplexArray:
    """``f(z) = sum_j B_j(z) f_j`` with one polygon pair per point."""
    return np.einsum("pj,pj->p", _coordinates(source, z, coordinates), target)


def _coordinates(
    source: ComplexArray, z: ComplexArray, coordinates: str, *, derivatives: bool = False
):
    """:func:`barycentric_coordinates` for one source polygon per point, any family.

    ``harmonic`` takes one polygon per call: rows are grouped by shape up to
    translation (a mesh of identical polygons is one group).
    """
    if coordinates != "harmonic":
        return barycentric_coordinates(source, z, coordinates, derivatives=derivatives)
    centre = source.mean(axis=1)
    local = source - centre[:, None]
    scale = np.abs(local).max()
    keys = np.round(np.concatenate([local.real, local.imag], axis=1) / scale * 1e9)
    _, group = np.unique(keys, axis=0, return_inverse=True)
    group = group.ravel()
    values = np.zeros(source.shape)
    dzbar = np.zeros(source.shape, dtype=np.complex128)
    for g in range(group.max() + 1):  # one call per distinct polygon shape
        rows = np.flatnonzero(group == g)
        out = barycentric_coordinates(
            local[rows[0]], z[rows] - centre[rows], "harmonic", derivatives=derivatives
        )
        if derivatives:
            values[rows], dzbar[rows] = out
        else:
            values[rows] = out
    return (values, dzbar) if derivatives else values


def _affine_fit(source: ComplexArray, target: ComplexArray, points: ComplexArray) -> ComplexArray:
    """Least-squares real-affine map ``z -> a z + b conj(z) + c`` of source onto target rows."""
    centre_s = source.mean(axis=1, keepdims=True)
    centre_t = target.mean(axis=1, keepdims=True)
    u, v = source - centre_s, target - centre_t
    # Normal equations of v = a u + b conj(u): [[<u,u>, <u,ub>], [<ub,u>, <ub,ub>]].
    uu = np.sum(np.abs(u) ** 2, axis=1)
    u2 = np.sum(u * u, axis=1)  # <conj(u), u> pairing: sum conj(ub) u = sum u u
    uv = np.sum(np.conj(u) * v, axis=1)
    ubv = np.sum(u * v, axis=1)
    det = uu**2 - np.abs(u2) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (uu * uv - np.conj(u2) * ubv) / det
        b = (uu * ubv - u2 * uv) / det
    bad = ~np.isfinite(a) | ~np.isfinite(b)
    a = np.where(bad, 1.0, a)
    b = np.where(bad, 0.0, b)
    p = points - centre_s[:, 0]
    return centre_t[:, 0] + a * p + b * np.conj(p)


# -------------------------------------------------------------------------- validation


def _check_tol(tol: float) -> float:
    try:
        value = float(tol)
    except (TypeError, ValueError):
        raise ValueError(f"tol must be a positive finite number, got {tol!r}") from None
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"tol must be a positive finite number, got {tol!r}")
    return value


def _complex_array(values: ArrayLike, name: str) -> ComplexArray:
    array = np.asarray(values)
    if not (np.issubdtype(array.dtype, np.number) and not np.issubdtype(array.dtype, np.bool_)):
        raise ValueError(f"{name} must be a numeric (complex) array, got dtype {array.dtype}")
    array = np.atleast_1d(array.astype(np.complex128))
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    return array


def _polygon_rows(polygon: ArrayLike, name: str, count: int) -> ComplexArray:
    poly = _complex_array(polygon, name)
    if poly.ndim not in (1, 2) or poly.shape[-1] < 3:
        raise ValueError(f"{name} must have shape (n,) or (P, n) with n >= 3, got {poly.shape}")
    if poly.ndim == 2 and poly.shape[0] != count:
        raise ValueError(f"{name} has {poly.shape[0]} rows but points has {count} entries")
    return np.broadcast_to(poly, (count, poly.shape[-1]))


def _strictly_convex(polygons: ComplexArray) -> NDArray[np.bool_]:
    """Rows that are strictly convex and counter-clockwise (as coordinates.py demands)."""
    edges = np.roll(polygons, -1, axis=-1) - polygons
    turns = np.imag(np.conj(edges) * np.roll(edges, -1, axis=-1))
    scale = np.max(np.abs(edges), axis=-1, keepdims=True) ** 2
    return np.all(turns > 1e-12 * scale, axis=-1)


# ---------------------------------------------------------------------- paper, Fig. 10


def _polygon_interior_points(polygon: ComplexArray, level: int) -> ComplexArray:
    """Vertices of a uniform triangulation of a polygon's interior (fan about its centre,
    each fan triangle cut into ``level**2``), the boundary excluded."""
    centre = polygon.mean()
    a, b = np.meshgrid(np.arange(level + 1), np.arange(level + 1), indexing="ij")
    keep = (a + b <= level) & (a + b < level) & (b >= 1)  # spoke j once, boundary out
    a, b = a[keep], b[keep]
    spokes = polygon - centre
    points = centre + (
        a[None, :] * spokes[:, None] + b[None, :] * np.roll(spokes, -1)[:, None]
    ) / level
    return np.concatenate([[centre], points.ravel()])


#: The distorted hexagon of :func:`fig10_statistics` (vertices of the unit hexagon moved
#: by up to 0.3 circumradii).
FIG10_TARGET = np.array(
    [0.75 - 0.13j, 0.53 + 0.92j, -0.95 + 1.01j, -1.0 + 0.14j, -0.31 - 0.45j, 0.45 - 0.82j]
)


def smooth_warp(points: ArrayLike, width: float, height: float) -> ComplexArray:
    """A smooth retarget-like warp of the rectangle ``[0, width] x [0, height]``.

    A horizontal squeeze to 0.7 with a vertical sinusoidal bend of amplitude 2% of the
    width, vanishing on the top and bottom sides:
    ``x' = 0.7 x``, ``y' = y + 0.02 width sin(2 pi x / width) sin(pi y / height)``.
    """
    z = np.asarray(points, dtype=np.complex128)
    x, y = z.real, z.imag
    bend = 0.02 * width * np.sin(2 * np.pi * x / width) * np.sin(np.pi * y / height)
    return 0.7 * x + 1j * (y + bend)


def inversion_statistics(
    source: ComplexArray, target: ComplexArray, level: int, tol_relative: float
) -> dict[str, dict[str, float]]:
    """Iteration counts for inverting source -> target polygon pairs (rows) at the
    vertices of a triangulation of each target's interior, plain and safeguarded.

    Parameters
    ----------
    source, target : (F, n) complex array
    level : int
        Subdivisions of each fan triangle of a target.
    tol_relative : float
        Stopping rule ``|f(z) - w| < tol_relative * R``, R the target's circumradius
        about its vertex centroid.

    Returns
    -------
    stats : dict
        ``{"plain": {...}, "safeguarded": {...}}`` with ``mean``, ``max`` (iterations),
        ``converged`` (fraction) and ``points``.
    """
    w = np.stack([_polygon_interior_points(t, level) for t in target])  # (F, K)
    per = w.shape[1]
    rows = np.repeat(np.arange(target.shape[0]), per)
    w = w.ravel()
    size = np.abs(target - target.mean(axis=1, keepdims=True)).max(axis=1)[rows]
    src, tgt = source[rows], target[rows]
    start = reverse_map(src, tgt, w, "mean_value")
    stats: dict[str, dict[str, float]] = {}
    for mode, safeguard in (("plain", False), ("safeguarded", True)):
        # A per-point tolerance: run the iteration with the smallest, then judge each
        # point by its own (the plain iteration's steps do not depend on tol).
        result = _newton(
            src, tgt, w, "mean_value", start, float(tol_relative * size.min()), 50,
            safeguard=safeguard,
        )
        stats[mode] = {
            "mean": float(result.iterations.mean()),
            "max": float(result.iterations.max()),
            "converged": float(np.mean(result.residuals < tol_relative * size)),
            "points": float(w.size),
        }
    return stats


def fig10_statistics(level: int = 12, tol_relative: float = 1e-6) -> dict[str, dict[str, float]]:
    """Reproduce the iteration counts of the paper's Fig. 10 and of a near-conformal mesh.

    ``"distorted"``: the mean value map of the regular unit hexagon onto
    :data:`FIG10_TARGET`, inverted at the vertices of a uniform triangulation of the
    target's interior (each of its 6 fan triangles cut into ``level**2``; 397 points for
    ``level=12``), started from the reverse map, stopped when
    ``|f(z) - w| < tol_relative * R`` (R the target's circumradius). ``"smooth_warp"``:
    every cell of a hexagon mesh (edge 28) of a 1224 x 816 rectangle under
    :func:`smooth_warp`, ``level // 3`` subdivisions per cell.

    Returns
    -------
    stats : dict
        ``{"distorted_plain": {...}, "distorted_safeguarded": ..., "smooth_warp_plain":
        ..., "smooth_warp_safeguarded": ...}``, each with ``mean``, ``max``,
        ``converged``, ``points``.
    """
    from retarget.mesh import regular_mesh

    hexagon = regular_polygon(6)
    stats: dict[str, dict[str, float]] = {}
    for mode, value in inversion_statistics(
        hexagon[None], FIG10_TARGET[None], level, tol_relative
    ).items():
        stats[f"distorted_{mode}"] = value
    mesh = regular_mesh("hexagon", 1224, 816, 28.0)
    cells = mesh.vertices[mesh.faces]
    warped = smooth_warp(cells, mesh.width, mesh.height)
    for mode, value in inversion_statistics(
        cells, warped, max(level // 3, 1), tol_relative
    ).items():
        stats[f"smooth_warp_{mode}"] = value
    return stats
