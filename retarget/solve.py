"""Constrained minimisation of the conformal energy; reusable factorisation (paper §5.1).

Minimise ``w^* C w`` subject to :class:`~retarget.constraints.Constraints`.

Complex problems (point constraints only) are solved over C. Constraints at vertices are
eliminated: with A the constrained and B the free vertices, ``w_B = -C_BB^-1 C_BA w_A``
(eq. 15), ``C_BB`` factorised once by sparse LU (:func:`scipy.sparse.linalg.splu` in
symmetric mode, minimum degree ordering of ``A^T + A``, no pivoting: it is Hermitian
positive definite once a similarity is pinned; that ordering fills about 30 % less than
the default COLAMD and factorises 1.5 to 2 times faster on 30k-vertex meshes). Point
constraints inside faces, rows ``G w = g`` of barycentric weights, are added as Lagrange
multipliers: the KKT system ``[[C_BB, G_B^*], [G_B, 0]] [w_B; mu] = [-C_BA w_A;
g - G_A w_A]`` is Hermitian indefinite and factorised by LU with partial pivoting. The
KKT form was chosen over null-space elimination because several points may share a face
(or faces sharing vertices), which would make a per-row pivot elimination couple rows.

Problems with coordinate constraints (the sliding boundary) are not complex linear. They
are solved in the real form: with ``C = A + iB`` (A symmetric, B antisymmetric) and
``w = u + iv`` the energy is ``[u; v]^T [[A, -B], [B, A]] [u; v]``, real symmetric
positive semi-definite; a coordinate constraint fixes one real unknown, a vertex point
constraint two, an in-face point constraint adds two real KKT rows, and a real row
constraint (one coordinate of the image of a point,
:func:`~retarget.constraints.sliding_border`) one, unless it sits at a vertex (a unit
row), when it fixes that real unknown like a coordinate constraint.

Real problems (the sliding border of the pipeline) are factorised by a symmetric
LDL^T of the quasi-definite matrix ``[[Q + rho G^T G, G^T], [G, -delta I]]``: with the
constraints pinning a similarity, ``Q + rho G^T G`` is positive definite, so an LDL^T
exists in any order, and its inertia (V positive, L negative pivots) certifies it. The
multipliers are pivoted first, which leaves ``Q + (rho + 1 / delta) G^T G``, positive
definite exactly when the system is well posed, for CHOLMOD's supernodal Cholesky
(:mod:`cvxopt.cholmod`): its success is the inertia test. The augmented term leaves the
solution unchanged (it vanishes on ``G x = g``; the right-hand side absorbs it), the tiny
``delta`` is removed by iterative refinement against the unregularised KKT system, so
the constraints hold to rounding. On the pipeline's 1 MP systems (3,272 unknowns, 352
border rows) a numeric refactorisation (:meth:`ConformalSolver.refactor`: new weights,
same pattern) takes 2.5-2.8 ms, against 6.2-6.7 ms for the simplicial LDL^T of qdldl used
before and far more for SuperLU. The symbolic analysis (ordering, supernodes) is kept per
pattern: a refactorisation reuses it, and so does the next solver of the same pattern once
the last one is collected (a batch's images of one size). Complex problems keep SuperLU
(vertex constraints only: Hermitian definite, symmetric mode; in-face rows: Hermitian
indefinite KKT); ``method="lu"`` forces it everywhere.

A new matrix of the pattern seen before (new face weights, the fold-over rounds of the
pipeline) reaches the factorisation by index maps made once per pattern: its real form,
the extra term's sum and the blocks of the free unknowns are one gather of its data, and
its Hermitian check another (:class:`_QuadraticBlocks`).

Because the solution is linear in the prescribed values, one factorisation serves every
re-solve with new targets (interactive dragging): :meth:`ConformalSolver.solve`.

Singular systems (constraints that do not pin the map, or that depend on each other) are
reported as ``ValueError``: SuperLU raises on an exactly zero pivot and LDL^T on a wrong
inertia (a failed Cholesky); a nearly zero pivot shows as a huge solution for a fixed
generic right-hand side (a lower bound of the condition number, against
:data:`CONDITION_LIMIT`), and every solve checks its residual (dependent rows leave the
regularised system solvable but not the refinement, whose residual then stays large).
"""

from __future__ import annotations

import functools
import hashlib
import math
import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable

import cvxopt
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from cvxopt import cholmod
from numpy.typing import ArrayLike, NDArray

from retarget._lru import LockedLRU
from retarget.constraints import Constraints
from retarget.energy import conformal_energy_matrix
from retarget.mesh import Mesh

__all__ = ["ConformalSolver", "solve_conformal"]


class _Unchanged:
    """The type of :data:`UNCHANGED`."""

    def __repr__(self) -> str:
        return "UNCHANGED"


#: Default of :meth:`ConformalSolver.refactor`'s ``extra``: keep the current term.
UNCHANGED = _Unchanged()

#: Relative residual above which a solve is reported as singular.
RESIDUAL_TOLERANCE = 1e-8
#: Largest growth ``|K^-1 b| |K| / |b|`` (max norms) of a fixed pseudo-random right-hand
#: side ``b``, a lower bound of the condition number of ``K``, before the system counts as
#: singular. Over the solver, border and pipeline tests, well-posed systems measured at
#: most 5e8 and the singular cases 4e16 and more.
CONDITION_LIMIT = 1e12
#: KKT sparsity patterns whose fill-reducing ordering (SuperLU) or symbolic analysis
#: (LDL^T) is kept for reuse (a batch or a service sees the same mesh and border pattern
#: for every image of one size).
ORDERING_CACHE_SIZE = 16
#: Regularisation ``delta`` of the quasi-definite LDL^T, relative to ``|Q|``. On the
#: pipeline's systems 1e-10 needs the fewest refinement steps (2-3): larger ones converge
#: slowly, smaller ones lose digits in the factorisation.
LDL_REGULARISATION = 1e-10
#: Factor by which ``delta`` shrinks when refinement stalls, and how many times at most
#: (:meth:`_QuasiDefiniteLDL.solve`): a stall is reported only at 1e-4 of the first.
LDL_TIGHTENING = 100.0
LDL_TIGHTENINGS = 2
#: Most iterative refinement steps of an LDL^T solve.
REFINEMENT_STEPS = 10
#: Relative residual at which refinement stops. On the pipeline's systems the first LDL^T
#: solve leaves 1e-9 to 1e-6, one step 1e-15 to 3e-11, two steps at most 4e-14, three
#: rounding level (1e-16).
REFINEMENT_TOLERANCE = 1e-14
#: Contraction of the relative residual per refinement step above which a solve with
#: point rows is made again with a smaller ``delta`` (:meth:`_QuasiDefiniteLDL.solve`),
#: while it may still shrink: at that rate the steps left would not reach rounding.
REFINEMENT_SLOW = 0.1
#: The smallest positive double: a scale of 0 (all zero right-hand side and solution)
#: divides by it instead.
_TINY = float(np.finfo(float).tiny)
#: Factorisation methods of :class:`ConformalSolver`.
METHODS = ("auto", "ldl", "lu")
#: SuperLU's panel size (scipy's default 10). On singular KKT systems its supernodal
#: panel updates called BLAS with illegal arguments ("On entry to DTRSV parameter number
#: 6 had an illegal value", SuperLU issue 46), which can corrupt memory: a sweep over
#: small images crashed the process twice. Over 343 such systems the default printed 784
#: of those calls, panels of one column none; a 1 MP KKT system (3,624 unknowns)
#: factorised in 25.4 ms against 26.6, a complex vertex-constraint system in 3.3 against
#: 4.7 ms.
SUPERLU_PANEL_SIZE = 1
#: Symbolic LDL^T analyses kept per pattern for reuse (one per concurrent solve).
SYMBOLIC_PER_PATTERN = 2
#: Relative tolerance for two duplicated constraints to count as equal.
DUPLICATE_TOLERANCE = 1e-12
#: Source points closer than this (relative to the mesh extent) are the same point.
POINT_TOLERANCE = 1e-9


