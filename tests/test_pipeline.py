"""End to end: retarget(image, aspect=...) on generated scenes and real photographs."""

import dataclasses
import warnings

import cv2
import numpy as np
import pytest
from skimage import data

from retarget.constraints import sliding_border
from retarget.energy import energy, face_distortion, face_rotations
from retarget.importance import importance_map
from retarget.pipeline import (
    MAX_ASPECT,
    MIN_CELLS_ACROSS,
    SLIDING_MIN_CELLS_ACROSS,
    default_cell,
    parse_aspect,
    retarget,
    target_size,
)


def disk_scene(width: int, height: int, radius: float, seed: int = 0) -> np.ndarray:
    """A red disk in the middle of a weakly textured gray background."""
    rng = np.random.default_rng(seed)
    image = np.clip(110 + rng.normal(0, 3, (height, width, 3)), 0, 255).astype(np.uint8)
    y, x = np.mgrid[:height, :width]
    inside = (x - width / 2 + 0.5) ** 2 + (y - height / 2 + 0.5) ** 2 <= radius**2
    image[inside] = (230, 60, 40)
    return image


def red_axis_ratio(image: np.ndarray) -> float:
    mask = ((image[..., 0] > 170) & (image[..., 1] < 120)).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    contour = max(contours, key=cv2.contourArea)
    _, axes, _ = cv2.fitEllipse(contour)
    return max(axes) / min(axes)


@pytest.mark.parametrize(
    ("width", "height", "aspect", "resized_ratio"),
    [(640, 480, "1:1", 4 / 3), (480, 480, "16:9", 16 / 9)],
)
def test_salient_disk_stays_a_disk(width, height, aspect, resized_ratio):
    image = disk_scene(width, height, 0.15 * min(width, height))
    result = retarget(image, aspect=aspect)
    out_h, out_w = result.image.shape[:2]
    assert out_w / out_h == pytest.approx(parse_aspect(aspect), abs=0.01)
    plain = cv2.resize(image, (out_w, out_h), interpolation=cv2.INTER_AREA)
    assert red_axis_ratio(plain) == pytest.approx(resized_ratio, rel=0.03)
    assert red_axis_ratio(result.image) < 1.05
    assert red_axis_ratio(image) < 1.02


def _on_the_face(image: np.ndarray, result) -> np.ndarray:
    """Mesh faces whose centre lies on the detected face of ``image`` (512 x 512)."""
    faces = importance_map(image, "faces", max_side=None) > 0.5
    assert faces.sum() > 2000
    centres = result.mesh.vertices[result.mesh.faces].mean(axis=1) - (0.5 + 0.5j)
    r = np.clip(np.round(centres.imag).astype(int), 0, 511)
    c = np.clip(np.round(centres.real).astype(int), 0, 511)
    return faces[r, c]


def test_face_keeps_its_shape():
    # The paper's conformal energy alone (upright=0): the face keeps its shape.
    image = data.astronaut()
    result = retarget(image, aspect="16:9", upright=0)  # 512 x 512 -> 512 x 288
    on_face = _on_the_face(image, result)
    distortion = face_distortion(result.mesh, result.deformed)
    assert np.median(distortion[on_face]) < 1.05  # a plain resize gives 1.78 everywhere
    assert np.median(distortion[~on_face]) > np.median(distortion[on_face])


def test_the_turning_term_keeps_the_face_upright_for_a_little_of_its_shape():
    """The default turning term (upright=2): the face turned by 10.5 degrees (95th
    percentile of its faces) with the conformal energy alone, 3.6 with the term; its
    median distortion goes from 1.019 to 1.065, still far from the plain resize's 1.78."""
    image = data.astronaut()
    results = {upright: retarget(image, aspect="16:9", upright=upright) for upright in (0, 2)}
    on_face = _on_the_face(image, results[0])
    turned = {upright: np.percentile(np.abs(face_rotations(r.mesh, r.deformed))[on_face], 95)
              for upright, r in results.items()}
    assert turned[2] < 0.5 * turned[0]
    distortion = face_distortion(results[2].mesh, results[2].deformed)
    assert np.median(distortion[on_face]) < 1.08
    assert np.median(distortion[~on_face]) > np.median(distortion[on_face])


