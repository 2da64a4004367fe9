"""Path arguments: every public function that takes a file or folder accepts ``str`` and
``os.PathLike`` and says clearly when it got something else."""

from __future__ import annotations

import os
from pathlib import Path

#: What a path argument may be.
PathArg = str | os.PathLike[str]


def as_path(value: PathArg, name: str = "path") -> Path:
    """``value`` as a :class:`~pathlib.Path`; TypeError naming ``name`` for a non-path, ValueError
    for an empty string."""
    if not isinstance(value, (str, os.PathLike)):
        raise TypeError(f"{name} must be a str or os.PathLike, got {type(value).__name__}")
    if isinstance(value, str) and not value:
        raise ValueError(f"{name} must not be empty")
    return Path(value)
