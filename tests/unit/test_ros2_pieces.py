"""The parts of the ROS 2 side that need no ROS: a run's domain and environment, the stamps of
ticks, the names and values of a bridged robot's observation, the shorthand law name."""

from __future__ import annotations

import os

import pytest

from agents.contract import NeighbourState, Observation, ReferenceMotion, ReferenceState, RobotState
from agents.ros2_bridge import observation_entries, stamp_ns
from agents.ros2_env import DOMAINS, apply_ros_environment, ros_defaults, run_domain, uses_ros2
from scenarios import load_scenario


def test_a_runs_domain_is_its_own_and_a_users_setting_is_kept(tmp_path: object) -> None:
    domains = {run_domain(f"{i:08x}deadbeef") for i in range(1000)}
    assert domains <= set(range(1, DOMAINS + 1)) and len(domains) == DOMAINS
    env: dict[str, str] = {"ROS_DOMAIN_ID": "7"}
    apply_ros_environment(env, "0000002a", None)
    assert env == {"ROS_DOMAIN_ID": "7", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    env = {}
    apply_ros_environment(env, "0000002a", None)
    assert env["ROS_DOMAIN_ID"] == str(1 + 42 % DOMAINS)


def test_defaults_are_only_what_the_process_lacks(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    monkeypatch.delenv("ROS_LOG_DIR", raising=False)
    got = ros_defaults("00000001", None)
    assert got == {"ROS_DOMAIN_ID": "2"} and os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"


def test_stamps_are_the_ticks_times_in_nanoseconds() -> None:
    assert stamp_ns(0, 0.01) == 0
    assert stamp_ns(53, 0.01) == 530_000_000
    assert stamp_ns(6000, 0.01) == 60_000_000_000
    assert all(stamp_ns(k, 0.01) < stamp_ns(k + 1, 0.01) for k in range(10_000))


def test_an_observation_is_named_exact_numbers_neighbours_in_the_laws_order() -> None:
    own = RobotState(1.0, 2.0, 0.3, 0.4, 0.5)
    nbs = {
        "r5": NeighbourState(RobotState(0.1, 0.2, 0.3, 0.4, 0.5), 9, {"z": 0.25}),
        "r2": NeighbourState(RobotState(0.1 + 1e-17, 0.7, 0.0, 0.0, 0.0), 10),
    }
    ref = ReferenceState(3.0, 4.0, 0.1, 1.0, 0.05, 0.0, 0.0, 10)
    motion = ReferenceMotion(0.1, 1.0, 0.05, 0.0, 0.0, 10)
    names, values = observation_entries(Observation(10, 0.1, own, nbs, ref, motion))
    got = dict(zip(names, values))
    assert names[:7] == ["tick", "t", "x_m", "y_m", "theta_rad", "v_mps", "w_radps"]
    assert [n for n in names if n.endswith("/x_m")] == ["r5/x_m", "r2/x_m", "reference/x_m"]
    assert got["r5/extra/z"] == 0.25 and got["r5/stamp_tick"] == 9.0
    assert got["reference/dw_radps2"] == 0.0 and got["motion/w_radps"] == 0.05
    assert got["r2/x_m"] == 0.1 + 1e-17 and len(names) == len(set(names))


def test_law_ros2_is_the_bridge_and_kept_parameters_pass_the_check() -> None:
    s = load_scenario(
        "ch3_consensus",
        ['robots.r3.controller.law="ros2"', 'robots.r3.controller.telemetry="s_x,s_y"'],
    )
    assert s.robot("r3").controller.law == "agents.ros2_bridge:Ros2Bridge"
    assert s.robot("r3").controller.params["alpha"] == 1.0  # (the node's gain, kept)
    assert uses_ros2(s) and not uses_ros2(load_scenario("ch3_consensus"))
