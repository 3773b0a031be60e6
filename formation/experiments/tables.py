"""A sweep's tables: results.csv (a row per run) and summary.csv (per grid point: the
mean, spread and range of each metric over its seeds)."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

MAIN_METRICS = (
    "pattern_m_max_last_quarter",
    "centroid_m_max_last_quarter",
    "settling_pattern_m_s",
    "disagreement_final",
)


def summarize_points(rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """Mean and standard deviation over seeds of every metric, per grid point."""
    import numpy as np

    groups: dict[tuple[str, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(str(r[k]) for k in keys), []).append(r)
    metrics = [k for k in rows[0] if k not in (*keys, "seed", "status", "run_dir")] if rows else []
    out = []
    for gk, rs in groups.items():
        row: dict[str, Any] = dict(zip(keys, gk))
        row["runs"] = len(rs)
        row["failed"] = sum(r["status"] != "ok" for r in rs)
        for m in metrics:
            vals = np.array([float(r.get(m, math.nan)) for r in rs])
            finite = vals[np.isfinite(vals)]
            row[f"{m}_mean"] = float(finite.mean()) if len(finite) else math.nan
            row[f"{m}_std"] = (
                float(finite.std()) if len(finite) > 1 else 0.0 if len(finite) else math.nan
            )
            row[f"{m}_never"] = int(len(vals) - len(finite))
        out.append(row)
    return out


def write_tables(
    out: Path,
    rows: Sequence[dict[str, Any]],
    summary: Sequence[dict[str, Any]],
    keys: Sequence[str],
) -> None:
    for name, data in (("results.csv", rows), ("summary.csv", summary)):
        with open(out / name, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(data[0]))
            w.writeheader()
            w.writerows(data)
    shown = [m for m in MAIN_METRICS if f"{m}_mean" in summary[0]]
    lines = [
        "| " + " | ".join([*keys, "runs", *shown]) + " |",
        "|" + "---|" * (len(keys) + 1 + len(shown)),
    ]
    for r in summary:
        cells = [str(r[k]) for k in keys] + [str(r["runs"])]
        for m in shown:
            mean, std, never = r[f"{m}_mean"], r[f"{m}_std"], r[f"{m}_never"]
            cell = "never" if not math.isfinite(mean) else f"{mean:.4g} ± {std:.2g}"
            if never and math.isfinite(mean):
                cell += f" ({never} never)"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
