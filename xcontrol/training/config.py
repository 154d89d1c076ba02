"""Training configuration (``configs/train/<name>.yaml``), validated before anything runs.

Example::

    xcontrol train --config configs/train/default.yaml --out runs/latent.pt

Every field has a unit or a meaning in its comment; the defaults are the paper's values where the
paper gives one (loss weights, margin, omega, learning rate).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from xcontrol.errors import ConfigError
from xcontrol.schema import build, load_yaml


@dataclass(frozen=True, kw_only=True)
class BatchConfig:
    human: int = 512          # human poses per step
    robot: int = 512          # robot poses per robot per step (sampled uniformly, FK on the fly)
    triplets: int = 2048      # triplets per subspace per step
    temporal: int = 128       # human pose pairs per step for the temporal / FK-consistency losses

    def __post_init__(self) -> None:
        for name in ("human", "robot", "triplets", "temporal"):
            if getattr(self, name) < 1:
                raise ConfigError(f"batch.{name} must be >= 1, got {getattr(self, name)}")


@dataclass(frozen=True, kw_only=True)
class LossConfig:
    margin: float = 0.05            # triplet margin alpha (paper: 0.05)
    omega: float = 1.0              # weight of the EE term in S_k for arms (paper: 1.0)
    contrastive: float = 10.0       # lambda_c
    reconstruction: float = 5.0     # lambda_rec
    latent_consistency: float = 1.0  # lambda_ltc
    temporal: float = 0.1           # lambda_temp
    fk_consistency: float = 0.0     # beyond the paper: S_k(human, FK(decode(E_h(human)))); 0 = off
    fk_omega: float | None = None   # omega of S_k in the FK-consistency loss only; None: omega.
    #                                 Higher trades limb direction for hand position.

    def __post_init__(self) -> None:
        for name in ("margin", "omega", "contrastive", "reconstruction", "latent_consistency",
                     "temporal", "fk_consistency"):
            if getattr(self, name) < 0:
                raise ConfigError(f"loss.{name} must be >= 0, got {getattr(self, name)}")
        if self.fk_omega is not None and not self.fk_omega >= 0:
            raise ConfigError(f"loss.fk_omega must be >= 0 or null, got {self.fk_omega}")

    @property
    def fkc_omega(self) -> float:
        """The omega the FK-consistency loss uses."""
        return self.omega if self.fk_omega is None else self.fk_omega


@dataclass(frozen=True, kw_only=True)
class ModelConfig:
    coupled: bool = False     # one 80-D whole-body space (the paper's ablation) instead of 5x16
    hidden: int = 256         # units per hidden layer of E_h, E_X, D_X
    layers: int = 8           # linear layers per MLP
    embed_layers: int = 1     # layers of each robot embedding E_r / D_r
    mask_absent: bool = False  # decoupled only: a robot's decoder reads zeros in the subspaces
    #                            of segments it lacks (beyond the paper; see model/latent.py)


@dataclass(frozen=True, kw_only=True)
class HumanDataConfig:
    synthetic: bool = True                 # the synthetic human generator (needs no dataset)
    humanml3d: tuple[Path, ...] = ()       # folders or files of HumanML3D new_joints .npy
    bvh: tuple[Path, ...] = ()             # BVH files
    synthetic_fraction: float = 1.0        # share of synthetic poses when datasets are given
    pair_dt_s: float = 0.05                # [s] time between the two poses of a temporal pair

    def __post_init__(self) -> None:
        if not self.synthetic and not self.humanml3d and not self.bvh:
            raise ConfigError("human_data: no source (synthetic is false and no datasets given)")
        if not 0.0 <= self.synthetic_fraction <= 1.0:
            raise ConfigError(f"human_data.synthetic_fraction must be in [0, 1], got "
                              f"{self.synthetic_fraction}")
        if self.pair_dt_s <= 0:
            raise ConfigError(f"human_data.pair_dt_s must be > 0 [s], got {self.pair_dt_s}")


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    every: int = 500          # steps between held-out evaluations
    poses: int = 1024         # held-out synthetic human poses (a seed training never uses)


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    robots: tuple[str, ...]               # robots trained end to end
    steps: int = 20000
    seed: int = 0
    lr: float = 1e-3                      # Adam (paper: 1e-3, constant)
    lr_final: float | None = None         # cosine decay from lr to this at the last step;
    #                                       None: constant lr (paper)
    threads: int = 0                      # torch threads; 0 = all cores
    checkpoint_every: int = 1000          # steps between checkpoint writes
    batch: BatchConfig = field(default_factory=BatchConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    human_data: HumanDataConfig = field(default_factory=HumanDataConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        if not self.robots:
            raise ConfigError("robots: at least one robot is needed")
        if len(set(self.robots)) != len(self.robots):
            raise ConfigError(f"robots: duplicates in {list(self.robots)}")
        _check_schedule(self.steps, self.lr, self.lr_final)


@dataclass(frozen=True, kw_only=True)
class AdaptConfig:
    """``xcontrol add-robot``: train only a new robot's E_r / D_r against a frozen core."""

    steps: int = 3000
    seed: int = 0
    lr: float = 1e-3
    lr_final: float | None = None         # as in TrainConfig
    threads: int = 0
    batch: BatchConfig = field(default_factory=BatchConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    human_data: HumanDataConfig = field(default_factory=HumanDataConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        _check_schedule(self.steps, self.lr, self.lr_final)


def _check_schedule(steps: int, lr: float, lr_final: float | None) -> None:
    if steps < 1 or lr <= 0:
        raise ConfigError("steps must be >= 1 and lr > 0")
    if lr_final is not None and not 0 < lr_final <= lr:
        raise ConfigError(f"lr_final must be in (0, lr = {lr}], got {lr_final}")


def load_train_config(path: str | Path) -> TrainConfig:
    """Read and validate a training config; errors name the file and the key."""
    data = load_yaml(path)
    cfg = build(TrainConfig, data, f"{path}:")
    base = Path(path).parent
    hd = cfg.human_data
    resolved = {
        "humanml3d": tuple(p if p.is_absolute() else (base / p) for p in hd.humanml3d),
        "bvh": tuple(p if p.is_absolute() else (base / p) for p in hd.bvh),
    }
    for key, paths in resolved.items():
        for p in paths:
            if not p.exists():
                raise ConfigError(f"{path}: human_data.{key}: {p} does not exist")
    from dataclasses import replace
    return replace(cfg, human_data=replace(hd, **resolved))
