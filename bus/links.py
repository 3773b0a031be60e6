"""The link model: network effects in simulation time (docs/semantics.md, "Network effects").

A directed link decides, for each message by its sending tick s, the tick at which the
receiver may use it (``arrival(s) >= s``) or that it is lost (None). The decision is a pure
function of the scenario seed, the link and s (a counter-based generator, SplitMix64), so
every layout and every process computes the same effects, and real network timing never
changes a result. The transport itself stays reliable; the receiver's inbox
(``bus.inbox``) waits for the messages it must hold and uses the newest one that has arrived.

Delay models: constant ticks; ``uniform`` (min..max ticks); ``geometric`` (P(d = n) =
p (1 - p)^n); ``table`` (an empirical distribution of ticks). Loss models: ``bernoulli``
(p); ``gilbert_elliott`` (two-state Markov chain over the sending ticks: good -> bad with
p_gb, bad -> good with p_bg, loss probability loss_good / loss_bad in each state).
The scenario's ``[network]`` table is read into these by ``scenarios.network``.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Protocol

from bus.c_modules import c_module

MASK: Final = (1 << 64) - 1


def splitmix64_py(x: int) -> int:
    """SplitMix64 of ``x`` modulo 2**64 (Python's; ``bus._mix`` has the same in C)."""
    x = (x + 0x9E3779B97F4A7C15) & MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & MASK
    return x ^ (x >> 31)


def uniform01_py(key: int, tick: int, stream: int) -> float:
    """A uniform number in [0, 1) drawn for (link, tick, stream) (Python's)."""
    return (splitmix64_py(key ^ splitmix64_py((tick << 4) | stream)) >> 11) * (1.0 / (1 << 53))


_MIX: Any = c_module("bus._mix")
# the same functions, in C where it is built (64-bit arithmetic in Python is big integers)
_splitmix64: Callable[[int], int] = _MIX.splitmix64 if _MIX is not None else splitmix64_py
_uniform01: Callable[[int, int, int], float] = _MIX.uniform01 if _MIX is not None else uniform01_py


def splitmix64(x: int) -> int:
    return _splitmix64(x)


def link_key(seed: int, sender: str, receiver: str, kind: str) -> int:
    """A stable 64-bit key of a directed link (the same in every process, unlike hash())."""
    h = splitmix64(seed & MASK)
    for ch in f"{sender}->{receiver}/{kind}".encode():
        h = splitmix64(h ^ ch)
    return h


def uniform01(key: int, tick: int, stream: int) -> float:
    """A uniform number in [0, 1) drawn for (link, tick, stream)."""
    return _uniform01(key, tick, stream)


class Link(Protocol):
    def arrival(self, sent_tick: int) -> int | None:
        """The tick from which the message sent at ``sent_tick`` is usable, or None if lost."""
        ...


class PerfectLink:
    """No delay, no loss."""

    def arrival(self, sent_tick: int) -> int | None:
        return sent_tick


PERFECT = PerfectLink()


@dataclass(frozen=True, slots=True)
class DelayModel:
    kind: str = "constant"  # constant | uniform | geometric | table
    ticks: int = 0
    min_ticks: int = 0
    max_ticks: int = 0
    p: float = 1.0
    table_ticks: tuple[int, ...] = ()
    table_cdf: tuple[float, ...] = ()

    def draw(self, u: float) -> int:
        """The delay in ticks for a uniform draw ``u`` in [0, 1) (the inverse CDF)."""
        if self.kind == "constant":
            return self.ticks
        if self.kind == "uniform":
            span = self.max_ticks - self.min_ticks
            return self.min_ticks + min(int(u * (span + 1)), span)
        if self.kind == "geometric":
            if self.p >= 1.0:
                return 0
            n = 0
            q = self.p
            acc = q
            while u >= acc and n < 10_000:  # P(d = n) = p (1 - p)^n
                n += 1
                q *= 1.0 - self.p
                acc += q
            return n
        i = bisect.bisect_right(self.table_cdf, u)
        return self.table_ticks[min(i, len(self.table_ticks) - 1)]

    @property
    def is_zero(self) -> bool:
        return (self.kind == "constant" and self.ticks == 0) or (
            self.kind == "uniform" and self.max_ticks == 0
        )


@dataclass(frozen=True, slots=True)
class LossModel:
    kind: str = "none"  # none | bernoulli | gilbert_elliott
    p: float = 0.0
    p_gb: float = 0.0
    p_bg: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0


ARRIVALS_KEPT: Final = 16  # sending ticks a link remembers the arrival of: a slot each, s mod 16


@dataclass
class ImpairedLink:
    """A link with a delay model and a loss model, decided per (seed, link, sending tick), each
    sending tick's decision made once and remembered (a receiver asks again at every tick until
    the message is used or dropped, and 64-bit hashing in Python is dear)."""

    key: int
    delay: DelayModel
    loss: LossModel
    _ge_state: list[bool] = field(default_factory=list)  # Gilbert-Elliott: bad at tick s?
    # slot s mod ARRIVALS_KEPT: the sending tick s remembered there (-1: none), and its arrival
    # (-1: lost); a few slots, not a dictionary: a formation of thousands has as many links
    _sent: list[int] = field(
        default_factory=lambda: [-1] * ARRIVALS_KEPT, compare=False, repr=False
    )
    _arrived: list[int] = field(
        default_factory=lambda: [-1] * ARRIVALS_KEPT, compare=False, repr=False
    )

    def _bad(self, s: int) -> bool:
        st = self._ge_state
        while len(st) <= s:  # the chain, computed once in order and kept
            k = len(st)
            prev = st[k - 1] if k else False
            u = uniform01(self.key, k, 2)
            st.append((u < self.loss.p_gb) if not prev else not (u < self.loss.p_bg))
        return st[s]

    def lost(self, s: int) -> bool:
        m = self.loss
        if m.kind == "none":
            return False
        u = uniform01(self.key, s, 1)
        if m.kind == "bernoulli":
            return u < m.p
        return u < (m.loss_bad if self._bad(s) else m.loss_good)

    def arrival(self, s: int) -> int | None:
        i = s % ARRIVALS_KEPT
        if s >= 0 and self._sent[i] == s:
            a = self._arrived[i]
        else:
            a = -1 if self.lost(s) else s + self.delay.draw(uniform01(self.key, s, 0))
            self._sent[i], self._arrived[i] = s, a
        return None if a == -1 else a


@dataclass(frozen=True, slots=True)
class LinkSpec:
    """The network model of one directed link (or the default of all)."""

    delay: DelayModel = DelayModel()
    loss: LossModel = LossModel()

    @property
    def perfect(self) -> bool:
        return self.delay.is_zero and self.loss.kind == "none"


@dataclass(frozen=True)
class NetworkSpec:
    """Network effects of a scenario: a default link, per-link overrides, policies."""

    default: LinkSpec = LinkSpec()
    links: Mapping[tuple[str, str], LinkSpec] = field(default_factory=dict)  # (sender, receiver)
    missing: str = "hold"  # hold: use the newest message arrived; drop: only one sent now
    own_via_network: bool = False  # a robot reads its own measurement through the network
    range_m: float | None = None  # no delivery between robots farther apart (disk graph)

    def spec(self, sender: str, receiver: str) -> LinkSpec:
        return self.links.get((sender, receiver), self.default)

    @property
    def perfect(self) -> bool:
        return (
            self.default.perfect
            and all(s.perfect for s in self.links.values())
            and self.range_m is None
            and not self.own_via_network
        )


def make_link(seed: int, sender: str, receiver: str, kind: str, spec: LinkSpec) -> Link:
    if spec.perfect:
        return PERFECT
    return ImpairedLink(link_key(seed, sender, receiver, kind), spec.delay, spec.loss)


@dataclass
class CutLink:
    """A link with windows of sending ticks in which every message is lost (a cut link)."""

    inner: Link
    windows: tuple[tuple[int, int | None], ...]

    def arrival(self, sent_tick: int) -> int | None:
        for a, b in self.windows:
            if sent_tick >= a and (b is None or sent_tick < b):
                return None
        return self.inner.arrival(sent_tick)


def input_streams(
    neighbours: Sequence[str], pinned: bool, network: NetworkSpec
) -> list[tuple[str, str]]:
    """The streams into an agent that the network acts on: (stream name, sender)."""
    out = [(j, j) for j in neighbours]
    if pinned:
        out.append(("reference", "reference"))
    if network.own_via_network:
        out.append(("measurement", "plant"))
    return out


def links_for(
    receiver: str,
    streams: Sequence[tuple[str, str]],
    seed: int,
    network: NetworkSpec,
    cuts: Sequence[tuple[str, str, int, int | None]] = (),
) -> dict[str, Link]:
    """The link of each (stream name, sender) stream into ``receiver``, with the scheduled
    cuts (sender, receiver, from tick, until tick or None) folded in."""
    out: dict[str, Link] = {}
    for name, sender in streams:
        link = make_link(seed, sender, receiver, name, network.spec(sender, receiver))
        windows = tuple((a, b) for s, r, a, b in cuts if r == receiver and s == sender)
        out[name] = CutLink(link, windows) if windows else link
    return out


def in_range(range_m: float | None, a: Sequence[float], b: Sequence[float]) -> bool:
    """Disk graph: is the distance between positions a and b at most ``range_m``?"""
    if range_m is None:
        return True
    dx, dy = a[0] - b[0], a[1] - b[1]
    return dx * dx + dy * dy <= range_m * range_m
