"""Frame and pose sources: video files (real OpenCV), a camera behind a patched
``cv2.VideoCapture``, motion replay (resampling, looping, missing keypoints, mirroring)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from xcontrol.capture.pose_estimator import PoseEstimate
from xcontrol.capture.sources import (
    CAMERA_MAX_FAILED_READS,
    CameraSource,
    CaptureError,
    EstimatedPoseSource,
    MotionSource,
    VideoSource,
    mirror_keypoints,
)
from xcontrol.errors import ConfigError
from xcontrol.human.landmarks import landmarks_to_keypoints
from xcontrol.human.motion import Motion
from xcontrol.representation.skeleton import KEYPOINT_INDEX, KEYPOINTS

_COLOURS_RGB = [(230, 20, 20), (20, 230, 20), (20, 20, 230)]


def _colour_video(path: Path, fps: float = 25.0) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (64, 48))
    assert writer.isOpened()
    for rgb in _COLOURS_RGB:
        writer.write(np.full((48, 64, 3), rgb[::-1], dtype=np.uint8))   # OpenCV writes BGR
    writer.release()
    return path


# -- video -----------------------------------------------------------------------------------


def test_video_frames_are_rgb_and_timestamped_at_the_file_rate(tmp_path: Path) -> None:
    with VideoSource(_colour_video(tmp_path / "c.avi"), realtime=True) as src:
        assert src.fps == pytest.approx(25.0)
        assert src.rate_hz == pytest.approx(25.0)
        frames = [src.read() for _ in range(3)]
        assert src.read() is None                                  # no loop: the end
    for i, (frame, rgb) in enumerate(zip(frames, _COLOURS_RGB, strict=True)):
        assert frame is not None
        assert frame.image.shape == (48, 64, 3) and frame.image.dtype == np.uint8
        np.testing.assert_allclose(frame.image.reshape(-1, 3).mean(axis=0), rgb, atol=8)
        assert frame.t == pytest.approx(i / 25.0)
        assert frame.index == i


def test_looping_video_keeps_time_growing(tmp_path: Path) -> None:
    with VideoSource(_colour_video(tmp_path / "c.avi"), loop=True, realtime=False) as src:
        assert src.rate_hz is None                                 # as fast as possible
        frames = [src.read() for _ in range(7)]
    ts = [f.t for f in frames if f is not None]
    assert len(ts) == 7 and src.loops == 2
    # The first frame of a pass comes one period after the last of the previous pass.
    np.testing.assert_allclose(ts, np.arange(7) / 25.0)
    assert [f.index for f in frames if f is not None] == list(range(7))


def test_missing_or_unreadable_video_is_a_config_error_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "nope.avi"
    with pytest.raises(ConfigError, match=f"video_path: no such file {missing}"):
        VideoSource(missing)
    text = tmp_path / "notes.avi"
    text.write_text("not a video")
    with pytest.raises(ConfigError, match=f"video_path: OpenCV cannot open {text} as a video"):
        VideoSource(text)


# -- camera (cv2.VideoCapture patched) ----------------------------------------------------------


class _FakeCapture:
    """Stands in for cv2.VideoCapture(index): frames numbered in their red channel."""

    instances: list[_FakeCapture] = []
    opens = True
    fail_after: int | None = None

    def __init__(self, index: int) -> None:
        self.index = index
        self.sets: list[tuple[int, float]] = []
        self.reads = 0
        self.released = False
        self.period_s = 0.002
        type(self).instances.append(self)

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return self.opens

    def set(self, prop: int, value: float) -> bool:
        self.sets.append((prop, value))
        return True

    def get(self, prop: int) -> float:
        return 30.0 if prop == cv2.CAP_PROP_FPS else 0.0

    def read(self) -> tuple[bool, np.ndarray | None]:
        time.sleep(self.period_s)
        self.reads += 1
        if self.fail_after is not None and self.reads > self.fail_after:
            return False, None
        img = np.zeros((4, 4, 3), dtype=np.uint8)
        img[..., 2] = min(self.reads, 255)                          # BGR: red is channel 2
        return True, img

    def release(self) -> None:
        self.released = True


@pytest.fixture
def fake_capture(monkeypatch: pytest.MonkeyPatch) -> type[_FakeCapture]:
    class Fake(_FakeCapture):
        instances: list[_FakeCapture] = []
        opens = True
        fail_after = None

    monkeypatch.setattr(cv2, "VideoCapture", Fake)
    return Fake


def test_camera_delivers_the_newest_frame_and_skips_stale_ones(
        fake_capture: type[_FakeCapture]) -> None:
    ticks = iter(range(10_000))
    with CameraSource(3, now=lambda: float(next(ticks))) as cam:
        (cap,) = fake_capture.instances
        assert cap.index == 3
        assert (cv2.CAP_PROP_BUFFERSIZE, 1) in cap.sets           # driver buffer of one
        assert cam.rate_hz is None and cam.fps == 30.0
        first = cam.read()
        time.sleep(0.05)                                            # a slow consumer
        second = cam.read()
        assert first is not None and second is not None
        assert first.index == 0 and second.index == 1
        # The frame after a slow step is the newest grabbed, not the next in line.
        assert int(second.image[0, 0, 0]) - int(first.image[0, 0, 0]) > 5
        assert second.t > first.t
        assert cam.skipped > 5
    assert cap.released


def test_camera_read_returns_none_once_stopped(fake_capture: type[_FakeCapture]) -> None:
    stop = threading.Event()
    with CameraSource(0, stop=stop) as cam:
        fake_capture.instances[0].period_s = 0.5                   # no frame for a while
        time.sleep(0.02)
        cam.read()                                                  # take whatever was there
        stop.set()
        t0 = time.monotonic()
        assert cam.read() is None
        assert time.monotonic() - t0 < 0.2


def test_camera_that_cannot_open_names_the_index(fake_capture: type[_FakeCapture]) -> None:
    fake_capture.opens = False
    with pytest.raises(ConfigError, match="camera_index: cannot open camera 7"):
        CameraSource(7)
    assert fake_capture.instances[0].released


def test_unplugged_camera_is_a_capture_error(fake_capture: type[_FakeCapture]) -> None:
    fake_capture.fail_after = 2
    with CameraSource(1, timeout_s=5.0) as cam:
        fake_capture.instances[0].period_s = 0.0005
        with pytest.raises(CaptureError, match=f"{CAMERA_MAX_FAILED_READS} consecutive reads"):
            for _ in range(10):
                cam.read()


# -- estimated poses -------------------------------------------------------------------------


class _ScriptedEstimator:
    """Finds a person in every other frame; the keypoints carry the frame's mean red value."""

    def __init__(self) -> None:
        self.closed = False
        self.calls = 0

    def estimate(self, image: np.ndarray) -> PoseEstimate | None:
        self.calls += 1
        if self.calls % 2 == 0:
            return None
        kp = np.full((14, 3), float(image[..., 0].mean()))
        return PoseEstimate(np.zeros((33, 3)), np.zeros((33, 3)), np.ones(33), kp,
                            np.full(14, 0.9))

    def close(self) -> None:
        self.closed = True


