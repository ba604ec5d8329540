"""Border sliding constraints (:func:`retarget.constraints.sliding_border`)."""

from __future__ import annotations

import numpy as np
import pytest

from retarget._lru import LockedLRU
from retarget.constraints import (
    BORDER_INTERVALS_PER_CHORD,
    combine_constraints,
    point_constraints,
    sliding_border,
    sliding_boundary,
    vertex_constraints,
)
from retarget.energy import conformal_energy_matrix, energy
from retarget.experiments import sample_vertex_field
from retarget.mesh import locate, regular_mesh
from retarget.pipeline import default_cell
from retarget.solve import ConformalSolver

WIDTH, HEIGHT = 130.0, 90.0
TARGET = (70.0, 90.0)


def weights_for(mesh, seed=3):
    """A strong, smooth importance contrast: a heavy blob left of centre."""
    centre = mesh.vertices[mesh.faces].mean(axis=1)
    blob = np.exp(-np.abs(centre - (50 + 45j)) ** 2 / (2 * 20.0**2))
    noise = np.random.default_rng(seed).uniform(0.9, 1.1, centre.size)
    return (0.05 + blob) * noise * mesh.inside_fraction


def border_points(mesh, samples=1500):
    t = np.linspace(0.0, 1.0, samples)
    w, h = mesh.width, mesh.height
    return [1j * h * t, w + 1j * h * t, w * t + 0j, w * t + 1j * h]


def border_deviation(mesh, deformed, width, height):
    left, right, top, bottom = (
        sample_vertex_field(mesh, deformed, side) for side in border_points(mesh)
    )
    return float(
        np.abs(
            np.concatenate(
                [left.real, right.real - width, top.imag, bottom.imag - height]
            )
        ).max()
    )


def solve(mesh, constraints, family="mean_value"):
    matrix = conformal_energy_matrix(mesh, family, weights_for(mesh))
    solver = ConformalSolver(matrix, constraints)
    return solver, solver.solve(), matrix


@pytest.mark.parametrize("family", ["mean_value", "wachspress"])
def test_border_points_land_exactly_on_the_target_lines(family):
    mesh = regular_mesh("hexagon", WIDTH, HEIGHT, 8.0)
    constraints = sliding_border(mesh, *TARGET, coordinates=family)
    _, deformed, _ = solve(mesh, constraints, family)
    points = np.concatenate([constraints.row_points, constraints.coordinate_points])
    axes = np.concatenate([constraints.row_axes, constraints.coordinate_axes])
    image = sample_vertex_field(mesh, deformed, points, family)
    along = np.where(axes == 0, image.real, image.imag)
    source = np.where(axes == 0, points.real, points.imag)
    lines = np.where(axes == 0, TARGET[0], TARGET[1]) * source / np.where(
        axes == 0, WIDTH, HEIGHT
    )
    # Every sample is on a side, at a corner prescribed in both coordinates.
    assert np.all((source == 0) | np.isclose(source, np.where(axes == 0, WIDTH, HEIGHT)))
    assert np.abs(along - lines).max() < 1e-9
    for corner in (0, WIDTH, 1j * HEIGHT, WIDTH + 1j * HEIGHT):
        assert set(axes[np.abs(points - corner) < 1e-12]) == {0, 1}
    # Every crossing of the border with a mesh edge is a sample.
    ends = mesh.vertices[np.stack([mesh.faces, np.roll(mesh.faces, -1, axis=1)], -1)]
    a, b = ends[..., 0].ravel(), ends[..., 1].ravel()
    crosses = (a.real < 0) & (b.real > 0)
    y = a.imag + (b.imag - a.imag) * (0 - a.real) / (b.real - a.real)
    y = y[crosses & (y > 0) & (y < HEIGHT)]
    left = points[(axes == 0) & (points.real == 0)].imag
    assert np.abs(y[:, None] - left[None, :]).min(axis=1).max() < 1e-9


def test_whole_border_stays_close_and_beats_vertex_sliding():
    mesh = regular_mesh("hexagon", WIDTH, HEIGHT, 8.0)
    _, border, _ = solve(mesh, sliding_border(mesh, *TARGET))
    _, vertex, _ = solve(mesh, sliding_boundary(mesh, *TARGET))
    # Measured 0.012 px (0.0015 edges) with 1500 points a side; the zig-zag: 3.5 px.
    assert border_deviation(mesh, border, *TARGET) < 0.005 * mesh.edge
    assert border_deviation(mesh, vertex, *TARGET) > 10 * border_deviation(
        mesh, border, *TARGET
    )


