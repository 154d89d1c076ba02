"""The capture node over a real Zenoh loopback pair: config validation, replayed motions (exact
messages, pacing on a FakeClock), liveliness and stop, and MediaPipe on a video of a photograph.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import zenoh

from xcontrol.bench.capture import photo_video
from xcontrol.bus.keys import Keys
from xcontrol.bus.messages import HumanPose, NodeStats
from xcontrol.bus.qos import POSE, LivelinessWatcher
from xcontrol.bus.session import Publisher, Subscriber
from xcontrol.capture.pose_estimator import LANDMARK_MODELS, mediapipe_dir
from xcontrol.capture.sources import mirror_keypoints
from xcontrol.control.timing import FakeClock
from xcontrol.errors import ConfigError
from xcontrol.human.motion import Motion
from xcontrol.human.synthetic import reaching_motion
from xcontrol.nodes.capture import CaptureConfig, CaptureSummary, run
from xcontrol.representation.skeleton import KEYPOINT_INDEX as K
from xcontrol.representation.skeleton import KEYPOINTS
from xcontrol.schema import build
from xcontrol.testing import loopback_sessions, wait_until

KEYS = Keys()


class PacedClock(FakeClock):
    """A FakeClock whose sleeps also yield 2 ms of real time.

    On a bare FakeClock a replay publishes hundreds of messages within microseconds; the pose
    QoS drops rather than queues under such a burst (that is its job), which would make exact
    message counts flaky. The node sees fake time either way.
    """

    def sleep(self, seconds: float) -> None:
        super().sleep(seconds)
        time.sleep(0.002)


@pytest.fixture
def sessions() -> Iterator[list[zenoh.Session]]:
    with loopback_sessions(2) as pair:
        yield pair


class Collector:
    """Every HumanPose a source publishes, received on the other session."""

    def __init__(self, node: zenoh.Session, receiver: zenoh.Session, source: str) -> None:
        self.messages: list[HumanPose] = []
        key = KEYS.human_pose(source)
        self._sub = Subscriber(receiver, key, HumanPose, self.messages.append)
        # The subscription must have reached the node's session before the node publishes.
        with Publisher(node, key, HumanPose, sender="probe", qos=POSE) as probe:
            assert probe.wait_matched(2.0)

    def wait(self, n: int) -> list[HumanPose]:
        wait_until(lambda: len(self.messages) >= n, 3.0)
        return self.messages


def _cfg(data: dict[str, object]) -> CaptureConfig:
    return build(CaptureConfig, data, "test.yaml: capture")


# -- config ----------------------------------------------------------------------------------


def test_config_defaults_and_strict_building(tmp_path: Path) -> None:
    cfg = _cfg({"source": "synthetic"})
    assert (cfg.name, cfg.node_name, cfg.segments, cfg.min_confidence) == (
        "operator", "capture", ("LA", "RA"), 0.5)
    assert cfg.model_complexity == 1 and cfg.filter and cfg.max_frames == 0
    assert not cfg.estimated
    video = tmp_path / "v.avi"
    video.write_bytes(b"")
    cfg = _cfg({"source": "video", "video_path": str(video), "segments": ["RA"],
                "mirror": True, "beta": 0})
    assert cfg.video_path == video and cfg.segments == ("RA",) and cfg.estimated


W = "test.yaml: capture: "   # where build() says a __post_init__ error happened
_HEAVY_SHIPPED = (mediapipe_dir() / "modules/pose_landmark" / LANDMARK_MODELS[2]).is_file()


@pytest.mark.parametrize("data, match", [
    ({"source": "webcam"}, "test.yaml: capture.source: 'webcam' is not one of 'camera'"),
    ({"source": "synthetic", "fps": 30}, W + r"unknown key\(s\) '?fps'?"),
    ({}, W + r"missing .*'?source'?"),
    ({"source": "synthetic", "rate_hz": "30"}, "capture.rate_hz: expected a number, got '30'"),
    ({"source": "synthetic", "loop": "yes"}, "capture.loop: expected true or false"),
    ({"source": "video"}, W + "video_path: is required for source video"),
    ({"source": "video", "video_path": "/nonexistent/v.avi"},
     W + "video_path: no such file /nonexistent/v.avi"),
    ({"source": "motion"}, W + "motion_path: is required for source motion"),
    ({"source": "motion", "motion_path": "/nonexistent/walk.bvh"},
     W + "motion_path: no such file /nonexistent/walk.bvh"),
    ({"source": "motion", "motion_path": "walk.txt"},
     W + r"motion_path: walk.txt has an unsupported extension; supported: .bvh"),
    ({"source": "camera", "rate_hz": 30}, W + "rate_hz: is set but source is 'camera'"),
    ({"source": "synthetic", "video_path": "v.avi"},
     W + "video_path: is set but source is 'synthetic'"),
    ({"source": "camera", "model_complexity": 5},
     W + r"model_complexity: 5 is not one of 0 \(lite\), 1 \(full\), 2 \(heavy\)"),
    pytest.param({"source": "camera", "model_complexity": 2},
                 W + r"model_complexity: 2 \(heavy\) needs .*pose_landmark_heavy.tflite",
                 marks=pytest.mark.skipif(_HEAVY_SHIPPED, reason="this install ships heavy")),
    ({"source": "synthetic", "segments": ["LA", "XX"]},
     W + r"segments: unknown segment\(s\) \['XX'\]"),
    ({"source": "synthetic", "segments": ["LA", "LA"]}, W + "segments: .* twice"),
    ({"source": "synthetic", "min_confidence": 1.2},
     W + r"min_confidence: must be a number in \[0, 1\], got 1.2"),
    ({"source": "synthetic", "name": "cam/0"}, W + "name: 'cam/0' is not a valid key"),
    ({"source": "synthetic", "node_name": ""}, W + "node_name: '' is not a valid key"),
    ({"source": "synthetic", "beta": -1}, W + r"beta: must be a finite number >= 0 \[1/m\]"),
    ({"source": "synthetic", "min_cutoff_hz": 0}, W + "min_cutoff_hz: must be a finite"),
    ({"source": "synthetic", "rate_hz": 0}, W + r"rate_hz: must be a finite number > 0 \[Hz\]"),
    ({"source": "synthetic", "max_frames": -1}, W + "max_frames: must be an integer >= 0"),
    ({"source": "synthetic", "synthetic_reaches": 0},
     W + "synthetic_reaches: must be an integer >= 1"),
    ({"source": "camera", "camera_index": -1}, W + "camera_index: must be an integer >= 0"),
])
def test_bad_config_names_the_key(data: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        _cfg(data)


# -- replayed motions ------------------------------------------------------------------------


def test_synthetic_replay_publishes_every_frame_paced_at_rate_hz(
        sessions: list[zenoh.Session]) -> None:
    node, other = sessions
    got = Collector(node, other, "operator")
    clock = PacedClock(100.0)
    cfg = _cfg({"source": "synthetic", "rate_hz": 50.0, "synthetic_reaches": 2, "seed": 3})
    summary = run(cfg, node, threading.Event(), clock=clock)
    expected = reaching_motion(2, 50.0, seed=3).canonical()
    msgs = got.wait(len(expected))
    assert len(msgs) == len(expected) == summary.published == summary.frames
    assert [m.seq for m in msgs] == list(range(len(expected)))
    # Stamped on the injected clock, one period apart.
    np.testing.assert_allclose(np.diff([m.t_ns for m in msgs]), 20_000_000, atol=2)
    assert msgs[0].t_ns == 100_000_000_000
    for m, kp in zip(msgs, expected, strict=True):
        assert m.valid and m.frame == "world" and m.source == "operator"
        assert m.sender == "capture"
        np.testing.assert_array_equal(m.keypoints, kp)           # replays are not filtered
        np.testing.assert_array_equal(m.confidence, np.ones(14))
    assert summary.invalid == 0 and summary.fps == pytest.approx(50.0, rel=0.01)


def test_max_frames_stops_a_looping_source(sessions: list[zenoh.Session]) -> None:
    node, other = sessions
    got = Collector(node, other, "loop")
    cfg = _cfg({"source": "synthetic", "name": "loop", "synthetic_reaches": 1, "loop": True,
                "max_frames": 100, "rate_hz": 20.0})
    summary = run(cfg, node, threading.Event(), clock=PacedClock())
    assert summary.frames == 100 == len(got.wait(100))
    assert len(reaching_motion(1, 20.0, seed=0).canonical()) < 100   # so it did loop


def test_motion_file_with_a_lost_wrist_publishes_invalid_frames(
        sessions: list[zenoh.Session], tmp_path: Path) -> None:
    node, other = sessions
    kp = reaching_motion(1, 30.0, seed=1).canonical()[:10]
    kp[3:5, K["r_wrist"]] = np.nan                                   # occluded in 2 frames
    path = Motion(kp, KEYPOINTS, 30.0, "test").save_npz(tmp_path / "rec.npz")
    got = Collector(node, other, "rec")
    summary = run(_cfg({"source": "motion", "motion_path": str(path), "name": "rec"}), node,
                  threading.Event(), clock=PacedClock())
    msgs = got.wait(10)
    assert [m.valid for m in msgs] == [True] * 3 + [False] * 2 + [True] * 5
    assert msgs[3].confidence[K["r_wrist"]] == 0.0 and np.isfinite(msgs[3].keypoints).all()
    assert (summary.invalid, summary.lost_segments) == (2, {"LA": 0, "RA": 2})
    # A deployment that needs only the left arm is not bothered by the right wrist.
    got.messages.clear()
    summary = run(_cfg({"source": "motion", "motion_path": str(path), "name": "rec",
                        "segments": ["LA"]}), node, threading.Event(), clock=PacedClock())
    assert all(m.valid for m in got.wait(10)) and summary.invalid == 0


def test_mirror_swaps_the_arms_of_a_replay(sessions: list[zenoh.Session]) -> None:
    node, other = sessions
    got = Collector(node, other, "operator")
    cfg = {"source": "synthetic", "synthetic_reaches": 1, "max_frames": 5}
    run(_cfg(cfg), node, threading.Event(), clock=PacedClock())
    plain = list(got.wait(5))
    got.messages.clear()
    run(_cfg({**cfg, "mirror": True}), node, threading.Event(), clock=PacedClock())
    for p, m in zip(plain, got.wait(5), strict=True):
        expected_kp, _ = mirror_keypoints(p.keypoints, p.confidence)
        np.testing.assert_allclose(m.keypoints, expected_kp)


def test_liveliness_stats_and_a_prompt_stop(sessions: list[zenoh.Session]) -> None:
    node, other = sessions
    got = Collector(node, other, "operator")
    stats: list[NodeStats] = []
    stats_sub = Subscriber(other, KEYS.node_stats("cap1"), NodeStats, stats.append)
    stop = threading.Event()
    cfg = _cfg({"source": "synthetic", "node_name": "cap1", "loop": True, "rate_hz": 100.0,
                "synthetic_reaches": 1, "stats_period_s": 0.05})
    summaries: list[CaptureSummary] = []
    with LivelinessWatcher(other, KEYS) as watcher:
        thread = threading.Thread(target=lambda: summaries.append(run(cfg, node, stop)))
        thread.start()
        try:
            assert watcher.wait_until(lambda alive: "cap1" in alive, 3.0)
            assert wait_until(lambda: len(got.messages) >= 20 and len(stats) >= 2, 3.0)
        finally:
            stop.set()
            thread.join(2.0)
        assert not thread.is_alive()
        assert watcher.wait_until(lambda alive: "cap1" not in alive, 2.0)
    (summary,) = summaries
    assert summary.published >= 20 and summary.published == len(got.wait(summary.published))
    # The last NodeStats, sent as the node stops, carries the run's totals.
    assert wait_until(lambda: dict(stats[-1].counters).get("published") == summary.published,
                      2.0)
    last = stats[-1]
    assert last.sender == "cap1" and last.ticks == summary.frames
    assert last.rate_hz == pytest.approx(100.0, rel=0.3)
    assert dict(last.counters)["invalid"] == 0
    stats_sub.close()


# -- MediaPipe on video ----------------------------------------------------------------------


skimage_data = pytest.importorskip("skimage.data", reason="scikit-image is in the test extra")


@pytest.fixture(scope="module")
def astronaut_video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("video")
    return photo_video(folder / "astronaut.avi", skimage_data.astronaut(), 20, fps=20.0)


def _limb(kp: np.ndarray, a: str, b: str) -> float:
    return float(np.linalg.norm(kp[K[a]] - kp[K[b]]))


def test_video_of_a_photograph_runs_through_the_node(sessions: list[zenoh.Session],
                                                     astronaut_video: Path) -> None:
    node, other = sessions
    got = Collector(node, other, "cam")
    # Her hands are at the photo's bottom edge, holding a helmet: MediaPipe sees her right
    # wrist with a visibility of 0.2-0.7 and her left wrist with 0.07-0.9 as the photo sways,
    # so this run needs only the right arm, at a low threshold.
    cfg = _cfg({"source": "video", "video_path": str(astronaut_video), "name": "cam",
                "realtime": False, "segments": ["RA"], "min_confidence": 0.1})
    summary = run(cfg, node, threading.Event())
    msgs = got.wait(20)
    assert len(msgs) == 20 == summary.published and summary.no_person == 0
    assert summary.invalid == 0 and all(m.valid for m in msgs)
    assert [m.seq for m in msgs] == list(range(20))
    lengths: dict[str, list[float]] = {"upper": [], "fore": []}
    for m in msgs:
        kp = m.keypoints
        assert m.frame == "world" and m.source == "cam" and np.isfinite(kp).all()
        assert kp[K["l_shoulder"], 1] > 0.05 > -0.05 > kp[K["r_shoulder"], 1]   # her left: +y
        for side in ("l", "r"):
            lengths["upper"].append(_limb(kp, f"{side}_shoulder", f"{side}_elbow"))
            lengths["fore"].append(_limb(kp, f"{side}_elbow", f"{side}_wrist"))
    # Every frame within a wide band, the typical frame within anthropometric ranges.
    assert 0.15 <= min(lengths["upper"]) and max(lengths["upper"]) <= 0.45
    assert 0.12 <= min(lengths["fore"]) and max(lengths["fore"]) <= 0.40
    assert 0.20 <= float(np.median(lengths["upper"])) <= 0.40
    assert 0.15 <= float(np.median(lengths["fore"])) <= 0.35
    # A threshold her elbows never reach: every frame is invalid, published with the raw
    # estimate and its confidences so that receivers can see why.
    got.messages.clear()
    summary = run(_cfg({"source": "video", "video_path": str(astronaut_video), "name": "cam",
                        "realtime": False, "min_confidence": 0.97}), node, threading.Event())
    msgs = got.wait(20)
    assert len(msgs) == 20 and not any(m.valid for m in msgs)
    assert summary.invalid == 20 == summary.lost_segments["LA"] == summary.lost_segments["RA"]
    assert summary.no_person == 0
    assert all(m.confidence[K["l_elbow"]] < 0.97 and np.abs(m.keypoints).sum() > 0.5
               for m in msgs)


def test_video_without_a_person_publishes_invalid_at_the_file_rate(
        sessions: list[zenoh.Session], tmp_path: Path) -> None:
    node, other = sessions
    path = tmp_path / "blank.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (320, 240))
    for _ in range(5):
        writer.write(np.full((240, 320, 3), 128, dtype=np.uint8))
    writer.release()
    got = Collector(node, other, "operator")
    summary = run(_cfg({"source": "video", "video_path": str(path)}), node, threading.Event(),
                  clock=PacedClock())
    msgs = got.wait(5)
    assert len(msgs) == 5 and summary.no_person == 5 == summary.invalid
    for m in msgs:
        assert not m.valid
        assert (m.keypoints == 0.0).all() and (m.confidence == 0.0).all()
    np.testing.assert_allclose(np.diff([m.t_ns for m in msgs]), 50_000_000, atol=2)  # 20 fps


def test_a_video_removed_after_validation_fails_clearly(sessions: list[zenoh.Session],
                                                        astronaut_video: Path,
                                                        tmp_path: Path) -> None:
    path = tmp_path / "gone.avi"
    path.write_bytes(astronaut_video.read_bytes())
    cfg = _cfg({"source": "video", "video_path": str(path)})
    path.unlink()
    with pytest.raises(ConfigError, match=f"video_path: no such file {path}"):
        run(cfg, sessions[0], threading.Event())


def test_flickering_tracking_is_logged_sparingly_and_the_summary_at_the_end(
        sessions: list[zenoh.Session], tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    node, other = sessions
    kp = reaching_motion(2, 30.0, seed=2).canonical()[:60]
    kp[1::2, K["r_wrist"]] = np.nan                                  # lost every other frame
    path = Motion(kp, KEYPOINTS, 30.0, "flicker").save_npz(tmp_path / "flicker.npz")
    got = Collector(node, other, "operator")
    with caplog.at_level("INFO", logger="xcontrol.nodes.capture"):
        summary = run(_cfg({"source": "motion", "motion_path": str(path)}), node,
                      threading.Event(), clock=PacedClock())
    assert [m.valid for m in got.wait(60)] == [True, False] * 30
    lines = [r.getMessage() for r in caplog.records]
    tracking = [line for line in lines if "tracking" in line]
    # 59 changes over 2 s of fake time: one line when it starts, then one per second at most.
    assert 2 <= len(tracking) <= 3
    assert "segment(s) RA below confidence 0.50" in "\n".join(tracking)
    assert "more changes since the last report" in tracking[-1]
    assert lines[-1] == ("capture capture summary: 60 frames, 60 published (30.0/s), 30 invalid "
                         "(0 without a person; segments lost: RA 30), 0 overruns in 2.00 s")
    assert summary.invalid == 30
