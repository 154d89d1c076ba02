"""ROS 2 over Zenoh without a ROS installation: key expressions, CDR messages, attachments.

Shared by the driver (:mod:`xcontrol.drivers.tiago_ros2.tiago_ros2`) and the fake TIAGo
(:mod:`xcontrol.drivers.tiago_ros2.fake`), so both sides of every test speak the wire format
defined here, and the tests check it against the vendor documents independently.

Key expressions (:func:`topic_key`):

* ``bridge`` (zenoh-bridge-ros2dds): the ROS 2 name without its leading ``/``, prefixed with the
  bridge's ``namespace`` unless that is ``/`` (eclipse-zenoh/zenoh-plugin-ros2dds
  ``src/ros2_utils.rs``, ``ros2_name_to_key_expr``): ``/arm_right_controller/joint_trajectory``
  is ``arm_right_controller/joint_trajectory``, or ``tiago/arm_right_controller/joint_trajectory``
  with ``namespace: /tiago``. The payload is the DDS sample as is: CDR with its 4-byte
  encapsulation header; no attachment, no type hash.
* ``rmw_zenoh``: ``<domain_id>/<fully qualified name>/<DDS type name>/<type hash>``
  (ros2/rmw_zenoh ``docs/design.md``, "Topic and Service name mapping to Zenoh key
  expressions"), e.g. ``0/arm_right_controller/joint_trajectory/
  trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_179b...``. The DDS type name is
  ``<package>::msg::dds_::<Name>_`` (rmw_zenoh ``type_support_common.cpp``,
  ``_create_type_name``); the hash is rosidl's RIHS01 type hash (which the design doc cites
  as REP-2016) on Jazzy and later, computed here by rosbags' ``Typestore.hash_rihs01``, and
  the constant ``TypeHashNotSupported`` on Humble (rmw_zenoh's humble branch,
  ``rmw_publisher_data.cpp``: "Humble doesn't support type hash").
  Every sample carries an attachment (:class:`Attachment`) that rmw_zenoh requires (its
  subscription drops a sample without one: "Unable to obtain attachment").

CDR comes from rosbags (``Typestore.serialize_cdr`` / ``deserialize_cdr``), never by hand.
rosbags is imported lazily (it is in xcontrol's ``hardware`` extra), when a :class:`Codec` is
made.
"""

from __future__ import annotations

import functools
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from xcontrol.errors import DriverError

#: ROS 2 message types used.
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
JOINT_STATE = "sensor_msgs/msg/JointState"
#: The type-hash chunk of rmw_zenoh keys on Humble (no type hashes before Iron).
HUMBLE_TYPE_HASH = "TypeHashNotSupported"
#: Length of the publisher GID in an rmw_zenoh attachment [bytes] ("currently always 16").
GID_BYTES = 16
#: Length of an encoded rmw_zenoh attachment: int64 + int64 + LEB128 length 16 + 16 bytes.
ATTACHMENT_BYTES = 33
#: The CDR little-endian encapsulation header every DDS / rmw_zenoh payload starts with.
CDR_LE_HEADER = b"\x00\x01\x00\x00"
_STORES = {"humble": "ROS2_HUMBLE", "jazzy": "ROS2_JAZZY"}


# ------------------------------------------------------------------------- TIAGo++ names
def arm_joints(side: str) -> tuple[str, ...]:
    """The joints of PAL's ``arm_<side>_controller``, in the controller's order.

    pal-robotics/tiago_dual_robot ``tiago_dual_controller_configuration/config/
    arm_<side>_controller.yaml``: ``arm_<side>_1_joint`` .. ``arm_<side>_7_joint``.
    """
    return tuple(f"arm_{side}_{i}_joint" for i in range(1, 8))


@dataclass(frozen=True)
class GripperSpec:
    """One of PAL's end effectors, commanded through its joint trajectory controller.

    Attributes:
        controller: Default controller name pattern (``{side}`` replaced).
        joints: Joint name patterns, in the controller's order.
        open_points: ``(time_from_start [s], positions)`` of the opening trajectory, positions
            in ``joints`` order [m] (gripper fingers) or [rad] (Hey5 actuators).
        close_points: The same for closing.
    """

    controller: str
    joints: tuple[str, ...]
    open_points: tuple[tuple[float, tuple[float, ...]], ...]
    close_points: tuple[tuple[float, tuple[float, ...]], ...]

    def joint_names(self, side: str) -> tuple[str, ...]:
        """The joint names on ``side``."""
        return tuple(j.format(side=side) for j in self.joints)


