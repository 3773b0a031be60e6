"""Whether this machine can hold a run's processes: the processes layout starts one interpreter
and one zenoh session per robot, plus the plant and the reference, all on this machine.

The launcher estimates what they need (memory, the threads and process ids their sessions
take, the plant's connections: one per robot, each a file descriptor) from per-process figures
measured on the project's machine (docs/performance.md), compares with what the machine has
(``/proc/meminfo``'s MemAvailable, ``kernel.pid_max`` and ``threads-max``, the file-descriptor
limit) and refuses what cannot fit, naming the limit and the ways out: the in-process layout
(one process, thousands of robots), a router and several hosts (``docs/deployment.md``), or
``--force`` to start it anyway.
"""

from __future__ import annotations

import os
import resource
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from scenarios.schema import Scenario

# measured per process of a run (ring of 100 robots, the compiled message path; see
# docs/performance.md): resident memory, threads (the interpreter's and its zenoh runtime's)
AGENT_MB: Final = 48.0  # (42 measured)
PLANT_MB: Final = 70.0  # and PLANT_MB_PER_ROBOT more per robot (its FMUs are not counted)
PLANT_MB_PER_ROBOT: Final = 0.25
THREADS_PER_PROCESS: Final = 6  # (4 measured: the interpreter, zenoh runtime)
FDS_PER_LINK: Final = 2  # a peer link's socket, and zenoh's own per link
FDS_BASE: Final = 64  # a process's own: its log, pipes, the interpreter's
MEMORY_SHARE: Final = 0.8  # of MemAvailable a run may take (the rest: the machine's own)


@dataclass(frozen=True)
class Machine:
    memory_mb: float  # available now
    pid_room: int  # process ids (threads count) still free
    nofile: int  # the hard limit on a process's file descriptors

    @classmethod
    def this(cls) -> Machine:
        return cls(_mem_available_mb(), _pid_room(), resource.getrlimit(resource.RLIMIT_NOFILE)[1])


@dataclass(frozen=True)
class Need:
    processes: int
    memory_mb: float
    threads: int
    plant_fds: int


def need_of(scenario: Scenario, here: int | None = None) -> Need:
    """What the processes layout of ``scenario`` needs on one machine, with ``here`` of its
    robots' agents on it (all of them by default; a compose file's other host runs the rest)."""
    n = len(scenario.robots) if here is None else here
    processes = n + 1 + (scenario.reference is not None)
    memory = n * AGENT_MB + PLANT_MB + n * PLANT_MB_PER_ROBOT
    if scenario.reference is not None:
        memory += AGENT_MB
    return Need(processes, memory, processes * THREADS_PER_PROCESS, FDS_BASE + n * FDS_PER_LINK)


def refusal(
    scenario: Scenario,
    machine: Machine | None = None,
    here: int | None = None,
    peer_links: bool = True,
) -> list[str]:
    """Why this machine cannot hold the scenario's processes (with ``here`` of its agents, all
    by default), one line a limit (empty: it can); ``ways_out`` says what to do instead.
    ``peer_links``: the plant links to each robot itself (not through a router)."""
    m = machine or Machine.this()
    need = need_of(scenario, here)
    n = need.processes - 1 - (scenario.reference is not None)
    problems = []
    if need.memory_mb > MEMORY_SHARE * m.memory_mb:
        problems.append(
            f"memory: {need.processes} processes need about {need.memory_mb / 1024:.1f} GiB "
            f"(about {AGENT_MB:g} MiB each), and this machine has "
            f"{m.memory_mb / 1024:.1f} GiB available"
        )
    if need.threads > m.pid_room:
        problems.append(
            f"threads: {need.processes} processes start about {need.threads} threads, and only "
            f"{m.pid_room} process ids are free (kernel.pid_max, kernel.threads-max)"
        )
    if peer_links and need.plant_fds > m.nofile:
        problems.append(
            f"file descriptors: the plant keeps a connection to each of the {n} robots "
            f"(about {need.plant_fds} descriptors), over the limit of {m.nofile} (ulimit -Hn)"
        )
    return problems


def ways_out(scenario: Scenario) -> str:
    """What to do with a run this machine cannot hold as processes."""
    return (
        f"Run its {len(scenario.robots)} robots in one process (--layout inprocess), or across "
        "several hosts through a router (docs/deployment.md), or start them here anyway with "
        "--force."
    )


def _mem_available_mb() -> float:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        pass
    pages = os.sysconf("SC_AVPHYS_PAGES") if hasattr(os, "sysconf") else 0
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20 if pages else float("inf")


def _pid_room() -> int:
    """Process ids still free: the lower of pid_max and threads-max, less what runs now."""
    limits = []
    for path in ("/proc/sys/kernel/pid_max", "/proc/sys/kernel/threads-max"):
        try:
            limits.append(int(Path(path).read_text()))
        except (OSError, ValueError):
            pass
    if not limits:
        return 1 << 30
    try:
        used = sum(
            int(line.split()[1])
            for p in Path("/proc").iterdir()
            if p.name.isdigit()
            for line in _status(p)
            if line.startswith("Threads:")
        )
    except OSError:
        used = 0
    return max(min(limits) - used, 0)


def _status(proc: Path) -> list[str]:
    try:
        return (proc / "status").read_text().splitlines()
    except OSError:
        return []
