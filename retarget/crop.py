"""Crop and warp together: where the content cannot fit, cut unimportant margins.

The conformal energy does not penalise uniform scaling, so when the important content is
wider than the target (3:2 -> 9:16) the warp keeps its shape only by shrinking it, or
keeps its size and squashes it. Cropping unimportant margins lets it stay large and keep
its proportions (in the RetargetMe study of Rubinstein et al. 2010 plain cropping ranked
near the top and the multi-operator method, crop + scale + seams, first).

Formulation, in the paper's framework. The map is solved onto a *wider* target: along
the squeezed axis the target rectangle of length ``L'`` becomes ``L' / (1 - k)`` for a cut
fraction ``k``, the other axis unchanged, and the output is the window of length ``L'``
of that map that loses the least importance. The wider targets differ only in the
values of the boundary constraints, not in the energy or the constraints' pattern, so
one factorisation serves every candidate ``k`` (the solution is linear in the constraint
values; paper §5.1). Each candidate is scored by

    distortion + SHRINK_WEIGHT * shrinking + LOST_WEIGHT * lost + CUT_WEIGHT * k

- *distortion*: the importance-weighted mean of ``sigma_max / sigma_min - 1`` over the
  faces in the window (:func:`retarget.energy.face_distortion`);
- *shrinking*: the importance-weighted mean of ``1 - area ratio`` of those faces beyond
  :data:`SHRINK_TOLERANCE`, the area ratio against the scale of the kept axis (a
  conformal map may keep a shape by shrinking it);
- *lost*: the fraction of the total importance mass (importance x area) outside the
  window;
- ``k`` itself, so that nothing is cut for nothing.

A window is allowed only if no face of an object (importance at least
:data:`OBJECT_LEVEL`) or of a protected region straddles a cut, and, for ``"auto"``,
if it loses at most :data:`LOST_LIMIT` of the importance. ``k = 0`` (no crop) is always
allowed, so the warp alone is the fallback. Ties in the window's position go to the
centre, so an image of uniform importance is cut symmetrically or not at all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from retarget.energy import face_distortion
from retarget.mesh import Mesh

__all__ = [
    "AUTO_MAX_CUT",
    "LOST_LIMIT",
    "OBJECT_LEVEL",
    "CropChoice",
    "check_crop",
    "cut_fractions",
    "score_window",
]

#: The most of the squeezed axis ``crop="auto"`` may cut.
AUTO_MAX_CUT = 0.5
#: Largest cut a number may ask for.
MAX_CUT = 0.5
#: Importance from which a face counts as part of an object: never cut through.
OBJECT_LEVEL = 0.5
#: Largest fraction of the importance ``crop="auto"`` may cut away.
LOST_LIMIT = 0.10
#: Weights of the score (see the module notes).
SHRINK_WEIGHT = 0.5
#: Shrinking of important faces (area lost) that costs nothing: a moderate change
#: (4:3 -> 1:1) shrinks objects by about a quarter, and there nothing should be cut.
SHRINK_TOLERANCE = 0.3
LOST_WEIGHT = 2.0
CUT_WEIGHT = 0.1
#: Cut fractions tried between none and the most allowed.
CANDIDATES = 6
#: Window positions tried along the cut axis.
POSITIONS = 129


def check_crop(crop: str | float | None) -> str | float:
    """``"none"``, ``"auto"`` or a number in [0, 0.5].

    Raises
    ------
    ValueError
        Naming ``crop``, for anything else (a negative, over 0.5, NaN, another string).
    """
    if crop is None:
        return "none"
    if isinstance(crop, str):
        text = crop.strip().lower()
        if text in ("none", "auto"):
            return text
        try:
            crop = float(text)
        except ValueError:
            raise ValueError(
                f"crop must be 'none', 'auto' or a number in [0, {MAX_CUT:g}], got {crop!r}"
            ) from None
    if isinstance(crop, bool) or not isinstance(crop, int | float | np.integer | np.floating):
        raise ValueError(f"crop must be 'none', 'auto' or a number, got {type(crop).__name__}")
    value = float(crop)
    if not (math.isfinite(value) and 0.0 <= value <= MAX_CUT):
        raise ValueError(f"crop must be in [0, {MAX_CUT:g}], got {crop!r}")
    return value


def cut_fractions(crop: str | float, source_length: float, target_length: float) -> NDArray:
    """The cut fractions ``k`` to try: from 0 to the most allowed, at most down to the
    source's own length (a wider target than the source would enlarge it to cut it)."""
    most = AUTO_MAX_CUT if crop == "auto" else 0.0 if crop == "none" else float(crop)
    most = min(most, max(0.0, 1.0 - target_length / source_length))
    if most <= 1e-9:
        return np.zeros(1)
    return np.linspace(0.0, most, CANDIDATES)


