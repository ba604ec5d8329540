"""retarget() to the input's own size: the identity map, returned without solve or render."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import skimage.data

from retarget.constraints import sliding_border, stretched_boundary
from retarget.energy import conformal_energy_matrix, energy
from retarget.pipeline import retarget
from retarget.render import render
from retarget.solve import ConformalSolver


@pytest.fixture(scope="module")
def photo() -> np.ndarray:
    return skimage.data.chelsea()[::3, ::3].copy()  # (101, 151, 3) uint8


@pytest.mark.parametrize("boundary", ["sliding", "fixed"])
def test_own_aspect_returns_a_copy_and_says_so(photo, boundary):
    rows, cols = photo.shape[:2]
    result = retarget(photo, aspect=f"{cols}:{rows}", boundary=boundary)
    assert result.diagnostics["shortcut"] == "identity"
    np.testing.assert_array_equal(result.image, photo)
    assert not np.shares_memory(result.image, photo)
    np.testing.assert_array_equal(result.deformed, result.mesh.vertices)
    assert not np.shares_memory(result.deformed, result.mesh.vertices)
    assert result.energy == 0.0
    assert set(result.timings) == {"importance", "mesh", "solve", "render", "total"}
    assert result.diagnostics["flipped_faces"] == result.diagnostics["not_converged"] == 0
    # What the skipped stages would have given: the constrained minimiser of the energy
    # with these weights is the identity, and rendering the identity gives the image.
    grid, weights = result.mesh, result.weights
    constraints = (sliding_border(grid, cols, rows, "mean_value") if boundary == "sliding"
                   else stretched_boundary(grid, cols, rows))
    matrix = conformal_energy_matrix(grid, "mean_value", weights)
    solved = ConformalSolver(matrix, constraints).solve()
    np.testing.assert_allclose(solved, grid.vertices, atol=1e-6 * max(rows, cols))
    assert energy(grid, "mean_value", grid.vertices, weights) == pytest.approx(
        0, abs=1e-9 * weights.sum())
    half = 0.5 + 0.5j  # area -> pixel-centre coordinates, as the pipeline renders
    centred = dataclasses.replace(grid, vertices=grid.vertices - half)
    np.testing.assert_array_equal(
        render(photo, centred, grid.vertices - half, (rows, cols)).image, photo)


def test_the_importance_mesh_and_weights_are_those_of_a_full_run(photo):
    rows, cols = photo.shape[:2]
    # The same floor for both (floor="auto" lowers it as soon as the proportions change).
    same = retarget(photo, size=(cols, rows), floor=0.02)
    full = retarget(photo, size=(cols - 1, rows), floor=0.02)  # solved and rendered
    assert "shortcut" not in full.diagnostics and full.energy > 0
    assert full.diagnostics["stiffening_rounds"] == 0  # so its weights are the first ones
    np.testing.assert_array_equal(same.importance, full.importance)
    np.testing.assert_array_equal(same.mesh.vertices, full.mesh.vertices)
    np.testing.assert_array_equal(same.weights, full.weights)
    assert {k: v for k, v in same.diagnostics.items() if k != "shortcut"}.keys() == (
        full.diagnostics.keys())


def test_gray_with_a_channel_axis_keeps_it_as_the_full_pipeline_does(photo):
    column = photo[..., :1]
    same = retarget(column, size=(column.shape[1], column.shape[0]))
    full = retarget(column, size=(column.shape[1] - 1, column.shape[0]))
    assert same.image.shape == column.shape
    assert full.image.shape == (column.shape[0], column.shape[1] - 1, 1)


@pytest.mark.parametrize(
    ("option", "message"),
    [
        ({"importance": "sift"}, "method"),
        ({"interpolation": "lanczos"}, "interpolation"),
        ({"accuracy": "medium"}, "accuracy"),
        ({"floor": 0.0}, "floor"),
        ({"importance_map": np.full((8, 8), np.nan)}, "user_map"),
        ({"threads": 0}, "threads"),
    ],
)
def test_options_are_still_checked(photo, option, message):
    rows, cols = photo.shape[:2]
    with pytest.raises(ValueError, match=message):
        retarget(photo, size=(cols, rows), **option)
