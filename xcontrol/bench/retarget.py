"""``xcontrol bench retarget``: time per frame of the latent model versus the IK baseline.

Latent: one human frame to all target robots at once (the fused inference path the retarget node
uses: E_h, D_X and every D_r, float32, one thread's worth of work), median over many calls.
IK: the per-frame L-BFGS baseline (warm-started from the previous frame) for each target on the
same frames, median per frame per robot, summed over the targets for the ratio.
Consistency: the retarget node's temporal consistency (:mod:`xcontrol.retarget.consistency`)
on the latent outputs of the same motion at 30 Hz, median per frame per robot, summed over the
targets; ``node`` is latent plus consistency, the node's per-frame model work.
Targets: latent <= 1 ms median for four robots; >= 50x faster than IK per frame.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HELP = "time per frame: latent model (all targets at once) versus the IK baseline"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", type=Path, help="latent checkpoint (default: shipped)")
    p.add_argument("--targets", default="tiago_dual,kinova_gen3,g1,jvrc")
    p.add_argument("--motion", type=Path, help="human motion (default: synthetic reaching)")
    p.add_argument("--frames", type=int, default=60, help="frames for the IK baseline")
    p.add_argument("--repeats", type=int, default=2000, help="latent calls to time")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from xcontrol.human.io import load_motion
    from xcontrol.human.synthetic import reaching_motion
    from xcontrol.retarget.ik import IKRetargeter
    from xcontrol.retarget.latent import LatentRetargeter, human_motion_features
    from xcontrol.robots.catalog import load_robot

    torch.set_num_threads(args.threads)
    targets = [t for t in args.targets.split(",") if t]
    rt = LatentRetargeter.from_checkpoint(args.checkpoint, require_robots=tuple(targets))
    motion = load_motion(args.motion) if args.motion else reaching_motion(4, fps=30.0, seed=1)
    flat, _ = human_motion_features(motion.keypoints, motion.names,
                                    ("LA", "RA", "TK", "LL", "RL"), motion.source)
    fused = rt.model.export_inference(targets)
    with torch.inference_mode():
        for i in range(100):
            fused(flat[i % len(flat)][None])
        lat = []
        for i in range(args.repeats):
            x = flat[i % len(flat)][None]
            t0 = time.perf_counter()
            fused(x)
            lat.append(time.perf_counter() - t0)
    latent_ms = float(np.median(lat)) * 1e3
    from xcontrol.retarget.consistency import TargetFollower

    tc_ms = {}
    m_frames = min(len(flat), 300)
    with torch.inference_mode():
        outs = rt.human_to(flat[:m_frames], targets)
    for name in targets:
        robot = load_robot(name)
        follower = TargetFollower(robot, robot.segment_names, np.asarray(robot.limits.velocity))
        times = []
        for row in np.asarray(outs[name], dtype=np.float64):
            t0 = time.perf_counter()
            follower.step(row, 1.0 / 30.0)
            times.append(time.perf_counter() - t0)
        tc_ms[name] = float(np.median(times[1:])) * 1e3
    tc_total = sum(tc_ms.values())
    ik_ms = {}
    n = min(args.frames, motion.frames)
    for name in targets:
        robot = load_robot(name, dtype=torch.float64)
        _, feats = human_motion_features(motion.keypoints[:n], motion.names,
                                         robot.segment_names, motion.source)
        ik = IKRetargeter(robot)
        q = robot.home.copy()
        times = []
        for t in range(n):
            from xcontrol.representation.features import SegmentFeatures

            f_t = {s: SegmentFeatures(quats=f.quats[t:t + 1], dirs=f.dirs[t:t + 1],
                                      ee=None if f.ee is None else f.ee[t:t + 1])
                   for s, f in feats.items() if s in robot.segment_names}
            t0 = time.perf_counter()
            q = ik.solve_frame(f_t, q, ik.iters_first if t == 0 else ik.iters)
            times.append(time.perf_counter() - t0)
        ik_ms[name] = float(np.median(times[1:])) * 1e3
    ik_total = sum(ik_ms.values())
    out = {"benchmark": "retarget", "targets": targets, "threads": args.threads,
           "latent_ms_per_frame_all_targets_p50": round(latent_ms, 4),
           "latent_ms_p99": round(float(np.percentile(lat, 99)) * 1e3, 4),
           "consistency_ms_per_frame_p50": {k: round(v, 3) for k, v in tc_ms.items()},
           "consistency_ms_per_frame_all_targets": round(tc_total, 3),
           "node_ms_per_frame_all_targets": round(latent_ms + tc_total, 3),
           "ik_ms_per_frame_p50": {k: round(v, 3) for k, v in ik_ms.items()},
           "ik_ms_per_frame_all_targets": round(ik_total, 3),
           "speedup": round(ik_total / latent_ms, 1), "ik_frames": n,
           "motion": motion.source}
    if args.json:
        sys.stdout.write(json.dumps(out, indent=2) + "\n")
    else:
        sys.stdout.write(
            f"latent: {latent_ms:.3f} ms/frame for {len(targets)} robots (p50, "
            f"{args.threads} thread(s)); temporal consistency: {tc_total:.2f} ms/frame "
            f"({', '.join(f'{k} {v:.2f}' for k, v in tc_ms.items())}); node (both): "
            f"{latent_ms + tc_total:.2f} ms/frame; IK baseline: {ik_total:.1f} ms/frame "
            f"({', '.join(f'{k} {v:.1f}' for k, v in ik_ms.items())}); "
            f"latent is {out['speedup']}x faster\n")
    return 0
