"""Straight lines: detection, the bending energy as a theorem, the solve with it
(:mod:`retarget.lines`, the ``extra`` term of :class:`retarget.solve.ConformalSolver`)."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest
from skimage import data

from retarget import lines as lines_module
from retarget import retarget
from retarget.constraints import point_constraints, sliding_border
from retarget.energy import conformal_energy_matrix
from retarget.lines import (
    DETECTION_MAX_SIDE,
    OBJECT_BOOST,
    SAMPLE_SPACING,
    BendRows,
    check_lines,
    detect_lines,
    detection_side,
    extend_along_edges,
    find_segments,
    line_bending,
    line_energy_matrix,
    line_operator,
    line_table,
    merge_collinear,
    outside_objects,
    term_samples_per_edge,
)
from retarget.mesh import regular_mesh
from retarget.solve import ConformalSolver, _real_form

KINDS = ("triangle", "square", "hexagon")
FAMILIES = ("mean_value", "wachspress")
SEGMENTS = np.array([[5 + 20j, 110 + 32j], [60 + 4j, 63 + 86j], [10 + 80j, 100 + 10j]])


def small_mesh(kind: str):
    return regular_mesh(kind, 120.0, 90.0, 12.0)


def real_vector(w: np.ndarray) -> np.ndarray:
    return np.concatenate([w.real, w.imag])


def affine(z: np.ndarray, seed: int) -> np.ndarray:
    """A random real affine map of the points z (not a similarity)."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(2, 2))
    b = rng.normal(size=2) * 10
    return (a[0, 0] * z.real + a[0, 1] * z.imag + b[0]) + 1j * (
        a[1, 0] * z.real + a[1, 1] * z.imag + b[1])


# ----------------------------------------------------------------------- the energy term


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("family", FAMILIES)
def test_matrix_is_symmetric_positive_semidefinite(kind, family):
    mesh = small_mesh(kind)
    matrix = line_energy_matrix(mesh, SEGMENTS, family, weight=3.0).toarray()
    assert matrix.shape == (2 * mesh.vertices.size,) * 2
    assert np.array_equal(matrix, matrix.T)
    eigenvalues = np.linalg.eigvalsh(matrix)
    assert eigenvalues.max() > 0
    assert eigenvalues.min() >= -1e-10 * eigenvalues.max()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_zero_on_every_affine_map(kind, seed):
    mesh = small_mesh(kind)
    matrix = line_energy_matrix(mesh, SEGMENTS, weight=5.0)
    x = real_vector(affine(mesh.vertices, seed))
    scale = abs(matrix).sum(axis=1).max() * float(x @ x)
    assert abs(float(x @ (matrix @ x))) <= 1e-12 * scale


@pytest.mark.parametrize("kind", KINDS)
def test_bent_line_energy_is_positive_and_is_the_sum_of_its_terms(kind):
    """A quadratic bend gives the documented sum, computed here from the sample images."""
    mesh = small_mesh(kind)
    weight = 2.0
    segment = np.array([[10 + 40j, 110 + 40j]])
    bent = mesh.vertices + 1j * 0.003 * (mesh.vertices.real - 60.0) ** 2
    matrix = line_energy_matrix(mesh, segment, weight=weight)
    x = real_vector(bent)
    value = float(x @ (matrix @ x))
    # Independently: sample images through point constraint rows, second differences.
    _, _, points = line_operator(mesh, segment)
    spacing = abs(points[1] - points[0])
    images = point_constraints(mesh, points, points).operator @ bent
    second = images[:-2] - 2 * images[1:-1] + images[2:]
    normal = 1j  # the segment runs along x
    expected = weight * mesh.face_area * np.sum(
        ((second * np.conj(normal)).real / spacing) ** 2)
    assert value > 0
    assert value == pytest.approx(expected, rel=1e-9)


def test_the_term_scales_with_its_weight_and_vanishes_at_zero():
    mesh = small_mesh("hexagon")
    one = line_energy_matrix(mesh, SEGMENTS, weight=1.0)
    assert abs(line_energy_matrix(mesh, SEGMENTS, weight=4.0) - 4.0 * one).max() <= (
        1e-12 * abs(one).max())
    assert line_energy_matrix(mesh, SEGMENTS, weight=0.0).nnz == 0
    assert line_energy_matrix(mesh, np.zeros((0, 2)), weight=1.0).nnz == 0


