"""Tests of constraints and the constrained conformal solve (retarget.constraints, .solve)."""

from __future__ import annotations

import numpy as np
import pytest

from retarget.constraints import (
    Constraints,
    combine_constraints,
    fixed_boundary,
    point_constraints,
    sliding_boundary,
    stretched_boundary,
    vertex_constraints,
)
from retarget.coordinates import regular_polygon
from retarget.element import conformal_matrix
from retarget.energy import conformal_energy_matrix, energy
from retarget.mesh import Mesh, boundary_sides, regular_mesh
from retarget.solve import ConformalSolver, solve_conformal

KINDS = ("triangle", "square", "hexagon")
FAMILY = "mean_value"


def mesh_of(kind: str):
    """About 50 vertices, zig-zag boundaries for triangles and hexagons."""
    return regular_mesh(kind, 60.0, 40.0, 10.0)


def interior_points(mesh, count: int, seed: int) -> np.ndarray:
    """Random points well inside the mesh's bounding box core."""
    rng = np.random.default_rng(seed)
    z = mesh.vertices
    lo, hi = z.real.min(), z.real.max()
    bottom, top = z.imag.min(), z.imag.max()
    x = rng.uniform(lo + 0.3 * (hi - lo), hi - 0.3 * (hi - lo), count)
    y = rng.uniform(bottom + 0.3 * (top - bottom), top - 0.3 * (top - bottom), count)
    return x + 1j * y


