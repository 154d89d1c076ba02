"""Retargeting through the latent space: human poses or robot joints -> any robot's joints.

Python API::

    from xcontrol.retarget.latent import LatentRetargeter
    rt = LatentRetargeter.from_checkpoint()            # the default checkpoint
    traj = rt.retarget_motion(load_motion("clip.bvh"), "tiago_dual")

Human poses enter as world keypoints (z up) [m]; their segment features are computed in the
body frame (:mod:`xcontrol.representation.features`). A human motion needs the keypoints of the
segments the target robot has (plus the hips or shoulders for the body frame); segments the
target lacks are filled with a standing pose when the motion lacks them.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from xcontrol.errors import CheckpointError, MotionFormatError
from xcontrol.human.motion import Motion
from xcontrol.model.latent import LatentSpaceModel
from xcontrol.representation.features import (
    BODY_DIM,
    SegmentFeatures,
    body_features,
    human_body_frame,
    standing_features,
    standing_filled,
    to_body_frame,
)
from xcontrol.representation.skeleton import KEYPOINTS, SEGMENTS, required_keypoints
from xcontrol.retarget import ROBOT_PATHS
from xcontrol.retarget.trajectory import JointTrajectory
from xcontrol.robots.catalog import load_robot
from xcontrol.robots.model import RobotModel


def default_checkpoint() -> Path:
    """The latent checkpoint shipped with xcontrol (used when ``--checkpoint`` is omitted)."""
    from importlib.resources import files

    return Path(str(files("xcontrol"))) / "assets" / "latent_default.pt"


_STANDING = standing_features()


def human_motion_features(world_kp: np.ndarray | torch.Tensor, names: tuple[str, ...],
                          need_segments: tuple[str, ...], source: str = "motion"
                          ) -> tuple[torch.Tensor, dict[str, SegmentFeatures]]:
    """Features of human keypoints, tolerating segments that are not needed.

    Args:
        world_kp: (T, K, 3) [m] world z-up keypoints named ``names``.
        names: Keypoint names of the K columns.
        need_segments: Segments that must be present (those of the target robots).
        source: For messages (the file name).

    Returns:
        ``(flat, feats)``: (T, 42) E_h input (missing segments filled with a standing pose) and
        the per-segment features of the segments present.

    Raises:
        MotionFormatError: naming the missing keypoints.
    """
    need = set(required_keypoints(tuple(need_segments)))
    missing = sorted(need - set(names), key=KEYPOINTS.index)
    if missing:
        raise MotionFormatError(f"{source}: missing keypoint(s) {', '.join(missing)} needed by "
                                f"segment(s) {', '.join(need_segments)}")
    kp = torch.tensor(np.asarray(world_kp, dtype=np.float64))
    R, origin = human_body_frame(kp, names)
    body = to_body_frame(kp, R, origin)
    present = [s for s in SEGMENTS if set(required_keypoints((s,))) <= set(names)]
    feats = body_features(body, tuple(present), names)
    return standing_filled(feats, kp.shape[0]), feats


def keypoint_features(body_kp: torch.Tensor, names: tuple[str, ...],
                      segments: tuple[str, ...]) -> torch.Tensor:
    """E_h input of body-frame keypoints: the features of ``segments``, a standing pose for
    the other segments.

    Args:
        body_kp: (B, K, 3) [m] keypoints in the body frame, named ``names``.
        names: Keypoint names of the K columns.
        segments: Segments the keypoints cover.

    Returns:
        (B, 42) float32.
    """
    return standing_filled(body_features(body_kp, tuple(segments), names))


def neutral_latent(model: LatentSpaceModel) -> torch.Tensor:
    """(latent_dim,) ``E_h`` of a standing human (:func:`standing_features`), no gradient."""
    if model.human_dim != BODY_DIM:
        raise CheckpointError(f"latent model expects {model.human_dim} human features, this "
                              f"xcontrol computes {BODY_DIM}: a foreign checkpoint")
    ref = next(model.human_encoder.parameters())
    with torch.no_grad():
        return model.encode_human(_STANDING.to(ref.dtype)[None])[0].detach()


class LatentRetargeter:
    """Retarget with a trained :class:`LatentSpaceModel`.

    Args:
        model: The latent model (eval mode, CPU).
        robots: Kinematic models by name; loaded from the catalog when omitted.
    """

    def __init__(self, model: LatentSpaceModel, robots: dict[str, RobotModel] | None = None
                 ) -> None:
        self.model = model.eval()
        #: (latent_dim,) latent of a standing human: what a robot source's absent segments
        #: take (:meth:`~xcontrol.model.latent.LatentSpaceModel.fill_absent`). Computing it
        #: checks that the model reads this xcontrol's human features.
        self.neutral = neutral_latent(model)
        self.robots = robots or {n: load_robot(n) for n in model.robot_names}

    @classmethod
    def from_checkpoint(cls, path: str | Path | None = None,
                        require_robots: tuple[str, ...] = ()) -> LatentRetargeter:
        """Load a latent checkpoint (default: :func:`default_checkpoint`)."""
        from xcontrol.model.checkpoint import load_checkpoint

        path = Path(path) if path is not None else default_checkpoint()
        model, meta = load_checkpoint(path, kind="latent", require_robots=require_robots)
        rt = cls(model)
        rt.metadata = meta
        rt.path = path
        return rt

    @torch.inference_mode()
    def human_to(self, flat: torch.Tensor, targets: list[str]) -> dict[str, np.ndarray]:
        """Joints of each target for (B, 42) human features: ``{target: (B, dof)}``."""
        z = self.model.encode_human(flat)
        out = self.model.retarget_all(z, targets)
        return {k: v.double().numpy() for k, v in out.items()}

    @torch.inference_mode()
    def robot_to(self, source: str, q: np.ndarray, targets: list[str],
                 via: str = "embedding") -> dict[str, np.ndarray]:
        """Joints of each target for (B, dof_source) joints of robot ``source``.

        ``via`` is one of :data:`ROBOT_PATHS`: ``"embedding"`` encodes the joints with the
        source's E_r (the segments the source lacks take a standing human's latent);
        ``"keypoints"`` encodes the features of its FK keypoints (body frame) with E_h, a
        standing pose for the segments it lacks.

        Raises:
            ValueError: An unknown ``via``.
        """
        if via == "keypoints":
            src = self.robots[source]
            kp = src.keypoints(torch.as_tensor(q, dtype=src.dtype))
            return self.human_to(keypoint_features(kp, src.keypoint_names, src.segment_names),
                                 targets)
        if via != "embedding":
            raise ValueError(f"via must be one of {', '.join(ROBOT_PATHS)}, got {via!r}")
        z = self.model.encode_robot(source, torch.as_tensor(q, dtype=torch.float32))
        z = self.model.fill_absent(source, z, self.neutral)
        out = self.model.retarget_all(z, targets)
        return {k: v.double().numpy() for k, v in out.items()}

    def retarget_motion(self, motion: Motion, target: str) -> JointTrajectory:
        """A human motion retargeted to ``target`` frame by frame."""
        robot = self.robots[target]
        flat, _ = human_motion_features(motion.keypoints, motion.names, robot.segment_names,
                                        motion.source)
        q = self.human_to(flat, [target])[target]
        return JointTrajectory(robot=target, joint_names=robot.joint_names,
                               t=motion.timestamps, q=q, source=motion.source, method="latent")

    def retarget_trajectory(self, traj: JointTrajectory, target: str,
                            via: str = "keypoints") -> JointTrajectory:
        """A source robot's joint trajectory retargeted to ``target``, entering the latent
        space ``via`` its keypoints (the default, as the retarget node mirrors) or its
        embedding (see :meth:`robot_to`)."""
        if traj.robot not in self.model.robot_names:
            raise MotionFormatError(f"source robot {traj.robot!r} is not in the checkpoint; it has "
                                    f"{', '.join(self.model.robot_names)}")
        src = self.robots[traj.robot]
        if tuple(traj.joint_names) != src.joint_names:
            raise MotionFormatError(f"{traj.source}: joint names do not match robot "
                                    f"{traj.robot}'s profile ({', '.join(src.joint_names)})")
        q = self.robot_to(traj.robot, traj.q, [target], via=via)[target]
        return JointTrajectory(robot=target, joint_names=self.robots[target].joint_names,
                               t=traj.t, q=q, source=f"{traj.robot}:{traj.source}",
                               method=f"latent/{via}")

    def time_per_frame(self, flat: torch.Tensor, targets: list[str], repeats: int = 200
                       ) -> float:
        """Median time [s] to retarget one frame to all ``targets``."""
        x = flat[:1]
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            self.human_to(x, targets)
            times.append(time.perf_counter() - t0)
        return float(np.median(times))
