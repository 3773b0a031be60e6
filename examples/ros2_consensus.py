"""Law 3.A (consensus with a virtual leader) as ROS 2 nodes: one rclpy node per robot, working
from the topics alone, as a controller of your own would.

    formation run ch3_consensus --set 'robots.r3.controller.law="ros2"' \\
        --set 'robots.r3.controller.telemetry="s_x,s_y"' --out runs/r3-ros &
    python examples/ros2_consensus.py ch3_consensus --robots r3

Each node takes its robot's observation of tick k from ``/<robot>/observation``
(``sensor_msgs/JointState`` stamped with tick k's time: its own front point, each neighbour's,
the reference's if pinned, the reference's planned motion; docs/ros2.md), computes

    s_i = sum_j ((p_i - c_i) - (p_j - c_j)) + b_i ((p_i - c_i) - r0)
    u_i = dr0/dt - alpha s_i,     (v, w) = the unicycle inputs that move the front point by u_i

and answers with ``geometry_msgs/TwistStamped`` on ``/<robot>/cmd_vel`` carrying the same stamp
(and ``s_x``, ``s_y`` on ``/<robot>/telemetry``). Only its gain and the pattern (the slots c_i)
come from the scenario, read once as a node reads its parameters. The arithmetic is the
project's law's, operation for operation, so that a run driven by these nodes gives the same
ticks as the built-in law, bit for bit. The nodes run in the environment the run uses: the same
``ROS_DOMAIN_ID`` (the run prints it; set it for both) and ``ROS_AUTOMATIC_DISCOVERY_RANGE``.
"""

from __future__ import annotations

import argparse
import math
from typing import Any


class ConsensusNode:
    """One robot's law 3.A over ROS 2."""

    def __init__(self, context: Any, robot: str, params: dict[str, Any]) -> None:
        import rclpy
        from geometry_msgs.msg import TwistStamped
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        self.robot, self.p = robot, params
        self.TwistStamped, self.JointState = TwistStamped, JointState
        self.node = rclpy.create_node(f"consensus_{robot}", context=context)
        qos = QoSProfile(
            depth=100,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.cmd = self.node.create_publisher(TwistStamped, f"/{robot}/cmd_vel", qos)
        self.tel = self.node.create_publisher(JointState, f"/{robot}/telemetry", qos)
        self.node.create_subscription(JointState, f"/{robot}/observation", self.on_obs, qos)

    def on_obs(self, msg: Any) -> None:
        names = list(msg.name)
        obs = dict(zip(names, msg.position))
        p = self.p
        # s_i: the consensus error, over the neighbours in the order the observation lists them
        xi_x = obs["x_m"] - p["offset"][0]
        xi_y = obs["y_m"] - p["offset"][1]
        sx = sy = 0.0
        for name in names:
            j, _, field = name.partition("/")
            if field != "x_m" or j in ("reference", "motion") or j not in p["offsets"]:
                continue
            pj = p["offsets"][j]
            sx += xi_x - (obs[f"{j}/x_m"] - pj[0])
            sy += xi_y - (obs[f"{j}/y_m"] - pj[1])
        if p["pinned"] and "reference/x_m" in obs:
            sx += xi_x - obs["reference/x_m"]
            sy += xi_y - obs["reference/y_m"]
        # dr0/dt: the reference's front-point velocity from its planned heading, v0 and w0
        rdx = rdy = 0.0
        if "motion/theta_rad" in obs:
            th0, v0 = obs["motion/theta_rad"], obs["motion/v_mps"]
            dw0 = p["reference_d"] * obs["motion/w_radps"]
            c, s = math.cos(th0), math.sin(th0)
            rdx, rdy = c * v0 - s * dw0, s * v0 + c * dw0
        ux = rdx - p["alpha"] * sx
        uy = rdy - p["alpha"] * sy
        # the unicycle's (v, w) that move its front point (d ahead of the axle) by (ux, uy)
        c, s = math.cos(obs["theta_rad"]), math.sin(obs["theta_rad"])
        v, w = c * ux + s * uy, (-s * ux + c * uy) / p["d"]
        tel = self.JointState()
        tel.header.stamp = msg.header.stamp
        tel.name, tel.position = ["s_x", "s_y"], [sx, sy]
        self.tel.publish(tel)
        out = self.TwistStamped()
        out.header.stamp = msg.header.stamp  # (the tick it answers)
        out.header.frame_id = f"{self.robot}/base_link"
        out.twist.linear.x, out.twist.angular.z = v, w
        self.cmd.publish(out)


def parameters(scenario: Any, robot: str) -> dict[str, Any]:
    """What the node takes from the scenario: its gain, its slot and its neighbours', whether it
    is pinned, its front-point offset and the reference's."""

    def slot(rid: str) -> tuple[float, float]:
        return tuple(scenario.robot(rid).offset or (0.0, 0.0))  # type: ignore[return-value]

    spec = scenario.robot(robot)
    return {
        "alpha": float(spec.controller.params.get("alpha", 1.0)),
        "offset": slot(robot),
        "offsets": {j: slot(j) for j in scenario.neighbours[robot]},
        "pinned": scenario.is_pinned(robot),
        "d": float(spec.params["d_m"]),
        "reference_d": scenario.reference.d_m,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", help="the scenario the run uses (a file or a shipped name)")
    ap.add_argument("--robots", nargs="+", required=True, help="the robots to drive")
    ap.add_argument(
        "--alpha", type=float, default=None, help="the gain (default: the scenario's law's)"
    )
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from scenarios import load_scenario

    # the scenario as the built-in law reads it (the robots the run bridges say law = "ros2")
    scenario = load_scenario(args.scenario, args.overrides)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes = []
    for robot in args.robots:
        p = parameters(scenario, robot)
        if args.alpha is not None:
            p["alpha"] = args.alpha
        nodes.append(ConsensusNode(context, robot, p))
        executor.add_node(nodes[-1].node)
    try:
        executor.spin()
    except KeyboardInterrupt:
        pass
    finally:
        executor.shutdown()
        for n in nodes:
            n.node.destroy_node()
        rclpy.shutdown(context=context)


if __name__ == "__main__":
    main()
