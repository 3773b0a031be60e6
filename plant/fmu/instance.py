"""One FMU instance's FMI lifecycle through fmpy, in the process that hosts it (``plant.fmu.host``,
or the plant itself where isolation is off): extract, instantiate, set the start values with
the call of each one's type, initialise, step, terminate, free.

Every FMI call goes through ``FmuInstance.call``, which names the call before it is made (to the
host's channel, so that a call that never returns or crashes is named by the plant) and turns a
failing status into ``FmiFailure``. A tick's three calls (set the inputs, doStep, get the
outputs) are made in one call from C where ``plant.fmu._fmi_step`` is built (the same calls and
values), else through fmpy. FMI camelCase stays in this package.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable, Sequence
from typing import Any

Mark = Callable[[str], None]

# FMI types (2.0 and 3.0 names) and the ranges of the integer ones
FLOAT64 = ("Real", "Float64")
INTEGERS: dict[str, tuple[int, int]] = {
    "Integer": (-(2**31), 2**31 - 1),
    "Enumeration": (-(2**31), 2**31 - 1),
    "Int8": (-(2**7), 2**7 - 1),
    "UInt8": (0, 2**8 - 1),
    "Int16": (-(2**15), 2**15 - 1),
    "UInt16": (0, 2**16 - 1),
    "Int32": (-(2**31), 2**31 - 1),
    "UInt32": (0, 2**32 - 1),
    "Int64": (-(2**63), 2**63 - 1),
    "UInt64": (0, 2**64 - 1),
}
NUMERIC = (*FLOAT64, "Float32", *INTEGERS, "Boolean")


class FmiFailure(Exception):
    """An FMI call failed: ``function`` (``fmi2DoStep``...) and ``status`` (its status, or the
    error that kept it from being made)."""

    def __init__(self, function: str, status: str) -> None:
        super().__init__(f"{function}: {status}")
        self.function = function
        self.status = status


def fmi_name(version: str, method: str) -> str:
    """fmpy's method name as the FMI function it calls: ``doStep`` -> ``fmi2DoStep``."""
    return f"fmi{version[0]}{method[0].upper()}{method[1:]}"


def setter(version: str, fmi_type: str) -> str:
    """fmpy's method that sets variables of ``fmi_type``."""
    if version == "2.0":
        if fmi_type in FLOAT64:
            return "setReal"
        return "setBoolean" if fmi_type == "Boolean" else "setInteger"
    if fmi_type in FLOAT64:
        return "setFloat64"
    if fmi_type in ("Enumeration",):
        return "setInt64"
    return f"set{fmi_type}"


