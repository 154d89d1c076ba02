"""The capture node: a camera, video, motion file or the synthetic generator -> ``HumanPose``.

Run by the supervisor (``xcontrol up --config configs/demo.yaml``) as its own process with
``run(cfg, session, stop)``. Each iteration of its loop, in named cycle-timer sections:

1. ``read``: the next pose from the source (:mod:`xcontrol.capture.sources`). Camera and video
   frames go through MediaPipe Pose (:mod:`xcontrol.capture.pose_estimator`, the model inside
   the installed package; nothing is downloaded); motion files (BVH, HumanML3D ``.npy``,
   xcontrol ``.npz`` recordings) and the synthetic reaching motion are replayed as they are.
   ``mirror`` swaps left and right (see :func:`~xcontrol.human.landmarks.landmarks_to_keypoints`).
2. ``gate``: the pose is *valid* when a person was found and every segment in ``segments`` has
   all its keypoints at a confidence of at least ``min_confidence``
   (:class:`~xcontrol.capture.filters.SegmentGate`). Segments outside ``segments`` are not
   checked. Motion replays have confidence 1 for observed keypoints and 0 for missing ones.
3. ``filter``: valid estimated poses (camera, video) go through a One-Euro filter per keypoint
   coordinate, driven by the frames' timestamps; the filter restarts after every invalid frame,
   so a reacquired person is never blended with where they were before tracking was lost.
   Replays are clean and published unfiltered.
4. ``publish``: one :class:`~xcontrol.bus.messages.HumanPose` on
   ``keys.human_pose(name)``, every frame, with keypoints in world z-up metres
   (``frame="world"``; the retarget node computes the body frame), per-keypoint confidence and
   ``valid``. An invalid pose carries the unfiltered estimate (zeros when nobody was found) and
   receivers hold.

Pacing: a camera's reads block until its next frame; a video plays at its file's frame rate
(``realtime: false`` reads as fast as possible, for benches); motion and synthetic replays run at
``rate_hz`` (a motion file's own rate when not given). Pacing uses the injectable clock.

The node declares a liveliness token under ``node_name``, publishes
:class:`~xcontrol.bus.messages.NodeStats` every ``stats_period_s`` and once at the end, and logs
a run summary (frames, published, invalid, fps). It returns when ``stop`` is set, when the
source ends (a video or motion without ``loop``) or after ``max_frames`` frames.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from xcontrol.bus.keys import Keys, is_valid_name
from xcontrol.capture.filters import OneEuroFilter, SegmentGate
from xcontrol.capture.pose_estimator import check_model_available
from xcontrol.capture.sources import (
    CameraSource,
    EstimatedPoseSource,
    MotionSource,
    PoseSource,
    VideoSource,
)
from xcontrol.control.timing import Clock, CycleTimer, MonotonicClock, RateLimiter
from xcontrol.errors import ConfigError
from xcontrol.nodes.stats import StatsReporter
from xcontrol.representation.skeleton import SEGMENTS

if TYPE_CHECKING:
    import zenoh

    from xcontrol.bus.messages import NodeStats
    from xcontrol.bus.session import Publisher

logger = logging.getLogger(__name__)

#: The kinds of source a capture node can read.
SOURCES: tuple[str, ...] = ("camera", "video", "motion", "synthetic")
#: Replay rate of the synthetic generator when ``rate_hz`` is not given [Hz].
DEFAULT_SYNTHETIC_RATE_HZ = 30.0
#: Nominal frame period used to count overruns of free-running sources (camera, fast video) [s].
_NOMINAL_PERIOD_S = 1.0 / 30.0
_ESTIMATED = ("camera", "video")


def _fail(key: str, message: str) -> ConfigError:
    return ConfigError(f"{key}: {message}")


@dataclass(frozen=True, kw_only=True)
class CaptureConfig:
    """Configuration of one capture node (see the module docstring for the behaviour).

    Built from YAML with ``xcontrol.schema.build(CaptureConfig, mapping, where)``, e.g.::

        source: camera          # camera | video | motion | synthetic
        camera_index: 0
        name: operator          # publishes on <ns>/human/operator/pose
        mirror: true            # the webcam app shows a selfie (flipped) view
        segments: [LA, RA]      # both arms must be tracked for a valid pose
        min_confidence: 0.5

    Raises:
        ConfigError: A value is out of range, a file is missing, a field is set that the
            chosen ``source`` does not use, or the MediaPipe model for ``model_complexity``
            is not in the installed package; the message names the key.
    """

    source: Literal["camera", "video", "motion", "synthetic"]
    name: str = "operator"            # source name in the key <ns>/human/<name>/pose
    node_name: str = "capture"        # liveliness token and message sender
    camera_index: int = 0             # camera: /dev/video<index>
    video_path: Path | None = None    # video: the file (required for source video)
    motion_path: Path | None = None   # motion: .bvh, .npy (HumanML3D) or .npz (recording)
    rate_hz: float | None = None      # motion/synthetic replay rate [Hz]; camera/video: own rate
    loop: bool = False                # video/motion/synthetic: start again at the end
    realtime: bool = True             # video: at the file's fps; false: as fast as possible
    mirror: bool = False              # swap left and right (selfie-flipped camera images)
    segments: tuple[str, ...] = ("LA", "RA")  # segments that must be tracked for a valid pose
    min_confidence: float = 0.5       # lowest keypoint confidence of a tracked segment, [0, 1]
    filter: bool = True               # One-Euro filter on camera/video poses (replays: never)
    min_cutoff_hz: float = 1.0        # One-Euro cutoff at rest [Hz]
    beta: float = 5.0                 # One-Euro cutoff increase per speed [Hz/(m/s)] = [1/m]
    d_cutoff_hz: float = 1.0          # One-Euro cutoff of the speed estimate [Hz]
    model_complexity: int = 1         # MediaPipe Pose 0 lite / 1 full / 2 heavy (shipped: 1)
    min_detection_confidence: float = 0.5  # MediaPipe person detection threshold, [0, 1]
    min_tracking_confidence: float = 0.5   # MediaPipe track-keeping threshold, [0, 1]
    synthetic_reaches: int = 8        # synthetic: reaches generated (loop to repeat them)
    seed: int = 0                     # synthetic: generator seed
    max_frames: int = 0               # stop after this many frames; 0 = unlimited
    stats_period_s: float = 1.0       # NodeStats period [s]

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise _fail("source", f"{self.source!r} is not one of {', '.join(SOURCES)}")
        for key in ("name", "node_name"):
            value = getattr(self, key)
            if not is_valid_name(value):
                raise _fail(key, f"{value!r} is not a valid key chunk (letters, digits, '_', "
                                 "'-', '.', starting with a letter or digit, at most 64)")
        self._check_numbers()
        self._check_segments()
        self._check_source_fields()

    def _check_numbers(self) -> None:
        ints = {"camera_index": 0, "synthetic_reaches": 1, "seed": 0, "max_frames": 0}
        for key, low in ints.items():
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise _fail(key, f"must be an integer >= {low}, got {value!r}")
        unit = ("min_confidence", "min_detection_confidence", "min_tracking_confidence")
        for key in unit:
            value = getattr(self, key)
            if not _is_number(value) or not 0.0 <= value <= 1.0:
                raise _fail(key, f"must be a number in [0, 1], got {value!r}")
        for key in ("min_cutoff_hz", "d_cutoff_hz", "stats_period_s"):
            value = getattr(self, key)
            if not _is_number(value) or not value > 0.0:
                raise _fail(key, f"must be a finite number > 0, got {value!r}")
        if not _is_number(self.beta) or self.beta < 0.0:
            raise _fail("beta", f"must be a finite number >= 0 [1/m], got {self.beta!r}")
        if self.rate_hz is not None and (not _is_number(self.rate_hz) or not self.rate_hz > 0.0):
            raise _fail("rate_hz", f"must be a finite number > 0 [Hz], got {self.rate_hz!r}")
        if isinstance(self.model_complexity, bool) or self.model_complexity not in (0, 1, 2):
            raise _fail("model_complexity",
                        f"{self.model_complexity!r} is not one of 0 (lite), 1 (full), 2 (heavy)")

    def _check_segments(self) -> None:
        segs = tuple(self.segments)
        unknown = [s for s in segs if s not in SEGMENTS]
        if unknown:
            raise _fail("segments", f"unknown segment(s) {unknown}; valid: {list(SEGMENTS)}")
        if len(set(segs)) != len(segs):
            raise _fail("segments", f"{list(segs)} lists a segment twice")
        object.__setattr__(self, "segments", segs)

    def _check_source_fields(self) -> None:
        unused = {
            "video_path": self.source != "video" and self.video_path is not None,
            "motion_path": self.source != "motion" and self.motion_path is not None,
            "rate_hz": self.source in _ESTIMATED and self.rate_hz is not None,
        }
        for key, bad in unused.items():
            if bad:
                raise _fail(key, f"is set but source is {self.source!r}, which does not use it "
                                 "(camera and video run at their own rate; video_path is for "
                                 "source video, motion_path for source motion)")
        if self.source == "video":
            if self.video_path is None:
                raise _fail("video_path", "is required for source video")
            path = Path(self.video_path)
            if not path.is_file():
                raise _fail("video_path", f"no such file {path}")
            object.__setattr__(self, "video_path", path)
        if self.source == "motion":
            from xcontrol.human.io import LOADERS, supported_extensions

            if self.motion_path is None:
                raise _fail("motion_path", "is required for source motion")
            path = Path(self.motion_path)
            if path.suffix.lower() not in LOADERS:
                raise _fail("motion_path", f"{path} has an unsupported extension; supported: "
                                           f"{supported_extensions()}")
            if not path.is_file():
                raise _fail("motion_path", f"no such file {path}")
            object.__setattr__(self, "motion_path", path)
        if self.source in _ESTIMATED:
            check_model_available(self.model_complexity)  # its errors name model_complexity

    @property
    def estimated(self) -> bool:
        """Whether the source's poses come from MediaPipe (camera, video)."""
        return self.source in _ESTIMATED