def test_estimated_source_marks_frames_without_a_person(tmp_path: Path) -> None:
    est = _ScriptedEstimator()
    src = EstimatedPoseSource(VideoSource(_colour_video(tmp_path / "c.avi"), realtime=False),
                              est)  # type: ignore[arg-type]  # duck-typed estimator
    assert src.rate_hz is None and src.estimated
    samples = [src.read() for _ in range(3)]
    assert src.read() is None
    src.close()
    assert est.closed
    assert [s.detected for s in samples if s is not None] == [True, False, True]
    first, second, third = samples
    assert first is not None and second is not None and third is not None
    # The red frame's estimate, then nobody (zeros), then the blue frame's estimate.
    assert first.keypoints[0, 0] > 200 and third.keypoints[0, 0] < 40
    np.testing.assert_array_equal(first.confidence, np.full(14, 0.9))
    assert (second.keypoints == 0.0).all() and (second.confidence == 0.0).all()
    assert [s.t for s in samples if s is not None] == pytest.approx([0.0, 0.04, 0.08])
    assert not first.keypoints.flags.writeable


# -- motion replay ---------------------------------------------------------------------------


def _motion(frames: int = 5, fps: float = 10.0) -> Motion:
    kp = np.arange(frames * 14 * 3, dtype=np.float64).reshape(frames, 14, 3) / 100.0
    return Motion(kp, KEYPOINTS, fps, "test")


