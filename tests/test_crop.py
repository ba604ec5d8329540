"""Crop and warp together (retarget.crop): the window choice, its score,
and the crop parameter at the library's boundary."""

import dataclasses
import time
import warnings

import cv2
import numpy as np
import pytest
from conftest import bench_module
from skimage import data

import retarget.pipeline as pipeline
from retarget import retarget
from retarget.crop import (
    CUT_WEIGHT,
    LINE_ALLOWANCE,
    LINE_WEIGHT,
    LOST_LIMIT,
    LOST_WEIGHT,
    SHRINK_TOLERANCE,
    SHRINK_WEIGHT,
    check_crop,
    cut_fractions,
    line_score,
    solid_mask,
    source_window,
    warp_score,
)
from retarget.mesh import regular_mesh
from retarget.render import render

objects = bench_module("objects")


def test_source_window_never_cuts_through_an_object():
    """Objects at random places: the window keeps each whole or drops it, keeps one that
    fits, and loses the least importance among the windows that cut nothing."""
    rng = np.random.default_rng(5)
    for _ in range(50):
        length, keep, margin = 300, int(rng.integers(120, 280)), 4
        importance = rng.random(length) * 0.05
        solid = np.zeros(length, bool)
        start = int(rng.integers(0, length - 40))
        width = int(rng.integers(10, 40))
        solid[start:start + width] = True
        importance[solid] = 1.0
        found = source_window(importance, solid, keep, margin)
        assert found is not None  # cutting at the image's ends is always possible
        first, lost = found
        for line in (first, first + keep):
            if 0 < line < length:
                assert not solid[max(0, line - margin):line + margin].any()
        if width + 2 * margin < keep:
            assert solid[first:first + keep].sum() == width  # the object is kept
        total = importance.sum()
        assert lost == pytest.approx(1 - importance[first:first + keep].sum() / total)


def test_source_window_refuses_when_every_cut_goes_through_an_object():
    solid = np.ones(100, bool)
    assert source_window(np.ones(100), solid, 60, 2) is None
    assert source_window(np.ones(100), solid, 100, 2) == (0, 0.0)


def test_source_window_ties_go_to_the_centre():
    assert source_window(np.ones(100), np.zeros(100, bool), 60, 2)[0] == 20


def test_warp_score_is_zero_for_a_similarity_and_counts_shrinking():
    mesh = regular_mesh("hexagon", 120.0, 90.0, 10.0)
    importance = np.ones(mesh.faces.shape[0])
    rotated = mesh.vertices * np.exp(0.3j) + 5
    assert warp_score(mesh, rotated, importance, 1.0) == pytest.approx(0, abs=1e-12)
    # Shrinking within the tolerance is free; beyond it costs SHRINK_WEIGHT per unit.
    assert warp_score(mesh, mesh.vertices * np.sqrt(0.8), importance, 1.0) == pytest.approx(
        0, abs=1e-12)
    half = warp_score(mesh, mesh.vertices * np.sqrt(0.5), importance, 1.0)
    assert half == pytest.approx(SHRINK_WEIGHT * (1 - SHRINK_TOLERANCE - 0.5))
    stretched = mesh.vertices.real * 0.5 + 1j * mesh.vertices.imag
    assert warp_score(mesh, stretched, importance, 1.0) > 0.9  # sigma ratio 2


def test_solid_mask_keeps_compact_objects_and_drops_thin_ones():
    """The opening: a disk stays solid over its whole extent, a line narrower than a cell
    and a speck under a few cells' area do not block a cut; protection counts whole."""
    rows, cols, cell = 120, 160, 6.0
    y, x = np.mgrid[:rows, :cols]
    importance = np.zeros((rows, cols), np.float32)
    disk = (x - 50) ** 2 + (y - 60) ** 2 <= 20**2
    importance[disk] = 0.9
    importance[30:34, :] = 0.8  # a line 4 px wide across the whole map
    importance[100:103, 120:123] = 1.0  # a speck
    protected = np.zeros_like(importance)
    protected[90:92, 5:155] = 1.0  # a thin protected band stays
    solid = solid_mask(importance, protected, cell)
    # The disk: within it, missing at most a few rim pixels, over the same rows.
    assert not (solid & ~disk & ~protected.astype(bool)).any()
    assert (disk & ~solid).sum() <= 0.01 * disk.sum()
    assert np.array_equal(solid[:80].any(axis=1), disk[:80].any(axis=1))
    assert solid[90:92, 5:155].all()
    assert not solid[30:34].any()  # the line is gone, even where it meets nothing
    # With no opening (cells under a pixel) the thin line stays; inputs unchanged.
    before = importance.copy()
    assert solid_mask(importance, protected, 0.4)[31].all()
    assert np.array_equal(importance, before)