def test_uniform_importance_and_same_aspect_is_a_plain_resize():
    image = data.coffee()  # 600 x 400
    result = retarget(image, size=(390, 260), importance="none")
    plain = cv2.resize(image, (390, 260), interpolation=cv2.INTER_LINEAR)
    difference = np.abs(result.image.astype(int) - plain.astype(int))
    assert difference[2:-2, 2:-2].mean() < 1.0
    assert np.percentile(difference[2:-2, 2:-2], 99) <= 6
    assert result.energy == pytest.approx(0, abs=1e-6 * result.weights.sum())


def test_fixed_boundary_with_uniform_importance_is_the_stretch():
    image = disk_scene(320, 240, 40)
    result = retarget(image, aspect="1:1", boundary="fixed", importance="none",
                      mesh="square", cell=20)
    expected = result.mesh.vertices.real * 240 / 320 + 1j * result.mesh.vertices.imag
    np.testing.assert_allclose(result.deformed, expected, atol=1e-6)


def test_sliding_minimises_energy_and_keeps_shape():
    image = disk_scene(640, 480, 72)
    sliding = retarget(image, aspect="1:1")
    fixed = retarget(image, aspect="1:1", boundary="fixed")
    # The plain stretch satisfies the sliding constraints (it maps the image border onto
    # the target's sides), so the minimiser's energy, with its own weights, is lower.
    z = sliding.mesh.vertices
    stretch = z.real * 480 / 640 + 1j * z.imag
    stretch_energy = energy(sliding.mesh, "mean_value", stretch, sliding.weights)
    assert sliding.energy <= stretch_energy * (1 + 1e-9)
    assert sliding.energy < 0.5 * stretch_energy
    assert red_axis_ratio(sliding.image) <= red_axis_ratio(fixed.image) + 0.01


def test_threads_do_not_change_the_result():
    """The mesh built beside the importance (threads > 1) gives the sequential result."""
    image = data.astronaut()  # faces: every importance cue runs
    single = retarget(image, aspect="16:9", threads=1)
    for threads in (2, None):
        other = retarget(image, aspect="16:9", threads=threads)
        # OpenCV's parallel resize and blur round float32 differently with another thread
        # count (1 ulp of the importance), so equal up to rounding, not bit for bit.
        np.testing.assert_allclose(other.importance, single.importance, rtol=0, atol=1e-6)
        np.testing.assert_allclose(other.deformed, single.deformed, rtol=0, atol=1e-6)
        assert np.abs(other.image.astype(int) - single.image.astype(int)).max() <= 1
        assert other.timings.keys() == single.timings.keys()


@pytest.mark.parametrize("mesh", ["hexagon", "square", "triangle"])
@pytest.mark.parametrize("coordinates", ["mean_value", "wachspress", "triangulated"])
def test_every_mesh_and_family_runs(mesh, coordinates):
    image = data.coffee()[::2, ::2]
    result = retarget(image, aspect="1:1", mesh=mesh, coordinates=coordinates)
    assert result.image.shape == (200, 200, 3)
    assert result.diagnostics["vertices"] == result.mesh.vertices.size
    assert result.diagnostics["flipped_faces"] == 0


@pytest.mark.parametrize(
    "image",
    [
        data.camera(),  # gray uint8
        (data.chelsea().astype(np.uint16) * 257),  # 16-bit RGB
        (data.chelsea().astype(np.float32) / 255),  # float RGB
        np.dstack([data.chelsea(), np.full(data.chelsea().shape[:2], 200, np.uint8)]),  # RGBA
    ],
    ids=["gray", "uint16", "float32", "rgba"],
)
def test_dtypes_and_channels_are_kept(image):
    before = image.copy()
    result = retarget(image, aspect="4:3")
    assert result.image.dtype == image.dtype
    assert result.image.shape[2:] == image.shape[2:]
    np.testing.assert_array_equal(image, before)


