"""``xcontrol goals``: check and run goal sequences (pick-and-place) offline.

    xcontrol goals check configs/goals/pick_place_kinova.yaml --robot kinova_gen3
    xcontrol goals run configs/goals/pick_place_kinova.yaml --robot kinova_gen3 --out pp.npz

``run`` validates every step first (an unreachable goal, unknown frame or bad field stops it
before anything is computed), then executes the sequence through the latent policy and writes a
joint trajectory with ``gripper``, ``step``, ``step_status`` and ``step_error_m`` extra arrays.
Goals in named frames need ``--calibration`` files (a frame graph from ``xcontrol calibrate``),
resolved to ``<robot>/base``. Exit status 1 when a reach step failed (the trajectory is still
written).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("goals", help="check or run a goal sequence (pick-and-place) offline")
    g = p.add_subparsers(dest="goals_command", metavar="ACTION", required=True)
    c = g.add_parser("check", help="validate a goal-sequence file (and its goals on a robot)")
    c.add_argument("file", type=Path, help="goal sequence YAML")
    c.add_argument("--robot", help="also check every goal against this robot")
    _common(c)
    c.set_defaults(func=run_check)
    r = g.add_parser("run", help="execute a goal sequence through the policy")
    r.add_argument("file", type=Path, help="goal sequence YAML")
    r.add_argument("--robot", required=True, help="robot to drive")
    r.add_argument("--out", required=True, type=Path, help="output trajectory .npz")
    r.add_argument("--refine", action="store_true",
                   help="final latent refinement of each reach (beyond the paper)")
    r.add_argument("--sample", action="store_true", help="sample the policy noise")
    r.add_argument("--seed", type=int, default=0, help="seed of the policy noise")
    r.add_argument("--force", action="store_true", help="overwrite an existing --out")
    r.add_argument("--threads", type=int, default=1,
                   help="torch threads (default 1, fastest for one pose per step)")
    r.add_argument("--json", action="store_true", help="print the step results as JSON")
    _common(r)
    r.set_defaults(func=run_goals)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", type=Path, help="latent checkpoint (default: shipped)")
    p.add_argument("--policy", type=Path, help="policy checkpoint (default: shipped)")
    p.add_argument("--calibration", type=Path, nargs="*", default=[],
                   help="frame-graph calibration files for goals in named frames")
    p.add_argument("--no-workspace", action="store_true",
                   help="do not reject goals outside the profile's workspace boxes")


def _runners(args: argparse.Namespace, **kwargs):
    from xcontrol.policy.goals import runners_for
    from xcontrol.robots.catalog import load_robot

    resolver = None
    if args.calibration:
        from xcontrol.control.alignment import FrameGraph

        graph = FrameGraph.from_files(list(args.calibration))
        base = f"{load_robot(args.robot).name}/base"

        def to_base(frame, points):
            return graph.apply(frame, base, points)

        resolver = to_base
    return runners_for(args.robot, checkpoint=args.checkpoint, policy=args.policy,
                       frame_resolver=resolver, **kwargs)


def run_check(args: argparse.Namespace) -> int:
    from xcontrol.policy.goals import load_goal_sequence, validate_sequence

    seq = load_goal_sequence(args.file)
    if args.robot:
        runners = _runners(args)
        robot = next(iter(runners.values())).robot
        validate_sequence(seq, runners, robot.home, robot=robot.name,
                          check_workspace=not args.no_workspace)
    reaches = sum(1 for s in seq.steps if hasattr(s, "target"))
    where = f" on {args.robot}" if args.robot else ""
    sys.stdout.write(f"{args.file}: {len(seq.steps)} steps ({reaches} reaches) valid{where}\n")
    return 0


def run_goals(args: argparse.Namespace) -> int:
    from xcontrol.errors import XControlError
    from xcontrol.policy.goals import load_goal_sequence, run_sequence

    if args.out.exists() and not args.force:
        raise XControlError(f"{args.out} already exists; pass --force to overwrite it")
    if args.threads < 1:
        raise XControlError(f"--threads must be >= 1, got {args.threads}")
    import torch

    torch.set_num_threads(args.threads)
    seq = load_goal_sequence(args.file)
    runners = _runners(args, deterministic=not args.sample, seed=args.seed)
    result = run_sequence(seq, runners, refine=args.refine or None,
                          check_workspace=not args.no_workspace, source=str(args.file))
    result.trajectory.save(args.out, overwrite=args.force)
    if args.json:
        sys.stdout.write(json.dumps({"out": str(args.out), "ok": result.ok,
                                     "frames": result.trajectory.frames,
                                     "steps": [s.to_dict() for s in result.steps]},
                                    indent=2) + "\n")
    else:
        for s in result.steps:
            err = "" if s.error_m is None else f"  error {100 * s.error_m:.2f} cm"
            sys.stdout.write(f"step {s.index:2d} {s.kind:7s} {s.status:8s}{err}\n")
        sys.stdout.write(f"wrote {args.out}: {result.trajectory.frames} frames "
                         f"({result.trajectory.t[-1]:.2f} s) of {result.trajectory.robot}\n")
    return 0 if result.ok else 1