#: The end effectors of ``TiagoRos2Config.gripper``. PAL gripper: controller and joint order of
#: pal-robotics/pal_gripper ``pal_gripper_controller_configuration/config/
#: gripper_<side>_controller.yaml``; Hey5: ``hand_<side>_controller`` with the thumb, index and
#: middle-ring-little actuators (pal-robotics/tiago_dual_robot ``tiago_dual_controller_
#: configuration/config/joint_trajectory/pal-hey5_<side>_joint_trajectory_controllers.yaml``).
#: Open and close points are PAL's ``open_<side>`` / ``close_<side>`` motions
#: (``tiago_dual_bringup/config/motions/tiago_motions.yaml.em``): fingers at 0.044 m open and 0
#: closed in 0.5 s; the Hey5 thumb first, then all actuators, in 2.5 s.
GRIPPER_SPECS: dict[str, GripperSpec] = {
    "pal_gripper": GripperSpec(
        controller="gripper_{side}_controller",
        joints=("gripper_{side}_right_finger_joint", "gripper_{side}_left_finger_joint"),
        open_points=((0.5, (0.044, 0.044)),),
        close_points=((0.5, (0.0, 0.0)),)),
    "hey5": GripperSpec(
        controller="hand_{side}_controller",
        joints=("hand_{side}_thumb_joint", "hand_{side}_index_joint", "hand_{side}_mrl_joint"),
        open_points=((0.1, (-1.0, -1.0, -1.0)), (2.5, (0.0, 0.0, 0.0))),
        close_points=((0.1, (2.37, 0.0, 0.0)), (2.5, (6.2, 6.8, 9.2)))),
}


# ------------------------------------------------------------------------- key expressions
def ros_name(namespace: str, name: str) -> str:
    """The fully qualified ROS 2 name of ``name`` (relative) in ``namespace`` (``/`` or ``/ns``).

    >>> ros_name("/tiago", "joint_states")
    '/tiago/joint_states'
    """
    return f"/{name}" if namespace == "/" else f"{namespace}/{name}"


