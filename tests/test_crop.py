"""Crop and warp together (retarget.crop): the window choice, the linearity it relies on,
and the crop parameter at the library's boundary."""

import importlib.util
import pathlib
import sys
import warnings

import numpy as np
import pytest

from retarget import retarget
from retarget.constraints import sliding_border
from retarget.crop import check_crop, cut_fractions, score_window
from retarget.energy import conformal_energy_matrix
from retarget.mesh import regular_mesh
from retarget.solve import ConformalSolver

_BENCH = pathlib.Path(__file__).resolve().parents[1] / "bench" / "objects.py"
_spec = importlib.util.spec_from_file_location("bench_objects", _BENCH)
objects = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = objects
_spec.loader.exec_module(objects)


def test_solutions_onto_wider_targets_are_linear_in_the_width():
    """Why two solves serve every candidate: the constraint values, hence the minimiser,
    are affine in the target's width."""
    mesh = regular_mesh("hexagon", 320.0, 240.0, 16.0)
    rng = np.random.default_rng(0)
    weights = 0.02 + rng.random(mesh.faces.shape[0])
    matrix = conformal_energy_matrix(mesh, "mean_value", weights)
    narrow, mid, wide = (sliding_border(mesh, w, 240.0) for w in (180.0, 230.0, 300.0))
    solver = ConformalSolver(matrix, narrow)
    a = solver.solve()
    b = solver.solve(wide.targets, wide.coordinate_values, wide.row_values)
    direct = ConformalSolver(matrix, mid).solve()
    t = (230.0 - 180.0) / (300.0 - 180.0)
    np.testing.assert_allclose(a + t * (b - a), direct, atol=1e-9 * 300)


def test_score_window_never_cuts_through_an_object():
    """Objects at random places: every allowed window keeps each whole or drops it, and
    the chosen one loses the least importance among them."""
    mesh = regular_mesh("hexagon", 300.0, 200.0, 10.0)
    centres = mesh.vertices[mesh.faces].mean(axis=1)
    rng = np.random.default_rng(5)
    for _ in range(20):
        cx, r = rng.uniform(40, 260), rng.uniform(15, 35)
        importance = (np.abs(centres - (cx + 100j)) < r).astype(float)
        deformed = mesh.vertices * 1.0  # the wide target is the source itself
        choice = score_window(mesh, deformed, importance, np.zeros_like(importance), cut=0.4,
                              axis=0, wide_length=300.0, window_length=180.0, scale=1.0,
                              lost_limit=None)
        start, end = choice.offset, choice.offset + 180.0
        polygons = deformed[mesh.faces]
        low, high = polygons.real.min(axis=1), polygons.real.max(axis=1)
        solid = importance >= 0.5
        for line in (start, end):
            if 1e-9 < line < 300.0 - 1e-9:
                assert not (solid & (low < line) & (high > line)).any()
        if 2 * r < 150:  # an object that fits is kept
            assert choice.lost < 0.05


def test_uniform_importance_is_cropped_symmetrically_or_not_at_all():
    image = np.random.default_rng(2).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    for crop in (0.3, "auto"):
        result = retarget(image, aspect="1:1", importance_map=np.ones((24, 32)),
                          importance_mode="replace", crop=crop)
        x0, y0, x1, y1 = result.crop_window
        wide = result.diagnostics["crop"]
        assert (y0, y1) == (0.0, 240.0) and x1 - x0 == pytest.approx(240.0)
        if wide > 0:
            total = 240.0 / (1.0 - wide)
            assert x0 == pytest.approx((total - 240.0) / 2, abs=total / 100)
        else:
            assert (x0, x1) == (0.0, 240.0)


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


def test_cut_fractions():
    assert cut_fractions("none", 640, 360).tolist() == [0.0]
    assert cut_fractions(0.2, 640, 360)[-1] == pytest.approx(0.2)
    assert cut_fractions("auto", 640, 600)[-1] == pytest.approx(1 - 600 / 640)
    assert cut_fractions("auto", 640, 640).tolist() == [0.0]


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
