"""The trace: a msgpack stream written by the plant as the run goes, and its reader.

File ``trace.msgpack`` in the run directory is a sequence of msgpack maps, each followed by
its CRC-32 as a msgpack uint32 (``0xce`` and four bytes, big-endian), so that damage is found
record by record:

- ``header``: format name and version, the resolved scenario, robot ids, field names;
- ``tick``: one per tick k: time, every robot's measured state (x, y, theta, v, w) at t_k,
  the command held over [t_k, t_k+1), telemetry, and the reference state at t_k;
- ``event``: a scheduled event applied by the plant (tick, robot, what);
- ``link``: a message-level network effect (link, sending tick, delivery tick or dropped);
- ``end``: how the run ended (``ok`` or ``aborted`` with the reason).

The writer flushes every ``flush_every`` ticks (10) and on every other record, so a killed
process loses at most the last few ticks. The reader keeps every record whose checksum holds,
leaves out and names (by byte offset and neighbouring ticks) every one that does not, and says
exactly what a cut file lost. Version 1 files (no checksums) still read.
Read it with ``Trace.load(run_dir)``.
"""

from __future__ import annotations

import io
import math
import os
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import msgpack
import msgspec

from primitives.errors import MissingExtra, OutputError, TraceError

if TYPE_CHECKING:  # numpy is imported when a trace is read, not by the processes that write one
    import numpy as np
    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]

FORMAT = "formation-trace"
VERSION = 2
READS = (1, 2)  # version 1: the same records without their checksums
TRACE_FILE = "trace.msgpack"
# the header record again, beside the trace: what a trace whose header is damaged is read with
HEADER_COPY = "trace.header"
STATE_FIELDS = ("x", "y", "theta", "v", "w")
REFERENCE_FIELDS = ("x", "y", "theta", "v", "w", "dv", "dw")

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
                f.write(record + b"\xce" + zlib.crc32(record).to_bytes(4, "big"))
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
            self._f.write(b"\xce" + zlib.crc32(data).to_bytes(4, "big"))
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


def _numbers(x: Any, shape: tuple[int, ...]) -> bool:
    """``x`` is nested lists of numbers of exactly ``shape``."""
    if not shape:
        return isinstance(x, (int, float)) and not isinstance(x, bool)
    return isinstance(x, list) and len(x) == shape[0] and all(_numbers(y, shape[1:]) for y in x)


def _sound_tick(r: dict[str, Any], n: int) -> bool:
    """A tick record as the writer makes it (a damaged one fails here, not in numpy)."""
    tel = r.get("tel")
    return (
        isinstance(r.get("k"), int)
        and _numbers(r.get("t"), ())
        and _numbers(r.get("x"), (n, 5))
        and _numbers(r.get("u"), (n, 2))
        and (r.get("ref") is None or _numbers(r.get("ref"), (7,)))
        and isinstance(tel, list)
        and len(tel) == n
        and all(
            isinstance(m, dict)
            and all(isinstance(k, str) and _numbers(v, ()) for k, v in m.items())
            for m in tel
        )
    )


_MALFORMED = (msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, ValueError, TypeError)
_FIRST_KEY = b"\xa4type"  # every record is a map whose first key is "type"


class _Frames:
    """Records read one at a time from any byte offset of a trace file's bytes."""

    def __init__(self, data: bytes, checked: bool) -> None:
        self.data = data
        self.checked = checked
        self._file = io.BytesIO(data)
        self._base = 0
        self._u = self._at(0)

    def _at(self, pos: int) -> msgpack.Unpacker:
        self._file.seek(pos)
        self._base = pos
        n = max(len(self.data), 1024)  # no length in a damaged file can claim more than there is
        return msgpack.Unpacker(
            self._file,
            raw=False,
            strict_map_key=False,
            read_size=min(65536, n),
            max_buffer_size=n,
            max_bin_len=n,
            max_str_len=n,
            max_array_len=n,
            max_map_len=n,
            max_ext_len=n,
        )

    @property
    def pos(self) -> int:
        return self._base + self._u.tell()

    def seek(self, pos: int) -> None:
        self._u = self._at(pos)

    def next(self) -> tuple[dict[str, Any] | None, str]:
        """The record at ``pos`` and "", or None and what is wrong there: "cut" (the file ends
        inside it) or "damaged" (it is malformed or fails its checksum)."""
        start = self.pos
        try:
            rec = self._u.unpack()
            if not self.checked:
                sound = True
            else:
                mid = self.pos
                crc = self._u.unpack()
                sound = type(crc) is int and crc == zlib.crc32(self.data[start:mid])
        except msgpack.OutOfData:
            return None, "cut"
        except _MALFORMED:
            return None, "damaged"
        if not sound or not isinstance(rec, dict) or "type" not in rec:
            return None, "damaged"
        return rec, ""

    def resync(self, after: int) -> int | None:
        """The offset of the next sound record after ``after``, or None."""
        at = after + 1
        while (i := self.data.find(_FIRST_KEY, at)) >= 0:
            for start in (i - 1, i - 3):  # a fixmap's byte, or map16's three
                if start > after and self.data[start] in (0xDE, *range(0x80, 0x90)):
                    self.seek(start)
                    if self.next()[0] is not None:
                        self.seek(start)
                        return start
            at = i + 1
        return None