def test_result_holds_every_stage():
    result = retarget(data.chelsea(), aspect=1.0)
    assert set(result.timings) == {"importance", "mesh", "solve", "render", "total"}
    assert all(v >= 0 for v in result.timings.values())
    assert result.importance.dtype == np.float32
    assert result.deformed.shape == result.mesh.vertices.shape
    assert result.weights.shape == (result.mesh.faces.shape[0],)
    assert {"flipped_faces", "uncovered_pixels", "not_converged", "mean_iterations",
            "cell"} <= set(result.diagnostics)
    assert result.energy > 0


def test_enlarging_and_both_axes():
    image = data.chelsea()[::2, ::2]  # 226 x 150
    wide = retarget(image, size=(400, 150))
    assert wide.image.shape[:2] == (150, 400)
    both = retarget(image, size=(150, 250))
    assert both.image.shape[:2] == (250, 150)


def test_user_protect_mask():
    image = disk_scene(400, 300, 40)
    mask = np.zeros((30, 40), bool)
    mask[5:25, 2:14] = True  # a region to the left, in a coarse mask (resized)
    result = retarget(image, aspect="1:1", protect_mask=mask, importance_mode="replace")
    assert result.importance.max() == 1.0


def test_aspect_and_size_rules():
    assert parse_aspect("16:9") == pytest.approx(16 / 9)
    assert parse_aspect("4/3") == pytest.approx(4 / 3)
    assert parse_aspect(" 1.5 ") == 1.5
    assert target_size(640, 480, aspect="1:1") == (480, 480)  # narrower: keep the height
    assert target_size(640, 480, aspect="16:9") == (640, 360)  # wider: keep the width
    assert target_size(640, 480, size=(100, 80)) == (100, 80)
    assert default_cell(640, 480) == 15.0
    assert default_cell(64, 48) == 6.0
    assert default_cell(20, 10) == 10 / MIN_CELLS_ACROSS  # under 24 px across
    assert default_cell(3, 2) == 0.5


def border_residual(result) -> float:
    """Largest miss of the sliding border's constraints by a result (of its window, when
    cropped), in output pixels."""
    mesh = dataclasses.replace(result.mesh, vertices=result.mesh.vertices - result.mesh.origin,
                               origin=0j)
    height, width = result.image.shape[:2]
    border = sliding_border(mesh, float(width), float(height))
    deformed = result.deformed
    at_vertices = deformed[border.coordinate_vertices]
    coordinates = np.where(border.coordinate_axes == 0, at_vertices.real, at_vertices.imag)
    at_points = border.row_operator @ deformed
    rows = np.where(border.row_axes == 0, at_points.real, at_points.imag)
    return float(max(np.abs(coordinates - border.coordinate_values).max(initial=0.0),
                     np.abs(rows - border.row_values).max(initial=0.0)))


@pytest.mark.parametrize("mesh", ["hexagon", "square", "triangle"])
def test_tiny_images_solve_at_every_aspect(mesh):
    # With a 6 px cell whatever the size, images under 24 px across had meshes hardly finer
    # than themselves: the sliding border's rows through the few faces its sides cross
    # depended on each other, and 262 of 670 such calls raised "singular" (some crashed in
    # SuperLU, the fallback). The default cell now leaves 4 cells across.
    rng = np.random.default_rng(5)
    for rows, cols in ((2, 3), (3, 40), (5, 12), (10, 20), (12, 12), (13, 38), (23, 23)):
        image = rng.integers(0, 256, (rows, cols, 3), dtype=np.uint8)
        for aspect in ("1:1", "16:9", "9:16", "2:1"):
            try:
                out_width, out_height = target_size(cols, rows, aspect=aspect)
            except ValueError:
                continue  # an output under 2 x 2 pixels, or beyond the 8x scale limit
            result = retarget(image, aspect=aspect, mesh=mesh)
            assert result.image.shape == (out_height, out_width, 3)
            assert result.diagnostics["cell"] <= min(rows, cols) / MIN_CELLS_ACROSS
            assert np.all(np.isfinite(result.deformed))
            assert border_residual(result) < 1e-9 * max(out_width, out_height)


