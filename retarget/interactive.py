"""A prepared retargeting problem, re-solved as handles move (paper §5.1, interactive use).

The solution is linear in the constraint values, so once the importance, the mesh, the
weights and the factorisation are made, moving a handle or changing the output size is a
pair of triangular solves and a render. :class:`Retargeter` keeps all of it.

What changes what:

- New targets of the same handles, or a new output size (the border constraints keep
  their rows, only their values scale): :meth:`ConformalSolver.solve` with new values,
  no factorisation.
- A handle added, removed or moved on the *source*, or an axis freed: new constraint rows,
  so one new factorisation of the same energy matrix (no importance, no mesh).

The weights are those of the prepared solve, after its fold-over stiffening
(:func:`retarget.pipeline.retarget`), and are not stiffened again on update: an update
is exactly the fresh :func:`~retarget.pipeline.retarget` with the same handles when the
fresh call needs no stiffening either (``diagnostics["stiffening_rounds"] == 0``), and
otherwise a close preview; faces that fold over on an update are counted in
``diagnostics["folded_faces"]``. With ``floor="auto"`` the floor of the prepared size is
kept across size changes. For the final image at full quality, call
:func:`~retarget.pipeline.retarget` with the handles.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from retarget.constraints import (
    Constraints,
    combine_constraints,
    sliding_border,
    stretched_boundary,
)
from retarget.energy import conformal_energy_matrix
from retarget.pipeline import (
    Handles,
    PointsLike,
    RetargetResult,
    _check_image,
    _relevant_folds,
    check_points,
    handle_constraints,
    retarget,
    target_size,
)
from retarget.render import render
from retarget.solve import ConformalSolver

__all__ = ["Retargeter"]

#: Smallest preview side in pixels.
MIN_PREVIEW = 16
#: Previews at less than this scale render from a source shrunk to their scale.
PREVIEW_SHRINK = 0.75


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
        ``accuracy``, ``threads``), fixed for the object's life. ``crop`` is not taken:
        the prepared problem never crops.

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
        self.result = retarget(self._source, aspect=aspect, size=size, points=points,
                               crop="none", **options)
        self._coordinates = options.get("coordinates", "mean_value")
        self._boundary = options.get("boundary", "sliding")
        self._render_options = {key: options[key] for key in
                                ("interpolation", "accuracy", "threads") if key in options}
        rows, cols = self._source.shape[:2]
        self.size = (int(self.result.image.shape[1]), int(self.result.image.shape[0]))
        self._handles = check_points(points, (cols, rows), self.size)
        mesh = self.result.mesh
        self._matrix = conformal_energy_matrix(mesh, self._coordinates, self.result.weights)
        self._frame_size: tuple[int, int] | None = None
        self._frame: Constraints | None = None
        self._solver: ConformalSolver | None = None
        self._layout: tuple | None = None
        self._shrunk: tuple[tuple[int, int], NDArray] | None = None
        self._solver_for(self._handles, self.size)

    @property
    def nbytes(self) -> int:
        """Approximate memory held, in bytes: the source, the prepared result's arrays,
        the energy matrix and (an estimate) four times that for the factorisation."""
        result = self.result
        arrays = (self._source, result.image, result.importance, result.mesh.vertices,
                  result.mesh.faces, result.deformed, result.weights)
        matrix = self._matrix.data.nbytes + self._matrix.indices.nbytes
        return int(sum(a.nbytes for a in arrays) + 5 * matrix)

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

        Returns
        -------
        result : RetargetResult
            ``image`` at the preview or full size; ``deformed`` in output area
            coordinates of ``size``; ``timings`` ``solve`` (with a factorisation only
            when the handles' rows changed), ``render``, ``total``; ``diagnostics``
            ``refactored`` (bool), ``folded_faces``, ``flipped_faces``,
            ``uncovered_pixels``, ``preview_scale``.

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
        if preview is not None and (isinstance(preview, bool) or not isinstance(
                preview, int | np.integer) or preview < MIN_PREVIEW):
            raise ValueError(f"preview must be an integer of at least {MIN_PREVIEW} pixels, "
                             f"got {preview!r}")
        handles = self._handles if points is None else check_points(
            points, (cols, rows), out_size)
        solver, refactored = self._solver_for(handles, out_size)
        frame = self._frame
        targets, row_values = frame.targets, frame.row_values
        if handles is not None:
            both = ~np.isnan(handles.target_x) & ~np.isnan(handles.target_y)
            targets = np.concatenate(
                [targets, handles.target_x[both] + 1j * handles.target_y[both]])
            free_y = np.isnan(handles.target_y[~both])
            row_values = np.concatenate([row_values, np.where(
                free_y, handles.target_x[~both], handles.target_y[~both])])
        deformed = solver.solve(targets, frame.coordinate_values, row_values)
        self._handles, self.size = handles, out_size
        solved = time.perf_counter()

        out_width, out_height = out_size
        scale = 1.0 if preview is None else min(1.0, preview / max(out_width, out_height))
        shown = (max(2, round(out_width * scale)), max(2, round(out_height * scale)))
        sx, sy = shown[0] / out_width, shown[1] / out_height
        half = 0.5 + 0.5j  # area coordinates -> pixel-centre coordinates
        mesh = self.result.mesh
        source, (fx, fy) = self._source_for(scale)
        rendered = render(
            source, dataclasses.replace(
                mesh, vertices=fx * mesh.vertices.real + 1j * fy * mesh.vertices.imag - half),
            sx * deformed.real + 1j * sy * deformed.imag - half, (shown[1], shown[0]),
            self._coordinates, **self._render_options,
        )
        finished = time.perf_counter()
        folded = _relevant_folds(deformed[mesh.faces], float(out_width), float(out_height))
        diagnostics = {
            "refactored": refactored,
            "folded_faces": int(folded.sum()),
            "flipped_faces": int(rendered.flipped_faces.size),
            "uncovered_pixels": int(rendered.uncovered_pixels),
            "preview_scale": (sx, sy),
            "faces": int(mesh.faces.shape[0]),
            "vertices": int(mesh.vertices.shape[0]),
        }
        return dataclasses.replace(
            self.result, image=rendered.image, deformed=deformed,
            energy=float(np.real(np.vdot(deformed, self._matrix @ deformed))),
            timings={"solve": solved - started, "render": finished - solved,
                     "total": finished - started},
            diagnostics=diagnostics, crop_window=(0.0, 0.0, float(out_width),
                                                  float(out_height)),
        )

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

    def _solver_for(
        self, handles: Handles | None, out_size: tuple[int, int]
    ) -> tuple[ConformalSolver, bool]:
        """The solver for these handles' rows (reused when only values changed)."""
        if out_size != self._frame_size:
            width, height = float(out_size[0]), float(out_size[1])
            mesh = self.result.mesh
            self._frame = (sliding_border(mesh, width, height, self._coordinates)
                           if self._boundary == "sliding" else
                           stretched_boundary(mesh, width, height))
            self._frame_size = out_size
        # The rows depend on the handles' sources and on which axes are pinned only.
        layout = (() if handles is None else (
            handles.sources.tobytes(), np.isnan(handles.target_x).tobytes(),
            np.isnan(handles.target_y).tobytes()))
        if self._solver is not None and layout == self._layout:
            return self._solver, False
        constraints = self._frame
        if handles is not None:
            constraints = combine_constraints(
                constraints, handle_constraints(self.result.mesh, handles, self._coordinates))
        try:
            solver = ConformalSolver(self._matrix, constraints)
        except ValueError as error:
            if handles is None:
                raise
            raise ValueError(f"points contradict each other or the border: {error}") from None
        self._solver, self._layout = solver, layout
        return solver, True
