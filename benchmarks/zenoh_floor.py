"""The floor of the processes layout: bare zenoh processes, the same messages per tick.

The plant puts the clock (to the reference) and a measurement to each robot; the reference,
on the clock, puts its state (to the plant and the pinned robots); each robot, on its
measurement, puts its shared state once (its neighbours subscribe); each robot, with its
measurement, every neighbour's shared state (and the reference state if pinned), puts a
command; the plant waits for every command and the reference state and starts the next
tick. Payloads are bytes of the size ours have; no codec, controller or trace. With
``FLOOR_CODEC=1`` every message is built, encoded and decoded by the project's codec (ours
as they are, at every put and every delivery): what the wire format costs by itself.
Handlers run in zenoh's callback thread under a lock (the fastest pattern measured here),
and keep a Python thread state on that thread as the project's transport does (without it,
every callback builds and drops one; ``FLOOR_ADOPT=0`` runs the plain variant).
bench_processes.py runs it with the transport's ``ZENOH_RUNTIME`` (zenoh's threads as the
project uses them) and, like the project's controllers and reference in a lockstep run, the
robots and the reference as SCHED_BATCH (``FLOOR_BATCH=1``), unless asked for the stock floor.

    python benchmarks/zenoh_floor.py plant N TICKS LISTEN CONNECT_JSON PREFIX
    python benchmarks/zenoh_floor.py reference LISTEN CONNECT_JSON PREFIX PINNED_JSON
    python benchmarks/zenoh_floor.py robot I LISTEN CONNECT_JSON NEIGHBOURS_JSON PREFIX PINNED
(started by bench_processes.py)
"""

from __future__ import annotations

import ctypes
import json
import os
import sys
import threading
import time
from collections.abc import Callable

import zenoh

ADOPT = os.environ.get("FLOOR_ADOPT", "1") == "1"
BATCH = os.environ.get("FLOOR_BATCH", "0") == "1"
CODEC = os.environ.get("FLOOR_CODEC", "0") == "1"
_adopted: set[int] = set()

if CODEC:  # the wire format's own cost: every payload encoded and decoded by the project's codec
    from formation.message_path import choose

    choose()  # first, as every entry point: the codec compiled or not, as ours runs it
    from bus import Clock, Command, Decoder, Encoder, Measurement, Reference, Shared

    RUN = "ch3_consensus"  # a run id of the length ours have
    STATE = (1.25, -0.5, 0.75, 0.5, 0.125)

    _MESSAGES = {  # as ours are: our states, the telemetry of law 3.A
        "meas": lambda who: Measurement(who, 7, STATE),
        "shared": lambda who: Shared(who, 7, STATE, {}),
        "cmd": lambda who: Command(who, 7, (0.5, 0.125), {"s_x": 0.25, "s_y": -0.75}),
        "ref": lambda who: Reference(7, STATE + (0.0, 0.0)),
        "clock": lambda who: Clock(7),
    }

    _ENCODERS: dict[str, Encoder] = {}  # one per sender, as each of our nodes has

    def payload(kind: str, sender: str) -> bytes:
        """A message of ``kind`` from ``sender``, built and encoded (as each of ours is)."""
        encoder = _ENCODERS.get(sender)
        if encoder is None:
            encoder = _ENCODERS[sender] = Encoder(RUN, sender)
        return encoder.encode(_MESSAGES[kind](sender))

    _DECODE = {
        kind: Decoder(kind, RUN, None).decode for kind in ("meas", "shared", "cmd", "ref", "clock")
    }

    def received(sample: zenoh.Sample, kind: str) -> None:
        _DECODE[kind](sample.payload.to_bytes())


# otherwise bytes of the size ours have, sent as they are and not looked at
MEAS = b"m" * 80
SHARED = b"s" * 90
CMD = b"c" * 70
REF = b"r" * 100
CLOCK = b"k" * 40


