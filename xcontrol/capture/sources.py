"""Frame sources (camera, video file) and pose sources (estimated from frames, or replayed).

A *frame source* yields RGB images with their timestamps: :class:`CameraSource` (a
``cv2.VideoCapture`` on a device index, read by a grabber thread that keeps only the newest
frame, so a slow consumer never works through a backlog) and :class:`VideoSource` (a video file,
timestamped at the file's frame rate).

A *pose source* yields :class:`PoseSample` s, keypoints in world z-up metres: an
:class:`EstimatedPoseSource` runs a pose estimator (:class:`~xcontrol.capture.pose_estimator.
PoseEstimator`) on the frames of a frame source; a :class:`MotionSource` replays a
:class:`~xcontrol.human.motion.Motion` (a motion file or the synthetic generator's output),
optionally resampled and looped.

Every source says at what rate it should be paced (:attr:`PoseSource.rate_hz`): ``None`` for a
camera (its reads block until the next frame) and for a video read as fast as possible (benches),
the file's frame rate for a video played in real time, the replay rate for a motion. Sources do
not sleep themselves; the capture node paces them with its injectable clock.

Nothing opens a device or a file at import; OpenCV is imported when a frame source opens.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from xcontrol.errors import ConfigError, XControlError
from xcontrol.human.motion import Motion
from xcontrol.representation.skeleton import KEYPOINT_INDEX, KEYPOINTS

if TYPE_CHECKING:
    from xcontrol.capture.pose_estimator import PoseEstimator

logger = logging.getLogger(__name__)

#: Frame rate assumed for a video whose container does not state one [1/s].
DEFAULT_VIDEO_FPS = 30.0
#: How long a camera may deliver no frame before it counts as lost [s].
CAMERA_TIMEOUT_S = 2.0
#: Consecutive failed camera reads after which the grabber gives up.
CAMERA_MAX_FAILED_READS = 30

_N_KEYPOINTS = len(KEYPOINTS)
#: Keypoint order with every l_/r_ pair swapped.
_SWAP = np.array([KEYPOINT_INDEX[k.replace("l_", "@").replace("r_", "l_").replace("@", "r_")]
                  for k in KEYPOINTS])


class CaptureError(XControlError):
    """A capture device or stream failed while running (camera lost, unreadable frame)."""


def mirror_keypoints(keypoints: np.ndarray, confidence: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Mirror a pose: swap every ``l_``/``r_`` keypoint pair and reflect y (``y -> -y``).

    The same operation as ``landmarks_to_keypoints(..., mirror=True)``, for poses that did not
    come from MediaPipe. Reflecting in the world x-z plane rather than the body's sagittal plane
    differs only by a rotation about z, which the body frame removes.

    Args:
        keypoints: Keypoints [m], shape (14, 3), ``KEYPOINTS`` order.
        confidence: Confidence, shape (14,).

    Returns:
        ``(keypoints, confidence)`` of the mirrored pose, new arrays.
    """
    kp = np.array(keypoints, dtype=np.float64)[_SWAP]
    kp[:, 1] *= -1.0
    return kp, np.array(confidence, dtype=np.float64)[_SWAP]


# -- frames ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Frame:
    """One image from a frame source.

    Attributes:
        image: RGB image, shape (H, W, 3), uint8.
        t: The frame's timestamp [s]: the file's presentation time for a video (growing across
            loops), the capture time on the source's clock for a camera.
        index: Frames delivered before this one by the source.
    """

    image: np.ndarray
    t: float
    index: int


class FrameSource(Protocol):
    """What the capture node needs from a camera or a video file."""

    @property
    def rate_hz(self) -> float | None:
        """Rate to pace reads at [Hz]; ``None`` when :meth:`read` paces itself or runs free."""
        ...

    def read(self) -> Frame | None:
        """The next frame, or ``None`` at the end of the stream (or when stopped)."""
        ...

    def close(self) -> None:
        """Release the device or file."""
        ...


def _bgr_to_rgb(cv2: Any, image: Any, what: str) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
        shape = getattr(image, "shape", None)
        raise CaptureError(f"{what}: frame of shape {shape}, expected (H, W, 3) BGR")
    return np.ascontiguousarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))


