"""A prepared retargeting problem, re-solved as handles move (paper §5.1, interactive use).

The solution is linear in the constraint values, so once the importance, the mesh, the
weights and the factorisation are made, moving a handle or changing the output size is a
pair of triangular solves and a render. :class:`Retargeter` keeps all of it.

Every update replays the fold-over stiffening of a fresh call: it runs
:func:`retarget.pipeline._solve_without_foldovers` from the importance's weights
(``RetargetResult.base_weights``) with a ``solve`` that reuses the factorisations held,
so it gives the vertices of a fresh :func:`~retarget.pipeline.retarget` with the same
handles and size, to rounding, whether or not rounds run. With ``floor="auto"`` a new
size brings its own floor, as in a fresh call: the base weights are rebuilt from the
faces' importance (:func:`~retarget.pipeline.base_face_weights`) and factorised anew
when it changes (it is 0.005 for every squeeze beyond about 1.32). A *draft* update
(``draft=True``, the frames of a drag) skips the rounds: one solve with the weights the
last update ended with.

What changes what:

- New targets of the same handles, or a new output size of the same floor (the border
  constraints keep their rows, only their values scale; with ``lines="auto"`` the
  bending term follows the size, a new factorisation): :meth:`ConformalSolver.solve`
  with new values, no factorisation, as long as the first solve folds no face over the
  target.
- A stiffening round (folds over the target): the energy matrix of the stiffened
  weights (with ``lines="auto"``, and the line term measured again on the solution
  before, as a fresh call does), factorised numerically (:meth:`ConformalSolver.refactor`)
  unless a factorisation of exactly those weights and that term is held. Up to
  :data:`FACTORISATIONS` are kept per handle layout, the base weights' always, the others
  least recently used first out (a drag that stiffens the same faces the same way solves
  with them again).
- A handle added, removed or moved on the *source*, or an axis freed: new constraint rows,
  so one new factorisation of the base energy matrix (no importance, no mesh); the
  stiffened ones of the old rows are dropped.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from collections import OrderedDict
from typing import Any

import cv2
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from retarget.constraints import (
    Constraints,
    combine_constraints,
    sliding_border,
    stretched_boundary,
)
from retarget.energy import conformal_energy_matrix
from retarget.importance import DEFAULT_GAMMA, squeeze_floor
from retarget.lines import DEFAULT_WEIGHT as DEFAULT_LINE_WEIGHT
from retarget.lines import line_bending
from retarget.pipeline import (
    REWEIGHT_PROBE_SPREAD,
    Handles,
    LineRemeasure,
    PointsLike,
    RetargetResult,
    WeightedSolve,
    _check_image,
    _measured_line_term,
    _relevant_folds,
    _rendered,
    _singleton_channel,
    _solve_without_foldovers,
    _TermSum,
    _with_channel_axis,
    base_face_weights,
    check_points,
    handle_constraints,
    retarget,
    target_size,
    upright_term,
)
from retarget.solve import ConformalSolver

__all__ = ["Retargeter"]

#: Smallest preview side in pixels.
MIN_PREVIEW = 16
#: Previews at less than this scale render from a source shrunk to their scale.
PREVIEW_SHRINK = 0.75
#: Most factorisations kept per handle layout: the base weights' and those of stiffened
#: weight sets met in earlier updates.
FACTORISATIONS = 8
#: Estimated bytes of one factorisation, relative to the energy matrix's.
FACTORISATION_BYTES = 4


class Retargeter:
    """A retargeting problem prepared once, re-solved and re-rendered by :meth:`update`.

    Parameters
    ----------
    image : (H, W[, channels]) array
        As for :func:`~retarget.pipeline.retarget`.
    aspect, size
        The first output size, as for :func:`~retarget.pipeline.retarget`.
    points : sequence of ((x, y), (x', y')), optional
        The first handles (pixel coordinates), as for
        :func:`~retarget.pipeline.retarget`.
    **options
        The other keyword options of :func:`~retarget.pipeline.retarget` (``mesh``,
        ``coordinates``, ``cell``, ``boundary``, ``importance``, ``importance_map``,
        ``protect_mask``, ``importance_mode``, ``floor``, ``gamma``, ``interpolation``,
        ``accuracy``, ``threads``, ``lines``, ``line_min_length``, ``line_weight``,
        ``upright``), fixed for the object's life. ``crop`` is not taken: the prepared
        problem never crops.

    Attributes
    ----------
    result : RetargetResult
        The prepared (first) solve and render.
    size : (width, height)
        The current output size.

    Raises
    ------
    ValueError
        As :func:`~retarget.pipeline.retarget`, naming the parameter.

    Examples
    --------
    >>> editor = Retargeter(image, aspect="1:1")                       # doctest: +SKIP
    >>> editor.update(points=[((120, 80), (90, 80))]).image            # doctest: +SKIP
    """

    def __init__(
        self,
        image: ArrayLike,
        *,
        aspect: float | str | None = None,
        size: tuple[int, int] | None = None,
        points: PointsLike | None = None,
        **options: Any,
    ) -> None:
        if "crop" in options:
            raise ValueError("crop is not an option of Retargeter: it never crops")
        self._source = _check_image(image)
        self._singleton = _singleton_channel(image)  # results keep a (H, W, 1) layout
        self.result = _with_channel_axis(retarget(
            self._source, aspect=aspect, size=size, points=points, crop="none", **options),
            self._singleton)
        self._coordinates = options.get("coordinates", "mean_value")
        self._boundary = options.get("boundary", "sliding")
        self._render_options = (options.get("interpolation", "bilinear"),
                                options.get("accuracy", "fast"), options.get("threads"))
        rows, cols = self._source.shape[:2]
        self.size = (int(self.result.image.shape[1]), int(self.result.image.shape[0]))
        self._handles = check_points(points, (cols, rows), self.size)
        mesh = self.result.mesh
        self._base_weights = self.result.base_weights
        self._matrix = conformal_energy_matrix(mesh, self._coordinates, self._base_weights)
        # floor="auto" depends on the output size (squeeze_floor): the base weights are
        # rebuilt for a new size, as a fresh call at that size would build them.
        self._floor_option = options.get("floor", "auto")
        self._gamma = float(options.get("gamma", DEFAULT_GAMMA))
        self._floor = float(self.result.diagnostics["floor"])
        # The turning term (upright_term), as the prepared call had it: part of every
        # factorisation's extra term, with the line term.
        self._upright = float(self.result.diagnostics["upright"])
        self._extra = _TermSum(self._turning(self._floor))
        # The line-bending term of the prepared call (the pipeline's, from its segments);
        # it depends on the output size through the warp it is measured on
        # (_constraints_for makes it for every size).
        self._line_weight = float(options.get("line_weight", DEFAULT_LINE_WEIGHT))
        self._line_matrix: sp.csr_matrix | None = None
        self._remeasure: LineRemeasure | None = None
        self._frame_size: tuple[int, int] | None = None
        self._frame: Constraints | None = None
        self._constraints: Constraints | None = None
        # Factorisations of the current layout by their weights and line term
        # (_factor_key), LRU order, each with its energy matrix, weights and line term.
        self._factors: OrderedDict[bytes, _Held] = OrderedDict()
        self._layout: tuple | None = None
        self._shrunk: tuple[tuple[int, int], NDArray] | None = None
        self._constraints_for(self._handles, self.size)

    @property
    def nbytes(self) -> int:
        """Approximate memory held at most, in bytes: the source, the prepared result's
        arrays, and :data:`FACTORISATIONS` energy matrices with (an estimate)
        :data:`FACTORISATION_BYTES` times that for each factorisation."""
        result = self.result
        arrays = (self._source, result.image, result.importance, result.mesh.vertices,
                  result.mesh.faces, result.deformed, result.weights, self._base_weights,
                  result.face_importance, result.face_protection)
        matrix = self._matrix.data.nbytes + self._matrix.indices.nbytes
        return int(sum(a.nbytes for a in arrays)
                   + FACTORISATIONS * (1 + FACTORISATION_BYTES) * matrix)

    @property
    def coordinates(self) -> str:
        """The barycentric family of the energy and of the handles' rows."""
        return self._coordinates

    @property
    def handles(self) -> Handles | None:
        """The current handles, in area coordinates (None when there are none)."""
        return self._handles

    @property
    def mesh(self):
        """The source mesh, in area coordinates (as ``RetargetResult.mesh``)."""
        return self.result.mesh

    def update(
        self,
        points: PointsLike | None = None,
        *,
        size: tuple[int, int] | None = None,
        aspect: float | str | None = None,
        preview: int | None = None,
        draft: bool = False,
    ) -> RetargetResult:
        """Re-solve for new handles and/or a new output size, and render.

        Parameters
        ----------
        points : sequence of ((x, y), (x', y')), optional
            The handles now (pixel coordinates of the input and of the output at ``size``);
            the current ones when None, none when empty.
        size : (width, height), optional
            A new output size; or ``aspect``, as for :func:`~retarget.pipeline.retarget`.
            The current size when neither is given.
        preview : int, optional
            Render at most this many pixels on the longer side (the solve stays at
            ``size``: ``deformed`` and the handles are in full-size coordinates).
        draft : bool
            Skip the fold-over stiffening: one solve with the factorisation of the weights
            the last update ended with (no factorisation unless the handles' rows
            changed), for the frames of a drag. It may differ from a fresh call where the
            fold-over rounds would change the weights (``folded_faces`` says where folds
            remain); the default replays the rounds exactly.

        Returns
        -------
        result : RetargetResult
            ``image`` at the preview or full size; ``deformed`` in output area
            coordinates of ``size``, and ``weights`` and ``energy``, as a fresh
            :func:`~retarget.pipeline.retarget` with these handles gives them;
            ``timings`` ``solve`` (with the stiffening rounds and their factorisations),
            ``render``, ``total``; ``diagnostics`` ``stiffening_rounds``,
            ``factorisations`` (made by this update: a new one for new rows, a numeric
            refactorisation for each stiffened weight set not held), ``refactored``
            (``factorisations > 0``), ``held_factorisations``, ``folded_faces``, the
            render's (``flipped_faces``, ``overlapping_faces``, ``uncovered_pixels`` ...,
            as :func:`~retarget.pipeline.retarget` gives them), ``preview_scale``,
            ``draft``, ``floor``.

        Raises
        ------
        ValueError
            Naming ``points``, ``size``, ``aspect`` or ``preview``.
        """
        started = time.perf_counter()
        rows, cols = self._source.shape[:2]
        if size is None and aspect is None:
            out_size = self.size
        else:
            out_size = target_size(cols, rows, aspect=aspect, size=size)
        if not isinstance(draft, bool | np.bool_):
            raise ValueError(f"draft must be True or False, got {draft!r}")
        if preview is not None and (isinstance(preview, bool) or not isinstance(
                preview, int | np.integer) or preview < MIN_PREVIEW):
            raise ValueError(f"preview must be an integer of at least {MIN_PREVIEW} pixels, "
                             f"got {preview!r}")
        handles = self._handles if points is None else check_points(
            points, (cols, rows), out_size)
        self._reweight_for(out_size)
        factorisations = int(self._constraints_for(handles, out_size))
        frame = self._frame
        targets, row_values = frame.targets, frame.row_values
        if handles is not None:
            both = ~np.isnan(handles.target_x) & ~np.isnan(handles.target_y)
            targets = np.concatenate(
                [targets, handles.target_x[both] + 1j * handles.target_y[both]])
            free_y = np.isnan(handles.target_y[~both])
            row_values = np.concatenate([row_values, np.where(
                free_y, handles.target_x[~both], handles.target_y[~both])])
        made = [factorisations]
        mesh = self.result.mesh
        values = (targets, frame.coordinate_values, row_values)
        try:
            if draft:
                # The weights and line term the last update ended with: the most recently
                # used held factorisation (the base one after new rows).
                last = self._factors[next(reversed(self._factors))]
                weights = last.weights.copy()
                deformed, matrix = self._held_solve(values, made)(weights, last.line_matrix)
                rounds = 0
            else:
                deformed, weights, matrix, rounds = _solve_without_foldovers(
                    mesh, self._coordinates, self._base_weights, self._constraints,
                    float(out_size[0]), float(out_size[1]), self._line_matrix,
                    solve=self._held_solve(values, made), remeasure=self._remeasure,
                )
        except ValueError as error:
            if handles is None:
                raise
            raise ValueError(f"points contradict each other or the border: {error}") from None
        self._handles, self.size = handles, out_size
        solved = time.perf_counter()

        out_width, out_height = out_size
        scale = 1.0 if preview is None else min(1.0, preview / max(out_width, out_height))
        shown = (max(2, round(out_width * scale)), max(2, round(out_height * scale)))
        sx, sy = shown[0] / out_width, shown[1] / out_height
        source, (fx, fy) = self._source_for(scale)
        image, rendered = _rendered(
            source, dataclasses.replace(
                mesh, vertices=fx * mesh.vertices.real + 1j * fy * mesh.vertices.imag),
            sx * deformed.real + 1j * sy * deformed.imag, shown, self._coordinates,
            *self._render_options,
        )
        finished = time.perf_counter()
        folded = _relevant_folds(deformed[mesh.faces], float(out_width), float(out_height))
        diagnostics = {
            "stiffening_rounds": rounds,
            "factorisations": made[0],
            "refactored": made[0] > 0,
            "held_factorisations": len(self._factors),
            "folded_faces": int(folded.sum()),
            **rendered,
            "preview_scale": (sx, sy),
            "draft": bool(draft),
            "floor": self._floor,
            "faces": int(mesh.faces.shape[0]),
            "vertices": int(mesh.vertices.shape[0]),
        }
        lines = self.result.lines
        return _with_channel_axis(dataclasses.replace(
            self.result, image=image, deformed=deformed, weights=weights,
            energy=float(np.real(np.vdot(deformed, matrix @ deformed))),
            line_bending=(line_bending(mesh, deformed, lines, self._coordinates)
                          if lines.shape[0] else self.result.line_bending),
            timings={"solve": solved - started, "render": finished - solved,
                     "total": finished - started},
            diagnostics=diagnostics, crop_window=(0.0, 0.0, float(out_width),
                                                  float(out_height)),
        ), self._singleton)

    # ---------------------------------------------------------------------- internals

    def _source_for(self, scale: float) -> tuple[NDArray, tuple[float, float]]:
        """The source to render a preview at ``scale`` from, and its scale per axis.

        Below :data:`PREVIEW_SHRINK` the source is shrunk by area averaging to the
        preview's scale (kept for the next update at that scale): sampling the full image
        at a coarse step would alias, and the smaller image renders faster (a 512 px
        preview of a 1 MP photo: 27 -> 22 ms in one measurement).
        """
        if scale >= PREVIEW_SHRINK:
            return self._source, (1.0, 1.0)
        rows, cols = self._source.shape[:2]
        size = (max(2, round(cols * scale)), max(2, round(rows * scale)))
        if self._shrunk is None or self._shrunk[0] != size:
            self._shrunk = (size, cv2.resize(self._source, size, interpolation=cv2.INTER_AREA))
        return self._shrunk[1], (size[0] / cols, size[1] / rows)

    def _reweight_for(self, out_size: tuple[int, int]) -> None:
        """With ``floor="auto"``, the base weights of this output size (dropping the held
        factorisations when the floor changes)."""
        if self._floor_option != "auto":
            return
        rows, cols = self._source.shape[:2]
        floor = squeeze_floor(out_size[0] / cols, out_size[1] / rows)
        if floor == self._floor:
            return
        result = self.result
        self._base_weights = base_face_weights(
            result.mesh, result.face_importance, result.face_protection, floor, self._gamma,
            keeps_lines=bool(result.lines.shape[0]) and self._line_weight > 0)
        self._matrix = conformal_energy_matrix(result.mesh, self._coordinates,
                                               self._base_weights)
        self._floor = floor
        self._extra = _TermSum(self._turning(floor))
        self._factors.clear()

    def _turning(self, floor: float) -> sp.csr_matrix | None:
        """The turning term of this floor, of the weights without the line term's boost
        on objects (as :func:`~retarget.pipeline.retarget` makes it)."""
        result = self.result
        return upright_term(result.mesh, base_face_weights(
            result.mesh, result.face_importance, result.face_protection, floor, self._gamma),
            floor, self._upright)

    def _line_term(self, out_size: tuple[int, int]
                   ) -> tuple[sp.csr_matrix, LineRemeasure] | None:
        """The prepared call's line-bending term for an output of ``out_size``, and its
        remeasure for the fold-over rounds, as a fresh call makes them
        (:func:`~retarget.pipeline.line_term`: on the warp of the current frame and base
        weights)."""
        if not self.result.lines.shape[0] or self._line_weight == 0:
            return None
        matrix, _, remeasure = _measured_line_term(
            self.result.mesh, self.result.lines, self._coordinates, self._line_weight,
            self._frame, self._base_weights, out_size, self._extra)
        return matrix, remeasure

    def _constraints_for(self, handles: Handles | None, out_size: tuple[int, int]) -> bool:
        """Make the constraints of these handles current; True if that factorised anew.

        The frame (border) is rebuilt for a new size, its rows unchanged. New handle rows
        drop the held factorisations and factorise the base energy matrix under them.
        """
        if out_size != self._frame_size:
            width, height = float(out_size[0]), float(out_size[1])
            mesh = self.result.mesh
            self._frame = (sliding_border(mesh, width, height, self._coordinates)
                           if self._boundary == "sliding" else
                           stretched_boundary(mesh, width, height))
            term = self._line_term(out_size)
            if term is not None:
                # The bending term measures across each line's image in the warp of
                # this size: a new matrix, factorised afresh.
                self._line_matrix, self._remeasure = term
                self._factors.clear()
            self._frame_size = out_size
        # The rows depend on the handles' sources and on which axes are pinned only.
        layout = (() if handles is None else (
            handles.sources.tobytes(), np.isnan(handles.target_x).tobytes(),
            np.isnan(handles.target_y).tobytes()))
        if self._factors and layout == self._layout:
            return False
        constraints = self._frame
        if handles is not None:
            constraints = combine_constraints(
                constraints, handle_constraints(self.result.mesh, handles, self._coordinates))
        try:
            solver = ConformalSolver(self._matrix, constraints,
                                     extra=self._extra(self._line_matrix))
        except ValueError as error:
            if handles is None:
                raise
            raise ValueError(f"points contradict each other or the border: {error}") from None
        self._factors.clear()
        self._factors[_factor_key(self._base_weights, self._line_matrix)] = _Held(
            solver, self._matrix, self._base_weights, self._line_matrix)
        self._constraints, self._layout = constraints, layout
        return True

    def _held_solve(self, values: tuple[NDArray, NDArray, NDArray], made: list[int]
                    ) -> WeightedSolve:
        """The ``solve`` of :func:`~retarget.pipeline._solve_without_foldovers` for these
        constraint values (targets, coordinate values, row values): a held factorisation
        of the weights and line term if there is one, else the least recently used
        stiffened one refactorised numerically (or a new solver while fewer than
        :data:`FACTORISATIONS` are held). ``made[0]`` counts the factorisations."""
        base = _factor_key(self._base_weights, self._line_matrix)
        last_line = self._line_matrix  # the line term of the last call (None: unchanged)

        def solve(weights: NDArray[np.float64], line_matrix: sp.csr_matrix | None = None
                  ) -> tuple[NDArray[np.complex128], sp.csr_matrix]:
            nonlocal last_line
            if line_matrix is None:
                line_matrix = last_line
            last_line = line_matrix
            key = _factor_key(weights, line_matrix)
            held = self._factors.get(key)
            if held is None:
                matrix = conformal_energy_matrix(self.result.mesh, self._coordinates,
                                                 weights)
                stiffened = [k for k in self._factors if k != base]
                if len(self._factors) < FACTORISATIONS or not stiffened:
                    solver = ConformalSolver(matrix, self._constraints,
                                             extra=self._extra(line_matrix))
                else:  # out before a failed refactorisation could leave it broken
                    old = self._factors.pop(stiffened[0])
                    solver = old.solver
                    # A positive reweighting of the system it held: the probe as the
                    # pipeline's rounds run it (REWEIGHT_PROBE_SPREAD).
                    ratio = weights / old.weights
                    solver.refactor(matrix, extra=self._extra(line_matrix), probe=bool(
                        ratio.max() > REWEIGHT_PROBE_SPREAD * ratio.min()))
                made[0] += 1
                held = self._factors[key] = _Held(solver, matrix, weights.copy(),
                                                  line_matrix)
            self._factors.move_to_end(key)
            return held.solver.solve(*values), held.matrix

        return solve


@dataclasses.dataclass(frozen=True)
class _Held:
    """A held factorisation: its solver, energy matrix, weights and line term."""

    solver: ConformalSolver
    matrix: sp.csr_matrix
    weights: NDArray[np.float64]
    line_matrix: sp.csr_matrix | None


def _factor_key(weights: NDArray[np.float64], line_matrix: sp.csr_matrix | None) -> bytes:
    """The key of a factorisation: its weights' bytes and a digest of its line term's
    values (every line term of a Retargeter has one pattern, the fold-over rounds'
    remeasured ones too)."""
    if line_matrix is None:
        return weights.tobytes()
    return weights.tobytes() + hashlib.blake2b(
        np.ascontiguousarray(line_matrix.data), digest_size=16).digest()
