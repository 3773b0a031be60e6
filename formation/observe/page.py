"""``formation view``: a run in the browser, as it happens or afterwards.

A small HTTP server (the standard library's) serves one page (``formation/observe/static``:
nothing is fetched from elsewhere) and what it draws, as JSON read from the run's trace as the
plant writes it (``plant.TraceTail``). The viewer never joins the run: it reads a file the plant
writes anyway, in its own process, so a run's trace is the same whether a viewer is open.

    /               the page (robots, trails, the graph's links, the reference, the error)
    /api/meta       the run: robots, links, pattern, time step, ticks, network effects
    /api/ticks      ticks from ``?from=K`` as JSON (at most ``MAX_TICKS_PER_REPLY``, and
                    ``MAX_POSES_PER_REPLY`` robots' poses), the run's state; with ``&poses=0``
                    without the robots' poses and links (at most ``MAX_SUMMARY_TICKS``)
    /api/poses      the ticks of ``?ticks=I,J,...`` (their indices from 0) written so far, in
                    binary: each tick's poses, x, y, theta a robot as little-endian float64s
                    (NaN: none), then its links' statuses, a byte a link in /api/meta's order,
                    padded with zeros to a multiple of 8 bytes; the ``X-Ticks`` header lists
                    the ticks the answer holds (at most ``MAX_TICKS_PER_REPLY`` and
                    ``MAX_POSE_BYTES``, at least one: ask again for the rest)

The page keeps every tick's time, reference and error (a few numbers a tick), and the robots'
poses of the ticks it draws (the shown tick and its trail) and of the last ones it drew, up to
a budget: its memory for the poses does not grow with the run's length.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from itertools import chain
from operator import itemgetter
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlparse

import msgspec

from formation.files import MANIFEST_FILE
from formation.observe.layout import RunLayout, formation_error
from plant.trace import TRACE_FILE, TraceTail, collector_paused
from primitives.errors import ScenarioError, TraceError

MAX_TICKS_PER_REPLY = 1000
# and at most this many robots' poses (at least a tick): 1,000 ticks of 10,000 robots would
# be one reply of 700 MB of JSON
MAX_POSES_PER_REPLY = 200_000
MAX_SUMMARY_TICKS = 10_000  # (ticks without their poses: a few numbers each)
MAX_POSE_BYTES = 32 << 20  # (about 130 ticks of 10,000 robots)
_json = msgspec.json.Encoder().encode  # (a large formation's answers are millions of floats)
_POSE = itemgetter(0, 1, 2)  # (a robot's x, y, theta of its state)
STATIC = {"/": ("view.html", "text/html"), "/view.js": ("view.js", "text/javascript")}


@dataclass
class RunView:
    """What the page draws of one run, built up from the trace's records as they come."""

    run_dir: Path
    tail: TraceTail = field(init=False)
    header: dict[str, Any] | None = None
    ticks: TickStore = field(default_factory=lambda: TickStore(0))
    events: list[dict[str, Any]] = field(default_factory=list)
    end: dict[str, Any] | None = None
    error: str | None = None
    _rate: list[tuple[float, int]] = field(default_factory=list)  # (wall s, ticks) samples
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.tail = TraceTail(self.run_dir / TRACE_FILE)

    # --- reading -------------------------------------------------------------------
    READ_S = 0.5  # what one request spends reading at most (a long trace takes several)

    def update(self) -> None:
        with self._lock:
            end = time.monotonic() + self.READ_S
            read = caught_up = False
            # (the collector held off until the records read are taken and dropped: let on
            # while they are held, it would go through all of them)
            with collector_paused():
                while True:  # (at least one part: the header comes first)
                    if not self._read():
                        caught_up = True
                        break
                    read = True
                    if time.monotonic() >= end:
                        break
            if read and caught_up:  # (a long trace's parts reuse the memory in between)
                _give_back_memory()
            now = time.monotonic()
            self._rate.append((now, len(self.ticks)))
            while len(self._rate) > 2 and now - self._rate[1][0] > 1.0:
                del self._rate[0]

    def _read(self) -> bool:
        """The trace's next records, added; False once there are none (or it is no trace)."""
        try:
            records = self.tail.poll()
        except TraceError as exc:  # not a trace: the page says so
            self.error = str(exc)
            return False
        if records:
            for rec in records:
                kind = rec.get("type")
                if kind == "header":
                    self._begin(rec)
                elif kind == "tick" and self.header is not None:
                    self._tick(rec)
                elif kind == "event":
                    self.events.append(rec)
                elif kind == "link" and self.header is not None:
                    self.layout.links.add(rec.get("rows", []))
                elif kind == "end":
                    self.end = rec
        return bool(records)

    def _begin(self, header: dict[str, Any]) -> None:
        try:
            self.layout = RunLayout.of(header)
        except ScenarioError as exc:  # a header that is no run's: the page says so
            self.error = f"the trace's header holds no scenario this version reads: {exc}"
            return
        self.header = header
        self.ticks = TickStore(len(self.layout.robots))

    def _tick(self, rec: dict[str, Any]) -> None:
        x = rec.get("x") or []
        ref = rec.get("ref")
        error = formation_error(x, ref, self.layout.offsets, rec.get("tel") or [])
        self.ticks.append(int(rec["k"]), float(rec["t"]), x, ref, error)

    # --- answering ---------------------------------------------------------------
    def meta(self) -> dict[str, Any]:
        self.update()
        with self._lock:
            if self.header is None:
                return {"ready": False, "run_dir": str(self.run_dir), "error": self.error}
            note = self.tail.note
            return {
                "ready": True,
                "name": self.layout.scenario.name,
                "run_dir": str(self.run_dir),
                "robots": self.layout.robots,
                "edges": self.layout.edges,
                "pinned": self.layout.pinned,
                "named": self.layout.named,
                "many": self.layout.many,
                "offsets": self.layout.offsets,
                "dt": self.layout.dt,
                "ticks": self.header.get("ticks"),
                "has_reference": self.layout.scenario.reference is not None,
                # (a finished run's manifest says so before a long trace is read to its end)
                "done": self.end is not None or (self.run_dir / MANIFEST_FILE).exists(),
                "note": note,
            }

    def ticks_from(self, first: int, poses: bool = True) -> dict[str, Any]:
        self.update()
        with self._lock:
            if poses:
                n = max(self.ticks.n, 1)
                many = max(1, min(MAX_TICKS_PER_REPLY, MAX_POSES_PER_REPLY // n))
            else:
                many = MAX_SUMMARY_TICKS
            part = self.ticks.rows(first, first + many, poses)
            for row in part if poses else ():
                lay = self.layout
                row["l"] = lay.links.statuses(lay.edges, row["k"], row["t"])
            (t0, n0), (t1, n1) = self._rate[0], self._rate[-1]
            rate = (n1 - n0) / (t1 - t0) if t1 > t0 and n1 > n0 else 0.0
            return {
                "from": first,
                "ticks": part,
                "count": len(self.ticks),
                "rate": rate,
                "done": self.end is not None,
                "status": None if self.end is None else self.end.get("status"),
                "reason": None if self.end is None else self.end.get("reason"),
                "events": [
                    {"k": e.get("k"), "robot": e.get("robot"), "kind": e.get("kind")}
                    for e in self.events
                ],
            }

    def poses(self, wanted: Sequence[int]) -> tuple[list[int], bytes]:
        """The ticks of ``wanted`` written so far (in its order, at most
        ``MAX_TICKS_PER_REPLY`` and ``MAX_POSE_BYTES``) and their poses and links' statuses,
        as /api/poses answers them."""
        if any(i >= len(self.ticks) for i in wanted):  # (the page asks for ticks it has seen)
            self.update()
        with self._lock:
            if self.header is None:
                return [], b""
            store, lay = self.ticks, self.layout
            pad = bytes(-len(lay.edges) % 8)
            size = 24 * store.n + len(lay.edges) + len(pad)
            most = max(1, min(MAX_TICKS_PER_REPLY, MAX_POSE_BYTES // size))
            got = [i for i in wanted if 0 <= i < len(store)][:most]
            parts = []
            for i in got:
                parts.append(store.pose_bytes(i))
                parts.append(bytes(lay.links.statuses(lay.edges, store.k[i], store.t[i])))
                parts.append(pad)
            return got, b"".join(parts)


def _give_back_memory() -> None:
    """Return the heap's free pages to the system (the records a read made and dropped): what
    the viewer holds is what it keeps, not the high-water mark of its reading (glibc only)."""
    try:
        import ctypes

        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):
        pass


class TickStore:
    """What the page draws of every tick, packed (a few doubles a robot and tick, not Python
    objects: a long run's viewer stays small): tick, time, each robot's pose, the reference's,
    the formation error; NaN where a value is missing or not finite."""

    def __init__(self, robots: int) -> None:
        self.n = robots
        self.k = array("q")
        self.t = array("d")
        self.poses = array("d")  # x, y, theta of each robot, tick after tick
        self.ref = array("d")  # x, y, theta of the reference (NaN: none)
        self.error = array("d")

    def __len__(self) -> int:
        return len(self.k)

    def append(self, k: int, t: float, x: Sequence[Any], ref: Any, error: float | None) -> None:
        self.k.append(k)
        self.t.append(t)
        self.poses.extend(chain.from_iterable(map(_POSE, x[: self.n])))
        if len(x) < self.n:  # (a robot with no state: NaN)
            self.poses.extend((math.nan,) * 3 * (self.n - len(x)))
        self.ref.extend((math.nan,) * 3 if ref is None else (ref[0], ref[1], ref[2]))
        self.error.append(math.nan if error is None else error)

    def rows(self, first: int, stop: int, poses: bool = True) -> list[dict[str, Any]]:
        """Ticks ``first`` to ``stop`` (excluded) as /api/ticks answers them, with their poses
        or not (what is not finite is NaN here, and the answer's encoder writes it as null:
        JSON has no NaN)."""
        out = []
        for i in range(first, min(stop, len(self.k))):
            r = self.ref[3 * i : 3 * i + 3]
            row: dict[str, Any] = {
                "k": self.k[i],
                "t": self.t[i],
                "r": None if math.isnan(r[0]) else list(r),
                "e": self.error[i],
            }
            if poses:
                p = self.poses[3 * self.n * i : 3 * self.n * (i + 1)]
                row["p"] = list(zip(p[0::3], p[1::3], p[2::3]))
            out.append(row)
        return out

    def pose_bytes(self, i: int) -> bytes:
        """Tick ``i``'s poses as little-endian float64s."""
        p = self.poses[3 * self.n * i : 3 * self.n * (i + 1)]
        if sys.byteorder == "big":
            p.byteswap()
        return p.tobytes()


class _Handler(BaseHTTPRequestHandler):
    view: RunView
    hosts: frozenset[str] = frozenset()  # the Host headers it answers (its own addresses)

    def do_GET(self) -> None:
        # a page elsewhere may point a name of its own at this machine (DNS rebinding) and read
        # what is served here: only this server's own addresses are answered
        if self.headers.get("Host", "").lower() not in self.hosts:
            return self._send(421, "text/plain", b"not this server's address")
        url = urlparse(self.path)
        if url.path in STATIC:
            name, kind = STATIC[url.path]
            body = resources.files("formation.observe").joinpath("static", name).read_bytes()
            return self._send(200, kind, body)
        if url.path == "/favicon.ico":
            return self._send(204, "image/x-icon", b"")
        if url.path == "/api/meta":
            return self._json(self.view.meta())
        if url.path == "/api/ticks":
            try:
                first = max(0, int(parse_qs(url.query).get("from", ["0"])[0]))
            except ValueError:
                return self._send(400, "text/plain", b"from must be an integer")
            poses = parse_qs(url.query).get("poses", ["1"])[0] != "0"
            return self._json(self.view.ticks_from(first, poses))
        if url.path == "/api/poses":
            asked = parse_qs(url.query).get("ticks", [""])[0]
            try:
                wanted = [int(i) for i in asked.split(",")] if asked else []
            except ValueError:
                return self._send(400, "text/plain", b"ticks must be integers, comma-separated")
            got, body = self.view.poses(wanted)
            extra = {"X-Ticks": ",".join(map(str, got))}
            return self._send(200, "application/octet-stream", body, extra)
        self._send(404, "text/plain", b"not found")

    def _json(self, data: Any) -> None:
        self._send(200, "application/json", _json(data))

    def _send(self, code: int, kind: str, body: bytes, extra: dict[str, str] | None = None) -> None:
        self.send_response(code)
        self.send_header("Content-Type", kind)
        for name, value in (extra or {}).items():
            self.send_header(name, value)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: Any) -> None:
        pass


class ViewServer:
    """The page and its data for one run directory, served on ``host:port`` (0: any free)."""

    def __init__(self, run_dir: Path, host: str = "127.0.0.1", port: int = 0) -> None:
        handler = type("Handler", (_Handler,), {"view": RunView(run_dir)})
        self.httpd = ThreadingHTTPServer((host, port), handler)
        self.httpd.daemon_threads = True
        self.host = host
        bound = self.httpd.server_address[1]
        names = {"127.0.0.1", "localhost", "[::1]", host.lower()}
        handler.hosts = frozenset(f"{n}:{bound}" for n in names)  # type: ignore[attr-defined]

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.httpd.server_address[1]}/"

    def serve_forever(self) -> None:
        self.httpd.serve_forever(poll_interval=0.2)

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def serve(
    run_dir: Path,
    page_port: int | None = 8642,
    foxglove_port: int | None = None,
    open_browser: bool = True,
    host: str = "127.0.0.1",
    until_stdin_closes: bool = False,
) -> int:
    """``formation view``: serve the page (and/or Foxglove) for ``run_dir`` until Ctrl-C or
    SIGTERM. A busy port is replaced by a free one, and the address printed says which."""
    from formation.lifetime import helper_stop

    stop = helper_stop(until_stdin_closes)  # (started by `formation run --view`: ends with it)
    servers: list[Any] = []
    if page_port is not None:
        try:
            page = ViewServer(run_dir, host, page_port)
        except OSError:
            page = ViewServer(run_dir, host, 0)
        threading.Thread(target=page.serve_forever, daemon=True).start()
        servers.append(page)
        print(f"view: {page.url} ({run_dir})", file=sys.stderr, flush=True)
        if open_browser and _has_display():
            import webbrowser

            webbrowser.open(page.url)
    if foxglove_port is not None:
        from formation.observe.foxglove import LiveFoxglove

        live = LiveFoxglove(run_dir, host, foxglove_port)
        threading.Thread(target=live.follow, args=(stop,), daemon=True).start()
        servers.append(live)
        print(f"foxglove: ws://{host}:{live.port} ({run_dir})", file=sys.stderr, flush=True)
    stop.wait()
    for s in servers:
        s.close()
    return 0


def _has_display() -> bool:
    import os

    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform in (
        "darwin",
        "win32",
    )
