"""The autoregressive goal-reaching loop: it reaches, the refinement never hurts, bad goals are
rejected, frames resolve, and the fused fast path equals the model."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tiny_models import tiny_models

from xcontrol.errors import CheckpointError, GoalError, XControlError
from xcontrol.model.checkpoint import load_checkpoint
from xcontrol.policy.runner import PolicyRunner, PolicySpec, RefineConfig, arm_segment, load_policy
from xcontrol.robots.catalog import load_robot
from xcontrol.robots.urdf import rpy_matrix


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    tiny = tiny_models(tmp_path_factory.getbasetemp())
    latent, _ = load_checkpoint(tiny.latent, kind="latent")
    policy, spec, _ = load_policy(tiny.policy)
    return latent, policy, spec


def _runner(models, robot="tiago_dual", arm="right", **kw) -> PolicyRunner:
    latent, policy, spec = models
    return PolicyRunner(latent, policy, load_robot(robot), arm, spec=spec, **kw)


def _trials(runner: PolicyRunner, n: int, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    q0 = runner.robot.sample(n, g)
    qg = q0.clone()
    qg[:, runner.joints] = runner.robot.sample(n, g)[:, runner.joints]
    with torch.no_grad():
        goals = runner.robot.keypoints(qg)[:, runner.wrist_index]
    return q0, goals


@pytest.mark.parametrize("arm", ["right", "left"])
def test_policy_moves_the_ee_closer_than_a_zero_displacement_policy(models, arm):
    runner = _runner(models, arm=arm)
    q0, goals = _trials(runner, 64)
    trained = runner.run_batch(q0, goals, 2.0)
    zero = _runner(models, arm=arm)
    zero.policy_step = lambda z_arm, v: torch.zeros_like(z_arm)  # d = 0: the latent never moves
    still = zero.run_batch(q0, goals, 2.0)
    assert trained.error_m.mean() < 0.75 * still.error_m.mean(), \
        (trained.error_m.mean(), still.error_m.mean())
    assert trained.error_m.mean() < trained.start_error_m.mean()


def test_refinement_never_increases_the_final_error(models):
    runner = _runner(models)
    q0, goals = _trials(runner, 48, seed=2)
    res = runner.run_batch(q0, goals, 1.0, refine=RefineConfig(iterations=4))
    assert np.all(res.error_m <= res.policy_error_m)
    assert res.error_m.mean() < 0.5 * res.policy_error_m.mean()
    # The reported error is the FK of the returned pose.
    fk = runner.robot.keypoints(torch.as_tensor(res.q_final, dtype=torch.float32))
    np.testing.assert_allclose(np.linalg.norm(fk[:, runner.wrist_index].numpy() - res.goal,
                                              axis=1), res.error_m, atol=1e-5)
    for i in range(3):
        one = runner.run(q0[i].double().numpy(), goals[i].double().numpy(), 1.0, validate=False,
                         refine=True)
        assert one.refined and one.error_m <= one.policy_error_m
        assert np.linalg.norm(runner.ee(one.q[-1]) - one.goal) == pytest.approx(one.error_m)


def test_the_joint_stage_only_lowers_the_latent_stages_error(models):
    runner = _runner(models)
    q0, goals = _trials(runner, 48, seed=4)
    latent_only = runner.run_batch(q0, goals, 1.0,
                                   refine=RefineConfig(iterations=4, joint_iterations=0))
    both = runner.run_batch(q0, goals, 1.0, refine=RefineConfig(iterations=4,
                                                                joint_iterations=10))
    assert np.all(both.error_m <= latent_only.error_m + 1e-7)
    assert both.error_m.mean() < 0.5 * latent_only.error_m.mean()
    lo, hi = runner.robot.limits.lower, runner.robot.limits.upper
    assert np.all(both.q_final >= lo - 1e-6) and np.all(both.q_final <= hi + 1e-6)
    with pytest.raises(XControlError, match="joint_iterations must be an integer >= 0"):
        RefineConfig(joint_iterations=-1)


def test_a_coordinate_held_at_its_bound_does_not_stall_the_others(models):
    """Active set: x0 sits at its upper bound and the error pulls it outward; x1 must take the
    whole step (a clamped joint step would leave half the error after one iteration)."""
    runner = _runner(models)
    L = runner.arm_length

    def forward(x):
        ee = torch.zeros(x.shape[0], 3, dtype=x.dtype)
        ee[:, 0] = (x[:, 0] + x[:, 1]) * L
        return x, ee

    x0 = torch.tensor([[1.0, 0.0]])
    goal = torch.tensor([[3.0 * L, 0.0, 0.0]])
    x, _, err = runner._gauss_newton(x0, forward, goal, torch.tensor([-5.0, -5.0]),
                                     torch.tensor([1.0, 5.0]), iterations=1, damping=0.1)
    assert x[0, 0].item() == 1.0                               # held at the bound
    assert err.item() < 0.02 * 2.0 * L                         # clamped step: ~0.5 L left
    assert x[0, 1].item() == pytest.approx(2.0, abs=0.05)


def test_restarts_solve_the_trials_over_tolerance_and_leave_the_others(models):
    """_restart re-runs the joint stage only where the error is over the tolerance, never
    returns a worse pose, and prefers the solution nearest to the pose it was given."""
    runner = _runner(models)
    q0, goals = _trials(runner, 32, seed=6)
    plain = runner.run_batch(q0, goals, 1.0)                    # policy only: far off
    q = torch.as_tensor(plain.q_final, dtype=torch.float32)
    err = torch.as_tensor(plain.error_m, dtype=torch.float32)
    assert (err > runner.tolerance_m).all()
    err[:8] = 0.0                                               # marked solved: left alone
    out_q, out_err = runner._restart(q, err, goals, RefineConfig(restarts=4))
    torch.testing.assert_close(out_q[:8], q[:8], rtol=0, atol=0)
    assert torch.all(out_err <= err + 1e-7)
    assert (out_err[8:] <= runner.tolerance_m).float().mean() > 0.9
    fk = runner.robot.keypoints(out_q)[:, runner.wrist_index]
    torch.testing.assert_close((fk - goals).norm(dim=1)[8:], out_err[8:], atol=1e-5, rtol=0)
    lo, hi = runner.robot.limits.lower, runner.robot.limits.upper
    assert np.all(out_q.numpy() >= lo - 1e-6) and np.all(out_q.numpy() <= hi + 1e-6)
    with pytest.raises(XControlError, match="restarts must be an integer >= 0"):
        RefineConfig(restarts=-1)


def test_a_refined_or_direct_path_is_one_the_shield_takes_as_it_is(models):
    """The driver's shield cuts back targets whose arm enters a keep-out volume, so the
    refinement only takes a path (the ramped correction, or a direct joint path from the start)
    whose every pose keeps the arm outside them; otherwise the policy's own path stays."""
    runner = _runner(models, robot="kinova_gen3")
    assert runner.workspace is not None
    q0, goals = _trials(runner, 24, seed=7)
    kinds = set()
    for q, g in zip(q0.double().numpy(), goals.double().numpy(), strict=True):
        plain = runner.run(q, g, 1.0, validate=False)
        refined = runner.run(q, g, 1.0, validate=False, refine=True)
        kinds.add(refined.path)
        assert refined.error_m <= plain.error_m
        if refined.path == "policy":
            np.testing.assert_array_equal(refined.q, plain.q)
        else:
            assert runner._feasible(refined.q[1:]), refined.path
        assert refined.q[0].tolist() == q.tolist()
    assert "refined" in kinds or "direct" in kinds


