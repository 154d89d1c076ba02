"""MediaPipe world landmarks -> keypoints: axes, handedness, confidence, mirror, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from xcontrol.errors import MotionFormatError
from xcontrol.human.landmarks import landmarks_to_keypoints, landmarks_to_motion
from xcontrol.representation.skeleton import KEYPOINTS

K = {k: i for i, k in enumerate(KEYPOINTS)}


def t_pose_facing_camera(arms_forward: bool = False) -> np.ndarray:
    """Hand-made MediaPipe world landmarks of a subject facing the camera.

    MediaPipe world axes: x to the image's right, y down, z away from the camera, origin at the
    hip centre. Facing the camera, the subject's left side appears on the image's right (+x),
    its head is at -y and its front (nose, reaching hands) at -z (closer to the camera).
    """
    lm = np.zeros((33, 3))
    lm[0] = (0.0, -0.65, -0.10)  # nose, in front of the face
    for side, sx in ((0, 1.0), (1, -1.0)):  # 0: left (odd indices), 1: right (even)
        lm[11 + side] = (sx * 0.18, -0.50, 0.0)  # shoulders
        if arms_forward:
            lm[13 + side] = (sx * 0.18, -0.50, -0.28)  # elbows towards the camera
            lm[15 + side] = (sx * 0.18, -0.50, -0.53)  # wrists
        else:
            lm[13 + side] = (sx * 0.46, -0.50, 0.0)  # T-pose: arms out sideways
            lm[15 + side] = (sx * 0.71, -0.50, 0.0)
        lm[23 + side] = (sx * 0.10, 0.0, 0.0)  # hips
        lm[25 + side] = (sx * 0.10, 0.42, -0.02)  # knees, slightly forwards
        lm[27 + side] = (sx * 0.10, 0.82, 0.0)  # ankles
    return lm


def test_t_pose_geometry_and_handedness():
    kp, conf = landmarks_to_keypoints(t_pose_facing_camera())
    assert kp.shape == (14, 3) and conf.shape == (14,)
    np.testing.assert_allclose(kp[K["pelvis"]], 0.0)
    np.testing.assert_allclose(kp[K["neck"]], [0.0, 0.0, 0.5])
    # z up; left at +y (facing the camera, the subject faces +x).
    np.testing.assert_allclose(kp[K["l_wrist"]], [0.0, 0.71, 0.5])
    np.testing.assert_allclose(kp[K["r_wrist"]], [0.0, -0.71, 0.5])
    np.testing.assert_allclose(kp[K["l_ankle"]], [0.0, 0.10, -0.82])
    for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
        assert kp[K[f"l_{part}"], 1] > kp[K[f"r_{part}"], 1]
    assert np.linalg.norm(kp[K["l_shoulder"]] - kp[K["l_elbow"]]) == pytest.approx(0.28)
    np.testing.assert_allclose(conf, 1.0)


def test_forward_is_towards_the_camera_and_matches_the_hips_frame():
    kp, _ = landmarks_to_keypoints(t_pose_facing_camera(arms_forward=True))
    # Body frame from the keypoints: y from r_hip to l_hip, x = y x z.
    y = kp[K["l_hip"]] - kp[K["r_hip"]]
    fwd = np.cross(y / np.linalg.norm(y), [0.0, 0.0, 1.0])
    np.testing.assert_allclose(fwd, [1.0, 0.0, 0.0])
    # The hands reach forwards (towards the camera) and the knees are in front of the hips.
    assert kp[K["l_wrist"]] @ fwd == pytest.approx(0.53)
    assert kp[K["r_wrist"]] @ fwd == pytest.approx(0.53)
    assert kp[K["l_knee"]] @ fwd > 0.0


def test_confidence_from_visibility():
    vis = np.full(33, 0.9)
    vis[23], vis[24] = 0.8, 0.3  # hips: the pelvis takes the lower one
    vis[15] = 0.1  # left wrist
    vis[16] = 1.7  # clipped to 1
    _, conf = landmarks_to_keypoints(t_pose_facing_camera(), vis)
    assert conf[K["pelvis"]] == pytest.approx(0.3)
    assert conf[K["l_hip"]] == pytest.approx(0.8)
    assert conf[K["l_wrist"]] == pytest.approx(0.1)
    assert conf[K["r_wrist"]] == pytest.approx(1.0)
    assert conf[K["neck"]] == pytest.approx(0.9)


def test_mirror_swaps_sides_and_reflects_y():
    lm = t_pose_facing_camera(arms_forward=True)
    lm[15] += (0.0, -0.2, 0.0)  # raise the left wrist only
    vis = np.linspace(0.2, 1.0, 33)
    kp, conf = landmarks_to_keypoints(lm, vis)
    mk, mconf = landmarks_to_keypoints(lm, vis, mirror=True)
    reflect = np.array([1.0, -1.0, 1.0])
    np.testing.assert_allclose(mk[K["r_wrist"]], kp[K["l_wrist"]] * reflect)
    np.testing.assert_allclose(mk[K["l_knee"]], kp[K["r_knee"]] * reflect)
    np.testing.assert_allclose(mk[K["neck"]], kp[K["neck"]] * reflect)
    assert mconf[K["r_wrist"]] == conf[K["l_wrist"]]
    # Still a consistent body: its left is at +y; the raised hand is now the right one.
    for part in ("shoulder", "hip", "knee"):
        assert mk[K[f"l_{part}"], 1] > mk[K[f"r_{part}"], 1]
    assert mk[K["r_wrist"], 2] > mk[K["l_wrist"], 2]


def test_sequences_and_motion_with_missing_keypoints():
    seq = np.stack([t_pose_facing_camera(), t_pose_facing_camera(arms_forward=True)])
    kp, conf = landmarks_to_keypoints(seq)
    assert kp.shape == (2, 14, 3) and conf.shape == (2, 14)
    vis = np.ones((2, 33))
    vis[1, 16] = 0.2  # right wrist barely visible in frame 1
    m = landmarks_to_motion(seq, 30.0, visibility=vis, min_visibility=0.5, source="cam0")
    assert m.frames == 2 and m.fps == 30.0 and m.source == "cam0"
    assert np.isnan(m.get("r_wrist")[1]).all() and np.isfinite(m.get("r_wrist")[0]).all()
    assert m.segments_present() == ("LA", "TK", "LL", "RL")


@pytest.mark.parametrize("lm, vis, match", [
    (np.zeros((32, 3)), None, r"shape \(32, 3\), expected \(33, 3\) or \(T, 33, 3\)"),
    (np.zeros((2, 33, 2)), None, r"shape \(2, 33, 2\)"),
    (np.full((33, 3), np.nan), None, "NaN or infinite"),
    (np.zeros((33, 3)), np.ones(32), r"visibility: shape \(32,\), expected \(33,\)"),
    (np.zeros((33, 3)), np.full(33, np.nan), "visibility: contains NaN"),
])
def test_bad_input(lm, vis, match):
    with pytest.raises(MotionFormatError, match=match):
        landmarks_to_keypoints(lm, vis)


def test_motion_needs_a_sequence():
    with pytest.raises(MotionFormatError, match=r"expected \(T, 33, 3\) for a motion"):
        landmarks_to_motion(np.zeros((33, 3)), 30.0)