@pytest.mark.parametrize("kind", ["hexagon", "triangle", "square"])
def test_energy_is_at_most_the_stretch_itself(kind):
    # The stretch (x, y) -> (x W'/W, y H'/H) meets every border constraint: always above.
    # (Against stretched_boundary there is no such order: its feasible set is not nested
    # with this one, and it can spend the squeeze in the barely weighted overhang cells;
    # the comparison on photo weights is in tests/test_pipeline_boundary.py.)
    mesh = regular_mesh(kind, WIDTH, HEIGHT, 8.0)
    solver, deformed, _ = solve(mesh, sliding_border(mesh, *TARGET))
    weights = weights_for(mesh)
    assert solver.constrained_energy() == pytest.approx(
        energy(mesh, "mean_value", deformed, weights), rel=1e-9
    )
    z = mesh.vertices
    affine = TARGET[0] / WIDTH * z.real + 1j * TARGET[1] / HEIGHT * z.imag
    assert energy(mesh, "mean_value", deformed, weights) <= energy(
        mesh, "mean_value", affine, weights
    )


def test_linear_cells_are_exact_along_the_whole_border():
    # Triangles (affine in each cell): the crossings alone pin the border exactly.
    mesh = regular_mesh("triangle", WIDTH, HEIGHT, 9.0)
    _, deformed, _ = solve(mesh, sliding_border(mesh, *TARGET))
    assert border_deviation(mesh, deformed, *TARGET) < 1e-9


@pytest.mark.parametrize("kind", ["hexagon", "square"])
def test_fan_triangulated_cells_are_exact_along_the_whole_border(kind):
    # Triangulated coordinates are affine on each triangle of a face's fan: with the
    # crossings of the fan's diagonals the border is exact too (it bowed by up to 0.8 px
    # on photos before), once the crossings that close cycles are left out.
    mesh = regular_mesh(kind, WIDTH, HEIGHT, 9.0)
    border = sliding_border(mesh, *TARGET, coordinates="triangulated")
    _, deformed, _ = solve(mesh, border, "triangulated")
    left, right, top, bottom = (
        point_constraints(mesh, side, side, "triangulated").operator @ deformed
        for side in border_points(mesh))
    assert np.abs(np.concatenate([left.real, right.real - TARGET[0], top.imag,
                                  bottom.imag - TARGET[1]])).max() < 1e-9


@pytest.mark.parametrize(("width", "height"), [(372, 200), (333, 100), (36, 8)])
def test_fan_triangulated_border_rows_are_independent(width, height):
    # Thin fan triangles around a vertex just inside a side are all crossed by it, and
    # their crossings close cycles: these sizes had up to 18 dependent rows per axis (all
    # of them at every aspect: "the constrained system is singular").
    mesh = regular_mesh("hexagon", float(width), float(height), default_cell(width, height))
    border = sliding_border(mesh, 0.8 * width, float(height), "triangulated")
    for axis in (0, 1):
        vertices = border.coordinate_vertices[border.coordinate_axes == axis]
        unit = np.zeros((vertices.size, mesh.vertices.size))
        unit[np.arange(vertices.size), vertices] = 1.0
        rows = np.vstack([border.row_operator[border.row_axes == axis].toarray(), unit])
        assert np.linalg.matrix_rank(rows) == rows.shape[0]
    matrix = conformal_energy_matrix(mesh, "triangulated")
    ConformalSolver(matrix, border).solve()  # not singular


def test_square_mesh_fitting_exactly_reduces_to_vertex_sliding():
    mesh = regular_mesh("square", 120.0, 90.0, 10.0)  # 12 x 9 squares, vertices on the border
    border = sliding_border(mesh, 70.0, 90.0)
    assert border.row_axes.size == 0  # only plain coordinate constraints
    _, w_border, _ = solve(mesh, border)
    _, w_vertex, _ = solve(mesh, sliding_boundary(mesh, 70.0, 90.0))
    assert np.abs(w_border - w_vertex).max() < 1e-9


def test_samples_per_chord_stay_independent():
    mesh = regular_mesh("hexagon", WIDTH, HEIGHT, 8.0)
    dense = sliding_border(mesh, *TARGET, spacing=0.5)  # capped per face
    left = dense.row_axes == 0
    face = locate(mesh, dense.row_points[left])
    corner = np.isin(dense.row_points[left], [0, WIDTH, 1j * HEIGHT, WIDTH + 1j * HEIGHT])
    inside = (dense.row_operator[left].getnnz(axis=1) == mesh.sides) & ~corner
    assert np.bincount(face[inside]).max() == BORDER_INTERVALS_PER_CHORD - 1
    ConformalSolver(conformal_energy_matrix(mesh), dense).solve()  # not singular
    sparse = sliding_border(mesh, *TARGET, spacing=100.0)  # crossings and corners only
    assert len(sparse) < len(dense)