def test_the_refinement_ramp_keeps_the_correction_within_velocity_limits(models):
    runner = _runner(models)
    q0, goals = _trials(runner, 6, seed=5)
    vmax = np.asarray(runner.robot.limits.velocity)[runner.joints]
    checked = 0
    for q, g in zip(q0.double().numpy(), goals.double().numpy(), strict=True):
        plain = runner.run(q, g, 2.0, validate=False)
        refined = runner.run(q, g, 2.0, validate=False, refine=True)
        assert refined.error_m <= plain.error_m
        correction = np.abs(refined.q[-1] - plain.q[-1])[runner.joints]
        if 1.875 * np.max(correction / vmax) > 2.0:
            continue                     # needs more than the horizon: the ramp spans all of it
        speed = lambda r: np.abs(np.diff(r.q[:, runner.joints], axis=0)) / runner.dt  # noqa: E731
        # The ramp adds at most the limit's worth of speed to what the policy itself does
        # (5 % slack: a sampled minimum-jerk ramp peaks slightly above 15/8 x correction / T).
        assert np.all(speed(refined).max(axis=0) <= speed(plain).max(axis=0) + 1.05 * vmax)
        checked += 1
    assert checked >= 3


def test_the_intention_is_clipped_to_the_training_range(models):
    runner = _runner(models)
    lo, hi = runner._intention_range()
    mean, std = runner._v_mean[:3], runner._v_std[:3]
    torch.testing.assert_close(hi - lo, 6.0 * std)
    torch.testing.assert_close((hi + lo) / 2, mean)
    seen = []
    real_step = runner.policy_step

    def spy(z_arm, v):
        seen.append(v.clone())
        return real_step(z_arm, v)

    runner.policy_step = spy
    q0, goals = _trials(runner, 8, seed=6)
    runner.run_batch(q0, goals, 0.5)
    v = torch.cat(seen)
    assert torch.all(v >= lo - 1e-6) and torch.all(v <= hi + 1e-6)
    assert torch.any(torch.isclose(v, hi) | torch.isclose(v, lo))   # the end of the horizon
    assert _runner(models, intention_sigma=None)._intention_range() == (None, None)
    with pytest.raises(XControlError, match="intention_sigma must be > 0"):
        _runner(models, intention_sigma=0.0)