class ConformalSolver:
    """Factorised constrained conformal-energy problem, re-solvable for new targets.

    Parameters
    ----------
    matrix : (V, V) complex sparse matrix
        Hermitian PSD energy matrix, e.g. from
        :func:`~retarget.energy.conformal_energy_matrix`.
    constraints : Constraints
        On V vertices. Duplicated point constraints (same source point) and duplicated
        coordinate constraints are merged if their targets agree.
    method : {"auto", "ldl", "lu"}
        ``"auto"``: LDL^T for real (coordinate, sliding) problems, SuperLU for complex
        ones; ``"lu"``: SuperLU always; ``"ldl"``: LDL^T, a ``ValueError`` for complex
        problems.
    extra : (2V, 2V) real sparse matrix, optional
        A symmetric PSD quadratic term on ``[Re w; Im w]`` added to the real form of
        ``matrix`` (e.g. :func:`retarget.lines.line_energy_matrix`, which is real but not
        complex linear); real problems only. Kept by :meth:`refactor`.
    probe : bool
        Run the condition probe (see :meth:`refactor`); ``False`` only where the solution
        is not the answer, or another system with the same null space is probed.

    Raises
    ------
    ValueError
        If there are no constraints, they do not pin a similarity (fewer than two distinct
        points, or in the sliding case not enough coordinates), duplicates disagree, a
        constraint is implied by others, or the system is singular.

    Examples
    --------
    >>> solver = ConformalSolver(C, constraints)   # factorise once       # doctest: +SKIP
    >>> w = solver.solve(new_targets)              # cheap re-solve       # doctest: +SKIP
    >>> solver.refactor(C_reweighted)              # new weights, same pattern # doctest: +SKIP
    """

    def __init__(
        self,
        matrix: ArrayLike | sp.spmatrix,
        constraints: Constraints,
        method: str = "auto",
        extra: sp.spmatrix | None = None,
        *,
        probe: bool = True,
    ) -> None:
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if not isinstance(constraints, Constraints):
            raise ValueError(
                f"constraints must be retarget.constraints.Constraints, got "
                f"{type(constraints).__name__}"
            )
        self._constraints = constraints
        # Hermitian only once the blocks (and their mirror map) of its pattern are known.
        self._matrix = _check_matrix(matrix, constraints.vertex_count, hermitian=False)
        self._extra = _check_extra(extra, constraints)
        if len(constraints) == 0:
            raise ValueError(
                "constraints must not be empty: the energy is minimal on any similarity"
            )
        count = constraints.vertex_count
        operator = constraints.operator.tocsr()
        group, representative = _point_groups(constraints.points)
        self._point_group = group  # (K,) unique point index of each constraint
        self._point_representative = representative  # (U,) first constraint of each point
        unique_rows = operator[representative]
        is_vertex, vertex = _vertex_rows(unique_rows)
        self.is_complex = constraints.is_complex
        if self.is_complex:
            # Unique constraint values: one per unique point, vertex rows first.
            order = np.concatenate([np.flatnonzero(is_vertex), np.flatnonzero(~is_vertex)])
            self._unique_source = representative[order]  # index into targets
            fixed = vertex[is_vertex]
            rows = unique_rows[~is_vertex]
            similarity = _complex_similarities(constraints)
            self._check_rank(similarity, 2, "at least two distinct points")
            point_rows = rows.shape[0]
        else:
            k = operator.shape[0]
            # Real constraint values c = [Re targets, Im targets, coordinate values].
            vertex_rep = representative[is_vertex]
            dofs = np.concatenate(
                [
                    vertex[is_vertex],
                    vertex[is_vertex] + count,
                    constraints.coordinate_vertices + count * constraints.coordinate_axes,
                ]
            )
            sources = np.concatenate(
                [
                    vertex_rep,
                    vertex_rep + k,
                    2 * k + np.arange(constraints.coordinate_vertices.size),
                ]
            )
            # Real row constraints: unit rows (points at vertices) fix a coordinate.
            r = constraints.coordinate_vertices.size
            row_unit, row_vertex = _vertex_rows(constraints.row_operator)
            row_axes = constraints.row_axes
            dofs = np.concatenate(
                [dofs, row_vertex[row_unit] + count * row_axes[row_unit]]
            )
            sources = np.concatenate([sources, 2 * k + r + np.flatnonzero(row_unit)])
            fixed, first = np.unique(dofs, return_index=True)
            dof_group = np.searchsorted(fixed, dofs)
            self._real_duplicates = (sources, sources[first][dof_group])
            general = representative[~is_vertex]
            real_rows = sp.block_diag([unique_rows[~is_vertex].real] * 2, format="csr")
            border = _axis_rows(constraints.row_operator[~row_unit], row_axes[~row_unit], count)
            rows = sp.vstack([real_rows, border], format="csr")
            point_rows = real_rows.shape[0]  # the in-face points' rows come first
            self._unique_source = np.concatenate(
                [sources[first], general, general + k, 2 * k + r + np.flatnonzero(~row_unit)]
            )
            similarity = _real_similarities(constraints)
            self._check_rank(similarity, 4, "enough coordinates to pin a similarity")
        if self.is_complex and method == "ldl":
            raise ValueError(
                "method 'ldl' needs a real problem (coordinate or row constraints); "
                "complex point constraints use 'lu' or 'auto'"
            )
        self._constraint_values(None, None)  # duplicates must agree
        self._fixed = fixed
        self._blocks = _shared_blocks(self._matrix, self._extra, fixed, self.is_complex)
        _check_hermitian(self._matrix, self._blocks)
        q_ff, q_fa, energy_norm = self._blocks.split(self._matrix)
        self._core = _EliminatedKKT(q_ff, q_fa, self._blocks.free, fixed, sp.csr_matrix(rows),
                                    method, probe, energy_norm, point_rows)
        self._schur: NDArray[np.complex128] | None = None

    @property
    def condition_estimate(self) -> float | None:
        """The condition probe's lower bound of the constrained system's condition number
        at the last factorisation, or None if the probe did not run then. Under the same
        constraints, a matrix of the same faces with other positive weights is conditioned
        at most the weights' largest ratio to these times worse
        (:meth:`refactor`): what :func:`retarget.pipeline.retarget` reads to skip the
        probe of the next image of a size."""
        return getattr(self._core.factor, "condition", None)

    @property
    def method(self) -> str:
        """The factorisation in use: ``"ldl"`` (quasi-definite LDL^T, CHOLMOD) or
        ``"lu"`` (SuperLU).

        With ``method="auto"`` a real problem starts with LDL^T and changes to SuperLU
        for good when the refinement of an LDL^T solve stalls above the residual
        tolerance (an ill-conditioned system, not a singular one: those fail the inertia
        test and are reported as before)."""
        return self._core.method

    def refactor(
        self,
        matrix: ArrayLike | sp.spmatrix,
        *,
        probe: bool = True,
        extra: sp.spmatrix | _Unchanged | None = UNCHANGED,
    ) -> None:
        """Factorise a new energy matrix under the same constraints, in place.

        For new face weights on the same mesh the sparsity pattern is unchanged: the
        Hermitian check and the blocks of the eliminated system (the real form, plus
        ``extra``) are then gathers of the matrix's data by index maps made for the
        pattern, and the LDL^T path refactorises numerically only, reusing its ordering
        and symbolic analysis (a changed pattern is factorised afresh). Later
        :meth:`solve` calls use the new matrix.

        Parameters
        ----------
        matrix : (V, V) complex sparse matrix
            Hermitian PSD, as in the constructor.
        probe : bool
            Run the condition probe (a solve, a fifth of a refactorisation at 1 MP).
            ``False`` is for a matrix that is the factorised one's energy with other
            positive face weights (the fold-over rounds of the pipeline): the null
            space of a positively weighted sum of the faces' PSD terms is the
            intersection of theirs, whatever the weights, so such a matrix is singular
            under the constraints exactly when the first one is, and its conditioning
            on the constraints' null space is at most the weights' largest ratio worse
            (the first probe bounds it). The inertia test and every solve's residual
            check still run.
        extra : (2V, 2V) real sparse matrix or None, optional
            A new extra term (as the constructor's), None for none; by default the
            current one stays. One of the current one's pattern (a line term across
            other directions, :class:`retarget.lines.BendRows`) keeps the index maps
            and the symbolic analysis: only its values are gathered anew.

        Raises
        ------
        ValueError
            As the constructor, for a bad matrix or a singular system; after a singular
            one, :meth:`solve` raises until a refactorisation succeeds.
        """
        checked = _check_matrix(matrix, self._constraints.vertex_count, self._blocks)
        if not isinstance(extra, _Unchanged):
            extra = _check_extra(extra, self._constraints, self._blocks.extra_mirror)
            if not (self._blocks.matches(checked) and self._blocks.take_extra(extra)):
                self._blocks = _shared_blocks(checked, extra, self._fixed, self.is_complex)
            self._extra = extra
        if not self._blocks.matches(checked):
            self._blocks = _shared_blocks(checked, self._extra, self._fixed, self.is_complex)
        q_ff, q_fa, energy_norm = self._blocks.split(checked)
        self._core.refactor(q_ff, q_fa, probe, energy_norm)
        self._matrix = checked
        self._schur = None

    # ------------------------------------------------------------------------ solving

    def solve(
        self,
        targets: ArrayLike | None = None,
        coordinate_values: ArrayLike | None = None,
        row_values: ArrayLike | None = None,
    ) -> NDArray[np.complex128]:
        """Minimiser for the given constraint values, reusing the factorisation.

        Parameters
        ----------
        targets : (K,) complex array, optional
            New images of the point constraints; those of the constraints by default.
        coordinate_values : (R,) float array, optional
            New values of the coordinate constraints; those of the constraints by default.
        row_values : (L,) float array, optional
            New values of the row constraints; those of the constraints by default.

        Returns
        -------
        deformed : (V,) complex array
            Image of every vertex.
        """
        values = self._constraint_values(targets, coordinate_values, row_values)
        solution = self._core.solve(values[self._unique_source])
        if self.is_complex:
            return solution
        count = self._constraints.vertex_count
        return solution[:count] + 1j * solution[count:]

    def basis_functions(self) -> NDArray[np.complex128]:
        """Influence of each point constraint on every vertex (paper eq. 15, Fig. 8).

        For vertex constraints the free rows are ``-C_BB^-1 C_BA``; in general column k is
        the minimiser with target 1 at constraint k and 0 elsewhere, so that
        ``solve(t) = basis_functions() @ t``. Duplicated constraints share their point's
        column equally. By constant and linear precision the rows sum to 1 and
        ``basis_functions() @ constraints.points`` reproduces the vertices.

        Returns
        -------
        basis : (V, K) complex array

        Raises
        ------
        ValueError
            For coordinate (sliding) constraints, which are not complex linear.
        """
        if not self.is_complex:
            raise ValueError(
                "basis functions need complex point constraints; coordinate (sliding) "
                "constraints are not complex linear"
            )
        response = self._core.response()  # (V, U)
        return response[:, self._column_of_constraint()] / self._multiplicity()

    def schur_complement(self) -> NDArray[np.complex128]:
        """Constrained energy as a Hermitian form in the targets (paper §5.1).

        With vertex constraints only this is ``C_AA - C_AB C_BB^-1 C_BA``; with in-face
        constraints it is ``H^* C H`` for the basis functions H. Expanded to the K
        constraints like :meth:`basis_functions`.

        Returns
        -------
        schur : (K, K) complex array
            ``constrained_energy(t) = Re(t^* schur t)``.
        """
        if not self.is_complex:
            raise ValueError("the Schur complement form needs complex point constraints")
        if self._schur is None:
            self._schur = self._compute_schur()
        return self._schur

    def constrained_energy(
        self,
        targets: ArrayLike | None = None,
        coordinate_values: ArrayLike | None = None,
        row_values: ArrayLike | None = None,
    ) -> float:
        """Minimal energy for the given constraint values.

        Complex problems use :meth:`schur_complement`; sliding ones solve and evaluate.
        """
        if self.is_complex:
            t = self._constraint_values(targets, coordinate_values, row_values)
            return float(np.real(np.conj(t) @ self.schur_complement() @ t))
        w = self.solve(targets, coordinate_values, row_values)
        return float(np.real(np.conj(w) @ (self._matrix @ w)))

    # ---------------------------------------------------------------------- internals

    def _check_rank(self, similarity: NDArray, needed: int, what: str) -> None:
        scale = max(1.0, float(np.abs(similarity).max(initial=0.0)))
        rank = np.linalg.matrix_rank(similarity, tol=1e-9 * scale) if similarity.size else 0
        if rank < needed:
            raise ValueError(
                f"constraints must pin a similarity of the mesh ({what}); "
                f"they fix only {rank} of its {needed} real or complex degrees of freedom"
            )

    def _constraint_values(
        self,
        targets: ArrayLike | None,
        coordinate_values: ArrayLike | None,
        row_values: ArrayLike | None = None,
    ) -> NDArray:
        c = self._constraints
        t = c.targets if targets is None else _vector(targets, "targets", c.targets.size, complex)
        if coordinate_values is None:
            r = c.coordinate_values
        else:
            r = _vector(coordinate_values, "coordinate_values", c.coordinate_values.size, float)
        if row_values is None:
            q = c.row_values
        else:
            q = _vector(row_values, "row_values", c.row_values.size, float)
        rep = self._point_representative[self._point_group]
        _check_duplicates(t, rep, "targets")
        if self.is_complex:
            return t
        values = np.concatenate([t.real, t.imag, r, q])
        members, reps = self._real_duplicates
        _check_duplicates_pairs(
            values, members, reps, "targets, coordinate_values and row_values"
        )
        return values

    def _column_of_constraint(self) -> NDArray[np.intp]:
        position = np.empty(self._unique_source.size, dtype=np.intp)
        # Column u of the core's response belongs to the point whose representative is
        # _unique_source[u]; map each constraint k to its point's column.
        point_of_column = np.searchsorted(self._point_representative, self._unique_source)
        position[point_of_column] = np.arange(self._unique_source.size)
        return position[self._point_group]

    def _multiplicity(self) -> NDArray[np.float64]:
        counts = np.bincount(self._point_group)
        return counts[self._point_group].astype(np.float64)

    def _compute_schur(self) -> NDArray[np.complex128]:
        core = self._core
        if core.row_count == 0:
            fixed = self._fixed
            c_aa = self._matrix[fixed][:, fixed].toarray()
            c_ab = self._matrix[fixed][:, core.free]
            solved = core.solve_free(-(core.q_fa.toarray()))  # -C_BB^-1 C_BA
            schur_unique = c_aa + c_ab @ solved
        else:
            response = core.response()
            schur_unique = response.conj().T @ (self._matrix @ response)
        column = self._column_of_constraint()
        spread = 1.0 / self._multiplicity()
        return schur_unique[np.ix_(column, column)] * spread[:, None] * spread[None, :]


