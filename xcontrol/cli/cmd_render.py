"""``xcontrol render``: the human and its retargeted robots side by side (GIF or PNG).

    xcontrol render --motion clip.bvh --targets tiago_dual,g1 --out clip.gif
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="draw a motion and its retargeted robots (GIF or PNG)")
    p.add_argument("--motion", required=True, type=Path, help="human motion file")
    p.add_argument("--targets", default="", help="comma-separated robots to retarget to")
    p.add_argument("--trajectory", nargs="*", type=Path, default=[],
                   help="joint trajectories (.npz) to draw instead of / besides retargeting")
    p.add_argument("--checkpoint", type=Path, help="latent checkpoint (default: shipped)")
    p.add_argument("--out", required=True, type=Path, help="output .gif or .png")
    p.add_argument("--fps", type=float, default=10.0, help="frame rate of the drawing [Hz]")
    p.add_argument("--max-frames", type=int, default=120, help="cap on drawn frames")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from xcontrol.errors import XControlError
    from xcontrol.human.io import load_motion
    from xcontrol.render import human_and_robots, render
    from xcontrol.retarget.latent import LatentRetargeter
    from xcontrol.retarget.trajectory import JointTrajectory
    from xcontrol.robots.catalog import load_robot

    motion = load_motion(args.motion)
    step = max(1, round(motion.fps / args.fps))
    idx = np.arange(0, motion.frames, step)[: args.max_frames]
    targets = [t for t in args.targets.split(",") if t]
    trajs: dict[str, np.ndarray] = {}
    if targets:
        rt = LatentRetargeter.from_checkpoint(args.checkpoint, require_robots=tuple(targets))
        for t in targets:
            trajs[t] = rt.retarget_motion(motion, t).q[idx]
    for path in args.trajectory:
        traj = JointTrajectory.load(path)
        if traj.frames != motion.frames:
            raise XControlError(f"{path}: {traj.frames} frames, the motion has {motion.frames}")
        trajs[f"{traj.robot} ({path.name})"] = traj.q[idx]
    robots = {name: load_robot(name.split(" ")[0]) for name in trajs}
    frames = human_and_robots(motion.keypoints[idx], motion.names, robots, trajs)
    render(frames, ["human"] + list(trajs), args.out, fps=args.fps, overwrite=args.force)
    sys.stdout.write(f"wrote {args.out} ({len(idx)} frames, {1 + len(trajs)} panels)\n")
    return 0
