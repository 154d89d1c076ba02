"""A fake TIAGo++ on Zenoh: the robot side of the ``tiago_ros2`` driver, without ROS or hardware.

It stands in for the robot's ``zenoh-bridge-ros2dds`` (``--transport bridge``) or its
``rmw_zenoh`` nodes (``--transport rmw_zenoh``), speaking the wire format of
:mod:`xcontrol.drivers.tiago_ros2.ros2`::

    python -m xcontrol.drivers.tiago_ros2.fake --listen tcp/127.0.0.1:7447 --transport bridge

(point a config's TIAGo driver at it with ``connect: [tcp/127.0.0.1:7447]``). Like the robot it

* subscribes to each running arm controller's command topic (and, with ``--gripper``, to the
  gripper controllers'), which is what the driver's "controller running" check sees;
* decodes every ``trajectory_msgs/msg/JointTrajectory`` with rosbags and checks it: CDR header,
  joint names exactly the controller's joints in the controller's order, one array value per
  joint, finite positions, a zero ``header.stamp``, positive increasing ``time_from_start``
  and, with rmw_zenoh, the 33-byte attachment with increasing sequence numbers; a violation is
  logged and recorded in :attr:`FakeTiago.errors` and the message is dropped;
* moves the simulated joints towards the commanded points, first order with time constant
  ``lag_s``, and honours the JTC's ``cmd_timeout``: once ``cmd_timeout_s`` has passed after the
  end of the last trajectory it stops following and holds where the joints are;
* publishes ``sensor_msgs/msg/JointState`` at ``rate_hz`` with the arm joints, the torso, head,
  wheel and caster joints and the end-effector joints, in an order unlike the robot profile's,
  so the driver's name mapping is exercised.

In-process use (tests)::

    with FakeTiago("tcp/127.0.0.1:17447", transport="rmw_zenoh", ros_distro="jazzy") as fake:
        ...                           # connect a TiagoRos2Driver to tcp/127.0.0.1:17447
        fake.pause_states()           # joint_states stop: the driver host goes DISCONNECTED
        fake.stop_controller("left")  # the left arm controller stops subscribing

Out of process, ``SIGUSR1`` pauses the joint states and ``SIGUSR2`` resumes them;
``SIGINT``/``SIGTERM`` stop the fake. The CLI exits with status 1 if a protocol error was
recorded, 2 if it could not start (bad option, endpoint in use), else 0.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh
from xcontrol.drivers.tiago_ros2.config_tiago_ros2 import (
    GRIPPERS,
    ROS_DISTROS,
    SIDES,
    TRANSPORTS,
)
from xcontrol.drivers.tiago_ros2.ros2 import (
    CDR_LE_HEADER,
    GRIPPER_SPECS,
    Attachment,
    CdrPublisher,
    Codec,
    Topics,
    TrajectoryPoint,
    arm_joints,
)

from xcontrol.bus import qos
from xcontrol.bus.session import BusConfig, parse_endpoint
from xcontrol.errors import BusError, ConfigError

logger = logging.getLogger(__name__)

#: PAL's ``home`` arm pose (pal-robotics/tiago_dual_robot ``tiago_dual_bringup/config/motions/
#: tiago_motions_general.yaml``), the fake's default start, per arm joint 1..7 [rad].
HOME_ARM: tuple[float, ...] = (-1.1, 1.4679, 2.714, 1.7095, -1.7012, 1.3898, 0.0)
#: Joints TIAGo++'s joint_state_broadcaster publishes besides arms and end effectors (PMB2 base,
#: torso, head), with the fake's fixed positions [m] or [rad].
EXTRA_JOINTS: dict[str, float] = {
    "torso_lift_joint": 0.15, "head_1_joint": 0.0, "head_2_joint": 0.0,
    "wheel_left_joint": 0.0, "wheel_right_joint": 0.0,
    "caster_front_left_1_joint": 0.0, "caster_front_right_1_joint": 0.0,
    "caster_back_left_1_joint": 0.0, "caster_back_right_1_joint": 0.0,
    "suspension_left_joint": 0.0, "suspension_right_joint": 0.0,
}
#: Received trajectories kept per controller (oldest dropped first).
_KEEP = 50_000


@dataclass(frozen=True)
class ReceivedTrajectory:
    """One accepted trajectory message.

    Attributes:
        t_s: Arrival time on the fake's monotonic clock [s].
        controller: The controller it was sent to.
        stamp_ns: Its ``header.stamp`` [ns].
        joint_names: Its joint names.
        points: Its points.
        attachment: The rmw_zenoh attachment (``None`` with the bridge).
    """

    t_s: float
    controller: str
    stamp_ns: int
    joint_names: tuple[str, ...]
    points: tuple[TrajectoryPoint, ...]
    attachment: Attachment | None


class _Controller:
    """A simulated joint trajectory controller: its joints and its active trajectory."""

    def __init__(self, name: str, key: str, joints: tuple[str, ...]) -> None:
        self.name = name
        self.key = key
        self.joints = joints
        self.sub: Any = None
        # The active trajectory: absolute times [s] and positions, per point.
        self.times: list[float] = []
        self.positions: list[np.ndarray] = []
        self.following = False
        self.last_seq: dict[bytes, int] = {}


class FakeTiago:
    """The robot side of ``tiago_ros2`` on one Zenoh endpoint (see the module docstring).

    Args:
        listen: Endpoint to listen on, e.g. ``tcp/127.0.0.1:17447``.
        transport: ``bridge`` or ``rmw_zenoh``.
        namespace: ``/`` or ``/ns`` (as the driver's ``tiago_ros2.namespace``).
        domain_id: ROS 2 domain id (rmw_zenoh keys).
        ros_distro: ``humble`` or ``jazzy`` (rmw_zenoh type hashes).
        rate_hz: joint_states rate and simulation step rate [Hz] (PAL: 50).
        controllers: Sides whose arm controller runs (subscribes) at start.
        gripper: ``none``, ``pal_gripper`` or ``hey5``: end-effector controllers on both sides.
        gripper_controller: Gripper controller pattern (empty: PAL's, as the driver's config).
        controller: Arm controller name pattern with ``{side}``.
        command_topic: ``joint_trajectory`` or ``safe_command``.
        joint_states_topic: The joint states topic.
        cmd_timeout_s: The JTC's ``cmd_timeout``: stop following this long after the end of the
            last trajectory [s]; 0 disables it (as on the JTC).
        lag_s: First-order time constant of every joint [s] (0: jump to the setpoint).
        initial: Start positions by joint name [rad] or [m] (default: PAL's home, grippers 0).
        mode: Zenoh mode of the fake, ``peer`` or ``router`` (the real bridge is a router).

    Attributes:
        errors: Every protocol violation seen, oldest first.
        received: Accepted trajectories per controller name, oldest first.
        timeouts: Per controller, how many times ``cmd_timeout`` stopped it following.
        states_published: joint_states messages published.
        joint_order: The joint names of the published joint_states, in their order.
    """

    def __init__(self, listen: str, *, transport: str = "bridge", namespace: str = "/",
                 domain_id: int = 0, ros_distro: str = "humble", rate_hz: float = 100.0,
                 controllers: Sequence[str] = SIDES, gripper: str = "none",
                 gripper_controller: str = "", controller: str = "arm_{side}_controller",
                 command_topic: str = "joint_trajectory",
                 joint_states_topic: str = "joint_states", cmd_timeout_s: float = 1.0,
                 lag_s: float = 0.05, initial: Mapping[str, float] | None = None,
                 mode: str = "peer") -> None:
        if transport not in TRANSPORTS:
            raise ConfigError(f"fake TIAGo: transport {transport!r} is not one of "
                              f"{', '.join(TRANSPORTS)}")
        if ros_distro not in ROS_DISTROS:
            raise ConfigError(f"fake TIAGo: ros_distro {ros_distro!r} is not one of "
                              f"{', '.join(ROS_DISTROS)}")
        if gripper not in GRIPPERS:
            raise ConfigError(f"fake TIAGo: gripper {gripper!r} is not one of "
                              f"{', '.join(GRIPPERS)}")
        if mode not in ("peer", "router"):
            raise ConfigError(f"fake TIAGo: mode {mode!r} is not peer or router")
        if not (math.isfinite(rate_hz) and 1.0 <= rate_hz <= 1000.0):
            raise ConfigError(f"fake TIAGo: rate_hz must be in [1, 1000], got {rate_hz}")
        for name, v in (("cmd_timeout_s", cmd_timeout_s), ("lag_s", lag_s)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"fake TIAGo: {name} must be >= 0 [s], got {v}")
        if any(s not in SIDES for s in controllers):
            raise ConfigError(f"fake TIAGo: controllers {list(controllers)} must be sides from "
                              f"{', '.join(SIDES)}")
        parse_endpoint(listen, "fake TIAGo --listen")
        self.listen = listen
        self.transport = transport
        self.rate_hz = float(rate_hz)
        self.cmd_timeout_s = float(cmd_timeout_s)
        self.lag_s = float(lag_s)
        self.mode = mode
        self.ros_distro = ros_distro
        self.topics = Topics.build(transport=transport, namespace=namespace, domain_id=domain_id,
                                   ros_distro=ros_distro, controller=controller,
                                   command_topic=command_topic,
                                   joint_states_topic=joint_states_topic, gripper=gripper,
                                   gripper_controller=gripper_controller)
        self._arms = {s: _Controller(self.topics.arm_controllers[s], self.topics.arm_commands[s],
                                     arm_joints(s)) for s in SIDES}
        self._grippers: dict[str, _Controller] = {}
        if gripper != "none":
            spec = GRIPPER_SPECS[gripper]
            self._grippers = {s: _Controller(self.topics.gripper_controllers[s],
                                             self.topics.gripper_commands[s],
                                             spec.joint_names(s)) for s in SIDES}
        self._running_at_start = tuple(controllers)
        # Simulated joints: arms, end effectors, extras; published in a scrambled order.
        sim: dict[str, float] = {}
        for s in SIDES:
            sim.update(zip(arm_joints(s), HOME_ARM, strict=True))
        for c in self._grippers.values():
            sim.update({j: 0.0 for j in c.joints})
        sim.update(EXTRA_JOINTS)
        for name, v in (initial or {}).items():
            if name not in sim:
                raise ConfigError(f"fake TIAGo: unknown joint {name!r} in initial; known: "
                                  f"{', '.join(sim)}")
            sim[name] = float(v)
        base = list(sim)
        order = np.random.default_rng(7).permutation(len(base))
        self.joint_order: tuple[str, ...] = tuple(base[i] for i in order)
        self._index = {n: i for i, n in enumerate(self.joint_order)}
        self._q = np.array([sim[n] for n in self.joint_order])
        self._dq = np.zeros_like(self._q)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._paused = threading.Event()
        self._thread: threading.Thread | None = None
        self._session: zenoh.Session | None = None
        self._state_pub: CdrPublisher | None = None
        self._codec: Codec | None = None
        self.errors: list[str] = []
        self.received: dict[str, collections.deque[ReceivedTrajectory]] = {
            c.name: collections.deque(maxlen=_KEEP)
            for c in [*self._arms.values(), *self._grippers.values()]}
        self.timeouts: dict[str, int] = {name: 0 for name in self.received}
        self.states_published = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> FakeTiago:
        """Open the session, declare the controllers' subscribers, start publishing.

        Raises:
            BusError: Zenoh refused (e.g. the listen port is in use).
        """
        if self._session is not None:
            return self
        self._codec = Codec(self.ros_distro)
        conf = BusConfig(listen=(self.listen,), multicast_scouting=False).to_zenoh()
        conf.insert_json5("mode", json.dumps(self.mode))
        try:
            self._session = zenoh.open(conf)
        except zenoh.ZError as e:
            raise BusError(f"fake TIAGo: cannot listen on {self.listen}: {e}") from e
        attach = self.transport == "rmw_zenoh"
        self._state_pub = CdrPublisher(self._session, self.topics.joint_states,
                                       qos.STATE.publisher_options(), attach=attach)
        for side in self._running_at_start:
            self.start_controller(side)
        for c in self._grippers.values():
            self._declare(c)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="fake-tiago", daemon=True)
        self._thread.start()
        logger.info("fake TIAGo (%s, %s) listening on %s; joint_states on %r; controllers %s",
                    self.transport, self.mode, self.listen, self.topics.joint_states,
                    ", ".join(self._arms[s].name for s in self._running_at_start) or "none")
        return self

    def stop(self) -> None:
        """Stop publishing and close the session (safe to call twice)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._session is not None:
            try:
                self._session.close()
            except zenoh.ZError as e:
                logger.warning("fake TIAGo: closing the session failed: %s", e)
            self._session = None
            self._state_pub = None

    def __enter__(self) -> FakeTiago:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ test controls
    def pause_states(self) -> None:
        """Stop publishing joint_states (the simulation keeps running)."""
        self._paused.set()

    def resume_states(self) -> None:
        """Publish joint_states again."""
        self._paused.clear()

    @property
    def states_paused(self) -> bool:
        """Whether joint_states are paused."""
        return self._paused.is_set()

    def start_controller(self, side: str) -> None:
        """Make the ``side`` arm controller run: subscribe to its command topic."""
        c = self._arms[side]
        if c.sub is None and self._session is not None:
            self._declare(c)

    def stop_controller(self, side: str) -> None:
        """Stop the ``side`` arm controller: undeclare its subscriber, drop its trajectory."""
        c = self._arms[side]
        if c.sub is not None:
            c.sub.undeclare()
            c.sub = None
        with self._lock:
            c.times, c.positions, c.following = [], [], False

    def positions(self) -> dict[str, float]:
        """The simulated joint positions by name [rad] or [m]."""
        with self._lock:
            return {n: float(self._q[i]) for n, i in self._index.items()}

    def set_positions(self, values: Mapping[str, float]) -> None:
        """Move joints at once (e.g. the arm was pushed) [rad] or [m]."""
        unknown = [n for n in values if n not in self._index]
        if unknown:
            raise ConfigError(f"fake TIAGo: unknown joint(s) {', '.join(unknown)}; known: "
                              f"{', '.join(self.joint_order)}")
        with self._lock:
            for n, v in values.items():
                self._q[self._index[n]] = float(v)

    def commands(self, controller: str) -> list[ReceivedTrajectory]:
        """The accepted trajectories of ``controller`` (a name), oldest first."""
        return list(self.received[controller])

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Poll ``predicate`` every millisecond until true or ``timeout_s`` [s] passed."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.001)
        return True

    # ------------------------------------------------------------------ internals
    def _declare(self, c: _Controller) -> None:
        if self._session is None:
            return
        c.sub = self._session.declare_subscriber(
            c.key, lambda sample, c=c: self._on_command(c, sample))

    def _error(self, text: str) -> None:
        self.errors.append(text)
        logger.warning("fake TIAGo: %s", text)

    def _on_command(self, c: _Controller, sample: zenoh.Sample) -> None:
        rx = time.monotonic()
        if sample.kind != zenoh.SampleKind.PUT or self._codec is None:
            return
        att: Attachment | None = None
        if self.transport == "rmw_zenoh":
            raw = sample.attachment
            if raw is None:
                self._error(f"{c.name}: sample without attachment dropped (rmw_zenoh: "
                            "'Unable to obtain attachment')")
                return
            try:
                att = Attachment.decode(raw.to_bytes())
            except ValueError as e:
                self._error(f"{c.name}: {e}")
                return
            last = c.last_seq.get(att.gid)
            if last is not None and att.seq <= last:
                self._error(f"{c.name}: attachment sequence number {att.seq} after {last}")
            c.last_seq[att.gid] = att.seq
        data = sample.payload.to_bytes()
        if data[:4] != CDR_LE_HEADER:
            self._error(f"{c.name}: payload does not start with the CDR little-endian header "
                        f"(got {data[:4].hex()})")
            return
        try:
            traj = self._codec.decode_joint_trajectory(data)
        except Exception as e:  # noqa: BLE001 - a Zenoh thread is a process boundary
            self._error(f"{c.name}: undecodable JointTrajectory: {type(e).__name__}: {e}")
            return
        problem = self._check(c, traj.joint_names, traj.stamp_ns, traj.points)
        if problem:
            self._error(f"{c.name}: {problem}; dropped")
            return
        with self._lock:
            c.times = [rx + p.time_from_start_s for p in traj.points]
            c.positions = [p.positions.copy() for p in traj.points]
            c.following = True
        self.received[c.name].append(ReceivedTrajectory(
            t_s=rx, controller=c.name, stamp_ns=traj.stamp_ns, joint_names=traj.joint_names,
            points=traj.points, attachment=att))

    @staticmethod
    def _check(c: _Controller, names: tuple[str, ...], stamp_ns: int,
               points: tuple[TrajectoryPoint, ...]) -> str:
        if names != c.joints:
            return (f"joint names {list(names)} are not the controller's joints in its order "
                    f"{list(c.joints)}")
        if stamp_ns != 0:
            return f"header.stamp is {stamp_ns} ns, expected 0 (start now)"
        if not points:
            return "no points"
        n = len(c.joints)
        t_prev = 0.0
        for k, p in enumerate(points):
            if p.positions.shape != (n,):
                return f"point {k} has {p.positions.size} positions for {n} joints"
            if p.velocities.size not in (0, n):
                return f"point {k} has {p.velocities.size} velocities for {n} joints"
            if not (np.isfinite(p.positions).all() and np.isfinite(p.velocities).all()):
                return f"point {k} has non-finite values"
            if not p.time_from_start_s > t_prev:
                return (f"point {k} time_from_start {p.time_from_start_s} s is not after "
                        f"{t_prev} s")
            t_prev = p.time_from_start_s
        return ""

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        t_prev = time.monotonic()
        next_t = t_prev
        while not self._stop.is_set():
            now = time.monotonic()
            self._step(now, now - t_prev)
            t_prev = now
            if not self._paused.is_set():
                self._publish()
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:
                next_t = time.monotonic()  # fell behind (a loaded machine): do not burst
            elif delay > 0:
                self._stop.wait(delay)

    def _step(self, now: float, dt: float) -> None:
        k = 1.0 if self.lag_s <= 0.0 else 1.0 - math.exp(-max(dt, 0.0) / self.lag_s)
        with self._lock:
            q_old = self._q.copy()
            for c in [*self._arms.values(), *self._grippers.values()]:
                if not c.following or not c.times:
                    continue
                if self.cmd_timeout_s > 0.0 and now > c.times[-1] + self.cmd_timeout_s:
                    c.following = False  # the JTC's cmd_timeout: hold where it is
                    self.timeouts[c.name] += 1
                    continue
                target = c.positions[-1]
                for t_abs, pos in zip(c.times, c.positions, strict=True):
                    if now <= t_abs:
                        target = pos
                        break
                idx = [self._index[j] for j in c.joints]
                self._q[idx] += k * (target - self._q[idx])
            if dt > 0.0:
                self._dq = (self._q - q_old) / dt

    def _publish(self) -> None:
        pub, codec = self._state_pub, self._codec
        if pub is None or codec is None:
            return
        with self._lock:
            q, dq = self._q.copy(), self._dq.copy()
        try:
            pub.put(codec.joint_state(self.joint_order, q, dq, stamp_ns=time.time_ns()))
        except zenoh.ZError as e:
            logger.debug("fake TIAGo: joint_states put failed: %s", e)
            return
        self.states_published += 1


# ---------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    """The fake's command line."""
    p = argparse.ArgumentParser(
        prog="python -m xcontrol.drivers.tiago_ros2.fake",
        description="A fake TIAGo++ on Zenoh for the tiago_ros2 driver (no ROS, no hardware). "
                    "SIGUSR1 pauses joint_states, SIGUSR2 resumes them.")
    p.add_argument("--listen", required=True, help="endpoint, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--transport", choices=TRANSPORTS, default="bridge")
    p.add_argument("--namespace", default="/", help="'/' or '/ns' (default /)")
    p.add_argument("--domain-id", type=int, default=0, help="ROS 2 domain id (rmw_zenoh)")
    p.add_argument("--distro", choices=ROS_DISTROS, default="humble",
                   help="ROS 2 distro for rmw_zenoh type hashes")
    p.add_argument("--rate", type=float, default=100.0, help="joint_states rate [Hz]")
    p.add_argument("--controllers", default="left,right",
                   help="running arm controllers, comma-separated sides (default left,right)")
    p.add_argument("--gripper", choices=GRIPPERS, default="none")
    p.add_argument("--cmd-timeout", type=float, default=1.0,
                   help="the JTC's cmd_timeout [s]; 0 disables it")
    p.add_argument("--lag", type=float, default=0.05, help="joint time constant [s]")
    p.add_argument("--mode", choices=("peer", "router"), default="peer")
    p.add_argument("--pause-after", type=float, default=None,
                   help="stop publishing joint_states after this many seconds")
    p.add_argument("--duration", type=float, default=None, help="exit after this many seconds")
    p.add_argument("--log-level", default="INFO")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the fake until SIGINT/SIGTERM (or ``--duration``); 1 if protocol errors were seen."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    sides = tuple(s for s in args.controllers.split(",") if s)
    try:
        fake = FakeTiago(args.listen, transport=args.transport, namespace=args.namespace,
                         domain_id=args.domain_id, ros_distro=args.distro, rate_hz=args.rate,
                         controllers=sides, gripper=args.gripper, cmd_timeout_s=args.cmd_timeout,
                         lag_s=args.lag, mode=args.mode)
        fake.start()
    except (ConfigError, BusError) as e:
        logger.error("%s", e)
        return 2
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: done.set())
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    if hasattr(signal, "SIGUSR1"):
        signal.signal(signal.SIGUSR1, lambda *_: fake.pause_states())
        signal.signal(signal.SIGUSR2, lambda *_: fake.resume_states())
    t0 = time.monotonic()
    try:
        while not done.is_set():
            elapsed = time.monotonic() - t0
            if args.pause_after is not None and elapsed >= args.pause_after \
                    and not fake.states_paused:
                logger.info("fake TIAGo: pausing joint_states (--pause-after)")
                fake.pause_states()
            if args.duration is not None and elapsed >= args.duration:
                break
            done.wait(0.05)
    finally:
        fake.stop()
    logger.info("fake TIAGo stopped: %d joint_states published; received %s; %d timeouts; "
                "%d protocol errors", fake.states_published,
                {k: len(v) for k, v in fake.received.items()}, sum(fake.timeouts.values()),
                len(fake.errors))
    return 1 if fake.errors else 0


if __name__ == "__main__":
    sys.exit(main())
