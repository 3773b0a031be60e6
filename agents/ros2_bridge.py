"""A robot driven by a ROS 2 node (``law = "ros2"``): its agent is a bridge between the run and
the node, with every check and error of any agent.

At tick k the bridge publishes what the robot's law would observe on ``/<robot>/observation``
(``sensor_msgs/JointState``, stamped with tick k's simulation time; ``docs/ros2.md`` names
every entry) and takes the robot's command from ``/<robot>/cmd_vel``:

- lockstep (and paced): a ``geometry_msgs/TwistStamped`` whose stamp is tick k's, v in
  ``twist.linear.x`` and w in ``twist.angular.z``, waited for as long as the run waits for any
  agent (80 % of ``run.tick_timeout_s``, so that a silent node is named as such); with
  ``telemetry = "s_x,s_y"`` the bridge also waits for a ``sensor_msgs/JointState`` on
  ``/<robot>/telemetry`` with the same stamp, whose names and positions go into the trace as
  the law's telemetry. The run is then as deterministic as the node is.
- free-running: the newest command at once, a ``TwistStamped`` on ``/<robot>/cmd_vel`` or a
  plain ``geometry_msgs/Twist`` on ``/<robot>/cmd_vel_unstamped`` (zero before the first).

A node that never answers, answers with another stamp or sends numbers that are not finite
stops the run, named: ``robot r3: its law agents.ros2_bridge:Ros2Bridge raised ...``. Only
kinematic robots (commanded in v, w) can be bridged; a dynamic one is refused by
``formation check``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any, ClassVar

from agents.contract import LawParams, Observation, Output, Stateless
from agents.ros2_env import need_rclpy
from scenarios.schema import Scenario

NODE_SHARE = 0.8  # of run.tick_timeout_s, what the bridge waits for its node's answer
FREE_TAKES = 8  # free-running: messages a tick takes at most from the node's topics
SHORTHAND = "ros2"  # law = "ros2" in a scenario names this law (scenarios.controllers)


class NodeError(RuntimeError):
    """The ROS 2 node's answer cannot be used (none in time, another stamp, not finite)."""


def stamp_ns(k: int, dt: float) -> int:
    """Tick k's simulation time in nanoseconds (ROS's sec, nanosec: divmod by 10**9)."""
    return int(round(k * dt * 1e9))


def observation_entries(obs: Observation) -> tuple[list[str], list[float]]:
    """An observation as the names and values of its JointState (docs/ros2.md): its own state,
    each neighbour's (in the order the law sees them), the reference and its motion."""
    names: list[str] = ["tick", "t"]
    values: list[float] = [float(obs.tick), obs.t_s]

    def add(prefix: str, struct: Any) -> None:
        for field in struct.__struct_fields__:
            names.append(prefix + field)
            values.append(float(getattr(struct, field)))

    add("", obs.own)
    for j, nb in obs.neighbours.items():
        add(f"{j}/", nb.state)
        names.append(f"{j}/stamp_tick")
        values.append(float(nb.stamp_tick))
        for key, value in nb.extra.items():
            if isinstance(value, (int, float)):
                names.append(f"{j}/extra/{key}")
                values.append(float(value))
    if obs.reference is not None:
        add("reference/", obs.reference)
    if obs.motion is not None:
        add("motion/", obs.motion)
    return names, values


