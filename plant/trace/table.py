"""A trace loaded as arrays: states, commands, telemetry and the reference by tick and robot."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path
from typing import TYPE_CHECKING, Any

from primitives.errors import MissingExtra, TraceError

if TYPE_CHECKING:  # numpy is imported when a trace is read, not by the processes that write one
    import numpy as np
    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]

from plant.trace.format import TRACE_FILE
from plant.trace.reader import Records, collector_paused, sound_tick


@dataclass
class Trace:
    """A run's trace as arrays. Index order: [tick, robot, field].

    Attributes:
        header: the header record (``scenario`` is the resolved scenario as data).
        robots: robot ids, in column order.
        tick: int array (K+1,); t: times in s.
        state: (K+1, N, 5): x_m, y_m, theta_rad (continuous, not wrapped), v_mps, w_radps.
        command: (K+1, N, 2): the command held from each tick.
        reference: (K+1, 7) or None: x0, y0, theta0, v0, w0, dv0, dw0.
        telemetry: name -> (K+1, N), NaN where a robot did not report it.
        events, links: event records; link rows (receiver, stream, sent tick, arrival tick or -1).
        end: the end record, or None when the run did not finish (crash, kill).
        note: a message when the file was truncated or corrupt (every complete tick is kept).
    """

    header: dict[str, Any]
    robots: list[str]
    tick: NDArray[np.int64]
    t: FloatArray
    state: FloatArray
    command: FloatArray
    reference: FloatArray | None
    telemetry: dict[str, FloatArray]
    events: list[dict[str, Any]] = field(default_factory=list)
    links: list[list[Any]] = field(default_factory=list)
    end: dict[str, Any] | None = None
    note: str | None = None

    @property
    def scenario(self) -> dict[str, Any]:
        return dict(self.header.get("scenario", {}))

    @property
    def complete(self) -> bool:
        return self.end is not None and self.end.get("status") == "ok"

    def column(self, robot: str) -> int:
        return self.robots.index(robot)

    @classmethod
    def load(cls, run_dir_or_file: str | Path) -> Trace:
        """Read a trace from a run directory (or the trace file itself).

        Raises:
            TraceError: no readable header; a truncated or corrupt tail is reported in
                ``note`` and every complete tick before it is returned.
        """
        p = Path(run_dir_or_file)
        path = p / TRACE_FILE if p.is_dir() else p
        if not path.exists():
            raise TraceError(f"{path}: no trace here (is {p} a run directory?)")
        records = Records(path)
        header = records.header
        robots = list(header.get("robots", []))
        ticks = _Ticks(len(robots), _announced(header, len(records.data), len(robots)))
        damaged: list[int] = []  # their positions among the records
        events: list[dict[str, Any]] = []
        links: list[list[Any]] = []
        end: dict[str, Any] | None = None
        with collector_paused():
            for i, r in enumerate(records):
                kind = r.get("type")
                if kind == "tick":
                    if not sound_tick(r, ticks.n):
                        damaged.append(i)
                        continue
                    try:
                        ticks.add(r)
                    except (KeyError, TypeError, ValueError, OverflowError) as exc:
                        raise TraceError(f"{path}: malformed tick record: {exc}") from None
                elif kind == "event":
                    events.append(r)
                elif kind == "link":
                    links.extend(r.get("rows", []))
                elif kind == "end" and end is None:
                    end = r
        note = records.note
        if damaged:
            shown = ", ".join(map(str, damaged[:10])) + (" ..." if len(damaged) > 10 else "")
            what = f"{len(damaged)} damaged tick record(s) left out (record {shown})"
            note = f"{note}; {what}" if note else what
        k, t, state, command, reference, telemetry = ticks.arrays()
        return cls(
            header, robots, k, t, state, command, reference, telemetry, events, links, end, note
        )

    def rows(self) -> Iterator[dict[str, Any]]:
        """One dict per tick and robot (then the reference), for tables."""
        for i in range(len(self.tick)):
            for j, rid in enumerate(self.robots):
                x = self.state[i, j]
                u = self.command[i, j]
                row: dict[str, Any] = {
                    "tick": int(self.tick[i]),
                    "t": float(self.t[i]),
                    "robot": rid,
                    "x": x[0],
                    "y": x[1],
                    "theta": x[2],
                    "v": x[3],
                    "w": x[4],
                    "u1": u[0],
                    "u2": u[1],
                }
                for name, arr in self.telemetry.items():
                    row[name] = arr[i, j]
                yield row
            if self.reference is not None:
                r = self.reference[i]
                yield {
                    "tick": int(self.tick[i]),
                    "t": float(self.t[i]),
                    "robot": "reference",
                    "x": r[0],
                    "y": r[1],
                    "theta": r[2],
                    "v": r[3],
                    "w": r[4],
                    "u1": math.nan,
                    "u2": math.nan,
                    **{name: math.nan for name in self.telemetry},
                }

    def to_columns(self) -> dict[str, Any]:
        """The long table of ``rows`` (one row per tick and robot, then the reference's) as one
        numpy array per column, made at once (a formation of a thousand has millions of rows)."""
        import numpy as np

        count = len(self.state)
        names = list(self.robots)
        state, command, telemetry = self.state, self.command, dict(self.telemetry)
        if self.reference is not None:  # (its row: its pose and velocities; no command, no law)
            names.append("reference")
            state = np.concatenate([state, self.reference[:, None, :5]], axis=1)
            command = np.concatenate([command, np.full((count, 1, 2), math.nan)], axis=1)
            nan = np.full((count, 1), math.nan)
            telemetry = {k: np.concatenate([a, nan], axis=1) for k, a in telemetry.items()}
        per = len(names)
        cols: dict[str, Any] = {
            "tick": np.repeat(self.tick, per),
            "t": np.repeat(self.t, per),
            "robot": np.array(names * count, dtype=object),
        }
        flat, u = state.reshape(-1, 5), command.reshape(-1, 2)
        for j, name in enumerate(("x", "y", "theta", "v", "w")):
            cols[name] = np.ascontiguousarray(flat[:, j])
        cols["u1"], cols["u2"] = np.ascontiguousarray(u[:, 0]), np.ascontiguousarray(u[:, 1])
        for name, arr in telemetry.items():
            cols[name] = arr.reshape(-1)
        return cols

    def to_pandas(self) -> Any:
        """The long table (one row per tick and robot) as a pandas DataFrame (pandas is the
        ``pandas`` extra: ``pip install 'formation-cosim[pandas]'``)."""
        try:
            import pandas as pd  # optional; imported only when asked
        except ImportError:
            raise MissingExtra(
                "Trace.to_pandas", "pandas", "pandas", "or to_columns(), a dict of numpy arrays"
            ) from None

        return pd.DataFrame(self.to_columns())


class _Ticks:
    """A trace's tick records gathered into arrays as they are read (the records themselves are
    not kept: a long run's would take gigabytes as Python objects)."""

    def __init__(self, n: int, expected: int) -> None:
        self.n = n
        self.expected = expected  # ticks the header announces (arrays are made that long)
        self.k: list[int] = []
        self.t: list[float] = []
        self.x = _Rows((n, 5), expected)
        self.u = _Rows((n, 2), expected)
        self.ref: list[Any] = []  # (None where a tick has none: free-running, maybe tick 0)
        self.tel: dict[str, _Rows] = {}  # name -> n values a tick

    def add(self, r: dict[str, Any]) -> None:
        n = self.n
        self.k.append(r["k"])
        self.t.append(r["t"])
        self.x.append(r["x"])
        self.u.append(r["u"])
        self.ref.append(r.get("ref"))
        tel: list[dict[str, Any]] = r["tel"]
        known = self.tel
        if not set(chain.from_iterable(tel)) <= known.keys():
            for m in tel:
                for key in m:
                    if key not in known:  # (a name first seen now: NaN so far)
                        known[key] = _Rows((n,), self.expected, before=len(self.k) - 1)
        nan = math.nan
        for key, rows in known.items():
            rows.append([m.get(key, nan) for m in tel])

    def arrays(self) -> tuple[Any, Any, Any, Any, Any, dict[str, Any]]:
        import numpy as np

        count = len(self.k)
        k = np.array(self.k, dtype=np.int64)
        t = np.array(self.t, dtype=np.float64)
        reference = None
        if any(ref is not None for ref in self.ref):
            nans = [math.nan] * 7
            rows = [ref if ref is not None else nans for ref in self.ref]
            reference = np.array(rows, dtype=np.float64).reshape(count, 7)
        telemetry = {key: rows.array() for key, rows in self.tel.items()}
        return k, t, self.x.array(), self.u.array(), reference, telemetry


class _Rows:
    """Rows of one shape written into one array as they come: as long as the trace announces
    (then doubled if it runs on), so that a long run's rows are not held twice, once as rows
    and once stacked. ``before``: rows of NaN already there."""

    def __init__(self, shape: tuple[int, ...], expected: int, before: int = 0) -> None:
        import numpy as np

        self.count = before
        self.buf = np.full((max(expected, before + 1, 1), *shape), math.nan)

    def append(self, row: Any) -> None:
        import numpy as np

        if self.count == len(self.buf):
            grown = np.full((2 * len(self.buf), *self.buf.shape[1:]), math.nan)
            grown[: self.count] = self.buf
            self.buf = grown
        self.buf[self.count] = row
        self.count += 1

    def array(self) -> Any:
        return self.buf if self.count == len(self.buf) else self.buf[: self.count].copy()


def _announced(header: dict[str, Any], size: int, n: int) -> int:
    """The tick records a trace's header announces (its ticks and tick 0), no more than its
    ``size`` bytes can hold (a tick record has at least a byte for each of its robots' seven
    numbers: a damaged header claims no more memory than the file could fill)."""
    ticks = header.get("ticks")
    if type(ticks) is not int or ticks < 0:
        return 0
    return min(ticks + 1, size // (7 * max(n, 1)) + 1)
