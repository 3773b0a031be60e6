"""ROS 2 in the tests: a domain of each test's own, discovery on loopback, ROS's logs in the test's
directory, Fast DDS's shared-memory files removed after, and a subscriber in this process."""

from __future__ import annotations

import importlib.util
import os
import random
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

HAVE_RCLPY = importlib.util.find_spec("rclpy") is not None
needs_rclpy = pytest.mark.skipif(
    not HAVE_RCLPY, reason="rclpy cannot be imported (pip install -e '.[ros2]')"
)
SHM = Path("/dev/shm")


def _dds_files() -> set[Path]:
    if not SHM.is_dir():
        return set()
    return {p for p in SHM.iterdir() if "fastrtps" in p.name or "fastdds" in p.name}


@pytest.fixture
def ros_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, str]]:
    """This test's ROS environment, set for this process and every process it starts."""
    before = _dds_files()
    env = {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_DOMAIN_ID": str(random.Random(os.getpid() ^ id(tmp_path)).randint(120, 230)),
        "ROS_LOG_DIR": str(tmp_path / "ros-logs"),
    }
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    yield env
    for p in _dds_files() - before:
        try:
            p.unlink()
        except OSError:
            pass


class Subscriber:
    """Messages of some topics, taken in a thread of this process (its own rclpy context)."""

    def __init__(self, topics: dict[str, Any], domain: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        self.rclpy = rclpy
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("formation_test_subscriber", context=self.ctx)
        qos = QoSProfile(
            depth=1000,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,  # (what was sent before it matched)
        )
        self.got: dict[str, list[Any]] = {t: [] for t in topics}
        for topic, kind in topics.items():
            self.node.create_subscription(kind, topic, self.got[topic].append, qos)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def matched(self, topic: str) -> int:
        return sum(1 for _ in self.node.get_publishers_info_by_topic(topic))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)
