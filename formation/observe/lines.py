"""The robots' lines in a figure: up to ``MANY_ROBOTS`` robots, a line each and a name in the
legend; a larger formation's, one faint bundle with their median and extremes (a legend of a
thousand names would cover the plot), its lines at most ``BUNDLE_POINTS`` points each and,
past ``BUNDLE_LINES`` robots, that many of them, evenly chosen (median and extremes are of
all)."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any, Final

import numpy as np

from scenarios.checker import MANY_ROBOTS

BUNDLE_POINTS: Final = 2000  # a bundle's lines, drawn at most this many points each
BUNDLE_LINES: Final = 1000  # and at most this many of them (evenly chosen: it looks the same)


def robot_lines(
    ax: Any, t: Any, ys: Any, names: Sequence[str], lw: float = 0.8, log_floor: float | None = None
) -> None:
    """Each robot's ``ys[:, j]`` against ``t`` (on a log scale above ``log_floor`` if given): a
    line each, named, for up to ``MANY_ROBOTS``; for more, a faint bundle of them all, their
    median and, dotted, the lowest and highest at each tick."""
    ys = np.asarray(ys, dtype=float)
    if log_floor is not None:
        ys = np.maximum(ys, log_floor)
        ax.set_yscale("log")
    n = ys.shape[1]
    if n <= MANY_ROBOTS:
        for j, name in enumerate(names):
            ax.plot(t, ys[:, j], lw=lw, label=name)
        return
    tt = np.broadcast_to(np.asarray(t, dtype=float)[:, None], ys.shape)
    bundle(ax, np.stack([tt, ys], axis=-1).transpose(1, 0, 2), f"each of {n} robots")
    with warnings.catch_warnings():  # ("All-NaN slice": a tick where no robot has the value)
        warnings.simplefilter("ignore", RuntimeWarning)
        median, low, high = (f(ys, axis=1) for f in (np.nanmedian, np.nanmin, np.nanmax))
    ax.plot(t, median, color="C1", lw=1.4, label="median")
    ax.plot(t, low, color="C0", lw=0.7, ls=":", label="lowest and highest")
    ax.plot(t, high, color="C0", lw=0.7, ls=":")


def bundle(ax: Any, lines: Any, label: str) -> None:
    """Many lines (an array of shape lines x points x 2) as one faint collection, of at most
    ``BUNDLE_LINES`` of them and ``BUNDLE_POINTS`` points each."""
    from matplotlib.collections import LineCollection

    lines = lines[:, :: max(1, lines.shape[1] // BUNDLE_POINTS)]
    if len(lines) > BUNDLE_LINES:
        lines = lines[np.linspace(0, len(lines) - 1, BUNDLE_LINES).round().astype(int)]
        label = f"{label} ({BUNDLE_LINES} of them drawn)"
    n = len(lines)
    alpha = min(0.35, max(0.03, 12.0 / n))
    ax.add_collection(LineCollection(lines, colors="C0", linewidths=0.5, alpha=alpha, label=label))
    ax.autoscale_view()


def paths(ax: Any, xy: Any, names: Sequence[str], wide: int | None = None, lw: float = 0.8) -> None:
    """Each robot's path (``xy``: ticks x robots x 2), robot ``wide``'s thicker: a line each,
    named, for up to ``MANY_ROBOTS``; for more, a faint bundle (and ``wide``'s named)."""
    n = xy.shape[1]
    if n <= MANY_ROBOTS:
        for j, name in enumerate(names):
            ax.plot(xy[:, j, 0], xy[:, j, 1], lw=2.0 if j == wide else lw, label=name)
        return
    bundle(ax, np.asarray(xy[:, :, :2], dtype=float).transpose(1, 0, 2), f"paths of {n} robots")
    if wide is not None:
        ax.plot(xy[:, wide, 0], xy[:, wide, 1], lw=2.0, color="C2", label=names[wide])


def legend(ax: Any, n: int, ncol: int = 3, fontsize: int = 7) -> None:
    """The legend of a figure of ``n`` robots' lines (one column where they are a bundle, whose
    entry is drawn opaque: a faint line would not show in it, in the upper right corner)."""
    few = n <= MANY_ROBOTS  # (many: a fixed corner; "best" would search all their points)
    legend = ax.legend(fontsize=fontsize, ncol=ncol if few else 1, loc="best" if few else 1)
    if n > MANY_ROBOTS:
        for handle in legend.legend_handles:
            if handle is not None:
                handle.set_alpha(1.0)


def snapshot_edges(ax: Any, segments: list[Any], color: str = "0.6", lw: float = 0.6) -> None:
    """A snapshot's edges (pairs of points), as one collection (thousands of them stay quick)."""
    from matplotlib.collections import LineCollection

    if segments:
        ax.add_collection(LineCollection(segments, colors=color, linewidths=lw))


def marker_size(n: int, size: float) -> float:
    """A snapshot's marker size: ``size`` for a few robots, small dots for many."""
    return size if n <= MANY_ROBOTS else 1.5