def test_the_start_offset_fades_instead_of_jumping(models):
    """The first frame is one step from the start pose, not the reconstruction error away."""
    runner = _runner(models)
    q0 = runner.robot.sample(6, torch.Generator().manual_seed(9)).double().numpy()
    for q in q0:
        goal = runner.ee(q) + np.array([0.03, 0.0, 0.03])
        res = runner.run(q, goal, 1.0, validate=False)
        with torch.no_grad():
            z = runner.encode(q)
            recon = runner.decode_arm(z)[0].double().numpy()
        offset = np.abs(recon - q[runner.joints]).max()
        steps = np.abs(np.diff(res.q[:, runner.joints], axis=0)).max(axis=1)
        assert res.start_jump_rad == pytest.approx(steps[0])
        assert res.start_jump_rad < 0.2 * offset + 1e-6, (res.start_jump_rad, offset)
        # No frame moves by more than a fraction of the offset (the fade is smooth).
        assert steps.max() < 0.25 * offset + 0.05


def test_trajectory_moves_only_the_arm_and_records_fk(models):
    runner = _runner(models, arm="left", rate_hz=25.0)
    q0 = runner.robot.sample(1, torch.Generator().manual_seed(5))[0].double().numpy()
    res = runner.run(q0, [0.4, 0.3, 0.0], 0.8, frame="body", validate=False)
    assert res.steps == 20 and res.q.shape == (21, runner.robot.dof)
    np.testing.assert_allclose(np.diff(res.t), 1.0 / 25.0)
    np.testing.assert_array_equal(res.q[0], q0)
    others = np.ones(runner.robot.dof, dtype=bool)
    others[runner.joints] = False
    np.testing.assert_array_equal(res.q[:, others], np.repeat(q0[None, others], 21, axis=0))
    assert np.abs(np.diff(res.q[:, runner.joints], axis=0)).max() > 0
    for k in (0, 7, 20):
        np.testing.assert_allclose(res.ee[k], runner.ee(res.q[k]), atol=1e-9)
    lo, hi = runner.robot.limits.lower, runner.robot.limits.upper
    assert np.all(res.q >= lo - 1e-6) and np.all(res.q <= hi + 1e-6)
    assert not res.q.flags.writeable
    assert runner.step_scale == pytest.approx(2.0)  # trained at 50 Hz, run at 25 Hz


