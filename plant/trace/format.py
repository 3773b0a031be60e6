"""The trace file's format: its name, version and the names of its fields and files, and how
a record is framed in it."""

from __future__ import annotations

import zlib

FORMAT = "formation-trace"
VERSION = 2
READS = (1, 2)  # version 1: the same records without their checksums
TRACE_FILE = "trace.msgpack"
# the header record again, beside the trace: what a trace whose header is damaged is read with
HEADER_COPY = "trace.header"
STATE_FIELDS = ("x", "y", "theta", "v", "w")
REFERENCE_FIELDS = ("x", "y", "theta", "v", "w", "dv", "dw")


def checksum(record: bytes) -> bytes:
    """What follows a packed record in the file (version 2): its CRC-32 as a msgpack uint 32."""
    return b"\xce" + zlib.crc32(record).to_bytes(4, "big")
