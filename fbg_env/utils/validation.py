"""Argument checks shared by the public entry points (one owner for each kind of check)."""

from __future__ import annotations

from numbers import Integral

import numpy as np


class BoolArgumentError(TypeError, ValueError):
    """A flag that is not a bool. A TypeError (the argument's type is wrong) that is also a
    ValueError, so callers that caught the ValueError some checks raised before still do."""


def checked_bool(value: object, name: str, *, allow_none: bool = False) -> bool | None:
    """``value`` as a Python bool: a ``bool`` or ``numpy.bool_`` (and None where ``allow_none``:
    returned as None). Anything else, 0 and 1 included, raises :class:`BoolArgumentError`
    naming ``name`` and what was given."""
    if value is None and allow_none:
        return None
    if not isinstance(value, (bool, np.bool_)):
        expected = "a bool or None" if allow_none else "a bool"
        raise BoolArgumentError(f"{name} must be {expected}, got {value!r}")
    return bool(value)


class IntArgumentError(TypeError, ValueError):
    """A count, size or seed that is not an int in its range. A TypeError and a ValueError
    (callers caught either before this check was shared)."""


def checked_int(
    value: object, name: str, *, minimum: int | None = None, allow_none: bool = False
) -> int | None:
    """``value`` as a Python int: an ``int`` or numpy integer (not a bool), at least ``minimum``
    when one is given (and None where ``allow_none``: returned as None). Anything else raises
    :class:`IntArgumentError` naming ``name``, the expected range and what was given."""
    if value is None and allow_none:
        return None
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, Integral)
        or (minimum is not None and value < minimum)
    ):
        expected = "an int" if minimum is None else f"an int >= {minimum}"
        expected += " or None" if allow_none else ""
        raise IntArgumentError(f"{name} must be {expected}, got {value!r}")
    return int(value)


__all__ = ["BoolArgumentError", "IntArgumentError", "checked_bool", "checked_int"]
