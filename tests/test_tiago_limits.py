"""TIAGo++ arm limits: what ``configs/robots/tiago_dual.yaml`` yields through the profile loader,
against PAL's values as listed in /work/shared/facts/hardware.md section 2.2 (tiago_robot /
tiago_dual_robot humble-devel xacros).

The example-robot-data URDF is the wrist-2010 variant with the Schunk F/T sensor, so
arm_*_6_joint is the +-81 deg (1.4137 rad) variant of the table.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from xcontrol.errors import RobotModelError
from xcontrol.robots.profile import find_profile, load_profile

DEG = math.pi / 180.0
#: hardware.md 2.2, per arm joint 1..7: lower [rad], upper [rad], velocity [rad/s].
PAL_ARM = [
    (-67.5 * DEG, 90.0 * DEG, 1.95),
    (-67.5 * DEG, 90.0 * DEG, 1.95),
    (-45.0 * DEG, 225.0 * DEG, 2.35),
    (-22.5 * DEG, 135.0 * DEG, 2.35),
    (-120.0 * DEG, 120.0 * DEG, 1.95),
    (-81.0 * DEG, 81.0 * DEG, 1.76),
    (-120.0 * DEG, 120.0 * DEG, 1.76),
]
# PAL safety_controller soft-limit eps: 0.07 rad on arm joints 1-4, 0.02 rad on wrist joints 5-7.
MARGIN = np.array([0.07, 0.07, 0.07, 0.07, 0.02, 0.02, 0.02])


@pytest.fixture(scope="module")
def profile():
    return load_profile("tiago_dual")


def test_profile_commands_exactly_the_two_arms_in_order(profile):
    names = [f"arm_{side}_{i}_joint" for side in ("left", "right") for i in range(1, 8)]
    assert profile.joint_names == tuple(names)
    assert profile.segment_names == ("LA", "RA")


@pytest.mark.parametrize("side", ["left", "right"])
def test_arm_limits_match_pal_before_the_margin(profile, side):
    lim = profile.limits.subset([f"arm_{side}_{i}_joint" for i in range(1, 8)])
    lower, upper, velocity = (np.array(col) for col in zip(*PAL_ARM, strict=True))
    np.testing.assert_allclose(lim.hardware_lower, lower, atol=1e-3)
    np.testing.assert_allclose(lim.hardware_upper, upper, atol=1e-3)
    np.testing.assert_allclose(lim.hardware_velocity, velocity, rtol=0, atol=1e-9)
    # What xcontrol commands: inside PAL's soft limits on every joint, full URDF velocity.
    np.testing.assert_allclose(lim.lower, lim.hardware_lower + MARGIN, atol=1e-12)
    np.testing.assert_allclose(lim.upper, lim.hardware_upper - MARGIN, atol=1e-12)
    np.testing.assert_allclose(lim.velocity, velocity, atol=1e-9)
    assert (lim.acceleration > 0).all() and (lim.jerk > 0).all()
    assert "safety_controller" in profile.limits.sources["position"]


def test_home_lies_inside_the_margin_and_the_torso_is_held(profile):
    lim = profile.limits
    home = np.array([profile.home[j] for j in lim.names])
    assert ((lim.lower <= home) & (home <= lim.upper)).all()
    assert profile.fixed_joints["torso_lift_joint"] == pytest.approx(0.15)
    assert "torso_lift_joint" not in profile.joint_names


def test_a_home_inside_the_soft_limit_zone_is_rejected(tmp_path: Path):
    # PAL's play_motion home has arm_*_6_joint = 1.3898 rad, 0.024 rad from the 1.4137 rad URDF
    # limit: inside the 0.02 rad wrist margin. 1.40 would be inside PAL's soft-limit zone.
    text = find_profile("tiago_dual").read_text()
    assert "arm_left_6_joint: 1.3898\n" in text
    bad = tmp_path / "tiago_dual.yaml"
    bad.write_text(text.replace("arm_left_6_joint: 1.3898\n", "arm_left_6_joint: 1.40\n"))
    with pytest.raises(RobotModelError, match=r"tiago_dual\.yaml.*arm_left_6_joint.*outside"):
        load_profile(bad)
