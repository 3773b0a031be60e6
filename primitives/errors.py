"""The error hierarchy of formation-cosim, in one place.

::

    CosimError
    ├── ScenarioError(CosimError, ValueError)   bad scenario file, unknown key, bad range, bad --set
    ├── BusError(CosimError)                    transport and protocol failures
    │   ├── BusTimeout(BusError, TimeoutError)  missing at start, or a tick deadline missed
    │   └── DecodeError(BusError, ValueError)   a malformed or unexpected message (counted, ignored)
    ├── PlantError(CosimError)                  the plant could not step a robot
    │   └── FmuCallError(PlantError)            an FMI call failed: .function, .status
    ├── TraceError(CosimError, ValueError)      a trace or run directory that cannot be read
    ├── OutputError(CosimError, OSError)        a run's output (trace, manifest) cannot be written
    └── RunError(CosimError)                    a run stopped: who failed, at which tick, why

Messages name the file and key, robot, tick or process, and end with a hint when one is known.
"""

from __future__ import annotations

from collections.abc import Iterable


class CosimError(Exception):
    """Base class of every error this package raises on purpose."""


class MissingExtra(CosimError, ImportError):
    """What was asked for needs an optional part of the package that is not installed: the
    message names it and how to install it (``pip install 'formation-cosim[EXTRA]'``)."""

    def __init__(self, what: str, needs: str, extra: str, instead: str = "") -> None:
        self.extra = extra
        hint = f"pip install 'formation-cosim[{extra}]'"
        super().__init__(f"{what} needs {needs}: {hint}" + (f" ({instead})" if instead else ""))


class ScenarioError(CosimError, ValueError):
    """A scenario (file, overrides or resolved values) is invalid.

    Attributes:
        problems: every problem found, one human-readable line each.
        source: the file (or other origin) the problems refer to.
        hint: what to do about them, said after the list (not one of them), if anything.
    """

    SHOWN = 50  # the message lists this many problems, then says how many more there are

    def __init__(
        self, problems: Iterable[str], source: str = "scenario", hint: str | None = None
    ) -> None:
        self.problems: tuple[str, ...] = tuple(problems)
        self.source = source
        self.hint = hint
        lines = "\n".join(f"  - {p}" for p in self.problems[: self.SHOWN])
        n = len(self.problems)
        if n > self.SHOWN:
            lines += f"\n  ... and {n - self.SHOWN} more (the first {self.SHOWN} are shown)"
        if hint:
            lines += f"\n{hint}"
        super().__init__(f"{source}: {n} problem{'s' if n != 1 else ''}:\n{lines}")


class BusError(CosimError):
    """The message bus failed (session, key, protocol)."""


class BusTimeout(BusError, TimeoutError):
    """A participant did not appear, or did not answer a tick, within its deadline."""


class DecodeError(BusError, ValueError):
    """A payload on the bus is malformed, of another run, or from the wrong sender.

    Attributes:
        category: ``malformed``, ``wrong_schema``, ``wrong_kind``, ``wrong_run``,
            ``wrong_sender``, ``refused`` (a message of the run, from its sender, whose body is
            not usable: numbers that are not finite, say) or ``unexpected`` (well-formed, but
            not due now).
    """

    def __init__(self, message: str, category: str = "malformed") -> None:
        super().__init__(message)
        self.category = category


class PlantError(CosimError):
    """The plant could not step a robot."""


class FmuCallError(PlantError):
    """An FMI function returned an error status.

    Attributes:
        function: the FMI function name, for example ``fmi2DoStep``.
        status: the status it returned, as text.
    """

    def __init__(self, message: str, function: str, status: str) -> None:
        super().__init__(message)
        self.function = function
        self.status = status


class TraceError(CosimError, ValueError):
    """A trace or run directory cannot be read."""


class OutputError(CosimError, OSError):
    """A file of a run (the trace, the manifest, a report) cannot be written: the disk is full,
    the directory is read-only... The message names the file and the cause in words."""

    def __init__(self, what: str, path: object, exc: OSError) -> None:
        self.path = str(path)
        self.cause = exc.strerror or type(exc).__name__
        super().__init__(f"cannot write {what} {self.path}: {self.cause}")


class RunError(CosimError):
    """A run stopped before its end: the message names who failed, at which tick and why."""
