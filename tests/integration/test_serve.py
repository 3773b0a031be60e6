"""The serving loop of a process sleeps between looks at its node; what must wake it does.

The tests that serve a node set the loop's longest sleep (``POLL_S``) to 30 s, so a missed
wake-up shows as a return 30 s late instead of at once.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from bus import BusConfig, NodeBase, ZenohTransport
from formation.run import process as roles
from formation.run.process import serve
from formation.run.signals import StopFlag

PROMPT_S = 0.5  # "at once": well under the 30 s sleep
RUNTIME_BEFORE = os.environ.get("ZENOH_RUNTIME")  # read at collection, before any session opens


class Waiter(NodeBase):
    """Finishes on the first message on its key (in zenoh's handler thread)."""

    def __init__(self) -> None:
        super().__init__("run", "p", "agent", "w")
        self.finished_at: float | None = None

    def start(self, transport: Any) -> None:
        self.transport = transport
        transport.subscribe("p/test/go", self._on_go)

    def _on_go(self, key: str, payload: bytes) -> None:
        if self.finished_at is None:
            self.finished_at = time.monotonic()
            self.finished = True

    def next_deadline(self) -> float | None:
        return None

    def on_deadline(self, now_s: float) -> None:
        pass


@pytest.fixture
def pair(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[ZenohTransport, ZenohTransport]]:
    from harness import free_port

    monkeypatch.setattr(roles, "POLL_S", 30.0)
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = ZenohTransport(BusConfig(mode="peer", listen=(ep,), gossip=False))
    b = ZenohTransport(BusConfig(mode="peer", connect=(ep,), gossip=False))
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def test_a_node_that_finishes_in_a_handler_ends_the_loop_at_once(
    pair: tuple[ZenohTransport, ZenohTransport],
) -> None:
    served, sender = pair
    node = Waiter()
    pub = sender.publisher("p/test/go")
    halt = threading.Event()

    def keep_sending() -> (
        None
    ):  # until the subscriber is known to the sender (a put before is lost)
        while not halt.is_set():
            pub.put(b"go")
            halt.wait(0.05)

    th = threading.Thread(target=keep_sending)
    th.start()
    try:
        serve(node, served, StopFlag(), node.fail)
        returned = time.monotonic()
    finally:
        halt.set()
        th.join()
    assert node.finished_at is not None and node.error is None
    assert returned - node.finished_at < PROMPT_S, returned - node.finished_at


@contextmanager
def sigterm_soon() -> Iterator[tuple[StopFlag, list[float]]]:
    """A stop flag installed for SIGTERM/SIGINT, and SIGTERM to this process 0.3 s from now
    (its time goes in the list); the previous handlers come back after."""
    old = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    stop = StopFlag().install()
    sent: list[float] = []

    def send_sigterm() -> None:
        sent.append(time.monotonic())
        os.kill(os.getpid(), signal.SIGTERM)

    timer = threading.Timer(0.3, send_sigterm)
    timer.start()
    try:
        yield stop, sent
    finally:
        timer.cancel()
        for s, h in old.items():
            signal.signal(s, h)


def test_a_stop_signal_ends_the_loop_at_once(pair: tuple[ZenohTransport, ZenohTransport]) -> None:
    served, _ = pair
    node = Waiter()  # never receives its message
    with sigterm_soon() as (stop, sent):
        serve(node, served, stop, node.fail)
        returned = time.monotonic()
    assert node.error == "stopped by SIGTERM"
    assert sent and returned - sent[0] < PROMPT_S, returned - sent[0]


def test_a_stop_signal_ends_the_wait_for_the_plant_to_go_at_once(
    pair: tuple[ZenohTransport, ZenohTransport],
) -> None:
    """After a good run a controller waits up to ``LINGER_S`` (3 s) for the plant to go; a
    stop signal (Ctrl-C) ends that wait too."""
    served, _ = pair
    with sigterm_soon() as (stop, sent):
        roles.linger(served, lambda: False, stop)  # the plant never goes
        returned = time.monotonic()
    assert sent and returned - sent[0] < PROMPT_S, returned - sent[0]


def test_the_plant_wakes_the_loop_when_its_next_deadline_moves_earlier(tmp_path: Path) -> None:
    """As when the run starts (the start deadline gives way to the first tick's) or ends (the
    last reports are awaited for less than a tick's timeout)."""
    from formation.run.inprocess import make_plant
    from scenarios import load_scenario

    plant = make_plant(
        load_scenario("ch3_consensus", ["time.duration_s=0.1"]), "run", "p", tmp_path, None
    )
    woken: list[float | None] = []
    plant.transport = SimpleNamespace(wake=lambda: woken.append(plant.next_deadline()))  # type: ignore[assignment]
    try:
        start = plant.next_deadline()
        assert start is not None
        plant._set_deadline(
            start + 5.0
        )  # later: the loop wakes at the earlier one and reads it then
        assert woken == []
        plant._set_deadline(start - 1.0)
        assert woken == [start - 1.0]
    finally:
        plant.close()


def test_opening_sessions_leaves_zenoh_runtime_to_the_processes_this_one_starts(
    pair: tuple[ZenohTransport, ZenohTransport],
) -> None:
    """The transport sets zenoh's threads for its own session only: what a user sets in
    ZENOH_RUNTIME reaches the processes a test or the launcher starts, nothing else does."""
    assert os.environ.get("ZENOH_RUNTIME") == RUNTIME_BEFORE