def _is_number(value: object) -> bool:
    return (not isinstance(value, bool) and isinstance(value, (int, float))
            and math.isfinite(value))


def open_source(cfg: CaptureConfig, *, clock: Clock | None = None,
                stop: threading.Event | None = None) -> PoseSource:
    """Open the pose source ``cfg`` describes (loads MediaPipe, a motion file or generates one).

    Args:
        cfg: The capture config.
        clock: Clock stamping camera frames (the real monotonic clock by default).
        stop: Makes a camera read return ``None`` once set.

    Returns:
        The source; close it when done.

    Raises:
        ConfigError: A file vanished, the camera cannot be opened or MediaPipe is unavailable.
        MotionFormatError: The motion file cannot be read.
    """
    if cfg.source in _ESTIMATED:
        from xcontrol.capture.pose_estimator import PoseEstimator

        estimator = PoseEstimator(cfg.model_complexity, mirror=cfg.mirror,
                                  min_detection_confidence=cfg.min_detection_confidence,
                                  min_tracking_confidence=cfg.min_tracking_confidence)
        try:
            if cfg.source == "camera":
                now = clock.now if clock is not None else time.perf_counter
                frames: CameraSource | VideoSource = CameraSource(cfg.camera_index, now=now,
                                                                  stop=stop)
            else:
                if cfg.video_path is None:  # __post_init__ requires it; narrows the type
                    raise _fail("video_path", "is required for source video")
                frames = VideoSource(cfg.video_path, loop=cfg.loop, realtime=cfg.realtime)
        except BaseException:
            estimator.close()
            raise
        return EstimatedPoseSource(frames, estimator)
    if cfg.source == "motion":
        from xcontrol.human.io import load_motion

        if cfg.motion_path is None:  # __post_init__ requires it; narrows the type
            raise _fail("motion_path", "is required for source motion")
        motion = load_motion(cfg.motion_path)
        return MotionSource(motion, rate_hz=cfg.rate_hz, loop=cfg.loop, mirror=cfg.mirror)
    from xcontrol.human.synthetic import reaching_motion

    rate = cfg.rate_hz if cfg.rate_hz is not None else DEFAULT_SYNTHETIC_RATE_HZ
    motion = reaching_motion(cfg.synthetic_reaches, rate, cfg.seed)
    return MotionSource(motion, loop=cfg.loop, mirror=cfg.mirror)


