"""Importance maps on real photographs and generated scenes; per-face weights."""

import cv2
import numpy as np
import pytest
from skimage import data

from retarget import importance
from retarget._lru import LockedLRU
from retarget.importance import (
    IMPORTANCE_METHODS,
    face_weights,
    fine_grained_saliency,
    importance_layers,
    importance_map,
    map_pixel_faces,
    mean_importance_per_face,
    working_image,
    working_shape,
)
from retarget.mesh import face_areas, regular_mesh


def disk_scene(rows=240, cols=320, radius=50, centre=(200, 120)):
    """A textured disk on a weakly textured plain background, RGB uint8."""
    rng = np.random.default_rng(1)
    image = np.full((rows, cols, 3), 120, np.uint8)
    image = np.clip(image + rng.normal(0, 2, image.shape), 0, 255).astype(np.uint8)
    y, x = np.mgrid[:rows, :cols]
    inside = (x - centre[0]) ** 2 + (y - centre[1]) ** 2 <= radius**2
    stripes = (((x + y) // 6) % 2 * 150 + 50).astype(np.uint8)
    image[inside] = np.stack([stripes, 255 - stripes, stripes // 2], axis=-1)[inside]
    return image, inside


@pytest.mark.parametrize("method", [*IMPORTANCE_METHODS, "auto"])
@pytest.mark.parametrize("name", ["astronaut", "chelsea", "camera"])
def test_map_shape_range_dtype_on_photos(method, name):
    image = getattr(data, name)()
    before = image.copy()
    m = importance_map(image, method)
    assert m.shape == image.shape[:2] and m.dtype == np.float32
    assert m.min() >= 0 and m.max() <= 1
    np.testing.assert_array_equal(image, before)  # input not mutated


def test_salient_disk_is_more_important_than_background():
    image, inside = disk_scene()
    ring = cv2.dilate(inside.astype(np.uint8), np.ones((41, 41))).astype(bool)
    for method in ("auto", "fine_grained", "edges"):
        m = importance_map(image, method)
        assert m[inside].mean() > 3 * m[~ring].mean(), method
    # Spectral residual also marks the white-noise background as novel: a weaker cue.
    m = importance_map(image, "spectral_residual")
    assert m[inside].mean() > m[~ring].mean() + 0.2


def test_face_on_astronaut_is_protected():
    image = data.astronaut()
    m = importance_map(image, "faces")
    # The astronaut's face is around rows 70-160, cols 180-270 in skimage's 512 x 512 image.
    assert m[110, 225] == pytest.approx(1.0)
    assert m[450, 60] == 0.0


def test_dtypes_and_channels_give_consistent_maps():
    rgb = data.chelsea()
    reference = importance_map(rgb, "edges")
    as16 = importance_map(rgb.astype(np.uint16) * 257, "edges")
    asfloat = importance_map(rgb.astype(np.float32) / 255, "edges")
    rgba = importance_map(np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]), "edges")
    for other in (as16, asfloat, rgba):
        assert np.abs(other - reference).mean() < 0.01
    gray = importance_map(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), "edges")
    assert gray.shape == rgb.shape[:2]


def test_reduced_resolution_keeps_the_map():
    image = cv2.resize(data.astronaut(), (2048, 2048), interpolation=cv2.INTER_CUBIC)
    small = importance_map(image, "edges", max_side=512)
    full = importance_map(image, "edges", max_side=None)
    small_cells = cv2.resize(small, (32, 32), interpolation=cv2.INTER_AREA)
    full_cells = cv2.resize(full, (32, 32), interpolation=cv2.INTER_AREA)
    # At the scale of mesh cells the two agree closely (correlation of cell means).
    assert np.corrcoef(small_cells.ravel(), full_cells.ravel())[0, 1] > 0.9


def test_user_map_and_protect_mask():
    image, inside = disk_scene()
    user = np.zeros((30, 40), np.float32)
    user[:10, :10] = 1.0  # top-left corner, any size: resized
    added = importance_map(image, user_map=user)
    assert added[5, 5] == pytest.approx(1.0)
    assert added[inside].mean() > 0.3  # the automatic part is still there
    replaced = importance_map(image, user_map=user, mode="replace")
    assert replaced[inside].mean() == 0.0 and replaced[5, 5] == pytest.approx(1.0)
    mask = np.zeros(image.shape[:2], bool)
    mask[100:140, 10:60] = True
    protected = importance_map(image, protect_mask=mask, mode="replace")
    assert protected[120, 30] == 1.0 and protected[10, 300] == 0.0
    assert importance_map(image, user_map=(user * 255).astype(np.uint8))[5, 5] == 1.0


@pytest.mark.parametrize("kind", ["triangle", "square", "hexagon"])
def test_mean_importance_per_face_is_area_weighted_mean(kind):
    rows, cols = 120, 160
    importance = np.zeros((rows, cols), np.float32)
    importance[:, : cols // 2] = 1.0  # left half important
    mesh = regular_mesh(kind, cols, rows, 16.0)
    mean = mean_importance_per_face(mesh, importance)
    assert mean.shape == (mesh.faces.shape[0],)
    assert np.all((mean >= 0) & (mean <= 1))
    centres = mesh.vertices[mesh.faces].mean(axis=1)
    assert np.all(mean[centres.real < cols / 2 - 16] == 1.0)
    assert np.all(mean[centres.real > cols / 2 + 16] == 0.0)
    # Summed over faces, area inside times mean importance is the map's integral.
    inside_area = face_areas(mesh) * mesh.inside_fraction
    assert (inside_area * mean).sum() == pytest.approx(importance.sum(), rel=0.02)
    # A coarser map over the same rectangle gives the same weights on the clear faces.
    coarse = cv2.resize(importance, (cols // 2, rows // 2), interpolation=cv2.INTER_AREA)
    coarse_mean = mean_importance_per_face(mesh, coarse)
    clear = np.abs(centres.real - cols / 2) > 16
    np.testing.assert_allclose(coarse_mean[clear], mean[clear], atol=1e-6)


def test_precomputed_pixel_faces_give_the_same_means():
    """The pixel -> face lookup depends on the geometry only: computed first, same result."""
    rng = np.random.default_rng(3)
    importance = rng.random((90, 120)).astype(np.float32)
    mesh = regular_mesh("hexagon", 300.0, 225.0, 20.0)
    pixel_faces = map_pixel_faces(mesh, importance.shape)
    assert pixel_faces.shape == (importance.size,)
    assert pixel_faces.min() >= 0  # every map pixel centre lies in some face
    np.testing.assert_array_equal(mean_importance_per_face(mesh, importance, pixel_faces),
                                  mean_importance_per_face(mesh, importance))
    with pytest.raises(ValueError, match="pixel_faces"):
        mean_importance_per_face(mesh, importance, pixel_faces[:-1])
    with pytest.raises(ValueError, match="shape"):
        map_pixel_faces(mesh, (0, 10))


def test_located_maps_are_kept_by_the_mesh_s_contents(monkeypatch):
    import dataclasses

    from retarget import importance
    from retarget import mesh as mesh_module

    monkeypatch.setattr(importance, "_PIXEL_FACES", LockedLRU(importance.PIXEL_FACES_CACHE_SIZE))
    calls = []
    original = mesh_module.locate

    def counted(*args):
        calls.append(1)
        return original(*args)

    monkeypatch.setattr(mesh_module, "locate", counted)
    mesh = regular_mesh("hexagon", 300.0, 225.0, 20.0)
    first = map_pixel_faces(mesh, (90, 120))
    assert not first.flags.writeable
    # An equal copy of the mesh finds it; the same array, not located again.
    copy = dataclasses.replace(mesh, vertices=mesh.vertices.copy())
    assert map_pixel_faces(copy, (90, 120)) is first and len(calls) == 1
    # Another shape, or a vertex moved: located anew (as without the cache).
    assert map_pixel_faces(mesh, (45, 60)).shape == (45 * 60,) and len(calls) == 2
    moved = mesh.vertices.copy()
    moved[np.argmin(np.abs(moved - (150 + 112.5j)))] += 4.0
    shifted = dataclasses.replace(mesh, vertices=moved)
    other = map_pixel_faces(shifted, (90, 120))
    assert len(calls) == 3
    centres = ((np.arange(120) + 0.5) * 2.5)[None, :] + 1j * ((np.arange(90) + 0.5) * 2.5)[:, None]
    np.testing.assert_array_equal(other, original(shifted, centres.ravel()))


def test_face_weights():
    w = face_weights(np.array([0.0, 0.5, 1.0, 2.0]), floor=0.1, gamma=2.0)
    np.testing.assert_allclose(w, [0.1, 0.1 + 0.9 * 0.25, 1.0, 1.0])
    assert np.all(face_weights(np.zeros(3)) > 0)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: importance_map(np.zeros((10, 10), np.int64)), "image must be"),
        (lambda: importance_map(np.zeros((10, 10, 2), np.uint8)), "image must have shape"),
        (lambda: importance_map(np.zeros((1, 10), np.uint8)), "at least 2 x 2"),
        (lambda: importance_map(np.full((4, 4), np.nan, np.float32)), "NaN"),
        (lambda: importance_map(np.zeros((8, 8), np.uint8), "sift"), "method must be"),
        (lambda: importance_map(np.zeros((8, 8), np.uint8), {"edges": -1}), "weight"),
        (lambda: importance_map(np.zeros((8, 8), np.uint8), mode="sum"), "mode"),
        (lambda: importance_map(np.zeros((8, 8), np.uint8), mode="replace"), "user_map"),
        (lambda: importance_map(np.zeros((8, 8), np.uint8),
                                user_map=np.full((4, 4), np.nan)), "user_map must not"),
        (lambda: importance_map(np.zeros((8, 8), np.uint8), user_map=np.zeros(4)),
         "user_map must be"),
        (lambda: importance_map(np.zeros((8, 8), np.uint8), max_side=3), "max_side"),
        (lambda: face_weights(np.zeros(2), floor=0), "floor"),
        (lambda: face_weights(np.zeros(2), gamma=-1), "gamma"),
    ],
)
def test_validation(call, message):
    with pytest.raises(ValueError, match=message):
        call()


@pytest.mark.parametrize(
    "shape", [(866, 1155), (1155, 866), (300, 451), (100, 80), (3000, 4000, 3)]
)
@pytest.mark.parametrize("max_side", [None, 16, 256, 300, 4000])
def test_working_shape_is_the_shape_of_the_working_image(shape, max_side):
    """The pipeline sizes its geometry from working_shape before the image is shrunk."""
    image = np.zeros(shape, dtype=np.uint8)
    small, factor = working_image(image, max_side)
    assert working_shape(shape, max_side) == small.shape[:2]
    long_side = max(shape[:2])
    if max_side is None or max_side >= long_side:
        assert small.shape == shape and factor == 1.0
    else:
        assert max(small.shape[:2]) == max_side and factor == long_side / max_side


def _fine_grained_cases():
    rng = np.random.default_rng(7)
    for name in ("chelsea", "coffee", "astronaut", "camera", "coins", "moon", "text"):
        image = getattr(data, name)()
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        for side in (256, 97):
            small, _ = working_image(gray, side)
            yield f"{name}-{side}", small
    yield "noise", rng.integers(0, 256, (120, 170), dtype=np.uint8)
    yield "disk", cv2.cvtColor(disk_scene()[0], cv2.COLOR_RGB2GRAY)
    yield "flat", np.full((50, 60), 7, np.uint8)
    yield "tiny", rng.integers(0, 256, (3, 4), dtype=np.uint8)
    yield "one pixel", np.full((1, 1), 9, np.uint8)
    # Widths about the boxes' half sizes (12 to 112), where the kernel's spans of columns
    # (clipped on the left, on the right, on both sides, or not at all) meet or vanish.
    for shape in ((1, 40), (40, 1), (13, 23), (30, 24), (25, 25), (60, 111), (17, 113),
                  (9, 225), (226, 57)):
        noise = rng.integers(0, 256, shape, dtype=np.uint8)
        yield f"noise {shape[0]}x{shape[1]}", cv2.GaussianBlur(noise, (0, 0), 2.0)


@pytest.mark.parametrize(("label", "gray"), list(_fine_grained_cases()))
def test_fine_grained_saliency_is_opencvs_bit_for_bit(label, gray):
    before = gray.copy()
    ours = fine_grained_saliency(gray)
    ok, reference = cv2.saliency.StaticSaliencyFineGrained_create().computeSaliency(
        cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR))
    assert ok and ours.dtype == reference.dtype == np.float32
    assert np.array_equal(ours, reference), label
    assert np.array_equal(gray, before)  # the input is not modified


