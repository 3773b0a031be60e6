"""Network effects in simulation time (cosim.md §4).

A directed link decides, for each message by its sending tick s, the tick at which the
receiver may use it (``arrival(s) >= s``) or that it is lost (None). The decision is a pure
function of the scenario seed, the link and s (a counter-based generator, SplitMix64), so
every layout and every process computes the same effects, and real network timing never
changes a result. The transport itself stays reliable; the receiver waits for the messages
it must hold and uses the newest one that has arrived (hold-last), or, under the
``drop`` policy, only a message that arrives exactly at the tick it was sent.

Delay models: constant ticks; ``uniform`` (min..max ticks); ``geometric`` (P(d = n) =
p (1 - p)^n); ``table`` (an empirical distribution of ticks). Loss models: ``bernoulli``
(p); ``gilbert_elliott`` (two-state Markov chain over the sending ticks: good -> bad with
p_gb, bad -> good with p_bg, loss probability loss_good / loss_bad in each state).
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

T = TypeVar("T")

MASK = (1 << 64) - 1


def splitmix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & MASK
    return x ^ (x >> 31)


def link_key(seed: int, sender: str, receiver: str, kind: str) -> int:
    """A stable 64-bit key of a directed link (the same in every process, unlike hash())."""
    h = splitmix64(seed & MASK)
    for ch in f"{sender}->{receiver}/{kind}".encode():
        h = splitmix64(h ^ ch)
    return h


def uniform01(key: int, tick: int, stream: int) -> float:
    """A uniform number in [0, 1) drawn for (link, tick, stream)."""
    return (splitmix64(key ^ splitmix64((tick << 4) | stream)) >> 11) * (1.0 / (1 << 53))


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
        if self.kind == "constant":
            return self.ticks
        if self.kind == "uniform":
            return self.min_ticks + min(int(u * (self.max_ticks - self.min_ticks + 1)), self.max_ticks - self.min_ticks)
        if self.kind == "geometric":
            if self.p >= 1.0:
                return 0
            n = 0
            q = self.p
            acc = q
            while u >= acc and n < 10_000:  # inverse CDF, P(d = n) = p (1 - p)^n
                n += 1
                q *= 1.0 - self.p
                acc += q
            return n
        i = bisect.bisect_right(self.table_cdf, u)
        return self.table_ticks[min(i, len(self.table_ticks) - 1)]

    @property
    def is_zero(self) -> bool:
        return (self.kind == "constant" and self.ticks == 0) or (self.kind == "uniform" and self.max_ticks == 0)


@dataclass(frozen=True, slots=True)
class LossModel:
    kind: str = "none"  # none | bernoulli | gilbert_elliott
    p: float = 0.0
    p_gb: float = 0.0
    p_bg: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0


@dataclass
class ImpairedLink:
    """A link with a delay model and a loss model, decided per (seed, link, sending tick)."""

    key: int
    delay: DelayModel
    loss: LossModel
    _ge_state: list[bool] = field(default_factory=list)  # Gilbert-Elliott: bad at tick s?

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
        if self.lost(s):
            return None
        return s + self.delay.draw(uniform01(self.key, s, 0))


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
        return self.default.perfect and all(s.perfect for s in self.links.values()) and self.range_m is None and not self.own_via_network

    def to_dict(self) -> dict[str, Any]:
        def link(s: LinkSpec) -> dict[str, Any]:
            d = s.delay
            delay: dict[str, Any] = {"model": d.kind}
            if d.kind == "constant":
                delay["ticks"] = d.ticks
            elif d.kind == "uniform":
                delay.update(min_ticks=d.min_ticks, max_ticks=d.max_ticks)
            elif d.kind == "geometric":
                delay["p"] = d.p
            else:
                delay["ticks"] = list(d.table_ticks)
                cdf = list(d.table_cdf)
                delay["probabilities"] = [b - a for a, b in zip([0.0, *cdf[:-1]], cdf)]
            m = s.loss
            loss: dict[str, Any] = {"model": m.kind}
            if m.kind == "bernoulli":
                loss["p"] = m.p
            elif m.kind == "gilbert_elliott":
                loss.update(p_gb=m.p_gb, p_bg=m.p_bg, loss_good=m.loss_good, loss_bad=m.loss_bad)
            return {"delay": delay, "loss": loss}

        out: dict[str, Any] = {**link(self.default), "missing": self.missing, "own_via_network": self.own_via_network}
        if self.range_m is not None:
            out["range_m"] = self.range_m
        if self.links:
            out["links"] = [{"from": a, "to": b, **link(s)} for (a, b), s in self.links.items()]
        return out


def make_link(seed: int, sender: str, receiver: str, kind: str, spec: LinkSpec) -> Link:
    if spec.perfect:
        return PERFECT
    return ImpairedLink(link_key(seed, sender, receiver, kind), spec.delay, spec.loss)


def newest_arrived(buffer: dict[int, T], link: Link, tick: int, exact: bool = False) -> tuple[int, T] | None:
    """The newest buffered message usable at ``tick``; prunes older ones.

    ``buffer`` maps sending tick -> message. With ``exact`` (the ``drop`` policy) only a
    message sent at ``tick`` and arrived by then counts; a missing one gives None.
    """
    if not buffer:
        return None
    if link is PERFECT:
        m = buffer.get(tick)
        if m is not None:
            if len(buffer) > 1:  # usually the one before it only, in lockstep
                if tick - 1 in buffer:  # (compiled, ``in`` and ``del`` are C; ``pop`` is a method call)
                    del buffer[tick - 1]
                if len(buffer) > 1:
                    for s in [s for s in buffer if s < tick]:
                        del buffer[s]
            return tick, m
    if exact:
        m = buffer.get(tick)
        for s in [s for s in buffer if s < tick]:
            del buffer[s]
        a = link.arrival(tick) if m is not None else None
        return (tick, m) if m is not None and a is not None and a <= tick else None
    best: int | None = None
    for s in sorted(buffer, reverse=True):
        if s > tick:
            continue
        a = link.arrival(s)
        if a is not None and a <= tick:
            best = s
            break
    if best is None:
        return None
    for s in [s for s in buffer if s < best]:
        del buffer[s]
    return best, buffer[best]


def parse_delay(raw: Any) -> tuple[DelayModel | None, list[str]]:
    """A delay model from scenario data; problems are relative to the key."""
    if isinstance(raw, int) and not isinstance(raw, bool):
        return (DelayModel("constant", ticks=raw), []) if raw >= 0 else (None, [f"must be >= 0 ticks (got {raw})"])
    if not isinstance(raw, dict):
        return None, [f"must be a number of ticks or a table (got {raw!r})"]
    kind = raw.get("model", "constant")
    if not isinstance(kind, str):
        return None, [f"model must be a name (got {kind!r})"]
    allowed = {
        "constant": {"model", "ticks"},
        "uniform": {"model", "min_ticks", "max_ticks"},
        "geometric": {"model", "p"},
        "table": {"model", "ticks", "probabilities"},
    }
    if kind not in allowed:
        return None, [f"model must be one of {', '.join(allowed)} (got {kind!r})"]
    problems = [f"{k}: unknown key (allowed: {', '.join(sorted(allowed[kind]))})" for k in raw if k not in allowed[kind]]

    def nonneg_int(name: str, default: int | None = None) -> int:
        v = raw.get(name, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            problems.append(f"{name}: must be a whole number of ticks >= 0 (got {v!r})")
            return 0
        return v

    if kind == "constant":
        m = DelayModel("constant", ticks=nonneg_int("ticks", 0))
    elif kind == "uniform":
        lo, hi = nonneg_int("min_ticks", 0), nonneg_int("max_ticks")
        if hi < lo:
            problems.append(f"max_ticks ({hi}) must be >= min_ticks ({lo})")
        m = DelayModel("uniform", min_ticks=lo, max_ticks=hi)
    elif kind == "geometric":
        p = raw.get("p")
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0 < p <= 1:
            problems.append(f"p: must be in (0, 1] (got {p!r})")
            p = 1.0
        m = DelayModel("geometric", p=float(p))
    else:
        ticks, probs = raw.get("ticks"), raw.get("probabilities")
        if not (isinstance(ticks, list) and isinstance(probs, list) and len(ticks) == len(probs) and ticks):
            problems.append("ticks and probabilities must be lists of the same, non-zero length")
            return None, problems
        if any(isinstance(t, bool) or not isinstance(t, int) or t < 0 for t in ticks):
            problems.append(f"ticks: whole numbers >= 0 (got {ticks!r})")
        if any(isinstance(q, bool) or not isinstance(q, (int, float)) or q < 0 for q in probs) or abs(sum(float(q) for q in probs) - 1.0) > 1e-9:
            problems.append(f"probabilities: numbers >= 0 that sum to 1 (got {probs!r})")
        cdf, acc = [], 0.0
        for q in probs:
            acc += float(q) if isinstance(q, (int, float)) else 0.0
            cdf.append(acc)
        m = DelayModel("table", table_ticks=tuple(int(t) for t in ticks if isinstance(t, int)), table_cdf=tuple(cdf))
    return (None if problems else m), problems


def parse_loss(raw: Any) -> tuple[LossModel | None, list[str]]:
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        return (LossModel("bernoulli", p=float(raw)), []) if 0 <= raw <= 1 else (None, [f"must be a probability in [0, 1] (got {raw})"])
    if not isinstance(raw, dict):
        return None, [f"must be a probability or a table (got {raw!r})"]
    kind = raw.get("model", "bernoulli")
    if not isinstance(kind, str):
        return None, [f"model must be a name (got {kind!r})"]
    allowed = {"none": {"model"}, "bernoulli": {"model", "p"}, "gilbert_elliott": {"model", "p_gb", "p_bg", "loss_good", "loss_bad"}}
    if kind not in allowed:
        return None, [f"model must be one of {', '.join(allowed)} (got {kind!r})"]
    problems = [f"{k}: unknown key (allowed: {', '.join(sorted(allowed[kind]))})" for k in raw if k not in allowed[kind]]
    defaults = {"p": None, "p_gb": None, "p_bg": None, "loss_good": 0.0, "loss_bad": 1.0}
    vals: dict[str, float] = {}
    for k in allowed[kind] - {"model"}:
        v = raw.get(k, defaults[k])
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
            problems.append(f"{k}: must be a probability in [0, 1] (got {v!r})")
            v = 0.0
        vals[k] = float(v)
    return (None if problems else LossModel(kind, **vals)), problems  # type: ignore[arg-type]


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


def input_streams(receiver: str, neighbours: Sequence[str], pinned: bool, network: NetworkSpec) -> list[tuple[str, str]]:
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
