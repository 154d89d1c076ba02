"""MediaPipe Pose (BlazePose GHUM, legacy ``mp.solutions.pose``) as an xcontrol pose estimator.

:class:`PoseEstimator` runs MediaPipe Pose on RGB images and converts its *world* landmarks
(metres, origin at the hip centre) to xcontrol keypoints in a z-up world frame with
:func:`~xcontrol.human.landmarks.landmarks_to_keypoints` (see there for the axes and for what
``mirror`` means).

Models: MediaPipe 0.10.21 ships the pose detector and the ``full`` landmark model
(``model_complexity=1``) inside its wheel; ``lite`` (0) and ``heavy`` (2) are downloaded by
MediaPipe on first use. xcontrol never downloads anything at run time, so
:func:`check_model_available` refuses a complexity whose model file is not already in the
installed package (under ``mediapipe/modules/pose_landmark/``), before MediaPipe is imported.
It finds the package without importing it, so a config can be checked cheaply.

MediaPipe's own landmark smoothing is off by default (``smooth_landmarks=False``): its Python
API stamps frames at a fixed 33 ms step whatever their real times, so xcontrol filters with its
timestamp-driven One-Euro filter instead (:mod:`xcontrol.capture.filters`).

MediaPipe is imported lazily, when a :class:`PoseEstimator` is built.
"""

from __future__ import annotations

import importlib.util
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from xcontrol.errors import ConfigError
from xcontrol.human.landmarks import N_LANDMARKS, landmarks_to_keypoints

logger = logging.getLogger(__name__)

#: Landmark model file of each MediaPipe Pose ``model_complexity``.
LANDMARK_MODELS: dict[int, str] = {
    0: "pose_landmark_lite.tflite",
    1: "pose_landmark_full.tflite",
    2: "pose_landmark_heavy.tflite",
}
#: The person detector every complexity needs.
DETECTOR_MODEL = "pose_detection/pose_detection.tflite"
_COMPLEXITY_NAMES = {0: "lite", 1: "full", 2: "heavy"}
_INSTALL_HINT = "install the capture extra: pip install 'xcontrol[capture]' (mediapipe==0.10.21)"


def mediapipe_dir() -> Path:
    """The installed ``mediapipe`` package folder, found without importing it.

    Raises:
        ConfigError: MediaPipe is not installed.
    """
    spec = importlib.util.find_spec("mediapipe")
    if spec is None or not spec.submodule_search_locations:
        raise ConfigError(f"model_complexity: MediaPipe is not installed; {_INSTALL_HINT}")
    return Path(next(iter(spec.submodule_search_locations)))


def available_complexities() -> tuple[int, ...]:
    """The ``model_complexity`` values whose landmark model is in the installed package."""
    folder = mediapipe_dir() / "modules" / "pose_landmark"
    return tuple(c for c, name in LANDMARK_MODELS.items() if (folder / name).is_file())


def check_model_available(model_complexity: int) -> Path:
    """Check that MediaPipe Pose can run ``model_complexity`` without downloading anything.

    Args:
        model_complexity: 0 (lite), 1 (full) or 2 (heavy).

    Returns:
        The landmark model file.

    Raises:
        ConfigError: The complexity is not 0, 1 or 2, MediaPipe is not installed, or the
            installed package lacks the model file (the message lists the available ones).
    """
    if isinstance(model_complexity, bool) or model_complexity not in LANDMARK_MODELS:
        raise ConfigError(f"model_complexity: {model_complexity!r} is not one of 0 (lite), "
                          "1 (full), 2 (heavy)")
    root = mediapipe_dir() / "modules"
    detector = root / DETECTOR_MODEL
    if not detector.is_file():
        raise ConfigError(f"model_complexity: the MediaPipe install lacks the pose detector "
                          f"{detector}; reinstall it ({_INSTALL_HINT})")
    model = root / "pose_landmark" / LANDMARK_MODELS[model_complexity]
    if not model.is_file():
        have = ", ".join(f"{c} ({_COMPLEXITY_NAMES[c]})" for c in available_complexities())
        raise ConfigError(
            f"model_complexity: {model_complexity} ({_COMPLEXITY_NAMES[model_complexity]}) "
            f"needs {model}, which this MediaPipe install does not ship (MediaPipe would "
            f"fetch it on first use; xcontrol never downloads models at run time); "
            f"available: {have or 'none'}")
    return model


