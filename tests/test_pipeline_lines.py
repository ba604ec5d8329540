"""retarget(..., lines="auto"): long straight lines stay straight (issue 17)."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from retarget import pipeline, retarget
from retarget.lines import line_bending

#: The drawn lines of :func:`lines_scene` at 320 x 240, pixel centres.
DRAWN = np.array([[10 + 52j, 310 + 52j],  # passes just above the disk
                  [40 + 15j, 40 + 225j],  # a pole beside it
                  [255 + 12j, 300 + 228j]])  # a slanted one


def lines_scene(seed: int = 0) -> np.ndarray:
    """The issue's scene: three long straight lines and a salient disk, over texture."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.normal(0, 14, (240, 320)).astype(np.float32), (0, 0), 1.2)
    image = np.clip(np.stack([120 + noise, 140 + noise, 110 + noise], axis=2), 0, 255)
    image = image.astype(np.uint8)
    cv2.circle(image, (160, 125), 62, (230, 60, 40), -1, cv2.LINE_AA)
    for p, q in DRAWN:
        cv2.line(image, (round(p.real * 16), round(p.imag * 16)),
                 (round(q.real * 16), round(q.imag * 16)), (20, 20, 20), 3, cv2.LINE_AA, 4)
    return image


def run(image, **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return retarget(image, **options)


@pytest.fixture(scope="module")
def both():
    # The line term on the paper's energy alone (upright=0): the turning term straightens
    # the line past the disk by itself (test_upright_straightens_the_line_past_the_disk).
    image = lines_scene()
    return (run(image, aspect="1:1", crop="none", lines="none", upright=0),
            run(image, aspect="1:1", crop="none", lines="auto", upright=0))


def test_lines_none_reports_nothing(both):
    plain, _ = both
    assert plain.lines.shape == (0, 2) and plain.line_bending.shape == (0,)


def test_auto_finds_the_drawn_lines_and_reports_their_bending(both):
    _, straight = both
    area = DRAWN + (0.5 + 0.5j)
    for p, q in area:
        unit = (q - p) / abs(q - p)
        offsets = [max(abs(((a - p) * np.conj(unit)).imag), abs(((b - p) * np.conj(unit)).imag))
                   for a, b in straight.lines]
        # Some segment lies along the drawn line: along one of its edges, 1.5 px off its
        # centre, within a pixel of the working image (1.25 input px).
        assert min(offsets) <= 4.0
    assert straight.line_bending.shape == (straight.lines.shape[0],)
    assert np.allclose(straight.line_bending, line_bending(
        straight.mesh, straight.deformed, straight.lines))


def test_auto_keeps_the_drawn_lines_straighter(both):
    plain, straight = both
    area = DRAWN + (0.5 + 0.5j)
    before = line_bending(plain.mesh, plain.deformed, area)
    after = line_bending(straight.mesh, straight.deformed, area)
    assert before[0] > 3.0  # the line passing the disk bows without the term
    assert after[0] < 0.5 * before[0]
    assert after.max() < before.max()


def test_a_similar_target_is_still_the_plain_resize():
    """Halving both sides: the scaling has zero conformal energy and zero bending (the
    term vanishes on affine maps), so it stays the minimiser with the term."""
    image = lines_scene(1)
    plain = run(image, size=(160, 120), crop="none", lines="none")
    straight = run(image, size=(160, 120), crop="none", lines="auto")
    assert straight.lines.shape[0] >= 3
    assert np.abs(straight.deformed - plain.deformed).max() <= 1e-6 * 320
    assert np.abs(straight.deformed - 0.5 * straight.mesh.vertices).max() <= 1e-6 * 320
    assert straight.line_bending.max() <= 1e-6 * 320


def test_an_answer_of_the_input_s_own_size_reports_its_lines_straight():
    """An output of the input's size is the identity, neither solved nor rendered; it
    keeps every line straight and says so (it reported none)."""
    image = lines_scene(1)
    rows, cols = image.shape[:2]
    same = run(image, size=(cols, rows), lines="auto")
    assert same.diagnostics["shortcut"] == "identity"
    expected = run(image, size=(cols // 2, rows // 2), crop="none", lines="auto").lines
    np.testing.assert_allclose(same.lines, expected, rtol=0, atol=1e-9)
    assert same.line_bending.shape == (expected.shape[0],)
    assert not same.line_bending.any()
    assert "lines" in same.timings
    assert run(image, size=(cols, rows), lines="none").lines.shape == (0, 2)


def test_a_uint16_input_keeps_the_lines_of_its_uint8_copy():
    """Its gray had been scaled as if it were 0-255, saturated: no line was found."""
    image = lines_scene(1)
    wide = run(image.astype(np.uint16) * 257, aspect="1:1", crop="none", lines="auto")
    narrow = run(image, aspect="1:1", crop="none", lines="auto")
    assert narrow.lines.shape[0] >= 3
    # The same lines, up to the working copy's rounding (uint8 after shrinking, finer for
    # uint16): each one's middle within a pixel of a line of the other, along it.
    assert wide.lines.shape == narrow.lines.shape
    for one, other in ((wide.lines, narrow.lines), (narrow.lines, wide.lines)):
        unit = (other[:, 1] - other[:, 0]) / np.abs(other[:, 1] - other[:, 0])
        for middle in one.mean(axis=1):
            across = np.abs(((middle - other[:, 0]) * np.conj(unit)).imag)
            assert across.min() <= 1.0
    assert wide.line_bending.max() <= narrow.line_bending.max() + 0.5


def test_fixed_boundary_uses_no_lines():
    result = run(lines_scene(), aspect="1:1", crop="none", boundary="fixed", lines="auto")
    assert result.lines.shape == (0, 2)


def test_a_cropped_result_s_lines_measure_as_reported():
    """The mesh of a cropped result covers its window of the source (Mesh.origin):
    line_bending of the reported segments on it gives the reported bending. Before the
    origin, samples were clipped to [0, window width] and came out up to 15 px off
    (bench/lines.py's random scene 4 at 640 x 480, cut to columns 38-358)."""
    from conftest import bench_module

    _, image, _, _ = next(bench_module("lines").random_scenes(640, 480, range(4, 5)))
    result = run(image, aspect="9:16", crop="auto", lines="auto")
    start, stop = result.diagnostics["crop_source"]
    assert start > 0 and result.lines.shape[0] >= 1
    assert result.mesh.origin == start
    assert np.all((result.lines.real >= start - 1e-9) & (result.lines.real <= stop + 1e-9))
    assert np.allclose(result.line_bending,
                       line_bending(result.mesh, result.deformed, result.lines),
                       rtol=1e-9, atol=1e-9)


def test_a_cropped_result_s_mesh_reads_its_window_s_importance_as_at_the_origin():
    """map_pixel_faces and mean_importance_per_face take a map over the mesh's own
    rectangle (Mesh.origin): the cropped result's mesh gives what the same mesh moved back
    to the origin gives."""
    import dataclasses

    from conftest import bench_module

    from retarget.importance import map_pixel_faces, mean_importance_per_face

    _, image, _, _ = next(bench_module("lines").random_scenes(640, 480, range(4, 5)))
    result = run(image, aspect="9:16", crop="auto", lines="auto")
    assert result.mesh.origin != 0
    start, stop = result.diagnostics["crop_source"]
    columns = result.importance.shape[1]
    window = result.importance[:, round(start * columns / 640):round(stop * columns / 640)]
    moved_back = dataclasses.replace(result.mesh, vertices=result.mesh.vertices
                                     - result.mesh.origin, origin=0j)
    assert np.array_equal(map_pixel_faces(result.mesh, window.shape),
                          map_pixel_faces(moved_back, window.shape))
    assert np.array_equal(mean_importance_per_face(result.mesh, window),
                          mean_importance_per_face(moved_back, window))


def test_a_crop_reports_lines_in_source_coordinates():
    image = lines_scene(2)
    result = run(image, aspect="9:16", crop=0.4, lines="auto")
    assert result.lines.shape[0] >= 1
    assert np.all((result.lines.real >= 0) & (result.lines.real <= 320))
    assert np.allclose(result.line_bending,
                       line_bending(result.mesh, result.deformed, result.lines))


def test_window_segments_clip_the_whole_input_s_segments_to_the_window():
    """A crop candidate takes its part of the segments found in the whole input, in the
    window's pixel-centre coordinates, as the detector would report them there."""
    # Found on a detector image of half the input's size (400 x 300 of 800 x 600).
    found = np.array([[50 + 20j, 150 + 20j],  # inside columns 80-700 of the input
                      [20 + 100j, 380 + 100j],  # crosses both window edges
                      [10 + 200j, 30 + 280j],  # left of the window
                      [330 + 10j, 360 + 290j],  # slanted, its lower part outside
                      [100 + 50j, 100 + 60j]])  # inside but short
    segments, shape = pipeline._window_segments((found, (300, 400)), (600, 800), 0, 80,
                                                700, 0.1)
    assert shape == (600, 620)
    area = (found + (0.5 + 0.5j)) * 2  # area coordinates of the input
    # Longest first: the crossing one (620 px), the slanted one, the inner one (200 px).
    expected_crossing = np.array([80 + area[1, 0].imag * 1j, 700 + area[1, 1].imag * 1j])
    np.testing.assert_allclose(segments[0] + (0.5 + 0.5j) + 80, expected_crossing)
    np.testing.assert_allclose(segments[2] + (0.5 + 0.5j) + 80, area[0])
    slanted = segments[1] + (0.5 + 0.5j) + 80
    assert slanted[0] == pytest.approx(area[3, 0])
    assert slanted[1].real == pytest.approx(700)
    # On the input's own line through those points.
    direction = area[3, 1] - area[3, 0]
    assert abs(((slanted[1] - area[3, 0]) / direction).imag) < 1e-12
    assert segments.shape == (3, 2)  # the one outside and the short one dropped
    # Rows (axis 1) the same way: the horizontal one at row 41 is outside rows 100-500,
    # the one at row 201 inside whole (and longest), the short one dropped.
    rows, shape = pipeline._window_segments((found, (300, 400)), (600, 800), 1, 100, 500,
                                            0.1)
    assert shape == (400, 800) and rows.shape == (3, 2)
    np.testing.assert_allclose(rows[0] + (0.5 + 0.5j) + 100j, area[1])
    assert np.all((rows.imag >= -0.5 - 1e-9) & (rows.imag <= 399.5 + 1e-9))


def test_crop_candidates_take_the_input_s_segments_instead_of_detecting_again(monkeypatch):
    from conftest import bench_module

    _, image, _, _ = next(bench_module("lines").random_scenes(640, 480, range(4, 5)))
    calls = []
    detect = pipeline._detected_segments

    def counted(*args):
        calls.append(args[0].shape)
        return detect(*args)

    monkeypatch.setattr(pipeline, "_detected_segments", counted)
    result = run(image, aspect="9:16", crop="auto", lines="auto")
    assert result.diagnostics["crop"] > 0 and result.lines.shape[0] >= 1
    assert calls == [image.shape]  # the whole input only, not each window
    # The kept window's lines lie on lines found in the whole input.
    whole = run(image, aspect="9:16", crop="none", lines="auto").lines
    direction = whole[:, 1] - whole[:, 0]
    for ends in result.lines:
        across = np.abs(((ends[:, None] - whole[:, 0]) / direction).imag * np.abs(direction))
        assert across.max(axis=0).min() < 1.0  # both ends on one of them


@pytest.mark.parametrize(("options", "name"), [
    ({"lines": "yes"}, "lines"),
    ({"lines": True}, "lines"),
    ({"line_min_length": 0.0}, "line_min_length"),
    ({"line_min_length": "0.2"}, "line_min_length"),
    ({"line_weight": -2.0}, "line_weight"),
    ({"line_weight": float("nan")}, "line_weight"),
    ({"line_weight": 1e5}, "line_weight"),
])
def test_bad_line_options_name_the_parameter(options, name):
    with pytest.raises(ValueError, match=rf"^{name} "):
        retarget(np.zeros((40, 60), np.uint8), aspect="1:1", **options)


def test_threads_do_not_change_the_lines(both):
    """The detector runs in the geometry's thread unless threads=1: same result."""
    _, straight = both
    alone = run(lines_scene(), aspect="1:1", crop="none", lines="auto", threads=1, upright=0)
    assert np.array_equal(alone.lines, straight.lines)
    assert np.abs(alone.deformed - straight.deformed).max() <= 1e-9 * 320


@pytest.fixture(scope="module")
def slanted():
    """bench/lines.py's random scene 1 at 320 x 180: two disks, two slanted lines away
    from them (60 and 30 degrees, crossing) and a vertical one through a disk."""
    from conftest import bench_module

    name, image, masks, drawn = next(bench_module("lines").random_scenes(320, 180, range(1, 2)))
    assert name.startswith("#1 ata")
    return (image, masks, drawn + (0.5 + 0.5j),
            run(image, aspect="1:1", crop="none", lines="none"),
            run(image, aspect="1:1", crop="none", lines="auto"))


def test_slanted_lines_away_from_objects_stay_within_a_pixel(slanted):
    """Measured across their image under the plain stretch: across the source direction
    the 30 degree line kept 2.8 px, the 60 degree one 1.05 px (4.8 and 7.4 with none)."""
    _, _, drawn, plain, straight = slanted
    away = drawn[[0, 2]]
    assert line_bending(plain.mesh, plain.deformed, away).min() > 4.0
    assert line_bending(straight.mesh, straight.deformed, away).max() <= 1.0


def test_a_line_through_an_object_changes_it_by_at_most_a_hundredth(slanted):
    """Before the objects' weights were raised with lines kept (lines.OBJECT_BOOST) the
    disk the vertical line crosses changed by 0.05 more in proportion; now both disks
    keep their proportions better than without lines (1.029 -> 1.007, 1.069 -> 1.049)."""
    from conftest import bench_module

    objects = bench_module("objects")
    image, masks, _, plain, straight = slanted
    labels = objects.label_image(objects.Scene("slanted", image, tuple(masks)))
    warped = [objects.warped_labels(result, labels) for result in (plain, straight)]
    for k in range(1, len(masks) + 1):
        before, after = (objects.proportion_change(labels == k, w == k) for w in warped)
        assert after - before <= 0.01


def test_the_term_measured_on_the_first_solve_straightens_what_the_plain_one_bows(
        monkeypatch):
    """bench/lines.py's random scene 9 at 320 x 320 -> 16:9 (two lines through a disk).
    Measured across the lines' images under the plain stretch, the warp turns them and
    their uneven stretch shows across: 3.1 px at most; measured across their images in a
    first solve (line_term), 1.4 px, with the weights the fold-over rounds end with. The
    rounds measure it again across the images in the solution before each, and a last
    solve across the images in the answer of the rounds (0.5 px after 2 rounds and that
    step): the pipeline's answer is the solve with the last such term. (Scene 1, used
    before the importance's texture channel, now takes one round: 4.7, 1.2 and 0.9 px
    after 4 rounds then.)"""
    from conftest import bench_module

    from retarget import pipeline
    from retarget.constraints import sliding_border
    from retarget.energy import conformal_energy_matrix
    from retarget.lines import DEFAULT_WEIGHT, line_energy_matrix
    from retarget.pipeline import line_term
    from retarget.solve import ConformalSolver

    solutions = []
    original = pipeline._RefactoringSolve.__call__

    def recorded(self, weights, line_matrix=None):
        answer = original(self, weights, line_matrix)
        solutions.append(answer[0])
        return answer

    monkeypatch.setattr(pipeline._RefactoringSolve, "__call__", recorded)
    _, image, _, _ = next(bench_module("lines").random_scenes(320, 320, range(9, 10)))
    # The paper's energy with the line term (no turning term), as solved again below.
    result = run(image, aspect="16:9", crop="none", lines="auto", upright=0)
    rounds = result.diagnostics["stiffening_rounds"]
    assert rounds >= 2 and len(solutions) == rounds + 1
    mesh, segments = result.mesh, result.lines
    width, height = result.image.shape[1], result.image.shape[0]
    frame = sliding_border(mesh, float(width), float(height))
    energy = conformal_energy_matrix(mesh, "mean_value", result.weights)
    plain = line_energy_matrix(mesh, segments, weight=DEFAULT_WEIGHT,
                               stretch=(width / mesh.width, height / mesh.height))
    measured = line_term(mesh, segments, "mean_value", DEFAULT_WEIGHT, frame,
                         result.base_weights, (width, height))
    bows = {}
    for name, term in (("plain", plain), ("measured", measured)):
        deformed = ConformalSolver(energy, frame, extra=term).solve()
        bows[name] = line_bending(mesh, deformed, segments).max()
    assert bows["measured"] <= 0.5 * bows["plain"]
    assert bows["plain"] > 3.0
    # The answer: the final weights with the term across the solution before.
    _, _, remeasure = pipeline._measured_line_term(
        mesh, segments, "mean_value", DEFAULT_WEIGHT, frame, result.base_weights,
        (width, height))
    deformed = ConformalSolver(energy, frame, extra=remeasure(solutions[-2])).solve()
    assert np.abs(deformed - result.deformed).max() <= 1e-9 * width
    assert result.line_bending.max() < bows["measured"]


def test_the_main_solve_refactorises_the_line_term_s_first_solver(monkeypatch):
    """With lines and no handles the term's first solve (the border alone) hands its
    solver on: one solver for the whole solve, and the warp a solver of its own gives."""
    import retarget.pipeline as pipeline_module
    from retarget import solve as solve_module

    made = []
    original = solve_module.ConformalSolver.__init__

    def counting(self, *args, **kwargs):
        made.append(1)
        original(self, *args, **kwargs)

    monkeypatch.setattr(solve_module.ConformalSolver, "__init__", counting)
    image = lines_scene()
    reused = run(image, aspect="1:1", crop="none", lines="auto")
    assert len(made) == 1
    measured = pipeline_module._measured_line_term

    def without_solver(*args):
        matrix, _, remeasure = measured(*args)
        return matrix, None, remeasure

    monkeypatch.setattr(pipeline_module, "_measured_line_term", without_solver)
    made.clear()
    fresh = run(image, aspect="1:1", crop="none", lines="auto")
    assert len(made) == 2
    scale = np.abs(fresh.deformed).max()
    assert np.abs(reused.deformed - fresh.deformed).max() < 1e-9 * scale
    # With handles the constraints differ from the term's: a solver of their own.
    monkeypatch.setattr(pipeline_module, "_measured_line_term", measured)
    made.clear()
    run(image, aspect="1:1", crop="none", lines="auto", points=[((160, 125), (120, None))])
    assert len(made) == 2


def test_a_strong_squeeze_with_lines_and_a_protected_face_still_solves(monkeypatch):
    """skimage's astronaut at 337 px (16 bits) to 3:1 with lines: the objects' boost of
    the line term lets the fold-over rounds stiffen the folded faces to 16 times the
    boosted face, and the eighth round's system was too ill-conditioned to solve (a
    condition estimate of 1.7e13): the call raised it as singular. The rounds now stop
    stiffening there and blend from the last weights that solved. The neighbours of a
    fold were stiffened 4 times a round then (2 now, which needs 7 rounds here and stays
    clear of it): the failing sequence is replayed with 4."""
    from skimage import data

    monkeypatch.setattr(pipeline, "FOLDOVER_STIFFENING", 4.0)
    image = cv2.resize(data.astronaut(), (337, 337), interpolation=cv2.INTER_AREA)
    result = run(image.astype(np.uint16) * 257, aspect="3:1", crop="none", lines="auto")
    assert result.lines.shape[0] >= 1
    assert result.diagnostics["stiffening_rounds"] >= 8
    assert result.diagnostics["flipped_faces"] == 0
    assert np.abs(result.line_bending).max() < np.inf


def test_the_heaviest_line_weight_allowed_solves_a_photo():
    """camera at 3:4 with line_weight=MAX_WEIGHT: the condition probe once read such
    well-posed systems as singular (from a weight of 2048), since the heavy term inflates
    the KKT system's norm and its multipliers' response."""
    from skimage import data

    from retarget.lines import MAX_WEIGHT

    result = run(data.camera(), aspect="3:4", crop="none", lines="auto",
                 line_weight=MAX_WEIGHT)
    assert result.lines.shape[0] > 0 and np.all(np.isfinite(result.deformed))


def test_the_lines_of_a_large_input_are_detected_at_their_own_scale(monkeypatch):
    from retarget import lines

    rng = np.random.default_rng(3)
    noise = rng.normal(128, 18, (900, 1200)).astype(np.float32)
    image = np.clip(cv2.GaussianBlur(noise, (0, 0), 1.5), 0, 255).astype(np.uint8)
    # A dark disk below the line: alone on the plain field the line would be the scene's
    # one object (the importance's texture channel reads its gradient), and a segment
    # inside an object is left to the weights (test_a_line_alone_on_a_plain_field_...).
    cv2.circle(image, (800, 620), 150, 40, -1)
    cv2.line(image, (100, 300), (1100, 330), 230, 3, cv2.LINE_AA)
    drawn = (100 + 300j, 1100 + 330j)

    def coverage(result) -> float:
        """Fraction of the drawn line within 3 px of a kept segment's chord."""
        points = drawn[0] + np.linspace(0, 1, 200) * (drawn[1] - drawn[0])
        near = np.zeros(points.size, bool)
        for p, q in result.lines - (0.5 + 0.5j):  # area -> pixel-centre coordinates
            t = np.clip(((points - p) * np.conj(q - p)).real / abs(q - p) ** 2, 0, 1)
            near |= np.abs(points - (p + t * (q - p))) <= 3.0
        return float(near.mean())

    assert lines.detection_side(image.shape, 256) == 480
    assert coverage(run(image, aspect="1:1", lines="auto", crop="none")) >= 0.9
    # Read on the 256 px working map, where the 3 px line is 0.6 px wide, it is lost.
    monkeypatch.setattr(lines, "DETECTION_SCALE", 0.0)
    assert coverage(run(image, aspect="1:1", lines="auto", crop="none")) < 0.5


def test_a_line_alone_on_a_plain_field_is_an_object_and_stays_straight():
    """A thin segment that touches no side of a plain field walls itself off in the
    importance's texture channel: it is the scene's object, so lines="auto" leaves it to
    the weights (no segment kept), and they keep it straight at every aspect change."""
    rng = np.random.default_rng(3)
    noise = rng.normal(128, 18, (450, 600)).astype(np.float32)
    image = np.clip(cv2.GaussianBlur(noise, (0, 0), 1.5), 0, 255).astype(np.uint8)
    cv2.line(image, (50, 150), (550, 165), 230, 2, cv2.LINE_AA)
    drawn = np.array([[50.5 + 150.5j, 550.5 + 165.5j]])
    for aspect in ("1:1", "9:16", "16:9"):
        result = run(image, aspect=aspect, lines="auto", crop="none")
        assert result.lines.shape == (0, 2)
        assert result.importance[round(157.5 * result.importance.shape[0] / 450),
                                 result.importance.shape[1] // 2] > 0.9
        assert line_bending(result.mesh, result.deformed, drawn)[0] < 0.5


@pytest.mark.parametrize("shape", [(2, 3, 3), (3, 2), (5, 8, 3), (6, 12)])
def test_lines_on_an_input_too_small_for_the_detector_change_nothing(shape):
    """Under 6 px on a side OpenCV's detector asserts: such inputs have no lines, and
    lines="auto" ends as lines="none" does (the same result, or a ValueError)."""
    image = np.random.default_rng(1).integers(0, 256, shape, dtype=np.uint8)
    try:
        plain = run(image, aspect="1:1", lines="none")
    except ValueError:
        with pytest.raises(ValueError):  # not OpenCV's assertion
            run(image, aspect="1:1", lines="auto")
        return
    result = run(image, aspect="1:1", lines="auto")
    assert result.lines.shape == (0, 2) and result.line_bending.shape == (0,)
    np.testing.assert_array_equal(result.image, plain.image)