def test_re_solve_for_a_new_target_size_reuses_the_factorisation():
    mesh = regular_mesh("hexagon", WIDTH, HEIGHT, 8.0)
    solver, _, matrix = solve(mesh, sliding_border(mesh, *TARGET))
    other = sliding_border(mesh, 100.0, 60.0)
    again = solver.solve(coordinate_values=other.coordinate_values, row_values=other.row_values)
    fresh = ConformalSolver(matrix, other).solve()
    assert np.abs(again - fresh).max() < 1e-9 * np.abs(fresh).max()


def test_combines_with_point_constraints():
    mesh = regular_mesh("hexagon", WIDTH, HEIGHT, 8.0)
    centre = int(np.argmin(np.abs(mesh.vertices - (65 + 45j))))
    pinned = vertex_constraints(mesh, np.array([centre]), np.array([40 + 45j]))
    both = combine_constraints(sliding_border(mesh, *TARGET), pinned)
    assert len(both) == len(sliding_border(mesh, *TARGET)) + 1
    _, deformed, _ = solve(mesh, both)
    assert abs(deformed[centre] - (40 + 45j)) < 1e-9
    assert border_deviation(mesh, deformed, *TARGET) < 0.01 * mesh.edge


def test_validation_errors():
    mesh = regular_mesh("hexagon", WIDTH, HEIGHT, 8.0)
    with pytest.raises(ValueError, match="mesh"):
        sliding_border("mesh", 10.0, 10.0)
    with pytest.raises(ValueError, match="target_width"):
        sliding_border(mesh, 0.0, 10.0)
    with pytest.raises(ValueError, match="target_height"):
        sliding_border(mesh, 10.0, float("nan"))
    with pytest.raises(ValueError, match="coordinates"):
        sliding_border(mesh, 10.0, 10.0, coordinates="bilinear-ish")
    for spacing in (0.0, -1.0, float("inf"), True, "1"):
        with pytest.raises(ValueError, match="spacing"):
            sliding_border(mesh, 10.0, 10.0, spacing=spacing)
    solver = ConformalSolver(conformal_energy_matrix(mesh), sliding_border(mesh, 10.0, 10.0))
    with pytest.raises(ValueError, match="row_values"):
        solver.solve(row_values=np.zeros(3))


def test_reused_ordering_gives_the_same_solution(monkeypatch):
    """A second system of the same pattern reuses the first one's fill-reducing ordering."""
    import retarget.solve as solve_module

    monkeypatch.setattr(solve_module, "_ORDERINGS", LockedLRU(solve_module.ORDERING_CACHE_SIZE))
    mesh = regular_mesh("hexagon", WIDTH, HEIGHT, 9.0)
    constraints = sliding_border(mesh, *TARGET)
    # The SuperLU path's ordering cache (real problems default to LDL^T, test_solve.py).
    first = ConformalSolver(conformal_energy_matrix(mesh, "mean_value", weights_for(mesh)),
                            constraints, method="lu")
    assert first._core._order is None and len(solve_module._ORDERINGS) == 1
    matrix = conformal_energy_matrix(mesh, "mean_value", weights_for(mesh, seed=7))
    reused = ConformalSolver(matrix, constraints, method="lu")
    assert reused._core._order is not None  # other values, same pattern
    monkeypatch.setattr(solve_module, "_ORDERINGS", LockedLRU(solve_module.ORDERING_CACHE_SIZE))
    fresh = ConformalSolver(matrix, constraints, method="lu")
    assert fresh._core._order is None
    expected = fresh.solve()
    np.testing.assert_allclose(reused.solve(), expected, rtol=0,
                               atol=1e-9 * np.abs(expected).max())
    assert border_deviation(mesh, reused.solve(), *TARGET) < 0.01 * mesh.edge
    # Complex in-face point constraints are KKT rows as well; their basis functions (many
    # right-hand sides at once) go through the reused permutation too.
    from retarget.constraints import point_constraints

    centres = mesh.vertices[mesh.faces[[3, 30, 60]]].mean(axis=1)
    points = point_constraints(mesh, centres, centres * 1.1)
    matrix = conformal_energy_matrix(mesh, "mean_value", weights_for(mesh))
    monkeypatch.setattr(solve_module, "_ORDERINGS", LockedLRU(solve_module.ORDERING_CACHE_SIZE))
    fresh = ConformalSolver(matrix, points)
    reused = ConformalSolver(matrix, points)
    assert fresh._core._order is None and reused._core._order is not None
    np.testing.assert_allclose(reused.basis_functions(), fresh.basis_functions(), rtol=0,
                               atol=1e-9)