@dataclass
class CaptureSummary:
    """What a capture run did.

    Attributes:
        frames: Poses read from the source.
        published: HumanPose messages published.
        invalid: Published with ``valid=False``.
        no_person: Frames in which nobody was found (part of ``invalid``).
        lost_segments: Frames in which each needed segment was below ``min_confidence``.
        overruns: Frames that took longer than their period.
        elapsed_s: Time from the first read to the end [s].
    """

    frames: int = 0
    published: int = 0
    invalid: int = 0
    no_person: int = 0
    lost_segments: dict[str, int] = field(default_factory=dict)
    overruns: int = 0
    elapsed_s: float = 0.0

    @property
    def fps(self) -> float:
        """Published messages per second [1/s] (0 before any time passed)."""
        return self.published / self.elapsed_s if self.elapsed_s > 0.0 else 0.0

    def counters(self) -> tuple[tuple[str, int], ...]:
        """Named counters for :class:`~xcontrol.bus.messages.NodeStats`."""
        items = [("frames", self.frames), ("published", self.published),
                 ("invalid", self.invalid), ("no_person", self.no_person)]
        items += [(f"lost_{s}", n) for s, n in self.lost_segments.items()]
        return tuple(items)

    def line(self) -> str:
        """One log line."""
        lost = ", ".join(f"{s} {n}" for s, n in self.lost_segments.items() if n) or "none"
        return (f"{self.frames} frames, {self.published} published ({self.fps:.1f}/s), "
                f"{self.invalid} invalid ({self.no_person} without a person; segments lost: "
                f"{lost}), {self.overruns} overruns in {self.elapsed_s:.2f} s")


