"""Handles (``points``) of retarget() and the prepared problem of Retargeter."""

import cv2
import numpy as np
import pytest
from skimage import data

from retarget import Retargeter, interactive
from retarget.constraints import point_constraints
from retarget.pipeline import MAX_POINTS, retarget
from retarget.solve import ConformalSolver

SIZE = (100, 128)  # 128 x 128 -> 100 x 128
OPTIONS = dict(floor=0.2)


@pytest.fixture(scope="module")
def photo() -> np.ndarray:
    return np.ascontiguousarray(data.astronaut()[::4, ::4])


def marked_scene(x: int, y: int, shape: tuple[int, int] = (96, 128), mark: int = 3
                 ) -> np.ndarray:
    """Weak gray texture with a white ``mark`` x ``mark`` square whose top-left pixel is
    ``(x - mark // 2, y - mark // 2)`` (centred on pixel (x, y) when ``mark`` is odd)."""
    rng = np.random.default_rng(3)
    image = np.clip(110 + rng.normal(0, 3, shape), 0, 255).astype(np.uint8)
    image[y - mark // 2:y - mark // 2 + mark, x - mark // 2:x - mark // 2 + mark] = 255
    return image


def mark_centre(image: np.ndarray) -> complex:
    excess = np.maximum(image.astype(float) - 140.0, 0.0)
    rows, cols = np.mgrid[: image.shape[0], : image.shape[1]]
    return complex((excess * cols).sum() / excess.sum(), (excess * rows).sum() / excess.sum())


def image_of(result, source: tuple[float, float]) -> complex:
    """Where the solved map sends a source pixel position (pixel coordinates)."""
    rows = point_constraints(result.mesh, [complex(*source) + 0.5 + 0.5j], [0])
    return complex((rows.operator @ result.deformed)[0]) - (0.5 + 0.5j)


def test_marked_pixel_lands_on_its_target_after_update():
    editor = Retargeter(marked_scene(40, 30), size=(80, 96),
                        points=[((40, 30), (30, 30))], importance="none", **OPTIONS)
    # Drags that fold no face: a fold next to the mark smears it (a 20 px drag against
    # the squeeze, to (50, 20), folds one face and moves the mark's centroid by 1.07 px).
    for target in ((24.0, 40.0), (35.0, 30.0), (26.5, 31.25)):
        result = editor.update([((40, 30), target)])
        assert result.diagnostics["folded_faces"] == 0
        assert abs(mark_centre(result.image) - complex(*target)) < 0.5


def test_points_are_met_exactly_on_both_axes_and_on_one(photo):
    points = [((64, 64), (70, 60)), ((100, 30), (None, 20.5)), ((20, 100), (10.25, None))]
    result = retarget(photo, size=SIZE, points=points, **OPTIONS)
    assert image_of(result, (64, 64)) == pytest.approx(70 + 60j, abs=1e-9)
    assert image_of(result, (100, 30)).imag == pytest.approx(20.5, abs=1e-9)
    assert image_of(result, (20, 100)).real == pytest.approx(10.25, abs=1e-9)
    free = retarget(photo, size=SIZE, crop="none", **OPTIONS)
    assert abs(image_of(free, (64, 64)) - (70 + 60j)) > 1.0  # the handle moved something


@pytest.mark.parametrize("change", ["targets", "sources", "size"])
@pytest.mark.parametrize(("boundary", "mesh"), [("sliding", "hexagon"), ("fixed", "hexagon"),
                                                ("sliding", "square")])
def test_update_equals_a_fresh_retarget(photo, change, boundary, mesh):
    first = [((64, 64), (70, 60)), ((100, 30), (None, 20))]
    options = {**OPTIONS, "boundary": boundary, "mesh": mesh}
    editor = Retargeter(photo, size=SIZE, points=first, **options)
    assert editor.result.diagnostics["stiffening_rounds"] == 0
    size = SIZE
    if change == "targets":
        # Moves that fold nothing: new targets alone then refactorise nothing.
        points = [((64, 64), (72, 61)), ((100, 30), (None, 22))]
    elif change == "sources":
        points = [((50, 70), (40, 66)), ((20, 20), (15, None))]
    else:
        points, size = [((64, 64), (60, 64))], (90, 128)
    updated = editor.update(points, size=size)
    assert updated.diagnostics["refactored"] == (change != "targets")
    fresh = retarget(photo, size=size, points=points, crop="none", **options)
    assert fresh.diagnostics["stiffening_rounds"] == 0
    np.testing.assert_allclose(updated.deformed, fresh.deformed, rtol=0, atol=1e-9)
    assert updated.image.shape == fresh.image.shape
    assert np.abs(updated.image.astype(int) - fresh.image).max() <= 1


def test_preview_renders_smaller_and_solves_at_full_size(photo):
    editor = Retargeter(photo, size=SIZE, **OPTIONS)
    preview = editor.update([((64, 64), (50, 64))], preview=32)
    assert preview.image.shape[:2] == (32, 25)
    assert image_of(preview, (64, 64)) == pytest.approx(50 + 64j, abs=1e-9)
    assert editor.update(preview=None).image.shape[:2] == (128, 100)


def test_preview_from_a_shrunk_source_is_closer_to_the_full_render(photo, monkeypatch):
    """The reference is the full-size render shrunk by area averaging. Sampling the full
    source at the preview's coarse step aliases (measured mean deviation 9.9 grey levels;
    a 1 px shift of the shrunk path gives 27); the shrunk source gave 4.2."""
    points = [((64, 64), (50, 64))]

    def deviation() -> tuple[float, float]:
        editor = Retargeter(photo, size=SIZE, **OPTIONS)
        full = editor.update(points).image
        small = editor.update(points, preview=50).image
        assert small.shape[:2] == (50, 39)
        shrunk = cv2.resize(full, (39, 50), interpolation=cv2.INTER_AREA).astype(float)
        shifted = np.abs(small[:, 1:] - shrunk[:, :-1]).mean()
        return float(np.abs(small - shrunk).mean()), float(shifted)

    shrunk_source, shifted = deviation()
    monkeypatch.setattr(interactive, "PREVIEW_SHRINK", 0.0)  # always the full source
    full_source, _ = deviation()
    assert shrunk_source < 0.6 * full_source
    assert shrunk_source < 0.3 * shifted


def test_no_points_is_the_plain_retarget(photo):
    plain = retarget(photo, size=SIZE, crop="none", **OPTIONS)
    empty = retarget(photo, size=SIZE, points=[], crop="none", **OPTIONS)
    np.testing.assert_array_equal(plain.deformed, empty.deformed)
    editor = Retargeter(photo, size=SIZE, **OPTIONS)
    np.testing.assert_allclose(editor.update().deformed, plain.deformed, atol=1e-9)


def test_points_turn_the_automatic_crop_off(photo):
    result = retarget(photo, aspect="9:16", points=[((64, 64), (36, 64))])
    assert result.diagnostics["crop"] == 0.0
    with pytest.raises(ValueError, match="crop"):
        retarget(photo, aspect="9:16", crop=0.2, points=[((64, 64), (36, 64))])


@pytest.mark.parametrize(
    ("points", "message"),
    [
        ([((-1, 5), (5, 5))], "outside the input"),
        ([((5, 128), (5, 5))], "outside the input"),
        ([((5, 5), (100, 5))], "outside the output"),
        ([((5, 5), (5, -0.6))], "outside the output"),
        ([((np.nan, 5), (5, 5))], "finite"),
        ([((5, 5), (np.inf, 5))], "finite"),
        ([((5, 5), (None, None))], "None"),
        ([((5, 5), "up")], "points\\[0\\]"),
        ([(5, 5)], "points\\[0\\]"),
        ("((5, 5), (5, 5))", "points must be a sequence"),
        ([((60, 60), (50, 60)), ((61, 60), (52, 60))], "one mesh face"),
        ([((float(k), 5.0), (5.0, 5.0)) for k in range(MAX_POINTS + 1)], "at most"),
    ],
)
def test_bad_points_raise_naming_points(photo, points, message):
    with pytest.raises(ValueError, match=message) as error:
        retarget(photo, size=SIZE, points=points, **OPTIONS)
    assert "points" in str(error.value)
    editor = Retargeter(photo, size=SIZE, **OPTIONS)
    with pytest.raises(ValueError, match="points"):
        editor.update(points)


def test_points_on_the_border_stay_on_their_side(photo):
    # A point on the left border asked to leave it would fight the sliding border.
    with pytest.raises(ValueError, match="points\\[0\\] lies on the input's border"):
        retarget(photo, size=SIZE, points=[((-0.5, 64), (20, 64))], **OPTIONS)
    with pytest.raises(ValueError, match="points\\[0\\] lies on the input's border"):
        retarget(photo, size=SIZE, points=[((30, 127.5), (20, 100))], **OPTIONS)
    sliding = retarget(photo, size=SIZE, points=[((-0.5, 64), (-0.5, 50))], **OPTIONS)
    assert image_of(sliding, (-0.5, 64)) == pytest.approx(-0.5 + 50j, abs=1e-9)


def test_retargeter_refuses_crop_and_bad_preview(photo):
    with pytest.raises(ValueError, match="crop"):
        Retargeter(photo, size=SIZE, crop="auto")
    editor = Retargeter(photo, size=SIZE, **OPTIONS)
    with pytest.raises(ValueError, match="preview"):
        editor.update(preview=3)
    with pytest.raises(ValueError, match="size"):
        editor.update(size=(1, 128))


class FactorisationCount:
    """Counts ConformalSolver constructions and numeric refactorisations."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.new = self.refactor = 0
        init, refactor = ConformalSolver.__init__, ConformalSolver.refactor

        def counted_init(solver, *args, **kwargs):
            self.new += 1
            init(solver, *args, **kwargs)

        def counted_refactor(solver, *args, **kwargs):
            self.refactor += 1
            refactor(solver, *args, **kwargs)

        monkeypatch.setattr(ConformalSolver, "__init__", counted_init)
        monkeypatch.setattr(ConformalSolver, "refactor", counted_refactor)


def assert_same_as_fresh(updated, fresh) -> None:
    assert updated.diagnostics["stiffening_rounds"] == fresh.diagnostics["stiffening_rounds"]
    np.testing.assert_allclose(updated.deformed, fresh.deformed, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(updated.weights, fresh.weights)
    assert updated.energy == pytest.approx(fresh.energy, rel=1e-9)


@pytest.mark.parametrize(("size", "target", "options"), [
    ((72, 128), (30, 70), {}),                      # local stiffening
    ((128, 72), (40, 60), {}),                      # and then the blends
    ((72, 128), (30, 70), {"boundary": "fixed"}),   # the complex (SuperLU) solver
    ((72, 128), (30, 70), {"lines": "auto"}),       # a line-bending term in the solve
])
def test_update_replays_the_stiffening_of_a_fresh_retarget(photo, size, target, options):
    editor = Retargeter(photo, size=size, **options)
    assert editor.result.diagnostics["stiffening_rounds"] > 0
    (x, y) = target
    # The prepared problem had no handle: new rows, then the rounds of these targets.
    for moved_to in ((x, y), (x - 4.0, y + 3.0), (x + 6.5, y - 2.25)):
        moved = [((64, 64), moved_to)]
        updated = editor.update(moved)
        fresh = retarget(photo, size=size, points=moved, crop="none", **options)
        assert fresh.diagnostics["stiffening_rounds"] > 0
        assert_same_as_fresh(updated, fresh)
        assert updated.diagnostics["refactored"]
        if options.get("lines"):
            assert fresh.lines.shape[0] > 0
            np.testing.assert_allclose(updated.line_bending, fresh.line_bending, atol=1e-9)


def test_an_update_without_rounds_factorises_nothing(photo, monkeypatch):
    editor = Retargeter(photo, size=SIZE, points=[((64, 64), (70, 60))], **OPTIONS)
    counted = FactorisationCount(monkeypatch)
    updated = editor.update([((64, 64), (75, 62))])
    assert (counted.new, counted.refactor) == (0, 0)
    assert updated.diagnostics["stiffening_rounds"] == 0
    assert updated.diagnostics["factorisations"] == 0 and not updated.diagnostics["refactored"]
    fresh = retarget(photo, size=SIZE, points=[((64, 64), (75, 62))], crop="none", **OPTIONS)
    assert_same_as_fresh(updated, fresh)


def test_stiffened_factorisations_are_held_and_recycled(photo, monkeypatch):
    size, source = (72, 128), (64, 64)
    editor = Retargeter(photo, size=size, points=[(source, (30, 70))])
    rounds = editor.update([(source, (31, 70))]).diagnostics["stiffening_rounds"]
    assert 0 < rounds < interactive.FACTORISATIONS  # the base and every round held
    counted = FactorisationCount(monkeypatch)
    again = editor.update([(source, (31, 70))])  # the same stiffening: all held
    assert again.diagnostics["stiffening_rounds"] == rounds
    assert (counted.new, counted.refactor, again.diagnostics["factorisations"]) == (0, 0, 0)
    new = refactored = 0
    for k in range(3):  # other weights: new solvers up to the bound, then refactorised
        moved = [(source, (26.5 + 2 * k, 73.0 - k))]
        before = (counted.new, counted.refactor)
        updated = editor.update(moved)
        new, refactored = new + counted.new - before[0], refactored + counted.refactor - before[1]
        assert updated.diagnostics["factorisations"] > 0
        assert updated.diagnostics["held_factorisations"] <= interactive.FACTORISATIONS
        assert_same_as_fresh(updated, retarget(photo, size=size, points=moved, crop="none"))
    assert new == interactive.FACTORISATIONS - 1 - rounds and refactored > 0


@pytest.mark.parametrize("floor", [0.05, "auto"])
def test_update_to_a_new_size_rebuilds_the_line_term(photo, floor):
    # The bending term measures across each line's plainly stretched direction, so a new
    # output size is a new energy: the update must equal a fresh call at that size. With
    # floor="auto" the new size's floor makes new base weights, the objects' boost of the
    # line term (lines.OBJECT_BOOST) in them as a fresh call has it.
    options = {"lines": "auto", "floor": floor}
    editor = Retargeter(photo, size=(72, 128), **options)
    assert editor.result.lines.shape[0] > 0
    assert (editor.result.face_importance >= 0.5).any()  # boosted faces
    moved = [((64, 64), (50, 60))]
    # 120 x 128 has a floor of its own (0.019 against 0.005): new base weights.
    for size in ((120, 128), (72, 128)):
        updated = editor.update(moved, size=size)
        fresh = retarget(photo, size=size, points=moved, crop="none", **options)
        assert_same_as_fresh(updated, fresh)


@pytest.mark.parametrize("options", [{}, {"lines": "auto"}])
def test_draft_updates_solve_once_with_the_weights_the_last_update_ended_with(
        photo, monkeypatch, options):
    # With lines, also with the line term the last update ended with (the rounds measure
    # it again on each solution).
    size, handle = (72, 128), (64, 64)
    editor = Retargeter(photo, size=size, **options)
    assert editor.result.lines.shape[0] > 0 or not options
    exact = editor.update([(handle, (30, 70))])
    assert exact.diagnostics["stiffening_rounds"] > 0  # the weights were stiffened
    count = FactorisationCount(monkeypatch)
    # The same targets as a draft: the held stiffened factorisation, the same map.
    same = editor.update([(handle, (30, 70))], draft=True)
    assert same.diagnostics["draft"] and same.diagnostics["stiffening_rounds"] == 0
    np.testing.assert_array_equal(same.weights, exact.weights)
    np.testing.assert_allclose(same.deformed, exact.deformed, rtol=0, atol=1e-9)
    # Moved a little: still no factorisation, and the handle is met exactly.
    moved = editor.update([(handle, (32.5, 68.0))], draft=True)
    assert (count.new, count.refactor) == (0, 0)
    assert moved.diagnostics["factorisations"] == 0
    np.testing.assert_array_equal(moved.weights, exact.weights)
    assert image_of(moved, handle) == pytest.approx(32.5 + 68.0j, abs=1e-9)
    # Released: the exact update replays the rounds and equals a fresh call.
    final = editor.update([(handle, (32.5, 68.0))])
    fresh = retarget(photo, size=size, points=[(handle, (32.5, 68.0))], crop="none",
                     **options)
    assert_same_as_fresh(final, fresh)
    with pytest.raises(ValueError, match="draft"):
        editor.update(draft="yes")


@pytest.mark.parametrize("protect", [False, True])
def test_update_to_a_new_size_uses_the_floor_of_that_size(photo, protect):
    # floor="auto" depends on the squeeze: after a size change the update equals a fresh
    # call at that size (the aspect slider's preview then matches the download).
    mask = np.zeros(photo.shape[:2], np.uint8)
    mask[20:60, 30:90] = 255
    options = {"protect_mask": mask} if protect else {}
    editor = Retargeter(photo, size=(120, 128), **options)
    moved = [((64, 64), (60, 60))]
    floors = set()
    for size in ((100, 128), (64, 128), (120, 128)):
        updated = editor.update(moved, size=size)
        fresh = retarget(photo, size=size, points=moved, crop="none", **options)
        assert updated.diagnostics["floor"] == fresh.diagnostics["floor"]
        floors.add(fresh.diagnostics["floor"])
        assert_same_as_fresh(updated, fresh)
    assert len(floors) == 3  # three squeezes, three floors


def test_a_singleton_channel_axis_is_kept_by_every_update():
    gray = data.camera()[::4, ::4]
    layered, flat = Retargeter(gray[..., None], size=(100, 128)), Retargeter(gray, size=(100, 128))
    assert layered.result.image.shape == (128, 100, 1)
    update = layered.update(size=(90, 128))
    assert update.image.shape == (128, 90, 1)
    np.testing.assert_array_equal(update.image[..., 0], flat.update(size=(90, 128)).image)