def solve_conformal(
    mesh: Mesh,
    constraints: Constraints,
    coordinates: str = "mean_value",
    weights: ArrayLike | None = None,
) -> NDArray[np.complex128]:
    """Deformed vertices minimising the weighted conformal energy under constraints.

    Parameters
    ----------
    mesh : Mesh
    constraints : Constraints
    coordinates : str
        Barycentric family of the energy.
    weights : (F,) float array, optional
        Positive per-face weights.

    Returns
    -------
    deformed : (V,) complex array
    """
    matrix = conformal_energy_matrix(mesh, coordinates, weights)
    return ConformalSolver(matrix, constraints).solve()


# ------------------------------------------------------------------------------ helpers


class _QuadraticBlocks:
    """``Q_ff`` and ``Q_fa`` of the eliminated problem gathered from an energy matrix's
    data, for one sparsity pattern of it, the solver's ``extra`` term and fixed unknowns.

    ``Q`` is the matrix itself (complex problems) or its real form ``[[A, -B], [B, A]]``
    plus ``extra``; ``Q_ff`` and ``Q_fa`` are its free rows' free and fixed columns, in
    CSC. Every stored entry of those blocks is one entry of the matrix's real part,
    imaginary part or its negative (or none), plus at most one entry of ``extra``: the
    maps are found once by pushing entry numbers through the sparse operations (block
    matrix, sum, slicing, conversion), which only move and merge entries, so a
    refactorisation with new face weights gathers its blocks instead of repeating them
    (at 1 MP 0.2 ms instead of 0.5 to 0.9 ms a round). Entries that cancel to zero stay
    stored: the pattern never depends on the values.

    The map of every entry to its mirrored one also makes the Hermitian check of a
    matrix of this pattern a gather (:func:`_check_matrix`).
    """

    def __init__(
        self,
        matrix: sp.csr_matrix,
        extra: sp.csr_matrix | None,
        fixed: NDArray[np.intp],
        is_complex: bool,
    ):
        nnz = matrix.nnz
        self.shape = matrix.shape
        self.indptr, self.indices = matrix.indptr.copy(), matrix.indices.copy()
        self._is_complex = is_complex
        numbered = _numbered(matrix, 1)  # entry e carries e + 1: 0 is "no entry"
        if is_complex:
            quadratic, parts = numbered, nnz  # the data itself
        else:
            # Entries numbered in the parts [Re data, Im data, -Im data].
            real, imag, negative = (_numbered(matrix, 1 + k * nnz) for k in range(3))
            quadratic = sp.bmat([[real, negative], [imag, real]], format="csr")
            parts = 3 * nnz
        # extra's entries numbered in multiples of parts + 1, so that a sum of two entries
        # is read back as both numbers (every number positive: no entry cancels).
        base = parts + 1
        self._extra_pattern = None
        if extra is not None:
            self._extra_pattern = (extra.indptr.copy(), extra.indices.copy())
            quadratic = (quadratic + _numbered(extra, base, step=base)).tocsr()
        size = quadratic.shape[0]
        self.free = _free_unknowns(size, fixed)
        if fixed.size:
            q_free = quadratic[self.free]
            blocks = (q_free[:, self.free].tocsc(), q_free[:, fixed].tocsc())
        else:
            # Nothing to eliminate (the sliding border): no fancy-indexing copies.
            blocks = (quadratic.tocsc(), sp.csc_matrix((size, 0), dtype=np.int64))
        # Per block: its pattern, the part of each entry (parts: none) and extra's value.
        self._blocks = []
        for block in blocks:
            # Canonical already (slicing and conversion of a canonical matrix keep it so):
            # this only marks it, no numbers are summed.
            block.sum_duplicates()
            if extra is None:  # every entry is one of the matrix's
                source, extra_entry, added = block.data - 1, None, None
            else:
                source = block.data % base - 1
                source[source < 0] = parts
                entry = block.data // base - 1
                # Where extra's entry of each stored entry is, and where it has none.
                extra_entry = (np.maximum(entry, 0), entry < 0)
                added = _gathered(extra.data, extra_entry)
            self._blocks.append([block.shape, block.indptr, block.indices, source, added,
                                 extra_entry])

    def extra_mirror(self, extra: sp.csr_matrix) -> NDArray[np.int64] | None:
        """The mirrored entry of every entry of ``extra`` if it has the extra pattern
        these maps were made for and that pattern is symmetric, else None; made when
        first needed (the symmetry check of a refactorisation's extra term, a gather
        instead of a transpose: 0.6 ms a solve at 1 MP with the turning term)."""
        pattern = self._extra_pattern
        if pattern is None or not _same_pattern((extra.indptr, extra.indices), pattern):
            return None
        if not hasattr(self, "_extra_mirror"):
            self._extra_mirror = _mirror_of(*pattern, extra.shape)
        return self._extra_mirror

    @functools.cached_property
    def mirror(self) -> NDArray[np.int64] | None:
        """The mirrored entry ``(j, i)`` of every entry ``(i, j)``, or None if the pattern
        is not symmetric; made when first needed (a refactorisation's check)."""
        return _mirror_of(self.indptr, self.indices, self.shape)

    def matches(self, matrix: sp.csr_matrix) -> bool:
        """Whether ``matrix`` (canonical CSR) has the pattern these maps were made for."""
        return _same_pattern((matrix.indptr, matrix.indices), (self.indptr, self.indices))

    def _parts(self, matrix: sp.csr_matrix) -> NDArray:
        """The values the maps index: the data (complex problems) or its real part,
        imaginary part and negated imaginary part, then a 0 for "no entry"."""
        data = matrix.data
        if self._is_complex:
            return np.concatenate([data, [0.0]])
        return np.concatenate([data.real, data.imag, -data.imag, [0.0]])

    def take_extra(self, extra: sp.csr_matrix | None) -> bool:
        """Use ``extra``'s values if it has the pattern the maps were made for (then
        True); otherwise False, and nothing changes."""
        if extra is None or self._extra_pattern is None or not _same_pattern(
                (extra.indptr, extra.indices), self._extra_pattern):
            return extra is None and self._extra_pattern is None
        for block in self._blocks:
            block[4] = _gathered(extra.data, block[5])
        return True

    def split(self, matrix: sp.csr_matrix
              ) -> tuple[sp.csc_matrix, sp.csc_matrix, float | None]:
        """``(Q_ff, Q_fa, energy_norm)`` for a matrix of this pattern (:meth:`matches`),
        the blocks owning their arrays. ``energy_norm``: the row-sum norm of ``Q_ff``
        without the extra term (None without one), the scale of the LDL^T's
        regularisation. A line term weighs hundreds of times the energy; relative to
        ``|Q|`` with it, ``delta`` left refinement converging by 0.6 a step (10 steps,
        not 2-3, on the photos of ``bench/lines.py``)."""
        parts = self._parts(matrix)
        blocks = []
        energy_norm = None
        for shape, indptr, indices, source, added, _ in self._blocks:
            values = parts[source]
            if added is not None:
                if not blocks:  # Q_ff's energy part, symmetric: column sums for row sums
                    energy_norm = _row_sum_norm(sp.csc_matrix((values, indices, indptr),
                                                              shape=shape), symmetric=True)
                values = values + added
            block = sp.csc_matrix((values, indices.copy(), indptr.copy()), shape=shape)
            block.has_canonical_format = True
            blocks.append(block)
        return blocks[0], blocks[1], energy_norm