def test_a_thin_salient_line_across_the_image_does_not_block_the_crop():
    """A bright line spanning the squeezed axis is an object to the importance (it stands
    out of the texture) but a cut across it only shortens it: the crop is taken and the
    compact object stays whole and less squeezed than by the warp alone (before the
    mask's opening every window cut the line: no crop, the ellipse 1.024 in proportion
    against 1.013 with the crop)."""
    width, height = objects.input_shape("16:9", 480)
    scene = next(s for s in objects.scenes(width, height) if s.name == "ellipse/grass")
    image = scene.image.copy()
    # Short of the sides, as a drawn line: one that touches them is background to the cue.
    cv2.line(image, (width // 30, height // 5), (width - width // 30, height // 5),
             (255, 255, 255), 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = retarget(image, aspect="9:16")
        alone = retarget(image, aspect="9:16", crop="none")
    line_row = round(height / 5 * result.importance.shape[0] / height)
    assert np.mean(result.importance[line_row] >= 0.5) > 0.8  # the line is salient across
    assert result.diagnostics["crop"] > 0
    labels = objects.label_image(dataclasses.replace(scene, image=image))
    kept = objects.warped_labels(result, labels)
    assert kept.any() and not (kept[:, 0].any() or kept[:, -1].any())  # whole
    change = objects.proportion_change(labels == 1, kept == 1)
    squeezed = objects.proportion_change(labels == 1, objects.warped_labels(alone, labels) == 1)
    assert change < squeezed - 0.005


def test_line_score_counts_only_the_bending_beyond_the_allowance():
    assert line_score(np.zeros(0), np.zeros(0)) == 0.0
    assert line_score([0.3, LINE_ALLOWANCE], [200.0, 300.0]) == 0.0
    lengths = [200.0, 300.0]
    one = line_score([LINE_ALLOWANCE + 5.0, 0.0], lengths)
    assert one == pytest.approx(LINE_WEIGHT * 5.0 / 500.0)
    # Linear in the excess, whichever line bends.
    assert line_score([0.0, LINE_ALLOWANCE + 10.0], lengths) == pytest.approx(2 * one)


def test_a_crop_that_keeps_the_lines_straight_beats_a_warp_that_gave_them_up():
    """bench/lines.py's scene 21 at 4:3 -> 9:16 (640 px): the warp alone with the line
    term folds over until its rounds give the lines up (22 rounds, a line 22.7 px off
    straight), and scored on the objects alone it beat every window; with the kept
    lines' bending in the score the quarter cut wins, and the lines stay within 2 px."""
    lines_bench = bench_module("lines")
    width, height = objects.input_shape("4:3", 640)
    (_, image, _, _), = lines_bench.random_scenes(width, height, range(21, 22))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        alone = retarget(image, aspect="9:16", lines="auto", crop="none")
        result = retarget(image, aspect="9:16", lines="auto")
    assert alone.line_bending.max() > 10
    assert result.diagnostics["crop"] > 0
    assert result.line_bending.size and result.line_bending.max() < 2.5


def test_uniform_importance_is_cropped_symmetrically_or_not_at_all():
    image = np.random.default_rng(2).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    for crop in (0.3, "auto"):
        result = retarget(image, aspect="9:16", importance_map=np.ones((24, 32)),
                          importance_mode="replace", crop=crop)
        x0, y0, x1, y1 = result.crop_window
        assert (y0, y1) == (0.0, 240.0) and x1 - x0 == pytest.approx(135.0)
        if result.diagnostics["crop"] > 0:
            start, stop = result.diagnostics["crop_source"]
            assert abs(start - (320 - stop)) <= 1
        else:
            assert (x0, x1) == (0.0, 135.0)


@pytest.mark.parametrize("aspect", ["9:16", "16:9"])
def test_a_uniform_texture_is_cut_rather_than_squashed_by_the_whole_change(aspect):
    """Grass has about the same importance everywhere, so any window loses about the
    fraction it cuts: with at most a tenth allowed it was never cut and the whole
    change squashed it; now about a fifth is cut."""
    image = data.grass()[::2, ::2]  # 256 x 256
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = retarget(image, aspect=aspect)
    assert 0.15 <= result.diagnostics["crop"] <= 0.25
    assert result.importance_lost <= LOST_LIMIT


def test_crop_none_is_the_warp_alone():
    width, height = objects.input_shape("16:9", 320)
    scene = next(objects.scenes(width, height))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = retarget(scene.image, aspect="9:16", crop="none")
    assert result.crop_window == (0.0, 0.0, 101.0, 180.0)
    assert result.importance_lost == 0.0 and result.diagnostics["crop"] == 0.0


@pytest.mark.parametrize(("source", "target"), [("16:9", "9:16"), ("1:1", "16:9")])
def test_auto_crop_keeps_objects_whole_and_large(source, target):
    width, height = objects.input_shape(source, 320)
    scene = next(s for s in objects.scenes(width, height) if s.name == "disk/brick")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        warp = objects.evaluate(scene, target, "auto", crop="none")
        both = objects.evaluate(scene, target, "auto", crop="auto")
        result = retarget(scene.image, aspect=target, crop="auto")
    labels = objects.warped_labels(result, objects.label_image(scene))
    assert labels.any()
    assert not (labels[0].any() or labels[-1].any() or labels[:, 0].any()
                or labels[:, -1].any())  # whole: it touches no side of the output
    assert both.area_kept[0] >= 0.55 and both.area_kept[0] > warp.area_kept[0] + 0.05
    assert both.changes[0] < 1.03
    assert result.importance_lost < 0.1


def test_a_cropped_results_timings_are_the_jobs_stages(monkeypatch):
    """When a window is kept, ``importance``, ``mesh`` and ``solve`` are the whole job's
    (not the kept candidate's, whose importance is the map's window, computed by
    nobody), ``crop`` the candidates' solves without the render, so the stages add up
    to at most the total in a sequential call. Known delays in the two stages make it
    certain."""
    delay = 0.05
    real_layers, real_rendered = pipeline.importance_layers, pipeline._rendered

    def slow_layers(image, method="auto", **options):
        if method != "none":
            time.sleep(delay)
        return real_layers(image, method, **options)

    def slow_rendered(*args, **options):
        time.sleep(delay)
        return real_rendered(*args, **options)

    monkeypatch.setattr(pipeline, "importance_layers", slow_layers)
    monkeypatch.setattr(pipeline, "_rendered", slow_rendered)
    width, height = objects.input_shape("16:9", 320)
    scene = next(s for s in objects.scenes(width, height) if s.name == "disk/brick")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = retarget(scene.image, aspect="9:16", threads=1)
    timings = result.timings
    assert result.diagnostics["crop"] > 0
    assert set(timings) == {"importance", "mesh", "solve", "crop", "render", "total"}
    assert timings["importance"] >= delay and timings["render"] >= delay
    stages = sum(v for key, v in timings.items() if key != "total")
    assert stages <= timings["total"]


def test_cut_fractions():
    assert cut_fractions("none", 640, 360).size == 0
    assert cut_fractions(0.2, 640, 360).max() == pytest.approx(0.2)
    assert cut_fractions("auto", 640, 600).max() == pytest.approx(1 - 600 / 640)
    assert cut_fractions("auto", 640, 640).size == 0


@pytest.mark.parametrize("bad", [-0.1, 0.6, float("nan"), "some", True, [0.1]])
def test_bad_crop_values_name_the_parameter(bad):
    with pytest.raises(ValueError, match="crop"):
        check_crop(bad)
    with pytest.raises(ValueError, match="crop"):
        retarget(np.zeros((40, 60, 3), np.uint8), aspect="1:1", crop=bad)


@pytest.mark.parametrize(("given", "meant"), [("none", "none"), (" AUTO ", "auto"),
                                              ("0.25", 0.25), (0, 0.0), (0.5, 0.5),
                                              (None, "none")])
def test_good_crop_values(given, meant):
    assert check_crop(given) == meant


def test_only_the_window_kept_is_rendered(monkeypatch):
    # The candidate windows are solved and scored, not rendered; the window kept is
    # rendered once, and its image is the render of its own mesh and solution.
    width, height = objects.input_shape("16:9", 320)
    scene = next(s for s in objects.scenes(width, height) if s.name == "disk/brick")
    calls = []
    real_render = pipeline.render
    monkeypatch.setattr(pipeline, "render", lambda *a, **k: calls.append(a[3]) or
                        real_render(*a, **k))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = retarget(scene.image, aspect="9:16", crop="auto")
    assert result.diagnostics["crop"] > 0  # a window was kept
    assert calls == [result.image.shape[:2]]
    assert {"flipped_faces", "inverted_points", "stiffening_rounds"} <= set(
        result.diagnostics)
    start, stop = result.diagnostics["crop_source"]
    half = 0.5 + 0.5j
    mesh = dataclasses.replace(result.mesh, vertices=result.mesh.vertices - start - half)
    direct = render(scene.image[:, start:stop], mesh, result.deformed - half,
                    result.image.shape[:2])
    np.testing.assert_array_equal(direct.image, result.image)


def test_windows_that_cannot_beat_the_warp_are_not_solved(monkeypatch):
    # A window's score is at least LOST_WEIGHT * lost + CUT_WEIGHT * cut (its warp scores
    # >= 0). Where that bound is not below the warp alone's score the window is skipped:
    # every window solved had a bound below the best score so far, and the choice is the
    # one the scores make.
    image = cv2.resize(data.chelsea(), (400, 300), interpolation=cv2.INTER_AREA)
    height, width = image.shape[:2]
    windows, solved, scores = [], [], []
    real_window, real_score, real_retarget = (pipeline.source_window, pipeline.warp_score,
                                              pipeline.retarget)

    def window_spy(profile, solid, length, margin):
        found = real_window(profile, solid, length, margin)
        windows.append(found)
        return found

    def score_spy(*args, **kwargs):
        scores.append(real_score(*args, **kwargs))
        return scores[-1]

    def retarget_spy(*args, **kwargs):
        if kwargs.get("importance_mode") == "replace" and kwargs.get("crop") == "none":
            solved.append(len(windows) - 1)  # the window just chosen
        return real_retarget(*args, **kwargs)

    monkeypatch.setattr(pipeline, "source_window", window_spy)
    monkeypatch.setattr(pipeline, "warp_score", score_spy)
    monkeypatch.setattr(pipeline, "retarget", retarget_spy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = pipeline.retarget(image, aspect="1:1", crop="auto")
    out_height, out_width = result.image.shape[:2]
    assert out_height == height  # the width is cut: the scale is 1
    cuts = cut_fractions("auto", float(width), float(out_width))
    assert len(windows) == len(cuts) > 0
    best = scores[0]
    for index, (window, cut) in enumerate(zip(windows, cuts, strict=True)):
        if window is None:
            continue
        bound = LOST_WEIGHT * window[1] + CUT_WEIGHT * float(cut)
        assert (index in solved) == (bound < best)
        if index in solved:
            best = min(best, scores[1 + solved.index(index)] + bound)
    assert solved, "the scene should try at least one window"
    assert any(window is not None and window[1] <= LOST_LIMIT and index not in solved
               for index, window in enumerate(windows)), "and skip one by the bound"
    assert (result.diagnostics["crop"] > 0) == (best < scores[0])