def dds_type_name(ros_type: str) -> str:
    """The DDS type name rmw_zenoh puts in keys: ``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_``."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(distro: str, ros_type: str) -> str:
    """The type-hash chunk of an rmw_zenoh key: RIHS01 (from rosbags) on Jazzy, a constant on
    Humble."""
    if distro == "humble":
        return HUMBLE_TYPE_HASH
    return str(typestore(distro).hash_rihs01(ros_type))


def topic_key(transport: str, *, namespace: str, name: str, ros_type: str, domain_id: int = 0,
              distro: str = "humble") -> str:
    """The Zenoh key expression of ROS 2 topic ``name`` (relative to ``namespace``).

    Args:
        transport: ``bridge`` or ``rmw_zenoh``.
        namespace: ``/`` or ``/ns`` (the bridge's namespace, or the robot's ROS namespace).
        name: The topic name without a leading ``/``, e.g. ``arm_left_controller/joint_trajectory``.
        ros_type: E.g. ``trajectory_msgs/msg/JointTrajectory`` (rmw_zenoh only).
        domain_id: ROS 2 domain id (rmw_zenoh only).
        distro: ``humble`` or ``jazzy`` (rmw_zenoh only).
    """
    fq = ros_name(namespace, name).strip("/")
    if transport == "bridge":
        return fq
    return f"{domain_id}/{fq}/{dds_type_name(ros_type)}/{type_hash(distro, ros_type)}"


@dataclass(frozen=True)
class Topics:
    """The key expressions and names of one TIAGo++ set-up.

    Attributes:
        transport: ``bridge`` or ``rmw_zenoh``.
        joint_states: Key of ``sensor_msgs/msg/JointState``.
        arm_controllers: Controller name per side (both sides).
        arm_commands: Command key (``JointTrajectory``) per side (both sides).
        gripper: ``none``, ``pal_gripper`` or ``hey5``.
        gripper_controllers: Gripper controller name per side (empty with ``gripper: none``).
        gripper_commands: Gripper command key per side (empty with ``gripper: none``).
    """

    transport: str
    joint_states: str
    arm_controllers: dict[str, str]
    arm_commands: dict[str, str]
    gripper: str
    gripper_controllers: dict[str, str]
    gripper_commands: dict[str, str]

    @classmethod
    def build(cls, *, transport: str = "bridge", namespace: str = "/", domain_id: int = 0,
              ros_distro: str = "humble", controller: str = "arm_{side}_controller",
              command_topic: str = "joint_trajectory", joint_states_topic: str = "joint_states",
              gripper: str = "none", gripper_controller: str = "") -> Topics:
        """The topics of a set-up described like :class:`TiagoRos2Config`'s fields."""
        def key(name: str, ros_type: str) -> str:
            return topic_key(transport, namespace=namespace, name=name, ros_type=ros_type,
                             domain_id=domain_id, distro=ros_distro)

        sides = ("left", "right")
        arm_ctrl = {s: controller.replace("{side}", s) for s in sides}
        g_ctrl: dict[str, str] = {}
        if gripper != "none":
            pattern = gripper_controller or GRIPPER_SPECS[gripper].controller
            g_ctrl = {s: pattern.replace("{side}", s) for s in sides}
        return cls(
            transport=transport,
            joint_states=key(joint_states_topic, JOINT_STATE),
            arm_controllers=arm_ctrl,
            arm_commands={s: key(f"{c}/{command_topic}", JOINT_TRAJECTORY)
                          for s, c in arm_ctrl.items()},
            gripper=gripper,
            gripper_controllers=g_ctrl,
            # PAL's gripper controllers are JTCs too; their streaming topic is joint_trajectory.
            gripper_commands={s: key(f"{c}/joint_trajectory", JOINT_TRAJECTORY)
                              for s, c in g_ctrl.items()})

    @classmethod
    def from_config(cls, cfg: Any) -> Topics:
        """The topics of a :class:`~xcontrol.drivers.tiago_ros2.TiagoRos2Config`."""
        return cls.build(transport=cfg.transport, namespace=cfg.namespace,
                         domain_id=cfg.domain_id, ros_distro=cfg.ros_distro,
                         controller=cfg.controller, command_topic=cfg.command_topic,
                         joint_states_topic=cfg.joint_states_topic, gripper=cfg.gripper,
                         gripper_controller=cfg.gripper_controller)


# ------------------------------------------------------------------------- rmw_zenoh attachment
@dataclass(frozen=True)
class Attachment:
    """The metadata rmw_zenoh attaches to every published sample.

    ros2/rmw_zenoh ``docs/design.md`` ("Publishers"): 8 bytes sequence number (int64,
    little-endian), 8 bytes source timestamp (int64 ns since the UNIX epoch, little-endian),
    1 byte GID length (16), 16 bytes publisher GID; it is the ``zenoh::ext::Serializer`` output
    of those three fields (``attachment_helpers.cpp``), which zenoh-python's ``zenoh.ext``
    serializer writes identically for ``(Int64, Int64, bytes)``.

    Attributes:
        seq: Sequence number (rmw_zenoh publishers start at 1).
        timestamp_ns: Source timestamp [ns since the UNIX epoch].
        gid: Publisher GID, 16 bytes.
    """

    seq: int
    timestamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        """The 33 attachment bytes."""
        from zenoh.ext import Int64, z_serialize

        if len(self.gid) != GID_BYTES:
            raise ValueError(f"rmw_zenoh GID must be {GID_BYTES} bytes, got {len(self.gid)}")
        return bytes(z_serialize((Int64(self.seq), Int64(self.timestamp_ns), self.gid))
                     .to_bytes())

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        """Parse attachment bytes; raises ``ValueError`` naming what is wrong."""
        from zenoh.ext import Int64, ZDeserializeError, z_deserialize

        if len(data) != ATTACHMENT_BYTES:
            raise ValueError(f"rmw_zenoh attachment must be {ATTACHMENT_BYTES} bytes, got "
                             f"{len(data)}")
        try:
            seq, ts, gid = z_deserialize(tuple[Int64, Int64, bytes], zenoh.ZBytes(data))
        except ZDeserializeError as e:
            raise ValueError(f"malformed rmw_zenoh attachment {data.hex()}: {e}") from e
        if len(gid) != GID_BYTES:
            raise ValueError(f"rmw_zenoh attachment GID has {len(gid)} bytes, expected "
                             f"{GID_BYTES}")
        return cls(int(seq), int(ts), bytes(gid))


