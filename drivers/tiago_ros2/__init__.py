"""The TIAGo++ arms over ROS 2 (registered type ``tiago_ros2``): CDR over Zenoh, no ROS needed.

Importing this package registers :class:`TiagoRos2Driver` (``@register_driver("tiago_ros2")``).
It streams ``trajectory_msgs/msg/JointTrajectory`` to PAL's ``arm_<side>_controller`` s and reads
``sensor_msgs/msg/JointState`` from ``joint_states``, through ``zenoh-bridge-ros2dds`` on the
robot (``transport: bridge``) or directly to ``rmw_zenoh`` nodes (``transport: rmw_zenoh``); the
config is :class:`TiagoRos2Config`. :mod:`xcontrol.drivers.tiago_ros2.fake` is a fake TIAGo
(a Zenoh peer speaking the same wire format) for tests and closed-loop runs without hardware::

    python -m xcontrol.drivers.tiago_ros2.fake --listen tcp/127.0.0.1:7447 --transport bridge

rosbags (xcontrol's ``hardware`` extra) is imported only when the driver connects.
"""

from __future__ import annotations

from xcontrol.drivers.tiago_ros2.config_tiago_ros2 import TiagoRos2Config
from xcontrol.drivers.tiago_ros2.tiago_ros2 import TiagoRos2Driver

__all__ = ["TiagoRos2Config", "TiagoRos2Driver"]
