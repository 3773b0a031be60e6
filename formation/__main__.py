"""``formation`` and ``python -m formation``: the one entry point of every process of a run.

It chooses which code runs the message path (``formation.message_path``) before anything else
of the project is imported, then runs the command line (``formation.cli``).
"""

from __future__ import annotations

from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    from formation.message_path import choose

    choose()
    from formation.cli import run

    return run(argv)


if __name__ == "__main__":
    raise SystemExit(main())
