"""The process that hosts a run's FMUs apart from the plant (``plant.fmu.host_process``), as the
application starts it (``python -m formation.run.fmu_host``): the message path chosen first, as in
every process of a run, so that a process never runs compiled code older than its sources."""

from __future__ import annotations

import sys


def main() -> int:
    from formation.message_path import choose

    choose()  # (an entry point: before the packages are imported)
    from plant.fmu.host_process import main as serve

    return serve(sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())
