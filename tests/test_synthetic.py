"""Synthetic human poses and reaching motions: geometry, ranges, handedness, reproducibility."""

from __future__ import annotations

import time

import numpy as np
import pytest

from xcontrol.errors import MotionFormatError
from xcontrol.human.synthetic import (
    ANGLE_LOWER,
    ANGLE_NAMES,
    ANGLE_UPPER,
    LENGTH_LOWER,
    LENGTH_NAMES,
    LENGTH_UPPER,
    REACH_LOWER,
    REACH_UPPER,
    HumanPoseGenerator,
    forward_kinematics,
    minimum_jerk,
    reaching_motion,
)
from xcontrol.representation.skeleton import KEYPOINTS

K = {k: i for i, k in enumerate(KEYPOINTS)}
A = {n: i for i, n in enumerate(ANGLE_NAMES)}
L = {n: i for i, n in enumerate(LENGTH_NAMES)}


def _dist(kp: np.ndarray, a: str, b: str) -> np.ndarray:
    return np.linalg.norm(kp[..., K[a], :] - kp[..., K[b], :], axis=-1)


def _inner_angle_deg(kp: np.ndarray, a: str, b: str, c: str) -> np.ndarray:
    """Bend at ``b``: 0 when a-b-c is straight."""
    u = kp[..., K[b], :] - kp[..., K[a], :]
    v = kp[..., K[c], :] - kp[..., K[b], :]
    cos = (u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_reproducible_per_seed():
    a, b, c = HumanPoseGenerator(7), HumanPoseGenerator(7), HumanPoseGenerator(8)
    np.testing.assert_array_equal(a.sample_poses(64), b.sample_poses(64))
    ra, rb = a.reaching_batch(4, 20, 30.0), b.reaching_batch(4, 20, 30.0)
    np.testing.assert_array_equal(ra.keypoints, rb.keypoints)
    pa, pb = a.sample_pose_pairs(16, 0.05), b.sample_pose_pairs(16, 0.05)
    np.testing.assert_array_equal(pa[1], pb[1])
    assert not np.allclose(HumanPoseGenerator(7).sample_poses(64), c.sample_poses(64))
    m1, m2 = reaching_motion(2, 30.0, seed=3), reaching_motion(2, 30.0, seed=3)
    np.testing.assert_array_equal(m1.keypoints, m2.keypoints)


def test_rest_pose_geometry_and_handedness():
    lengths = HumanPoseGenerator(0).sample_lengths(1)[0]
    kp = forward_kinematics(np.zeros(len(ANGLE_NAMES)), lengths)
    assert kp.shape == (14, 3)
    np.testing.assert_allclose(kp[K["pelvis"]], 0.0)
    np.testing.assert_allclose(kp[K["neck"]], [0.0, 0.0, lengths[L["trunk"]]])
    # Arms hang straight down, legs too; left limbs at +y.
    arm = lengths[L["upper_arm"]] + lengths[L["forearm"]]
    np.testing.assert_allclose(kp[K["l_shoulder"]] - kp[K["l_wrist"]], [0.0, 0.0, arm],
                               atol=1e-12)
    assert kp[K["l_hip"], 1] == pytest.approx(lengths[L["hip_half_width"]])
    assert kp[K["r_shoulder"], 1] == pytest.approx(-lengths[L["shoulder_half_width"]])


@pytest.mark.parametrize("joint, value_deg, keypoint, direction", [
    ("l_shoulder_flexion", 90.0, "l_wrist", (1, 0, 0)),  # arm raised forwards
    ("r_shoulder_flexion", 90.0, "r_wrist", (1, 0, 0)),
    ("l_shoulder_abduction", 90.0, "l_wrist", (0, 1, 0)),  # raised sideways, outwards
    ("r_shoulder_abduction", 90.0, "r_wrist", (0, -1, 0)),
    ("l_elbow_flexion", 90.0, "l_wrist", (1, 0, 0)),  # forearm swings forwards
    ("l_hip_flexion", 90.0, "l_ankle", (1, 0, 0)),  # leg raised forwards
    ("r_hip_abduction", 45.0, "r_ankle", (0, -1, 0)),
    ("l_knee_flexion", 90.0, "l_ankle", (-1, 0, 0)),  # shin swings backwards
    ("trunk_flexion", 45.0, "neck", (1, 0, 0)),  # bows forwards
    ("trunk_lateral_bend", 20.0, "neck", (0, 1, 0)),  # bends to the left
])
def test_joint_conventions(joint, value_deg, keypoint, direction):
    lengths = HumanPoseGenerator(0).sample_lengths(1)[0]
    q = np.zeros(len(ANGLE_NAMES))
    rest = forward_kinematics(q, lengths)
    q[A[joint]] = np.radians(value_deg)
    moved = forward_kinematics(q, lengths)
    assert (moved[K[keypoint]] - rest[K[keypoint]]) @ np.array(direction) > 0.05


def test_sampled_lengths_and_angles_stay_in_their_ranges():
    g = HumanPoseGenerator(1)
    lengths = g.sample_lengths(5000)
    assert (lengths >= LENGTH_LOWER).all() and (lengths <= LENGTH_UPPER).all()
    # Correlated by stature: long arms go with long legs.
    assert np.corrcoef(lengths[:, L["upper_arm"]], lengths[:, L["thigh"]])[0, 1] > 0.5
    angles = g.sample_angles(5000)
    assert (angles >= ANGLE_LOWER).all() and (angles <= ANGLE_UPPER).all()
    reach = g.sample_angles(5000, reach=True)
    assert (reach >= REACH_LOWER).all() and (reach <= REACH_UPPER).all()
    kp = g.keypoints(angles, lengths)
    np.testing.assert_allclose(_dist(kp, "l_shoulder", "l_elbow"), lengths[:, L["upper_arm"]])
    np.testing.assert_allclose(_dist(kp, "r_elbow", "r_wrist"), lengths[:, L["forearm"]])
    np.testing.assert_allclose(_dist(kp, "l_hip", "l_knee"), lengths[:, L["thigh"]])
    np.testing.assert_allclose(_dist(kp, "r_knee", "r_ankle"), lengths[:, L["shin"]])
    np.testing.assert_allclose(_dist(kp, "pelvis", "neck"), lengths[:, L["trunk"]])
    # Bends seen in the keypoints match the sampled angles' ranges.
    elbow = _inner_angle_deg(kp, "l_shoulder", "l_elbow", "l_wrist")
    knee = _inner_angle_deg(kp, "r_hip", "r_knee", "r_ankle")
    np.testing.assert_allclose(elbow, np.degrees(angles[:, A["l_elbow_flexion"]]), atol=1e-6)
    np.testing.assert_allclose(knee, np.degrees(angles[:, A["r_knee_flexion"]]), atol=1e-6)
    assert elbow.max() <= 150.0 + 1e-9 and knee.max() <= 140.0 + 1e-9


def test_sample_poses_shape_speed_and_handedness():
    g = HumanPoseGenerator(2)
    g.sample_poses(16)
    t0 = time.perf_counter()
    kp = g.sample_poses(4096)
    elapsed = time.perf_counter() - t0
    assert kp.shape == (4096, 14, 3) and np.isfinite(kp).all()
    assert elapsed < 0.5, f"sample_poses(4096) took {elapsed:.3f} s"
    # Body frame: pelvis at the origin, left hip at +y, the trunk never turns the shoulders
    # round (twist <= 40 deg), so the left shoulder is at +y of the right one too.
    np.testing.assert_allclose(kp[:, K["pelvis"]], 0.0)
    assert (kp[:, K["l_hip"], 1] > kp[:, K["r_hip"], 1]).all()
    assert (kp[:, K["l_shoulder"], 1] > kp[:, K["r_shoulder"], 1]).all()
    # No elbow or wrist inside the trunk (the pelvis-neck segment, 9 cm radius).
    a, b = kp[:, K["pelvis"]], kp[:, K["neck"]]
    for name in ("l_elbow", "l_wrist", "r_elbow", "r_wrist"):
        p = kp[:, K[name]]
        t = np.clip(((p - a) * (b - a)).sum(-1) / ((b - a) ** 2).sum(-1), 0, 1)[:, None]
        assert (np.linalg.norm(p - a - t * (b - a), axis=-1) >= 0.09 - 1e-12).mean() > 0.999


def test_knees_bend_forwards_in_standing_poses():
    g = HumanPoseGenerator(3)
    angles = g.sample_angles(2000, reach=True)
    angles[:, A["l_knee_flexion"]] = np.radians(25.0)
    kp = g.keypoints(angles, g.sample_lengths(2000))
    y = kp[:, K["l_hip"]] - kp[:, K["r_hip"]]
    y[:, 2] = 0.0
    fwd = np.cross(y / np.linalg.norm(y, axis=-1, keepdims=True), [0.0, 0.0, 1.0])
    hip, knee, ankle = kp[:, K["l_hip"]], kp[:, K["l_knee"]], kp[:, K["l_ankle"]]
    line = ankle - hip
    t = ((knee - hip) * line).sum(-1, keepdims=True) / (line * line).sum(-1, keepdims=True)
    assert (((knee - hip - t * line) * fwd).sum(-1) > 0).all()


def test_random_yaw_and_translation_are_rigid():
    kp = HumanPoseGenerator(4).sample_poses(200)
    moved = HumanPoseGenerator(4).sample_poses(200, random_yaw=True, max_translation_m=2.0)
    shift = moved[:, K["pelvis"]]
    assert np.abs(shift).max() <= 2.0 and np.abs(shift).max() > 0.5
    rel, rel0 = moved - shift[:, None], kp
    # Yaw is about z: heights relative to the pelvis and all distances are unchanged.
    np.testing.assert_allclose(rel[..., 2], rel0[..., 2], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(rel, axis=-1), np.linalg.norm(rel0, axis=-1),
                               atol=1e-12)
    yaw = np.arctan2(rel[:, K["l_hip"], 1], rel[:, K["l_hip"], 0]) - np.pi / 2
    assert np.ptp(np.mod(yaw, 2 * np.pi)) > 5.0  # spread over the whole circle


def test_minimum_jerk_profile():
    tau = np.linspace(0.0, 1.0, 101)
    s = minimum_jerk(tau)
    assert s[0] == 0.0 and s[-1] == 1.0 and s[50] == pytest.approx(0.5)
    assert (np.diff(s) >= 0).all()
    np.testing.assert_allclose(minimum_jerk(np.array([-1.0, 2.0])), [0.0, 1.0])


def test_reaching_batch_ends_on_target_smoothly():
    fps, frames = 30.0, 60
    rb = HumanPoseGenerator(5).reaching_batch(64, frames, fps)
    assert rb.keypoints.shape == (64, frames, 14, 3) and rb.timestamps.shape == (frames,)
    np.testing.assert_allclose(rb.timestamps, np.arange(frames) / fps)
    for hand, target in (("r_wrist", rb.target_right), ("l_wrist", rb.target_left)):
        err = np.linalg.norm(rb.keypoints[:, -1, K[hand]] - target, axis=-1)
        assert err.max() < 1e-3, f"{hand} misses its target by {err.max() * 1e3:.2f} mm"
        # Holds the target after the reach time.
        held = rb.timestamps[None, :] >= rb.reach_time_s[:, None]
        dist = np.linalg.norm(rb.keypoints[:, :, K[hand]] - target[:, None], axis=-1)
        assert dist[held].max() < 1e-3
        # It starts elsewhere: a real reach.
        assert np.median(dist[:, 0]) > 0.1
    # Smooth: zero velocity at the start and at the end, bounded acceleration throughout.
    vel = np.diff(rb.keypoints, axis=1) * fps
    speed = np.linalg.norm(vel, axis=-1)
    assert speed[:, 0].max() < 0.05 and speed[:, -1].max() < 1e-9
    acc = np.linalg.norm(np.diff(vel, axis=1) * fps, axis=-1)
    assert acc.max() < 100.0, f"max acceleration {acc.max():.0f} m/s^2"
    # Arms flagged as straight follow the line from start to target, getting ever closer.
    for j, hand in enumerate(("l_wrist", "r_wrist")):
        sel = rb.straight_line[:, j]
        assert sel.any()
        w = rb.keypoints[sel][:, :, K[hand]]
        chord = w[:, -1:] - w[:, :1]
        u = chord / np.linalg.norm(chord, axis=-1, keepdims=True)
        rel = w - w[:, :1]
        off = rel - (rel * u).sum(-1, keepdims=True) * u
        assert np.linalg.norm(off, axis=-1).max() < 2e-3
        d = np.linalg.norm(w - w[:, -1:], axis=-1)
        assert (np.diff(d, axis=1) <= 1e-6).all()


def test_reaching_without_straight_paths_interpolates_joints():
    rb = HumanPoseGenerator(6).reaching_batch(8, 30, 30.0, straight_paths=False)
    assert not rb.straight_line.any()
    # Every joint moves monotonically from start to target (a minimum-jerk joint sweep).
    d = np.diff(rb.angles, axis=1)
    total = rb.angles[:, -1] - rb.angles[:, 0]
    assert ((d * total[:, None]) >= -1e-12).all()
    err = np.linalg.norm(rb.keypoints[:, -1, K["l_wrist"]] - rb.target_left, axis=-1)
    assert err.max() < 1e-3


def test_reaching_motion_is_one_continuous_world_motion():
    m = HumanPoseGenerator(9).reaching_motion(4, 30.0, max_wrist_speed=None)
    assert m.names == KEYPOINTS and m.fps == 30.0 and "seed=9" in m.source
    assert 4 * (0.7 + 0.2) <= m.duration_s <= 4 * (1.6 + 0.8) + 1 / 30
    kp = m.keypoints
    # World z up: the subject stands with the pelvis about 1 m high.
    assert 0.8 < kp[:, K["pelvis"], 2].mean() < 1.2
    assert (kp[:, K["neck"], 2] > kp[:, K["pelvis"], 2]).all()
    step = np.linalg.norm(np.diff(kp, axis=0), axis=-1)
    assert step.max() * m.fps < 4.0  # no jumps between reaches (speed < 4 m/s)
    np.testing.assert_allclose(_dist(kp, "l_shoulder", "l_elbow"),
                               _dist(kp, "l_shoulder", "l_elbow")[0])
    # Ends at rest: the last reach holds its target.
    assert step[-1].max() < 1e-9


@pytest.mark.parametrize("limit", [0.3, 0.5, 1.0])
def test_reaching_motion_wrists_stay_within_the_speed_bound(limit):
    """Moves are lengthened so that no straight minimum-jerk reach peaks above the bound: the
    wrists' speed relative to their shoulders stays near it (a little over where an arm takes
    the interpolated path, which is longer than the straight line)."""
    free = HumanPoseGenerator(4).reaching_motion(6, 60.0, max_wrist_speed=None)
    m = HumanPoseGenerator(4).reaching_motion(6, 60.0, max_wrist_speed=limit)
    assert m.duration_s >= free.duration_s
    kp = m.keypoints
    for side in ("l", "r"):
        rel = kp[:, K[f"{side}_wrist"]] - kp[:, K[f"{side}_shoulder"]]
        speed = np.linalg.norm(np.diff(rel, axis=0), axis=-1) * m.fps
        assert speed.max() <= 1.05 * limit
    with pytest.raises(MotionFormatError, match="max_wrist_speed"):
        HumanPoseGenerator(4).reaching_motion(2, 30.0, max_wrist_speed=0.0)


def test_pose_pairs_follow_smooth_motions():
    g = HumanPoseGenerator(10)
    a, b = g.sample_pose_pairs(2048, 1.0 / 30.0)
    assert a.shape == b.shape == (2048, 14, 3)
    # Same subject in both poses, close in time: small motion, identical limb lengths.
    np.testing.assert_allclose(_dist(a, "l_shoulder", "l_elbow"),
                               _dist(b, "l_shoulder", "l_elbow"))
    speed = np.linalg.norm(b - a, axis=-1) * 30.0
    assert speed.max() < 6.0 and np.median(speed) < 1.5
    assert (speed.max(axis=1) > 1e-3).mean() > 0.4  # most pairs are mid-reach, not held
    # A larger dt moves further on average.
    a2, b2 = HumanPoseGenerator(10).sample_pose_pairs(2048, 0.2)
    assert np.linalg.norm(b2 - a2, axis=-1).mean() > 2.0 * np.linalg.norm(b - a, axis=-1).mean()
    ya, yb = HumanPoseGenerator(11).sample_pose_pairs(64, 0.05, random_yaw=True)
    np.testing.assert_allclose(ya[:, K["pelvis"]], yb[:, K["pelvis"]])


@pytest.mark.parametrize("call, match", [
    (lambda g: g.sample_poses(0), "n 0 must be an integer >= 1"),
    (lambda g: g.sample_poses(2.5), "n 2.5 must be an integer"),
    (lambda g: g.reaching_batch(2, 1, 30.0), "frames 1 must be an integer >= 2"),
    (lambda g: g.reaching_batch(2, 10, 0.0), "fps 0.0 must be finite and > 0"),
    (lambda g: g.reaching_batch(2, 10, 30.0, hold_fraction=(0.5, 0.2)), "hold_fraction"),
    (lambda g: g.sample_pose_pairs(4, -0.1), r"dt -0.1 must be finite and > 0 \[s\]"),
    (lambda g: g.sample_poses(4, max_translation_m=-1.0), "max_translation_m -1.0"),
    (lambda g: g.reaching_motion(0, 30.0), "n_reaches 0 must be an integer >= 1"),
    (lambda g: g.reaching_motion(1, 30.0, move_s=(0.0, 1.0)), r"move_s \(0.0, 1.0\)"),
])
def test_bad_arguments(call, match):
    with pytest.raises(MotionFormatError, match=match):
        call(HumanPoseGenerator(0))


def test_forward_kinematics_shape_errors():
    with pytest.raises(MotionFormatError, match=r"angles shape \(3, 18\)"):
        forward_kinematics(np.zeros((3, 18)), np.zeros((3, 9)))
