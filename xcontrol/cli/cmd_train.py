"""``xcontrol train`` and ``xcontrol add-robot``: build and extend the latent space.

    xcontrol train --config configs/train/default.yaml --out runs/latent.pt
    xcontrol add-robot --checkpoint runs/latent.pt --robot talos --out runs/latent_talos.pt
    xcontrol add-robot --checkpoint runs/latent_talos.pt --robot talos --replace --out ...
    xcontrol add-robot --checkpoint runs/latent_talos.pt --robot tiago_dual --fine-tune --out ...
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the unified latent space (stage 1)")
    p.add_argument("--config", required=True, type=Path, help="training config YAML")
    p.add_argument("--out", required=True, type=Path, help="checkpoint to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing checkpoint")
    p.add_argument("--resume", action="store_true", help="continue the run of --out")
    p.add_argument("--steps", type=int, help="override the config's steps")
    p.set_defaults(func=run_train)

    a = sub.add_parser("add-robot", help="add a robot by training only its embedding layers")
    a.add_argument("--checkpoint", type=Path, help="trained latent checkpoint (default: shipped)")
    a.add_argument("--robot", required=True, help="robot to add (catalog name or profile YAML)")
    a.add_argument("--out", required=True, type=Path, help="new checkpoint to write")
    a.add_argument("--config", type=Path, help="adaptation config YAML (default: built-in)")
    a.add_argument("--steps", type=int, help="override the number of steps")
    a.add_argument("--force", action="store_true", help="overwrite an existing --out")
    a.add_argument("--replace", action="store_true",
                   help="fit the embedding of a robot the checkpoint already has again, from "
                        "scratch (e.g. after its profile changed)")
    a.add_argument("--fine-tune", action="store_true",
                   help="train the embedding a robot of the checkpoint already has further, "
                        "starting from its current weights (the core stays frozen)")
    a.set_defaults(func=run_add_robot)


def run_train(args: argparse.Namespace) -> int:
    from xcontrol.training.config import load_train_config
    from xcontrol.training.latent import train_latent

    cfg = load_train_config(args.config)
    if args.steps is not None:
        cfg = replace(cfg, steps=args.steps)
    meta = train_latent(cfg, args.out, force=args.force, resume=args.resume)
    sys.stdout.write(json.dumps({"checkpoint": str(args.out), "steps": meta["steps"],
                                 "wall_s": meta["wall_s"], "heldout": meta["heldout"]},
                                indent=2) + "\n")
    return 0


def run_add_robot(args: argparse.Namespace) -> int:
    from xcontrol.retarget.latent import default_checkpoint
    from xcontrol.schema import build, load_yaml
    from xcontrol.training.config import AdaptConfig
    from xcontrol.training.latent import add_robot

    cfg = build(AdaptConfig, load_yaml(args.config), f"{args.config}:") if args.config \
        else AdaptConfig()
    if args.steps is not None:
        cfg = replace(cfg, steps=args.steps)
    ck = args.checkpoint or default_checkpoint()
    meta = add_robot(ck, args.robot, args.out, cfg, force=args.force, replace=args.replace,
                     fine_tune=args.fine_tune)
    done = "fine_tuned" if args.fine_tune else "replaced" if args.replace else "added"
    sys.stdout.write(json.dumps({"checkpoint": str(args.out), done: args.robot,
                                 "heldout": meta["heldout"]}, indent=2) + "\n")
    return 0