@dataclass(frozen=True)
class PoseEstimate:
    """MediaPipe Pose's output for one image, raw and converted.

    Attributes:
        world_landmarks: World landmarks [m], shape (33, 3), MediaPipe axes (x right, y down,
            z away from the camera, origin at the hip centre).
        image_landmarks: Image landmarks, shape (33, 3): x and y normalised to the image width
            and height (0..1, may fall outside for points out of view), z a relative depth.
        visibility: Landmark visibility in [0, 1], shape (33,).
        keypoints: xcontrol keypoints [m], shape (14, 3), world z up (mirrored if asked).
        confidence: Per-keypoint confidence in [0, 1], shape (14,).
    """

    world_landmarks: np.ndarray
    image_landmarks: np.ndarray
    visibility: np.ndarray
    keypoints: np.ndarray
    confidence: np.ndarray


def _landmark_array(landmarks: Any) -> tuple[np.ndarray, np.ndarray]:
    """(33, 3) positions and (33,) visibility from a MediaPipe NormalizedLandmarkList."""
    items = landmarks.landmark
    xyz = np.array([(lm.x, lm.y, lm.z) for lm in items], dtype=np.float64)
    vis = np.array([lm.visibility for lm in items], dtype=np.float64)
    return xyz, vis


class PoseEstimator:
    """MediaPipe Pose on RGB images (see the module docstring).

    Args:
        model_complexity: 0 (lite), 1 (full) or 2 (heavy); only the ones shipped in the
            installed package are accepted (1 for mediapipe 0.10.21).
        mirror: Mirror the keypoints (see :func:`~xcontrol.human.landmarks.
            landmarks_to_keypoints`).
        static_image_mode: Detect the person in every image instead of tracking it between
            video frames (slower; for unrelated photographs).
        min_detection_confidence: MediaPipe's person detection threshold, in [0, 1].
        min_tracking_confidence: MediaPipe's threshold for keeping a track, in [0, 1]; below
            it the next frame runs the detector again.
        smooth_landmarks: MediaPipe's own landmark filter (off: see the module docstring).

    Raises:
        ConfigError: A model is missing (:func:`check_model_available`), MediaPipe cannot be
            imported, or a threshold is outside [0, 1].
    """

    def __init__(self, model_complexity: int = 1, *, mirror: bool = False,
                 static_image_mode: bool = False, min_detection_confidence: float = 0.5,
                 min_tracking_confidence: float = 0.5, smooth_landmarks: bool = False) -> None:
        for name, value in (("min_detection_confidence", min_detection_confidence),
                            ("min_tracking_confidence", min_tracking_confidence)):
            if not 0.0 <= float(value) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {value!r}")
        self.model_path = check_model_available(model_complexity)
        self.model_complexity = int(model_complexity)
        self.mirror = bool(mirror)
        try:
            import mediapipe as mp
        except ImportError as e:
            raise ConfigError(f"model_complexity: cannot import MediaPipe ({e}); "
                              f"{_INSTALL_HINT}") from e
        self._pose = mp.solutions.pose.Pose(
            static_image_mode=static_image_mode, model_complexity=self.model_complexity,
            smooth_landmarks=smooth_landmarks, enable_segmentation=False,
            min_detection_confidence=float(min_detection_confidence),
            min_tracking_confidence=float(min_tracking_confidence))
        self._closed = False
        logger.debug("MediaPipe Pose ready (complexity %d, %s)", self.model_complexity,
                     self.model_path.name)

    def estimate(self, image: np.ndarray) -> PoseEstimate | None:
        """Run MediaPipe Pose on one image.

        Args:
            image: RGB image, shape (H, W, 3), uint8 (OpenCV frames are BGR: convert first).

        Returns:
            The estimate, or ``None`` when no person is found.

        Raises:
            ValueError: ``image`` is not an (H, W, 3) uint8 array, or the estimator is closed.
        """
        if self._closed:
            raise ValueError("PoseEstimator.estimate called after close()")
        if not (isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.ndim == 3
                and image.shape[2] == 3):
            shape = getattr(image, "shape", None)
            dtype = getattr(image, "dtype", None)
            raise ValueError(f"PoseEstimator: image of shape {shape} and dtype {dtype}, "
                             "expected (H, W, 3) uint8 RGB")
        result = self._pose.process(image)
        if result.pose_world_landmarks is None or result.pose_landmarks is None:
            return None
        world, vis = _landmark_array(result.pose_world_landmarks)
        img, _ = _landmark_array(result.pose_landmarks)
        if world.shape != (N_LANDMARKS, 3):
            raise ValueError(f"MediaPipe returned {world.shape[0]} landmarks, expected "
                             f"{N_LANDMARKS}")
        keypoints, confidence = landmarks_to_keypoints(world, vis, mirror=self.mirror)
        for a in (world, img, vis, keypoints, confidence):
            a.setflags(write=False)
        return PoseEstimate(world, img, vis, keypoints, confidence)

    def close(self) -> None:
        """Release MediaPipe's graph (idempotent)."""
        if not self._closed:
            self._closed = True
            self._pose.close()

    def __enter__(self) -> PoseEstimator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
