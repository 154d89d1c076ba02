"""``xcontrol eval reach``: goal reaching with the latent policy, as the paper's 1000 experiments
per robot (Section IV-D, Table III).

    xcontrol eval reach --robot tiago_dual --trials 1000 --json
    xcontrol eval reach --robot kinova_gen3 --refine --checkpoint CK --policy P

Each trial starts from a random joint pose (uniform within the limits) and gets a random
reachable goal: the EE of the same pose with the arm's joints re-sampled (the other joints stay,
so the goal is reachable without them). All trials run together as one batch. Reported: the
distance to goal (DTG) at the end of the horizon, mean / median / 95th percentile [cm], the
share of trials within 1 cm, and the policy's speed in steps per second for a single trial
(``steps_per_s``, the real-time case) and over the batch (``batch_steps_per_s``, trial-steps
per second). With ``--refine`` the policy-only figures are reported too (the refinement starts
from the policy's final state, so one run measures both).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from xcontrol.errors import XControlError

#: Trials run per batch (memory stays small for any trial count).
_CHUNK = 1000
#: Single-trial runs timed for ``steps_per_s``.
_TIMED_RUNS = 5


@dataclass(frozen=True)
class ReachReport:
    """Results of a reach evaluation (distances in cm)."""

    robot: str
    arm: str
    trials: int
    seed: int
    horizon_s: float
    rate_hz: float
    steps: int
    refine: bool
    deterministic: bool
    dtg_cm_mean: float
    dtg_cm_median: float
    dtg_cm_p95: float
    dtg_cm_max: float
    success_rate_1cm: float
    start_cm_mean: float
    steps_per_s: float
    batch_steps_per_s: float
    wall_s: float
    policy_only: dict[str, float] | None = None
    checkpoint: str = ""
    policy: str = ""
    threads: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _stats(err_m: np.ndarray) -> dict[str, float]:
    cm = np.asarray(err_m, dtype=np.float64) * 100.0
    return {"dtg_cm_mean": round(float(cm.mean()), 4),
            "dtg_cm_median": round(float(np.median(cm)), 4),
            "dtg_cm_p95": round(float(np.percentile(cm, 95)), 4),
            "dtg_cm_max": round(float(cm.max()), 4),
            "success_rate_1cm": round(float((cm <= 1.0).mean()), 4)}


def sample_trials(runner: Any, trials: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Random start poses and reachable goals.

    Args:
        runner: The :class:`~xcontrol.policy.runner.PolicyRunner`.
        trials: Number of trials.
        seed: Seed.

    Returns:
        ``(q_start (trials, dof), goals (trials, 3) [m] body frame)``.
    """
    robot = runner.robot
    gen = torch.Generator().manual_seed(int(seed))
    q0 = robot.sample(trials, gen)
    qg = q0.clone()
    qg[:, runner.joints] = robot.sample(trials, gen)[:, runner.joints]
    with torch.no_grad():
        goals = robot.keypoints(qg)[:, runner.wrist_index]
    return q0, goals


