"""What every node (plant, agent, reference) does the same way on the bus.

- decode each payload with the codec; count, log and ignore what is malformed or unexpected;
- track the liveliness tokens of the run (``alive``: subscriptions declared; ``ready``: the
  node knows that everyone it publishes to is alive);
- describe itself (role, id, pid, host, subscriptions, publications, counters) in ``Info``.
"""

from __future__ import annotations

import logging
import os
import socket
from collections import Counter
from collections.abc import Callable
from time import monotonic, monotonic_ns, process_time
from typing import Any, Final

from mypy_extensions import mypyc_attr

from bus.codec import Decoder, Encoder, latency_summary
from bus.keys import Keys
from bus.messages import Info, Message
from bus.receiver import Receiver
from bus.transport import Publisher, Transport
from primitives.errors import DecodeError
from primitives.stats import Histogram

log = logging.getLogger("formation.bus")

MAX_EXAMPLES: Final = 5  # rejected messages quoted in the manifest
# a process that goes away is named after this long: what else went with it tells the cause (the
# router, when every other process went at once)
GONE_GRACE_S: Final = 0.3


_POLICIES = {
    getattr(os, f"SCHED_{n}"): n.lower()
    for n in ("OTHER", "BATCH", "IDLE", "FIFO", "RR")
    if hasattr(os, f"SCHED_{n}")
}


def _thread_ids() -> list[str]:
    """This process's thread ids (empty where the OS does not tell)."""
    try:
        return os.listdir("/proc/self/task")
    except OSError:
        return []


def scheduling() -> str:
    """The scheduling policy of this process's threads: "other", "batch", ... ("+"-joined
    if they differ; "unknown" where the OS does not tell)."""
    seen = set()
    for tid in _thread_ids():
        try:
            seen.add(_POLICIES.get(os.sched_getscheduler(int(tid)), "?"))
        except (OSError, AttributeError):  # a thread that has just ended; no sched_getscheduler
            pass
    return "+".join(sorted(seen)) or "unknown"


def thread_names() -> list[str]:
    """The names of this process's threads (zenoh's: ``rx-0``, ``tx-0``, ...), sorted; empty
    where the OS does not tell."""
    names = []
    for tid in _thread_ids():
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                names.append(f.read().strip())
        except OSError:  # a thread that has just ended
            pass
    return sorted(names)


def _apply(handler: Callable[[Any], None], msg: Any) -> None:
    handler(msg)


def _unbound(node: object, handler: Callable[[Any], None]) -> tuple[Callable[..., None], Any]:
    """``handler`` as (function, object) called as ``function(object, msg)``: a method of
    ``node`` as its class's function and ``node``, anything else as itself."""
    name = getattr(handler, "__name__", None)
    if getattr(handler, "__self__", None) is node and isinstance(name, str):
        fn: Callable[..., None] | None = getattr(type(node), name, None)
        bind = getattr(fn, "__get__", None)
        if fn is not None and bind is not None and bind(node) == handler:  # (that very method)
            return fn, node
    return _apply, handler


class _Subscription(Receiver):
    """What a node does with each payload on one of its keys: count it, decode it (what cannot
    be used is counted and logged, and goes no further), time it, hand the message on (one
    object a subscription: it is called for each payload, counts its own, and holds its
    sender and the process's one ``Canonical`` of its kind, so that a delivery reads no
    decoder object)."""

    def __init__(
        self,
        node: NodeBase,
        decoder: Decoder,
        latency: Histogram,
        handler: Callable[[Any], None],
    ) -> None:
        super().__init__()
        # (what each delivery reads first, in this order: compiled, the fields lie in it)
        self.n = 0
        self.latency = latency
        # the handler as its class's function and the object it is bound to, where it is a
        # method of the node: one function of the class for all the nodes, where a bound method
        # is an object of each subscription's (read at each delivery, out of the cache at scale)
        self._call, self._target = _unbound(node, handler)
        self._canonical = decoder.canonical  # (the process's one of the kind: in the cache)
        self._sender = decoder.sender
        self.node = node
        self.decoder = decoder

    def __call__(self, key: str, payload: bytes) -> None:
        self._take(payload, key)

    def deliver(self, data: Any) -> None:
        self._take(data, None)  # (on its own key: read only if the payload is refused)

    def _take(self, payload: bytes, on: str | None) -> None:
        now = monotonic_ns()
        self.n += 1
        got = self._canonical.decode(payload, self._sender)
        if got is None:  # (not the canonical form, or not a message: the decoder says which)
            try:
                got = self.decoder.checked(payload)
            except DecodeError as exc:
                key = self.key if on is None else on
                self.node.reject(key, exc.category, str(exc))
                self.node.refused(key, exc.category, str(exc))
                return
        msg, sent_ns = got
        self.latency.add(now - sent_ns)
        self._call(self._target, msg)