def _tick_of(rec: dict[str, Any] | None) -> int | None:
    return rec.get("k") if rec is not None and rec.get("type") == "tick" else None


def read_records(path: Path) -> tuple[list[dict[str, Any]], str | None]:
    """Every sound record of a trace file, and a note saying what was lost and where: records
    that fail their checksum (left out, named by byte offset and the ticks around them), a cut
    tail (how far into which record), a missing end record (which ticks never came)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise TraceError(f"{path}: cannot read the trace: {exc.strerror or exc}") from None
    header, recovered = _header(path, data)
    if header.get("version") not in READS:
        raise TraceError(
            f"{path}: trace version {header.get('version')!r}, this reader reads "
            + " and ".join(map(str, READS))
        )
    frames = _Frames(data, checked=header["version"] >= 2)
    records: list[dict[str, Any]] = []
    damaged: list[tuple[int, int, int | None]] = []  # offset, bytes, the tick before
    cut: tuple[int, int] | None = None  # offset, bytes present
    last_tick: int | None = None
    if recovered is not None:  # (the header read from its copy: the records after it are read)
        records.append(header)
        resume = frames.resync(0)
        damaged.append((0, (resume or len(data)), None))
        if resume is None:
            return records, recovered
        frames.seek(resume)
    while frames.pos < len(data):
        start = frames.pos
        rec, wrong = frames.next()
        if rec is not None:
            records.append(rec)
            last_tick = _tick_of(rec) if _tick_of(rec) is not None else last_tick
            continue
        resume = frames.resync(start) if frames.checked else None
        if resume is None and wrong == "cut":
            cut = (start, len(data) - start)
        else:
            damaged.append((start, (resume or len(data)) - start, last_tick))
        if resume is None:
            break
    if not records or records[0].get("type") != "header":
        raise TraceError(f"{path}: not a formation trace (no sound header record)")
    note = _loss_note(records, damaged, cut, last_tick)
    if recovered is not None:
        note = f"{recovered}; {note}" if note else recovered
    return records, note


def _is_header(rec: dict[str, Any] | None) -> bool:
    return rec is not None and rec.get("type") == "header" and rec.get("format") == FORMAT


def _header(path: Path, data: bytes) -> tuple[dict[str, Any], str | None]:
    """A trace's header record, and None; or, where it is damaged, the copy of it beside the
    trace (``HEADER_COPY``) and a note that says so."""
    first, _ = _Frames(data, checked=True).next()
    if _is_header(first):
        assert first is not None
        return first, None
    plain, _ = _Frames(data, checked=False).next()  # (version 1: no checksums)
    if _is_header(plain) and plain is not None and plain.get("version") == 1:
        return plain, None
    copy = path.with_name(HEADER_COPY)
    if not copy.exists():
        raise TraceError(
            f"{path}: not a formation trace (no sound header record, and no copy of it, "
            f"{HEADER_COPY}, beside it)"
        )
    try:
        kept, _ = _Frames(copy.read_bytes(), checked=True).next()
    except OSError:
        kept = None
    if not _is_header(kept) or kept is None:
        raise TraceError(
            f"{path}: its header record is damaged and there is no sound copy of it "
            f"({HEADER_COPY}) beside it: the run's scenario is lost with it, and its ticks "
            "cannot be read without it"
        )
    return kept, (
        f"the trace's header record is damaged: its copy beside it ({HEADER_COPY}) is read instead"
    )


def _loss_note(
    records: list[dict[str, Any]],
    damaged: list[tuple[int, int, int | None]],
    cut: tuple[int, int] | None,
    last_tick: int | None,
) -> str | None:
    notes: list[str] = []
    for offset, size, before in damaged[:10]:
        where = f"after tick {before}" if before is not None else "before the first tick"
        notes.append(f"{size} bytes at byte {offset} ({where}) are damaged: left out")
    if len(damaged) > 10:
        notes.append(f"{len(damaged) - 10} more damaged stretches")
    if cut is not None:
        notes.append(f"the file is cut {cut[1]} bytes into the record at byte {cut[0]}")
    if not any(r.get("type") == "end" for r in records):
        expected = records[0].get("ticks")
        after = "before its first tick" if last_tick is None else f"after tick {last_tick}"
        if isinstance(expected, int) and (last_tick or 0) < expected:
            first = 0 if last_tick is None else last_tick + 1
            notes.append(
                f"no end record: the trace stops {after}; ticks {first} to {expected} "
                f"({expected - first + 1}) are missing"
            )
        else:
            notes.append(f"no end record: the trace stops {after}")
    return "; ".join(notes) or None


class TraceTail:
    """A trace file as it grows (a run still writing it, or done): each ``poll()`` returns the
    sound records written since the last one; an incomplete last record waits for the next."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.pos = 0  # the byte after the last record returned
        self._checked: bool | None = None  # (known once the header is in)
        self.note: str | None = None  # what was lost (a damaged header, read from its copy)

    CHUNK = 1 << 20  # bytes a poll reads at most (a long trace is read a part at a time)

    def poll(self) -> list[dict[str, Any]]:
        """The sound records written since the last poll (of the next ``CHUNK`` bytes at most:
        poll again while it returns some)."""
        limit = self.CHUNK
        while True:
            try:
                with open(self.path, "rb") as f:
                    f.seek(self.pos)
                    data = f.read(limit)
            except OSError:
                return []  # (not there yet)
            out = self._records(data)
            if out or len(data) < limit:
                return out
            limit *= 2  # (a record longer than a chunk)

    def _records(self, data: bytes) -> list[dict[str, Any]]:
        if not data:
            return []
        out: list[dict[str, Any]] = []
        skip = 0
        if self._checked is None:
            first, wrong = _Frames(data, checked=False).next()
            if first is None and wrong == "cut":
                return []  # (the header is being written)
            header, recovered = _header(self.path, data)
            self._checked = header.get("version", 1) >= 2
            if recovered is not None:  # (its copy: the records after the damaged one follow)
                self.note = recovered
                out.append(header)
                resume = _Frames(data, checked=self._checked).resync(0)
                if resume is None:
                    return out  # (nothing sound after it yet: read again from the start)
                skip = resume
        frames = _Frames(data, checked=self._checked)
        if skip:
            frames.seek(skip)
        done = skip
        while frames.pos < len(data):
            start = frames.pos
            rec, wrong = frames.next()
            if rec is None:
                resume = frames.resync(start) if wrong == "damaged" and frames.checked else None
                if resume is None:
                    break  # (the rest is being written)
                continue
            out.append(rec)
            done = frames.pos
        self.pos += done
        return out


