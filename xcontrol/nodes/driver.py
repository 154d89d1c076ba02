"""The driver node: one robot's :class:`~xcontrol.control.host.DriverHost` on the bus.

Run by the supervisor (``xcontrol up --config configs/demo.yaml --mock``) as its own process with
``run(cfg, session, stop)``, one node per robot. The host loop runs at ``host.rate_hz`` on the
real monotonic clock; each iteration:

1. takes the newest :class:`~xcontrol.bus.messages.JointTarget` from a latest-value slot on
   ``keys.target(robot)`` (a ring of one: a flood only replaces the value) and offers it to
   :meth:`DriverHost.set_target <xcontrol.control.host.DriverHost.set_target>`;
2. runs one host tick (read, validate, shield, smooth, send);
3. applies a pending gripper command (the latest one wins);
4. publishes, each at its own rate: :class:`~xcontrol.bus.messages.JointState`
   (``state_rate_hz``), :class:`~xcontrol.bus.messages.AppliedCommand` (at once when a new target
   is first applied, else ``applied_rate_hz``), :class:`~xcontrol.bus.messages.RobotStatus` (at
   once on every change, else ``status_rate_hz``) and :class:`~xcontrol.bus.messages.NodeStats`
   (``stats_period_s``).

E-stop: a callback subscriber on both :meth:`Keys.estop_keys
<xcontrol.bus.keys.Keys.estop_keys>` (global and per robot) latches the host's e-stop the moment
the message arrives (not at the next tick) and publishes a RobotStatus in ESTOP right away, whose
``t_ns`` minus the e-stop's ``t_ns`` is the delivery latency. The global and the robot's own
e-stop latch separately; the host is released only when both are released.

Sequence numbers: the host needs strictly increasing target sequence numbers.
:class:`SequenceGate` maps each sender's ``(t_ns, seq)`` onto one increasing counter: a message
whose ``seq`` is not above the sender's last is passed on as a duplicate (the host rejects and
counts it) unless its stamp is newer, which is a restarted sender (``seq`` starts again at 0)
and is accepted.

Mapping of host statuses onto :class:`~xcontrol.bus.messages.RobotState`: OK -> OK; HOLD and
STALE (no fresh target: holding) -> HOLD; ESTOP -> ESTOP; FAULT -> FAULT; DISCONNECTED -> STALE
(no fresh joint state) while the driver is connected, else DISCONNECTED.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from xcontrol.bus.keys import Keys, is_valid_name
from xcontrol.control.host import HostConfig
from xcontrol.control.timing import Clock, MonotonicClock
from xcontrol.errors import ConfigError, DriverError
from xcontrol.nodes.stats import StatsReporter

if TYPE_CHECKING:
    import zenoh

    from xcontrol.control.driver import Driver
    from xcontrol.robots.limits import JointLimits

logger = logging.getLogger(__name__)

#: Targets whose positions are kept to report what an applied command was asked for.
_KEEP_TARGETS = 64
#: Limit kinds that mark a joint of an AppliedCommand as limited.
_HIT_KINDS = ("position", "velocity", "acceleration", "jerk", "stop_distance")
#: Position limits only plausible in degrees start here [rad] (no joint turns 4 pi).
_DEGREES_RAD = 4.0 * math.pi


def _positive(where: str, value: float, unit: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            math.isfinite(value) and value > 0.0):
        raise ConfigError(f"{where}: must be a finite number > 0 {unit}, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class LimitsConfig:
    """Stricter limits than the robot profile's, for a gentler run (never looser).

    Attributes:
        velocity_scale: Factor on every joint's velocity limit, in (0, 1] [-].
        acceleration_scale: Factor on every joint's acceleration limit, in (0, 1] [-].
        jerk_scale: Factor on every joint's jerk limit, in (0, 1] [-].
        position: Narrower position ranges per joint, ``{joint: [lower, upper]}`` [rad] or [m];
            they must lie inside the profile's range (the hardware range minus its margin).
        velocity: Lower velocity limits per joint, ``{joint: max}`` [rad/s] or [m/s]; at most the
            profile's (hardware) velocity limit.
    """

    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0
    jerk_scale: float = 1.0
    position: dict[str, tuple[float, float]] = field(default_factory=dict)
    velocity: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key in ("velocity_scale", "acceleration_scale", "jerk_scale"):
            value = getattr(self, key)
            _positive(f"limits.{key}", value, "[-]")
            if value > 1.0:
                raise ConfigError(f"limits.{key}: {value} would raise the limits above the "
                                  "robot's hardware limits; scales are in (0, 1]")
        for joint, v in self.velocity.items():
            _positive(f"limits.velocity.{joint}", v, "[rad/s]")
        for joint, rng in self.position.items():
            lo, hi = rng
            if not lo < hi:
                raise ConfigError(f"limits.position.{joint}: lower {lo} must be below upper {hi}")

    def apply(self, limits: JointLimits) -> JointLimits:
        """The profile's limits made stricter by this config.

        Args:
            limits: The profile's limits.

        Returns:
            New limits; ``hardware_*`` stay the robot's own.

        Raises:
            ConfigError: An unknown joint, or a value above the robot's limits (naming the key,
                the value and the limit; a value that is only plausible in degrees says so).
        """
        from xcontrol.robots.limits import JointLimits

        lower, upper = limits.lower.copy(), limits.upper.copy()
        velocity = limits.velocity * self.velocity_scale
        for key, table in (("position", self.position), ("velocity", self.velocity)):
            for joint in table:
                if joint not in limits.names:
                    raise ConfigError(f"limits.{key}.{joint}: unknown joint; joints: "
                                      f"{', '.join(limits.names)}")
        for joint, (lo, hi) in self.position.items():
            i = limits.names.index(joint)
            for bound, value, ok in (("lower", lo, lo >= limits.lower[i] - 1e-12),
                                     ("upper", hi, hi <= limits.upper[i] + 1e-12)):
                if not ok:
                    hint = (" (it looks like degrees; limits are in radians: "
                            f"{value} deg = {math.radians(value):.4f} rad)"
                            if abs(value) > _DEGREES_RAD else "")
                    raise ConfigError(
                        f"limits.position.{joint}: {bound} {value} is outside the robot's range "
                        f"[{limits.lower[i]:.4f}, {limits.upper[i]:.4f}] rad (hardware limits "
                        f"minus the profile's margin){hint}")
            lower[i], upper[i] = lo, hi
        for joint, v in self.velocity.items():
            i = limits.names.index(joint)
            if v > limits.velocity[i] + 1e-12:
                hint = (" (it looks like deg/s; velocities are in rad/s: "
                        f"{v} deg/s = {math.radians(v):.4f} rad/s)" if v > 4.0 * math.pi
                        else "")
                raise ConfigError(f"limits.velocity.{joint}: {v} is above the robot's hardware "
                                  f"velocity limit {limits.velocity[i]:.4f} rad/s{hint}")
            velocity[i] = min(velocity[i], v)
        return JointLimits(names=limits.names, lower=lower, upper=upper, velocity=velocity,
                           acceleration=limits.acceleration * self.acceleration_scale,
                           jerk=limits.jerk * self.jerk_scale,
                           hardware_lower=limits.hardware_lower,
                           hardware_upper=limits.hardware_upper,
                           hardware_velocity=limits.hardware_velocity,
                           sources={**limits.sources, "runtime": "stricter limits from the "
                                                                 "deployment config"})


@dataclass(frozen=True, kw_only=True)
class DriverNodeConfig:
    """Configuration of one driver node (built by :mod:`xcontrol.runtime.config`).

    Attributes:
        robot: Robot name (key chunk of its topics).
        node_name: Liveliness token and message sender.
        profile: Robot profile name or path (default: ``robot``).
        driver: The driver section: ``type`` plus the type's own keys.
        host: Driver host settings (rate, timeouts, shield).
        limits: Stricter limits for this run.
        workspace: Check the arms against the profile's feasible set: its keep-out volumes
            (from the robot's geometry) and its workspace boxes where it has them.
        state_rate_hz: JointState publication rate [Hz].
        status_rate_hz: RobotStatus rate besides every change [Hz].
        applied_rate_hz: AppliedCommand rate besides every newly applied target [Hz].
        stats_period_s: NodeStats period [s].
    """

    robot: str
    node_name: str = ""
    profile: str = ""
    driver: dict[str, Any] = field(default_factory=lambda: {"type": "mock"})
    host: HostConfig = field(default_factory=HostConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    workspace: bool = True
    state_rate_hz: float = 100.0
    status_rate_hz: float = 10.0
    applied_rate_hz: float = 50.0
    stats_period_s: float = 1.0

    def __post_init__(self) -> None:
        if not is_valid_name(self.robot):
            raise ConfigError(f"robot: {self.robot!r} is not a valid name (letters, digits, "
                              "'_', '-', '.')")
        if not self.node_name:
            object.__setattr__(self, "node_name", f"driver_{self.robot}")
        if not is_valid_name(self.node_name):
            raise ConfigError(f"node_name: {self.node_name!r} is not a valid name")
        if not self.profile:
            object.__setattr__(self, "profile", self.robot)
        if not isinstance(self.driver, Mapping) or not isinstance(self.driver.get("type"), str):
            raise ConfigError(f"driver: needs a mapping with a 'type' key, got {self.driver!r}")
        for key in ("state_rate_hz", "status_rate_hz", "applied_rate_hz"):
            value = getattr(self, key)
            _positive(key, value, "[Hz]")
            if value > self.host.rate_hz:
                raise ConfigError(f"{key}: {value} Hz is above host.rate_hz {self.host.rate_hz} "
                                  "Hz; nothing is published faster than the loop runs")
        _positive("stats_period_s", self.stats_period_s, "[s]")


class SequenceGate:
    """Maps each sender's ``(t_ns, seq)`` onto one strictly increasing sequence for the host.

    In order (``seq`` above the sender's last): the next number. A restarted sender (``seq``
    not above its last but ``t_ns`` newer than its last message): accepted as in order and
    counted in :attr:`restarts`. A duplicate, replay or reordered message: the current number
    again, which the host rejects as ``sequence``.

    No single message can lock a sender out: one stamped far ahead (``seq`` 2^64 - 1, the
    largest ``t_ns``) would make every later real message look old. Refused messages that form
    a stream of their own (each newer than the one before in both ``t_ns`` and ``seq``) are
    taken as the sender's live stream after :data:`RESYNC_AFTER` of them, and counted in
    :attr:`resyncs`.
    """

    def __init__(self) -> None:
        self._last: dict[str, tuple[int, int]] = {}
        self._refused: dict[str, tuple[int, int, int]] = {}
        self.value = -1
        self.restarts = 0
        self.resyncs = 0

    def map(self, sender: str, t_ns: int, seq: int) -> int:
        """The host sequence number of one message.

        Args:
            sender: The message's sender.
            t_ns: Its sender stamp [ns].
            seq: Its sequence number.
        """
        last = self._last.get(sender)
        if last is not None and seq <= last[1]:
            if t_ns <= last[0]:
                if not self._live(sender, t_ns, seq):
                    return max(self.value, 0)
                self.resyncs += 1
                logger.warning("sender %r: %d messages in a row were older than one it sent "
                               "before (seq %d): taking them as its live stream", sender,
                               RESYNC_AFTER, last[1])
            else:
                self.restarts += 1
                logger.info("sender %r restarted (seq %d after %d); accepting its new stream",
                            sender, seq, last[1])
        self._refused.pop(sender, None)
        self._last[sender] = (t_ns, seq)
        self.value += 1
        return self.value

    def _live(self, sender: str, t_ns: int, seq: int) -> bool:
        """Count a refused message; whether the refused ones now form a live stream."""
        prev = self._refused.get(sender)
        count = prev[2] + 1 if prev is not None and t_ns > prev[0] and seq > prev[1] else 1
        self._refused[sender] = (t_ns, seq, count)
        return count >= RESYNC_AFTER


#: Refused messages in a row, each newer than the one before, after which a sender's stream is
#: taken as live again (a single message stamped far ahead cannot lock the sender out).
RESYNC_AFTER = 3


#: Host status name -> RobotState name (DISCONNECTED depends on the connection, see module doc).
_STATE_NAMES: dict[str, str] = {"ok": "OK", "hold": "HOLD", "stale": "HOLD", "estop": "ESTOP",
                                "fault": "FAULT"}


@dataclass
class DriverNodeSummary:
    """What a driver node did (returned by :func:`run` and logged).

    Attributes:
        ticks: Host ticks.
        targets: Targets taken from the bus.
        published: Messages published per topic.
        estops: E-stop messages received (engage and release).
        grippers: Gripper commands applied.
        counters: The host's counters at the end.
        final_status: The host status at the end.
    """

    ticks: int = 0
    targets: int = 0
    published: dict[str, int] = field(default_factory=dict)
    estops: int = 0
    grippers: int = 0
    counters: dict[str, int] = field(default_factory=dict)
    final_status: str = ""


def _in_order(q: np.ndarray, given: tuple[str, ...] | None,
              names: tuple[str, ...]) -> np.ndarray:
    """Positions ``q`` named ``given`` in the robot's joint order (as given when unnamed or
    not a permutation: the host rejects those)."""
    if given is None or given == names or sorted(given) != sorted(names):
        return q
    index = {n: i for i, n in enumerate(given)}
    return q[[index[n] for n in names]]


def _robot_state(host_status: Any, connected: bool) -> Any:
    from xcontrol.bus.messages import RobotState

    name = host_status.value
    if name == "disconnected":
        return RobotState.STALE if connected else RobotState.DISCONNECTED
    return RobotState[_STATE_NAMES[name]]


def _ee_function(model: Any, segments: tuple[str, ...]) -> Callable[[np.ndarray], dict]:
    """``q (n,) -> {segment: end effector (3,)}`` [m] in the body frame, one FK per call."""
    from xcontrol.representation.skeleton import ARM_KEYPOINTS

    index = [(s, model.keypoint_names.index(ARM_KEYPOINTS[s][2])) for s in segments]

    def ee(q: np.ndarray) -> dict[str, np.ndarray]:
        kp = model.keypoints_single(q)
        return {s: kp[i] for s, i in index}

    return ee


class _Every:
    """A due-check on an absolute schedule: true once per ``period_s`` [s], never in bursts."""

    def __init__(self, period_s: float, start: float) -> None:
        self.period = period_s
        self.next = start

    def due(self, now: float) -> bool:
        if now < self.next:
            return False
        self.next += self.period
        if self.next <= now:  # fell more than a period behind: restart from now
            self.next = now + self.period
        return True


def build_host(cfg: DriverNodeConfig, *, clock: Clock, driver: Driver | None = None,
               on_applied: Callable[[Any], None] | None = None,
               on_status: Callable[[Any, str], None] | None = None) -> tuple[Any, Driver]:
    """The robot's driver and driver host as ``cfg`` describes them (driver not connected).

    Args:
        cfg: The node config.
        clock: The host's clock.
        driver: Use this driver instead of building one from ``cfg.driver`` (tests).
        on_applied: The host's ``on_applied``.
        on_status: The host's ``on_status``.

    Returns:
        ``(host, driver)``.

    Raises:
        ConfigError: The driver section or the limits are invalid.
        RobotModelError: The profile is invalid.
    """
    from dataclasses import replace

    from xcontrol.control.driver import make_driver
    from xcontrol.control.host import DriverHost
    from xcontrol.robots.profile import load_profile

    profile = load_profile(cfg.profile)
    limits = cfg.limits.apply(profile.limits)
    host_cfg = cfg.host
    ee_fn = None
    feasible = None
    if cfg.workspace and (profile.workspace or profile.keep_out):
        from xcontrol.control.safety import FeasibleSet
        from xcontrol.robots.catalog import load_robot
        from xcontrol.robots.keepout import arm_points, arm_rows

        model = load_robot(cfg.profile)
        boxes = dict(host_cfg.shield.workspace)
        for seg, box in profile.workspace.items():
            boxes.setdefault(seg, (tuple(box.lower), tuple(box.upper)))
        host_cfg = replace(host_cfg, shield=replace(host_cfg.shield, workspace=boxes))
        if boxes:
            ee_fn = _ee_function(model, tuple(boxes))
        rows, labels = arm_rows(model.keypoint_names, model.segment_names)
        hand = profile.keep_out.hand_m

        def points(q: np.ndarray) -> np.ndarray:
            return arm_points(model.keypoints_single(q), rows, hand)

        feasible = FeasibleSet(points, labels, profile.keep_out)
    if driver is None:
        driver = make_driver(cfg.driver, limits=limits, clock=clock,
                             where=f"robots.{cfg.robot}.driver")
    host = DriverHost(driver, limits, host_cfg, clock=clock, ee_fn=ee_fn,
                      on_applied=on_applied, on_status=on_status, feasible=feasible,
                      name=cfg.robot)
    return host, driver


def run(cfg: DriverNodeConfig, session: zenoh.Session, stop: threading.Event, *,
        keys: Keys | None = None, clock: Clock | None = None,
        driver: Driver | None = None) -> DriverNodeSummary:
    """Run the driver node until ``stop`` is set.

    Args:
        cfg: The node's config.
        session: An open Zenoh session (the node does not close it).
        stop: Set to stop the node; checked every tick.
        keys: The deployment's keys (namespace ``xcontrol`` by default).
        clock: The host loop's clock (the real monotonic clock by default).
        driver: A driver to host instead of building one from ``cfg.driver`` (tests).

    Returns:
        The run's summary (also logged).

    Raises:
        ConfigError: The driver or host config is invalid.
        DriverError: The driver cannot connect.
        BusError: The bus refused a subscription or publication.
    """
    from xcontrol.bus import messages as msgs
    from xcontrol.bus import qos
    from xcontrol.bus.messages import DecodeStats, joint_names_hash
    from xcontrol.bus.session import LatestValue, Publisher, Subscriber, publisher_for
    from xcontrol.control.types import JointTarget as HostTarget

    keys = keys if keys is not None else Keys()
    clock = clock if clock is not None else MonotonicClock()
    robot = cfg.robot
    name = cfg.node_name
    summary = DriverNodeSummary()
    applied_q: list[Any] = []
    status_changed = threading.Event()

    def on_applied(cmd: Any) -> None:
        applied_q.append(cmd)

    def on_status(status: Any, detail: str) -> None:
        status_changed.set()

    host, drv = build_host(cfg, clock=clock, driver=driver, on_applied=on_applied,
                           on_status=on_status)
    names = host.names
    expected_hash = joint_names_hash(names)
    gate = SequenceGate()
    requested: OrderedDict[int, np.ndarray] = OrderedDict()
    node_rejected: dict[str, int] = {}
    decode = DecodeStats()
    counts: dict[str, int] = {}
    estop_lock = threading.Lock()
    latched = {"global": False, "robot": False}
    pending_gripper: list[bool] = []
    rel = {topic: keys.robot(robot, topic)[len(keys.namespace) + 1:]
           for topic in ("state", "applied", "status", "target", "estop", "gripper")}

    count_lock = threading.Lock()

    def count(key: str) -> None:
        with count_lock:
            counts[key] = counts.get(key, 0) + 1

    def status_message(state: Any = None, detail: str | None = None) -> Any:
        # Also called from the e-stop callback (a zenoh thread) while the loop adds keys: work
        # on copies (dict() of a dict is one step under the GIL).
        rejected = {k: v for k, v in dict(host.rejected).items() if v}
        for k, v in dict(node_rejected).items():
            rejected[k] = rejected.get(k, 0) + v
        hs = host.status
        if state is None:
            state = _robot_state(hs, drv.is_connected)
        if detail is None:
            detail = host.fault_reason or host.estop_reason
        return msgs.RobotStatus(robot=robot, state=state, rejected=rejected,
                                holds=host.events["holds"],
                                limit_hits=sum(dict(host.latch.started).values()),
                                overruns=host.timer.overruns + host.rate.overruns,
                                detail=detail[:msgs.MAX_TEXT_BYTES])

    t0 = clock.now()
    drv.connect()
    pubs: list[Any] = []
    subs: list[Any] = []
    token = None
    stats: StatsReporter | None = None
    try:
        state_pub = publisher_for(session, keys, robot, "state", sender=name)
        applied_pub = publisher_for(session, keys, robot, "applied", sender=name)
        status_pub = publisher_for(session, keys, robot, "status", sender=name)
        stats_pub = Publisher(session, keys.node_stats(name), msgs.NodeStats, sender=name,
                              qos=qos.STATS)
        pubs += [state_pub, applied_pub, status_pub, stats_pub]

        def publish_status(msg: Any) -> None:
            status_pub.put(msg)
            count(f"pub/{rel['status']}")

        def on_estop(which: str, msg: Any) -> None:
            summary.estops += 1
            count(f"recv/{rel['estop'] if which == 'robot' else 'estop'}")
            with estop_lock:
                if msg.engage:
                    latched[which] = True
                    reason = msg.reason or f"e-stop from {msg.sender or 'unknown'}"
                    host.estop(f"{which} e-stop: {reason}")
                    publish_status(status_message(msgs.RobotState.ESTOP,
                                                  f"{which} e-stop: {reason}"))
                else:
                    latched[which] = False
                    if not any(latched.values()):
                        host.release_estop()
                    else:
                        logger.warning("[%s] %s e-stop released; the other one is still "
                                       "engaged", robot, which)

        def on_gripper(msg: Any) -> None:
            count(f"recv/{rel['gripper']}")
            if msg.robot != robot:
                node_rejected["gripper_robot"] = node_rejected.get("gripper_robot", 0) + 1
                return
            with estop_lock:
                pending_gripper[:] = [not msg.close]

        global_key, robot_key = keys.estop_keys(robot)
        subs.append(Subscriber(session, global_key, msgs.EStop,
                               lambda m: on_estop("global", m), stats=decode))
        subs.append(Subscriber(session, robot_key, msgs.EStop,
                               lambda m: on_estop("robot", m), stats=decode))
        subs.append(Subscriber(session, keys.gripper(robot), msgs.GripperCommand, on_gripper,
                               stats=decode))
        target_lv = LatestValue(session, keys.target(robot), msgs.JointTarget, stats=decode)
        subs.append(target_lv)
        token = qos.declare_liveliness(session, keys, name)

        rate_hz = cfg.host.rate_hz
        t0 = clock.now()
        state_due = _Every(1.0 / cfg.state_rate_hz, t0)
        status_due = _Every(1.0 / cfg.status_rate_hz, t0)
        stats = StatsReporter(stats_pub, cfg.stats_period_s, t0)
        applied_period = 1.0 / cfg.applied_rate_hz
        next_applied = t0
        last_applied_seq = -2
        logger.info("driver %s: %s (%s) at %g Hz, targets on %s", name, robot,
                    cfg.driver.get("type"), rate_hz, keys.target(robot))
        host.rate.reset()
        publish_status(status_message())
        while not stop.is_set():
            msg = target_lv.try_get()
            if msg is not None:
                summary.targets += 1
                count(f"recv/{rel['target']}")
                if msg.robot != robot:
                    node_rejected["robot"] = node_rejected.get("robot", 0) + 1
                elif msg.joint_names is None and msg.names_hash != expected_hash:
                    node_rejected["joint_names"] = node_rejected.get("joint_names", 0) + 1
                else:
                    seq = gate.map(msg.sender, msg.t_ns, msg.seq)
                    requested[seq] = _in_order(msg.positions, msg.joint_names, names)
                    while len(requested) > _KEEP_TARGETS:
                        requested.popitem(last=False)
                    host.set_target(HostTarget(q=msg.positions, seq=seq,
                                               names=msg.joint_names, stamp_s=msg.t_ns * 1e-9))
            host.step()
            summary.ticks += 1
            if pending_gripper:
                with estop_lock:
                    opening = pending_gripper.pop()
                try:
                    drv.set_gripper(opening)
                    summary.grippers += 1
                    count("gripper_open" if opening else "gripper_close")
                except DriverError as e:
                    node_rejected["gripper"] = node_rejected.get("gripper", 0) + 1
                    logger.error("[%s] gripper command failed: %s", robot, e)
            now = clock.now()
            if applied_q:
                cmd = applied_q[-1]
                applied_q.clear()
                if cmd.target_seq != last_applied_seq or now >= next_applied:
                    last_applied_seq = cmd.target_seq
                    hit: set[str] = set()
                    for kind in _HIT_KINDS:
                        hit.update(host.latch.active(kind))
                    applied_pub.put(msgs.AppliedCommand(
                        robot=robot, requested=requested.get(cmd.target_seq, cmd.q),
                        applied=cmd.q, limit_hit=np.array([n in hit for n in names]),
                        names_hash=expected_hash))
                    count(f"pub/{rel['applied']}")
                    next_applied = now + applied_period
            if host.last_reading is not None and state_due.due(now):
                st = host.last_reading
                dq = st.dq if st.dq is not None else np.zeros_like(st.q)
                state_pub.put(msgs.JointState(robot=robot, positions=st.q, velocities=dq,
                                              joint_names=names))
                count(f"pub/{rel['state']}")
            if status_changed.is_set() or status_due.due(now):
                status_changed.clear()
                publish_status(status_message())
            if stats.due(now):
                count(f"pub/node/{name}/stats")
                _report(stats, now, host, counts, decode, summary)
            host.rate.sleep()
    finally:
        try:
            if stats is not None:
                _report(stats, clock.now(), host, counts, decode, summary, final=True)
            if len(pubs) == 4:
                pubs[2].put(status_message())
        except Exception:  # the run's own error (if any) matters more than the last report
            logger.exception("driver %s: cannot publish the final status", name)
        if token is not None:
            token.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub
        for s in subs:
            s.close()
        for p in pubs:
            p.close()
        try:
            drv.disconnect()
        except DriverError as e:
            logger.error("driver %s: disconnect failed: %s", name, e)
        summary.published = {k[4:]: v for k, v in counts.items() if k.startswith("pub/")}
        summary.counters = host.counters()
        summary.final_status = host.status.value
        logger.info("driver %s stopped after %d ticks (%s): %s", name, summary.ticks,
                    summary.final_status, {k: v for k, v in summary.counters.items() if v})
    return summary


def _report(stats: StatsReporter, now: float, host: Any, counts: dict[str, int], decode: Any,
            summary: DriverNodeSummary, *, final: bool = False) -> None:
    """The node's NodeStats: host ticks per second, its counters, then the host's."""
    from xcontrol.bus.messages import MAX_COUNTERS

    items = dict(counts)  # a C-level copy: safe against the callbacks' increments
    items["estops_received"] = summary.estops
    for k, v in host.counters().items():
        if v and len(items) < MAX_COUNTERS:
            items.setdefault(k, v)
    stats.publish(now, summary.ticks, overruns=host.timer.overruns + host.rate.overruns,
                  decode_errors=decode.total, timer=host.timer, counters=items, final=final)