def test_tiny_images_with_lines_and_handles_solve():
    # The condition probe of a solve with a line term weighed x's response against a norm
    # inflated by the term (13 x 38 images with lines read as singular); handles add rows.
    rng = np.random.default_rng(6)
    for rows, cols in ((13, 38), (15, 44), (9, 9)):
        image = rng.integers(0, 256, (rows, cols, 3), dtype=np.uint8)
        for aspect in ("1:1", "16:9", "2:1"):
            out_width, _ = target_size(cols, rows, aspect=aspect)
            retarget(image, aspect=aspect, lines="auto")
            retarget(image, aspect=aspect, points=[((cols / 2, rows / 2), (out_width / 2, None))])


def test_a_cell_too_coarse_for_the_sliding_border_is_refused():
    image = np.full((30, 60, 3), 128, np.uint8)
    with pytest.raises(ValueError, match=f"cell must be at most the shorter side / "
                       f"{SLIDING_MIN_CELLS_ACROSS} \\(10 px\\)"):
        retarget(image, aspect="1:1", cell=12)
    assert retarget(image, aspect="1:1", cell=10).image.shape == (30, 30, 3)
    # The fixed border constrains vertices only: any cell up to the longer side solves.
    assert retarget(image, aspect="1:1", cell=25, boundary="fixed").image.shape == (30, 30, 3)


def test_an_aspect_leaving_under_two_pixels_is_refused_by_name():
    with pytest.raises(ValueError, match="aspect '16:9' of a 2 x 2 image gives 2 x 1"):
        retarget(np.zeros((2, 2, 3), np.uint8), aspect="16:9")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"image": np.zeros((10, 10), np.int32)}, "image must be"),
        ({"image": np.zeros((1, 10), np.uint8)}, "at least 2 x 2"),
        ({"image": np.zeros((0, 0), np.uint8)}, "at least 2 x 2"),
        ({"image": np.zeros((10, 10, 2), np.uint8)}, "image must have shape"),
        ({"image": np.zeros((4, 400), np.uint8)}, "aspect ratio"),
        ({"image": "not an image"}, "image must be"),
        ({"aspect": "0:1"}, "aspect"),
        ({"aspect": "abc"}, "aspect"),
        ({"aspect": f"{MAX_ASPECT * 2}:1"}, "aspect"),
        ({"aspect": float("nan")}, "aspect"),
        ({"aspect": None}, "exactly one of aspect and size"),
        ({"size": (100, 100)}, "exactly one of aspect and size"),
        ({"aspect": None, "size": (100000, 100)}, "size"),
        ({"aspect": None, "size": (1, 100)}, "size"),
        ({"aspect": None, "size": (100, 2.5)}, "size"),
        ({"aspect": None, "size": (5000, 48)}, "size"),
        ({"mesh": "pentagon"}, "mesh"),
        ({"coordinates": "bilinear"}, "coordinates"),
        ({"boundary": "free"}, "boundary"),
        ({"cell": 0.5}, "cell"),
        ({"cell": float("inf")}, "cell"),
        ({"importance": "sift"}, "method"),
        ({"importance_map": np.full((8, 8), np.nan)}, "user_map"),
        ({"floor": 0.0}, "floor"),
        ({"threads": 0}, "threads"),
        ({"threads": 1.5}, "threads"),
        ({"threads": True}, "threads"),
    ],
)
def test_validation(kwargs, message):
    args = {"image": np.zeros((48, 64, 3), np.uint8), "aspect": "1:1"} | kwargs
    image = args.pop("image")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ValueError, match=message):
            retarget(image, **args)


