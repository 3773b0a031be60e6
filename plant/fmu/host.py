"""Where a run's FMUs execute: in a child process of the plant (``FmuHost``, the default), or in
the plant itself (``LocalHost``, with ``FORMATION_FMU_ISOLATION=off``).

An FMU is native code of someone else's: it may crash its process or never return from a call.
In a process of its own (as libcosim's proxyfmu does), a crash ends that process, not the plant,
and a call that does not return is given up at its deadline: either way the plant names the
robot, the FMU, the call and the tick, and ends the run as for any failed call, its trace and
manifest kept. The host process is the plant's child (``plant.fmu.host_process``).

Requests other than ticks go over a pipe (msgpack frames). A tick of every robot is one request:
through shared memory and a futex where ``plant.fmu._fmi_step`` is built (``Channel``: a few
microseconds), else over the pipe too. The host writes the call it is making into the shared
memory before making it, so that the plant can name it if it never returns (the isolated
host: ``plant.fmu.isolated``).

Both hosts have one interface: ``open`` an instance from a resolved mapping's plan, ``queue``
a robot's inputs and ``flush`` the tick, ``set_real``/``get_real``, ``release``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final

from mypy_extensions import mypyc_attr

from primitives.errors import FmuCallError

if TYPE_CHECKING:
    from plant.fmu.robot import FmuRobot as Client  # the robot a host runs an FMU for

ISOLATION_ENV: Final = "FORMATION_FMU_ISOLATION"  # "off": the FMUs run in the plant's process
OP_STEP, OP_PIPE, OP_QUIT = 1, 2, 3
SLICE_S: Final = 0.02  # a wait looks at deadlines, cancellation and the host this often
HEADER_ROBOT, HEADER_CALL, CALL_LEN = 16, 48, 32  # (the channel's header: plant/fmu/_fmi_step.c)
# the module the host process runs: this one, or the application's entry point, which chooses the
# message path first (``formation.message_path.choose`` says which, for the processes it starts)
HOST_MODULE_ENV: Final = "FORMATION_FMU_HOST"


@dataclass
class Failure:
    """Why a host request failed: ``kind`` is ``status`` (an FMI call returned an error),
    ``error`` (it could not be made), ``timeout``, ``died`` (the host's process ended: ``detail``
    says how), ``cancelled``."""

    kind: str
    robot: int
    call: str
    detail: str


def failure_error(client: Client | None, f: Failure, timeout_s: float) -> FmuCallError:
    """The run's error for a failed host request, naming the robot, the FMU, the call, the tick."""
    who = f"robot {client.robot_id}: FMU {client.fmu_name}" if client else "the FMU host"
    tick = f" at tick {client.tick}" if client else ""
    call = f.call or "a call"
    if f.kind == "timeout":
        text = f"{call} did not return within {timeout_s:g} s{tick} (run.tick_timeout_s)"
    elif f.kind == "died" and f.call:
        text = f"the FMU crashed in {call}{tick} ({f.detail}: its process, the plant's FMU host, "
        text += "ended)"
    elif f.kind == "died":
        text = (
            f"the plant's FMU host ended ({f.detail}){tick} before it answered (its output, with "
            "the plant's, says why)"
        )
    elif f.kind == "cancelled":
        text = f"stopped by a signal while in {call}{tick}"
    elif f.kind == "status":
        text = f"{call} {f.detail}{tick}"
    else:
        text = f"{call} failed{tick}: {f.detail}"
    return FmuCallError(f"{who}: {text}", function=call, status=f.detail or f.kind)


def isolation_off() -> bool:
    return os.environ.get(ISOLATION_ENV, "").strip().lower() in ("off", "0", "no", "false")


@mypyc_attr(allow_interpreted_subclasses=True)  # (the check's simulated host is one)
class Host:
    """Where FMU instances run: ``open`` an instance from a resolved mapping's plan for a
    robot; ``queue`` each robot's inputs of a tick, ``start`` the tick and ``flush`` it (each
    robot's outputs go to its ``stepped``); ``set_real``; ``release`` an instance; ``cancel``
    what it is doing (a stop signal)."""

    isolated = False

    def open(
        self, client: Client, plan: dict[str, Any], timeout_s: float
    ) -> tuple[int, list[float]]:
        raise NotImplementedError

    def queue(self, index: int, in0: float, in1: float) -> None:
        raise NotImplementedError

    def start(self, t: float, h: float) -> None:
        pass

    def flush(self, t: float, h: float) -> None:
        raise NotImplementedError

    def set_real(self, index: int, refs: list[int], values: list[float]) -> None:
        raise NotImplementedError

    def release(self, index: int) -> None:
        pass

    def cancel(self) -> None:
        pass

    def shutdown(self) -> None:
        pass


class Batch:
    """The robots queued for the next tick, in order."""

    def __init__(self) -> None:
        self.indices: list[int] = []
        self.inputs: list[float] = []

    def add(self, index: int, in0: float, in1: float) -> None:
        self.indices.append(index)
        self.inputs.append(in0)
        self.inputs.append(in1)

    def take(self) -> tuple[list[int], list[float]]:
        out = (self.indices, self.inputs)
        self.indices, self.inputs = [], []
        return out


class LocalHost(Host):
    """FMU instances in this process: no isolation (a crash ends the plant, a hang hangs it)."""

    isolated = False

    def __init__(self, tick_timeout_s: float) -> None:
        self.instances: list[Any] = []
        self.clients: list[Client | None] = []
        self.batch = Batch()
        self.timeout_s = tick_timeout_s

    def open(
        self, client: Client, plan: dict[str, Any], timeout_s: float
    ) -> tuple[int, list[float]]:
        from plant.fmu.instance import FmiFailure, FmuInstance

        index = len(self.instances)
        try:
            instance = FmuInstance(plan)
            outputs = instance.outputs()
        except FmiFailure as exc:
            raise failure_error(
                client, Failure("status", index, exc.function, exc.status), 0
            ) from None
        self.instances.append(instance)
        self.clients.append(client)
        return index, outputs

    def queue(self, index: int, in0: float, in1: float) -> None:
        self.batch.add(index, in0, in1)

    def flush(self, t: float, h: float) -> None:
        from plant.fmu.instance import FmiFailure

        indices, inputs = self.batch.take()
        instances, clients = self.instances, self.clients
        for i, index in enumerate(indices):
            try:
                out = instances[index].step(inputs[2 * i], inputs[2 * i + 1], t, h)
            except FmiFailure as exc:
                f = Failure("status", index, exc.function, exc.status)
                raise failure_error(clients[index], f, self.timeout_s) from None
            clients[index].stepped(out)  # type: ignore[union-attr]

    def set_real(self, index: int, refs: list[int], values: list[float]) -> None:
        from plant.fmu.instance import FmiFailure

        try:
            self.instances[index].set_real(refs, values)
        except FmiFailure as exc:
            f = Failure("status", index, exc.function, exc.status)
            raise failure_error(self.clients[index], f, self.timeout_s) from None

    def release(self, index: int) -> None:
        instance = self.instances[index]
        if instance is not None:
            instance.close()
            self.instances[index] = None
            self.clients[index] = None
