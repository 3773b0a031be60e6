"""Link models: pure functions of (seed, link, sending tick), with the stated statistics; the
inbox that applies them; the [network] table that describes them."""

from __future__ import annotations

import math
from typing import Any

import pytest

from bus.inbox import Inbox, newest_usable
from bus.links import PERFECT, DelayModel, ImpairedLink, LinkSpec, LossModel, link_key, make_link
from scenarios.checker import Checker
from scenarios.network import read_delay, read_loss

N = 20_000


def ci(p: float, n: int) -> float:
    return 4 * math.sqrt(p * (1 - p) / n)  # 4 sigma


def link(
    delay: DelayModel | None = None, loss: LossModel | None = None, sender: str = "a"
) -> ImpairedLink:
    return ImpairedLink(
        link_key(7, sender, "b", "shared"), delay or DelayModel(), loss or LossModel()
    )


def test_decisions_are_pure_functions_of_seed_link_and_tick() -> None:
    spec = LinkSpec(
        DelayModel("uniform", min_ticks=0, max_ticks=5),
        LossModel("gilbert_elliott", p_gb=0.05, p_bg=0.3),
    )
    a = [make_link(7, "a", "b", "shared", spec).arrival(s) for s in range(2000)]
    fresh = make_link(7, "a", "b", "shared", spec)
    b = [fresh.arrival(s) for s in reversed(range(2000))][::-1]  # asked in another order
    assert a == b
    other = [make_link(8, "a", "b", "shared", spec).arrival(s) for s in range(2000)]
    reverse = [make_link(7, "b", "a", "shared", spec).arrival(s) for s in range(2000)]
    assert a != other and a != reverse  # seeds and links are independent streams
    assert make_link(7, "a", "b", "shared", LinkSpec()) is PERFECT


@pytest.mark.parametrize("p", [0.0, 0.1, 0.5])
def test_bernoulli_loss_rate(p: float) -> None:
    lk = link(loss=LossModel("bernoulli", p=p))
    lost = sum(lk.arrival(s) is None for s in range(N)) / N
    assert abs(lost - p) <= ci(p, N) + 1e-12


def test_gilbert_elliott_loss_rate_and_bursts() -> None:
    p_gb, p_bg = 0.02, 0.2
    lk = link(loss=LossModel("gilbert_elliott", p_gb=p_gb, p_bg=p_bg, loss_good=0.0, loss_bad=1.0))
    lost = [lk.arrival(s) is None for s in range(N)]
    stationary = p_gb / (p_gb + p_bg)
    assert abs(sum(lost) / N - stationary) < 0.02
    bursts = [len(run) for run in "".join("x" if x else "." for x in lost).split(".") if run]
    assert abs(sum(bursts) / len(bursts) - 1 / p_bg) < 1.0  # mean burst length 1 / p_bg


def test_delay_distributions() -> None:
    uni = link(DelayModel("uniform", min_ticks=2, max_ticks=5))
    ds = [uni.arrival(s) - s for s in range(N)]
    assert set(ds) == {2, 3, 4, 5} and abs(sum(ds) / N - 3.5) < 0.05
    geo = link(DelayModel("geometric", p=0.4))
    ds = [geo.arrival(s) - s for s in range(N)]
    assert abs(sum(ds) / N - 0.6 / 0.4) < 0.06  # mean (1 - p) / p
    tab = link(DelayModel("table", table_ticks=(1, 4), table_cdf=(0.25, 1.0)))
    ds = [tab.arrival(s) - s for s in range(N)]
    assert abs(ds.count(1) / N - 0.25) < ci(0.25, N)
    assert link(DelayModel("constant", ticks=3)).arrival(10) == 13


def test_hold_last_and_drop_policies() -> None:
    lk = link(loss=LossModel("bernoulli", p=0.5))
    lost = [s for s in range(50) if lk.arrival(s) is None]
    kept = [s for s in range(50) if lk.arrival(s) is not None]
    s_lost = lost[3]
    buf = {s: f"m{s}" for s in range(s_lost + 1)}
    got = newest_usable(dict(buf), lk, s_lost)
    assert got is not None and got[0] == max(s for s in kept if s < s_lost)  # hold-last
    assert newest_usable(dict(buf), lk, s_lost, exact=True) is None  # drop the term
    s_kept = kept[3]
    assert newest_usable({s_kept: "x"}, lk, s_kept, exact=True) == (s_kept, "x")


def problems(read: Any, raw: Any) -> list[str]:
    c = Checker()
    assert read(c, raw, "k") is None
    return c.problems


