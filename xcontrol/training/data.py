"""Human poses for training: the synthetic generator plus any configured datasets.

Robot poses are never stored: the trainers sample them uniformly in joint space and run FK on the
fly. Human poses come as world keypoints (z up) [m] in :data:`KEYPOINTS` order; pairs ``(a, b)``
are two poses ``dt`` seconds apart along the same motion (for the temporal loss).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from xcontrol.human.motion import Motion
from xcontrol.representation.features import flat_features, human_features
from xcontrol.representation.skeleton import KEYPOINTS, SEGMENTS
from xcontrol.training.config import HumanDataConfig

log = logging.getLogger(__name__)


@dataclass
class HumanBatch:
    """Human training poses.

    Attributes:
        flat: (B, 42) whole-body features (E_h input).
        feats: Per-segment features (for S_k and the metrics).
    """

    flat: torch.Tensor
    feats: dict


def featurize(world_kp: np.ndarray | torch.Tensor, dtype: torch.dtype = torch.float32
              ) -> HumanBatch:
    """Features of (B, 14, 3) world keypoints, cast to ``dtype``."""
    kp = torch.tensor(np.asarray(world_kp, dtype=np.float64))
    feats = human_features(kp)
    for f in feats.values():
        f.quats = f.quats.to(dtype)
        f.dirs = f.dirs.to(dtype)
        if f.ee is not None:
            f.ee = f.ee.to(dtype)
            f.arm_length = f.arm_length.to(dtype)
    return HumanBatch(flat=flat_features(feats), feats=feats)


class HumanData:
    """Samples human poses and pose pairs from the configured sources.

    Args:
        cfg: Which sources, and the share of synthetic poses.
        seed: Seed of the synthetic generator and of frame sampling.
    """

    def __init__(self, cfg: HumanDataConfig, seed: int) -> None:
        from xcontrol.human.synthetic import HumanPoseGenerator

        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        self.generator = HumanPoseGenerator(seed) if cfg.synthetic else None
        self.motions: list[Motion] = self._load_datasets()
        self.sources = (["synthetic"] if cfg.synthetic else []) + \
            [m.source for m in self.motions]

    def _load_datasets(self) -> list[Motion]:
        from xcontrol.human.bvh import load_bvh
        from xcontrol.human.humanml3d import load_humanml3d, load_humanml3d_folder

        motions: list[Motion] = []
        for p in self.cfg.humanml3d:
            motions += load_humanml3d_folder(p) if p.is_dir() else [load_humanml3d(p)]
        for p in self.cfg.bvh:
            motions.append(load_bvh(p))
        full = [m for m in motions if set(m.segments_present()) == set(SEGMENTS)]
        if len(full) < len(motions):
            log.warning("skipping %d motion(s) without all five segments",
                        len(motions) - len(full))
        return full

    def _dataset_pairs(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        lengths = np.array([m.frames - 1 for m in self.motions])
        which = self.rng.choice(len(self.motions), size=n, p=lengths / lengths.sum())
        a = np.empty((n, len(KEYPOINTS), 3))
        b = np.empty_like(a)
        for i, mi in enumerate(which):
            m = self.motions[mi]
            step = max(1, round(self.cfg.pair_dt_s * m.fps))
            t = self.rng.integers(0, max(1, m.frames - step))
            kp = m.canonical()
            a[i], b[i] = kp[t], kp[min(t + step, m.frames - 1)]
        return a, b

    def pairs(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(a, b): two (n, 14, 3) world keypoint arrays ``pair_dt_s`` apart."""
        n_syn = n if not self.motions else (
            int(round(n * self.cfg.synthetic_fraction)) if self.generator else 0)
        parts_a, parts_b = [], []
        if n_syn:
            a, b = self.generator.sample_pose_pairs(n_syn, self.cfg.pair_dt_s)
            parts_a.append(a)
            parts_b.append(b)
        if n - n_syn:
            a, b = self._dataset_pairs(n - n_syn)
            parts_a.append(a)
            parts_b.append(b)
        return np.concatenate(parts_a), np.concatenate(parts_b)

    def poses(self, n: int) -> np.ndarray:
        """(n, 14, 3) world keypoints."""
        if not self.motions:
            return self.generator.sample_poses(n)
        return self.pairs(n)[0]
