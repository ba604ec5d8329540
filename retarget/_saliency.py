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
    for m in neighbourhoods:
        for y in range(rows):
            y1 = min(max(y - m + 1, 0), rows)
            y2 = min(max(y + m + 1, 0), rows)
            for x in range(cols):
                x1 = min(max(x - m + 1, 0), cols)
                x2 = min(max(x + m + 1, 0), cols)
                centre = np.float32(blurred[y, x])
                box = ((integral[y2, x2] + integral[y1, x1]) - integral[y2, x1]) - integral[
                    y1, x2
                ]
                mean = (box - centre) / np.float32((x2 - x1) * (y2 - y1) - 1)
                on = centre - mean
                off = mean - centre
                if on > 0:
                    on_sum[y, x] += int(on)
                if off > 0:
                    off_sum[y, x] += int(off)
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
