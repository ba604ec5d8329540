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
"""

from __future__ import annotations

import hashlib

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from retarget._lru import LockedLRU
from retarget.element import conformal_matrix
from retarget.mesh import Mesh

__all__ = ["conformal_energy_matrix", "energy", "face_distortion", "face_energies"]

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


# ---------------------------------------------------------------------------- internals


def _check_mesh(mesh: Mesh) -> None:
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh must be a retarget.mesh.Mesh, got {type(mesh).__name__}")


def _face_weights(mesh: Mesh, weights: ArrayLike | None) -> NDArray[np.float64]:
    count = mesh.faces.shape[0]
    if weights is None:
        return np.ones(count)
    try:
        values = np.asarray(weights, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"weights must be a real (F,) array: {error}") from None
    if values.shape != (count,):
        raise ValueError(f"weights must have shape ({count},), one per face, got {values.shape}")
    if not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise ValueError("weights must be finite and > 0")
    return values


class _AssemblyPlan:
    """The CSR pattern of a mesh's conformal matrix and the linear map from face weights
    to its stored entries, ``data = weight_map @ weights``.

    Read-only once made (shared between threads): :meth:`matrix` hands out copies.
    """

    def __init__(self, faces: NDArray[np.intp], count: int, element: NDArray[np.complex128]):
        face_count, n = faces.shape
        rows, cols = _element_entry_coordinates(faces)
        # Canonical CSR order is the order of the keys row * V + col; the slot of every
        # COO entry is its key's rank, so the duplicates of a slot are summed by the map.
        keys, slot = np.unique(rows.astype(np.int64) * count + cols, return_inverse=True)
        index_dtype = np.int32 if max(count, keys.size) < 2**31 else np.int64
        self.shape = (count, count)
        self.indices = (keys % count).astype(index_dtype)
        self.indptr = np.searchsorted(keys // count, np.arange(count + 1)).astype(index_dtype)
        face_of_entry = np.repeat(np.arange(face_count), n * n)
        self.weight_map = sp.csr_matrix(
            (np.tile(element.ravel(), face_count), (slot.ravel(), face_of_entry)),
            shape=(keys.size, face_count),
        )
        for array in (self.indices, self.indptr, self.weight_map.data,
                      self.weight_map.indices, self.weight_map.indptr):
            array.flags.writeable = False

    def matrix(self, face_weights: NDArray[np.float64]) -> sp.csr_matrix:
        """The assembled matrix for these weights, owning all its arrays."""
        matrix = sp.csr_matrix(
            (self.weight_map @ face_weights, self.indices.copy(), self.indptr.copy()),
            shape=self.shape,
        )
        matrix.has_canonical_format = True  # sorted, no duplicates, by construction
        return matrix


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
