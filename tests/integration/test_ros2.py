"""A run as ROS 2 topics, seen by a real rclpy subscriber: live during a run (``--ros2``, both
layouts) and replayed (``formation ros2 RUN_DIR``); the poses and times the trace has; the trace
the same bytes with and without; a clear error where rclpy is missing."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
from harness import wait_until
from ros2_harness import Subscriber, needs_rclpy

from plant import Trace

pytestmark = [pytest.mark.integration, needs_rclpy]

D_M = 0.2  # ch3_consensus's robots' front-point offset


def formation(*args: str, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "formation", *args], capture_output=True, text=True, timeout=timeout
    )


def topics() -> dict[str, type]:
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from visualization_msgs.msg import MarkerArray

    return {"/r1/odom": Odometry, "/clock": Clock, "/formation/markers": MarkerArray}


def check_against_trace(sub: Subscriber, run_dir: Path) -> int:
    """Every /r1/odom message is r1's axle midpoint of the trace at the message's stamp, every
    /clock a tick's time; the markers hold the graph's links. Returns the odometry messages."""
    trace = Trace.load(run_dir)
    dt = float(trace.t[1] - trace.t[0])
    odoms = sub.got["/r1/odom"]
    for m in odoms:
        assert m.header.frame_id == "odom" and m.child_frame_id == "r1/base_link"
        k = round((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9) / dt)
        x, y, th, v, w = trace.state[k, 0, :5]
        assert m.pose.pose.position.x == pytest.approx(x - D_M * math.cos(th), abs=1e-12)
        assert m.pose.pose.position.y == pytest.approx(y - D_M * math.sin(th), abs=1e-12)
        heading = 2 * math.atan2(m.pose.pose.orientation.z, m.pose.pose.orientation.w)
        assert math.remainder(heading - th, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        assert (m.twist.twist.linear.x, m.twist.twist.angular.z) == (v, w)
    for c in sub.got["/clock"]:
        t = c.clock.sec + c.clock.nanosec * 1e-9
        assert abs(t / dt - round(t / dt)) < 1e-6 and 0 <= round(t / dt) < len(trace.t)
    edges = len(trace.scenario["graph"]["edges"])
    for ma in sub.got["/formation/markers"]:
        links = [mk for mk in ma.markers if mk.ns == "links"]
        assert len(links) == 1 and len(links[0].points) == 2 * edges
        assert {mk.text for mk in ma.markers if mk.ns == "names"} == set(trace.robots)
    return len(odoms)


@pytest.mark.parametrize("layout", ["inprocess", "processes"])
def test_a_live_run_is_on_ros2_with_the_traces_poses_and_times(
    tmp_path: Path, ros_env: dict[str, str], layout: str
) -> None:
    sub = Subscriber(topics(), int(ros_env["ROS_DOMAIN_ID"]))
    try:
        run_dir = tmp_path / "run"
        r = formation(
            "run", "ch3_consensus", "--layout", layout, "--set", "time.duration_s=3",
            "--realtime", "1", "--ros2", "--out", str(run_dir), "--quiet", "--no-report",
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        assert f"ROS 2: publishing on domain {ros_env['ROS_DOMAIN_ID']}" in r.stderr
        wait_until(lambda: len(sub.got["/formation/markers"]) > 50, 20, "markers")
        time.sleep(0.5)
        assert check_against_trace(sub, run_dir) > 50
        assert len(sub.got["/clock"]) > 50
    finally:
        sub.close()
    plain = tmp_path / "plain"
    r = formation(
        "run", "ch3_consensus", "--layout", layout, "--set", "time.duration_s=3",
        "--out", str(plain), "--quiet", "--no-report",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert (run_dir / "trace.msgpack").read_bytes() == (plain / "trace.msgpack").read_bytes()


def test_a_finished_run_replays_at_its_own_pace(tmp_path: Path, ros_env: dict[str, str]) -> None:
    run_dir = tmp_path / "run"
    r = formation(
        "run", "ch3_consensus", "--layout", "inprocess", "--set", "time.duration_s=2",
        "--out", str(run_dir), "--quiet", "--no-report",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    sub = Subscriber(topics(), int(ros_env["ROS_DOMAIN_ID"]))
    try:
        p = subprocess.Popen(
            [sys.executable, "-m", "formation", "ros2", str(run_dir), "--realtime", "4"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        wait_until(lambda: sub.matched("/r1/odom") > 0, 20, "the publisher")
        _, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
        assert "ROS 2: published 201 ticks" in err
        time.sleep(0.5)
        assert check_against_trace(sub, run_dir) > 100
    finally:
        sub.close()
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in sub.got["/r1/odom"]]
    assert stamps == sorted(stamps)


def test_without_rclpy_the_error_says_how_to_get_it(tmp_path: Path) -> None:
    code = (
        "import sys; sys.modules['rclpy'] = None\n"
        "import importlib.util; importlib.util.find_spec = lambda name, *a: None\n"
        "from formation.cli import run\n"
        f"sys.exit(run(['run', 'ch3_consensus', '--ros2', '--out', {str(tmp_path / 'r')!r}]))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode != 0
    assert "pip install 'formation-cosim[ros2]'" in r.stderr
    assert "Traceback" not in r.stderr


def test_a_large_formations_markers_name_its_pinned_robots_only(tmp_path: Path) -> None:
    """As on the page and in Foxglove: past 20 robots the markers name only the pinned ones, at
    their robots' poses; every link is there. A ring of 6 names every robot."""
    from formation import run_inprocess
    from formation.experiments.generate import ring_scenario
    from formation.observe.layout import layout_of
    from formation.ros2.topics import Topics
    from scenarios import scenario_from_dict

    for n, named in ((6, None), (60, ["r1", "r31"])):
        s = scenario_from_dict(ring_scenario(n, duration_s=0.05, pinned=[0, n // 2]))
        trace = Trace.load(run_inprocess(s, tmp_path / f"ring{n}").run_dir)
        topics = Topics(layout_of(trace))
        k = len(trace.t) - 1
        states = trace.state[k].tolist()
        array = topics.markers(k, float(trace.t[k]), states, trace.reference[k].tolist(), 0, 0)
        names = [mk for mk in array.markers if mk.ns == "names"]
        assert [mk.text for mk in names] == (named or trace.robots)
        at = {rid: j for j, rid in enumerate(trace.robots)}
        for mk in names:
            x, y = states[at[mk.text]][:2]
            assert (mk.pose.position.x, mk.pose.position.y) == (x, y + 0.3)
        links = [mk for mk in array.markers if mk.ns == "links"]
        assert len(links[0].points) == 2 * len(s.graph.edges)