def drag_targets(points: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return points + 4 * (rng.normal(size=points.size) + 1j * rng.normal(size=points.size))


def relative_error(actual, expected) -> float:
    return float(np.max(np.abs(actual - expected)) / max(1.0, np.max(np.abs(expected))))


# ------------------------------------------------------------------- exact constraints


@pytest.mark.parametrize("kind", KINDS)
def test_vertex_and_in_face_constraints_are_met_exactly(kind):
    mesh = mesh_of(kind)
    matrix = conformal_energy_matrix(mesh, FAMILY)
    points = interior_points(mesh, 4, seed=1)
    vertex_ids = np.array([0, mesh.vertices.size - 1])
    constraints = combine_constraints(
        point_constraints(mesh, points, drag_targets(points, 2), FAMILY),
        vertex_constraints(mesh, vertex_ids, drag_targets(mesh.vertices[vertex_ids], 3)),
    )
    w = ConformalSolver(matrix, constraints).solve()
    assert relative_error(constraints.operator @ w, constraints.targets) < 1e-12


@pytest.mark.parametrize("kind", KINDS)
def test_solution_is_a_constrained_minimiser(kind):
    mesh = mesh_of(kind)
    matrix = conformal_energy_matrix(mesh, FAMILY)
    ids = np.array([3, 10, mesh.vertices.size - 5])
    constraints = vertex_constraints(mesh, ids, drag_targets(mesh.vertices[ids], 4))
    w = ConformalSolver(matrix, constraints).solve()
    free = np.setdiff1d(np.arange(mesh.vertices.size), ids)
    gradient = matrix @ w
    assert np.max(np.abs(gradient[free])) < 1e-10 * np.max(np.abs(gradient))
    base = energy(mesh, FAMILY, w)
    rng = np.random.default_rng(5)
    for step in (1e-3, 1e-1, 10.0):
        delta = np.zeros_like(w)
        delta[free] = step * (rng.normal(size=free.size) + 1j * rng.normal(size=free.size))
        assert energy(mesh, FAMILY, w + delta) >= base - 1e-12 * base


def test_in_face_solution_is_a_minimiser_on_the_constraint_set():
    mesh = mesh_of("hexagon")
    matrix = conformal_energy_matrix(mesh, FAMILY)
    points = interior_points(mesh, 3, seed=6)
    constraints = point_constraints(mesh, points, drag_targets(points, 7), FAMILY)
    w = ConformalSolver(matrix, constraints).solve()
    operator = constraints.operator.toarray()
    # Directions keeping every constraint: the null space of the operator.
    _, _, vh = np.linalg.svd(operator)
    null_space = vh[operator.shape[0] :].conj().T
    gradient = null_space.conj().T @ (matrix @ w)
    assert np.max(np.abs(gradient)) < 1e-10 * np.max(np.abs(matrix @ w))
    base = energy(mesh, FAMILY, w)
    rng = np.random.default_rng(8)
    for step in (1e-2, 1.0):
        coefficients = rng.normal(size=null_space.shape[1]) + 1j * rng.normal(
            size=null_space.shape[1]
        )
        assert energy(mesh, FAMILY, w + step * null_space @ coefficients) >= base


@pytest.mark.parametrize("kind", KINDS)
def test_similarity_targets_reproduce_the_similarity_with_zero_energy(kind):
    mesh = mesh_of(kind)
    matrix = conformal_energy_matrix(mesh, "triangulated")
    a, c = 0.7 - 1.3j, 5 + 2j
    points = interior_points(mesh, 3, seed=9)
    for constraints in (
        vertex_constraints(mesh, [1, 7], a * mesh.vertices[[1, 7]] + c),
        point_constraints(mesh, points, a * points + c, "triangulated"),
    ):
        solver = ConformalSolver(matrix, constraints)
        w = solver.solve()
        assert relative_error(w, a * mesh.vertices + c) < 1e-11
        scale = np.linalg.norm(w) ** 2
        assert abs(energy(mesh, "triangulated", w)) < 1e-12 * scale
        assert abs(solver.constrained_energy()) < 1e-11 * scale


# ------------------------------------------------------------------------- boundaries


@pytest.mark.parametrize("kind", KINDS)
def test_sliding_boundary_lands_on_the_target_lines_and_beats_fixed(kind):
    mesh = mesh_of(kind)
    matrix = conformal_energy_matrix(mesh, FAMILY)
    width, height = 0.6 * mesh.width, 1.1 * mesh.height
    sliding = sliding_boundary(mesh, width, height)
    w = ConformalSolver(matrix, sliding).solve()
    sides = boundary_sides(mesh)
    z, image = mesh.vertices[mesh.boundary], w[mesh.boundary]
    sx, sy = width / mesh.width, height / mesh.height
    horizontal = sides.left | sides.right
    vertical = sides.top | sides.bottom
    np.testing.assert_allclose(image.real[horizontal], sx * z.real[horizontal], atol=1e-10)
    np.testing.assert_allclose(image.imag[vertical], sy * z.imag[vertical], atol=1e-10)
    fixed = ConformalSolver(matrix, stretched_boundary(mesh, width, height)).solve()
    np.testing.assert_allclose(fixed[mesh.boundary], sx * z.real + 1j * sy * z.imag, atol=1e-10)
    # Uniform weights: never above the fixed boundary; on the square mesh (boundary on the
    # rectangle) and the triangle zig-zag the affine stretch itself is the minimiser.
    assert energy(mesh, FAMILY, w) <= energy(mesh, FAMILY, fixed) * (1 + 1e-12)
    if kind != "hexagon":
        assert energy(mesh, FAMILY, w) == pytest.approx(energy(mesh, FAMILY, fixed), rel=1e-9)
    # With an importance map the boundary slides and the energy drops below the fixed one.
    weights = np.random.default_rng(21).uniform(0.1, 10.0, mesh.faces.shape[0])
    weighted = conformal_energy_matrix(mesh, FAMILY, weights)
    w = ConformalSolver(weighted, sliding).solve()
    fixed = ConformalSolver(weighted, stretched_boundary(mesh, width, height)).solve()
    image = w[mesh.boundary]
    np.testing.assert_allclose(image.real[horizontal], sx * z.real[horizontal], atol=1e-10)
    np.testing.assert_allclose(image.imag[vertical], sy * z.imag[vertical], atol=1e-10)
    slide = np.abs(image.imag[horizontal & ~vertical] - sy * z.imag[horizontal & ~vertical])
    assert slide.max() > 1e-2
    assert energy(mesh, FAMILY, w, weights) < 0.95 * energy(mesh, FAMILY, fixed, weights)


def test_sliding_with_identity_stretch_is_the_identity():
    mesh = mesh_of("hexagon")
    matrix = conformal_energy_matrix(mesh, FAMILY)
    w = ConformalSolver(matrix, sliding_boundary(mesh, mesh.width, mesh.height)).solve()
    assert relative_error(w, mesh.vertices) < 1e-11


def test_real_form_agrees_with_the_complex_solve():
    """A redundant coordinate constraint forces the real 2V path; the answer must not move."""
    mesh = mesh_of("square")
    matrix = conformal_energy_matrix(mesh, FAMILY)
    points = interior_points(mesh, 3, seed=10)
    targets = drag_targets(points, 11)
    ids = np.array([0, 20])
    complex_constraints = combine_constraints(
        point_constraints(mesh, points, targets, FAMILY),
        vertex_constraints(mesh, ids, drag_targets(mesh.vertices[ids], 12)),
    )
    reference = ConformalSolver(matrix, complex_constraints).solve()
    vertex = 5
    redundant = Constraints(
        operator=complex_constraints.operator[:0],
        targets=np.zeros(0, complex),
        points=np.zeros(0, complex),
        coordinate_vertices=np.array([vertex]),
        coordinate_axes=np.array([1]),
        coordinate_values=np.array([reference[vertex].imag]),
        coordinate_points=mesh.vertices[[vertex]],
    )
    solver = ConformalSolver(matrix, combine_constraints(complex_constraints, redundant))
    assert not solver.is_complex
    assert relative_error(solver.solve(), reference) < 1e-10
    assert solver.constrained_energy() == pytest.approx(energy(mesh, FAMILY, reference))


# --------------------------------------------------------------- factorisation reuse


def test_re_solve_with_new_targets_equals_a_fresh_solve():
    mesh = mesh_of("hexagon")
    matrix = conformal_energy_matrix(mesh, FAMILY)
    points = interior_points(mesh, 4, seed=13)
    first = point_constraints(mesh, points, drag_targets(points, 14), FAMILY)
    solver = ConformalSolver(matrix, first)
    solver.solve()
    new_targets = drag_targets(points, 15)
    fresh = ConformalSolver(matrix, point_constraints(mesh, points, new_targets, FAMILY))
    assert relative_error(solver.solve(new_targets), fresh.solve()) < 1e-12
    # The sliding case re-solves with new coordinate values.
    sliding = sliding_boundary(mesh, mesh.width, mesh.height)
    slider = ConformalSolver(matrix, sliding)
    other = sliding_boundary(mesh, 0.5 * mesh.width, mesh.height)
    again = slider.solve(coordinate_values=other.coordinate_values)
    assert relative_error(again, ConformalSolver(matrix, other).solve()) < 1e-12


@pytest.mark.parametrize("in_face", [False, True])
def test_basis_functions_have_constant_and_linear_precision(in_face):
    mesh = mesh_of("hexagon")
    matrix = conformal_energy_matrix(mesh, FAMILY)
    if in_face:
        points = interior_points(mesh, 5, seed=16)
        constraints = point_constraints(mesh, points, drag_targets(points, 17), FAMILY)
    else:
        ids = np.array([0, 9, 30, 44, mesh.vertices.size - 1])
        constraints = vertex_constraints(mesh, ids, drag_targets(mesh.vertices[ids], 17))
    solver = ConformalSolver(matrix, constraints)
    basis = solver.basis_functions()
    assert basis.shape == (mesh.vertices.size, 5)
    assert np.max(np.abs(basis.sum(axis=1) - 1)) < 1e-10
    assert relative_error(basis @ constraints.points, mesh.vertices) < 1e-10
    assert relative_error(basis @ constraints.targets, solver.solve()) < 1e-10


@pytest.mark.parametrize("in_face", [False, True])
def test_schur_complement_energy_equals_energy_of_the_solution(in_face):
    mesh = mesh_of("triangle")
    matrix = conformal_energy_matrix(mesh, FAMILY, np.linspace(0.5, 2, mesh.faces.shape[0]))
    if in_face:
        points = interior_points(mesh, 4, seed=18)
        constraints = point_constraints(mesh, points, drag_targets(points, 19), FAMILY)
    else:
        ids = np.array([2, 7, 12, mesh.vertices.size - 1])
        constraints = vertex_constraints(mesh, ids, drag_targets(mesh.vertices[ids], 19))
    solver = ConformalSolver(matrix, constraints)
    schur = solver.schur_complement()
    assert np.max(np.abs(schur - schur.conj().T)) < 1e-10 * np.max(np.abs(schur))
    w = solver.solve()
    direct = np.vdot(w, matrix @ w).real
    assert solver.constrained_energy() == pytest.approx(direct, rel=1e-9)
    assert direct > 1.0  # a real deformation, not a trivial zero


def test_duplicates_with_equal_targets_are_merged():
    mesh = mesh_of("square")
    matrix = conformal_energy_matrix(mesh, FAMILY)
    ids = np.array([0, 17, 30])
    targets = drag_targets(mesh.vertices[ids], 20)
    single = vertex_constraints(mesh, ids, targets)
    doubled = combine_constraints(
        single, point_constraints(mesh, mesh.vertices[ids[:1]], targets[:1])
    )
    solver = ConformalSolver(matrix, doubled)
    assert relative_error(solver.solve(), ConformalSolver(matrix, single).solve()) < 1e-12
    basis = solver.basis_functions()
    assert np.max(np.abs(basis.sum(axis=1) - 1)) < 1e-10
    assert solver.constrained_energy() == pytest.approx(
        ConformalSolver(matrix, single).constrained_energy()
    )


# -------------------------------------------------------------- single polygon (Fig. 4/5)


@pytest.mark.parametrize("n", [4, 6])
@pytest.mark.parametrize("family", ["triangulated", "mean_value"])
def test_single_polygon_matches_a_dense_solve(n, family):
    polygon = 50 * regular_polygon(n) + (60 + 60j)
    mesh = Mesh(
        vertices=polygon,
        faces=np.arange(n)[None, :],
        boundary=np.arange(n),
        inside_fraction=np.ones(1),
        kind={4: "square", 6: "hexagon"}[n],
        edge=float(abs(polygon[1] - polygon[0])),
        width=120.0,
        height=120.0,
    )
    ids = np.array([0, 1, 3]) if n == 4 else np.array([0, 2, 3])
    targets = polygon[ids] + np.array([0, 20 - 10j, -15j])
    w = solve_conformal(mesh, vertex_constraints(mesh, ids, targets), family)
    element = conformal_matrix(n, family)
    free = np.setdiff1d(np.arange(n), ids)
    expected = -np.linalg.solve(element[np.ix_(free, free)], element[np.ix_(free, ids)] @ targets)
    assert relative_error(w[free], expected) < 1e-12
    assert relative_error(w[ids], targets) == 0.0


# -------------------------------------------------------------------------- validation


def test_validation_errors():
    mesh = mesh_of("hexagon")
    matrix = conformal_energy_matrix(mesh, FAMILY)
    centre = mesh.width / 2 + 1j * mesh.height / 2
    with pytest.raises(ValueError, match="empty"):
        ConformalSolver(matrix, vertex_constraints(mesh, np.array([], int), []))
    with pytest.raises(ValueError, match="two distinct points"):
        ConformalSolver(matrix, vertex_constraints(mesh, [4], [1j]))
    with pytest.raises(ValueError, match="two distinct points"):
        # The same point twice is still one point.
        ConformalSolver(matrix, vertex_constraints(mesh, [4, 4], [1j, 1j]))
    with pytest.raises(ValueError, match="equal targets"):
        ConformalSolver(matrix, vertex_constraints(mesh, [4, 4, 9], [1j, 2j, 0]))
    with pytest.raises(ValueError, match="points must lie inside"):
        point_constraints(mesh, [centre, -1000 + 0j], [0, 1])
    with pytest.raises(ValueError, match="vertices"):
        vertex_constraints(mesh, [mesh.vertices.size], [0])
    with pytest.raises(ValueError, match="targets"):
        vertex_constraints(mesh, [1, 2], [0])
    with pytest.raises(ValueError, match="shape"):
        ConformalSolver(matrix[:-1, :-1], vertex_constraints(mesh, [1, 2], [0, 1]))
    solver = ConformalSolver(matrix, vertex_constraints(mesh, [1, 2], [0, 1]))
    with pytest.raises(ValueError, match="targets"):
        solver.solve([0, 1, 2])
    with pytest.raises(ValueError, match="equal targets"):
        ConformalSolver(matrix, vertex_constraints(mesh, [1, 1, 5], [0, 0, 3])).solve([0, 1, 3])
    with pytest.raises(ValueError, match="target_width"):
        sliding_boundary(mesh, -1.0, 10.0)
    with pytest.raises(ValueError, match="basis functions"):
        ConformalSolver(matrix, sliding_boundary(mesh, 10.0, 10.0)).basis_functions()


def test_dependent_or_singular_constraints_are_reported():
    mesh = mesh_of("triangle")
    matrix = conformal_energy_matrix(mesh, FAMILY)
    face = mesh.faces[5]
    corners = mesh.vertices[face]
    # A point on an edge between two vertices that are constrained themselves.
    edge_point = (corners[0] + corners[1]) / 2
    dependent = combine_constraints(
        vertex_constraints(mesh, face[:2], corners[:2]),
        point_constraints(mesh, [edge_point], [edge_point + 1]),
    )
    with pytest.raises(ValueError, match="independent"):
        ConformalSolver(matrix, dependent)
    # Four points in one triangle: four rows on three vertices.
    centre = corners.mean()
    inside = centre + 0.3 * (corners - centre)
    four = np.concatenate([inside, [centre]])
    for _attempt in range(2):  # the second factorisation reuses the first one's ordering
        with pytest.raises(ValueError, match="singular"):
            ConformalSolver(matrix, point_constraints(mesh, four, four + 1j * np.arange(4)))
    # Sliding on one side only cannot pin the map.
    sliding = sliding_boundary(mesh, 10.0, 10.0)
    left = boundary_sides(mesh).left
    keep = np.isin(sliding.coordinate_vertices, mesh.boundary[left]) & (
        sliding.coordinate_axes == 0
    )
    one_side = Constraints(
        operator=sliding.operator,
        targets=sliding.targets,
        points=sliding.points,
        coordinate_vertices=sliding.coordinate_vertices[keep],
        coordinate_axes=sliding.coordinate_axes[keep],
        coordinate_values=sliding.coordinate_values[keep],
        coordinate_points=sliding.coordinate_points[keep],
    )
    with pytest.raises(ValueError, match="pin a similarity"):
        ConformalSolver(matrix, one_side)


def test_inputs_are_not_mutated_and_fixed_boundary_is_met():
    mesh = mesh_of("square")
    matrix = conformal_energy_matrix(mesh, FAMILY)
    targets = 1.5 * mesh.vertices[mesh.boundary] + 0.1j * mesh.vertices[mesh.boundary] ** 1.1
    kept = targets.copy()
    vertices_before = mesh.vertices.copy()
    constraints = fixed_boundary(mesh, targets)
    w = ConformalSolver(matrix, constraints).solve()
    assert np.array_equal(targets, kept) and np.array_equal(mesh.vertices, vertices_before)
    assert relative_error(w[mesh.boundary], targets) < 1e-12
    with pytest.raises(ValueError):
        constraints.targets[0] = 0  # read-only


# ------------------------------------------ LDL^T (CHOLMOD block) against SuperLU


def random_weights(mesh, seed: int) -> np.ndarray:
    """Face weights spread over two decades, as importance maps give them."""
    return 10.0 ** np.random.default_rng(seed).uniform(-2, 0, mesh.faces.shape[0])


def real_problems(kind: str):
    """Real-form constraint sets of every kind the LDL^T path takes."""
    from retarget.constraints import sliding_border

    mesh = mesh_of(kind)
    points = interior_points(mesh, 3, seed=20)
    # Interior vertices (the sliding constraints hold the boundary ones).
    vertex_ids = np.argsort(np.abs(mesh.vertices - (mesh.width + 1j * mesh.height) / 2))[[0, 5]]
    in_face = point_constraints(mesh, points, drag_targets(points, 21), FAMILY)
    at_vertices = vertex_constraints(mesh, vertex_ids, drag_targets(mesh.vertices[vertex_ids], 22))
    sliding = sliding_boundary(mesh, 0.6 * mesh.width, mesh.height)
    return mesh, {
        "sliding vertices": sliding,  # coordinates only: Q_ff positive definite, no rows
        "sliding border": sliding_border(mesh, 0.6 * mesh.width, 1.2 * mesh.height, FAMILY),
        "border and points": combine_constraints(
            sliding_border(mesh, 0.6 * mesh.width, mesh.height, FAMILY), in_face),
        "vertices and points": combine_constraints(sliding, at_vertices, in_face),
    }


@pytest.mark.parametrize("kind", KINDS)
def test_ldl_gives_the_superlu_solution(kind):
    mesh, problems = real_problems(kind)
    for seed in (30, 31):
        matrix = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, seed))
        for name, constraints in problems.items():
            ldl = ConformalSolver(matrix, constraints)
            lu = ConformalSolver(matrix, constraints, method="lu")
            assert (ldl.method, lu.method) == ("ldl", "lu"), name
            expected = lu.solve()
            assert relative_error(ldl.solve(), expected) < 1e-9, name
            if constraints.row_axes.size:  # the border rows hold exactly
                axis_values = np.where(
                    constraints.row_axes == 0,
                    (constraints.row_operator @ ldl.solve().real),
                    (constraints.row_operator @ ldl.solve().imag),
                )
                assert np.abs(axis_values - constraints.row_values).max() < 1e-9, name
            assert ldl.constrained_energy() == pytest.approx(lu.constrained_energy(), rel=1e-9)



