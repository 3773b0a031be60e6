"""The trace file's format: its name, version and the names of its fields and files."""

from __future__ import annotations

FORMAT = "formation-trace"
VERSION = 2
READS = (1, 2)  # version 1: the same records without their checksums
TRACE_FILE = "trace.msgpack"
# the header record again, beside the trace: what a trace whose header is damaged is read with
HEADER_COPY = "trace.header"
STATE_FIELDS = ("x", "y", "theta", "v", "w")
REFERENCE_FIELDS = ("x", "y", "theta", "v", "w", "dv", "dw")
