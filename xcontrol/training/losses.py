"""Losses of the latent space (paper Section II-C) and the FK-consistency loss.

Shapes: B poses, L limbs per segment, latent subspace of D dims. All losses are means over the
batch so their weights do not depend on batch size.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from xcontrol.representation.features import SegmentFeatures
from xcontrol.representation.metrics import rotation_distance, similarity
from xcontrol.representation.skeleton import ARM_SEGMENTS, SEGMENT_LIMBS, SEGMENTS


@dataclass
class Pool:
    """Samples of every embodiment in a step, for triplet mining.

    Attributes:
        z: (N, latent) latents of all samples (humans first, then each robot's).
        quats: Per segment, (N, L, 4) limb quaternions (zeros where absent).
        ee: Per arm segment, (N, 3) normalized EE (zeros where absent).
        present: Per segment, (N,) bool: the sample's embodiment has the segment.
    """

    z: torch.Tensor
    quats: dict[str, torch.Tensor]
    ee: dict[str, torch.Tensor]
    present: dict[str, torch.Tensor]


def make_pool(parts: list[tuple[torch.Tensor, dict[str, SegmentFeatures]]]) -> Pool:
    """Stack ``(z, features)`` of several embodiments into one :class:`Pool`."""
    z = torch.cat([p[0] for p in parts])
    quats, ee, present = {}, {}, {}
    for s in SEGMENTS:
        q_parts, e_parts, m_parts = [], [], []
        for zp, feats in parts:
            n = zp.shape[0]
            if s in feats:
                q_parts.append(feats[s].quats)
                if s in ARM_SEGMENTS:
                    e_parts.append(feats[s].ee)
                m_parts.append(torch.ones(n, dtype=torch.bool))
            else:
                q_parts.append(zp.new_zeros(n, len(SEGMENT_LIMBS[s]), 4))
                if s in ARM_SEGMENTS:
                    e_parts.append(zp.new_zeros(n, 3))
                m_parts.append(torch.zeros(n, dtype=torch.bool))
        quats[s] = torch.cat(q_parts)
        if s in ARM_SEGMENTS:
            ee[s] = torch.cat(e_parts)
        present[s] = torch.cat(m_parts)
    return Pool(z=z, quats=quats, ee=ee, present=present)


def _pair_similarity(pool: Pool, s: str, i: torch.Tensor, j: torch.Tensor,
                     omega: float) -> torch.Tensor:
    d = rotation_distance(pool.quats[s][i], pool.quats[s][j]).sum(-1)
    if s in ARM_SEGMENTS:
        d = d + omega * (pool.ee[s][i] - pool.ee[s][j]).norm(dim=-1)
    return d


def _triplet(za: torch.Tensor, zj: torch.Tensor, zl: torch.Tensor, s_j: torch.Tensor,
             s_l: torch.Tensor, margin: float) -> torch.Tensor:
    """Random-triplet loss: of the pair (j, l) the one closer to the anchor under S is the
    positive."""
    j_pos = (s_j <= s_l)[:, None]
    zp = torch.where(j_pos, zj, zl)
    zn = torch.where(j_pos, zl, zj)
    return torch.relu((za - zp).norm(dim=-1) - (za - zn).norm(dim=-1) + margin)


def triplet_loss_decoupled(pool: Pool, slices: dict[str, slice], n_triplets: int, margin: float,
                           omega: float, generator: torch.Generator | None = None
                           ) -> torch.Tensor:
    """Sum over subspaces of the mean triplet loss; triplets are drawn at random among the
    samples whose embodiment has that segment (the subspace is masked out for the others)."""
    total = pool.z.new_zeros(())
    for s in SEGMENTS:
        idx = torch.nonzero(pool.present[s]).squeeze(1)
        if idx.numel() < 3:
            continue
        pick = idx[torch.randint(idx.numel(), (3, n_triplets), generator=generator)]
        i, j, k = pick
        z = pool.z[:, slices[s]]
        s_j = _pair_similarity(pool, s, i, j, omega)
        s_k = _pair_similarity(pool, s, i, k, omega)
        total = total + _triplet(z[i], z[j], z[k], s_j, s_k, margin).mean()
    return total


def triplet_loss_coupled(pool: Pool, n_triplets: int, margin: float, omega: float,
                         generator: torch.Generator | None = None) -> torch.Tensor:
    """The whole-body ablation: one triplet loss on the full latent; the similarity sums S_k
    over the segments all three embodiments of the triplet have."""
    n = pool.z.shape[0]
    i, j, k = torch.randint(n, (3, n_triplets), generator=generator)
    s_j = pool.z.new_zeros(n_triplets)
    s_k = pool.z.new_zeros(n_triplets)
    for s in SEGMENTS:
        m = (pool.present[s][i] & pool.present[s][j] & pool.present[s][k]).to(pool.z.dtype)
        s_j = s_j + m * _pair_similarity(pool, s, i, j, omega)
        s_k = s_k + m * _pair_similarity(pool, s, i, k, omega)
    return _triplet(pool.z[i], pool.z[j], pool.z[k], s_j, s_k, margin).mean()


def velocity_loss(h_a: dict[str, SegmentFeatures], h_b: dict[str, SegmentFeatures],
                  r_a: dict[str, SegmentFeatures], r_b: dict[str, SegmentFeatures],
                  dt: float) -> torch.Tensor:
    """Temporal loss (Eq. 11): ``||v_hand - v_ee||`` of normalized EE velocities [1/s], over the
    arms the robot has."""
    vals = []
    for s in ARM_SEGMENTS:
        if s in r_a:
            vh = (h_b[s].ee - h_a[s].ee) / dt
            vr = (r_b[s].ee - r_a[s].ee) / dt
            vals.append((vh - vr).norm(dim=-1).mean())
    return torch.stack(vals).sum() if vals else torch.zeros(())


def fk_consistency_loss(human: dict[str, SegmentFeatures], robot: dict[str, SegmentFeatures],
                        omega: float) -> torch.Tensor:
    """Beyond the paper: mean S_k between human poses and the FK of their decoded robot poses,
    summed over the segments the robot has."""
    vals = [similarity(human, robot, s, omega).mean() for s in robot]
    return torch.stack(vals).sum()
