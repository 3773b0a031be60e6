"""The scenario's ``[network]`` table: read into the link model (``bus.links``), and written back::

[network]
delay = 2          # ticks, or {model = "uniform", min_ticks, max_ticks},
                   # {model = "geometric", p}, {model = "table", ticks, probabilities}
delay_s = 0.02     # or the delay in seconds (a whole number of ticks)
loss = 0.1         # Bernoulli, or {model = "gilbert_elliott", p_gb, p_bg, loss_good, loss_bad}
missing = "hold"   # or "drop"
own_via_network = false
range_m = 5.0
[[network.links]]  # one directed link: from, to and the keys above
"""

from __future__ import annotations

import math
from typing import Any

from bus.links import DelayModel, LinkSpec, LossModel, NetworkSpec
from scenarios.checker import Checker, join

NETWORK_KEYS = {"delay", "delay_s", "loss", "missing", "own_via_network", "range_m", "links"}
LINK_KEYS = {"from", "to", "delay", "delay_s", "loss"}
DELAY_KEYS = {
    "constant": {"model", "ticks"},
    "uniform": {"model", "min_ticks", "max_ticks"},
    "geometric": {"model", "p"},
    "table": {"model", "ticks", "probabilities"},
}
LOSS_KEYS = {
    "none": {"model"},
    "bernoulli": {"model", "p"},
    "gilbert_elliott": {"model", "p_gb", "p_bg", "loss_good", "loss_bad"},
}
LOSS_DEFAULTS: dict[str, float | None] = {
    "p": None,
    "p_gb": None,
    "p_bg": None,
    "loss_good": 0.0,
    "loss_bad": 1.0,
}


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _is_ticks(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x >= 0


def _model(
    c: Checker, raw: Any, path: str, short: str, default: str, keys: dict[str, set[str]]
) -> str | None:
    """The model of a table (``{model = ..., ...}``, ``default`` without one), its unknown keys
    recorded as problems; None, with the problem, when ``raw`` is not such a table (``short``
    says what else it may be)."""
    if not isinstance(raw, dict):
        c.add(path, f"must be {short} or a table (got {raw!r})")
        return None
    kind = raw.get("model", default)
    if not isinstance(kind, str) or kind not in keys:
        c.add(path, f"model must be one of {', '.join(keys)} (got {kind!r})")
        return None
    for k in raw:
        if k not in keys[kind]:
            c.add(path, f"{k}: unknown key (allowed: {', '.join(sorted(keys[kind]))})")
    return kind


def read_delay(c: Checker, raw: Any, path: str) -> DelayModel | None:
    """A delay model (None, with the problems recorded, if ``raw`` is not one)."""
    if isinstance(raw, int) and not isinstance(raw, bool):
        if raw < 0:
            c.add(path, f"must be >= 0 ticks (got {raw})")
            return None
        return DelayModel("constant", ticks=raw)
    kind = _model(c, raw, path, "a number of ticks", "constant", DELAY_KEYS)
    if kind is None:
        return None
    before = len(c.problems)

    def ticks(name: str, default: int | None = None) -> int:
        v: Any = raw.get(name, default)
        if not _is_ticks(v):
            c.add(path, f"{name}: must be a whole number of ticks >= 0 (got {v!r})")
            return 0
        return int(v)

    if kind == "constant":
        model = DelayModel("constant", ticks=ticks("ticks", 0))
    elif kind == "uniform":
        lo, hi = ticks("min_ticks", 0), ticks("max_ticks")
        if hi < lo:
            c.add(path, f"max_ticks ({hi}) must be >= min_ticks ({lo})")
        model = DelayModel("uniform", min_ticks=lo, max_ticks=hi)
    elif kind == "geometric":
        p: Any = raw.get("p")
        if not _is_number(p) or not 0 < p <= 1:
            c.add(path, f"p: must be in (0, 1] (got {p!r})")
            p = 1.0
        model = DelayModel("geometric", p=float(p))
    else:
        model = _table_delay(c, raw, path)
    return None if len(c.problems) > before else model


def _table_delay(c: Checker, raw: dict[str, Any], path: str) -> DelayModel:
    ticks, probs = raw.get("ticks"), raw.get("probabilities")
    if not (
        isinstance(ticks, list) and isinstance(probs, list) and len(ticks) == len(probs) and ticks
    ):
        c.add(path, "ticks and probabilities must be lists of the same, non-zero length")
        return DelayModel()
    if not all(_is_ticks(t) for t in ticks):
        c.add(path, f"ticks: whole numbers >= 0 (got {ticks!r})")
    if (
        not all(_is_number(q) and q >= 0 for q in probs)
        or abs(sum(float(q) for q in probs) - 1.0) > 1e-9
    ):
        c.add(path, f"probabilities: numbers >= 0 that sum to 1 (got {probs!r})")
    cdf, acc = [], 0.0
    for q in probs:
        acc += float(q) if _is_number(q) else 0.0
        cdf.append(acc)
    return DelayModel(
        "table",
        table_ticks=tuple(int(t) for t in ticks if isinstance(t, int)),
        table_cdf=tuple(cdf),
    )


def read_loss(c: Checker, raw: Any, path: str) -> LossModel | None:
    """A loss model (None, with the problems recorded, if ``raw`` is not one)."""
    if _is_number(raw):
        if not 0 <= float(raw) <= 1:
            c.add(path, f"must be a probability in [0, 1] (got {raw})")
            return None
        return LossModel("bernoulli", p=float(raw))
    kind = _model(c, raw, path, "a probability", "bernoulli", LOSS_KEYS)
    if kind is None:
        return None
    before = len(c.problems)
    values: dict[str, float] = {}
    for k in sorted(LOSS_KEYS[kind] - {"model"}):
        v: Any = raw.get(k, LOSS_DEFAULTS[k])
        if not _is_number(v) or not 0 <= v <= 1:
            c.add(path, f"{k}: must be a probability in [0, 1] (got {v!r})")
            v = 0.0
        values[k] = float(v)
    if len(c.problems) > before:
        return None
    return LossModel(
        kind,
        p=values.get("p", 0.0),
        p_gb=values.get("p_gb", 0.0),
        p_bg=values.get("p_bg", 1.0),
        loss_good=values.get("loss_good", 0.0),
        loss_bad=values.get("loss_bad", 1.0),
    )


def read_link(c: Checker, raw: dict[str, Any], path: str, dt: float, base: LinkSpec) -> LinkSpec:
    """The delay and loss of one link (or of the default), on top of ``base``."""
    delay, loss = base.delay, base.loss
    if "delay" in raw and "delay_s" in raw:
        c.add(path, "give delay (ticks) or delay_s (seconds), not both")
    if "delay_s" in raw:
        seconds = c.number(raw["delay_s"], join(path, "delay_s"), nonneg=True)
        c.on_tick(seconds, dt, join(path, "delay_s"))
        if math.isfinite(seconds) and math.isfinite(dt) and dt > 0:
            delay = DelayModel("constant", ticks=int(round(seconds / dt)))
    if "delay" in raw:
        delay = read_delay(c, raw["delay"], join(path, "delay")) or delay
    if "loss" in raw:
        loss = read_loss(c, raw["loss"], join(path, "loss")) or loss
    return LinkSpec(delay, loss)


def read_network(c: Checker, raw: Any, participants: list[str], dt: float) -> NetworkSpec:
    """The ``[network]`` table; ``participants`` are the names a link may join."""
    t = c.table(raw, "network", NETWORK_KEYS)
    default = read_link(c, t, "network", dt, LinkSpec())
    missing = c.string(
        t.get("missing"), "network.missing", default="hold", choices=("hold", "drop")
    )
    own = c.boolean(t.get("own_via_network"), "network.own_via_network", default=False)
    range_m = (
        None if "range_m" not in t else c.number(t["range_m"], "network.range_m", positive=True)
    )
    links: dict[tuple[str, str], LinkSpec] = {}
    for i, rl in enumerate(c.tables(t.get("links"), "network.links")):
        path = f"network.links[{i}]"
        lt = c.table(rl, path, LINK_KEYS)
        src, dst = c.string(lt.get("from"), f"{path}.from"), c.string(lt.get("to"), f"{path}.to")
        for key, v in (("from", src), ("to", dst)):
            if v and v not in participants:
                c.add(f"{path}.{key}", f"unknown participant {v!r} (robots, reference, plant)")
        links[(src, dst)] = read_link(c, lt, path, dt, default)
    return NetworkSpec(default, links, missing, own, range_m)


def network_to_dict(network: NetworkSpec) -> dict[str, Any]:
    """The ``[network]`` table of ``network`` (every model written out)."""
    out: dict[str, Any] = {
        **_link_to_dict(network.default),
        "missing": network.missing,
        "own_via_network": network.own_via_network,
    }
    if network.range_m is not None:
        out["range_m"] = network.range_m
    if network.links:
        out["links"] = [
            {"from": a, "to": b, **_link_to_dict(s)} for (a, b), s in network.links.items()
        ]
    return out


def _link_to_dict(s: LinkSpec) -> dict[str, Any]:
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
