"""Robot catalog and models: profiles, FK agreement, sampling, bad profiles."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest
import torch

from xcontrol.errors import RobotModelError
from xcontrol.robots.catalog import known_robots, load_robot
from xcontrol.robots.profile import load_profile

ROBOTS = known_robots()

_TINY_URDF = """<robot name="tiny">
  <link name="base"/><link name="upper"/><link name="fore"/><link name="hand"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" velocity="1.5" effort="1"/></joint>
  <joint name="j2" type="revolute"><parent link="upper"/><child link="fore"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" velocity="1.5" effort="1"/></joint>
  <joint name="j3" type="continuous"><parent link="fore"/><child link="hand"/>
    <origin xyz="0.25 0 0" rpy="0.1 0.2 0.3"/><axis xyz="1 0 0"/>
    <limit velocity="2.0" effort="1"/></joint>
</robot>
"""


def _tiny_profile(tmp_path, **edits) -> str:
    (tmp_path / "tiny.urdf").write_text(_TINY_URDF)
    doc = {
        "keypoints": "{r_shoulder: base, r_elbow: fore, r_wrist: hand}",
        "segments": "{RA: [j1, j2, j3]}",
        "extra": "",
    }
    doc.update(edits)
    text = textwrap.dedent(f"""\
        name: tiny
        urdf: {{file: {tmp_path / 'tiny.urdf'}}}
        body_frame: {{link: base, rpy: [0, 0, 0]}}
        segments: {doc['segments']}
        keypoints: {doc['keypoints']}
        limits:
          position_margin: 0.05
          continuous_range: 3.0
          acceleration: {{default: 4.0, source: test}}
          jerk: {{default: 40.0, source: test}}
        {doc['extra']}
        """)
    path = tmp_path / "tiny.yaml"
    path.write_text(text)
    return str(path)


def test_catalog_has_the_required_robots():
    for name in ("tiago_dual", "kinova_gen3", "g1", "jvrc", "talos"):
        assert name in ROBOTS, f"missing profile configs/robots/{name}.yaml"
    assert len(ROBOTS) >= 6


@pytest.mark.parametrize("name", ROBOTS)
def test_single_pose_fk_agrees_with_pytorch_kinematics(name):
    model = load_robot(name, dtype=torch.float64)
    q = model.sample(200, torch.Generator().manual_seed(3))
    batched = model.keypoints(q).numpy()
    single = np.stack([model.keypoints_single(qq) for qq in q.numpy()])
    assert np.abs(batched - single).max() < 1e-6


@pytest.mark.parametrize("name", ROBOTS)
def test_sampling_stays_within_limits_and_home_is_valid(name):
    model = load_robot(name)
    q = model.sample(5000, torch.Generator().manual_seed(0)).double().numpy()
    lim = model.limits
    assert (q >= lim.lower - 1e-6).all() and (q <= lim.upper + 1e-6).all()
    assert (lim.lower >= lim.hardware_lower).all() and (lim.upper <= lim.hardware_upper).all()
    assert ((lim.lower <= model.home) & (model.home <= lim.upper)).all()
    # Samples cover the range (not stuck at a corner).
    assert (q.max(0) - q.min(0) > 0.9 * (lim.upper - lim.lower)).all()


@pytest.mark.parametrize("name", ROBOTS)
def test_body_frame_is_forward_left_up(name):
    model = load_robot(name, dtype=torch.float64)
    kp = model.keypoints_single(model.home)
    idx = {k: i for i, k in enumerate(model.keypoint_names)}
    if "l_shoulder" in idx and "r_shoulder" in idx:
        assert kp[idx["l_shoulder"], 1] > kp[idx["r_shoulder"], 1]
    if "l_hip" in idx and "r_hip" in idx:
        assert kp[idx["l_hip"], 1] > kp[idx["r_hip"], 1]
    if "neck" in idx and "pelvis" in idx:
        assert kp[idx["neck"], 2] > kp[idx["pelvis"], 2]
    if "l_ankle" in idx:
        assert kp[idx["l_ankle"], 2] < kp[idx["l_hip"], 2]
    feats = model.features(torch.tensor(model.home[None]))
    assert set(feats) == set(model.segment_names)
    for s in ("LA", "RA"):
        if s in feats:
            assert 0.0 < float(feats[s].ee.norm()) <= 1.0 + 1e-9
            assert model.arm_ratio[s] > 0.3


@pytest.mark.parametrize("name", ROBOTS)
def test_fk_is_differentiable(name):
    model = load_robot(name)
    q = model.sample(8).requires_grad_(True)
    model.keypoints(q).sum().backward()
    assert q.grad is not None and torch.isfinite(q.grad).all()


def test_unknown_robot_lists_the_known_ones():
    with pytest.raises(RobotModelError, match="known robots: .*tiago_dual"):
        load_robot("no_such_robot")


def test_a_new_robot_is_one_yaml_file(tmp_path, monkeypatch):
    path = _tiny_profile(tmp_path)
    monkeypatch.setenv("XCONTROL_ROBOT_PATH", str(tmp_path))
    assert "tiny" in known_robots()
    model = load_robot("tiny", dtype=torch.float64)
    assert model.joint_names == ("j1", "j2", "j3")
    assert model.arm_lengths["RA"][0] == pytest.approx(np.hypot(0.3, 0.1))
    # continuous joint bounded by continuous_range minus margin
    assert model.limits.upper[2] == pytest.approx(3.0 - 0.05)
    assert model.limits.hardware_velocity.tolist() == [1.5, 1.5, 2.0]
    assert load_profile(path).sha256 == model.profile.sha256


def test_profile_naming_a_missing_link_fails_with_file_and_link(tmp_path):
    path = _tiny_profile(tmp_path, keypoints="{r_shoulder: base, r_elbow: elbow_nope, "
                                             "r_wrist: hand}")
    with pytest.raises(RobotModelError, match=r"tiny\.yaml.*elbow_nope"):
        load_profile(path)


@pytest.mark.parametrize("edit,match", [
    ({"segments": "{RA: [j1, j2, jX]}"}, "joint 'jX' is not in"),
    ({"segments": "{XX: [j1]}"}, "unknown segment 'XX'"),
    ({"keypoints": "{r_shoulder: base, r_elbow: fore}"}, "needs keypoint"),
    ({"extra": "colour: red"}, "unknown key"),
    ({"extra": "home: {j2: 5.0}"}, "outside the limits"),
    ({"extra": "workspace: {RA: {min: [0, 0, 0], max: [-1, 1, 1]}}"}, "min < max"),
])
def test_bad_profiles_name_the_problem(tmp_path, edit, match):
    with pytest.raises(RobotModelError, match=match):
        load_profile(_tiny_profile(tmp_path, **edit))


def test_wrong_joint_batch_shape_is_rejected(tmp_path):
    from xcontrol.robots.model import RobotModel

    model = RobotModel(load_profile(_tiny_profile(tmp_path)))
    with pytest.raises(RobotModelError, match=r"expected joint batch \(B, 3\)"):
        model.keypoints(torch.zeros(2, 4))


@pytest.mark.parametrize("name", ROBOTS)
def test_drawing_skeleton_contains_the_keypoints(name):
    model = load_robot(name, dtype=torch.float64)
    q = model.sample(1, torch.Generator().manual_seed(1))[0].numpy()
    pos, parents = model.skeleton_single(q)
    assert len(pos) == len(parents) and parents[0] == -1
    assert all(0 <= p < i for i, p in enumerate(parents) if i > 0)
    for k in model.keypoints_single(q):
        assert np.min(np.linalg.norm(pos - k, axis=1)) < 1e-9
