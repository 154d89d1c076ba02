"""Goal reaching with the latent policy: the autoregressive loop of the paper (Section II-E).

Python API::

    from xcontrol.policy import PolicyRunner
    runner = PolicyRunner.from_checkpoints("tiago_dual", arm="right")   # shipped defaults
    res = runner.run(runner.robot.home, goal=[0.5, -0.3, 0.1], horizon_s=2.0, frame="base")
    res.q        # (K + 1, dof) joints [rad]/[m] at res.t (K + 1,) [s]; res.error_m [m]

Each control step ``k`` (``K = round(T * rate)`` steps of ``dt = 1 / rate``) does, as in the
paper::

    v̄ = (p_goal - p_ee(q_k)) / (L * (T - k dt))     intention [arm lengths/s]
    d̂ = decoder(z_arm, v̄, w)                      w ~ N(0, I), or w = 0 (deterministic)
    z_arm <- clip(z_arm + d̂ * fps / rate, -1, 1)
    q_{k+1} = q_start with the arm's joints from D_r(D_X(z))

``p_ee`` is the FK of the current *decoded* pose (the start pose at ``k = 0``), in the body
frame; ``L`` is the robot's arm length (upper arm + forearm, :attr:`RobotModel.arm_lengths`), so
``v̄`` is in the same normalized shoulder units as the human training data (the goal and the EE
share the shoulder, which cancels in the difference). The arm latent ``z_arm`` starts as the arm
subspace of ``E_X(E_r(q_start))`` (or a latent state carried over from a previous reach); the
other subspaces stay fixed and only the arm's joints change. ``z_arm`` is kept in [-1, 1], the
range of the encoders. Near the end of the horizon ``v̄`` can exceed every speed in the training
data (the checkpoint's ``v_max`` metadata); it is not clipped: clipping it at ``v_max`` measured
slightly worse final errors on all robots we tried (the policy extrapolates in the right
direction and the closed loop needs the large intention to close the last centimetres).

Frames of a goal (the vocabulary every goal in xcontrol uses):

* ``body``: the robot's canonical body frame (x forward, y left, z up), origin at the profile's
  origin link: what FK, features and the latent space use;
* ``base``: the origin link's own frame (``profile.body_frame.link``): ``p_body = R(rpy)^T
  p_base``. For most profiles the rotation is the identity; for kinova_gen3 the base is the
  table-mounted ``base_link`` (z up) and the body frame is it pitched by -90 degrees;
* any other name: resolved by the ``frame_resolver`` callable given to the runner, mapping
  ``(name, points (N, 3))`` to points in the ``base`` frame (e.g. a calibrated
  :class:`~xcontrol.control.alignment.FrameGraph`:
  ``lambda f, p: graph.apply(f, f"{robot}/base", p)``).

Goal validation (:meth:`PolicyRunner.validate_goal`) rejects NaN/inf, a non-positive horizon, an
unknown frame and an unreachable goal (farther from the shoulder centre than the arm's largest
reach over sampled poses, or nearer than its smallest, or outside the profile's workspace box;
see :meth:`PolicyRunner.reach_envelope`), each
as a :class:`~xcontrol.errors.GoalError` naming the value and the valid range.

Speed: a step is one fused pass of the policy decoder, D_X and the arm rows of D_r (plain
``F.linear`` calls on detached weights) plus the numpy FK of one pose: about 0.7 ms on one CPU
core at the paper's sizes. Run torch with one thread for this (``torch.set_num_threads(1)``):
such small operations gain nothing from more, and two threads on a busy 2-core CPU made a step
~30x slower in our measurements. :meth:`PolicyRunner.run_batch` runs many trials as one batch.

Refinement (beyond the paper, off by default, :class:`RefineConfig`): after the last policy step
a few damped Gauss-Newton steps on the EE error move ``z_arm`` through D_X, D_r and the FK
(batched, differentiable), keeping the best iterate per trial, so the final error never grows.
The correction is blended into the last ``blend_s`` seconds of the trajectory with a
minimum-jerk ramp, so the motion does not jump at the end.
"""

from __future__ import annotations

import hashlib
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from xcontrol.errors import CheckpointError, GoalError, RobotModelError, XControlError
from xcontrol.human.synthetic import minimum_jerk
from xcontrol.model.latent import LatentSpaceModel
from xcontrol.model.mlp import fused_steps, run_fused
from xcontrol.model.policy import CVAEPolicy
from xcontrol.policy.goals import MAX_HORIZON_S
from xcontrol.representation.skeleton import ARM_BY_SIDE, ARM_KEYPOINTS, ARM_SEGMENTS
from xcontrol.robots.keepout import arm_points, arm_rows, penetration
from xcontrol.robots.model import RobotModel
from xcontrol.robots.urdf import rpy_matrix

log = logging.getLogger(__name__)

#: The code appended to the intention when one policy serves both arms.
ARM_CODE: dict[str, float] = {"LA": -1.0, "RA": 1.0}
#: The frames every robot has; any other frame needs a resolver.
BUILTIN_FRAMES: tuple[str, ...] = ("body", "base")
#: Latent state-dict prefixes of the core (E_h, E_X, D_X) that a policy depends on.
CORE_PREFIXES: tuple[str, ...] = ("human_encoder.", "cross_encoder.", "cross_decoder.")
#: Seeded arm poses used to measure an arm's reach envelope.
_REACH_SAMPLES = 4096
#: Slack on the sampled reach envelope for goal validation: relative, and absolute [m].
_REACH_SLACK = 0.02
_REACH_MARGIN_M = 0.01

FrameResolver = Callable[[str, np.ndarray], np.ndarray]


def arm_segment(arm: str) -> str:
    """The latent segment of an arm name: ``right``/``RA`` -> ``RA``, ``left``/``LA`` -> ``LA``.

    Raises:
        GoalError: Not an arm name.
    """
    if isinstance(arm, str):
        if arm in ARM_BY_SIDE:
            return ARM_BY_SIDE[arm]
        if arm in ARM_SEGMENTS:
            return arm
    raise GoalError(f"unknown arm {arm!r}; valid: right, left (or RA, LA)")


def default_policy_checkpoint() -> Path:
    """The policy shipped beside the default latent checkpoint (``--policy`` omitted)."""
    from importlib.resources import files

    return Path(str(files("xcontrol"))) / "assets" / "policy_default.pt"