@pytest.mark.parametrize("kind", KINDS)
def test_ldl_pivots_the_multipliers_first_and_solves_the_regularised_kkt(kind, monkeypatch):
    """The factorisation is an LDL^T of K = [[H, G^T], [G, -delta I]] with the multipliers
    pivoted first: its solve (before refinement) is K^-1 b, whatever the Cholesky's
    ordering, and K has V positive and L negative eigenvalues, as the Cholesky's success
    says. The identity is checked at delta = 1e-4 |Q|, where K is conditioned well enough
    for a dense solve to be the reference (at 1e-10 both solves carry errors of
    kappa * eps, 1e-7 apart); it holds for every delta."""
    import retarget.solve as solve_module
    from retarget.solve import _QuasiDefiniteLDL

    mesh, problems = real_problems(kind)
    matrix = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 32))
    constraints = problems["border and points"]
    solver = ConformalSolver(matrix, constraints)
    assert solver.method == "ldl"
    # Refinement against the unregularised system removes delta: SuperLU's solution.
    expected = ConformalSolver(matrix, constraints, method="lu").solve()
    assert relative_error(solver.solve(), expected) < 1e-9
    core = solver._core
    assert core.g_f.shape[0] > 0
    monkeypatch.setattr(solve_module, "LDL_REGULARISATION", 1e-4)
    factor = _QuasiDefiniteLDL(core.q_ff, core.g_f, probe=False)
    q, g = core.q_ff.toarray(), core.g_f.toarray()
    h = q + factor._rho * g.T @ g
    kkt = np.block([[h, g.T], [g, -factor._delta * np.eye(g.shape[0])]])
    rhs = np.random.default_rng(33).standard_normal(kkt.shape[0])
    assert relative_error(factor._regularised_solve(rhs), np.linalg.solve(kkt, rhs)) < 1e-10
    eigenvalues = np.linalg.eigvalsh(kkt)
    assert (eigenvalues > 0).sum() == q.shape[0] and (eigenvalues < 0).sum() == g.shape[0]

