"""Where a run's FMUs execute: in a child process of the plant (``FmuHost``, the default), or in
the plant itself (``LocalHost``, with ``FORMATION_FMU_ISOLATION=off``).

An FMU is native code of someone else's: it may crash its process or never return from a call.
In a process of its own (as libcosim's proxyfmu does), a crash ends that process, not the plant,
and a call that does not return is given up at its deadline: either way the plant names the
robot, the FMU, the call and the tick, and ends the run as for any failed call, its trace and
manifest kept. The host process is the plant's child (``python -m plant.fmu.host``); it ends
with the plant (Linux's parent-death signal) and ignores Ctrl-C, which the plant handles.

Requests other than ticks go over a pipe (msgpack frames). A tick of every robot is one request:
through shared memory and a futex where ``plant.fmu._fmi_step`` is built (``Channel``: a few
microseconds), else over the pipe too. The host writes the call it is making into the shared
memory before making it, so that the plant can name it if it never returns.

Both hosts have one interface: ``open`` an instance from a resolved mapping's plan, ``queue``
a robot's inputs and ``flush`` the tick, ``set_real``/``get_real``, ``release``.
"""

from __future__ import annotations

import mmap
import os
import select
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable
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


def how_it_ended(code: int) -> str:
    if code < 0:
        try:
            return f"{signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit status {code}"


def host_command() -> list[str]:
    return [sys.executable, "-P", "-m", os.environ.get(HOST_MODULE_ENV) or "plant.fmu.host"]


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


def make_host(capacity: int, tick_timeout_s: float) -> Host:
    """A host for ``capacity`` FMU robots: a child process, unless isolation is off."""
    if isolation_off():
        return LocalHost(tick_timeout_s)
    return FmuHost(capacity, tick_timeout_s)


class _Batch:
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
        self.batch = _Batch()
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


