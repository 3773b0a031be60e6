"""The ROS 2 publisher of a run: its own process (as the viewer is), reading the trace the plant
writes, so that the run never waits for ROS subscribers and its trace is the same with and
without it.

- live (``formation run --ros2`` starts it): each tick as the trace receives it, at most
  ``MAX_RATE_HZ`` ticks a second (every tick of a run paced at real time; of a faster run,
  ticks evenly spread, the newest always among them), so that it takes little of the
  machine the run runs on;
- replay (``formation ros2 RUN_DIR``): a finished run's ticks at its own pace, tick k at
  k*dt/FACTOR after the first (``--realtime FACTOR``, default 1), the first once a subscriber
  has found the topics (``LISTENERS_S`` at most: a subscriber already running takes about a
  second to find them, and a replay sped up may be over by then).

Both stay ``LINGER_S`` after the run's end: a subscriber that joins then gets the last
``QOS_DEPTH`` messages of each topic.

Topics, frames and stamps: ``formation.ros2.topics``; the environment: ``agents.ros2_env``.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from agents.ros2_env import apply_ros_environment, need_rclpy
from formation.files import read_manifest
from formation.lifetime import helper_stop
from formation.observe.layout import RunLayout
from formation.ros2.topics import Topics
from plant.trace import TRACE_FILE, TraceTail
from primitives.errors import TraceError

# every topic: reliable, the last QOS_DEPTH messages kept for subscribers that are slow or join
# late (transient local: a subscriber that asks for it gets them on joining)
QOS_DEPTH = 100
IDLE_S = 0.02  # how often a live publisher looks at the trace
LINGER_S = 2.0  # a publisher stays this long after the run's end (for late subscribers)
LISTENERS_S = 5.0  # a replay waits this long at most for a subscriber before its first tick
MAX_RATE_HZ = (
    100.0  # ticks a live publisher publishes a second at most (every tick at dt 10 ms, 1x)
)


class Budget:
    """How many of the ticks at hand a live publisher may publish: ``rate`` a second, saved up
    to a second's worth (the trace grows ten ticks at a time), the newest always among them."""

    def __init__(self, rate: float) -> None:
        self.rate, self.tokens, self.at = rate, rate, time.monotonic()

    def pick(self, ticks: list[dict[str, Any]]) -> list[dict[str, Any]]:
        now = time.monotonic()
        self.tokens = min(self.rate, self.tokens + (now - self.at) * self.rate)
        self.at = now
        n, allowed = len(ticks), int(self.tokens)
        if n <= allowed:
            self.tokens -= n
            return ticks
        if allowed < 1:
            return []
        self.tokens -= allowed
        stride = n / allowed  # (evenly over the batch, ending with its newest)
        return [ticks[n - 1 - int(i * stride)] for i in reversed(range(allowed))]


class RunPublisher:
    """The topics of one run directory on one rclpy node."""

    def __init__(self, run_dir: Path, namespace: str, say: Any = None) -> None:
        self.run_dir, self.namespace, self.say = run_dir, namespace, say
        run_id = str(read_manifest(run_dir).get("run_id", run_dir.name))
        apply_ros_environment(os.environ, run_id, run_dir)
        self.rclpy = need_rclpy()
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        self.context = self.rclpy.context.Context()
        # (its own signal handlers: a stop ends the loop, and the node closes in order)
        self.rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = self.rclpy.create_node("formation_publisher", context=self.context)
        self.qos = QoSProfile(
            depth=QOS_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.topics: Topics | None = None
        self.pubs: dict[str, Any] = {}
        self.count = 0

    def header(self, rec: dict[str, Any]) -> None:
        self.topics = Topics(RunLayout.of(rec), self.namespace)
        self.pubs = {
            t: self.node.create_publisher(m, t, self.qos) for t, m in self.topics.all_topics()
        }
        if self.say is not None:
            domain = os.environ.get("ROS_DOMAIN_ID", "0")
            self.say(f"ROS 2 (domain {domain}): {', '.join(self.pubs)}")

    def tick(self, rec: dict[str, Any]) -> None:
        assert self.topics is not None
        for topic, msg in self.topics.tick(rec):
            self.pubs[topic].publish(msg)
        self.count += 1

    def heard(self) -> bool:
        """Some subscriber has found one of the topics (discovery takes about a second)."""
        return any(p.get_subscription_count() > 0 for p in self.pubs.values())

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def publish_run(
    run_dir: Path,
    namespace: str = "",
    live: bool = False,
    factor: float = 1.0,
    stop: threading.Event | None = None,
    say: Any = None,
    max_rate: float = MAX_RATE_HZ,
) -> int:
    """Publish a run's ticks (live: at most ``max_rate`` a second; a replay: every tick, at
    the run's pace times ``factor``); the number published. ``stop`` ends it early."""
    stop = stop or threading.Event()
    pub = RunPublisher(run_dir, namespace, say)
    tail = TraceTail(run_dir / TRACE_FILE)
    budget, first = Budget(max_rate), None
    try:
        while not stop.is_set():
            records = tail.poll()
            if not records and not live:
                break  # (a replayed run without its end record: all there is)
            if not records:
                stop.wait(IDLE_S)
                continue
            ticks = [r for r in records if r.get("type") == "tick"]
            for rec in records:
                if rec.get("type") == "header":
                    pub.header(rec)
            if pub.topics is None:
                raise TraceError(f"{run_dir / TRACE_FILE}: no header: not a run's trace")
            for rec in budget.pick(ticks) if live else ticks:
                if not live:  # at the run's own pace
                    if first is None:  # (once a subscriber has found it: or it sees no start)
                        wait_for_listeners(pub, stop)
                    first = time.monotonic() if first is None else first
                    due = first + int(rec["k"]) * pub.topics.layout.dt / factor
                    if stop.wait(max(due - time.monotonic(), 0.0)):
                        break
                pub.tick(rec)
            if any(r.get("type") == "end" for r in records):
                stop.wait(LINGER_S)
                break
    finally:
        pub.close()
    return pub.count


def wait_for_listeners(pub: RunPublisher, stop: threading.Event) -> None:
    """Until a subscriber has found the replay's topics, ``LISTENERS_S`` at most (a replay
    sped up ends within a second: before a subscriber already running has found it)."""
    deadline = time.monotonic() + LISTENERS_S
    while not pub.heard() and time.monotonic() < deadline:
        if stop.wait(IDLE_S):
            return


def main(args: Any) -> int:
    """``formation ros2 RUN_DIR``."""

    def say(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    stop = helper_stop(args.until_stdin_closes)
    n = publish_run(args.run_dir, args.namespace, args.live, args.realtime or 1.0, stop, say)
    say(f"ROS 2: published {n} ticks of {args.run_dir}")
    return 0
