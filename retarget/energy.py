"""Weighted global conformal energy of a polygon mesh (paper §5, §5.3).

The conformal energy of the piecewise barycentric map that sends mesh vertex ``j`` to
``w_j`` is the sum over faces of the element energies (paper eq. 11)::

    E(w) = sum_e weight_e * w_e^* C_e w_e = w^* C w,   C = sum_e weight_e P_e^T C_e P_e,

where ``w_e = P_e w`` gathers the face's vertices and ``C_e`` is the element matrix of the
regular n-gon (:func:`retarget.element.conformal_matrix`). The element matrix is scale
invariant, so the same ``C_e`` serves every face whatever the mesh's edge length, and it
is listed for the roots of unity ``omega^k`` in counter-clockwise order: face vertex
``faces[e, k]`` plays the role of ``omega^k``. Every one of these matrices is circulant,
so the starting vertex of a face does not matter; even ``triangulated`` (the fan of
diagonals from vertex 0) is, because the vertices of a regular polygon are cocircular:
the two angles opposite a diagonal sum to pi, so its cotangent weight vanishes and the
stiffness does not depend on the triangulation.

``C`` is Hermitian positive semi-definite with weights > 0; on a connected mesh its null
space is exactly the similarities ``a z + c`` of the whole mesh.

Its sparsity pattern depends only on the faces, and its stored entries are a fixed linear
map of the weights (every face adds ``weight_e`` times the same element entries). The
pipeline's fold-over rounds assemble it for new weights of one mesh several times per
image, so the pattern and that map are kept per mesh (:data:`ASSEMBLY_CACHE_SIZE`), and
an assembly is one sparse product: at 1 MP 0.4 of the time of the COO conversion with
its sort and duplicate sums.

The conformal energy is blind to a turn: every similarity costs nothing, so an important
region squeezed unevenly turns as a whole. :func:`rotation_energy_matrix` is the energy
of the faces' turns (the antisymmetric part of each face's least-squares affine map),
which the pipeline adds with the importance's weights (``upright``); it is real linear in
the vertices, so it comes as a real form on ``[Re w; Im w]``, assembled the same way.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from retarget._lru import LockedLRU
from retarget.element import conformal_matrix
from retarget.mesh import Mesh

__all__ = ["conformal_energy_matrix", "energy", "face_distortion", "face_energies",
           "face_rotations", "rotation_energy_matrix"]

#: Assembly plans (pattern and weight map of one mesh and family) kept for reuse: a batch
#: or a service sees one mesh per image size.
ASSEMBLY_CACHE_SIZE = 16


def conformal_energy_matrix(
    mesh: Mesh, coordinates: str = "mean_value", weights: ArrayLike | None = None
) -> sp.csr_matrix:
    """Assemble the weighted global conformal matrix ``sum_e w_e P_e^T C_e P_e``.

    Parameters
    ----------
    mesh : Mesh
        Faces of identical regular polygons with positive signed area.
    coordinates : str
        Barycentric family of the map inside each face, one of
        :data:`retarget.coordinates.FAMILIES`.
    weights : (F,) float array, optional
        Positive importance of each face (paper §5.3); all ones by default.

    Returns
    -------
    matrix : (V, V) complex scipy.sparse.csr_matrix
        Hermitian positive semi-definite; ``w^* matrix w`` is the conformal energy of the
        map sending vertex ``j`` to ``w[j]``.

    Raises
    ------
    ValueError
        If ``mesh`` is not a :class:`~retarget.mesh.Mesh`, ``coordinates`` is unknown or
        ``weights`` is not a finite positive (F,) array.
    """
    _check_mesh(mesh)
    face_weights = _face_weights(mesh, weights)
    conformal_matrix(mesh.sides, coordinates)  # checks the family before a plan is made
    return _assembly_plan(mesh, coordinates).matrix(face_weights)


def energy(
    mesh: Mesh,
    coordinates: str,
    deformed: ArrayLike,
    weights: ArrayLike | None = None,
) -> float:
    """Weighted conformal energy ``w^* C w`` of a deformation of the mesh.

    Parameters
    ----------
    mesh : Mesh
    coordinates : str
        Barycentric family, one of :data:`retarget.coordinates.FAMILIES`.
    deformed : (V,) complex array
        Image of every mesh vertex.
    weights : (F,) float array, optional
        Positive per-face weights; all ones by default.

    Returns
    -------
    energy : float
        Non-negative up to round-off; zero exactly for similarities.
    """
    return float(face_energies(mesh, coordinates, deformed, weights).sum())


def face_energies(
    mesh: Mesh,
    coordinates: str,
    deformed: ArrayLike,
    weights: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Weighted conformal energy of every face, ``w_e * conj(w_e)^T C_e w_e``.

    Parameters
    ----------
    mesh : Mesh
    coordinates : str
    deformed : (V,) complex array
    weights : (F,) float array, optional

    Returns
    -------
    energies : (F,) float array
        Sums to :func:`energy`.
    """
    _check_mesh(mesh)
    face_weights = _face_weights(mesh, weights)
    positions = _deformed(mesh, deformed)
    element = conformal_matrix(mesh.sides, coordinates)
    corners = positions[mesh.faces]  # (F, n)
    local = np.einsum("fj,jk,fk->f", corners.conj(), element, corners)
    return face_weights * local.real