def callback(fn: Callable[[zenoh.Sample], None]) -> zenoh.handlers.Callback:
    """A zenoh callback handler; like the project's transport, it keeps a Python thread state
    on zenoh's thread (else every callback builds and drops one)."""

    def run(sample: zenoh.Sample) -> None:
        if ADOPT and threading.get_ident() not in _adopted:
            _adopted.add(threading.get_ident())
            ctypes.pythonapi.PyGILState_Ensure()
        fn(sample)

    return zenoh.handlers.Callback(run, indirect=False)


def session(listen: str, connect: list[str]) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([listen]))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    return zenoh.open(c)


def pub(s: zenoh.Session, key: str) -> zenoh.Publisher:
    return s.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK, express=True)


def plant(n: int, ticks: int, listen: str, connect: list[str], prefix: str) -> None:
    s = session(listen, connect)
    lock = threading.Lock()
    got = [0]
    done = threading.Event()
    meas = [pub(s, f"{prefix}/r{i}/meas") for i in range(n)]
    clock = pub(s, f"{prefix}/clock")
    k = [0]
    last = [-1]
    t0 = [0.0]
    expected = n + 1  # every command and the reference state

    def start_tick() -> None:
        clock.put(payload("clock", "plant") if CODEC else CLOCK)
        for p in meas:
            p.put(payload("meas", "plant") if CODEC else MEAS)

    def on_cmd(sample: zenoh.Sample, kind: str = "cmd") -> None:
        if CODEC:
            received(sample, kind)
        with lock:
            got[0] += 1
            if got[0] == expected:
                got[0] = 0
                k[0] += 1
                if k[0] >= ticks:
                    done.set()
                    return
                start_tick()

    subs = [s.declare_subscriber(f"{prefix}/r{i}/cmd", callback(on_cmd)) for i in range(n)]
    subs.append(
        s.declare_subscriber(
            f"{prefix}/ref", callback((lambda sample: on_cmd(sample, "ref")) if CODEC else on_cmd)
        )
    )
    alive = set()
    ready = threading.Event()

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            alive.add(str(sample.key_expr))
            if len(alive) == n + 1:
                ready.set()

    lsub = s.liveliness().declare_subscriber(f"{prefix}/ready/*", callback(on_token), history=True)
    tok = s.liveliness().declare_token(f"{prefix}/alive/plant")
    if not ready.wait(60):
        sys.exit(f"floor plant: ready after 60 s: {sorted(alive)} of {n + 1}")
    time.sleep(0.2)
    t0[0] = time.perf_counter()
    with lock:
        start_tick()
    while not done.wait(30):  # a tick takes milliseconds: 30 s without one is a stall, not a rate
        if k[0] == last[0]:
            sys.exit(
                f"floor plant: stalled at tick {k[0]} of {ticks} ({got[0]} of {expected} inputs in)"
            )
        last[0] = k[0]
    wall = time.perf_counter() - t0[0]
    print(
        json.dumps(
            {
                "ticks": ticks,
                "wall_s": wall,
                "ticks_per_s": ticks / wall,
                "cpu_s": time.process_time(),
            }
        ),
        flush=True,
    )
    for x in (*subs, lsub, tok):
        x.undeclare()
    s.close()


def announce_and_wait(
    s: zenoh.Session, prefix: str, name: str, partners: set[str]
) -> tuple[list, threading.Event]:
    """Declare alive (after the subscriptions), wait until every partner (the processes this
    one puts to) is seen alive, so that their subscriptions are known; then declare ready.
    The event is set when the plant goes."""
    seen: set[str] = set()
    ok = threading.Event()
    stop = threading.Event()
    wanted = {f"{prefix}/alive/{p}" for p in partners}

    def on_alive(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            seen.add(str(sample.key_expr))
            if wanted <= seen:
                ok.set()
        elif "plant" in str(sample.key_expr):
            stop.set()

    tok = s.liveliness().declare_token(f"{prefix}/alive/{name}")
    lsub = s.liveliness().declare_subscriber(f"{prefix}/alive/*", callback(on_alive), history=True)
    if not ok.wait(60):
        sys.exit(f"floor {name}: never saw {sorted(wanted - seen)}")
    rtok = s.liveliness().declare_token(f"{prefix}/ready/{name}")
    return [tok, lsub, rtok], stop


def batch() -> None:
    """SCHED_BATCH, as formation.run.process.yield_on_wakeup sets it (before the session)."""
    if BATCH:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))