def test_the_same_image_gives_the_same_map_bit_for_bit():
    """The service's worker and the library must agree to the last bit: OpenCV kernels
    whose SIMD and scalar paths round differently (cv2.magnitude) gave maps that differed
    in the last bit depending on what ran before."""
    image = data.astronaut()
    first = importance_map(image)
    for _ in range(8):
        cv2.cvtColor(image, cv2.COLOR_RGB2LAB)  # other OpenCV work in between
        np.empty(np.random.default_rng().integers(1, 4096), np.uint8)
        assert np.array_equal(importance_map(image), first)


@pytest.mark.parametrize("bad", [np.zeros((4, 5, 3), np.uint8), np.zeros((4, 5), np.float32),
                                 np.zeros((0, 5), np.uint8), [[1, 2], [3, 4]]])
def test_fine_grained_saliency_rejects_what_is_not_a_gray_image(bad):
    with pytest.raises(ValueError, match="gray"):
        fine_grained_saliency(bad)


@pytest.mark.parametrize("q", [99.0, 1.0, 50.0, 0.0, 100.0, 37.3, (1.0, 99.0), (0.0, 12.5, 100.0)])
def test_percentile_is_numpys_bit_for_bit(q):
    rng = np.random.default_rng(5)
    for values in (rng.random((192, 256), dtype=np.float32),
                   rng.integers(0, 4, 999).astype(np.float32),  # ties
                   (rng.normal(size=(7, 3)) * 1e3).astype(np.float32),
                   np.float32([2.5]), rng.random(50)):
        expected = np.percentile(values, q)
        expected = float(expected) if np.ndim(q) == 0 else tuple(float(v) for v in expected)
        assert importance._percentile(values, q) == expected


