"""A run in Foxglove: its trace as Foxglove's well-known messages, in an MCAP file
(``formation export RUN --mcap FILE``) or live over the Foxglove WebSocket protocol
(``formation run --foxglove``, ``formation view RUN --foxglove``).

Topics (frame ``world``, times are simulation time from 0):

    /robots      foxglove.PosesInFrame   every robot's pose (front point, heading)
    /reference   foxglove.PoseInFrame    the virtual leader (runs that have one)
    /scene       foxglove.SceneUpdate    the graph's links, coloured as the network treated them
                                         (grey, orange delayed, red losing, dark red cut), ids
    /telemetry   formation.Telemetry     JSON: the formation error and, per robot, its state
                                         (x, y, theta, v, w), its command (command_v, ... or
                                         command_tau_r, ...) and its law's telemetry (plottable)
    /events      foxglove.Log            the faults and rejoins, and how the run ended

The messages are foxglove-sdk's (protobuf); the MCAP file is written with the ``mcap`` package.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import msgspec

from formation.observe.layout import LINK_COLOURS, RunLayout, formation_error
from plant.trace import TRACE_FILE, Records, TraceTail, collector_paused
from primitives.errors import MissingExtra

TELEMETRY_SCHEMA = {
    "title": "formation.Telemetry",
    "type": "object",
    "properties": {
        "tick": {"type": "integer"},
        "t": {"type": "number"},
        "formation_error_m": {"type": ["number", "null"]},
        "robots": {
            "type": "object",
            "additionalProperties": {"type": "object", "additionalProperties": {"type": "number"}},
        },
    },
}
STATE_KEYS = ("x", "y", "theta", "v", "w")  # a robot's state in /telemetry
Message = tuple[str, Any, int]  # topic, message (foxglove.messages or a dict for JSON), ns
_json = msgspec.json.Encoder().encode  # (/telemetry's floats: a twentieth of json's time)


def _need(module: str) -> Any:
    """Import ``module`` of the ``foxglove`` extra, or stop with the way to install it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtra(
            "Foxglove output", f"{module.split('.')[0]} (foxglove-sdk and mcap)", "foxglove"
        ) from None


def _messages() -> Any:
    return _need("foxglove.messages")


class Translator:
    """Trace records in, Foxglove messages out, as they come. A tick's messages leave when the
    next record after its link rows arrives (``flush`` sends the last)."""

    def __init__(self) -> None:
        self.m = _messages()
        self.header: dict[str, Any] | None = None
        self._pending: dict[str, Any] | None = None

    def feed(self, rec: dict[str, Any]) -> list[Message]:
        kind = rec.get("type")
        if kind == "header":
            self._begin(rec)
            return []
        if self.header is None:
            return []
        if kind == "link":
            self.layout.links.add(rec.get("rows", []))
            return []
        out = self.flush() if kind in ("tick", "end") else []
        if kind == "tick":
            self._pending = rec
        elif kind == "event":
            out.append(self._log(int(rec.get("k", 0)), _event_text(rec), "Warning"))
        elif kind == "end":
            status = rec.get("status")
            text = f"run {status} at tick {rec.get('k')}" + (
                f": {rec['reason']}" if rec.get("reason") else ""
            )
            out.append(self._log(int(rec.get("k", 0)), text, "Info" if status == "ok" else "Error"))
        return out

    def flush(self) -> list[Message]:
        rec, self._pending = self._pending, None
        return [] if rec is None else self._tick(rec)

    def _begin(self, header: dict[str, Any]) -> None:
        self.header = header
        self.layout = lay = RunLayout.of(header)
        at = {rid: j for j, rid in enumerate(lay.robots)}
        self._named = [(at[rid], rid) for rid in lay.named]
        self._edges = [(a, b, at[a], at[b]) for a, b in lay.edges]
        self._command_keys = [[f"command_{f}" for f in lay.command_fields[r]] for r in lay.robots]
        m = self.m
        self._colours = {
            s: m.Color(r=c[0], g=c[1], b=c[2], a=c[3]) for s, c in LINK_COLOURS.items()
        }

    def _ns(self, k: int) -> int:
        return int(round(k * self.layout.dt * 1e9))

    def _pose(self, x: float, y: float, theta: float) -> Any:
        m = self.m
        return m.Pose(
            position=m.Vector3(x=x, y=y, z=0.0),
            orientation=m.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2)),
        )

    def _stamp(self, ns: int) -> Any:
        return self.m.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def _tick(self, rec: dict[str, Any]) -> list[Message]:
        m, k = self.m, int(rec["k"])
        ns, stamp = self._ns(k), self._stamp(self._ns(k))
        states = rec.get("x") or []
        out: list[Message] = [
            (
                "/robots",
                m.PosesInFrame(
                    timestamp=stamp,
                    frame_id="world",
                    poses=[self._pose(s[0], s[1], s[2]) for s in states],
                ),
                ns,
            )
        ]
        ref = rec.get("ref")
        if ref is not None:
            out.append(
                (
                    "/reference",
                    m.PoseInFrame(
                        timestamp=stamp, frame_id="world", pose=self._pose(ref[0], ref[1], ref[2])
                    ),
                    ns,
                )
            )
        out.append(("/scene", self._scene(k, float(rec["t"]), states, stamp), ns))
        robots: dict[str, dict[str, float]] = {}
        lay, finite = self.layout, math.isfinite
        tels = rec.get("tel") or []
        for rid, keys, s, u, tel in zip(
            lay.robots, self._command_keys, states, rec.get("u") or [], tels
        ):
            row = dict(zip(STATE_KEYS, s))
            row.update(zip(keys, u))
            for key, val in tel.items():
                row[f"tel_{key}" if key in row else key] = val
            robots[rid] = {key: val for key, val in row.items() if finite(val)}
        error = formation_error(states, ref, lay.offsets, tels)
        out.append(
            (
                "/telemetry",
                {"tick": k, "t": float(rec["t"]), "formation_error_m": error, "robots": robots},
                ns,
            )
        )
        return out

    def _scene(self, k: int, t: float, states: list[Any], stamp: Any) -> Any:
        """The links, coloured by what the network did to them at tick k, and the names of
        ``RunLayout.named`` (a thousand names would hide the formation)."""
        m, lay, colours = self.m, self.layout, self._colours
        where = [m.Point3(x=s[0], y=s[1], z=0.0) for s in states]
        points: list[Any] = []
        colors: list[Any] = []
        for (_, _, i, j), status in zip(self._edges, lay.links.statuses(lay.edges, k, t)):
            c = colours[status]
            points += (where[i], where[j])
            colors += (c, c)
        lines = m.LinePrimitive(
            type=m.LinePrimitiveLineType.LineList,
            thickness=0.04,
            points=points,
            colors=colors,
        )
        black = m.Color(r=0.1, g=0.1, b=0.1, a=1.0)
        texts = [
            m.TextPrimitive(
                pose=self._pose(states[j][0], states[j][1] + 0.3, 0.0),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=black,
                text=rid,
            )
            for j, rid in self._named
        ]
        entity = m.SceneEntity(
            timestamp=stamp, frame_id="world", id="formation", lines=[lines], texts=texts
        )
        return m.SceneUpdate(entities=[entity])

    def _log(self, k: int, text: str, level: str) -> Message:
        m, ns = self.m, self._ns(k)
        return (
            "/events",
            m.Log(
                timestamp=self._stamp(ns),
                level=getattr(m.LogLevel, level),
                message=text,
                name="formation",
            ),
            ns,
        )


