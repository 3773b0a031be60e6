"""The trace: a msgpack stream written by the plant as the run goes, and its reader.

File ``trace.msgpack`` in the run directory is a sequence of msgpack maps, each followed by
its CRC-32 as a msgpack uint32 (``0xce`` and four bytes, big-endian), so that damage is found
record by record:

- ``header``: format name and version, the resolved scenario, robot ids, field names;
- ``tick``: one per tick k: time, every robot's measured state (x, y, theta, v, w) at t_k,
  the command held over [t_k, t_k+1), telemetry, and the reference state at t_k;
- ``event``: a scheduled event applied by the plant (tick, robot, what);
- ``link``: a message-level network effect (link, sending tick, delivery tick or dropped);
- ``end``: how the run ended (``ok`` or ``aborted`` with the reason).

The writer flushes every ``flush_every`` ticks (10) and on every other record, so a killed
process loses at most the last few ticks. The reader keeps every record whose checksum holds,
leaves out and names (by byte offset and neighbouring ticks) every one that does not, and says
exactly what a cut file lost. Version 1 files (no checksums) still read.
Read it with ``Trace.load(run_dir)``.
"""

from plant.trace.format import (
    FORMAT,
    HEADER_COPY,
    READS,
    REFERENCE_FIELDS,
    STATE_FIELDS,
    TRACE_FILE,
    VERSION,
)
from plant.trace.reader import Records, TraceTail, collector_paused, read_records
from plant.trace.table import Trace
from plant.trace.writer import TraceWriter

__all__ = [
    "FORMAT",
    "HEADER_COPY",
    "READS",
    "REFERENCE_FIELDS",
    "STATE_FIELDS",
    "TRACE_FILE",
    "VERSION",
    "Records",
    "Trace",
    "TraceTail",
    "TraceWriter",
    "collector_paused",
    "read_records",
]