def robot(
    i: int, listen: str, connect: list[str], neighbours: list[int], prefix: str, pinned: bool
) -> None:
    batch()
    s = session(listen, connect)
    lock = threading.Lock()
    shared = pub(s, f"{prefix}/r{i}/shared")
    cmd = pub(s, f"{prefix}/r{i}/cmd")
    have = {"meas": 0, "nb": 0}
    early = [0]
    need = len(neighbours) + int(pinned)

    def maybe_cmd() -> None:
        if have["meas"] and have["nb"] >= need:
            have["meas"] = 0
            have["nb"] = early[0]
            early[0] = 0
            cmd.put(payload("cmd", f"r{i}") if CODEC else CMD)

    def on_meas(sample: zenoh.Sample) -> None:
        if CODEC:
            received(sample, "meas")
        with lock:
            have["meas"] = 1
            shared.put(payload("shared", f"r{i}") if CODEC else SHARED)
            maybe_cmd()

    def on_shared(sample: zenoh.Sample, kind: str = "shared") -> None:
        if CODEC:
            received(sample, kind)
        with lock:
            if have["nb"] >= need:  # a neighbour already in the next tick
                early[0] += 1
            else:
                have["nb"] += 1
            maybe_cmd()

    subs = [s.declare_subscriber(f"{prefix}/r{i}/meas", callback(on_meas))]
    subs += [s.declare_subscriber(f"{prefix}/r{j}/shared", callback(on_shared)) for j in neighbours]
    if pinned:
        subs.append(
            s.declare_subscriber(
                f"{prefix}/ref",
                callback((lambda sample: on_shared(sample, "ref")) if CODEC else on_shared),
            )
        )
    entities, stop = announce_and_wait(
        s, prefix, f"r{i}", {"plant", *(f"r{j}" for j in neighbours)}
    )
    stop.wait(600)
    print(json.dumps({"robot": i, "cpu_s": time.process_time()}), file=sys.stderr, flush=True)
    for x in (*subs, *entities):
        x.undeclare()
    s.close()


def reference(listen: str, connect: list[str], prefix: str, pinned: list[int]) -> None:
    batch()
    s = session(listen, connect)
    ref = pub(s, f"{prefix}/ref")

    def on_clock(sample: zenoh.Sample) -> None:
        if CODEC:
            received(sample, "clock")
        ref.put(payload("ref", "reference") if CODEC else REF)

    sub = s.declare_subscriber(f"{prefix}/clock", callback(on_clock))
    entities, stop = announce_and_wait(
        s, prefix, "reference", {"plant", *(f"r{j}" for j in pinned)}
    )
    stop.wait(600)
    for x in (sub, *entities):
        x.undeclare()
    s.close()


if __name__ == "__main__":
    role = sys.argv[1]
    if role == "plant":
        n, ticks = int(sys.argv[2]), int(sys.argv[3])
        listen, connect, prefix = sys.argv[4], json.loads(sys.argv[5]), sys.argv[6]
        plant(n, ticks, listen, connect, prefix)
    elif role == "reference":
        reference(sys.argv[2], json.loads(sys.argv[3]), sys.argv[4], json.loads(sys.argv[5]))
    else:
        i = int(sys.argv[2])
        listen, connect, nb, prefix = (
            sys.argv[3],
            json.loads(sys.argv[4]),
            json.loads(sys.argv[5]),
            sys.argv[6],
        )
        robot(i, listen, connect, nb, prefix, sys.argv[7] == "1")