def test_motion_replays_every_frame_at_its_own_rate() -> None:
    m = _motion()
    src = MotionSource(m)
    assert src.rate_hz == 10.0 and not src.estimated
    out = [src.read() for _ in range(5)]
    assert src.read() is None
    for i, s in enumerate(out):
        assert s is not None and s.detected and s.index == i
        assert s.t == pytest.approx(i / 10.0)
        np.testing.assert_array_equal(s.keypoints, m.keypoints[i])
        np.testing.assert_array_equal(s.confidence, np.ones(14))


def test_motion_resampled_and_looped() -> None:
    src = MotionSource(_motion(), rate_hz=20.0, loop=True)
    assert src.rate_hz == 20.0
    out = [src.read() for _ in range(12)]          # 9 frames per pass at 20 Hz over 0.4 s
    ts = [s.t for s in out if s is not None]
    # The first frame of a pass comes one period after the last of the previous pass.
    np.testing.assert_allclose(ts, np.arange(12) / 20.0)
    assert src.loops == 1
    # Halfway between frames 0 and 1 of the original.
    assert out[1] is not None
    np.testing.assert_allclose(out[1].keypoints, 0.5 * (_motion().keypoints[0]
                                                        + _motion().keypoints[1]))
    np.testing.assert_array_equal(out[9].keypoints, out[0].keypoints)  # type: ignore[union-attr]


def test_missing_keypoints_are_zero_with_zero_confidence() -> None:
    names = tuple(k for k in KEYPOINTS if k != "r_wrist")
    kp = np.ones((3, len(names), 3))
    kp[1, names.index("l_elbow")] = np.nan
    src = MotionSource(Motion(kp, names, 30.0, "partial"))
    s0, s1 = src.read(), src.read()
    assert s0 is not None and s1 is not None
    rw, le = KEYPOINT_INDEX["r_wrist"], KEYPOINT_INDEX["l_elbow"]
    assert s0.confidence[rw] == 0.0 and (s0.keypoints[rw] == 0.0).all()
    assert s0.confidence[le] == 1.0 and s1.confidence[le] == 0.0
    assert np.isfinite(s1.keypoints).all()


def test_bad_replay_rate_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="rate_hz must be a finite number > 0, got 0.0"):
        MotionSource(_motion(), rate_hz=0.0)


# -- mirroring -------------------------------------------------------------------------------


def test_mirror_keypoints_matches_the_mediapipe_conversion() -> None:
    rng = np.random.default_rng(0)
    lm = rng.normal(size=(33, 3))
    vis = rng.uniform(size=33)
    kp, conf = landmarks_to_keypoints(lm, vis)
    kp_m, conf_m = landmarks_to_keypoints(lm, vis, mirror=True)
    got_kp, got_conf = mirror_keypoints(kp, conf)
    np.testing.assert_allclose(got_kp, kp_m)
    np.testing.assert_allclose(got_conf, conf_m)
    # Mirroring twice is the identity.
    np.testing.assert_allclose(mirror_keypoints(got_kp, got_conf)[0], kp)


def test_mirrored_motion_swaps_the_arms() -> None:
    m = _motion(2)
    plain, mirrored = MotionSource(m).read(), MotionSource(m, mirror=True).read()
    assert plain is not None and mirrored is not None
    lw, rw = KEYPOINT_INDEX["l_wrist"], KEYPOINT_INDEX["r_wrist"]
    np.testing.assert_allclose(mirrored.keypoints[lw], plain.keypoints[rw] * [1, -1, 1])
    np.testing.assert_allclose(mirrored.keypoints[rw], plain.keypoints[lw] * [1, -1, 1])