def test_refactor_with_new_weights_equals_a_fresh_factorisation():
    mesh, problems = real_problems("hexagon")
    first = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 40))
    second = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 41))
    for name, constraints in problems.items():
        for method in ("ldl", "lu"):
            solver = ConformalSolver(first, constraints, method=method)
            before = solver.solve()
            solver.refactor(second)
            fresh = ConformalSolver(second, constraints, method=method).solve()
            assert relative_error(solver.solve(), fresh) < 1e-12, (name, method)
            assert relative_error(before, fresh) > 1e-3  # the weights did change the map
            unprobed = ConformalSolver(first, constraints, method=method)
            unprobed.refactor(second, probe=False)  # a positive reweighting: no probe
            assert relative_error(unprobed.solve(), fresh) < 1e-12, (name, method)
            assert solver.constrained_energy() == pytest.approx(energy(mesh, FAMILY, fresh,
                                                                       random_weights(mesh, 41)))
    # Complex problems refactorise too (SuperLU afresh), and so does a changed pattern.
    points = interior_points(mesh, 4, seed=42)
    constraints = point_constraints(mesh, points, drag_targets(points, 43), FAMILY)
    solver = ConformalSolver(first, constraints)
    solver.refactor(second)
    assert relative_error(solver.solve(), ConformalSolver(second, constraints).solve()) < 1e-12
    sliding = problems["sliding border"]
    solver = ConformalSolver(first, sliding)
    pruned = first.tolil()
    pruned[0, 1] = pruned[1, 0] = 0.0  # other pattern: a fresh symbolic factorisation
    pruned = pruned.tocsr()
    pruned.eliminate_zeros()
    solver.refactor(pruned)
    assert relative_error(solver.solve(), ConformalSolver(pruned, sliding, method="lu").solve()
                          ) < 1e-9


def test_only_the_probe_catches_tiny_positive_weights():
    # Weights of 1e-300 are positive but beyond any spread a caller of probe=False
    # vouches for: only the probe reports them.
    square = mesh_of("square")
    constraints = sliding_boundary(square, 30.0, 40.0)
    right = square.vertices[square.faces].mean(axis=1).real > 0.5 * square.width
    tiny = conformal_energy_matrix(square, FAMILY, np.where(right, 1e-300, 1.0))
    for method in ("ldl", "lu"):
        solver = ConformalSolver(conformal_energy_matrix(square, FAMILY), constraints,
                                 method=method)
        solver.refactor(tiny, probe=False)  # not caught: the caller vouched for it
        with pytest.raises(ValueError, match="singular"):
            solver.refactor(tiny)


def singular_real_problems():
    """Real problems that pass the similarity rank test yet have a singular KKT system."""
    from retarget.constraints import sliding_border

    mesh = regular_mesh("hexagon", 60.0, 40.0, 10.0)
    count = mesh.vertices.size
    border = sliding_border(mesh, 40.0, 40.0, FAMILY)
    # Seven rows on the x of one inner hexagon's six vertices: dependent.
    face = np.argmin(np.abs(mesh.vertices[mesh.faces].mean(axis=1) - (30 + 20j)))
    corners = mesh.vertices[mesh.faces[face]]
    centre = corners.mean()
    seven = centre + 0.5 * (corners.mean() - centre) + 0.4 * (corners - centre)
    seven = np.concatenate([seven, [centre]])
    located = point_constraints(mesh, seven, seven, FAMILY)
    dependent = combine_constraints(border, Constraints(
        operator=border.operator, targets=border.targets, points=border.points,
        coordinate_vertices=border.coordinate_vertices[:0],
        coordinate_axes=border.coordinate_axes[:0],
        coordinate_values=border.coordinate_values[:0],
        coordinate_points=border.coordinate_points[:0],
        row_operator=located.operator.real, row_axes=np.zeros(7, np.intp),
        row_values=seven.real * 40.0 / 60.0, row_points=seven,
    ))
    matrix = conformal_energy_matrix(mesh, FAMILY)
    # Two copies of the mesh, constraints on the first only: the second is not pinned.
    import scipy.sparse as sp

    doubled = sp.block_diag([matrix, matrix], format="csr")
    sliding = sliding_boundary(mesh, 40.0, 40.0)
    unpinned = Constraints(
        operator=sp.csr_matrix((0, 2 * count), dtype=complex), targets=sliding.targets,
        points=sliding.points, coordinate_vertices=sliding.coordinate_vertices,
        coordinate_axes=sliding.coordinate_axes, coordinate_values=sliding.coordinate_values,
        coordinate_points=sliding.coordinate_points,
    )
    second_border = sp.hstack([sp.csr_matrix((border.row_axes.size, count)),
                               border.row_operator], format="csr")
    unpinned_rows = Constraints(
        operator=sp.csr_matrix((0, 2 * count), dtype=complex), targets=border.targets,
        points=border.points, coordinate_vertices=border.coordinate_vertices,
        coordinate_axes=border.coordinate_axes, coordinate_values=border.coordinate_values,
        coordinate_points=border.coordinate_points, row_operator=sp.hstack(
            [border.row_operator, sp.csr_matrix((border.row_axes.size, count))], format="csr"),
        row_axes=border.row_axes, row_values=border.row_values, row_points=border.row_points,
    )
    assert second_border.shape == unpinned_rows.row_operator.shape
    return {
        "dependent rows": (matrix, dependent),
        "unpinned part, coordinates": (doubled, unpinned),
        "unpinned part, rows": (doubled, unpinned_rows),
    }


@pytest.mark.parametrize("name", ["dependent rows", "unpinned part, coordinates",
                                  "unpinned part, rows"])
def test_ldl_reports_the_singular_systems_superlu_reports(name):
    matrix, constraints = singular_real_problems()[name]
    for method in ("lu", "ldl"):
        with pytest.raises(ValueError, match="singular"):
            ConformalSolver(matrix, constraints, method=method)
    # Their regular neighbours solve: the singularity is the constraints', not the path's.
    if name == "dependent rows":
        fewer = Constraints(
            operator=constraints.operator, targets=constraints.targets,
            points=constraints.points, coordinate_vertices=constraints.coordinate_vertices,
            coordinate_axes=constraints.coordinate_axes,
            coordinate_values=constraints.coordinate_values,
            coordinate_points=constraints.coordinate_points,
            row_operator=constraints.row_operator[:-2], row_axes=constraints.row_axes[:-2],
            row_values=constraints.row_values[:-2], row_points=constraints.row_points[:-2],
        )
        w = ConformalSolver(matrix, fewer).solve()
        assert relative_error(w, ConformalSolver(matrix, fewer, method="lu").solve()) < 1e-9


