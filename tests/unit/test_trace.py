"""The trace survives a kill: every complete tick stays readable."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import zlib
from pathlib import Path

import msgpack
import numpy as np
import pytest

from plant import TRACE_FILE, Trace, TraceWriter
from plant.trace.format import checksum
from primitives import TraceError


def test_a_tick_record_is_what_msgpack_writes_for_it_whatever_the_number_and_map_types(
    tmp_path: Path,
) -> None:
    """The writer encodes tick records with msgspec (tuples and dicts as they come) and falls
    back to msgpack for types msgspec does not take (numpy numbers, other mappings): the bytes
    are msgpack's for the same record as lists and dicts either way."""
    from types import MappingProxyType

    state, u, tel, ref = (
        (1.5, -2.0, 0.25, 1.0, 0.0),
        (0.5, 0.125),
        {"s_x": 0.25, "s_y": -1.0},
        (0.0,) * 7,
    )
    cases = [
        ([state, state], [u, u], [tel, {}], ref),
        ([tuple(np.float64(x) for x in state)], [np.array(u)], [MappingProxyType(tel)], None),
    ]
    for i, (states, cmds, tels, r) in enumerate(cases):
        path = tmp_path / f"{i}.msgpack"
        w = TraceWriter(path, {"robots": ["a", "b"][: len(states)], "scenario": {}})
        header = path.read_bytes()
        w.tick(3, 0.03, states, cmds, tels, r)
        w.close()
        expected = msgpack.packb(
            {
                "type": "tick",
                "k": 3,
                "t": 0.03,
                "x": [list(map(float, s)) for s in states],
                "u": [list(map(float, c)) for c in cmds],
                "tel": [dict(m) for m in tels],
                "ref": None if r is None else list(r),
            },
            use_bin_type=True,
        )
        crc = b"\xce" + zlib.crc32(expected).to_bytes(4, "big")
        assert path.read_bytes()[len(header) :] == expected + crc, i
        tr = Trace.load(path)
        assert tr.state[0, 0].tolist() == list(state) and tr.command[0, 0].tolist() == list(u)


def test_truncated_tail_keeps_every_complete_tick(tmp_path: Path) -> None:
    w = TraceWriter(tmp_path / TRACE_FILE, {"robots": ["a"], "scenario": {}})
    for k in range(10):
        w.tick(k, k * 0.1, [(k, 0.0, 0.0, 1.0, 0.0)], [(1.0, 0.0)], [{"e": float(k)}], None)
    w.close()
    data = (tmp_path / TRACE_FILE).read_bytes()
    (tmp_path / TRACE_FILE).write_bytes(data[:-7])
    tr = Trace.load(tmp_path)
    assert len(tr.t) == 9 and tr.note is not None and "cut" in tr.note
    assert tr.state[8, 0, 0] == 8.0 and tr.telemetry["e"][8, 0] == 8.0
    assert tr.end is None and not tr.complete


def test_corrupt_middle_reads_up_to_the_corruption(tmp_path: Path) -> None:
    w = TraceWriter(tmp_path / TRACE_FILE, {"robots": ["a"], "scenario": {}})
    for k in range(5):
        w.tick(k, k * 0.1, [(k, 0.0, 0.0, 1.0, 0.0)], [(1.0, 0.0)], [{}], None)
    w.close()
    data = bytearray((tmp_path / TRACE_FILE).read_bytes())
    data.extend(b"\xc1\xc1\xc1")  # never-used msgpack byte
    (tmp_path / TRACE_FILE).write_bytes(bytes(data))
    tr = Trace.load(tmp_path)
    assert len(tr.t) == 5 and tr.note is not None


def test_not_a_trace(tmp_path: Path) -> None:
    (tmp_path / TRACE_FILE).write_bytes(b"hello")
    with pytest.raises(TraceError, match="not a formation trace"):
        Trace.load(tmp_path)
    with pytest.raises(TraceError, match="no trace here"):
        Trace.load(tmp_path / "missing")


