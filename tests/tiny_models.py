"""Tiny trained models shared by the policy, goal, node and runtime tests.

:func:`tiny_models` trains a tiny latent space and a tiny policy in it once per test session and
caches them in pytest's session temp folder.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import torch

from xcontrol.model.checkpoint import load_checkpoint
from xcontrol.training.config import BatchConfig, EvalConfig, LossConfig, ModelConfig, TrainConfig
from xcontrol.training.latent import train_latent
from xcontrol.training.policy import (
    PolicyDataConfig,
    PolicyEvalConfig,
    PolicyModelConfig,
    PolicyTrainConfig,
    train_policy,
)
from xcontrol.training.progress import Progress

#: The tiny policy config every policy test uses (about 4 s on one core).
TINY_POLICY = PolicyTrainConfig(
    steps=300, batch=256, model=PolicyModelConfig(hidden=64, layers=3),
    data=PolicyDataConfig(synthetic_sequences=300, chunk=100, duration_s=(1.0, 2.0)),
    eval=PolicyEvalConfig(every=150, sequences=50))


def _quiet(total: int) -> Progress:
    return Progress(total, stream=io.StringIO())


@dataclass(frozen=True)
class TinyModels:
    latent: Path
    policy: Path
    meta: dict


def tiny_models(root: Path) -> TinyModels:
    """A tiny latent space (tiago_dual, kinova_gen3) and a tiny policy in it, trained once per
    session under ``root`` (pytest's session base temp)."""
    folder = root / "xcontrol_tiny_policy"
    latent, policy = folder / "latent.pt", folder / "policy.pt"
    if not policy.exists():
        folder.mkdir(parents=True, exist_ok=True)
        cfg = TrainConfig(robots=("tiago_dual", "kinova_gen3"), steps=80, checkpoint_every=80,
                          batch=BatchConfig(human=96, robot=96, triplets=256, temporal=32),
                          model=ModelConfig(hidden=48, layers=3, mask_absent=True),
                          eval=EvalConfig(every=80, poses=64), loss=LossConfig(fk_consistency=1.0))
        torch.manual_seed(0)
        train_latent(cfg, latent, force=True, progress=_quiet(cfg.steps))
        train_policy(TINY_POLICY, latent, policy, force=True, progress=_quiet(TINY_POLICY.steps))
    _, meta = load_checkpoint(policy, kind="policy")
    return TinyModels(latent, policy, meta)
