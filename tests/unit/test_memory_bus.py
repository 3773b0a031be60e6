"""The in-memory bus's delivery order: depth first, and a sender's messages in the order sent."""

from __future__ import annotations

from bus.memory import InMemoryBus
from bus.messages import Shared
from bus.node import NodeBase
from bus.receiver import Receiver


def test_what_a_delivery_causes_comes_before_what_was_queued_already() -> None:
    bus = InMemoryBus()
    plant, a, b = bus.endpoint("plant"), bus.endpoint("a"), bus.endpoint("b")
    got: list[str] = []
    to_b = a.publisher("b/in")
    a.subscribe("a/in", lambda k, p: (got.append(f"a<{p.decode()}"), to_b.put(b"from a")))
    b.subscribe("b/in", lambda k, p: got.append(f"b<{p.decode()}"))
    pa, pb = plant.publisher("a/in"), plant.publisher("b/in")
    pa.put(b"m1")
    pb.put(b"m2")
    assert bus.pump() == 3
    assert got == ["a<m1", "b<from a", "b<m2"]  # (first in, first out: a<m1, b<m2, b<from a)


def test_a_senders_messages_never_overtake_its_earlier_ones() -> None:
    """a's first message to c is still queued when a sends its second: the second waits
    behind the first rather than going first."""
    bus = InMemoryBus()
    x, a, b, c = (bus.endpoint(n) for n in ("x", "a", "b", "c"))
    got: list[str] = []
    a_to_c, b_to_c = a.publisher("c/in"), b.publisher("c/in")
    c.subscribe("c/in", lambda k, p: got.append(p.decode()))
    a.subscribe("a/go", lambda k, p: a_to_c.put(b"a" + p))
    b.subscribe("b/go", lambda k, p: (b_to_c.put(b"b1"), b_to_c.put(b"b2")))
    go_a, go_b = x.publisher("a/go"), x.publisher("b/go")
    go_b.put(b"")
    go_a.put(b"1")
    a_to_c.put(b"a0")  # sent before a1, queued behind the event that makes a send a1
    bus.pump()
    assert got.index("a0") < got.index("a1")
    assert got.index("b1") < got.index("b2")
    assert sorted(got) == ["a0", "a1", "b1", "b2"]


def test_a_closed_endpoint_gets_nothing_more() -> None:
    bus = InMemoryBus()
    a, b = bus.endpoint("a"), bus.endpoint("b")
    got: list[bytes] = []
    b.subscribe("k", lambda k, p: got.append(p))
    pub = a.publisher("k")
    pub.put(b"1")
    b.close()
    pub.put(b"2")
    bus.pump()
    assert got == []


def test_a_subscription_made_after_a_publisher_has_sent_gets_what_it_sends_next() -> None:
    """Publishers keep their routes: a new subscription (a restarted robot's) renews them."""
    bus = InMemoryBus()
    a, b, c = bus.endpoint("a"), bus.endpoint("b"), bus.endpoint("c")
    got: list[str] = []
    pub = a.publisher("k/1")
    b.subscribe("k/1", lambda k, p: got.append(f"b<{p.decode()}"))
    pub.put(b"1")
    bus.pump()
    c.subscribe("k/*", lambda k, p: got.append(f"c<{p.decode()}"))
    pub.put(b"2")
    bus.pump()
    assert got == ["b<1", "b<2", "c<2"]


def test_restarted_watchers_see_tokens_once_and_the_bus_keeps_none_that_closed() -> None:
    """A robot killed and restarted a hundred times: each fresh endpoint's watch sees the
    token once, and the closed ones are gone from the bus (it does not grow with restarts)."""
    bus = InMemoryBus()
    holder = bus.endpoint("plant")
    holder.declare_token("alive/plant")
    seen: list[tuple[str, str, bool]] = []
    for i in range(100):
        ep = bus.endpoint(f"agent/{i}")
        ep.watch_tokens("alive/plant", lambda k, alive, i=i: seen.append((str(i), k, alive)))
        ep.watch_tokens("alive/*", lambda k, alive, i=i: seen.append((f"{i}*", k, alive)))
        bus.pump()
        ep.close()
    holder.undeclare_token("alive/plant")
    bus.pump()
    want = [(s, "alive/plant", True) for i in range(100) for s in (str(i), f"{i}*")]
    assert seen == want
    assert bus._watchers["alive/plant"] == [] and bus._pattern_watchers == []


def test_a_pattern_gets_the_key_each_message_and_token_came_on() -> None:
    """What comes to a pattern names its own key; once the pattern's endpoint has closed,
    nothing queued for it before is delivered."""
    bus = InMemoryBus()
    a, b = bus.endpoint("a"), bus.endpoint("b")
    got: list[tuple[str, object]] = []
    b.subscribe("info/*", lambda k, p: got.append((k, p)))
    b.watch_tokens("alive/*", lambda k, alive: got.append((k, alive)))
    a.publisher("info/r1").put(b"1")
    a.publisher("info/r2").put(b"2")
    a.declare_token("alive/r1")
    bus.pump()
    assert got == [("info/r1", b"1"), ("info/r2", b"2"), ("alive/r1", True)]
    a.publisher("info/r3").put(b"3")
    b.close()
    bus.pump()
    assert len(got) == 3


class _Listener(NodeBase):
    def __init__(self) -> None:
        super().__init__("run", "p", "agent", "r1")
        self.got: list[Shared] = []

    def on_shared(self, msg: Shared) -> None:
        self.got.append(msg)


def test_a_node_subscription_is_what_the_bus_delivers_to_and_names_its_key() -> None:
    """The node's own subscription object is the bus's receiver (no second record a
    delivery reads), calls the node's method through its class, and names the key of what
    it refuses."""
    bus = InMemoryBus()
    node, other = _Listener(), NodeBase("run", "p", "agent", "r2")
    node.transport = ep = bus.endpoint("agent/r1")
    node.subscribe("p/shared/r2", Shared.KIND, "r2", node.on_shared)
    (sub,) = ep._subs
    assert isinstance(sub, Receiver) and sub.endpoint == "agent/r1" and sub.key == "p/shared/r2"
    pub = bus.endpoint("agent/r2").publisher("p/shared/r2")
    pub.put(other.send(Shared("r2", 3, (0.0, 1.0, 2.0, 0.5, 0.0))))
    pub.put(b"not a message")
    bus.pump()
    assert [(m.robot, m.tick) for m in node.got] == [("r2", 3)]
    assert list(node.last_rejected) == ["p/shared/r2"]
    assert node.received_counts() == {"p/shared/r2": 2}