def _mirror_of(indptr: NDArray, indices: NDArray, shape: tuple[int, int]
               ) -> NDArray[np.int64] | None:
    """The entry ``(j, i)`` of every entry ``(i, j)`` of a canonical CSR pattern, or None
    if the pattern is not symmetric."""
    numbered = sp.csr_matrix((np.arange(indices.size), indices, indptr), shape=shape)
    mirrored = numbered.T.tocsr()  # canonical: sorted by the transposed conversion
    if not _same_pattern((mirrored.indptr, mirrored.indices), (indptr, indices)):
        return None
    return mirrored.data


def _gathered(data: NDArray[np.float64],
              entry: tuple[NDArray[np.int64], NDArray[np.bool_]]) -> NDArray[np.float64]:
    """``data[index]``, 0 where ``missing``, for ``entry = (index, missing)``."""
    index, missing = entry
    values = data[index]
    values[missing] = 0.0
    return values


def _numbered(
    matrix: sp.csr_matrix, first: int, step: int = 1
) -> sp.csr_matrix:
    """``matrix``'s pattern with its entries numbered ``first, first + step, ...`` (int64)."""
    numbers = first + step * np.arange(matrix.nnz, dtype=np.int64)
    return sp.csr_matrix((numbers, matrix.indices, matrix.indptr), shape=matrix.shape)


def _free_unknowns(size: int, fixed: NDArray[np.intp]) -> NDArray[np.intp]:
    mask = np.ones(size, dtype=bool)
    mask[fixed] = False
    return np.flatnonzero(mask)


class _EliminatedKKT:
    """min x^* Q x subject to x[fixed] = a and G x = g; Q over R or C, factorised once.

    ``method``: "auto" or "ldl" factorise real problems by :class:`_QuasiDefiniteLDL`,
    everything else by SuperLU (:class:`_SuperLUKKT`).
    """

    def __init__(
        self,
        q_ff: sp.csc_matrix,
        q_fa: sp.csc_matrix,
        free: NDArray[np.intp],
        fixed: NDArray[np.intp],
        rows: sp.csr_matrix,
        method: str = "auto",
        probe: bool = True,
        scale: float | None = None,
        point_rows: int = 0,
    ):
        self.free = free
        self.fixed = fixed
        self.size = free.size + fixed.size
        self.row_count = rows.shape[0]
        real = not np.iscomplexobj(q_ff.dtype.type(0))
        self.method = "ldl" if real and method != "lu" else "lu"
        self._may_fall_back = method == "auto"
        self.q_ff, self.q_fa = q_ff, q_fa
        if fixed.size:
            self.g_f = rows[:, self.free].tocsr()
            self.g_a = rows[:, fixed].tocsr()
        else:
            self.g_f = rows.tocsr()
            self.g_a = sp.csr_matrix((self.row_count, 0), dtype=rows.dtype)
        if self.row_count:
            empty_rows = np.flatnonzero(np.diff(self.g_f.indptr) == 0)
            if empty_rows.size:
                raise ValueError(
                    "constraints must be independent: an in-face point constraint involves "
                    "only vertices (or coordinates) fixed by other constraints"
                )
            # Canonical (sorted, no duplicates): the pattern key and _kkt_matrix rely on it.
            self.g_f.sum_duplicates()
        self.factor: _QuasiDefiniteLDL | _SuperLUKKT | None = None
        if self.method == "ldl":
            try:
                self.factor = _QuasiDefiniteLDL(self.q_ff, self.g_f, probe, scale,
                                                point_rows)
            except _InaccurateLDL as error:
                self._fall_back_to_lu(error)
        else:
            self.factor = _SuperLUKKT(self.q_ff, self.g_f, probe)

    @property
    def fell_back(self) -> bool:
        """Whether method "auto" gave LDL^T up for SuperLU on an ill-conditioned system."""
        return self._may_fall_back and self.method == "lu"

    def _fall_back_to_lu(self, error: _InaccurateLDL) -> None:
        """SuperLU from now on (method "auto" only): LDL^T refinement stalled above the
        residual tolerance (seen on one stiffened photo system, 1.2e-8 against 1e-8)."""
        if not self._may_fall_back:
            raise error
        self.method = "lu"
        self.factor = None  # no stale factorisation if SuperLU finds the system singular
        self.factor = _SuperLUKKT(self.q_ff, self.g_f)

    @property
    def _order(self) -> NDArray[np.intp] | None:
        """The reused KKT ordering of the SuperLU path (None if none, or LDL^T)."""
        return getattr(self.factor, "_order", None)

    def refactor(self, q_ff: sp.csc_matrix, q_fa: sp.csc_matrix, probe: bool = True,
                 scale: float | None = None) -> None:
        """A new Q (its blocks ``Q_ff``, ``Q_fa``) with the same fixed unknowns and rows;
        numeric only when possible; ``probe``: :meth:`ConformalSolver.refactor`;
        ``scale``: :class:`_QuasiDefiniteLDL`."""
        self.q_ff, self.q_fa = q_ff, q_fa
        if self.method == "ldl":
            try:
                self.factor.refactor(self.q_ff, probe, scale)
            except _InaccurateLDL as error:
                self._fall_back_to_lu(error)
        else:
            self.factor = None  # no stale factorisation after a failure
            self.factor = _SuperLUKKT(self.q_ff, self.g_f, probe)

    def solve(self, values: NDArray) -> NDArray:
        """values: (fixed count + row count,) or (..., columns); returns x (size, ...)."""
        a = values[: self.fixed.size]
        g = values[self.fixed.size :]
        rhs = -(self.q_fa @ a)
        if self.row_count:
            rhs = np.concatenate([rhs, g - self.g_a @ a])
        y = self._factor_solve(rhs)
        x = np.zeros((self.size, *values.shape[1:]), dtype=np.result_type(y, a))
        x[self.fixed] = a
        x[self.free] = y[: self.free.size]
        return x

    def solve_free(self, rhs: NDArray) -> NDArray:
        """Q_ff^-1 rhs, only without KKT rows."""
        return self._factor_solve(rhs)

    def response(self) -> NDArray:
        """Solution for each unit constraint value: (size, fixed count + row count)."""
        count = self.fixed.size + self.row_count
        dtype = self.q_ff.dtype
        return self.solve(np.eye(count, dtype=dtype))

    def _factor_solve(self, rhs: NDArray) -> NDArray:
        rhs = np.asarray(rhs)
        if rhs.size == 0:
            return rhs.astype(np.result_type(rhs, self.q_ff.dtype))
        if self.factor is None:
            raise ValueError("the last refactorisation failed: the system is singular")
        if self.method == "ldl":
            try:
                if np.iscomplexobj(rhs):
                    return self.factor.solve(rhs.real) + 1j * self.factor.solve(rhs.imag)
                return self.factor.solve(rhs)
            except _InaccurateLDL as error:
                self._fall_back_to_lu(error)
        return self.factor.solve(rhs)


