"""The life of a helper process that a run starts beside itself (the browser view, the ROS 2
publisher): it yields the processors to the run's own processes, stops on Ctrl-C or SIGTERM,
and, started with ``--until-stdin-closes``, ends with the process that started it."""

from __future__ import annotations

import os
import signal
import threading


def helper_stop(until_stdin_closes: bool) -> threading.Event:
    """An event set when the helper must stop; the process's priority lowered."""
    if hasattr(os, "nice"):
        os.nice(10)  # a run's processes come first
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if until_stdin_closes:

        def watch() -> None:
            # (the descriptor, not sys.stdin: a daemon thread blocked in a buffered read holds
            # its lock, and the interpreter's end cannot take it: "Fatal Python error")
            try:
                while os.read(0, 4096):
                    pass
            except OSError:
                pass
            stop.set()

        threading.Thread(target=watch, daemon=True).start()
    return stop
