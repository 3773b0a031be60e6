"""Chapter 3 (docs/controllers.md §3.5): six robots, Example 1.5 graph, r1 and r4 pinned.

    r1 --- r2 --- r3          pinned: r1, r4   (the virtual leader reaches them only)
    | \\     \\    / |
    |  r6 -- r5 -- r4          edges: 12 14 16 23 25 34 35 45 56
    +----------------+ (r1-r4)

Every assertion reads the trace written by the plant.
"""

from __future__ import annotations

import numpy as np
import pytest

from formation.observe.layout import layout_of
from formation.observe.metrics import (
    consensus_errors,
    decay_rate,
    lambda_min_h,
    settling_time,
    summarize,
)

SPEC_A1 = {"pattern": 18.4, "centroid": 20.6, "heading": 14.1, "w": 5.6}
SPEC_A2 = {"pattern": 9.2, "centroid": 10.3}


def within(value: float, target: float, rel: float) -> bool:
    return abs(value - target) <= rel * target


def test_law_3a_alpha_1_reproduces_the_spec(run_scenario) -> None:  # type: ignore[no-untyped-def]
    _, tr = run_scenario("ch3_consensus")
    e = consensus_errors(tr)
    t = tr.t
    lam = lambda_min_h(layout_of(tr).scenario)
    assert lam == pytest.approx(0.268, abs=1e-3)
    rate = decay_rate(t, e["pattern_m"], 2.0, 15.0)
    assert abs(rate - 1.0 * lam) <= 0.03 * lam, rate
    ts = {
        "pattern": settling_time(t, e["pattern_m"], 0.02),
        "centroid": settling_time(t, e["centroid_m"], 0.01),
        "heading": settling_time(t, e["heading_rad"], 0.01),
        "w": settling_time(t, e["turn_rate_radps"], 0.01),
    }
    for key, target in SPEC_A1.items():
        assert within(ts[key], target, 0.10), (key, ts[key], target)
    late = t > 40
    assert e["pattern_m"][late].max() < 2e-4
    assert e["heading_rad"][late].max() < 1e-4  # theta_i - theta0 -> 0
    assert e["turn_rate_radps"][late].max() < 1e-3  # w_i - w0 -> 0
    # initial errors of the spec's draw (seed 3)
    assert e["centroid_m"][0] == pytest.approx(2.58, abs=0.01)
    assert e["pattern_m"][0] == pytest.approx(5.66, abs=0.01)


def test_law_3a_alpha_2_doubles_the_rate(run_scenario) -> None:  # type: ignore[no-untyped-def]
    _, tr = run_scenario("ch3_consensus", ["controller.alpha=2", "time.duration_s=30"])
    e = consensus_errors(tr)
    lam = lambda_min_h(layout_of(tr).scenario)
    rate = decay_rate(tr.t, e["pattern_m"], 2.0, 15.0)
    assert abs(rate - 2.0 * lam) <= 0.03 * 2.0 * lam, rate
    assert within(settling_time(tr.t, e["pattern_m"], 0.02), SPEC_A2["pattern"], 0.10)
    assert within(settling_time(tr.t, e["centroid_m"], 0.01), SPEC_A2["centroid"], 0.10)


def test_law_3b_pure_sign_reaches_the_pattern_in_seconds(run_scenario) -> None:  # type: ignore[no-untyped-def]
    """3.B at dt = 1 ms: below 2 cm at 3.6 s as the spec's table says.

    The co-simulation holds each command over a tick; with the pure sign that leaves a
    chattering residual of order beta*dt*lambda_max/lambda_min (the spec's reference
    evaluates the law inside the RK4 stages, which hides it). The residual halves with dt.
    """
    _, tr1 = run_scenario("ch3_sign", ["time.duration_s=8"])
    _, tr2 = run_scenario("ch3_sign", ["time.duration_s=8", "time.dt_s=0.0005"])
    e1, e2 = consensus_errors(tr1), consensus_errors(tr2)
    first1 = tr1.t[np.argmax(e1["pattern_m"] < 0.02)]
    assert within(first1, 3.6, 0.10), first1
    first_c = tr2.t[np.argmax(e2["centroid_m"] < 0.01)]
    assert within(first_c, 3.6, 0.10), first_c
    res1 = e1["pattern_m"][tr1.t > 5].max()
    res2 = e2["pattern_m"][tr2.t > 5].max()
    bound = 1.5 * 1e-3 * 6.136 / 0.268  # beta dt lambda_max / lambda_min
    assert res1 < bound
    assert res2 < 0.65 * res1  # O(dt)
    assert e2["heading_rad"][tr2.t > 5].max() < 0.03  # theta within about 0.02 rad
    assert np.abs(tr2.state[tr2.t > 5, :, 4]).max() > 1.0  # the sign term chatters in w


def test_same_seed_same_trace_bit_for_bit(run_scenario) -> None:  # type: ignore[no-untyped-def]
    r1, a = run_scenario("ch3_consensus", ["time.duration_s=10"], fresh=True)
    r2, b = run_scenario("ch3_consensus", ["time.duration_s=10"], fresh=True)
    assert a.state.tobytes() == b.state.tobytes()
    assert a.command.tobytes() == b.command.tobytes()
    assert a.reference is not None and b.reference is not None
    assert a.reference.tobytes() == b.reference.tobytes()
    for k in a.telemetry:
        assert a.telemetry[k].tobytes() == b.telemetry[k].tobytes()
    assert (r1.run_dir / "trace.msgpack").read_bytes() == (
        r2.run_dir / "trace.msgpack"
    ).read_bytes()


def test_summary_reports_the_same_numbers(run_scenario) -> None:  # type: ignore[no-untyped-def]
    _, tr = run_scenario("ch3_consensus", ["time.duration_s=25"])
    s = summarize(tr)
    assert s.complete and s.ticks == 2501 and s.errors is not None
    assert within(s.errors.settling_s["pattern_m"], 18.4, 0.1)
    assert s.to_dict()["settling_s"]["pattern_m<0.02"] == s.errors.settling_s["pattern_m"]
    assert s.peak_abs_v_mps == pytest.approx(17.0, abs=0.5)  # the spec's warning: up to 17 m/s


def test_the_summary_fits_the_decay_where_it_is_exponential(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A slow graph (a path of six pinned at one end): the fitted decay rate is alpha *
    lambda_min(L + B) within 1 % (a fixed 2-15 s window gave 0.0518 for 0.0581), and the summary
    says over which window it was fitted; chapter 3 within 2 %."""
    from formation import run_inprocess, summarize
    from plant import Trace
    from scenarios import load_scenario

    path = [
        'graph.edges=[["r1","r2"],["r2","r3"],["r3","r4"],["r4","r5"],["r5","r6"]]',
        'graph.pinned=["r1"]',
        "time.duration_s=150",
    ]
    for sets, bound in ((path, 0.01), (["time.duration_s=60"], 0.02)):
        r = run_inprocess(load_scenario("ch3_consensus", sets), tmp_path / str(len(sets)))
        e = summarize(Trace.load(r.run_dir)).errors
        assert e is not None and e.alpha_lambda_min_h is not None
        t0, t1 = e.decay_window_s
        assert 0 < t0 < t1 <= 150
        assert abs(e.decay_rate / e.alpha_lambda_min_h - 1) < bound, e.decay_rate
