"""Crop and warp together: where the content cannot fit, cut unimportant margins.

The conformal energy does not penalise uniform scaling, so when the important content is
wider than the target (3:2 -> 9:16) the warp keeps its shape only by shrinking it, or
keeps its size and squashes it. Cropping unimportant margins lets it stay large and keep
its proportions (in the RetargetMe study of Rubinstein et al. 2010 plain cropping ranked
near the top and the multi-operator method, crop + scale + seams, first).

Formulation, in the paper's framework. Cutting a margin of the source moves the
boundary constraints of the sliding border (paper §5.1: constraints that make the
outline the target rectangle) from the image's sides to the window's: the window, not
the image, must fill the target, and the margins outside it are free. The map is solved
for the warp alone and, where that is not good enough (:data:`GOOD_ENOUGH`), for the
windows cutting the most allowed fraction ``k`` of the squeezed axis and half of it;
each is scored by

    distortion + SHRINK_WEIGHT * shrinking + LOST_WEIGHT * lost + CUT_WEIGHT * k
        [+ line_score]

- *distortion*: the importance-weighted mean of ``sigma_max / sigma_min - 1`` over the
  faces (:func:`retarget.energy.face_distortion`);
- *shrinking*: the importance-weighted mean of ``1 - area ratio`` of the faces beyond
  :data:`SHRINK_TOLERANCE`, the area ratio against the scale of the kept axis (a
  conformal map may keep a shape by shrinking it, since the energy does not penalise a
  uniform scale);
- *lost*: the fraction of the importance map's total outside the window;
- ``k`` itself, so that nothing is cut for nothing;
- with ``lines="auto"``, ``LINE_WEIGHT`` times the kept lines' bending beyond
  :data:`LINE_ALLOWANCE` per unit of their length (:func:`line_score`): where the
  fold-over rounds of the warp alone had to give the lines up, a window that keeps
  them straight wins,

and the lowest score wins. The window is chosen in the source, where objects have
their own shape: it is the run of columns (or rows) that loses the least importance
without a cut within half a cell of a pixel of an object (importance at least
:data:`OBJECT_LEVEL`, less its parts narrower than 1.5 cells: :func:`solid_mask`) or
of a protected region, and, for ``"auto"``, losing at most
:data:`LOST_LIMIT`. The warp alone is always a candidate, so it is the fallback. Ties in
the window's position go to the centre, so an image of uniform importance is cut
symmetrically or not at all.

Why not solve onto a wider target and cut the map's margins instead (one factorisation
for every candidate, the solution being linear in the target's width)? That was tried
first: the warp squeezes the unimportant margins into slivers before they can be cut,
so on photos whose objects span most of the frame every cut ran through an object.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from retarget.coordinates import signed_area
from retarget.mesh import Mesh

__all__ = [
    "AUTO_MAX_CUT",
    "CUT_WEIGHT",
    "GOOD_ENOUGH",
    "LOST_LIMIT",
    "LOST_WEIGHT",
    "OBJECT_LEVEL",
    "check_crop",
    "cut_fractions",
    "line_score",
    "solid_mask",
    "source_window",
    "warp_score",
]

#: The most of the squeezed axis ``crop="auto"`` may cut.
AUTO_MAX_CUT = 0.5
#: Largest cut a number may ask for.
MAX_CUT = 0.5
#: Importance from which a face counts as part of an object: never cut through.
OBJECT_LEVEL = 0.5
#: Radius, in cells, of the disk that opens the objects' mask (:func:`solid_mask`): parts
#: of objects narrower than about one and a half cells (a line drawn across the image, a
#: wire, a pole) may be cut through. On 189 random bench/lines.py scenes at 400 px and
#: four aspect changes, objects changed by over 3% in proportion 34 (before) -> 28 (0.5)
#: -> 26 (0.75), the worst 1.230 -> 1.230 -> 1.176; 1.0 cut the camera's tripod and
#: squashed the man at 9:16.
SOLID_OPENING = 0.75
#: Pieces of the opened mask smaller than this many cells' area count as no object.
SOLID_MIN_CELLS = 4.0
#: Largest fraction of the importance ``crop="auto"`` may cut away (the score weighs what
#: is lost below it, :data:`LOST_WEIGHT`). 0.1 before: a uniform texture (grass, gravel,
#: brick) never lost little enough to be cut, so it was squashed by the whole change;
#: with 0.2 it is cut by a fifth at 9:16, 16:9 and 21:9, and on random bench/lines.py
#: scenes the objects changed by over 3% in proportion 14 -> 11 of 189 (640 px), 26 -> 25
#: (400 px), 17 -> 16 of 120 (400 px, seeds 60-89), every changed scene better; the
#: photos of skimage.data at five aspects and bench/crop.py cut the same.
LOST_LIMIT = 0.2
#: Weights of the score (see the module notes).
SHRINK_WEIGHT = 0.5
#: Shrinking of important faces (area lost) that costs nothing: a moderate change
#: (4:3 -> 1:1) shrinks objects by about a quarter, and there nothing should be cut.
SHRINK_TOLERANCE = 0.3
LOST_WEIGHT = 2.0
CUT_WEIGHT = 0.1
#: Bending of a kept line (output pixels) that costs nothing in :func:`line_score`: what
#: a line may deviate and still count as straight (``bench/lines.py``'s target).
LINE_ALLOWANCE = 1.0
#: Weight of :func:`line_score` in a candidate's score: a bow of a 25th of the lines'
#: length costs 0.16, as much as squashing the important content by that much. 4 and 12
#: gave the same results on the 108 held-out cases of ``bench/lines.py`` (640 px,
#: ``crop="auto"``): lines over 1 px 16 -> 13 of 257, the worst 21.7 -> 2.0 px, at 1 MP
#: with the photos 24 -> 23 of 288 (worst 10.1 -> 4.4), the objects the same; seeds
#: 36-59 unchanged.
LINE_WEIGHT = 4.0
#: Cut fractions tried besides none: the most allowed and this many fractions of it.
CANDIDATES = (1.0, 0.5)
#: Warp-only scores below this are kept without trying a crop (moderate changes).
GOOD_ENOUGH = 0.03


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
    """The cut fractions ``k`` of the source's squeezed axis to try besides none: the most
    allowed and half of it, at most what leaves the target's length at the kept axis'
    scale (cutting more would have to enlarge)."""
    most = AUTO_MAX_CUT if crop == "auto" else 0.0 if crop == "none" else float(crop)
    most = min(most, max(0.0, 1.0 - target_length / source_length))
    if most <= 1e-9:
        return np.zeros(0)
    return most * np.asarray(CANDIDATES)


def solid_mask(importance: NDArray[np.float32], protected: NDArray[np.float32],
               cell_pixels: float) -> NDArray[np.bool_]:
    """Where no cut may pass: objects (importance at least :data:`OBJECT_LEVEL`) without
    their parts narrower than about 1.5 cells, and every protected pixel.

    A long thin salient structure, such as a horizon or a pole drawn in a contrasting
    colour, spans the squeezed axis: counted whole, it blocks every window, and the warp
    alone must squeeze it with the rest. Cutting across it only shortens it, which keeps
    its shape; a compact object cut through loses its shape. So the objects' mask is
    opened (eroded, then dilated) by a disk of :data:`SOLID_OPENING` cells in radius,
    which removes what is narrower than the disk and keeps the outline of the rest, and
    the pieces left smaller than :data:`SOLID_MIN_CELLS` cells (where such a line
    thickens) are dropped. Protected regions (faces, the user's mask) count whole.

    Parameters
    ----------
    importance, protected : (r, c) float32 arrays
        The importance map and the protection of the same pixels.
    cell_pixels : float
        A mesh cell's edge in map pixels.

    Returns
    -------
    (r, c) bool array
    """
    import cv2  # here: a batch's parent process imports this module for check_crop alone

    objects = (importance >= OBJECT_LEVEL).astype(np.uint8)
    radius = round(SOLID_OPENING * cell_pixels)
    if radius >= 1:
        disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        objects = cv2.morphologyEx(objects, cv2.MORPH_OPEN, disk,
                                   borderType=cv2.BORDER_REPLICATE)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(objects, connectivity=8)
    small = stats[:, cv2.CC_STAT_AREA] < SOLID_MIN_CELLS * cell_pixels**2
    small[0] = True  # the background
    objects = ~small[labels]
    return objects | (protected > 0)


def source_window(
    column_importance: NDArray[np.float64],
    column_solid: NDArray[np.bool_],
    keep: int,
    margin: int,
) -> tuple[int, float] | None:
    """The run of ``keep`` source columns (or rows) that loses the least importance
    without a cut within ``margin`` of a solid one.

    Parameters
    ----------
    column_importance : (L,) float array
        Importance summed over each column (non-negative).
    column_solid : (L,) bool array
        Columns holding a pixel of an object or of a protected region.
    keep : int
        Columns kept, in [1, L].
    margin : int
        Columns on each side of a cut that must not be solid.

    Returns
    -------
    (start, lost) or None
        The first kept column and the fraction of the importance outside; None when
        every position cuts through something solid. Ties go to the centre.
    """
    length = column_importance.size
    cumulative = np.concatenate([[0.0], np.cumsum(column_importance)])
    total = float(cumulative[-1])
    starts = np.arange(length - keep + 1)
    lost = (total - (cumulative[starts + keep] - cumulative[starts])) / max(total, 1e-300)
    solid = np.concatenate([[0], np.cumsum(column_solid)])

    def clear(line: NDArray[np.intp]) -> NDArray[np.bool_]:
        low, high = np.clip(line - margin, 0, length), np.clip(line + margin, 0, length)
        return (solid[high] - solid[low]) == 0

    allowed = ((starts == 0) | clear(starts)) & ((starts + keep == length) | clear(starts + keep))
    if not allowed.any():
        return None
    best = np.flatnonzero(allowed & (lost <= lost[allowed].min() + 1e-9))
    start = int(best[np.argmin(np.abs(best - (length - keep) / 2))])
    return start, float(lost[start])


def warp_score(mesh: Mesh, deformed: NDArray[np.complex128],
               importance: NDArray[np.float64], scale: float) -> float:
    """Distortion plus shrinking of the important faces of a solution (module notes).

    Parameters
    ----------
    mesh : Mesh
    deformed : (V,) complex array
    importance : (F,) float array
        Per-face importance in [0, 1].
    scale : float
        Output over input along the kept axis: the scale of an undistorted object.
    """
    # Imported here: the energy needs scipy, and a batch's parent process imports this
    # module for check_crop alone.
    from retarget.energy import face_distortion

    weight = importance * mesh.face_area * mesh.inside_fraction
    distortion = face_distortion(mesh, deformed)
    finite = np.isfinite(distortion) & (weight > 0)
    if not finite.any():
        return 0.0
    w = weight[finite]
    mean_distortion = float(np.sum(w * (distortion[finite] - 1.0)) / w.sum())
    area_ratio = np.abs(signed_area(deformed[mesh.faces[finite]])) / (
        mesh.face_area * scale * scale)
    shrinking = float(np.sum(w * np.clip(1.0 - SHRINK_TOLERANCE - area_ratio, 0.0, 1.0))
                      / w.sum())
    return mean_distortion + SHRINK_WEIGHT * shrinking


def line_score(bending: ArrayLike, lengths: ArrayLike) -> float:
    """The kept lines' bending beyond :data:`LINE_ALLOWANCE`, per unit of their length,
    times :data:`LINE_WEIGHT`.

    Parameters
    ----------
    bending : (N,) float array
        Each line's largest deviation from its chord in the output, pixels
        (:func:`retarget.lines.line_bending`).
    lengths : (N,) float array
        Each line's length in the output, pixels.

    Returns
    -------
    float
        ``LINE_WEIGHT * sum(max(bending - LINE_ALLOWANCE, 0)) / sum(lengths)``; 0 without
        lines.
    """
    bending = np.asarray(bending, dtype=np.float64)
    if bending.size == 0:
        return 0.0
    excess = np.maximum(bending - LINE_ALLOWANCE, 0.0)
    return LINE_WEIGHT * float(excess.sum() / max(float(np.sum(lengths)), 1e-12))