def test_method_is_checked():
    mesh = mesh_of("square")
    matrix = conformal_energy_matrix(mesh, FAMILY)
    points = interior_points(mesh, 2, seed=50)
    with pytest.raises(ValueError, match="method"):
        ConformalSolver(matrix, sliding_boundary(mesh, 30.0, 40.0), method="cholesky")
    with pytest.raises(ValueError, match="method 'ldl'"):
        ConformalSolver(matrix, point_constraints(mesh, points, points, FAMILY), method="ldl")


def test_a_collected_solver_hands_its_symbolic_analysis_to_the_next_of_its_pattern():
    import gc

    mesh, problems = real_problems("hexagon")
    constraints = problems["sliding border"]
    first = ConformalSolver(conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 60)),
                            constraints)
    analysis = first._core.factor._symbolic
    # While the first is alive, a second system of the same pattern gets its own analysis.
    matrix = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 61))
    alive = ConformalSolver(matrix, constraints)
    assert alive._core.factor._symbolic is not analysis
    del first
    gc.collect()
    reused = ConformalSolver(matrix, constraints)
    assert reused._core.factor._symbolic is analysis
    expected = ConformalSolver(matrix, constraints, method="lu").solve()
    assert relative_error(reused.solve(), expected) < 1e-9
    assert relative_error(alive.solve(), expected) < 1e-9
    # One refactorised onto another pattern goes back to the pool under that pattern.
    extra = symmetric_extra(mesh.vertices.size, 62)
    alive.refactor(matrix, extra=extra)
    moved = alive._core.factor._symbolic
    del alive
    gc.collect()
    assert ConformalSolver(matrix, constraints, extra=extra)._core.factor._symbolic is moved


@pytest.mark.parametrize("method", ["ldl", "lu"])
def test_a_singular_refactorisation_is_reported_and_not_solved_with(method):
    """Vanishing weights on the right half leave its inner vertices free."""
    mesh = mesh_of("square")
    constraints = sliding_boundary(mesh, 30.0, 40.0)
    solver = ConformalSolver(conformal_energy_matrix(mesh, FAMILY), constraints, method=method)
    right = mesh.vertices[mesh.faces].mean(axis=1).real > 0.5 * mesh.width
    # Weights of 1e-300 there (the energy wants them positive): the same pattern, so the
    # LDL^T path refactorises numerically, and a condition number beyond any limit.
    matrix = conformal_energy_matrix(mesh, FAMILY, np.where(right, 1e-300, 1.0))
    with pytest.raises(ValueError, match="singular"):
        solver.refactor(matrix)
    with pytest.raises(ValueError, match="refactorisation failed"):
        solver.solve()
    solver.refactor(conformal_energy_matrix(mesh, FAMILY))
    fresh = ConformalSolver(conformal_energy_matrix(mesh, FAMILY), constraints).solve()
    assert relative_error(solver.solve(), fresh) < 1e-12


@pytest.mark.parametrize("size", [(40.0, 3.0), (34.0, 4.0)])
def test_superlu_reports_a_singular_kkt_system_without_illegal_blas_calls(capfd, size):
    # A mesh hardly finer than its rectangle leaves the sliding border's rows dependent.
    # SuperLU's default panels then called BLAS with illegal arguments on the KKT system
    # (printed "On entry to DTRSV parameter number 6 had an illegal value"; it can corrupt
    # memory): it must report the system singular, and call nothing illegal.
    from retarget.constraints import sliding_border

    width, height = size
    mesh = regular_mesh("hexagon", width, height, 6.0)
    border = sliding_border(mesh, height * 16 / 9, height)
    weights = np.linspace(0.01, 1.0, mesh.faces.shape[0])
    with pytest.raises(ValueError, match="singular"):
        ConformalSolver(conformal_energy_matrix(mesh, FAMILY, weights), border, method="lu")
    captured = capfd.readouterr()
    assert "illegal value" not in captured.out + captured.err


def test_auto_falls_back_to_superlu_when_ldl_refinement_cannot_meet_the_residual(monkeypatch):
    # Without refinement steps a first LDL^T solve leaves 1e-9 to 1e-6 of relative
    # residual, over the 1e-8 the solver checks: "auto" must then solve by SuperLU (the
    # same solution), and "ldl", asked for by name, must report it.
    import retarget.solve as solve_module

    mesh, problems = real_problems("hexagon")
    matrix = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 70))
    constraints = problems["border and points"]
    expected = ConformalSolver(matrix, constraints, method="lu").solve()
    monkeypatch.setattr(solve_module, "REFINEMENT_STEPS", 0)
    monkeypatch.setattr(solve_module, "RESIDUAL_TOLERANCE", 1e-15)
    with pytest.raises(ValueError, match="ill-conditioned"):
        ConformalSolver(matrix, constraints, method="ldl")
    solver = ConformalSolver(matrix, constraints)
    assert solver.method == "lu" and solver._core.fell_back
    monkeypatch.setattr(solve_module, "RESIDUAL_TOLERANCE", 1e-8)
    assert relative_error(solver.solve(), expected) < 1e-9
    # Refactorising keeps SuperLU and stays exact.
    second = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 71))
    solver.refactor(second)
    fresh = ConformalSolver(second, constraints, method="lu").solve()
    assert solver.method == "lu" and relative_error(solver.solve(), fresh) < 1e-9


def test_auto_solves_what_ldl_alone_could_not_after_a_refactorisation(monkeypatch):
    import retarget.solve as solve_module

    mesh, problems = real_problems("hexagon")
    constraints = problems["border and points"]
    solver = ConformalSolver(conformal_energy_matrix(mesh, FAMILY), constraints)
    assert solver.method == "ldl"
    second = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 72))
    monkeypatch.setattr(solve_module, "REFINEMENT_STEPS", 0)
    monkeypatch.setattr(solve_module, "RESIDUAL_TOLERANCE", 1e-15)
    solver.refactor(second)
    assert solver.method == "lu"
    monkeypatch.setattr(solve_module, "RESIDUAL_TOLERANCE", 1e-8)
    expected = ConformalSolver(second, constraints, method="lu").solve()
    assert relative_error(solver.solve(), expected) < 1e-9


# ---------------------------------------------- refactorisations of one pattern


def symmetric_extra(count: int, seed: int):
    """A symmetric PSD term on [u; v] in COO order, with duplicates (not canonical)."""
    import scipy.sparse as sp

    rng = np.random.default_rng(seed)
    pairs = rng.integers(0, 2 * count, (40, 2))
    rows = sp.coo_matrix((np.r_[np.ones(40), -np.ones(40)],
                          (np.r_[np.arange(40), np.arange(40)], pairs.T.ravel())),
                         shape=(40, 2 * count))
    gram = (rows.T @ rows).tocoo()
    return sp.csr_matrix((np.r_[gram.data, gram.data] / 2, (np.r_[gram.row, gram.row],
                          np.r_[gram.col, gram.col])), shape=gram.shape)


def general_blocks(matrix, extra, solver):
    """Q_ff and Q_fa of a solver by the sparse operations (real form, sum, slicing)."""
    from retarget.solve import _real_form

    quadratic = matrix if solver.is_complex else _real_form(matrix, extra)
    quadratic = quadratic.toarray()
    free, fixed = solver._core.free, solver._core.fixed
    return quadratic[np.ix_(free, free)], quadratic[np.ix_(free, fixed)]


