"""Goal sequences: the basis of pick-and-place, as YAML files and their offline execution.

    xcontrol goals run configs/goals/pick_place_kinova.yaml --robot kinova_gen3 --out pp.npz

A goal sequence is a list of steps (top-level, or under ``steps:`` with optional ``name``,
``robot`` and ``on_failure``)::

    name: pick and place
    robot: kinova_gen3          # optional: the robot it was written for (checked when given)
    on_failure: stop            # stop (default: later steps are skipped) | continue
    steps:
      - {reach: [0.50, -0.10, 0.40], frame: base, horizon: 2.0, arm: right, hold: 0.3}
      - {gripper: close, hold: 0.5}

Reach steps: ``reach`` (3 numbers [m]), ``horizon`` (> 0 [s], required), ``frame`` (``base``
default, ``body`` or a named frame, see :mod:`xcontrol.policy.runner`), ``arm`` (``right``
default, or ``left``), ``hold`` (>= 0 [s] at the goal afterwards, default 0) and ``tolerance``
(> 0 [m], default the runner's 0.01). Gripper steps: ``gripper`` (``open`` | ``close``), ``arm``
and ``hold`` (the gripper's time to act [s]; at least one frame). Parsing is strict: an unknown
key, a missing horizon, a NaN, a bad frame name or arm raises a :class:`~xcontrol.errors.GoalError`
naming the step index and the field (``goals.yaml: steps[2].horizon: ...``).

Execution (:func:`run_sequence`) first validates every reach goal against the robot (frame,
reach envelope, workspace box: see :meth:`PolicyRunner.validate_goal`), so an unreachable goal
is reported before anything moves, then runs the steps through the policy, one frame per
control period; consecutive reaches of the same arm carry the latent state over (no
re-encoding), a reach after the other arm moved encodes the current pose afresh. The result is one
:class:`~xcontrol.retarget.trajectory.JointTrajectory` (method ``policy``) with extra arrays:

* ``gripper`` (T, 2): the gripper command per frame, columns LA, RA; 0 = open, 1 = closed (an
  arm the robot lacks stays 0). Grippers start open.
* ``step`` (T,): index of the step each frame belongs to (-1: the start frame).
* ``step_status`` (n_steps,): 1 reached (gripper: done), 0 failed, -1 skipped.
* ``step_error_m`` (n_steps,): final distance to each reach goal [m] (NaN for gripper and
  skipped steps).

:meth:`GoalSequence.to_dict` gives the plain form that :func:`parse_goal_sequence` reads back
(what the runtime sends over the bus).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from xcontrol.errors import GoalError
from xcontrol.representation.skeleton import ARM_BY_SIDE as ARMS  # arm names in goal files
from xcontrol.representation.skeleton import ARM_SEGMENTS
from xcontrol.schema import safe_load

if TYPE_CHECKING:
    from xcontrol.policy.runner import PolicyRunner, RefineConfig
    from xcontrol.retarget.trajectory import JointTrajectory

#: Gripper actions and the command value they set.
GRIPPER_ACTIONS: dict[str, float] = {"open": 0.0, "close": 1.0}
ON_FAILURE: tuple[str, ...] = ("stop", "continue")
#: Longest goal horizon [s]: a reach takes seconds; a larger value is bad data (the rollout
#: would allocate one step per control period of it).
MAX_HORIZON_S = 60.0
_REACH_KEYS = ("reach", "frame", "horizon", "arm", "hold", "tolerance")
_GRIPPER_KEYS = ("gripper", "arm", "hold")
_TOP_KEYS = ("name", "robot", "on_failure", "steps")
#: Status codes of the ``step_status`` array.
STATUS_CODES: dict[str, int] = {"reached": 1, "done": 1, "failed": 0, "skipped": -1}


@dataclass(frozen=True)
class ReachStep:
    """Move an arm's end effector to a point.

    Attributes:
        index: Position in the sequence (0-based).
        target: (x, y, z) [m] in ``frame``.
        horizon_s: Time to reach it [s].
        frame: ``base``, ``body`` or a named frame.
        arm: ``right`` or ``left``.
        hold_s: Time to stay at the goal afterwards [s].
        tolerance_m: Distance under which it counts as reached [m] (``None``: the runner's).
    """

    index: int
    target: tuple[float, float, float]
    horizon_s: float
    frame: str = "base"
    arm: str = "right"
    hold_s: float = 0.0
    tolerance_m: float | None = None

    @property
    def segment(self) -> str:
        return ARMS[self.arm]

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"reach": list(self.target), "frame": self.frame,
                             "horizon": self.horizon_s, "arm": self.arm, "hold": self.hold_s}
        if self.tolerance_m is not None:
            d["tolerance"] = self.tolerance_m
        return d


@dataclass(frozen=True)
class GripperStep:
    """Open or close an arm's gripper.

    Attributes:
        index: Position in the sequence (0-based).
        action: ``open`` or ``close``.
        arm: ``right`` or ``left``.
        hold_s: Time given to the gripper [s] (at least one frame).
    """

    index: int
    action: str
    arm: str = "right"
    hold_s: float = 0.0

    @property
    def segment(self) -> str:
        return ARMS[self.arm]

    def to_dict(self) -> dict[str, Any]:
        return {"gripper": self.action, "arm": self.arm, "hold": self.hold_s}


Step = ReachStep | GripperStep


@dataclass(frozen=True)
class GoalSequence:
    """A validated goal sequence.

    Attributes:
        steps: The steps, in order.
        name: Free name.
        robot: The robot it was written for (``None``: any).
        on_failure: ``stop`` (skip the remaining steps after a failed reach) or ``continue``.
        source: Where it came from (file name), for messages.
    """

    steps: tuple[Step, ...]
    name: str = ""
    robot: str | None = None
    on_failure: str = "stop"
    source: str = "goal sequence"

    def to_dict(self) -> dict[str, Any]:
        """Plain-type form that :func:`parse_goal_sequence` reads back."""
        d: dict[str, Any] = {"name": self.name, "on_failure": self.on_failure,
                             "steps": [s.to_dict() for s in self.steps]}
        if self.robot is not None:
            d["robot"] = self.robot
        return d

    @property
    def arms(self) -> tuple[str, ...]:
        """Arm segments the sequence uses, in ``LA, RA`` order."""
        used = {s.segment for s in self.steps}
        return tuple(a for a in ARM_SEGMENTS if a in used)


# ---------------------------------------------------------------------------------- parsing
def _number(value: Any, where: str, what: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise GoalError(f"{where}: must be a number {what}, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise GoalError(f"{where}: must be finite {what}, got {value!r}")
    if positive and not v > 0:
        raise GoalError(f"{where}: must be > 0 {what}, got {value!r}")
    if not positive and v < 0:
        raise GoalError(f"{where}: must be >= 0 {what}, got {value!r}")
    return v


def _arm(value: Any, where: str) -> str:
    if value not in ARMS:
        raise GoalError(f"{where}: unknown arm {value!r}; valid: {', '.join(ARMS)}")
    return str(value)


def _parse_step(i: int, raw: Any, where: str) -> Step:
    at = f"{where} steps[{i}]"
    if not isinstance(raw, Mapping):
        raise GoalError(f"{at}: a step must be a mapping with 'reach' or 'gripper', got {raw!r}")
    keys = set(raw)
    if "reach" in keys and "gripper" in keys:
        raise GoalError(f"{at}: has both 'reach' and 'gripper'; a step does one of them")
    if "reach" in keys:
        allowed = _REACH_KEYS
    elif "gripper" in keys:
        allowed = _GRIPPER_KEYS
    else:
        raise GoalError(f"{at}: needs 'reach' or 'gripper', got keys "
                        f"{sorted(map(str, keys)) or 'none'}")
    unknown = sorted(str(k) for k in keys - set(allowed))
    if unknown:
        raise GoalError(f"{at}: unknown key(s) {', '.join(map(repr, unknown))}; allowed: "
                        f"{', '.join(allowed)}")
    arm = _arm(raw.get("arm", "right"), f"{at}.arm")
    hold = _number(raw.get("hold", 0.0), f"{at}.hold", "[s] >= 0")
    if "gripper" in keys:
        action = raw["gripper"]
        if action not in GRIPPER_ACTIONS:
            raise GoalError(f"{at}.gripper: unknown action {action!r}; valid: "
                            f"{', '.join(GRIPPER_ACTIONS)}")
        return GripperStep(index=i, action=str(action), arm=arm, hold_s=hold)
    target = raw["reach"]
    if not isinstance(target, (list, tuple)) or len(target) != 3:
        raise GoalError(f"{at}.reach: must be 3 numbers [x, y, z] [m], got {target!r}")
    xyz = tuple(_number_any(v, f"{at}.reach[{j}]") for j, v in enumerate(target))
    if "horizon" not in keys:
        raise GoalError(f"{at}.horizon: missing; a reach step needs a horizon > 0 [s]")
    horizon = _number(raw["horizon"], f"{at}.horizon", "[s]", positive=True)
    if horizon > MAX_HORIZON_S:
        raise GoalError(f"{at}.horizon: must be at most {MAX_HORIZON_S:g} [s], got "
                        f"{raw['horizon']!r}")
    frame = raw.get("frame", "base")
    if not isinstance(frame, str) or not frame.strip():
        raise GoalError(f"{at}.frame: must be a frame name (base, body or a calibrated frame), "
                        f"got {frame!r}")
    tol = raw.get("tolerance")
    tolerance = None if tol is None else _number(tol, f"{at}.tolerance", "[m]", positive=True)
    return ReachStep(index=i, target=xyz, horizon_s=horizon,  # type: ignore[arg-type]
                     frame=frame, arm=arm, hold_s=hold, tolerance_m=tolerance)


def _number_any(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise GoalError(f"{where}: must be a number [m], got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise GoalError(f"{where}: must be finite [m], got {value!r}")
    return v


def parse_goal_sequence(data: Any, where: str = "goal sequence") -> GoalSequence:
    """A :class:`GoalSequence` from plain data (a list of steps, or a mapping with ``steps``).

    Args:
        data: Parsed YAML / JSON.
        where: For messages (the file name).

    Raises:
        GoalError: Naming the step index and field of the first problem.
    """
    meta: Mapping[str, Any] = {}
    if isinstance(data, Mapping):
        unknown = sorted(str(k) for k in set(data) - set(_TOP_KEYS))
        if unknown:
            raise GoalError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; "
                            f"allowed: {', '.join(_TOP_KEYS)}")
        if "steps" not in data:
            raise GoalError(f"{where}: missing 'steps' (a list of reach / gripper steps)")
        meta, raw_steps = data, data["steps"]
    else:
        raw_steps = data
    if not isinstance(raw_steps, (list, tuple)) or not raw_steps:
        raise GoalError(f"{where}: steps must be a non-empty list, got {raw_steps!r}")
    steps = tuple(_parse_step(i, s, where) for i, s in enumerate(raw_steps))
    name = meta.get("name", "")
    if not isinstance(name, str):
        raise GoalError(f"{where}: name must be a string, got {name!r}")
    robot = meta.get("robot")
    if robot is not None and (not isinstance(robot, str) or not robot):
        raise GoalError(f"{where}: robot must be a robot name, got {robot!r}")
    on_failure = meta.get("on_failure", "stop")
    if on_failure not in ON_FAILURE:
        raise GoalError(f"{where}: on_failure {on_failure!r} is not one of "
                        f"{', '.join(ON_FAILURE)}")
    return GoalSequence(steps=steps, name=name, robot=robot, on_failure=str(on_failure),
                        source=where)


def load_goal_sequence(path: str | Path) -> GoalSequence:
    """Read and validate a goal-sequence YAML file.

    Raises:
        GoalError: The file is missing or malformed, or a step is invalid (naming the file,
            the step index and the field).
    """
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise GoalError(f"goal sequence file not found: {path}") from None
    except OSError as e:
        raise GoalError(f"{path}: cannot be read: {e}") from e
    try:
        data = safe_load(text)
    except yaml.YAMLError as e:
        raise GoalError(f"{path}: malformed YAML: {e}") from e
    return parse_goal_sequence(data, f"{path}:")


# ---------------------------------------------------------------------------------- execution
@dataclass(frozen=True)
class StepResult:
    """What one step did.

    Attributes:
        index: Step index.
        kind: ``reach`` or ``gripper``.
        status: ``reached`` / ``failed`` (reach), ``done`` (gripper) or ``skipped``.
        frames: (first, last + 1) frame indices of the step (hold included) in the trajectory.
        error_m: Final distance to the goal [m] (reach steps that ran).
        policy_error_m: The same before the refinement [m].
        goal_body: The goal in the body frame [m] (reach steps).
    """

    index: int
    kind: str
    status: str
    frames: tuple[int, int] = (0, 0)
    error_m: float | None = None
    policy_error_m: float | None = None
    goal_body: tuple[float, float, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"index": self.index, "kind": self.kind, "status": self.status,
                             "frames": list(self.frames)}
        if self.error_m is not None:
            d["error_m"] = round(self.error_m, 6)
            d["policy_error_m"] = round(float(self.policy_error_m or 0.0), 6)
        if self.goal_body is not None:
            d["goal_body"] = [round(v, 6) for v in self.goal_body]
        return d


@dataclass(frozen=True)
class SequenceResult:
    """A goal sequence run offline.

    Attributes:
        trajectory: The joint trajectory with the extra arrays (module docstring).
        steps: One :class:`StepResult` per step.
    """

    trajectory: JointTrajectory
    steps: tuple[StepResult, ...] = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        """Every step reached / done."""
        return all(s.status in ("reached", "done") for s in self.steps)


def validate_sequence(seq: GoalSequence, runners: Mapping[str, PolicyRunner],
                      q_start: np.ndarray, *, robot: str | None = None,
                      check_workspace: bool = True) -> list[np.ndarray | None]:
    """Check every step against the robot before anything moves.

    Args:
        seq: The sequence.
        runners: One runner per arm segment (``RA``/``LA``) of the robot.
        q_start: (dof,) start joints [rad]/[m].
        robot: The robot's name, checked against ``seq.robot``.
        check_workspace: Also check the workspace boxes.

    Returns:
        The goal of each step in the body frame (``None`` for gripper steps).

    Raises:
        GoalError: Naming the step: an arm the robot lacks, an unknown frame, an unreachable
            goal.
    """
    if seq.robot is not None and robot is not None and seq.robot != robot:
        raise GoalError(f"{seq.source} is written for robot {seq.robot!r}, not {robot!r}")
    goals: list[np.ndarray | None] = []
    for step in seq.steps:
        at = f"{seq.source} steps[{step.index}]"
        runner = runners.get(step.segment)
        if runner is None:
            have = ", ".join(k for k, a in ARMS.items() if a in runners) or "none"
            raise GoalError(f"{at}.arm: {step.arm!r} is not available on this robot; arms: "
                            f"{have}")
        if isinstance(step, GripperStep):
            goals.append(None)
            continue
        try:
            goals.append(runner.validate_goal(step.target, step.horizon_s, step.frame, q_start,
                                              check_workspace=check_workspace))
        except GoalError as e:
            raise GoalError(f"{at}: {e}") from e
    return goals


def run_sequence(seq: GoalSequence, runners: Mapping[str, PolicyRunner],
                 q_start: np.ndarray | None = None, *, refine: RefineConfig | bool | None = None,
                 check_workspace: bool = True, source: str | None = None) -> SequenceResult:
    """Execute a goal sequence offline.

    Args:
        seq: The sequence.
        runners: One :class:`~xcontrol.policy.runner.PolicyRunner` per arm segment the robot
            has (``{"RA": ..., "LA": ...}``), all of the same robot and rate.
        q_start: (dof,) start joints [rad]/[m]; the robot's home pose when omitted.
        refine: The final latent refinement of each reach (beyond the paper).
        check_workspace: Reject goals outside the workspace boxes.
        source: The trajectory's ``source`` (default: the sequence's).

    Returns:
        The :class:`SequenceResult`.

    Raises:
        GoalError: A step is invalid for this robot (before anything runs).
    """
    from xcontrol.retarget.trajectory import JointTrajectory

    if not runners:
        raise GoalError("run_sequence needs at least one arm runner")
    first = next(iter(runners.values()))
    robot = first.robot
    rate = first.rate_hz
    for seg, r in runners.items():
        if r.robot.name != robot.name or r.rate_hz != rate or r.arm != seg:
            raise GoalError(f"run_sequence: runner {seg!r} is for {r.robot.name} {r.arm} at "
                            f"{r.rate_hz} Hz; all must be one robot at one rate, keyed by arm")
    q = np.array(robot.home if q_start is None else q_start, dtype=np.float64)
    if q.shape != (robot.dof,) or not np.all(np.isfinite(q)):
        raise GoalError(f"start pose must be {robot.dof} finite joints for {robot.name}, got "
                        f"shape {q.shape}")
    goals = validate_sequence(seq, runners, q, robot=robot.name,
                              check_workspace=check_workspace)
    frames: list[np.ndarray] = [q.copy()]
    grip = np.zeros(2)
    grips: list[np.ndarray] = [grip.copy()]
    owner: list[int] = [-1]
    results: list[StepResult] = []
    latent: np.ndarray | None = None
    latent_arm = ""
    stopped = False
    for step, goal in zip(seq.steps, goals, strict=True):
        if stopped:
            results.append(StepResult(step.index, _kind(step), "skipped"))
            continue
        begin = len(frames)
        runner = runners[step.segment]
        if isinstance(step, GripperStep):
            grip[ARM_SEGMENTS.index(step.segment)] = GRIPPER_ACTIONS[step.action]
            n = max(1, int(round(step.hold_s * rate)))
            frames += [q.copy() for _ in range(n)]
            grips += [grip.copy() for _ in range(n)]
            owner += [step.index] * n
            results.append(StepResult(step.index, "gripper", "done", (begin, len(frames))))
            continue
        # Consecutive reaches of one arm continue from the last latent (no re-encoding jump);
        # after the other arm moved, the pose is encoded afresh.
        res = runner.run(q, goal, step.horizon_s, "body",
                         latent=latent if latent_arm == step.segment else None, refine=refine,
                         validate=False)
        latent, latent_arm = res.latent, step.segment
        q = np.array(res.q[-1])
        tol = step.tolerance_m if step.tolerance_m is not None else runner.tolerance_m
        reached = res.error_m <= tol
        n_hold = int(round(step.hold_s * rate)) if reached else 0
        new = [row.copy() for row in res.q[1:]] + [q.copy() for _ in range(n_hold)]
        frames += new
        grips += [grip.copy() for _ in new]
        owner += [step.index] * len(new)
        results.append(StepResult(step.index, "reach", "reached" if reached else "failed",
                                  (begin, len(frames)), float(res.error_m),
                                  float(res.policy_error_m),
                                  tuple(float(v) for v in goal)))  # type: ignore[arg-type]
        if not reached and seq.on_failure == "stop":
            stopped = True
    status = np.array([STATUS_CODES[r.status] for r in results], dtype=np.int8)
    errors = np.array([np.nan if r.error_m is None else r.error_m for r in results])
    traj = JointTrajectory(
        robot=robot.name, joint_names=robot.joint_names,
        t=np.arange(len(frames), dtype=np.float64) / rate, q=np.stack(frames),
        source=source or seq.source, method="policy",
        extra={"gripper": np.stack(grips), "step": np.asarray(owner, dtype=np.int32),
               "step_status": status, "step_error_m": errors})
    return SequenceResult(trajectory=traj, steps=tuple(results))


def _kind(step: Step) -> str:
    return "gripper" if isinstance(step, GripperStep) else "reach"


def runners_for(robot: str, *, checkpoint: str | Path | None = None,
                policy: str | Path | None = None, arms: Sequence[str] | None = None,
                loaded: tuple[Any, Any] | None = None, **kwargs: Any) -> dict[str, PolicyRunner]:
    """One :class:`PolicyRunner` per arm of ``robot`` that the policy serves, sharing one
    loaded latent space and policy (defaults: the shipped checkpoints).

    Args:
        robot: Robot name.
        checkpoint: Latent checkpoint.
        policy: Policy checkpoint.
        arms: Arm segments wanted (default: every arm the robot has and the policy serves).
        loaded: ``(latent model, load_policy(...) result)`` already loaded from ``checkpoint``
            and ``policy``, to skip loading them again.
        **kwargs: Passed to :class:`PolicyRunner` (``frame_resolver``, ``refine`` ...).

    Raises:
        GoalError: No arm of the robot is served by the policy.
    """
    from xcontrol.model.checkpoint import load_checkpoint
    from xcontrol.policy.runner import PolicyRunner, load_policy
    from xcontrol.retarget.latent import default_checkpoint
    from xcontrol.robots.catalog import load_robot

    model = load_robot(robot)
    if loaded is None:
        ck = Path(checkpoint) if checkpoint is not None else default_checkpoint()
        loaded = (load_checkpoint(ck, kind="latent", require_robots=(model.name,))[0],
                  load_policy(policy))
    latent, (pol, spec, _) = loaded
    wanted = tuple(arms) if arms is not None else tuple(
        a for a in ARM_SEGMENTS if a in model.segment_names and a in spec.arms)
    if not wanted:
        raise GoalError(f"robot {model.name!r} has no arm the policy serves (robot segments "
                        f"{', '.join(model.segment_names)}, policy arms {', '.join(spec.arms)})")
    return {a: PolicyRunner(latent, pol, model, a, spec=spec, **kwargs)  # type: ignore[arg-type]
            for a in wanted}