class VideoSource:
    """Frames of a video file, timestamped at the file's frame rate.

    Args:
        path: The video file (anything the installed OpenCV's FFmpeg reads: mp4, avi, ...).
        loop: Start again at the first frame after the last; timestamps keep growing (the
            first frame of a pass comes one frame period after the last of the previous one).
        realtime: Pace reads at the file's frame rate; ``False`` reads as fast as the consumer
            asks (benches, offline processing).

    Raises:
        ConfigError: The file does not exist or OpenCV cannot open it.
    """

    def __init__(self, path: str | Path, *, loop: bool = False, realtime: bool = True) -> None:
        import cv2

        self._cv2 = cv2
        self.path = Path(path)
        if not self.path.is_file():
            raise ConfigError(f"video_path: no such file {self.path}")
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            self._cap.release()
            raise ConfigError(f"video_path: OpenCV cannot open {self.path} as a video")
        fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        if not (math.isfinite(fps) and fps > 0.0):
            logger.warning("%s states no frame rate; assuming %.0f fps", self.path,
                           DEFAULT_VIDEO_FPS)
            fps = DEFAULT_VIDEO_FPS
        self.fps = fps
        self.loop = bool(loop)
        self.realtime = bool(realtime)
        self.loops = 0
        self._index = 0          # frames delivered
        self._in_pass = 0        # frames delivered in the current pass
        self._pass_start = 0.0   # timestamp of the current pass's first frame [s]

    @property
    def rate_hz(self) -> float | None:
        """The file's frame rate when played in real time, else ``None``."""
        return self.fps if self.realtime else None

    def read(self) -> Frame | None:
        """The next frame; ``None`` after the last one (unless looping).

        Raises:
            CaptureError: A looping video yields no frame at all, or a frame is malformed.
        """
        ok, image = self._cap.read()
        if not ok and self.loop:
            if self._in_pass == 0:
                raise CaptureError(f"video_path: {self.path} has no readable frame")
            self._pass_start += self._in_pass / self.fps
            self._in_pass = 0
            self.loops += 1
            self._cap.set(self._cv2.CAP_PROP_POS_FRAMES, 0)
            ok, image = self._cap.read()
        if not ok:
            return None
        frame = Frame(_bgr_to_rgb(self._cv2, image, str(self.path)),
                      self._pass_start + self._in_pass / self.fps, self._index)
        self._index += 1
        self._in_pass += 1
        return frame

    def close(self) -> None:
        """Release the file."""
        self._cap.release()

    def __enter__(self) -> VideoSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class CameraSource:
    """Frames of a camera (``cv2.VideoCapture(index)``), newest frame only.

    A grabber thread reads the camera continuously and keeps only the latest frame (a ring of
    one); :meth:`read` waits for a frame newer than the one it returned last. So when estimation
    is slower than the camera, frames are skipped rather than queued and the latency stays one
    frame. The thread stops on :meth:`close`.

    Args:
        index: Camera device index (``/dev/video<index>`` on Linux).
        now: Monotonic clock stamping each grabbed frame [s].
        stop: When set, :meth:`read` returns ``None`` (checked at least every 50 ms).
        timeout_s: Longest wait for a new frame before the camera counts as lost [s].

    Raises:
        ConfigError: The camera cannot be opened.
    """

    def __init__(self, index: int, *, now: Callable[[], float] = time.perf_counter,
                 stop: threading.Event | None = None,
                 timeout_s: float = CAMERA_TIMEOUT_S) -> None:
        import cv2

        self._cv2 = cv2
        self.index = int(index)
        self._now = now
        self._stop = stop if stop is not None else threading.Event()
        self.timeout_s = float(timeout_s)
        self._cap = cv2.VideoCapture(self.index)
        if not self._cap.isOpened():
            self._cap.release()
            raise ConfigError(f"camera_index: cannot open camera {self.index} "
                              f"(/dev/video{self.index} on Linux)")
        # Best effort: a driver buffer of one frame keeps the grabbed frame fresh.
        self._cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if math.isfinite(fps) and fps > 0.0 else None
        self._cond = threading.Condition()
        self._latest: tuple[np.ndarray, float] | None = None
        self._fresh = False
        self._failed: str | None = None
        self._closing = threading.Event()
        self._grabbed = 0
        self._delivered = 0
        self._thread = threading.Thread(target=self._grab, name=f"camera{self.index}",
                                        daemon=True)
        self._thread.start()

    @property
    def rate_hz(self) -> float | None:
        """``None``: :meth:`read` blocks until the camera delivers."""
        return None

    @property
    def skipped(self) -> int:
        """Frames grabbed but never delivered (replaced by a newer one)."""
        with self._cond:
            return self._grabbed - self._delivered

    def _grab(self) -> None:
        failures = 0
        while not self._closing.is_set():
            ok, image = self._cap.read()
            t = self._now()
            if not ok or image is None:
                failures += 1
                if failures >= CAMERA_MAX_FAILED_READS:
                    with self._cond:
                        self._failed = (f"camera {self.index}: {failures} consecutive reads "
                                        "failed (unplugged?)")
                        self._cond.notify_all()
                    return
                continue
            failures = 0
            with self._cond:
                self._latest, self._fresh = (image, t), True
                self._grabbed += 1
                self._cond.notify_all()

    def read(self) -> Frame | None:
        """The newest frame not returned yet; ``None`` once ``stop`` is set.

        Raises:
            CaptureError: The camera failed, or delivered no frame for ``timeout_s``.
        """
        if self._stop.is_set():
            return None
        deadline = time.monotonic() + self.timeout_s
        with self._cond:
            latest = self._latest if self._fresh else None
            while latest is None:
                if self._stop.is_set() or self._closing.is_set():
                    return None
                if self._failed is not None:
                    raise CaptureError(self._failed)
                left = deadline - time.monotonic()
                if left <= 0.0:
                    raise CaptureError(f"camera {self.index}: no frame for {self.timeout_s} s")
                self._cond.wait(min(left, 0.05))
                latest = self._latest if self._fresh else None
            image, t = latest
            self._fresh = False
            index = self._delivered
            self._delivered += 1
        return Frame(_bgr_to_rgb(self._cv2, image, f"camera {self.index}"), t, index)

    def close(self) -> None:
        """Stop the grabber thread and release the camera."""
        self._closing.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(timeout=2.0)
        if self._thread.is_alive():
            logger.warning("camera %d: grabber thread did not stop within 2 s", self.index)
        self._cap.release()

    def __enter__(self) -> CameraSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- poses ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class PoseSample:
    """One pose from a pose source, before gating and filtering.

    Attributes:
        t: Timestamp [s] (the frame's, or the motion's replay time).
        keypoints: Keypoints [m], shape (14, 3), ``KEYPOINTS`` order, world z up, finite
            (zeros where unknown), read-only.
        confidence: Per-keypoint confidence in [0, 1], shape (14,) (0 where unknown), read-only.
        detected: Whether a person was found at all (always true for a replay).
        index: Samples delivered before this one by the source.
    """

    t: float
    keypoints: np.ndarray
    confidence: np.ndarray
    detected: bool
    index: int

    def __post_init__(self) -> None:
        kp = np.array(self.keypoints, dtype=np.float64)
        conf = np.array(self.confidence, dtype=np.float64)
        if kp.shape != (_N_KEYPOINTS, 3) or conf.shape != (_N_KEYPOINTS,):
            raise ValueError(f"PoseSample: keypoints {kp.shape} and confidence {conf.shape}, "
                             f"expected ({_N_KEYPOINTS}, 3) and ({_N_KEYPOINTS},)")
        kp.setflags(write=False)
        conf.setflags(write=False)
        object.__setattr__(self, "keypoints", kp)
        object.__setattr__(self, "confidence", conf)


