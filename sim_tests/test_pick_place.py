"""``kinova_pick_place.yaml`` closed loop: the policy node runs a goal sequence on the mock
Kinova (real processes, loopback Zenoh) and reports every goal; with the shipped default models
every goal of the shipped sequence is reached within 2 cm of the *measured* end effector."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml

from conftest import REPO, Recorder, Running, config_data, deployment, probe_session
from xcontrol.bus import messages as msgs
from xcontrol.policy.goals import load_goal_sequence
from xcontrol.policy.runner import default_policy_checkpoint
from xcontrol.retarget.latent import default_checkpoint
from xcontrol.robots.catalog import load_robot
from xcontrol.testing import wait_until

pytestmark = pytest.mark.sim

KINOVA = load_robot("kinova_gen3")


def _run(cfg, n_results: int, timeout_s: float, then=None):
    keys = cfg.keys
    with Running(cfg) as sup, probe_session(cfg) as session:
        results = Recorder(session, keys.goal_result("kinova_gen3"), msgs.GoalResult)
        grippers = Recorder(session, keys.gripper("kinova_gen3"), msgs.GripperCommand)
        states = Recorder(session, keys.state("kinova_gen3"), msgs.JointState)
        assert wait_until(lambda: len(results.messages()) >= n_results, timeout_s), \
            [(r.goal_id, r.reached, r.reason) for r in results.messages()]
        if then is not None:
            then()
        out = results.messages(), grippers.messages(), (results.timed(), states.timed())
        for r in (results, grippers, states):
            r.close()
    return sup, out


def test_the_sequence_runs_and_every_goal_is_reported_on_the_mock(tiny, tmp_path):
    """With tiny models the reaches are inaccurate; what is checked is the sequencing, the
    gripper commands reaching the driver, and the reported distances being measured."""
    seq = tmp_path / "short.yaml"
    seq.write_text("name: short pick\nrobot: kinova_gen3\non_failure: continue\nsteps:\n"
                   "  - {reach: [0.50, -0.10, 0.40], frame: base, horizon: 0.8, hold: 0.1}\n"
                   "  - {gripper: close, hold: 0.2}\n"
                   "  - {reach: [0.35, 0.30, 0.40], frame: base, horizon: 0.8}\n"
                   "  - {gripper: open, hold: 0.2}\n")
    cfg = deployment(config_data("kinova_pick_place"), tiny, "kinova_pick_place.yaml")
    cfg = cfg.with_nodes(pick_place={"sequence": seq, "tolerance_m": 0.5, "settle_s": 0.3})
    data = config_data("kinova_pick_place", int(cfg.bus.listen[0].rsplit(":", 1)[1]))
    path = tmp_path / "pp.yaml"
    path.write_text(yaml.safe_dump(data))
    cli = []

    def goal_from_the_command_line() -> None:
        cli.append(subprocess.run(
            [sys.executable, "-m", "xcontrol", "goal", "kinova_gen3", "0.45", "0.0", "0.40",
             "--frame", "base", "--horizon", "0.6", "--wait", "--config", str(path)],
            capture_output=True, text=True, cwd=REPO, timeout=60))

    sup, (results, grippers, (timed_results, timed_states)) = _run(
        cfg, 4, 60.0, then=goal_from_the_command_line)
    out = cli[0]
    assert out.returncode in (0, 1), out.stderr[-2000:]   # 1: sent, but not reached
    assert out.stdout.startswith("goal ") and ("reached" in out.stdout or "FAILED" in out.stdout)
    cli_id = int(out.stdout.split()[1])
    assert [r.goal_id for r in results] == [0, 1, 2, 3, cli_id]
    assert (out.returncode == 0) == results[4].reached
    assert [r.reached for r in results[1::2]] == [True, True]
    assert [r.reason for r in results[1::2]] == ["gripper close", "gripper open"]
    for r in results[0::2]:
        assert r.reached == (r.final_distance_m <= 0.5), r
        assert r.reached or "measured end effector" in r.reason
    assert [g.close for g in grippers] == [True, False]
    summary = sup.result
    assert summary.exit_code == 0, summary.format()
    driver = dict(summary.nodes["driver_kinova_gen3"].stats.counters)
    assert driver["gripper_close"] == 1 and driver["gripper_open"] == 1
    policy = dict(summary.nodes["pick_place"].stats.counters)
    assert policy["goals_reached"] + policy["goals_failed"] == 5
    # Each reported distance is the measured end effector's when the goal finished.
    steps = load_goal_sequence(seq).steps
    for i in (0, 2):
        t_result = timed_results[i][0]
        q = next(m.positions for t, m in reversed(timed_states) if t <= t_result)
        dist = np.linalg.norm(_ee_base(np.array(q)) - np.array(steps[i].target))
        assert abs(dist - results[i].final_distance_m) < 0.02, (i, dist, results[i])


def _ee_base(q: np.ndarray) -> np.ndarray:
    """The flange in the Kinova's base frame [m] (p_base = R(rpy) p_body)."""
    from xcontrol.control.alignment import rpy_matrix

    return rpy_matrix(*KINOVA.profile.body_rpy) @ KINOVA.ee_single(q, "RA")


@pytest.mark.skipif(not (default_checkpoint().exists() and default_policy_checkpoint().exists()),
                    reason="the 2 cm check needs the shipped default models "
                           f"({default_checkpoint().name}, {default_policy_checkpoint().name} "
                           "in xcontrol/assets); tiny test models cannot reach 2 cm")
def test_the_shipped_pick_and_place_reaches_each_goal_within_2cm():
    cfg = deployment(config_data("kinova_pick_place"), None, "kinova_pick_place.yaml")
    seq = load_goal_sequence(cfg.nodes["pick_place"].config.sequence)
    sup, (results, grippers, _) = _run(cfg, len(seq.steps), 120.0)
    assert [r.goal_id for r in results] == list(range(len(seq.steps)))
    for step, r in zip(seq.steps, results, strict=True):
        assert r.reached, (step, r.final_distance_m, r.reason)
        assert r.final_distance_m <= 0.02, (step, r.final_distance_m)
    assert [g.close for g in grippers] == [True, False]
    assert sup.result.exit_code == 0
