"""Tests of the global weighted conformal energy matrix (retarget.energy)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from retarget.coordinates import signed_area
from retarget.element import conformal_matrix
from retarget.energy import conformal_energy_matrix, energy, face_energies
from retarget.mesh import regular_mesh

KINDS = ("triangle", "square", "hexagon")
FAST_FAMILIES = ("triangulated", "mean_value", "wachspress", "laplace")


def small_mesh(kind: str, edge: float = 7.0):
    """About 25 vertices: small enough for dense eigenvalues."""
    return regular_mesh(kind, 28.0, 20.0, edge)


def random_weights(mesh, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.2, 5.0, mesh.faces.shape[0])


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("family", FAST_FAMILIES)
def test_matrix_is_hermitian_psd_with_similarity_null_space(kind, family):
    mesh = small_mesh(kind)
    for weights in (None, random_weights(mesh)):
        matrix = conformal_energy_matrix(mesh, family, weights)
        assert sp.issparse(matrix) and matrix.shape == (mesh.vertices.size,) * 2
        assert abs(matrix - matrix.conj().T).max() < 1e-13
        eigenvalues = np.linalg.eigvalsh(matrix.toarray())
        assert eigenvalues[0] >= -1e-10
        # Connected mesh: the null space is exactly {1, z}, nothing more.
        assert eigenvalues[2] > 1e-6 * eigenvalues[-1]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("family", FAST_FAMILIES)
def test_similarities_have_zero_energy(kind, family):
    mesh = small_mesh(kind)
    rng = np.random.default_rng(1)
    weights = random_weights(mesh)
    matrix = conformal_energy_matrix(mesh, family, weights)
    for _ in range(3):
        a, c = rng.normal(size=2) + 1j * rng.normal(size=2)
        w = a * mesh.vertices + c
        scale = np.linalg.norm(w) ** 2
        assert abs(np.vdot(w, matrix @ w)) <= 1e-12 * scale
        assert abs(energy(mesh, family, w, weights)) <= 1e-12 * scale


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("family", FAST_FAMILIES)
def test_affine_map_energy_is_twice_weighted_area_times_b_squared(kind, family):
    mesh = small_mesh(kind)
    rng = np.random.default_rng(2)
    area = signed_area(mesh.vertices[mesh.faces])
    for weights in (None, random_weights(mesh, 3)):
        face_weight = np.ones(area.size) if weights is None else weights
        a, b, c = rng.normal(size=3) + 1j * rng.normal(size=3)
        z = mesh.vertices
        w = a * z + b * np.conj(z) + c
        expected = 2 * abs(b) ** 2 * np.sum(face_weight * area)
        matrix = conformal_energy_matrix(mesh, family, weights)
        quadratic = np.vdot(w, matrix @ w)
        assert abs(quadratic.imag) <= 1e-10 * expected
        assert quadratic.real == pytest.approx(expected, rel=1e-9)
        assert energy(mesh, family, w, weights) == pytest.approx(expected, rel=1e-9)


def test_affine_energy_with_mls_on_hexagons():
    """One slower family, on the mesh kind where it matters most."""
    mesh = small_mesh("hexagon")
    z = mesh.vertices
    w = (1 + 0.5j) * z + 0.3j * np.conj(z)
    area = signed_area(mesh.vertices[mesh.faces]).sum()
    assert energy(mesh, "mls", w) == pytest.approx(2 * 0.09 * area, rel=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_assembly_matches_a_loop_over_faces(kind):
    mesh = small_mesh(kind)
    weights = random_weights(mesh, 4)
    element = conformal_matrix(mesh.sides, "mean_value")
    reference = np.zeros((mesh.vertices.size,) * 2, dtype=complex)
    for face, weight in zip(mesh.faces, weights, strict=True):
        reference[np.ix_(face, face)] += weight * element
    matrix = conformal_energy_matrix(mesh, "mean_value", weights)
    np.testing.assert_allclose(matrix.toarray(), reference, atol=1e-14)


def test_energy_is_independent_of_edge_length_up_to_the_map_scale():
    """C_e is scale invariant: the same matrix for meshes of different edge lengths."""
    small = regular_mesh("hexagon", 4.0, 3.0, 1.0)
    large = regular_mesh("hexagon", 160.0, 120.0, 40.0)
    assert np.array_equal(small.faces, large.faces)
    a = conformal_energy_matrix(small, "mean_value")
    b = conformal_energy_matrix(large, "mean_value")
    np.testing.assert_allclose(a.toarray(), b.toarray(), atol=1e-14)


def test_face_energies_sum_to_energy_and_inputs_are_not_mutated():
    mesh = small_mesh("square")
    rng = np.random.default_rng(5)
    w = mesh.vertices + 0.5 * (rng.normal(size=mesh.vertices.size) + 0j)
    weights = random_weights(mesh, 6)
    w_copy, weights_copy = w.copy(), weights.copy()
    per_face = face_energies(mesh, "triangulated", w, weights)
    assert per_face.shape == (mesh.faces.shape[0],)
    assert np.all(per_face >= -1e-12)
    matrix = conformal_energy_matrix(mesh, "triangulated", weights)
    assert per_face.sum() == pytest.approx(np.vdot(w, matrix @ w).real, rel=1e-12)
    assert np.array_equal(w, w_copy) and np.array_equal(weights, weights_copy)


def test_weights_scale_face_contributions_linearly():
    mesh = small_mesh("triangle")
    rng = np.random.default_rng(7)
    w = mesh.vertices + rng.normal(size=mesh.vertices.size)
    weights = random_weights(mesh, 8)
    plain = face_energies(mesh, "mean_value", w)
    weighted = face_energies(mesh, "mean_value", w, weights)
    np.testing.assert_allclose(weighted, weights * plain, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize(
    "bad",
    [
        lambda count: np.ones(count - 1),
        lambda count: np.zeros(count),
        lambda count: -np.ones(count),
        lambda count: np.full(count, np.nan),
        lambda count: np.full(count, np.inf),
        lambda count: np.ones((count, 1)),
    ],
)
def test_bad_weights_are_rejected(bad):
    mesh = small_mesh("square")
    weights = bad(mesh.faces.shape[0])
    with pytest.raises(ValueError, match="weights"):
        conformal_energy_matrix(mesh, "mean_value", weights)
    with pytest.raises(ValueError, match="weights"):
        energy(mesh, "mean_value", mesh.vertices, weights)


def test_bad_arguments_are_rejected():
    mesh = small_mesh("square")
    with pytest.raises(ValueError, match="coordinates"):
        conformal_energy_matrix(mesh, "nonsense")
    with pytest.raises(ValueError, match="mesh"):
        conformal_energy_matrix("mesh", "mean_value")
    with pytest.raises(ValueError, match="deformed"):
        energy(mesh, "mean_value", mesh.vertices[:-1])
    with pytest.raises(ValueError, match="deformed"):
        energy(mesh, "mean_value", np.full(mesh.vertices.size, np.nan))


# ------------------------------------------------------------ cached assembly plans


def dense_matrix(mesh, family: str, weights: np.ndarray) -> np.ndarray:
    """``sum_e w_e P_e^T C_e P_e`` face by face: the definition, with no sparse code."""
    element = conformal_matrix(mesh.sides, family)
    matrix = np.zeros((mesh.vertices.size,) * 2, dtype=complex)
    for face, weight in zip(mesh.faces, weights, strict=True):
        matrix[np.ix_(face, face)] += weight * element
    return matrix


def relabelled(mesh, seed: int):
    """The same mesh with its vertices numbered otherwise: faces of the same shape and
    vertex count, another pattern."""
    import dataclasses

    order = np.random.default_rng(seed).permutation(mesh.vertices.size)
    position = np.argsort(order)  # old vertex -> new number
    return dataclasses.replace(mesh, vertices=mesh.vertices[order], faces=position[mesh.faces],
                               boundary=position[mesh.boundary])


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("family", ["triangulated", "mean_value"])
def test_assembly_equals_the_face_by_face_sum(kind, family):
    mesh = small_mesh(kind)
    for seed in (3, 4):  # the second assembly reuses the plan of the first
        weights = random_weights(mesh, seed)
        matrix = conformal_energy_matrix(mesh, family, weights)
        expected = dense_matrix(mesh, family, weights)
        assert matrix.format == "csr" and matrix.has_canonical_format
        assert np.abs(matrix.toarray() - expected).max() <= 1e-15 * np.abs(expected).max()
        # Stored: every pair of vertices sharing a face, nothing else.
        np.testing.assert_array_equal(matrix.toarray() != 0, expected != 0)


@pytest.mark.parametrize("kind", KINDS)
def test_a_plan_is_not_confused_by_other_faces_of_the_same_shape(kind):
    mesh = small_mesh(kind)
    other = relabelled(mesh, 5)
    assert other.faces.shape == mesh.faces.shape and other.vertices.size == mesh.vertices.size
    weights = random_weights(mesh, 6)
    first = conformal_energy_matrix(mesh, "mean_value", weights)
    second = conformal_energy_matrix(other, "mean_value", weights)
    assert not np.array_equal(first.indices, second.indices)
    expected = dense_matrix(other, "mean_value", weights)
    assert np.abs(second.toarray() - expected).max() <= 1e-15 * np.abs(expected).max()
    # Faces changed in place (same array, same id): the plan follows the contents.
    changed = relabelled(mesh, 7)
    faces = changed.faces.copy()
    conformal_energy_matrix(changed, "mean_value", weights)
    changed.faces[:] = relabelled(mesh, 8).faces
    assert not np.array_equal(changed.faces, faces)
    expected = dense_matrix(changed, "mean_value", weights)
    again = conformal_energy_matrix(changed, "mean_value", weights)
    assert np.abs(again.toarray() - expected).max() <= 1e-15 * np.abs(expected).max()


def test_assembled_matrices_share_no_arrays_with_the_plan_or_each_other():
    mesh = small_mesh("hexagon")
    weights = random_weights(mesh, 9)
    expected = dense_matrix(mesh, "mean_value", weights)
    first = conformal_energy_matrix(mesh, "mean_value", weights)
    second = conformal_energy_matrix(mesh, "mean_value", weights)
    for a, b in ((first.data, second.data), (first.indices, second.indices),
                 (first.indptr, second.indptr)):
        assert not np.shares_memory(a, b) and a.flags.writeable
    first.data[:] = 0.0  # a caller's changes reach neither the plan nor later matrices
    first.indices[:] = 0
    first.indptr[1:] = first.indptr[-1]
    third = conformal_energy_matrix(mesh, "mean_value", weights)
    assert np.abs(third.toarray() - expected).max() <= 1e-15 * np.abs(expected).max()
    assert np.abs(second.toarray() - expected).max() <= 1e-15 * np.abs(expected).max()


def test_plans_are_bounded_and_safe_across_threads():
    from concurrent.futures import ThreadPoolExecutor

    import retarget.energy as energy_module

    base = small_mesh("hexagon")
    meshes = [relabelled(base, seed) for seed in range(energy_module.ASSEMBLY_CACHE_SIZE + 4)]
    weights = random_weights(base, 10)

    def check(mesh) -> float:
        expected = dense_matrix(mesh, "mean_value", weights)
        worst = 0.0
        for _ in range(3):
            matrix = conformal_energy_matrix(mesh, "mean_value", weights)
            worst = max(worst, np.abs(matrix.toarray() - expected).max())
        return worst / np.abs(expected).max()

    with ThreadPoolExecutor(4) as pool:
        errors = list(pool.map(check, meshes * 2))
    assert max(errors) <= 1e-15
    assert len(energy_module._PLANS) <= energy_module.ASSEMBLY_CACHE_SIZE