def latent_core_sha256(model: LatentSpaceModel) -> str:
    """SHA-256 of the core weights (E_h, E_X, D_X): equal for a latent space and every
    checkpoint made from it by ``xcontrol add-robot`` (which freezes the core), so a policy
    trained on one runs unchanged on the others."""
    h = hashlib.sha256()
    state = model.state_dict()
    for key in sorted(k for k in state if k.startswith(CORE_PREFIXES)):
        t = state[key].detach().to("cpu").contiguous()
        h.update(key.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


# ---------------------------------------------------------------------------------- policy spec
@dataclass(frozen=True)
class PolicySpec:
    """What the runner must know about a trained policy (from its checkpoint metadata).

    Attributes:
        arms: Arm segments the policy serves (``("LA", "RA")`` or one of them).
        arm_code: The condition is ``(v̄, a)`` with the arm code ``a`` (:data:`ARM_CODE`), one
            policy for both arms: ``v_dim`` 4; otherwise it is ``v̄`` alone (``v_dim`` 3).
        fps: Frame rate of the training motions [Hz]: ``d̂`` is the latent step per
            ``1 / fps`` seconds.
        latent_core_sha256: :func:`latent_core_sha256` of the latent space it was trained on
            (empty when unknown: no check).
    """

    arms: tuple[str, ...] = ("RA",)
    arm_code: bool = False
    fps: float = 50.0
    latent_core_sha256: str = ""

    def __post_init__(self) -> None:
        arms = tuple(self.arms)
        if not arms or any(a not in ARM_SEGMENTS for a in arms) or len(set(arms)) != len(arms):
            raise CheckpointError(f"policy arms {list(arms)} must be distinct names from "
                                  f"{', '.join(ARM_SEGMENTS)}")
        if len(arms) > 1 and not self.arm_code:
            raise CheckpointError(f"a policy serving arms {list(arms)} needs the arm code")
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise CheckpointError(f"policy fps must be finite and > 0 [Hz], got {self.fps}")
        object.__setattr__(self, "arms", arms)

    @property
    def v_dim(self) -> int:
        """Width of the condition the policy reads."""
        return 4 if self.arm_code else 3

    @classmethod
    def from_metadata(cls, meta: Mapping[str, Any], where: str = "policy") -> PolicySpec:
        """From the metadata of a policy checkpoint written by ``xcontrol train-policy``.

        Raises:
            CheckpointError: A field is missing or invalid (naming ``where``).
        """
        try:
            return cls(arms=tuple(meta["arms"]), arm_code=bool(meta["arm_code"]),
                       fps=float(meta["fps"]),
                       latent_core_sha256=str(meta.get("latent_core_sha256", "")))
        except KeyError as e:
            raise CheckpointError(f"{where}: policy metadata lacks {e.args[0]!r} (not written "
                                  "by xcontrol train-policy?)") from None
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"{where}: invalid policy metadata: {e}") from e

    def to_metadata(self) -> dict[str, Any]:
        """Plain-type form stored in the checkpoint metadata."""
        return {"arms": list(self.arms), "arm_code": self.arm_code, "fps": self.fps,
                "latent_core_sha256": self.latent_core_sha256,
                "condition": ["v_x", "v_y", "v_z"] + (["arm"] if self.arm_code else [])}

    def condition(self, arm: str, v: torch.Tensor) -> torch.Tensor:
        """The policy condition ``(B, v_dim)`` for arm segment ``arm`` and intentions ``v``
        ``(B, 3)`` [arm lengths/s]."""
        if not self.arm_code:
            return v
        return torch.cat([v, v.new_full((v.shape[0], 1), ARM_CODE[arm])], dim=1)

    def check(self, policy: CVAEPolicy, latent: LatentSpaceModel, *, strict: bool = True,
              where: str = "policy") -> None:
        """Raise unless ``policy`` fits this spec and ``latent``.

        Args:
            policy: The policy network.
            latent: The latent space it will run in.
            strict: A latent core other than the one the policy was trained on is an error
                (else a warning).
            where: For messages (the policy file).

        Raises:
            CheckpointError: Sizes do not match, the latent space is coupled, or (strict) the
                latent core differs.
        """
        if latent.coupled:
            raise CheckpointError(f"{where}: the latent space is the coupled variant; the "
                                  "policy needs the decoupled arm subspaces")
        if policy.z_dim != latent.subspace_dim or policy.v_dim != self.v_dim:
            raise CheckpointError(f"{where}: policy sizes z_dim={policy.z_dim}, "
                                  f"v_dim={policy.v_dim} do not fit subspaces of "
                                  f"{latent.subspace_dim} and a {self.v_dim}-D condition")
        missing = [a for a in self.arms if a not in latent.segments]
        if missing:
            raise CheckpointError(f"{where}: the latent space has no subspace for arm(s) "
                                  f"{missing}")
        if self.latent_core_sha256:
            have = latent_core_sha256(latent)
            if have != self.latent_core_sha256:
                msg = (f"{where}: trained on another latent space (core sha256 "
                       f"{self.latent_core_sha256[:12]}..., this one {have[:12]}...); its "
                       "latents mean nothing here. Retrain with xcontrol train-policy")
                if strict:
                    raise CheckpointError(msg)
                log.warning("%s", msg)


def load_policy(path: str | Path | None = None) -> tuple[CVAEPolicy, PolicySpec, dict[str, Any]]:
    """Load a policy checkpoint (default: :func:`default_policy_checkpoint`).

    Returns:
        ``(policy, spec, metadata)``; the policy is in eval mode on the CPU.

    Raises:
        CheckpointError: As :func:`~xcontrol.model.checkpoint.load_checkpoint`, or the metadata
            does not describe a policy.
    """
    from xcontrol.model.checkpoint import load_checkpoint

    path = Path(path) if path is not None else default_policy_checkpoint()
    policy, meta = load_checkpoint(path, kind="policy")
    spec = PolicySpec.from_metadata(meta, str(path))
    return policy, spec, meta  # type: ignore[return-value]


# ---------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class RefineConfig:
    """The final latent refinement (beyond the paper).

    Two stages on the final pose, each a damped Gauss-Newton on the EE error that keeps the
    best iterate per trial: first over the arm latent (through D_X, D_r and FK: the pose stays
    one the latent space decodes), then over the arm joints themselves, within their limits, for
    what the decoder cannot express (``joint_iterations``; 0 skips it).

    Attributes:
        iterations: Latent steps (>= 1).
        damping: Initial damping [arm lengths]; raised 4x after a step that did not help,
            halved after one that did (per trial).
        blend_s: The correction is ramped in (minimum jerk) over at least the last ``blend_s``
            seconds [s] (0: only the last frame changes), and longer where a faster ramp would
            move a joint beyond its velocity limit (peak ramp speed 15/8 x correction / time;
            at most the whole horizon).
        joint_iterations: Joint-space steps after the latent ones (>= 0).
        restarts: Where the joint stage ends outside the runner's tolerance (a local minimum,
            mostly a joint held at its limit), it is run again from this many seeds around
            the final pose, spread from 1/8 up to the whole joint range, and the solution
            within tolerance nearest to the final pose is kept (0: none; needs
            ``joint_iterations``). Seeded, so results are reproducible.
    """

    iterations: int = 30
    damping: float = 0.1
    blend_s: float = 0.3
    joint_iterations: int = 15
    restarts: int = 8

    def __post_init__(self) -> None:
        if isinstance(self.iterations, bool) or not isinstance(self.iterations, int) \
                or self.iterations < 1:
            raise XControlError(f"refine iterations must be an integer >= 1, got "
                                f"{self.iterations!r}")
        if not (math.isfinite(self.damping) and self.damping > 0):
            raise XControlError(f"refine damping must be > 0, got {self.damping}")
        if not (math.isfinite(self.blend_s) and self.blend_s >= 0):
            raise XControlError(f"refine blend_s must be >= 0 [s], got {self.blend_s}")
        if isinstance(self.joint_iterations, bool) or not isinstance(self.joint_iterations, int) \
                or self.joint_iterations < 0:
            raise XControlError(f"refine joint_iterations must be an integer >= 0, got "
                                f"{self.joint_iterations!r}")
        if isinstance(self.restarts, bool) or not isinstance(self.restarts, int) \
                or self.restarts < 0:
            raise XControlError(f"refine restarts must be an integer >= 0, got "
                                f"{self.restarts!r}")


