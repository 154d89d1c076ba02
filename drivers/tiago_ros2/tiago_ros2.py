"""The TIAGo++ arm driver over ROS 2 (registered type ``tiago_ros2``): CDR over Zenoh, no ROS.

Each :meth:`TiagoRos2Driver.send_command` publishes one short ``trajectory_msgs/msg/
JointTrajectory`` per commanded arm to ``<ns>/arm_<side>_controller/joint_trajectory`` (or
``safe_command``): the arm's seven joints in the controller's order (``arm_<side>_1_joint`` ..
``_7_joint``), one point with the commanded positions [rad] (and, with ``send_velocities``, the
velocities [rad/s]) at ``time_from_start = point_time_s``, and ``header.stamp`` zero. A zero stamp
means "start now" to ros2_controllers' joint_trajectory_controller (``doc/trajectory.rst``,
"Trajectory Replacement"), so every message replaces the running trajectory at once and the arm
reaches each commanded position ``point_time_s`` after it was sent.

Joint states come from ``sensor_msgs/msg/JointState`` on ``<ns>/joint_states`` (PAL's
joint_state_broadcaster, 50 Hz, with torso, head, wheel, caster and end-effector joints besides
the arms): each message is mapped by name onto the robot profile's joint order and stamped with
the driver clock on receipt. A message with none of the profile's joints (another publisher on
the topic, e.g. a hand's own) is ignored; one with some but not all of them, or with non-finite
or mismatched arrays, is rejected. Both are counted in :attr:`TiagoRos2Driver.state_counts`; a
rejection is logged once per distinct reason and kept in
:attr:`TiagoRos2Driver.last_state_error`, but it is not a backend fault: the state's ``seq``
simply stops advancing, so if rejections persist the driver host goes DISCONNECTED (it brakes
and holds) and resumes on its own when complete messages come back.

Safety rules of the driver itself:

* :meth:`~TiagoRos2Driver.connect` fails, within seconds and naming what is missing, unless the
  endpoint is reachable (``connect_timeout_s``), a complete joint state arrives
  (``state_timeout_s``) and every commanded arm's controller subscribes to its command topic
  (``controller_timeout_s``: a Zenoh publisher's matching status, which turns true when the
  bridge's route for the controller's DDS reader, or rmw_zenoh's subscriber of the controller,
  exists; eclipse-zenoh/zenoh-plugin-ros2dds ``route_subscriber.rs`` declares that Zenoh
  subscriber only once it has discovered the ROS subscriber). Nothing is sent before that.
* :meth:`~TiagoRos2Driver.read_state` never blocks; before the first complete joint state it
  raises :class:`~xcontrol.errors.DriverError` (the driver host counts a read error and sends
  nothing until it has a state).
* The first command after connecting (or after :meth:`~TiagoRos2Driver.clear_fault`) must lie
  within ``start_tolerance_rad`` of the measured position on every commanded joint, else it is
  refused (``refused`` set, nothing sent, the reason reported as the next states' ``fault``
  until ``clear_fault``; every command is refused until then). Non-finite or malformed
  commands are refused the same way.
* Only the configured ``arms`` are commanded. The other arm's controller is never sent anything
  and holds the arm where it is; its joints are reported as measured, and the returned
  :class:`~xcontrol.control.types.AppliedCommand` carries their measured positions (at rest),
  which is what the robot applies.
* A commanded controller that stops subscribing while running makes ``send_command`` raise
  :class:`~xcontrol.errors.DriverError` (the host faults) instead of sending into the void.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import threading
import time
from typing import Any

import numpy as np
import zenoh
from xcontrol.drivers.tiago_ros2.config_tiago_ros2 import TiagoRos2Config
from xcontrol.drivers.tiago_ros2.ros2 import (
    GRIPPER_SPECS,
    JOINT_STATE,
    CdrPublisher,
    Codec,
    Topics,
    arm_joints,
)

from xcontrol.bus import qos
from xcontrol.bus.session import BusConfig
from xcontrol.control.driver import Driver, register_driver, requires_connected
from xcontrol.control.timing import Clock
from xcontrol.control.types import AppliedCommand, JointState
from xcontrol.errors import ConfigError, DriverError
from xcontrol.robots.limits import JointLimits

logger = logging.getLogger(__name__)

#: Distinct joint_states rejection reasons logged (then only counted).
_MAX_LOGGED_REASONS = 16
#: Arm commands are a latest-value stream: under congestion a put is dropped (after at most
#: Zenoh's ``wait_before_drop``, 1 ms) rather than stalling the control loop, and the next
#: tick's command supersedes it. Not express, so both arms' messages of one tick share a batch:
#: with express, each message needs its own slot in the link's 2-batch queue and the second arm's
#: command was dropped whenever the machine was loaded (measured on a shared 2-core machine).
_ARM_QOS = dataclasses.replace(qos.TARGET, name="tiago_arm_command", express=False)


@register_driver("tiago_ros2")
class TiagoRos2Driver(Driver):
    """PAL TIAGo++ arms through their joint trajectory controllers, over Zenoh (see the module
    docstring for the wire format and the safety rules).

    Args:
        config: The driver's settings.
        limits: The robot's joint limits; every joint in it must appear in ``joint_states``, and
            each commanded arm's seven joints must be in it.
        clock: The driver host's clock, used to stamp states on receipt (waiting in
            :meth:`connect` uses the real monotonic clock).

    Attributes:
        state_counts: ``joint_states`` messages ``received``, ``accepted``, ``ignored`` (none of
            the robot's joints) and ``rejected`` (incomplete, malformed or undecodable).
        last_state_error: Why the last rejected message was rejected (empty if none was).
        commands_sent: Commands sent (one per ``send_command`` that was not refused).
        refusals: Every refusal reason, oldest first.

    Raises:
        ConfigError: A commanded arm's joints are not all in ``limits``.
    """

    config_class = TiagoRos2Config
    config: TiagoRos2Config

    def __init__(self, config: TiagoRos2Config, *, limits: JointLimits,
                 clock: Clock | None = None) -> None:
        super().__init__(config, limits=limits, clock=clock)
        names = limits.names
        self._arm_index: dict[str, np.ndarray] = {}
        for side in config.arms:
            joints = arm_joints(side)
            missing = [j for j in joints if j not in names]
            if missing:
                raise ConfigError(f"tiago_ros2.arms: the {side} arm's joints "
                                  f"{', '.join(missing)} are not joints of the robot "
                                  f"({', '.join(names)})")
            self._arm_index[side] = np.array([names.index(j) for j in joints], dtype=np.intp)
        self._cmd_index = np.concatenate(list(self._arm_index.values()))
        commanded = set(self._cmd_index.tolist())
        # Joints of no commanded controller (the other arm): reported, never sent.
        self._hold_index = np.array([i for i in range(limits.dof) if i not in commanded],
                                    dtype=np.intp)
        self._lock = threading.Lock()
        self._got_state = threading.Event()
        self._state: JointState | None = None
        self._seq = 0
        self._fault = ""
        self._first = True
        self._connected = False
        self._session: zenoh.Session | None = None
        self._codec: Codec | None = None
        self._sub: Any = None
        self._pubs: dict[str, CdrPublisher] = {}
        self._gripper_pubs: dict[str, CdrPublisher] = {}
        self._name_cache: tuple[tuple[str, ...], np.ndarray | None, list[str]] = ((), None, [])
        self._logged_reasons: set[str] = set()
        self.state_counts: dict[str, int] = {"received": 0, "accepted": 0, "ignored": 0,
                                             "rejected": 0}
        self.last_state_error = ""
        self.commands_sent = 0
        self.refusals: list[str] = []

    @functools.cached_property
    def topics(self) -> Topics:
        """The key expressions used (built on first use: rmw_zenoh's Jazzy keys need
        rosbags for the type hashes)."""
        return Topics.from_config(self.config)

    # ------------------------------------------------------------------ Driver interface
    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        """Open the Zenoh session, wait for a joint state and for the controllers.

        Raises:
            DriverError: The endpoint is unreachable within ``connect_timeout_s``, no complete
                joint state arrives within ``state_timeout_s``, or a commanded arm's controller
                does not subscribe within ``controller_timeout_s`` (the message names which);
                rosbags is missing. Nothing has been sent and the session is closed.
        """
        if self._connected:
            return
        cfg = self.config
        self._connect(cfg.connect_timeout_s, cfg.state_timeout_s, cfg.controller_timeout_s)

    @requires_connected
    def read_state(self) -> JointState:
        """The latest complete joint state in the profile's joint order (never blocks).

        ``seq`` grows by one per accepted ``joint_states`` message; ``t_s`` is the driver
        clock when it arrived; ``dq`` is the message's velocities when it has finite ones for
        every joint, else ``None``; ``fault`` is a refusal reason until :meth:`clear_fault`.

        Raises:
            DriverError: No complete joint state has arrived yet.
        """
        with self._lock:
            st = self._state
            fault = self._fault
        if st is None:
            detail = f" (last message: {self.last_state_error})" if self.last_state_error else ""
            raise DriverError(f"tiago_ros2: no complete joint state on "
                              f"{self.topics.joint_states!r} yet{detail}")
        if st.fault != fault:
            return dataclasses.replace(st, fault=fault)
        return st

    @property
    def commanded_joints(self) -> np.ndarray:
        """Bool mask ``(14,)``: the joints of the configured ``arms`` (the other arm is held
        where it is, never commanded)."""
        mask = np.zeros(self.limits.dof, dtype=bool)
        mask[self._cmd_index] = True
        return mask

    @requires_connected
    def send_command(self, cmd: AppliedCommand) -> AppliedCommand:
        """Publish ``cmd`` to each commanded arm's controller (see the module docstring).

        Returns:
            ``cmd`` itself when every joint is commanded; with one arm commanded, a copy whose
            other-arm joints are their measured positions at rest; on refusal, the measured
            positions at rest with ``refused`` set (nothing was sent).

        Raises:
            DriverError: A commanded controller no longer subscribes, or Zenoh refused the put.
        """
        with self._lock:
            st = self._state
        reason = self._refusal(cmd, st)
        if reason or st is None:
            return self._refuse(cmd, st, reason or "no joint state received yet")
        codec = self._codec
        if codec is None:
            raise DriverError("tiago_ros2: not connected")
        gone = [s for s, p in self._pubs.items() if not p.matched]
        if gone:
            raise DriverError(
                f"tiago_ros2: {', '.join(self.topics.arm_controllers[s] for s in gone)} "
                f"stopped: nothing subscribes to {', '.join(self._pubs[s].key for s in gone)} "
                "any more; not sending")
        q, dq = cmd.q, cmd.dq
        t = self.config.point_time_s
        try:
            for side, idx in self._arm_index.items():
                vel = dq[idx] if self.config.send_velocities else None
                payload = codec.joint_trajectory(arm_joints(side), [(t, q[idx], vel)])
                self._pubs[side].put(payload)
        except zenoh.ZError as e:
            raise DriverError(f"tiago_ros2: publishing the arm command failed: {e}") from e
        self._first = False
        self.commands_sent += 1
        if self._hold_index.size == 0:
            return cmd
        return self._held(cmd, st.q)

    @requires_connected
    def clear_fault(self) -> None:
        """Clear a refusal; the next command must again start at the measured position."""
        with self._lock:
            self._fault = ""
        self._first = True

    def set_gripper(self, open: bool) -> None:  # noqa: A002 - the interface's word
        """Open (``True``) or close the end effector of every commanded arm.

        Sends PAL's open / close motion (see :data:`~xcontrol.drivers.tiago_ros2.ros2.
        GRIPPER_SPECS`) as one ``JointTrajectory`` to each gripper controller's
        ``joint_trajectory`` topic, header stamp zero.

        Raises:
            DriverError: ``gripper: none``, not connected, a gripper controller does not
                subscribe, or Zenoh refused the put.
        """
        cfg = self.config
        if cfg.gripper == "none":
            raise DriverError("tiago_ros2: no gripper configured (tiago_ros2.gripper is none; "
                              "set pal_gripper or hey5)")
        if not self._connected or self._codec is None:
            raise DriverError("tiago_ros2: cannot move the gripper: driver not connected")
        spec = GRIPPER_SPECS[cfg.gripper]
        gone = [s for s, p in self._gripper_pubs.items() if not p.matched]
        if gone:
            raise DriverError("tiago_ros2: gripper controller(s) "
                              f"{', '.join(self.topics.gripper_controllers[s] for s in gone)} "
                              "not running (nothing subscribes to "
                              f"{', '.join(self._gripper_pubs[s].key for s in gone)})")
        points = spec.open_points if open else spec.close_points
        try:
            for side, pub in self._gripper_pubs.items():
                pub.put(self._codec.joint_trajectory(
                    spec.joint_names(side), [(t, np.array(p), None) for t, p in points]))
        except zenoh.ZError as e:
            raise DriverError(f"tiago_ros2: publishing the gripper command failed: {e}") from e

    def disconnect(self) -> None:
        """Undeclare everything and close the session (safe to call twice)."""
        self._connected = False
        for pub in [*self._pubs.values(), *self._gripper_pubs.values()]:
            pub.close()
        self._pubs.clear()
        self._gripper_pubs.clear()
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except zenoh.ZError:
                pass
            self._sub = None
        if self._session is not None:
            try:
                self._session.close()
            except zenoh.ZError as e:
                logger.warning("tiago_ros2: closing the Zenoh session failed: %s", e)
            self._session = None
        with self._lock:
            self._state = None
        self._got_state.clear()

    # ------------------------------------------------------------------ probe
    @classmethod
    def probe(cls, config: TiagoRos2Config, limits: JointLimits, timeout_s: float = 5.0) -> str:
        """Connect, read one state, report what was found, disconnect (``xcontrol check
        --connect``). Nothing is ever sent.

        Args:
            config: The driver config.
            limits: The robot's joint limits.
            timeout_s: Upper bound of each wait (session, first state, controllers) [s].

        Returns:
            A multi-line report: endpoint and transport, the joint positions [rad], and which
            controllers (both arms, the grippers) subscribe to their command topics.

        Raises:
            DriverError: What :meth:`connect` raises (unreachable endpoint, no joint state, a
                commanded controller not running).
            ConfigError: ``timeout_s`` is not a positive number.
        """
        if not (isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s)
                and timeout_s > 0):
            raise ConfigError(f"probe timeout_s must be a positive number of seconds, got "
                              f"{timeout_s!r}")
        drv = cls(config, limits=limits)
        t0 = time.monotonic()
        drv._connect(min(config.connect_timeout_s, timeout_s),
                     min(config.state_timeout_s, timeout_s),
                     min(config.controller_timeout_s, timeout_s))
        try:
            st = drv.read_state()
            lines = [f"tiago_ros2 over {config.transport} at {', '.join(config.connect)}: "
                     f"connected in {time.monotonic() - t0:.2f} s",
                     f"joint_states on {drv.topics.joint_states!r}: {limits.dof} joints "
                     f"(message {st.seq}; {drv.state_counts['ignored']} ignored, "
                     f"{drv.state_counts['rejected']} rejected)"]
            lines += [f"  {n:<20s} {q:+.4f} rad" for n, q in zip(limits.names, st.q, strict=True)]
            lines.append("controllers:")
            for side in ("left", "right"):
                ctrl = drv.topics.arm_controllers[side]
                key = drv.topics.arm_commands[side]
                if side in drv._pubs:
                    lines.append(f"  {ctrl}: running (subscribes to {key!r}), commanded")
                else:
                    lines.append(f"  {ctrl}: {drv._probe_match(key, 0.2)} (subscribes to "
                                 f"{key!r}?), not commanded (arms: {list(config.arms)})")
            if config.gripper == "none":
                lines.append("gripper: none")
            else:
                lines.append(f"gripper: {config.gripper}")
                for side, pub in drv._gripper_pubs.items():
                    state = "running" if pub.wait_matched(0.2) else "NOT running"
                    lines.append(f"  {drv.topics.gripper_controllers[side]}: {state} "
                                 f"(subscribes to {pub.key!r}?)")
            return "\n".join(lines)
        finally:
            drv.disconnect()

    def _probe_match(self, key: str, timeout_s: float) -> str:
        if self._session is None:
            return "unknown"
        pub = CdrPublisher(self._session, key, _ARM_QOS.publisher_options(),
                           attach=self.config.transport == "rmw_zenoh")
        try:
            return "running" if pub.wait_matched(timeout_s) else "NOT running"
        finally:
            pub.close()

    # ------------------------------------------------------------------ internals
    def _connect(self, connect_s: float, state_s: float, controller_s: float) -> None:
        cfg = self.config
        self._codec = Codec(cfg.ros_distro)
        self._session = self._open(connect_s)
        try:
            self._declare()
            self._wait_state(state_s)
            self._wait_controllers(controller_s)
        except BaseException:
            self.disconnect()
            raise
        with self._lock:
            self._fault = ""
        self._first = True
        self._connected = True
        logger.info("tiago_ros2: connected over %s at %s; commanding %s", cfg.transport,
                    ", ".join(cfg.connect),
                    ", ".join(self.topics.arm_controllers[s] for s in cfg.arms))

    def _open(self, timeout_s: float) -> zenoh.Session:
        cfg = self.config
        bus = BusConfig(mode=cfg.zenoh_mode, listen=(), connect=cfg.connect,
                        multicast_scouting=False)
        conf = bus.to_zenoh()
        conf.insert_json5("connect/timeout_ms", json.dumps(max(1, round(timeout_s * 1000))))
        conf.insert_json5("connect/exit_on_failure", "true")
        try:
            return zenoh.open(conf)
        except zenoh.ZError as e:
            what = ("zenoh-bridge-ros2dds (it listens on tcp/[::]:7447 by default)"
                    if cfg.transport == "bridge" else
                    "the robot's Zenoh router (ros2 run rmw_zenoh_cpp rmw_zenohd, listening "
                    "beyond localhost)")
            raise DriverError(f"tiago_ros2: cannot reach {', '.join(cfg.connect)} within "
                              f"{timeout_s:g} s: is {what} running on the robot, the address "
                              f"right and the network up? ({e})") from e

    def _declare(self) -> None:
        session = self._session
        if session is None:
            raise DriverError("tiago_ros2: no session")
        attach = self.config.transport == "rmw_zenoh"
        self._sub = session.declare_subscriber(self.topics.joint_states, self._on_joint_states)
        for side in self.config.arms:
            self._pubs[side] = CdrPublisher(session, self.topics.arm_commands[side],
                                            _ARM_QOS.publisher_options(), attach=attach)
        if self.config.gripper != "none":
            for side in self.config.arms:
                self._gripper_pubs[side] = CdrPublisher(
                    session, self.topics.gripper_commands[side], qos.COMMAND.publisher_options(),
                    attach=attach)

    def _wait_state(self, timeout_s: float) -> None:
        if self._got_state.wait(timeout_s):
            return
        cfg = self.config
        key = self.topics.joint_states
        got = self.state_counts["received"]
        if got:
            raise DriverError(f"tiago_ros2: {got} joint_states messages arrived on {key!r} "
                              f"within {timeout_s:g} s but none had every joint of the robot: "
                              f"{self.last_state_error or 'none of its joints'}")
        if cfg.transport == "bridge":
            hint = (f"is joint_state_broadcaster running, and is tiago_ros2.namespace "
                    f"({cfg.namespace}) the bridge's namespace?")
        else:
            hint = (f"is joint_state_broadcaster running, and do the robot's ROS_DOMAIN_ID "
                    f"({cfg.domain_id}), namespace ({cfg.namespace}) and distro "
                    f"({cfg.ros_distro}) match?")
        raise DriverError(f"tiago_ros2: connected to {', '.join(cfg.connect)}, but no "
                          f"{JOINT_STATE} arrived on {key!r} within {timeout_s:g} s: {hint}")

    def _wait_controllers(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        missing = [s for s, p in self._pubs.items()
                   if not p.wait_matched(max(0.0, deadline - time.monotonic()))]
        if missing:
            names = ", ".join(self.topics.arm_controllers[s] for s in missing)
            keys = ", ".join(repr(self._pubs[s].key) for s in missing)
            raise DriverError(f"tiago_ros2: {names} not running: nothing subscribes to {keys} "
                              f"within {timeout_s:g} s (joint states arrive, so the link "
                              "works; on the robot, `ros2 control list_controllers` must show "
                              "it active)")
        # Gripper controllers are optional for connecting: a short grace, then a warning.
        grace = time.monotonic() + min(0.5, timeout_s)
        for side, pub in self._gripper_pubs.items():
            if not pub.wait_matched(max(0.0, grace - time.monotonic())):
                logger.warning("tiago_ros2: gripper controller %s does not subscribe to %r; "
                               "set_gripper will fail until it does",
                               self.topics.gripper_controllers[side], pub.key)

    def _on_joint_states(self, sample: zenoh.Sample) -> None:
        # Runs on a Zenoh thread for every joint_states sample.
        if sample.kind != zenoh.SampleKind.PUT or self._codec is None:
            return
        t = self.clock.now()
        self.state_counts["received"] += 1
        try:
            msg = self._codec.decode_joint_state(sample.payload.to_bytes())
        except Exception as e:  # noqa: BLE001 - a Zenoh thread is a process boundary; rosbags
            # raises several types on malformed CDR.
            self._reject(f"undecodable {JOINT_STATE}: {type(e).__name__}: {e}")
            return
        names = msg.names
        cached, idx, missing = self._name_cache
        if names != cached:
            pos = {n: i for i, n in enumerate(names)}
            missing = [n for n in self.limits.names if n not in pos]
            idx = None if missing else np.array([pos[n] for n in self.limits.names],
                                                dtype=np.intp)
            self._name_cache = (names, idx, missing)
        if idx is None:
            if len(missing) == self.limits.dof:
                self.state_counts["ignored"] += 1
            else:
                self._reject(f"joint_states lacks {', '.join(missing)}")
            return
        n = len(names)
        if msg.position.shape != (n,):
            self._reject(f"joint_states has {msg.position.size} positions for {n} names")
            return
        q = msg.position[idx]
        if not np.isfinite(q).all():
            bad = [self.limits.names[i] for i in np.flatnonzero(~np.isfinite(q))]
            self._reject(f"joint_states has non-finite positions for {', '.join(bad)}")
            return
        q.setflags(write=False)
        dq = None
        if msg.velocity.shape == (n,):
            v = msg.velocity[idx]
            if np.isfinite(v).all():
                v.setflags(write=False)
                dq = v
        with self._lock:
            self._seq += 1
            self._state = JointState(t_s=t, q=q, dq=dq, seq=self._seq, fault="")
        self.state_counts["accepted"] += 1
        self._got_state.set()

    def _reject(self, reason: str) -> None:
        self.state_counts["rejected"] += 1
        self.last_state_error = reason
        if reason not in self._logged_reasons and len(self._logged_reasons) < _MAX_LOGGED_REASONS:
            self._logged_reasons.add(reason)
            logger.warning("tiago_ros2: rejected a joint_states message: %s", reason)

    def _refusal(self, cmd: AppliedCommand, st: JointState | None) -> str:
        if st is None:
            return "no joint state received yet"
        fault = self._fault
        if fault:
            return f"an earlier command was refused ({fault}); clear_fault first"
        n = self.limits.dof
        if cmd.q.shape != (n,) or cmd.dq.shape != (n,):
            return f"malformed command (shape {cmd.q.shape}, expected ({n},))"
        idx = self._cmd_index
        q = cmd.q[idx]
        if not (np.isfinite(q).all() and np.isfinite(cmd.dq[idx]).all()):
            return f"non-finite command {cmd.q.tolist()}"
        if self._first:
            err = np.abs(q - st.q[idx])
            j = int(err.argmax())
            if err[j] > self.config.start_tolerance_rad:
                name = self.limits.names[int(idx[j])]
                return (f"first command is {err[j]:.4f} rad from the measured position of "
                        f"{name} ({float(q[j]):.4f} vs {float(st.q[idx[j]]):.4f} rad), over "
                        f"tiago_ros2.start_tolerance_rad {self.config.start_tolerance_rad}")
        return ""

    def _refuse(self, cmd: AppliedCommand, st: JointState | None, reason: str) -> AppliedCommand:
        with self._lock:
            if not self._fault:
                self._fault = reason
        self.refusals.append(reason)
        logger.error("tiago_ros2: refused a command: %s", reason)
        return cmd.holding(st.q if st is not None else np.zeros(self.limits.dof), reason)

    def _held(self, cmd: AppliedCommand, measured: np.ndarray) -> AppliedCommand:
        h = self._hold_index
        q = cmd.q.copy()
        dq = cmd.dq.copy()
        ddq = cmd.ddq.copy()
        q[h] = measured[h]
        dq[h] = 0.0
        ddq[h] = 0.0
        for a in (q, dq, ddq):
            a.setflags(write=False)
        return AppliedCommand(t_s=cmd.t_s, q=q, dq=dq, ddq=ddq, dt_s=cmd.dt_s,
                              status=cmd.status, target_seq=cmd.target_seq, epoch=cmd.epoch)
