"""A real network with real delay and loss, on one machine.

Hosts are network namespaces. Each robot's namespace is joined to the hub's (router, plant,
reference) by a point-to-point IP link made of two TUN devices, one in each namespace, whose
packets pass through this emulator: it holds each packet for the link's delay and drops it with
the link's loss probability (Bernoulli per packet, seeded), in both directions. The kernel's TCP
(zenoh's transport) sees a real lossy, slow link: it retransmits, backs off and stalls the stream
behind a lost segment (head-of-line blocking), which the simulated network model never does.

Many kernels (containers, CI) have no netem and no iptables, so the emulator is a user-space process
(root and iproute2 only: ``ip netns``, ``ip link``; TUN file descriptors stay valid when their
interface moves to another namespace). Packets keep their order in each direction (no reordering).

    hub namespace                          robot i's namespace
    10.215.i.1  tun <-- emulator --> tun  10.215.i.2

Run ``python -m formation.deploy.netemu --hub NS --spokes NS1,... --delay-ms D --loss P``: it prints
``ready`` once the links are up and, on SIGTERM, one JSON line of counters.
"""

from __future__ import annotations

import argparse
import fcntl
import heapq
import json
import os
import random
import select
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

TUNSETIFF = 0x400454CA
IFF_TUN = 0x0001
IFF_NO_PI = 0x1000
NET = "10.215"
MAX_LINKS = 255  # robot link i is NET.i.0/24 (i from 1)


def ip(*args: str) -> None:
    """Run ``ip ARGS``; raise with its message if it fails."""
    out = subprocess.run(["ip", *args], capture_output=True, text=True)
    if out.returncode != 0:
        raise OSError(f"ip {' '.join(args)}: {out.stderr.strip()}")


def hub_address(i: int) -> str:
    """The hub's address on robot link i (1-based): what robot i connects to."""
    return f"{NET}.{i}.1"


def spoke_address(i: int) -> str:
    return f"{NET}.{i}.2"


def open_tun(name: str) -> int:
    fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TUN | IFF_NO_PI))
    return fd


@dataclass
class Direction:
    """One direction of one link: packets in flight, in order, and what happened to them."""

    out_fd: int
    forwarded: int = 0
    dropped: int = 0
    last_release: float = 0.0


@dataclass
class Emulator:
    """Links between ``hub`` and each of ``spokes`` (namespaces that exist), delay and loss."""

    hub: str
    spokes: list[str]
    delay_s: float
    loss: float
    seed: int = 0
    tag: str = field(default_factory=lambda: f"{os.getpid() % 100000}")
    _fds: dict[int, Direction] = field(default_factory=dict)

    def setup(self) -> None:
        for i, ns in enumerate(self.spokes, start=1):
            h, s = f"eh{self.tag}-{i}", f"es{self.tag}-{i}"
            fh, fs = open_tun(h), open_tun(s)
            self._fds[fh] = Direction(fs)
            self._fds[fs] = Direction(fh)
            for dev, where, mine, peer in (
                (h, self.hub, hub_address(i), spoke_address(i)),
                (s, ns, spoke_address(i), hub_address(i)),
            ):
                ip("link", "set", dev, "netns", where)
                ip("-n", where, "addr", "add", mine, "peer", peer, "dev", dev)
                ip("-n", where, "link", "set", dev, "up")

    def run(self, should_stop: Callable[[], bool]) -> None:
        """Relay packets until ``should_stop()``: each is dropped, or held and sent on in order."""
        rng = random.Random(self.seed)
        pending: list[tuple[float, int, int, bytes]] = []  # (release time, seq, out fd, packet)
        seq = 0
        fds = list(self._fds)
        while not should_stop():
            now = time.monotonic()
            timeout = 0.05 if not pending else max(0.0, min(0.05, pending[0][0] - now))
            ready, _, _ = select.select(fds, [], [], timeout)
            now = time.monotonic()
            for fd in ready:
                d = self._fds[fd]
                while True:
                    try:
                        pkt = os.read(fd, 65535)
                    except BlockingIOError:
                        break
                    if self.loss > 0 and rng.random() < self.loss:
                        d.dropped += 1
                        continue
                    release = max(now + self.delay_s, d.last_release)  # keep the order
                    d.last_release = release
                    heapq.heappush(pending, (release, seq, d.out_fd, pkt))
                    seq += 1
                    d.forwarded += 1
            while pending and pending[0][0] <= now:
                _, _, out, pkt = heapq.heappop(pending)
                try:
                    os.write(out, pkt)
                except OSError:
                    pass  # the interface went down: the packet is lost, as on a wire

    def counters(self) -> dict[str, int]:
        return {
            "forwarded": sum(d.forwarded for d in self._fds.values()),
            "dropped": sum(d.dropped for d in self._fds.values()),
        }

    def close(self) -> None:
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass


def link_problems(delay_ms: float, loss: float) -> list[str]:
    """What is wrong with a link's delay and loss (the flags ``--delay-ms`` and ``--loss``)."""
    problems = []
    if not delay_ms >= 0:
        problems.append(f"--delay-ms must be >= 0 (got {delay_ms})")
    if not 0 <= loss < 1:
        problems.append(f"--loss must be in [0, 1) (got {loss})")
    return problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m formation.deploy.netemu", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--hub", required=True, help="the hub's network namespace")
    p.add_argument("--spokes", required=True, help="comma-separated namespaces, robot 1 first")
    p.add_argument(
        "--delay-ms", type=float, default=0.0, help="one-way delay of every link, each direction"
    )
    p.add_argument(
        "--loss",
        type=float,
        default=0.0,
        help="probability that a packet is dropped, each direction",
    )
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    if problems := link_problems(a.delay_ms, a.loss):
        print("formation netemu: " + "; ".join(problems), file=sys.stderr)
        return 2
    emu = Emulator(a.hub, a.spokes.split(","), a.delay_ms / 1e3, a.loss, a.seed)
    stop = False

    def on_term(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)
    try:
        emu.setup()
    except OSError as exc:
        print(f"formation netemu: cannot make the links: {exc}", file=sys.stderr)
        return 1
    print("ready", flush=True)
    try:
        emu.run(lambda: stop)
    finally:
        print(json.dumps(emu.counters()), flush=True)
        emu.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
