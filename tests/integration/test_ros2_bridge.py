"""Robots driven by real rclpy nodes (``law = "ros2"``) in lockstep: examples/ros2_consensus.py
as its own process drives r3 (processes layout), then all six robots (in-process layout), and
every tick is the built-in law's, bit for bit; a node that stays silent, answers for another
tick or sends what is not finite stops the run naming the robot; a dynamic robot is refused."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros2_harness import needs_rclpy

from plant import Trace

pytestmark = [pytest.mark.integration, needs_rclpy]

ROOT = Path(__file__).resolve().parents[2]
ROBOTS = ["r1", "r2", "r3", "r4", "r5", "r6"]


def bridged(*robots: str, telemetry: bool = True) -> list[str]:
    out = []
    for r in robots:
        out += ["--set", f'robots.{r}.controller.law="ros2"']
        if telemetry:
            out += ["--set", f'robots.{r}.controller.telemetry="s_x,s_y"']
    return out


def run(out: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "formation", "run", "ch3_consensus", "--out", str(out)]
    return subprocess.run(
        [*cmd, "--quiet", "--no-report", *args], capture_output=True, text=True, timeout=240
    )


def node(script: str | Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, str(script), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def stop(p: subprocess.Popen[str]) -> str:
    """Stop a node's process (SIGTERM, then SIGKILL); what it said."""
    p.terminate()
    try:
        return p.communicate(timeout=10)[0]
    except subprocess.TimeoutExpired:
        p.kill()
        return p.communicate(timeout=10)[0]


def same_ticks(a: Path, b: Path) -> None:
    ta, tb = Trace.load(a), Trace.load(b)
    assert ta.complete and tb.complete
    assert np.array_equal(ta.t, tb.t)
    assert ta.state.tobytes() == tb.state.tobytes()  # (bit for bit)
    assert ta.command.tobytes() == tb.command.tobytes()
    assert set(ta.telemetry) == set(tb.telemetry)
    for key in ta.telemetry:
        assert ta.telemetry[key].tobytes() == tb.telemetry[key].tobytes(), key


@pytest.mark.parametrize(
    ("layout", "robots"), [("processes", ["r3"]), ("inprocess", ROBOTS)], ids=["r3", "all six"]
)
def test_ros2_nodes_drive_robots_in_lockstep_with_the_built_in_laws_ticks(
    tmp_path: Path, ros_env: dict[str, str], layout: str, robots: list[str]
) -> None:
    builtin = run(tmp_path / "builtin", "--layout", layout, "--set", "time.duration_s=2")
    assert builtin.returncode == 0, builtin.stderr
    n = node(ROOT / "examples" / "ros2_consensus.py", "ch3_consensus", "--robots", *robots)
    try:
        r = run(
            tmp_path / "bridged",
            "--layout",
            layout,
            "--set",
            "time.duration_s=2",
            *bridged(*robots),
        )
    finally:
        said = stop(n)
    assert r.returncode == 0, f"{r.stderr}\n--- the node said:\n{said}"
    same_ticks(tmp_path / "bridged", tmp_path / "builtin")


BAD_NODE = """
import math, sys, rclpy
from geometry_msgs.msg import TwistStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
how = sys.argv[1]
rclpy.init()
n = rclpy.create_node("bad")
qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
pub = n.create_publisher(TwistStamped, "/r3/cmd_vel", qos)
def answer(msg):
    out = TwistStamped()
    out.header.stamp = msg.header.stamp
    if how == "stamp":
        out.header.stamp.sec += 7
    out.twist.linear.x = math.nan if how == "nan" else 0.1
    pub.publish(out)
n.create_subscription(JointState, "/r3/observation", answer, qos)
print("ready", flush=True)
rclpy.spin(n)
"""


@pytest.mark.parametrize(
    ("how", "said"),
    [
        ("silent", "its ROS 2 node sent no /r3/cmd_vel stamped 0 s (tick 0) within 3.2 s"),
        ("stamp", "its ROS 2 node sent /r3/cmd_vel stamped 7 s at tick 0, whose time is 0 s"),
        ("nan", "its ROS 2 node sent a command that is not finite at tick 0"),
    ],
)
def test_a_node_that_fails_its_robot_stops_the_run_naming_it(
    tmp_path: Path, ros_env: dict[str, str], how: str, said: str
) -> None:
    script = tmp_path / "bad_node.py"
    script.write_text(BAD_NODE)
    n = node(script, how) if how != "silent" else None
    if n is not None:  # (up before the run starts: the run's tick 0 waits 3.2 s, not for it)
        assert n.stdout is not None and n.stdout.readline().strip() == "ready"
    try:
        r = run(
            tmp_path / "run", "--set", "time.duration_s=1", "--set", "run.tick_timeout_s=4",
            *bridged("r3", telemetry=False),
        )  # fmt: skip
    finally:
        if n is not None:
            stop(n)
    assert r.returncode == 1
    assert "robot r3: its law agents.ros2_bridge:Ros2Bridge raised NodeError at tick 0" in r.stderr
    assert said in r.stderr
    assert "did not answer" not in r.stderr


def test_a_dynamic_robot_cannot_be_bridged() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "formation", "check", "ch4_adaptive"]
        + ["--set", 'robots.r3.controller.law="ros2"'],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "law 'ros2' drives kinematic robots" in r.stderr and "robot r3 is dynamic" in r.stderr


TWIST_NODE = """
import time, rclpy
from geometry_msgs.msg import Twist
rclpy.init()
n = rclpy.create_node("plain")
pub = n.create_publisher(Twist, "/r3/cmd_vel_unstamped", 10)  # (volatile, as most nodes are)
print("ready", flush=True)
while True:
    m = Twist()
    m.linear.x, m.angular.z = 0.25, -0.125
    pub.publish(m)
    time.sleep(0.02)
"""


def test_free_running_a_plain_twist_drives_the_robot(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    script = tmp_path / "twist_node.py"
    script.write_text(TWIST_NODE)
    n = node(script)
    assert n.stdout is not None and n.stdout.readline().strip() == "ready"
    try:
        args = ["--set", "time.duration_s=6", "--set", "run.clock=wall"]  # (discovery: seconds)
        r = run(tmp_path / "run", *args, *bridged("r3", telemetry=False))
    finally:
        stop(n)
    assert r.returncode == 0, r.stderr
    t = Trace.load(tmp_path / "run")
    u = t.command[:, list(t.robots).index("r3"), :]
    taken = (u[:, 0] == 0.25) & (u[:, 1] == -0.125)
    assert taken[-100:].all()  # (the newest command, once the node is matched: 5 s in at most)
    assert ((u == 0.0).all(axis=1) | taken).all()  # (zero before its first)
