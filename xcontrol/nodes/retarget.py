"""The retarget node: a human pose or a robot's state -> joint targets for every target robot.

Run by the supervisor (``xcontrol up --config configs/demo.yaml --mock``) as its own process with
``run(cfg, session, stop)``. It keeps the newest input in a latest-value slot (a ring of one)
and, once per new input frame, runs the latent model a single time for all target robots through
the fused :class:`~xcontrol.model.latent.Retargeter` (``export_inference``; one torch thread),
then publishes one :class:`~xcontrol.bus.messages.JointTarget` per target robot on
``keys.target(robot)`` and the :class:`~xcontrol.bus.messages.LatentPose` on
``keys.latent(source)``.

Inputs (exactly one):

* ``human: <source>``: :class:`~xcontrol.bus.messages.HumanPose` from a capture node. An invalid
  pose (tracking lost), non-finite keypoints, or a pose lacking a keypoint that a commanded
  segment needs (confidence below ``min_confidence``) publishes *nothing*, so every driver's
  watchdog holds; each is counted. Segments that no target commands are filled with a standing
  pose, as in training.
* ``robot: <name>``: :class:`~xcontrol.bus.messages.JointState` of a source robot, for
  robot-to-robot mirroring, at most ``max_rate_hz`` frames per second (states stream at the
  driver's rate). By default (``via: keypoints``) the source's keypoints (FK of the measured
  joints) are rotated from the source's body frame to each target's and encoded through the
  human encoder (features are translation- and scale-free, so only the rotation matters). The
  rotation is the deployment's ``alignment:`` where it connects the two robots' frames (e.g.
  ``kinova_gen3/base`` to ``tiago_dual/shoulder_RA``, see :mod:`xcontrol.nodes.frames`), and
  none where it does not (the profiles' body frames are then the alignment). With
  ``via: embedding`` the source's joints are encoded by its own embedding ``E_r`` instead (the
  paper's robot-to-robot path). Startup logs which path each target uses.

Outputs: the decoded joints are inside the model's limits by construction; non-finite outputs are
rejected and counted (nothing is published). Joints of segments a target does not command
(``segments:``) are held at the robot's home pose. The latent is published when the model's
layout is the 5 x 16 decoupled one of :data:`~xcontrol.bus.messages.LATENT_SHAPE`.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from xcontrol.bus.keys import Keys, is_valid_name
from xcontrol.control.timing import Clock, CycleTimer, MonotonicClock, RateLimiter
from xcontrol.errors import ConfigError
from xcontrol.nodes.frames import AlignmentConfig
from xcontrol.nodes.stats import StatsReporter
from xcontrol.representation.skeleton import KEYPOINTS, SEGMENTS
from xcontrol.retarget import ROBOT_PATHS

if TYPE_CHECKING:
    import zenoh

logger = logging.getLogger(__name__)

#: Input frames per second of a robot source when ``max_rate_hz`` is not given [Hz].
DEFAULT_ROBOT_RATE_HZ = 50.0
#: How long one wait for an input lasts before the stop flag is checked again [s].
_POLL_S = 0.05


@dataclass(frozen=True, kw_only=True)
class RetargetConfig:
    """Configuration of one retarget node (see the module docstring for the behaviour).

    Attributes:
        targets: Target robots, each driven on ``keys.target(robot)``.
        human: Capture source name to read HumanPose from (or ``robot``).
        robot: Source robot to mirror, read as JointState (or ``human``).
        node_name: Liveliness token and message sender.
        checkpoint: Latent checkpoint; ``None``: the shipped default
            (:func:`~xcontrol.retarget.latent.default_checkpoint`).
        segments: Per target robot, the segments it follows (default: all it has); the joints
            of the others are held at its home pose.
        min_confidence: A keypoint below this confidence counts as missing, in [0, 1].
        max_rate_hz: Most input frames processed per second [Hz]; ``None``: every human pose,
            :data:`DEFAULT_ROBOT_RATE_HZ` for a robot source.
        publish_latent: Publish the LatentPose of every frame.
        ik_iterations: With a human source, polish each target's latent output with this
            many L-BFGS iterations of the IK baseline per frame (``latent+ik``, ours: started
            from the latent output and from the last published pose, the lower similarity
            wins), over the segments the target follows; 0 (the default) publishes the latent
            output as it is. About 20-27 ms per robot per frame at 8 on a 2-core CPU
            (``xcontrol eval retarget --method latent+ik --ik-iters 8`` measures it); keep the
            frame rate within reach.
        via: A robot source only: how it enters the latent space. ``"keypoints"`` (the
            default): its FK keypoints through the human encoder, rotated from its body frame to
            each target's by the deployment's alignment where that connects the two robots, and
            with the profiles' body frames taken as aligned where it does not.
            ``"embedding"``: its own E_r (the paper's robot-to-robot path). On held-out clips
            the keypoint path is the closer one (README, robot-to-robot table).
        consistency: Make every published target one the robot can follow
            (:mod:`xcontrol.retarget.consistency`: null-space joints held, redundant arms on
            their previous branch, steps within the velocity limits, keep-out volumes avoided);
            ``false`` publishes the model's per-frame output as it is.
        threads: Torch threads (1 keeps the node on one core).
        stats_period_s: NodeStats period [s].
        alignment: The deployment's frames (filled in by the runtime from ``alignment:``).
        profiles: ``{robot: profile}`` of the deployment's robots (filled in by the runtime
            from ``robots:``); a robot not listed is its own profile.
        velocity_limits: ``{robot: (dof,) [rad/s]}``: each target's velocity limits as the
            deployment sets them (the profile's made stricter by its ``limits:``; filled in by
            the runtime), so the step bound is the one its driver host enforces; a robot not
            listed uses its profile's.
    """

    targets: tuple[str, ...]
    human: str | None = None
    robot: str | None = None
    node_name: str = "retarget"
    checkpoint: Path | None = None
    segments: dict[str, tuple[str, ...]] = field(default_factory=dict)
    min_confidence: float = 0.5
    max_rate_hz: float | None = None
    publish_latent: bool = True
    ik_iterations: int = 0
    via: str | None = None
    consistency: bool = True
    threads: int = 1
    stats_period_s: float = 1.0
    alignment: AlignmentConfig = field(default_factory=AlignmentConfig)
    profiles: dict[str, str] = field(default_factory=dict)
    velocity_limits: dict[str, tuple[float, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if (self.human is None) == (self.robot is None):
            raise ConfigError("give exactly one input: human (a capture source name) or robot "
                              f"(a robot to mirror); got human={self.human!r}, "
                              f"robot={self.robot!r}")
        for key in ("human", "robot", "node_name"):
            value = getattr(self, key)
            if value is not None and not is_valid_name(value):
                raise ConfigError(f"{key}: {value!r} is not a valid name (letters, digits, '_', "
                                  "'-', '.', starting with a letter or digit)")
        targets = tuple(self.targets)
        if not targets:
            raise ConfigError("targets: needs at least one target robot")
        if len(set(targets)) != len(targets):
            raise ConfigError(f"targets: {list(targets)} lists a robot twice")
        for t in targets:
            if not is_valid_name(t):
                raise ConfigError(f"targets: {t!r} is not a valid robot name")
        if self.robot is not None and self.robot in targets:
            raise ConfigError(f"targets: the source robot {self.robot!r} cannot be its own target")
        object.__setattr__(self, "targets", targets)
        for robot, segs in self.segments.items():
            if robot not in targets:
                raise ConfigError(f"segments.{robot}: not one of the targets "
                                  f"({', '.join(targets)})")
            bad = [s for s in segs if s not in SEGMENTS]
            if bad or not segs:
                raise ConfigError(f"segments.{robot}: {list(segs)} must be a non-empty list of "
                                  f"{', '.join(SEGMENTS)}")
        conf = self.min_confidence
        if isinstance(conf, bool) or not (isinstance(conf, (int, float)) and 0.0 <= conf <= 1.0):
            raise ConfigError(f"min_confidence: must be in [0, 1], got {self.min_confidence!r}")
        if self.max_rate_hz is not None and not (math.isfinite(self.max_rate_hz)
                                                 and 0.0 < self.max_rate_hz <= 1000.0):
            raise ConfigError(f"max_rate_hz: must be in (0, 1000] [Hz], got {self.max_rate_hz}")
        it = self.ik_iterations
        if isinstance(it, bool) or not isinstance(it, int) or not 0 <= it <= 100:
            raise ConfigError(f"ik_iterations: must be an integer in [0, 100], got {it!r}")
        if it and self.robot is not None:
            raise ConfigError("ik_iterations: only with a human source (human:), not when "
                              f"mirroring robot {self.robot!r}")
        if self.via is not None:
            if self.robot is None:
                raise ConfigError("via: only with a robot source (robot:), not with human "
                                  f"input {self.human!r}")
            if self.via not in ROBOT_PATHS:
                raise ConfigError(f"via: must be one of {', '.join(ROBOT_PATHS)}, got "
                                  f"{self.via!r}")
        for robot, v in self.velocity_limits.items():
            if not all(isinstance(x, (int, float)) and math.isfinite(x) and x > 0 for x in v):
                raise ConfigError(f"velocity_limits.{robot}: must be positive numbers [rad/s], "
                                  f"got {list(v)!r}")
        if isinstance(self.threads, bool) or not 1 <= self.threads <= 64:
            raise ConfigError(f"threads: must be an integer in [1, 64], got {self.threads!r}")
        if not (math.isfinite(self.stats_period_s) and self.stats_period_s > 0.0):
            raise ConfigError(f"stats_period_s: must be > 0 [s], got {self.stats_period_s}")

    @property
    def source(self) -> str:
        """The input's name: the capture source or the source robot."""
        return self.human if self.human is not None else str(self.robot)