def test_fused_fast_path_equals_the_model(models):
    latent, policy, spec = models
    runner = _runner(models)
    q = runner.robot.sample(8, torch.Generator().manual_seed(3))
    with torch.no_grad():
        z = latent.encode_robot("tiago_dual", q) * 1.3  # also outside [-1, 1]
        full = latent.decode_robot("tiago_dual", z)
        torch.testing.assert_close(runner.decode_arm(z), full[:, runner.joints])
        za = z[:, runner.z_slice]
        v = torch.randn(8, 3)
        torch.testing.assert_close(runner.policy_step(za, v),
                                   policy.sample(za, spec.condition("RA", v),
                                                 deterministic=True))


@pytest.mark.parametrize("goal, horizon, frame, match", [
    ([np.nan, 0.0, 0.0], 1.0, "body", "goal must be finite"),
    ([0.1, np.inf, 0.0], 1.0, "body", "goal must be finite"),
    ([0.1, 0.2], 1.0, "body", "goal must be 3 numbers"),
    ([0.3, -0.3, 0.0], 0.0, "body", r"horizon must be in \(0, 60\] \[s\], got 0"),
    ([0.3, -0.3, 0.0], -1.0, "body", r"horizon must be in \(0, 60\]"),
    ([0.3, -0.3, 0.0], float("nan"), "body", r"horizon must be in \(0, 60\]"),
    ([0.3, -0.3, 0.0], 1.0, "table", "unknown goal frame 'table'; valid: body, base"),
    ([3.0, -0.3, 0.0], 1.0, "body", "unreachable: .* beyond the arm's reach"),
])
def test_bad_goals_are_rejected(models, goal, horizon, frame, match):
    runner = _runner(models)
    with pytest.raises(GoalError, match=match):
        runner.run(runner.robot.home, goal, horizon, frame)


def test_goal_too_near_the_shoulder_and_outside_the_workspace(models):
    runner = _runner(models)
    centre, lo, hi = runner.reach_envelope()
    assert 0.0 < lo < hi
    with pytest.raises(GoalError, match="nearer than the arm's smallest reach"):
        runner.validate_goal(centre, 1.0, "body")
    kinova = _runner(models, robot="kinova_gen3")
    # Reachable but at the table: the table keep-out volume (within the margin and the
    # gripper's length) rejects it ...
    below = [0.45, 0.0, 0.05]
    with pytest.raises(GoalError, match="inside the keep-out volume 'table'"):
        kinova.validate_goal(below, 1.0, "base")
    # ... unless the check is off.
    np.testing.assert_allclose(kinova.validate_goal(below, 1.0, "base", check_workspace=False),
                               rpy_matrix(kinova.robot.profile.body_rpy).T @ np.array(below))


def test_frames_base_body_and_named(models):
    kinova = _runner(models, robot="kinova_gen3",
                     frame_resolver=lambda name, p: p + np.array([0.5, 0.0, 0.0])
                     if name == "table" else (_ for _ in ()).throw(KeyError(name)))
    R = rpy_matrix(kinova.robot.profile.body_rpy)
    p = np.array([0.5, -0.1, 0.4])
    np.testing.assert_allclose(kinova.to_body(p, "base"), R.T @ p)
    np.testing.assert_allclose(kinova.to_body(p, "body"), p)
    np.testing.assert_allclose(kinova.to_body([0.0, -0.1, 0.4], "table"), R.T @ p)
    with pytest.raises(GoalError, match="unknown goal frame 'shelf'"):
        kinova.to_body(p, "shelf")
    # Home's EE is reachable in either frame and validates the same.
    ee = kinova.ee(kinova.robot.home)
    np.testing.assert_allclose(kinova.validate_goal(R @ ee, 1.0, "base"), ee, atol=1e-12)


