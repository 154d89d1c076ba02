"""``xcontrol edit``: compose a robot motion from segments of several source motions through the
latent space (paper Figs. 9 and 10).

    xcontrol edit --target g1 --segment RA=tiago.npz --segment TK=walk.bvh --out g1_edit.npz
    xcontrol edit --target tiago_dual --segment LA=wave.bvh --base point.bvh --length pad \
        --out t.npz

Sources are human motion files or robot joint trajectories (.npz); segments not named come from
``--base`` (default: the first ``--segment`` file). ``--length shortest`` (default) cuts every
source to the shortest one, ``pad`` holds the last frame of shorter ones. ``xcontrol render
--trajectory OUT.npz`` draws the result.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("edit", help="compose a motion from segments of several sources")
    p.add_argument("--target", required=True, help="target robot")
    p.add_argument("--segment", required=True, action="append", default=[],
                   metavar="SEG=FILE",
                   help="take segment SEG (LA, RA, TK, LL, RL) from FILE; repeat")
    p.add_argument("--base", type=Path, help="source of the other segments (default: first)")
    p.add_argument("--length", default="shortest", choices=("shortest", "pad"),
                   help="combine sources of different lengths (default: shortest)")
    p.add_argument("--fps", type=float, help="output frame rate [Hz] (default: the base's)")
    p.add_argument("--checkpoint", type=Path, help="latent checkpoint (default: shipped)")
    p.add_argument("--out", required=True, type=Path, help="output trajectory .npz")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from xcontrol.errors import XControlError
    from xcontrol.model.checkpoint import load_checkpoint
    from xcontrol.policy.edit import edit_files, parse_segment_specs
    from xcontrol.retarget.latent import default_checkpoint

    if args.out.exists() and not args.force:
        raise XControlError(f"{args.out} already exists; pass --force to overwrite it")
    segments = parse_segment_specs(args.segment)
    latent, _ = load_checkpoint(args.checkpoint or default_checkpoint(), kind="latent",
                                require_robots=(args.target,))
    traj = edit_files(latent, args.target, segments, args.base, length=args.length,
                      fps=args.fps)
    traj.save(args.out, overwrite=args.force)
    sys.stdout.write(f"wrote {args.out}: {traj.frames} frames of {traj.robot} "
                     f"({traj.source})\n")
    return 0
