"""``xcontrol up`` (run a deployment) and ``xcontrol check`` (validate it, for CI and users).

    xcontrol up --config configs/demo.yaml --mock --duration 10
    xcontrol check --config configs/tiago_teleop.yaml --mock

``up`` validates the whole config and its wiring before starting anything, runs every node in
its own process until ``--duration`` (or Ctrl-C / SIGTERM), prints the run summary and exits 1 if
a node failed. ``check`` runs the same validation and lists the nodes it would start.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from xcontrol.cli import positive_seconds


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, required=True, help="deployment YAML (configs/*.yaml)")
    p.add_argument("--mock", action="store_true",
                   help="swap every robot's driver for the mock driver")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="latent checkpoint for every retarget and policy node")
    p.add_argument("--policy", type=Path, default=None,
                   help="policy checkpoint for every policy node")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="start a deployment: every node in its own process")
    _common(p)
    p.add_argument("--duration", type=positive_seconds, default=None,
                   help="stop cleanly after S seconds (from when every node is up)")
    p.set_defaults(func=run_up)
    c = sub.add_parser("check", help="validate a deployment config and its wiring")
    _common(c)
    c.add_argument("--connect", action="store_true",
                   help="also reach each robot (or bridge, or CAN bus), read one state and say "
                        "what was found; commands nothing")
    c.add_argument("--timeout", type=positive_seconds, default=5.0,
                   help="seconds to wait for each robot with --connect (default: 5)")
    c.set_defaults(func=run_check)


def run_up(args: argparse.Namespace) -> int:
    from xcontrol.runtime.config import load_config
    from xcontrol.runtime.supervisor import up

    cfg = load_config(args.config, mock=args.mock, checkpoint=args.checkpoint,
                      policy=args.policy)
    level = logging.getLogger().getEffectiveLevel()
    summary = up(cfg, mock=args.mock, duration=args.duration, log_level=level)
    sys.stdout.write(summary.format() + "\n")
    return summary.exit_code


def run_check(args: argparse.Namespace) -> int:
    from xcontrol.runtime.config import load_config

    cfg = load_config(args.config, mock=args.mock, checkpoint=args.checkpoint,
                      policy=args.policy)
    specs = cfg.node_specs(args.mock)
    lines = [f"{args.config}: ok ({'mock drivers' if args.mock else 'real drivers'}), "
             f"{len(specs)} nodes on {', '.join(cfg.bus.listen or cfg.bus.connect)}"]
    for spec in specs:
        detail = ""
        if spec.kind == "driver":
            real = cfg.robots[spec.config.robot].driver["type"]
            detail = (f"{spec.config.robot} (mock in place of {real})" if args.mock
                      else f"{spec.config.robot} ({real})")
        elif spec.kind == "retarget":
            detail = f"{spec.config.source} -> {', '.join(spec.config.targets)}"
        elif spec.kind == "policy":
            detail = spec.config.robot + (f", sequence {spec.config.sequence}"
                                          if spec.config.sequence else "")
        elif spec.kind == "capture":
            detail = f"{spec.config.source} -> {spec.config.name}"
        lines.append(f"  {spec.name:<24}{spec.kind:<10}{detail}")
    sys.stdout.write("\n".join(lines) + "\n")
    if not args.connect:
        return 0
    return _probe_robots(cfg, args.mock, args.timeout)


def _probe_robots(cfg: object, mock: bool, timeout_s: float) -> int:
    """``check --connect``: each robot's driver reached, one state read; 1 if any failed."""
    from xcontrol.control.driver import driver_class
    from xcontrol.errors import XControlError
    from xcontrol.robots.profile import load_profile
    from xcontrol.runtime.config import driver_config

    failed = 0
    for robot in cfg.robots.values():  # type: ignore[attr-defined]
        section = robot.mock if mock else robot.driver
        kind = section["type"]
        try:
            limits = robot.node.limits.apply(load_profile(robot.profile).limits)
            config = driver_config(section, f"robots.{robot.name}.driver")
            found = driver_class(kind).probe(config, limits, timeout_s)
            sys.stdout.write(f"  {robot.name} ({kind}): ok, {found}\n")
        except XControlError as e:
            failed += 1
            sys.stdout.write(f"  {robot.name} ({kind}): NOT reached: {e}\n")
    return 1 if failed else 0