def rotation_energy_matrix(mesh: Mesh, weights: ArrayLike) -> sp.csr_matrix:
    """The turning energy of the faces, ``sum_e weight_e A_e (Im a_e)^2``, as a real form.

    ``a_e`` is the conformal coefficient of face ``e``'s least-squares affine map
    ``f(z) = a z + b conj(z) + c`` (:func:`face_distortion`'s fit): a similarity
    ``a z + c`` turns the face by ``arg a``, and ``Im a = (v_x - u_y) / 2`` is the
    antisymmetric part of the map's Jacobian, linear in the deformed vertices. The
    conformal energy is blind to it (every similarity costs nothing), so an important
    region squeezed unevenly on its two sides turns as a whole: at 4:3 -> 9:16 the
    important faces of photos turned by 8-13 degrees (95th percentile), and a rocket or a
    face leaned visibly. This term costs turning alone: translations, uniform scalings
    and the plain stretch ``diag(sx, sy)`` have ``Im a = 0``.

    Parameters
    ----------
    mesh : Mesh
    weights : (F,) float array
        Non-negative weight of each face (0: free to turn).

    Returns
    -------
    matrix : (2V, 2V) float scipy.sparse.csr_matrix
        Symmetric positive semi-definite on ``x = [Re w; Im w]``: ``x^T matrix x`` is the
        energy of the map sending vertex ``j`` to ``w[j]``. Its stored pattern is every
        pair of vertices of a face, in the four blocks, whatever the weights (explicit
        zeros kept), so the solves of one mesh share it.

    Raises
    ------
    ValueError
        If ``mesh`` is not a Mesh or ``weights`` not a finite non-negative (F,) array.
    """
    _check_mesh(mesh)
    if weights is None:
        raise ValueError("weights must be a real (F,) array, got None")
    return _rotation_plan(mesh).matrix(_face_weights(mesh, weights, zero=True))


def face_rotations(mesh: Mesh, deformed: ArrayLike) -> NDArray[np.float64]:
    """The angle by which each deformed face turned: ``arg a`` of its least-squares affine
    map's conformal coefficient (:func:`rotation_energy_matrix`), radians in ``(-pi, pi]``.

    Parameters
    ----------
    mesh : Mesh
    deformed : (V,) complex array

    Returns
    -------
    angles : (F,) float array
        Counter-clockwise in the image's axes (x right, y down: a positive angle turns
        clockwise on screen).
    """
    _check_mesh(mesh)
    w = _deformed(mesh, deformed)
    coefficient = np.einsum("fj,fj->f", _conformal_coefficients(mesh.vertices[mesh.faces]),
                            w[mesh.faces])
    return np.angle(coefficient)


# ---------------------------------------------------------------------------- internals


def _check_mesh(mesh: Mesh) -> None:
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be a retarget.mesh.Mesh, got {type(mesh).__name__}")


def _face_weights(mesh: Mesh, weights: ArrayLike | None, *, zero: bool = False
                  ) -> NDArray[np.float64]:
    """The checked (F,) weights, all ones for None; positive, or ``zero``: non-negative."""
    count = mesh.faces.shape[0]
    if weights is None:
        return np.ones(count)
    try:
        values = np.asarray(weights, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"weights must be a real (F,) array: {error}") from None
    if values.shape != (count,):
        raise ValueError(f"weights must have shape ({count},), one per face, got {values.shape}")
    if not np.all(np.isfinite(values)) or np.any(values < 0 if zero else values <= 0):
        raise ValueError(f"weights must be finite and {'>=' if zero else '>'} 0")
    return values


