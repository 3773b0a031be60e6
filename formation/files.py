"""A run directory's small files: written so that a full disk leaves no half-written one behind,
and the manifest read back (by the run's commands and by its report)."""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any

from primitives.errors import OutputError

MANIFEST_FILE = "manifest.json"


def read_manifest(run_dir: Path) -> dict[str, Any]:
    """A run directory's manifest (empty if it has none)."""
    path = run_dir / MANIFEST_FILE
    if not path.exists():
        return {}
    data: dict[str, Any] = json.loads(path.read_text())
    return data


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
