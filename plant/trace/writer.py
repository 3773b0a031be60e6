"""Writing a trace: the plant's append-only writer (checksummed records, a header copy beside
the trace, a full disk named)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import msgpack
import msgspec

from primitives.errors import OutputError, TraceError

if TYPE_CHECKING:  # numpy is imported when a trace is read, not by the processes that write one
    import numpy as np
    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]
from plant.trace.format import FORMAT, HEADER_COPY, VERSION, checksum

# a tick record is the plant's biggest write (every robot's state, command and telemetry):
# msgspec writes the bytes msgpack's Packer writes for it, from the tuples and dicts as they
# come (the Packer was given copies as lists and dicts, to take any sequence and mapping), five
# times faster
_encode_tick = msgspec.msgpack.Encoder().encode


class TraceWriter:
    """Append-only writer: tick records are flushed every ``flush_every``, the others at once."""

    def __init__(self, path: Path, header: Mapping[str, Any], flush_every: int = 10) -> None:
        self.path = path
        self.failed: OutputError | None = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._f: IO[bytes] | None = open(path, "wb")  # noqa: SIM115 - open until close()
        except OSError as exc:
            raise OutputError("the trace", path, exc) from None
        self._packer = msgpack.Packer(use_bin_type=True)
        self._since_flush = 0
        self._flush_every = flush_every
        record = self._packer.pack(
            {"type": "header", "format": FORMAT, "version": VERSION, **header}
        )
        self._write_bytes(record, flush=True)
        self._copy_header(record)

    def _copy_header(self, record: bytes) -> None:
        """The header record, framed as in the trace, into its own file (written whole or not at
        all): the scenario of a trace whose header is damaged."""
        copy = self.path.with_name(HEADER_COPY)
        tmp = copy.with_name(copy.name + ".tmp")
        try:
            with open(tmp, "wb") as f:
                f.write(record + checksum(record))
            os.replace(tmp, copy)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            self._fail(exc)

    def _write(self, record: Mapping[str, Any], flush: bool) -> None:
        self._write_bytes(self._packer.pack(record), flush)

    def _write_bytes(self, data: bytes, flush: bool) -> None:
        if self._f is None:
            if self.failed is not None:
                return  # (the failure was raised once, where it happened)
            raise TraceError(f"{self.path}: trace already closed")
        try:
            self._f.write(data)
            self._f.write(checksum(data))
            self._since_flush += 1
            if flush or self._since_flush >= self._flush_every:
                self._f.flush()
                self._since_flush = 0
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        """The disk is full (or gone): close the file, keep what reached it, say so once."""
        self.failed = OutputError("the trace", self.path, exc)
        f, self._f = self._f, None
        if f is not None:
            try:
                f.close()  # (its unwritten buffer fails again; the descriptor is closed anyway)
            except OSError:
                pass
        raise self.failed

    def tick(
        self,
        k: int,
        t: float,
        states: Sequence[Sequence[float]],
        commands: Sequence[Sequence[float]],
        telemetry: Sequence[Mapping[str, float]],
        reference: Sequence[float] | None,
    ) -> None:
        try:
            data = _encode_tick(
                {
                    "type": "tick",
                    "k": k,
                    "t": t,
                    "x": states,
                    "u": commands,
                    "tel": telemetry,
                    "ref": reference,
                }
            )
        except TypeError:  # numbers msgspec does not take (numpy's, from a backend): msgpack's way
            data = self._packer.pack(
                {
                    "type": "tick",
                    "k": k,
                    "t": t,
                    "x": [list(s) for s in states],
                    "u": [list(u) for u in commands],
                    "tel": [dict(m) for m in telemetry],
                    "ref": None if reference is None else list(reference),
                }
            )
        self._write_bytes(data, flush=False)

    def event(self, k: int, robot: str, kind: str, data: Mapping[str, Any]) -> None:
        self._write({"type": "event", "k": k, "robot": robot, "kind": kind, **data}, flush=True)

    def link(self, records: Sequence[Sequence[Any]]) -> None:
        """Network effects: rows of (receiver, stream, sent tick, usable-from tick or -1 if lost);
        the stream is a neighbour's id, ``reference`` or ``measurement`` (its own)."""
        if records:
            self._write({"type": "link", "rows": [list(r) for r in records]}, flush=False)

    def end(self, k: int, status: str, reason: str = "") -> None:
        self._write({"type": "end", "k": k, "status": status, "reason": reason}, flush=True)

    def close(self) -> None:
        """Flush and close; a failure to write what was left raises ``OutputError`` once."""
        if self._f is not None:
            try:
                self._f.close()
            except OSError as exc:
                self._fail(exc)
            self._f = None
