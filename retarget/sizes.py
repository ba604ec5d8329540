"""Output sizes: the aspect ratio a user gives and the output size it makes.

Kept apart from :mod:`retarget.pipeline` (which re-exports all of it) so that what only
checks or computes sizes, a batch's parent process or the service's form checks, does
not import scipy and the solver.
"""

from __future__ import annotations

import math
import re

import numpy as np

from retarget._validate import is_integer

__all__ = ["MAX_ASPECT", "MAX_SCALE", "MAX_SIDE", "parse_aspect", "target_size"]

#: Widest or tallest aspect ratio accepted, for the input and the output.
MAX_ASPECT = 20.0
#: The most an axis may be enlarged or shrunk by.
MAX_SCALE = 8.0
#: Largest output side in pixels.
MAX_SIDE = 16384


def parse_aspect(aspect: float | str) -> float:
    """Width:height ratio from ``1.5``, ``"1.5"``, ``"16:9"`` or ``"16/9"``.

    Raises
    ------
    ValueError
        Naming ``aspect``, for anything else, non-positive values, or a ratio beyond
        :data:`MAX_ASPECT` either way.
    """
    if isinstance(aspect, bool):
        raise ValueError(f"aspect must be a number or 'W:H', got {aspect!r}")
    if isinstance(aspect, int | float | np.floating | np.integer):
        value = float(aspect)
    elif isinstance(aspect, str):
        match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(?:[:/x]\s*([0-9]*\.?[0-9]+)\s*)?",
                             aspect)
        if not match:
            raise ValueError(f"aspect must be a number or 'W:H' like '16:9', got {aspect!r}")
        numerator = float(match.group(1))
        denominator = float(match.group(2)) if match.group(2) else 1.0
        if denominator == 0:
            raise ValueError(f"aspect must not divide by zero, got {aspect!r}")
        value = numerator / denominator
    else:
        raise ValueError(f"aspect must be a number or 'W:H', got {type(aspect).__name__}")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"aspect must be positive and finite, got {aspect!r}")
    if not 1 / MAX_ASPECT <= value <= MAX_ASPECT:
        raise ValueError(
            f"aspect must be between 1:{MAX_ASPECT:g} and {MAX_ASPECT:g}:1, got {aspect!r}"
        )
    return value


def target_size(
    width: int, height: int, *, aspect: float | str | None = None,
    size: tuple[int, int] | None = None,
) -> tuple[int, int]:
    """Output (width, height) for an input size and an aspect ratio or explicit size.

    With ``aspect`` the output keeps the input's height and narrows (when the target is
    narrower than the input) or keeps its width and lowers (when wider).
    """
    if (aspect is None) == (size is None):
        raise ValueError("give exactly one of aspect and size")
    if aspect is not None:
        ratio = parse_aspect(aspect)
        if ratio <= width / height:
            out = (max(1, round(height * ratio)), height)
        else:
            out = (width, max(1, round(width / ratio)))
    else:
        try:
            out_w, out_h = size  # type: ignore[misc]
        except (TypeError, ValueError):
            raise ValueError(f"size must be a (width, height) pair, got {size!r}") from None
        if not (is_integer(out_w, minimum=-(2**62)) and is_integer(out_h, minimum=-(2**62))):
            raise ValueError(f"size must hold two integers, got {size!r}")
        out = (int(out_w), int(out_h))
    out_w, out_h = out
    if min(out_w, out_h) < 2:
        if aspect is not None:
            raise ValueError(
                f"aspect {aspect!r} of a {width} x {height} image gives {out_w} x {out_h} "
                "pixels: the output must be at least 2 x 2")
        raise ValueError(f"size must be at least 2 x 2 pixels, got {out_w} x {out_h}")
    if max(out_w, out_h) > MAX_SIDE:
        raise ValueError(f"size must be at most {MAX_SIDE} pixels a side, got {out_w} x {out_h}")
    if not 1 / MAX_ASPECT <= out_w / out_h <= MAX_ASPECT:
        raise ValueError(f"size has an aspect ratio beyond {MAX_ASPECT:g}:1: {out_w} x {out_h}")
    scales = (out_w / width, out_h / height)
    if max(scales) > MAX_SCALE or min(scales) < 1 / MAX_SCALE:
        raise ValueError(
            f"size changes an axis by more than {MAX_SCALE:g}x: {width} x {height} -> "
            f"{out_w} x {out_h}"
        )
    return out_w, out_h
