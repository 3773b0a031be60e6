"""Export a trace as a flat table: CSV, or Parquet for pandas/polars users.

One row per tick and robot, then one with robot = ``reference``; columns
``tick,t,robot,x,y,theta,v,w`` (SI units, world frame, theta in radians, continuous) then
the command ``u1,u2`` ((v, w) or (tau_R, tau_L), per the model) and the telemetry.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

from plant.trace import Trace
from primitives.errors import MissingExtra

ROWS_A_CHUNK = 65536  # rows made text at a time (a long trace's are not all held as text)


def export_csv(trace: Trace, path: Path) -> int:
    """The long table as CSV: floats as Python writes them (exact), NaN as an empty cell."""
    cols = trace.to_columns()
    names = list(cols)
    rows = len(cols["tick"]) if cols else 0
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(names)
        for start in range(0, rows, ROWS_A_CHUNK):
            cells = [_cells(cols[k][start : start + ROWS_A_CHUNK]) for k in names]
            writer.writerows(zip(*cells))
    return rows


def _cells(values: Any) -> list[Any]:
    """A column's values as CSV cells: a float as its repr, NaN as nothing, others as they are."""
    if values.dtype.kind == "f":
        return ["" if math.isnan(v) else repr(v) for v in values.tolist()]
    return list(values.tolist())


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