@mypyc_attr(allow_interpreted_subclasses=True)  # (compiled: nodes of users' own may subclass it)
class NodeBase:
    """Shared plumbing of a node. Subclasses implement ``start`` and the protocol."""

    def __init__(self, run_id: str, prefix: str, role: str, ident: str) -> None:
        self.run_id = run_id
        self.keys = Keys(prefix)
        self.role = role
        self.ident = ident
        self.name = f"{role}/{ident}" if role != ident else role
        self.transport: Transport | None = None
        self.rejected: Counter[str] = Counter()
        self.last_rejected: dict[str, str] = {}  # key -> why its last rejected message was
        # messages received per key: by each subscription, and by other ways (count_received)
        self._subscribed: list[tuple[str, _Subscription]] = []
        self._received_otherwise: Counter[str] = Counter()
        # one-way, per message kind: a histogram, whose memory does not grow with the run
        self.latency_ns: dict[str, Histogram] = {}
        self.reject_examples: list[str] = []
        self.alive: set[tuple[str, str]] = set()
        self.ready: set[tuple[str, str]] = set()
        self.sees: set[tuple[str, str]] = set()  # (observer, robot): sees tokens of the run
        # robots this node publishes to: it declares ``sees/<ident>/<robot>`` while each one's
        # process is alive (the plant waits for them before a restarted robot's first tick)
        self.targets: frozenset[str] = frozenset()
        self._finished = False
        self.error: str | None = None
        self._info_pub: Publisher | None = None
        self._encoder = Encoder(run_id, ident)
        self.via_router = False  # it reaches the others through a router (set by its process)
        self._plant_lost_at: float | None = None

    # --- receiving -----------------------------------------------------------------
    def subscribe(
        self, key: str, kind: str, sender: str | None, handler: Callable[[Any], None]
    ) -> None:
        assert self.transport is not None

        lat = self.latency_ns.get(kind)
        if lat is None:
            lat = self.latency_ns[kind] = Histogram()
        sub = _Subscription(self, Decoder(kind, self.run_id, sender), lat, handler)
        self._subscribed.append((key, sub))
        self.transport.subscribe(key, sub)

    def count_received(self, key: str) -> None:
        """Count a message on ``key`` that came by another way than ``subscribe``."""
        self._received_otherwise[key] += 1

    def received_counts(self) -> dict[str, int]:
        """Messages received per key (a key that had none is not listed)."""
        counts: Counter[str] = Counter()
        for key, sub in self._subscribed:
            counts[key] += sub.n
        counts.update(self._received_otherwise)
        return {key: n for key, n in counts.items() if n}

    def reject(self, key: str, category: str, why: str, warn: bool = True) -> None:
        """Count and log a message that is not used (``warn``: as a warning)."""
        self.rejected[category] += 1
        self.last_rejected[key] = why
        if len(self.reject_examples) < MAX_EXAMPLES:
            self.reject_examples.append(f"{key}: {why}")
        if warn:
            log.warning("%s ignored a message on %s (%s): %s", self.name, key, category, why)

    def refused(self, key: str, category: str, why: str) -> None:
        """Hook: a message on a key of this node's was refused (counted already)."""

    # --- tokens --------------------------------------------------------------------
    def watch_tokens(self) -> None:
        assert self.transport is not None
        for key_expr in self.watched_tokens():
            self.transport.watch_tokens(key_expr, self._on_token)

    def watched_tokens(self) -> list[str]:
        """The tokens this node follows: every one of the run (the plant); a node that needs
        only some names them, so that a run's start costs each node its neighbours' tokens, not
        everyone's (linear in the number of robots, not quadratic)."""
        return [self.keys.tokens_all]

    def _on_token(self, key: str, present: bool) -> None:
        parsed = self.keys.parse_token(key)
        if parsed is None:
            seen = self.keys.parse_sees(key)
            if seen is not None:
                (self.sees.add if present else self.sees.discard)(seen)
                self.on_sees(seen[0], seen[1], present)
            return
        kind, role, ident = parsed
        if (
            kind == "alive"
            and role == "agent"
            and ident in self.targets
            and self.transport is not None
        ):
            # alive is declared after the robot's subscriptions: it now knows them
            sees = self.keys.sees(self.ident, ident)
            if present:
                self.transport.declare_token(sees)
            else:
                self.transport.undeclare_token(sees)
        bucket = self.alive if kind == "alive" else self.ready
        if present:
            bucket.add((role, ident))
        else:
            bucket.discard((role, ident))
        self.on_token(kind, role, ident, present)

    def on_token(self, kind: str, role: str, ident: str, present: bool) -> None:
        """Hook: a token of this run appeared or went away."""

    def on_sees(self, observer: str, robot: str, present: bool) -> None:
        """Hook: ``observer`` now knows (or no longer knows) ``robot``'s process."""

    def declare_alive(self) -> None:
        assert self.transport is not None
        self.transport.declare_token(self.keys.alive(self.role, self.ident))

    def declare_ready(self) -> None:
        assert self.transport is not None
        self.transport.declare_token(self.keys.ready(self.role, self.ident))

    # --- describing ----------------------------------------------------------------
    def open_info(self) -> None:
        assert self.transport is not None
        self._info_pub = self.transport.publisher(self.keys.info(self.role, self.ident))

    def info(self, final: bool) -> dict[str, Any]:
        t = self.transport
        return {
            "role": self.role,
            "id": self.ident,
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "subscriptions": t.subscriptions if t is not None else [],
            "publications": t.publications if t is not None else [],
            "received": self.received_counts(),
            "latency_ms": latency_summary(self.latency_ns) if final else {},
            "rejected": dict(self.rejected),
            "reject_examples": list(self.reject_examples),
            "final": final,
            "cpu_s": process_time(),
            "scheduling": scheduling(),
            "uid": os.getuid() if hasattr(os, "getuid") else -1,
            "compiled": not __file__.endswith(".py"),  # which code ran this node
            "threads": thread_names(),
            "error": self.error,
        }

    def send_info(self, final: bool) -> None:
        if self._info_pub is not None:
            self._info_pub.put(self.send(Info(self.role, self.ident, self.info(final))))

    def send_report(self, report: dict[str, Any]) -> None:
        """Tell the plant something it must act on (on the info key, beside the counters): an
        ``alarm`` (a law that raised, a forgery seen), or what a tick ``waiting`` waits for."""
        if self._info_pub is not None:
            self._info_pub.put(self.send(Info(self.role, self.ident, {"report": report})))

    def send(self, msg: Message) -> bytes:
        """``msg`` encoded as this node sends it."""
        return self._encoder.encode(msg)

    # --- waking the main loop -------------------------------------------------------
    @property
    def finished(self) -> bool:
        """True once the node is done; setting it wakes the loop that serves the node."""
        return self._finished

    @finished.setter
    def finished(self, value: bool) -> None:
        self._finished = value
        if value:
            self.wake()

    def wake(self) -> None:
        """Have the loop serving this node look at it now (it finished, or its next deadline
        moved earlier): that loop otherwise sleeps until the deadline it knew of."""
        if self.transport is not None:
            self.transport.wake()

    def fail(self, reason: str) -> None:
        self.error = reason
        self.finished = True

    # --- the start ---------------------------------------------------------------------
    def start_deadline(self, deadline: float) -> float | None:
        """When this process gives up waiting for the run to start: at ``deadline`` while it
        sees no plant; once it sees the plant, not at all: the plant's start barrier decides
        (it names everyone missing, and its abort ends this process). A machine that starts
        hundreds of processes takes longer than one start timeout to start the last."""
        return None if ("plant", "plant") in self.alive else deadline

    # --- the plant gone ----------------------------------------------------------------
    def lose_plant(self) -> None:
        """The plant's token went: say so after ``GONE_GRACE_S``, when what went with it shows
        whether the plant ended or the router every process reaches did."""
        if self._plant_lost_at is None and not self.finished:
            self._plant_lost_at = monotonic()
            self.wake()

    def plant_loss_due(self) -> float | None:
        return None if self._plant_lost_at is None else self._plant_lost_at + GONE_GRACE_S

    def name_plant_loss(self, when: str) -> None:
        self._plant_lost_at = None
        if self.finished or ("plant", "plant") in self.alive:
            return
        others = [x for x in self.alive if x != (self.role, self.ident)]
        if not others and self.via_router:
            self.fail(f"the router went away{when}: every process of the run lost it at once")
        else:
            self.fail(f"the plant went away{when}")