def test_network_table_errors_name_the_problem() -> None:
    assert problems(read_delay, {"model": "uniform", "min_ticks": 3, "max_ticks": 1}) == [
        "k: max_ticks (1) must be >= min_ticks (3)"
    ]
    assert "k: model must be one of" in problems(read_delay, {"model": "pareto"})[0]
    assert "k: model must be one of" in problems(read_delay, {"model": ["a list"]})[0]
    assert problems(read_delay, {"model": "table", "ticks": [1, 2], "probabilities": [0.5, 0.6]})[
        0
    ].startswith("k: probabilities")
    assert problems(read_loss, 1.2) == ["k: must be a probability in [0, 1] (got 1.2)"]
    assert problems(read_loss, {"model": "gilbert_elliott", "p_gb": 0.1}) == [
        "k: p_bg: must be a probability in [0, 1] (got None)"
    ]
    c = Checker()
    assert read_delay(c, {"model": "uniform", "max_ticks": 3}, "k") == DelayModel(
        "uniform", min_ticks=0, max_ticks=3
    )
    assert read_loss(c, 0.25, "k") == LossModel("bernoulli", p=0.25) and not c.problems


def test_the_inbox_keeps_each_source_in_order_and_within_its_window() -> None:
    box: Inbox[str] = Inbox(["a", "b"])
    assert box.add("a", 0, "a0", -1, 1) and box.add("a", 1, "a1", -1, 1)
    assert not box.add("a", 1, "again", -1, 1)  # not newer
    assert not box.add("a", 3, "far ahead", -1, 2)  # past the window
    assert not box.add("b", 4, "not this tick", 5, 5)
    assert box.latest("a") == 1 and box.latest("b") == -1 and box.holds("a", 0)
    assert box.newest("a", 1) == (1, "a1") and not box.holds("a", 0)  # the older ones go
    box.forget_before(2)
    assert not box.holds("a", 1) and box.latest("a") == 1
    assert (
        box.keep_newest("b", 7, "b7")
        and not box.keep_newest("b", 6, "b6")
        and box.kept("b") == (7, "b7")
    )
    box.discard("b", lambda s, m: s == 7)
    assert box.kept("b") is None
    assert box.add("a", 5, "a5", 5, 5) and box.take("a", 5) == "a5" and box.take("a", 5) is None


def test_a_source_takes_each_tick_s_message_whether_it_holds_one_or_several() -> None:
    box: Inbox[str] = Inbox(["a"])
    src = box.source("a")
    assert box.add("a", 0, "a0", -1, 1) and src.take(0) == "a0" and src.take(0) is None
    # a neighbour a tick ahead: tick 1's and tick 2's are both kept until each one's tick
    assert box.add("a", 1, "a1", -1, 2) and box.add("a", 2, "a2", -1, 2)
    assert box.holds("a", 1) and box.holds("a", 2) and not box.holds("a", 0)
    assert src.take(1) == "a1" and not box.holds("a", 1) and src.take(2) == "a2"
    # one never taken goes with the next tick's take, as any older one
    assert box.add("a", 3, "a3", -1, 3) and src.take(4) is None and not box.holds("a", 3)
    assert box.add("a", 5, "a5", -1, 6) and box.add("a", 6, "a6", -1, 6) and src.take(6) == "a6"
    assert not box.holds("a", 5) and box.newest("a", 6) is None
    # the link model's view of the same messages is unchanged by where they are kept
    assert box.add("a", 7, "a7", -1, 8) and box.add("a", 8, "a8", -1, 8)
    assert box.newest("a", 7) == (7, "a7") and box.take("a", 8) == "a8"


def test_the_inbox_applies_each_source_s_link() -> None:
    lossy = link(loss=LossModel("bernoulli", p=0.5))
    lost = next(
        s for s in range(50) if lossy.arrival(s) is None and lossy.arrival(s - 1) is not None
    )
    box: Inbox[int] = Inbox(["n"], {"n": lossy})
    for s in range(lost + 1):
        assert box.add("n", s, s, -1, s)
    assert box.newest("n", lost) == (lost - 1, lost - 1)  # hold-last: the one before the lost one


def test_a_link_remembers_its_decisions_and_forgets_none_wrongly() -> None:
    """Each sending tick's arrival is decided once and remembered (a receiver asks at every
    tick until it uses the message), a slot each of the last ARRIVALS_KEPT: the answers stay
    those of a link asked each tick once, whatever the order."""
    from bus.links import ARRIVALS_KEPT

    spec = LinkSpec(DelayModel("uniform", min_ticks=0, max_ticks=4), LossModel("bernoulli", p=0.2))
    asked = make_link(3, "a", "b", "shared", spec)
    ticks = [s for s in range(3 * ARRIVALS_KEPT) for _ in range(3)] + list(range(50))
    ticks += [s - d for s in range(3 * ARRIVALS_KEPT) for d in (0, 5, 20) if s >= d]
    got = [asked.arrival(s) for s in ticks]
    once = {s: make_link(3, "a", "b", "shared", spec).arrival(s) for s in set(ticks)}
    assert got == [once[s] for s in ticks]
    assert None in got and any(a is not None and a > s for s, a in once.items())
