"""``formation ros2``: its arguments and its command."""

from __future__ import annotations

import argparse
from pathlib import Path

from formation.arguments import positive_float


def add_ros2_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``formation ros2 RUN_DIR``: a run's ticks as ROS 2 topics."""
    p = sub.add_parser(
        "ros2",
        help="publish a run as ROS 2 topics: a finished one replayed at its own pace "
        "(docs/ros2.md)",
    )
    p.add_argument("run_dir", type=Path, help="the run directory (it holds trace.msgpack)")
    p.add_argument(
        "--realtime",
        type=positive_float,
        default=1.0,
        metavar="FACTOR",
        help="replay FACTOR simulated seconds per second (default 1)",
    )
    p.add_argument("--namespace", default="", metavar="NS", help="put the topics under /NS")
    p.add_argument(
        "--live",
        action="store_true",
        help="follow a run being written, publishing each tick as it comes",
    )
    p.add_argument("--until-stdin-closes", action="store_true", help=argparse.SUPPRESS)


def cmd_ros2(args: argparse.Namespace) -> int:
    from formation.ros2.publisher import main

    return main(args)
