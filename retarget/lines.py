"""Straight lines stay straight: detected line segments and a bending energy on them.

A conformal warp bends lines: a horizon or a pole passing near a salient object bows by
several pixels where the squeeze concentrates beside the object. This module

1. finds the long straight segments of the image (:func:`detect_lines`: OpenCV's fast
   line detector, on a copy of the pipeline's input shrunk to :func:`detection_side`,
   collinear pieces merged, completed by the pieces of a colour image's chroma,
   extended along their own edge (:func:`extend_along_edges`), segments inside
   important objects dropped: the face weights already keep those, unless a line's part
   outside them is long enough to be a line itself), and
2. adds a quadratic penalty on their bending to the energy (:func:`line_energy_matrix`),
   so the solve stays one linear system, and
3. measures how far each segment's image departs from a straight line
   (:func:`line_bending`).

The bending energy
------------------
Each segment ``p -> q`` is sampled at ``n`` equally spaced points ``s_k`` (spacing ``h``,
about a cell edge and at most :data:`SAMPLE_SPACING` pixels:
:func:`term_samples_per_edge`). Their images ``f(s_k) = B_k w`` are linear in the deformed
vertices ``w`` through the barycentric coordinates of the faces holding them: the same
rows as the point constraints (:func:`retarget.constraints.point_constraints`). The term
is

    ``E_lines(w) = weight * A * sum_k (n . (f(s_{k-1}) - 2 f(s_k) + f(s_{k+1})) / h)^2``

with ``n`` the unit normal of the segment's image under the *plain stretch*
``S = diag(W'/W, H'/H)`` (the map a plain resize applies, and the one the warp is close to
on average), ``n = i S(q - p) / |S(q - p)|``, and ``A`` the area of one face. Why that form:

- Second differences vanish on every real affine map of the samples (equal spacing), so
  the term does not fight the global squeeze: a line may stretch or shrink along itself,
  and the rectangle-to-rectangle stretch costs nothing.
- Only the component across the line's expected image counts, so a non-uniform stretch
  along the line (unequal spacing of the images) is free: only turning is charged.
  Measuring across a fixed direction, not the deformed one, keeps the term quadratic
  (one linear solve, no iteration). A straight image line is free whatever its rotation
  (its second differences vanish); on an image rotated by theta from ``S(q - p)``, a bend
  is seen at ``cos theta`` of its size and an uneven stretch at ``sin theta``.
  The direction matters: a slanted line turns under the stretch itself (a 60 degree
  line by 14 degrees at 16:9 -> 1:1). Measured across the *source* direction, second
  differences along the source line are free, and on the turned image they are partly
  across it (``sin theta``): a bend the term cannot see. On ``bench/lines.py`` such a line
  kept a 6 px bow whatever the weight while the term fell to 1e-9; measured across the
  stretched direction it bends 1.3 px.
- ``(n . d_k) / h`` is the turning angle between consecutive chords (to first order),
  and ``A`` a face's area, so ``weight = 1`` charges a turn of theta at one sample like a
  face of weight 1 distorted by theta in the conformal energy: ``weight`` is on the scale
  of the face weights, and the term is invariant to the image's resolution as long as
  there is one sample per cell edge. Cells larger than :data:`SAMPLE_SPACING` get more
  samples, each charged the same: the target is a bend in pixels, and between samples
  one cell apart a line bowed by a part of the cell.

The projection on ``n`` is real linear, not complex linear, so the term is a real
symmetric PSD ``(2V, 2V)`` matrix on ``[Re w; Im w]`` (the real form in which
:mod:`retarget.solve` solves the sliding border), ``R^T R`` for the rows ``R`` above.
Being PSD, it cannot create a null direction: the null space of the sum is the
intersection of the null spaces, so the constrained system stays non-singular.

With the term, the faces of objects weigh :data:`OBJECT_BOOST` times more
(:func:`retarget.pipeline.base_face_weights`): the term stiffens the background along
every line, and objects, which the face weights exist to keep, would otherwise be the
part of the energy that gives way.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
from numpy.typing import ArrayLike, NDArray

from retarget._validate import (
    DEFAULT_LINE_MIN_LENGTH,
    DEFAULT_LINE_WEIGHT,
    LINE_MODES,
    MAX_LINE_WEIGHT,
    check_line_min_length,
    check_line_weight,
    check_lines_mode,
    is_integer,
)
from retarget.constraints import point_constraints
from retarget.coordinates import FAMILIES
from retarget.mesh import Mesh

__all__ = [
    "LINE_MODES",
    "BendRows",
    "check_lines",
    "check_lines_mode",
    "detect_lines",
    "detection_side",
    "extend_along_edges",
    "find_segments",
    "line_bending",
    "line_energy_matrix",
    "line_operator",
    "line_table",
    "merge_collinear",
    "outside_objects",
    "term_samples_per_edge",
]

#: Default shortest segment kept, as a fraction of the image's longer side, the default
#: weight of the bending term and its largest (their reasons and checks are in
#: :mod:`retarget._validate`, which the command line reads without importing scipy).
DEFAULT_MIN_LENGTH = DEFAULT_LINE_MIN_LENGTH
DEFAULT_WEIGHT = DEFAULT_LINE_WEIGHT
MAX_WEIGHT = MAX_LINE_WEIGHT
#: Shortest piece the fast line detector reports, working pixels.
PIECE_LENGTH = 6
#: Largest distance of an edge point from its fitted piece, working pixels.
FLD_DISTANCE = 1.414
#: Shortest side the fast line detector accepts (OpenCV asserts on a smaller image); an
#: image under it has no segments.
DETECTOR_MIN_SIDE = 6
#: Canny thresholds of the fast line detector: the contrast a piece needs. Lines whose
#: contrast fades over the background were found in part only (18 of 34 bent lines of
#: the 96 held-out scenes of bench/lines.py at 640 px). Lines over 1 px off straight /
#: scenes with an object worse by over 0.01, the 60 scenes and the 96, at 640 px and
#: 1 MP: 50 (before) 10/14, 34/18, 19/8, 52/18; 40 12/13, 32/16 at 640 px; 30 11/13,
#: 27/15, 22/8, 47/19 (with the crop 7/11 and 17/10 against 7/12 and 21/12); 20 10/15,
#: 23/17, 19/7, 42/14, but a photo's line (motorcycle) then bent 1.13 px.
CANNY_LOW, CANNY_HIGH = 30.0, 30.0
#: Two pieces are collinear if their directions differ by at most this (degrees) ...
MERGE_ANGLE = 3.0
#: ... each one's endpoints lie this close to the other's line (working pixels) ...
MERGE_OFFSET = 2.0
#: ... and the gap between them is at most this fraction of the image's longer side
#: (LSD breaks a thin line over texture into pieces of a few pixels).
MERGE_GAP = 0.06
#: A merged line's pieces cover at least this fraction of it.
MERGE_COVERAGE = 0.5
#: Merged lines at least this fraction of the minimum length long are merged again,
#: across gaps up to this fraction of the longer side.
LONG_FRACTION = 0.3
LONG_GAP = 0.2
#: A segment is inside an object when more than this fraction of it has importance at
#: least ``object_level``.
INSIDE_FRACTION = 0.5
#: Distance from a segment at which its sides' importance is read: at least this many
#: pixels, and this fraction of the longer side.
INSIDE_OFFSET = 3.0
INSIDE_OFFSET_FRACTION = 0.015
#: Weight factor of the faces of objects (importance at least the pipeline's object level)
#: while lines are kept straight (:func:`retarget.pipeline.base_face_weights`). The line
#: term stiffens the background along every line, so without it the objects became the
#: softest part of the energy and gave way: 27 of the 60 generated scenes of
#: bench/lines.py had an object worse by over 0.01 in proportion. Factors 8, 16, 32 and 64
#: left 20, 11, 10 and 10 such scenes (the worst +0.10, +0.08, +0.25, +0.48, a fold-over
#: round more or less deciding it) and 22, 22, 19 and 21 lines bent over 1 px.
OBJECT_BOOST = 16.0
#: Extension of a segment's ends along its own edge (:func:`extend_along_edges`): the
#: most unsupported one-pixel steps in a row that it bridges, ...
EXTEND_GAP = 4
#: ... how far across the segment (pixels) its edge pixels may lie: the detector's pieces
#: run along one side of a thick line or its middle, the edges on both sides, ...
EXTEND_ACROSS = 1
#: ... the largest angle (degrees) between an edge pixel's gradient and the segment's
#: normal for it to count as the segment's edge, ...
EXTEND_ANGLE = 20.0
#: ... and the longest extension at each end, as a fraction of the longer side.
EXTEND_REACH = 0.3
#: Most segments kept, the longest: a texture of straight edges (brick) yields dozens,
#: each adding fill to the factorisation.
MAX_LINES = 32
#: Long side of the image the detector reads, per long side of the input, and its bounds:
#: the working map's side (256 px for the default cells) and :data:`DETECTION_MAX_SIDE`.
#: On the 256 px map a line keeps the width it has at 640 px only in a 640 px input; a
#: 4 px line of a 1 MP input shrank to 0.9 px there, and its edges often went unseen. At
#: ``0.4`` (462 px for 1 MP; Canny thresholds of 50 then) the generated scenes of
#: ``bench/lines.py`` at 1 MP left 19 instead of 38 of 144 lines more than 1 px off
#: straight, 52 instead of 85 of 229 on 96 other scenes (seeds 12-35); the objects worse
#: by over 0.01 went from 12 to 8 and from 13 to 18 of them. Inputs up to 640 px are read
#: on the map as before.
DETECTION_SCALE = 0.4
#: The detector's time grows with its image: 7 ms on a grass texture's 256 px map, 43
#: ms at 512 px (2,258 pieces to merge).
DETECTION_MAX_SIDE = 512
#: Samples per cell edge of the bending term. A warp bends lines at the scale of cells; at
#: 2 per edge the term's row sums grew 8 times for the same effect on the photos of
#: bench/lines.py, and the solve's iterative refinement took up to 3 times the steps.
SAMPLES_PER_EDGE = 1.0
#: Longest spacing of the bending term's samples, in the mesh's units (input pixels in the
#: pipeline), where cells are larger than that (:func:`term_samples_per_edge`). The term
#: holds its samples on a straight line; between them a line's image follows the
#: barycentric map of the faces it crosses, which bows inside a squeezed cell by a part of
#: the cell's size. The default cell grows with the image (a 32nd of the shorter side),
#: and a bend is judged in output pixels: with one sample per edge, 187 of 881 lines
#: detected in the 18 survey photos at four aspect changes (``bench/lines.py --photos
#: survey``, ``crop="auto"``) ended more than 1 px off straight at 1 MP and 358 of 922 at
#: 4 MP, about half of them straight at the samples. Sampled at least every 18 px (not
#: tuned: cells up to 18 px, images up to 576 px on the shorter side, are sampled as
#: before): 113 of 881 and 193 of 858; the generated scenes at 1 MP (seeds 12-35 and
#: 36-59) 23 -> 13 of 257 and 31 -> 21 of 250 lines (64 -> 39 of 257 with the warp
#: alone). The price is paid by the objects the lines pass: scenes with one worse by over
#: 0.01 in proportion than without lines 3 -> 6 of 108 and 3 -> 6 of 105 (12 -> 22 with
#: the warp alone, the mean change +0.0017 -> +0.0047, the worst +0.125 -> +0.084).
SAMPLE_SPACING = 18.0
#: Samples of the bending measure (:func:`line_bending`) per sample of the term.
MEASURE_OVERSAMPLING = 3.0


def check_lines(lines: str, min_length: float, weight: float) -> str:
    """Validate the line options of :func:`retarget.retarget`; returns ``lines``.

    Raises
    ------
    ValueError
        Naming ``lines``, ``line_min_length`` or ``line_weight``.
    """
    check_lines_mode(lines)
    check_line_min_length(min_length)
    check_line_weight(weight)
    return lines


def detect_lines(
    image: ArrayLike,
    *,
    min_length: float = DEFAULT_MIN_LENGTH,
    importance: ArrayLike | None = None,
    object_level: float = 0.5,
    max_lines: int = MAX_LINES,
) -> NDArray[np.complex128]:
    """Long straight segments of an image, collinear pieces merged, objects left out.

    Pieces come from OpenCV's fast line detector
    (:func:`cv2.ximgproc.createFastLineDetector`), are merged by :func:`merge_collinear`,
    and kept when at least ``min_length`` long (:func:`find_segments`: the gray finds
    the lines, a colour image's chroma completes them).

    Parameters
    ----------
    image : (H, W) or (H, W, 3) array
        uint8, uint16, or floats in [0, 1] (or [0, 255]); RGB (RGBA: alpha ignored) is
        read as its gray and, to complete lines, its chroma.
    min_length : float
        Shortest segment kept, as a fraction of the longer side, in (0, 1].
    importance : (H, W) array, optional
        Importance in [0, 1] at the image's resolution; segments lying mostly
        (:data:`INSIDE_FRACTION`) with importance ``>= object_level`` on both sides (a
        few pixels away, :data:`INSIDE_OFFSET`) are inside an object and dropped, unless
        their part outside objects is itself at least ``min_length`` long
        (:func:`outside_objects`).
    object_level : float
        Importance from which a pixel is part of an object.
    max_lines : int
        Most segments returned (the longest).

    Returns
    -------
    segments : (N, 2) complex array
        Endpoints ``x + iy`` in pixel-centre coordinates of ``image`` (pixel ``(r, c)``
        at ``c + i r``), longest first.

    Raises
    ------
    ValueError
        Naming ``image``, ``min_length`` or ``importance``.
    """
    gray = _gray_uint8(image)
    if importance is not None:
        level = np.asarray(importance, dtype=np.float32)
        if level.shape != gray.shape:
            raise ValueError(
                f"importance must have the image's shape {gray.shape}, got {level.shape}")
    segments = find_segments(image, min_length)
    if importance is not None:
        segments = outside_objects(segments, level, object_level, min_length)
    return segments[:max_lines]


def detection_side(shape: tuple[int, ...], smallest: int) -> int:
    """Long side of the image :func:`find_segments` reads for an input of ``shape``
    (:data:`DETECTION_SCALE`), at least ``smallest`` (the working map's) and at most
    :data:`DETECTION_MAX_SIDE` or ``smallest``, whichever is larger."""
    wanted = round(DETECTION_SCALE * max(int(v) for v in shape[:2]))
    return int(max(smallest, min(wanted, DETECTION_MAX_SIDE)))


def find_segments(image: ArrayLike, min_length: float = DEFAULT_MIN_LENGTH
                  ) -> NDArray[np.complex128]:
    """The first half of :func:`detect_lines`: pieces detected and merged, at least
    ``min_length`` (of the longer side) long, extended along their edges
    (:func:`extend_along_edges`), longest first; no importance needed, so the pipeline
    runs it while the importance is computed.

    The lines are those of the gray. A colour image's chroma (the Cr and Cb channels of
    YCrCb) only completes them: its pieces are merged with the gray's, and a line made
    that way is kept if it holds a line the gray found alone (:func:`_holding`), whose
    place it takes; the gray's other lines stay as they are. A line of one brightness
    with its background along part of its length is found in full: a dark line over a
    dark blue sky differs from it by 1 gray level and by 11 in Cb, and the gray alone
    had found 70-97 % of such lines, their uncovered ends bending by up to 16 px
    (bench/lines.py, held-out scenes at 640 px). Chroma does not start lines of its own:
    detected in every channel alike, lines went from 8 to 19 on ``skimage.data.retina``
    (its vessels) and from 9 to 18 on ``astronaut`` (folds of the suit).
    """
    gray = _gray_uint8(image)
    if isinstance(min_length, bool) or not isinstance(
            min_length, int | float | np.integer | np.floating) or not (
            math.isfinite(min_length) and 0 < min_length <= 1):
        raise ValueError(f"min_length must be in (0, 1], got {min_length!r}")
    if min(gray.shape) < DETECTOR_MIN_SIDE:
        return np.zeros((0, 2), np.complex128)
    side = float(max(gray.shape))
    # The fast line detector (Canny edges fitted by lines; its Canny thresholds are the
    # confidence) finds thin lines over texture in pieces, 7-11 ms on a 256 x 192 working
    # image; LSD at that scale missed a third of them (bench/lines.py scenes).
    detector = cv2.ximgproc.createFastLineDetector(
        PIECE_LENGTH, FLD_DISTANCE, CANNY_LOW, CANNY_HIGH, 3, False)
    merged = merge_collinear(_pieces(detector, gray), MERGE_GAP * side)
    segments = _long_lines(merged, side, min_length)
    # Without a line of the gray there is nothing to complete or extend.
    chroma = _chroma_uint8(image) if segments.shape[0] else []
    if chroma:
        extra = np.concatenate([_pieces(detector, channel) for channel in chroma])
        if extra.shape[0]:
            # The gray's merged pieces stand for its pieces: fewer to merge again.
            completed = _long_lines(merge_collinear(np.concatenate([merged, extra]),
                                                    MERGE_GAP * side), side, min_length)
            holds = _holding(completed, segments)
            segments = np.concatenate([completed[holds.any(axis=1)],
                                       segments[~holds.any(axis=0)]])
    # The detector's pieces stop short of a line's ends and at crossings; a bend there,
    # outside the term, is as visible as one in the middle.
    segments = _extended(segments, [gray, *chroma], EXTEND_GAP, EXTEND_ANGLE, EXTEND_REACH)
    order = np.argsort(-np.abs(segments[:, 1] - segments[:, 0]), kind="stable")
    return segments[order]


def _pieces(detector: cv2.ximgproc.FastLineDetector, channel: NDArray[np.uint8]
            ) -> NDArray[np.complex128]:
    """The fast line detector's pieces of one channel, (P, 2) complex endpoints."""
    found = detector.detect(channel)
    if found is None:
        return np.zeros((0, 2), np.complex128)
    ends = found.reshape(-1, 4).astype(np.float64)
    return np.stack([ends[:, 0] + 1j * ends[:, 1], ends[:, 2] + 1j * ends[:, 3]], axis=1)


def _long_lines(merged: NDArray[np.complex128], side: float, min_length: float
                ) -> NDArray[np.complex128]:
    """Merged pieces merged again across wider gaps when already long, then those at
    least ``min_length`` of ``side`` long."""
    # Lines already long bridge wider gaps (an occluder, a stretch of busy texture):
    # a second pass over them alone, where chance alignments are rare.
    length = np.abs(merged[:, 1] - merged[:, 0])
    long = length >= LONG_FRACTION * min_length * side
    segments = np.concatenate([merge_collinear(merged[long], LONG_GAP * side),
                               merged[~long]])
    return segments[np.abs(segments[:, 1] - segments[:, 0]) >= min_length * side]


def _holding(outer: NDArray[np.complex128], inner: NDArray[np.complex128]
             ) -> NDArray[np.bool_]:
    """``(O, I)``: whether segment ``outer[o]`` holds ``inner[i]``, both of its endpoints
    within twice :data:`MERGE_OFFSET` of it (across, and beyond its ends along it)."""
    vector = outer[:, 1] - outer[:, 0]
    length = np.abs(vector)
    unit = vector / np.maximum(length, 1e-12)
    # Inner endpoints in each outer segment's frame: (O, I, 2), along = real.
    local = (inner[None] - outer[:, None, None, 0]) * np.conj(unit)[:, None, None]
    reach = 2 * MERGE_OFFSET
    inside = ((np.abs(local.imag) <= reach) & (local.real >= -reach)
              & (local.real <= length[:, None, None] + reach))
    return inside.all(axis=2)


def extend_along_edges(
    segments: ArrayLike,
    image: ArrayLike,
    *,
    max_gap: int = EXTEND_GAP,
    max_angle: float = EXTEND_ANGLE,
    reach: float = EXTEND_REACH,
) -> NDArray[np.complex128]:
    """Each segment with its ends moved outwards along its direction as far as its edge
    continues.

    A step of one pixel beyond an end is supported when a Canny edge pixel (the fast line
    detector's thresholds, :data:`CANNY_LOW`, :data:`CANNY_HIGH`) of the gray, or of a
    colour image's chroma (Cr or Cb), lies within :data:`EXTEND_ACROSS` pixels across the
    segment and that channel's gradient there is within ``max_angle`` of the segment's
    normal (an edge of the segment's orientation, not texture crossing it). The end
    moves to the last supported step before a run of more than ``max_gap`` unsupported
    ones, the image border, or ``reach`` of the longer side.

    The detector's pieces stop a few pixels short of a line's ends, and a line crossing
    another or passing over texture of its own contrast is cut into pieces too short to
    keep: on the 60 generated scenes of ``bench/lines.py`` the drawn lines' uncovered ends
    bent by up to 13 px, and 25 of 144 lines were more than 1 px off straight with the
    detected segments moved onto the drawn lines, 12 with them spanning the drawn lines.

    Parameters
    ----------
    segments : (N, 2) complex array
        Endpoints ``x + iy`` in pixel-centre coordinates of ``image``.
    image : (H, W) or (H, W, 3) array
        The image the segments were found in (as :func:`detect_lines`).
    max_gap : int
        Most unsupported steps in a row that are bridged, >= 0.
    max_angle : float
        Degrees, in [0, 90].
    reach : float
        Longest extension at each end, as a fraction of the longer side, >= 0.

    Returns
    -------
    extended : (N, 2) complex array
        The same segments, in the same order, each containing its original.
    """
    seg = _segments(segments)
    gray = _gray_uint8(image)
    if not is_integer(max_gap, minimum=0):
        raise ValueError(f"max_gap must be an integer >= 0, got {max_gap!r}")
    if not (_is_number(max_angle) and 0 <= max_angle <= 90):
        raise ValueError(f"max_angle must be in [0, 90] degrees, got {max_angle!r}")
    if not (_is_number(reach) and 0 <= reach < math.inf):
        raise ValueError(f"reach must be a finite fraction >= 0, got {reach!r}")
    return _extended(seg, [gray, *_chroma_uint8(image)], max_gap, max_angle, reach)


def _extended(seg: NDArray[np.complex128], channels: list[NDArray[np.uint8]], max_gap: int,
              max_angle: float, reach: float) -> NDArray[np.complex128]:
    """:func:`extend_along_edges` on checked arguments: ``channels``, gray first, are the
    image's channels whose edges support a step."""
    length = np.abs(seg[:, 1] - seg[:, 0])
    seg = seg.copy()  # the caller's array is never written
    rows, cols = channels[0].shape
    steps = math.ceil(reach * max(rows, cols))
    if seg.shape[0] == 0 or steps == 0:
        return seg
    gradients = []
    for channel in channels:  # two or four channels, not pixels
        values = channel.astype(np.float32)
        gradients.append((cv2.Sobel(values, cv2.CV_32F, 1, 0, ksize=3),
                          cv2.Sobel(values, cv2.CV_32F, 0, 1, ksize=3),
                          cv2.Canny(channel, CANNY_LOW, CANNY_HIGH) > 0))
    unit = np.where(length > 0, (seg[:, 1] - seg[:, 0]) / np.maximum(length, 1e-12), 1.0)
    # (N, 2) ends moving outwards: the first against the segment, the second along it.
    outwards = np.stack([-unit, unit], axis=1)
    step = np.arange(1, steps + 1)
    centre = seg[..., None] + step * outwards[..., None]  # (N, 2, steps)
    normal = (1j * unit)[:, None, None]
    inside = ((centre.real >= -0.5) & (centre.real <= cols - 0.5)
              & (centre.imag >= -0.5) & (centre.imag <= rows - 0.5))
    cosine = math.cos(math.radians(max_angle))
    supported = np.zeros(centre.shape, dtype=bool)
    for across in range(-EXTEND_ACROSS, EXTEND_ACROSS + 1):  # a few offsets, not pixels
        point = centre + across * normal
        col, row = np.rint(point.real).astype(np.intp), np.rint(point.imag).astype(np.intp)
        within = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
        col, row = np.clip(col, 0, cols - 1), np.clip(row, 0, rows - 1)
        for gx, gy, edges in gradients:
            x, y = gx[row, col], gy[row, col]
            aligned = np.abs(x * normal.real + y * normal.imag) >= cosine * np.hypot(x, y)
            supported |= within & edges[row, col] & aligned
    supported &= inside
    # The first step starting a run of max_gap + 1 misses (or leaving the image) stops the
    # extension; past the steps counts as a miss.
    missed = np.concatenate([~supported, np.ones((*centre.shape[:2], max_gap + 1), bool)],
                            axis=-1)
    run = np.cumsum(missed, axis=-1, dtype=np.int32)
    run = np.concatenate([np.zeros((*centre.shape[:2], 1), np.int32), run], axis=-1)
    broken = (run[..., max_gap + 1:max_gap + 1 + steps] - run[..., :steps]) == max_gap + 1
    broken |= ~inside
    stop = np.where(broken.any(axis=-1), broken.argmax(axis=-1), steps)
    reached = np.where(supported & (np.arange(steps) < stop[..., None]), step, 0).max(axis=-1)
    extended = seg + reached * outwards
    moved = length > 0
    seg[moved] = extended[moved]
    return seg


def outside_objects(segments: NDArray[np.complex128], importance: NDArray[np.float32],
                    object_level: float = 0.5, min_length: float = DEFAULT_MIN_LENGTH
                    ) -> NDArray[np.complex128]:
    """The second half of :func:`detect_lines`: the segments not inside objects, in
    order. ``importance`` and the segments share the pixel grid.

    A segment inside an object (more than :data:`INSIDE_FRACTION` of it) is kept when its
    part outside objects is at least ``min_length`` (of the longer side) long: a line
    passing through an object keeps going on either side, and there the face weights do
    not keep it. On the 60 generated scenes of ``bench/lines.py`` (640 px) such lines,
    dropped whole, were 2 of the 12 bent by more than 1 px (a line drawn through two
    objects, 1.2 and 2.6 px): with them kept, 10 (at 1 MP 41 -> 38, with ``crop="auto"``
    11 -> 7), the objects' proportions as before; on 96 other scenes (seeds 12-35) 37 ->
    32 of 229 (at 1 MP 90 -> 85, with the crop 24 -> 19), the objects as before.
    """
    if segments.size == 0:
        return segments
    side = float(max(importance.shape))
    offset = max(INSIDE_OFFSET, INSIDE_OFFSET_FRACTION * side)
    inside = _inside_fraction(segments, importance >= object_level, offset)
    outside_length = (1.0 - inside) * np.abs(segments[:, 1] - segments[:, 0])
    return segments[(inside <= INSIDE_FRACTION) | (outside_length >= min_length * side)]


def merge_collinear(
    segments: ArrayLike,
    max_gap: float,
    *,
    max_angle: float = MERGE_ANGLE,
    max_offset: float = MERGE_OFFSET,
    min_coverage: float = MERGE_COVERAGE,
) -> NDArray[np.complex128]:
    """Merge chains of collinear segments into one segment each.

    Two segments are linked when their directions differ by at most ``max_angle``
    degrees, each one's endpoints lie within ``max_offset`` of the other's line, and the
    gap between them along the line is at most ``max_gap`` (a zero-length segment, with
    no direction, links to those it lies that close to). Every connected group becomes
    the segment through its length-weighted centroid, along its principal axis (the
    pieces taken as uniform mass), spanning the projections of all its endpoints, if its
    pieces cover at least ``min_coverage`` of that span (else its longest piece stands
    for it).

    Parameters
    ----------
    segments : (N, 2) complex array
        Endpoints.
    max_gap : float
        Largest gap bridged, in the units of the endpoints.
    max_angle, max_offset : float
        Angle (degrees) and offset tolerances.
    min_coverage : float
        Least fraction of a merged span covered by its pieces.

    Returns
    -------
    merged : (M, 2) complex array, M <= N
    """
    seg = np.asarray(segments, dtype=np.complex128).reshape(-1, 2)
    if seg.shape[0] < 2:
        return seg.copy()
    vector = seg[:, 1] - seg[:, 0]
    length = np.abs(vector)
    unit = vector / np.maximum(length, 1e-12)
    axis = unit**2  # the doubled angle: u and -u are the same direction
    # Candidate pairs: directions within max_angle, found by sorting on the angle (a
    # window on the circle) instead of comparing all N^2 pairs.
    angle = np.angle(axis) / 2  # in (-pi/2, pi/2]
    order = np.argsort(angle)
    tolerance = math.radians(max_angle)
    wrapped = np.concatenate([angle[order], angle[order] + math.pi])
    reach = np.searchsorted(wrapped, angle[order] + tolerance, side="right")
    span = reach - np.arange(order.size) - 1  # later neighbours within the tolerance
    first = np.repeat(np.arange(order.size), span)
    second = (np.arange(span.sum()) - np.repeat(np.cumsum(span) - span, span)
              + first + 1) % order.size
    i, j = order[first], order[second]
    middle = seg.mean(axis=1)
    # A linked pair's midpoints lie within max_gap + (L_i + L_j) / 2 along and 2 max_offset
    # across each other: that bound drops most pairs of a texture's pieces before the
    # frames below (1,811 pieces of grass at 462 px: 17 -> 4 ms, the same links).
    reach = (max_gap + 0.5 * (length[i] + length[j]) + 2 * max_offset) * (1 + 1e-9)
    keep = (i != j) & (np.abs(middle[i] - middle[j]) <= reach)
    i, j = i[keep], j[keep]
    # Each one's endpoints in the frame of the other (along = real, across = imag); the
    # two endpoints' extremes by column (reductions along an axis of two are slow).
    ij = (seg[j] - seg[i, 0][:, None]) * np.conj(unit[i])[:, None]
    ji = (seg[i] - seg[j, 0][:, None]) * np.conj(unit[j])[:, None]
    off_ij = np.maximum(np.abs(ij[:, 0].imag), np.abs(ij[:, 1].imag))
    off_ji = np.maximum(np.abs(ji[:, 0].imag), np.abs(ji[:, 1].imag))
    near = (np.minimum(off_ij, off_ji) <= max_offset) & (
        np.maximum(off_ij, off_ji) <= 2 * max_offset)
    gap = np.maximum(np.minimum(ij[:, 0].real, ij[:, 1].real) - length[i],
                     -np.maximum(ij[:, 0].real, ij[:, 1].real))
    linked = near & (gap <= max_gap)
    count = seg.shape[0]
    graph = sp.csr_matrix((np.ones(int(linked.sum())), (i[linked], j[linked])),
                          shape=(count, count))
    groups, label = csgraph.connected_components(graph, directed=False)
    # Principal axis of each group's pieces as uniform mass (the second moment of a piece
    # of length L about c is (m - c)^2 + L^2 u^2 / 12 in complex form): a long chain's
    # direction comes from its span, not from its pieces' noisy tilts.
    total = np.bincount(label, weights=length, minlength=groups)
    # A group of zero-length pieces alone has no mass: it is replaced by its piece below.
    centre = _group_sum(label, length * middle, groups) / np.where(total > 0, total, 1.0)
    moment = _group_sum(label, length * ((middle - centre[label]) ** 2
                                         + length**2 * axis / 12), groups)
    direction = np.sqrt(moment)
    direction /= np.maximum(np.abs(direction), 1e-12)
    along = ((seg - centre[label][:, None]) * np.conj(direction[label])[:, None]).real
    by_group = np.argsort(label, kind="stable")
    starts = np.searchsorted(label[by_group], np.arange(groups))
    low = np.minimum.reduceat(along.min(axis=1)[by_group], starts)
    high = np.maximum.reduceat(along.max(axis=1)[by_group], starts)
    merged = centre[:, None] + direction[:, None] * np.stack([low, high], axis=1)
    # A chain of pieces covering little of its span is texture, not a line: its longest
    # piece stands for it. Single pieces are kept as they are.
    longest = np.lexsort((-length, label))[starts]
    single = np.bincount(label, minlength=groups) == 1
    sparse = total < min_coverage * (high - low)
    merged[single | sparse] = seg[longest[single | sparse]]
    return merged


def _group_sum(label: NDArray[np.intp], values: NDArray[np.complex128], groups: int
               ) -> NDArray[np.complex128]:
    """Sum of complex values per group label."""
    return (np.bincount(label, weights=values.real, minlength=groups)
            + 1j * np.bincount(label, weights=values.imag, minlength=groups))


def term_samples_per_edge(edge: float) -> float:
    """Samples per cell edge of the bending term on cells of edge ``edge``: one per edge
    (:data:`SAMPLES_PER_EDGE`), and at least one every :data:`SAMPLE_SPACING`.

    Raises
    ------
    ValueError
        Naming ``edge``, unless it is a finite number > 0.
    """
    if not (_is_number(edge) and math.isfinite(edge) and edge > 0):
        raise ValueError(f"edge must be a finite number > 0, got {edge!r}")
    return max(SAMPLES_PER_EDGE, float(edge) / SAMPLE_SPACING)


def line_operator(
    mesh: Mesh, segments: ArrayLike, coordinates: str = "mean_value",
    samples_per_edge: float | None = None,
) -> tuple[sp.csr_matrix, NDArray[np.intp], NDArray[np.complex128]]:
    """Barycentric rows of equally spaced samples along each segment.

    Parameters
    ----------
    mesh : Mesh
    segments : (N, 2) complex array
        Endpoints in the mesh's coordinates, inside it.
    coordinates : str
        Barycentric family (that of the energy).
    samples_per_edge : float, optional
        Sample density: at least 3 samples per segment, spacing at most
        ``mesh.edge / samples_per_edge``; the bending term's
        (:func:`term_samples_per_edge`) by default.

    Returns
    -------
    operator : (P, V) float sparse matrix
        ``operator @ w`` are the images of the samples under the deformation ``w``.
    start : (N + 1,) int array
        Samples of segment k are rows ``start[k]:start[k + 1]``, in order from its
        first endpoint.
    points : (P,) complex array
        The samples.
    """
    if coordinates not in FAMILIES:
        raise ValueError(f"coordinates must be one of {FAMILIES}, got {coordinates!r}")
    if samples_per_edge is None:
        samples_per_edge = term_samples_per_edge(mesh.edge)
    seg = _segments(segments)
    length = np.abs(seg[:, 1] - seg[:, 0])
    counts = np.maximum(3, np.ceil(length * samples_per_edge / mesh.edge).astype(np.intp) + 1)
    start = np.concatenate([[0], np.cumsum(counts)])
    owner = np.repeat(np.arange(seg.shape[0]), counts)
    t = (np.arange(start[-1]) - start[owner]) / (counts[owner] - 1)
    points = seg[owner, 0] + t * (seg[owner, 1] - seg[owner, 0])
    # Keep samples on the mesh when an endpoint sits on the border of its rectangle.
    corner = complex(mesh.origin)
    points = (np.clip(points.real, corner.real, corner.real + mesh.width)
              + 1j * np.clip(points.imag, corner.imag, corner.imag + mesh.height))
    if points.size == 0:
        return sp.csr_matrix((0, mesh.vertices.shape[0])), start, points
    rows = point_constraints(mesh, points, points, coordinates).operator
    return sp.csr_matrix(rows.real), start, points


def line_energy_matrix(
    mesh: Mesh,
    segments: ArrayLike,
    coordinates: str = "mean_value",
    weight: float = DEFAULT_WEIGHT,
    *,
    stretch: tuple[float, float] = (1.0, 1.0),
    directions: ArrayLike | None = None,
) -> sp.csr_matrix:
    """The bending energy of the segments as a real ``(2V, 2V)`` PSD matrix.

    ``x^T M x`` with ``x = [Re w; Im w]`` is ``weight * A * sum_k (n . d_k / h)^2`` over
    the second differences ``d_k`` of each segment's sample images, ``n`` the unit normal
    of the segment's image under the plain stretch (see the module).

    Parameters
    ----------
    mesh : Mesh
    segments : (N, 2) complex array
        Endpoints in the mesh's coordinates; zero-length segments are skipped.
    coordinates : str
        Barycentric family of the energy.
    weight : float
        Weight of the term, >= 0.

    Other Parameters
    ----------------
    stretch : (float, float)
        Scale factors ``(sx, sy)`` of the plain stretch the warp is close to (output over
        input size): the bend is measured across ``diag(sx, sy) (q - p)``. ``(1, 1)``
        measures across the source segment.
    directions : (N,) complex array, optional
        The direction of each segment's image to measure across instead (finite,
        non-zero), e.g. in a first solve (:func:`retarget.pipeline.line_term`).

    Returns
    -------
    matrix : (2V, 2V) float sparse csr matrix
        Symmetric positive semi-definite; zero on every real affine map.
    """
    sx, sy = (float(v) for v in stretch)
    if not (math.isfinite(sx) and math.isfinite(sy) and sx > 0 and sy > 0):
        raise ValueError(f"stretch must be two positive factors, got {stretch!r}")
    seg = _segments(segments)
    if directions is None:
        vector = seg[:, 1] - seg[:, 0]
        image = vector.real * sx + 1j * vector.imag * sy
    else:
        image = np.asarray(directions, dtype=np.complex128).reshape(-1)
        if image.shape != (seg.shape[0],):
            raise ValueError(f"directions must have shape ({seg.shape[0]},), got "
                             f"{np.shape(directions)}")
    return BendRows(mesh, seg, coordinates, weight).matrix(image)


class BendRows:
    """The second differences of :func:`line_energy_matrix` before their projection.

    The rows ``R`` of the term are ``n . d_k`` for the second differences ``d_k`` of the
    samples' images; everything but the normals ``n`` (sampling, barycentric rows,
    scale) is made once here, so that terms across other directions of the same
    segments (:func:`retarget.pipeline.line_term` measures twice) cost three sparse
    products. Every matrix has the same stored pattern whatever the directions (a
    horizontal line's normal has no x part, and a product of zeros is otherwise not
    stored), so the solver's symbolic factorisation serves every direction.

    Parameters
    ----------
    mesh : Mesh
    segments : (N, 2) complex array
        Endpoints; zero-length segments are skipped (their directions are ignored).
    coordinates : str
    weight : float
        Of the term, >= 0.
    """

    def __init__(self, mesh: Mesh, segments: ArrayLike, coordinates: str, weight: float):
        if isinstance(weight, bool) or not math.isfinite(weight) or weight < 0:
            raise ValueError(f"weight must be a finite number >= 0, got {weight!r}")
        self._count = mesh.vertices.shape[0]
        seg = _segments(segments)
        self._kept = np.abs(seg[:, 1] - seg[:, 0]) > 1e-9 * mesh.edge
        seg = seg[self._kept]
        self._empty = seg.shape[0] == 0 or weight == 0
        if self._empty:
            return
        operator, start, _ = line_operator(mesh, seg, coordinates)
        # The first and last samples are the endpoints (kept on the mesh).
        self._ends = operator[np.stack([start[:-1], start[1:] - 1], axis=1).ravel()]
        counts = np.diff(start)
        owner = np.repeat(np.arange(seg.shape[0]), counts - 2)
        # Middle sample of every second difference, in global sample numbering.
        interior = np.ones(start[-1], dtype=bool)
        interior[start[:-1]] = interior[start[1:] - 1] = False
        middle = np.flatnonzero(interior)
        spacing = np.abs(seg[:, 1] - seg[:, 0]) / (counts - 1)
        scale = math.sqrt(weight * mesh.face_area) / spacing[owner]
        # The second differences' barycentric rows D (one per second difference, over
        # the V vertices), assembled from the three samples' rows (COO, duplicates
        # summed). R = [diag(n.real) D, diag(n.imag) D] on [Re w; Im w], so
        # R^T R = [[D^T X D, D^T Y D], [D^T Y D, D^T Z D]] for the diagonals X, Y, Z of
        # n.real^2, n.real n.imag and n.imag^2 over the rows: each block's entries are
        # (sum over rows k of D_ki D_kj times the row's factor), a fixed matrix ``pairs``
        # (entry of D^T D x row) times the factors.
        indptr, indices, data = operator.indptr, operator.indices, operator.data
        samples = np.stack([middle - 1, middle, middle + 1], axis=1).ravel()
        width = indptr[samples + 1] - indptr[samples]
        entry = np.repeat(indptr[samples] - np.cumsum(width) + width, width) + np.arange(
            width.sum())
        row = np.repeat(np.repeat(np.arange(middle.size), 3), width)
        coefficient = np.repeat((scale[:, None] * np.array([1.0, -2.0, 1.0])).ravel(), width)
        count = self._count
        differences = sp.csr_matrix((coefficient * data[entry], (row, indices[entry])),
                                    shape=(middle.size, count))
        differences.sum_duplicates()
        # Every pair (a, b) of entries of a row of D: D_ka D_kb at (column a, column b).
        per_row = np.diff(differences.indptr)
        first = np.repeat(differences.indptr[:-1], per_row)  # row start of each entry
        pair_count = np.repeat(per_row, per_row)  # partners of each entry
        left = np.repeat(np.arange(differences.nnz), pair_count)
        start_of = np.repeat(np.cumsum(pair_count) - pair_count, pair_count)
        right = np.repeat(first, pair_count) + np.arange(left.size) - start_of
        keys = (differences.indices[left].astype(np.int64) * count
                + differences.indices[right])
        block_keys, slot = np.unique(keys, return_inverse=True)
        pair_row = np.repeat(np.repeat(np.arange(middle.size), per_row), pair_count)
        self._pairs = sp.csr_matrix(
            (differences.data[left] * differences.data[right], (slot.ravel(), pair_row)),
            shape=(block_keys.size, middle.size))
        # The (2V, 2V) pattern: the four blocks at the same pattern, in CSR order.
        block_row, block_column = block_keys // count, block_keys % count
        full_row = np.concatenate([block_row, block_row, block_row + count,
                                   block_row + count])
        full_column = np.concatenate([block_column, block_column + count, block_column,
                                      block_column + count])
        self._order = np.argsort(full_row * (2 * count) + full_column, kind="stable")
        self._indices = full_column[self._order].astype(np.int32)
        self._indptr = np.searchsorted(full_row[self._order],
                                       np.arange(2 * count + 1)).astype(np.int32)
        self._segment_of_row = owner

    def directions(self, deformed: NDArray[np.complex128],
                   fallback: NDArray[np.complex128]) -> NDArray[np.complex128]:
        """The direction of each segment's image under ``deformed`` (end to end), for
        every segment given; ``fallback`` where it has none (a zero-length segment, or an
        image squeezed to a point)."""
        image = np.array(fallback, dtype=np.complex128)
        if not self._empty:
            ends = (self._ends @ np.asarray(deformed, dtype=np.complex128)).reshape(-1, 2)
            found = ends[:, 1] - ends[:, 0]
            kept = image[self._kept]
            image[self._kept] = np.where(np.abs(found) > 1e-9 * np.abs(kept), found, kept)
        return image

    def matrix(self, directions: NDArray[np.complex128]) -> sp.csr_matrix:
        """``R^T R`` for the normals of these directions, one per segment (all given,
        zero-length ones too): (2V, 2V) symmetric PSD, exactly symmetric, with the same
        stored pattern for every direction (explicit zeros kept)."""
        size = 2 * self._count
        if self._empty:
            return sp.csr_matrix((size, size))
        image = np.asarray(directions, dtype=np.complex128)[self._kept]
        if not np.all(np.isfinite(image)) or np.any(image == 0):
            raise ValueError("directions must be finite and non-zero")
        normal = (1j * image / np.abs(image))[self._segment_of_row]
        xx = self._pairs @ (normal.real * normal.real)
        xy = self._pairs @ (normal.real * normal.imag)
        yy = self._pairs @ (normal.imag * normal.imag)
        data = np.concatenate([xx, xy, xy, yy])[self._order]
        matrix = sp.csr_matrix((data, self._indices.copy(), self._indptr.copy()),
                               shape=(size, size))
        matrix.has_canonical_format = True
        return matrix


def line_bending(
    mesh: Mesh,
    deformed: ArrayLike,
    segments: ArrayLike,
    coordinates: str = "mean_value",
) -> NDArray[np.float64]:
    """Largest deviation of each segment's image from the chord between its end images.

    The segment is sampled :data:`MEASURE_OVERSAMPLING` times as densely as the bending
    term samples it (:func:`term_samples_per_edge`: a bow between the term's samples is
    seen) and mapped by the deformation's barycentric interpolant, the map the renderer
    inverts.

    Parameters
    ----------
    mesh : Mesh
    deformed : (V,) complex array
        Deformed vertices.
    segments : (N, 2) complex array
        Endpoints in the mesh's coordinates.
    coordinates : str
        Barycentric family of the deformation.

    Returns
    -------
    bending : (N,) float array
        In the units of ``deformed`` (output pixels in the pipeline).
    """
    seg = _segments(segments)
    w = np.asarray(deformed, dtype=np.complex128)
    if w.shape != (mesh.vertices.shape[0],):
        raise ValueError(
            f"deformed must have shape ({mesh.vertices.shape[0]},), got {w.shape}")
    if seg.shape[0] == 0:
        return np.zeros(0)
    operator, start, _ = line_operator(
        mesh, seg, coordinates, MEASURE_OVERSAMPLING * term_samples_per_edge(mesh.edge))
    images = operator @ w
    owner = np.repeat(np.arange(seg.shape[0]), np.diff(start))
    first, last = images[start[:-1]], images[start[1:] - 1]
    chord = last - first
    unit = chord / np.maximum(np.abs(chord), 1e-12)
    across = np.abs(((images - first[owner]) * np.conj(unit[owner])).imag)
    return np.maximum.reduceat(across, start[:-1])


def line_table(segments: ArrayLike, bending: ArrayLike, offset: complex = 0j
               ) -> list[list[float]]:
    """The kept segments as plain rows ``[x0, y0, x1, y1, bending]`` (JSON's form: the
    service's answers and the command line's report).

    Parameters
    ----------
    segments : (N, 2) complex array
        Endpoints (``RetargetResult.lines``: area coordinates of the input).
    bending : (N,) float array
        Each one's largest deviation (``RetargetResult.line_bending``, output pixels).
    offset : complex
        Added to every endpoint: ``-0.5 - 0.5j`` gives pixel coordinates.

    Returns
    -------
    rows : list of N lists of 5 floats
    """
    seg = _segments(segments) + offset
    bend = np.asarray(bending, dtype=np.float64).reshape(-1)
    if bend.shape != (seg.shape[0],):
        raise ValueError(f"bending must have shape ({seg.shape[0]},), got {bend.shape}")
    return np.column_stack([seg[:, 0].real, seg[:, 0].imag, seg[:, 1].real, seg[:, 1].imag,
                            bend]).tolist()


# ------------------------------------------------------------------------------ helpers


def _segments(segments: ArrayLike) -> NDArray[np.complex128]:
    try:
        seg = np.asarray(segments, dtype=np.complex128)
    except (TypeError, ValueError):
        raise ValueError("segments must be an (N, 2) complex array") from None
    if seg.size == 0:
        return np.zeros((0, 2), np.complex128)
    if seg.ndim != 2 or seg.shape[1] != 2 or not np.all(np.isfinite(seg)):
        raise ValueError(f"segments must be a finite (N, 2) complex array, got {seg.shape}")
    return seg


def _is_number(value: object) -> bool:
    """A real number, not a bool, not NaN."""
    return (not isinstance(value, bool) and isinstance(value, int | float | np.integer
                                                       | np.floating) and value == value)


def _gray_uint8(image: ArrayLike) -> NDArray[np.uint8]:
    """The image's gray in uint8: RGB(A) weighted as ITU-R 601 luma; a uint8 or uint16
    image scaled by its dtype's range, floats by 1 when they stay within [0, 1] and by
    255 otherwise (the range below 0 shifted up)."""
    array = np.asarray(image)
    full = _full_scale(array.dtype)
    if array.ndim == 3 and array.shape[2] in (3, 4):
        array = array[..., :3].astype(np.float32)
        array = array @ np.array([0.299, 0.587, 0.114], np.float32)
    if array.ndim != 2 or min(array.shape) < 2:
        raise ValueError(f"image must be a (H, W) or (H, W, 3) array, got {array.shape}")
    if array.dtype == np.uint8:
        return np.ascontiguousarray(array)
    return _scaled_uint8(array, full)


def _chroma_uint8(image: ArrayLike) -> list[NDArray[np.uint8]]:
    """The Cr and Cb channels (YCrCb) of an RGB(A) image in uint8, scaled as
    :func:`_gray_uint8`; none for a gray image."""
    array = np.asarray(image)
    if array.ndim != 3 or array.shape[2] not in (3, 4):
        return []
    rgb = array[..., :3]
    if rgb.dtype != np.uint8:
        rgb = _scaled_uint8(rgb, _full_scale(array.dtype))
    ycrcb = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2YCrCb)
    return [np.ascontiguousarray(ycrcb[..., 1]), np.ascontiguousarray(ycrcb[..., 2])]