def test_cached_geometry_is_a_fresh_computation_and_not_shared():
    # The geometry of a size is computed once and handed out as copies: equal to a fresh
    # computation, and changing one job's mesh or constraints does not change the next's.
    from retarget import pipeline
    from retarget.constraints import sliding_border
    from retarget.importance import map_pixel_faces
    from retarget.mesh import regular_mesh

    args = ("hexagon", 300, 200, default_cell(300, 200), 200, 200, "mean_value", "sliding",
            (200, 300))
    pipeline._shared_geometry.cache_clear()
    first = pipeline._geometry(*args)
    grid = regular_mesh("hexagon", 300.0, 200.0, args[3])
    expected = (grid, sliding_border(grid, 200.0, 200.0, "mean_value"),
                map_pixel_faces(grid, (200, 300)))
    np.testing.assert_array_equal(first[0].vertices, expected[0].vertices)
    np.testing.assert_array_equal(first[0].faces, expected[0].faces)
    assert (first[1].row_operator != expected[1].row_operator).nnz == 0
    np.testing.assert_array_equal(first[1].row_values, expected[1].row_values)
    np.testing.assert_array_equal(first[2], expected[2])
    first[0].vertices[:] = 0
    first[1].row_values[:] = -1
    first[1].row_operator.data[:] = 0
    first[2][:] = -1
    again = pipeline._geometry(*args)
    assert pipeline._shared_geometry.cache_info().hits == 1
    np.testing.assert_array_equal(again[0].vertices, expected[0].vertices)
    np.testing.assert_array_equal(again[1].row_values, expected[1].row_values)
    assert (again[1].row_operator != expected[1].row_operator).nnz == 0
    np.testing.assert_array_equal(again[2], expected[2])


def test_the_next_job_of_a_geometry_skips_the_condition_probe(monkeypatch):
    from retarget import pipeline, solve
    from retarget._lru import LockedLRU

    probes = []
    original = solve._condition_probe

    def counted(*args, **kwargs):
        probes.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(solve, "_condition_probe", counted)
    monkeypatch.setattr(pipeline, "_PROBES", LockedLRU(pipeline.GEOMETRY_CACHE_SIZE))
    first = cv2.resize(data.coffee(), (240, 160), interpolation=cv2.INTER_AREA)
    # A job without fold-over rounds (a round's weights may need a probe of their own).
    second = cv2.resize(data.rocket(), (240, 160), interpolation=cv2.INTER_AREA)
    retarget(first, aspect="1:1", crop="none")
    assert probes
    probes.clear()
    skipped = retarget(second, aspect="1:1", crop="none")
    assert not probes and skipped.diagnostics["stiffening_rounds"] == 0
    # The probe only reads the factorisation: a job that runs it gives the same map.
    monkeypatch.setattr(pipeline, "_PROBES", LockedLRU(pipeline.GEOMETRY_CACHE_SIZE))
    probed = retarget(second, aspect="1:1", crop="none")
    assert probes
    np.testing.assert_array_equal(skipped.deformed, probed.deformed)
    # An estimate whose spread of weights could reach the limit: probed again.
    (key, (weights, _)), = pipeline._PROBES.items()
    pipeline._PROBES.put(key, (weights, solve.CONDITION_LIMIT / 2))
    probes.clear()
    retarget(first, aspect="1:1", crop="none")
    assert probes
    # A line term only stiffens the energy: a job with one reads the estimate of one
    # without (skipped), and a job with one alone (its probe reads the unknowns alone)
    # leaves none.
    camera = cv2.resize(np.dstack([data.camera()] * 3), (240, 160),
                        interpolation=cv2.INTER_AREA)
    probes.clear()
    lined = retarget(camera, aspect="1:1", crop="none", lines="auto")
    assert lined.lines.shape[0] > 0 and not probes
    monkeypatch.setattr(pipeline, "_PROBES", LockedLRU(pipeline.GEOMETRY_CACHE_SIZE))
    retarget(camera, aspect="1:1", crop="none", lines="auto")
    assert probes and not pipeline._PROBES
    # Another geometry (size) or handles: probed as before.
    for options in ({"aspect": "4:3"}, {"aspect": "1:1", "points": [((60, 60), (50, 60))]}):
        probes.clear()
        retarget(second, crop="none", **options)
        retarget(second, crop="none", **options)
        assert len(probes) >= (1 if "points" not in options else 2)


