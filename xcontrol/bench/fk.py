"""``xcontrol bench fk``: batched FK throughput and single-pose FK time per robot.

Batched: pytorch-kinematics over the pruned keypoint chains, float32, no grad, median of
repeated calls at a fixed batch size. Single pose: the numpy real-time path, median per call.
Targets: >= 100,000 poses/s batched for an arm chain; <= 50 us per single pose.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

HELP = "batched FK throughput (poses/s) and single-pose FK time per robot"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", default="", help="comma-separated robots (default: all)")
    p.add_argument("--batch", type=int, default=4096, help="batch size for batched FK")
    p.add_argument("--repeats", type=int, default=30, help="timed batched calls per robot")
    p.add_argument("--single", type=int, default=3000, help="timed single-pose calls per robot")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from xcontrol.robots.catalog import known_robots, load_robot

    torch.set_num_threads(max(1, torch.get_num_threads()))
    names = [n for n in args.robots.split(",") if n] or known_robots()
    results = []
    for name in names:
        model = load_robot(name)
        g = torch.Generator().manual_seed(0)
        q = model.sample(args.batch, g)
        with torch.no_grad():
            for _ in range(3):
                model.keypoints(q)
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                model.keypoints(q)
                times.append(time.perf_counter() - t0)
        batched = args.batch / statistics.median(times)
        qs = model.sample(64, g).double().numpy()
        for i in range(200):
            model.keypoints_single(qs[i % 64])
        single = []
        for i in range(args.single):
            t0 = time.perf_counter()
            model.keypoints_single(qs[i % 64])
            single.append(time.perf_counter() - t0)
        single_sorted = np.sort(single)
        results.append({
            "robot": name, "dof": model.dof, "keypoints": len(model.keypoint_names),
            "batch": args.batch, "batched_poses_per_s": round(batched),
            "single_us_p50": round(float(np.median(single)) * 1e6, 2),
            "single_us_p99": round(float(single_sorted[int(0.99 * (len(single) - 1))]) * 1e6, 2),
        })
    out = {"benchmark": "fk", "torch_threads": torch.get_num_threads(), "results": results}
    if args.json:
        sys.stdout.write(json.dumps(out, indent=2) + "\n")
        return 0
    lines = [f"FK benchmark (batch {args.batch}, float32, {out['torch_threads']} torch threads)",
             f"{'robot':<14} {'dof':>4} {'kp':>3} {'batched poses/s':>16} "
             f"{'single p50 us':>14} {'single p99 us':>14}"]
    for r in results:
        lines.append(f"{r['robot']:<14} {r['dof']:>4} {r['keypoints']:>3} "
                     f"{r['batched_poses_per_s']:>16,} {r['single_us_p50']:>14.1f} "
                     f"{r['single_us_p99']:>14.1f}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0
