"""The figures of a run, drawn from its trace (``formation report`` writes them).

Chapter-3-style runs (a reference and a pattern) get:
- fig3_4_trajectories.png: robot paths with formation snapshots, the reference path (black)
  and the followers' centroid path (blue);
- fig3_5_x.png, fig3_6_y.png: x0 (y0) against the centroid, and the error;
- fig3_7_headings.png: w_i - w0 and theta_i - theta0;
- errors.png: pattern and centroid errors (m) above the heading error (rad), on log scales.
Chapter-2-style runs (leader-follower telemetry) get:
- fig2_3_7_trajectories.png: the paths (the leader's thick), formation snapshots (Figs. 2.3, 2.7);
- fig2_4_11_tracking_errors.png: e_x, e_y, e_theta, ||p^d - p|| of each follower (Figs. 2.4, 2.11);
- fig2_5_10_velocities.png: v and w of every robot (Figs. 2.5, 2.10);
- fig2_6_9_reference_turn_rate.png: w^d_j against the leader's w, and w^d_j - w_L (Figs. 2.6, 2.9).
Every run gets velocities.png (v and w of every robot). With several runs, ``compare_*.png``
put them side by side (one column per run).

Each robot's lines are drawn by ``formation.observe.lines``: a named line each for a few robots,
one bundle with the median and extremes for many.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from formation.observe.layout import layout_of
from formation.observe.lines import legend, marker_size, paths, robot_lines, snapshot_edges
from formation.observe.metrics import consensus_errors, offsets
from plant import Trace


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _mark_time(ax: Any, t: float, at: Any) -> None:
    """Label a formation snapshot with its time, next to the point ``at``."""
    ax.annotate(f"{t:.0f} s", at, textcoords="offset points", xytext=(4, 6), fontsize=8)


def _plane(ax: Any) -> None:
    """Axes of the world plane: equal scales, metres."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _snapshot_ticks(n: int, count: int = 5) -> list[int]:
    if n <= 1:
        return [0]
    return sorted({int(round(i * (n - 1) / (count - 1))) for i in range(count)})


def figures_consensus(trace: Trace, out: Path, label: str = "") -> list[Path]:
    plt = _plt()
    errs = consensus_errors(trace)
    t = trace.t
    h = trace.state[:, :, :2]
    ref = trace.reference
    assert ref is not None
    written: list[Path] = []
    edges = layout_of(trace).scenario.graph.edges
    idx = {rid: j for j, rid in enumerate(trace.robots)}

    n = len(trace.robots)
    fig, ax = plt.subplots(figsize=(9, 6))
    paths(ax, h, trace.robots)
    ax.plot(ref[:, 0], ref[:, 1], "k-", lw=1.6, label="reference r0")
    c = h.mean(axis=1)
    ax.plot(c[:, 0], c[:, 1], "b--", lw=1.2, label="centroid")
    for i in _snapshot_ticks(len(t)):
        snapshot_edges(ax, [(h[i, idx[u]], h[i, idx[v]]) for u, v in edges])
        ax.plot(h[i, :, 0], h[i, :, 1], "o", ms=marker_size(n, 4), color="C3")
        ax.plot(ref[i, 0], ref[i, 1], "k*", ms=8)
        _mark_time(ax, t[i], (ref[i, 0], ref[i, 1]))
    _plane(ax)
    ax.set_title(f"{label}trajectories, formation snapshots, reference and centroid (Fig. 3.4)")
    legend(ax, n, ncol=2)
    written.append(_save(fig, out / "fig3_4_trajectories.png"))

    for axis, name, fig_no in ((0, "x", "3.5"), (1, "y", "3.6")):
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        a1.plot(t, ref[:, axis], "k-", label=f"{name}0 (reference)")
        a1.plot(t, c[:, axis], "b--", label=f"centroid {name}")
        a1.set_ylabel(f"{name} [m]")
        a1.legend(fontsize=8)
        a1.set_title(f"{label}{name}0 against the followers' centroid (Fig. {fig_no})")
        a2.plot(t, errs["centroid_xy_m"][:, axis], "r-")
        a2.set_ylabel(f"centroid {name} - {name}0 [m]")
        a2.set_xlabel("t [s]")
        a2.axhline(0, color="0.5", lw=0.5)
        written.append(_save(fig, out / f"fig{fig_no.replace('.', '_')}_{name}.png"))

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    robot_lines(a1, t, errs["turn_rate_each_radps"], trace.robots)
    robot_lines(a2, t, errs["heading_each_rad"], trace.robots)
    a1.set_ylabel("w_i - w0 [rad/s]")
    lim = np.nanpercentile(np.abs(errs["turn_rate_each_radps"]), 99) * 1.2 or 1.0
    a1.set_ylim(-lim, lim)
    a2.set_ylabel("theta_i - theta0 [rad]")
    a2.set_xlabel("t [s]")
    legend(a1, n)
    a1.set_title(f"{label}turn-rate and heading errors (Fig. 3.7)")
    written.append(_save(fig, out / "fig3_7_headings.png"))

    # lengths and angles on axes of their own, each named in words with its unit
    fig, (am, ar) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    am.semilogy(t, np.maximum(errs["pattern_m"], 1e-12), color="C0", label="pattern error")
    am.semilogy(t, np.maximum(errs["centroid_m"], 1e-12), color="C1", label="centroid error")
    am.set_ylabel("error [m]")
    ar.semilogy(t, np.maximum(errs["heading_rad"], 1e-12), color="C2", label="heading error")
    ar.set_ylabel("error [rad]")
    ar.set_xlabel("t [s]")
    for a in (am, ar):
        a.grid(True, which="both", lw=0.3)
        a.legend(fontsize=8)
    am.set_title(f"{label}formation errors")
    written.append(_save(fig, out / "errors.png"))
    return written


