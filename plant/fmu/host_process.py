"""The process that hosts a run's FMUs (``python -m plant.fmu.host_process``, started by
``plant.fmu.host.FmuHost``): it answers the plant's requests (open, set, step, close, quit),
ticks through the shared-memory channel where it is built, ends with the plant (Linux's
parent-death signal) and ignores Ctrl-C, which the plant handles."""

from __future__ import annotations

import mmap
import os
import signal
import struct
import sys
from collections.abc import Callable
from typing import Any

from plant.fmu.host import CALL_LEN, HEADER_CALL, HEADER_ROBOT, OP_QUIT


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


class Server:
    """The FMU instances of a run's robots, and the requests of the plant that owns them."""

    def __init__(self, mode: str, req_fd: int, resp_fd: int, shm_fd: int, capacity: int, size: int):
        self.req_fd, self.resp_fd = req_fd, resp_fd
        self.shm = mmap.mmap(shm_fd, size)
        self.channel: Any = None
        if mode == "fast":
            from plant.fmu import _fmi_step  # type: ignore[attr-defined]

            self.channel = _fmi_step.Channel(self.shm, capacity)
        self.instances: list[Any] = []
        self._buf = b""

    def mark(self, robot: int) -> Callable[[str], None]:
        """How the instance of ``robot`` says which call it is in (so that the plant can name a
        call that never returns)."""
        channel, shm = self.channel, self.shm
        if channel is not None:
            return lambda call: channel.mark(robot if call else -1, call)

        def write(call: str) -> None:
            struct.pack_into("<i", shm, HEADER_ROBOT, robot if call else -1)
            shm[HEADER_CALL : HEADER_CALL + CALL_LEN] = call.encode()[: CALL_LEN - 1].ljust(
                CALL_LEN, b"\0"
            )

        return write

    def read_frame(self) -> bytes | None:
        while len(self._buf) < 4 or len(self._buf) < 4 + struct.unpack_from("<I", self._buf)[0]:
            chunk = os.read(self.req_fd, 1 << 16)
            if not chunk:
                return None
            self._buf += chunk
        (n,) = struct.unpack_from("<I", self._buf)
        frame, self._buf = self._buf[4 : 4 + n], self._buf[4 + n :]
        return frame

    def handle(self, req: list[Any]) -> list[Any]:
        from plant.fmu.instance import FmiFailure, FmuInstance

        what, index = req[0], req[1] if len(req) > 1 and isinstance(req[1], int) else -1
        instances = self.instances
        try:
            if what == "open":
                while len(instances) <= index:
                    instances.append(None)
                one_call = self.channel is not None
                instances[index] = FmuInstance(req[2], self.mark(index), one_call=one_call)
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

    def serve(self) -> int:
        """Answer the plant's requests until it says quit or goes."""
        import msgpack

        channel = self.channel
        while True:
            if channel is not None:
                op = channel.serve([i.stepper if i is not None else None for i in self.instances])
                if op == OP_QUIT:
                    break
            frame = self.read_frame()
            if frame is None:
                break
            req = msgpack.unpackb(frame, raw=False)
            reply = ["ok"] if req[0] == "quit" else self.handle(req)
            if channel is not None:
                channel.ack()
            data = msgpack.packb(reply, use_bin_type=True)
            os.write(self.resp_fd, struct.pack("<I", len(data)) + data)
            if req[0] == "quit":
                break
        for i in self.instances:
            if i is not None:
                i.close()
        return 0


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the plant handles Ctrl-C, and ends this
    _die_with_parent()
    mode, req_fd, resp_fd, shm_fd, capacity, size = argv
    return Server(mode, int(req_fd), int(resp_fd), int(shm_fd), int(capacity), int(size)).serve()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