@dataclass(frozen=True)
class ReachResult:
    """One goal-reaching run.

    Attributes:
        t: (K + 1,) times [s] from the start.
        q: (K + 1, dof) joints [rad]/[m]; row 0 is the start pose.
        ee: (K + 1, 3) end effector [m] in the body frame.
        goal: (3,) goal [m] in the body frame.
        error_m: Final distance to the goal [m].
        policy_error_m: Final distance before the refinement [m] (= ``error_m`` without it).
        reached: ``error_m <= tolerance_m``.
        tolerance_m: The tolerance it was judged by [m].
        latent: (latent_dim,) final latent state (pass it to the next reach to continue
            without re-encoding).
        arm: Arm segment moved.
        refined: Whether the refinement ran.
        path: How the trajectory was made: ``policy`` (the rollout as it is), ``refined``
            (the rollout with the refinement's correction ramped in) or ``direct`` (the rollout
            strayed so far that every corrected path left the workspace box: a minimum-jerk
            joint path from the start to the refined pose instead).
        start_jump_rad: Largest arm-joint change between the start pose and the first frame
            [rad]/[m]. The decoded pose of the start latent differs from the start pose by the
            latent model's reconstruction error; that offset is faded out over the horizon
            (minimum jerk), so the first frame moves by one step, not by the offset.
        wall_s: Computation time [s].
    """

    t: np.ndarray
    q: np.ndarray
    ee: np.ndarray
    goal: np.ndarray
    error_m: float
    policy_error_m: float
    reached: bool
    tolerance_m: float
    latent: np.ndarray
    arm: str
    refined: bool
    start_jump_rad: float
    wall_s: float
    path: str = "policy"

    @property
    def steps(self) -> int:
        """Policy steps run."""
        return int(self.t.shape[0] - 1)


@dataclass(frozen=True)
class BatchReachResult:
    """Many independent reaches run together (evaluation).

    Attributes:
        q_final: (B, dof) final joints [rad]/[m].
        ee_final: (B, 3) final EE [m] in the body frame.
        goal: (B, 3) goals [m] in the body frame.
        error_m: (B,) final distance to the goal [m].
        policy_error_m: (B,) the same before the refinement [m].
        start_error_m: (B,) distance at the start [m].
        steps: Policy steps per trial.
        wall_s: Computation time of the policy loop [s] (refinement excluded).
        refine_wall_s: Computation time of the refinement [s] (0 without).
    """

    q_final: np.ndarray
    ee_final: np.ndarray
    goal: np.ndarray
    error_m: np.ndarray
    policy_error_m: np.ndarray
    start_error_m: np.ndarray
    steps: int
    wall_s: float
    refine_wall_s: float


