"""``xcontrol eval teleop``: the shipped models driving the mock robots through the retarget
node's code and the driver hosts follow real and generated human motion (the floors of the
teleoperation acceptance: every target applied, no hold, no step above the velocity limit)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from xcontrol.errors import XControlError
from xcontrol.evaluation.teleop import evaluate_teleop, load_teleop_motion
from xcontrol.human.synthetic import reaching_motion

REPO = Path(__file__).resolve().parents[1]
KEYS = {"motion", "robot", "targets", "applied_pct", "projected_pct", "refused",
        "stale_holds", "held_pct", "max_step_over_vmax", "wrist_err_rms_m", "wrist_err_p95_m",
        "applied_err_rms_m"}


def assert_follows(result) -> None:
    assert result.targets > 0
    assert result.applied_pct >= 99.0, result
    assert result.stale_holds == 0, result
    assert result.held_pct <= 1.0, result
    assert result.max_step_over_vmax <= 1.0, result
    assert result.refused == {}, result


def test_a_generated_operator_is_followed_by_both_robots() -> None:
    motion = reaching_motion(2, 30.0, seed=3)
    results = evaluate_teleop(motion, ("tiago_dual", "kinova_gen3"))
    assert [r.robot for r in results] == ["tiago_dual", "kinova_gen3"]
    for r in results:
        assert_follows(r)
        # A calm operator: the robot reaches it and follows with a lag close to an ideal
        # follower's (one limited only by the velocity, acceleration and jerk limits).
        assert math.isfinite(r.reached_s) and r.reached_s < motion.duration_s
        assert r.applied_lag_rms_m <= r.ideal_lag_rms_m + 0.1, r
        assert math.isfinite(r.limb_deg_applied) and math.isfinite(r.nds_applied)


def test_the_velocity_scale_bounds_the_published_steps() -> None:
    """At half speed every published step stays within half the profile's limit: the step
    bound is the deployment's, as the driver host enforces it."""
    results = evaluate_teleop(reaching_motion(1, 30.0, seed=5), ("kinova_gen3",),
                              velocity_scale=0.5)
    assert_follows(results[0])


@pytest.mark.parametrize("clip", ["131_01_scaled.bvh", "13_17_part.bvh"])
def test_real_motion_is_followed(shared_data: Path, clip: str) -> None:
    """A CMU clip (131_01 is tuned on, 13_17 boxing never was) at 30 Hz."""
    motion = load_teleop_motion(str(shared_data / "cmu_mocap" / clip))
    for r in evaluate_teleop(motion, ("tiago_dual", "kinova_gen3")):
        assert_follows(r)


def test_cli_json_has_every_field_and_refuses_bad_arguments() -> None:
    out = subprocess.run([sys.executable, "-m", "xcontrol", "eval", "teleop", "--motion",
                          "synthetic:4", "--robots", "kinova_gen3", "--json"],
                         capture_output=True, text=True, cwd=REPO, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = json.loads(out.stdout)["results"]
    assert len(rows) == 1 and KEYS <= set(rows[0])
    assert rows[0]["robot"] == "kinova_gen3" and rows[0]["applied_pct"] >= 99.0
    bad = subprocess.run([sys.executable, "-m", "xcontrol", "eval", "teleop", "--motion",
                          "synthetic", "--segments", "kinova_gen3=XX"],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert bad.returncode != 0 and "--segments" in bad.stderr
    with pytest.raises(XControlError, match="seed after 'synthetic:'"):
        load_teleop_motion("synthetic:x")
