"""The bus's C modules (``bus._wire``, the lockstep codec; ``bus._mix``, the link model's
hashing), built at install beside the compiled message path: each one, or None where it is not
built or not in use (``formation.message_path`` keeps them out of a run of the Python code).
Their callers have a Python path of their own that gives the same answers."""

from __future__ import annotations

import importlib
from typing import Any


def c_module(name: str) -> Any:
    """The C module ``name``, or None."""
    try:
        return importlib.import_module(name)
    except ImportError:
        return None