@pytest.mark.parametrize("kind", KINDS)
def test_null_space_is_unchanged_and_the_bordered_system_stays_definite(kind):
    """null(Q + M) = null(Q) (the similarities); on the null space of the border rows
    both are positive definite."""
    mesh = small_mesh(kind)
    q = _real_form(conformal_energy_matrix(mesh, "mean_value")).toarray()
    m = line_energy_matrix(mesh, SEGMENTS, weight=10.0).toarray()
    scale = np.linalg.eigvalsh(q).max()

    def nullity(matrix):
        return int(np.sum(np.abs(np.linalg.eigvalsh(matrix)) <= 1e-9 * scale))

    assert nullity(q) == 4  # w -> a w + b, a and b complex
    assert nullity(q + m) == nullity(q)
    border = sliding_border(mesh, 80.0, 90.0)
    count = mesh.vertices.size
    rows = np.zeros((border.row_axes.size, 2 * count))
    dense = border.row_operator.toarray()
    for axis in (0, 1):
        rows[border.row_axes == axis, axis * count:(axis + 1) * count] = dense[
            border.row_axes == axis]
    coordinate = np.zeros((border.coordinate_vertices.size, 2 * count))
    coordinate[np.arange(coordinate.shape[0]),
               border.coordinate_vertices + count * border.coordinate_axes] = 1.0
    g = np.vstack([rows, coordinate])
    _, singular, vt = np.linalg.svd(g)
    basis = vt[int(np.sum(singular > 1e-10 * singular.max())):].T
    plain = np.linalg.eigvalsh(basis.T @ q @ basis).min()
    with_lines = np.linalg.eigvalsh(basis.T @ (q + m) @ basis).min()
    assert plain > 1e-9 * scale
    assert with_lines >= plain * (1 - 1e-9)


def test_solve_with_the_term_meets_the_border_and_minimises_the_sum():
    mesh = regular_mesh("hexagon", 120.0, 90.0, 10.0)
    weights = np.full(mesh.faces.shape[0], 0.02)
    centres = mesh.vertices[mesh.faces].mean(axis=1)
    weights[np.abs(centres - (60 + 50j)) < 22] = 1.0  # a stiff disk under the line
    matrix = conformal_energy_matrix(mesh, "mean_value", weights)
    border = sliding_border(mesh, 80.0, 90.0)
    segment = np.array([[4 + 24j, 116 + 24j]])
    extra = line_energy_matrix(mesh, segment, weight=50.0)
    plain = ConformalSolver(matrix, border).solve()
    straight = ConformalSolver(matrix, border, extra=extra).solve()
    x_plain, x_straight = real_vector(plain), real_vector(straight)
    q = _real_form(matrix) + extra
    assert x_straight @ (q @ x_straight) <= x_plain @ (q @ x_plain) * (1 + 1e-12)
    assert line_bending(mesh, straight, segment)[0] < 0.5 * line_bending(mesh, plain,
                                                                        segment)[0]
    images = border.row_operator @ straight
    coordinate = np.where(border.row_axes == 0, images.real, images.imag)
    assert np.abs(coordinate - border.row_values).max() <= 1e-9 * 120


def test_refactor_keeps_the_term():
    mesh = regular_mesh("hexagon", 120.0, 90.0, 10.0)
    border = sliding_border(mesh, 80.0, 90.0)
    extra = line_energy_matrix(mesh, np.array([[4 + 24j, 116 + 24j]]), weight=50.0)
    weights = np.linspace(0.05, 1.0, mesh.faces.shape[0])
    matrix = conformal_energy_matrix(mesh, "mean_value", weights)
    solver = ConformalSolver(conformal_energy_matrix(mesh, "mean_value"), border,
                             extra=extra)
    solver.refactor(matrix)
    fresh = ConformalSolver(matrix, border, extra=extra).solve()
    assert np.abs(solver.solve() - fresh).max() <= 1e-8 * 120


def test_extra_needs_a_real_problem_and_a_symmetric_matrix():
    mesh = small_mesh("square")
    matrix = conformal_energy_matrix(mesh, "mean_value")
    extra = line_energy_matrix(mesh, SEGMENTS)
    pins = point_constraints(mesh, [20 + 20j, 90 + 60j], [20 + 20j, 80 + 60j])
    with pytest.raises(ValueError, match="extra"):
        ConformalSolver(matrix, pins, extra=extra)
    border = sliding_border(mesh, 80.0, 90.0)
    with pytest.raises(ValueError, match="extra"):
        ConformalSolver(matrix, border, extra=extra[:-1, :-1])
    skew = extra.tolil()
    skew[0, 1] = skew[0, 1] + 1.0
    with pytest.raises(ValueError, match="extra must be symmetric"):
        ConformalSolver(matrix, border, extra=skew.tocsr())


# ---------------------------------------------------------------------- the measure