def followers(trace: Trace) -> list[int]:
    """The columns of the robots that follow a leader (their telemetry has ``e_norm``)."""
    e = trace.telemetry.get("e_norm")
    if e is None:
        return []
    return [j for j in range(len(trace.robots)) if not np.all(np.isnan(e[:, j]))]


def _leader_column(trace: Trace) -> int:
    scenario = layout_of(trace).scenario
    for j, rid in enumerate(trace.robots):
        if "leader" not in scenario.robot(rid).controller.params:
            return j
    return 0


def _leaders(trace: Trace) -> dict[int, int]:
    scenario = layout_of(trace).scenario
    out = {}
    for j, rid in enumerate(trace.robots):
        ld = scenario.robot(rid).controller.params.get("leader")
        if ld in trace.robots:
            out[j] = trace.robots.index(ld)
    return out


def _draw_tracking_errors(axes: Any, trace: Trace, label: str) -> None:
    t, tel = trace.t, trace.telemetry
    fol = followers(trace)
    names = [trace.robots[j] for j in fol]
    for ax, name in zip(axes[:3], ("e_x", "e_y", "e_theta")):
        robot_lines(ax, t, tel[name][:, fol], names)
    robot_lines(axes[3], t, tel["e_norm"][:, fol], names, log_floor=1e-9)
    for ax, name in zip(axes, ("x_je [m]", "y_je [m]", "theta_je [rad]", "||p^d - p|| [m]")):
        ax.set_ylabel(name)
        ax.grid(True, lw=0.3)
    axes[0].set_title(f"{label}tracking errors")
    legend(axes[0], len(fol), ncol=4)
    axes[-1].set_xlabel("t [s]")


def _draw_velocities(axes: Any, trace: Trace, label: str) -> None:
    robot_lines(axes[0], trace.t, trace.command[:, :, 0], trace.robots)
    robot_lines(axes[1], trace.t, trace.command[:, :, 1], trace.robots)
    axes[0].set_ylabel("v [m/s]")
    axes[1].set_ylabel("w [rad/s]")
    axes[1].set_xlabel("t [s]")
    axes[0].set_title(f"{label}commanded velocities")
    legend(axes[0], len(trace.robots))


def figures_leader_follower(trace: Trace, out: Path, label: str = "") -> list[Path]:
    plt = _plt()
    written = []
    t = trace.t
    lead = _leader_column(trace)
    fol = followers(trace)
    links = _leaders(trace)

    n = len(trace.robots)
    fig, ax = plt.subplots(figsize=(9, 6))
    paths(ax, trace.state[:, :, :2], trace.robots, wide=lead, lw=0.9)
    for i in _snapshot_ticks(len(t), 6):
        pairs = [(trace.state[i, i_lead, :2], trace.state[i, j, :2]) for j, i_lead in links.items()]
        snapshot_edges(ax, pairs, color="0.55", lw=0.7)
        ax.plot(trace.state[i, :, 0], trace.state[i, :, 1], "o", ms=marker_size(n, 3.5), color="C3")
        _mark_time(ax, t[i], trace.state[i, lead, :2])
    _plane(ax)
    legend(ax, n, ncol=1, fontsize=8)
    ax.set_title(f"{label}trajectories and formation snapshots (Figs. 2.3, 2.7)")
    written.append(_save(fig, out / "fig2_3_7_trajectories.png"))

    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    _draw_tracking_errors(axes, trace, label)
    written.append(_save(fig, out / "fig2_4_11_tracking_errors.png"))

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    _draw_velocities(axes, trace, label)
    written.append(_save(fig, out / "fig2_5_10_velocities.png"))

    if "w_d" in trace.telemetry:
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        wl = trace.state[:, lead, 4]
        a1.plot(t, wl, "k-", lw=1.6, label=f"w of leader {trace.robots[lead]}")
        w_d = trace.telemetry["w_d"][:, fol]
        robot_lines(a1, t, w_d, [f"w^d {trace.robots[j]}" for j in fol])
        robot_lines(a2, t, w_d - wl[:, None], [trace.robots[j] for j in fol])
        a1.set_ylabel("rad/s")
        a2.set_ylabel("w^d_j - w_L [rad/s]")
        a2.set_xlabel("t [s]")
        legend(a1, len(fol))
        a1.set_title(f"{label}reference turn rates of the followers (Figs. 2.6, 2.9)")
        written.append(_save(fig, out / "fig2_6_9_reference_turn_rate.png"))
    return written


