"""Export a trace as a flat table: CSV, or Parquet for pandas/polars users.

One row per tick and robot, then one with robot = ``reference``; columns
``tick,t,robot,x,y,theta,v,w`` (SI units, world frame, theta in radians, continuous) then
the command ``u1,u2`` ((v, w) or (tau_R, tau_L), per the model) and the telemetry.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from plant.trace import Trace
from primitives.errors import MissingExtra


def export_csv(trace: Trace, path: Path) -> int:
    rows = 0
    with open(path, "w", newline="") as f:
        writer: csv.DictWriter[str] | None = None
        for row in trace.rows():
            if writer is None:
                writer = csv.DictWriter(f, fieldnames=list(row))
                writer.writeheader()
            writer.writerow(
                {
                    k: (
                        ""
                        if isinstance(v, float) and math.isnan(v)
                        else (repr(float(v)) if isinstance(v, float) else v)
                    )
                    for k, v in row.items()
                }
            )
            rows += 1
    return rows


def export_parquet(trace: Trace, path: Path) -> int:
    """The long table (one row per tick and robot) as Parquet (the ``parquet`` extra)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise MissingExtra("formation export --parquet", "pyarrow", "parquet") from None

    cols = trace.to_columns()
    table = pa.table({k: pa.array(v) for k, v in cols.items()})
    pq.write_table(table, path)
    return int(table.num_rows)
