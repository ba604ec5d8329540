"""Argument checks shared by the library's public functions (messages name the parameter)."""

from __future__ import annotations

import math
import numbers
from typing import Literal, overload

import numpy as np

__all__ = ["DEFAULT_LINE_MIN_LENGTH", "DEFAULT_LINE_WEIGHT", "DEFAULT_UPRIGHT", "LINE_MODES",
           "MAX_LINE_WEIGHT", "MAX_UPRIGHT", "check_integer", "check_line_min_length",
           "check_line_weight", "check_lines_mode", "check_upright", "is_integer"]

#: Values of the ``lines`` switch (:mod:`retarget.lines`, which re-exports it and its
#: check: they live here so that the CLI's parent process checks ``--lines`` without
#: importing scipy).
LINE_MODES = ("auto", "none")
#: Default shortest segment kept, as a fraction of the image's longer side
#: (:data:`retarget.lines.DEFAULT_MIN_LENGTH`; here with the weight's bounds and their
#: checks, for the same reason as the switch).
DEFAULT_LINE_MIN_LENGTH = 0.15
#: Default weight of the bending term (on the scale of the face weights, see
#: :mod:`retarget.lines`). On the 60 generated scenes of bench/lines.py, with
#: :data:`retarget.lines.OBJECT_BOOST` and the extension along edges, 1024 and 4096 left
#: 22 of 144 lines more than 1 px off straight (11 scenes' objects worse by over 0.01
#: either way), but 1024 once squashed an object by 0.35 in proportion against 0.08 at
#: most with 4096, 8192 left 24. (Without the boost and the extension 64, 128, 256 and
#: 1024 had left 43, 36, 31 and 30 lines.)
DEFAULT_LINE_WEIGHT = 4096.0
#: Largest weight of the bending term. Lines stop straightening long before (camera at
#: 3:4: 0.44 px at 1e4, 1e5 and 1e6 alike), and from about 1e8 the term swamps the
#: energy in double precision: the solve reports the system as singular.
MAX_LINE_WEIGHT = 1e4
#: ``upright`` of :func:`retarget.retarget` by default: the weight of the turning term
#: (:func:`retarget.pipeline.upright_term`) over each face's weight above the floor.
#: Against 0 (the conformal energy alone), on the generated scenes of ``bench/lines.py``
#: (640 px, the warp alone) it took the turn of important faces from 5.4 to 0.5 degrees
#: (95th percentile, the median scene) and the objects changed by more than 3% in
#: proportion from 30 of 96 to 8 (45 of 152 to 28 on 108 scenes nothing was tuned on);
#: on ``bench/objects.py`` the worst object from 1.112 to 1.051 in proportion (with its
#: own mask 1.199 to 1.043). 0.5 did as well on the generated scenes but left photos
#: turned (4:3 -> 9:16 at 320 px: rocket 8.1 degrees, against 11.6 at 0 and 5.7 here).
#: The price is some of the conformality of what it holds upright: the face of
#: ``data.astronaut`` at 16:9 has a median distortion of 1.065 (1.019 at 0) and turns
#: 3.6 degrees, not 10.5.
DEFAULT_UPRIGHT = 2.0
#: Largest ``upright`` accepted. Both live here, with :func:`check_upright`, so that the
#: CLI's parent process checks ``--upright`` without importing scipy;
#: :mod:`retarget.pipeline` re-exports them.
MAX_UPRIGHT = 1e4


def is_integer(value: object, *, minimum: int = 1, maximum: int | None = None) -> bool:
    """Whether ``value`` is an integer (not a bool) in ``[minimum, maximum]``.

    Python and numpy integers count; floats, even integral ones such as ``2.0``, do not.
    """
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
        return False
    return minimum <= value and (maximum is None or value <= maximum)


@overload
def check_integer(
    value: object, name: str, *, minimum: int = ..., maximum: int | None = ...,
    optional: Literal[False] = ...,
) -> int: ...


@overload
def check_integer(
    value: object, name: str, *, minimum: int = ..., maximum: int | None = ...,
    optional: bool,
) -> int | None: ...


def check_integer(
    value: object,
    name: str,
    *,
    minimum: int = 1,
    maximum: int | None = None,
    optional: bool = False,
) -> int | None:
    """Validate an integer argument and return it as a Python ``int``.

    Parameters
    ----------
    value : object
        The argument.
    name : str
        The parameter name used in the error message.
    minimum, maximum : int, optional
        Inclusive bounds; no upper bound by default.
    optional : bool
        Accept ``None`` (and return it).

    Returns
    -------
    int or None

    Raises
    ------
    ValueError
        Naming ``name``, for a bool, a non-integer or a value out of bounds.
    """
    if optional and value is None:
        return None
    if not is_integer(value, minimum=minimum, maximum=maximum):
        if maximum is not None:
            wanted = f"an integer in [{minimum}, {maximum}]"
        elif minimum == 1:
            wanted = "a positive integer"
        else:
            wanted = f"an integer >= {minimum}"
        raise ValueError(f"{name} must be {wanted}{' or None' if optional else ''}, "
                         f"got {value!r}")
    return int(value)  # type: ignore[call-overload]


def check_lines_mode(lines: str) -> str:
    """Validate the ``lines`` switch; returns it.

    Raises
    ------
    ValueError
        Naming ``lines``, for anything but :data:`LINE_MODES`.
    """
    if not isinstance(lines, str) or lines not in LINE_MODES:
        raise ValueError(f"lines must be one of {LINE_MODES}, got {lines!r}")
    return lines


def check_line_min_length(min_length: float) -> float:
    """Validate ``line_min_length`` of :func:`retarget.retarget` (a fraction of the
    longer side in ``(0, 1]``); returns it as a float.

    Raises
    ------
    ValueError
        Naming ``line_min_length``.
    """
    if isinstance(min_length, bool | np.bool_) or not isinstance(
            min_length, numbers.Real) or not (
            math.isfinite(min_length) and 0 < min_length <= 1):
        raise ValueError(
            f"line_min_length must be a fraction of the longer side in (0, 1], got "
            f"{min_length!r}")
    return float(min_length)


def check_line_weight(weight: float) -> float:
    """Validate ``line_weight`` of :func:`retarget.retarget` (finite, in
    ``[0, MAX_LINE_WEIGHT]``); returns it as a float.

    Raises
    ------
    ValueError
        Naming ``line_weight``.
    """
    if isinstance(weight, bool | np.bool_) or not isinstance(weight, numbers.Real) or not (
            math.isfinite(weight) and 0 <= weight <= MAX_LINE_WEIGHT):
        raise ValueError(
            f"line_weight must be a finite number in [0, {MAX_LINE_WEIGHT:g}], got "
            f"{weight!r}")
    return float(weight)


def check_upright(upright: float) -> float:
    """Validate ``upright`` of :func:`retarget.retarget`; returns it as a float.

    Raises
    ------
    ValueError
        Naming ``upright``, unless it is a finite number in ``[0, MAX_UPRIGHT]``.
    """
    if isinstance(upright, bool | np.bool_) or not isinstance(upright, numbers.Real) or not (
            math.isfinite(upright) and 0 <= upright <= MAX_UPRIGHT):
        raise ValueError(
            f"upright must be a finite number in [0, {MAX_UPRIGHT:g}], got {upright!r}")
    return float(upright)
