"""Segment features: the one pose representation shared by every embodiment.

From keypoint positions (a human's from mocap or a camera, a robot's from forward kinematics) one
code path computes, batched and differentiable (torch):

* per limb, the unit quaternion ``(w, x, y, z)`` of the shortest rotation that turns the limb's
  canonical rest direction (:class:`~xcontrol.representation.skeleton.Limb`) onto the limb
  direction in the body frame — the ``q`` of the paper's Eq. 1;
* per arm, the end-effector (wrist) position relative to the shoulder, in the body frame, divided
  by the arm length (upper arm + forearm) — the ``p`` of Eq. 2.

Everything is expressed in the **body frame** (x forward, y left, z up). For a human it is built
from the keypoints themselves (:func:`human_body_frame`: origin at the pelvis, z = world up, y = the
horizontal direction from the right hip to the left hip), so rotating or translating a whole pose
changes no feature. For a robot it is the profile's origin link composed with a fixed rotation,
which the robot model applies before calling :func:`segment_features`.

The flat feature vector of a segment (:data:`SEGMENT_DIMS`): arms 2 quaternions + EE = 11, trunk one
quaternion = 4, legs 2 quaternions = 8; the whole body concatenates ``LA, RA, TK, LL, RL`` (42).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from xcontrol.errors import MotionFormatError
from xcontrol.representation.skeleton import (
    ARM_KEYPOINTS,
    ARM_SEGMENTS,
    KEYPOINT_INDEX,
    KEYPOINTS,
    SEGMENT_LIMBS,
    SEGMENTS,
)

_EPS = 1e-9

#: Flat feature size of each segment.
SEGMENT_DIMS: dict[str, int] = {
    s: 4 * len(SEGMENT_LIMBS[s]) + (3 if s in ARM_SEGMENTS else 0) for s in SEGMENTS
}
#: Size of the whole-body feature vector (human encoder input).
BODY_DIM: int = sum(SEGMENT_DIMS.values())


def _slices() -> dict[str, slice]:
    out, start = {}, 0
    for s in SEGMENTS:
        out[s] = slice(start, start + SEGMENT_DIMS[s])
        start += SEGMENT_DIMS[s]
    return out


#: Where each segment sits in the whole-body feature vector.
SEGMENT_SLICES: dict[str, slice] = _slices()


@dataclass
class SegmentFeatures:
    """Features of one segment for a batch of poses.

    Attributes:
        quats: (B, L, 4) limb quaternions ``(w, x, y, z)``, ``w >= 0``, proximal limb first.
        dirs: (B, L, 3) unit limb directions in the body frame.
        ee: (B, 3) normalized EE position (arms only, else ``None``) [arm lengths].
        arm_length: (B,) upper arm + forearm [m] (arms only, else ``None``).
    """

    quats: torch.Tensor
    dirs: torch.Tensor
    ee: torch.Tensor | None = None
    arm_length: torch.Tensor | None = None

    def flat(self) -> torch.Tensor:
        """(B, SEGMENT_DIMS[segment]) flat vector: quaternions then EE."""
        parts = [self.quats.reshape(self.quats.shape[0], -1)]
        if self.ee is not None:
            parts.append(self.ee)
        return torch.cat(parts, dim=-1)


def _as_tensor(x: torch.Tensor | np.ndarray) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


def swing_quaternion(rest: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """Shortest rotation turning unit vector ``rest`` onto unit vectors ``d``.

    Args:
        rest: (3,) unit rest direction.
        d: (..., 3) unit target directions.

    Returns:
        (..., 4) unit quaternions ``(w, x, y, z)`` with ``w >= 0``. At the antipode (``d = -rest``)
        the rotation is 180° about a fixed axis perpendicular to ``rest``.
    """
    rest = rest.to(d)
    w = 1.0 + (d * rest).sum(-1, keepdim=True)
    xyz = torch.cross(rest.expand_as(d), d, dim=-1)
    q = torch.cat([w, xyz], dim=-1)
    norm = q.norm(dim=-1, keepdim=True)
    # Antipodal fallback: rotate by pi about an axis perpendicular to rest.
    perp = torch.tensor([0.0, 0.0, 1.0]) if abs(float(rest[2])) < 0.9 \
        else torch.tensor([1.0, 0.0, 0.0])
    axis = torch.cross(rest, perp.to(rest), dim=-1)
    axis = axis / axis.norm()
    fallback = torch.cat([torch.zeros(1).to(rest), axis]).expand_as(q)
    degenerate = norm < 1e-7
    return torch.where(degenerate, fallback, q / norm.clamp_min(1e-12))


def human_body_frame(keypoints: torch.Tensor, names: tuple[str, ...] | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """Body frame of human keypoints in world coordinates (z up).

    Args:
        keypoints: (B, K, 3) [m] world z-up, in :data:`KEYPOINTS` order unless ``names`` is given.
        names: Names of the K keypoints, if not the full :data:`KEYPOINTS` order.

    Returns:
        ``(R, origin)``: (B, 3, 3) rotation whose columns are the body axes (x forward, y left,
        z up) in world coordinates, and (B, 3) pelvis position. ``p_body = R^T (p - origin)``.

    Raises:
        MotionFormatError: if neither the hips nor the shoulders are present.
    """
    idx = KEYPOINT_INDEX if names is None else {n: i for i, n in enumerate(names)}
    if "l_hip" in idx and "r_hip" in idx:
        left, right = keypoints[:, idx["l_hip"]], keypoints[:, idx["r_hip"]]
    elif "l_shoulder" in idx and "r_shoulder" in idx:
        left, right = keypoints[:, idx["l_shoulder"]], keypoints[:, idx["r_shoulder"]]
    else:
        raise MotionFormatError("body frame needs l_hip and r_hip (or l_shoulder and r_shoulder)")
    if "pelvis" in idx:
        origin = keypoints[:, idx["pelvis"]]
    else:
        origin = 0.5 * (left + right)
    z = torch.zeros_like(origin)
    z[:, 2] = 1.0
    y = left - right
    y = y - (y * z).sum(-1, keepdim=True) * z
    y = y / y.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    x = torch.cross(y, z, dim=-1)
    return torch.stack([x, y, z], dim=-1), origin


def to_body_frame(keypoints: torch.Tensor, R: torch.Tensor, origin: torch.Tensor) -> torch.Tensor:
    """Express (B, K, 3) world keypoints in the body frame ``(R, origin)`` (see
    :func:`human_body_frame`)."""
    return torch.einsum("bji,bkj->bki", R, keypoints - origin[:, None, :])


def segment_features(body_kp: torch.Tensor | np.ndarray, segment: str,
                     names: tuple[str, ...] | None = None) -> SegmentFeatures:
    """Features of one segment from keypoints already in the body frame.

    Args:
        body_kp: (B, K, 3) [m] keypoints in the body frame, :data:`KEYPOINTS` order unless
            ``names`` is given.
        segment: One of ``LA, RA, TK, LL, RL``.
        names: Names of the K keypoints when they are a subset.

    Returns:
        The segment's :class:`SegmentFeatures`.
    """
    kp = _as_tensor(body_kp)
    idx = KEYPOINT_INDEX if names is None else {n: i for i, n in enumerate(names)}
    quats, dirs = [], []
    for limb in SEGMENT_LIMBS[segment]:
        v = kp[:, idx[limb.end]] - kp[:, idx[limb.start]]
        d = v / v.norm(dim=-1, keepdim=True).clamp_min(_EPS)
        dirs.append(d)
        quats.append(swing_quaternion(torch.tensor(limb.rest, dtype=kp.dtype), d))
    feats = SegmentFeatures(quats=torch.stack(quats, 1), dirs=torch.stack(dirs, 1))
    if segment in ARM_KEYPOINTS:
        s, e, w = (kp[:, idx[k]] for k in ARM_KEYPOINTS[segment])
        length = (e - s).norm(dim=-1) + (w - e).norm(dim=-1)
        feats.ee = (w - s) / length[:, None].clamp_min(_EPS)
        feats.arm_length = length
    return feats


def body_features(body_kp: torch.Tensor | np.ndarray, segments: tuple[str, ...] = SEGMENTS,
                  names: tuple[str, ...] | None = None) -> dict[str, SegmentFeatures]:
    """:func:`segment_features` for each of ``segments``."""
    kp = _as_tensor(body_kp)
    return {s: segment_features(kp, s, names) for s in segments}


def flat_features(feats: dict[str, SegmentFeatures]) -> torch.Tensor:
    """(B, BODY_DIM) whole-body vector; segments missing from ``feats`` are zero-filled."""
    batch = next(iter(feats.values())).quats
    parts = []
    for s in SEGMENTS:
        if s in feats:
            parts.append(feats[s].flat())
        else:
            parts.append(batch.new_zeros(batch.shape[0], SEGMENT_DIMS[s]))
    return torch.cat(parts, dim=-1)


def standing_filled(feats: dict[str, SegmentFeatures], batch: int | None = None
                    ) -> torch.Tensor:
    """(B, BODY_DIM) float32 E_h input: the segments in ``feats``, a standing human
    (:func:`standing_features`) in the others. How a robot's (or a partial motion's) features
    enter the human encoder. ``batch`` gives B when ``feats`` is empty (all standing)."""
    if feats:
        ref = next(iter(feats.values())).quats
        dtype, batch = ref.dtype, ref.shape[0]
    elif batch is None:
        raise ValueError("standing_filled: no segment features and no batch size")
    else:
        dtype = torch.float64
    flat = _STANDING_FLAT.to(dtype).repeat(batch, 1)
    for s, f in feats.items():
        flat[:, SEGMENT_SLICES[s]] = f.flat().to(dtype)
    return flat.to(torch.float32)


def human_features(world_kp: torch.Tensor | np.ndarray) -> dict[str, SegmentFeatures]:
    """All segment features of human keypoints in world coordinates (z up).

    Args:
        world_kp: (B, 14, 3) [m] in :data:`KEYPOINTS` order.
    """
    kp = _as_tensor(world_kp)
    R, origin = human_body_frame(kp)
    return body_features(to_body_frame(kp, R, origin))


def standing_features() -> torch.Tensor:
    """(BODY_DIM,) float64 features of a neutral standing human: arms hanging, legs straight.

    The value for segments a source lacks: a motion without legs, or a robot source without
    the target's segments (see :func:`xcontrol.retarget.latent.neutral_latent`).
    """
    pos = {"pelvis": (0, 0, 1.0), "neck": (0, 0, 1.5), "l_shoulder": (0, 0.18, 1.45),
           "l_elbow": (0, 0.2, 1.17), "l_wrist": (0.02, 0.2, 0.92), "r_shoulder": (0, -0.18, 1.45),
           "r_elbow": (0, -0.2, 1.17), "r_wrist": (0.02, -0.2, 0.92), "l_hip": (0, 0.1, 0.95),
           "l_knee": (0, 0.1, 0.52), "l_ankle": (0, 0.1, 0.1), "r_hip": (0, -0.1, 0.95),
           "r_knee": (0, -0.1, 0.52), "r_ankle": (0, -0.1, 0.1)}
    kp = torch.tensor([[pos[k] for k in KEYPOINTS]], dtype=torch.float64)
    return flat_features(body_features(kp))[0]


_STANDING_FLAT = standing_features()
