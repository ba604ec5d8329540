"""Argument checks shared by the library's public functions (messages name the parameter)."""

from __future__ import annotations

import numbers
from typing import Literal, overload

import numpy as np

__all__ = ["LINE_MODES", "check_integer", "check_lines_mode", "is_integer"]

#: Values of the ``lines`` switch (:mod:`retarget.lines`, which re-exports it and its
#: check: they live here so that the CLI's parent process checks ``--lines`` without
#: importing scipy).
LINE_MODES = ("auto", "none")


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