# ---------------------------------------------------------------------------------- fused nets
class PolicyRunner:
    """Drive one arm of one robot to EE goals with the latent policy.

    Args:
        latent: The latent space (decoupled; must hold ``robot``).
        policy: The c-VAE policy.
        robot: The robot's kinematic model.
        arm: ``right``/``left`` (or ``RA``/``LA``).
        spec: The policy's :class:`PolicySpec` (from its checkpoint); a right-arm-only spec
            at 50 Hz when omitted.
        rate_hz: Control rate [Hz]; the policy's training rate when omitted. At another rate
            the predicted displacements are scaled by ``fps / rate_hz``.
        deterministic: Decode with the prior mean (w = 0) instead of sampling w ~ N(0, I).
        seed: Seed of the sampling noise.
        frame_resolver: Maps ``(frame_name, points (N, 3))`` to the ``base`` frame, for goals in
            named frames; see the module docstring.
        tolerance_m: Distance under which a goal counts as reached [m].
        intention_sigma: Clip each axis of the intention to the training data's mean plus or
            minus this many standard deviations (``None``: no clip); see
            :meth:`_intention_range`.
        strict: Refuse a policy trained on another latent core (else warn).

    Raises:
        GoalError: The arm is not an arm name, or the robot lacks it, or the policy does not
            serve it.
        CheckpointError: The policy does not fit the latent space.
        RobotModelError: The latent space has no embedding for the robot.
    """

    def __init__(self, latent: LatentSpaceModel, policy: CVAEPolicy, robot: RobotModel,
                 arm: str = "right", *, spec: PolicySpec | None = None,
                 rate_hz: float | None = None, deterministic: bool = True, seed: int = 0,
                 frame_resolver: FrameResolver | None = None, tolerance_m: float = 0.01,
                 strict: bool = True, intention_sigma: float | None = 3.0) -> None:
        self.arm = arm_segment(arm)
        if intention_sigma is not None and not (math.isfinite(intention_sigma)
                                                and intention_sigma > 0):
            raise XControlError(f"intention_sigma must be > 0 or None, got {intention_sigma}")
        self.intention_sigma = intention_sigma
        self.spec = spec if spec is not None else PolicySpec()
        if self.arm not in robot.segment_names:
            raise GoalError(f"robot {robot.name!r} has no {self.arm} arm; it has segments "
                            f"{', '.join(robot.segment_names)}")
        if self.arm not in self.spec.arms:
            raise GoalError(f"the policy serves arm(s) {', '.join(self.spec.arms)}, not "
                            f"{self.arm}")
        self.spec.check(policy, latent, strict=strict)
        emb = latent.embedding(robot.name)
        if emb.spec.dof != robot.dof:
            raise RobotModelError(f"latent embedding of {robot.name!r} has {emb.spec.dof} "
                                  f"joints, the robot model {robot.dof}")
        self.latent = latent.eval()
        self.policy = policy.eval()
        self.robot = robot
        self.rate_hz = float(rate_hz) if rate_hz is not None else self.spec.fps
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise GoalError(f"control rate must be finite and > 0 [Hz], got {rate_hz}")
        self.dt = 1.0 / self.rate_hz
        self.step_scale = self.spec.fps / self.rate_hz
        self.deterministic = bool(deterministic)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.frame_resolver = frame_resolver
        if not (math.isfinite(tolerance_m) and tolerance_m > 0):
            raise GoalError(f"tolerance must be > 0 [m], got {tolerance_m}")
        self.tolerance_m = float(tolerance_m)
        self.joints = robot.segment_slice(self.arm)
        self.z_slice = latent.segment_slice(self.arm)
        names = ARM_KEYPOINTS[self.arm]
        self.shoulder_index = robot.keypoint_names.index(names[0])
        self.wrist_index = robot.keypoint_names.index(names[2])
        self.arm_length = float(sum(robot.arm_lengths[self.arm]))
        self._R_base = rpy_matrix(robot.profile.body_rpy)  # p_base = R p_body
        # Where the end effector may go: outside the profile's keep-out volumes, inflated by
        # the hand's length as well (the hand may point any way at a goal), and inside the
        # arm's workspace box where the profile has one.
        ko = robot.profile.keep_out
        box = robot.profile.workspace.get(self.arm)
        self.workspace = None
        if box is not None or ko:
            lo = [np.asarray(box.lower, dtype=np.float64)] if box is not None else []
            self.workspace = (lo, [np.asarray(box.upper, dtype=np.float64)] if box else [],
                              ko.lower - ko.hand_m, ko.upper + ko.hand_m, ko.names)
        self._build_fused(emb)
        self._reach: dict[bytes, tuple[np.ndarray, float, float]] = {}

    @classmethod
    def from_checkpoints(cls, robot: str, arm: str = "right", *,
                         checkpoint: str | Path | None = None, policy: str | Path | None = None,
                         **kwargs: Any) -> PolicyRunner:
        """A runner from checkpoint files (defaults: the shipped latent space and policy).

        Args:
            robot: Robot name (catalog name or profile path).
            arm: ``right`` or ``left``.
            checkpoint: Latent checkpoint.
            policy: Policy checkpoint.
            **kwargs: Passed to :class:`PolicyRunner`.
        """
        from xcontrol.model.checkpoint import load_checkpoint
        from xcontrol.retarget.latent import default_checkpoint
        from xcontrol.robots.catalog import load_robot

        model = load_robot(robot)
        ck = Path(checkpoint) if checkpoint is not None else default_checkpoint()
        latent, _ = load_checkpoint(ck, kind="latent", require_robots=(model.name,))
        pol, spec, _ = load_policy(policy)
        return cls(latent, pol, model, arm, spec=spec, **kwargs)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ fused inference
    def _build_fused(self, emb: Any) -> None:
        """Detached copies of the decoder path for this arm: D_X, D_r rows of the arm's joints,
        and the policy decoder; a plain list of F.linear calls per step (no module look-ups).
        Gradients still flow to the *inputs*, which the refinement uses."""
        self._dx = fused_steps(self.latent.cross_decoder)
        self._dx_mask = self.latent.decoder_mask(self.robot.name)
        dr = fused_steps(emb.decoder)
        w, b, act = dr[-1]
        dr[-1] = (w[self.joints].clone(), b[self.joints].clone(), act)
        self._dr = dr
        self._q_mid = emb.q_mid[self.joints].clone()
        self._q_half = emb.q_half[self.joints].clone()
        self._q_lo = emb.q_lower[self.joints].clone()
        self._q_hi = emb.q_upper[self.joints].clone()
        self._v_max = torch.as_tensor(np.array(self.robot.limits.velocity)[self.joints],
                                      dtype=torch.float32)
        p = self.policy
        self._pol = fused_steps(p.decoder)
        self._z_mean, self._z_std = p.z_mean.clone(), p.z_std.clone()
        self._v_mean, self._v_std = p.v_mean.clone(), p.v_std.clone()
        self._d_mean, self._d_std = p.d_mean.clone(), p.d_std.clone()

    def decode_arm(self, z: torch.Tensor) -> torch.Tensor:
        """The arm's joints ``(B, n_arm)`` [rad]/[m] for full latents ``(B, latent_dim)``:
        exactly the arm columns of ``latent.decode_robot(robot, z)`` (differentiable in z)."""
        z = torch.clamp(z, -1.0, 1.0)
        if self._dx_mask is not None:
            z = z * self._dx_mask
        e = run_fused(z, self._dx)
        u = torch.tanh(run_fused(e, self._dr))
        return torch.clamp(self._q_mid + self._q_half * u, min=self._q_lo, max=self._q_hi)

    def policy_step(self, z_arm: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """The policy's displacement ``(B, z_dim)`` for arm latents and intentions ``(B, 3)``
        [arm lengths/s], scaled to one control period (same as ``policy.sample``)."""
        cond = self.spec.condition(self.arm, v)
        shape = (z_arm.shape[0], self.policy.latent_dim)
        if self.deterministic:
            w = z_arm.new_zeros(shape)
        else:
            w = torch.randn(shape, generator=self.generator, dtype=z_arm.dtype)
        h = torch.cat([(z_arm - self._z_mean) / self._z_std,
                       (cond - self._v_mean) / self._v_std, w], dim=1)
        d = run_fused(h, self._pol) * self._d_std + self._d_mean
        return d * self.step_scale if self.step_scale != 1.0 else d

    def encode(self, q: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Full latents ``(B, latent_dim)`` of joints ``(B, dof)`` [rad]/[m]."""
        qt = torch.as_tensor(np.asarray(q, dtype=np.float32) if not isinstance(q, torch.Tensor)
                             else q, dtype=torch.float32)
        if qt.ndim == 1:
            qt = qt[None]
        with torch.no_grad():
            return self.latent.encode_robot(self.robot.name, qt)

    # ------------------------------------------------------------------ kinematics
    def _keypoints(self, q: torch.Tensor) -> torch.Tensor:
        """(B, K, 3) keypoints [m] in the body frame; the numpy FK for one pose."""
        if q.shape[0] == 1 and not q.requires_grad:
            kp = self.robot.keypoints_single(q[0].detach().double().numpy())
            return torch.from_numpy(kp)[None].to(q.dtype)
        return self.robot.keypoints(q).to(q.dtype)

    def ee(self, q: np.ndarray) -> np.ndarray:
        """(3,) EE (wrist keypoint) of joints ``q`` (dof,) [m] in the body frame."""
        return self.robot.keypoints_single(np.asarray(q, dtype=np.float64))[self.wrist_index]

    def shoulder(self, q: np.ndarray) -> np.ndarray:
        """(3,) shoulder keypoint of joints ``q`` (dof,) [m] in the body frame."""
        return self.robot.keypoints_single(np.asarray(q, dtype=np.float64))[self.shoulder_index]

    def reach_envelope(self, q_start: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
        """The arm's reach envelope with the other joints at ``q_start`` (home when omitted).

        The shoulder keypoint itself moves with the first arm joints on many robots (it sits
        off the first joint's axis), so the envelope is centred on a fixed point: the mean
        shoulder position over seeded random arm poses. Cached per pose of the other joints.

        Returns:
            ``(centre (3,) [m] body frame, smallest, largest EE distance from it [m])`` over
            the sampled arm poses.
        """
        q = self.robot.home if q_start is None else self._start(q_start)
        others = np.ones(self.robot.dof, dtype=bool)
        others[self.joints] = False
        key = q[others].tobytes()
        if key not in self._reach:
            gen = torch.Generator().manual_seed(0)
            qs = torch.as_tensor(np.array(q), dtype=self.robot.dtype).repeat(_REACH_SAMPLES, 1)
            qs[:, self.joints] = self.robot.sample(_REACH_SAMPLES, gen)[:, self.joints]
            with torch.no_grad():
                kp = self.robot.keypoints(qs).double()
            centre = kp[:, self.shoulder_index].mean(dim=0)
            dist = (kp[:, self.wrist_index] - centre).norm(dim=-1)
            if len(self._reach) > 64:
                self._reach.clear()
            self._reach[key] = (centre.numpy(), float(dist.min()), float(dist.max()))
        return self._reach[key]

    def to_body(self, point: Sequence[float] | np.ndarray, frame: str = "body") -> np.ndarray:
        """A point [m] given in ``frame`` expressed in the body frame.

        Raises:
            GoalError: A non-finite point, or an unknown frame (listing the known ones).
        """
        p = _point(point, "goal")
        if not isinstance(frame, str) or not frame:
            raise GoalError(f"goal frame must be a frame name, got {frame!r}")
        if frame == "body":
            return p
        if frame != "base":
            if self.frame_resolver is None:
                raise GoalError(f"unknown goal frame {frame!r}; valid: body, base (named frames "
                                "need an alignment, e.g. xcontrol goals run --calibration)")
            try:
                p = np.asarray(self.frame_resolver(frame, p[None]), dtype=np.float64)
            except XControlError as e:
                raise GoalError(f"unknown goal frame {frame!r}: {e}") from e
            except KeyError as e:
                raise GoalError(f"unknown goal frame {frame!r}: {e}") from e
            if p.shape != (1, 3):
                raise GoalError(f"frame resolver for {frame!r} returned shape {p.shape}, "
                                "expected (1, 3)")
            p = _point(p[0], f"goal in frame {frame!r}")
        return self._R_base.T @ p

    def validate_goal(self, goal: Sequence[float] | np.ndarray, horizon_s: float,
                      frame: str = "body", q_start: np.ndarray | None = None, *,
                      check_reach: bool = True, check_workspace: bool = True) -> np.ndarray:
        """Check a goal and return it in the body frame.

        Args:
            goal: (3,) goal position [m] in ``frame``.
            horizon_s: Time to reach it [s].
            frame: ``body``, ``base`` or a named frame (see the module docstring).
            q_start: Start joints (dof,) (for the shoulder position); home when omitted.
            check_reach: Reject goals outside the arm's reach envelope.
            check_workspace: Reject goals outside the profile's workspace box of the arm.

        Returns:
            (3,) goal [m] in the body frame.

        Raises:
            GoalError: NaN/inf, a non-positive or non-finite horizon, an unknown frame, or an
                unreachable goal; the message names the value and the valid range.
        """
        _horizon(horizon_s)
        p = self.to_body(goal, frame)
        q0 = self.robot.home if q_start is None else self._start(q_start)
        where = f"goal {np.round(np.asarray(goal, dtype=float), 4).tolist()} ({frame})"
        if check_reach:
            centre, lo, hi = self.reach_envelope(q0)
            dist = float(np.linalg.norm(p - centre))
            far = hi * (1.0 + _REACH_SLACK) + _REACH_MARGIN_M
            near = max(lo * (1.0 - _REACH_SLACK) - _REACH_MARGIN_M, 0.0)
            if dist > far:
                raise GoalError(f"{where} is unreachable: {dist:.3f} m from the {self.arm} "
                                f"shoulder centre of {self.robot.name}, beyond the arm's reach "
                                f"of {hi:.3f} m")
            if dist < near:
                raise GoalError(f"{where} is unreachable: {dist:.3f} m from the {self.arm} "
                                f"shoulder centre of {self.robot.name}, nearer than the arm's "
                                f"smallest reach of {lo:.3f} m")
        if check_workspace and self.workspace is not None:
            box_lo, box_hi, ko_lo, ko_hi, ko_names = self.workspace
            for lo_b, hi_b in zip(box_lo, box_hi, strict=True):
                if np.any(p < lo_b) or np.any(p > hi_b):
                    raise GoalError(f"{where} is outside the {self.arm} workspace box of "
                                    f"{self.robot.name}: body-frame {np.round(p, 3).tolist()} "
                                    f"not in [{lo_b.tolist()}, {hi_b.tolist()}] m")
            depth, _, which = penetration(p[None], ko_lo, ko_hi)
            if depth[0] > 0.0:
                raise GoalError(f"{where} is inside the keep-out volume "
                                f"{ko_names[which[0]]!r} of {self.robot.name} (within its "
                                f"margin and the hand's length): body-frame "
                                f"{np.round(p, 3).tolist()} m")
        return p

    def _start(self, q_start: np.ndarray) -> np.ndarray:
        q = np.array(q_start, dtype=np.float64)
        if q.shape != (self.robot.dof,) or not np.all(np.isfinite(q)):
            raise GoalError(f"start pose must be {self.robot.dof} finite joint values for "
                            f"{self.robot.name}, got shape {q.shape}")
        return q

    # ------------------------------------------------------------------ the loop
    def _intention_range(self) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Per-axis bounds of the intention v [arm lengths/s]: the training data's mean plus
        or minus ``intention_sigma`` standard deviations (``None``: unbounded). Near the end of
        the horizon ``(goal - ee) / remaining`` grows without bound; past the range the policy
        saw it extrapolates into large, jerky latent steps."""
        if self.intention_sigma is None:
            return None, None
        mean, std = self._v_mean[:3], self._v_std[:3]
        return mean - self.intention_sigma * std, mean + self.intention_sigma * std

    @staticmethod
    def _ramp(frames: int) -> torch.Tensor:
        """(frames,) minimum-jerk ramp at frames 1..frames, from near 0 to exactly 1."""
        tau = np.arange(1, frames + 1, dtype=np.float64) / frames
        return torch.as_tensor(minimum_jerk(tau), dtype=torch.float32)

    def _with_offset(self, q_arm: torch.Tensor, offset: torch.Tensor, w: torch.Tensor
                     ) -> torch.Tensor:
        """Decoded arm joints plus ``w`` times the start offset, inside the limits."""
        return torch.clamp(q_arm + w[..., None] * offset, min=self._q_lo, max=self._q_hi)

    def _rollout(self, q0: torch.Tensor, z0: torch.Tensor, goal: torch.Tensor, steps: int,
                 record: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, list]:
        """The autoregressive loop, batched: returns final (q, ee, z) and the recorded
        (q, ee, z) per step when ``record``. The start offset (start pose minus the decoded
        start latent) fades out over the steps; the final pose is the decoded one."""
        q = q0.clone()
        z = z0.clone()
        za = z[:, self.z_slice].clone()
        ee = self._keypoints(q)[:, self.wrist_index]
        offset = q0[:, self.joints] - self.decode_arm(z0)
        fade = 1.0 - self._ramp(steps)
        frames = []
        scale = 1.0 / self.arm_length
        v_lo, v_hi = self._intention_range()
        for k in range(steps):
            remaining = (steps - k) * self.dt
            v = (goal - ee) * (scale / remaining)
            if v_lo is not None:
                v = torch.clamp(v, min=v_lo, max=v_hi)
            za = torch.clamp(za + self.policy_step(za, v), -1.0, 1.0)
            z[:, self.z_slice] = za
            q[:, self.joints] = self._with_offset(self.decode_arm(z), offset, fade[k])
            ee = self._keypoints(q)[:, self.wrist_index]
            if record:
                frames.append((q.clone(), ee.clone(), z.clone()))
        return q, ee, z, frames

    def _gauss_newton(self, x0: torch.Tensor, forward: Any, goal: torch.Tensor,
                      lower: torch.Tensor | float, upper: torch.Tensor | float, iterations: int,
                      damping: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Damped Gauss-Newton on the EE error over ``x`` (B, n), clamped to [lower, upper],
        keeping the best iterate per trial. ``forward(x) -> (q, ee)``; the error is measured in
        arm lengths. Returns the best (x, q, error [m])."""
        scale = 1.0 / self.arm_length
        best_x = x0.detach().clone()
        with torch.no_grad():
            best_q, ee = forward(best_x)
        best_err = (goal - ee).norm(dim=1)
        lam = torch.full_like(best_err, damping)
        eye = torch.eye(3, dtype=best_x.dtype)
        for _ in range(iterations):
            x = best_x.clone().requires_grad_(True)
            _, ee = forward(x)
            rows = [torch.autograd.grad(ee[:, c].sum(), x, retain_graph=c < 2)[0]
                    for c in range(3)]
            J = torch.stack(rows, dim=1) * scale                         # (B, 3, n)
            e = ((goal - ee) * scale).detach()                           # (B, 3)
            # Active set: a coordinate at a bound whose descent direction points outward
            # is frozen, so the free ones take the whole step (a clamped step through a
            # saturated joint stalls instead; g1 trials stuck with an elbow at its limit).
            descent = (J.transpose(1, 2) @ e[..., None])[..., 0]          # (B, n)
            frozen = ((best_x <= lower + 1e-6) & (descent < 0)) \
                | ((best_x >= upper - 1e-6) & (descent > 0))
            J = J * (~frozen)[:, None, :]
            A = J @ J.transpose(1, 2) + (lam ** 2)[:, None, None] * eye
            step = (J.transpose(1, 2) @ torch.linalg.solve(A, e[..., None]))[..., 0]
            cand = torch.clamp(best_x + step, min=lower, max=upper)
            with torch.no_grad():
                cq, cee = forward(cand)
                err = (goal - cee).norm(dim=1)
            better = err < best_err
            best_x = torch.where(better[:, None], cand, best_x)
            best_q = torch.where(better[:, None], cq, best_q)
            best_err = torch.where(better, err, best_err)
            lam = torch.where(better, lam * 0.5, lam * 4.0)
        return best_x.detach(), best_q.detach(), best_err.detach()

    def _polish(self, q: torch.Tensor, goal: torch.Tensor, cfg: RefineConfig
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """The joint stage: Gauss-Newton over the arm joints within their limits. Returns the
        polished (q, error [m])."""
        def forward(qa: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            qq = q.clone()
            qq[:, self.joints] = qa
            return qq, self.robot.keypoints(qq)[:, self.wrist_index].to(q.dtype)

        _, best_q, err = self._gauss_newton(q[:, self.joints], forward, goal, self._q_lo,
                                            self._q_hi, cfg.joint_iterations, cfg.damping)
        return best_q, err

    def _restart_candidates(self, q: torch.Tensor, goal: torch.Tensor, cfg: RefineConfig
                            ) -> tuple[torch.Tensor, torch.Tensor]:
        """The joint stage re-run for (n, dof) poses ``q`` from ``cfg.restarts`` seeds around
        each (uniform noise of half-width k/restarts x range for k = 1..restarts, within the
        limits), all in one batch. Returns the candidates ``(restarts, n, dof)`` ranked per
        trial: those within the tolerance first, by their max joint change from ``q``, then
        the others by error; and their errors ``(restarts, n)`` [m]."""
        k, n = cfg.restarts, q.shape[0]
        gen = torch.Generator().manual_seed(0)
        span = self._q_hi - self._q_lo
        width = torch.arange(1, k + 1, dtype=q.dtype).repeat_interleave(n) / k     # (k n,)
        qb = q.repeat(k, 1)                                                       # (k n, dof)
        noise = (torch.rand(k * n, len(span), generator=gen, dtype=q.dtype) * 2 - 1) * span
        seeds = qb.clone()
        seeds[:, self.joints] = torch.clamp(qb[:, self.joints] + width[:, None] * noise,
                                            min=self._q_lo, max=self._q_hi)
        cand, cerr = self._polish(seeds, goal.repeat(k, 1), cfg)
        cand, cerr = cand.view(k, n, -1), cerr.view(k, n)
        move = (cand[..., self.joints] - q[None, :, self.joints]).abs().amax(-1)
        score = torch.where(cerr <= self.tolerance_m, move, 1e6 + cerr)
        order = score.argsort(0)                                                  # (k, n)
        cols = torch.arange(n)[None, :].expand(k, n)
        return cand[order, cols], cerr[order, cols]

    def _restart(self, q: torch.Tensor, err: torch.Tensor, goal: torch.Tensor,
                 cfg: RefineConfig) -> tuple[torch.Tensor, torch.Tensor]:
        """For the trials of (B, dof) ``q`` whose ``err`` (B,) [m] is over the tolerance, the
        first of :meth:`_restart_candidates` (the solution within tolerance nearest to ``q``,
        else the lowest error) where it lowers the error. Returns (q, error [m]) of all
        trials."""
        bad = torch.nonzero(err > self.tolerance_m)[:, 0]
        if not len(bad):
            return q, err
        cand, cerr = self._restart_candidates(q[bad], goal[bad], cfg)
        best, best_err = cand[0], cerr[0]
        better = best_err < err[bad]
        out_q, out_err = q.clone(), err.clone()
        out_q[bad] = torch.where(better[:, None], best, q[bad])
        out_err[bad] = torch.where(better, best_err, err[bad])
        return out_q, out_err

    def _refine(self, q: torch.Tensor, z: torch.Tensor, goal: torch.Tensor,
                cfg: RefineConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The latent stage: Gauss-Newton over the arm latent (through D_X, D_r and FK).
        Returns the refined (z, q, error [m]) per trial."""
        def forward(za: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            zz = z.clone()
            zz[:, self.z_slice] = za
            qq = q.clone()
            qq[:, self.joints] = self.decode_arm(zz)
            return qq, self.robot.keypoints(qq)[:, self.wrist_index].to(q.dtype)

        best_z, best_q, err = self._gauss_newton(z[:, self.z_slice], forward, goal, -1.0, 1.0,
                                                 cfg.iterations, cfg.damping)
        out_z = z.clone()
        out_z[:, self.z_slice] = best_z
        return out_z.detach(), best_q, err

    def _blend(self, q_final: torch.Tensor, q_policy: torch.Tensor, frames: list, steps: int,
               cfg: RefineConfig, goal: np.ndarray, policy_err: float
               ) -> tuple[np.ndarray, np.ndarray] | None:
        """The last frames of a rollout with the correction ``q_final - q_policy`` (dof,)
        ramped in, as float64 ``(q (m, dof), ee (m, 3))``; ``None`` when the result is not
        better than the policy's (``policy_err`` [m], in the float64 FK: the refinement
        compares iterates in the batched float32 FK) or the arm leaves the feasible set on the
        way (:meth:`_feasible`): the driver's shield would cut those targets back, and a
        restart can land on a pose the ramp reaches only by sweeping, say, through the table.

        The ramp is minimum jerk over the last m frames in joint space, on top of the policy's
        own motion: linear in the joints, so its speed is bounded as :meth:`_blend_frames`
        computed.
        """
        correction = q_final - q_policy
        m = self._blend_frames(correction, steps, cfg)
        ramp = self._ramp(m)
        with torch.no_grad():
            qb = torch.stack([f[0][0] for f in frames[-m:]])
            qb[:, self.joints] = torch.clamp(
                qb[:, self.joints] + ramp[:, None] * correction[self.joints],
                min=self._q_lo, max=self._q_hi)
            qb[-1] = q_final
        qb64 = qb.double().numpy()
        eeb = np.stack([self.ee(row) for row in qb64])
        if not np.linalg.norm(eeb[-1] - goal) < policy_err:
            return None
        if not self._feasible(qb64):
            return None
        return qb64, eeb

    def _restart_poses(self, q: torch.Tensor, goal: torch.Tensor, policy_err: float,
                       cfg: RefineConfig) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """The restarts' final poses (dof,) around the joint stage's ``q`` (1, dof) that end
        closer than ``policy_err`` [m], ranked as :meth:`_restart_candidates` does: those
        within the tolerance, then the others."""
        cand, cerr = self._restart_candidates(q, goal, cfg)
        ranked = [(c, float(e)) for c, e in zip(cand[:, 0], cerr[:, 0], strict=True)
                  if float(e) < policy_err]
        return ([c for c, e in ranked if e <= self.tolerance_m],
                [c for c, e in ranked if e > self.tolerance_m])

    def _path(self, poses: list[torch.Tensor], q_policy: torch.Tensor, q_start: torch.Tensor,
              frames: list, steps: int, cfg: RefineConfig, goal: np.ndarray, policy_err: float
              ) -> tuple[str, np.ndarray, np.ndarray] | None:
        """The first acceptable way to one of ``poses`` (best first): the rollout with the
        correction ramped in (``refined``, :meth:`_blend`) for any pose, else a direct joint
        path from the start (``direct``, :meth:`_direct`); ``(how, q, ee)`` of the frames it
        replaces, or ``None``."""
        for pose in poses:
            got = self._blend(pose, q_policy, frames, steps, cfg, goal, policy_err)
            if got is not None:
                return ("refined", *got)
        for pose in poses:
            got = self._direct(pose, q_start, steps, goal, policy_err)
            if got is not None:
                return ("direct", *got)
        return None

    def _feasible(self, q: np.ndarray) -> bool:
        """Whether every pose of ``q`` (m, dof) is one the driver's shield takes as it is: each
        arm point (elbow, mid-forearm, wrist, hand tip) outside the keep-out volumes, and the
        end effector in the arm's workspace box where the profile has one."""
        ko = self.robot.profile.keep_out
        box = self.robot.profile.workspace.get(self.arm)
        rows, _ = arm_rows(self.robot.keypoint_names, (self.arm,))
        for row in np.asarray(q, dtype=np.float64).reshape(-1, self.robot.dof):
            kp = self.robot.keypoints_single(row)
            if ko:
                depth, _, _ = penetration(arm_points(kp, rows, ko.hand_m), ko.lower, ko.upper)
                if np.any(depth > 0.0):
                    return False
            if box is not None:
                ee = kp[self.wrist_index]
                if np.any(ee < np.asarray(box.lower) - 1e-9) or np.any(
                        ee > np.asarray(box.upper) + 1e-9):
                    return False
        return True

    def _direct(self, q_final: torch.Tensor, q_start: torch.Tensor, steps: int,
                goal: np.ndarray, policy_err: float) -> tuple[np.ndarray, np.ndarray] | None:
        """A minimum-jerk joint path over all ``steps`` frames from the start pose to
        ``q_final``, as float64 ``(q (steps, dof), ee (steps, 3))`` (frames 1..steps); ``None``
        unless it ends closer than ``policy_err`` [m] and stays in the workspace box."""
        ramp = self._ramp(steps).double().numpy()
        q0, q1 = q_start.double().numpy(), q_final.double().numpy()
        qd = q0[None] + ramp[:, None] * (q1 - q0)[None]
        qd[-1] = q1
        eed = np.stack([self.ee(row) for row in qd])
        if not np.linalg.norm(eed[-1] - goal) < policy_err or not self._feasible(qd):
            return None
        return qd, eed

    def _blend_frames(self, correction: torch.Tensor, steps: int, cfg: RefineConfig) -> int:
        """Frames over which a final-pose ``correction`` (dof,) [rad]/[m] is ramped in: at
        least ``cfg.blend_s``, enough for the minimum-jerk ramp to keep every arm joint within
        its velocity limit, at most ``steps``."""
        need_s = 1.875 * float((correction[self.joints].abs() / self._v_max).max())
        frames = max(cfg.blend_s, need_s) * self.rate_hz
        return min(steps, max(1, math.ceil(frames - 1e-9)))

    def run(self, q_start: np.ndarray, goal: Sequence[float] | np.ndarray, horizon_s: float,
            frame: str = "body", *, latent: np.ndarray | None = None,
            refine: RefineConfig | bool | None = None, validate: bool = True,
            check_workspace: bool = True) -> ReachResult:
        """Reach one goal from one start pose, recording the trajectory.

        Args:
            q_start: (dof,) start joints [rad]/[m].
            goal: (3,) goal [m] in ``frame``.
            horizon_s: Time to reach it [s]; ``round(horizon_s * rate_hz)`` steps (>= 1).
            frame: ``body``, ``base`` or a named frame.
            latent: (latent_dim,) latent state to start from (a previous result's ``latent``)
                instead of encoding ``q_start``.
            refine: Run the final refinement (``True`` for :class:`RefineConfig` defaults).
            validate: Check the goal first (:meth:`validate_goal`); unreachable goals raise.
            check_workspace: With ``validate``, also check the workspace box.

        Returns:
            The :class:`ReachResult`.

        Raises:
            GoalError: An invalid or unreachable goal (see :meth:`validate_goal`).
        """
        t0 = time.perf_counter()
        q0 = self._start(q_start)
        if validate:
            p = self.validate_goal(goal, horizon_s, frame, q0, check_workspace=check_workspace)
        else:
            _horizon(horizon_s)
            p = self.to_body(goal, frame)
        steps = max(1, int(round(horizon_s * self.rate_hz)))
        qt = torch.as_tensor(q0, dtype=torch.float32)[None]
        if latent is not None:
            z0 = torch.as_tensor(np.asarray(latent, dtype=np.float32))[None]
            if z0.shape != (1, self.latent.latent_dim) or not torch.all(torch.isfinite(z0)):
                raise GoalError(f"latent state must be {self.latent.latent_dim} finite values, "
                                f"got shape {tuple(z0.shape[1:])}")
        else:
            z0 = self.encode(qt)
        goal_t = torch.as_tensor(np.array(p), dtype=torch.float32)[None]
        with torch.no_grad():
            q, ee, z, frames = self._rollout(qt, z0, goal_t, steps, record=True)
        qs = torch.cat([qt] + [f[0] for f in frames]).double().numpy()
        ees = np.vstack([self.ee(q0)[None]] + [f[1].double().numpy() for f in frames])
        policy_err = float(np.linalg.norm(ees[-1] - p))
        cfg = RefineConfig() if refine is True else (refine or None)
        path = "policy"
        if cfg is not None:
            zr, qr, _ = self._refine(q, z, goal_t, cfg)
            # Final poses best first: the joint stage's, and the restarts' where it misses the
            # tolerance (those within it go first) or where no acceptable path reaches it.
            got = None
            if not cfg.joint_iterations:
                got = self._path([qr[0]], q[0], qt[0], frames, steps, cfg, p, policy_err)
            else:
                qp, err_p = self._polish(qr, goal_t, cfg)
                reached = float(err_p[0]) <= self.tolerance_m
                if reached or not cfg.restarts:
                    got = self._path([qp[0]], q[0], qt[0], frames, steps, cfg, p, policy_err)
                if got is None and cfg.restarts:
                    within, others = self._restart_poses(qp, goal_t, policy_err, cfg)
                    poses = within + others if reached else within + [qp[0]] + others
                    got = self._path(poses, q[0], qt[0], frames, steps, cfg, p, policy_err)
            if got is not None:
                path, qb, eeb = got
                m = len(qb)
                qs[-m:], ees[-m:] = qb, eeb
                z = zr
        err = float(np.linalg.norm(ees[-1] - p))
        jump = float(np.abs(qs[1, self.joints] - q0[self.joints]).max()) if steps else 0.0
        t = np.arange(steps + 1, dtype=np.float64) * self.dt
        for a in (t, qs, ees, p):
            a.setflags(write=False)
        zf = z[0].detach().double().numpy()
        zf.setflags(write=False)
        return ReachResult(t=t, q=qs, ee=ees, goal=p, error_m=err, policy_error_m=policy_err,
                           reached=err <= self.tolerance_m, tolerance_m=self.tolerance_m,
                           latent=zf, arm=self.arm, refined=cfg is not None, path=path,
                           start_jump_rad=jump, wall_s=time.perf_counter() - t0)

    def run_batch(self, q_start: np.ndarray | torch.Tensor, goals_body: np.ndarray | torch.Tensor,
                  horizon_s: float, *, refine: RefineConfig | bool | None = None
                  ) -> BatchReachResult:
        """Many independent reaches at once (goals already in the body frame, not validated:
        for evaluation, where goals are FK of random poses).

        Args:
            q_start: (B, dof) start joints [rad]/[m].
            goals_body: (B, 3) goals [m] in the body frame.
            horizon_s: Time per reach [s].
            refine: Run the final refinement.

        Returns:
            The :class:`BatchReachResult`.
        """
        _horizon(horizon_s)
        qt = torch.as_tensor(np.asarray(q_start) if not isinstance(q_start, torch.Tensor)
                             else q_start, dtype=torch.float32)
        gt = torch.as_tensor(np.asarray(goals_body) if not isinstance(goals_body, torch.Tensor)
                             else goals_body, dtype=torch.float32)
        if qt.ndim != 2 or qt.shape[1] != self.robot.dof or gt.shape != (qt.shape[0], 3):
            raise GoalError(f"run_batch needs q_start (B, {self.robot.dof}) and goals (B, 3), "
                            f"got {tuple(qt.shape)} and {tuple(gt.shape)}")
        if not (torch.all(torch.isfinite(qt)) and torch.all(torch.isfinite(gt))):
            raise GoalError("run_batch: start poses and goals must be finite")
        steps = max(1, int(round(horizon_s * self.rate_hz)))
        t0 = time.perf_counter()
        with torch.no_grad():
            ee0 = self._keypoints(qt)[:, self.wrist_index]
            q, ee, z, _ = self._rollout(qt, self.encode(qt), gt, steps, record=False)
        wall = time.perf_counter() - t0
        policy_err = (gt - ee).norm(dim=1)
        err, rwall = policy_err, 0.0
        cfg = RefineConfig() if refine is True else (refine or None)
        if cfg is not None:
            t1 = time.perf_counter()
            _, q, err = self._refine(q, z, gt, cfg)
            if cfg.joint_iterations:
                q, err = self._polish(q, gt, cfg)
                if cfg.restarts:
                    q, err = self._restart(q, err, gt, cfg)
            with torch.no_grad():
                ee = self.robot.keypoints(q)[:, self.wrist_index].to(q.dtype)
            rwall = time.perf_counter() - t1
        return BatchReachResult(q_final=q.double().numpy(), ee_final=ee.double().numpy(),
                                goal=gt.double().numpy(), error_m=err.double().numpy(),
                                policy_error_m=policy_err.double().numpy(),
                                start_error_m=(gt - ee0).norm(dim=1).double().numpy(),
                                steps=steps, wall_s=wall, refine_wall_s=rwall)


def _point(value: Any, what: str) -> np.ndarray:
    try:
        p = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise GoalError(f"{what} must be 3 numbers [m], got {value!r}") from e
    if p.shape != (3,):
        raise GoalError(f"{what} must be 3 numbers [m], got shape {p.shape}: {value!r}")
    if not np.all(np.isfinite(p)):
        raise GoalError(f"{what} must be finite, got {p.tolist()}")
    return p


def _horizon(horizon_s: Any) -> float:
    try:
        h = float(horizon_s)
    except (TypeError, ValueError) as e:
        raise GoalError(f"horizon must be a number > 0 [s], got {horizon_s!r}") from e
    if not (math.isfinite(h) and 0.0 < h <= MAX_HORIZON_S):
        raise GoalError(f"horizon must be in (0, {MAX_HORIZON_S:g}] [s], got {horizon_s!r}")
    return h
