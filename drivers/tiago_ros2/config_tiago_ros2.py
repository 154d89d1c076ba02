"""Config of the TIAGo(-SEA) arm driver over ROS 2 (registered type ``tiago_ros2``).

The driver talks to the robot's ``joint_trajectory_controller`` s through Zenoh, with CDR
payloads (/work/shared/facts/hardware.md 3): through ``zenoh-bridge-ros2dds`` on the robot
(``transport: bridge``, the recommended set-up: no attachment, no type hash) or directly to
``rmw_zenoh`` nodes (``transport: rmw_zenoh``, needs the distro's type hashes). Controller and
topic names are PAL's (``arm_<side>_controller``, ``joint_states``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from xcontrol.control.driver import DriverConfig
from xcontrol.errors import ConfigError

TRANSPORTS: tuple[str, ...] = ("bridge", "rmw_zenoh")
ROS_DISTROS: tuple[str, ...] = ("humble", "jazzy")
COMMAND_TOPICS: tuple[str, ...] = ("joint_trajectory", "safe_command")
SIDES: tuple[str, ...] = ("left", "right")
_ROS_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")


@dataclass(frozen=True, kw_only=True)
class TiagoRos2Config(DriverConfig):
    """How to reach and drive a TIAGo's arms through ROS 2 over Zenoh.

    Attributes:
        connect: Zenoh endpoints of the robot's bridge or router, e.g.
            ``[tcp/10.68.0.1:7447]`` (the bridge listens on 7447); required.
        transport: ``bridge`` (zenoh-bridge-ros2dds) or ``rmw_zenoh``.
        ros_distro: ``humble`` or ``jazzy`` (the rmw_zenoh key's type hashes differ).
        domain_id: ROS 2 domain id (rmw_zenoh keys start with it), 0..232.
        namespace: The bridge's ROS namespace (``/`` for none), e.g. ``/tiago``.
        arms: Arm sides commanded, ``left`` and/or ``right``.
        controller: Controller name pattern, ``{side}`` is replaced by the arm's side.
        command_topic: ``joint_trajectory`` or PAL's self-collision-checked ``safe_command``.
        joint_states_topic: Topic of the measured joint states.
        point_time_s: ``time_from_start`` of the single trajectory point sent each cycle [s].
        robot_cmd_timeout_s: The controller's own ``cmd_timeout`` configured on the robot [s]
            (the robot-side watchdog; PAL's JTC default 0 disables it, so it must be set).
    """

    connect: tuple[str, ...]
    transport: str = "bridge"
    ros_distro: str = "humble"
    domain_id: int = 0
    namespace: str = "/"
    arms: tuple[str, ...] = ("left", "right")
    controller: str = "arm_{side}_controller"
    command_topic: str = "joint_trajectory"
    joint_states_topic: str = "joint_states"
    point_time_s: float = 0.05
    robot_cmd_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        from xcontrol.bus.session import parse_endpoint

        if not self.connect:
            raise ConfigError("tiago_ros2.connect: needs the robot's Zenoh endpoint, e.g. "
                              "[tcp/10.68.0.1:7447]")
        for i, text in enumerate(self.connect):
            ep = parse_endpoint(text, f"tiago_ros2.connect[{i}]")
            if ep.port == 0 or ep.is_wildcard:
                raise ConfigError(f"tiago_ros2.connect[{i}]: {text!r} must name the robot's "
                                  "address and port")
        if self.transport not in TRANSPORTS:
            raise ConfigError(f"tiago_ros2.transport: {self.transport!r} is not one of "
                              f"{', '.join(TRANSPORTS)}")
        if self.ros_distro not in ROS_DISTROS:
            raise ConfigError(f"tiago_ros2.ros_distro: {self.ros_distro!r} is not one of "
                              f"{', '.join(ROS_DISTROS)}")
        if not 0 <= self.domain_id <= 232:
            raise ConfigError(f"tiago_ros2.domain_id: must be in [0, 232], got {self.domain_id}")
        ns = self.namespace
        if not ns.startswith("/") or (ns != "/" and not _ROS_NAME.fullmatch(ns[1:])):
            raise ConfigError(f"tiago_ros2.namespace: {ns!r} is not a ROS namespace ('/' or "
                              "'/name', letters, digits and '_')")
        arms = tuple(self.arms)
        if not arms or any(a not in SIDES for a in arms) or len(set(arms)) != len(arms):
            raise ConfigError(f"tiago_ros2.arms: {list(arms)} must be distinct sides from "
                              f"{', '.join(SIDES)}")
        if "{side}" not in self.controller or not _ROS_NAME.fullmatch(
                self.controller.replace("{side}", "left")):
            raise ConfigError(f"tiago_ros2.controller: {self.controller!r} must be a ROS name "
                              "containing '{side}' (e.g. arm_{side}_controller)")
        if self.command_topic not in COMMAND_TOPICS:
            raise ConfigError(f"tiago_ros2.command_topic: {self.command_topic!r} is not one of "
                              f"{', '.join(COMMAND_TOPICS)}")
        if not _ROS_NAME.fullmatch(self.joint_states_topic):
            raise ConfigError(f"tiago_ros2.joint_states_topic: {self.joint_states_topic!r} is "
                              "not a ROS topic name")
        for key, hi in (("point_time_s", 1.0), ("robot_cmd_timeout_s", 5.0)):
            v = getattr(self, key)
            if not (math.isfinite(v) and 0.0 < v <= hi):
                hint = " (it looks like ms; the unit is s)" if v > hi else ""
                raise ConfigError(f"tiago_ros2.{key}: must be in (0, {hi}] [s], got {v}{hint}")
