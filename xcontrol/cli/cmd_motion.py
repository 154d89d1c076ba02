"""``xcontrol motion``: inspect human motion files and write synthetic reaching motions.

Examples::

    xcontrol motion inspect ../shared/data/cmu_mocap/131_01_scaled.bvh
    xcontrol motion inspect recording.npz --json
    xcontrol motion synth --out reach.npz --reaches 10 --fps 30 --seed 0
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from xcontrol.representation.skeleton import SEGMENT_LIMBS

#: (name, keypoint, keypoint) distances that inspect reports: every limb, plus two widths.
_LIMBS = tuple((limb.name, limb.start, limb.end) for limbs in SEGMENT_LIMBS.values()
               for limb in limbs) + (("shoulder_width", "l_shoulder", "r_shoulder"),
                                     ("hip_width", "l_hip", "r_hip"))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("motion", help="inspect motion files (BVH, HumanML3D, .npz) or synthesize")
    cmds = p.add_subparsers(dest="motion_command", metavar="ACTION", required=True)

    ins = cmds.add_parser("inspect", help="frames, fps, duration, segments and limb lengths")
    ins.add_argument("file", help="a .bvh, HumanML3D .npy (new_joints) or xcontrol .npz file")
    ins.add_argument("--json", action="store_true", help="print one JSON object")
    ins.add_argument("--scale", type=float, default=None,
                     help="BVH only: metres per file unit (default: guessed from the height)")
    ins.set_defaults(func=_inspect)

    syn = cmds.add_parser("synth", help="write a synthetic reaching motion (.npz)")
    syn.add_argument("--out", required=True, help="output .npz file")
    syn.add_argument("--reaches", type=int, default=10, help="number of reaches (default 10)")
    syn.add_argument("--fps", type=float, default=30.0, help="frame rate [1/s] (default 30)")
    syn.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    syn.add_argument("--force", action="store_true", help="overwrite an existing file")
    syn.set_defaults(func=_synth)


def summarize(motion: Any) -> dict[str, Any]:
    """The facts ``inspect`` prints about a motion, as a JSON-ready dict.

    Args:
        motion: A :class:`xcontrol.human.motion.Motion`.

    Returns:
        ``frames``, ``fps``, ``duration_s``, ``segments``, ``keypoints``, ``missing_keypoints``,
        ``limb_lengths_m`` (median over frames, for limbs whose keypoints are present) and
        ``source``.
    """
    import numpy as np

    lengths: dict[str, float] = {}
    for name, a, b in _LIMBS:
        if a in motion.names and b in motion.names:
            d = np.linalg.norm(motion.get(a) - motion.get(b), axis=-1)
            if np.isfinite(d).any():
                lengths[name] = round(float(np.nanmedian(d)), 4)
    return {
        "frames": motion.frames,
        "fps": motion.fps,
        "duration_s": round(motion.duration_s, 6),
        "segments": list(motion.segments_present()),
        "keypoints": list(motion.names),
        "missing_keypoints": list(motion.missing_keypoints()),
        "limb_lengths_m": lengths,
        "source": motion.source,
    }


def _inspect(args: argparse.Namespace) -> int:
    from xcontrol.human.io import load_motion

    opts = {} if args.scale is None else {"scale": args.scale}
    info = summarize(load_motion(args.file, **opts))
    if args.json:
        sys.stdout.write(json.dumps(info) + "\n")
        return 0
    lines = [
        f"file:      {args.file}",
        f"source:    {info['source']}",
        f"frames:    {info['frames']}",
        f"fps:       {info['fps']:g}",
        f"duration:  {info['duration_s']:.3f} s",
        f"segments:  {' '.join(info['segments']) or '(none)'}",
        f"missing:   {' '.join(info['missing_keypoints']) or '(none)'}",
        "limbs [m]: " + (", ".join(f"{k} {v:.3f}" for k, v in info["limb_lengths_m"].items())
                         or "(none)"),
    ]
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


def _synth(args: argparse.Namespace) -> int:
    from xcontrol.errors import MotionFormatError
    from xcontrol.human.synthetic import HumanPoseGenerator

    if not args.out.lower().endswith(".npz"):
        raise MotionFormatError(f"--out {args.out}: must end in .npz")
    if os.path.exists(args.out) and not args.force:
        raise MotionFormatError(f"--out {args.out}: file exists; pass --force to overwrite it")
    motion = HumanPoseGenerator(args.seed).reaching_motion(args.reaches, args.fps)
    path = motion.save_npz(args.out, overwrite=args.force)
    sys.stdout.write(f"wrote {path}: {motion.frames} frames at {motion.fps:g} fps "
                     f"({motion.duration_s:.2f} s, {args.reaches} reaches, seed {args.seed})\n")
    return 0