def test_bending_is_zero_for_affine_maps_and_the_bow_of_a_bend():
    mesh = regular_mesh("square", 120.0, 90.0, 10.0)
    segment = np.array([[10 + 40j, 110 + 40j]])
    assert line_bending(mesh, affine(mesh.vertices, 3), segment)[0] <= 1e-9
    c = 0.002
    bent = mesh.vertices + 1j * c * (mesh.vertices.real - 60.0) ** 2
    # The bow of y = c (x - 60)^2 over x in [10, 110] is c 50^2; the interpolant of the
    # quadratic on cells of edge e is off by at most c e^2.
    assert line_bending(mesh, bent, segment)[0] == pytest.approx(c * 50**2, abs=c * 100)



@pytest.mark.parametrize("edge", [6.0, 12.0, 18.0, 36.0, 90.0])
def test_the_term_samples_every_cell_edge_and_at_most_every_sample_spacing(edge,
                                                                           monkeypatch):
    mesh = regular_mesh("square", 40 * edge, 30 * edge, edge)
    segment = np.array([[edge + 2j * edge, 31 * edge + 2j * edge]])  # 30 edges long
    _, _, points = line_operator(mesh, segment)
    spacing = abs(points[1] - points[0])
    assert term_samples_per_edge(edge) == max(1.0, edge / SAMPLE_SPACING)
    assert spacing <= min(edge, SAMPLE_SPACING) * (1 + 1e-12)
    assert spacing >= 0.95 * min(edge, SAMPLE_SPACING)  # not denser than that
    # The measure samples three times as densely: a bow between the term's samples shows.
    measured = []
    real_operator = lines_module.line_operator

    def recording(mesh, segments, coordinates="mean_value", samples_per_edge=None):
        measured.append(samples_per_edge)
        return real_operator(mesh, segments, coordinates, samples_per_edge)

    monkeypatch.setattr(lines_module, "line_operator", recording)
    line_bending(mesh, mesh.vertices, segment)
    assert measured == [3 * term_samples_per_edge(edge)]