class FmuInstance:
    """An FMU instance made from a resolved mapping's plan (``ResolvedMap.plan``)."""

    def __init__(
        self, plan: dict[str, Any], mark: Mark | None = None, one_call: bool = True
    ) -> None:
        from fmpy import extract

        self.plan = plan
        self.version: str = plan["fmi"]
        self._mark = mark or (lambda call: None)
        self.fmu: Any = None
        self.stepper: Any = None
        self._dir = extract(plan["path"], unzipdir=tempfile.mkdtemp(prefix=f"fmu-{plan['robot']}-"))
        kwargs = {
            "guid": plan["guid"],
            "unzipDirectory": self._dir,
            "modelIdentifier": plan["model_identifier"],
            "instanceName": plan["robot"],
        }
        try:
            if self.version == "3.0":
                from fmpy.fmi3 import FMU3Slave

                self.fmu = FMU3Slave(**kwargs)
                self.call("instantiate")
                self.call("enterInitializationMode", startTime=0.0)
            else:
                from fmpy.fmi2 import FMU2Slave

                self.fmu = FMU2Slave(**kwargs)
                self.call("instantiate")
                self.call("setupExperiment", startTime=0.0)
                self.call("enterInitializationMode")
            for fmi_type, refs, values in self._by_type(plan["start"]):
                self.call(setter(self.version, fmi_type), refs, values)
            self.call("exitInitializationMode")
        except BaseException:
            self.close()
            raise
        self.vr_in: list[int] = plan["vr_in"]
        self.vr_out: list[int] = plan["vr_out"]
        if one_call:
            self.stepper = _stepper(self.fmu, self.version, self.vr_in, self.vr_out)

    @staticmethod
    def _by_type(start: Sequence[Sequence[Any]]) -> list[tuple[str, list[int], list[Any]]]:
        """The start values grouped by FMI type, in their first appearance's order."""
        groups: dict[str, tuple[list[int], list[Any]]] = {}
        for vr, fmi_type, value, _ in start:
            refs, values = groups.setdefault(fmi_type, ([], []))
            refs.append(int(vr))
            values.append(value)
        return [(t, refs, values) for t, (refs, values) in groups.items()]

    def call(self, method: str, *args: Any, **kwargs: Any) -> Any:
        """The one place FMI functions are called through fmpy: each is named first (to the
        host's channel), and a failure becomes ``FmiFailure``."""
        from fmpy.fmi1 import FMICallException

        self._mark(fmi_name(self.version, method))
        try:
            return getattr(self.fmu, method)(*args, **kwargs)
        except FMICallException as exc:
            raise FmiFailure(str(exc.function), f"returned status {exc.status}") from None
        except (OSError, TypeError, ValueError, OverflowError) as exc:
            raise FmiFailure(fmi_name(self.version, method), f"failed ({exc})") from None
        finally:
            self._mark("")

    def set_real(self, refs: list[int], values: list[float]) -> None:
        self.call("setFloat64" if self.version == "3.0" else "setReal", refs, values)

    def get_real(self, refs: list[int]) -> list[float]:
        return list(self.call("getFloat64" if self.version == "3.0" else "getReal", refs))

    def outputs(self) -> list[float]:
        return self.get_real(self.vr_out)

    def step(self, in0: float, in1: float, t: float, h: float) -> Sequence[float]:
        """Set the inputs, step [t, t + h], read the outputs: the FMU's numbers, in its units."""
        if self.stepper is not None:
            out: Sequence[float] | None = self.stepper.step(in0, in1, t, h)
            if out is None:
                function, status = self.stepper.failed
                raise FmiFailure(function, f"returned status {status}")
            return out
        self.set_real(self.vr_in, [in0, in1])
        self.call("doStep", currentCommunicationPoint=t, communicationStepSize=h)
        return tuple(self.outputs())

    def close(self) -> None:
        if self.fmu is not None:
            try:
                self.call("terminate")
                self.call("freeInstance")
            except FmiFailure:
                pass
            self.fmu = None
            self.stepper = None
        shutil.rmtree(self._dir, ignore_errors=True)


def c_stepper_available() -> bool:
    try:
        from plant.fmu import _fmi_step  # type: ignore[attr-defined]  # noqa: F401
    except ImportError:
        return False
    return True


def _stepper(fmu: Any, version: str, vr_in: list[int], vr_out: list[int]) -> Any:
    """``plant.fmu._fmi_step``'s one-call tick for this instance, or None where it is not built
    (the tick then takes fmpy's three calls: the same calls and values, slower)."""
    try:
        from plant.fmu import _fmi_step  # type: ignore[attr-defined]  # (a C extension, no stub)
    except ImportError:
        return None
    import ctypes

    names = (
        ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal")
        if version == "2.0"
        else ("fmi3SetFloat64", "fmi3DoStep", "fmi3GetFloat64")
    )
    functions = [ctypes.cast(getattr(fmu.dll, n), ctypes.c_void_p).value for n in names]
    instance = fmu.component.value if hasattr(fmu.component, "value") else fmu.component
    return _fmi_step.Stepper(2 if version == "2.0" else 3, *functions, instance, vr_in, vr_out)
