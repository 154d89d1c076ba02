"""``xcontrol bench pipeline``: end-to-end latency from a captured frame to the applied command.

Runs the real runtime: a :class:`~xcontrol.runtime.supervisor.Supervisor` starts a retarget node
and a mock driver node (``kinova_gen3`` by default) as separate processes on a private loopback
bus, exactly as ``xcontrol up`` does. This process plays the camera: it reads frames of a video
(by default made from a real photograph, scikit-image's astronaut, sliding sideways, as
``xcontrol bench capture`` does), runs MediaPipe Pose, the confidence gate and the One-Euro
filter (the capture node's per-frame path) and publishes each :class:`HumanPose`. Without
MediaPipe (or with ``--source motion``) the frames are a synthetic human motion replayed at
30 Hz.

Timestamps are all on the one monotonic clock of this machine:

* end to end: from just before the frame is read to the ``t_ns`` of the driver's
  :class:`AppliedCommand` that first applies the resulting target (published in the host tick
  that sends it);
* per bus hop: receive time minus the message's ``t_ns`` (stamped in ``Publisher.put``), for
  every pose (this process -> retarget node), joint target (retarget node -> driver) and applied
  command (driver -> its listeners) of the run. The receiver is a probe process of its own that
  only subscribes and records: a callback in this process would wait for the GIL while
  MediaPipe or the matching computation runs here, and time this process, not the bus. The
  probe still shares the CPU with the whole pipeline;
* retarget and driver: time spent inside each node (target ``t_ns`` minus pose arrival;
  applied ``t_ns`` minus target arrival, which includes waiting for the next host tick).

A target is matched to its frame by value: this process computes the same retargeting (same
checkpoint, same code path, one thread) and pairs outputs within 1e-6 rad; an applied command is
matched by its ``requested`` positions. Frames per second is frames read and sent through the
pipeline over the run (``applied_per_s`` counts only the frames that reached the robot: frames
without a tracked person publish nothing, and the driver may reject or supersede a target).
Targets of the runtime issue on this machine: p50 <= 45 ms and >= 25 fps with MediaPipe in the
loop, each bus hop <= 0.3 ms p50.

Example: ``xcontrol bench pipeline --checkpoint runs/latent_base.pt --json``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HELP = "pipeline: frame -> applied command latency p50/p99, per-hop bus latency, fps"

#: The issue's targets on this machine.
TARGET_E2E_P50_MS = 45.0
TARGET_FPS = 25.0
TARGET_HOP_P50_MS = 0.3
#: Frame rate of the motion replay used without MediaPipe [Hz].
MOTION_FPS = 30.0
#: How long a frame may take to reach the driver before it counts as lost [s].
_MATCH_TIMEOUT_S = 1.0


def _frames_arg(text: str) -> int:
    value = int(text)
    if value < 10:
        raise argparse.ArgumentTypeError(f"must be >= 10, got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--frames", type=_frames_arg, default=150,
                        help="frames to send (default 150)")
    parser.add_argument("--source", choices=("auto", "video", "motion"), default="auto",
                        help="video (MediaPipe in the loop) or motion replay; auto: video when "
                             "MediaPipe is installed")
    parser.add_argument("--video", type=Path, default=None,
                        help="video file (default: one made from the astronaut photograph)")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="latent checkpoint (default: the shipped one)")
    parser.add_argument("--robot", default="kinova_gen3",
                        help="target robot (default kinova_gen3: the right arm, which the "
                             "photograph shows clearly; the left arm holds a helmet)")
    parser.add_argument("--fast", action="store_true",
                        help="read the video as fast as possible instead of at its frame rate")


@dataclass
class _Frame:
    """One frame on its way through the pipeline (times [ns], monotonic)."""

    index: int
    t_frame: int
    t_captured: int
    expected: Any
    pose_t: int | None = None
    pose_rx: int | None = None
    target_t: int | None = None
    target_rx: int | None = None
    positions: Any = None
    applied_t: int | None = None
    applied_rx: int | None = None


def _stats(values: list[float]) -> dict[str, float | None]:
    import numpy as np

    if not values:
        return {"p50": None, "p99": None, "max": None}
    a = np.asarray(values)
    return {"p50": round(float(np.percentile(a, 50)), 3),
            "p99": round(float(np.percentile(a, 99)), 3), "max": round(float(a.max()), 3)}


def _open_frames(args: argparse.Namespace, tmp: Path) -> tuple[str, Any, Any]:
    """``(kind, source, describe)``: a pose source yielding PoseSamples and its description."""
    kind = args.source
    if kind == "auto":
        try:
            from xcontrol.capture.pose_estimator import check_model_available

            check_model_available(1)
            import skimage  # noqa: F401 - the photograph

            kind = "video"
        except Exception:  # noqa: BLE001 - any missing piece means: replay a motion
            kind = "motion"
    if kind == "video":
        from xcontrol.capture.pose_estimator import PoseEstimator
        from xcontrol.capture.sources import EstimatedPoseSource, VideoSource

        video = args.video
        if video is None:
            from skimage import data

            from xcontrol.bench.capture import VIDEO_FPS, photo_video

            video = photo_video(tmp / "astronaut.avi", data.astronaut(), round(2 * VIDEO_FPS))
        frames = VideoSource(video, loop=True, realtime=not args.fast)
        return "video", EstimatedPoseSource(frames, PoseEstimator(1)), str(video)
    from xcontrol.capture.sources import MotionSource
    from xcontrol.human.synthetic import reaching_motion

    motion = reaching_motion(4, MOTION_FPS, 0)
    return "motion", MotionSource(motion, loop=True), f"synthetic reaching at {MOTION_FPS:g} Hz"


#: Message kinds the hop probe records, in the order of ``hop_ms``.
_HOPS = ("pose", "target", "applied")


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Run the pipeline for ``args.frames`` frames; the figures (see the module docstring)."""
    import numpy as np
    import torch

    from xcontrol.bench.bus import hop_probe
    from xcontrol.bus import messages as msgs
    from xcontrol.bus import qos
    from xcontrol.bus.session import Publisher, Subscriber, open_session
    from xcontrol.capture.filters import OneEuroFilter, SegmentGate
    from xcontrol.control.timing import RateLimiter
    from xcontrol.nodes.retarget import RetargetPlan, RetargetSummary
    from xcontrol.retarget.latent import default_checkpoint
    from xcontrol.runtime.config import check_config, node_bus, parse_config
    from xcontrol.runtime.supervisor import Supervisor
    from xcontrol.testing import free_port

    torch.set_num_threads(1)
    ck = Path(args.checkpoint) if args.checkpoint is not None else default_checkpoint()
    robot = args.robot
    raw = {"name": "bench_pipeline", "bus": {"listen": [f"tcp/127.0.0.1:{free_port()}"]},
           "robots": {robot: {"driver": {"type": "mock"}, "host": {"rate_hz": 250}}},
           "nodes": {"retarget": {"type": "retarget", "human": "bench", "targets": [robot],
                                  "checkpoint": str(ck)}},
           "remote": {"sources": ["bench"]}}
    cfg = parse_config(raw, "bench pipeline")
    check_config(cfg, mock=True)
    keys = cfg.keys
    plan = RetargetPlan(cfg.nodes["retarget"].config)
    frames: list[_Frame] = []
    lock = threading.Lock()
    by_seq: dict[int, _Frame] = {}

    def on_pose(m: Any) -> None:
        rx = time.monotonic_ns()
        with lock:
            f = by_seq.get(m.seq)
            if f is not None:
                f.pose_t, f.pose_rx = m.t_ns, rx

    def on_target(m: Any) -> None:
        rx = time.monotonic_ns()
        with lock:
            for f in reversed(frames[-64:]):
                if f.target_t is None and f.expected is not None and np.allclose(
                        f.expected, m.positions, rtol=0.0, atol=1e-6):
                    f.target_t, f.target_rx, f.positions = m.t_ns, rx, np.array(m.positions)
                    return

    def on_applied(m: Any) -> None:
        rx = time.monotonic_ns()
        with lock:
            for f in reversed(frames[-64:]):
                if (f.positions is not None and f.applied_t is None
                        and np.array_equal(f.positions, m.requested)):
                    f.applied_t, f.applied_rx = m.t_ns, rx
                    return

    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    probe_conn, child_conn = ctx.Pipe()
    probe = ctx.Process(target=hop_probe, name="xcontrol-bench-hop-probe", daemon=True,
                        args=(node_bus(cfg.bus), {"pose": keys.human_pose("bench"),
                                                  "target": keys.target(robot),
                                                  "applied": keys.applied(robot)}, child_conn))
    hop_ns: dict[str, list[int]] = {k: [] for k in _HOPS}
    with tempfile.TemporaryDirectory(prefix="xcontrol-bench-pipeline-") as tmp, \
            Supervisor(cfg, mock=True, log_level=40) as sup:
        kind, source, describe = _open_frames(args, Path(tmp))
        probe.start()
        try:
            if not sup.wait_alive(180.0):
                raise RuntimeError(f"the pipeline's nodes did not start: alive "
                                   f"{sorted(sup.alive())} of {list(sup.node_names)}")
            if not probe_conn.poll(60.0) or probe_conn.recv() != "ready":
                raise RuntimeError("the hop probe process did not start")
            with open_session(node_bus(cfg.bus)) as session:
                subs = [Subscriber(session, keys.human_pose("bench"), msgs.HumanPose, on_pose),
                        Subscriber(session, keys.target(robot), msgs.JointTarget, on_target),
                        Subscriber(session, keys.applied(robot), msgs.AppliedCommand,
                                   on_applied)]
                pub = Publisher(session, keys.human_pose("bench"), msgs.HumanPose,
                                sender="bench", qos=qos.POSE)
                if not pub.wait_matched(10.0):
                    raise RuntimeError("the retarget node never subscribed to the poses")
                time.sleep(0.3)
                gate = SegmentGate(plan.need_segments, 0.5)
                one_euro = OneEuroFilter() if kind == "video" else None
                limiter = RateLimiter(MOTION_FPS) if kind == "motion" else None
                dummy = RetargetSummary()
                no_person = 0
                t_start = time.monotonic_ns()
                for i in range(args.frames):
                    t_frame = time.monotonic_ns()
                    sample = source.read()
                    valid = sample is not None and sample.detected and gate.is_valid(
                        sample.confidence)
                    if not valid or sample is None:
                        no_person += 1
                        if one_euro is not None:
                            one_euro.reset()
                        continue
                    kp = sample.keypoints
                    if one_euro is not None:
                        kp = one_euro(sample.t, kp)
                    t_captured = time.monotonic_ns()
                    got = plan.human_frame(np.asarray(kp), np.asarray(sample.confidence), dummy)
                    expected = got.targets[robot] if got is not None else None
                    with lock:
                        f = _Frame(i, t_frame, t_captured, expected)
                        frames.append(f)
                        by_seq[pub.next_seq] = f
                    pub.put(msgs.HumanPose(source="bench", keypoints=kp,
                                           confidence=sample.confidence, valid=True,
                                           frame="world"))
                    if limiter is not None:
                        limiter.sleep()
                deadline = time.monotonic() + _MATCH_TIMEOUT_S
                while time.monotonic() < deadline:
                    with lock:
                        if all(f.applied_t is not None for f in frames[-5:]):
                            break
                    time.sleep(0.01)
                t_end = time.monotonic_ns()
                for s in subs:
                    s.close()
                pub.close()
            probe_conn.send("stop")
            if not probe_conn.poll(30.0):
                raise RuntimeError("the hop probe process did not report")
            hop_ns = probe_conn.recv()
            status = sup.summary().robots.get(robot)
            rejected = dict(status.rejected) if status is not None else {}
        finally:
            source.close()
            probe.join(5.0)
            if probe.is_alive():
                probe.kill()
                probe.join()
    with lock:
        done = [f for f in frames if f.applied_t is not None]
        e2e = [(f.applied_t - f.t_frame) * 1e-6 for f in done]
        capture = [(f.t_captured - f.t_frame) * 1e-6 for f in frames]
        in_bench = {"pose": [(f.pose_rx - f.pose_t) * 1e-6 for f in frames
                             if f.pose_rx is not None],
                    "target": [(f.target_rx - f.target_t) * 1e-6 for f in frames
                               if f.target_rx is not None],
                    "applied": [(f.applied_rx - f.applied_t) * 1e-6 for f in done
                                if f.applied_rx is not None]}
        retarget = [(f.target_t - f.pose_t) * 1e-6 - h for f in frames
                    if f.target_t is not None and f.pose_t is not None
                    for h in [((f.pose_rx - f.pose_t) * 1e-6) if f.pose_rx else 0.0]]
        driver = [(f.applied_t - f.target_t) * 1e-6 - h for f in done
                  if f.target_t is not None and f.target_rx is not None
                  for h in [(f.target_rx - f.target_t) * 1e-6]]
        targeted = sum(1 for f in frames if f.target_t is not None)
    span_s = max((t_end - t_start) * 1e-9, 1e-9)
    fps = args.frames / span_s
    out: dict[str, Any] = {
        "benchmark": "pipeline",
        "source": kind, "input": describe, "robot": robot, "checkpoint": str(ck),
        "frames_read": args.frames, "frames_without_person": no_person,
        "frames_published": len(frames), "frames_targeted": targeted,
        "frames_applied": len(done), "driver_rejected": rejected,
        "seconds": round(span_s, 2), "fps": round(fps, 2),
        "applied_per_s": round(len(done) / span_s, 2),
        "e2e_ms": _stats(e2e), "capture_ms": _stats(capture),
        "retarget_ms": _stats(retarget), "driver_ms": _stats(driver),
        "hop_ms": {k: _stats([v * 1e-6 for v in hop_ns[k]]) for k in _HOPS},
        "hop_messages": {k: len(hop_ns[k]) for k in _HOPS},
        # The same hops as received by this (busy) process, for comparison.
        "hop_in_bench_ms": {k: _stats(in_bench[k]) for k in _HOPS},
        "cpu_count": os.cpu_count(),
    }
    p50 = out["e2e_ms"]["p50"]
    hops = [out["hop_ms"][k]["p50"] for k in _HOPS]
    out["targets"] = {"e2e_p50_ms": TARGET_E2E_P50_MS, "fps": TARGET_FPS,
                      "hop_p50_ms": TARGET_HOP_P50_MS}
    out["meets_targets"] = {
        "e2e_p50": p50 is not None and p50 <= TARGET_E2E_P50_MS,
        "fps": fps >= TARGET_FPS,
        "hop_p50": all(h is not None and h <= TARGET_HOP_P50_MS for h in hops)}
    return out


