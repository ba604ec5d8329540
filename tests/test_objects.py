"""The salient-object cue: the barrier-distance kernel as a theorem, the cue on generated
scenes over real textures (``bench/objects.py``), thin parts kept stiff, the squeeze floor."""

import itertools
import warnings

import cv2
import numpy as np
import pytest
from conftest import bench_module
from skimage import data

from retarget import _saliency, importance, retarget
from retarget.importance import (
    DEFAULT_FLOOR,
    MIN_FLOOR,
    dilated_by_cell,
    importance_map,
    mean_importance_per_face,
    squeeze_floor,
)
from retarget.mesh import regular_mesh

objects = bench_module("objects")


def exact_barrier(image: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """The minimum barrier distance by brute force: for every band [low, high] of values,
    the pixels 4-connected to a seed inside the band; the narrowest band reaching each."""
    values = np.unique(image)
    best = np.full(image.shape, np.inf)
    for low, high in itertools.combinations_with_replacement(values, 2):
        inside = (image >= low) & (image <= high)
        _, labels = cv2.connectedComponents(inside.astype(np.uint8), connectivity=4)
        reached = np.isin(labels, np.unique(labels[seeds & inside])) & inside
        best[reached] = np.minimum(best[reached], high - low)
    return best


def side_seeds(shape, side):
    seeds = np.zeros(shape, bool)
    {0: lambda: seeds.__setitem__((0, slice(None)), True),
     1: lambda: seeds.__setitem__((-1, slice(None)), True),
     2: lambda: seeds.__setitem__((slice(None), 0), True),
     3: lambda: seeds.__setitem__((slice(None), -1), True)}[side]()
    return seeds


@pytest.mark.parametrize("seed", range(4))
def test_barrier_distance_is_a_real_path_and_exact_on_small_images(seed):
    """Each value is the barrier of some path (never below the true minimum), seeds are 0,
    and three raster passes come close to the minimum even on noise (FastMBD keeps one
    path per pixel, so it is an upper bound, not exact: measured 3-6 % of the value range
    on average on these images)."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 6, (7, 9)).astype(np.float32) * 10
    per_side = _saliency.barrier_distance_per_side(image[None], 3)
    for side in range(4):
        seeds = side_seeds(image.shape, side)
        exact = exact_barrier(image, seeds)
        got = per_side[..., side]
        assert np.all(got[seeds] == 0)
        assert np.all(got >= exact - 1e-6)
        assert np.mean(np.abs(got - exact)) < 0.1 * np.ptp(image)
        assert np.mean(got == exact) > 0.6
        # More passes only lower the barrier, towards the exact one.
        more = _saliency.barrier_distance_per_side(image[None], 9)[..., side]
        assert np.all(more <= got) and np.all(more >= exact - 1e-6)


def test_barrier_distance_sums_channels_and_is_zero_on_flat_images():
    flat = np.full((3, 12, 10), 7.0, np.float32)
    assert not _saliency.barrier_distance_per_side(flat, 3).any()
    image = np.zeros((12, 10), np.float32)
    image[4:8, 3:7] = 50.0  # an island in the middle: its barrier is its height
    two = np.stack([image, 0.5 * image])
    per_side = _saliency.barrier_distance_per_side(two, 3)
    np.testing.assert_allclose(per_side[5, 5], [75.0] * 4)
    assert not per_side[0, 0].any() or per_side[0, 0, 0] == 0


@pytest.mark.parametrize("background", ["brick", "grass", "gravel", "photo"])
def test_objects_cue_separates_an_object_from_textured_backgrounds(background):
    width, height = 320, 240
    mask = objects._ellipse(width, height, 150, 125, 55, 45)
    image = objects._compose(objects.background(background, width, height), [mask],
                             ["coffee"])
    salient = importance_map(image, "objects")
    assert objects.importance_contrast(salient, mask) > 10
    old = importance_map(image, "classic")
    assert objects.importance_contrast(salient, mask) > 3 * objects.importance_contrast(
        old, mask)


@pytest.mark.parametrize("background", ["brick", "grass", "gravel"])
def test_objects_cue_tells_a_smooth_object_from_texture_of_its_colour(background,
                                                                      monkeypatch):
    """A plain disk of the background's mean colour: the colour channels, read where the
    texture has averaged to that colour, cannot see it; the texture channel does."""
    width, height = 320, 240
    mask = objects._ellipse(width, height, 150, 125, 55, 45)
    image = objects.background(background, width, height)
    image[mask] = np.round(image[~mask].reshape(-1, 3).mean(axis=0)).astype(np.uint8)
    salient = importance_map(image, "objects")
    assert objects.importance_contrast(salient, mask) > 20
    assert salient[mask].mean() > 0.5
    monkeypatch.setattr(importance, "TEXTURE_WEIGHT", 0.0)
    colour_only = importance_map(image, "objects")
    assert objects.importance_contrast(colour_only, mask) < 2


def test_texture_strength_is_zero_on_flat_images_and_reads_ratios():
    """log(1 + |gradient|): a flat image gives 0; doubling a texture's contrast raises the
    channel everywhere by less than TEXTURE_WEIGHT * log 2, and on a strong texture by
    nearly that, whatever the texture's own contrast."""
    def strength(image):
        return importance._texture_strength(importance._gradient_magnitude(image), (42, 56))

    flat = np.full((96, 128), 77, np.uint8)
    assert not strength(flat).any()
    texture = objects._gray_texture("gravel", 128, 96, 0.6)
    centred = texture - texture.mean()
    for contrast in (40, 80):
        low = np.round(127 + contrast * centred).astype(np.uint8)
        high = np.round(127 + 2 * contrast * centred).astype(np.uint8)
        assert (127 + 2 * contrast * centred).max() < 255  # no clipping
        gain = strength(high) - strength(low)
        bound = importance.TEXTURE_WEIGHT * np.log(2)
        assert gain.max() < bound
        assert np.median(gain) > 0.7 * bound


def test_objects_cue_finds_an_object_cut_by_the_border():
    """A border prior alone would take an object touching the left side for background."""
    width, height = 320, 240
    mask = objects._ellipse(width, height, 10, 120, 70, 80)
    image = objects._compose(objects.background("grass", width, height), [mask],
                             ["astronaut"])
    salient = importance_map(image, "objects")
    assert salient[mask].mean() > 0.6
    assert objects.importance_contrast(salient, mask) > 10


def test_objects_cue_is_zero_on_a_flat_image_and_keeps_the_input():
    assert not importance_map(np.full((60, 80, 3), 90, np.uint8), "objects").any()
    image = data.chelsea()
    before = image.copy()
    importance_map(image, "auto")
    np.testing.assert_array_equal(image, before)


def test_auto_still_protects_faces():
    image = data.astronaut()
    assert importance_map(image, "auto")[110, 225] == pytest.approx(1.0)


def test_dilation_keeps_a_thin_bar_stiff():
    """A bar a quarter of a cell wide down the middle of a column of cells: by the mean,
    those cells get a quarter of its importance; dilated by half a cell, all of it, and
    cells two cells away nothing."""
    cell = 24.0
    mesh = regular_mesh("square", 480.0, 480.0, cell)
    centres = mesh.vertices[mesh.faces].mean(axis=1).real
    importance = np.zeros((480, 480), np.float32)
    importance[:, 225:231] = 1.0  # the cells of this column span x in [216, 240]
    crossed = np.abs(centres - 228) < 1
    plain = mean_importance_per_face(mesh, importance)
    dilated = mean_importance_per_face(mesh, dilated_by_cell(importance, cell, 0.5))
    assert crossed.sum() == 20
    np.testing.assert_allclose(plain[crossed], 0.25, atol=1e-6)
    np.testing.assert_allclose(dilated[crossed], 1.0)
    assert not dilated[np.abs(centres - 228) > 1.5 * cell].any()
    np.testing.assert_array_equal(dilated_by_cell(importance, cell, 0.0), importance)


def test_squeeze_floor():
    assert squeeze_floor(1.0, 1.0) == DEFAULT_FLOOR
    assert squeeze_floor(0.5, 0.5) == DEFAULT_FLOOR  # a plain scale changes no proportion
    floors = [squeeze_floor(s, 1.0) for s in (1.0, 0.95, 0.9, 0.8, 0.75)]
    assert all(a >= b for a, b in itertools.pairwise(floors))
    assert squeeze_floor(0.25, 1.0) == MIN_FLOOR == squeeze_floor(1.0, 0.25)
    assert squeeze_floor(0.75, 1.0) == squeeze_floor(1.0, 0.75)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: squeeze_floor(0, 1), "scale_x"),
        (lambda: squeeze_floor(1, float("nan")), "scale_y"),
        (lambda: dilated_by_cell(np.zeros(4), 3.0), "importance"),
        (lambda: dilated_by_cell(np.zeros((4, 4)), 0.0), "cell_pixels"),
        (lambda: dilated_by_cell(np.zeros((4, 4)), 2.0, -1.0), "radius"),
        (lambda: retarget(np.zeros((40, 40, 3), np.uint8), aspect=1.5, floor="low"), "floor"),
        (lambda: retarget(np.zeros((40, 40, 3), np.uint8), aspect=1.5, floor=0.0), "floor"),
    ],
)
def test_validation(call, message):
    with pytest.raises(ValueError, match=message):
        call()


#: The issue's target for one object alone in a scene (proportion change, factor >= 1).
TOLERANCE = objects.SINGLE_OBJECT_TARGET


@pytest.mark.parametrize(
    ("scene_name", "source", "target"),
    [("disk/brick", "4:3", "1:1"), ("ellipse/grass", "4:3", "1:1"),
     ("disk/photo", "16:9", "1:1"), ("border ellipse/grass", "1:1", "16:9")],
)
def test_single_objects_keep_their_proportions(scene_name, source, target):
    width, height = objects.input_shape(source, 360)
    scene = next(s for s in objects.scenes(width, height) if s.name == scene_name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ours = objects.evaluate(scene, target, "auto")
    plain = objects.evaluate(scene, target, "resize")
    assert plain.changes[0] > 1.3  # the case is a real squeeze
    assert ours.changes[0] <= TOLERANCE


def test_sum_without_largest_side_is_the_numpy_expression():
    per_side = np.random.default_rng(3).random((9, 11, 4)).astype(np.float32) * 100
    np.testing.assert_allclose(_saliency.sum_without_largest(per_side),
                               per_side.sum(axis=2) - per_side.max(axis=2), rtol=1e-6)