def evaluate_reach(runner: Any, trials: int = 1000, seed: int = 0, horizon_s: float = 2.0,
                   refine: Any = None, *, timed_runs: int = _TIMED_RUNS) -> ReachReport:
    """Run the reach benchmark.

    Args:
        runner: A :class:`~xcontrol.policy.runner.PolicyRunner`.
        trials: Number of random trials (>= 1).
        seed: Seed of poses and goals.
        horizon_s: Horizon of every reach [s].
        refine: ``None``/``False``, ``True`` or a :class:`~xcontrol.policy.runner.RefineConfig`.
        timed_runs: Single-trial runs timed for ``steps_per_s`` (>= 1).

    Returns:
        The :class:`ReachReport`.

    Raises:
        XControlError: ``trials`` or ``timed_runs`` < 1.
    """
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise XControlError(f"--trials must be an integer >= 1, got {trials!r}")
    if timed_runs < 1:
        raise XControlError(f"timed_runs must be >= 1, got {timed_runs}")
    t0 = time.perf_counter()
    q0, goals = sample_trials(runner, trials, seed)
    errs, perrs, serrs = [], [], []
    loop_wall, steps = 0.0, 0
    for a in range(0, trials, _CHUNK):
        res = runner.run_batch(q0[a:a + _CHUNK], goals[a:a + _CHUNK], horizon_s, refine=refine)
        errs.append(res.error_m)
        perrs.append(res.policy_error_m)
        serrs.append(res.start_error_m)
        loop_wall += res.wall_s
        steps = res.steps
    err, perr = np.concatenate(errs), np.concatenate(perrs)
    # Single-trial speed: the real-time case, one pose per step (first run warms up).
    rates = []
    for i in range(timed_runs + 1):
        j = i % trials
        one = runner.run(q0[j].double().numpy(), goals[j].double().numpy(), horizon_s,
                         validate=False)
        if i:
            rates.append(one.steps / one.wall_s)
    refined = bool(refine)
    return ReachReport(
        robot=runner.robot.name, arm=runner.arm, trials=trials, seed=seed, horizon_s=horizon_s,
        rate_hz=runner.rate_hz, steps=steps, refine=refined,
        deterministic=runner.deterministic, **_stats(err),
        start_cm_mean=round(float(np.concatenate(serrs).mean() * 100.0), 4),
        steps_per_s=round(statistics.median(rates), 1),
        batch_steps_per_s=round(trials * steps / max(loop_wall, 1e-9), 1),
        wall_s=round(time.perf_counter() - t0, 3),
        policy_only=_stats(perr) if refined else None)


def format_report(r: ReachReport) -> str:
    """A few human-readable lines."""
    lines = [f"reach {r.robot} {r.arm}: {r.trials} trials, horizon {r.horizon_s:g} s at "
             f"{r.rate_hz:g} Hz ({r.steps} steps), {'refined' if r.refine else 'policy only'}, "
             f"{'deterministic' if r.deterministic else 'sampled'}",
             f"  start distance  mean {r.start_cm_mean:.2f} cm",
             f"  DTG             mean {r.dtg_cm_mean:.3f} cm  median {r.dtg_cm_median:.3f} cm  "
             f"p95 {r.dtg_cm_p95:.3f} cm  max {r.dtg_cm_max:.3f} cm",
             f"  within 1 cm     {100 * r.success_rate_1cm:.1f} %"]
    if r.policy_only is not None:
        p = r.policy_only
        lines.append(f"  policy only     mean {p['dtg_cm_mean']:.3f} cm  median "
                     f"{p['dtg_cm_median']:.3f} cm  p95 {p['dtg_cm_p95']:.3f} cm  within 1 cm "
                     f"{100 * p['success_rate_1cm']:.1f} %")
    lines.append(f"  speed           {r.steps_per_s:.0f} policy steps/s (one trial), "
                 f"{r.batch_steps_per_s:.0f} trial-steps/s (batch)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Handler of ``xcontrol eval reach``."""
    from xcontrol.policy.runner import PolicyRunner, default_policy_checkpoint
    from xcontrol.retarget.latent import default_checkpoint

    if args.horizon is None or not (math.isfinite(args.horizon) and args.horizon > 0):
        raise XControlError(f"--horizon must be finite and > 0 [s], got {args.horizon}")
    if args.threads < 1:
        raise XControlError(f"--threads must be >= 1, got {args.threads}")
    torch.set_num_threads(args.threads)
    ck = args.checkpoint or default_checkpoint()
    pol = args.policy or default_policy_checkpoint()
    runner = PolicyRunner.from_checkpoints(args.robot, args.arm, checkpoint=ck, policy=pol,
                                           rate_hz=args.rate, deterministic=not args.sample,
                                           seed=args.seed)
    report = evaluate_reach(runner, args.trials, args.seed, args.horizon, refine=args.refine)
    report = ReachReport(**{**report.to_dict(), "checkpoint": str(ck), "policy": str(pol),
                            "threads": args.threads})
    if args.json:
        sys.stdout.write(json.dumps(report.to_dict(), indent=2) + "\n")
    else:
        sys.stdout.write(format_report(report) + "\n")
    return 0
