"""``xcontrol eval retarget`` (Table I metrics) and ``xcontrol eval reach`` (goal reaching).

    xcontrol eval retarget --motion ../shared/data/cmu_mocap/131_01_scaled.bvh \
        --targets tiago_dual,kinova_gen3 --method latent --json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path


def _non_negative_float(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate retargeting (Table I) or goal reaching")
    ev = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    r = ev.add_parser("retarget", help="RS, limb angle, NDS, NVS and time per source/target pair")
    r.add_argument("--motion", required=True, nargs="+", type=Path, help="human motion files")
    r.add_argument("--targets", required=True, help="comma-separated target robots")
    r.add_argument("--source", default="human", help="human (default) or a robot name")
    r.add_argument("--method", default="latent",
                   help="comma-separated: latent, ik (the per-frame IK baseline), latent+ik "
                        "(IK seeded per frame by the latent model), latent+consistency (what "
                        "the retarget node publishes: the latent output made followable); "
                        "e.g. latent,ik (default: latent)")
    r.add_argument("--via", default="embedding", help="a robot source's path into the latent "
                   "space: embedding (its E_r, the paper; default) or keypoints (its FK "
                   "keypoints through E_h, as mirroring with an alignment runs); "
                   "comma-separated for both")
    r.add_argument("--checkpoint", type=Path, help="latent checkpoint (default: shipped)")
    r.add_argument("--segments", help="comma-separated segments the metrics average over, e.g. "
                   "RA (default: every segment source and target share)")
    r.add_argument("--stride", type=int, default=1, help="use every N-th frame")
    r.add_argument("--max-frames", type=int, default=0, help="cap frames per motion (0 = all)")
    r.add_argument("--ik-iters", type=int, default=20, help="L-BFGS iterations per IK frame")
    r.add_argument("--ik-omega", type=_non_negative_float, default=None,
                   help="weight of the EE term in the IK objective S (default: the paper's 1 "
                        "for ik, 0.5 for latent+ik); lower favours limb directions over hand "
                        "position")
    r.add_argument("--threads", type=int, default=1,
                   help="torch threads (1 is fastest for per-frame inference)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(func=run_retarget)
    t = ev.add_parser("teleop", help="replay motion through the retarget node, driver hosts "
                      "and mock robots on a simulated clock: does each robot follow?")
    t.add_argument("--motion", required=True, nargs="+",
                   help="human motion files (BVH, HumanML3D .npy, recordings), or synthetic "
                        "(the demo's generated operator) or synthetic:SEED")
    t.add_argument("--robots", default="tiago_dual,kinova_gen3",
                   help="comma-separated target robots (default: tiago_dual,kinova_gen3)")
    t.add_argument("--segments", nargs="+", default=[], metavar="ROBOT=SEGS",
                   help="segments a robot follows, e.g. tiago_dual=LA,RA kinova_gen3=RA "
                        "(default: every segment it has)")
    t.add_argument("--rate", type=float, default=30.0,
                   help="input frames per second, as a camera delivers them (default: 30)")
    t.add_argument("--host-rate", type=float, default=250.0,
                   help="driver host rate [Hz] (default: 250, as the shipped deployments)")
    t.add_argument("--velocity-scale", type=float, default=1.0,
                   help="the deployment's limits.velocity_scale for every robot (default: 1)")
    t.add_argument("--checkpoint", type=Path, help="latent checkpoint (default: shipped)")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    t.set_defaults(func=run_teleop)
    _add_reach(ev)


def _add_reach(ev: argparse._SubParsersAction) -> None:
    """``xcontrol eval reach`` (its handler imports torch only when it runs)."""
    p = ev.add_parser("reach", help="goal reaching with the latent policy (DTG, steps/s)")
    p.add_argument("--robot", required=True, help="robot (catalog name or profile YAML)")
    p.add_argument("--arm", default="right", choices=("right", "left"), help="arm to move")
    p.add_argument("--trials", type=int, default=1000, help="random trials (paper: 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of start poses and goals")
    p.add_argument("--horizon", type=float, default=2.0, help="horizon of each reach [s]")
    p.add_argument("--rate", type=float, help="control rate [Hz] (default: the policy's)")
    p.add_argument("--checkpoint", type=Path, help="latent checkpoint (default: shipped)")
    p.add_argument("--policy", type=Path, help="policy checkpoint (default: shipped)")
    p.add_argument("--refine", action=argparse.BooleanOptionalAction, default=False,
                   help="final latent refinement (beyond the paper); reports both")
    p.add_argument("--sample", action="store_true",
                   help="sample the policy noise (default: deterministic, w = 0)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (default 1: small per-step ops run fastest on one, and "
                        "two oversubscribe a busy 2-core CPU)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_run_reach)



def run_retarget(args: argparse.Namespace) -> int:
    import torch

    from xcontrol.errors import XControlError
    from xcontrol.evaluation.retarget import aggregate, evaluate_pair, format_table
    from xcontrol.human.io import load_motion
    from xcontrol.retarget import METHODS
    from xcontrol.retarget.latent import LatentRetargeter

    torch.set_num_threads(max(1, args.threads))
    targets = [t for t in args.targets.split(",") if t]
    segments = None
    if args.segments:
        from xcontrol.representation.skeleton import SEGMENTS

        segments = tuple(s for s in args.segments.split(",") if s)
        bad = [s for s in segments if s not in SEGMENTS]
        if bad or not segments:
            raise XControlError(f"--segments: unknown segment(s) {', '.join(bad) or '(none)'}; "
                                f"use {', '.join(SEGMENTS)}")
    methods = [m for m in args.method.split(",") if m]
    for m in methods:
        if m not in METHODS:
            raise XControlError(f"--method: unknown method {m!r}; use one or more of "
                                f"{', '.join(METHODS)}, comma-separated")
    from xcontrol.retarget import ROBOT_PATHS

    vias = [v for v in args.via.split(",") if v]
    bad = [v for v in vias if v not in ROBOT_PATHS]
    if bad or not vias:
        raise XControlError(f"--via: unknown path(s) {', '.join(bad) or '(none)'}; use one or "
                            f"more of {', '.join(ROBOT_PATHS)}, comma-separated")
    if args.source == "human":
        if args.via != "embedding":
            raise XControlError("--via applies to a robot --source, not to human motion")
        vias = ["embedding"]
    needs_latent = any(m != "ik" for m in methods) or args.source != "human"
    need = tuple(targets) + (() if args.source == "human" else (args.source,))
    latent = LatentRetargeter.from_checkpoint(args.checkpoint, require_robots=need) \
        if needs_latent else None
    rows = []
    for path in args.motion:
        motion = load_motion(path)
        stop = motion.frames if args.max_frames <= 0 else min(motion.frames,
                                                              args.max_frames * args.stride)
        motion = motion.slice(0, stop)
        if args.stride > 1:
            motion = motion.resample(motion.fps / args.stride)
        for target in targets:
            for method in methods:
                for via in (vias if method != "ik" else vias[:1]):
                    rows.append(evaluate_pair(motion, args.source, target, method, latent,
                                              ik_iters=args.ik_iters, segments=segments,
                                              ik_omega=args.ik_omega, via=via))
    results = aggregate(rows)
    if args.json:
        out = {"checkpoint": str(getattr(latent, "path", "")) if latent else None,
               "results": results, "per_motion": [r.to_dict() for r in rows]}
        sys.stdout.write(json.dumps(out, indent=2) + "\n")
    else:
        sys.stdout.write(format_table(results) + "\n")
    return 0


def run_teleop(args: argparse.Namespace) -> int:
    from xcontrol.errors import XControlError
    from xcontrol.evaluation.teleop import evaluate_teleop, format_table, load_teleop_motion
    from xcontrol.representation.skeleton import SEGMENTS

    robots = tuple(r for r in args.robots.split(",") if r)
    if not robots:
        raise XControlError("--robots: name at least one robot")
    segments: dict[str, tuple[str, ...]] = {}
    for item in args.segments:
        robot, sep, segs = item.partition("=")
        names = tuple(s for s in segs.split(",") if s)
        if not sep or robot not in robots or not names or any(s not in SEGMENTS for s in names):
            raise XControlError(f"--segments: {item!r} must be ROBOT=SEG[,SEG] with a robot of "
                                f"--robots ({', '.join(robots)}) and segments of "
                                f"{', '.join(SEGMENTS)}")
        segments[robot] = names
    if not 0.0 < args.velocity_scale <= 1.0:
        raise XControlError(f"--velocity-scale: must be in (0, 1], got {args.velocity_scale}")
    results = []
    for spec in args.motion:
        motion = load_teleop_motion(spec)
        results += evaluate_teleop(motion, robots, segments=segments, input_hz=args.rate,
                                   host_hz=args.host_rate, checkpoint=args.checkpoint,
                                   velocity_scale=args.velocity_scale)
    if args.json:
        sys.stdout.write(json.dumps({"results": [r.to_dict() for r in results]}, indent=1)
                         + "\n")
    else:
        sys.stdout.write(format_table(results) + "\n")
    return 0


def _run_reach(args: argparse.Namespace) -> int:
    from xcontrol.evaluation.reach import run

    return run(args)