class PoseSource(Protocol):
    """What the capture node publishes from."""

    @property
    def rate_hz(self) -> float | None:
        """Rate to pace reads at [Hz]; ``None`` when :meth:`read` paces itself or runs free."""
        ...

    @property
    def estimated(self) -> bool:
        """Whether the poses are estimated from images (noisy: worth filtering)."""
        ...

    def read(self) -> PoseSample | None:
        """The next pose, or ``None`` at the end (or when stopped)."""
        ...

    def close(self) -> None:
        """Release whatever the source holds."""
        ...


_NO_POSE = np.zeros((_N_KEYPOINTS, 3))
_NO_CONFIDENCE = np.zeros(_N_KEYPOINTS)


class EstimatedPoseSource:
    """Poses estimated from the frames of a frame source.

    Args:
        frames: The camera or video.
        estimator: The pose estimator; it owns ``mirror``. Closed with this source.
    """

    estimated = True

    def __init__(self, frames: FrameSource, estimator: PoseEstimator) -> None:
        self.frames = frames
        self.estimator = estimator
        self._index = 0

    @property
    def rate_hz(self) -> float | None:
        """The frame source's pacing rate."""
        return self.frames.rate_hz

    def read(self) -> PoseSample | None:
        """Estimate the pose in the next frame; ``detected`` is false when nobody is seen."""
        frame = self.frames.read()
        if frame is None:
            return None
        est = self.estimator.estimate(frame.image)
        index = self._index
        self._index += 1
        if est is None:
            return PoseSample(frame.t, _NO_POSE, _NO_CONFIDENCE, False, index)
        return PoseSample(frame.t, est.keypoints, est.confidence, True, index)

    def close(self) -> None:
        """Close the estimator and the frame source."""
        try:
            self.estimator.close()
        finally:
            self.frames.close()


