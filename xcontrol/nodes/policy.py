"""The policy node: goal commands and goal sequences for one robot through the latent policy.

Run by the supervisor (``xcontrol up --config configs/kinova_pick_place.yaml --mock``) as its own
process with ``run(cfg, session, stop)``. It drives one robot's arms with
:class:`~xcontrol.policy.runner.PolicyRunner` (one per arm the policy serves):

* at start, once the robot's :class:`~xcontrol.bus.messages.JointState` arrives, the goal
  sequence of ``sequence:`` (a :mod:`xcontrol.policy.goals` file: reach and gripper steps, e.g.
  pre-grasp, grasp, close, lift, place, open) is validated against the robot and run step by
  step;
* afterwards, every :class:`~xcontrol.bus.messages.Goal` on ``keys.goal(robot)``
  (``xcontrol goal ROBOT X Y Z``) is run; a new goal preempts the running one, which then fails
  with reason ``preempted`` (a goal replaced before it started fails as ``superseded``).

A reach starts from the *measured* joints (so the first target is where the robot is), rolls the
policy out over the goal's horizon at ``rate_hz`` (the policy's training rate by default) and
streams the joint positions as :class:`~xcontrol.bus.messages.JointTarget` in real time, slowed
down where the rollout would move a joint faster than ``max_speed_fraction`` of its velocity
limit (:func:`retime`; the driver's smoothing would otherwise lag behind); then it keeps the last
target for the step's ``hold`` and lets the robot settle (within the tolerance and at rest)
for up to ``settle_s``.
The :class:`~xcontrol.bus.messages.GoalResult` (goal id = step index for the sequence, the
Goal's id for bus goals) says ``reached`` when the end effector of the *measured* joints is within
the tolerance (the step's, else ``tolerance_m``) of the goal, with that distance. A gripper step
publishes a :class:`~xcontrol.bus.messages.GripperCommand` and holds the arm for its ``hold``.
With ``on_failure: stop`` a failed reach skips the rest of the sequence (each skipped step is
reported failed with reason ``skipped``). While idle the node publishes no target, so the driver
holds the robot where it is.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from xcontrol.bus.keys import Keys, is_valid_name
from xcontrol.control.timing import Clock, MonotonicClock, RateLimiter
from xcontrol.errors import ConfigError, GoalError
from xcontrol.nodes.frames import AlignmentConfig
from xcontrol.nodes.stats import StatsReporter
from xcontrol.representation.skeleton import ARM_SEGMENTS

if TYPE_CHECKING:
    import zenoh

logger = logging.getLogger(__name__)

#: A joint state older than this cannot start a reach [s].
_STATE_FRESH_S = 0.5
#: A robot whose joints all move slower than this is at rest [rad/s].
_REST_RAD_S = 0.01
#: How long one wait for a goal lasts before the stop flag is checked again [s].
_POLL_S = 0.05


@dataclass(frozen=True, kw_only=True)
class PolicyNodeConfig:
    """Configuration of one policy node (see the module docstring for the behaviour).

    Attributes:
        robot: The robot it drives.
        node_name: Liveliness token and message sender.
        checkpoint: Latent checkpoint; ``None``: the shipped default.
        policy: Policy checkpoint; ``None``: the shipped default.
        sequence: A goal-sequence file run once the robot's state arrives (optional).
        arms: Arm segments to serve (``LA``/``RA``); default: every arm the robot has that the
            policy serves.
        rate_hz: Control rate of the rollout and of the published targets [Hz]; default: the
            policy's training rate.
        tolerance_m: Largest measured end-effector distance that counts as reached [m]
            (a step's own ``tolerance`` wins).
        settle_s: After a reach and its hold, how long to wait for the robot to come within
            the tolerance [s].
        start_timeout_s: How long to wait for the robot's state before the sequence fails [s].
        deterministic: Roll out with the prior mean (no sampling noise).
        seed: Seed of the sampling noise when not deterministic.
        refine: Run the runner's final latent refinement (beyond the paper).
        max_speed_fraction: The rollout is streamed no faster than this fraction of each
            joint's velocity limit (:func:`retime`; the policy's own steps can ask for more
            than the robot can do, which would only make the driver lag), in (0, 1].
        threads: Torch threads.
        stats_period_s: NodeStats period [s].
        alignment: The deployment's frames (filled in by the runtime from ``alignment:``).
        profiles: ``{robot: profile}`` of the deployment's robots (filled in by the runtime
            from ``robots:``); a robot not listed is its own profile.
    """

    robot: str
    node_name: str = "policy"
    checkpoint: Path | None = None
    policy: Path | None = None
    sequence: Path | None = None
    arms: tuple[str, ...] | None = None
    rate_hz: float | None = None
    tolerance_m: float = 0.02
    settle_s: float = 1.0
    start_timeout_s: float = 10.0
    deterministic: bool = True
    seed: int = 0
    refine: bool = False
    max_speed_fraction: float = 0.8
    threads: int = 1
    stats_period_s: float = 1.0
    alignment: AlignmentConfig = field(default_factory=AlignmentConfig)
    profiles: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key in ("robot", "node_name"):
            if not is_valid_name(getattr(self, key)):
                raise ConfigError(f"{key}: {getattr(self, key)!r} is not a valid name (letters, "
                                  "digits, '_', '-', '.')")
        if self.arms is not None:
            arms = tuple(self.arms)
            bad = [a for a in arms if a not in ARM_SEGMENTS]
            if bad or not arms or len(set(arms)) != len(arms):
                raise ConfigError(f"arms: {list(arms)} must be distinct names from "
                                  f"{', '.join(ARM_SEGMENTS)}")
            object.__setattr__(self, "arms", arms)
        if self.sequence is not None and not Path(self.sequence).is_file():
            raise ConfigError(f"sequence: goal sequence file not found: {self.sequence}")
        checks = {"tolerance_m": (1.0, "[m]"), "start_timeout_s": (600.0, "[s]"),
                  "stats_period_s": (600.0, "[s]")}
        for key, (hi, unit) in checks.items():
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 < v <= hi:
                raise ConfigError(f"{key}: must be in (0, {hi}] {unit}, got {v!r}")
        if isinstance(self.settle_s, bool) or not 0.0 <= self.settle_s <= 60.0:
            raise ConfigError(f"settle_s: must be in [0, 60] [s], got {self.settle_s!r}")
        if isinstance(self.max_speed_fraction, bool) or not (
                0.0 < self.max_speed_fraction <= 1.0):
            raise ConfigError(f"max_speed_fraction: must be in (0, 1], got "
                              f"{self.max_speed_fraction!r}")
        if self.rate_hz is not None and not (math.isfinite(self.rate_hz)
                                             and 1.0 <= self.rate_hz <= 1000.0):
            raise ConfigError(f"rate_hz: must be in [1, 1000] [Hz], got {self.rate_hz}")
        if isinstance(self.threads, bool) or not 1 <= self.threads <= 64:
            raise ConfigError(f"threads: must be an integer in [1, 64], got {self.threads!r}")


@dataclass(frozen=True)
class GoalOutcome:
    """One finished goal (also published as a GoalResult).

    Attributes:
        goal_id: Step index (sequence) or the Goal's id.
        kind: ``reach`` or ``gripper``.
        reached: Whether it was reached (a gripper step that was sent counts as reached).
        distance_m: Measured end-effector distance to the goal at the end [m] (0 for gripper).
        reason: Why it failed, or what was done.
        policy_error_m: The rollout's own final distance [m] (reach steps that ran).
    """

    goal_id: int
    kind: str
    reached: bool
    distance_m: float = 0.0
    reason: str = ""
    policy_error_m: float | None = None


@dataclass
class PolicySummary:
    """What a policy run did (returned by :func:`run` and logged).

    Attributes:
        outcomes: Every finished goal, in order.
        targets: JointTargets published.
        grippers: GripperCommands published.
        sequence_done: The start-up sequence ran to its end (every step reported).
    """

    outcomes: list[GoalOutcome] = field(default_factory=list)
    targets: int = 0
    grippers: int = 0
    sequence_done: bool = False


def retime(q: np.ndarray, dt: float, velocity: np.ndarray, fraction: float) -> np.ndarray:
    """Resample a joint trajectory so that no joint moves faster than ``fraction`` of its limit.

    Each step ``k`` keeps its duration ``dt`` unless a joint would exceed the speed, then it
    lasts ``max_j |q[k+1, j] - q[k, j]| / (fraction * velocity[j])``; the path is then sampled
    every ``dt`` by linear interpolation (first and last rows kept exactly).

    Args:
        q: (K + 1, dof) joint positions [rad]/[m], one row per ``dt``.
        dt: The step [s].
        velocity: (dof,) velocity limits [rad/s]/[m/s].
        fraction: Share of the limits to stay under, in (0, 1].

    Returns:
        (M + 1, dof) positions every ``dt`` [s], ``M >= K``.
    """
    q = np.asarray(q, dtype=np.float64)
    if len(q) < 2:
        return q.copy()
    step = np.abs(np.diff(q, axis=0)) / (fraction * np.asarray(velocity, dtype=np.float64))
    durations = np.maximum(dt, step.max(axis=1))
    t = np.concatenate([[0.0], np.cumsum(durations)])
    n = int(math.ceil(t[-1] / dt - 1e-9))
    ts = np.minimum(np.arange(n + 1) * dt, t[-1])
    out = np.stack([np.interp(ts, t, q[:, j]) for j in range(q.shape[1])], axis=1)
    out[-1] = q[-1]
    return out


class _Stopped(Exception):
    """The node is stopping or a newer goal preempts the running one."""


def build_runners(cfg: PolicyNodeConfig, loaded: tuple[Any, Any] | None = None
                  ) -> dict[str, Any]:
    """One :class:`~xcontrol.policy.runner.PolicyRunner` per served arm, sharing the models
    (``loaded``: as :func:`~xcontrol.policy.goals.runners_for`).

    Raises:
        CheckpointError: A checkpoint is missing, corrupt, lacks the robot or the policy was
            trained on another latent space.
        GoalError: No arm of the robot is served.
    """
    from xcontrol.nodes.frames import frame_graph
    from xcontrol.policy.goals import runners_for
    from xcontrol.robots.catalog import load_robot

    profile = cfg.profiles.get(cfg.robot, cfg.robot)
    graph = frame_graph(cfg.alignment, {cfg.robot: load_robot(profile)})
    base = f"{cfg.robot}/base"

    def resolve(frame: str, points: np.ndarray) -> np.ndarray:
        return graph.apply(frame, base, points)

    return runners_for(profile, checkpoint=cfg.checkpoint, policy=cfg.policy, arms=cfg.arms,
                       rate_hz=cfg.rate_hz, deterministic=cfg.deterministic, seed=cfg.seed,
                       frame_resolver=resolve, tolerance_m=cfg.tolerance_m, loaded=loaded)


def run(cfg: PolicyNodeConfig, session: zenoh.Session, stop: threading.Event, *,
        keys: Keys | None = None, clock: Clock | None = None) -> PolicySummary:
    """Run the policy node until ``stop`` is set.

    Args:
        cfg: The node's config.
        session: An open Zenoh session (the node does not close it).
        stop: Set to stop the node.
        keys: The deployment's keys (namespace ``xcontrol`` by default).
        clock: The clock pacing the targets (the real monotonic clock by default).

    Returns:
        The run's summary (also logged).

    Raises:
        CheckpointError: A checkpoint cannot be used for the robot.
        GoalError: The goal-sequence file is invalid.
        BusError: The bus refused a subscription or publication.
    """
    import torch

    from xcontrol.bus import messages as msgs
    from xcontrol.bus import qos
    from xcontrol.bus.messages import DecodeStats, joint_names_hash
    from xcontrol.bus.session import LatestValue, Publisher, Subscriber, publisher_for
    from xcontrol.policy.goals import GripperStep, load_goal_sequence, validate_sequence

    torch.set_num_threads(cfg.threads)
    keys = keys if keys is not None else Keys()
    clock = clock if clock is not None else MonotonicClock()
    name = cfg.node_name
    robot = cfg.robot
    runners = build_runners(cfg)
    first = next(iter(runners.values()))
    model = first.robot
    rate_hz = first.rate_hz
    names_hash = joint_names_hash(model.joint_names)
    sequence = load_goal_sequence(cfg.sequence) if cfg.sequence is not None else None
    summary = PolicySummary()
    decode = DecodeStats()
    goal_lock = threading.Lock()
    pending: list[Any] = []
    goal_arrived = threading.Event()
    counts: dict[str, int] = {}
    ns = len(keys.namespace) + 1

    def count(key: str) -> None:
        rel = key[ns:]
        counts[f"pub/{rel}"] = counts.get(f"pub/{rel}", 0) + 1

    superseded: list[tuple[Any, int]] = []

    def on_goal(msg: Any) -> None:
        if msg.robot != robot:
            logger.warning("policy %s: ignoring a goal for robot %r", name, msg.robot)
            return
        with goal_lock:
            superseded.extend((old, int(msg.goal_id)) for old in pending)
            pending[:] = [msg]
        goal_arrived.set()

    pubs: list[Any] = []
    subs: list[Any] = []
    token = None
    publish_stats: Any = None
    try:
        target_pub = publisher_for(session, keys, robot, "target", sender=name)
        gripper_pub = publisher_for(session, keys, robot, "gripper", sender=name)
        result_pub = publisher_for(session, keys, robot, "goal_result", sender=name)
        stats_pub = Publisher(session, keys.node_stats(name), msgs.NodeStats, sender=name,
                              qos=qos.STATS)
        pubs += [target_pub, gripper_pub, result_pub, stats_pub]
        state_lv = LatestValue(session, keys.state(robot), msgs.JointState, stats=decode)
        subs.append(state_lv)
        subs.append(Subscriber(session, keys.goal(robot), msgs.Goal, on_goal, stats=decode))
        token = qos.declare_liveliness(session, keys, name)
        limiter = RateLimiter(rate_hz, clock)
        stats = StatsReporter(stats_pub, cfg.stats_period_s, clock.now())

        def publish_stats() -> None:
            """NodeStats at the control rate it paces (targets are sent only during goals)."""
            reached = sum(1 for o in summary.outcomes if o.reached)
            items = dict(counts)
            items.update(goals_reached=reached, goals_failed=len(summary.outcomes) - reached)
            stats.publish(clock.now(), summary.targets, rate_hz=rate_hz,
                          overruns=limiter.overruns, decode_errors=decode.total, counters=items)
            count(keys.node_stats(name))

        def stats_if_due(now: float) -> None:
            if stats.due(now):
                publish_stats()

        def tick(preemptible: bool) -> None:
            """Pace one control period; raise _Stopped on stop or a newer goal."""
            limiter.sleep()
            stats_if_due(clock.now())
            if stop.is_set() or (preemptible and goal_arrived.is_set()):
                raise _Stopped("preempted" if not stop.is_set() else "stopped")

        def measured(wait_s: float = 0.0) -> np.ndarray | None:
            """The newest measured joints, if fresh; waits up to ``wait_s`` for them."""
            deadline = clock.now() + wait_s
            while True:
                msg = state_lv.peek()
                rx = state_lv.received_ns
                if msg is not None and rx is not None and (
                        (time.monotonic_ns() - rx) * 1e-9 <= _STATE_FRESH_S):
                    if msg.names_hash == names_hash:
                        return np.array(msg.positions, dtype=np.float64)
                if clock.now() >= deadline or stop.is_set():
                    return None
                clock.sleep(0.01)

        def at_rest() -> bool:
            msg = state_lv.peek()
            return msg is not None and float(np.abs(msg.velocities).max()) <= _REST_RAD_S

        def send_target(q: np.ndarray) -> None:
            target_pub.put(msgs.JointTarget(robot=robot, positions=q, names_hash=names_hash))
            summary.targets += 1
            count(target_pub.key)

        def report(outcome: GoalOutcome) -> None:
            summary.outcomes.append(outcome)
            result_pub.put(msgs.GoalResult(robot=robot, goal_id=outcome.goal_id,
                                           reached=outcome.reached,
                                           final_distance_m=outcome.distance_m,
                                           reason=outcome.reason[:msgs.MAX_TEXT_BYTES]))
            count(result_pub.key)
            level = logging.INFO if outcome.reached else logging.WARNING
            logger.log(level, "policy %s: goal %d (%s) %s, %.4f m%s", name, outcome.goal_id,
                       outcome.kind, "reached" if outcome.reached else "FAILED",
                       outcome.distance_m, f" ({outcome.reason})" if outcome.reason else "")

        def hold(q: np.ndarray, seconds: float, preemptible: bool) -> None:
            end = clock.now() + seconds
            while True:
                send_target(q)
                tick(preemptible)
                if clock.now() >= end:
                    return

        def reach(goal_id: int, arm: str, target: Any, frame: str, horizon_s: float,
                  hold_s: float, tolerance: float | None, latent: Any,
                  preemptible: bool) -> tuple[GoalOutcome, Any, np.ndarray | None]:
            runner = runners.get(arm)
            if runner is None:
                return GoalOutcome(goal_id, "reach", False, 0.0,
                                   f"arm {arm} is not served (served: "
                                   f"{', '.join(runners)})"), latent, None
            q0 = measured(wait_s=1.0)
            if q0 is None:
                return GoalOutcome(goal_id, "reach", False, 0.0,
                                   "no fresh joint state from the robot"), latent, None
            try:
                res = runner.run(q0, target, horizon_s, frame, latent=latent,
                                 refine=cfg.refine or None)
            except GoalError as e:
                return GoalOutcome(goal_id, "reach", False, 0.0, str(e)), latent, None
            tol = tolerance if tolerance is not None else cfg.tolerance_m
            path = retime(res.q, runner.dt, model.limits.velocity, cfg.max_speed_fraction)
            try:
                for row in path[1:]:
                    send_target(row)
                    tick(preemptible)
                last = np.array(res.q[-1])
                hold(last, hold_s, preemptible)
                end = clock.now() + cfg.settle_s
                while True:
                    q = measured()
                    dist = (float(np.linalg.norm(runner.ee(q) - res.goal)) if q is not None
                            else math.inf)
                    if (dist <= tol and at_rest()) or clock.now() >= end:
                        break
                    send_target(last)
                    tick(preemptible)
            except _Stopped as e:
                q = measured()
                dist = float(np.linalg.norm(runner.ee(q) - res.goal)) if q is not None else 0.0
                return GoalOutcome(goal_id, "reach", False, dist, str(e),
                                   res.error_m), res.latent, np.array(res.q[-1])
            if not math.isfinite(dist):
                return GoalOutcome(goal_id, "reach", False, 0.0,
                                   "lost the robot's joint state", res.error_m), res.latent, last
            ok = dist <= tol
            reason = "" if ok else (f"measured end effector {dist:.4f} m from the goal, "
                                    f"tolerance {tol:.4f} m (policy rollout ended "
                                    f"{res.error_m:.4f} m away)")
            return GoalOutcome(goal_id, "reach", ok, dist, reason, res.error_m), res.latent, last

        def run_sequence() -> None:
            if sequence is None:  # only called with a sequence; narrows the type
                return
            q0 = measured(wait_s=cfg.start_timeout_s)
            if q0 is None:
                for step in sequence.steps:
                    report(GoalOutcome(step.index, "gripper" if isinstance(step, GripperStep)
                                       else "reach", False, 0.0,
                                       f"no joint state from {robot} within "
                                       f"{cfg.start_timeout_s} s"))
                return
            try:
                validate_sequence(sequence, runners, q0, robot=robot)
            except GoalError as e:
                for step in sequence.steps:
                    report(GoalOutcome(step.index, "gripper" if isinstance(step, GripperStep)
                                       else "reach", False, 0.0, str(e)))
                return
            logger.info("policy %s: running %s (%d steps)", name, sequence.name or
                        sequence.source, len(sequence.steps))
            latent = None
            last: np.ndarray | None = None
            failed_at: int | None = None
            for step in sequence.steps:
                kind = "gripper" if isinstance(step, GripperStep) else "reach"
                if stop.is_set():
                    report(GoalOutcome(step.index, kind, False, 0.0, "stopped"))
                    continue
                if failed_at is not None:
                    report(GoalOutcome(step.index, kind, False, 0.0,
                                       f"skipped: step {failed_at} failed (on_failure: stop)"))
                    continue
                if isinstance(step, GripperStep):
                    close = step.action == "close"
                    gripper_pub.put(msgs.GripperCommand(robot=robot, close=close))
                    summary.grippers += 1
                    count(gripper_pub.key)
                    q_hold = last if last is not None else measured(wait_s=1.0)
                    try:
                        if q_hold is not None:
                            hold(q_hold, max(step.hold_s, 1.0 / rate_hz), preemptible=False)
                    except _Stopped:
                        report(GoalOutcome(step.index, kind, False, 0.0, "stopped"))
                        continue
                    report(GoalOutcome(step.index, kind, True, 0.0, f"gripper {step.action}"))
                    continue
                outcome, latent, q_last = reach(step.index, step.segment, step.target,
                                                step.frame, step.horizon_s, step.hold_s,
                                                step.tolerance_m, latent, preemptible=False)
                last = q_last if q_last is not None else last
                report(outcome)
                if not outcome.reached and sequence.on_failure == "stop":
                    failed_at = step.index
            summary.sequence_done = not stop.is_set()

        if sequence is not None:
            run_sequence()
        while not stop.is_set():
            if not goal_arrived.wait(_POLL_S):
                stats_if_due(clock.now())
                continue
            with goal_lock:
                goal = pending.pop() if pending else None
                dropped, superseded[:] = list(superseded), []
                goal_arrived.clear()
            for old, by in dropped:
                report(GoalOutcome(int(old.goal_id), "reach", False, 0.0,
                                   f"superseded by goal {by} before it started"))
            if goal is None:
                continue
            limiter.reset()
            outcome, _, _ = reach(int(goal.goal_id), goal.arm, np.array(goal.position),
                                  goal.frame, float(goal.horizon_s), 0.0, None, None,
                                  preemptible=True)
            report(outcome)
    finally:
        try:
            if publish_stats is not None:
                publish_stats()                  # the final figures, uptime and overruns too
        except Exception:  # the run's own error (if any) matters more than the last stats
            logger.exception("policy %s: cannot publish the final NodeStats", name)
        if token is not None:
            token.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub
        for s in subs:
            s.close()
        for p in pubs:
            p.close()
        reached = sum(1 for o in summary.outcomes if o.reached)
        logger.info("policy %s stopped: %d goals (%d reached), %d targets, %d gripper commands",
                    name, len(summary.outcomes), reached, summary.targets, summary.grippers)
    return summary