class _SuperLUKKT:
    """SuperLU of ``Q`` (symmetric mode) or of ``[[Q, G^H], [G, 0]]`` (threshold pivoting),
    with the KKT ordering of an earlier system of the same pattern reused."""

    def __init__(self, q_ff: sp.csc_matrix, g_f: sp.csr_matrix, probe: bool = True):
        self._order: NDArray[np.intp] | None = None  # a reused symmetric ordering
        row_count = g_f.shape[0]
        if row_count:
            key = _pattern_key(q_ff, g_f)
            known = _cached_ordering(key)
            # Indefinite: threshold pivoting (a diagonal pivot is kept while it is at least
            # 1 % of its column's largest entry) with COLAMD. On a 3,000-unknown border
            # sliding problem this fills 2.4 times less and factorises 6 times faster than
            # minimum degree on A^T + A with full partial pivoting.
            options = {"permc_spec": "COLAMD", "diag_pivot_thresh": 0.01}
            if known is not None:
                # The ordering of an earlier system with this pattern: assemble the
                # symmetrically permuted matrix and factorise it in its natural order
                # (COLAMD itself is a quarter of the factorisation time).
                self._order = known[0]
                options = {"permc_spec": "NATURAL", "diag_pivot_thresh": 0.01}
            system = _kkt_matrix(q_ff, g_f, None if known is None else known[1])
        else:
            system = q_ff
            options = {
                "permc_spec": "MMD_AT_PLUS_A",
                "diag_pivot_thresh": 0.0,
                "options": {"SymmetricMode": True},
            }
        # The matrix as factorised: permuted by self._order when that is set.
        self.system = system
        self.system_norm = float(abs(system).sum(axis=1).max()) if system.nnz else 1.0
        try:
            self.lu = spla.splu(system, panel_size=SUPERLU_PANEL_SIZE, **options)
        except RuntimeError as error:
            raise ValueError(
                f"the constrained system is singular ({error}): check that the constraints "
                "are independent and pin a similarity"
            ) from None
        if row_count and self._order is None:
            _remember_ordering(key, self.lu.perm_c)
        # A nearly zero pivot shows as a huge solution for a generic right-hand side: one
        # solve, where reading the pivots (U's diagonal) would copy all of U (1.5 ms of a
        # 10 ms factorisation at 1 MP).
        self.condition = None
        if probe and system.shape[0]:
            growth = _condition_probe(self.lu.solve, system.shape[0], system.dtype)
            if growth > CONDITION_LIMIT / self.system_norm:
                raise _vanishing_pivot()
            self.condition = growth * self.system_norm

    def solve(self, rhs: NDArray) -> NDArray:
        dtype = np.result_type(self.system.dtype, rhs.dtype)
        rhs = np.asarray(rhs, dtype=dtype)
        order = self._order
        if order is not None:
            rhs = rhs[order]  # the factorised system's unknown order
        if np.iscomplexobj(rhs) and not np.iscomplexobj(self.system.dtype.type(0)):
            solved = self.lu.solve(np.ascontiguousarray(rhs.real)) + (
                1j * self.lu.solve(np.ascontiguousarray(rhs.imag)))
        else:
            solved = self.lu.solve(rhs)
        _check_residual(self.system @ solved - rhs, solved, rhs, self.system_norm)
        if order is None:
            return solved
        y = np.empty_like(solved)
        y[order] = solved
        return y


