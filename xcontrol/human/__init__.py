"""Human motion: the :class:`Motion` container, file readers (BVH, HumanML3D, xcontrol
recordings), MediaPipe world-landmark conversion and the synthetic pose generator.

Every reader returns keypoints named as in :data:`xcontrol.representation.skeleton.KEYPOINTS`,
in world z-up metres with ``l_*`` the subject's own left.
"""

from __future__ import annotations

from xcontrol.human.bvh import BvhData, load_bvh, read_bvh
from xcontrol.human.humanml3d import (
    humanml3d_to_keypoints,
    load_humanml3d,
    load_humanml3d_folder,
)
from xcontrol.human.io import load_motion
from xcontrol.human.landmarks import landmarks_to_keypoints, landmarks_to_motion
from xcontrol.human.motion import Motion
from xcontrol.human.synthetic import HumanPoseGenerator, ReachBatch, reaching_motion

__all__ = [
    "BvhData",
    "HumanPoseGenerator",
    "Motion",
    "ReachBatch",
    "humanml3d_to_keypoints",
    "landmarks_to_keypoints",
    "landmarks_to_motion",
    "load_bvh",
    "load_humanml3d",
    "load_humanml3d_folder",
    "load_motion",
    "reaching_motion",
    "read_bvh",
]
