"""HumanML3D new_joints reading: the real sample, axes, handedness and bad files."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from xcontrol.errors import MotionFormatError
from xcontrol.human.humanml3d import (
    SMPL_JOINTS,
    humanml3d_to_keypoints,
    load_humanml3d,
    load_humanml3d_folder,
)
from xcontrol.representation.skeleton import KEYPOINTS

K = {k: i for i, k in enumerate(KEYPOINTS)}
J = {k: i for i, k in enumerate(SMPL_JOINTS)}


def _sample(shared_data: Path) -> Path:
    return shared_data / "humanml3d_sample" / "012314_new_joints.npy"


def test_sample_loads_with_plausible_limbs(shared_data: Path):
    m = load_humanml3d(_sample(shared_data))
    assert m.frames == 170 and m.fps == 20.0 and m.names == KEYPOINTS
    assert m.duration_s == pytest.approx(169 / 20.0)
    assert m.segments_present() == ("LA", "RA", "TK", "LL", "RL")
    for a, b, lo, hi in [("l_shoulder", "l_elbow", 0.2, 0.4), ("r_shoulder", "r_elbow", 0.2, 0.4),
                         ("l_elbow", "l_wrist", 0.18, 0.35), ("l_hip", "l_knee", 0.3, 0.5),
                         ("l_knee", "l_ankle", 0.3, 0.5), ("pelvis", "neck", 0.4, 0.7)]:
        d = np.linalg.norm(m.get(a) - m.get(b), axis=-1)
        assert lo < d.mean() < hi, (a, b, d.mean())


def test_sample_is_z_up_with_the_subjects_own_left_at_plus_y(shared_data: Path):
    raw = np.load(_sample(shared_data)).astype(np.float64)
    m = load_humanml3d(_sample(shared_data))
    kp = m.keypoints
    # The axis map is (x, y, z)_world = (z, x, y)_HumanML3D.
    np.testing.assert_allclose(kp[:, K["l_wrist"]], raw[:, J["l_wrist"]][:, [2, 0, 1]])
    # z up: the pelvis is ~0.8-1 m above the ankles, the neck above the pelvis.
    assert 0.6 < np.median(kp[:, K["pelvis"], 2] - kp[:, K["l_ankle"], 2]) < 1.1
    assert (kp[:, K["neck"], 2] > kp[:, K["pelvis"], 2]).all()
    # HumanML3D starts facing +Z, i.e. +x here, with the left hip at +y.
    assert kp[0, K["l_hip"], 1] > kp[0, K["r_hip"], 1]
    # An independent anatomical cue: the feet (SMPL foot joints, not keypoints) point forward
    # of the ankles, along the body's forward x = y x z from the hips, in nearly every frame.
    y = kp[:, K["l_hip"]] - kp[:, K["r_hip"]]
    y[:, 2] = 0.0
    fwd = np.cross(y / np.linalg.norm(y, axis=-1, keepdims=True), [0.0, 0.0, 1.0])
    for s in "lr":
        toe = (raw[:, J[f"{s}_foot"]] - raw[:, J[f"{s}_ankle"]])[:, [2, 0, 1]]
        assert ((toe * fwd).sum(-1) > 0).mean() > 0.9, s


def test_bad_arrays_name_file_and_shape(tmp_path: Path):
    cases = {
        "joints21.npy": (np.zeros((10, 21, 3), np.float32), r"shape \(10, 21, 3\), expected "
                                                            r"\(T, 22, 3\)"),
        "ints.npy": (np.zeros((10, 22, 3), np.int64), "dtype int64, expected a float"),
        "flat.npy": (np.zeros((10, 263), np.float32), "looks like new_joint_vecs"),
        "empty.npy": (np.zeros((0, 22, 3), np.float32), "no frames"),
    }
    nan = np.zeros((10, 22, 3), np.float32)
    nan[4, 7, 1] = np.nan
    cases["nan.npy"] = (nan, r"NaN or infinite values \(first at index \(4, 7, 1\)")
    for name, (arr, match) in cases.items():
        path = tmp_path / name
        np.save(path, arr)
        with pytest.raises(MotionFormatError, match=match) as e:
            load_humanml3d(path)
        assert str(e.value).startswith(str(path)), name
    (tmp_path / "text.npy").write_text("hello")
    with pytest.raises(MotionFormatError, match="text.npy: not a readable .npy"):
        load_humanml3d(tmp_path / "text.npy")
    with pytest.raises(MotionFormatError, match="missing.npy: no such file"):
        load_humanml3d(tmp_path / "missing.npy")


def test_array_conversion_accepts_batches():
    joints = np.random.default_rng(0).normal(size=(2, 5, 22, 3))
    kp = humanml3d_to_keypoints(joints)
    assert kp.shape == (2, 5, 14, 3)
    np.testing.assert_array_equal(kp[1, 3, K["neck"]], joints[1, 3, J["neck"]][[2, 0, 1]])
    with pytest.raises(MotionFormatError, match=r"shape \(5, 24, 3\)"):
        humanml3d_to_keypoints(np.zeros((5, 24, 3)))


def test_folder_loading(shared_data: Path, tmp_path: Path):
    sample = np.load(_sample(shared_data))
    for i in range(3):
        np.save(tmp_path / f"00{i}.npy", sample[: 50 + 10 * i])
    motions = load_humanml3d_folder(tmp_path)
    assert [m.frames for m in motions] == [50, 60, 70]
    assert [Path(m.source).name for m in motions] == ["000.npy", "001.npy", "002.npy"]
    assert [m.frames for m in load_humanml3d_folder(tmp_path, limit=2)] == [50, 60]
    np.save(tmp_path / "001b.npy", np.zeros((4, 21, 3), np.float32))
    with pytest.raises(MotionFormatError, match=r"001b.npy: .*shape \(4, 21, 3\)"):
        load_humanml3d_folder(tmp_path)
    assert len(load_humanml3d_folder(tmp_path, skip_invalid=True)) == 3
    with pytest.raises(MotionFormatError, match="limit -1 must be >= 0"):
        load_humanml3d_folder(tmp_path, limit=-1)


def test_folder_errors(shared_data: Path, tmp_path: Path):
    with pytest.raises(MotionFormatError, match="no .npy files"):
        load_humanml3d_folder(tmp_path)
    with pytest.raises(MotionFormatError, match="nowhere: no such folder"):
        load_humanml3d_folder(tmp_path / "nowhere")
    # The shared sample folder also holds the 263-d feature file: it fails by name.
    folder = tmp_path / "hml"
    shutil.copytree(shared_data / "humanml3d_sample", folder)
    with pytest.raises(MotionFormatError, match=r"012314_new_joint_vecs.npy: .*\(170, 263\)"):
        load_humanml3d_folder(folder)