class _QuasiDefiniteLDL:
    """LDL^T of ``K = [[Q + rho G^T G, G^T], [G, -delta I]]`` for the real KKT system
    ``[[Q, G^T], [G, 0]] [x; mu] = [b; g]``, solved with iterative refinement.

    ``Q`` is symmetric PSD, positive definite on the null space of ``G`` when the
    constraints pin the map, so ``H = Q + rho G^T G`` is positive definite and ``K``
    quasi-definite: an LDL^T exists in every order. This one pivots on the multipliers
    first (``D = -delta I``, no fill among them: each row couples only to ``x``), which
    leaves ``P = H + G^T G / delta``, and factorises ``P = L L^T`` by CHOLMOD's
    supernodal Cholesky (:mod:`cvxopt.cholmod`, fill-reducing ordering, dense blocks by
    BLAS). Its success is the inertia certificate: L negative pivots by construction, V
    positive ones exactly when ``P`` is positive definite, which it is exactly when ``H``
    is positive definite on the null space of ``G`` (Sylvester's law of inertia).
    ``[x; mu]`` also solves ``[[H, G^T], [G, 0]] [x; mu] = [b + rho G^T g; g]``, the
    system refined against.

    On the pipeline's 1 MP systems (3,272 unknowns, 352 border rows) the numeric
    factorisation takes 2.5-2.8 ms against 6.2-6.7 ms for qdldl's (simplicial) LDL^T of
    ``K`` plus 0.8 ms to read its pivots, with the same fill, and refinement reaches the
    same residual in the same 2-3 steps.
    """

    def __init__(self, q_ff: sp.csc_matrix, g_f: sp.csr_matrix, probe: bool = True,
                 scale: float | None = None, point_rows: int = 0):
        n, rows = q_ff.shape[0], g_f.shape[0]
        self._n = n
        self._g = g_f
        self._point_rows = point_rows
        self._g_t = g_f.T.tocsr()
        gram = (self._g_t @ g_f).tocsc() if rows else sp.csc_matrix((n, n))
        self._gram = gram
        self._gram_norm = _row_sum_norm(gram)
        self._g_norm = _row_sum_norm(g_f)
        self._g_t_norm = _row_sum_norm(self._g_t)
        # The pattern's symbolic analysis: from an earlier, collected system with the same
        # patterns of Q and G (a batch or a service sees one per image size), else new.
        self._key = _pattern_key(q_ff, g_f)
        self._symbolic = _take_symbolic(self._key) or _Symbolic(self._key)
        weakref.finalize(self, _give_back_symbolic, self._symbolic)
        self.refactor(q_ff, probe, scale)

    def refactor(self, q_ff: sp.csc_matrix, probe: bool = True,
                 scale: float | None = None) -> None:
        """Factorise for a new Q; numeric only if its pattern matches the last one. After
        a ValueError the system refuses to solve until a refactorisation succeeds.
        ``scale``: the norm ``delta`` is relative to, ``|Q|`` if None."""
        self._factored = False
        try:
            self._factorise(q_ff, probe, scale)
        except ValueError:
            self._factored = False
            raise

    def _factorise(self, q_ff: sp.csc_matrix, probe: bool, scale: float | None) -> None:
        n, rows = self._n, self._g.shape[0]
        self._q = q_ff
        q_norm = _row_sum_norm(q_ff, symmetric=True) or 1.0
        self._rho = self._rho_for(q_norm)
        self._delta = LDL_REGULARISATION * (scale or q_norm)
        self._tightenings = 0
        symbolic = self._symbolic
        if not (symbolic.factor is not None and _same_pattern(
                (q_ff.indptr, q_ff.indices), symbolic.q_pattern)):
            if symbolic.q_pattern is not None:
                # The pool's key of the new pattern. A symbolic never assembled is the
                # constructor's, keyed by this Q already (0.5 ms at 1 MP, each line job).
                symbolic.key = _pattern_key(q_ff, self._g)
            symbolic.assemble(q_ff, self._gram)
        self._numeric()
        # A bound of the row-sum norm of [[H, G^T], [G, 0]].
        self.system_norm = self._kkt_norm(q_norm)
        # With an extra term the probe reads the unknowns x alone, against the energy's
        # scale. A PSD term (a heavy line term) only stiffens H, so x's response to a
        # generic right-hand side shrinks, and a vanishing pivot of the energy on the
        # constraints' null space still makes it huge; but the multipliers' response
        # (G H^-1 G^T)^-1 and |K| grow with the term, and at line weights of 2048 and more
        # made well-posed photo systems read as singular. The norm it is weighed against
        # is the energy's system alone too: rho from |Q| with the term inflated it by up
        # to 60 times (a 13 x 38 image with lines read 2.8e12 against 4.7e10 without).
        self.condition = None
        if not probe:
            return
        probe_solve = functools.partial(self.solve, points_to_rounding=False)
        if scale is None:
            growth = _condition_probe(probe_solve, n + rows, np.float64)
            norm = self.system_norm
        else:
            growth = _condition_probe(probe_solve, n + rows, np.float64, n)
            norm = self._kkt_norm(scale)
        if growth > CONDITION_LIMIT / norm:
            raise _vanishing_pivot()
        self.condition = growth * norm

    def _numeric(self) -> None:
        """CHOLMOD's numeric factorisation of ``P`` for the current ``Q``, rho, delta."""
        symbolic, q_ff = self._symbolic, self._q
        # P's lower triangle in the order of the symbolic slots, summed into its CSC
        # entries: the pattern never depends on the values (explicit zeros stay).
        coupling = self._rho + 1.0 / self._delta if self._g.shape[0] else 0.0
        values = np.bincount(symbolic.slot, weights=np.concatenate([
            q_ff.data[symbolic.q_lower], coupling * self._gram.data[symbolic.gram_lower],
        ]), minlength=symbolic.entries)
        if not symbolic.factorise(values):
            self._factored = False
            raise ValueError(
                "the constrained system is singular (its LDL^T has fewer than "
                f"{self._n} positive pivots): check that the constraints are independent "
                "and pin a similarity on every connected part of the mesh"
            )
        self._factored = True

    def _rho_for(self, q_norm: float) -> float:
        """The augmentation ``rho = |Q| / |G|^2`` for ``|Q| = q_norm`` (0 without rows)."""
        return q_norm / self._g_norm**2 if self._g.shape[0] else 0.0

    def _kkt_norm(self, q_norm: float) -> float:
        """The row-sum bound of ``[[Q + rho G^T G, G^T], [G, 0]]`` for ``|Q| = q_norm``
        and its rho (:meth:`_rho_for`): the system's own for its own norm."""
        return max(q_norm + self._rho_for(q_norm) * self._gram_norm + self._g_t_norm,
                   self._g_norm)

    def _regularised_solve(self, rhs: NDArray) -> NDArray:
        """``K^-1 rhs``: ``x = P^-1 (t + G^T s / delta)``, ``mu = (G x - s) / delta``."""
        n = self._n
        top, bottom = rhs[:n], rhs[n:]
        if not bottom.size:
            return self._symbolic.solve(top)
        x = self._symbolic.solve(top + self._g_t @ (bottom / self._delta))
        return np.concatenate([x, (self._g @ x - bottom) / self._delta])

    def solve(self, rhs: NDArray, points_to_rounding: bool = True) -> NDArray:
        """``[x; mu]`` for ``[[Q, G^T], [G, 0]] [x; mu] = rhs``: (V + L,) or (V + L, k).

        Refinement contracts the error by about ``delta |(G H^-1 G^T)^-1|`` a step, and
        that Schur complement's inverse grows with the weights: a heavy line term with
        faces the fold-over rounds stiffened a thousandfold left it converging by 0.7-0.9
        a step, and the solve stalled. Then ``delta`` is made :data:`LDL_TIGHTENING`
        times smaller and ``P`` factorised again (numerically), at most
        :data:`LDL_TIGHTENINGS` times, before the stall is reported (and SuperLU tried).

        Rows of in-face points (the handles of :func:`retarget.pipeline.retarget`) are
        also refined to rounding on their own scale, ``|G| |x| + |g|``: measured against
        ``|K|`` alone, which a line term makes 1e5 and more, their residual passed for
        rounding at 1.5e-9 px on a stiffened photo system and at 5e-7 on a small mesh with
        a thousandfold weight spread. A solve with point rows whose refinement stalls or
        contracts by less than :data:`REFINEMENT_SLOW` a step is tightened at once (the
        border's rows alone keep the system's criterion: no extra steps in a job without
        handles). ``points_to_rounding=False`` (the condition probe, which reads only the
        solution's size) keeps the system's criterion for them too, so the probe leaves
        ``delta`` as the solves after it would find it without the probe (a solver that
        skips the probe gives the same bits).
        """
        while True:
            try:
                return self._refined_solve(rhs, points_to_rounding)
            except _InaccurateLDL:
                if self._tightenings >= LDL_TIGHTENINGS or not self._g.shape[0]:
                    raise
            self._delta /= LDL_TIGHTENING
            self._tightenings += 1
            self._numeric()

    def _refined_solve(self, rhs: NDArray, points_to_rounding: bool) -> NDArray:
        """:meth:`solve` at the current ``delta``."""
        if not self._factored:
            raise ValueError("the last refactorisation failed: the system is singular")
        rhs = np.asarray(rhs, dtype=np.float64)
        if rhs.ndim == 2:  # the columns one by one (each refined on its own)
            return np.stack([self.solve(column, points_to_rounding) for column in rhs.T],
                            axis=1)
        n = self._n
        b = rhs.copy()
        if self._g.shape[0]:
            b[:n] += self._rho * (self._g_t @ rhs[n:])
        scale_b = float(np.abs(b).max(initial=0.0))
        points = slice(n, n + self._point_rows)
        refine_points = self._point_rows > 0 and points_to_rounding
        scale_points = float(np.abs(b[points]).max(initial=0.0))
        solution = self._regularised_solve(b)
        # The best iterate and its residual (the check below reads it: no product again).
        best, best_norm, best_residual = solution, math.inf, None
        for _ in range(REFINEMENT_STEPS):
            residual = b - self._augmented_product(solution)
            size = float(np.abs(solution[:n]).max(initial=0.0))
            # Relative to the system's scale; the points' rows also to their own, which a
            # heavy term in |K| dwarfs (they passed for rounding at 1.5e-9 px).
            norm = float(np.abs(residual).max()) / max(self.system_norm * size + scale_b,
                                                       _TINY)
            if refine_points:
                norm = max(norm, float(np.abs(residual[points]).max()) / max(
                    self._g_norm * size + scale_points, _TINY))
            if (refine_points and math.isfinite(norm) and norm > REFINEMENT_SLOW * best_norm
                    and self._tightenings < LDL_TIGHTENINGS):
                # Stalling or too slow to reach rounding in the steps left (see solve):
                # factorised again with a smaller delta now rather than after them.
                raise _InaccurateLDL("refinement converges too slowly")
            if not math.isfinite(norm) or norm >= best_norm:
                if best_residual is None:  # the first iterate: best is this solution
                    best_residual = residual
                break  # refinement stalls: keep the best iterate, the check below judges
            best, best_norm, best_residual = solution, norm, residual
            if norm <= REFINEMENT_TOLERANCE:
                break
            solution = solution + self._regularised_solve(residual)
        if best_residual is None:
            best_residual = b - self._augmented_product(best)
        # The residual relative to the unknowns x, not the multipliers: dependent rows leave
        # the regularised system solvable, with multipliers growing like 1 / delta, while
        # the rows' residual stays of the order of the right-hand side.
        try:
            _check_residual(best_residual, best[:n], b, self.system_norm)
        except ValueError as error:
            raise _InaccurateLDL(str(error)) from None
        return best

    def _augmented_product(self, solution: NDArray) -> NDArray:
        """``[[H, G^T], [G, 0]] solution`` with ``H x = Q x + rho G^T (G x)``."""
        n = self._n
        x, mu = solution[:n], solution[n:]
        top = self._q @ x
        if self._g.shape[0]:
            gx = self._g @ x
            top += self._g_t @ (self._rho * gx + mu)
            return np.concatenate([top, gx])
        return top


