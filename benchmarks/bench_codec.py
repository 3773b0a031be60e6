"""The codec's two decoders and its encoder, per lockstep kind, in a warm loop.

The fast path (``bus._wire``, C) against the checked one (``decode_checked``, Python over
msgpack), and, for reference, msgspec's typed decoder of the same envelope (what the codec used
before ``bus._wire``): µs per call. A warm loop flatters Python most; in a run each process
wakes for one or two messages at a time with cold caches (docs/performance.md).

    python benchmarks/bench_codec.py [--number 20000]
"""

from __future__ import annotations

from formation.message_path import choose

MESSAGE_PATH = choose()  # an entry point: before the packages are imported

import argparse
import platform
import timeit
from typing import Annotated, Any, Literal

import msgspec

from bus import Decoder, Encoder, decode_checked
from bus.messages import SCHEMA_VERSION, Clock, Command, Measurement, Message, Reference, Shared

RUN = "ch3_consensus"
STATE = (1.25, -0.5, 0.75, 0.5, 0.125)
MESSAGES: dict[str, tuple[str, Message]] = {
    "meas": ("plant", Measurement("r1", 4321, STATE)),
    "shared": ("r1", Shared("r1", 4321, STATE, {})),
    "cmd": ("r1", Command("r1", 4321, (0.5, 0.125), {"s_x": 0.25, "s_y": -0.75})),
    "ref": ("reference", Reference(4321, (*STATE, 0.0, 0.0))),
    "clock": ("plant", Clock(4321)),
}
_F = Annotated[float, msgspec.Meta(ge=-1.7976931348623157e308, le=1.7976931348623157e308)]
BODIES: dict[str, Any] = {
    "meas": tuple[str, tuple[_F, _F, _F, _F, _F]],
    "shared": tuple[tuple[_F, _F, _F, _F, _F], dict[str, _F]],
    "cmd": tuple[tuple[_F, _F], dict[str, _F]],
    "ref": tuple[_F, _F, _F, _F, _F, _F, _F],
    "clock": None,
}


def per_call_us(fn: Any, number: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6


def row(kind: str, sender: str, msg: Message, number: int) -> str:
    """One kind's figures: encode, fast decode, checked decode, msgspec's typed decode."""
    payload = Encoder(RUN, sender).encode(msg)
    encoder = Encoder(RUN, sender)
    decoder = Decoder(kind, RUN, sender)
    envelope: Any = tuple[Literal[SCHEMA_VERSION], Literal[kind], str, str, int, BODIES[kind], int]  # type: ignore[valid-type]
    typed = msgspec.msgpack.Decoder(envelope).decode
    assert decoder.decode(payload)[0] == decode_checked(payload, kind, RUN, sender)[0] == msg
    cells = [
        per_call_us(lambda: encoder.encode(msg), number),
        per_call_us(lambda: decoder.decode(payload), number),
        per_call_us(lambda: decode_checked(payload, kind, RUN, sender), number),
        per_call_us(lambda: typed(payload), number),
    ]
    return f"{kind:<8}" + "".join(f"{c:>9.2f}" for c in cells)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--number", type=int, default=20_000)
    n = ap.parse_args().number
    print(f"machine: {platform.machine()}; python {platform.python_version()}")
    print(f"message path: {MESSAGE_PATH}")
    print(f"{'kind':<8}{'encode':>9}{'fast':>9}{'checked':>9}{'msgspec':>9}   (µs per call)")
    for kind, (sender, msg) in MESSAGES.items():
        print(row(kind, sender, msg, n))


if __name__ == "__main__":
    main()