@pytest.mark.parametrize("radius", [1, 3, 4, 5, 10, 17])
def test_disk_dilation_is_opencvs_bit_for_bit(radius):
    rng = np.random.default_rng(radius)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    for shape in ((192, 256), (5, 7), (1, 1), (40, 3)):
        values = rng.random(shape, dtype=np.float32)
        before = values.copy()
        np.testing.assert_array_equal(
            importance._disk_dilated(values, radius),
            cv2.dilate(values, kernel, borderType=cv2.BORDER_REPLICATE))
        np.testing.assert_array_equal(values, before)


@pytest.mark.parametrize("name", ["chelsea", "coffee", "rocket"])
def test_mean_colour_is_numpys_float32_mean_to_an_ulp(name):
    small, _ = working_image(getattr(data, name)(), 256)
    lab = cv2.cvtColor(cv2.cvtColor(small, cv2.COLOR_RGB2BGR), cv2.COLOR_BGR2LAB)
    numpy_mean = lab.astype(np.float32).reshape(-1, 3).mean(axis=0)
    np.testing.assert_array_max_ulp(np.float32(importance._mean_colour(lab)), numpy_mean, 1)


def _plain_percentile(values, q):
    result = np.percentile(values, q)
    return float(result) if np.ndim(q) == 0 else tuple(float(v) for v in result)


