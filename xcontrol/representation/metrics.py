"""The paper's retargeting and control metrics, defined once.

They compare two feature sets (see :mod:`xcontrol.representation.features`) of the same length,
so they apply to any source and any target embodiment. Each takes ``dict[segment,
SegmentFeatures]`` for source and target and averages over frames and over the segments both
have.

* **RS** (Eq. 1): mean over limbs and frames of ``1 - <q_A, q_B>^2`` [unitless, 0 = identical].
* **limb angle**: mean angle between corresponding limb directions [deg] — the human-readable
  form of RS reported in tables.
* **NDS** (Eq. 2): mean ``||p_A - p_B||`` of the normalized EE positions of the arms
  [arm lengths].
* **NVS** (Eq. 11): mean ``||v_A - v_B||`` of normalized EE velocities [arm lengths / s], from
  finite differences at the motion's frame rate ``fps`` (stated with every result).
* **DTG**: Euclidean distance from the final EE position to the goal [m].
"""

from __future__ import annotations

import math

import numpy as np
import torch

from xcontrol.representation.features import SegmentFeatures
from xcontrol.representation.skeleton import ARM_SEGMENTS


def _common(a: dict[str, SegmentFeatures], b: dict[str, SegmentFeatures],
            segments: tuple[str, ...] | None) -> list[str]:
    common = [s for s in a if s in b]
    if segments is not None:
        common = [s for s in common if s in segments]
    return common


def rotation_distance(qa: torch.Tensor, qb: torch.Tensor) -> torch.Tensor:
    """Eq. 1 per limb: ``1 - <q_A, q_B>^2`` for (..., 4) quaternions; sign-invariant."""
    return 1.0 - (qa * qb).sum(-1) ** 2


def rs(a: dict[str, SegmentFeatures], b: dict[str, SegmentFeatures],
       segments: tuple[str, ...] | None = None) -> float:
    """Rotation similarity (Eq. 1), mean over limbs and frames [unitless]."""
    vals = [rotation_distance(a[s].quats, b[s].quats).mean() for s in _common(a, b, segments)]
    return float(torch.stack(vals).mean()) if vals else math.nan


def limb_angle_deg(a: dict[str, SegmentFeatures], b: dict[str, SegmentFeatures],
                   segments: tuple[str, ...] | None = None) -> float:
    """Mean angle between corresponding limb directions [deg]."""
    vals = []
    for s in _common(a, b, segments):
        cos = (a[s].dirs * b[s].dirs).sum(-1).clamp(-1.0, 1.0)
        vals.append(torch.rad2deg(torch.arccos(cos)).mean())
    return float(torch.stack(vals).mean()) if vals else math.nan


def nds(a: dict[str, SegmentFeatures], b: dict[str, SegmentFeatures],
        segments: tuple[str, ...] | None = None) -> float:
    """Normalized distance similarity (Eq. 2): mean EE distance [arm lengths]."""
    vals = [(a[s].ee - b[s].ee).norm(dim=-1).mean()
            for s in _common(a, b, segments) if s in ARM_SEGMENTS]
    return float(torch.stack(vals).mean()) if vals else math.nan


def nvs(a: dict[str, SegmentFeatures], b: dict[str, SegmentFeatures], fps: float,
        segments: tuple[str, ...] | None = None) -> float:
    """Normalized velocity similarity (Eq. 11) [arm lengths / s] at frame rate ``fps`` [Hz]."""
    vals = []
    for s in _common(a, b, segments):
        if s not in ARM_SEGMENTS or a[s].ee.shape[0] < 2:
            continue
        va = (a[s].ee[1:] - a[s].ee[:-1]) * fps
        vb = (b[s].ee[1:] - b[s].ee[:-1]) * fps
        vals.append((va - vb).norm(dim=-1).mean())
    return float(torch.stack(vals).mean()) if vals else math.nan


def dtg(ee: np.ndarray | torch.Tensor, goal: np.ndarray | torch.Tensor) -> np.ndarray:
    """Distance to goal [m] for (..., 3) final EE positions and goals."""
    diff = np.asarray(ee, dtype=np.float64) - np.asarray(goal, dtype=np.float64)
    return np.linalg.norm(diff, axis=-1)


def similarity(a: dict[str, SegmentFeatures], b: dict[str, SegmentFeatures], segment: str,
               omega: float = 1.0) -> torch.Tensor:
    """S_k (Eq. 3) per pose, shape (B,): rotation term plus ``omega`` x EE term for arms."""
    d = rotation_distance(a[segment].quats, b[segment].quats).sum(-1)
    if segment in ARM_SEGMENTS:
        d = d + omega * (a[segment].ee - b[segment].ee).norm(dim=-1)
    return d
