"""Goal sequences: strict parsing naming the step and field, validation before anything moves,
offline execution with gripper / step arrays, and the shipped pick-and-place file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from tiny_models import tiny_models

from xcontrol.errors import GoalError
from xcontrol.policy.goals import (
    GripperStep,
    ReachStep,
    load_goal_sequence,
    parse_goal_sequence,
    run_sequence,
    runners_for,
    validate_sequence,
)
from xcontrol.retarget.trajectory import JointTrajectory

REPO = Path(__file__).resolve().parents[1]
PICK_PLACE = REPO / "configs" / "goals" / "pick_place_kinova.yaml"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_models(tmp_path_factory.getbasetemp())


def _reach(**kw):
    step = {"reach": [0.4, -0.3, -0.2], "horizon": 1.0}
    step.update(kw)
    return step


def test_parse_reach_and_gripper_steps_and_round_trip():
    seq = parse_goal_sequence({"name": "demo", "robot": "tiago_dual", "on_failure": "continue",
                               "steps": [_reach(frame="body", arm="left", hold=0.5,
                                                tolerance=0.02),
                                         {"gripper": "close", "arm": "left"}]})
    a, b = seq.steps
    assert isinstance(a, ReachStep) and isinstance(b, GripperStep)
    assert a.target == (0.4, -0.3, -0.2) and a.frame == "body" and a.segment == "LA"
    assert a.hold_s == 0.5 and a.tolerance_m == 0.02 and a.horizon_s == 1.0
    assert b.action == "close" and b.hold_s == 0.0 and seq.arms == ("LA",)
    again = parse_goal_sequence(json.loads(json.dumps(seq.to_dict())))
    assert again.steps == seq.steps and again.on_failure == "continue"
    # A bare list of steps is a sequence too; defaults: base frame, right arm.
    bare = parse_goal_sequence([_reach()])
    assert bare.steps[0].frame == "base" and bare.steps[0].arm == "right"


@pytest.mark.parametrize("steps, match", [
    ([_reach(), {"reach": [0.3, 0.0, 0.0]}], r"steps\[1\]\.horizon: missing"),
    ([_reach(horizon=-1.0)], r"steps\[0\]\.horizon: must be > 0 \[s\], got -1\.0"),
    ([_reach(horizon=0)], r"steps\[0\]\.horizon: must be > 0"),
    ([_reach(horizon=float("nan"))], r"steps\[0\]\.horizon: must be finite"),
    ([_reach(horizon="soon")], r"steps\[0\]\.horizon: must be a number"),
    ([_reach(), _reach(reach=[0.1, float("nan"), 0.0])], r"steps\[1\]\.reach\[1\]: must be finite"),
    ([_reach(reach=[0.1, 0.2])], r"steps\[0\]\.reach: must be 3 numbers"),
    ([_reach(reach=[0.1, True, 0.2])], r"steps\[0\]\.reach\[1\]: must be a number"),
    ([_reach(speed=2)], r"steps\[0\]: unknown key\(s\) 'speed'; allowed: reach, frame"),
    ([_reach(arm="middle")], r"steps\[0\]\.arm: unknown arm 'middle'; valid: right, left"),
    ([_reach(hold=-0.1)], r"steps\[0\]\.hold: must be >= 0"),
    ([_reach(frame="")], r"steps\[0\]\.frame: must be a frame name"),
    ([_reach(frame=3)], r"steps\[0\]\.frame: must be a frame name"),
    ([_reach(tolerance=0)], r"steps\[0\]\.tolerance: must be > 0"),
    ([_reach(), _reach(), {"gripper": "grab"}], r"steps\[2\]\.gripper: unknown action 'grab'"),
    ([{"gripper": "open", "horizon": 1.0}], r"steps\[0\]: unknown key\(s\) 'horizon'"),
    ([{"reach": [0, 0, 0], "gripper": "open", "horizon": 1}], r"steps\[0\]: has both"),
    ([{"hold": 1.0}], r"steps\[0\]: needs 'reach' or 'gripper'"),
    (["reach there"], r"steps\[0\]: a step must be a mapping"),
    ([], "steps must be a non-empty list"),
])
def test_bad_steps_are_rejected_naming_the_step_and_field(steps, match):
    with pytest.raises(GoalError, match=match):
        parse_goal_sequence({"steps": steps}, "seq.yaml:")


def test_bad_top_level_is_rejected():
    with pytest.raises(GoalError, match=r"unknown key\(s\) 'stpes'"):
        parse_goal_sequence({"stpes": []})
    with pytest.raises(GoalError, match="missing 'steps'"):
        parse_goal_sequence({"name": "x"})
    with pytest.raises(GoalError, match="on_failure 'retry' is not one of stop, continue"):
        parse_goal_sequence({"on_failure": "retry", "steps": [_reach()]})


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(GoalError, match="goal sequence file not found"):
        load_goal_sequence(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("steps: [reach: [1, 2\n")
    with pytest.raises(GoalError, match=r"bad\.yaml: malformed YAML"):
        load_goal_sequence(bad)
    bad.write_text("steps:\n  - {reach: [0.1, 0.1, .nan], horizon: 1}\n")
    with pytest.raises(GoalError, match=r"bad\.yaml: steps\[0\]\.reach\[2\]: must be finite"):
        load_goal_sequence(bad)


def test_shipped_pick_and_place_validates_on_kinova(tiny):
    seq = load_goal_sequence(PICK_PLACE)
    kinds = [type(s).__name__ for s in seq.steps]
    assert kinds.count("GripperStep") == 2 and seq.robot == "kinova_gen3"
    runners = runners_for("kinova_gen3", checkpoint=tiny.latent, policy=tiny.policy)
    assert set(runners) == {"RA"}
    goals = validate_sequence(seq, runners, runners["RA"].robot.home, robot="kinova_gen3")
    assert sum(g is not None for g in goals) == 6
    with pytest.raises(GoalError, match="is written for robot 'kinova_gen3', not 'tiago_dual'"):
        validate_sequence(seq, runners, runners["RA"].robot.home, robot="tiago_dual")


def test_invalid_goals_stop_the_run_before_anything_moves(tiny):
    runners = runners_for("tiago_dual", checkpoint=tiny.latent, policy=tiny.policy)
    far = parse_goal_sequence([_reach(frame="body"), {"gripper": "close"},
                               _reach(reach=[2.0, -0.2, 0.0], frame="body")], "s.yaml:")
    with pytest.raises(GoalError, match=r"s\.yaml: steps\[2\]: goal .* is unreachable"):
        run_sequence(far, runners)
    shelf = parse_goal_sequence([_reach(frame="shelf")], "s.yaml:")
    with pytest.raises(GoalError, match=r"steps\[0\]: unknown goal frame 'shelf'"):
        run_sequence(shelf, runners)
    kinova = runners_for("kinova_gen3", checkpoint=tiny.latent, policy=tiny.policy)
    left = parse_goal_sequence([{"gripper": "open", "arm": "left"}], "s.yaml:")
    with pytest.raises(GoalError, match=r"steps\[0\]\.arm: 'left' is not available"):
        run_sequence(left, kinova)


def test_gripper_steps_close_and_open_the_named_arm(tiny):
    runners = runners_for("tiago_dual", checkpoint=tiny.latent, policy=tiny.policy)
    seq = parse_goal_sequence({"steps": [{"gripper": "close", "arm": "left", "hold": 0.1},
                                         {"gripper": "open", "arm": "left"}]})
    res = run_sequence(seq, runners)
    grip = res.trajectory.extra["gripper"]
    (a, b), (c, d) = [r.frames for r in res.steps]
    np.testing.assert_array_equal(grip[a:b, 0], 1.0)             # left closed during step 0
    np.testing.assert_array_equal(grip[c:d, 0], 0.0)             # and opened by step 1
    np.testing.assert_array_equal(grip[:, 1], 0.0)               # the right hand never moved


def test_run_sequence_writes_gripper_and_step_arrays(tiny, tmp_path):
    runners = runners_for("tiago_dual", checkpoint=tiny.latent, policy=tiny.policy)
    home = runners["RA"].robot.home
    ee_r, ee_l = runners["RA"].ee(home), runners["LA"].ee(home)
    seq = parse_goal_sequence({"on_failure": "continue", "steps": [
        {"reach": (ee_r + [0.1, 0.0, 0.1]).tolist(), "frame": "body", "horizon": 0.6,
         "hold": 0.1, "tolerance": 0.05},
        {"gripper": "close", "hold": 0.2},
        {"reach": (ee_l + [0.1, 0.0, 0.1]).tolist(), "frame": "body", "horizon": 0.4,
         "arm": "left", "tolerance": 0.05},
        {"gripper": "open", "arm": "left"},
    ]})
    res = run_sequence(seq, runners, refine=True)
    traj = res.trajectory
    rate = runners["RA"].rate_hz
    s = res.steps
    assert [r.status for r in s] == ["reached", "done", "reached", "done"]
    # Frames: start, 30 + 5 (hold), 10 gripper, 20, 1 gripper.
    assert traj.frames == 1 + 35 + 10 + 20 + 1
    assert [r.frames for r in s] == [(1, 36), (36, 46), (46, 66), (66, 67)]
    np.testing.assert_allclose(np.diff(traj.t), 1.0 / rate)
    grip = traj.extra["gripper"]
    assert grip.shape == (traj.frames, 2)
    np.testing.assert_array_equal(grip[:36], 0.0)
    np.testing.assert_array_equal(grip[36:, 1], 1.0)            # right closed from step 1 on
    np.testing.assert_array_equal(grip[:66, 0], 0.0)
    np.testing.assert_array_equal(grip[66:, 0], 0.0)            # left opened (was open)
    np.testing.assert_array_equal(traj.extra["step"][:2], [-1, 0])
    np.testing.assert_array_equal(traj.extra["step_status"], [1, 1, 1, 1])
    # Each reach's reported error is the FK of its last moving frame.
    for r, runner in ((s[0], runners["RA"]), (s[2], runners["LA"])):
        last = r.frames[0] + int(round(seq.steps[r.index].horizon_s * rate)) - 1
        assert np.linalg.norm(runner.ee(traj.q[last]) - np.array(r.goal_body)) == \
            pytest.approx(r.error_m, abs=1e-9)
    # The left reach did not move the right arm.
    ra = runners["RA"].joints
    np.testing.assert_array_equal(traj.q[46:66, ra], np.repeat(traj.q[45:46, ra], 20, axis=0))
    out = traj.save(tmp_path / "seq.npz")
    back = JointTrajectory.load(out)
    assert back.method == "policy" and set(back.extra) == {"gripper", "step", "step_status",
                                                           "step_error_m"}
    assert np.isnan(back.extra["step_error_m"][1]) and back.extra["step_error_m"][0] < 0.05


def test_a_failed_reach_skips_the_rest_unless_continue(tiny):
    runners = runners_for("kinova_gen3", checkpoint=tiny.latent, policy=tiny.policy)
    home = runners["RA"].robot.home
    goal = (runners["RA"].ee(home) + [0.0, 0.15, 0.0]).tolist()
    steps = [{"reach": goal, "frame": "body", "horizon": 0.2, "tolerance": 1e-6},
             {"gripper": "close"}]
    res = run_sequence(parse_goal_sequence({"steps": steps}), runners)
    assert [r.status for r in res.steps] == ["failed", "skipped"] and not res.ok
    np.testing.assert_array_equal(res.trajectory.extra["step_status"], [0, -1])
    assert res.trajectory.frames == 1 + 10
    res = run_sequence(parse_goal_sequence({"steps": steps, "on_failure": "continue"}), runners)
    assert [r.status for r in res.steps] == ["failed", "done"]


def test_cli_goals_check_and_run(tiny, tmp_path, capsys):
    from xcontrol.cli import main

    common = ["--checkpoint", str(tiny.latent), "--policy", str(tiny.policy)]
    assert main(["goals", "check", str(PICK_PLACE)]) == 0
    assert main(["goals", "check", str(PICK_PLACE), "--robot", "kinova_gen3"] + common) == 0
    assert "valid on kinova_gen3" in capsys.readouterr().out
    out = tmp_path / "pp.npz"
    code = main(["goals", "run", str(PICK_PLACE), "--robot", "kinova_gen3", "--out", str(out),
                 "--refine", "--json"] + common)
    report = json.loads(capsys.readouterr().out)
    assert code == (0 if report["ok"] else 1)
    assert len(report["steps"]) == 8 and out.exists()
    traj = JointTrajectory.load(out)
    assert traj.robot == "kinova_gen3" and traj.extra["gripper"].shape == (traj.frames, 2)
    assert main(["goals", "run", str(PICK_PLACE), "--robot", "kinova_gen3", "--out", str(out)]
                + common) == 2
    assert "already exists" in capsys.readouterr().err


@pytest.mark.parametrize("horizon", [1e300, 61.0])
def test_an_absurd_horizon_is_refused_before_anything_is_allocated(tiny, horizon):
    """A finite but huge horizon would allocate one rollout step per control period of it."""
    with pytest.raises(GoalError, match=r"steps\[0\]\.horizon: must be at most 60"):
        parse_goal_sequence([_reach(horizon=horizon)], "s.yaml:")
    runners = runners_for("tiago_dual", checkpoint=tiny.latent, policy=tiny.policy)
    runner = runners["RA"]
    with pytest.raises(GoalError, match=r"horizon must be in \(0, 60\]"):
        runner.run(runner.robot.home, [0.4, -0.3, -0.2], horizon, "body")
