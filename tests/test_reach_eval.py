"""``xcontrol eval reach``: trial sampling, the report and its JSON keys, refinement reported
both ways, bad arguments."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from tiny_models import tiny_models

from xcontrol.errors import XControlError
from xcontrol.evaluation.reach import evaluate_reach, format_report, sample_trials
from xcontrol.policy.runner import PolicyRunner

_KEYS = {"robot", "trials", "dtg_cm_mean", "dtg_cm_median", "dtg_cm_p95", "success_rate_1cm",
         "steps_per_s"}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_models(tmp_path_factory.getbasetemp())


def test_trials_start_anywhere_and_aim_at_reachable_goals(tiny):
    runner = PolicyRunner.from_checkpoints("tiago_dual", "left", checkpoint=tiny.latent,
                                           policy=tiny.policy)
    q0, goals = sample_trials(runner, 200, seed=4)
    lo, hi = runner.robot.limits.lower, runner.robot.limits.upper
    assert np.all(q0.numpy() >= lo - 1e-6) and np.all(q0.numpy() <= hi + 1e-6)
    # Goals are FK of poses that differ from the start only in the arm's joints: inside the
    # reach envelope of each start pose (tiago_dual has no trunk, so one envelope).
    centre, r_lo, r_hi = runner.reach_envelope(q0[0].double().numpy())
    dist = np.linalg.norm(goals.double().numpy() - centre, axis=1)
    assert np.all(dist <= r_hi * 1.02 + 0.01) and np.all(dist >= r_lo * 0.98 - 0.01)
    for i in range(0, 200, 40):
        runner.validate_goal(goals[i].double().numpy(), 1.0, "body", q0[i].double().numpy(),
                             check_workspace=False)
    q0b, goals_b = sample_trials(runner, 200, seed=4)
    assert torch.equal(q0, q0b) and torch.equal(goals, goals_b)


def test_report_measures_both_ways_with_refinement(tiny):
    runner = PolicyRunner.from_checkpoints("tiago_dual", checkpoint=tiny.latent,
                                           policy=tiny.policy)
    plain = evaluate_reach(runner, trials=24, seed=1, horizon_s=1.0, timed_runs=1)
    refined = evaluate_reach(runner, trials=24, seed=1, horizon_s=1.0, refine=True,
                             timed_runs=1)
    assert plain.policy_only is None and refined.policy_only is not None
    # Same trials: the policy-only figures of the refined run are the plain run's.
    assert refined.policy_only["dtg_cm_mean"] == pytest.approx(plain.dtg_cm_mean, rel=1e-4)
    assert refined.dtg_cm_mean <= plain.dtg_cm_mean and refined.dtg_cm_max <= plain.dtg_cm_max
    assert plain.dtg_cm_median <= plain.dtg_cm_p95 <= plain.dtg_cm_max
    assert 0.0 <= plain.success_rate_1cm <= refined.success_rate_1cm <= 1.0
    assert plain.steps == 50 and plain.steps_per_s > 0 and plain.batch_steps_per_s > 0
    assert plain.dtg_cm_mean < plain.start_cm_mean
    text = format_report(refined)
    assert "DTG" in text and "policy only" in text and "steps/s" in text
    with pytest.raises(XControlError, match="--trials must be an integer >= 1"):
        evaluate_reach(runner, trials=0)


def test_cli_json_has_the_documented_keys(tiny, capsys):
    from xcontrol.cli import main

    code = main(["eval", "reach", "--robot", "kinova_gen3", "--trials", "16", "--seed", "3",
                 "--horizon", "0.5", "--checkpoint", str(tiny.latent), "--policy",
                 str(tiny.policy), "--refine", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert _KEYS <= set(out)
    assert out["robot"] == "kinova_gen3" and out["trials"] == 16 and out["refine"] is True
    assert all(np.isfinite(out[k]) for k in _KEYS - {"robot", "trials"})
    assert set(out["policy_only"]) >= {"dtg_cm_mean", "success_rate_1cm"}
    assert out["checkpoint"] == str(tiny.latent) and out["policy"] == str(tiny.policy)


def test_cli_rejects_bad_arguments(tiny, capsys):
    from xcontrol.cli import main

    common = ["--checkpoint", str(tiny.latent), "--policy", str(tiny.policy)]
    assert main(["eval", "reach", "--robot", "kinova_gen3", "--arm", "left"] + common) == 2
    assert "has no LA arm" in capsys.readouterr().err
    assert main(["eval", "reach", "--robot", "tiago_dual", "--horizon", "0"] + common) == 2
    assert "--horizon must be finite and > 0" in capsys.readouterr().err
    assert main(["eval", "reach", "--robot", "g1"] + common) == 2
    assert "lacks robot(s) g1" in capsys.readouterr().err