def test_sigkill_mid_run_leaves_a_readable_trace(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "formation",
            "run",
            "ch3_consensus",
            "--layout",
            "inprocess",
            "--out",
            str(out),
            "--quiet",
            "--no-report",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    trace = out / TRACE_FILE
    while time.monotonic() < deadline and (not trace.exists() or trace.stat().st_size < 200_000):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    tr = Trace.load(out)
    assert 100 < len(tr.t) < 6001
    assert not tr.complete
    assert (tr.tick == range(len(tr.t))).all()


def test_the_latency_histogram_is_close_and_constant_in_size() -> None:
    """Latency figures come from a histogram (16 bins a power of two): within 6.25 % of the
    exact percentiles, the exact count and maximum, and no bigger after a million values."""
    import random

    import numpy as np

    from primitives import Histogram

    rng = random.Random(7)
    values = [int(rng.lognormvariate(11, 1.2)) for _ in range(20_000)]
    h = Histogram()
    for v in values:
        h.add(v)
    exact = {"max": max(values), **{f"p{q}": float(np.percentile(values, q)) for q in (50, 99)}}
    got = h.summary()
    assert got["n"] == len(values) and got["max"] == exact["max"]
    for q in ("p50", "p99"):
        assert abs(got[q] - exact[q]) <= 0.0625 * exact[q], (q, got[q], exact[q])
    bins = len(h.bins)
    for _ in range(1_000_000 // 20_000):
        for v in values:
            h.add(v)
    assert len(h.bins) == bins and h.n == 1_020_000


def test_the_histogram_counts_each_bin_exactly_whatever_the_order() -> None:
    """Its compact counts (a list from the lowest bin seen, carried past 255) are those of the
    plain rule, for values that come falling, rising and mixed, some bins past 256 times."""
    import random

    from primitives import Histogram

    def bin_of(x: int) -> int:
        e = x.bit_length()
        return x if e <= 5 else (e << 4) | ((x >> (e - 5)) & 15)

    rng = random.Random(11)
    mixed = [rng.choice((0, 3, 31, 32, 700, 10**6, 10**9)) for _ in range(5_000)]
    for values in (list(range(5_000, 0, -7)) * 3, list(range(0, 90_000, 13)), mixed, [-5, 2]):
        h = Histogram()
        for v in values:
            h.add(v)
        want: dict[int, int] = {}
        for v in values:
            want[bin_of(max(v, 0))] = want.get(bin_of(max(v, 0)), 0) + 1
        assert h.bins == want and h.n == len(values) and h.max == max(max(values), 0)


def test_flipped_bits_never_raise_anything_but_a_trace_error(tmp_path: Path) -> None:
    """Three bits flipped anywhere past the header, 300 times: the reader returns the good
    records (with a note) or says the file is not a trace, never a traceback."""
    import random

    from formation import run_inprocess
    from scenarios import load_scenario

    r = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=2"]), tmp_path / "r")
    data = (r.run_dir / TRACE_FILE).read_bytes()
    rng = random.Random(1)
    noted = 0
    for _ in range(300):
        b = bytearray(data)
        for _ in range(3):
            i = rng.randrange(200, len(b))
            b[i] ^= 1 << rng.randrange(8)
        (tmp_path / "x.msgpack").write_bytes(bytes(b))
        try:
            t = Trace.load(tmp_path / "x.msgpack")
        except TraceError:
            continue
        noted += t.note is not None
        assert len(t.t) == t.state.shape[0] == t.command.shape[0]
    assert noted > 50


def _framed(records: list[dict]) -> bytes:
    out = b""
    for rec in records:
        data = msgpack.packb(rec)
        out += data + checksum(data)
    return out


def _records(path: Path) -> list[dict]:
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(path.read_bytes())
    return [r for r in unpacker if isinstance(r, dict)]  # the checksums are ints between them


def test_a_damaged_tick_record_is_left_out_and_named(tmp_path: Path) -> None:
    """A record that passes its checksum but is not a tick as the writer makes it (what an old
    version 1 file's flipped type byte can make) is left out and named."""
    from formation import run_inprocess
    from scenarios import load_scenario

    r = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=1"]), tmp_path / "r")
    path = r.run_dir / TRACE_FILE
    records = _records(path)
    ticks = [i for i, rec in enumerate(records) if rec.get("type") == "tick"]
    records[ticks[40]]["x"][2] = {"not": "numbers"}
    path.write_bytes(_framed(records))
    t = Trace.load(path)
    assert len(t.t) == len(ticks) - 1 and 40 not in set(t.tick.tolist())
    assert t.note == f"1 damaged tick record(s) left out (record {ticks[40]})"


@pytest.fixture(scope="module")
def one_second_trace(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list[int]]:
    """A ch3 trace of 100 ticks, and the byte offset where each record starts."""
    from formation import run_inprocess
    from scenarios import load_scenario

    out = tmp_path_factory.mktemp("trace")
    r = run_inprocess(load_scenario("ch3_consensus", ["time.duration_s=1"]), out / "r")
    data = (r.run_dir / TRACE_FILE).read_bytes()
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(data)
    starts, pos = [], 0
    for i, _ in enumerate(unpacker):
        if i % 2 == 0:  # a record, then its checksum
            starts.append(pos)
        pos = unpacker.tell()
    return data, starts


def test_every_single_flipped_bit_in_a_tick_is_found_and_placed(
    tmp_path: Path, one_second_trace: tuple[bytes, list[int]]
) -> None:
    """One bit flipped anywhere in tick 50's record (every bit of it, in turn): tick 50 is left
    out, every other record is kept with its values, and the note names the byte offset and the
    tick before it."""
    data, starts = one_second_trace
    path = tmp_path / "x.msgpack"
    path.write_bytes(data)
    good = Trace.load(path)
    lo, hi = starts[51], starts[52]  # record 0 is the header, tick k is record k + 1
    rng = np.random.default_rng(3)
    for byte in range(lo, hi - 5):  # the record's own bytes (its checksum's below)
        b = bytearray(data)
        b[byte] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(b))
        t = Trace.load(path)
        assert t.tick.tolist() == [k for k in good.tick.tolist() if k != 50], byte
        keep = good.tick != 50
        assert np.array_equal(t.state, good.state[keep]), byte
        assert t.note is not None and f"at byte {lo} (after tick 49) are damaged" in t.note, (
            byte,
            t.note,
        )
        assert t.complete


@pytest.mark.parametrize("where", ["boundary", "half", "50000"])
def test_a_cut_file_says_exactly_what_it_lost(
    tmp_path: Path, one_second_trace: tuple[bytes, list[int]], where: str
) -> None:
    data, starts = one_second_trace
    size = {"boundary": starts[61], "half": len(data) // 2, "50000": 50000}[where]
    path = tmp_path / "cut.msgpack"
    path.write_bytes(data[:size])
    t = Trace.load(path)
    last = int(t.tick[-1])
    assert t.tick.tolist() == list(range(last + 1)) and not t.complete
    cut_in = max(s for s in starts if s <= size)
    if where == "boundary":
        assert last == 59 and "cut" not in (t.note or "")
    else:
        assert f"cut {size - cut_in} bytes into the record at byte {cut_in}" in (t.note or "")
    assert f"stops after tick {last}; ticks {last + 1} to 100 ({100 - last}) are missing" in (
        t.note or ""
    )


def test_a_summary_reads_back_from_its_json_as_it_was(tmp_path: Path) -> None:
    """summary.json is Summary.to_dict(); Summary.from_dict of it gives the same summary (and
    the same sweep figures), for a run with a reference and one without."""
    import json

    from formation import run_inprocess, summarize
    from formation.observe.summary import Summary
    from plant import Trace
    from scenarios import load_scenario

    for name in ("ch3_consensus", "ch2_pair"):
        r = run_inprocess(load_scenario(name, ["time.duration_s=1"]), tmp_path / name)
        s = summarize(Trace.load(r.run_dir))
        back = Summary.from_dict(json.loads(json.dumps(s.to_dict())))
        assert json.dumps(back.to_dict()) == json.dumps(s.to_dict())
        assert json.dumps(back.sweep_metrics()) == json.dumps(s.sweep_metrics())


@pytest.mark.parametrize("announced", [None, 3, 12, 30, 10**12])
def test_the_arrays_hold_every_tick_read_however_many_the_header_announces(
    tmp_path: Path, announced: int | None
) -> None:
    """The arrays are made as long as the header announces and grown past it; a trace with
    fewer ticks (cut, or a header claiming far more than the file holds) gives arrays of the
    ticks read. A telemetry name first reported late is NaN before, one dropped NaN after."""
    header: dict = {"type": "header", "format": "formation-trace", "version": 2}
    header.update({"robots": ["a", "b"], "scenario": {}})
    if announced is not None:
        header["ticks"] = announced
    ticks = []
    for k in range(12):
        tel = [{"e": k + 0.5}, {"e": -k - 0.5}]
        if k >= 4:  # (a name first seen at tick 4, reported by one robot only)
            tel[1]["late"] = 10.0 * k
        if k >= 9:
            del tel[0]["e"]
        ticks.append(
            {
                "type": "tick",
                "k": k,
                "t": 0.1 * k,
                "x": [[k, 1, 2, 3, 4], [-k, 5, 6, 7, 8.5]],
                "u": [[k, 0.5], [1, -k]],
                "tel": tel,
                "ref": None,
            }
        )
    path = tmp_path / TRACE_FILE
    path.write_bytes(_framed([header, *ticks]))
    tr = Trace.load(path)
    assert tr.tick.tolist() == list(range(12))
    assert tr.state.shape == (12, 2, 5) and tr.command.shape == (12, 2, 2)
    assert tr.state.tolist() == [[[float(v) for v in row] for row in r["x"]] for r in ticks]
    assert tr.command.tolist() == [[[float(v) for v in row] for row in r["u"]] for r in ticks]
    e, late = tr.telemetry["e"], tr.telemetry["late"]
    assert e[:9].tolist() == [[k + 0.5, -k - 0.5] for k in range(9)]
    assert np.isnan(e[9:, 0]).all() and e[9:, 1].tolist() == [-k - 0.5 for k in range(9, 12)]
    assert np.isnan(late[:4]).all() and np.isnan(late[:, 0]).all()
    assert late[4:, 1].tolist() == [10.0 * k for k in range(4, 12)]
