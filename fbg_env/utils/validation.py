"""Argument checks shared by the public entry points (one owner for each kind of check)."""

from __future__ import annotations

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


__all__ = ["BoolArgumentError", "checked_bool"]