def line_near_disk(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A textured 400 x 300 scene: a cat's face in a disk, a dark line passing above it and
    a slanted one beside it; the drawn segments in area coordinates."""
    gray = textured((300, 400), seed)
    image = np.dstack([gray] * 3)
    face = cv2.resize(data.chelsea(), (120, 120))
    inside = np.hypot(*np.mgrid[-60:60, -60:60]) < 60
    image[110:230, 140:260][inside] = face[inside]
    ends = [(20, 95 + 10 * seed, 380, 85 + 10 * seed), (270 + 5 * seed, 20, 300, 290)]
    for x0, y0, x1, y1 in ends:
        cv2.line(image, (x0, y0), (x1, y1), (20, 20, 20), 3)
    drawn = np.array([[x0 + 1j * y0, x1 + 1j * y1] for x0, y0, x1, y1 in ends])
    return image, drawn + (0.5 + 0.5j)


def test_lines_stay_straight_between_the_samples_of_cells_larger_than_the_spacing(
        monkeypatch):
    """With cells of 36 px the term samples every 18 px: a line passing near an object
    bowed between samples one cell apart (0.25-1.24 px), and stays within a fraction of
    a pixel (measured here at twelve samples per edge, whatever the term's sampling)."""
    bends = {}
    for spacing in (SAMPLE_SPACING, np.inf):  # np.inf: one sample per cell edge
        monkeypatch.setattr(lines_module, "SAMPLE_SPACING", spacing)
        bends[spacing] = []
        for seed in range(4):
            image, drawn = line_near_disk(seed)
            result = retarget(image, aspect="1:1", lines="auto", crop="none", cell=36)
            operator, start, _ = line_operator(result.mesh, drawn, "mean_value", 12.0)
            images = operator @ result.deformed
            for a, b in itertools.pairwise(start):
                chord = (images[b - 1] - images[a]) / abs(images[b - 1] - images[a])
                bends[spacing].append(np.abs(((images[a:b] - images[a])
                                              * np.conj(chord)).imag).max())
    new, old = np.array(bends[SAMPLE_SPACING]), np.array(bends[np.inf])
    assert new.max() < 0.25
    assert new.sum() < old.sum() / 3

# -------------------------------------------------------------------- detection


def textured(shape=(192, 256), seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.normal(128, 18, shape).astype(np.float32)
    return np.clip(cv2.GaussianBlur(noise, (0, 0), 1.5), 0, 255).astype(np.uint8)


def covered(found: np.ndarray, a: complex, b: complex, tolerance: float = 2.0) -> float:
    """Fraction of the segment a -> b covered by found segments along it."""
    unit = (b - a) / abs(b - a)
    t = np.linspace(0, abs(b - a), 200)
    hit = np.zeros(t.size, bool)
    for p, q in found:
        rp, rq = (p - a) * np.conj(unit), (q - a) * np.conj(unit)
        if max(abs(rp.imag), abs(rq.imag)) <= tolerance:
            low, high = sorted([rp.real, rq.real])
            hit |= (t >= low) & (t <= high)
    return float(hit.mean())


def test_detects_long_lines_over_texture_and_merges_a_dashed_one():
    image = textured()
    cv2.line(image, (10, 40), (245, 52), 20, 2, cv2.LINE_AA)
    cv2.line(image, (200, 15), (190, 180), 235, 2, cv2.LINE_AA)
    for x in range(20, 230, 30):  # a dashed line: pieces of 22 px, gaps of 8 px
        cv2.line(image, (x, 150), (x + 22, 150), 235, 2, cv2.LINE_AA)
    found = detect_lines(image, min_length=0.3)
    assert covered(found, 10 + 40j, 245 + 52j) >= 0.9
    assert covered(found, 200 + 15j, 190 + 180j) >= 0.9
    assert covered(found, 20 + 150j, 232 + 150j) >= 0.8
    lengths = np.abs(found[:, 1] - found[:, 0])
    assert np.all(lengths >= 0.3 * 256 - 1e-9)
    assert np.all(np.diff(lengths) <= 0)  # longest first


def half_navy(seed: int = 5) -> np.ndarray:
    """An RGB texture, gray on the left half and navy on the right, the navy of the
    brightness (luma) of a dark gray line drawn over it: the line is seen there by its
    colour alone (a cable against a dark blue sky)."""
    noise = textured(seed=seed).astype(np.float32) - 128
    image = np.empty((*noise.shape, 3), np.float32)
    image[:, :128] = (150, 150, 150)
    image[:, 128:] = (14, 33, 140)  # luma 40, Cb 186
    return np.clip(image + 0.3 * noise[..., None], 0, 255).astype(np.uint8)


def luma(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def test_a_line_seen_by_its_colour_over_part_of_its_length_is_found_whole():
    image = half_navy()
    cv2.line(image, (10, 60), (245, 60), (40, 40, 40), 2, cv2.LINE_AA)
    # Over the navy the line differs from the ground by about one gray level.
    assert abs(int(luma(image)[60, 200]) - int(luma(image)[40, 200])) <= 3
    # Found whole (its two edges, 2 px either side of the drawn middle).
    assert covered(find_segments(image), 10 + 60j, 245 + 60j, 2.5) >= 0.9
    # The gray alone sees the left half.
    assert covered(find_segments(luma(image)), 10 + 60j, 245 + 60j, 2.5) <= 0.6
    # So does the extension along the line's edges, given the gray alone.
    # A piece along the line's lower edge ending 40 px into the navy (the reach is 77 px).
    piece = np.array([[100 + 62j, 170 + 62j]])
    assert extend_along_edges(piece, image)[0, 1].real >= 240
    assert extend_along_edges(piece, luma(image))[0, 1].real <= 180


def test_colour_completes_lines_of_the_gray_but_does_not_start_lines():
    image = half_navy()
    # Over the navy only: no brightness edge anywhere along it.
    cv2.line(image, (140, 120), (250, 120), (40, 40, 40), 2, cv2.LINE_AA)
    found = find_segments(image)
    assert covered(found, 140 + 120j, 250 + 120j, 2.5) == 0.0
    # A line of the gray where colour adds nothing is kept as the gray found it.
    cv2.line(image, (10, 30), (120, 30), (230, 230, 230), 2, cv2.LINE_AA)
    found, gray_found = find_segments(image), find_segments(luma(image))
    assert covered(found, 10 + 30j, 120 + 30j, 2.5) >= 0.9
    near = [np.abs(segments.mean(axis=1).imag - 30) < 5 for segments in (found, gray_found)]
    np.testing.assert_array_equal(found[near[0]], gray_found[near[1]])


@pytest.mark.parametrize("kind", ["uint16", "float32"])
def test_an_image_of_another_dtype_gives_the_segments_of_its_uint8_copy(kind):
    # The gray of a uint16 image was scaled as if it were 0-255 and saturated: no lines.
    image = np.ascontiguousarray(data.astronaut()[::2, ::2])
    other = image.astype(np.uint16) * 257 if kind == "uint16" else (
        image.astype(np.float32) / 255)
    expected = find_segments(image)
    assert expected.shape[0] > 5
    np.testing.assert_allclose(find_segments(other), expected, rtol=0, atol=1e-9)
    gray = luma(image)
    gray_other = gray.astype(np.uint16) * 257 if kind == "uint16" else (
        gray.astype(np.float32) / 255)
    np.testing.assert_allclose(find_segments(gray_other), find_segments(gray), rtol=0,
                               atol=1e-9)


def test_short_lines_are_dropped_and_texture_alone_gives_none():
    image = textured(seed=1)
    assert detect_lines(image, min_length=0.15).shape == (0, 2)
    cv2.line(image, (30, 60), (70, 60), 20, 2, cv2.LINE_AA)  # 40 px < 0.2 * 256
    assert detect_lines(image, min_length=0.2).shape == (0, 2)
    assert detect_lines(image, min_length=0.1).shape[0] >= 1


def test_lines_inside_important_objects_are_dropped_but_not_lines_beside_them():
    image = textured(seed=2)
    cv2.line(image, (30, 60), (220, 60), 20, 2, cv2.LINE_AA)
    cv2.line(image, (30, 140), (220, 140), 20, 2, cv2.LINE_AA)
    importance = np.zeros(image.shape, np.float32)
    importance[100:180, :] = 1.0  # an object around the second line
    importance[58:63, :] = 1.0  # the first line is salient itself: still a line
    found = detect_lines(image, min_length=0.3, importance=importance)
    assert covered(found, 30 + 60j, 220 + 60j) >= 0.9
    assert covered(found, 30 + 140j, 220 + 140j) == 0.0
    assert covered(detect_lines(image, min_length=0.3), 30 + 140j, 220 + 140j) >= 0.9


def test_a_line_through_an_object_is_kept_when_its_part_outside_is_a_line_itself():
    image = textured(seed=2)
    cv2.line(image, (30, 140), (220, 140), 20, 2, cv2.LINE_AA)
    importance = np.zeros(image.shape, np.float32)
    importance[100:180, :150] = 1.0  # an object around 120 of the line's 190 px
    found = detect_lines(image, min_length=0.25, importance=importance)
    # The 70 px outside the object are at least a quarter of the 256 px side: kept whole.
    assert covered(found, 30 + 140j, 220 + 140j) >= 0.9
    # Not a third of it: the line is the object's, and dropped.
    found = detect_lines(image, min_length=0.3, importance=importance)
    assert covered(found, 30 + 140j, 220 + 140j) == 0.0
    # The pipeline's two halves of detect_lines, with the same minimum, give the same.
    kept = outside_objects(find_segments(image, 0.25), importance, 0.5, 0.25)
    assert np.array_equal(kept, detect_lines(image, min_length=0.25, importance=importance))


def test_the_detection_side_follows_the_input_between_the_map_and_its_bound():
    assert detection_side((480, 640), 256) == 256  # 0.4 x 640: the map itself
    assert detection_side((866, 1155), 256) == 462
    assert detection_side((3000, 4000), 256) == DETECTION_MAX_SIDE
    assert detection_side((3000, 4000), 700) == 700  # never below the map's side
    assert detection_side((100, 120), 256) == 256


def test_an_image_too_small_for_the_detector_has_no_segments():
    # OpenCV's fast line detector asserts on an image under 6 px on a side.
    for shape in [(2, 2), (3, 2), (5, 300), (300, 5)]:
        image = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
        assert find_segments(image).shape == (0, 2)
        assert detect_lines(image, importance=np.zeros(shape, np.float32)).shape == (0, 2)
    assert find_segments(np.zeros((6, 6), np.uint8)).shape == (0, 2)  # accepted, flat


def test_merge_joins_collinear_pieces_only():
    pieces = np.array([[0 + 0j, 40 + 0.3j], [45 + 0.4j, 90 + 0.5j],  # collinear, gap 5
                       [0 + 6j, 90 + 6j],  # parallel, 6 px away
                       [50 + 10j, 50 + 60j]])  # across
    merged = merge_collinear(pieces, max_gap=10.0)
    assert merged.shape == (3, 2)
    joined = merged[np.argmax(np.abs(merged[:, 1] - merged[:, 0]) * (
        np.abs(merged.mean(axis=1).imag) < 3))]
    assert sorted([joined[0].real, joined[1].real]) == pytest.approx([0, 90], abs=0.1)
    assert merge_collinear(pieces[:2], max_gap=2.0).shape == (2, 2)  # gap too wide


def test_a_zero_length_piece_does_not_join_distant_pieces():
    # Collinear pieces 80 px apart, a point between them: a point has no direction, and
    # links only to what lies within the gap of it.
    pieces = np.array([[0 + 0j, 40 + 0j], [120 + 0j, 120 + 0j], [200 + 0j, 240 + 0j]])
    assert merge_collinear(pieces, max_gap=10.0).shape == (3, 2)
    near = np.array([[0 + 0j, 40 + 0j], [45 + 0j, 45 + 0j], [50 + 0j, 90 + 0j]])
    merged = merge_collinear(near, max_gap=10.0)
    assert merged.shape == (1, 2)
    assert sorted([merged[0, 0].real, merged[0, 1].real]) == pytest.approx([0, 90], abs=1e-9)


def along_and_across(points: np.ndarray, a: complex, b: complex) -> np.ndarray:
    """Points in the frame of a -> b: real part along it from a, imaginary across."""
    return (points - a) * np.conj((b - a) / abs(b - a))


@pytest.mark.parametrize("angle", [0.0, 17.0, 90.0, 143.0])
def test_a_segment_extends_to_the_ends_of_its_drawn_line_and_no_further(angle):
    """The middle third of a drawn line over texture grows to the line's ends (the
    texture alone carries it no further than the bridged gap)."""
    image = textured(seed=3)
    centre, half = 128 + 96j, 80.0
    unit = complex(np.cos(np.radians(angle)), np.sin(np.radians(angle)))
    a, b = centre - half * unit, centre + half * unit
    # One pixel wide: both its edges lie within a pixel of its middle (a thicker line's
    # pieces run along its edges, and are extended along them).
    cv2.line(image, (round(a.real * 16), round(a.imag * 16)),
             (round(b.real * 16), round(b.imag * 16)), 30, 1, cv2.LINE_AA, 4)
    middle = np.array([[centre - half / 3 * unit, centre + half / 3 * unit]])
    extended = extend_along_edges(middle, image)
    frame = along_and_across(extended[0], a, b)
    assert frame.real == pytest.approx([0.0, 2 * half], abs=3.0)
    assert np.abs(frame.imag).max() <= 1e-9  # along its own direction
    # The original lies inside its extension, in order.
    inner = along_and_across(middle[0], a, b).real
    assert frame.real[0] <= inner[0] <= inner[1] <= frame.real[1]


def test_an_edge_of_another_orientation_does_not_carry_an_extension():
    """A horizontal line ends at a vertical one: the vertical line's edge pixels lie on
    the horizontal line's path, but their gradient is along it, not across."""
    image = np.full((120, 200), 128, np.uint8)
    cv2.line(image, (20, 60), (120, 60), 30, 2)
    cv2.line(image, (124, 10), (124, 110), 30, 6)  # across the horizontal one's path
    cv2.line(image, (128, 60), (190, 60), 30, 2)  # the horizontal line goes on beyond it
    extended = extend_along_edges(np.array([[40 + 60j, 100 + 60j]]), image, max_gap=2)
    assert extended[0, 0].real == pytest.approx(20, abs=2.0)
    assert extended[0, 1].real < 124
    # With a gap that bridges the vertical line, the extension goes on beyond it.
    bridged = extend_along_edges(np.array([[40 + 60j, 100 + 60j]]), image, max_gap=12,
                                 reach=1.0)
    assert bridged[0, 1].real == pytest.approx(190, abs=2.0)
    # At most ``reach`` of the longer side at each end.
    reached = extend_along_edges(np.array([[40 + 60j, 100 + 60j]]), image, max_gap=12,
                                 reach=0.25)
    assert reached[0, 1].real == pytest.approx(150, abs=1e-9)


def test_extension_keeps_the_order_and_zero_reach_changes_nothing():
    image = textured(seed=4)
    cv2.line(image, (10, 30), (240, 30), 20, 1, cv2.LINE_AA)
    segments = np.array([[100 + 30j, 150 + 30j], [60 + 150j, 60 + 170j], [5 + 5j, 5 + 5j]])
    assert np.array_equal(extend_along_edges(segments, image, reach=0.0), segments)
    extended = extend_along_edges(segments, image, reach=0.5)
    assert extended.shape == segments.shape
    assert extended[0, 0].real < 12 and extended[0, 1].real > 238
    assert np.array_equal(extended[1], segments[1])  # over texture alone: no edge to follow
    assert extended[2, 0] == extended[2, 1] == 5 + 5j  # no direction: left alone
    assert extend_along_edges(np.zeros((0, 2), complex), image).shape == (0, 2)


def test_object_faces_weigh_more_only_while_lines_are_kept():
    from retarget.crop import OBJECT_LEVEL
    from retarget.pipeline import base_face_weights

    mesh = small_mesh("hexagon")
    rng = np.random.default_rng(0)
    importance = rng.uniform(0, 1, mesh.faces.shape[0])
    protection = (rng.uniform(0, 1, importance.size) > 0.9).astype(float)
    plain = base_face_weights(mesh, importance, protection, 0.1, 1.0)
    kept = base_face_weights(mesh, importance, protection, 0.1, 1.0, keeps_lines=True)
    objects = importance >= OBJECT_LEVEL
    assert objects.any() and (~objects).any()
    assert np.array_equal(kept[~objects], plain[~objects])
    assert np.allclose(kept[objects], OBJECT_BOOST * plain[objects], rtol=1e-15)


@pytest.mark.parametrize(("call", "name"), [
    (lambda: term_samples_per_edge(0.0), "edge"),
    (lambda: term_samples_per_edge(float("nan")), "edge"),
    (lambda: term_samples_per_edge(True), "edge"),
    (lambda: extend_along_edges(SEGMENTS, textured(), max_gap=-1), "max_gap"),
    (lambda: extend_along_edges(SEGMENTS, textured(), max_gap=2.5), "max_gap"),
    (lambda: extend_along_edges(SEGMENTS, textured(), max_angle=120.0), "max_angle"),
    (lambda: extend_along_edges(SEGMENTS, textured(), max_angle="20"), "max_angle"),
    (lambda: extend_along_edges(SEGMENTS, textured(), reach=float("inf")), "reach"),
    (lambda: extend_along_edges(SEGMENTS, textured(), reach=float("nan")), "reach"),
    (lambda: extend_along_edges([[1, 2, 3]], textured()), "segments"),
    (lambda: extend_along_edges(SEGMENTS, np.zeros((1, 5))), "image"),
    (lambda: check_lines("yes", 0.1, 1.0), "lines"),
    (lambda: check_lines(None, 0.1, 1.0), "lines"),
    (lambda: check_lines("auto", 0.0, 1.0), "line_min_length"),
    (lambda: check_lines("auto", 1.5, 1.0), "line_min_length"),
    (lambda: check_lines("auto", float("nan"), 1.0), "line_min_length"),
    (lambda: check_lines("auto", 0.1, -1.0), "line_weight"),
    (lambda: check_lines("auto", 0.1, float("inf")), "line_weight"),
    (lambda: check_lines("auto", 0.1, True), "line_weight"),
    (lambda: detect_lines(np.zeros((1, 5)), min_length=0.1), "image"),
    (lambda: detect_lines(textured(), min_length=2.0), "min_length"),
    (lambda: detect_lines(textured(), importance=np.zeros((3, 3))), "importance"),
    (lambda: line_energy_matrix(small_mesh("square"), [[1, 2, 3]]), "segments"),
    (lambda: line_energy_matrix(small_mesh("square"), SEGMENTS, weight=-1.0), "weight"),
    (lambda: line_energy_matrix(small_mesh("square"), SEGMENTS, stretch=(0.0, 1.0)),
     "stretch"),
    (lambda: line_energy_matrix(small_mesh("square"), SEGMENTS, directions=[1j, 1]),
     "directions"),
    (lambda: line_energy_matrix(small_mesh("square"), SEGMENTS, directions=[1j, 0, 1]),
     "directions"),
    (lambda: line_energy_matrix(small_mesh("square"), SEGMENTS,
                                directions=[1j, np.nan, 1]), "directions"),
])
def test_bad_values_name_the_parameter(call, name):
    with pytest.raises(ValueError, match=rf"^{name} "):
        call()


# ------------------------------------------------------ the plain stretch's direction


STRETCH = (0.5, 1.0)


def test_uneven_stretch_along_the_stretched_line_is_free_but_not_along_the_source():
    """Vertex displacements along the image of a slanted line under the plain stretch keep
    its image straight: the term measured across that image is zero; measured across the
    source direction (a 60 degree line turned by 14 degrees) it charges sin^2 of the turn
    of what the same displacement across the line costs."""
    mesh = small_mesh("hexagon")
    segment = np.array([[20 + 5j, 60 + 5j + 40j * np.sqrt(3)]])
    stretched = STRETCH[0] * mesh.vertices.real + 1j * STRETCH[1] * mesh.vertices.imag
    vector = segment[0, 1] - segment[0, 0]
    image = STRETCH[0] * vector.real + 1j * STRETCH[1] * vector.imag
    along = ((mesh.vertices - segment[0, 0]) * np.conj(vector / abs(vector))).real
    uneven = stretched + image / abs(image) * 0.004 * along**2  # not affine along it
    bent = stretched + 1j * image / abs(image) * 0.004 * along**2  # across it
    x, y = real_vector(uneven), real_vector(bent)
    plain = line_energy_matrix(mesh, segment, weight=1.0, stretch=STRETCH)
    source = line_energy_matrix(mesh, segment, weight=1.0)
    bend = float(y @ (plain @ y))
    turn = abs(np.angle(image / vector))
    assert bend > 0
    assert abs(float(x @ (plain @ x))) <= 1e-12 * bend
    assert float(x @ (source @ x)) >= 0.5 * np.sin(turn) ** 2 * bend
    assert line_bending(mesh, uneven, segment)[0] <= 1e-9
    assert line_bending(mesh, bent, segment)[0] > 1.0


@pytest.mark.parametrize("kind", KINDS)
def test_with_a_stretch_still_psd_zero_on_affine_maps_same_null_space(kind):
    mesh = small_mesh(kind)
    matrix = line_energy_matrix(mesh, SEGMENTS, weight=5.0, stretch=(0.6, 1.2))
    dense = matrix.toarray()
    assert np.array_equal(dense, dense.T)
    eigenvalues = np.linalg.eigvalsh(dense)
    assert eigenvalues.min() >= -1e-10 * eigenvalues.max() > -np.inf
    for seed in (0, 1):
        x = real_vector(affine(mesh.vertices, seed))
        scale = abs(matrix).sum(axis=1).max() * float(x @ x)
        assert abs(float(x @ (matrix @ x))) <= 1e-12 * scale
    q = _real_form(conformal_energy_matrix(mesh, "mean_value")).toarray()
    top = np.linalg.eigvalsh(q).max()
    assert np.sum(np.abs(np.linalg.eigvalsh(q + dense)) <= 1e-9 * top) == 4


# ------------------------------------------------------------ directions of one's own


def second_difference_rows(mesh, segments, directions, weight):
    """The rows R of the term, one second difference at a time (the reference)."""
    operator, start, _ = line_operator(mesh, segments)
    rows = []
    for k, direction in enumerate(directions):
        normal = 1j * direction / abs(direction)
        spacing = abs(segments[k, 1] - segments[k, 0]) / (start[k + 1] - start[k] - 1)
        scale = np.sqrt(weight * mesh.face_area) / spacing
        for i in range(start[k] + 1, start[k + 1] - 1):
            d = (operator[i - 1] - 2 * operator[i] + operator[i + 1]).toarray().ravel()
            rows.append(scale * np.concatenate([normal.real * d, normal.imag * d]))
    return np.array(rows)


@pytest.mark.parametrize("kind", KINDS)
def test_measured_across_any_directions_the_term_is_r_transpose_r_on_one_pattern(kind):
    # One BendRows serves any directions: R^T R of the rows built one by one, exactly
    # symmetric, on the same stored pattern (a horizontal and a vertical line included,
    # whose normals have a zero part), and the plain stretch's directions give the
    # stretch's term.
    mesh = small_mesh(kind)
    segments = np.concatenate([SEGMENTS, [[5 + 60j, 115 + 60j], [30 + 5j, 30 + 85j]]])
    bends = BendRows(mesh, segments, "mean_value", 5.0)
    vector = segments[:, 1] - segments[:, 0]
    turned = vector * np.exp(0.4j)
    patterns = set()
    for directions in (vector, turned, 0.6 * vector.real + 1.2j * vector.imag):
        matrix = bends.matrix(directions)
        rows = second_difference_rows(mesh, segments, directions, 5.0)
        expected = rows.T @ rows
        scale = np.abs(expected).max()
        assert np.abs(matrix.toarray() - expected).max() <= 1e-12 * scale
        assert (matrix != matrix.T).nnz == 0
        patterns.add((matrix.indptr.tobytes(), matrix.indices.tobytes()))
    assert len(patterns) == 1
    stretched = line_energy_matrix(mesh, segments, weight=5.0, stretch=(0.6, 1.2))
    given = line_energy_matrix(mesh, segments, weight=5.0,
                               directions=0.6 * vector.real + 1.2j * vector.imag)
    assert np.abs((stretched - given).toarray()).max() <= 1e-12 * np.abs(
        stretched.toarray()).max()


def test_line_table_rows_are_the_endpoints_and_bending():
    segments = np.array([[1 + 2j, 3 + 4j], [5 + 6j, 7 + 8j]])
    assert line_table(segments, [0.5, 1.5]) == [[1, 2, 3, 4, 0.5], [5, 6, 7, 8, 1.5]]
    assert line_table(segments, np.array([0.5, 1.5]), -0.5 - 0.5j)[1] == [4.5, 5.5, 6.5,
                                                                           7.5, 1.5]
    assert line_table(np.zeros((0, 2), complex), []) == []
    with pytest.raises(ValueError, match="bending"):
        line_table(segments, [0.5])
