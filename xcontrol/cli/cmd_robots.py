"""``xcontrol robots [--json]``: the robot catalog."""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("robots", help="list the robots in the catalog (DoF, segments, arm ratio)")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p.add_argument("names", nargs="*", help="only these robots")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from xcontrol.robots.catalog import known_robots, load_robot, robot_summary

    names = args.names or known_robots()
    rows = [robot_summary(load_robot(n)) for n in names]
    if args.json:
        sys.stdout.write(json.dumps(rows, indent=2) + "\n")
        return 0
    header = f"{'robot':<14} {'dof':>4}  {'segments (dof)':<34} {'arm ratio':<18}"
    lines = [header, "-" * len(header)]
    for r in rows:
        segs = " ".join(f"{s}:{n}" for s, n in r["dof_per_segment"].items())
        ratio = " ".join(f"{s}={v:.2f}" for s, v in r["arm_ratio"].items()) or "-"
        lines.append(f"{r['name']:<14} {r['dof']:>4}  {segs:<34} {ratio:<18}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0
