"""MediaPipe Pose *world* landmarks: converting them to xcontrol keypoints (pure numpy).

MediaPipe Pose (BlazePose GHUM) outputs 33 world landmarks in metres with the origin at the
centre of the hips, x towards the image's right, y down and z away from the camera (smaller z is
closer), the same right-handed axes as the camera. Landmark "left" is the subject's left for an
unflipped camera image, so a subject facing the camera has its left side at +x.

The keypoints are rotated into a z-up world frame attached to the camera: ``x_world = -z_mp``
(towards the camera), ``y_world = x_mp`` (image right), ``z_world = -y_mp`` (up); a proper
rotation, so a subject facing the camera faces +x with its left at +y. The pelvis is the midpoint
of the hips (so it is at the origin), the neck the midpoint of the shoulders.

``mirror=True`` treats the landmarks as a mirror image: it swaps every ``l_``/``r_`` pair and
reflects the lateral axis (``y_world -> -y_world``), which keeps a consistent right-handed body.
Use it when the frames were flipped horizontally before MediaPipe (the "selfie" view many
webcam apps show), so that the operator's right arm still drives the robot's right arm; on an
unflipped image it makes the robot move as the operator's mirror image.
"""

from __future__ import annotations

import numpy as np

from xcontrol.errors import MotionFormatError
from xcontrol.human.motion import Motion
from xcontrol.representation.skeleton import KEYPOINT_INDEX, KEYPOINTS

#: Number of MediaPipe Pose landmarks.
N_LANDMARKS = 33
#: MediaPipe Pose landmark index of each keypoint; the pelvis and neck are midpoints of pairs.
MEDIAPIPE_INDEX: dict[str, tuple[int, ...]] = {
    "pelvis": (23, 24),
    "neck": (11, 12),
    "l_shoulder": (11,),
    "l_elbow": (13,),
    "l_wrist": (15,),
    "r_shoulder": (12,),
    "r_elbow": (14,),
    "r_wrist": (16,),
    "l_hip": (23,),
    "l_knee": (25,),
    "l_ankle": (27,),
    "r_hip": (24,),
    "r_knee": (26,),
    "r_ankle": (28,),
}
# (first, second) landmark per keypoint; single landmarks repeat their index.
_A = np.array([MEDIAPIPE_INDEX[k][0] for k in KEYPOINTS])
_B = np.array([MEDIAPIPE_INDEX[k][-1] for k in KEYPOINTS])
#: Keypoint order with every l_/r_ pair swapped (used by ``mirror``).
_SWAP = np.array([KEYPOINT_INDEX[k.replace("l_", "@").replace("r_", "l_").replace("@", "r_")]
                  for k in KEYPOINTS])
#: MediaPipe world (x right, y down, z away) -> z-up world: rows are world axes.
_MP_TO_WORLD = np.array([[0.0, 0.0, -1.0],
                         [1.0, 0.0, 0.0],
                         [0.0, -1.0, 0.0]])


def landmarks_to_keypoints(landmarks: np.ndarray, visibility: np.ndarray | None = None, *,
                           mirror: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Convert MediaPipe Pose world landmarks to keypoints and their confidence.

    Args:
        landmarks: World landmarks [m], shape (33, 3) or (T, 33, 3), MediaPipe axes.
        visibility: Landmark visibility in [0, 1], shape (33,) or (T, 33); values outside are
            clipped. ``None`` means fully visible.
        mirror: Swap left and right and reflect the lateral axis (see the module docstring).

    Returns:
        ``(keypoints, confidence)``: keypoints [m] of shape (14, 3) or (T, 14, 3) in
        ``KEYPOINTS`` order, z up; confidence of shape (14,) or (T, 14), the landmark's
        visibility (for the pelvis and neck, the lower of the two landmarks').

    Raises:
        MotionFormatError: If a shape is wrong or a value is not finite.
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim not in (2, 3) or lm.shape[-2:] != (N_LANDMARKS, 3):
        raise MotionFormatError(
            f"landmarks: shape {lm.shape}, expected (33, 3) or (T, 33, 3) MediaPipe world "
            "landmarks")
    if not np.isfinite(lm).all():
        raise MotionFormatError("landmarks: contain NaN or infinite values")
    if visibility is None:
        vis = np.ones(lm.shape[:-1])
    else:
        vis = np.asarray(visibility, dtype=np.float64)
        if vis.shape != lm.shape[:-1]:
            raise MotionFormatError(
                f"visibility: shape {vis.shape}, expected {lm.shape[:-1]} to match landmarks "
                f"{lm.shape}")
        if not np.isfinite(vis).all():
            raise MotionFormatError("visibility: contains NaN or infinite values")
        vis = np.clip(vis, 0.0, 1.0)
    points = 0.5 * (lm[..., _A, :] + lm[..., _B, :])
    conf = np.minimum(vis[..., _A], vis[..., _B])
    keypoints = points @ _MP_TO_WORLD.T
    if mirror:
        keypoints = keypoints[..., _SWAP, :]
        keypoints[..., 1] *= -1.0
        conf = conf[..., _SWAP]
    return keypoints, conf


def landmarks_to_motion(landmarks: np.ndarray, fps: float, *,
                        visibility: np.ndarray | None = None, min_visibility: float = 0.0,
                        mirror: bool = False, timestamps: np.ndarray | None = None,
                        source: str = "mediapipe") -> Motion:
    """A :class:`Motion` from a sequence of MediaPipe Pose world landmarks.

    Args:
        landmarks: World landmarks [m], shape (T, 33, 3).
        fps: Frame rate [1/s].
        visibility: Landmark visibility in [0, 1], shape (T, 33), or ``None``.
        min_visibility: Keypoints whose confidence is below this are set to NaN (missing).
        mirror: Swap left and right (see the module docstring).
        timestamps: Frame times [s], shape (T,); ``i / fps`` when ``None``.
        source: The motion's source description.

    Returns:
        The motion, with all 14 keypoints (NaN where not visible enough).

    Raises:
        MotionFormatError: On a wrong shape or value.
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim != 3:
        raise MotionFormatError(
            f"{source}: landmarks shape {lm.shape}, expected (T, 33, 3) for a motion")
    keypoints, conf = landmarks_to_keypoints(lm, visibility, mirror=mirror)
    keypoints = np.where((conf >= min_visibility)[..., None], keypoints, np.nan)
    return Motion(keypoints, KEYPOINTS, fps, source, timestamps)