def run(cfg: CaptureConfig, session: zenoh.Session, stop: threading.Event, *,
        keys: Keys | None = None, clock: Clock | None = None) -> CaptureSummary:
    """Run the capture node until ``stop`` is set, the source ends or ``max_frames`` is reached.

    Args:
        cfg: The node's config.
        session: An open Zenoh session (the node does not close it).
        stop: Set to stop the node; checked every frame.
        keys: The deployment's keys (namespace ``xcontrol`` by default).
        clock: The clock pacing the loop and stamping messages (the real monotonic clock by
            default; a :class:`~xcontrol.control.timing.FakeClock` in tests).

    Returns:
        The run's summary (also logged).

    Raises:
        ConfigError: The source cannot be opened (missing file, camera, MediaPipe model).
        MotionFormatError: The motion file is unreadable.
        CaptureError: The camera failed while running.
        BusError: Publishing failed.
    """
    from xcontrol.bus import qos
    from xcontrol.bus.messages import HumanPose, NodeStats
    from xcontrol.bus.session import Publisher

    keys = keys if keys is not None else Keys()
    clock = clock if clock is not None else MonotonicClock()
    clock_ns: Callable[[], int]
    if isinstance(clock, MonotonicClock):
        clock_ns = time.monotonic_ns  # the same CLOCK_MONOTONIC as perf_counter, in integers
    else:
        fake = clock
        clock_ns = lambda: round(fake.now() * 1e9)  # noqa: E731 - a one-line stamp function

    source = open_source(cfg, clock=clock, stop=stop)
    gate = SegmentGate(cfg.segments, cfg.min_confidence)
    one_euro = (OneEuroFilter(cfg.min_cutoff_hz, cfg.beta, cfg.d_cutoff_hz)
                if cfg.filter and source.estimated else None)
    rate_hz = source.rate_hz
    limiter = RateLimiter(rate_hz, clock) if rate_hz is not None else None
    timer = CycleTimer(1.0 / rate_hz if rate_hz is not None else _NOMINAL_PERIOD_S)
    summary = CaptureSummary(lost_segments={s: 0 for s in gate.segments})
    key = keys.human_pose(cfg.name)
    pose_pub: Publisher[HumanPose] | None = None
    stats_pub: Publisher[NodeStats] | None = None
    token = None
    stats: StatsReporter | None = None
    t_start = clock.now()
    logger.info("capture %s: %s source -> %s (%s)", cfg.node_name, cfg.source, key,
                f"{rate_hz:g} Hz" if rate_hz is not None else "source rate")
    try:
        pose_pub = Publisher(session, key, HumanPose, sender=cfg.node_name, qos=qos.POSE,
                             clock_ns=clock_ns)
        stats_pub = Publisher(session, keys.node_stats(cfg.node_name), NodeStats,
                              sender=cfg.node_name, qos=qos.STATS, clock_ns=clock_ns)
        token = qos.declare_liveliness(session, keys, cfg.node_name)
        t_start = clock.now()
        stats = StatsReporter(stats_pub, cfg.stats_period_s, t_start)
        tracking = _TrackingLog(cfg.node_name, gate.min_confidence)
        while not stop.is_set():
            if cfg.max_frames and summary.frames >= cfg.max_frames:
                logger.info("capture %s: reached max_frames %d", cfg.node_name, cfg.max_frames)
                break
            timer.begin()
            with timer.section("read"):
                sample = source.read()
            if sample is None:
                timer.end()
                if not stop.is_set():
                    logger.info("capture %s: source ended", cfg.node_name)
                break
            summary.frames += 1
            with timer.section("gate"):
                lost = gate.lost_segments(sample.confidence) if sample.detected else None
                valid = lost == ()
                tracking.update(lost, clock.now())
                if lost is None:
                    summary.no_person += 1
                else:
                    for s in lost:
                        summary.lost_segments[s] += 1
            with timer.section("filter"):
                keypoints = sample.keypoints
                if one_euro is not None:
                    if valid:
                        keypoints = one_euro(sample.t, keypoints)
                    else:
                        one_euro.reset()
            with timer.section("publish"):
                pose_pub.put(HumanPose(source=cfg.name, keypoints=keypoints,
                                       confidence=sample.confidence, valid=valid,
                                       frame="world"))
                summary.published += 1
                if not valid:
                    summary.invalid += 1
            timer.end()
            now = clock.now()
            if stats.due(now):
                _report(stats, now, summary, timer, limiter)
            if limiter is not None:
                limiter.sleep()
    finally:
        end = clock.now()
        summary.elapsed_s = max(end - t_start, 0.0)
        summary.overruns = limiter.overruns if limiter is not None else timer.overruns
        try:
            if stats is not None:
                _report(stats, end, summary, timer, limiter, final=True)
        except Exception:  # the run's own error (if any) matters more than the last stats
            logger.exception("capture %s: cannot publish the final NodeStats", cfg.node_name)
        if token is not None:
            token.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub
        for pub in (pose_pub, stats_pub):
            if pub is not None:
                pub.close()
        source.close()
        logger.info("capture %s summary: %s", cfg.node_name, summary.line())
    return summary