class MotionSource:
    """Replays a motion's frames, optionally resampled to ``rate_hz`` and looped.

    Keypoints the motion lacks, or that are NaN in a frame, are published as zeros with
    confidence 0 (so gating marks their segments lost); observed keypoints have confidence 1.

    Args:
        motion: The motion (world z-up metres).
        rate_hz: Replay rate [Hz]; ``None`` replays the motion's own frames at its ``fps``;
            otherwise the motion is linearly resampled to this rate.
        loop: Start again after the last frame; timestamps keep growing (the first frame of
            a pass comes one frame period after the last of the previous one).
        mirror: Mirror every pose (:func:`mirror_keypoints`).

    Raises:
        ConfigError: ``rate_hz`` is not finite and > 0.
    """

    estimated = False

    def __init__(self, motion: Motion, *, rate_hz: float | None = None, loop: bool = False,
                 mirror: bool = False) -> None:
        if rate_hz is not None:
            if not (math.isfinite(rate_hz) and rate_hz > 0.0):
                raise ConfigError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
            motion = motion.resample(rate_hz)
        self.motion = motion
        self.loop = bool(loop)
        self.mirror = bool(mirror)
        self.loops = 0
        canonical = motion.canonical()                      # (T, 14, 3), NaN where missing
        seen = np.isfinite(canonical).all(axis=-1)          # (T, 14)
        kp = np.where(seen[..., None], canonical, 0.0)
        conf = seen.astype(np.float64)
        if self.mirror:
            kp = kp[:, _SWAP]
            kp[..., 1] *= -1.0
            conf = conf[:, _SWAP]
        kp.setflags(write=False)
        conf.setflags(write=False)
        self._kp, self._conf = kp, conf
        ts = motion.timestamps
        self._ts = np.asarray(ts, dtype=np.float64) - float(np.asarray(ts)[0])
        self._period = 1.0 / motion.fps
        self._pass_length = float(self._ts[-1]) + self._period
        self._frame = 0
        self._index = 0

    @property
    def rate_hz(self) -> float:
        """The replay rate [Hz]."""
        return float(self.motion.fps)

    def read(self) -> PoseSample | None:
        """The next frame of the motion; ``None`` after the last one (unless looping)."""
        if self._frame >= self.motion.T:
            if not self.loop:
                return None
            self._frame = 0
            self.loops += 1
        f = self._frame
        sample = PoseSample(self.loops * self._pass_length + float(self._ts[f]), self._kp[f],
                            self._conf[f], True, self._index)
        self._frame += 1
        self._index += 1
        return sample

    def close(self) -> None:
        """Nothing to release (the motion is in memory)."""
