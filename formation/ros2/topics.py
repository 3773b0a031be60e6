"""A run's trace as ROS 2 messages (docs/ros2.md has the table):

    /clock                       rosgraph_msgs/Clock             the simulation time of the tick
    /<ns>/<robot>/odom           nav_msgs/Odometry               each robot at every tick
    /<ns>/reference/odom         nav_msgs/Odometry               the virtual leader (if any)
    /<ns>/formation/markers      visualization_msgs/MarkerArray  links, slots, reference, names

Frames: every pose is in ``odom``, the scenario's world frame (x east, y north, metres, angles
counter-clockwise). An odometry message's child frame is ``<robot>/base_link`` at the robot's
axle midpoint, x along its heading: the point ROS users expect of a base_link. The project's
own point, the front point that the laws control, is ``d_m`` ahead of it along x (the scenario's
``d_m`` of that robot). The twist is the robot's own (v along x, w about z) in its base_link.
Stamps are simulation time: tick k at k*dt from 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from formation.observe.layout import LINK_COLOURS, RunLayout

ODOM_FRAME = "odom"


def stamp_of(k: int, dt: float) -> tuple[int, int]:
    """Tick k's time as ROS's (sec, nanosec)."""
    ns = int(round(k * dt * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


class Topics:
    """The messages of each tick of a run, for a namespace (``""``: none)."""

    def __init__(self, layout: RunLayout, namespace: str = "") -> None:
        from geometry_msgs.msg import Point
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import ColorRGBA
        from visualization_msgs.msg import Marker, MarkerArray

        self.Point, self.Odometry, self.Clock, self.ColorRGBA = Point, Odometry, Clock, ColorRGBA
        self.Marker, self.MarkerArray = Marker, MarkerArray
        self.layout = layout
        self.ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        scenario = layout.scenario
        self.d = [float(scenario.robot(r).params.get("d_m", 0.0)) for r in layout.robots]
        self.reference_d = scenario.reference.d_m if scenario.reference is not None else 0.0
        self._messages: dict[str, Any] = {}  # each topic's message, made once

    # --- names ---------------------------------------------------------------------------
    def odom_topic(self, robot: str) -> str:
        return f"{self.ns}/{robot}/odom"

    @property
    def markers_topic(self) -> str:
        return f"{self.ns}/formation/markers"

    def all_topics(self) -> list[tuple[str, Any]]:
        """Every topic of the run and its message type."""
        out: list[tuple[str, Any]] = [("/clock", self.Clock)]
        out += [(self.odom_topic(r), self.Odometry) for r in self.layout.robots]
        if self.layout.scenario.reference is not None:
            out.append((self.odom_topic("reference"), self.Odometry))
        out.append((self.markers_topic, self.MarkerArray))
        return out

    # --- messages --------------------------------------------------------------------------
    # (made once and changed in place at each tick: a message's making costs more than its
    # sending, and publishing serialises it at once)
    def tick(self, rec: dict[str, Any]) -> list[tuple[str, Any]]:
        """The messages of a trace's tick record, by topic."""
        k = int(rec["k"])
        sec, nsec = stamp_of(k, self.layout.dt)
        clock = self._made("/clock", self.Clock)
        clock.clock.sec, clock.clock.nanosec = sec, nsec
        out: list[tuple[str, Any]] = [("/clock", clock)]
        states = rec.get("x") or []
        for rid, d, s in zip(self.layout.robots, self.d, states):
            out.append((self.odom_topic(rid), self.odometry(rid, s, d, sec, nsec)))
        ref = rec.get("ref")
        if ref is not None:
            odom = self.odometry("reference", ref, self.reference_d, sec, nsec)
            out.append((self.odom_topic("reference"), odom))
        out.append((self.markers_topic, self.markers(k, float(rec["t"]), states, ref, sec, nsec)))
        return out

    def _made(self, name: str, kind: Any) -> Any:
        m = self._messages.get(name)
        if m is None:
            m = self._messages[name] = kind()
        return m

    def odometry(self, robot: str, s: Sequence[float], d: float, sec: int, nsec: int) -> Any:
        """A robot's state (its front point x, y, heading, v, w) as the odometry of its axle
        midpoint."""
        m = self._messages.get(robot)
        if m is None:
            m = self._messages[robot] = self.Odometry()
            m.header.frame_id = ODOM_FRAME
            m.child_frame_id = f"{robot}/base_link"
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        x, y, th = float(s[0]), float(s[1]), float(s[2])
        pose = m.pose.pose
        pose.position.x = x - d * math.cos(th)
        pose.position.y = y - d * math.sin(th)
        pose.orientation.z = math.sin(th / 2)
        pose.orientation.w = math.cos(th / 2)
        if len(s) > 4:
            m.twist.twist.linear.x = float(s[3])
            m.twist.twist.angular.z = float(s[4])
        return m

    def _marker(self, ns: str, ident: int, kind: int) -> Any:
        m = self.Marker()
        m.header.frame_id = ODOM_FRAME
        m.ns, m.id, m.type, m.action = ns, ident, kind, self.Marker.ADD
        m.pose.orientation.w = 1.0
        return m

    def _colour(self, r: float, g: float, b: float, a: float) -> Any:
        c = self.ColorRGBA()
        c.r, c.g, c.b, c.a = r, g, b, a
        return c

    def _point(self, x: float, y: float, z: float = 0.0) -> Any:
        p = self.Point()
        p.x, p.y, p.z = float(x), float(y), z
        return p

    def _marker_array(self) -> Any:
        """The markers, made once: the links, the reference, the slots, the names."""
        M, lay = self.Marker, self.layout
        links = self._marker("links", 0, M.LINE_LIST)
        links.scale.x = 0.04
        links.points = [self._point(0.0, 0.0) for _ in range(2 * len(lay.edges))]
        links.colors = [self._colour(*LINK_COLOURS[0]) for _ in range(2 * len(lay.edges))]
        markers = [links]
        if lay.scenario.reference is not None:
            arrow = self._marker("reference", 0, M.ARROW)
            arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.4, 0.08, 0.08
            arrow.color = self._colour(0.1, 0.1, 0.1, 1.0)
            markers.append(arrow)
            if lay.offsets is not None:
                slots = self._marker("slots", 0, M.SPHERE_LIST)
                slots.scale.x = slots.scale.y = slots.scale.z = 0.15
                slots.color = self._colour(0.2, 0.4, 0.8, 0.5)
                slots.points = [self._point(0.0, 0.0) for _ in lay.offsets]
                markers.append(slots)
        for i, rid in enumerate(lay.named):  # (past MANY_ROBOTS, a few pinned ones)
            text = self._marker("names", i, M.TEXT_VIEW_FACING)
            text.scale.z = 0.25
            text.color = self._colour(0.1, 0.1, 0.1, 1.0)
            text.text = rid
            markers.append(text)
        array = self.MarkerArray()
        array.markers = markers
        return array

    def markers(
        self,
        k: int,
        t: float,
        states: Sequence[Sequence[float]],
        ref: Sequence[float] | None,
        sec: int,
        nsec: int,
    ) -> Any:
        """The links (coloured as the network treated them at tick k, as the viewer does), the
        pattern's slots about the reference, the reference, and the robots' names (every one,
        or past MANY_ROBOTS a few pinned ones': a thousand names would hide the formation)."""
        array = self._messages.get("markers")
        if array is None:
            array = self._messages["markers"] = self._marker_array()
        lay = self.layout
        where = {rid: (s[0], s[1]) for rid, s in zip(lay.robots, states)}
        for m in array.markers:
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
        links = array.markers[0]
        statuses = lay.links.statuses(lay.edges, k, t)
        for e, (a, b) in enumerate(lay.edges):
            rgba = LINK_COLOURS[statuses[e]]
            for end, rid in ((2 * e, a), (2 * e + 1, b)):
                p, c = links.points[end], links.colors[end]
                p.x, p.y = float(where[rid][0]), float(where[rid][1])
                c.r, c.g, c.b, c.a = rgba
        rest = array.markers[1:]
        if lay.scenario.reference is not None:
            arrow, rest = rest[0], rest[1:]
            if ref is not None:
                arrow.pose.position.x, arrow.pose.position.y = float(ref[0]), float(ref[1])
                arrow.pose.orientation.z = math.sin(ref[2] / 2)
                arrow.pose.orientation.w = math.cos(ref[2] / 2)
            if lay.offsets is not None:
                slots, rest = rest[0], rest[1:]
                if ref is not None:
                    for p, o in zip(slots.points, lay.offsets):
                        p.x, p.y = float(ref[0] + o[0]), float(ref[1] + o[1])
        for text, rid in zip(rest, lay.named):
            x, y = where[rid]
            text.pose.position.x, text.pose.position.y = float(x), float(y + 0.3)
            text.pose.position.z = 0.1
        return array
