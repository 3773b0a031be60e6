"""The ROS 2 publisher of a run: its own process (as the viewer is), reading the trace the plant
writes, so that the run never waits for ROS subscribers and its trace is the same with and
without it.

- live (``formation run --ros2`` starts it): each tick is published as the trace receives it;
- replay (``formation ros2 RUN_DIR``): a finished run's ticks at its own pace, tick k at
  k*dt/FACTOR after the first (``--realtime FACTOR``, default 1).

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
from formation.observe.layout import RunLayout
from formation.ros2.topics import Topics
from plant.trace import TRACE_FILE, TraceTail
from primitives.errors import TraceError

# every topic: reliable, the last QOS_DEPTH messages kept for subscribers that are slow or join
# late (transient local: a subscriber that asks for it gets them on joining)
QOS_DEPTH = 100
IDLE_S = 0.02  # how often a live publisher looks at the trace
LINGER_S = 1.0  # a live publisher stays this long after the run's end (for late subscribers)


def _stop_when_stdin_closes(stop: threading.Event) -> None:
    def wait() -> None:
        try:
            while sys.stdin.read(1 << 16):
                pass
        finally:
            stop.set()

    threading.Thread(target=wait, daemon=True).start()


def publish_run(
    run_dir: Path,
    namespace: str = "",
    live: bool = False,
    factor: float = 1.0,
    stop: threading.Event | None = None,
    say: Any = None,
) -> int:
    """Publish a run's ticks; the number published. ``stop`` ends it early."""
    stop = stop or threading.Event()
    run_id = str(read_manifest(run_dir).get("run_id", run_dir.name))
    apply_ros_environment(os.environ, run_id, run_dir)
    rclpy = need_rclpy()
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("formation_publisher", context=context)
    qos = QoSProfile(
        depth=QOS_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
    tail = TraceTail(run_dir / TRACE_FILE)
    topics: Topics | None = None
    pubs: dict[str, Any] = {}
    count, first = 0, None
    try:
        while not stop.is_set():
            records = tail.poll()
            if not records:
                if not live:
                    break  # (a replayed run without its end record: all there is)
                stop.wait(IDLE_S)
                continue
            for rec in records:
                kind = rec.get("type")
                if kind == "header":
                    topics = Topics(RunLayout.of(rec), namespace)
                    pubs = {t: node.create_publisher(m, t, qos) for t, m in topics.all_topics()}
                    if say is not None:
                        domain = os.environ.get("ROS_DOMAIN_ID", "0")
                        say(f"ROS 2 (domain {domain}): {', '.join(pubs)}")
                elif kind == "tick" and topics is not None:
                    if not live:  # at the run's own pace
                        k = int(rec["k"])
                        first = time.monotonic() if first is None else first
                        wait = first + k * topics.layout.dt / factor - time.monotonic()
                        if wait > 0 and stop.wait(wait):
                            break
                    for topic, msg in topics.tick(rec):
                        pubs[topic].publish(msg)
                    count += 1
                elif kind == "end":
                    if live:
                        stop.wait(LINGER_S)
                    stop.set()
            if topics is None and not live:
                raise TraceError(f"{run_dir / TRACE_FILE}: no header: not a run's trace")
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
    return count


def main(args: Any) -> int:
    """``formation ros2 RUN_DIR``."""

    def say(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    stop = threading.Event()
    if args.until_stdin_closes:
        _stop_when_stdin_closes(stop)
    n = publish_run(args.run_dir, args.namespace, args.live, args.realtime or 1.0, stop, say)
    say(f"ROS 2: published {n} ticks of {args.run_dir}")
    return 0
