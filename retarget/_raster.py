"""Compiled per-pixel rendering kernels (numba) for :mod:`retarget.render`.

One kernel, :func:`render_faces`, rasterises every usable deformed face over its bounding
box clipped to the output and inverts the face's barycentric map at each covered pixel
centre, writing the source position into a ``(rows, cols, 2)`` float32 map. It runs in
parallel over faces, each thread taking the next :data:`CHUNK` faces in mesh order from
one atomic counter (:func:`_fetch_add`) as it finishes the last, so that no thread waits
for another with a costlier part of the mesh; a pixel belongs to at most one face by the
tie rule, so no two faces of a fold-free mesh write the same pixel, and which thread
renders a face changes nothing. Faces that may overlap (a fold,
or a face that intersects itself, with positive signed area) would race for a pixel, so
:func:`retarget.render.render` gives them to later passes in groups of disjoint bounding
boxes (a pass starts when the one before has finished), and the result is the same in
every run.

Rasterising. For pixel row ``y`` (pixel centres ``x = col``, ``y = row``) every edge is
taken from its lower to its upper endpoint (in y, ties by x), it crosses the row when
``ylow <= y < yhigh`` at ``x = xlow + (y - ylow) * slope`` with ``slope = dx / dy``: the
identical expression, in the identical floating point operations, as the crossing-number
test of :func:`retarget.render._inside_polygons`, so both paths agree bit for bit. The
sorted crossings ``x_0 <= x_1 <= ...`` (an even number) give the covered columns
``x_{2i} <= col < x_{2i+1}`` (a column is inside when an odd number of crossings lie to
its right), which handles non-convex positively oriented polygons and puts a pixel on an
edge shared by two faces in exactly one of them.

Inverting. Families 0, 1, 2 are the three-point coordinates (Wachspress, mean value,
Laplace: exponent p) in the closed form of :func:`retarget.coordinates._three_point`,
values and ``d/dzbar`` together; ``f = sum_j B_j t_j``, ``f_zbar = sum_j t_j dB_j/dzbar``,
``f_z = sum_j t_j conj(dB_j/dzbar)``. Newton with the exact Jacobian (the corrected
step of DESIGN.md), ``d = (conj(f_z) e - f_zbar conj(e)) / (|f_z|^2 - |f_zbar|^2)``, halved
until the residual ``|w - f(z)|`` decreases (at most :data:`MAX_BACKTRACKS` times; a
singular Jacobian takes the steepest descent direction), stopped at ``|w - f| <= tol``, after
``max_iter`` steps, or when no step length decreases the residual twice: a point that
stalls (a strongly distorted cell) is started once more from the face's centre, and
reported as not converged only if it stalls again.

A pixel's solution must lie in its face's source polygon (within :data:`INSIDE_MARGIN`
source pixels; the source faces are convex, so this is one half-plane test per edge, and
one comparison with the inscribed disk for most pixels): a face's formula extended past
the face is not the warp there, and on strongly distorted faces (near folds, at strong
aspect changes) Newton from a neighbour's start often converged to such a spurious
preimage outside the face, or stalled. Over 72 pipeline warps of 18 photos at four
aspect changes (0.3 MP) 38 sampled 637 pixels from up to 178 px away or from outside the
mesh with mean value coordinates, 50 sampled 10,246 with Wachspress. Such a pixel, and
one that did not converge, runs Newton again from seeds spread over the source polygon
(:func:`_seeded_inverse`, the best by forward residual first); the first converged
solution inside is taken. A pixel with no solution inside is not written by that face: it
is left to another face that claims it (a fold) or filled from the nearest covered pixel,
and counted as not converged. On 36 warps at 1 MP (9 photos, four aspect changes) this
changed 1,045 of 20.7 million pixels, each by 12 to 122 source pixels, and no other
pixel; the check cost no measurable time (CPU time, three warps, three runs each).

Coherence. The pixels of a face are visited row by row, left to right. From the fourth
pixel of a span on, the start is the quadratic extrapolation ``3 z_1 - 3 z_2 + z_3`` of
the previous three pixels' solutions, each corrected by the last inverse Jacobian applied
to its residual (so the history is much better than ``tol``), and this confident start
is checked with the values alone (no derivatives, ~40% of a full evaluation): most pixels
cost one such evaluation. A confident start that misses ``tol`` by at most
:data:`CHORD_RESIDUAL` times first takes one step with the carried Jacobian (the chord
method), its end checked with the values alone: on the faces ``"fast"`` renders pixel by
pixel (distorted ones, where 70% of the starts missed ``tol = 1e-3``) that cost two
evaluations without derivatives instead of two with, and took 6-26% off that path's
time (1 MP, three warps; ``"exact"``'s ``tol`` is mostly missed by more: 0-10%).
Otherwise (the start misses ``tol`` by more, the chord step missed, or the first three
pixels of a span) the Jacobian is evaluated and Newton proceeds; the second and third pixels
start from the previous one plus the inverse Jacobian's column ``dz/dx``, the first pixel
of a row from the first pixel of the previous row (first order), the face's first pixel
from the reverse map (the mean value map of the deformed face onto the source face) or,
if that is not finite, the source face's centroid. Points within ``1e-9`` polygon sizes
of an edge line are evaluated a hair (``1e-7`` sizes) towards the centroid, with the
exact linear interpolation where the point is on the edge itself (as
:mod:`retarget.coordinates` does).

Lattice (``"fast"``, mean value only, ``step >= 2``: :func:`_render_face_lattice`;
Wachspress and Laplace maps of distorted faces have poles and spurious preimages close
by, on which lattice points were seen to converge, so they stay per pixel). Faces
that are not convex or are far from an affine image of their source face
(:data:`AFFINE_DEVIATION`; their maps can be far from injective, Newton's answer then
depends on the start) take the per-pixel path. Otherwise, per face, on a lattice of
steps ``hx`` (columns) and ``hy`` (rows), the given step shrunk along each axis where
the face is squeezed along it (:func:`_face_step`; at 16:9 -> 1:1 and 4:3 -> 9:16 the
full step left a third of the faces over the budget, inverted pixel by pixel, and the
render took 1.3-1.5x its 4:3 -> 1:1 time; shrinking both axes by the largest stretch,
as before, took 8-11% more kernel time there and at 1:1 -> 16:9 than each axis by its
own, with 1.1-1.2x the lattice points and a slightly higher 99.9% deviation): (1) the
spans of every row, as above (a convex face has at most one per row), marked covered at
once; (2) the inverse ``g`` and its exact derivatives ``dg/dx``,
``dg/dy`` (from the Jacobian) at the points ``(i hx, j hy)`` of the global lattice that
are corners of a cell holding a covered pixel of the face; the face's own map is used
(extended past the face where a corner lies outside it), so no interpolation crosses an
edge, where the inverse has kinks; starts are second order from the previous two lattice
points of the row (or column); (3) cell by cell, every covered pixel from its cell's
interpolant (computed once per cell, as polynomials in the row's fraction of the cell;
a good cell's pixels are written by a branch-free loop per row):
bilinear in the corner values plus the quadratic correction
``- (s (hx - s) g_xx + t (hy - t) g_yy) / 2`` with ``g_xx``, ``g_yy`` from the corner
derivatives (linear in the other coordinate), exact for quadratic maps and continuous
across the face's cells. A cell is interpolated only if its four corners converged and
its a-posteriori error estimate (:func:`_cell_error`: the values against the
derivatives along each edge, ``h^3 |D^3 g| / 12``, and the asymmetry of the mixed second
differences) is at most ``budget``, and it holds no vertex of the face (the map's cone
points); the other cells' pixels are inverted one by one from the interpolant (or the
previous pixel, the nearest good corner, the reverse map, in turn while Newton fails).
In a cell whose corners converged but whose estimate missed (or that holds a vertex), a
pixel first tries the interpolant with the values alone: if the forward residual ``e``
times the largest inverse derivative at the cell's corners (a first-order bound on the
source error) is within :data:`ROUGH_BOUND` budgets, it takes the interpolant plus the
corners' inverse derivative, interpolated to the pixel, applied to ``e`` (one chord step,
no evaluation), which leaves a second-order error. Against ``"exact"`` on 13 retarget
warps at 1 MP those pixels came within 0.0087 px (99.9% within 0.0011 px), where the
uncorrected interpolant taken within one budget came within 0.011 px (99.9% 0.0087 px):
they were most of the render's 0.1% worst pixels, and the step halved its 99.9th
percentile deviation. At 1 MP the check spares 92% of those inversions (85% within one
budget).
If one of them still fails, the face is redone pixel by pixel. In this mode a Newton
step shorter than :data:`TRUST` source pixels is taken without evaluating its end.

Family 3 (``triangulated``): the deformed face's fan triangle holding the pixel (the same
wedge rule at vertex 0 as :func:`retarget.coordinates._triangulated`) gives the source
point by the exact affine inverse; its forward residual (fan triangle chosen in the
source, as the forward map does) is checked, and if it misses ``tol`` (a non-convex
deformed fan) the other fan triangles are tried. No Newton steps: 0 iterations.

Statistics per face, ``stats[f] = (inverted points, iteration sum, iteration max, not
converged)``, are reduced with numpy by the caller; the inverted points are the pixels
(per-pixel path) or the lattice points plus the pixels inverted one by one (lattice).

Compilation is lazy (first call) and cached on disk (``cache=True``, in ``__pycache__``
next to this file, or numba's user cache when that is not writable): importing this
module compiles nothing; :func:`retarget.render.warm_up` compiles with a tiny call. Every
array passed to a numba function costs reference-count updates, so the per-face data is
packed into one ``(5, n)`` array and the hot evaluation is inlined (``inline="always"``),
as are the pieces the two kernels share: the per-face setup (:func:`_face_setup`) and
the row crossings (:func:`_row_crossings`).
``error_model="numpy"``: a division by zero gives inf/NaN (handled), not an exception;
fastmath is off, so the rasteriser's crossings are the numpy engine's bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types
from numba.core import cgutils
from numba.extending import intrinsic

# Preimages inside their face (module notes), with the numpy engine's constants, which
# retarget.invert defines. numba compiles them in and its disk cache watches this file
# only: a change to them there needs this file touched.
from retarget.invert import INSIDE_MARGIN, SEED_FRACTIONS, SEED_TRIES

#: Step halvings tried before a pixel is given up.
MAX_BACKTRACKS = 12
#: Distance to an edge line, in polygon sizes, below which a point is moved off it.
NEAR_EDGE = 1e-9
#: How far such a point is moved towards the centroid, in polygon sizes.
NUDGE = 1e-7

FAMILY_CODES: dict[str, int] = {"wachspress": 0, "mean_value": 1, "laplace": 2, "triangulated": 3}


#: Safety factor of the lattice cells' error estimate.
ERROR_SAFETY = 1.0

#: Lattice cells within this many output pixels of a deformed vertex are not interpolated.
VERTEX_MARGIN = 0.0

#: Faces farther than this from an affine image of the source (in deformed radii), or
#: not convex, are rendered pixel by pixel by ``"fast"`` too.
AFFINE_DEVIATION = 0.25
#: Largest stretch of a face's inverse map (source pixels per output pixel) at which the
#: lattice keeps the full step (:func:`_face_step`).
STEP_STRETCH = 1.5

#: A rough cell's pixel takes its interpolant, corrected by one step with the corners'
#: inverse derivative, if the uncorrected value's first-order error bound is within this
#: many budgets (:func:`_render_face_lattice`).
ROUGH_BOUND = 2.0

#: Newton steps shorter than this (source pixels) are taken unverified by ``"fast"``. On
#: the faces the lattice takes (convex, near affine) the source error after such a step
#: measured at most 9e-5 px on a 1 MP retarget warp (8,160 random starts), against the
#: 0.01 px budget. Raising it from 0.02 saved 7% of the 1 MP kernel; the fast - exact
#: deviation stayed the same to four digits.
TRUST = 0.1

#: Pixels of a span before the history predictor (quadratic extrapolation) takes over.
HISTORY = 3
#: A history prediction that misses ``tol`` by at most this factor is corrected by one
#: step with the carried Jacobian, checked with values only, before Newton proper.
CHORD_RESIDUAL = 30.0

# Rows of the packed per-face array ``P`` (one array argument keeps calls cheap: numba
# reference-counts every array passed to a function).
_PX, _PY, _TX, _TY, _INV_LEN = 0, 1, 2, 3, 4


@njit(cache=True, error_model="numpy", inline="always")
def _three_point_core(P, n, p, zx, zy, derivatives):
    """Closed-form three-point map ``f = sum_j B_j t_j`` of polygon ``P[0:2]`` at ``z``.

    ``B_j = w_j / sum w``, ``w_j = (r_{j+1}^p A_{j-1} - r_j^p B_j + r_{j-1}^p A_j) /
    (A_{j-1} A_j)`` (:func:`retarget.coordinates._three_point`), ``t = P[2] + i P[3]``.
    Returns ``(fx, fy, fz_re, fz_im, fzb_re, fzb_im, min_distance)``; the derivatives are
    0 unless ``derivatives``; ``min_distance`` is the smallest distance of ``z`` to an edge
    line (the form is singular there).
    """
    min_distance = math.inf
    wsum = 0.0
    sx = 0.0  # sum w_j t_j
    sy = 0.0
    dws_re = 0.0  # sum dw_j / dzbar
    dws_im = 0.0
    s1_re = 0.0  # sum t_j dw_j
    s1_im = 0.0
    s2_re = 0.0  # sum t_j conj(dw_j)
    s2_im = 0.0
    # d_j = v_j - z; rolling values for j - 1 (m), j (0), j + 1 (1).
    dxm = P[_PX, n - 1] - zx
    dym = P[_PY, n - 1] - zy
    dx0 = P[_PX, 0] - zx
    dy0 = P[_PY, 0] - zy
    rm2 = dxm * dxm + dym * dym
    r02 = dx0 * dx0 + dy0 * dy0
    rm = math.sqrt(rm2)
    r0 = math.sqrt(r02)
    am = 0.5 * (dxm * dy0 - dym * dx0)  # A_{j-1} for j = 0
    inv_am = 1.0 / am
    inv_rm = 1.0 / rm
    inv_r0 = 1.0 / r0
    for j in range(n):
        k = j + 1 if j + 1 < n else 0
        dx1 = P[_PX, k] - zx
        dy1 = P[_PY, k] - zy
        r12 = dx1 * dx1 + dy1 * dy1
        r1 = math.sqrt(r12)
        a0 = 0.5 * (dx0 * dy1 - dy0 * dx1)  # A_j
        distance = abs(2.0 * a0) * P[_INV_LEN, j]
        min_distance = min(min_distance, distance)
        # One division for 1 / A_j and 1 / r_{j+1}.
        t = 1.0 / (a0 * r1)
        inv_a0 = t * r1
        inv_r1 = t * a0
        b0 = 0.5 * (dxm * dy1 - dym * dx1)  # B_j
        if p == 0:
            rpm = 1.0
            rp0 = 1.0
            rp1 = 1.0
        elif p == 1:
            rpm = rm
            rp0 = r0
            rp1 = r1
        else:
            rpm = rm2
            rp0 = r02
            rp1 = r12
        num = rp1 * am - rp0 * b0 + rpm * a0
        inv_den = inv_am * inv_a0
        w = num * inv_den
        wsum += w
        sx += w * P[_TX, j]
        sy += w * P[_TY, j]
        if derivatives:
            # d/dzbar: dA_{j-1} = i e_{j-1} / 4, dA_j = i e_j / 4,
            # dB_j = i (v_{j+1} - v_{j-1}) / 4, d r^p = (p / 2) r^(p - 2) (-d).
            dam_re = -0.25 * (dy0 - dym)
            dam_im = 0.25 * (dx0 - dxm)
            da0_re = -0.25 * (dy1 - dy0)
            da0_im = 0.25 * (dx1 - dx0)
            db_re = -0.25 * (dy1 - dym)
            db_im = 0.25 * (dx1 - dxm)
            num_re = -rp0 * db_re + rp1 * dam_re + rpm * da0_re
            num_im = -rp0 * db_im + rp1 * dam_im + rpm * da0_im
            if p == 1:
                cm = -0.5 * inv_rm * a0
                c0 = 0.5 * inv_r0 * b0
                c1 = -0.5 * inv_r1 * am
                num_re += c1 * dx1 + c0 * dx0 + cm * dxm
                num_im += c1 * dy1 + c0 * dy0 + cm * dym
            elif p == 2:
                num_re += -dx1 * am + dx0 * b0 - dxm * a0
                num_im += -dy1 * am + dy0 * b0 - dym * a0
            dden_re = dam_re * a0 + am * da0_re
            dden_im = dam_im * a0 + am * da0_im
            dw_re = (num_re - w * dden_re) * inv_den
            dw_im = (num_im - w * dden_im) * inv_den
            dws_re += dw_re
            dws_im += dw_im
            s1_re += P[_TX, j] * dw_re - P[_TY, j] * dw_im
            s1_im += P[_TX, j] * dw_im + P[_TY, j] * dw_re
            s2_re += P[_TX, j] * dw_re + P[_TY, j] * dw_im
            s2_im += P[_TY, j] * dw_re - P[_TX, j] * dw_im
        dxm, dym, rm, rm2, inv_rm = dx0, dy0, r0, r02, inv_r0
        dx0, dy0, r0, r02, inv_r0 = dx1, dy1, r1, r12, inv_r1
        am, inv_am = a0, inv_a0
    inv = 1.0 / wsum
    fx = sx * inv
    fy = sy * inv
    if not derivatives:
        return fx, fy, 0.0, 0.0, 0.0, 0.0, min_distance
    # f_zbar = (sum t dw - f dW) / W, f_z = (sum t conj(dw) - f conj(dW)) / W.
    fzb_re = (s1_re - (fx * dws_re - fy * dws_im)) * inv
    fzb_im = (s1_im - (fx * dws_im + fy * dws_re)) * inv
    fz_re = (s2_re - (fx * dws_re + fy * dws_im)) * inv
    fz_im = (s2_im - (fy * dws_re - fx * dws_im)) * inv
    return fx, fy, fz_re, fz_im, fzb_re, fzb_im, min_distance


@njit(cache=True, error_model="numpy")
def _near_edge(P, n, p, zx, zy, derivatives, scale, cx, cy):
    """The map at a point within ``NEAR_EDGE`` sizes of an edge line (rare path).

    Evaluated a hair towards the centroid ``c``, with the exact linear interpolation of
    the data where ``z`` is on an edge segment itself.
    """
    vx = cx - zx
    vy = cy - zy
    length = math.sqrt(vx * vx + vy * vy)
    mx, my = zx, zy
    if length > 0:
        mx = zx + vx / length * NUDGE * scale
        my = zy + vy / length * NUDGE * scale
    out = _three_point_core(P, n, p, mx, my, derivatives)
    fx, fy = out[0], out[1]
    for j in range(n):
        k = j + 1 if j + 1 < n else 0
        ex = P[_PX, k] - P[_PX, j]
        ey = P[_PY, k] - P[_PY, j]
        qx = zx - P[_PX, j]
        qy = zy - P[_PY, j]
        if abs(ex * qy - ey * qx) * P[_INV_LEN, j] <= NEAR_EDGE * scale:
            t = (ex * qx + ey * qy) * P[_INV_LEN, j] * P[_INV_LEN, j]
            if -1e-12 <= t <= 1 + 1e-12:
                t = min(max(t, 0.0), 1.0)
                fx = (1.0 - t) * P[_TX, j] + t * P[_TX, k]
                fy = (1.0 - t) * P[_TY, j] + t * P[_TY, k]
                break
    return fx, fy, out[2], out[3], out[4], out[5], out[6]


@njit(cache=True, error_model="numpy")
def _three_point_map(P, n, p, zx, zy, derivatives, scale, cx, cy):
    """``f(z)`` and (if ``derivatives``) its Wirtinger derivatives, robust on edge lines."""
    out = _three_point_core(P, n, p, zx, zy, derivatives)
    if out[6] < NEAR_EDGE * scale:
        out = _near_edge(P, n, p, zx, zy, derivatives, scale, cx, cy)
    return out


@njit(cache=True, error_model="numpy")
def _inverse_step(fz_re, fz_im, fzb_re, fzb_im, ex, ey):
    """``(conj(f_z) e - f_zbar conj(e)) / (|f_z|^2 - |f_zbar|^2)`` as (re, im, ok)."""
    jac = fz_re * fz_re + fz_im * fz_im - fzb_re * fzb_re - fzb_im * fzb_im
    nre = fz_re * ex + fz_im * ey - (fzb_re * ex + fzb_im * ey)
    nim = fz_re * ey - fz_im * ex - (fzb_im * ex - fzb_re * ey)
    if not (jac != 0.0 and math.isfinite(jac)):
        return nre, nim, False
    dx = nre / jac
    dy = nim / jac
    return dx, dy, math.isfinite(dx) and math.isfinite(dy)


@njit(cache=True, error_model="numpy", inline="always")
def _triangulated_inverse(P, n, wx, wy):
    """Exact inverse of the fan map at ``w``; returns ``(zx, zy, residual)``."""
    sx0, sy0, tx0, ty0 = P[_PX, 0], P[_PY, 0], P[_TX, 0], P[_TY, 0]
    best_x, best_y, best_res = sx0, sy0, math.inf
    # The fan triangle of the deformed face holding w, by the wedge rule at vertex 0.
    k0 = 0
    for m in range(2, n - 1):
        if (P[_TX, m] - tx0) * (wy - ty0) - (P[_TY, m] - ty0) * (wx - tx0) >= 0:
            k0 += 1
    for attempt in range(n - 2):
        k = k0 if attempt == 0 else (attempt - 1 if attempt - 1 < k0 else attempt)
        # Barycentric coordinates of w in the deformed triangle (0, k + 1, k + 2).
        bx, by = P[_TX, k + 1] - tx0, P[_TY, k + 1] - ty0
        cx, cy = P[_TX, k + 2] - tx0, P[_TY, k + 2] - ty0
        qx, qy = wx - tx0, wy - ty0
        inv = 1.0 / (bx * cy - by * cx)
        lb = (qx * cy - qy * cx) * inv
        lc = (bx * qy - by * qx) * inv
        zx = sx0 + lb * (P[_PX, k + 1] - sx0) + lc * (P[_PX, k + 2] - sx0)
        zy = sy0 + lb * (P[_PY, k + 1] - sy0) + lc * (P[_PY, k + 2] - sy0)
        # Forward check: the source fan triangle holding z and its affine map.
        j0 = 0
        for m in range(2, n - 1):
            if (P[_PX, m] - sx0) * (zy - sy0) - (P[_PY, m] - sy0) * (zx - sx0) >= 0:
                j0 += 1
        bx, by = P[_PX, j0 + 1] - sx0, P[_PY, j0 + 1] - sy0
        cx, cy = P[_PX, j0 + 2] - sx0, P[_PY, j0 + 2] - sy0
        qx, qy = zx - sx0, zy - sy0
        inv = 1.0 / (bx * cy - by * cx)
        mb = (qx * cy - qy * cx) * inv
        mc = (bx * qy - by * qx) * inv
        fx = tx0 + mb * (P[_TX, j0 + 1] - tx0) + mc * (P[_TX, j0 + 2] - tx0)
        fy = ty0 + mb * (P[_TY, j0 + 1] - ty0) + mc * (P[_TY, j0 + 2] - ty0)
        res = math.sqrt((fx - wx) ** 2 + (fy - wy) ** 2)
        if res < best_res:
            best_res, best_x, best_y = res, zx, zy
        if res <= 1e-9 * (1.0 + abs(wx) + abs(wy)):
            break
    return best_x, best_y, best_res


@njit(cache=True, parallel=True, error_model="numpy")
def render_faces(
    src_x, src_y, tgt_x, tgt_y, passes, family, tol, max_iter, step, budget, source_map,
    covered, stats, threads,
):
    """Rasterise and invert every face of ``passes`` (module notes), in parallel over faces.

    Parameters
    ----------
    src_x, src_y, tgt_x, tgt_y : (F, n) float64 arrays
        Source and deformed face vertices.
    passes : (F,) integer array
        The pass of each face: 0, not rendered (a fold-over); 1, 2, ...: rendered after
        every face of a lower pass has been (a pixel two faces claim goes to the later
        one), the faces of a pass in parallel.
    family : int
        :data:`FAMILY_CODES`.
    tol : float
    max_iter : int
    step : int
        Lattice step of ``"fast"`` (output pixels, >= 2; mean value only), or 0: invert
        every pixel.
    budget : float
        Bound on the lattice's bilinear error (source pixels) above which a cell's
        pixels are inverted one by one.
    source_map : (rows, cols, 2) float32 array, written at covered pixels
    covered : (rows, cols) uint8 array, set to 1 at covered pixels
    stats : (F, 4) int64 array, written: pixels, iteration sum, iteration max, not converged
    threads : int
        numba's thread count for the call (:func:`numba.get_num_threads` in the caller;
        compiled code that asks for it cannot be cached).
    """
    order, start, chunks, taken, finished = _schedule(passes, stats)
    n_pass = chunks.size - 1
    # Faces cost from a few to hundreds of microseconds, in patches (the squeezed side, a
    # fold): prange's static halves (measured per face, 1 MP, 14 warps) gave one of two
    # threads 1-14% more work than the other, and chunksize does not help under the omp
    # layer (its loop is static too). So each thread takes the next chunk as it finishes
    # one: 4-9% off the render on 4 of 5 warps, 2 threads. The passes run in one parallel
    # region: starting one cost up to 140 us on this 2-core machine (passive OpenMP
    # waiting), and the folds of a 1 MP warp made 4-6 passes.
    for _ in prange(max(1, min(threads, order.size))):
        for p in range(1, n_pass + 1):
            while True:
                k = _fetch_add(taken, p, 1)
                if k >= chunks[p]:
                    break
                first = start[p - 1] + k * CHUNK
                for f in order[first:min(first + CHUNK, start[p])]:
                    done = False
                    if step >= 2 and family == 1:
                        hx, hy = _face_step(src_x[f], src_y[f], tgt_x[f], tgt_y[f], step)
                        done = _render_face_lattice(
                            src_x[f], src_y[f], tgt_x[f], tgt_y[f], family, tol, max_iter,
                            hx, hy, budget, source_map, covered, stats[f],
                        )
                    if not done:
                        _render_face(
                            src_x[f], src_y[f], tgt_x[f], tgt_y[f], family, tol, max_iter,
                            source_map, covered, stats[f],
                        )
                _fetch_add(finished, p, 1)
            # The pass's last chunks, taken by other threads, finish before the next pass
            # starts. A thread waits only for chunks being rendered, so this cannot
            # deadlock however numba maps the workers onto threads.
            while _fetch_add(finished, p, 0) < chunks[p]:
                pass


#: Faces per chunk of :func:`render_faces`' dynamic schedule.
CHUNK = 4


@njit(cache=True, error_model="numpy")
def _schedule(passes, stats):
    """The schedule of :func:`render_faces`, and its ``stats`` zeroed.

    Returns ``(order, start, chunks, taken, finished)``: the faces of each pass in mesh
    order (pass ``p``'s are ``order[start[p - 1]:start[p]]``), each pass's number of
    chunks of :data:`CHUNK` faces, and the chunk counters (taken, finished) per pass. Not
    in the parallel function: numba runs each array expression there as a parallel region
    of its own (three more per call), and starting one cost 25-140 us on this 2-core
    machine (passive OpenMP waiting; the less, the busier the cores).
    """
    stats[:] = 0
    order = np.argsort(passes, kind="mergesort")
    count = np.bincount(passes)
    start = np.cumsum(count)
    chunks = (count + CHUNK - 1) // CHUNK
    taken = np.zeros(count.size, dtype=np.int64)
    finished = np.zeros(count.size, dtype=np.int64)
    return order, start, chunks, taken, finished


@intrinsic
def _fetch_add(typingctx, counter, index, value):
    """Atomically add ``value`` to ``counter[index]`` (int64 array) and return the value
    before; sequentially consistent, so that what a thread wrote before an increment is
    seen by a thread that reads the count after it."""
    sig = types.int64(counter, index, value)

    def codegen(context, builder, signature, args):
        array = context.make_array(signature.args[0])(context, builder, args[0])
        position = context.cast(builder, args[1], signature.args[1], types.intp)
        pointer = cgutils.get_item_pointer(
            context, builder, signature.args[0], array, [position]
        )
        delta = context.cast(builder, args[2], signature.args[2], types.int64)
        return builder.atomic_rmw("add", pointer, delta, "seq_cst")

    return sig, codegen


@njit(cache=True, error_model="numpy", inline="always")
def _face_step(sx, sy, tx, ty, step):
    """The lattice steps ``(hx, hy)`` of one face: ``step`` shrunk along each axis where
    the face is squeezed along it.

    The interpolation error of a cell grows as ``(hx s_x)^3`` along x (and with the mixed
    powers of ``hx s_x`` and ``hy s_y``), ``s_x = |dg/dx|`` the stretch of the inverse map
    along x (source pixels per output pixel), likewise along y; past
    :data:`STEP_STRETCH` an axis's step shrinks as ``1 / s`` so that the cells keep
    meeting the budget instead of being inverted pixel by pixel. Per axis, not by the
    largest stretch: a retarget squeezes mostly along one axis, and a 4:3 -> 9:16 warp
    (``s_x`` about 2.4) kept 3 x 3 cells where 3 x 5 meet the budget as well. ``s_x``,
    ``s_y`` are those of the least-squares affine fit of the face.
    """
    n = sx.shape[0]
    scx = scy = tcx = tcy = 0.0
    for j in range(n):
        scx += sx[j]
        scy += sy[j]
        tcx += tx[j]
        tcy += ty[j]
    scx /= n
    scy /= n
    tcx /= n
    tcy /= n
    a = b = c = px = py = qx = qy = 0.0
    for j in range(n):
        u, v = sx[j] - scx, sy[j] - scy
        a += u * u
        b += u * v
        c += v * v
        px += u * (tx[j] - tcx)
        py += u * (ty[j] - tcy)
        qx += v * (tx[j] - tcx)
        qy += v * (ty[j] - tcy)
    det = a * c - b * b
    if not det > 0:
        return step, step
    # The fit t - tc = (u, v) C; its inverse's rows are dg/dx and dg/dy.
    c11 = (c * px - b * qx) / det
    c12 = (c * py - b * qy) / det
    c21 = (a * qx - b * px) / det
    c22 = (a * qy - b * py) / det
    jac = abs(c11 * c22 - c12 * c21)
    if not jac > 0:
        return 2, 2
    return (_axis_step(step, math.hypot(c22, c12) / jac),
            _axis_step(step, math.hypot(c21, c11) / jac))


@njit(cache=True, error_model="numpy", inline="always")
def _axis_step(step, stretch):
    """``step`` shrunk as ``1 / stretch`` past :data:`STEP_STRETCH`, at least 2."""
    if not stretch > STEP_STRETCH:
        return step
    return max(2, min(step, int(step * STEP_STRETCH / stretch)))


# Rows of the deformed face's edge array (each edge from its lower to its upper endpoint).
_LOW_X, _LOW_Y, _HIGH_Y, _SLOPE = 0, 1, 2, 3


@njit(cache=True, error_model="numpy", inline="always")
def _face_setup(sx, sy, tx, ty):
    """The per-face data of both kernels.

    Returns ``(P, Q, edges, scx, scy, tcx, tcy, s_scale, t_scale, ymin, ymax)``: ``P``
    the source polygon with the deformed data (the forward map), ``Q`` the deformed
    polygon with the source data (the reverse map), ``edges`` the ``(4, n)`` rasteriser
    data of the deformed edges (rows :data:`_LOW_X`, :data:`_LOW_Y`, :data:`_HIGH_Y`,
    :data:`_SLOPE`), the source and deformed centroids and radii, and the deformed
    face's extent in y.
    """
    n = sx.shape[0]
    P = np.empty((5, n))
    Q = np.empty((5, n))
    edges = np.empty((4, n))
    scx = scy = tcx = tcy = 0.0
    ymin = math.inf
    ymax = -math.inf
    for j in range(n):
        k = j + 1 if j + 1 < n else 0
        P[_PX, j] = Q[_TX, j] = sx[j]
        P[_PY, j] = Q[_TY, j] = sy[j]
        P[_TX, j] = Q[_PX, j] = tx[j]
        P[_TY, j] = Q[_PY, j] = ty[j]
        P[_INV_LEN, j] = 1.0 / math.hypot(sx[k] - sx[j], sy[k] - sy[j])
        Q[_INV_LEN, j] = 1.0 / math.hypot(tx[k] - tx[j], ty[k] - ty[j])
        scx += sx[j]
        scy += sy[j]
        tcx += tx[j]
        tcy += ty[j]
        ymin = min(ymin, ty[j])
        ymax = max(ymax, ty[j])
        # Each edge from its lower to its upper endpoint (y, ties by x).
        ax, ay, bx, by = tx[j], ty[j], tx[k], ty[k]
        if ay > by or (ay == by and ax > bx):
            ax, ay, bx, by = bx, by, ax, ay
        dy = by - ay
        edges[_LOW_X, j] = ax
        edges[_LOW_Y, j] = ay
        edges[_HIGH_Y, j] = by
        edges[_SLOPE, j] = (bx - ax) / dy if dy != 0 else 0.0
    scx /= n
    scy /= n
    tcx /= n
    tcy /= n
    s_scale = t_scale = 0.0
    for j in range(n):
        s_scale = max(s_scale, math.hypot(sx[j] - scx, sy[j] - scy))
        t_scale = max(t_scale, math.hypot(tx[j] - tcx, ty[j] - tcy))
    return P, Q, edges, scx, scy, tcx, tcy, s_scale, t_scale, ymin, ymax


@njit(cache=True, error_model="numpy", inline="always")
def _row_crossings(y, edges, n, cross):
    """Write the sorted abscissae where row ``y`` crosses the edges into ``cross``.

    Returns their number (even). The crossing is the expression of
    :func:`retarget.render._inside_polygons`, operation for operation.
    """
    m = 0
    for j in range(n):
        if edges[_LOW_Y, j] <= y < edges[_HIGH_Y, j]:
            xc = edges[_LOW_X, j] + (y - edges[_LOW_Y, j]) * edges[_SLOPE, j]
            q = m  # insertion into the sorted crossings
            while q > 0 and cross[q - 1] > xc:
                cross[q] = cross[q - 1]
                q -= 1
            cross[q] = xc
            m += 1
    return m


@njit(cache=True, error_model="numpy")
def _render_face(sx, sy, tx, ty, family, tol, max_iter, source_map, covered, stats):
    """One face: rasterise its deformed polygon, invert at each covered pixel.

    Its Newton loop is :func:`_invert_point`'s with the coherence (a values-only check of
    a confident start, the Jacobian carried from pixel to pixel), written out here: one
    shared ``inline="always"`` Newton measured this path about 8% slower (CPU time, 1 MP
    bench warp, against a copy of the kernel as control), which is why this function is
    longer than 120 lines.
    """
    n = sx.shape[0]
    rows, cols = covered.shape
    p = family
    P, Q, edges, scx, scy, tcx, tcy, s_scale, t_scale, ymin, ymax = _face_setup(
        sx, sy, tx, ty
    )
    cross = np.empty(n)
    orientation = _orientation(P, n)
    inner2 = _inner_radius2(P, n, orientation, scx, scy)
    r0 = max(math.ceil(ymin), 0.0)
    r1 = min(math.floor(ymax), rows - 1.0)
    count = iter_sum = iter_max = failed = 0
    # Coherence: the inverse's Jacobian (f_z, f_zbar) of the last full evaluation; the
    # span's history z1, z2, z3 (residual-corrected solutions at the previous pixels);
    # the first pixel of the previous row (its z, w and Jacobian).
    fz_re = fz_im = fzb_re = fzb_im = 0.0
    have_jacobian = False
    z1x = z1y = z2x = z2y = z3x = z3y = 0.0
    have_row = False
    rzx = rzy = rwx = rwy = 0.0
    rfz_re = rfz_im = rfzb_re = rfzb_im = 0.0
    zx = zy = 0.0
    for row in range(int(r0), int(r1) + 1):
        y = float(row)
        m = _row_crossings(y, edges, n, cross)
        first_in_row = True
        for span in range(m // 2):
            c0 = max(math.ceil(cross[2 * span]), 0.0)
            c1 = min(math.ceil(cross[2 * span + 1]) - 1.0, cols - 1.0)
            if c0 > c1:
                continue
            history = 0
            for col in range(int(c0), int(c1) + 1):
                wx = float(col)
                wy = y
                steps = 0
                if family == 3:
                    zx, zy, res = _triangulated_inverse(P, n, wx, wy)
                else:
                    # Predict.
                    if history >= HISTORY:
                        zx = 3.0 * (z1x - z2x) + z3x
                        zy = 3.0 * (z1y - z2y) + z3y
                    elif history >= 1 and have_jacobian:
                        dx, dy, ok = _inverse_step(fz_re, fz_im, fzb_re, fzb_im, 1.0, 0.0)
                        zx = z1x + (dx if ok else 0.0)
                        zy = z1y + (dy if ok else 0.0)
                    elif first_in_row and have_row:
                        dx, dy, ok = _inverse_step(
                            rfz_re, rfz_im, rfzb_re, rfzb_im, wx - rwx, wy - rwy
                        )
                        zx = rzx + (dx if ok else 0.0)
                        zy = rzy + (dy if ok else 0.0)
                    elif history >= 1:
                        zx, zy = z1x, z1y
                    else:
                        zx, zy = _reverse_start(Q, n, wx, wy, t_scale, tcx, tcy, scx, scy)
                    # Newton: one evaluation site. A confident prediction (history) is
                    # checked with values only; anything else evaluates the Jacobian.
                    full = history < HISTORY or not have_jacobian
                    res = math.inf
                    qx, qy = zx, zy
                    trial = False  # evaluating a Newton trial point (else the start)
                    restarted = False
                    length = 1.0
                    backtracks = 0
                    dx = dy = 0.0
                    acc_ex = acc_ey = 0.0
                    chord = False  # evaluating the end of a chord step (values only)
                    while True:
                        out = _three_point_core(P, n, p, qx, qy, full)
                        if out[6] < NEAR_EDGE * s_scale:
                            out = _near_edge(P, n, p, qx, qy, full, s_scale, scx, scy)
                        ex = wx - out[0]
                        ey = wy - out[1]
                        r = math.sqrt(ex * ex + ey * ey)
                        if not trial:
                            if not math.isfinite(r):
                                if restarted:
                                    break
                                restarted = True
                                full = True
                                qx, qy = scx, scy
                                continue
                            if r > tol and not full:
                                if r <= CHORD_RESIDUAL * tol:
                                    # Close: one step with the carried Jacobian (the
                                    # chord method), its end checked with values only.
                                    dx, dy, ok = _inverse_step(
                                        fz_re, fz_im, fzb_re, fzb_im, ex, ey
                                    )
                                    if ok:
                                        zx, zy, res = qx, qy, r
                                        acc_ex, acc_ey = ex, ey
                                        qx = zx + dx
                                        qy = zy + dy
                                        trial = chord = True
                                        continue
                                full = True  # the same point again, with the Jacobian
                                continue
                        elif chord:
                            chord = False
                            if r < res:
                                steps += 1
                                zx, zy, res = qx, qy, r
                                acc_ex, acc_ey = ex, ey
                                if res <= tol or steps >= max_iter:
                                    break
                            # Missed: Newton from the better point, with its Jacobian.
                            trial = False
                            full = True
                            qx, qy = zx, zy
                            continue
                        elif not r < res:  # also for NaN
                            backtracks += 1
                            if backtracks >= MAX_BACKTRACKS:
                                if restarted:
                                    break
                                # Stalled in a strongly distorted cell: once more from
                                # the face's centre (a pixel that fails again is reported).
                                restarted = True
                                trial = False
                                full = True
                                qx, qy = scx, scy
                                continue
                            length *= 0.5
                            qx = zx + length * dx
                            qy = zy + length * dy
                            continue
                        else:
                            steps += 1
                        # Accept q.
                        zx, zy, res = qx, qy, r
                        acc_ex, acc_ey = ex, ey
                        if full:
                            fz_re, fz_im, fzb_re, fzb_im = out[2], out[3], out[4], out[5]
                            have_jacobian = True
                        if res <= tol or steps >= max_iter:
                            break
                        dx, dy, ok = _inverse_step(fz_re, fz_im, fzb_re, fzb_im, ex, ey)
                        if not ok:
                            # Singular Jacobian: steepest descent of |e|^2 / 2.
                            dx = fz_re * ex + fz_im * ey + (fzb_re * ex + fzb_im * ey)
                            dy = fz_re * ey - fz_im * ex + (fzb_im * ex - fzb_re * ey)
                        trial = True
                        full = True
                        length = 1.0
                        backtracks = 0
                        qx = zx + dx
                        qy = zy + dy
                    if math.isfinite(res):
                        # History: the solution corrected by the (possibly slightly
                        # stale) inverse Jacobian applied to its residual.
                        hx, hy = zx, zy
                        if have_jacobian:
                            cx, cy, ok = _inverse_step(
                                fz_re, fz_im, fzb_re, fzb_im, acc_ex, acc_ey
                            )
                            if ok:
                                hx += cx
                                hy += cy
                        z3x, z3y, z2x, z2y = z2x, z2y, z1x, z1y
                        z1x, z1y = hx, hy
                        history += 1
                        if first_in_row:
                            rzx, rzy, rwx, rwy = zx, zy, wx, wy
                            rfz_re, rfz_im, rfzb_re, rfzb_im = fz_re, fz_im, fzb_re, fzb_im
                            have_row = have_jacobian
                    else:
                        history = 0
                        zx, zy = scx, scy
                first_in_row = False
                if family != 3 and not (res <= tol and (
                        (zx - scx) * (zx - scx) + (zy - scy) * (zy - scy) <= inner2
                        or _inside_source(P, n, orientation, zx, zy))):
                    # Not converged, or a spurious preimage outside the face: Newton
                    # again from seeds over the face, and the span's history restarts.
                    # A pixel without a preimage inside is left to the other faces
                    # claiming it (a fold) or to the nearest covered pixel.
                    history = 0
                    outside = not _inside_source(P, n, orientation, zx, zy)
                    szx, szy, sres, ssteps, inside = _seeded_inverse(
                        P, n, p, orientation, wx, wy, tol, max_iter, s_scale, scx, scy)
                    steps += ssteps
                    if inside and (outside or sres < res):
                        zx, zy, res = szx, szy, sres
                    elif outside:
                        count += 1
                        iter_sum += steps
                        iter_max = max(iter_max, steps)
                        failed += 1
                        continue
                source_map[row, col, 0] = zx
                source_map[row, col, 1] = zy
                covered[row, col] = 1
                count += 1
                iter_sum += steps
                iter_max = max(iter_max, steps)
                if not res <= tol:
                    failed += 1
    stats[0], stats[1], stats[2], stats[3] = count, iter_sum, iter_max, failed


@njit(cache=True, error_model="numpy", inline="always")
def _orientation(P, n):
    """1.0 if the source polygon of ``P`` is positively oriented, else -1.0."""
    area2 = 0.0
    for j in range(n):
        k = j + 1 if j + 1 < n else 0
        area2 += P[_PX, j] * P[_PY, k] - P[_PX, k] * P[_PY, j]
    return 1.0 if area2 > 0 else -1.0


@njit(cache=True, error_model="numpy", inline="always")
def _inner_radius2(P, n, orientation, cx, cy):
    """Squared distance from ``c`` to the nearest edge line of the source polygon: a
    point that near ``c`` is inside (convex polygon, ``c`` inside), one comparison."""
    inner = math.inf
    for j in range(n):
        k = j + 1 if j + 1 < n else 0
        cross = ((P[_PX, k] - P[_PX, j]) * (cy - P[_PY, j])
                 - (P[_PY, k] - P[_PY, j]) * (cx - P[_PX, j]))
        inner = min(inner, orientation * cross * P[_INV_LEN, j])
    return inner * inner if inner > 0 else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def _inside_source(P, n, orientation, zx, zy):
    """Whether ``z`` lies in the (convex) source polygon of ``P``, or within
    :data:`INSIDE_MARGIN` of it."""
    for j in range(n):
        k = j + 1 if j + 1 < n else 0
        cross = ((P[_PX, k] - P[_PX, j]) * (zy - P[_PY, j])
                 - (P[_PY, k] - P[_PY, j]) * (zx - P[_PX, j]))
        if not orientation * cross * P[_INV_LEN, j] >= -INSIDE_MARGIN:  # NaN: outside
            return False
    return True


@njit(cache=True, error_model="numpy")
def _seeded_inverse(P, n, p, orientation, wx, wy, tol, max_iter, scale, cx, cy):
    """Newton for ``f(z) = w`` from seeds spread over the source polygon (module notes).

    The seeds (the centroid ``c`` and ``c + a (s - c)`` for every vertex and edge
    midpoint ``s``, ``a`` in :data:`SEED_FRACTIONS`) are ranked by their forward residual
    (values only); Newton runs from the :data:`SEED_TRIES` best in turn until it
    converges inside the polygon. Returns ``(zx, zy, residual, steps, inside)``: the
    first converged solution inside, else the inside one of least residual, ``inside``
    False if every solution left the polygon.
    """
    count = 1 + 2 * n * len(SEED_FRACTIONS)
    seed_x = np.empty(count)
    seed_y = np.empty(count)
    residual = np.empty(count)
    seed_x[0], seed_y[0] = cx, cy
    q = 1
    for j in range(n):
        k = j + 1 if j + 1 < n else 0
        mx = 0.5 * (P[_PX, j] + P[_PX, k])
        my = 0.5 * (P[_PY, j] + P[_PY, k])
        for a in SEED_FRACTIONS:
            seed_x[q] = cx + a * (P[_PX, j] - cx)
            seed_y[q] = cy + a * (P[_PY, j] - cy)
            seed_x[q + 1] = cx + a * (mx - cx)
            seed_y[q + 1] = cy + a * (my - cy)
            q += 2
    for q in range(count):
        out = _three_point_core(P, n, p, seed_x[q], seed_y[q], False)
        r = math.hypot(wx - out[0], wy - out[1])
        residual[q] = r if math.isfinite(r) else math.inf
    ranked = np.argsort(residual)
    best_x = best_y = 0.0
    best_res = math.inf
    inside = False
    steps = 0
    for t in range(min(SEED_TRIES, count)):
        out = _invert_point(P, n, p, wx, wy, seed_x[ranked[t]], seed_y[ranked[t]], tol,
                            max_iter, scale, cx, cy, 0.0)
        steps += out[3]
        if _inside_source(P, n, orientation, out[0], out[1]) and out[2] < best_res:
            best_x, best_y, best_res = out[0], out[1], out[2]
            inside = True
            if best_res <= tol:
                break
    return best_x, best_y, best_res, steps, inside


@njit(cache=True, error_model="numpy")
def _invert_point(P, n, p, wx, wy, zx, zy, tol, max_iter, scale, cx, cy, trust):
    """Newton for ``f(z) = w`` from ``z`` (module notes), three-point families.

    Every evaluation has the Jacobian. A Newton step shorter than ``trust`` (source
    pixels) is taken without evaluating its end point (quadratic convergence: the error
    after it is about ``|D^2 f| |step|^2 / (2 sigma)``: at most 9e-5 px measured for steps up
    to 0.1 px on near-affine faces);
    it is reported with residual 0. Returns ``(zx, zy, residual, steps, fz_re, fz_im,
    fzb_re, fzb_im, have_jacobian)``, the Jacobian being the one at the last evaluation.
    """
    full = True
    res = math.inf
    qx, qy = zx, zy
    trial = False
    restarted = False
    length = 1.0
    backtracks = 0
    steps = 0
    dx = dy = 0.0
    fz_re = fz_im = fzb_re = fzb_im = 0.0
    have = False
    while True:
        out = _three_point_core(P, n, p, qx, qy, full)
        if out[6] < NEAR_EDGE * scale:
            out = _near_edge(P, n, p, qx, qy, full, scale, cx, cy)
        ex = wx - out[0]
        ey = wy - out[1]
        r = math.sqrt(ex * ex + ey * ey)
        if not trial:
            if not math.isfinite(r):
                if restarted:
                    break
                restarted = True
                full = True
                qx, qy = cx, cy
                continue
            if r > tol and not full:
                full = True
                continue
        elif not r < res:  # also for NaN
            backtracks += 1
            if backtracks >= MAX_BACKTRACKS:
                if restarted:
                    break
                # Stalled in a strongly distorted cell: once more from the face's centre
                # (a point that fails again is reported as not converged).
                restarted = True
                trial = False
                full = True
                qx, qy = cx, cy
                continue
            length *= 0.5
            qx = zx + length * dx
            qy = zy + length * dy
            continue
        else:
            steps += 1
        zx, zy, res = qx, qy, r
        if full:
            fz_re, fz_im, fzb_re, fzb_im = out[2], out[3], out[4], out[5]
            have = True
        if res <= tol or steps >= max_iter:
            break
        dx, dy, ok = _inverse_step(fz_re, fz_im, fzb_re, fzb_im, ex, ey)
        if ok and dx * dx + dy * dy <= trust * trust:
            zx += dx
            zy += dy
            res = 0.0
            steps += 1
            break
        if not ok:
            dx = fz_re * ex + fz_im * ey + (fzb_re * ex + fzb_im * ey)
            dy = fz_re * ey - fz_im * ex + (fzb_im * ex - fzb_re * ey)
        trial = True
        full = True
        length = 1.0
        backtracks = 0
        qx = zx + dx
        qy = zy + dy
    return zx, zy, res, steps, fz_re, fz_im, fzb_re, fzb_im, have


# Lattice record fields: the inverse g(w) and its derivatives dg/dx, dg/dy (complex).
_GX, _GY, _GXX, _GXY, _GYX, _GYY = 0, 1, 2, 3, 4, 5
# Lattice point and cell states.
_UNSET, _GOOD, _BAD, _ROUGH, _NEAR_VERTEX = 0, 1, 2, 3, 4


@njit(cache=True, error_model="numpy")
def _reverse_start(Q, n, wx, wy, t_scale, tcx, tcy, scx, scy):
    """Newton start from the reverse map (mean value map of the deformed face)."""
    rev = _three_point_map(Q, n, 1, wx, wy, False, t_scale, tcx, tcy)
    if math.isfinite(rev[0]) and math.isfinite(rev[1]):
        return rev[0], rev[1]
    return scx, scy


@njit(cache=True, error_model="numpy", inline="always")
def _cell_error(L, j, i, hx, hy):
    """A-posteriori bound on the interpolation error in lattice cell ``(j, i)`` (notes)."""
    # Values against derivatives along the four edges: |dz - h (g_a + g_b) / 2| is
    # h^3 |D^3 g| / 12 for a smooth map, large across a kink or a change of branch.
    # Squared norms, one square root each at the end (hypot is several times slower).
    gap2 = 0.0
    for a, b, c, d in ((j, i, j, i + 1), (j + 1, i, j + 1, i + 1)):
        ex = L[c, d, _GX] - L[a, b, _GX] - 0.5 * hx * (L[a, b, _GXX] + L[c, d, _GXX])
        ey = L[c, d, _GY] - L[a, b, _GY] - 0.5 * hx * (L[a, b, _GXY] + L[c, d, _GXY])
        gap2 = max(gap2, ex * ex + ey * ey)
    for a, b, c, d in ((j, i, j + 1, i), (j, i + 1, j + 1, i + 1)):
        ex = L[c, d, _GX] - L[a, b, _GX] - 0.5 * hy * (L[a, b, _GYX] + L[c, d, _GYX])
        ey = L[c, d, _GY] - L[a, b, _GY] - 0.5 * hy * (L[a, b, _GYY] + L[c, d, _GYY])
        gap2 = max(gap2, ex * ex + ey * ey)
    # Symmetry of the second derivative: hx dy(dg/dx) against hy dx(dg/dy), both
    # hx hy d2g/dxdy, differing by hx hy h |D^3 g| (h^3 |D^3 g| for square cells).
    cross2 = 0.0
    for a, b, c, d in ((j, i, j + 1, i + 1), (j + 1, i + 1, j, i)):
        ex = hx * (L[c, b, _GXX] - L[a, b, _GXX]) - hy * (L[a, d, _GYX] - L[a, b, _GYX])
        ey = hx * (L[c, b, _GXY] - L[a, b, _GXY]) - hy * (L[a, d, _GYY] - L[a, b, _GYY])
        cross2 = max(cross2, ex * ex + ey * ey)
    return ERROR_SAFETY * 0.125 * (math.sqrt(gap2) + math.sqrt(cross2))


@njit(cache=True, error_model="numpy")
def _near_affine(sx, sy, tx, ty, scx, scy, tcx, tcy, t_scale):
    """Whether the deformed face is convex and close to an affine image of the source.

    The least-squares affine fit of the deformed vertices to the source vertices must
    miss none by more than :data:`AFFINE_DEVIATION` times the deformed face's radius.
    """
    n = sx.shape[0]
    for j in range(n):
        k = j + 1 if j + 1 < n else 0
        m = k + 1 if k + 1 < n else 0
        if (tx[k] - tx[j]) * (ty[m] - ty[k]) - (ty[k] - ty[j]) * (tx[m] - tx[k]) <= 0:
            return False
    a = b = c = 0.0  # M^T M of the centred source vertices
    for j in range(n):
        u, v = sx[j] - scx, sy[j] - scy
        a += u * u
        b += u * v
        c += v * v
    det = a * c - b * b
    if not det > 0:
        return False
    px = py = qx = qy = 0.0  # M^T T
    for j in range(n):
        u, v = sx[j] - scx, sy[j] - scy
        px += u * (tx[j] - tcx)
        py += u * (ty[j] - tcy)
        qx += v * (tx[j] - tcx)
        qy += v * (ty[j] - tcy)
    # T ~ M C, C = (M^T M)^-1 M^T T.
    c11 = (c * px - b * qx) / det
    c12 = (c * py - b * qy) / det
    c21 = (a * qx - b * px) / det
    c22 = (a * qy - b * py) / det
    worst = 0.0
    for j in range(n):
        u, v = sx[j] - scx, sy[j] - scy
        worst = max(worst, math.hypot(u * c11 + v * c21 - (tx[j] - tcx),
                                      u * c12 + v * c22 - (ty[j] - tcy)))
    return worst <= AFFINE_DEVIATION * t_scale


@njit(cache=True, error_model="numpy", inline="always")
def _lattice_spans(edges, n, r0, r1, hx, hy, cols, covered):
    """Pass 1 of the lattice path: the covered spans of every row, marked covered.

    Returns ``(span_lo, span_hi, spans, k0, ncell, cell_lo, cell_hi, i0, i1)``: the first
    and last column of each span of row ``r0 + r`` and their number, the first cell row
    and the number of cell rows, the range of cell columns each cell row uses, and the
    range of lattice columns of all (empty if ``i0 > i1``).
    """
    cross = np.empty(n)
    nrow = r1 - r0 + 1
    half = n // 2
    span_lo = np.empty((nrow, half), dtype=np.int64)
    span_hi = np.empty((nrow, half), dtype=np.int64)
    spans = np.zeros(nrow, dtype=np.int64)
    k0 = r0 // hy
    k1 = r1 // hy
    ncell = k1 - k0 + 1
    cell_lo = np.full(ncell, 1 << 40, dtype=np.int64)  # cell columns used per cell row
    cell_hi = np.full(ncell, -(1 << 40), dtype=np.int64)
    for row in range(r0, r1 + 1):
        m = _row_crossings(float(row), edges, n, cross)
        s = 0
        for span in range(m // 2):
            c0 = max(math.ceil(cross[2 * span]), 0.0)
            c1 = min(math.ceil(cross[2 * span + 1]) - 1.0, cols - 1.0)
            if c0 > c1:
                continue
            span_lo[row - r0, s] = int(c0)
            span_hi[row - r0, s] = int(c1)
            s += 1
            # Every pixel of a span is written below (or by _render_face, same spans):
            # marking the span at once is a memset, not a byte store per pixel.
            covered[row, int(c0):int(c1) + 1] = 1
            kk = row // hy - k0
            cell_lo[kk] = min(cell_lo[kk], int(c0) // hx)
            cell_hi[kk] = max(cell_hi[kk], int(c1) // hx)
        spans[row - r0] = s
    i0 = 1 << 40
    i1 = -(1 << 40)
    for kk in range(ncell):
        if cell_lo[kk] <= cell_hi[kk]:
            i0 = min(i0, cell_lo[kk])
            i1 = max(i1, cell_hi[kk] + 1)
    return span_lo, span_hi, spans, k0, ncell, cell_lo, cell_hi, i0, i1


@njit(cache=True, error_model="numpy", inline="always")
def _lattice_points(
    P, Q, n, p, hx, hy, k0, i0, ni, ncell, cell_lo, cell_hi, tol, max_iter, s_scale, scx,
    scy, t_scale, tcx, tcy,
):
    """Pass 2 of the lattice path: the inverse and its derivatives at the lattice points
    the cells need, lattice point ``(j, i)`` at ``w = ((i0 + i) hx, (k0 + j) hy)``.

    Returns ``(L, state, count, iter_sum, iter_max)``: the ``(nj, ni, 6)`` records
    (:data:`_GX` ...), each point's state (:data:`_GOOD` or :data:`_BAD`, :data:`_UNSET`
    where not needed) and the inversion statistics.
    """
    nj = ncell + 1
    L = np.empty((nj, ni, 6))
    state = np.zeros((nj, ni), dtype=np.uint8)
    count = iter_sum = iter_max = 0
    for j in range(nj):
        lo = 1 << 40
        hi = -(1 << 40)
        for kk in (j - 1, j):
            if 0 <= kk < ncell and cell_lo[kk] <= cell_hi[kk]:
                lo = min(lo, cell_lo[kk])
                hi = max(hi, cell_hi[kk] + 1)
        wy = float((k0 + j) * hy)
        for col_cell in range(lo, hi + 1):
            i = col_cell - i0
            wx = float(col_cell * hx)
            # Second order from the two previous points of the row (or column), else
            # first order from the previous one, else the reverse map.
            if i > 1 and state[j, i - 1] == _GOOD and state[j, i - 2] == _GOOD:
                zx = L[j, i - 1, _GX] + hx * (1.5 * L[j, i - 1, _GXX] - 0.5 * L[j, i - 2, _GXX])
                zy = L[j, i - 1, _GY] + hx * (1.5 * L[j, i - 1, _GXY] - 0.5 * L[j, i - 2, _GXY])
            elif i > 0 and state[j, i - 1] == _GOOD:
                zx = L[j, i - 1, _GX] + hx * L[j, i - 1, _GXX]
                zy = L[j, i - 1, _GY] + hx * L[j, i - 1, _GXY]
            elif j > 1 and state[j - 1, i] == _GOOD and state[j - 2, i] == _GOOD:
                zx = L[j - 1, i, _GX] + hy * (1.5 * L[j - 1, i, _GYX] - 0.5 * L[j - 2, i, _GYX])
                zy = L[j - 1, i, _GY] + hy * (1.5 * L[j - 1, i, _GYY] - 0.5 * L[j - 2, i, _GYY])
            elif j > 0 and state[j - 1, i] == _GOOD:
                zx = L[j - 1, i, _GX] + hy * L[j - 1, i, _GYX]
                zy = L[j - 1, i, _GY] + hy * L[j - 1, i, _GYY]
            else:
                zx, zy = _reverse_start(Q, n, wx, wy, t_scale, tcx, tcy, scx, scy)
            out = _invert_point(
                P, n, p, wx, wy, zx, zy, tol, max_iter, s_scale, scx, scy, TRUST
            )
            count += 1
            iter_sum += out[3]
            iter_max = max(iter_max, out[3])
            state[j, i] = _BAD
            if out[2] <= tol and out[8]:
                gxx, gxy, ok1 = _inverse_step(out[4], out[5], out[6], out[7], 1.0, 0.0)
                gyx, gyy, ok2 = _inverse_step(out[4], out[5], out[6], out[7], 0.0, 1.0)
                if ok1 and ok2:
                    L[j, i, _GX] = out[0]
                    L[j, i, _GY] = out[1]
                    L[j, i, _GXX] = gxx
                    L[j, i, _GXY] = gxy
                    L[j, i, _GYX] = gyx
                    L[j, i, _GYY] = gyy
                    state[j, i] = _GOOD
    return L, state, count, iter_sum, iter_max


@njit(cache=True, error_model="numpy", inline="always")
def _vertex_cells(tx, ty, hx, hy, k0, i0, ncell, ni):
    """Cell states, :data:`_NEAR_VERTEX` at the cells holding a vertex of the face (cone
    points of the map: never interpolated), else :data:`_UNSET`."""
    cell = np.zeros((ncell, ni), dtype=np.uint8)
    for j in range(tx.shape[0]):
        ka = math.floor((ty[j] - VERTEX_MARGIN) / hy) - k0
        kb = math.floor((ty[j] + VERTEX_MARGIN) / hy) - k0
        ia = math.floor((tx[j] - VERTEX_MARGIN) / hx) - i0
        ib = math.floor((tx[j] + VERTEX_MARGIN) / hx) - i0
        for kk in range(max(ka, 0), min(kb, ncell - 1) + 1):
            for i in range(max(ia, 0), min(ib, ni - 2) + 1):
                cell[kk, i] = _NEAR_VERTEX
    return cell


#: The interpolant of a cell that has none (its pixels are inverted one by one).
_NO_INTERPOLANT = (0.0,) * 16
#: The inverse derivatives of a row of a cell that has none (:func:`_corner_jacobian_row`).
_NO_JACOBIAN = (0.0,) * 8


@njit(cache=True, error_model="numpy", inline="always")
def _cell_interpolant(L, kk, i, hx, hy):
    """Cell ``(kk, i)``'s interpolant as polynomials in the row's fraction ``u`` of the
    cell's height (module notes), for :func:`_interpolant_row`: the 16 coefficients
    ``(ax0, ax1, ax2, ay0, ay1, ay2, bx0, bx1, bx2, by0, by1, by2, cx0, cx1, cy0, cy1)``.
    """
    inv_h = 1.0 / hx
    hh = 0.5 * hx
    vh = 0.5 * hy
    # Left and right edges: value + u e1 + u^2 e2 (the quadratic correction from the y
    # derivatives); d/dx: d0 + u d1.
    ax0 = L[kk, i, _GX]
    ay0 = L[kk, i, _GY]
    ax2 = vh * (L[kk + 1, i, _GYX] - L[kk, i, _GYX])
    ay2 = vh * (L[kk + 1, i, _GYY] - L[kk, i, _GYY])
    ax1 = L[kk + 1, i, _GX] - ax0 - ax2
    ay1 = L[kk + 1, i, _GY] - ay0 - ay2
    rx0 = L[kk, i + 1, _GX]
    ry0 = L[kk, i + 1, _GY]
    rx2 = vh * (L[kk + 1, i + 1, _GYX] - L[kk, i + 1, _GYX])
    ry2 = vh * (L[kk + 1, i + 1, _GYY] - L[kk, i + 1, _GYY])
    rx1 = L[kk + 1, i + 1, _GX] - rx0 - rx2
    ry1 = L[kk + 1, i + 1, _GY] - ry0 - ry2
    gx0 = (L[kk, i + 1, _GXX] - L[kk, i, _GXX]) * inv_h
    gy0 = (L[kk, i + 1, _GXY] - L[kk, i, _GXY]) * inv_h
    gx1 = (L[kk + 1, i + 1, _GXX] - L[kk + 1, i, _GXX]) * inv_h - gx0
    gy1 = (L[kk + 1, i + 1, _GXY] - L[kk + 1, i, _GXY]) * inv_h - gy0
    # Along the row: a + s (b + s c), b = (right - left) / hx - hx g / 2.
    return (
        ax0, ax1, ax2, ay0, ay1, ay2,
        (rx0 - ax0) * inv_h - hh * gx0, (rx1 - ax1) * inv_h - hh * gx1, (rx2 - ax2) * inv_h,
        (ry0 - ay0) * inv_h - hh * gy0, (ry1 - ay1) * inv_h - hh * gy1, (ry2 - ay2) * inv_h,
        0.5 * gx0, 0.5 * gx1, 0.5 * gy0, 0.5 * gy1,
    )


@njit(cache=True, error_model="numpy", inline="always")
def _interpolant_row(c, u):
    """The interpolant along a row at fraction ``u``: ``z(s) = a + s (b + s c2)``, returned
    as ``(ax, ay, bx, by, cx2, cy2)``."""
    return (
        c[0] + u * (c[1] + u * c[2]),
        c[3] + u * (c[4] + u * c[5]),
        c[6] + u * (c[7] + u * c[8]),
        c[9] + u * (c[10] + u * c[11]),
        c[12] + u * c[13],
        c[14] + u * c[15],
    )


@njit(cache=True, error_model="numpy", inline="always")
def _corner_jacobian_row(L, kk, i, u):
    """The inverse derivatives ``dg/dx``, ``dg/dy`` at the corners of cell ``(kk, i)``,
    linear down its left edge to the row's fraction ``u``, and from there the change to
    the right edge's: ``(xx, xy, yx, yy)`` (``dg/dx = xx + i xy``, ``dg/dy = yx + i yy``)
    at the left edge, then the same four changes."""
    lxx = L[kk, i, _GXX] + u * (L[kk + 1, i, _GXX] - L[kk, i, _GXX])
    lxy = L[kk, i, _GXY] + u * (L[kk + 1, i, _GXY] - L[kk, i, _GXY])
    lyx = L[kk, i, _GYX] + u * (L[kk + 1, i, _GYX] - L[kk, i, _GYX])
    lyy = L[kk, i, _GYY] + u * (L[kk + 1, i, _GYY] - L[kk, i, _GYY])
    return (
        lxx, lxy, lyx, lyy,
        L[kk, i + 1, _GXX] + u * (L[kk + 1, i + 1, _GXX] - L[kk, i + 1, _GXX]) - lxx,
        L[kk, i + 1, _GXY] + u * (L[kk + 1, i + 1, _GXY] - L[kk, i + 1, _GXY]) - lxy,
        L[kk, i + 1, _GYX] + u * (L[kk + 1, i + 1, _GYX] - L[kk, i + 1, _GYX]) - lyx,
        L[kk, i + 1, _GYY] + u * (L[kk + 1, i + 1, _GYY] - L[kk, i + 1, _GYY]) - lyy,
    )


@njit(cache=True, error_model="numpy", inline="always")
def _largest_slope2(L, kk, i):
    """The largest squared inverse derivative at the corners of cell ``(kk, i)``."""
    slope2 = 0.0
    for cj in (kk, kk + 1):
        for ci in (i, i + 1):
            slope2 = max(
                slope2,
                L[cj, ci, _GXX] ** 2 + L[cj, ci, _GXY] ** 2
                + L[cj, ci, _GYX] ** 2 + L[cj, ci, _GYY] ** 2,
            )
    return slope2


@njit(cache=True, error_model="numpy", inline="always")
def _nearest_corner_start(L, state, kk, i, i0, k0, hx, hy, wx, wy):
    """First-order start from the nearest good corner of cell ``(kk, i)``:
    ``(zx, zy, found)``."""
    near = -1.0
    qx = qy = 0.0
    for cj in (kk, kk + 1):
        for ci in (i, i + 1):
            if state[cj, ci] == _GOOD:
                ddx = wx - (i0 + ci) * hx
                ddy = wy - (k0 + cj) * hy
                d2 = ddx * ddx + ddy * ddy
                if near < 0 or d2 < near:
                    near = d2
                    qx = L[cj, ci, _GX] + ddx * L[cj, ci, _GXX] + ddy * L[cj, ci, _GYX]
                    qy = L[cj, ci, _GY] + ddx * L[cj, ci, _GXY] + ddy * L[cj, ci, _GYY]
    return qx, qy, near >= 0


@njit(cache=True, error_model="numpy", inline="always")
def _invert_from_starts(
    P, Q, n, p, wx, wy, zx, zy, interpolated, previous, L, state, kk, i, i0, k0, hx, hy,
    tol, max_iter, s_scale, scx, scy, t_scale, tcx, tcy,
):
    """A pixel of a cell not interpolated, inverted one by one.

    Starts, best first: the interpolant ``(zx, zy)`` (if ``interpolated``: the corners are
    good), the previous pixel of the row (first order; ``previous`` is ``(have, wx, zx,
    zy, fz_re, fz_im, fzb_re, fzb_im)``), the nearest good corner (first order), the
    reverse map; the next one is tried while Newton fails. Returns ``(zx, zy, residual,
    steps, iteration sum, fz_re, fz_im, fzb_re, fzb_im, have_jacobian)`` of the best.
    """
    have_prev, px, prx, pry, pfz_re, pfz_im, pfzb_re, pfzb_im = previous
    best_res = math.inf
    bzx, bzy, bsteps = zx, zy, 0
    bfz_re = bfz_im = bfzb_re = bfzb_im = 0.0
    bhave = False
    iter_sum = 0
    for attempt in range(4):
        if attempt == 0:
            if not interpolated:
                continue
            qx, qy = zx, zy
        elif attempt == 1:
            if not have_prev:
                continue
            dx, dy, okj = _inverse_step(pfz_re, pfz_im, pfzb_re, pfzb_im, wx - px, 0.0)
            qx = prx + (dx if okj else 0.0)
            qy = pry + (dy if okj else 0.0)
        elif attempt == 2:
            qx, qy, found = _nearest_corner_start(L, state, kk, i, i0, k0, hx, hy, wx, wy)
            if not found:
                continue
        else:
            qx, qy = _reverse_start(Q, n, wx, wy, t_scale, tcx, tcy, scx, scy)
        out = _invert_point(
            P, n, p, wx, wy, qx, qy, tol, max_iter, s_scale, scx, scy, TRUST,
        )
        iter_sum += out[3]
        if out[2] < best_res:
            best_res = out[2]
            bzx, bzy, bsteps = out[0], out[1], out[3]
            bfz_re, bfz_im, bfzb_re, bfzb_im = out[4], out[5], out[6], out[7]
            bhave = out[8]
        if best_res <= tol:
            break
    return bzx, bzy, best_res, bsteps, iter_sum, bfz_re, bfz_im, bfzb_re, bfzb_im, bhave


@njit(cache=True, error_model="numpy")
def _render_face_lattice(
    sx, sy, tx, ty, family, tol, max_iter, hx, hy, budget, source_map, covered, stats
):
    """One face, ``"fast"``: invert on the face's own lattice, fill bilinearly (notes).

    Returns False if the face must be rendered pixel by pixel instead (not near affine,
    or a pixel the lattice path cannot invert).
    """
    n = sx.shape[0]
    rows, cols = covered.shape
    p = family
    P, Q, edges, scx, scy, tcx, tcy, s_scale, t_scale, ymin, ymax = _face_setup(
        sx, sy, tx, ty
    )
    if not ymax >= 0.0 or not ymin <= rows - 1.0:
        return True
    if not _near_affine(sx, sy, tx, ty, scx, scy, tcx, tcy, t_scale):
        return False
    r0 = int(max(math.ceil(ymin), 0.0))
    r1 = int(min(math.floor(ymax), rows - 1.0))
    if r0 > r1:
        return True
    span_lo, span_hi, spans, k0, ncell, cell_lo, cell_hi, i0, i1 = _lattice_spans(
        edges, n, r0, r1, hx, hy, cols, covered
    )
    if i0 > i1:
        return True
    ni = i1 - i0 + 1
    L, state, count, iter_sum, iter_max = _lattice_points(
        P, Q, n, p, hx, hy, k0, i0, ni, ncell, cell_lo, cell_hi, tol, max_iter, s_scale,
        scx, scy, t_scale, tcx, tcy,
    )
    # Pass 3: every covered pixel, interpolated in its cell if the cell's four corners
    # are good and its error bound meets the budget, else inverted on its own. Cell by
    # cell (a convex face has one span per row): the cell's interpolant is computed once,
    # and a good cell's pixels are written by a branch-free loop per row.
    cell = _vertex_cells(tx, ty, hx, hy, k0, i0, ncell, ni)
    inv_h = 1.0 / hy
    inv_w = 1.0 / hx
    previous = (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # see _invert_from_starts
    for kk in range(ncell):
        if cell_lo[kk] > cell_hi[kk]:
            continue
        top = (k0 + kk) * hy
        for col_cell in range(cell_lo[kk], cell_hi[kk] + 1):
            i = col_cell - i0
            base = col_cell * hx
            ok = _UNSET
            coefficients = _NO_INTERPOLANT
            slope2 = 0.0
            for row in range(max(r0, top), min(r1, top + hy - 1) + 1):
                if spans[row - r0] == 0:
                    continue
                c_lo = max(span_lo[row - r0, 0], base)
                c_hi = min(span_hi[row - r0, 0], base + hx - 1)
                if c_lo > c_hi:
                    continue
                if ok == _UNSET:
                    # The cell's kind, written here: as an inline helper it measured the
                    # whole kernel 10-15% slower (1 MP bench), and so does this function
                    # stay a little over 120 lines.
                    ok = cell[kk, i]
                    if not (
                        state[kk, i] == _GOOD
                        and state[kk, i + 1] == _GOOD
                        and state[kk + 1, i] == _GOOD
                        and state[kk + 1, i + 1] == _GOOD
                    ):
                        ok = _BAD
                    elif ok == _NEAR_VERTEX or _cell_error(L, kk, i, hx, hy) > budget:
                        ok = _ROUGH
                    else:
                        ok = _GOOD
                    if ok != _BAD:
                        coefficients = _cell_interpolant(L, kk, i, hx, hy)
                    if ok == _ROUGH:
                        slope2 = _largest_slope2(L, kk, i)
                ax, ay, bx, by, cx2, cy2 = _interpolant_row(coefficients, (row - top) * inv_h)
                if ok == _GOOD:
                    for c in range(c_lo, c_hi + 1):
                        sl = float(c - base)
                        source_map[row, c, 0] = ax + sl * (bx + sl * cx2)
                        source_map[row, c, 1] = ay + sl * (by + sl * cy2)
                    continue
                wy = float(row)
                previous = (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                jacobian = _NO_JACOBIAN
                if ok == _ROUGH:
                    jacobian = _corner_jacobian_row(L, kk, i, (row - top) * inv_h)
                for c in range(c_lo, c_hi + 1):
                    wx = float(c)
                    zx = zy = 0.0
                    accepted = False
                    if ok == _ROUGH:
                        sl = float(c - base)
                        zx = ax + sl * (bx + sl * cx2)
                        zy = ay + sl * (by + sl * cy2)
                        # A rough cell's interpolant is often better than its error
                        # bound. The forward residual e there (values only: about 40% of
                        # a Newton evaluation) times the largest inverse derivative at
                        # the cell's corners bounds its error to first order; within
                        # ROUGH_BOUND budgets, one step with the corners' inverse
                        # derivative interpolated to the pixel (no evaluation) leaves a
                        # second-order error (module notes).
                        check = _three_point_core(P, n, p, zx, zy, False)
                        if check[6] >= NEAR_EDGE * s_scale:
                            ex = wx - check[0]
                            ey = wy - check[1]
                            accepted = (ex * ex + ey * ey) * slope2 <= (
                                ROUGH_BOUND * budget) ** 2
                            if accepted:
                                t = sl * inv_w
                                zx += (jacobian[0] + t * jacobian[4]) * ex + (
                                    jacobian[2] + t * jacobian[6]) * ey
                                zy += (jacobian[1] + t * jacobian[5]) * ex + (
                                    jacobian[3] + t * jacobian[7]) * ey
                    if not accepted:
                        count += 1
                        zx, zy, res, steps, its, fz_re, fz_im, fzb_re, fzb_im, have = (
                            _invert_from_starts(
                                P, Q, n, p, wx, wy, zx, zy, ok != _BAD, previous, L, state,
                                kk, i, i0, k0, hx, hy, tol, max_iter, s_scale, scx, scy,
                                t_scale, tcx, tcy,
                            )
                        )
                        iter_sum += its
                        iter_max = max(iter_max, steps)
                        if not res <= tol:
                            # A face the lattice path cannot follow (its map is far from
                            # injective): render it pixel by pixel from the start instead.
                            return False
                        previous = (have, wx, zx, zy, fz_re, fz_im, fzb_re, fzb_im)
                    source_map[row, c, 0] = zx
                    source_map[row, c, 1] = zy
    stats[0], stats[1], stats[2], stats[3] = count, iter_sum, iter_max, 0
    return True
