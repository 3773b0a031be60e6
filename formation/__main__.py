"""``formation`` and ``python -m formation``: the one entry point of every process of a run.

It keeps the working directory off the module path (a user's folder named like one of the
project's packages, ``scenarios/`` say, must not shadow it), chooses which code runs the message
path (``formation.message_path``) before anything else of the project is imported, then runs
the command line (``formation.cli``).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path


def _keep_the_working_directory_off_the_path() -> None:
    """``python -m formation`` puts the working directory first on ``sys.path``; drop it unless
    it is the checkout this package comes from."""
    if not sys.path or sys.flags.safe_path:
        return
    first = Path(sys.path[0] or os.curdir).resolve()
    if first == Path.cwd().resolve() and first != Path(__file__).resolve().parents[1]:
        del sys.path[0]


def main(argv: Sequence[str] | None = None) -> int:
    _keep_the_working_directory_off_the_path()
    from formation.message_path import choose

    choose()
    from formation.cli import run

    return run(argv)


if __name__ == "__main__":
    raise SystemExit(main())