class _LinearPlan:
    """The CSR pattern of a square matrix that is a sum of per-face terms, and the linear
    map from face weights to its stored entries, ``data = weight_map @ weights``.

    ``rows``, ``cols`` and ``values`` list every face's entries, face by face, ``per_face``
    of them each. Read-only once made (shared between threads): :meth:`matrix` hands out
    copies.
    """

    def __init__(self, rows: NDArray[np.intp], cols: NDArray[np.intp], values: NDArray,
                 size: int, per_face: int):
        face_count = rows.size // per_face
        # Canonical CSR order is the order of the keys row * size + col; the slot of every
        # COO entry is its key's rank, so the duplicates of a slot are summed by the map.
        keys, slot = np.unique(rows.astype(np.int64) * size + cols, return_inverse=True)
        index_dtype = np.int32 if max(size, keys.size) < 2**31 else np.int64
        self.shape = (size, size)
        self.indices = (keys % size).astype(index_dtype)
        self.indptr = np.searchsorted(keys // size, np.arange(size + 1)).astype(index_dtype)
        face_of_entry = np.repeat(np.arange(face_count), per_face)
        self.weight_map = sp.csr_matrix((values, (slot.ravel(), face_of_entry)),
                                        shape=(keys.size, face_count))
        for array in (self.indices, self.indptr, self.weight_map.data,
                      self.weight_map.indices, self.weight_map.indptr):
            array.flags.writeable = False

    def matrix(self, face_weights: NDArray[np.float64]) -> sp.csr_matrix:
        """The assembled matrix for these weights, owning all its arrays (explicit zeros
        kept: the pattern never depends on the weights)."""
        matrix = sp.csr_matrix(
            (self.weight_map @ face_weights, self.indices.copy(), self.indptr.copy()),
            shape=self.shape,
        )
        matrix.has_canonical_format = True  # sorted, no duplicates, by construction
        return matrix


class _AssemblyPlan(_LinearPlan):
    """The plan of a mesh's conformal matrix: every face adds its weight times the same
    element entries."""

    def __init__(self, faces: NDArray[np.intp], count: int, element: NDArray[np.complex128]):
        face_count, n = faces.shape
        rows, cols = _element_entry_coordinates(faces)
        super().__init__(rows, cols, np.tile(element.ravel(), face_count), count, n * n)


def _element_entry_coordinates(
    faces: NDArray[np.intp],
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(row, column) in the global matrix of every entry of every face's element matrix,
    face by face, each face's ``n x n`` entries in row-major order: (F * n * n,) each."""
    n = faces.shape[1]
    rows = np.repeat(faces, n, axis=1).ravel()  # face vertex j, n times
    cols = np.tile(faces, (1, n)).ravel()  # face vertices 0..n-1, repeated n times
    return rows, cols


_PLANS: LockedLRU[_AssemblyPlan] = LockedLRU(ASSEMBLY_CACHE_SIZE)


def _assembly_plan(mesh: Mesh, coordinates: str) -> _AssemblyPlan:
    """The plan of this mesh's faces, vertex count and family, cached by a digest of the
    faces' contents (not their identity: an array can be changed in place or its id
    reused), made on the first request."""
    faces = np.ascontiguousarray(mesh.faces)
    count = int(mesh.vertices.shape[0])
    digest = hashlib.blake2b(faces, digest_size=16).digest()
    key = (digest, faces.shape, faces.dtype.str, count, coordinates)
    plan = _PLANS.get(key)
    if plan is None:
        plan = _AssemblyPlan(faces, count, conformal_matrix(mesh.sides, coordinates))
        _PLANS.put(key, plan)
    return plan


def _conformal_coefficients(corners: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """``alpha`` (F, n): ``a = sum_j alpha_j w_j`` is the conformal coefficient of the
    least-squares fit ``a z + b conj(z) + c`` of the images ``w`` of the corners ``z``.

    The normal equations over centred corners (:func:`face_distortion`) give
    ``a = (|z|^2 sum conj(z) w - conj(sum z^2) sum z w) / det``; the centring of ``w``
    drops out, the centred corners summing to zero.
    """
    z = corners - corners.mean(axis=1, keepdims=True)
    zz = np.sum(np.abs(z) ** 2, axis=1, keepdims=True)
    z2 = np.sum(z * z, axis=1, keepdims=True)
    det = zz**2 - np.abs(z2) ** 2
    return (zz * np.conj(z) - np.conj(z2) * z) / det


class _RotationPlan(_LinearPlan):
    """The plan of a mesh's :func:`rotation_energy_matrix`: every face adds its weight
    times the outer product of its turn's row (each face its own: the rows depend on the
    face's corners)."""

    def __init__(self, mesh: Mesh):
        faces = np.ascontiguousarray(mesh.faces)
        n = faces.shape[1]
        count = int(mesh.vertices.shape[0])
        corners = mesh.vertices[faces]
        alpha = _conformal_coefficients(corners)
        # Im a = sum_j Im(alpha_j) Re(w_j) + Re(alpha_j) Im(w_j): one row per face over
        # the face's unknowns [Re w; Im w], scaled by the root of the face's area.
        row = np.concatenate([alpha.imag, alpha.real], axis=1) * math.sqrt(mesh.face_area)
        unknowns = np.concatenate([faces, faces + count], axis=1)  # (F, 2n)
        local = row[:, :, None] * row[:, None, :]  # (F, 2n, 2n) outer products
        rows = np.repeat(unknowns, 2 * n, axis=1).ravel()
        cols = np.tile(unknowns, (1, 2 * n)).ravel()
        super().__init__(rows, cols, local.ravel(), 2 * count, (2 * n) ** 2)


_ROTATION_PLANS: LockedLRU[_RotationPlan] = LockedLRU(ASSEMBLY_CACHE_SIZE)


def _rotation_plan(mesh: Mesh) -> _RotationPlan:
    """The plan of this mesh, cached by a digest of its faces and vertices."""
    faces = np.ascontiguousarray(mesh.faces)
    vertices = np.ascontiguousarray(mesh.vertices)
    digest = hashlib.blake2b(faces, digest_size=16)
    digest.update(vertices)
    key = (digest.digest(), faces.shape, faces.dtype.str, vertices.shape)
    plan = _ROTATION_PLANS.get(key)
    if plan is None:
        plan = _RotationPlan(mesh)
        _ROTATION_PLANS.put(key, plan)
    return plan


def _deformed(mesh: Mesh, deformed: ArrayLike) -> NDArray[np.complex128]:
    try:
        positions = np.asarray(deformed, dtype=np.complex128)
    except (TypeError, ValueError) as error:
        raise ValueError(f"deformed must be a complex (V,) array: {error}") from None
    count = mesh.vertices.shape[0]
    if positions.shape != (count,):
        raise ValueError(
            f"deformed must have shape ({count},), one per vertex, got {positions.shape}"
        )
    if not np.all(np.isfinite(positions)):
        raise ValueError("deformed must be finite")
    return positions


def face_distortion(mesh: Mesh, deformed: ArrayLike) -> NDArray[np.float64]:
    """Shape distortion of each deformed face: ``sigma_max / sigma_min`` of its best affine map.

    Each face's vertices are fitted by ``f(z) = a z + b conj(z) + c`` in the least-squares
    sense (vectorised over faces); the singular values of that map are ``|a| + |b|`` and
    ``||a| - |b||``. 1 means the face kept its shape (a similarity); a plain resize by
    ``(sx, sy)`` gives ``max(sx, sy) / min(sx, sy)`` everywhere.

    Parameters
    ----------
    mesh : Mesh
    deformed : (V,) complex array

    Returns
    -------
    distortion : (F,) float array
        ``inf`` for a degenerate (collapsed) face.
    """
    _check_mesh(mesh)
    w = _deformed(mesh, deformed)
    z = mesh.vertices[mesh.faces]
    z = z - z.mean(axis=1, keepdims=True)
    target = w[mesh.faces]
    target = target - target.mean(axis=1, keepdims=True)
    # Normal equations of min sum |a z + b zbar - w|^2 over (a, b), per face.
    zz = np.sum(np.abs(z) ** 2, axis=1)
    z2 = np.sum(z * z, axis=1)  # sum z^2; the cross term of a and b
    rhs_a = np.sum(np.conj(z) * target, axis=1)
    rhs_b = np.sum(z * target, axis=1)
    det = zz**2 - np.abs(z2) ** 2
    a = (zz * rhs_a - np.conj(z2) * rhs_b) / det
    b = (zz * rhs_b - z2 * rhs_a) / det
    big = np.abs(a) + np.abs(b)
    small = np.abs(np.abs(a) - np.abs(b))
    with np.errstate(divide="ignore"):
        return np.where(small > 0, big / np.where(small > 0, small, 1.0), np.inf)