class FmuHost(Host):
    """FMU instances in a child process (see the module's docstring)."""

    isolated = True

    def __init__(self, capacity: int, tick_timeout_s: float) -> None:
        self.capacity = max(1, capacity)
        self.timeout_s = tick_timeout_s
        self.clients: list[Client | None] = []
        self.n_out: list[int] = []
        self.batch = _Batch()
        self.failed: FmuCallError | None = None
        self._begun: tuple[int, list[int]] | None = None  # a tick asked for, not yet collected
        self._busy = False  # a request is out that has not been answered (the host may hang)
        self._cancelled = False
        self.channel: Any = None
        try:
            from plant.fmu import _fmi_step  # type: ignore[attr-defined]  # (a C extension)

            size = _fmi_step.channel_size(self.capacity)
            fast = True
        except ImportError:
            size, fast = 4096, False
        self._shm_fd = os.memfd_create("formation-fmu-host", 0)
        os.ftruncate(self._shm_fd, size)
        self.shm = mmap.mmap(self._shm_fd, size)
        req_r, self._req_w = os.pipe()
        self._resp_r, resp_w = os.pipe()
        args = [str(req_r), str(resp_w), str(self._shm_fd), str(self.capacity), str(size)]
        self.proc = subprocess.Popen(
            [*host_command(), "fast" if fast else "pipe", *args],
            pass_fds=(req_r, resp_w, self._shm_fd),
            stdin=subprocess.DEVNULL,
            stdout=sys.stderr.fileno() if _has_fileno(sys.stderr) else None,
        )
        os.close(req_r)
        os.close(resp_w)
        if fast:
            self.channel = _fmi_step.Channel(self.shm, self.capacity, self.proc.pid)
        self._read_buf = b""
        self._eof = False

    # --- the pipe --------------------------------------------------------------------
    def _request(self, message: list[Any], timeout_s: float, index: int = -1) -> list[Any]:
        """Send a request over the pipe and wait for its answer (or the host's end, the
        deadline, a cancellation): the answer, or an FmuCallError naming the call."""
        import msgpack

        if self.failed is not None:
            raise self.failed
        data = msgpack.packb(message, use_bin_type=True)
        try:
            os.write(self._req_w, struct.pack("<I", len(data)) + data)
        except OSError:
            self._fail(Failure("died", index, "", how_it_ended(self._ended() or 0)))
        self._busy = True
        if self.channel is not None:
            self.channel.post(OP_PIPE)
        deadline = time.monotonic() + timeout_s
        while True:
            frame = self._frame()
            if frame is not None:
                self._busy = False
                reply: list[Any] = msgpack.unpackb(frame, raw=False)
                return reply
            if self._cancelled:
                self._fail(self._failure("cancelled", ""))
            if self._eof:
                try:
                    code = self.proc.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    code = 0
                self._fail(self._failure("died", how_it_ended(code)))
            now = time.monotonic()
            if now >= deadline:
                self._fail(self._failure("timeout", ""))
            select.select([self._resp_r], [], [], min(SLICE_S, deadline - now))

    def _readable(self) -> bool:
        return bool(select.select([self._resp_r], [], [], 0)[0])

    def _frame(self) -> bytes | None:
        """A whole answer frame if one has come (reads what is there, never blocks)."""
        while not self._eof and self._readable():
            chunk = os.read(self._resp_r, 1 << 16)
            if not chunk:
                self._eof = True  # the host's end of the pipe closed: it has ended
                break
            self._read_buf += chunk
        if len(self._read_buf) >= 4:
            (n,) = struct.unpack_from("<I", self._read_buf)
            if len(self._read_buf) >= 4 + n:
                frame, self._read_buf = self._read_buf[4 : 4 + n], self._read_buf[4 + n :]
                return frame
        return None

    def _ended(self) -> int | None:
        return self.proc.poll()

    def _current(self) -> tuple[int, str]:
        (robot,) = struct.unpack_from("<i", self.shm, HEADER_ROBOT)
        call = bytes(self.shm[HEADER_CALL : HEADER_CALL + CALL_LEN]).split(b"\0", 1)[0]
        return robot, call.decode(errors="replace")

    def _failure(self, kind: str, detail: str) -> Failure:
        robot, call = self._current()
        return Failure(kind, robot, call, detail)

    def _fail(self, f: Failure) -> None:
        """Record the failure, end the host (a hung or crashed one is of no more use), raise."""
        client = self.clients[f.robot] if 0 <= f.robot < len(self.clients) else None
        self.failed = failure_error(client, f, self.timeout_s)
        self._kill()
        raise self.failed

    def _reply(self, reply: list[Any], index: int) -> list[Any]:
        if reply[0] == "ok":
            return reply
        if reply[0] == "fail":
            f = Failure("status", reply[1], reply[2], reply[3])
        else:
            f = Failure("error", reply[1], reply[2], reply[3])
        client = self.clients[f.robot] if 0 <= f.robot < len(self.clients) else None
        raise failure_error(client, f, self.timeout_s)

    # --- the interface -----------------------------------------------------------------
    def open(
        self, client: Client, plan: dict[str, Any], timeout_s: float
    ) -> tuple[int, list[float]]:
        index = len(self.clients)
        if index >= self.capacity:
            raise FmuCallError(
                f"robot {client.robot_id}: the FMU host holds {self.capacity} robots",
                "open",
                "error",
            )
        self.clients.append(client)
        self.n_out.append(len(plan["vr_out"]))
        reply = self._reply(self._request(["open", index, plan], timeout_s, index), index)
        return index, list(reply[2])

    def queue(self, index: int, in0: float, in1: float) -> None:
        self.batch.add(index, in0, in1)

    def start(self, t: float, h: float) -> None:
        """Ask the host for the tick of the robots queued, and return at once: ``flush``
        collects it (the plant writes its tick meanwhile)."""
        if self.channel is None or self._begun is not None or not self.batch.indices:
            return
        if self.failed is not None:
            raise self.failed
        indices, inputs = self.batch.take()
        self._begun = (self.channel.begin(t, h, indices, inputs), indices)
        self._busy = True

    def flush(self, t: float, h: float) -> None:
        """The tick of the robots queued (begun by ``start``, or now), to each robot."""
        if self._begun is None:
            if not self.batch.indices:
                return
            if self.channel is None:
                self._flush_by_pipe(t, h)
                return
            self.start(t, h)
        assert self._begun is not None
        seq, indices = self._begun
        self._begun = None
        n_out = self.n_out
        outs = self.channel.collect(seq, [n_out[i] for i in indices], self.timeout_s)
        if outs is not None:
            self._busy = False
        else:
            kind, robot, call, status = self.channel.failure
            if kind == "status":  # the host is well: only the call failed
                f = Failure(kind, robot, call, f"returned status {status}")
                raise failure_error(self._client(robot), f, self.timeout_s)
            self._fail(Failure(kind, robot, call, how_it_ended(status) if kind == "died" else ""))
        clients = self.clients
        for index, out in zip(indices, outs):
            clients[index].stepped(out)  # type: ignore[union-attr]

    def _flush_by_pipe(self, t: float, h: float) -> None:
        indices, inputs = self.batch.take()
        batch = [[index, inputs[2 * i], inputs[2 * i + 1]] for i, index in enumerate(indices)]
        reply = self._reply(self._request(["step", t, h, batch], self.timeout_s), -1)
        clients = self.clients
        for index, out in zip(indices, reply[1]):
            clients[index].stepped(tuple(out))  # type: ignore[union-attr]

    def _client(self, robot: int) -> Client | None:
        return self.clients[robot] if 0 <= robot < len(self.clients) else None

    def set_real(self, index: int, refs: list[int], values: list[float]) -> None:
        self._reply(self._request(["set", index, refs, values], self.timeout_s, index), index)

    def release(self, index: int) -> None:
        if 0 <= index < len(self.clients):
            self.clients[index] = None
        if self._busy or self._cancelled:  # it may be stuck in a call: nothing more to ask of it
            self._kill()
        if self.failed is None and self.proc.poll() is None:
            try:
                self._request(["close", index], self.timeout_s, index)
            except FmuCallError:
                pass

    def cancel(self) -> None:
        """Give up what the host is doing (from any thread: a stop signal's handler)."""
        self._cancelled = True
        if self.channel is not None:
            self.channel.cancel()

    def shutdown(self) -> None:
        if self._busy or self._cancelled:
            self._kill()
        if self.proc.poll() is None and self.failed is None:
            try:
                self._request(["quit"], 2.0)
            except FmuCallError:
                pass
        self._kill()

    def _kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
        for fd in (self._req_w, self._resp_r):
            try:
                os.close(fd)
            except OSError:
                pass
        self._req_w = self._resp_r = -1