def test_the_image_is_shrunk_only_when_its_pixels_are_read(monkeypatch):
    from retarget import importance, pipeline

    assert importance.reads_image("auto") and importance.reads_image({"edges": 1.0})
    assert not importance.reads_image("none")
    assert not importance.reads_image({"edges": 0.0, "faces": 0.0})
    assert not importance.reads_image("auto", "replace")
    with pytest.raises(ValueError, match="method"):
        importance.reads_image("sharpness")
    shrunk = []
    original = pipeline.working_image

    def counted(image, max_side):
        shrunk.append(image.shape)
        return original(image, max_side)

    monkeypatch.setattr(pipeline, "working_image", counted)
    photo = cv2.resize(data.coffee(), (300, 200), interpolation=cv2.INTER_AREA)
    mask = np.zeros((20, 30), np.float32)
    mask[5:15, 10:20] = 1.0
    own_map = retarget(photo, aspect="1:1", crop="none", importance="none",
                       importance_map=mask)
    assert not shrunk
    # The same warp as when the image is shrunk and not read.
    monkeypatch.setattr(pipeline, "reads_image", lambda *args: True)
    read = retarget(photo, aspect="1:1", crop="none", importance="none", importance_map=mask)
    assert shrunk
    np.testing.assert_array_equal(own_map.deformed, read.deformed)
    np.testing.assert_array_equal(own_map.image, read.image)
    # A crop candidate is solved on the map it is given: only the photo itself is shrunk.
    monkeypatch.undo()
    monkeypatch.setattr(pipeline, "working_image", counted)
    shrunk.clear()
    cropped = retarget(cv2.resize(data.chelsea(), (400, 300), interpolation=cv2.INTER_AREA),
                       aspect="9:16")
    assert cropped.diagnostics["crop"] > 0 and shrunk == [(300, 400, 3)]


@pytest.mark.parametrize("options", [
    {"aspect": "16:9"},  # a warp
    {"aspect": "1:1"},  # camera is square: the identity path
    {"aspect": "9:16", "crop": 0.3},  # a crop and a warp
])
def test_a_singleton_channel_axis_is_kept(options):
    """An (H, W, 1) photo comes back (H', W', 1), the same pixels as its (H, W) form
    (the result's docs: the input's dtype and channels; render keeps it too)."""
    gray = data.camera()[::4, ::4]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        flat = retarget(gray, **options)
        layered = retarget(gray[..., None], **options)
    assert flat.image.ndim == 2
    assert layered.image.shape == (*flat.image.shape, 1)
    np.testing.assert_array_equal(layered.image[..., 0], flat.image)
    np.testing.assert_array_equal(layered.deformed, flat.deformed)


