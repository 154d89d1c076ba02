"""Human pose capture: frame and pose sources, the MediaPipe Pose estimator, and the filters.

* :mod:`~xcontrol.capture.sources`: camera and video frame sources, estimated and replayed pose
  sources (motion files, the synthetic generator).
* :mod:`~xcontrol.capture.pose_estimator`: MediaPipe Pose world landmarks -> keypoints (the
  model inside the installed package; nothing is downloaded).
* :mod:`~xcontrol.capture.filters`: the One-Euro jitter filter and per-segment confidence gating.

The capture node (:mod:`xcontrol.nodes.capture`) puts them together and publishes
:class:`~xcontrol.bus.messages.HumanPose`. Importing this package opens nothing and imports
neither OpenCV nor MediaPipe.
"""

from __future__ import annotations

from xcontrol.capture.filters import OneEuroFilter, SegmentGate
from xcontrol.capture.pose_estimator import PoseEstimate, PoseEstimator, check_model_available
from xcontrol.capture.sources import (
    CameraSource,
    CaptureError,
    EstimatedPoseSource,
    Frame,
    MotionSource,
    PoseSample,
    VideoSource,
    mirror_keypoints,
)

__all__ = [
    "CameraSource",
    "CaptureError",
    "EstimatedPoseSource",
    "Frame",
    "MotionSource",
    "OneEuroFilter",
    "PoseEstimate",
    "PoseEstimator",
    "PoseSample",
    "SegmentGate",
    "VideoSource",
    "check_model_available",
    "mirror_keypoints",
]