def test_reweighted_blocks_are_the_general_path_s_and_solve_alike():
    mesh, problems = real_problems("hexagon")
    points = interior_points(mesh, 4, seed=80)
    problems["points (complex)"] = point_constraints(mesh, points, drag_targets(points, 81),
                                                     FAMILY)
    first = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 82))
    second = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 83))
    extra = symmetric_extra(mesh.vertices.size, 84)
    extra_copy = extra.copy()
    for name, constraints in problems.items():
        for term in (None, extra) if not constraints.is_complex else (None,):
            solver = ConformalSolver(first, constraints, extra=term)
            solver.refactor(second)
            q_ff, q_fa = general_blocks(second, term, solver)
            core = solver._core
            assert core.q_ff.format == "csc" and core.q_ff.has_canonical_format
            np.testing.assert_array_equal(core.q_ff.toarray(), q_ff, err_msg=name)
            np.testing.assert_array_equal(core.q_fa.toarray(), q_fa, err_msg=name)
            fresh = ConformalSolver(second, constraints, extra=term, method="lu").solve()
            assert relative_error(solver.solve(), fresh) < 1e-9, name
            again = ConformalSolver(second, constraints, extra=term).solve()
            assert relative_error(solver.solve(), again) < 1e-12, name
    # The caller's extra (not canonical) was copied, not sorted or summed in place.
    for a, b in ((extra.data, extra_copy.data), (extra.indices, extra_copy.indices),
                 (extra.indptr, extra_copy.indptr)):
        np.testing.assert_array_equal(a, b)


def test_a_refactorisation_checks_and_does_not_keep_the_caller_s_matrix():
    mesh, problems = real_problems("hexagon")
    constraints = problems["border and points"]
    first = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 85))
    solver = ConformalSolver(first, constraints)
    second = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 86))
    expected = ConformalSolver(second, constraints).solve()
    # Same pattern, not Hermitian: the gathered check rejects it like the general one.
    skewed = second.copy()
    upper = np.flatnonzero(np.repeat(np.arange(skewed.shape[0]), np.diff(skewed.indptr))
                           < skewed.indices)
    skewed.data[upper[:3]] *= 1.5
    with pytest.raises(ValueError, match="Hermitian"):
        solver.refactor(skewed)
    solver.refactor(second)
    # The blocks are copies: changing the caller's matrix later changes no solution.
    second.data[:] = 0.0
    assert relative_error(solver.solve(), expected) < 1e-12


def test_a_pattern_without_mirrored_entries_takes_the_general_check():
    import scipy.sparse as sp

    mesh, problems = real_problems("square")
    constraints = problems["sliding border"]
    matrix = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 87))
    # One explicit zero above the diagonal without its mirror: Hermitian in value only.
    coo = matrix.tocoo()
    asymmetric = sp.coo_matrix((np.r_[coo.data, 0.0], (np.r_[coo.row, 0],
                                np.r_[coo.col, matrix.shape[0] - 1])), shape=matrix.shape).tocsr()
    asymmetric.sum_duplicates()
    assert asymmetric.nnz == matrix.nnz + 1
    solver = ConformalSolver(asymmetric, constraints)
    assert solver._blocks.mirror is None
    second = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 88))
    solver.refactor(second)
    assert relative_error(solver.solve(), ConformalSolver(second, constraints).solve()) < 1e-12


def test_a_singular_matrix_of_the_same_pattern_is_reported_without_the_probe():
    """Exact zeros on the right half's faces (the same pattern, stored zeros): its inner
    vertices are free, and the inertia test (CHOLMOD's failed Cholesky) reports it."""
    mesh = mesh_of("square")
    constraints = sliding_boundary(mesh, 30.0, 40.0)
    solver = ConformalSolver(conformal_energy_matrix(mesh, FAMILY), constraints)
    right = mesh.vertices[mesh.faces].mean(axis=1).real > 0.5 * mesh.width
    matrix = conformal_energy_matrix(mesh, FAMILY, np.where(right, 1e-300, 1.0))
    matrix.data[np.abs(matrix.data) < 1e-200] = 0.0
    assert solver._blocks.matches(matrix)
    with pytest.raises(ValueError, match="singular"):
        solver.refactor(matrix, probe=False)
    with pytest.raises(ValueError, match="refactorisation failed"):
        solver.solve()


def reweighted_extra(extra, seed: int):
    """``extra``'s pattern with other values, still symmetric PSD: each stored entry of
    a symmetric matrix scaled by ``s_i s_j``, s > 0 (a congruence by a diagonal)."""
    import scipy.sparse as sp

    coo = sp.coo_matrix(extra)
    scale = np.random.default_rng(seed).uniform(0.5, 2.0, extra.shape[0])
    return sp.csr_matrix((coo.data * scale[coo.row] * scale[coo.col], (coo.row, coo.col)),
                         shape=extra.shape)


def test_a_heavy_extra_term_does_not_read_as_ill_conditioned():
    # The condition probe with an extra term reads the unknowns' response against the
    # energy's scale; its norm took rho from |Q| with the term, so a term 1000 times heavier
    # read a condition 7,000 times larger (well-posed systems reported singular).
    mesh, problems = real_problems("hexagon")
    matrix = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 70))
    extra = symmetric_extra(mesh.vertices.size, 84)
    for name in ("sliding border", "border and points"):
        constraints = problems[name]
        light, heavy = (ConformalSolver(matrix, constraints, extra=scale * extra)
                        .condition_estimate for scale in (1.0, 1e3))
        alone = ConformalSolver(matrix, constraints).condition_estimate
        assert heavy < 30 * light and heavy < 30 * alone, name


def test_refactor_with_a_new_extra_term_equals_a_fresh_solver():
    """A new extra of the current one's pattern keeps the index maps and the symbolic
    analysis; one of another pattern, or None, makes them anew; all solve as a fresh
    solver with that term does."""
    mesh, problems = real_problems("hexagon")
    first = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 90))
    second = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 91))
    extra = symmetric_extra(mesh.vertices.size, 92)
    same_pattern = reweighted_extra(extra, 93)
    other_pattern = symmetric_extra(mesh.vertices.size, 94)
    for name in ("sliding border", "border and points"):
        constraints = problems[name]
        solver = ConformalSolver(first, constraints, extra=extra)
        blocks, symbolic = solver._blocks, solver._core.factor._symbolic
        solver.refactor(second, extra=same_pattern)
        assert solver._blocks is blocks and solver._core.factor._symbolic is symbolic, name
        fresh = ConformalSolver(second, constraints, extra=same_pattern).solve()
        assert relative_error(solver.solve(), fresh) < 1e-12, name
        assert relative_error(solver.solve(), ConformalSolver(
            second, constraints, extra=extra).solve()) > 1e-6, name  # the term changed
        solver.refactor(first)  # the default keeps the current term
        assert relative_error(solver.solve(), ConformalSolver(
            first, constraints, extra=same_pattern).solve()) < 1e-12, name
        for term in (other_pattern, None, extra):
            solver.refactor(second, extra=term)
            fresh = ConformalSolver(second, constraints, extra=term, method="lu").solve()
            assert relative_error(solver.solve(), fresh) < 1e-9, name


def test_refactor_refuses_a_bad_extra_term():
    mesh, problems = real_problems("hexagon")
    matrix = conformal_energy_matrix(mesh, FAMILY)
    solver = ConformalSolver(matrix, problems["sliding border"])
    size = 2 * mesh.vertices.size
    import scipy.sparse as sp

    with pytest.raises(ValueError, match="extra must have shape"):
        solver.refactor(matrix, extra=sp.identity(size + 1, format="csr"))
    asymmetric = sp.csr_matrix(([1.0], ([0], [1])), shape=(size, size))
    with pytest.raises(ValueError, match="extra must be symmetric"):
        solver.refactor(matrix, extra=asymmetric)
    points = interior_points(mesh, 3, seed=95)
    complex_solver = ConformalSolver(matrix, point_constraints(
        mesh, points, drag_targets(points, 96), FAMILY))
    with pytest.raises(ValueError, match="extra needs a real problem"):
        complex_solver.refactor(matrix, extra=sp.identity(size, format="csr"))


