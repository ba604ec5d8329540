"""Tests of retarget.render: rendering a deformed mesh by inverting barycentric maps."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import warnings

import cv2
import numba
import numpy as np
import pytest
import skimage.data

from retarget import _raster
from retarget.constraints import sliding_boundary
from retarget.coordinates import barycentric_coordinates, edges_cross, signed_area
from retarget.invert import smooth_warp
from retarget.mesh import locate, regular_mesh
from retarget.pipeline import retarget
from retarget.render import (
    COMPILED_FAMILIES,
    HOLE_RADIUS,
    HOLE_TILE,
    HOLE_WINDOWS,
    REFINE_TOLERANCE,
    _locate_on_lattice,
    _nearest_covered,
    _render_checked,
    draw_mesh,
    render,
    warm_up,
)
from retarget.solve import solve_conformal


@pytest.fixture(scope="module")
def cat() -> np.ndarray:
    return skimage.data.chelsea()[:160, :240].copy()  # (160, 240, 3) uint8


@pytest.fixture(scope="module")
def mesh(cat):
    rows, cols = cat.shape[:2]
    return regular_mesh("hexagon", cols, rows, 20.0)


@pytest.fixture(scope="module")
def solved(cat):
    """A real sliding-boundary solve of the cat to 0.7 width, gradient weights 0.3..3.3.

    Returns the mesh, the deformed vertices and the output shape, in pixel-centre
    coordinates (shifted by -(0.5 + 0.5j) from the solve's area coordinates, as the
    pipeline does).
    """
    rows, cols = cat.shape[:2]
    grid = regular_mesh("hexagon", cols, rows, 12.0)
    gray = cv2.cvtColor(cat, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grad = np.hypot(cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1))
    grad = cv2.GaussianBlur(grad, (0, 0), 4.0)
    centres = grid.vertices[grid.faces].mean(axis=1)
    r = np.clip(centres.imag.astype(int), 0, rows - 1)
    c = np.clip(centres.real.astype(int), 0, cols - 1)
    weights = 0.3 + 3 * grad[r, c] / grad.max()
    width = int(0.7 * cols)
    deformed = solve_conformal(
        grid, sliding_boundary(grid, float(width), float(rows)), "mean_value", weights
    )
    assert np.all(signed_area(deformed[grid.faces]) > 0)
    half = 0.5 + 0.5j
    centred = dataclasses.replace(grid, vertices=grid.vertices - half)
    return centred, deformed - half, (rows, width)


@pytest.fixture(scope="module")
def pipeline_solve():
    """The pipeline's own solve of the full cat to 1:1, in pixel-centre coordinates."""
    image = skimage.data.chelsea()
    result = retarget(image, aspect="1:1", threads=1)
    half = 0.5 + 0.5j
    mesh = dataclasses.replace(result.mesh, vertices=result.mesh.vertices - half)
    return image, mesh, result.deformed - half, result.image.shape[:2]


def _kernel(mesh, deformed, shape, family, step, tol):
    """Run the compiled kernel directly: (source_map, covered, stats)."""
    faces = np.asarray(mesh.faces)
    source = mesh.vertices[faces]
    targets = deformed[faces]
    source_map = np.zeros((*shape, 2), dtype=np.float32)
    covered = np.zeros(shape, dtype=np.uint8)
    stats = np.zeros((faces.shape[0], 4), dtype=np.int64)
    _raster.render_faces(
        np.ascontiguousarray(source.real), np.ascontiguousarray(source.imag),
        np.ascontiguousarray(targets.real), np.ascontiguousarray(targets.imag),
        (signed_area(targets) > 0).astype(np.uint8), _raster.FAMILY_CODES[family], tol, 50,
        step, REFINE_TOLERANCE, source_map, covered, stats, numba.get_num_threads(),
    )
    return source_map, covered.astype(bool), stats


