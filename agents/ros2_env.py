"""The environment of the project's ROS 2 processes, and rclpy imported with the way to get it.

ROS 2 (DDS) discovers its peers by multicast, by default out of the machine's network
interface. Unless the user set them, every ROS process the project starts gets:

- ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``: discovery and traffic stay on this machine;
- ``ROS_DOMAIN_ID``: the run's own domain, ``1 + (the run id's first 8 hex digits) mod 100``
  (printed when the run starts), so that two runs on one machine do not see each other;
- ``ROS_LOG_DIR``: ``logs/ros`` in the run directory.

Set any of them yourself (RViz and your nodes must use the same domain) and yours is kept.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, MutableMapping
from pathlib import Path
from typing import Any

from primitives.errors import MissingExtra

DOMAINS = 100  # run domains 1..100 (0 is everyone's default; 101..232 left to the user)


def run_domain(run_id: str) -> int:
    """The ROS_DOMAIN_ID of a run that was not given one."""
    try:
        return 1 + int(run_id[:8], 16) % DOMAINS
    except ValueError:
        return 1 + sum(run_id.encode()) % DOMAINS


def ros_environment(
    run_id: str, run_dir: Path | None, base: Mapping[str, str] | None = None
) -> dict[str, str]:
    """``base`` (the process's environment) with the project's ROS settings where it has none."""
    env = dict(os.environ if base is None else base)
    apply_ros_environment(env, run_id, run_dir)
    return env


def ros_defaults(run_id: str, run_dir: Path | None) -> dict[str, str]:
    """The project's ROS settings this process's environment does not have yet."""
    env = dict(os.environ)
    apply_ros_environment(env, run_id, run_dir)
    return {k: v for k, v in env.items() if k not in os.environ}


def uses_ros2(scenario: Any) -> bool:
    """Is any robot of the scenario driven by a ROS 2 node (``law = "ros2"``)?"""
    from scenarios.controllers import SHORTHANDS

    bridge = SHORTHANDS["ros2"]  # (the one place that names the bridge)
    return any(r.controller.law == bridge for r in scenario.robots)


def apply_ros_environment(env: MutableMapping[str, str], run_id: str, run_dir: Path | None) -> None:
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("ROS_DOMAIN_ID", str(run_domain(run_id)))
    if run_dir is not None:
        env.setdefault("ROS_LOG_DIR", str(run_dir / "logs" / "ros"))


def need_rclpy() -> Any:
    """rclpy (the user's own ROS 2 if it is importable, else the ``ros2`` extra's wheels)."""
    try:
        import rclpy
    except ImportError as exc:
        raise MissingExtra(
            "ROS 2",
            f"rclpy, which cannot be imported ({exc})",
            "ros2",
            "the ROS 2 Kilted wheels; or source a ROS 2 installation whose rclpy this Python "
            "imports",
        ) from None
    return rclpy