@dataclass(frozen=True)
class CropChoice:
    """One candidate cut and its best window.

    Attributes
    ----------
    cut : float
        Fraction ``k`` of the wide target's squeezed axis cut away.
    offset : float
        Start of the window along the cut axis, in the wide target's coordinates.
    lost : float
        Fraction of the importance mass outside the window.
    score : float
        The score of the module notes (lower is better); ``inf`` when not allowed.
    """

    cut: float
    offset: float
    lost: float
    score: float


def score_window(
    mesh: Mesh,
    deformed: NDArray[np.complex128],
    importance: NDArray[np.float64],
    protected: NDArray[np.float64],
    *,
    cut: float,
    axis: int,
    wide_length: float,
    window_length: float,
    scale: float,
    lost_limit: float | None,
) -> CropChoice:
    """The best window of a solution onto a wide target, and its score.

    Parameters
    ----------
    mesh : Mesh
        The source mesh.
    deformed : (V,) complex array
        The solution onto the wide target.
    importance, protected : (F,) float arrays
        Per-face importance in [0, 1] and protection (> 0 where protected).
    cut : float
        The cut fraction this solution was made for.
    axis : {0, 1}
        The cut axis: 0 for x (the target is narrower), 1 for y.
    wide_length, window_length : float
        The wide target's length along the axis, and the output's.
    scale : float
        Output over input along the kept axis: the scale of an undistorted object.
    lost_limit : float or None
        Largest lost importance allowed, if any.
    """
    polygons = deformed[mesh.faces]
    along = polygons.real if axis == 0 else polygons.imag
    # Parts of border faces beyond the wide target lie outside the image: not cut.
    low = np.clip(along.min(axis=1), 0.0, wide_length)
    high = np.clip(along.max(axis=1), 0.0, wide_length)
    mass = importance * mesh.face_area * mesh.inside_fraction
    total = float(mass.sum())
    slack = wide_length - window_length
    offsets = np.linspace(0.0, slack, POSITIONS if slack > 1e-9 else 1)
    starts, ends = offsets[None, :], offsets[None, :] + window_length
    span = np.maximum(high - low, 1e-12)[:, None]
    inside = np.clip((np.minimum(high[:, None], ends) - np.maximum(low[:, None], starts))
                     / span, 0.0, 1.0)
    lost = ((1.0 - inside) * mass[:, None]).sum(axis=0) / max(total, 1e-300)
    solid = (importance >= OBJECT_LEVEL) | (protected > 0)
    cut_start = (offsets > 1e-9)[None, :] & (low[:, None] < starts) & (high[:, None] > starts)
    cut_end = (offsets < slack - 1e-9)[None, :] & (low[:, None] < ends) & (high[:, None] > ends)
    through = ((cut_start | cut_end) & solid[:, None]).any(axis=0)
    allowed = ~through if cut > 0 else np.ones(offsets.size, bool)
    if cut > 0 and lost_limit is not None:
        allowed &= lost <= lost_limit
    if not allowed.any():
        return CropChoice(cut, 0.0, float(lost.min()), math.inf)
    # Least lost importance; ties (within a part in a million) to the centre.
    candidates = np.flatnonzero(allowed & (lost <= lost[allowed].min() + 1e-6))
    best = candidates[np.argmin(np.abs(offsets[candidates] - slack / 2))]
    offset = float(offsets[best])
    kept = inside[:, best]
    weight = importance * mesh.face_area * mesh.inside_fraction * kept
    distortion = face_distortion(mesh, deformed)
    finite = np.isfinite(distortion) & (weight > 0)
    if not finite.any() or weight[finite].sum() <= 0:
        return CropChoice(cut, offset, float(lost[best]), CUT_WEIGHT * cut)
    w = weight[finite]
    mean_distortion = float(np.sum(w * (distortion[finite] - 1.0)) / w.sum())
    source_area = mesh.face_area * scale * scale
    area_ratio = np.abs(_signed_areas(polygons[finite])) / source_area
    shrinking = float(np.sum(w * np.clip(1.0 - SHRINK_TOLERANCE - area_ratio, 0.0, 1.0))
                      / w.sum())
    score = (mean_distortion + SHRINK_WEIGHT * shrinking + LOST_WEIGHT * float(lost[best])
             + CUT_WEIGHT * cut)
    return CropChoice(cut, offset, float(lost[best]), score)


def _signed_areas(polygons: NDArray[np.complex128]) -> NDArray[np.float64]:
    following = np.roll(polygons, -1, axis=1)
    return 0.5 * np.imag(np.conj(polygons) * following).sum(axis=1)
