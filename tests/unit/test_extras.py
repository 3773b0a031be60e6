"""The installed extras agree with each other: ``pip check`` finds nothing broken, and fmpy and
rclpy (whose wheels each bring a package named ``lark``) import and work in one process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest


def test_pip_check_is_clean() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "pip", "check"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_fmpy_and_rclpy_work_in_one_process(tmp_path: Path) -> None:
    pytest.importorskip("rclpy", reason="the ros2 extra is not installed")
    code = (
        "import warnings; warnings.simplefilter('ignore', DeprecationWarning)\n"
        "import fmpy, rclpy, lark\n"
        "from fmpy.model_description import read_model_description\n"
        "from plant.fmu.builtin import builtin_fmu\n"
        "md = read_model_description(str(builtin_fmu('kinematic')))\n"
        "ctx = rclpy.context.Context(); rclpy.init(context=ctx, domain_id=231)\n"
        "node = rclpy.create_node('both', context=ctx)\n"
        "from nav_msgs.msg import Odometry\n"
        "node.create_publisher(Odometry, '/x', 1)\n"
        "node.destroy_node(); rclpy.shutdown(context=ctx)\n"
        "print(md.fmiVersion, lark.__version__)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        env={
            **os.environ,
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
            "ROS_LOG_DIR": str(tmp_path / "ros-logs"),
        },
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[0] == "2.0"