def _event_text(rec: dict[str, Any]) -> str:
    extra = {k: v for k, v in rec.items() if k not in ("type", "k", "robot", "kind")}
    more = f" {json.dumps(extra, sort_keys=True)}" if extra else ""
    return f"tick {rec.get('k')}: {rec.get('kind')} {rec.get('robot')}{more}"


def export_mcap(run_dir: Path, out: Path) -> int:
    """Write the run's trace as an MCAP file Foxglove opens as it is; the number of messages."""
    writer = _need("mcap.writer")
    CompressionType, Writer = writer.CompressionType, writer.Writer
    path = run_dir / TRACE_FILE if run_dir.is_dir() else run_dir
    records = Records(path)  # (one at a time: a long run's are not all held)
    tr = Translator()
    channels: dict[str, int] = {}
    count = 0
    with open(out, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="formation-cosim")

        def channel(topic: str, msg: Any) -> int:
            if topic not in channels:
                if isinstance(msg, dict):
                    sid = w.register_schema(
                        name="formation.Telemetry",
                        encoding="jsonschema",
                        data=json.dumps(TELEMETRY_SCHEMA).encode(),
                    )
                    channels[topic] = w.register_channel(topic, "json", sid)
                else:
                    schema = type(msg).get_schema()
                    sid = w.register_schema(
                        name=schema.name, encoding=schema.encoding, data=schema.data
                    )
                    channels[topic] = w.register_channel(topic, "protobuf", sid)
            return channels[topic]

        def write(messages: Iterable[Message]) -> None:
            nonlocal count
            for topic, msg, ns in messages:
                data = _json(msg) if isinstance(msg, dict) else msg.encode()
                w.add_message(channel(topic, msg), log_time=ns, data=data, publish_time=ns)
                count += 1

        with collector_paused():  # (each tick's records and messages are trees, freed as sent)
            for rec in records:
                write(tr.feed(rec))
            write(tr.flush())
        w.finish()
    return count


class LiveFoxglove:
    """The Foxglove WebSocket server for a run directory, fed from its trace as it grows."""

    def __init__(self, run_dir: Path, host: str = "127.0.0.1", port: int = 8765) -> None:
        foxglove = _need("foxglove")

        self.ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name="formation-cosim", host=host, port=port, context=self.ctx
            )
        except Exception:  # noqa: BLE001 - the port is taken (the SDK's own error type)
            self.server = foxglove.start_server(
                name="formation-cosim", host=host, port=0, context=self.ctx
            )
        self.port = self.server.port
        self.tail = TraceTail(run_dir / TRACE_FILE)
        self.tr = Translator()
        self._channels: dict[str, Any] = {}

    def _channel(self, topic: str, msg: Any) -> Any:
        import foxglove
        import foxglove.channels as ch

        if topic not in self._channels:
            if isinstance(msg, dict):
                self._channels[topic] = foxglove.Channel(
                    topic, schema=TELEMETRY_SCHEMA, message_encoding="json", context=self.ctx
                )
            else:
                cls = getattr(ch, f"{type(msg).__name__}Channel")
                self._channels[topic] = cls(topic, context=self.ctx)
        return self._channels[topic]

    def follow(self, stop: threading.Event) -> None:
        while not stop.is_set():
            for rec in self.tail.poll():
                for topic, msg, ns in self.tr.feed(rec):
                    self._channel(topic, msg).log(msg, log_time=ns)
            time.sleep(0.05)

    def close(self) -> None:
        self.server.stop()
