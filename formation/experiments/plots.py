"""A sweep's figures: each metric against each swept key, labelled in words and units."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from formation.experiments.tables import MAIN_METRICS

# a swept key's words and unit, for the figures' axes (others are shown as they are written)
KEY_LABELS = {
    "network.delay": "delay (ticks)",
    "network.delay_s": "delay (s)",
    "network.loss": "loss probability",
    "network.range_m": "range (m)",
    "controller.alpha": "alpha",
    "time.dt_s": "time step (s)",
    "seed": "seed",
}
# a metric's words, from its name's parts: what it measures, where, its unit
METRIC_WORDS = {
    "pattern_m": "pattern error (m)",
    "centroid_m": "centroid error (m)",
    "heading_rad": "heading error (rad)",
    "turn_rate_radps": "turn-rate error (rad/s)",
    "peak_abs_v_mps": "peak |v| (m/s)",
    "peak_abs_w_radps": "peak |w| (rad/s)",
    "decay_rate": "decay rate of the pattern error (1/s)",
}
WHERE = {"_final": "final", "_max_last_quarter": "largest in the last quarter"}


def axis_label(key: str) -> str:
    return KEY_LABELS.get(key, key)


def metric_label(metric: str) -> str:
    """``pattern_m_max_last_quarter`` -> ``pattern error (m), largest in the last quarter``."""
    for suffix, where in WHERE.items():
        if metric.endswith(suffix) and metric[: -len(suffix)] in METRIC_WORDS:
            return f"{METRIC_WORDS[metric[: -len(suffix)]]}, {where}"
    if metric.startswith("settling_") and metric.endswith("_s"):
        what = METRIC_WORDS.get(metric[len("settling_") : -2] + "_m", metric[9:-2])
        return f"settling time of the {what.split(' (')[0]} (s)"
    return METRIC_WORDS.get(metric, metric)


def plot_sweep(
    out: Path, summary: Sequence[dict[str, Any]], grid: Sequence[tuple[str, list[str]]]
) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    written = []
    shown = [
        m
        for m in MAIN_METRICS
        if f"{m}_mean" in summary[0] and any(math.isfinite(r[f"{m}_mean"]) for r in summary)
    ]
    if len(grid) == 1:
        ((k, vs),) = grid
        x = np.arange(len(vs))
        for m in shown:
            fig, ax = plt.subplots(figsize=(7, 4))
            mean = [next(r for r in summary if r[k] == v)[f"{m}_mean"] for v in vs]
            std = [next(r for r in summary if r[k] == v)[f"{m}_std"] for v in vs]
            ax.errorbar(x, mean, yerr=std, marker="o", capsize=3)
            ax.set_xticks(x, vs)
            ax.set_xlabel(axis_label(k))
            ax.set_ylabel(metric_label(m))
            if all(v > 0 for v in mean if math.isfinite(v)):
                ax.set_yscale("log")
            ax.grid(True, lw=0.3)
            fig.tight_layout()
            p = figs / f"curve_{m}.png"
            fig.savefig(p, dpi=110)
            plt.close(fig)
            written.append(p)
    elif len(grid) >= 2:
        (k1, v1), (k2, v2) = grid[0], grid[1]
        for m in shown:
            z = np.full((len(v2), len(v1)), np.nan)
            for r in summary:
                if r[k1] in v1 and r[k2] in v2:
                    z[v2.index(r[k2]), v1.index(r[k1])] = r[f"{m}_mean"]
            fig, ax = plt.subplots(figsize=(1.2 * len(v1) + 3, 0.8 * len(v2) + 2.5))
            data = np.log10(np.where(z > 0, z, np.nan)) if np.nanmin(z) > 0 else z
            im = ax.imshow(data, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(v1)), v1)
            ax.set_yticks(range(len(v2)), v2)
            ax.set_xlabel(axis_label(k1))
            ax.set_ylabel(axis_label(k2))
            for (i, j), val in np.ndenumerate(z):
                ax.text(
                    j,
                    i,
                    "n/a" if not math.isfinite(val) else f"{val:.2g}",
                    ha="center",
                    va="center",
                    color="w",
                    fontsize=8,
                )
            fig.colorbar(im, ax=ax, label=("log10 " if data is not z else "") + metric_label(m))
            ax.set_title(f"{metric_label(m)} (mean over seeds)")
            fig.tight_layout()
            p = figs / f"heatmap_{m}.png"
            fig.savefig(p, dpi=110)
            plt.close(fig)
            written.append(p)
    return written
