"""No ROS packet leaves the machine: a run with --ros2 and a ROS subscriber inside a network
namespace that has loopback and one veth (an address, a default route: where DDS's multicast
discovery would go), whose transmit counter stays where it was. The same run with discovery
left to DDS's default (the subnet) sends packets out of the veth: the counter sees them."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from ros2_harness import needs_rclpy

pytestmark = [pytest.mark.integration, needs_rclpy]

# the watcher watches until the run has ended and the test says stop (a loaded machine may take
# seconds to start the run, which a watch of fixed length would miss)
SUBSCRIBE = """
import os, sys, time, rclpy
from nav_msgs.msg import Odometry
rclpy.init()
n = rclpy.create_node("watcher")
got = []
n.create_subscription(Odometry, "/r1/odom", got.append, 10)
end = time.time() + 120
while time.time() < end and not os.path.exists(sys.argv[1]):
    rclpy.spin_once(n, timeout_sec=0.05)
print(len(got))
"""


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def namespace() -> Iterator[tuple[str, str]]:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2's ip")
    tag = f"{os.getpid() % 100000}"
    ns, inside, outside = f"fcros{tag}", f"fci{tag}", f"fco{tag}"
    try:
        ip("netns", "add", ns)
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"cannot make a network namespace here: {exc.stderr.strip()}")
    try:
        ip("link", "add", inside, "type", "veth", "peer", "name", outside)
        ip("link", "set", inside, "netns", ns)
        for sysctl in (f"net.ipv6.conf.{inside}.disable_ipv6=1", "net.ipv6.conf.lo.disable_ipv6=0"):
            subprocess.run(["ip", "netns", "exec", ns, "sysctl", "-qw", sysctl], check=False)
        ip("-n", ns, "addr", "add", "10.213.7.2/24", "dev", inside)
        ip("-n", ns, "link", "set", "lo", "up")
        ip("-n", ns, "link", "set", inside, "up")
        ip("-n", ns, "link", "set", inside, "multicast", "on")
        ip("-n", ns, "route", "add", "default", "via", "10.213.7.1")
        ip("link", "set", outside, "up")
        yield ns, inside
    finally:
        subprocess.run(["ip", "link", "del", outside], capture_output=True)
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def sent(ns: str, dev: str) -> int:
    out = subprocess.run(
        ["ip", "netns", "exec", ns, "cat", f"/sys/class/net/{dev}/statistics/tx_packets"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return int(out)


def ros_run(ns: str, tmp: Path, run_env: dict[str, str], name: str) -> int:
    """A run with --ros2 and a subscriber (discovery on loopback), both inside ``ns``: the
    ticks the subscriber saw."""
    script = tmp / "watch.py"
    script.write_text(SUBSCRIBE)
    inside = ["ip", "netns", "exec", ns]
    watcher_env = {**run_env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    stop = tmp / f"{name}.stop"
    watcher = subprocess.Popen(
        [*inside, sys.executable, str(script), str(stop)],
        env=watcher_env,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        run = subprocess.run(
            [*inside, sys.executable, "-m", "formation", "run", "ch3_consensus", "--layout",
             "inprocess", "--set", "time.duration_s=2", "--realtime", "1", "--ros2", "--out",
             str(tmp / name), "--quiet", "--no-report"],
            env=run_env, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        time.sleep(0.5)  # (the last ticks' messages reach the watcher)
    finally:
        stop.touch()
    out, _ = watcher.communicate(timeout=60)
    assert run.returncode == 0, run.stderr
    return int(out.strip() or 0)


def test_no_ros_packet_leaves_through_a_network_interface(
    tmp_path: Path, namespace: tuple[str, str], ros_env: dict[str, str]
) -> None:
    ns, dev = namespace
    env = dict(os.environ)
    env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE")  # (the project's own setting applies)
    before = sent(ns, dev)
    assert ros_run(ns, tmp_path, env, "a") > 0  # (the subscriber inside saw the run)
    assert sent(ns, dev) == before
    # a user's own setting is kept: discovery over the subnet goes out of the veth, and the
    # counter sees it (the subscriber, on loopback, does not see that run)
    ros_run(ns, tmp_path, {**env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, "b")
    assert sent(ns, dev) > before
