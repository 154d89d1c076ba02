"""Config of the TIAGo++ arm driver over ROS 2 (registered type ``tiago_ros2``).

The driver talks to the robot's ``joint_trajectory_controller`` s through Zenoh with CDR
payloads: through ``zenoh-bridge-ros2dds`` on the robot (``transport: bridge``, the recommended
set-up: no attachment, no type hash; eclipse-zenoh/zenoh-plugin-ros2dds) or directly to
``rmw_zenoh`` nodes (``transport: rmw_zenoh``: type names, type hashes and a per-sample
attachment; ros2/rmw_zenoh ``docs/design.md``). Controller and topic names are PAL's
(``arm_<side>_controller``, ``joint_states``; pal-robotics/tiago_dual_robot
``tiago_dual_controller_configuration``). See ``drivers/tiago_ros2/README.md``.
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
#: End effectors the driver can open and close (``none``: no gripper commands).
GRIPPERS: tuple[str, ...] = ("none", "pal_gripper", "hey5")
#: Zenoh session modes towards the robot (a client needs a router or peer to connect to).
ZENOH_MODES: tuple[str, ...] = ("client", "peer")
_ROS_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")


@dataclass(frozen=True, kw_only=True)
class TiagoRos2Config(DriverConfig):
    """How to reach and drive a TIAGo++'s arms through ROS 2 over Zenoh.

    Attributes:
        connect: Zenoh endpoints of the robot's bridge or router, e.g.
            ``[tcp/10.68.0.1:7447]`` (zenoh-bridge-ros2dds and rmw_zenohd listen on 7447);
            required.
        transport: ``bridge`` (zenoh-bridge-ros2dds) or ``rmw_zenoh``.
        ros_distro: ``humble`` or ``jazzy``: the rmw_zenoh key's type-hash chunk
            (``TypeHashNotSupported`` on Humble, the RIHS01 hash on Jazzy); unused by the bridge.
        domain_id: ROS 2 domain id (rmw_zenoh keys start with it), 0..232.
        namespace: ``/`` for none, e.g. ``/tiago``: with ``bridge`` the bridge's own
            ``namespace`` setting, with ``rmw_zenoh`` the robot's ROS namespace; either way it
            prefixes every key.
        arms: Arm sides commanded, ``left`` and/or ``right``. The other arm is never sent a
            command (its controller holds it); its measured joints are still reported.
        controller: Controller name pattern, ``{side}`` is replaced by the arm's side.
        command_topic: ``joint_trajectory`` or PAL's self-collision-checked ``safe_command``.
        joint_states_topic: Topic of the measured joint states.
        point_time_s: ``time_from_start`` of the single trajectory point sent each cycle [s].
        robot_cmd_timeout_s: The controller's own ``cmd_timeout`` configured on the robot [s]
            (the robot-side watchdog: the JTC holds once this long has passed after the end of
            the last trajectory). ros2_controllers' JTC ignores a ``cmd_timeout`` that is not
            above its ``constraints.goal_time`` (0.6 s in PAL's ``arm_<side>_controller.yaml``)
            and its default 0 disables it, so the robot must be configured with this value.
            The driver does not send it; the fake TIAGo applies it.
        zenoh_mode: ``client`` (default: talk through the robot's bridge or router only) or
            ``peer``.
        connect_timeout_s: How long opening the Zenoh session may take before the endpoint
            counts as unreachable [s], (0, 30].
        state_timeout_s: How long :meth:`connect` (and the probe) waits for the first complete
            ``joint_states`` message [s], (0, 30]. The control loop's own staleness limit is
            the driver host's ``state_timeout_s``.
        controller_timeout_s: How long :meth:`connect` waits for each commanded arm's
            controller to subscribe to its command topic [s], (0, 30].
        start_tolerance_rad: The first command after connecting (or after a cleared fault) is
            refused if a commanded joint is further than this from its measured position
            [rad], (0, 0.5].
        send_velocities: Put the commanded velocities into each trajectory point (the JTC then
            interpolates cubically). Off by default: ros2_controllers' JTC rejects a trajectory
            whose last point has a non-zero velocity unless the robot sets
            ``allow_nonzero_velocity_at_trajectory_end: true``.
        gripper: ``none``, ``pal_gripper`` (PAL's parallel gripper) or ``hey5`` (PAL's Hey5
            hand), commanded on each commanded arm's side by :meth:`set_gripper`.
        gripper_controller: Gripper controller name pattern with ``{side}``; empty means PAL's
            (``gripper_{side}_controller`` or ``hand_{side}_controller``).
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
    robot_cmd_timeout_s: float = 1.0
    zenoh_mode: str = "client"
    connect_timeout_s: float = 3.0
    state_timeout_s: float = 2.0
    controller_timeout_s: float = 2.0
    start_tolerance_rad: float = 0.05
    send_velocities: bool = False
    gripper: str = "none"
    gripper_controller: str = ""

    def __post_init__(self) -> None:
        from xcontrol.bus.session import parse_endpoint

        object.__setattr__(self, "connect", tuple(self.connect))
        object.__setattr__(self, "arms", tuple(self.arms))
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
        arms = self.arms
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
        for key, hi in (("point_time_s", 1.0), ("robot_cmd_timeout_s", 5.0),
                        ("connect_timeout_s", 30.0), ("state_timeout_s", 30.0),
                        ("controller_timeout_s", 30.0)):
            v = getattr(self, key)
            if not (math.isfinite(v) and 0.0 < v <= hi):
                hint = " (it looks like ms; the unit is s)" if v > hi else ""
                raise ConfigError(f"tiago_ros2.{key}: must be in (0, {hi}] [s], got {v}{hint}")
        tol = self.start_tolerance_rad
        if not (math.isfinite(tol) and 0.0 < tol <= 0.5):
            hint = " (it looks like degrees; the unit is rad)" if tol > 0.5 else ""
            raise ConfigError(f"tiago_ros2.start_tolerance_rad: must be in (0, 0.5] [rad], got "
                              f"{tol}{hint}")
        if self.zenoh_mode not in ZENOH_MODES:
            raise ConfigError(f"tiago_ros2.zenoh_mode: {self.zenoh_mode!r} is not one of "
                              f"{', '.join(ZENOH_MODES)}")
        if self.gripper not in GRIPPERS:
            raise ConfigError(f"tiago_ros2.gripper: {self.gripper!r} is not one of "
                              f"{', '.join(GRIPPERS)}")
        gc = self.gripper_controller
        if gc and ("{side}" not in gc or not _ROS_NAME.fullmatch(gc.replace("{side}", "left"))):
            raise ConfigError(f"tiago_ros2.gripper_controller: {gc!r} must be empty or a ROS "
                              "name containing '{side}' (e.g. gripper_{side}_controller)")