class _TrackingLog:
    """Logs when tracking is lost or regained, at most once per ``hold_off_s`` [s].

    A pose flickering around the threshold would otherwise log every frame: changes within the
    hold-off are counted, and the state at its end is logged (if it differs from the last one
    logged) with that count.
    """

    def __init__(self, node: str, min_confidence: float, hold_off_s: float = 1.0) -> None:
        self.node = node
        self.min_confidence = min_confidence
        self.hold_off_s = hold_off_s
        self._valid: bool | None = None          # this frame's state
        self._logged: bool | None = None         # the state last logged
        self._logged_at = -math.inf
        self._changes = 0                        # state changes since the last line

    def update(self, lost: tuple[str, ...] | None, now: float) -> None:
        """Note this frame's state (``None``: nobody found; ``()``: every segment tracked)."""
        valid = lost == ()
        if valid != self._valid:
            self._valid = valid
            self._changes += 1
        if valid == self._logged or now - self._logged_at < self.hold_off_s:
            return
        extra = (f" ({self._changes - 1} more changes since the last report)"
                 if self._changes > 1 else "")
        self._logged, self._logged_at, self._changes = valid, now, 0
        if lost is None:
            logger.info("capture %s: tracking lost: no person in view%s", self.node, extra)
        elif lost:
            logger.info("capture %s: tracking lost: segment(s) %s below confidence %.2f%s",
                        self.node, ", ".join(lost), self.min_confidence, extra)
        else:
            logger.info("capture %s: tracking%s", self.node, extra)


def _report(stats: StatsReporter, now: float, summary: CaptureSummary, timer: CycleTimer,
            limiter: RateLimiter | None, *, final: bool = False) -> None:
    """The node's NodeStats: poses published per second, frames read, its counters."""
    stats.publish(now, summary.frames, counted=summary.published,
                  overruns=limiter.overruns if limiter is not None else timer.overruns,
                  timer=timer, counters=summary.counters(), final=final)