def _plain_disk_dilated(values, radius):
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(values, kernel, borderType=cv2.BORDER_REPLICATE)


def _plain_mean_colour(lab):
    return tuple(float(v) for v in lab.astype(np.float32).reshape(-1, 3).mean(axis=0))


@pytest.mark.parametrize("name", ["chelsea", "coffee", "astronaut", "rocket"])
def test_fast_paths_give_the_plain_computations_maps(monkeypatch, name):
    """The auto layers of a photo at the pipeline's map size for 1 MP 4:3 (257 x 193, shrunk
    again to 256 x 192 for the cues) are the same bit for bit with the plain np.percentile,
    OpenCV disk dilation and numpy mean swapped back in for the fast ones."""
    photo = getattr(data, name)()
    if name == "astronaut":
        photo = photo[:384]  # 4:3 with the face, which is detected at this size
    image = cv2.resize(photo, (257, 193), interpolation=cv2.INTER_AREA)
    fast = importance_layers(image)
    monkeypatch.setattr(importance, "_percentile", _plain_percentile)
    monkeypatch.setattr(importance, "_disk_dilated", _plain_disk_dilated)
    monkeypatch.setattr(importance, "_mean_colour", _plain_mean_colour)
    plain = importance_layers(image)
    assert np.array_equal(fast.importance, plain.importance)
    assert np.array_equal(fast.protected, plain.protected)
    assert fast.protected.any() == (name == "astronaut")


