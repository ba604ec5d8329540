"""The one image policy of the library: which arrays are images, checked at the boundary.

Images are arrays ``(rows, cols)`` (gray) or ``(rows, cols, 3 | 4)`` (RGB, RGBA), of dtype
uint8, uint16 or float32 (values in [0, 1]), finite; every stage returns the dtype and
channels it was given. A trailing channel axis of size 1 is accepted as gray. Callers
differ only where :func:`check_image`'s keywords say: the smallest size (the pipeline needs
2 x 2, the renderer and the encoder 1 x 1), and the encoder also takes any floating dtype
but then demands values in [0, 1] (it scales them by 255).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["IMAGE_DTYPES", "check_image"]

IMAGE_DTYPES: tuple[type, ...] = (np.uint8, np.uint16, np.float32)


def check_image(
    image: ArrayLike,
    name: str = "image",
    *,
    min_size: int = 2,
    any_float: bool = False,
    unit_range: bool = False,
    squeeze: bool = True,
) -> NDArray:
    """Validate an image array and return it (gray with a singleton channel squeezed).

    Parameters
    ----------
    image : (rows, cols) or (rows, cols, 1 | 3 | 4) array_like
        The candidate image; not copied if it is already an array.
    name : str
        The parameter name used in error messages.
    min_size : int
        Smallest number of rows and columns.
    any_float : bool
        Accept any floating dtype (float16, float64, ...), not only float32.
    unit_range : bool
        Demand floating values in [0, 1].
    squeeze : bool
        Return a ``(rows, cols, 1)`` image as ``(rows, cols)`` (a view).

    Returns
    -------
    image : ndarray

    Raises
    ------
    ValueError
        Naming ``name``: not an array, wrong dtype or shape, too small, a floating image
        with NaN or infinity, or (``unit_range``) values outside [0, 1].
    """
    try:
        array = np.asarray(image)
    except (TypeError, ValueError) as error:  # ragged nested lists, for one
        raise ValueError(f"{name} must be an array, got {type(image).__name__}") from error
    floating = np.issubdtype(array.dtype, np.floating)
    if not (array.dtype in IMAGE_DTYPES or (any_float and floating)):
        kinds = "floating point" if any_float else "float32"
        raise ValueError(f"{name} must be uint8, uint16 or {kinds}, got dtype {array.dtype}")
    if array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] not in (1, 3, 4)):
        raise ValueError(
            f"{name} must have shape (rows, cols) or (rows, cols, 1|3|4), got {array.shape}"
        )
    if array.shape[0] < min_size or array.shape[1] < min_size:
        raise ValueError(
            f"{name} must be at least {min_size} x {min_size} pixels, got {array.shape[:2]}"
        )
    if floating:
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{name} must not contain NaN or infinity")
        if unit_range:
            low, high = float(array.min()), float(array.max())
            if low < 0.0 or high > 1.0:
                raise ValueError(
                    f"{name} values must lie in [0, 1] (floating point), got "
                    f"[{low:g}, {high:g}]"
                )
    if squeeze and array.ndim == 3 and array.shape[2] == 1:
        array = array[..., 0]
    return array