def _full_scale(dtype: np.dtype) -> float | None:
    """The value of white of an unsigned integer dtype; None for others."""
    if np.issubdtype(dtype, np.unsignedinteger):
        return float(np.iinfo(dtype).max)
    return None


def _scaled_uint8(array: NDArray, full: float | None) -> NDArray[np.uint8]:
    """``array`` to uint8 with ``full`` as white (None: 1 or 255 by its largest value)."""
    values = array.astype(np.float32)
    if not np.all(np.isfinite(values)):
        raise ValueError("image must be finite")
    low, high = float(values.min()), float(values.max())
    top = full if full is not None else (255.0 if high > 1.0 else 1.0)
    low = min(low, 0.0)
    return np.clip((values - low) * (255.0 / max(top - low, 1e-12)) + 0.5, 0, 255).astype(
        np.uint8)


def _inside_fraction(segments: NDArray[np.complex128], solid: NDArray[np.bool_],
                     offset: float) -> NDArray[np.float64]:
    """Fraction of each segment's length (sampled every pixel) with ``solid`` pixels on
    both sides, ``offset`` pixels away: a line drawn over plain ground is salient itself,
    so its own pixels do not say it is inside an object."""
    length = np.abs(segments[:, 1] - segments[:, 0])
    counts = np.maximum(2, np.ceil(length).astype(np.intp) + 1)
    owner = np.repeat(np.arange(segments.shape[0]), counts)
    start = np.concatenate([[0], np.cumsum(counts)])
    t = (np.arange(start[-1]) - start[owner]) / (counts[owner] - 1)
    points = segments[owner, 0] + t * (segments[owner, 1] - segments[owner, 0])
    normal = 1j * (segments[:, 1] - segments[:, 0]) / np.maximum(length, 1e-12)
    both = np.ones(points.size, dtype=bool)
    for side in (-1.0, 1.0):
        shifted = points + side * offset * normal[owner]
        col = np.clip(np.round(shifted.real).astype(np.intp), 0, solid.shape[1] - 1)
        row = np.clip(np.round(shifted.imag).astype(np.intp), 0, solid.shape[0] - 1)
        both &= solid[row, col]
    return np.bincount(owner, weights=both, minlength=segments.shape[0]) / counts