@pytest.mark.parametrize("shrunk", [False, True])
def test_faces_detected_meanwhile_give_the_same_layers(shrunk):
    """threads=None and 2 detect the faces in a thread of their own while the other cues
    run: the same layers, bit for bit, as threads=1, with the face found (the input's
    gray shrunk, or the cues' own gray at the analysis size)."""
    image = cv2.resize(data.astronaut()[:384], (257, 193) if shrunk else (256, 192),
                       interpolation=cv2.INTER_AREA)
    alone = importance_layers(image, threads=1)
    assert alone.protected.any()
    for threads in (None, 2):
        meanwhile = importance_layers(image, threads=threads)
        np.testing.assert_array_equal(meanwhile.importance, alone.importance)
        np.testing.assert_array_equal(meanwhile.protected, alone.protected)


@pytest.mark.parametrize("threads", [0, -1, 1.5, "2", True])
def test_importance_layers_rejects_a_bad_thread_count(threads):
    with pytest.raises(ValueError, match="threads"):
        importance_layers(np.zeros((64, 64, 3), np.uint8), threads=threads)


def test_faces_are_detected_on_the_inputs_gray_shrunk():
    """Not on the gray of the copy shrunk for the cues: the two differ by a gray level here
    and there, which moves the astronaut's face."""
    image = cv2.resize(data.astronaut()[:384], (257, 193), interpolation=cv2.INTER_AREA)
    protected = importance_layers(image, "faces").protected
    np.testing.assert_array_equal(
        protected, importance._faces(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)))
    cue_gray = cv2.cvtColor(working_image(image, importance.ANALYSIS_SIDE)[0],
                            cv2.COLOR_RGB2GRAY)
    assert protected.any() and not np.array_equal(protected, importance._faces(cue_gray))
    # At the analysis size the two grays are one image.
    small, _ = working_image(image, importance.ANALYSIS_SIDE)
    np.testing.assert_array_equal(importance_layers(small, "faces").protected,
                                  importance._faces(cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)))
