"""Compiled fine-grained saliency (numba) for :mod:`retarget.importance`.

The same map as OpenCV's ``cv2.saliency.StaticSaliencyFineGrained`` (Montabone and Soto
2010), bit for bit, in a fraction of its time and without holding the GIL. Its C++ loops
evaluate every pixel through a generic accessor; this kernel runs the same arithmetic in
the same order and the same precision:

1. (caller) ``gray`` blurred twice by a 3 x 3 Gaussian, its float32 integral image.
2. For each neighbourhood ``m`` in :data:`NEIGHBOURHOODS`, the box ``[x - m + 1,
   x + m + 1) x [y - m + 1, y + m + 1)`` clipped to the image: ``value = ((S22 + S11) -
   S21) - S12`` in float32, ``mean = (value - centre) / (area - 1)``; the centre-surround
   differences ``centre - mean`` (on) and ``mean - centre`` (off), where positive,
   truncated to uint8 and summed over the scales.
3. Each sum scaled to ``uint8(255 * float32(sum / max))``; the two added and scaled by
   ``255 / max(max on, max off)`` in double precision and truncated to an int, of which
   the low byte is kept (OpenCV's out-of-range conversion on x86, which wraps where
   ``on + off`` exceeds that maximum). A flat image gives zeros, as OpenCV's does.

Tests compare it with OpenCV on photographs and generated images.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Half sizes of the centre-surround boxes, OpenCV's six scales.
NEIGHBOURHOODS = np.array([12, 24, 48, 28, 56, 112], dtype=np.int64)


@njit(cache=True, nogil=True, error_model="numpy")
def fine_grained_bytes(blurred, integral, neighbourhoods):
    """The fine-grained saliency of ``blurred`` (uint8 (rows, cols)) as uint8 (notes).

    ``integral`` is ``cv2.integral(blurred, sdepth=cv2.CV_32F)``, (rows + 1, cols + 1).
    """
    rows, cols = blurred.shape
    on_sum = np.zeros((rows, cols), dtype=np.int32)
    off_sum = np.zeros((rows, cols), dtype=np.int32)
    centre = blurred.astype(np.float32)
    for m in neighbourhoods:
        # The box [x1, x2) is clipped on the left (x1 = 0) for x < left and on the right
        # (x2 = cols) for x >= right. Between those columns its corners move with x or
        # stay put, so each span below reads the integral image contiguously and
        # vectorises: with every x clipped (a gather) and a branch on the differences'
        # signs the kernel took 3.6x as long (1.2 ms at 256 x 192).
        left = min(m - 1, cols)
        right = min(max(cols - m, 0), cols)
        low, high = min(left, right), max(left, right)
        for y in range(rows):
            y1 = min(max(y - m + 1, 0), rows)
            y2 = min(max(y + m + 1, 0), rows)
            height = y2 - y1
            upper, lower = integral[y1], integral[y2]
            c, on, off = centre[y], on_sum[y], off_sum[y]
            # x < low: x1 = 0, x2 = x + m + 1.
            upper_right, lower_right = upper[m + 1:], lower[m + 1:]
            for x in range(low):
                box = ((lower_right[x] + upper[0]) - lower[0]) - upper_right[x]
                area = np.float32((x + m + 1) * height - 1)
                _add_differences(on, off, x, c[x], (box - c[x]) / area)
            c_mid, on_mid, off_mid = centre[y, low:], on_sum[y, low:], off_sum[y, low:]
            if left <= right:  # x1 = x - m + 1, x2 = x + m + 1
                upper_left, lower_left = upper[low - m + 1:], lower[low - m + 1:]
                upper_right, lower_right = upper[low + m + 1:], lower[low + m + 1:]
                area = np.float32(2 * m * height - 1)
                for x in range(high - low):
                    box = ((lower_right[x] + upper_left[x]) - lower_left[x]) - upper_right[x]
                    _add_differences(on_mid, off_mid, x, c_mid[x], (box - c_mid[x]) / area)
            else:  # x1 = 0, x2 = cols: the whole width
                box = ((lower[cols] + upper[0]) - lower[0]) - upper[cols]
                area = np.float32(cols * height - 1)
                for x in range(high - low):
                    _add_differences(on_mid, off_mid, x, c_mid[x], (box - c_mid[x]) / area)
            # x >= high: x1 = x - m + 1, x2 = cols.
            c_end, on_end, off_end = centre[y, high:], on_sum[y, high:], off_sum[y, high:]
            upper_left, lower_left = upper[high - m + 1:], lower[high - m + 1:]
            for x in range(cols - high):
                box = ((lower[cols] + upper_left[x]) - lower_left[x]) - upper[cols]
                area = np.float32((cols - (x + high - m + 1)) * height - 1)
                _add_differences(on_end, off_end, x, c_end[x], (box - c_end[x]) / area)
    top_on = on_sum.max()
    top_off = off_sum.max()
    on8 = np.zeros((rows, cols), dtype=np.int32)
    off8 = np.zeros((rows, cols), dtype=np.int32)
    for y in range(rows):
        for x in range(cols):
            if top_on > 0:
                on8[y, x] = int(255.0 * np.float32(np.float32(on_sum[y, x]) / np.float32(top_on)))
            if top_off > 0:
                off8[y, x] = int(
                    255.0 * np.float32(np.float32(off_sum[y, x]) / np.float32(top_off))
                )
    top = max(on8.max(), off8.max())
    result = np.zeros((rows, cols), dtype=np.uint8)
    if top > 0:
        for y in range(rows):
            for x in range(cols):
                value = 255.0 * np.float64(np.float32(on8[y, x] + off8[y, x])) / np.float64(
                    np.float32(top)
                )
                result[y, x] = int(value) & 0xFF
    return result


@njit
def _add_differences(on, off, x, centre, mean):
    """Add the centre-surround differences at ``x`` where positive, truncated (as ``int``),
    without a branch on their sign, which changes from pixel to pixel: the loops calling it
    vectorise. (Numba's ``inline="always"`` kept them from it; LLVM inlines this anyway.)"""
    on[x] += np.int32(max(centre - mean, np.float32(0.0)))
    off[x] += np.int32(max(mean - centre, np.float32(0.0)))


#: The image sides seeding the minimum barrier distance, in the order of its output.
SIDES = ("top", "bottom", "left", "right")
#: "Infinite" distance of a pixel not reached yet (finite, so min and max stay plain).
_UNREACHED = np.float32(1e30)


@njit(cache=True, nogil=True, error_model="numpy", fastmath=True)
def barrier_distance_per_side(channels, passes):
    """Minimum barrier distance from each image side, summed over channels (FastMBD).

    ``channels`` is float32 ``(C, rows, cols)``; returns float32 ``(rows, cols, 4)``: for
    each side of :data:`SIDES`, the sum over channels of the smallest barrier ``max - min``
    of the channel's values along a 4-connected path from a pixel of that side to each
    pixel (Zhang et al., "Minimum Barrier Salient Object Detection at 80 FPS", ICCV 2015).
    ``passes`` raster scans alternate forward (from the left and upper neighbour) and
    backward (right and lower); three approximate the exact transform closely. The four
    sides are the innermost axis, so each relaxation is one short vector operation.
    """
    count, rows, cols = channels.shape
    result = np.zeros((rows, cols, 4), dtype=np.float32)
    upper = np.empty((rows, cols, 4), dtype=np.float32)
    lower = np.empty((rows, cols, 4), dtype=np.float32)
    distance = np.empty((rows, cols, 4), dtype=np.float32)
    for c in range(count):
        image = channels[c]
        for y in range(rows):
            for x in range(cols):
                for s in range(4):
                    upper[y, x, s] = image[y, x]
                    lower[y, x, s] = image[y, x]
                    distance[y, x, s] = _UNREACHED
                distance[y, x, 0] = 0.0 if y == 0 else _UNREACHED
                distance[y, x, 1] = 0.0 if y == rows - 1 else _UNREACHED
                distance[y, x, 2] = 0.0 if x == 0 else _UNREACHED
                distance[y, x, 3] = 0.0 if x == cols - 1 else _UNREACHED
        for scan in range(passes):
            step = 1 if scan % 2 == 0 else -1
            for i in range(rows):
                y = i if step == 1 else rows - 1 - i
                ny = y - step
                for j in range(cols):
                    x = j if step == 1 else cols - 1 - j
                    nx = x - step
                    value = image[y, x]
                    if 0 <= ny < rows:
                        _relax(upper, lower, distance, y, x, ny, x, value)
                    if 0 <= nx < cols:
                        _relax(upper, lower, distance, y, x, y, nx, value)
        for y in range(rows):
            for x in range(cols):
                for s in range(4):
                    result[y, x, s] += distance[y, x, s]
    return result


@njit(inline="always", fastmath=True)
def _relax(upper, lower, distance, y, x, ny, nx, value):
    """Take the path through neighbour ``(ny, nx)`` where its barrier is lower, per side
    (a neighbour no path has reached yet has no path to extend)."""
    for s in range(4):
        high = max(upper[ny, nx, s], value)
        low = min(lower[ny, nx, s], value)
        better = (high - low < distance[y, x, s]) & (distance[ny, nx, s] < _UNREACHED)
        distance[y, x, s] = high - low if better else distance[y, x, s]
        upper[y, x, s] = high if better else upper[y, x, s]
        lower[y, x, s] = low if better else lower[y, x, s]



@njit(cache=True, nogil=True)
def sum_without_largest(per_side):
    """``per_side.sum(axis=2) - per_side.max(axis=2)`` of a ``(rows, cols, 4)`` array: the
    barrier from the three sides most connected to each pixel (numpy's reductions over a
    trailing axis of four cost more than the transform itself)."""
    rows, cols, sides = per_side.shape
    result = np.empty((rows, cols), dtype=np.float32)
    for y in range(rows):
        for x in range(cols):
            total = np.float32(0.0)
            largest = per_side[y, x, 0]
            for s in range(sides):
                total += per_side[y, x, s]
                largest = max(largest, per_side[y, x, s])
            result[y, x] = total - largest
    return result
