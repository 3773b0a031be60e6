"""Link models: pure functions of (seed, link, sending tick), with the stated statistics."""

from __future__ import annotations

import math

import pytest

from bus.impair import (
    PERFECT,
    DelayModel,
    ImpairedLink,
    LinkSpec,
    LossModel,
    link_key,
    make_link,
    newest_arrived,
    parse_delay,
    parse_loss,
)

N = 20_000


def ci(p: float, n: int) -> float:
    return 4 * math.sqrt(p * (1 - p) / n)  # 4 sigma


def link(delay: DelayModel = DelayModel(), loss: LossModel = LossModel(), sender: str = "a") -> ImpairedLink:  # noqa: B008 - frozen
    return ImpairedLink(link_key(7, sender, "b", "shared"), delay, loss)


def test_decisions_are_pure_functions_of_seed_link_and_tick() -> None:
    spec = LinkSpec(DelayModel("uniform", min_ticks=0, max_ticks=5), LossModel("gilbert_elliott", p_gb=0.05, p_bg=0.3))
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
    got = newest_arrived(dict(buf), lk, s_lost)
    assert got is not None and got[0] == max(s for s in kept if s < s_lost)  # hold-last
    assert newest_arrived(dict(buf), lk, s_lost, exact=True) is None  # drop the term
    s_kept = kept[3]
    assert newest_arrived({s_kept: "x"}, lk, s_kept, exact=True) == (s_kept, "x")


def test_parse_errors_name_the_problem() -> None:
    assert parse_delay({"model": "uniform", "min_ticks": 3, "max_ticks": 1})[1] == ["max_ticks (1) must be >= min_ticks (3)"]
    assert "model must be one of" in parse_delay({"model": "pareto"})[1][0]
    assert parse_delay({"model": "table", "ticks": [1, 2], "probabilities": [0.5, 0.6]})[1][0].startswith("probabilities")
    assert parse_loss(1.2)[1] == ["must be a probability in [0, 1] (got 1.2)"]
    assert parse_loss({"model": "gilbert_elliott", "p_gb": 0.1})[1] == ["p_bg: must be a probability in [0, 1] (got None)"]
