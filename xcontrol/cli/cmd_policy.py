"""``xcontrol train-policy``: train the goal-conditioned latent policy on human motion (stage 2).

    xcontrol train-policy --checkpoint xcontrol/assets/latent_default.pt \
        --out xcontrol/assets/policy_default.pt
    xcontrol train-policy --checkpoint runs/latent.pt --out runs/policy.pt \
        --config configs/train/policy.yaml --steps 2000 --force
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-policy", help="train the latent goal-reaching policy (c-VAE)")
    p.add_argument("--checkpoint", type=Path, help="latent checkpoint (default: shipped)")
    p.add_argument("--out", required=True, type=Path, help="policy checkpoint to write")
    p.add_argument("--config", type=Path,
                   help="policy training config YAML (default: configs/train/policy.yaml)")
    p.add_argument("--steps", type=int, help="override the config's steps")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.set_defaults(func=run)


def default_config_path() -> Path:
    """The shipped policy training config."""
    from importlib.resources import files

    return Path(str(files("xcontrol.configs"))) / "train" / "policy.yaml"


def run(args: argparse.Namespace) -> int:
    from xcontrol.errors import ConfigError
    from xcontrol.retarget.latent import default_checkpoint
    from xcontrol.training.policy import PolicyTrainConfig, load_policy_config, train_policy

    path = args.config or default_config_path()
    cfg = load_policy_config(path) if (args.config or path.is_file()) else PolicyTrainConfig()
    if args.steps is not None:
        if args.steps < 1:
            raise ConfigError(f"--steps must be >= 1, got {args.steps}")
        cfg = replace(cfg, steps=args.steps)
    ck = args.checkpoint or default_checkpoint()
    meta = train_policy(cfg, ck, args.out, force=args.force)
    sys.stdout.write(json.dumps({"policy": str(args.out), "latent_checkpoint": str(ck),
                                 "steps": meta["steps"], "wall_s": meta["wall_s"],
                                 "arms": meta["arms"], "heldout": meta["heldout"]},
                                indent=2) + "\n")
    return 0
