"""``xcontrol status [--config FILE]``: the live nodes, their rates, every robot's state.

    xcontrol status --config configs/demo.yaml

Joins the deployment's bus (from ``--config``, else the default loopback endpoint), listens for
``--listen`` seconds (liveliness tokens, NodeStats, RobotStatus, JointState) and prints what it
saw; ``--json`` prints one object. Exits 1 when no node answered.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

from xcontrol.cli import positive_seconds


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("status", help="show the live nodes, their rates and every robot's state")
    p.add_argument("--config", type=Path, default=None,
                   help="deployment YAML whose bus to join (default: tcp/127.0.0.1:7450)")
    p.add_argument("--listen", type=positive_seconds, default=1.5,
                   help="seconds to listen before printing (default 1.5)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def deployment_bus(config: Path | None) -> Any:
    """The bus a command-line tool joins: the config's ``bus:`` section (as a node joins it;
    the rest of the file is not needed here) or the default."""
    from xcontrol.bus.session import BusConfig
    from xcontrol.runtime.config import node_bus
    from xcontrol.schema import load_yaml

    if config is None:
        return node_bus(BusConfig())
    return node_bus(BusConfig.from_mapping(load_yaml(config).get("bus"), source=str(config)))


def collect(bus: Any, listen_s: float) -> dict[str, Any]:
    """Listen on ``bus`` for ``listen_s`` [s]; what the deployment reported.

    Returns:
        ``{"alive": [...], "nodes": {name: NodeStats}, "robots": {name: RobotStatus},
        "states": {name: JointState}}``.
    """
    from xcontrol.bus import messages as msgs
    from xcontrol.bus.qos import LivelinessWatcher
    from xcontrol.bus.session import Subscriber, open_session

    keys = bus.keys
    lock = threading.Lock()
    nodes: dict[str, Any] = {}
    robots: dict[str, Any] = {}
    states: dict[str, Any] = {}

    def keep(table: dict[str, Any], key: str, msg: Any) -> None:
        with lock:
            table[key] = msg

    with open_session(bus) as session:
        watcher = LivelinessWatcher(session, keys)
        subs = [Subscriber(session, keys.all_node_stats(), msgs.NodeStats,
                           lambda m: keep(nodes, m.sender, m)),
                Subscriber(session, keys.all_robots("status"), msgs.RobotStatus,
                           lambda m: keep(robots, m.robot, m)),
                Subscriber(session, keys.all_robots("state"), msgs.JointState,
                           lambda m: keep(states, m.robot, m))]
        time.sleep(listen_s)
        alive = sorted(watcher.alive())
        for s in subs:
            s.close()
        watcher.close()
    with lock:
        return {"alive": alive, "nodes": dict(nodes), "robots": dict(robots),
                "states": dict(states)}


def run(args: argparse.Namespace) -> int:
    bus = deployment_bus(args.config)
    seen = collect(bus, args.listen)
    where = ", ".join(bus.connect)
    if args.json:
        out = {"bus": list(bus.connect), "alive": seen["alive"],
               "nodes": {n: {"rate_hz": m.rate_hz, "ticks": m.ticks, "overruns": m.overruns,
                             "decode_errors": m.decode_errors, "uptime_s": m.uptime_s,
                             "cycle_p99_ms": m.cycle_p99_s * 1e3, "counters": dict(m.counters)}
                         for n, m in seen["nodes"].items()},
               "robots": {r: {"state": st.state.name, "holds": st.holds,
                              "limit_hits": st.limit_hits, "rejected": dict(st.rejected),
                              "detail": st.detail,
                              "positions": (seen["states"][r].positions.tolist()
                                            if r in seen["states"] else None)}
                          for r, st in seen["robots"].items()}}
        sys.stdout.write(json.dumps(out, indent=2) + "\n")
        return 0 if seen["alive"] else 1
    if not seen["alive"] and not seen["nodes"]:
        sys.stdout.write(f"no xcontrol node answered on {where} within {args.listen:g} s\n")
        return 1
    lines = [f"{len(seen['alive'])} nodes alive on {where} (namespace {bus.namespace})",
             f"  {'node':<24}{'rate':>10}{'ticks':>10}{'uptime':>10}{'overruns':>10}"
             f"{'cycle p99':>11}"]
    for name in sorted(set(seen["alive"]) | set(seen["nodes"])):
        m = seen["nodes"].get(name)
        mark = "" if name in seen["alive"] else "  (gone)"
        if m is None:
            lines.append(f"  {name:<24}{'-':>10}{'-':>10}{'-':>10}{'-':>10}{'-':>11}{mark}")
        else:
            lines.append(f"  {name:<24}{m.rate_hz:>7.1f} Hz{m.ticks:>10}{m.uptime_s:>8.1f} s"
                         f"{m.overruns:>10}{m.cycle_p99_s * 1e3:>8.2f} ms{mark}")
    if seen["robots"]:
        lines.append(f"  {'robot':<16}{'state':<10}{'holds':>6}{'limit hits':>12}{'rejected':>10}"
                     "  joints [rad]")
        for robot, st in sorted(seen["robots"].items()):
            js = seen["states"].get(robot)
            q = (" ".join(f"{v:+.3f}" for v in js.positions) if js is not None else "-")
            detail = f"  ({st.detail})" if st.detail else ""
            lines.append(f"  {robot:<16}{st.state.name:<10}{st.holds:>6}{st.limit_hits:>12}"
                         f"{st.rejected_total:>10}  {q}{detail}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0
