"""The formation in ROS 2: a run's robots, reference and graph published as ROS 2 topics
(``formation run --ros2``, ``formation ros2 RUN_DIR``), and the environment every ROS process
of the project runs in (loopback discovery, a domain of its own). See docs/ros2.md."""