# ------------------------------------------------------------------------- CDR messages
@functools.cache
def typestore(distro: str) -> Any:
    """rosbags' type store of ROS 2 ``distro`` (``humble`` or ``jazzy``), cached.

    Raises:
        DriverError: rosbags is not installed, or the distro is unknown.
    """
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError as e:
        raise DriverError("tiago_ros2 needs rosbags for ROS 2 CDR (pip install "
                          "'xcontrol[hardware]' or pip install rosbags)") from e
    if distro not in _STORES:
        raise DriverError(f"tiago_ros2: unknown ROS 2 distro {distro!r}; known: "
                          f"{', '.join(_STORES)}")
    return get_typestore(getattr(Stores, _STORES[distro]))


@dataclass(frozen=True)
class TrajectoryPoint:
    """A decoded ``trajectory_msgs/msg/JointTrajectoryPoint``.

    Attributes:
        positions: Shape ``(n,)`` [rad] or [m].
        velocities: Shape ``(n,)`` or ``(0,)`` when absent.
        time_from_start_s: [s].
    """

    positions: np.ndarray
    velocities: np.ndarray
    time_from_start_s: float


@dataclass(frozen=True)
class Trajectory:
    """A decoded ``trajectory_msgs/msg/JointTrajectory``.

    Attributes:
        stamp_ns: ``header.stamp`` [ns] (0: start now).
        joint_names: Joint names, in the order of every point's arrays.
        points: The points.
    """

    stamp_ns: int
    joint_names: tuple[str, ...]
    points: tuple[TrajectoryPoint, ...]


@dataclass(frozen=True)
class JointStateMsg:
    """A decoded ``sensor_msgs/msg/JointState``.

    Attributes:
        stamp_ns: ``header.stamp`` [ns].
        names: Joint names.
        position: Shape ``(len(names),)`` if well formed.
        velocity: Shape ``(len(names),)`` or ``(0,)``.
    """

    stamp_ns: int
    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray


def _split_ns(t_ns: int) -> tuple[int, int]:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return sec, nsec


