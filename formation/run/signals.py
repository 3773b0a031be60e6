"""Signals, in one place: a stop flag for SIGTERM, SIGINT and SIGHUP, a child that ends with
the launcher that started it, and a stderr that survives a terminal gone or a disk full."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Any

# set by a launcher for the processes it starts: its pid (they stop when it ends)
LAUNCHER_ENV = "FORMATION_LAUNCHER_PID"


STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
_launcher_pid: int | None = None


class StopFlag:
    """Set by SIGTERM/SIGINT; the loop turns it into a clean stop (``wake`` rouses it)."""

    def __init__(self) -> None:
        self.signal: str | None = None
        self.wake: Callable[[], None] | None = None
        # called at once from the handler: what must give up a wait that holds the serving loop
        # (an FMU host stuck in a call)
        self.hooks: list[Callable[[], None]] = []

    def install(self) -> StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.signal = signal.Signals(signum).name
        if signum == signal.SIGHUP:
            terminal_gone()
        for hook in self.hooks:
            hook()
        if self.wake is not None:
            # from another thread: the handler runs on the main thread, which may hold the
            # lock that waking takes (then a call from here would never return)
            try:
                threading.Thread(target=self.wake, daemon=True).start()
            except RuntimeError:  # the interpreter is shutting down: nothing is left to wake
                pass

    def __bool__(self) -> bool:
        return self.signal is not None

    def reason(self) -> str:
        """Why this process stops: the signal, and whether the launcher that started it ended."""
        launcher = _launcher_pid
        if launcher is not None and os.getppid() != launcher:
            return f"stopped by {self.signal}: the launcher that started it (pid {launcher}) ended"
        return f"stopped by {self.signal}"


def die_with_launcher() -> None:
    """A process a launcher started stops (SIGTERM, as a stop) when that launcher ends, however
    it ends (Linux's parent-death signal): no run goes on headless. Its own children do not
    inherit the request."""
    global _launcher_pid
    pid = os.environ.pop(LAUNCHER_ENV, None)
    if not pid or not pid.isdigit():
        return
    _launcher_pid = int(pid)
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != _launcher_pid:  # (it ended before this process asked)
        os.kill(os.getpid(), signal.SIGTERM)


class Echo:
    """This process's stderr (its log) and, while it can be written, a second stream (the
    terminal of the launcher that started it): a terminal that hangs up, or a launcher that
    ends, never fails a write of this process's."""

    def __init__(self, log: Any, echo_fd: int) -> None:
        self.log = log
        self._line = ""  # the echo's text not yet written: a line is written whole, at once
        try:
            self.echo: Any = os.fdopen(echo_fd, "w", buffering=1, closefd=True)
        except OSError:
            self.echo = None

    def write(self, text: str) -> int:
        # first: a log on a full disk must not silence the terminal; a line (or a progress
        # line's redraw) goes out in one write, so that the other processes writing to the same
        # terminal do not cut into it
        self._line += text
        end = max(self._line.rfind("\n"), self._line.rfind("\r"))
        if end >= 0:
            self._echo(self._line[: end + 1])
            self._line = self._line[end + 1 :]
        try:
            return int(self.log.write(text))
        except (OSError, ValueError):
            return len(text)

    def _echo(self, text: str) -> None:
        if self.echo is not None and text:
            try:
                self.echo.write(text)
                self.echo.flush()
            except (OSError, ValueError):
                self.echo = None

    def flush(self) -> None:
        self._echo(self._line)
        self._line = ""
        try:
            self.log.flush()
        except (OSError, ValueError):
            pass

    def fileno(self) -> int:
        return int(self.log.fileno())

    def isatty(self) -> bool:  # (a progress line redraws itself where the echo is a terminal)
        try:
            return self.echo is not None and bool(self.echo.isatty())
        except (OSError, ValueError):
            return False


def echo_to(fd: int | None) -> None:
    """What this process writes to stderr goes to its terminal (``fd``) too (``--echo-fd``)."""
    if fd is not None:
        sys.stderr = Echo(sys.stderr, fd)


def terminal_gone() -> None:
    """After SIGHUP the terminal is gone: what this process writes to it goes nowhere, rather
    than failing (every write to a hung-up terminal raises)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        return
    for fd in (1, 2):
        try:
            if os.isatty(fd):
                os.dup2(devnull, fd)
        except OSError:
            pass
    os.close(devnull)


@contextlib.contextmanager
def signals_interrupt() -> Iterator[None]:
    """SIGTERM and SIGHUP raise ``Interrupted`` in this process (as Ctrl-C raises
    KeyboardInterrupt), so that a run in this process ends its trace and writes its manifest
    however it is stopped (a closed terminal, a dropped SSH session: SIGHUP)."""

    def handler(signum: int, frame: Any) -> None:
        if signum == signal.SIGHUP:
            terminal_gone()
        raise Interrupted(signal.Signals(signum).name)

    before = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, handler_before in before.items():
            signal.signal(sig, handler_before)


class Interrupted(KeyboardInterrupt):
    """A stop signal (SIGTERM) raised in a run in this process, as Ctrl-C raises SIGINT."""

    def __init__(self, signal: str) -> None:
        super().__init__(signal)
        self.signal = signal
