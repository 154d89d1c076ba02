"""``xcontrol bench capture``: MediaPipe Pose frames per second and per-frame latency.

Runs the capture node's per-frame path without the bus, as fast as possible: read and decode a
video frame (:class:`~xcontrol.capture.sources.VideoSource`), MediaPipe Pose
(:class:`~xcontrol.capture.pose_estimator.PoseEstimator`, tracking mode), keypoint conversion,
confidence gating and the One-Euro filter. A frame's latency is the time from asking for the
frame to its filtered keypoints; frames per second is frames over the total time. The first
frame (graph start-up and a full person detection) is reported separately and left out of the
statistics.

Without ``--video``, the video is made from a real photograph: scikit-image's astronaut
(``skimage.data.astronaut()``, a person facing the camera, upper body) on a 640x480 canvas,
sliding sideways by up to 40 px so the tracker has to follow it, written as MJPG to a temporary
folder (:func:`photo_video`). The runtime issue targets >= 25 fps end to end with MediaPipe in
the loop.

Example: ``xcontrol bench capture --json``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HELP = "capture: MediaPipe Pose fps and per-frame latency p50/p99 on a video of a photograph"

#: Frame rate and size of the generated video.
VIDEO_FPS = 30.0
VIDEO_SIZE = (640, 480)
#: Largest sideways shift of the photograph in the generated video [px].
SHIFT_PX = 40
#: The fps the runtime issue asks for with MediaPipe in the loop.
TARGET_FPS = 25.0


def _frames_arg(text: str) -> int:
    value = int(text)
    if value < 10:
        raise argparse.ArgumentTypeError(f"must be >= 10, got {value}")
    return value


def _complexity_arg(text: str) -> int:
    value = int(text)
    if value not in (0, 1, 2):
        raise argparse.ArgumentTypeError(f"must be 0 (lite), 1 (full) or 2 (heavy), got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--video", type=Path, default=None,
                        help="video file to run on (default: one made from the astronaut photo)")
    parser.add_argument("--complexity", type=_complexity_arg, default=1,
                        help="MediaPipe Pose model_complexity (default 1; only shipped models "
                             "run, nothing is downloaded)")
    parser.add_argument("--frames", type=_frames_arg, default=150,
                        help="frames to process (default 150; a shorter video loops)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def photo_video(path: str | os.PathLike[str], image: Any, frames: int, *,
                fps: float = VIDEO_FPS, size: tuple[int, int] = VIDEO_SIZE,
                shift_px: int = SHIFT_PX) -> Path:
    """Write a video of a photograph sliding sideways on a grey canvas (MJPG in ``.avi``).

    The photograph is scaled to the canvas height and centred; frame ``i`` shifts it by
    ``shift_px * sin(2 pi i / 60)`` pixels (a 2 s sway at 30 fps). With ``shift_px=0`` every
    frame is the same image.

    Args:
        path: The ``.avi`` file to write.
        image: RGB photograph, shape (H, W, 3), uint8.
        frames: Number of frames (>= 1).
        fps: Frame rate written into the file [1/s].
        size: Canvas ``(width, height)`` [px].
        shift_px: Largest sideways shift [px].

    Returns:
        The path written.

    Raises:
        ValueError: A bad image, frame count or size, or OpenCV cannot write the file.
    """
    import cv2
    import numpy as np

    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"photo_video: image of shape {img.shape} and dtype {img.dtype}, "
                         "expected (H, W, 3) uint8 RGB")
    if frames < 1:
        raise ValueError(f"photo_video: frames must be >= 1, got {frames}")
    width, height = size
    scale = height / img.shape[0]
    photo_w = round(img.shape[1] * scale)
    if photo_w + 2 * abs(shift_px) > width:
        raise ValueError(f"photo_video: a {photo_w} px wide photo shifted by {shift_px} px does "
                         f"not fit a {width} px canvas")
    photo = cv2.resize(cv2.cvtColor(img, cv2.COLOR_RGB2BGR), (photo_w, height),
                       interpolation=cv2.INTER_AREA)
    out = Path(path)
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"MJPG"), float(fps),
                             (width, height))
    if not writer.isOpened():
        raise ValueError(f"photo_video: OpenCV cannot write MJPG video {out}")
    try:
        left0 = (width - photo_w) // 2
        for i in range(frames):
            canvas = np.full((height, width, 3), 128, dtype=np.uint8)
            left = left0 + round(shift_px * math.sin(2.0 * math.pi * i / 60.0))
            canvas[:, left:left + photo_w] = photo
            writer.write(canvas)
    finally:
        writer.release()
    return out


def measure(video: Path, frames: int, complexity: int) -> dict[str, Any]:
    """Run the per-frame capture path on ``video`` for ``frames`` frames (looping if shorter).

    Returns:
        The figures (see :func:`run`'s JSON).
    """
    import numpy as np

    from xcontrol.capture.filters import OneEuroFilter, SegmentGate
    from xcontrol.capture.pose_estimator import PoseEstimator
    from xcontrol.capture.sources import VideoSource

    gate = SegmentGate(("LA", "RA"), 0.5)
    one_euro = OneEuroFilter()
    latencies: list[float] = []
    detected = 0
    with VideoSource(video, loop=True, realtime=False) as source, \
            PoseEstimator(complexity) as estimator:
        size: tuple[int, int] | None = None
        first_ms = 0.0
        t_begin = time.perf_counter()
        t_first_done = t_begin
        for i in range(frames):
            t0 = time.perf_counter()
            frame = source.read()
            if frame is None:  # pragma: no cover - a looping source never ends
                break
            est = estimator.estimate(frame.image)
            if est is not None:
                detected += 1
                if gate.is_valid(est.confidence):
                    one_euro(frame.t, est.keypoints)
                else:
                    one_euro.reset()
            else:
                one_euro.reset()
            t1 = time.perf_counter()
            if i == 0:
                size = frame.image.shape[1], frame.image.shape[0]
                first_ms = (t1 - t0) * 1e3
                t_first_done = t1
            else:
                latencies.append(t1 - t0)
        t_end = time.perf_counter()
    lat = np.array(latencies) * 1e3
    timed = len(latencies)
    fps = timed / (t_end - t_first_done) if t_end > t_first_done else 0.0
    return {
        "benchmark": "capture",
        "video": str(video),
        "frame_size": list(size) if size else None,
        "model_complexity": complexity,
        "frames": timed + 1,
        "person_detected": detected,
        "fps": round(fps, 2),
        "latency_ms_p50": round(float(np.percentile(lat, 50)), 2),
        "latency_ms_p99": round(float(np.percentile(lat, 99)), 2),
        "latency_ms_max": round(float(lat.max()), 2),
        "first_frame_ms": round(first_ms, 1),
        "target_fps": TARGET_FPS,
        "meets_target": fps >= TARGET_FPS,
        "cpu_count": os.cpu_count(),
    }


def run(args: argparse.Namespace) -> int:
    from xcontrol.capture.pose_estimator import check_model_available
    from xcontrol.errors import XControlError

    try:
        check_model_available(args.complexity)
    except XControlError as e:
        sys.stderr.write(f"xcontrol bench capture: {e}\n")
        return 2
    with tempfile.TemporaryDirectory(prefix="xcontrol-bench-capture-") as tmp:
        video = args.video
        if video is None:
            try:
                from skimage import data
            except ImportError:
                sys.stderr.write("xcontrol bench capture: the astronaut photo needs "
                                 "scikit-image (pip install 'xcontrol[test]'), or pass --video\n")
                return 2
            video = photo_video(Path(tmp) / "astronaut.avi", data.astronaut(),
                                round(2 * VIDEO_FPS))
        elif not Path(video).is_file():
            sys.stderr.write(f"xcontrol bench capture: --video: no such file {video}\n")
            return 2
        try:
            out = measure(Path(video), args.frames, args.complexity)
        except XControlError as e:
            sys.stderr.write(f"xcontrol bench capture: {e}\n")
            return 2
    if args.json:
        sys.stdout.write(json.dumps(out, indent=2) + "\n")
        return 0
    size = "x".join(map(str, out["frame_size"] or ("?", "?")))
    verdict = "meets" if out["meets_target"] else "misses"
    sys.stdout.write(
        f"MediaPipe Pose (model_complexity {out['model_complexity']}) on {size} frames of "
        f"{out['video']}\n"
        f"  {out['fps']:.1f} fps ({verdict} the {TARGET_FPS:g} fps target), latency p50 "
        f"{out['latency_ms_p50']:.1f} ms, p99 {out['latency_ms_p99']:.1f} ms, max "
        f"{out['latency_ms_max']:.1f} ms\n"
        f"  {out['frames']} frames ({out['person_detected']} with a person), first frame "
        f"{out['first_frame_ms']:.0f} ms, {out['cpu_count']} CPUs\n")
    return 0