def test_refinement_converges_as_fast_with_a_line_term(monkeypatch):
    """The LDL^T's regularisation is relative to the energy, not to the energy plus a line
    term hundreds of times heavier: relative to the sum, refinement crawled (0.6 a step,
    6-10 steps on the photos of bench/lines.py at the default weight; 11 here, a small
    mesh at ten times it); relative to the energy it takes 1-2 steps, as without it."""
    from retarget.constraints import sliding_border
    from retarget.lines import DEFAULT_WEIGHT, BendRows
    from retarget.solve import _QuasiDefiniteLDL

    mesh = regular_mesh("hexagon", 60.0, 40.0, 8.0)
    constraints = sliding_border(mesh, 36.0, 40.0, FAMILY)
    matrix = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 97))
    w, h = mesh.width, mesh.height
    segments = np.array([[0.05 * w + 0.3j * h, 0.95 * w + 0.4j * h],
                         [0.2 * w + 0.1j * h, 0.3 * w + 0.9j * h]])
    vector = segments[:, 1] - segments[:, 0]
    extra = BendRows(mesh, segments, FAMILY, 10 * DEFAULT_WEIGHT).matrix(
        0.6 * vector.real + 1j * vector.imag)
    assert abs(extra).max() > 1000 * abs(matrix).max()  # a heavy term
    calls = []
    original = _QuasiDefiniteLDL._regularised_solve

    def counting(self, rhs):
        calls.append(1)
        return original(self, rhs)

    monkeypatch.setattr(_QuasiDefiniteLDL, "_regularised_solve", counting)
    for term in (None, extra):
        solver = ConformalSolver(matrix, constraints, extra=term, probe=False)
        assert solver.method == "ldl"
        calls.clear()
        solution = solver.solve()
        assert len(calls) <= 3, (term is not None, len(calls))
        # Both solutions carry up to kappa * eps of error: the term makes the KKT matrix's
        # condition number 5e9 (1e5 without it).
        q, g = solver._core.q_ff.toarray(), solver._core.g_f.toarray()
        kappa = np.linalg.cond(np.block([[q, g.T], [g, np.zeros((g.shape[0],) * 2)]]))
        expected = ConformalSolver(matrix, constraints, extra=term, method="lu").solve()
        assert relative_error(solution, expected) < max(1e-9, kappa * np.finfo(float).eps)


@pytest.mark.parametrize("stalls", [1, 2, 3])
def test_a_stalled_refinement_tightens_the_regularisation_before_giving_ldl_up(
        monkeypatch, stalls):
    """When refinement stalls (as the fold-over rounds made it on a line term's photo at
    3:1, converging by 0.7-0.9 a step: tests/test_pipeline_lines.py has that call), delta
    is made LDL_TIGHTENING times smaller and P refactorised numerically, up to
    LDL_TIGHTENINGS times; the answer is the untightened one's. A stall beyond that
    gives LDL^T up for SuperLU, as before. The stall is simulated here: its numerical
    trigger needs the photo's system."""
    from retarget.constraints import sliding_border
    from retarget.solve import LDL_TIGHTENING, LDL_TIGHTENINGS, _InaccurateLDL, _QuasiDefiniteLDL

    mesh = regular_mesh("hexagon", 60.0, 40.0, 8.0)
    constraints = sliding_border(mesh, 36.0, 40.0, FAMILY)
    matrix = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 97))
    expected = ConformalSolver(matrix, constraints, probe=False).solve()
    original = _QuasiDefiniteLDL._refined_solve
    deltas = []

    def stalling(self, rhs, points_to_rounding):
        deltas.append(self._delta)
        if len(deltas) <= stalls:
            raise _InaccurateLDL("refinement stalled")
        return original(self, rhs, points_to_rounding)

    monkeypatch.setattr(_QuasiDefiniteLDL, "_refined_solve", stalling)
    solver = ConformalSolver(matrix, constraints, probe=False)
    solution = solver.solve()
    assert relative_error(solution, expected) < 1e-9
    if stalls <= LDL_TIGHTENINGS:
        assert solver.method == "ldl"
        assert deltas == pytest.approx(
            [deltas[0] / LDL_TIGHTENING**k for k in range(stalls + 1)], rel=1e-12)
    else:
        assert solver.method == "lu"  # the last stall gave LDL^T up for SuperLU


def test_the_probe_sees_through_a_heavy_line_term():
    """With an extra term the condition probe reads the unknowns against the energy's
    scale: a term 1e4 times the energy's weight (a line through the mesh) is well posed
    and solves as SuperLU does; vanishing weights on faces the term does not reach are
    still a vanishing pivot."""
    from retarget.constraints import sliding_border
    from retarget.lines import MAX_WEIGHT, BendRows

    mesh = regular_mesh("hexagon", 60.0, 40.0, 8.0)
    constraints = sliding_border(mesh, 36.0, 40.0, FAMILY)
    w, h = mesh.width, mesh.height
    segments = np.array([[0.05 * w + 0.3j * h, 0.45 * w + 0.2j * h],
                         [0.1 * w + 0.1j * h, 0.3 * w + 0.9j * h]])
    vector = segments[:, 1] - segments[:, 0]
    extra = BendRows(mesh, segments, FAMILY, MAX_WEIGHT).matrix(
        0.6 * vector.real + 1j * vector.imag)
    matrix = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 99))
    solver = ConformalSolver(matrix, constraints, extra=extra)
    assert solver.method == "ldl"
    q, g = solver._core.q_ff.toarray(), solver._core.g_f.toarray()
    kappa = np.linalg.cond(np.block([[q, g.T], [g, np.zeros((g.shape[0],) * 2)]]))
    expected = ConformalSolver(matrix, constraints, extra=extra, method="lu").solve()
    assert relative_error(solver.solve(), expected) < max(1e-9, kappa * np.finfo(float).eps)
    # The segments stay in the left half: vanishing weights on the right half leave its
    # inner vertices free, whatever the term does on the left.
    right = mesh.vertices[mesh.faces].mean(axis=1).real > 0.55 * mesh.width
    singular = conformal_energy_matrix(mesh, FAMILY, np.where(right, 1e-300, 1.0))
    with pytest.raises(ValueError, match="singular"):
        solver.refactor(singular)
    with pytest.raises(ValueError, match="singular"):
        ConformalSolver(singular, constraints, extra=extra)


def test_the_symbolic_pattern_holds_q_and_the_gram_matrix_on_both_paths():
    """P's lower triangle assembled from the slots equals tril(Q + c G^T G): with G^T G
    inside Q's pattern (every row within one face, the bisection path) and with a row
    coupling far vertices (outside it, the sorting path)."""
    import scipy.sparse as sp

    from retarget.solve import _Symbolic

    mesh, problems = real_problems("hexagon")
    solver = ConformalSolver(conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 60)),
                             problems["border and points"])
    q_ff, g_f = solver._core.q_ff, solver._core.g_f
    n = q_ff.shape[0]
    far = sp.csr_matrix(([1.0, -1.0], ([0, 0], [0, n - 1])), shape=(1, n))
    for rows, within in ((g_f, True), (sp.vstack([g_f, far]).tocsr(), False)):
        gram = (rows.T @ rows).tocsc()
        symbolic = _Symbolic(b"test")
        symbolic.assemble(q_ff, gram)
        assert (symbolic.entries == sp.tril(q_ff).nnz) == within
        values = np.bincount(symbolic.slot, weights=np.concatenate([
            q_ff.data[symbolic.q_lower], 3.0 * gram.data[symbolic.gram_lower]]),
            minlength=symbolic.entries)
        indptr, indices, _ = symbolic.matrix.CCS
        assembled = sp.csc_matrix((values, np.asarray(indices).ravel(),
                                   np.asarray(indptr).ravel()), shape=(n, n))
        expected = sp.tril(q_ff + 3.0 * gram)
        assert abs(assembled - expected).max() <= 1e-14 * abs(expected).max()