def run(args: argparse.Namespace) -> int:
    from xcontrol.errors import XControlError

    try:
        out = measure(args)
    except (XControlError, RuntimeError) as e:
        sys.stderr.write(f"xcontrol bench pipeline: {e}\n")
        return 2
    if args.json:
        sys.stdout.write(json.dumps(out, indent=2) + "\n")
        return 0

    def fmt(s: dict[str, Any]) -> str:
        if s["p50"] is None:
            return "n/a"
        return f"p50 {s['p50']:.2f} ms, p99 {s['p99']:.2f} ms"

    ok = out["meets_targets"]
    lines = [
        f"pipeline {out['source']} ({out['input']}) -> retarget -> {out['robot']} mock driver, "
        f"checkpoint {out['checkpoint']}",
        f"  end to end (frame read -> applied command): {fmt(out['e2e_ms'])} "
        f"[target p50 <= {TARGET_E2E_P50_MS:g} ms: {'met' if ok['e2e_p50'] else 'missed'}]",
        f"  {out['fps']:.1f} frames/s through the pipeline [target >= {TARGET_FPS:g}: "
        f"{'met' if ok['fps'] else 'missed'}]; {out['frames_applied']} of "
        f"{out['frames_published']} published frames applied ({out['applied_per_s']:.1f}/s; "
        f"{out['frames_without_person']} frames without a tracked person; driver rejected "
        f"{out['driver_rejected'] or 'none'})",
        f"  capture {fmt(out['capture_ms'])}; retarget {fmt(out['retarget_ms'])}; driver "
        f"{fmt(out['driver_ms'])}",
        f"  bus hops: pose {fmt(out['hop_ms']['pose'])}; target {fmt(out['hop_ms']['target'])}; "
        f"applied {fmt(out['hop_ms']['applied'])} [target p50 <= {TARGET_HOP_P50_MS:g} ms: "
        f"{'met' if ok['hop_p50'] else 'missed'}] (probe process; as received here, busy: "
        + "; ".join(f"{k} {fmt(out['hop_in_bench_ms'][k])}" for k in _HOPS) + ")",
    ]
    sys.stdout.write("\n".join(lines) + "\n")
    return 0 if math.isfinite(out["fps"]) else 1