@dataclass
class RetargetSummary:
    """What a retarget run did (returned by :func:`run` and logged).

    Attributes:
        frames: Input frames taken.
        published: JointTargets published per target robot.
        latents: LatentPoses published.
        rejected: Frames that published nothing, by reason (``invalid``, ``non_finite``,
            ``missing_keypoints``, ``joint_names``, ``output_non_finite``).
        paths: Per target, ``"latent"`` (E_r of the source robot) or ``"keypoints"`` (human
            encoder).
        infer_ms_p50: Median time of features + model + packing per frame [ms].
    """

    frames: int = 0
    published: dict[str, int] = field(default_factory=dict)
    latents: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    paths: dict[str, str] = field(default_factory=dict)
    infer_ms_p50: float = float("nan")

    def reject(self, reason: str) -> None:
        """Count one frame that published nothing."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


class RetargetFrame(NamedTuple):
    """The outcome of one input frame.

    Attributes:
        targets: ``{robot: q (dof,)}`` [rad]/[m] to publish (after temporal consistency).
        latent: The source's latent, shape ``(latent_dim,)`` (a torch tensor).
        mask: Which segments the input carried, shape ``(5,)`` bool, SEGMENTS order.
        raw: ``{robot: q (dof,)}``: the model's output before temporal consistency.
    """

    targets: dict[str, np.ndarray]
    latent: Any
    mask: np.ndarray
    raw: dict[str, np.ndarray] = {}


class RetargetPlan:
    """Everything the per-frame path needs, built once before the loop."""

    def __init__(self, cfg: RetargetConfig) -> None:
        import torch

        from xcontrol.bus.messages import LATENT_SHAPE, joint_names_hash
        from xcontrol.model.checkpoint import load_checkpoint
        from xcontrol.nodes.frames import frame_graph
        from xcontrol.retarget.latent import default_checkpoint, neutral_latent
        from xcontrol.robots.catalog import load_robot

        self.cfg = cfg
        path = Path(cfg.checkpoint) if cfg.checkpoint is not None else default_checkpoint()
        need = tuple(cfg.targets) + ((cfg.robot,) if cfg.robot is not None else ())
        # Robots by their names in the deployment; the checkpoint knows them by their
        # profiles' names (two deployment robots may share one profile).
        self.models = {name: load_robot(cfg.profiles.get(name, name)) for name in need}
        self.embedded = {name: m.name for name, m in self.models.items()}
        model, _ = load_checkpoint(path, kind="latent",
                                   require_robots=tuple(dict.fromkeys(self.embedded.values())))
        self.checkpoint = path
        self.targets = cfg.targets
        self.hashes = {t: joint_names_hash(self.models[t].joint_names) for t in self.targets}
        self.homes = {t: np.array(self.models[t].home, dtype=np.float64) for t in self.targets}
        self.commanded: dict[str, np.ndarray] = {}
        self.followed: dict[str, tuple[str, ...]] = {}
        segs_needed: set[str] = set()
        for t in self.targets:
            m = self.models[t]
            segs = cfg.segments.get(t, m.segment_names)
            missing = [s for s in segs if s not in m.segment_names]
            if missing:
                raise ConfigError(f"segments.{t}: robot {t} has no segment(s) "
                                  f"{', '.join(missing)}; it has {', '.join(m.segment_names)}")
            idx = np.concatenate([np.arange(m.dof)[m.segment_slice(s)] for s in segs])
            self.commanded[t] = np.sort(idx)
            self.followed[t] = tuple(segs)
            segs_needed.update(segs)
        self.need_segments = tuple(s for s in SEGMENTS if s in segs_needed)
        self.latent_layout = (not model.coupled and tuple(model.segments) == SEGMENTS
                              and model.latent_dim == LATENT_SHAPE[0] * LATENT_SHAPE[1])
        # Which path each target takes, and its fused network.
        self.rotations: dict[str, np.ndarray] = {}
        human_targets: list[str] = []
        robot_targets: list[str] = []
        aligned: set[str] = set()
        if cfg.robot is None:
            human_targets = list(self.targets)
        elif cfg.via == "embedding":
            robot_targets = list(self.targets)
        else:
            graph = frame_graph(cfg.alignment, self.models)
            for t in self.targets:
                try:
                    self.rotations[t] = np.array(
                        graph.transform(f"{cfg.robot}/body", f"{t}/body").R)
                    aligned.add(t)
                except ConfigError:     # nothing connects them: the profiles' body frames
                    self.rotations[t] = np.eye(3)
                human_targets.append(t)
        self.paths = {t: ("latent" if t in robot_targets else
                          "keypoints" if cfg.robot is not None else "human")
                      for t in self.targets}
        self.human_targets, self.robot_targets = tuple(human_targets), tuple(robot_targets)

        def embedded(names: list[str]) -> list[str]:
            return list(dict.fromkeys(self.embedded[n] for n in names))

        self.human_rt = (model.export_inference(embedded(human_targets), "human")
                         if human_targets else None)
        self.robot_rt = (model.export_inference(embedded(robot_targets),
                                                self.embedded[cfg.robot],
                                                fill=neutral_latent(model))
                         if robot_targets else None)
        for t in self.targets:
            if self.paths[t] == "keypoints":
                angle = math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(
                    self.rotations[t]) - 1.0) / 2.0))))
                how = (f"rotation {angle:.1f} deg between the body frames" if t in aligned
                       else "no alignment connects them: the profiles' body frames are taken "
                            "as aligned")
                logger.info("retarget %s: %s -> %s through its keypoints (%s)", cfg.node_name,
                            cfg.robot, t, how)
            elif self.paths[t] == "latent":
                logger.info("retarget %s: %s -> %s through the latent space (E_r of %s, "
                            "via: embedding)", cfg.node_name, cfg.robot, t, cfg.robot)
        # The optional per-frame IK polish (human source only; see RetargetConfig).
        self.ik: dict[str, Any] = {}
        self.last: dict[str, np.ndarray] = {}
        if cfg.ik_iterations:
            from xcontrol.retarget.ik import LATENT_IK_OMEGA, IKRetargeter

            for t in self.targets:
                model64 = load_robot(cfg.profiles.get(t, t), dtype=torch.float64)
                self.ik[t] = IKRetargeter(model64, omega=LATENT_IK_OMEGA,
                                          iters=cfg.ik_iterations)
        # Temporal consistency per target (see xcontrol.retarget.consistency).
        self.followers: dict[str, Any] = {}
        if cfg.consistency:
            from xcontrol.retarget.consistency import TargetFollower

            for t in self.targets:
                m = self.models[t]
                vel = np.asarray(cfg.velocity_limits.get(t, m.limits.velocity), dtype=float)
                if vel.shape != (m.dof,):
                    raise ConfigError(f"velocity_limits.{t}: {vel.size} values, robot {t} has "
                                      f"{m.dof} joints")
                self.followers[t] = TargetFollower(m, self.followed[t], vel)
        self._last_t: float | None = None
        if cfg.robot is not None:
            src = self.models[cfg.robot]
            self.src_names = src.joint_names
            self.src_hash = joint_names_hash(src.joint_names)
            self.src_segments = src.segment_names
            self.mask = np.array([s in src.segment_names for s in SEGMENTS])

    # ------------------------------------------------------------------ per frame
    def human_frame(self, keypoints: np.ndarray, confidence: np.ndarray,
                    summary: RetargetSummary, t_s: float | None = None) -> RetargetFrame | None:
        """Targets, latent and segment mask of one human pose; ``None`` (counted in
        ``summary``) when it publishes nothing.

        Args:
            keypoints: (14, 3) [m] in KEYPOINTS order (world z up, or the body frame).
            confidence: (14,) per keypoint, in [0, 1].
            summary: Where rejections are counted.
            t_s: The frame's time on the node's clock [s] (for the step bound of temporal
                consistency; ``None``: one frame at 30 Hz after the previous).
        """
        import torch

        from xcontrol.errors import MotionFormatError
        from xcontrol.retarget.latent import human_motion_features

        if not np.isfinite(keypoints).all():
            summary.reject("non_finite")
            return None
        present = confidence >= self.cfg.min_confidence
        names = tuple(k for k, p in zip(KEYPOINTS, present, strict=True) if p)
        try:
            flat, feats = human_motion_features(keypoints[present][None], names,
                                                self.need_segments, self.cfg.human or "pose")
        except MotionFormatError:
            summary.reject("missing_keypoints")
            return None
        if self.human_rt is None:  # a human source always builds it; narrows the type
            raise ConfigError("retarget: no human-source network was built")
        with torch.inference_mode():
            z = self.human_rt.encode(flat)
            q = self.human_rt.decode(z)
        packed = self._pack(self.human_rt, q, dict.fromkeys(self.human_targets, 0), summary)
        if packed is None:
            return None
        for t, ik in self.ik.items():
            packed[t] = self._polish(t, ik, feats, packed[t])
        targets = self._follow(packed, t_s)
        return RetargetFrame(targets, z[0], np.array([s in feats for s in SEGMENTS]), packed)

    def robot_frame(self, positions: np.ndarray, summary: RetargetSummary,
                    t_s: float | None = None) -> RetargetFrame | None:
        """Targets, source latent and segment mask of one source-robot joint state, or
        ``None`` (counted in ``summary``).

        Args:
            positions: (dof,) the source robot's joints [rad]/[m].
            summary: Where rejections are counted.
            t_s: The frame's time on the node's clock [s] (see :meth:`human_frame`).
        """
        import torch

        from xcontrol.retarget.latent import keypoint_features

        if not np.isfinite(positions).all():
            summary.reject("non_finite")
            return None
        out: dict[str, np.ndarray] = {}
        latent = None
        with torch.inference_mode():
            if self.robot_rt is not None:
                x = torch.tensor(positions, dtype=torch.float32)[None]
                z = self.robot_rt.encode(x)
                latent = z[0]
                got = self._pack(self.robot_rt, self.robot_rt.decode(z),
                                 dict.fromkeys(self.robot_targets, 0), summary)
                if got is None:
                    return None
                out.update(got)
            if self.human_rt is not None:
                src = self.models[str(self.cfg.robot)]
                kp = src.keypoints_single(positions)
                rotated = np.stack([kp @ self.rotations[t].T for t in self.human_targets])
                zk = self.human_rt.encode(keypoint_features(
                    torch.as_tensor(rotated), src.keypoint_names, self.src_segments))
                if latent is None:
                    latent = zk[0]
                got = self._pack(self.human_rt, self.human_rt.decode(zk),
                                 {t: i for i, t in enumerate(self.human_targets)}, summary)
                if got is None:
                    return None
                out.update(got)
        return RetargetFrame(self._follow(out, t_s), latent, self.mask, out)

    def _follow(self, packed: dict[str, np.ndarray], t_s: float | None
                ) -> dict[str, np.ndarray]:
        """``packed`` through each target's temporal consistency (unchanged without it)."""
        if not self.followers:
            return packed
        if t_s is None:
            dt = 1.0 / 30.0
        else:
            dt = 1.0 / 30.0 if self._last_t is None else t_s - self._last_t
            self._last_t = t_s
        return {t: (self.followers[t].step(q, dt) if t in self.followers else q)
                for t, q in packed.items()}

    def _polish(self, target: str, ik: Any, feats: dict[str, Any], q: np.ndarray
                ) -> np.ndarray:
        """``q`` (dof,) polished by ``ik`` over the segments ``target`` follows (the others
        stay as packed), from it and from the last polished pose; the result is kept as the
        next frame's second start."""
        import torch

        from xcontrol.representation.features import SegmentFeatures

        want = {s: SegmentFeatures(quats=f.quats.to(torch.float64), dirs=f.dirs.to(torch.float64),
                                   ee=None if f.ee is None else f.ee.to(torch.float64))
                for s, f in feats.items() if s in self.followed[target]}
        if not want:
            return q
        starts = np.vstack([q] + ([self.last[target]] if target in self.last else []))
        out = ik.solve_frame(want, starts, ik.iters)
        idx = self.commanded[target]
        polished = q.copy()
        polished[idx] = out[idx]
        if not np.isfinite(polished).all():
            return q
        self.last[target] = polished
        return polished

    def _pack(self, rt: Any, q: Any, rows: dict[str, int], summary: RetargetSummary
              ) -> dict[str, np.ndarray] | None:
        """Per target ``t`` of ``rows``: row ``rows[t]`` of ``rt``'s output ``q``, the columns
        of t's embedding, commanded joints only, home elsewhere."""
        qn = q.double().numpy()
        if not np.isfinite(qn).all():
            summary.reject("output_non_finite")
            return None
        out = {}
        for t, row in rows.items():
            full = self.homes[t].copy()
            idx = self.commanded[t]
            full[idx] = qn[row, rt.slices[self.embedded[t]]][idx]
            out[t] = full
        return out


