"""Atomic file writes: write to a temporary file in the target's folder, fsync, then rename.

An interrupted write never leaves a half-written file under the target name, and a failed one
leaves no temporary file behind.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO


def atomic_write(
    path: str | os.PathLike[str], write: Callable[[IO], None], binary: bool = True
) -> Path:
    """Call ``write(stream)`` on a temporary file next to ``path``, then move it into place.

    The parent folder is created if needed; the file gets the usual permissions (mkstemp's
    0600 narrowed by the umask). Returns the target path.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        # Text is written untranslated (newline=""), as the csv module expects.
        text = {"encoding": "utf-8", "newline": ""}
        with os.fdopen(handle, "wb" if binary else "w", **({} if binary else text)) as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_name, 0o666 & ~umask)
        os.replace(tmp_name, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        raise
    return target