@dataclass
class Trace:
    """A run's trace as arrays. Index order: [tick, robot, field].

    Attributes:
        header: the header record (``scenario`` is the resolved scenario as data).
        robots: robot ids, in column order.
        tick: int array (K+1,); t: times in s.
        state: (K+1, N, 5): x_m, y_m, theta_rad (continuous, not wrapped), v_mps, w_radps.
        command: (K+1, N, 2): the command held from each tick.
        reference: (K+1, 7) or None: x0, y0, theta0, v0, w0, dv0, dw0.
        telemetry: name -> (K+1, N), NaN where a robot did not report it.
        events, links: event records; link rows (receiver, stream, sent tick, arrival tick or -1).
        end: the end record, or None when the run did not finish (crash, kill).
        note: a message when the file was truncated or corrupt (every complete tick is kept).
    """

    header: dict[str, Any]
    robots: list[str]
    tick: NDArray[np.int64]
    t: FloatArray
    state: FloatArray
    command: FloatArray
    reference: FloatArray | None
    telemetry: dict[str, FloatArray]
    events: list[dict[str, Any]] = field(default_factory=list)
    links: list[list[Any]] = field(default_factory=list)
    end: dict[str, Any] | None = None
    note: str | None = None

    @property
    def scenario(self) -> dict[str, Any]:
        return dict(self.header.get("scenario", {}))

    @property
    def complete(self) -> bool:
        return self.end is not None and self.end.get("status") == "ok"

    def column(self, robot: str) -> int:
        return self.robots.index(robot)

    @classmethod
    def load(cls, run_dir_or_file: str | Path) -> Trace:
        """Read a trace from a run directory (or the trace file itself).

        Raises:
            TraceError: no readable header; a truncated or corrupt tail is reported in
                ``note`` and every complete tick before it is returned.
        """
        p = Path(run_dir_or_file)
        path = p / TRACE_FILE if p.is_dir() else p
        if not path.exists():
            raise TraceError(f"{path}: no trace here (is {p} a run directory?)")
        import numpy as np

        records, note = read_records(path)
        header = records[0]
        robots = list(header.get("robots", []))
        n = len(robots)
        ticks: list[dict[str, Any]] = []
        damaged: list[int] = []  # their positions among the records
        for i, r in enumerate(records):
            if r.get("type") != "tick":
                continue
            if _sound_tick(r, n):
                ticks.append(r)
            else:
                damaged.append(i)
        if damaged:
            shown = ", ".join(map(str, damaged[:10])) + (" ..." if len(damaged) > 10 else "")
            what = f"{len(damaged)} damaged tick record(s) left out (record {shown})"
            note = f"{note}; {what}" if note else what
        try:
            k = np.array([r["k"] for r in ticks], dtype=np.int64)
            t = np.array([r["t"] for r in ticks], dtype=np.float64)
            state = np.array([r["x"] for r in ticks], dtype=np.float64).reshape(len(ticks), n, 5)
            command = np.array([r["u"] for r in ticks], dtype=np.float64).reshape(len(ticks), n, 2)
            has_ref = any(
                r.get("ref") is not None for r in ticks
            )  # (free-running: maybe not at tick 0)
            reference = (
                np.array(
                    [r["ref"] if r.get("ref") is not None else [math.nan] * 7 for r in ticks],
                    dtype=np.float64,
                ).reshape(len(ticks), 7)
                if has_ref
                else None
            )
            names: list[str] = []
            for r in ticks[:1]:
                for m in r["tel"]:
                    for key in m:
                        if key not in names:
                            names.append(key)
            telemetry = {name: np.full((len(ticks), n), math.nan) for name in names}
            for i, r in enumerate(ticks):
                for j, m in enumerate(r["tel"]):
                    for key, val in m.items():
                        arr = telemetry.get(key)
                        if arr is None:
                            arr = telemetry[key] = np.full((len(ticks), n), math.nan)
                        arr[i, j] = val
        except (KeyError, TypeError, ValueError) as exc:
            raise TraceError(f"{path}: malformed tick record: {exc}") from None
        if not ticks:
            state = np.zeros((0, n, 5))
            command = np.zeros((0, n, 2))
        events = [r for r in records if r.get("type") == "event"]
        links = [row for r in records if r.get("type") == "link" for row in r.get("rows", [])]
        end = next((r for r in records if r.get("type") == "end"), None)
        return cls(
            header, robots, k, t, state, command, reference, telemetry, events, links, end, note
        )

    def rows(self) -> Iterator[dict[str, Any]]:
        """One dict per tick and robot (then the reference), for tables."""
        for i in range(len(self.tick)):
            for j, rid in enumerate(self.robots):
                x = self.state[i, j]
                u = self.command[i, j]
                row: dict[str, Any] = {
                    "tick": int(self.tick[i]),
                    "t": float(self.t[i]),
                    "robot": rid,
                    "x": x[0],
                    "y": x[1],
                    "theta": x[2],
                    "v": x[3],
                    "w": x[4],
                    "u1": u[0],
                    "u2": u[1],
                }
                for name, arr in self.telemetry.items():
                    row[name] = arr[i, j]
                yield row
            if self.reference is not None:
                r = self.reference[i]
                yield {
                    "tick": int(self.tick[i]),
                    "t": float(self.t[i]),
                    "robot": "reference",
                    "x": r[0],
                    "y": r[1],
                    "theta": r[2],
                    "v": r[3],
                    "w": r[4],
                    "u1": math.nan,
                    "u2": math.nan,
                    **{name: math.nan for name in self.telemetry},
                }

    def to_columns(self) -> dict[str, list[Any]]:
        cols: dict[str, list[Any]] = {}
        for row in self.rows():
            for key, val in row.items():
                cols.setdefault(key, []).append(val)
        return cols

    def to_pandas(self) -> Any:
        """The long table (one row per tick and robot) as a pandas DataFrame (pandas is the
        ``pandas`` extra: ``pip install 'formation-cosim[pandas]'``)."""
        try:
            import pandas as pd  # optional; imported only when asked
        except ImportError:
            raise MissingExtra(
                "Trace.to_pandas", "pandas", "pandas", "or to_columns(), a dict of numpy arrays"
            ) from None

        return pd.DataFrame(self.to_columns())
