"""``xcontrol retarget``: a motion file to a robot's joint trajectory (.npz).

    xcontrol retarget --motion clip.bvh --target tiago_dual --out tiago.npz
    xcontrol retarget --motion kinova.npz --source kinova_gen3 --target tiago_dual --out t.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from xcontrol.retarget import METHODS, ROBOT_PATHS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("retarget", help="retarget a human motion or robot trajectory to a robot")
    p.add_argument("--motion", required=True, type=Path,
                   help="human motion (BVH, HumanML3D .npy, recording .npz) or, with --source "
                        "ROBOT, that robot's joint trajectory (.npz)")
    p.add_argument("--target", required=True, help="target robot")
    p.add_argument("--source", default="human", help="human (default) or a robot name")
    p.add_argument("--method", default="latent", choices=METHODS,
                   help="latent (default), ik (the per-frame IK baseline) or latent+ik (IK "
                        "seeded per frame by the latent model: slower, closer)")
    p.add_argument("--via", choices=ROBOT_PATHS, default=None,
                   help="with --source ROBOT: its path into the latent space, keypoints (its "
                        "FK through E_h; default, as the retarget node mirrors) or embedding "
                        "(its E_r, the paper's)")
    p.add_argument("--checkpoint", type=Path, help="latent checkpoint (default: shipped)")
    p.add_argument("--out", required=True, type=Path, help="output trajectory .npz")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from xcontrol.errors import XControlError
    from xcontrol.human.io import load_motion
    from xcontrol.retarget.ik import IKRetargeter, method_omega
    from xcontrol.retarget.latent import LatentRetargeter, human_motion_features
    from xcontrol.retarget.trajectory import JointTrajectory
    from xcontrol.robots.catalog import load_robot

    if args.out.exists() and not args.force:
        raise XControlError(f"{args.out} already exists; pass --force to overwrite it")
    if args.source == "human" and args.via is not None:
        raise XControlError("--via applies to a robot --source, not to human motion")
    if args.source == "human":
        motion = load_motion(args.motion)
        seeds = None
        if args.method != "ik":
            rt = LatentRetargeter.from_checkpoint(args.checkpoint, require_robots=(args.target,))
            traj = rt.retarget_motion(motion, args.target)
            seeds = traj.q
        if args.method == "latent+consistency":
            from dataclasses import replace

            from xcontrol.retarget.consistency import follow_sequence

            traj = replace(traj, q=follow_sequence(load_robot(args.target), traj.q, motion.fps),
                           method=args.method)
        elif args.method != "latent":
            robot = load_robot(args.target, dtype=torch.float64)
            _, feats = human_motion_features(motion.keypoints, motion.names,
                                             robot.segment_names, motion.source)
            q = IKRetargeter(robot, omega=method_omega(args.method)).solve_sequence(
                feats, seeds=seeds)
            traj = JointTrajectory(robot=args.target, joint_names=robot.joint_names,
                                   t=motion.timestamps, q=q, source=motion.source,
                                   method=args.method)
    else:
        src = JointTrajectory.load(args.motion)
        if src.robot != args.source:
            raise XControlError(f"{args.motion}: trajectory is of robot {src.robot!r}, not "
                                f"--source {args.source!r}")
        if args.method != "latent":
            raise XControlError(f"robot-to-robot retargeting supports --method latent only, "
                                f"not {args.method}")
        rt = LatentRetargeter.from_checkpoint(args.checkpoint,
                                              require_robots=(args.source, args.target))
        traj = rt.retarget_trajectory(src, args.target, via=args.via or "keypoints")
    traj.save(args.out, overwrite=args.force)
    sys.stdout.write(f"wrote {args.out}: {traj.frames} frames of {traj.robot} "
                     f"({len(traj.joint_names)} joints, method {traj.method})\n")
    return 0