class _Symbolic:
    """What a quasi-definite LDL^T keeps of a sparsity pattern: the CSC pattern of the
    lower triangle of ``P = H + G^T G / delta``, the slot of every contribution (Q,
    G^T G) in it, and CHOLMOD's symbolic analysis (ordering, supernodes) with the last
    numeric factor. Owned by one system at a time (:func:`_take_symbolic`)."""

    def __init__(self, key: bytes):
        self.key = key
        self.factor = None  # cvxopt's CHOLMOD factor, None until the first assembly
        self.q_pattern: tuple[NDArray, NDArray] | None = None

    def assemble(self, q_ff: sp.csc_matrix, gram: sp.csc_matrix) -> None:
        """The pattern for these Q and G^T G (the diagonal always stored) and its
        symbolic analysis."""
        n = q_ff.shape[0]
        self.factor = None
        self.q_pattern = (q_ff.indptr.copy(), q_ff.indices.copy())
        q_row, q_col = _csc_coordinates(q_ff)
        self.q_lower = np.flatnonzero(q_row >= q_col)
        gram_row, gram_col = _csc_coordinates(gram)
        self.gram_lower = np.flatnonzero(gram_row >= gram_col)
        q_keys = q_col[self.q_lower].astype(np.int64) * n + q_row[self.q_lower]
        gram_keys = gram_col[self.gram_lower].astype(np.int64) * n + gram_row[self.gram_lower]
        diagonal = np.arange(n, dtype=np.int64) * (n + 1)
        # Column-major keys of a canonical CSC matrix increase in storage order. G^T G
        # couples the vertices of a face, as Q does, so Q's pattern (with its diagonal)
        # usually holds it: then the slots are found by bisection, without sorting every
        # key again (2-3 ms at 1 MP, paid for each new pattern: each image's lines).
        gram_slot = np.searchsorted(q_keys, gram_keys)
        diagonal_slot = np.searchsorted(q_keys, diagonal)
        if (np.all(np.diff(q_keys) > 0) and _found(q_keys, gram_keys, gram_slot)
                and _found(q_keys, diagonal, diagonal_slot)):
            keys = q_keys
            self.slot = np.concatenate([np.arange(q_keys.size), gram_slot])
        else:
            keys, slot = np.unique(np.concatenate([q_keys, gram_keys, diagonal]),
                                   return_inverse=True)
            # The diagonal's slots are not summed: it is in the pattern only.
            self.slot = slot[: slot.size - n]
        self.entries = keys.size
        # Column-major keys are CSC order, in which cvxopt stores the matrix too, so a
        # refactorisation only replaces its values.
        # (Values given as an array: a scalar one made it 1.5 ms at 1 MP, not 1.0.)
        self.matrix = cvxopt.spmatrix(cvxopt.matrix(np.ones(keys.size)),
                                      cvxopt.matrix(keys % n), cvxopt.matrix(keys // n), (n, n))
        self.factor = cholmod.symbolic(self.matrix)

    def factorise(self, values: NDArray[np.float64]) -> bool:
        """CHOLMOD's numeric factorisation of P with these (CSC-ordered) values; False,
        and no factor kept, unless P is positive definite."""
        self.matrix.V = cvxopt.matrix(values)
        try:
            cholmod.numeric(self.matrix, self.factor)
        except ArithmeticError:
            return False
        pivots = np.asarray(cholmod.diag(self.factor))
        return bool(np.all(pivots > 0) and np.all(np.isfinite(pivots)))

    def solve(self, rhs: NDArray[np.float64]) -> NDArray[np.float64]:
        """``P^-1 rhs`` for a vector."""
        solution = cvxopt.matrix(np.ascontiguousarray(rhs, dtype=np.float64))  # a copy
        cholmod.solve(self.factor, solution)
        return np.asarray(solution).ravel()


def _found(keys: NDArray[np.int64], wanted: NDArray[np.int64],
           position: NDArray[np.intp]) -> bool:
    """Whether every ``wanted`` key is at its ``position`` (searchsorted) in ``keys``."""
    inside = position < keys.size
    return bool(np.all(inside) and np.array_equal(keys[position], wanted))


_SYMBOLIC: OrderedDict[bytes, list[_Symbolic]] = OrderedDict()
_SYMBOLIC_LOCK = threading.Lock()


def _take_symbolic(key: bytes) -> _Symbolic | None:
    """A free symbolic analysis of this pattern key, removed from the pool, or None."""
    with _SYMBOLIC_LOCK:
        free = _SYMBOLIC.get(key)
        if not free:
            return None
        symbolic = free.pop()
        if not free:
            del _SYMBOLIC[key]
        return symbolic


def _give_back_symbolic(symbolic: _Symbolic) -> None:
    """Return the symbolic analysis of a collected system to the pool (finalizer)."""
    if symbolic.factor is None:
        return
    with _SYMBOLIC_LOCK:
        free = _SYMBOLIC.setdefault(symbolic.key, [])
        _SYMBOLIC.move_to_end(symbolic.key)
        if len(free) < SYMBOLIC_PER_PATTERN:
            free.append(symbolic)
        while len(_SYMBOLIC) > ORDERING_CACHE_SIZE:
            _SYMBOLIC.popitem(last=False)


def _row_sum_norm(matrix: sp.spmatrix, symmetric: bool = False) -> float:
    """Largest absolute row sum (0 for an empty matrix). ``symmetric``: the matrix is
    (up to rounding: the norm serves as a scale), so a CSC one's column sums stand for
    its row sums.

    Summed over the stored entries, without the absolute copy and the product by ones
    that ``abs(matrix).sum(axis=1)`` makes: for the energy's block at 1 MP 0.09 ms
    against 0.23 ms, once every refactorisation (twice with a line term)."""
    if matrix.nnz == 0:
        return 0.0
    if matrix.format == "csc" and not symmetric:
        sums = np.bincount(matrix.indices, weights=np.abs(matrix.data),
                           minlength=matrix.shape[0])
        return float(sums.max())
    if matrix.format not in ("csr", "csc"):
        matrix = matrix.tocsr()
    # Rows (CSR) or columns (CSC, symmetric) with an entry: reduceat sums their runs.
    stored = np.flatnonzero(np.diff(matrix.indptr))
    return float(np.add.reduceat(np.abs(matrix.data), matrix.indptr[stored]).max())


def _csc_coordinates(matrix: sp.csc_matrix) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(row, column) of every stored entry of a CSC matrix, in storage order."""
    col = np.repeat(np.arange(matrix.shape[1]), np.diff(matrix.indptr))
    return matrix.indices.astype(np.intp), col


def _same_pattern(
    pattern: tuple[NDArray, NDArray], known: tuple[NDArray, NDArray] | None
) -> bool:
    return known is not None and all(
        a.shape == b.shape and np.array_equal(a, b) for a, b in zip(pattern, known, strict=True)
    )


class _InaccurateLDL(ValueError):
    """An LDL^T solve whose refinement stalled above the residual tolerance: the system
    is not shown singular (its inertia was right), only too ill-conditioned for the
    regularised factorisation, and SuperLU with pivoting is tried instead."""


def _vanishing_pivot() -> ValueError:
    return ValueError(
        "the constrained system is singular (a vanishing pivot): check that the "
        "constraints are independent (e.g. not more points in one face than it has "
        "vertices) and pin a similarity on every connected part of the mesh"
    )


def _check_residual(
    residual: NDArray, solved: NDArray, rhs: NDArray, system_norm: float
) -> None:
    """ValueError unless the solve is finite with a relative residual under tolerance."""
    scale = system_norm * np.abs(solved).max(initial=0.0) + np.abs(rhs).max(initial=0.0)
    if not np.all(np.isfinite(solved)) or np.abs(residual).max(initial=0.0) > (
        RESIDUAL_TOLERANCE * max(scale, np.finfo(float).tiny)
    ):
        raise ValueError(
            "the constrained system is singular or too ill-conditioned: check that the "
            "constraints are independent and pin a similarity"
        )


def _condition_probe(solve, size: int, dtype: np.dtype, unknowns: int | None = None) -> float:
    """``|x| / |b|`` (max norms) for ``system x = b``, ``b`` fixed and generic; inf if not
    finite. Times the norm of ``system``, a lower bound of its condition number. With
    ``unknowns``, only the first that many entries of ``x`` count (a KKT system's primal
    part)."""
    probe = np.random.default_rng(20261215).uniform(0.5, 1.5, size)
    probe[1::2] *= -1.0
    solution = solve(probe.astype(dtype))
    if unknowns is not None:
        solution = solution[:unknowns]
    growth = float(np.abs(solution).max() / np.abs(probe).max())
    return growth if math.isfinite(growth) else math.inf


def _real_form(matrix: sp.csr_matrix, extra: sp.csr_matrix | None = None) -> sp.csr_matrix:
    """``[[A, -B], [B, A]]`` for ``matrix = A + iB``, plus ``extra``: (2V, 2V) real
    symmetric."""
    a, b = matrix.real, matrix.imag
    form = sp.bmat([[a, -b], [b, a]], format="csr")
    return form if extra is None else (form + extra).tocsr()


def _check_extra(extra: sp.spmatrix | None, constraints: Constraints,
                 mirror_of: Callable[[sp.csr_matrix], NDArray[np.int64] | None] | None = None
                 ) -> sp.csr_matrix | None:
    """The extra real quadratic term of :class:`ConformalSolver`, checked, canonical (a
    copy if the caller's was not). ``mirror_of(extra)``: the mirrored entry of each of
    its entries when known for its pattern (:meth:`_QuadraticBlocks.extra_mirror`)."""
    if extra is None:
        return None
    if constraints.is_complex:
        raise ValueError(
            "extra needs a real problem (coordinate or row constraints): a real quadratic "
            "term is not complex linear")
    size = 2 * constraints.vertex_count
    try:
        result = sp.csr_matrix(extra, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"extra must be a ({size}, {size}) real matrix: {error}") from None
    if result.shape != (size, size):
        raise ValueError(f"extra must have shape ({size}, {size}), got {result.shape}")
    if result.nnz and not np.all(np.isfinite(result.data)):
        raise ValueError("extra must be finite")
    result = _canonical(result)
    scale = float(np.max(np.abs(result.data), initial=0.0))
    mirror = None if mirror_of is None else mirror_of(result)
    if mirror is not None:
        asymmetry = float(np.max(np.abs(result.data - result.data[mirror]), initial=0.0))
    else:
        difference = abs(result - result.T)
        asymmetry = float(difference.max()) if difference.nnz else 0.0
    if asymmetry > 1e-10 * scale:
        raise ValueError("extra must be symmetric")
    return result


def _canonical(matrix: sp.csr_matrix) -> sp.csr_matrix:
    """``matrix`` with sorted indices and no duplicates: itself, or a copy (never the
    caller's arrays sorted in place)."""
    if matrix.has_canonical_format:
        return matrix
    matrix = matrix.copy()
    matrix.sum_duplicates()
    return matrix


def _kkt_matrix(
    quadratic: sp.csc_matrix, rows: sp.csr_matrix, position: NDArray[np.intp] | None
) -> sp.csc_matrix:
    """``[[Q, G^H], [G, 0]]`` in CSC, its unknowns moved to ``position`` when given.

    One vectorised COO assembly of the permuted matrix, without the block matrix and its
    symmetric permutation as two more sparse copies. The blocks are disjoint and
    ``quadratic`` and ``rows`` have no duplicates, so the COO is canonical as it is; its
    two counting-sort conversions leave the CSC indices sorted, with no comparison sort.
    """
    n = quadratic.shape[0]
    size = n + rows.shape[0]
    q = quadratic.tocoo()
    g = rows.tocoo()
    row = np.concatenate([q.row, g.row + n, g.col])
    col = np.concatenate([q.col, g.col, g.row + n])
    data = np.concatenate([q.data, g.data, np.conj(g.data)])
    if position is not None:
        row = position[row]
        col = position[col]
    coo = sp.coo_matrix((data, (row, col)), shape=(size, size))
    coo.has_canonical_format = True
    return coo.tocsr().tocsc()


_ORDERINGS: LockedLRU[tuple[NDArray[np.intp], NDArray[np.intp]]] = LockedLRU(
    ORDERING_CACHE_SIZE)


def _pattern_key(*matrices: sp.csc_matrix | sp.csr_matrix) -> bytes:
    """A digest of compressed sparse matrices' shapes and patterns (sorted indices)."""
    digest = hashlib.blake2b(digest_size=16)
    for matrix in matrices:
        digest.update(f"{matrix.format}{matrix.shape}{matrix.indices.dtype}".encode())
        digest.update(np.ascontiguousarray(matrix.indptr).tobytes())
        digest.update(np.ascontiguousarray(matrix.indices).tobytes())
    return digest.digest()


def _cached_ordering(key: bytes) -> tuple[NDArray[np.intp], NDArray[np.intp]] | None:
    """``(order, position)`` of an earlier system with this pattern key, or None."""
    return _ORDERINGS.get(key)


def _remember_ordering(key: bytes, perm_c: NDArray) -> None:
    """Keep SuperLU's column ordering as a symmetric permutation: ``order`` (new -> old
    unknown) and ``position`` (old -> new, SuperLU's ``perm_c``)."""
    position = np.asarray(perm_c, dtype=np.intp).copy()
    order = np.empty(position.size, dtype=np.intp)
    order[position] = np.arange(position.size)
    _ORDERINGS.put(key, (order, position))


def _check_matrix(
    matrix: ArrayLike | sp.spmatrix, count: int, known: _QuadraticBlocks | None = None,
    *, hermitian: bool = True,
) -> sp.csr_matrix:
    """The energy matrix checked, as canonical complex CSR; Hermitian unless
    ``hermitian`` is False (:func:`_check_hermitian` later)."""
    try:
        result = sp.csr_matrix(matrix, dtype=np.complex128)
    except (TypeError, ValueError) as error:
        raise ValueError(f"matrix must be a (V, V) complex matrix: {error}") from None
    if result.shape != (count, count):
        raise ValueError(
            f"matrix must have shape ({count}, {count}) like the constraints, got {result.shape}"
        )
    if result.nnz and not np.all(np.isfinite(result.data)):
        raise ValueError("matrix must be finite")
    result = _canonical(result)
    if hermitian:
        _check_hermitian(result, known)
    return result


def _check_hermitian(matrix: sp.csr_matrix, known: _QuadraticBlocks | None = None) -> None:
    """ValueError unless the canonical ``matrix`` is Hermitian. With the pattern of
    ``known`` (a reweighted matrix of one mesh) every entry is compared with its
    mirrored one by ``known``'s map, without the transposed and subtracted copies."""
    scale = float(np.abs(matrix.data).max(initial=0.0))
    if known is not None and known.mirror is not None and known.matches(matrix):
        data = matrix.data
        asymmetry = float(np.abs(data - np.conj(data[known.mirror])).max(initial=0.0))
    else:
        difference = abs(matrix - matrix.conj().T)
        asymmetry = float(difference.max()) if difference.nnz else 0.0
    if asymmetry > 1e-10 * scale:
        raise ValueError("matrix must be Hermitian")


_BLOCKS: LockedLRU[_QuadraticBlocks] = LockedLRU(ORDERING_CACHE_SIZE)


def _shared_blocks(matrix: sp.csr_matrix, extra: sp.csr_matrix | None,
                   fixed: NDArray[np.intp], is_complex: bool) -> _QuadraticBlocks:
    """The index maps of this matrix pattern and these fixed unknowns: those an earlier
    solver made (every image of one size in a batch or the service has the same, and
    making them took 1.2 ms of a 1 MP job, the full Hermitian check 0.7 ms more), or new
    ones. Shared only without ``extra``: :meth:`_QuadraticBlocks.take_extra` changes a
    solver's own maps, and every image's lines make a pattern of their own."""
    if extra is not None:
        return _QuadraticBlocks(matrix, extra, fixed, is_complex)
    key = _pattern_key(matrix) + hashlib.blake2b(
        np.ascontiguousarray(fixed, dtype=np.int64), digest_size=16).digest() + bytes(
        [is_complex])
    blocks = _BLOCKS.get(key)
    if blocks is None:
        blocks = _QuadraticBlocks(matrix, None, fixed, is_complex)
        _BLOCKS.put(key, blocks)
    return blocks


def _point_groups(points: NDArray[np.complex128]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Group constraints by source point: (group of each, first member of each group)."""
    if points.size == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    extent = max(1.0, float(np.abs(points - points.mean()).max()))
    keys = np.round(points / (POINT_TOLERANCE * extent))
    _, first, group = np.unique(
        np.stack([keys.real, keys.imag], axis=1), axis=0, return_index=True, return_inverse=True
    )
    order = np.argsort(first)  # number groups by first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return rank[group.ravel()], first[order]


def _vertex_rows(rows: sp.csr_matrix) -> tuple[NDArray[np.bool_], NDArray[np.intp]]:
    """Rows that are a single unit entry, and that entry's column."""
    counts = np.diff(rows.indptr)
    single = counts == 1
    first = rows.indptr[:-1]
    vertex = np.where(single, rows.indices[np.minimum(first, max(rows.nnz - 1, 0))], -1)
    data = np.where(single, rows.data[np.minimum(first, max(rows.nnz - 1, 0))], 0)
    is_vertex = single & (np.abs(data - 1) <= 1e-12)
    return is_vertex, vertex


def _complex_similarities(constraints: Constraints) -> NDArray[np.complex128]:
    """Each point constraint applied to the similarities 1 and z: (K, 2).

    By constant and linear precision a barycentric row maps 1 to 1 and the source
    vertices z to the constraint's source point.
    """
    p = constraints.points
    return np.stack([np.ones_like(p), p], axis=1)


def _real_similarities(constraints: Constraints) -> NDArray[np.float64]:
    """Each real constraint applied to the similarities 1, i, z, iz: (2K + R, 4)."""
    p = np.concatenate(
        [
            constraints.points,
            constraints.points,
            constraints.coordinate_points,
            constraints.row_points,
        ]
    )
    axis = np.concatenate(
        [
            np.zeros(constraints.points.size),
            np.ones(constraints.points.size),
            constraints.coordinate_axes,
            constraints.row_axes,
        ]
    )
    fields = np.stack([np.ones_like(p), 1j * np.ones_like(p), p, 1j * p], axis=1)
    return np.where(axis[:, None] == 0, fields.real, fields.imag)


def _axis_rows(
    rows: sp.csr_matrix, axes: NDArray[np.intp], count: int
) -> sp.csr_matrix:
    """Real rows on u (axis 0) or v (axis 1) as rows of the real 2V form: (L, 2V)."""
    coo = rows.tocoo()
    return sp.csr_matrix(
        (coo.data, (coo.row, coo.col + count * axes[coo.row])), shape=(rows.shape[0], 2 * count)
    )


def _vector(values: ArrayLike, name: str, size: int, kind: type) -> NDArray:
    try:
        array = np.array(values, dtype=np.complex128 if kind is complex else np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a {kind.__name__} array: {error}") from None
    if array.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    return array


def _check_duplicates(values: NDArray, representative: NDArray[np.intp], name: str) -> None:
    _check_duplicates_pairs(values, np.arange(values.size), representative, name)


def _check_duplicates_pairs(
    values: NDArray, members: NDArray[np.intp], representatives: NDArray[np.intp], name: str
) -> None:
    if members.size == 0:
        return
    scale = max(1.0, float(np.abs(values).max(initial=0.0)))
    gap = np.abs(values[members] - values[representatives])
    if np.any(gap > DUPLICATE_TOLERANCE * scale):
        bad = members[np.argmax(gap)]
        raise ValueError(
            f"{name}: duplicated constraints (same source point or coordinate) must have "
            f"equal targets; constraint {int(bad)} disagrees"
        )
