"""Reading a trace as it is: every record whose checksum holds, the damaged ones named by
byte offset and neighbouring ticks, a damaged header recovered from its copy, a trace read as
it grows (``TraceTail``)."""

from __future__ import annotations

import gc
import io
import mmap
import os
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from itertools import chain
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgpack

from primitives.errors import TraceError

if TYPE_CHECKING:  # numpy is imported when a trace is read, not by the processes that write one
    import numpy as np
    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]
from plant.trace.format import FORMAT, HEADER_COPY, READS

_NUMBER = frozenset((int, float))  # what msgpack reads numbers as (a boolean is not one)
_LIST, _DICT, _STR = frozenset((list,)), frozenset((dict,)), frozenset((str,))


def _numbers(x: Any, shape: tuple[int, ...]) -> bool:
    """``x`` is nested lists of numbers of exactly ``shape`` (the types of a row's or a table's
    items taken at once, so that a long trace's millions of numbers are checked at C speed)."""
    if not shape:
        return type(x) in _NUMBER
    if type(x) is not list or len(x) != shape[0]:
        return False
    if len(shape) == 1:
        return set(map(type, x)) <= _NUMBER
    if len(shape) == 2:
        return (
            set(map(type, x)) <= _LIST
            and set(map(len, x)) <= {shape[1]}
            and set(map(type, chain.from_iterable(x))) <= _NUMBER
        )
    return all(_numbers(y, shape[1:]) for y in x)


def sound_tick(r: dict[str, Any], n: int) -> bool:
    """A tick record as the writer makes it (a damaged one fails here, not in numpy)."""
    tel = r.get("tel")
    return (
        type(r.get("k")) is int
        and _numbers(r.get("t"), ())
        and _numbers(r.get("x"), (n, 5))
        and _numbers(r.get("u"), (n, 2))
        and (r.get("ref") is None or _numbers(r.get("ref"), (7,)))
        and type(tel) is list
        and len(tel) == n
        and set(map(type, tel)) <= _DICT
        and set(map(type, chain.from_iterable(tel))) <= _STR
        and set(map(type, chain.from_iterable(map(dict.values, tel)))) <= _NUMBER
    )


_MALFORMED = (msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, ValueError, TypeError)


_FIRST_KEY = b"\xa4type"  # every record is a map whose first key is "type"


class _Frames:
    """Records read one at a time from any byte offset of a trace file's bytes."""

    def __init__(self, data: bytes | mmap.mmap, checked: bool) -> None:
        self.data = data
        self.checked = checked
        self._file = io.BytesIO(data) if isinstance(data, bytes) else data  # (a map reads itself)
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
        return int(self._base + self._u.tell())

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


class Records:
    """The sound records of a trace file, one at a time (a long trace's records are not all
    held at once), the header first; once they are read, ``note`` says what was lost and where:
    records that fail their checksum (left out, named by byte offset and the ticks around
    them), a cut tail (how far into which record), a missing end record (which ticks never
    came)."""

    def __init__(self, path: Path) -> None:
        try:
            self.data = _mapped(path)
        except OSError as exc:
            raise TraceError(f"{path}: cannot read the trace: {exc.strerror or exc}") from None
        self.path = path
        self.header, self._recovered = _header(path, self.data)
        if self.header.get("version") not in READS:
            raise TraceError(
                f"{path}: trace version {self.header.get('version')!r}, this reader reads "
                + " and ".join(map(str, READS))
            )
        self.note: str | None = None

    def __iter__(self) -> Iterator[dict[str, Any]]:
        data, header = self.data, self.header
        frames = _Frames(data, checked=header["version"] >= 2)
        damaged: list[tuple[int, int, int | None]] = []  # offset, bytes, the tick before
        cut: tuple[int, int] | None = None  # offset, bytes present
        last_tick: int | None = None
        first, ended = True, False
        if self._recovered is not None:  # (the header from its copy: the records after it are read)
            yield header
            first = False
            resume = frames.resync(0)
            damaged.append((0, (resume or len(data)), None))
            if resume is None:
                self.note = self._recovered
                return
            frames.seek(resume)
        while frames.pos < len(data):
            start = frames.pos
            rec, wrong = frames.next()
            if rec is not None:
                if first and rec.get("type") != "header":
                    break
                first = False
                kind = rec.get("type")
                if kind == "tick" and rec.get("k") is not None:
                    last_tick = rec.get("k")
                ended = ended or kind == "end"
                yield rec
                continue
            resume = frames.resync(start) if frames.checked else None
            if resume is None and wrong == "cut":
                cut = (start, len(data) - start)
            else:
                damaged.append((start, (resume or len(data)) - start, last_tick))
            if resume is None:
                break
        if first:
            raise TraceError(f"{self.path}: not a formation trace (no sound header record)")
        note = _loss_note(header.get("ticks"), ended, damaged, cut, last_tick)
        if self._recovered is not None:
            note = f"{self._recovered}; {note}" if note else self._recovered
        self.note = note


def _mapped(path: Path) -> bytes | mmap.mmap:
    """A trace file's bytes, mapped rather than read (a long run's trace need not fit in memory
    beside the arrays made of it)."""
    with open(path, "rb") as f:
        if os.fstat(f.fileno()).st_size == 0:
            return b""
        return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)


def read_records(path: Path) -> tuple[list[dict[str, Any]], str | None]:
    """Every sound record of a trace file, and a note saying what was lost and where
    (``Records``)."""
    records = Records(path)
    return list(records), records.note


def _is_header(rec: dict[str, Any] | None) -> bool:
    return rec is not None and rec.get("type") == "header" and rec.get("format") == FORMAT


def _header(path: Path, data: bytes | mmap.mmap) -> tuple[dict[str, Any], str | None]:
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
    expected: Any,
    ended: bool,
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
    if not ended:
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
            with collector_paused():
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


@contextmanager
def collector_paused() -> Iterator[None]:
    """The cycle collector held off while a trace is read: its records are trees (each freed
    when it is dropped), and a long run's millions of them would otherwise set the collector
    off every few hundred, each time going through all that is young (a third to two thirds
    of the time of reading)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