def test_solvers_of_one_pattern_share_their_index_maps_and_still_check(monkeypatch):
    from retarget import solve
    from retarget._lru import LockedLRU

    mesh, problems = real_problems("hexagon")
    constraints = problems["border and points"]
    first = ConformalSolver(conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 90)),
                            constraints)
    matrix = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 91))
    shared = ConformalSolver(matrix, constraints)
    assert shared._blocks is first._blocks
    monkeypatch.setattr(solve, "_BLOCKS", LockedLRU(solve.ORDERING_CACHE_SIZE))
    own = ConformalSolver(matrix, constraints)
    assert own._blocks is not first._blocks
    np.testing.assert_array_equal(shared.solve(), own.solve())
    # Same pattern, not Hermitian: the constructor's gathered check refuses it.
    skewed = matrix.copy()
    upper = np.flatnonzero(np.repeat(np.arange(skewed.shape[0]), np.diff(skewed.indptr))
                           < skewed.indices)
    skewed.data[upper[:3]] *= 1.5
    with pytest.raises(ValueError, match="Hermitian"):
        ConformalSolver(skewed, constraints)
    # Other fixed unknowns, or an extra term (whose values a refactorisation changes in
    # the maps), get maps of their own.
    other = ConformalSolver(matrix, problems["vertices and points"])
    assert other._blocks is not own._blocks
    extra = symmetric_extra(mesh.vertices.shape[0], 92)
    with_extra = ConformalSolver(matrix, constraints, extra=extra)
    again = ConformalSolver(matrix, constraints, extra=extra)
    assert with_extra._blocks is not again._blocks and with_extra._blocks is not own._blocks


@pytest.mark.parametrize("method", ["ldl", "lu"])
def test_the_condition_estimate_grows_with_the_weights_spread(method):
    square = mesh_of("square")
    constraints = sliding_boundary(square, 30.0, 40.0)
    right = square.vertices[square.faces].mean(axis=1).real > 0.5 * square.width
    estimates = []
    for light in (1.0, 1e-3, 1e-6):
        matrix = conformal_energy_matrix(square, FAMILY, np.where(right, light, 1.0))
        solver = ConformalSolver(matrix, constraints, method=method)
        estimates.append(solver.condition_estimate)
        solver.refactor(matrix, probe=False)
        assert solver.condition_estimate is None
    assert estimates[0] >= 1.0
    # A lower bound of the condition number, which grows at least ~ the spread here.
    assert estimates[1] > 100 * estimates[0] and estimates[2] > 100 * estimates[1]
    unprobed = ConformalSolver(conformal_energy_matrix(square, FAMILY), constraints,
                               method=method, probe=False)
    assert unprobed.condition_estimate is None


@pytest.mark.parametrize("fmt", ["csr", "csc", "coo"])
def test_row_sum_norm_is_the_largest_absolute_row_sum(fmt):
    import scipy.sparse as sp

    from retarget.solve import _row_sum_norm

    rng = np.random.default_rng(7)
    dense = rng.normal(size=(9, 6)) * (rng.random((9, 6)) < 0.4)
    dense[3] = 0.0  # an empty row, and an empty column
    dense[:, 2] = 0.0
    matrix = sp.csr_matrix(dense).asformat(fmt)
    assert _row_sum_norm(matrix) == pytest.approx(np.abs(dense).sum(axis=1).max(), rel=1e-15)
    # A symmetric CSC matrix's columns are its rows.
    square = dense[:6] + dense[:6].T
    symmetric = sp.csc_matrix(square)
    assert _row_sum_norm(symmetric, symmetric=True) == pytest.approx(
        np.abs(square).sum(axis=1).max(), rel=1e-15)
    assert _row_sum_norm(sp.csr_matrix((4, 5))) == 0.0


def test_refactor_refuses_an_asymmetric_extra_of_the_known_pattern():
    """A refactorisation checks the symmetry of an extra term of the pattern its maps know
    by its mirror map, not a transpose: the same verdict, the same message."""
    import scipy.sparse as sp

    mesh, problems = real_problems("hexagon")
    matrix = conformal_energy_matrix(mesh, FAMILY, random_weights(mesh, 95))
    extra = symmetric_extra(mesh.vertices.size, 96)
    constraints = problems["sliding border"]
    solver = ConformalSolver(matrix, constraints, extra=extra)
    canonical = sp.csr_matrix(extra)
    canonical.sum_duplicates()
    off = np.flatnonzero(np.repeat(np.arange(canonical.shape[0]), np.diff(canonical.indptr))
                         != canonical.indices)[0]
    lopsided = canonical.copy()
    lopsided.data[off] *= 1.5  # one entry off the diagonal, its mirror left alone
    assert solver._blocks.extra_mirror(lopsided) is not None
    with pytest.raises(ValueError, match="extra must be symmetric"):
        solver.refactor(matrix, extra=lopsided)
    with pytest.raises(ValueError, match="extra must be symmetric"):
        ConformalSolver(matrix, constraints, extra=lopsided)
    solver.refactor(matrix, extra=reweighted_extra(extra, 97))  # symmetric: taken


@pytest.mark.parametrize("spread", [1.0, 1e2, 1e3, 1e4])
def test_points_are_met_to_rounding_under_a_heavy_term_and_stiffened_weights(spread):
    """An in-face point (a handle) is met to rounding on its own scale, not on the KKT
    matrix's, which a line term makes 1e5 and more: measured against that scale alone,
    refinement stopped with the point 5e-10 to 7e-8 px off at weight spreads of 1e2-1e4
    (fold-over rounds stiffen faces a thousandfold)."""
    from retarget.constraints import sliding_border
    from retarget.lines import MAX_WEIGHT, BendRows

    mesh = regular_mesh("hexagon", 60.0, 40.0, 8.0)
    w, h = mesh.width, mesh.height
    rng = np.random.default_rng(5)
    weights = np.exp(rng.uniform(0.0, np.log(spread), mesh.faces.shape[0]))
    matrix = conformal_energy_matrix(mesh, FAMILY, weights)
    segments = np.array([[0.05 * w + 0.3j * h, 0.95 * w + 0.4j * h],
                         [0.2 * w + 0.1j * h, 0.3 * w + 0.9j * h]])
    vector = segments[:, 1] - segments[:, 0]
    extra = BendRows(mesh, segments, FAMILY, MAX_WEIGHT).matrix(
        0.6 * vector.real + 1j * vector.imag)
    target = np.array([10.8 + 20.0j])
    handle = point_constraints(mesh, np.array([0.4 * w + 0.55j * h]), target, FAMILY)
    solver = ConformalSolver(matrix, combine_constraints(
        sliding_border(mesh, 36.0, 40.0, FAMILY), handle), extra=extra)
    assert solver.method == "ldl"
    solution = solver.solve()
    scale = np.abs(solution).max() + np.abs(target).max()
    assert np.abs(handle.operator @ solution - target).max() <= 1e-12 * scale
