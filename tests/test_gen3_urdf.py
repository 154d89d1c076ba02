"""The Kinova Gen3 URDF shipped with xcontrol (``xcontrol/robots/descriptions/kinova_gen3.urdf``).

Checks it against two independent descriptions of the arm:

* the classic DH table of the Gen3 User Guide (p.205), as transcribed in
  /work/shared/facts/hardware.md section 1.2, implemented here in numpy with
  T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i);
* the joint types, limits and velocities of ros2_kortex ``gen3_macro.xacro`` (hardware.md 1.1),
  and the verified zero-pose ("candle") end-effector position (0, -0.0249, 1.1874) m.

Base frames: the DH chain starts with the fixed row ``base -> 1`` (alpha = pi, theta = 0); with it,
the DH base frame *is* base_link (the fixed transform base_link <- DH base is the identity). The
test does not assume that: it fits the rigid transform between the two end-effector point clouds
and checks the fit is the identity, then compares positions and orientations.
"""

from __future__ import annotations

import importlib.resources
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import pytorch_kinematics as pk
import torch

URDF = (Path(str(importlib.resources.files("xcontrol"))) / "robots" / "descriptions"
        / "kinova_gen3.urdf")
JOINTS = [f"joint_{i}" for i in range(1, 8)]
PI = np.pi

#: (alpha_i [rad], a_i [m], d_i [m], theta offset [rad], joint index or None), hardware.md 1.2.
DH_ROWS = [
    (PI, 0.0, 0.0, 0.0, None),          # base -> 1 (fixed)
    (PI / 2, 0.0, -0.2848, 0.0, 0),     # 1 -> 2, theta = q1
    (PI / 2, 0.0, -0.0118, PI, 1),      # 2 -> 3, theta = q2 + pi
    (PI / 2, 0.0, -0.4208, PI, 2),
    (PI / 2, 0.0, -0.0128, PI, 3),
    (PI / 2, 0.0, -0.3143, PI, 4),
    (PI / 2, 0.0, 0.0, PI, 5),
    (PI, 0.0, -0.1674, PI, 6),          # 7 -> interface
]


def _rz(t: np.ndarray) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    T = np.zeros(t.shape + (4, 4))
    T[..., 0, 0], T[..., 0, 1], T[..., 1, 0], T[..., 1, 1] = c, -s, s, c
    T[..., 2, 2] = T[..., 3, 3] = 1.0
    return T


def _rx(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _trans(x: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3], T[2, 3] = x, z
    return T


def dh_fk(q: np.ndarray) -> np.ndarray:
    """(N, 4, 4) interface frame in the DH base frame for (N, 7) joint angles [rad]."""
    T = np.broadcast_to(np.eye(4), (q.shape[0], 4, 4)).copy()
    for alpha, a, d, offset, i in DH_ROWS:
        theta = np.full(q.shape[0], offset) if i is None else q[:, i] + offset
        T = T @ _rz(theta) @ _trans(0.0, d) @ _trans(a, 0.0) @ _rx(alpha)
    return T


def urdf_fk(urdf_text: str, q: np.ndarray, link: str = "end_effector_link") -> np.ndarray:
    """(N, 4, 4) pose of ``link`` in base_link from the URDF, pytorch-kinematics in float64."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)  # pk builds the joint offsets in the default dtype
    try:
        chain = pk.build_chain_from_urdf(urdf_text).to(dtype=torch.float64)
    finally:
        torch.set_default_dtype(previous)
    assert chain.get_joint_parameter_names() == JOINTS
    frames = chain.forward_kinematics(torch.as_tensor(q, dtype=torch.float64))
    return frames[link].get_matrix().numpy()


def random_configs(n: int = 1000, seed: int = 7) -> np.ndarray:
    """(n, 7) joint angles inside the URDF limits (continuous joints within +-pi)."""
    hi = np.array([PI, 2.24, PI, 2.57, PI, 2.09, PI])
    return np.random.default_rng(seed).uniform(-hi, hi, size=(n, 7))


def fit_rigid(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R and translation t minimising |R src + t - dst| (Kabsch), points (N, 3)."""
    cs, cd = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (dst - cd))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cd - R @ cs


@pytest.fixture(scope="module")
def urdf_text() -> str:
    return URDF.read_text()


def test_zero_pose_puts_the_end_effector_at_the_candle_position(urdf_text):
    T = urdf_fk(urdf_text, np.zeros((1, 7)))[0]
    np.testing.assert_allclose(T[:3, 3], [0.0, -0.0249, 1.1874], atol=1e-3)
    # Candle: the flange faces straight up, its frame aligned with base_link.
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-3)


