"""The pose representation: limb quaternions and normalized EE, and the metrics on them."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from xcontrol.errors import MotionFormatError
from xcontrol.representation import metrics
from xcontrol.representation.features import (
    BODY_DIM,
    SEGMENT_DIMS,
    flat_features,
    human_body_frame,
    human_features,
    swing_quaternion,
)
from xcontrol.representation.skeleton import KEYPOINT_INDEX, KEYPOINTS, SEGMENTS


def _standing(batch: int, seed: int = 0) -> torch.Tensor:
    """A standing person facing +x with random limb perturbations, world z up [m]."""
    base = {
        "pelvis": (0, 0, 1.0), "neck": (0, 0, 1.5),
        "l_shoulder": (0, 0.18, 1.45), "l_elbow": (0.05, 0.22, 1.17), "l_wrist": (0.25, 0.2, 1.0),
        "r_shoulder": (0, -0.18, 1.45), "r_elbow": (0.0, -0.25, 1.18), "r_wrist": (0.1, -0.3, 0.93),
        "l_hip": (0, 0.1, 0.95), "l_knee": (0.05, 0.1, 0.52), "l_ankle": (0, 0.1, 0.1),
        "r_hip": (0, -0.1, 0.95), "r_knee": (0.02, -0.1, 0.52), "r_ankle": (-0.05, -0.1, 0.1),
    }
    kp = torch.tensor([base[k] for k in KEYPOINTS], dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    return kp[None] + 0.08 * torch.randn(batch, len(KEYPOINTS), 3, generator=g, dtype=kp.dtype)


def _rotate_z(kp: torch.Tensor, yaw: float, shift: tuple[float, float, float]) -> torch.Tensor:
    c, s = math.cos(yaw), math.sin(yaw)
    R = torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=kp.dtype)
    return kp @ R.T + torch.tensor(shift, dtype=kp.dtype)


def test_feature_sizes_are_the_documented_ones():
    assert SEGMENT_DIMS == {"LA": 11, "RA": 11, "TK": 4, "LL": 8, "RL": 8}
    assert BODY_DIM == 42
    flat = flat_features(human_features(_standing(3)))
    assert flat.shape == (3, 42)


@pytest.mark.parametrize("rest", [(1.0, 0, 0), (0, 0, -1.0), (0, 0, 1.0)])
def test_swing_quaternion_turns_rest_onto_direction(rest):
    g = torch.Generator().manual_seed(1)
    d = torch.randn(500, 3, generator=g, dtype=torch.float64)
    d = d / d.norm(dim=-1, keepdim=True)
    r = torch.tensor(rest, dtype=torch.float64)
    q = swing_quaternion(r, d)
    assert torch.allclose(q.norm(dim=-1), torch.ones(500, dtype=torch.float64))
    assert (q[:, 0] >= 0).all()
    # Rotate rest by q: v' = v + 2w (u x v) + 2 u x (u x v)
    w, u = q[:, :1], q[:, 1:]
    rv = r.expand_as(u)
    t = 2 * torch.cross(u, rv, dim=-1)
    rotated = rv + w * t + torch.cross(u, t, dim=-1)
    assert torch.allclose(rotated, d, atol=1e-12)


def test_swing_quaternion_is_finite_at_the_antipode():
    r = torch.tensor([1.0, 0, 0], dtype=torch.float64)
    q = swing_quaternion(r, -r[None])
    assert torch.isfinite(q).all()
    assert abs(float(q[0, 0])) < 1e-12  # 180 degrees


def test_identical_poses_give_zero_for_every_metric():
    f = human_features(_standing(20))
    assert metrics.rs(f, f) == pytest.approx(0.0, abs=1e-12)
    assert metrics.limb_angle_deg(f, f) == pytest.approx(0.0, abs=1e-4)
    assert metrics.nds(f, f) == pytest.approx(0.0, abs=1e-12)
    assert metrics.nvs(f, f, fps=30.0) == pytest.approx(0.0, abs=1e-12)
    for s in SEGMENTS:
        assert torch.allclose(metrics.similarity(f, f, s), torch.zeros(20, dtype=torch.float64),
                              atol=1e-12)
    assert metrics.dtg(np.ones((4, 3)), np.ones((4, 3))).max() == 0.0


def test_different_poses_give_positive_metrics():
    a, b = human_features(_standing(20, seed=1)), human_features(_standing(20, seed=2))
    assert metrics.rs(a, b) > 1e-3
    assert metrics.limb_angle_deg(a, b) > 1.0
    assert metrics.nds(a, b) > 1e-3
    assert metrics.nvs(a, b, fps=30.0) > 1e-3


@pytest.mark.parametrize("yaw", [0.3, -1.2, math.pi, 2.5])
def test_rotating_the_whole_pose_about_vertical_changes_no_feature(yaw):
    kp = _standing(16)
    moved = _rotate_z(kp, yaw, (1.5, -0.7, 0.2))
    fa = flat_features(human_features(kp))
    fb = flat_features(human_features(moved))
    assert torch.allclose(fa, fb, atol=1e-10)


def test_body_frame_axes_forward_left_up():
    kp = _standing(1)
    R, origin = human_body_frame(kp)
    assert torch.allclose(R[0].T @ R[0], torch.eye(3, dtype=kp.dtype), atol=1e-12)
    assert float(torch.det(R[0])) == pytest.approx(1.0)
    y_axis = R[0][:, 1]
    lh, rh = kp[0, KEYPOINT_INDEX["l_hip"]], kp[0, KEYPOINT_INDEX["r_hip"]]
    assert float((lh - rh) @ y_axis) > 0
    assert torch.allclose(origin[0], kp[0, KEYPOINT_INDEX["pelvis"]])


def test_normalized_ee_is_scale_invariant():
    kp = _standing(8)
    pelvis = kp[:, KEYPOINT_INDEX["pelvis"]][:, None]
    scaled = pelvis + 1.7 * (kp - pelvis)
    fa, fb = human_features(kp), human_features(scaled)
    for s in ("LA", "RA"):
        assert torch.allclose(fa[s].ee, fb[s].ee, atol=1e-12)
        assert torch.allclose(fb[s].arm_length, 1.7 * fa[s].arm_length)
    assert float(fa["RA"].ee.norm(dim=-1).max()) <= 1.0 + 1e-12


def test_features_are_differentiable():
    kp = _standing(4).requires_grad_(True)
    flat_features(human_features(kp)).square().sum().backward()
    assert kp.grad is not None and torch.isfinite(kp.grad).all()
    assert float(kp.grad.abs().sum()) > 0


def test_body_frame_needs_hips_or_shoulders():
    kp = torch.zeros(1, 2, 3)
    with pytest.raises(MotionFormatError, match="l_hip"):
        human_body_frame(kp, names=("pelvis", "neck"))


def test_standing_filled_keeps_the_given_segments_and_stands_the_others():
    from xcontrol.human.synthetic import reaching_motion
    from xcontrol.representation.features import (
        SEGMENT_SLICES,
        human_features,
        standing_features,
        standing_filled,
    )

    feats = human_features(np.array(reaching_motion(1, fps=30.0, seed=2).keypoints[:5]))
    arm = standing_filled({"RA": feats["RA"]})
    standing = standing_features().float()
    assert arm.shape == (5, standing.shape[0]) and arm.dtype == torch.float32
    assert torch.equal(arm[:, SEGMENT_SLICES["RA"]], feats["RA"].flat().float())
    others = [i for i in range(standing.shape[0])
              if not SEGMENT_SLICES["RA"].start <= i < SEGMENT_SLICES["RA"].stop]
    assert torch.equal(arm[:, others], standing[others].expand(5, -1))
    assert torch.equal(standing_filled({}, 3), standing.expand(3, -1))
    with pytest.raises(ValueError, match="no batch size"):
        standing_filled({})
