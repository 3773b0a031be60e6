"""Writing a run's small files so that a full disk leaves no half-written one behind."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from primitives.errors import OutputError


def write_atomic(path: Path, text: str, what: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file beside it (renamed into place).

    Raises:
        OutputError: it cannot be written (``what`` names it: "the manifest", ...); neither
            the temporary file nor a partial ``path`` is left.
    """
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise OutputError(what, path, exc) from None
    return path
