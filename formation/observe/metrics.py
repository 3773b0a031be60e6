"""Metrics of a run, computed from its trace only (never from process memory).

Definitions (docs/controllers.md §3.5; front points h_i, pattern offsets p_i, reference r0):
- pattern error   e_p(t) = max_i || h_i - p_i - r0 ||
- centroid error  e_c(t) = || mean_i h_i - r0 ||
- heading error   e_th(t) = max_i |wrap(theta_i - theta0)|
- turn-rate error e_w(t) = max_i |w_i - w0|
- settling time of e below a threshold: the first time after which e stays below it.
- decay rate: minus the slope of log e_p(t), least squares over the window where it decays
  exponentially (``exponential_window``: past the start's transient, above the final floor).

Leader-follower runs (ch. 2) use each follower's telemetry ``e_norm`` = ||p^d_j - p_j||.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation.observe.layout import layout_of
from formation.observe.summary import ERRORS, FOLLOWER, RECOVERY, VELOCITY, ErrorSummary, Summary
from plant.trace import Trace
from scenarios import Scenario
from scenarios import graph as graphs

FloatArray = NDArray[np.float64]


def wrap(a: FloatArray) -> FloatArray:
    """Wrap angles to (-pi, pi] elementwise."""
    w = np.mod(a + np.pi, 2 * np.pi)
    w = np.where(w <= 0.0, w + 2 * np.pi, w)
    return np.asarray(w - np.pi, dtype=np.float64)


def offsets(trace: Trace) -> FloatArray | None:
    """The pattern's offsets of the trace's robots (rows, in its order); None unless each
    has one."""
    offs = layout_of(trace).offsets
    return None if offs is None else np.asarray(offs, dtype=np.float64)


def settling_time(t: FloatArray, e: FloatArray, threshold: float) -> float:
    """First time after which ``e`` stays below ``threshold``; NaN if it never does."""
    above = np.nonzero(~(e < threshold))[0]
    if len(above) == 0:
        return float(t[0]) if len(t) else math.nan
    i = above[-1] + 1
    return float(t[i]) if i < len(t) else math.nan


def exponential_window(t: FloatArray, e: FloatArray) -> tuple[float, float]:
    """Where ``e`` decays exponentially: from when it has fallen to a tenth of its peak (the
    start's transient, saturations included, is over) to when it comes within ten times of the
    floor it ends on (the median of its last tenth), or the end. NaN, NaN where there is no
    such stretch (an error that does not decay a decade)."""
    if len(t) < 3 or not np.all(np.isfinite(e)):
        return math.nan, math.nan
    peak = int(np.argmax(e))
    floor = float(np.median(e[int(0.9 * len(e)) :]))
    after = e[peak:]
    below = np.nonzero(after <= 0.1 * e[peak])[0]
    if len(below) == 0:
        return math.nan, math.nan
    i0 = peak + int(below[0])
    near = np.nonzero(e[i0:] <= 10.0 * floor)[0]
    i1 = i0 + int(near[0]) if len(near) else len(e) - 1
    if i1 - i0 < 2:
        return math.nan, math.nan
    return float(t[i0]), float(t[i1])


def decay_rate(t: FloatArray, e: FloatArray, t0: float = 2.0, t1: float = 15.0) -> float:
    m = (t >= t0) & (t <= t1) & (e > 0)
    if m.sum() < 2:
        return math.nan
    slope = np.polyfit(t[m], np.log(e[m]), 1)[0]
    return float(-slope)


def consensus_errors(trace: Trace) -> dict[str, FloatArray]:
    """The error signals of a run with a reference and a pattern (ch. 3-5)."""
    p = offsets(trace)
    ref = trace.reference
    if p is None or ref is None:
        raise ValueError("this run has no reference or no formation pattern")
    h = trace.state[:, :, :2]
    r0 = ref[:, None, :2]
    pattern = np.linalg.norm(h - p[None] - r0, axis=2)
    centroid = np.linalg.norm(h.mean(axis=1) - ref[:, :2], axis=1)
    dth = wrap(trace.state[:, :, 2] - ref[:, None, 2])
    dw = trace.state[:, :, 4] - ref[:, None, 4]
    return {
        "pattern_m": pattern.max(axis=1),
        "pattern_each_m": pattern,
        "centroid_m": centroid,
        "centroid_xy_m": h.mean(axis=1) - ref[:, :2],
        "heading_rad": np.abs(dth).max(axis=1),
        "heading_each_rad": dth,
        "turn_rate_radps": np.abs(dw).max(axis=1),
        "turn_rate_each_radps": dw,
    }


def lambda_min_h(scenario: Scenario) -> float:
    """lambda_min(L + B) of the scenario's graph with its pinned robots; NaN with none pinned."""
    if not scenario.graph.pinned:
        return math.nan
    return graphs.lambda_min_h(list(scenario.ids), scenario.graph.edges, scenario.graph.pinned)


def velocity_error(trace: Trace) -> FloatArray:
    """Velocity tracking error (ch. 4-5): max over robots of ||u~||_inf = max(|u~_v|, |u~_w|)."""
    tel = trace.telemetry
    return np.asarray(
        np.nanmax(np.maximum(np.abs(tel["ut_v"]), np.abs(tel["ut_w"])), axis=1), dtype=np.float64
    )


def disagreement(trace: Trace) -> FloatArray:
    """max_i ||(h_i - p_i) - mean_j (h_j - p_j)||: zero at consensus (on the pattern if any)."""
    p = offsets(trace)
    xi = trace.state[:, :, :2] - (p[None] if p is not None else 0.0)
    return np.asarray(
        np.linalg.norm(xi - xi.mean(axis=1, keepdims=True), axis=2).max(axis=1), dtype=np.float64
    )


def follower_summary(trace: Trace) -> dict[str, Any]:
    """Per follower: settling of ||p^d - p|| below FOLLOWER's bound, final and late errors;
    after the first event, its recovery below RECOVERY's."""
    threshold_m = FOLLOWER.below
    t = trace.t
    e = trace.telemetry["e_norm"]
    late = t >= 0.75 * t[-1]
    events = sorted({float(ev["k"]) * (t[1] - t[0]) for ev in trace.events}) if len(t) > 1 else []
    first_event = events[0] if events else math.inf
    out = {}
    for j, rid in enumerate(trace.robots):
        col = e[:, j]
        if np.all(np.isnan(col)):
            continue
        before = t < first_event
        out[rid] = {
            FOLLOWER.key: settling_time(t[before], col[before], threshold_m),
            "final_m": float(col[-1]),
            "max_last_quarter_m": float(np.nanmax(col[late])),
            "initial_command": [float(x) for x in trace.command[0, j]],
            "peak_abs_w_radps": float(np.abs(trace.command[:, j, 1]).max()),
        }
        if math.isfinite(first_event):
            after = t >= first_event
            out[rid][RECOVERY.key] = (
                settling_time(t[after], col[after], RECOVERY.below) - first_event
            )
    return out


def message_ages(trace: Trace) -> dict[str, dict[str, float]]:
    """Free-running runs: how old (in ticks) the inputs were when used, p50/p99/max: the
    command the plant applied, the neighbours' states and the reference the controllers used."""
    groups = {
        "command": [a for k, a in trace.telemetry.items() if k == "cmd_age_ticks"],
        "neighbours": [
            a for k, a in trace.telemetry.items() if k.startswith("age_") and k != "age_reference"
        ],
        "reference": [a for k, a in trace.telemetry.items() if k == "age_reference"],
    }
    out = {}
    for name, cols in groups.items():
        flat = np.concatenate([c.ravel() for c in cols]) if cols else np.zeros(0)
        flat = flat[~np.isnan(flat)]
        if len(flat):
            out[name] = {
                "p50": float(np.percentile(flat, 50)),
                "p99": float(np.percentile(flat, 99)),
                "max": float(flat.max()),
            }
    return out


def summarize(trace: Trace) -> Summary:
    """The summary of a run: errors, settling times, decay rate, peak velocities."""
    t = trace.t
    n = len(t)
    errors = None
    try:
        errs = consensus_errors(trace)
    except ValueError:
        errs = None
    if errs is not None:
        errors = _error_summary(trace, t, errs)
    return Summary(
        scenario=layout_of(trace).scenario.name,
        complete=trace.complete,
        ticks=n,
        duration_s=float(t[-1]) if n else 0.0,
        peak_abs_v_mps=float(np.abs(trace.state[:, :, 3]).max()) if n else math.nan,
        peak_abs_w_radps=float(np.abs(trace.state[:, :, 4]).max()) if n else math.nan,
        peak_abs_command=[float(x) for x in np.abs(trace.command).max(axis=(0, 1))] if n else [],
        trace_note=trace.note or None,
        message_age_ticks=message_ages(trace) if "cmd_age_ticks" in trace.telemetry else None,
        aborted=trace.end.get("reason")
        if trace.end is not None and trace.end.get("status") != "ok"
        else None,
        followers=follower_summary(trace) if "e_norm" in trace.telemetry else None,
        velocity_error=_velocity_summary(trace) if "ut_v" in trace.telemetry and n > 1 else None,
        disagreement=_disagreement_summary(trace) if trace.reference is None and n > 1 else None,
        errors=errors,
    )


def _velocity_summary(trace: Trace) -> dict[str, float]:
    t = trace.t
    ut = velocity_error(trace)
    late = t >= 2.0 / 3.0 * t[-1]
    return {
        "initial": float(ut[0]),
        VELOCITY.key: settling_time(t, ut, VELOCITY.below),
        "max_abs_ut_v_last_third": float(np.nanmax(np.abs(trace.telemetry["ut_v"][late]))),
        "max_abs_ut_w_last_third": float(np.nanmax(np.abs(trace.telemetry["ut_w"][late]))),
        "peak_abs_torque_nm": float(np.abs(trace.command).max()),
    }


def _disagreement_summary(trace: Trace) -> dict[str, float]:
    t = trace.t
    dis = disagreement(trace)
    return {
        "initial": float(dis[0]),
        "final": float(dis[-1]),
        "decay_rate": decay_rate(t, dis, 0.1 * t[-1], 0.9 * t[-1]),
    }


def _error_summary(trace: Trace, t: FloatArray, errs: dict[str, FloatArray]) -> ErrorSummary:
    scenario = layout_of(trace).scenario
    late = t >= 0.75 * t[-1]
    lam = lambda_min_h(scenario)
    t0, t1 = exponential_window(t, errs["pattern_m"])
    alpha = scenario.robots[0].controller.params.get("alpha")
    return ErrorSummary(
        initial={th.error: float(errs[th.error][0]) for th in ERRORS},
        final={th.error: float(errs[th.error][-1]) for th in ERRORS},
        max_last_quarter={th.error: float(errs[th.error][late].max()) for th in ERRORS},
        settling_s={th.error: settling_time(t, errs[th.error], th.below) for th in ERRORS},
        lambda_min_h=lam,
        decay_window_s=(t0, t1),
        decay_rate=decay_rate(t, errs["pattern_m"], t0, t1) if math.isfinite(t0) else math.nan,
        alpha_lambda_min_h=float(alpha) * lam if alpha is not None and math.isfinite(lam) else None,
    )