def test_the_next_job_of_a_geometry_refactorises_the_last_ones_solver(monkeypatch):
    """A job gives its solver back, and the next job of the geometry refactorises it
    instead of building one; the map is the one a new solver gives. A solver that changed
    to SuperLU is not given back, and the pool keeps SOLVERS_PER_GEOMETRY at most."""
    from retarget import pipeline, solve
    from retarget._lru import LockedLRU

    monkeypatch.setattr(pipeline, "_SOLVERS", LockedLRU(pipeline.GEOMETRY_CACHE_SIZE))
    built = []
    original = solve.ConformalSolver.__init__

    def counted(self, *args, **kwargs):
        built.append(self)
        original(self, *args, **kwargs)

    monkeypatch.setattr(solve.ConformalSolver, "__init__", counted)
    first = cv2.resize(data.coffee(), (240, 160), interpolation=cv2.INTER_AREA)
    second = cv2.resize(data.chelsea(), (240, 160), interpolation=cv2.INTER_AREA)
    retarget(first, aspect="9:16", crop="none")
    assert len(built) == 1
    (key, (kept,)), = pipeline._SOLVERS.items()
    assert kept is built[0]
    reused = retarget(second, aspect="9:16", crop="none")
    assert len(built) == 1 and reused.diagnostics["stiffening_rounds"] > 0
    # The same job with a new solver: the same map.
    monkeypatch.setattr(pipeline, "_take_solver", lambda key: None)
    fresh = retarget(second, aspect="9:16", crop="none")
    assert len(built) == 2
    np.testing.assert_allclose(reused.deformed, fresh.deformed, rtol=0, atol=1e-9)
    # Given back twice (two jobs at once would): both kept, a third is not.
    assert len(pipeline._SOLVERS.get(key)) == pipeline.SOLVERS_PER_GEOMETRY == 2
    pipeline._give_back_solver(key, built[0])
    assert len(pipeline._SOLVERS.get(key)) == 2
    # A solver that changed to SuperLU stays with its job.
    monkeypatch.setattr(pipeline, "_SOLVERS", LockedLRU(pipeline.GEOMETRY_CACHE_SIZE))
    rows, cols = reused.image.shape[:2]
    weighted = pipeline._refactoring_solve(
        reused.mesh, "mean_value", pipeline.sliding_border(reused.mesh, cols, rows),
        probe_key=("test",))
    weighted(reused.base_weights)
    weighted._solver._core._fall_back_to_lu(solve._InaccurateLDL("simulated stall"))
    assert weighted._solver.method == "lu"
    weighted.release()
    assert pipeline._SOLVERS.get(("test",)) is None


def test_jobs_of_one_geometry_in_threads_share_the_solver_pool_safely():
    """Jobs of one geometry run at once in threads take different solvers from the pool
    (or build their own) and give the maps they give one after another."""
    from concurrent.futures import ThreadPoolExecutor

    photos = [cv2.resize(getattr(data, name)(), (240, 160), interpolation=cv2.INTER_AREA)
              for name in ("coffee", "chelsea", "astronaut", "rocket")]
    alone = [retarget(photo, aspect="9:16", crop="none", threads=1).deformed
             for photo in photos]
    with ThreadPoolExecutor(2) as pool:
        together = list(pool.map(
            lambda photo: retarget(photo, aspect="9:16", crop="none", threads=1).deformed,
            photos * 3))
    for k, deformed in enumerate(together):
        np.testing.assert_array_equal(deformed, alone[k % len(photos)])


def test_a_fold_against_the_border_is_relevant():
    """A face folded over the target's side, its edge on the side (the border points stay
    on it): it meets the closed target, so the rounds stiffen it. Counted outside, it
    was left folded and the render skipped it (coffee at 1:1 with squares, upright=2:
    seven faces of the last column, folded over x' = 200)."""
    from retarget.pipeline import _relevant_folds

    folded = np.array([[200.7 + 144j, 200 + 143.6j, 200 + 149.5j, 202.2 + 149.8j]])
    beyond = folded + 1.0
    assert _relevant_folds(folded, 200.0, 200.0).tolist() == [True]
    assert _relevant_folds(beyond, 200.0, 200.0).tolist() == [False]
    assert _relevant_folds(folded[:, ::-1], 200.0, 200.0).tolist() == [False]  # not folded