def _forward_residual(mesh, deformed, shape, source_map, family):
    """|f(source_map) - pixel centre| at every pixel, the face found by the numpy test."""
    rows, cols = shape
    targets = deformed[mesh.faces]
    labels = _locate_on_lattice(targets, 0.0, 0.0, 1.0, cols, rows).ravel()
    assert np.all(labels >= 0)
    z = source_map[..., 0].astype(float).ravel() + 1j * source_map[..., 1].ravel()
    values = barycentric_coordinates(mesh.vertices[mesh.faces[labels]], z, family)
    w = np.arange(rows * cols) % cols + 1j * (np.arange(rows * cols) // cols)
    return np.abs(np.einsum("pj,pj->p", values, targets[labels]) - w)


@pytest.mark.parametrize("accuracy", ["fast", "exact"])
def test_identity_reproduces_input_exactly(cat, mesh, accuracy):
    result = render(cat, mesh, mesh.vertices, cat.shape[:2], accuracy=accuracy)
    np.testing.assert_array_equal(result.image, cat)
    assert result.uncovered_pixels == 0 and result.flipped_faces.size == 0
    assert result.not_converged == 0


def test_similarity_matches_warp_affine(cat, mesh):
    scale, angle, shift = 0.8, np.deg2rad(12.0), 30 + 10j
    rotation = scale * np.exp(1j * angle)
    deformed = rotation * mesh.vertices + shift
    rows, cols = cat.shape[:2]
    result = render(cat, mesh, deformed, (rows, cols))
    a, b = rotation.real, rotation.imag
    matrix = np.array([[a, -b, shift.real], [b, a, shift.imag]])
    expected = cv2.warpAffine(cat, matrix, (cols, rows), flags=cv2.INTER_LINEAR)
    # Interior: pixels whose preimage is at least 2 px inside the source image.
    yy, xx = np.mgrid[:rows, :cols]
    pre = (xx + 1j * yy - shift) / rotation
    inner = (pre.real > 2) & (pre.real < cols - 3) & (pre.imag > 2) & (pre.imag < rows - 3)
    assert inner.sum() > 0.4 * inner.size
    diff = np.abs(result.image.astype(int) - expected.astype(int))[inner]
    assert diff.max() <= 3 and diff.mean() < 0.5
    np.testing.assert_allclose(result.source_map[..., 0][inner], pre.real[inner], atol=0.01)
    np.testing.assert_allclose(result.source_map[..., 1][inner], pre.imag[inner], atol=0.01)


def test_fast_within_005_pixel_of_exact_on_a_real_solve(cat, solved):
    mesh, deformed, shape = solved
    exact = render(cat, mesh, deformed, shape, accuracy="exact")
    fast = render(cat, mesh, deformed, shape)
    assert exact.uncovered_pixels == 0 and fast.uncovered_pixels == 0
    assert exact.not_converged == 0 and fast.not_converged == 0
    deviation = np.hypot(*(fast.source_map - exact.source_map).transpose(2, 0, 1))
    assert deviation.max() < 0.05
    # Every pixel inverted once by "exact": the tie rule writes each pixel by exactly one
    # face. "fast" inverts on a lattice (plus the cells it refines), far fewer points.
    assert exact.inverted_points == shape[0] * shape[1]
    assert fast.inverted_points < 0.5 * exact.inverted_points
    # Round trip: the forward map of the source positions hits the pixel centres
    # (float32 positions ~ 200 px carry ~1e-5 px of rounding).
    assert _forward_residual(mesh, deformed, shape, exact.source_map, "mean_value").max() < 1e-4
    # "fast" interpolates where its error estimate allows (REFINE_TOLERANCE source px).
    assert _forward_residual(mesh, deformed, shape, fast.source_map, "mean_value").max() < 0.03


@pytest.mark.parametrize("family", ["mean_value", "wachspress", "laplace"])
def test_fast_on_the_pipeline_solve(pipeline_solve, family):
    image, mesh, deformed, shape = pipeline_solve
    exact = render(image, mesh, deformed, shape, family, accuracy="exact")
    fast = render(image, mesh, deformed, shape, family)
    assert fast.not_converged == 0 and exact.not_converged == 0
    assert fast.uncovered_pixels == exact.uncovered_pixels
    deviation = np.hypot(*(fast.source_map - exact.source_map).transpose(2, 0, 1))
    assert deviation.max() < 0.05
    assert np.quantile(deviation, 0.999) < 0.01
    if family == "mean_value":  # the lattice path: fewer inversions than pixels
        assert fast.inverted_points < 0.95 * shape[0] * shape[1]
        # A rough cell's pixels take the interpolant plus one step with the corners'
        # inverse derivative: they were most of the 1% worst (99% at 0.0072 px before the
        # step, 0.0029 px with it).
        assert np.quantile(deviation, 0.99) < 0.4 * REFINE_TOLERANCE
    # The forward map of fast's source positions hits the pixel centres.
    if exact.uncovered_pixels == 0:
        residual = _forward_residual(mesh, deformed, shape, fast.source_map, family)
        assert np.quantile(residual, 0.999) < 0.02


@pytest.mark.parametrize("step", [2, 4, 8])
def test_fast_covers_the_same_pixels_as_exact(pipeline_solve, step):
    _, mesh, deformed, shape = pipeline_solve
    # Shrunk and shifted: uncovered pixels on all sides, vertices at fractional places.
    moved = 0.93 * deformed + 7.3 + 5.6j
    exact_map, exact_covered, exact_stats = _kernel(mesh, moved, shape, "mean_value", 0, 1e-6)
    fast_map, fast_covered, stats = _kernel(mesh, moved, shape, "mean_value", step, 1e-3)
    assert not exact_covered.all()
    np.testing.assert_array_equal(fast_covered, exact_covered)
    # The same faces fail to converge somewhere (one boundary face, per pixel in both).
    np.testing.assert_array_equal(stats[:, 3] > 0, exact_stats[:, 3] > 0)
    good = exact_stats[:, 3] == 0  # pixels of faces that converged everywhere
    faces = np.asarray(mesh.faces)
    keep = np.zeros(shape, dtype=bool)
    labels = _locate_on_lattice(moved[faces], 0.0, 0.0, 1.0, shape[1], shape[0])
    keep[labels >= 0] = good[labels[labels >= 0]]
    deviation = np.hypot(*(fast_map - exact_map).transpose(2, 0, 1))[exact_covered & keep]
    assert deviation.max() < 0.05


def test_fast_flipped_and_uncovered_semantics(cat, mesh):
    rows, cols = cat.shape[:2]
    deformed = 0.8 * mesh.vertices + 4 + 2j
    face = mesh.faces.shape[0] // 2
    corners = mesh.faces[face]
    centre = deformed[corners].mean()
    deformed[corners] = np.conj(deformed[corners] - centre) + centre  # mirrored: flipped
    results = {}
    for accuracy in ("fast", "exact"):
        with pytest.warns(RuntimeWarning, match="fold-over"):
            results[accuracy] = render(cat, mesh, deformed, (rows, cols), accuracy=accuracy)
    fast, exact = results["fast"], results["exact"]
    np.testing.assert_array_equal(fast.flipped_faces, exact.flipped_faces)
    assert face in fast.flipped_faces
    assert fast.uncovered_pixels == exact.uncovered_pixels > 0
    # Holes (the margins) filled from the same nearest covered pixels. Around the flipped
    # face its neighbours overlap, where either may win: compared farther away only.
    deviation = np.hypot(*(fast.source_map - exact.source_map).transpose(2, 0, 1))
    yy, xx = np.mgrid[:rows, :cols]
    away = np.abs(xx + 1j * yy - centre) > 3 * mesh.edge
    assert deviation[away].max() < 0.05


@pytest.mark.parametrize("family", COMPILED_FAMILIES)
def test_compiled_engine_matches_numpy_engine(cat, solved, family):
    mesh, deformed, shape = solved
    args = (cat, mesh, deformed, shape, family, "bilinear", "exact", 4, 1e-6, 50, None)
    compiled = _render_checked(*args, engine="compiled")
    reference = _render_checked(*args, engine="numpy")
    assert compiled.not_converged == 0 and reference.not_converged == 0
    assert compiled.uncovered_pixels == reference.uncovered_pixels == 0
    assert np.abs(compiled.source_map - reference.source_map).max() < 1e-3
    fast = render(cat, mesh, deformed, shape, family)
    assert fast.not_converged == 0
    bound = 1.1e-3 if family == "triangulated" else 0.03  # per pixel, or interpolated
    assert _forward_residual(mesh, deformed, shape, fast.source_map, family).max() < bound
    if family == "triangulated":
        assert compiled.max_iterations == 0  # the exact affine inverse, no Newton


def test_non_convex_face_covered_once(cat, mesh):
    rows, cols = cat.shape[:2]
    deformed = mesh.vertices.copy()
    face = mesh.faces[np.argmin(np.abs(mesh.vertices[mesh.faces].mean(axis=1) - 120 - 80j))]
    centre = deformed[face].mean()
    deformed[face[0]] = centre + 0.3 * (deformed[face[0]] - centre)  # a reflex vertex
    targets = deformed[mesh.faces]
    edges = np.roll(targets, -1, axis=1) - targets
    turns = np.imag(np.conj(edges) * np.roll(edges, -1, axis=1))
    assert np.any(turns < 0) and np.all(signed_area(targets) > 0)
    args = (cat, mesh, deformed, (rows, cols), "mean_value", "bilinear", "exact", 4, 1e-6, 50,
            None)
    compiled = _render_checked(*args, engine="compiled")
    reference = _render_checked(*args, engine="numpy")
    assert compiled.uncovered_pixels == 0 and compiled.inverted_points == rows * cols
    assert compiled.not_converged == 0
    assert np.abs(compiled.source_map - reference.source_map).max() < 1e-3


def test_per_pixel_path_meets_its_tolerance_on_distorted_faces(cat, mesh):
    # Jittered vertices: non-convex and far-from-affine faces, on which the history
    # predictor often misses tol and the chord step (carried Jacobian, values-only check)
    # takes over. Whatever path a pixel took, it is accepted only within tol.
    rows, cols = cat.shape[:2]
    inner = np.ones(mesh.vertices.size)
    inner[mesh.boundary] = 0.0  # the outline stays the image's
    jitter = np.random.default_rng(3).normal(0, 7.0, mesh.vertices.size) * inner
    deformed = mesh.vertices + jitter * np.exp(1j * np.arange(mesh.vertices.size))
    targets = deformed[mesh.faces]
    assert (signed_area(targets) > 0).all()
    edges = np.roll(targets, -1, axis=1) - targets
    turns = np.imag(np.conj(edges) * np.roll(edges, -1, axis=1))
    assert (turns < 0).any(axis=1).sum() >= 8
    shape = (rows, cols)
    for tol in (1e-3, 1e-6):
        source_map, covered, stats = _kernel(mesh, deformed, shape, "mean_value", 0, tol)
        assert covered.all() and stats[:, 3].sum() == 0
        assert stats[:, 0].sum() == rows * cols  # every pixel inverted once
        residual = _forward_residual(mesh, deformed, shape, source_map, "mean_value")
        assert residual.max() < tol + 1e-4  # + float32 rounding of the positions
    # The fast and exact maps agree to the fast tolerance's effect.
    fast_map = _kernel(mesh, deformed, shape, "mean_value", 0, 1e-3)[0]
    assert np.abs(fast_map - source_map).max() < 0.01


def test_coverage_matches_numpy_engine_pixel_for_pixel(cat, mesh):
    rows, cols = cat.shape[:2]
    deformed = 0.55 * mesh.vertices + 3.3 + 1.7j
    args = (cat, mesh, deformed, (rows, cols), "mean_value", "bilinear", "exact", 4, 1e-6, 50,
            None)
    compiled = _render_checked(*args, engine="compiled")
    reference = _render_checked(*args, engine="numpy")
    assert compiled.uncovered_pixels == reference.uncovered_pixels > 0
    assert compiled.inverted_points == rows * cols - compiled.uncovered_pixels
    # Filled the same way from the same covered set: the maps agree everywhere.
    assert np.abs(compiled.source_map - reference.source_map).max() < 1e-3


def test_warm_up_and_lazy_import():
    assert warm_up() >= 0.0
    code = "import sys, retarget.render; assert 'numba' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
@pytest.mark.parametrize("channels", [None, 3, 4])
def test_dtypes_and_channels(cat, mesh, dtype, channels):
    base = cat.astype(np.float32) / 255
    if channels is None:
        image = base.mean(axis=2)
    elif channels == 4:
        image = np.dstack([base, np.linspace(0, 1, base.shape[1])[None].repeat(base.shape[0], 0)])
    else:
        image = base
    scale = 1.0 if dtype == np.float32 else np.iinfo(dtype).max
    image = (image * scale).astype(dtype)
    keep = image.copy()
    result = render(image, mesh, mesh.vertices * 0.9 + 5, (150, 220), interpolation="bicubic")
    assert result.image.dtype == dtype
    assert result.image.shape == (150, 220, *image.shape[2:])
    np.testing.assert_array_equal(image, keep)
    identity = render(image, mesh, mesh.vertices, image.shape[:2], interpolation="nearest")
    np.testing.assert_array_equal(identity.image, image)


@pytest.mark.parametrize("family", ["wachspress", "laplace", "triangulated", "mls"])
def test_families_render(cat, mesh, family):
    rows, cols = cat.shape[:2]
    deformed = smooth_warp(mesh.vertices, mesh.width, mesh.height)
    result = render(cat, mesh, deformed, (rows, int(0.7 * cols)), family)
    assert result.not_converged == 0 and result.uncovered_pixels == 0


def test_slow_family_small_output():
    image = skimage.data.chelsea()[:40, :60].copy()
    small = regular_mesh("hexagon", 60, 40, 15.0)
    deformed = smooth_warp(small.vertices, small.width, small.height)
    result = render(image, small, deformed, (40, 42), "harmonic", lattice_step=8)
    assert result.not_converged == 0


def test_uncovered_pixels_filled_and_counted(cat, mesh):
    rows, cols = cat.shape[:2]
    deformed = mesh.vertices * 0.5  # covers about a quarter of the output
    counts = []
    for accuracy in ("fast", "exact"):
        result = render(cat, mesh, deformed, (rows, cols), accuracy=accuracy)
        xmax, ymax = deformed.real.max(), deformed.imag.max()
        yy, xx = np.mgrid[:rows, :cols]
        outside = (xx > xmax + 1) | (yy > ymax + 1)
        # The zig-zag outline leaves notches of at most one face each along two sides.
        notches = (xmax + ymax) / (1.5 * mesh.edge * 0.5) * (mesh.edge * 0.5) ** 2
        assert outside.sum() <= result.uncovered_pixels < outside.sum() + notches
        counts.append(result.uncovered_pixels)
        # Filled from the nearest covered pixel: the far corner repeats a border pixel.
        corner = result.source_map[-1, -1]
        nearest = np.isclose(result.source_map[..., 0], corner[0]) & np.isclose(
            result.source_map[..., 1], corner[1]
        )
        assert nearest.sum() > 1
    assert counts[0] == counts[1]  # both count by the same pixel-centre test


@pytest.mark.parametrize(
    "case", ["specks", "one large hole", "many tiles", "near and far", "no hole"])
def test_nearest_covered_is_at_the_distance_transform_distance(case):
    # The search gives, for every hole, a covered pixel exactly as near as the whole map's
    # Euclidean distance transform says the nearest is, in each of its paths: the rings
    # of offsets (specks, many tiles), windows, a hole larger than a window's padding,
    # more tiles than windows, and holes of both kinds at once.
    from scipy import ndimage

    rng = np.random.default_rng(len(case))
    rows, cols = 7 * HOLE_TILE + 5, 9 * HOLE_TILE + 3
    covered = np.ones((rows, cols), dtype=bool)
    if case == "specks":
        for y, x in rng.integers(0, (rows, cols), (12, 2)):
            covered[y : y + rng.integers(1, 4), x : x + rng.integers(1, 4)] = False
        covered[0, 0] = covered[-1, -1] = False  # at the corners, windows are clipped
    elif case == "one large hole":
        covered[40 : 40 + 3 * HOLE_TILE, 50 : 50 + 3 * HOLE_TILE] = False
    elif case == "many tiles":
        covered.ravel()[rng.choice(rows * cols, 4 * HOLE_WINDOWS, replace=False)] = False
    elif case == "near and far":
        covered[3, :] = False  # a sliver the rings place
        covered[60:60 + 2 * HOLE_RADIUS + 3, 70:90] = False  # a centre past HOLE_RADIUS
        covered[150:153, 200:260] = False
    holes, nearest = _nearest_covered(covered)
    np.testing.assert_array_equal(holes, np.flatnonzero(~covered))
    assert covered.ravel()[nearest].all()
    if case == "no hole":
        assert holes.size == 0
        return
    expected = ndimage.distance_transform_edt(~covered).ravel()[holes]
    found = np.hypot(nearest // cols - holes // cols, nearest % cols - holes % cols)
    np.testing.assert_allclose(found, expected, rtol=0, atol=1e-12)


def test_flipped_face_reported(cat, mesh):
    deformed = mesh.vertices.copy()
    face = mesh.faces.shape[0] // 2
    corners = mesh.faces[face]
    centre = deformed[corners].mean()
    deformed[corners] = 2 * centre - deformed[corners]  # half turn: still positive area
    deformed[corners] = np.conj(deformed[corners] - centre) + centre  # mirror: negative
    with pytest.warns(RuntimeWarning, match="fold-over"):
        result = render(cat, mesh, deformed, cat.shape[:2])
    assert face in result.flipped_faces


def test_validation(cat, mesh):
    shape = cat.shape[:2]
    with pytest.raises(ValueError, match="image"):
        render(cat.astype(np.int32), mesh, mesh.vertices, shape)
    with pytest.raises(ValueError, match="image"):
        render(cat[..., :2], mesh, mesh.vertices, shape)
    with pytest.raises(ValueError, match="image"):
        render(cat.astype(np.float64), mesh, mesh.vertices, shape)
    with pytest.raises(ValueError, match="deformed"):
        render(cat, mesh, mesh.vertices[:-1], shape)
    with pytest.raises(ValueError, match="deformed"):
        render(cat, mesh, np.full(mesh.vertices.shape, np.nan + 0j), shape)
    with pytest.raises(ValueError, match="output_shape"):
        render(cat, mesh, mesh.vertices, (0, 10))
    with pytest.raises(ValueError, match="interpolation"):
        render(cat, mesh, mesh.vertices, shape, interpolation="lanczos")
    with pytest.raises(ValueError, match="accuracy"):
        render(cat, mesh, mesh.vertices, shape, accuracy="medium")
    with pytest.raises(ValueError, match="lattice_step"):
        render(cat, mesh, mesh.vertices, shape, lattice_step=1)
    with pytest.raises(ValueError, match="coordinates"):
        render(cat, mesh, mesh.vertices, shape, "nope")
    with pytest.raises(ValueError, match="mesh"):
        render(cat, "mesh", mesh.vertices, shape)
    with pytest.raises(ValueError, match="threads"):
        render(cat, mesh, mesh.vertices, shape, threads=0)


def test_threads_restored(cat, mesh):
    before, before_numba = cv2.getNumThreads(), numba.get_num_threads()
    render(cat, mesh, mesh.vertices, cat.shape[:2], threads=1)
    render(cat, mesh, mesh.vertices, cat.shape[:2], "mls", threads=1)
    assert cv2.getNumThreads() == before and numba.get_num_threads() == before_numba


def test_draw_mesh(cat, mesh):
    keep = cat.copy()
    drawn = draw_mesh(cat, mesh.vertices, mesh.faces)
    np.testing.assert_array_equal(cat, keep)
    assert drawn.shape == cat.shape and drawn.dtype == cat.dtype
    changed = np.any(drawn != cat, axis=2)
    assert 0.05 < changed.mean() < 0.6
    gray = draw_mesh(cat[..., 0].astype(np.float32) / 255, mesh.vertices, mesh.faces)
    assert gray.max() == 1.0
    with pytest.raises(ValueError, match="faces"):
        draw_mesh(cat, mesh.vertices, mesh.faces + mesh.vertices.size)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        draw_mesh(cat, mesh.vertices, mesh.faces, color=(0, 255, 0), thickness=2)


@pytest.mark.parametrize(("chosen", "expected"), [(None, "PASSIVE"), ("ACTIVE", "ACTIVE")])
def test_import_sets_a_passive_openmp_wait_unless_the_caller_chose(chosen, expected):
    # Spinning OpenMP threads (numba's kernels) would hold the cores during cv2.remap.
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if chosen is not None:
        env["OMP_WAIT_POLICY"] = chosen
    code = "import os, retarget; print(os.environ['OMP_WAIT_POLICY'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == expected


def _hexagon(scale_x: float, scale_y: float) -> tuple[np.ndarray, np.ndarray]:
    source = 10.0 * np.exp(2j * np.pi * np.arange(6) / 6) + 50 + 40j
    deformed = (source.real - 50) * scale_x + 1j * (source.imag - 40) * scale_y + 30 + 30j
    return source, deformed


@pytest.mark.parametrize(
    "scale_x, scale_y, expected",
    [(1.0, 1.0, (5, 5)), (0.75, 1.0, (5, 5)), (2.0, 3.0, (5, 5)), (0.5, 1.0, (3, 5)),
     (1.0, 0.3, (5, 2)), (0.05, 1.0, (2, 5)), (0.5, 0.25, (3, 2))],
)
def test_face_step_shrinks_with_the_squeeze_along_each_axis(scale_x, scale_y, expected):
    # The inverse map's stretch along x is 1 / scale_x (along y 1 / scale_y); each axis's
    # step keeps 5 up to STEP_STRETCH = 1.5 and shrinks as 1 / stretch past it, never
    # under 2.
    source, deformed = _hexagon(scale_x, scale_y)
    steps = _raster._face_step(source.real, source.imag, deformed.real, deformed.imag, 5)
    assert steps == expected
    # A quarter turn swaps the axes.
    turned = (deformed - 30 - 30j) * 1j + 30 + 30j
    assert _raster._face_step(source.real, source.imag, turned.real, turned.imag, 5) == (
        expected[::-1])
    # At any angle neither step is under the one the largest stretch gives (the stretch
    # along an axis is at most the largest).
    largest = 1 / min(scale_x, scale_y)
    isotropic = 5 if largest <= 1.5 else max(2, int(5 * 1.5 / largest))
    for angle in np.linspace(0.1, 3.0, 7):
        turned = (deformed - 30 - 30j) * np.exp(1j * angle) + 30 + 30j
        steps = _raster._face_step(source.real, source.imag, turned.real, turned.imag, 5)
        assert min(steps) >= isotropic


def test_fast_within_005_pixel_of_exact_on_a_strong_squeeze(cat):
    # The pipeline's own 3x horizontal squeeze (the 16:9 -> 9:16 kind of change): the
    # squeezed faces' steps shrink, and the lattice keeps its accuracy there. Cells are
    # interpolated up to the budget (REFINE_TOLERANCE source px), pixels inverted one by
    # one come within the Newton tolerance: 99% of the pixels within the budget.
    rows, cols = cat.shape[:2]
    result = retarget(cat, size=(cols // 3, rows), crop="none", threads=1)
    half = 0.5 + 0.5j
    mesh = dataclasses.replace(result.mesh, vertices=result.mesh.vertices - half)
    deformed = result.deformed - half
    targets = deformed[mesh.faces]
    steps = np.array([_raster._face_step(s.real, s.imag, t.real, t.imag, 5)
                      for s, t in zip(mesh.vertices[mesh.faces], targets, strict=True)])
    # Squeezed along x only: narrow cells, the full height (anisotropic cells).
    assert steps[:, 0].min() == 2 and steps[:, 1].max() == 5
    assert (steps[:, 0] < steps[:, 1]).mean() > 0.5
    shape = result.image.shape[:2]
    exact = render(cat, mesh, deformed, shape, accuracy="exact")
    fast = render(cat, mesh, deformed, shape)
    assert fast.uncovered_pixels == exact.uncovered_pixels
    assert fast.not_converged == exact.not_converged
    deviation = np.hypot(*(fast.source_map - exact.source_map).transpose(2, 0, 1))
    assert deviation.max() < 0.05
    assert np.quantile(deviation, 0.99) < 0.4 * REFINE_TOLERANCE


def _overlapping_warp():
    """A handle dragged 11 px on a small photo: three faces around it overlap, all of
    positive signed area (one of them self-intersecting)."""
    photo = np.ascontiguousarray(skimage.data.astronaut()[::4, ::4])
    result = retarget(photo, size=(100, 128), points=[((64, 64), (75, 62)),
                      ((100, 30), (None, 23))], floor=0.2, mesh="square", crop="none")
    half = 0.5 + 0.5j
    mesh = dataclasses.replace(result.mesh, vertices=result.mesh.vertices - half)
    return photo, mesh, result.deformed - half, result.image.shape[:2]


def test_overlap_suspects_are_the_faces_that_can_overlap(mesh):
    from retarget.render import _overlap_suspects

    faces = mesh.faces
    source = mesh.vertices[faces]
    # A similarity moves nothing out of place.
    moved = (0.7 + 0.2j) * mesh.vertices + 3 - 2j
    assert not _overlap_suspects(faces, source, moved[faces]).any()
    # An interior vertex pushed across its neighbours: faces around it intersect
    # themselves, and the vertices next to it wind twice; faces three rings away are not
    # suspected (those two rings away are when their bounding boxes meet a face whose
    # edges cross).
    interior = np.argmin(np.abs(mesh.vertices - (mesh.width + 1j * mesh.height) / 2))
    pushed = mesh.vertices.copy()
    pushed[interior] += 2.5 * mesh.edge
    suspects = _overlap_suspects(faces, source, pushed[faces])
    around = (faces == interior).any(axis=1)
    ring = np.isin(faces, faces[around]).any(axis=1)
    second = np.isin(faces, faces[ring]).any(axis=1)
    assert suspects[around].all() and not suspects[~second].any()
    _, overlap_mesh, deformed, _ = _overlapping_warp()
    polygons = deformed[overlap_mesh.faces]
    assert (signed_area(polygons) > 0).all()
    assert _overlap_suspects(overlap_mesh.faces, overlap_mesh.vertices[overlap_mesh.faces],
                             polygons).sum() >= 2


def _claimed_twice(targets, rows, cols):
    """The usable faces holding a pixel centre another usable face holds too (the
    rasteriser's own crossing rule, every pixel of every bounding box)."""
    from retarget.render import _inside_polygons

    index = np.flatnonzero(signed_area(targets) > 0)
    polygons = targets[index]
    x0 = np.clip(np.ceil(polygons.real.min(axis=1)), 0, cols).astype(np.int64)
    x1 = np.clip(np.floor(polygons.real.max(axis=1)), -1, cols - 1).astype(np.int64)
    y0 = np.clip(np.ceil(polygons.imag.min(axis=1)), 0, rows).astype(np.int64)
    y1 = np.clip(np.floor(polygons.imag.max(axis=1)), -1, rows - 1).astype(np.int64)
    width, height = np.maximum(x1 - x0 + 1, 0), np.maximum(y1 - y0 + 1, 0)
    owner = np.repeat(np.arange(index.size), width * height)
    local = np.arange(owner.size) - np.repeat(np.cumsum(width * height) - width * height,
                                              width * height)
    px, py = x0[owner] + local % width[owner], y0[owner] + local // width[owner]
    hit = _inside_polygons(polygons, owner, px.astype(float), py.astype(float))
    pixel = (py * cols + px)[hit]
    twice = np.bincount(pixel, minlength=rows * cols)[pixel] > 1
    return np.unique(index[owner[hit][twice]])


@pytest.mark.parametrize(("name", "aspect"), [("immunohistochemistry", "4:5"), ("text", "1:1")])
def test_every_face_sharing_a_pixel_is_an_overlap_suspect(name, aspect):
    # Strong squeezes of small photos: some hexagons cross two of their edges with their
    # angles still summing to 4 pi, and overlap their neighbours with no vertex winding
    # twice (the angle tests alone missed 11 of the text warp's 18 overlapping faces).
    from retarget.render import _overlap_suspects

    photo = cv2.resize(getattr(skimage.data, name)(), (421, 237),
                       interpolation=cv2.INTER_AREA)
    result = retarget(photo, aspect=aspect, crop="none", threads=1)
    half = 0.5 + 0.5j
    faces = result.mesh.faces
    targets = (result.deformed - half)[faces]
    twice = _claimed_twice(targets, *result.image.shape[:2])
    assert twice.size >= 2
    crossed = edges_cross(targets)
    assert crossed.any() and (signed_area(targets[crossed]) > 0).all()
    suspects = _overlap_suspects(faces, (result.mesh.vertices - half)[faces], targets)
    assert suspects[twice].all()
    # So the render is the same whatever the threads' timing and number.
    mesh = dataclasses.replace(result.mesh, vertices=result.mesh.vertices - half)
    shape = result.image.shape[:2]
    first = render(photo, mesh, result.deformed - half, shape, threads=2)
    for threads in (2, 2, 2, 1):
        again = render(photo, mesh, result.deformed - half, shape, threads=threads)
        np.testing.assert_array_equal(again.source_map, first.source_map)


def test_overlapping_faces_render_the_same_in_every_run():
    # Overlapping faces claim the same pixels; the compiled engine renders them in
    # groups after the rest, so the winner does not depend on the threads' timing (before,
    # one pixel of this warp took either face's colour, 116 levels apart, run to run).
    photo, mesh, deformed, shape = _overlapping_warp()
    first = render(photo, mesh, deformed, shape, threads=2)
    assert first.overlapping_faces.size >= 2 and first.flipped_faces.size == 0
    numpy_engine = _render_checked(photo, mesh, deformed, shape, "mean_value", "bilinear",
                                   "fast", 5, None, 50, 2, engine="numpy")
    np.testing.assert_array_equal(numpy_engine.overlapping_faces, first.overlapping_faces)
    # A gentle warp overlaps nowhere.
    assert render(photo, mesh, 0.9 * mesh.vertices + 2, shape).overlapping_faces.size == 0
    for _ in range(12):
        again = render(photo, mesh, deformed, shape, threads=2)
        np.testing.assert_array_equal(again.source_map, first.source_map)
    # Nor on the number of threads (one thread takes the faces in mesh order, two
    # interleaved).
    alone = render(photo, mesh, deformed, shape, threads=1)
    np.testing.assert_array_equal(alone.source_map, first.source_map)


@numba.njit(parallel=True)
def _take_tickets(count, workers, counter):
    """The schedule of render_faces: workers take numbers from one counter until none is
    left; how often each number was taken."""
    taken = np.zeros(count, dtype=np.int64)
    for _ in numba.prange(workers):
        while True:
            k = _raster._fetch_add(counter, 1, 1)
            if k >= count:
                break
            taken[k] += 1
    return taken


def test_the_schedule_hands_out_every_chunk_once():
    for workers in (1, 2, 5):
        counter = np.zeros(3, dtype=np.int64)
        taken = _take_tickets(20000, workers, counter)
        assert (taken == 1).all()
        # Each worker's last, empty-handed, draw; the other counters untouched.
        np.testing.assert_array_equal(counter, [0, 20000 + workers, 0])


def test_one_call_renders_the_passes_in_order():
    # The overlapping warp's passes (the rest, then groups of faces that may overlap) in
    # one kernel call give what one call per pass, in order, gives.
    _, mesh, deformed, shape = _overlapping_warp()
    faces = np.asarray(mesh.faces)
    targets = deformed[faces]
    arrays = [np.ascontiguousarray(a) for a in (mesh.vertices[faces].real,
              mesh.vertices[faces].imag, targets.real, targets.imag)]
    from retarget.render import _disjoint_groups, _overlap_suspects

    usable = signed_area(targets) > 0
    overlapping = usable & _overlap_suspects(faces, mesh.vertices[faces], targets)
    passes = np.where(usable & ~overlapping, 1, 0)
    for group, chosen in enumerate(_disjoint_groups(targets, overlapping), start=2):
        passes[chosen] = group
    assert passes.max() >= 3
    one = [np.zeros((*shape, 2), np.float32), np.zeros(shape, np.uint8),
           np.zeros((faces.shape[0], 4), np.int64)]
    _raster.render_faces(*arrays, passes, 1, 1e-3, 50, 5, REFINE_TOLERANCE, *one, 2)
    each = [np.zeros((*shape, 2), np.float32), np.zeros(shape, np.uint8),
            np.zeros((faces.shape[0], 4), np.int64)]
    for p in range(1, passes.max() + 1):
        stats = np.zeros_like(each[2])
        _raster.render_faces(*arrays, (passes == p).astype(np.uint8), 1, 1e-3, 50, 5,
                             REFINE_TOLERANCE, each[0], each[1], stats, 2)
        each[2][passes == p] = stats[passes == p]
    for a, b in zip(one, each, strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_kernel_renders_each_usable_face_once_whatever_the_schedule(pipeline_solve):
    _, mesh, deformed, shape = pipeline_solve
    faces = np.asarray(mesh.faces)
    targets = deformed[faces]
    usable = signed_area(targets) > 0
    kept = usable & (np.arange(faces.shape[0]) % 3 != 0)  # holes in the list of faces
    arrays = [np.ascontiguousarray(a) for a in (mesh.vertices[faces].real,
              mesh.vertices[faces].imag, targets.real, targets.imag)]
    labels = _locate_on_lattice(targets, 0.0, 0.0, 1.0, shape[1], shape[0]).reshape(shape)
    runs = []
    for workers in (1, 2, 3):  # 3 workers on at most 2 threads
        source_map = np.zeros((*shape, 2), dtype=np.float32)
        covered = np.zeros(shape, dtype=np.uint8)
        stats = np.full((faces.shape[0], 4), -1, dtype=np.int64)
        _raster.render_faces(*arrays, kept.astype(np.uint8), 1, 1e-3, 50, 5, REFINE_TOLERANCE,
                             source_map, covered, stats, workers)
        np.testing.assert_array_equal(covered.astype(bool), (labels >= 0) & kept[labels])
        assert (stats[~kept] == 0).all() and (stats[kept, 0] > 0).all()
        runs.append((source_map, stats))
    for source_map, stats in runs[1:]:
        np.testing.assert_array_equal(source_map, runs[0][0])
        np.testing.assert_array_equal(stats, runs[0][1])


def test_the_render_does_not_depend_on_the_threads(pipeline_solve):
    image, mesh, deformed, shape = pipeline_solve
    one = render(image, mesh, deformed, shape, threads=1)
    two = render(image, mesh, deformed, shape, threads=2)
    np.testing.assert_array_equal(one.source_map, two.source_map)
    np.testing.assert_array_equal(one.image, two.image)
    assert one.inverted_points == two.inverted_points


def test_disjoint_groups_partition_the_chosen_faces(mesh):
    from retarget.render import _disjoint_groups

    rng = np.random.default_rng(5)
    targets = mesh.vertices[mesh.faces] + rng.normal(0, 3, mesh.faces.shape)
    chosen = rng.random(mesh.faces.shape[0]) < 0.4
    groups = _disjoint_groups(targets, chosen)
    assert len(groups) > 1
    np.testing.assert_array_equal(np.sum(groups, axis=0), chosen.astype(int))
    for group in groups:
        boxes = targets[group]
        x0, x1 = boxes.real.min(1), boxes.real.max(1)
        y0, y1 = boxes.imag.min(1), boxes.imag.max(1)
        meets = ((x0[:, None] <= x1) & (x0 <= x1[:, None]) & (y0[:, None] <= y1)
                 & (y0 <= y1[:, None]))
        np.testing.assert_array_equal(meets, np.eye(group.sum(), dtype=bool))
    assert _disjoint_groups(targets, np.zeros_like(chosen)) == []


def _residual_of_the_warp(mesh, deformed, shape, source_map, family):
    """|f(z) - pixel centre| for each pixel's source ``z``, ``f`` the map of the face
    holding ``z`` in the *source* mesh: the warp itself. (The residual of the formula a
    face's inversion solved does not see a spurious preimage: that formula, extended
    past its face, meets ``w`` outside it too.) A source outside the mesh by more than
    the kernel's margin counts as infinitely far."""
    z = source_map[..., 0].astype(float).ravel() + 1j * source_map[..., 1].ravel()
    low = mesh.vertices.real.min() + 1j * mesh.vertices.imag.min()
    high = mesh.vertices.real.max() + 1j * mesh.vertices.imag.max()
    clipped = (np.clip(z.real, low.real, high.real)
               + 1j * np.clip(z.imag, low.imag, high.imag))
    faces = locate(mesh, clipped)
    # Within the margin of the mesh's outline between its corners too (a hexagon mesh's
    # outline is jagged, its bounding box holds points outside every face): the face
    # found a margin's step away, in one of eight directions, as the kernel's face test
    # accepts a point that close to its face.
    for angle in np.arange(8) * np.pi / 4:
        lost = np.flatnonzero(faces < 0)
        if not lost.size:
            break
        stepped = clipped[lost] + _raster.INSIDE_MARGIN * np.exp(1j * angle)
        faces[lost] = locate(mesh, stepped)
    residual = np.full(z.shape, np.inf)
    near = (faces >= 0) & (np.abs(clipped - z) <= _raster.INSIDE_MARGIN)
    values = barycentric_coordinates(mesh.vertices[mesh.faces[faces[near]]], clipped[near],
                                     family)
    rows, cols = shape
    w = np.arange(rows * cols) % cols + 1j * (np.arange(rows * cols) // cols)
    images = np.einsum("pj,pj->p", values, deformed[mesh.faces[faces[near]]])
    residual[near] = np.abs(images - w[near])
    return residual.reshape(shape)


@pytest.mark.parametrize(("name", "size", "aspect", "family", "accuracy"), [
    *((*case, accuracy) for case in [
        ("retina", (327, 245), "9:16", "mean_value"),
        ("text", (163, 122), "9:16", "mean_value"),
        ("coins", (188, 106), "1:1", "mean_value"),
        ("coins", (267, 150), "1:1", "wachspress"),
    ] for accuracy in ("fast", "exact")),
    # The numpy engine (MLS).
    ("coins", (150, 84), "1:1", "mls", "exact"),
    # A hexagon border face (x from -6 to 6 px) overlapping itself claims pixel (27, 8),
    # whose source lies 0.018 px outside the face's slanted edge, within the face test's
    # margin: the face's MLS map takes it exactly onto the pixel. The residual read it as
    # infinitely far (outside every face) until it honoured the margin on the outline
    # between the mesh's corners too.
    ("coins", (100, 100), "16:9", "mls", "exact"),
    ("coins", (188, 106), "1:1", "mls", "fast"),
    ("astronaut", (160, 160), "16:9", "mls", "fast"),
])
def test_every_pixel_samples_a_preimage_under_the_warp(name, size, aspect, family, accuracy):
    # Strong aspect changes of small photos distort faces near folds so much that a
    # face's formula has solutions outside the face: before the renderer checked that a
    # pixel's source lies in its face (and seeded Newton over the face when it did not),
    # these warps sampled 2 to 263 pixels from up to 23 px away or from outside the mesh.
    photo = skimage.data.text() if name == "text" else getattr(skimage.data, name)()
    photo = cv2.resize(photo, size, interpolation=cv2.INTER_AREA)
    result = retarget(photo, aspect=aspect, crop="none", coordinates=family, threads=1)
    half = 0.5 + 0.5j
    mesh = dataclasses.replace(result.mesh, vertices=result.mesh.vertices - half,
                               origin=result.mesh.origin - half)
    shape = result.image.shape[:2]
    rendered = render(photo, mesh, result.deformed - half, shape, family,
                      accuracy=accuracy, threads=1)
    residual = _residual_of_the_warp(mesh, result.deformed - half, shape,
                                     rendered.source_map, family)
    # Every pixel maps back onto itself (the fast path within its 0.01 px budget times
    # the map's stretch) but those filled from a covered neighbour and those reported as
    # not converged (the best iterate inside the face), all of them near their pixel.
    # The numpy engine's fast mode checks its lattice cells at their centres only (0.2 px
    # seen): it also sampled the output's last column and row along one lattice line
    # (the MLS astronaut's border 7 px off) and took the cells of one face as smooth.
    limit = 0.5 if (family, accuracy) == ("mls", "fast") else 0.05
    off = np.count_nonzero(residual > limit)
    assert off <= rendered.uncovered_pixels + rendered.not_converged
    assert residual.max() < 3.0