def compare_figures(traces: Sequence[Trace], labels: Sequence[str], out: Path) -> list[Path]:
    """Side-by-side figures of several runs (one column each)."""
    plt = _plt()
    written = []
    n = len(traces)
    if all(followers(tr) for tr in traces):
        fig, axes = plt.subplots(4, n, figsize=(5 * n, 9), sharex=True, squeeze=False)
        for c, (tr, lab) in enumerate(zip(traces, labels)):
            _draw_tracking_errors(axes[:, c], tr, f"{lab}: ")
        written.append(_save(fig, out / "compare_tracking_errors.png"))
    fig, axes = plt.subplots(2, n, figsize=(5 * n, 6), sharex=True, squeeze=False)
    for c, (tr, lab) in enumerate(zip(traces, labels)):
        _draw_velocities(axes[:, c], tr, f"{lab}: ")
    written.append(_save(fig, out / "compare_velocities.png"))
    if all(tr.reference is not None and offsets(tr) is not None for tr in traces):
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for tr, lab in zip(traces, labels):
            ax.semilogy(tr.t, np.maximum(consensus_errors(tr)["pattern_m"], 1e-12), label=lab)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("pattern error [m]")
        ax.grid(True, which="both", lw=0.3)
        ax.legend(fontsize=8)
        written.append(_save(fig, out / "compare_pattern_error.png"))
    return written


def figures_torque(trace: Trace, out: Path, label: str = "") -> list[Path]:
    """Velocity errors (Figs. 4.4-4.5, 5.5-5.6, 5.11-5.12), torques and the estimates."""
    plt = _plt()
    t = trace.t
    tel = trace.telemetry
    written = []
    n = len(trace.robots)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    robot_lines(a1, t, tel["ut_w"], trace.robots)
    robot_lines(a2, t, tel["ut_v"], trace.robots)
    a1.set_ylabel("u~_w [rad/s]")
    a2.set_ylabel("u~_v [m/s]")
    a2.set_xlabel("t [s]")
    legend(a1, n)
    a1.set_title(f"{label}velocity tracking errors (Figs. 4.4-4.5, 5.5-5.6, 5.11-5.12)")
    written.append(_save(fig, out / "fig4_4_5_velocity_errors.png"))
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    robot_lines(axes[0], t, trace.command[:, :, 0], trace.robots)
    robot_lines(axes[1], t, trace.command[:, :, 1], trace.robots)
    axes[0].set_ylabel("tau_R [N m]")
    axes[1].set_ylabel("tau_L [N m]")
    axes[1].set_xlabel("t [s]")
    legend(axes[0], n)
    axes[0].set_title(f"{label}wheel torques")
    written.append(_save(fig, out / "torques.png"))
    names = [
        n
        for n in (
            "m_hat",
            "I0_hat",
            "md_hat",
            "fv_v_hat",
            "fv_w_hat",
            "fc_v_hat",
            "fc_w_hat",
            "W_norm",
        )
        if n in tel
    ]
    if names:
        fig, axes = plt.subplots(
            len(names), 1, figsize=(8, 1.8 * len(names) + 1), sharex=True, squeeze=False
        )
        for ax, name in zip(axes[:, 0], names):
            robot_lines(ax, t, tel[name], trace.robots)
            ax.set_ylabel(name)
        axes[-1, 0].set_xlabel("t [s]")
        axes[0, 0].set_title(f"{label}parameter estimates / NN weight norm")
        written.append(_save(fig, out / "estimates.png"))
    return written


def figure_velocities(trace: Trace, out: Path, label: str = "") -> Path:
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    robot_lines(a1, trace.t, trace.state[:, :, 3], trace.robots)
    robot_lines(a2, trace.t, trace.state[:, :, 4], trace.robots)
    a1.set_ylabel("v [m/s]")
    a2.set_ylabel("w [rad/s]")
    a2.set_xlabel("t [s]")
    legend(a1, len(trace.robots))
    a1.set_title(f"{label}linear and angular velocities")
    return _save(fig, out / "velocities.png")


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path