def test_arms_the_robot_or_policy_lacks(models):
    latent, policy, spec = models
    with pytest.raises(GoalError, match="robot 'kinova_gen3' has no LA arm"):
        _runner(models, robot="kinova_gen3", arm="left")
    with pytest.raises(GoalError, match="unknown arm 'middle'"):
        arm_segment("middle")
    right_only = PolicySpec(arms=("RA",), arm_code=False, fps=50.0)
    with pytest.raises(GoalError, match="serves arm.s. RA, not LA"):
        PolicyRunner(latent, policy, load_robot("tiago_dual"), "left", spec=right_only)
    with pytest.raises(CheckpointError, match="v_dim=4 do not fit"):
        PolicyRunner(latent, policy, load_robot("tiago_dual"), "right", spec=right_only)


def test_a_policy_of_another_latent_space_is_refused(models):
    latent, policy, spec = models
    from dataclasses import replace

    other = replace(spec, latent_core_sha256="0" * 64)
    with pytest.raises(CheckpointError, match="trained on another latent space"):
        PolicyRunner(latent, policy, load_robot("tiago_dual"), "right", spec=other)
    # Non-strict: a warning, and it runs.
    PolicyRunner(latent, policy, load_robot("tiago_dual"), "right", spec=other, strict=False)


def test_sampled_noise_is_seeded(models):
    a = _runner(models, deterministic=False, seed=7)
    b = _runner(models, deterministic=False, seed=7)
    home = a.robot.home
    goal = a.ee(home) + np.array([0.1, 0.0, 0.1])
    ra = a.run(home, goal, 0.5, validate=False)
    rb = b.run(home, goal, 0.5, validate=False)
    np.testing.assert_array_equal(ra.q, rb.q)
    det = _runner(models).run(home, goal, 0.5, validate=False)
    assert not np.array_equal(ra.q, det.q)


def test_a_carried_latent_continues_without_a_jump(models):
    runner = _runner(models)
    home = runner.robot.home
    goal = runner.ee(home) + np.array([0.05, 0.0, 0.05])
    first = runner.run(home, goal, 0.5, validate=False)
    again = runner.run(first.q[-1], goal, 0.2, validate=False, latent=first.latent)
    fresh = runner.run(first.q[-1], goal, 0.2, validate=False)
    assert again.start_jump_rad <= fresh.start_jump_rad + 1e-9
    assert not np.array_equal(again.q, fresh.q)    # the carried latent is really used
    with pytest.raises(GoalError, match="latent state must be 80 finite values"):
        runner.run(home, goal, 0.5, validate=False, latent=np.zeros(3))


def test_the_same_policy_runs_on_a_robot_added_later(tmp_path_factory, models):
    """``xcontrol add-robot`` freezes the core, so the policy's core hash still matches."""
    import io

    from xcontrol.policy.runner import latent_core_sha256
    from xcontrol.training.config import AdaptConfig, BatchConfig, EvalConfig
    from xcontrol.training.latent import add_robot
    from xcontrol.training.progress import Progress

    tiny = tiny_models(tmp_path_factory.getbasetemp())
    out = tmp_path_factory.mktemp("added") / "plus_panda.pt"
    cfg = AdaptConfig(steps=3, batch=BatchConfig(human=32, robot=32, triplets=64, temporal=16),
                      eval=EvalConfig(every=3, poses=16))
    add_robot(tiny.latent, "panda", out, cfg, progress=Progress(3, stream=io.StringIO()))
    plus, _ = load_checkpoint(out, kind="latent")
    latent, policy, spec = models
    assert latent_core_sha256(plus) == latent_core_sha256(latent) == spec.latent_core_sha256
    runner = PolicyRunner(plus, policy, load_robot("panda"), "right", spec=spec)
    q0, goals = _trials(runner, 8)
    res = runner.run_batch(q0, goals, 0.5)
    assert res.error_m.shape == (8,) and np.all(np.isfinite(res.error_m))
