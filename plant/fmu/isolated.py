"""The isolated FMU host: the plant's side of the child process its FMUs run in
(``plant.fmu.host_process``), over a pipe and, where ``plant.fmu._fmi_step`` is built, shared
memory and a futex (see ``plant.fmu.host``)."""

from __future__ import annotations

import mmap
import os
import select
import signal
import struct
import subprocess
import sys
import time
from typing import TYPE_CHECKING, Any

from plant.fmu.host import (
    CALL_LEN,
    HEADER_CALL,
    HEADER_ROBOT,
    HOST_MODULE_ENV,
    OP_PIPE,
    SLICE_S,
    Batch,
    Failure,
    Host,
    LocalHost,
    failure_error,
    isolation_off,
)
from primitives.errors import FmuCallError

if TYPE_CHECKING:
    from plant.fmu.robot import FmuRobot as Client  # the robot a host runs an FMU for


def how_it_ended(code: int) -> str:
    if code < 0:
        try:
            return f"{signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit status {code}"


def host_command() -> list[str]:
    return [sys.executable, "-P", "-m", os.environ.get(HOST_MODULE_ENV) or "plant.fmu.host_process"]


def make_host(capacity: int, tick_timeout_s: float) -> Host:
    """A host for ``capacity`` FMU robots: a child process, unless isolation is off."""
    if isolation_off():
        return LocalHost(tick_timeout_s)
    return FmuHost(capacity, tick_timeout_s)


class FmuHost(Host):
    """FMU instances in a child process (see the module's docstring)."""

    isolated = True

    def __init__(self, capacity: int, tick_timeout_s: float) -> None:
        self.capacity = max(1, capacity)
        self.timeout_s = tick_timeout_s
        self.clients: list[Client | None] = []
        self.n_out: list[int] = []
        self.batch = Batch()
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