def test_urdf_matches_the_user_guide_dh_table(urdf_text):
    q = random_configs()
    T_urdf = urdf_fk(urdf_text, q)
    T_dh = dh_fk(q)
    # The fixed transform base_link <- DH base: fitted, and it is the identity.
    R, t = fit_rigid(T_dh[:, :3, 3], T_urdf[:, :3, 3])
    np.testing.assert_allclose(R, np.eye(3), atol=1e-3)
    np.testing.assert_allclose(t, np.zeros(3), atol=1e-3)
    pos_err = np.linalg.norm(T_urdf[:, :3, 3] - T_dh[:, :3, 3], axis=1)
    assert pos_err.max() < 1e-3, f"max position error {pos_err.max() * 1e3:.3f} mm"
    # Orientation of end_effector_link equals the DH interface frame.
    R_rel = np.einsum("nji,njk->nik", T_dh[:, :3, :3], T_urdf[:, :3, :3])
    angle = np.arccos(np.clip((np.trace(R_rel, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert angle.max() < 1e-3, f"max orientation error {angle.max():.2e} rad"


def test_dh_comparison_detects_a_1_cm_error_in_one_joint_origin(urdf_text):
    # A wrong origin (joint_4 moved 1 cm along the upper arm) must fail the 1 mm check above.
    bad = urdf_text.replace('xyz="0 0.006375 -0.21038"', 'xyz="0 0.006375 -0.22038"')
    assert bad != urdf_text
    q = random_configs(200, seed=1)
    err = np.linalg.norm(urdf_fk(bad, q)[:, :3, 3] - dh_fk(q)[:, :3, 3], axis=1)
    assert err.max() > 5e-3


def test_joint_types_limits_and_velocities_follow_ros2_kortex(urdf_text):
    root = ET.fromstring(urdf_text)
    joints = {j.get("name"): j for j in root.findall("joint")}
    expected = {  # hardware.md 1.1: type, +-limit [rad], velocity [rad/s], effort [N m]
        "joint_1": ("continuous", None, 1.3963, 39.0),
        "joint_2": ("revolute", 2.24, 1.3963, 39.0),
        "joint_3": ("continuous", None, 1.3963, 39.0),
        "joint_4": ("revolute", 2.57, 1.3963, 39.0),
        "joint_5": ("continuous", None, 1.2218, 9.0),
        "joint_6": ("revolute", 2.09, 1.2218, 9.0),
        "joint_7": ("continuous", None, 1.2218, 9.0),
    }
    for name, (jtype, lim, vel, effort) in expected.items():
        el = joints[name]
        assert el.get("type") == jtype, name
        assert el.find("axis").get("xyz") == "0 0 1", name
        limit = el.find("limit")
        assert float(limit.get("velocity")) == vel, name
        assert float(limit.get("effort")) == effort, name
        if lim is None:
            assert limit.get("lower") is None and limit.get("upper") is None, name
        else:
            assert (float(limit.get("lower")), float(limit.get("upper"))) == (-lim, lim), name
    assert joints["end_effector"].get("type") == "fixed"
    links = {link.get("name") for link in root.findall("link")}
    assert links == {"base_link", "shoulder_link", "half_arm_1_link", "half_arm_2_link",
                     "forearm_link", "spherical_wrist_1_link", "spherical_wrist_2_link",
                     "bracelet_link", "end_effector_link"}
    # Every link that carries mass has a full inertial block (parsers need mass and inertia).
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is not None:
            assert float(inertial.find("mass").get("value")) > 0
            assert len(inertial.find("inertia").attrib) == 6


def test_profile_maps_the_candle_to_forward_and_bounds_the_continuous_joints():
    from xcontrol.robots.catalog import load_robot

    model = load_robot("kinova_gen3", dtype=torch.float64)
    assert model.joint_names == tuple(JOINTS)
    kp = dict(zip(model.keypoint_names, model.keypoints_single(np.zeros(7)), strict=True))
    # Body frame = base_link pitched -90 deg: the candle (base +z) is straight forward (body +x).
    np.testing.assert_allclose(kp["r_wrist"], [1.1874, -0.0249, 0.0], atol=1e-3)
    np.testing.assert_allclose(kp["r_shoulder"], [0.2848, -0.0054, 0.0], atol=1e-3)
    # Reaching out over the table along base +x is "down" for the human arm (body -z).
    q = np.zeros(7)
    q[1] = np.pi / 2 - 0.05  # positive joint_2 tilts the straight arm towards base +x
    wrist = model.ee_single(q, "RA")
    assert wrist[2] < -0.8 and abs(wrist[0] - 0.28) < 0.1
    lim = model.limits
    for i in (0, 2, 4, 6):  # continuous joints: +-(pi - margin)
        assert lim.upper[i] == pytest.approx(np.pi - 0.05)
        assert lim.lower[i] == pytest.approx(-np.pi + 0.05)
    np.testing.assert_allclose(lim.upper[[1, 3, 5]], [2.24 - 0.05, 2.57 - 0.05, 2.09 - 0.05])
    assert lim.acceleration.tolist() == [8.6] * 7