def run(cfg: RetargetConfig, session: zenoh.Session, stop: threading.Event, *,
        keys: Keys | None = None, clock: Clock | None = None) -> RetargetSummary:
    """Run the retarget node until ``stop`` is set.

    Args:
        cfg: The node's config.
        session: An open Zenoh session (the node does not close it).
        stop: Set to stop the node; checked at least every 50 ms.
        keys: The deployment's keys (namespace ``xcontrol`` by default).
        clock: The clock pacing a robot source (the real monotonic clock by default).

    Returns:
        The run's summary (also logged).

    Raises:
        CheckpointError: The checkpoint is missing, corrupt or lacks a robot.
        ConfigError: A target lacks a segment listed under ``segments``.
        BusError: The bus refused a subscription or publication.
    """
    import torch

    from xcontrol.bus import messages as msgs
    from xcontrol.bus import qos
    from xcontrol.bus.messages import DecodeStats
    from xcontrol.bus.session import LatestValue, Publisher, publisher_for

    torch.set_num_threads(cfg.threads)
    keys = keys if keys is not None else Keys()
    clock = clock if clock is not None else MonotonicClock()
    name = cfg.node_name
    plan = RetargetPlan(cfg)
    summary = RetargetSummary(published={t: 0 for t in cfg.targets}, paths=dict(plan.paths))
    decode = DecodeStats()
    timer = CycleTimer(1.0 / 30.0)
    rate_hz = cfg.max_rate_hz or (DEFAULT_ROBOT_RATE_HZ if cfg.robot is not None else None)
    limiter = RateLimiter(rate_hz, clock) if rate_hz is not None else None
    pubs: list[Any] = []
    token = None
    lv: Any = None
    stats: StatsReporter | None = None
    counts: dict[str, int] = {}
    try:
        targets = {t: publisher_for(session, keys, t, "target", sender=name)
                   for t in cfg.targets}
        pubs += list(targets.values())
        latent_pub = None
        if cfg.publish_latent and plan.latent_layout:
            latent_pub = Publisher(session, keys.latent(cfg.source), msgs.LatentPose,
                                   sender=name, qos=qos.POSE)
            pubs.append(latent_pub)
        elif cfg.publish_latent:
            logger.info("retarget %s: the checkpoint's latent is not the 5x16 decoupled layout; "
                        "no LatentPose is published", name)
        stats_pub = Publisher(session, keys.node_stats(name), msgs.NodeStats, sender=name,
                              qos=qos.STATS)
        pubs.append(stats_pub)
        if cfg.human is not None:
            in_key = keys.human_pose(cfg.human)
            lv = LatestValue(session, in_key, msgs.HumanPose, stats=decode)
        else:
            in_key = keys.state(str(cfg.robot))
            lv = LatestValue(session, in_key, msgs.JointState, stats=decode)
        token = qos.declare_liveliness(session, keys, name)
        ns = len(keys.namespace) + 1
        rel_in = in_key[ns:]
        # Counter names of what this node publishes, built once (not per frame).
        pub_target = {t: f"pub/{keys.target(t)[ns:]}" for t in cfg.targets}
        pub_latent = f"pub/{keys.latent(cfg.source)[ns:]}" if latent_pub is not None else ""
        logger.info("retarget %s: %s -> %s (checkpoint %s)", name, in_key,
                    ", ".join(cfg.targets), plan.checkpoint)
        stats = StatsReporter(stats_pub, cfg.stats_period_s, clock.now())
        if limiter is not None:
            limiter.reset()
        while not stop.is_set():
            msg = lv.wait(_POLL_S)
            now = clock.now()
            if msg is not None:
                summary.frames += 1
                counts[f"recv/{rel_in}"] = counts.get(f"recv/{rel_in}", 0) + 1
                timer.begin()
                result = None
                if cfg.human is not None:
                    if not msg.valid:
                        summary.reject("invalid")
                    else:
                        result = plan.human_frame(np.asarray(msg.keypoints),
                                                  np.asarray(msg.confidence), summary, now)
                elif msg.robot != cfg.robot or (msg.joint_names is not None and
                                                msg.joint_names != plan.src_names) or (
                        msg.joint_names is None and msg.names_hash != plan.src_hash):
                    summary.reject("joint_names")
                else:
                    result = plan.robot_frame(np.asarray(msg.positions), summary, now)
                if result is not None:
                    for t, q in result.targets.items():
                        targets[t].put(msgs.JointTarget(robot=t, positions=q,
                                                        names_hash=plan.hashes[t]))
                        summary.published[t] += 1
                        counts[pub_target[t]] = counts.get(pub_target[t], 0) + 1
                    if latent_pub is not None and result.latent is not None:
                        latent_pub.put(msgs.LatentPose(
                            source=cfg.source,
                            latent=result.latent.numpy().reshape(msgs.LATENT_SHAPE),
                            mask=result.mask))
                        summary.latents += 1
                        counts[pub_latent] = counts.get(pub_latent, 0) + 1
                timer.end()
            if stats.due(now):
                _report(stats, now, summary, counts, timer, decode)
            if limiter is not None and msg is not None:
                limiter.sleep()
    finally:
        try:
            if stats is not None:
                _report(stats, clock.now(), summary, counts, timer, decode, final=True)
        except Exception:  # the run's own error (if any) matters more than the last stats
            logger.exception("retarget %s: cannot publish the final NodeStats", name)
        if token is not None:
            token.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub
        if lv is not None:
            lv.close()
        for p in pubs:
            p.close()
        cyc = timer.stats()["cycle"]
        summary.infer_ms_p50 = cyc["p50"] * 1e-3
        logger.info("retarget %s stopped: %d frames, published %s, rejected %s, %.2f ms/frame",
                    name, summary.frames, summary.published, summary.rejected or "none",
                    summary.infer_ms_p50)
    return summary


def _report(stats: StatsReporter, now: float, summary: RetargetSummary,
            counts: Mapping[str, int], timer: CycleTimer, decode: Any, *,
            final: bool = False) -> None:
    """The node's NodeStats: frames per second, its counters and rejections."""
    items = dict(counts)
    items["frames"] = summary.frames
    for reason, n in summary.rejected.items():
        items[f"rejected_{reason}"] = n
    stats.publish(now, summary.frames, overruns=timer.overruns, decode_errors=decode.total,
                  timer=timer, counters=items, final=final)