def _has_fileno(stream: Any) -> bool:
    try:
        stream.fileno()
    except (AttributeError, OSError, ValueError):
        return False
    return True


# --- the host process ----------------------------------------------------------------------


def _die_with_parent() -> None:
    """Linux: SIGKILL this process when the plant ends (however it ends); and wake from a timed
    sleep when asked, not up to 50 us later (the channel's waits are timed to the tick)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        libc.prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK, in ns
    except (OSError, AttributeError):
        pass


def serve(mode: str, req_fd: int, resp_fd: int, shm_fd: int, capacity: int, size: int) -> int:
    """The host's loop: answer the plant's requests until it says quit or goes."""
    import msgpack

    from plant.fmu.instance import FmiFailure, FmuInstance

    shm = mmap.mmap(shm_fd, size)
    channel: Any = None
    if mode == "fast":
        from plant.fmu import _fmi_step  # type: ignore[attr-defined]

        channel = _fmi_step.Channel(shm, capacity)

    def mark(robot: int) -> Callable[[str], None]:
        if channel is not None:
            return lambda call: channel.mark(robot if call else -1, call)

        def write(call: str) -> None:
            struct.pack_into("<i", shm, HEADER_ROBOT, robot if call else -1)
            shm[HEADER_CALL : HEADER_CALL + CALL_LEN] = call.encode()[: CALL_LEN - 1].ljust(
                CALL_LEN, b"\0"
            )

        return write

    instances: list[Any] = []
    buf = b""

    def read_frame() -> bytes | None:
        nonlocal buf
        while len(buf) < 4 or len(buf) < 4 + struct.unpack_from("<I", buf)[0]:
            chunk = os.read(req_fd, 1 << 16)
            if not chunk:
                return None
            buf += chunk
        (n,) = struct.unpack_from("<I", buf)
        frame, buf = buf[4 : 4 + n], buf[4 + n :]
        return frame

    def handle(req: list[Any]) -> list[Any]:
        what, index = req[0], req[1] if len(req) > 1 and isinstance(req[1], int) else -1
        try:
            if what == "open":
                while len(instances) <= index:
                    instances.append(None)
                instances[index] = FmuInstance(req[2], mark(index), one_call=channel is not None)
                return ["ok", index, instances[index].outputs()]
            if what == "set":
                instances[index].set_real(req[2], req[3])
                return ["ok"]
            if what == "step":
                t, h = req[1], req[2]
                outs = []
                for index, in0, in1 in req[3]:
                    outs.append(list(instances[index].step(in0, in1, t, h)))
                return ["ok", outs]
            if what == "close":
                if 0 <= index < len(instances) and instances[index] is not None:
                    instances[index].close()
                    instances[index] = None
                return ["ok"]
        except FmiFailure as exc:
            return ["fail", index, exc.function, exc.status]
        except Exception as exc:  # noqa: BLE001 - anything else of an FMU's is reported, not fatal
            return ["error", index, what, f"{type(exc).__name__}: {exc}"]
        return ["error", index, what, f"unknown request {what!r}"]

    while True:
        if channel is not None:
            op = channel.serve([i.stepper if i is not None else None for i in instances])
            if op == OP_QUIT:
                break
        frame = read_frame()
        if frame is None:
            break
        req = msgpack.unpackb(frame, raw=False)
        reply = ["ok"] if req[0] == "quit" else handle(req)
        if channel is not None:
            channel.ack()
        data = msgpack.packb(reply, use_bin_type=True)
        os.write(resp_fd, struct.pack("<I", len(data)) + data)
        if req[0] == "quit":
            break
    for i in instances:
        if i is not None:
            i.close()
    return 0


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the plant handles Ctrl-C, and ends this
    _die_with_parent()
    mode, req_fd, resp_fd, shm_fd, capacity, size = argv
    return serve(mode, int(req_fd), int(resp_fd), int(shm_fd), int(capacity), int(size))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
