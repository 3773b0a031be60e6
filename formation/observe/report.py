"""Figures and summary of a run, from its trace (``formation report RUN_DIR``): the summary
(``formation.observe.metrics``) as ``summary.json`` and a table, the figures
(``formation.observe.figures``)."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from formation.files import read_manifest, write_atomic
from formation.observe.figures import (
    compare_figures,
    figure_velocities,
    figures_consensus,
    figures_leader_follower,
    figures_torque,
    followers,
)
from formation.observe.metrics import offsets, summarize
from formation.observe.summary import ERRORS, FOLLOWER, RECOVERY, VELOCITY, ErrorSummary, Summary
from plant import Trace
from primitives.errors import OutputError
from scenarios.graph import shown

SUMMARY_FILE = "summary.json"


def summary_table(summary: Summary) -> str:
    """A short plain-text table of the summary."""
    lines = [
        f"run of {summary.scenario}: {summary.ticks} ticks, {summary.duration_s:g} s"
        + ("" if summary.complete else "  (INCOMPLETE)")
    ]
    if summary.errors is not None:
        lines += _error_lines(summary.errors)
    for rid, f in (summary.followers or {}).items():
        lines.append(_follower_line(rid, f))
    ve = summary.velocity_error
    if ve:
        s = ve[VELOCITY.key]
        lines.append(
            f"  velocity error |u~|_inf: {ve['initial']:.3g} at t = 0, < {VELOCITY.shown} from "
            f"{_when(s)}; last third |u~_v| <= {ve['max_abs_ut_v_last_third']:.2g}, |u~_w| <= "
            f"{ve['max_abs_ut_w_last_third']:.2g}; peak torque {ve['peak_abs_torque_nm']:.3g} N m"
        )
    lines.append(
        f"  peak |v| = {summary.peak_abs_v_mps:.3g} m/s, peak |w| = "
        f"{summary.peak_abs_w_radps:.3g} rad/s"
    )
    for name, a in (summary.message_age_ticks or {}).items():
        lines.append(
            f"  free-running: age of {name} when used: p50 {a['p50']:g}, p99 {a['p99']:g}, max "
            f"{a['max']:g} ticks"
        )
    if summary.pacing:
        p, lag = summary.pacing, summary.pacing.get("start_lag_ms", {})
        lines.append(
            f"  paced at {p.get('realtime_factor', 0):g}x: {p.get('late_ticks', 0)} ticks started "
            f"more than {p.get('late_after_ms', 0):g} ms late; start lag p50 "
            f"{lag.get('p50', 0):.3g}, p99 {lag.get('p99', 0):.3g}, max {lag.get('max', 0):.3g} ms"
        )
    if summary.trace_note:
        lines.append(f"  note: {summary.trace_note}")
    if summary.aborted:
        lines.append(f"  aborted: {summary.aborted}")
    return "\n".join(lines)


def _when(t: float) -> str:
    return "never" if not math.isfinite(t) else f"{t:.2f} s"


def _error_lines(errors: ErrorSummary) -> list[str]:
    lines = [f"  {'error':<18}{'initial':>12}{'final':>12}{'settling':>12}"]
    for th in ERRORS:
        lines.append(
            f"  {th.error:<18}{errors.initial[th.error]:>12.4g}{errors.final[th.error]:>12.3g}"
            f"{_when(errors.settling_s[th.error]):>12}  (< {th.shown})"
        )
    rate = errors.decay_rate
    t0, t1 = errors.decay_window_s
    lam = errors.alpha_lambda_min_h
    extra = f" (alpha*lambda_min(L+B) = {shown(lam)})" if lam is not None else ""
    if math.isfinite(rate):
        lines.append(
            f"  decay rate of the pattern error, fitted over {t0:.1f}-{t1:.1f} s (where it "
            f"decays exponentially): {rate:.4f} 1/s{extra}"
        )
    else:
        lines.append(
            "  decay rate of the pattern error: none fitted (the run shows no stretch where it "
            f"decays exponentially){extra}"
        )
    return lines


def _follower_line(rid: str, f: dict[str, Any]) -> str:
    rec = f.get(RECOVERY.key)
    rx = (
        ""
        if rec is None
        else ("  recovery never" if not math.isfinite(rec) else f"  recovery {rec:.2f} s")
    )
    u0 = ", ".join(f"{x:.2f}" for x in f["initial_command"])
    return (
        f"  follower {rid:<4} ||p^d - p|| < {FOLLOWER.shown} at {_when(f[FOLLOWER.key]):>8}{rx}; "
        f"final {f['final_m']:.2g} m; initial (v, w) = ({u0}); peak |w| "
        f"{f['peak_abs_w_radps']:.2f}"
    )


def report(run_dirs: Sequence[Path], out: Path | None = None) -> tuple[list[Summary], list[Path]]:
    """Write summary.json and figures for each run (into its own directory, or ``out``)."""
    summaries = []
    written: list[Path] = []
    traces: list[Trace] = []
    where: Path | None = None  # what is being written (an OSError may not say)
    try:
        for run_dir in run_dirs:
            trace = Trace.load(run_dir)
            summary = summarize(trace)
            pacing = read_manifest(run_dir).get("timings", {}).get("pacing")
            if pacing is not None:
                summary = dataclasses.replace(summary, pacing=pacing)
            target = out / run_dir.name if (out and len(run_dirs) > 1) else (out or run_dir)
            where = target
            target.mkdir(parents=True, exist_ok=True)
            write_atomic(
                target / SUMMARY_FILE, json.dumps(summary.to_dict(), indent=2) + "\n", "the summary"
            )
            figs = where = target / "figures"
            if len(trace.t) > 0:
                if trace.reference is not None and offsets(trace) is not None:
                    written += figures_consensus(trace, figs)
                if followers(trace):
                    written += figures_leader_follower(trace, figs)
                if "ut_v" in trace.telemetry:
                    written += figures_torque(trace, figs)
                written.append(figure_velocities(trace, figs))
            summaries.append(summary)
            traces.append(trace)
        if len(run_dirs) > 1:
            name = ("compare-" + "-".join(d.name for d in run_dirs))[:120]
            where = out or run_dirs[0].parent / name
            written += compare_figures(traces, [d.name for d in run_dirs], where)
    except OSError as exc:  # a figure (matplotlib writes it) or a directory
        if isinstance(exc, OutputError):
            raise
        raise OutputError("the report's figures in", exc.filename or where, exc) from None
    return summaries, written