class Ros2Bridge(Stateless):
    """The agent's side of a robot whose law is a ROS 2 node."""

    PARAMS: ClassVar[Mapping[str, Any]] = {"telemetry": ""}
    KEEPS_OTHER_PARAMS: ClassVar[bool] = True  # the node's own (alpha, ...), kept for the record
    uses_reference_motion: ClassVar[bool] = True
    runs_outside: ClassVar[bool] = True  # (the law is the node's: formation check cannot run it)

    def __init__(self, scenario: Scenario, robot_id: str) -> None:
        self.robot = robot_id
        self.dt = scenario.time.dt_s
        # (shorter than the run's own deadline, so that the run names the node, not a late agent)
        self.timeout_s = NODE_SHARE * scenario.run.tick_timeout_s
        self.free = scenario.run.free_running
        names = LawParams(scenario, robot_id).text("telemetry")
        self.telemetry_names = [n.strip() for n in names.split(",") if n.strip()]
        rclpy = need_rclpy()
        from geometry_msgs.msg import Twist, TwistStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        self.JointState = JointState
        self.rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f"formation_bridge_{robot_id}", context=self.context)
        qos = QoSProfile(  # (transient local: a node that joins late still gets tick 0's)
            depth=100,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.pub = self.node.create_publisher(JointState, f"/{robot_id}/observation", qos)
        # (what the node sends: volatile, which every publisher's durability matches)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.commands: dict[int, tuple[float, float]] = {}  # stamp (ns) -> (v, w)
        self.telemetry: dict[int, dict[str, float]] = {}
        self.newest: tuple[float, float] = (0.0, 0.0)  # (free-running)
        topic = f"/{robot_id}/cmd_vel"
        self.node.create_subscription(TwistStamped, topic, self._on_stamped, qos)
        if self.free:  # (DDS takes one type a topic: the plain one has a name of its own)
            self.node.create_subscription(Twist, f"{topic}_unstamped", self._on_twist, qos)
        if self.telemetry_names:
            self.node.create_subscription(
                JointState, f"/{robot_id}/telemetry", self._on_telemetry, qos
            )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    @classmethod
    def build(cls, scenario: Scenario, robot_id: str) -> Ros2Bridge:
        return cls(scenario, robot_id)

    @classmethod
    def check(cls, scenario: Scenario, robot_id: str) -> list[str]:
        model = scenario.robot(robot_id).model
        if model == "kinematic":
            return []
        drives = "kinematic robots (v, w from geometry_msgs/TwistStamped)"
        return [f"law {SHORTHAND!r} drives {drives}; robot {robot_id} is {model}"]

    # --- what the node sends -------------------------------------------------------------
    def _on_stamped(self, msg: Any) -> None:
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        u = (float(msg.twist.linear.x), float(msg.twist.angular.z))
        self.commands[ns] = u
        self.newest = u

    def _on_twist(self, msg: Any) -> None:
        self.newest = (float(msg.linear.x), float(msg.angular.z))

    def _on_telemetry(self, msg: Any) -> None:
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.telemetry[ns] = {str(n): float(v) for n, v in zip(msg.name, msg.position)}

    # --- a tick --------------------------------------------------------------------------
    def update(self, state: None, obs: Observation) -> tuple[None, Output]:
        ns = stamp_ns(obs.tick, self.dt)
        out = self.JointState()
        out.header.stamp.sec, out.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        out.header.frame_id = "odom"
        out.name, out.position = observation_entries(obs)
        self.pub.publish(out)
        if self.free:
            for _ in range(FREE_TAKES):  # (what came since the last tick; the newest wins)
                self.executor.spin_once(timeout_sec=0.0)
            return None, Output(self._finite(self.newest, obs.tick))
        u, telemetry = self._wait_for(ns, obs.tick)
        return None, Output(u, telemetry)

    def _wait_for(self, ns: int, k: int) -> tuple[tuple[float, float], dict[str, float]]:
        """The node's command (and telemetry) stamped tick k's time."""
        end = time.monotonic() + self.timeout_s
        while True:
            wrong = next((stamp for stamp in self.commands if stamp != ns), None)
            if wrong is not None:  # (for a tick before: a second answer; after: not yet asked)
                raise NodeError(
                    f"its ROS 2 node sent /{self.robot}/cmd_vel stamped {wrong / 1e9:.9g} s "
                    f"at tick {k}, whose time is {ns / 1e9:.9g} s"
                )
            u = self.commands.get(ns)
            if u is not None:
                self._finite(u, k)
            tel = self.telemetry.get(ns) if self.telemetry_names else {}
            if u is not None and tel is not None:
                del self.commands[ns]
                self.telemetry.pop(ns, None)
                picked = {name: tel[name] for name in self.telemetry_names if name in tel}
                return u, picked
            left = end - time.monotonic()
            if left <= 0:
                what = f"/{self.robot}/cmd_vel" if u is None else f"/{self.robot}/telemetry"
                raise NodeError(
                    f"its ROS 2 node sent no {what} stamped {ns / 1e9:.9g} s (tick {k}) within "
                    f"{self.timeout_s:g} s ({NODE_SHARE:g} of run.tick_timeout_s)"
                )
            self.executor.spin_once(timeout_sec=min(left, 0.1))

    def _finite(self, u: tuple[float, float], k: int) -> tuple[float, float]:
        if not all(math.isfinite(x) for x in u):
            raise NodeError(f"its ROS 2 node sent a command that is not finite at tick {k}: {u}")
        return u

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)