class Codec:
    """CDR encoding and decoding of the two message types, through rosbags.

    Args:
        distro: ``humble`` or ``jazzy`` (both define these messages identically).

    Raises:
        DriverError: rosbags is not installed.
    """

    def __init__(self, distro: str = "humble") -> None:
        ts = typestore(distro)
        self._ts = ts
        t = ts.types
        self._traj = t[JOINT_TRAJECTORY]
        self._point = t["trajectory_msgs/msg/JointTrajectoryPoint"]
        self._state = t[JOINT_STATE]
        self._header = t["std_msgs/msg/Header"]
        self._time = t["builtin_interfaces/msg/Time"]
        self._duration = t["builtin_interfaces/msg/Duration"]
        self._empty = np.zeros(0)

    def joint_trajectory(self, names: Sequence[str],
                         points: Sequence[tuple[float, np.ndarray, np.ndarray | None]],
                         stamp_ns: int = 0) -> bytes:
        """CDR of a ``JointTrajectory``.

        Args:
            names: Joint names, the order of every point's arrays.
            points: ``(time_from_start [s], positions (n,), velocities (n,) or None)``.
            stamp_ns: ``header.stamp`` [ns]; 0 means "start now" to a JTC.
        """
        sec, nsec = _split_ns(stamp_ns)
        pts = []
        for t_s, pos, vel in points:
            d_sec, d_nsec = _split_ns(round(t_s * 1e9))
            pts.append(self._point(
                positions=np.asarray(pos, dtype=np.float64),
                velocities=self._empty if vel is None else np.asarray(vel, dtype=np.float64),
                accelerations=self._empty, effort=self._empty,
                time_from_start=self._duration(sec=d_sec, nanosec=d_nsec)))
        msg = self._traj(header=self._header(stamp=self._time(sec=sec, nanosec=nsec),
                                             frame_id=""),
                         joint_names=list(names), points=pts)
        return bytes(self._ts.serialize_cdr(msg, JOINT_TRAJECTORY))

    def decode_joint_trajectory(self, data: bytes) -> Trajectory:
        """Decode ``JointTrajectory`` CDR (raises on malformed data)."""
        m = self._ts.deserialize_cdr(data, JOINT_TRAJECTORY)
        st = m.header.stamp
        return Trajectory(
            stamp_ns=int(st.sec) * 1_000_000_000 + int(st.nanosec),
            joint_names=tuple(m.joint_names),
            points=tuple(TrajectoryPoint(
                positions=np.asarray(p.positions, dtype=np.float64),
                velocities=np.asarray(p.velocities, dtype=np.float64),
                time_from_start_s=p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec)
                for p in m.points))

    def joint_state(self, names: Sequence[str], position: np.ndarray,
                    velocity: np.ndarray | None = None, stamp_ns: int = 0) -> bytes:
        """CDR of a ``JointState`` (effort left empty)."""
        sec, nsec = _split_ns(stamp_ns)
        msg = self._state(
            header=self._header(stamp=self._time(sec=sec, nanosec=nsec), frame_id=""),
            name=list(names), position=np.asarray(position, dtype=np.float64),
            velocity=self._empty if velocity is None else np.asarray(velocity, dtype=np.float64),
            effort=self._empty)
        return bytes(self._ts.serialize_cdr(msg, JOINT_STATE))

    def decode_joint_state(self, data: bytes) -> JointStateMsg:
        """Decode ``JointState`` CDR (raises on malformed data)."""
        m = self._ts.deserialize_cdr(data, JOINT_STATE)
        st = m.header.stamp
        return JointStateMsg(stamp_ns=int(st.sec) * 1_000_000_000 + int(st.nanosec),
                             names=tuple(m.name),
                             position=np.asarray(m.position, dtype=np.float64),
                             velocity=np.asarray(m.velocity, dtype=np.float64))


# ------------------------------------------------------------------------- publishing
class CdrPublisher:
    """A Zenoh publisher of CDR payloads on one ROS 2 topic key, with rmw_zenoh's attachment
    when ``attach`` is set (a fresh random 16-byte GID per publisher, sequence from 1).

    Args:
        session: The Zenoh session.
        key: The topic's key expression.
        qos_options: Keyword arguments for ``declare_publisher``
            (:meth:`xcontrol.bus.qos.QoS.publisher_options`).
        attach: Add the rmw_zenoh attachment to every sample.

    Attributes:
        gid: The publisher GID (16 bytes) used in attachments.
        sent: Samples put so far.
    """

    def __init__(self, session: zenoh.Session, key: str, qos_options: dict[str, Any], *,
                 attach: bool) -> None:
        self.key = key
        self.attach = attach
        self.gid = os.urandom(GID_BYTES)
        self.sent = 0
        self._lock = threading.Lock()
        self._seq = 1
        self._matched = threading.Event()
        self._pub = session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_CDR,
                                              **qos_options)
        self._listener = self._pub.declare_matching_listener(self._on_matching)
        if self._pub.matching_status.matching:
            self._matched.set()

    def _on_matching(self, status: Any) -> None:
        if status.matching:
            self._matched.set()
        else:
            self._matched.clear()

    @property
    def matched(self) -> bool:
        """Whether a subscriber (e.g. the bridge's route to the controller) matches the key."""
        return self._matched.is_set()

    def wait_matched(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` [s] for a matching subscriber; returns whether one is there."""
        return self._matched.wait(timeout_s)

    def put(self, payload: bytes) -> None:
        """Publish ``payload`` (raises ``zenoh.ZError`` if zenoh refuses)."""
        with self._lock:
            if self.attach:
                att = Attachment(self._seq, time.time_ns(), self.gid).encode()
                self._pub.put(payload, attachment=att)
                self._seq += 1
            else:
                self._pub.put(payload)
            self.sent += 1

    def close(self) -> None:
        """Undeclare (a no-op once the session is closed)."""
        for obj in (self._listener, self._pub):
            try:
                obj.undeclare()
            except zenoh.ZError:
                pass

