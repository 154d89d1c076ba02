"""One-shot commands to a running deployment: ``xcontrol goal``, ``gripper`` and ``estop``.

    xcontrol goal kinova_gen3 0.45 0.0 0.40 --frame base --horizon 2.0 --wait
    xcontrol gripper kinova_gen3 close
    xcontrol estop                      # every robot; xcontrol estop --robot tiago_dual
    xcontrol estop --release

Each joins the deployment's bus (``--config``, else the default loopback endpoint), waits until
a subscriber matches the key (``--timeout``) and then puts its single message. The e-stop is sent
even when nobody matched in time (and the exit status says so).
"""

from __future__ import annotations

import argparse
import os
import random
import sys
import threading
import time
from pathlib import Path
from typing import Any

from xcontrol.cli import positive_seconds

#: Time the session gets to deliver a reliable put before it closes [s].
_FLUSH_S = 0.1


def _bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None,
                   help="deployment YAML whose bus to join (default: tcp/127.0.0.1:7450)")
    p.add_argument("--timeout", type=positive_seconds, default=3.0,
                   help="seconds to wait for a subscriber to match (default 3)")


def register(sub: argparse._SubParsersAction) -> None:
    g = sub.add_parser("goal", help="send an end-effector goal to a robot's policy node")
    g.add_argument("robot", help="robot name")
    g.add_argument("xyz", nargs=3, type=float, metavar="XYZ",
                   help="goal x y z [m]")
    g.add_argument("--frame", default="base",
                   help="frame of the goal: base, body or an aligned frame (default base)")
    g.add_argument("--horizon", type=positive_seconds, default=2.0, help="time to reach it [s]")
    g.add_argument("--arm", choices=("right", "left"), default="right", help="arm (default right)")
    g.add_argument("--wait", action="store_true", help="wait for the goal's result and print it")
    _bus_args(g)
    g.set_defaults(func=run_goal)
    r = sub.add_parser("gripper", help="open or close a robot's gripper")
    r.add_argument("robot", help="robot name")
    r.add_argument("action", choices=("open", "close"))
    _bus_args(r)
    r.set_defaults(func=run_gripper)
    e = sub.add_parser("estop", help="engage (or --release) the e-stop of every robot or one")
    e.add_argument("--robot", default=None, help="only this robot (default: every robot)")
    e.add_argument("--release", action="store_true", help="release instead of engage")
    e.add_argument("--reason", default="", help="shown in the logs and the run summary")
    _bus_args(e)
    e.set_defaults(func=run_estop)


def _sender() -> str:
    return f"cli_{os.getpid()}"


def _put_once(args: argparse.Namespace, key: str, msg_type: Any, qos: Any, msg: Any,
              what: str, *, always: bool = False,
              before_put: Any = None) -> tuple[bool, Any]:
    """Join the bus, wait for a match, put ``msg`` once; ``(matched, session)`` is not kept."""
    from xcontrol.bus.session import Publisher, open_session
    from xcontrol.cli.cmd_status import deployment_bus

    bus = deployment_bus(args.config)
    with open_session(bus) as session:
        with Publisher(session, key, msg_type, sender=_sender(), qos=qos) as pub:
            matched = pub.wait_matched(args.timeout)
            if not matched:
                sys.stderr.write(f"xcontrol {what}: nothing subscribed to {key} on "
                                 f"{', '.join(bus.connect)} within {args.timeout:g} s\n")
                if not always:
                    return False, None
            extra = before_put(session) if before_put is not None else None
            pub.put(msg)
            result = extra() if callable(extra) else None
            time.sleep(_FLUSH_S)
    return matched, result


def run_goal(args: argparse.Namespace) -> int:
    import numpy as np

    from xcontrol.bus import messages as msgs
    from xcontrol.bus import qos
    from xcontrol.bus.keys import Keys
    from xcontrol.bus.session import Subscriber
    from xcontrol.cli.cmd_status import deployment_bus

    keys: Keys = deployment_bus(args.config).keys
    goal_id = random.getrandbits(48)
    msg = msgs.Goal(robot=args.robot, arm="RA" if args.arm == "right" else "LA",
                    position=np.array(args.xyz, dtype=np.float64), frame=args.frame,
                    horizon_s=args.horizon, goal_id=goal_id)
    results: list[Any] = []
    done = threading.Event()

    def on_result(r: Any) -> None:
        if r.goal_id == goal_id:
            results.append(r)
            done.set()

    def subscribe(session: Any) -> Any:
        if not args.wait:
            return None
        sub = Subscriber(session, keys.goal_result(args.robot), msgs.GoalResult, on_result)

        def wait() -> Any:
            done.wait(args.horizon + 15.0)
            sub.close()
            return results[0] if results else None

        return wait

    matched, result = _put_once(args, keys.goal(args.robot), msgs.Goal, qos.COMMAND, msg,
                                "goal", before_put=subscribe)
    if not matched:
        return 1
    if not args.wait:
        sys.stdout.write(f"goal {goal_id} sent to {args.robot}: {list(args.xyz)} m in "
                         f"{args.frame}, horizon {args.horizon:g} s\n")
        return 0
    if result is None:
        sys.stdout.write(f"goal {goal_id}: no result within {args.horizon + 15:g} s\n")
        return 1
    state = "reached" if result.reached else "FAILED"
    reason = f" ({result.reason})" if result.reason else ""
    sys.stdout.write(f"goal {goal_id} {state}: end effector {result.final_distance_m:.4f} m "
                     f"from the goal{reason}\n")
    return 0 if result.reached else 1


def run_gripper(args: argparse.Namespace) -> int:
    from xcontrol.bus import messages as msgs
    from xcontrol.bus import qos
    from xcontrol.cli.cmd_status import deployment_bus

    keys = deployment_bus(args.config).keys
    msg = msgs.GripperCommand(robot=args.robot, close=args.action == "close")
    matched, _ = _put_once(args, keys.gripper(args.robot), msgs.GripperCommand, qos.COMMAND,
                           msg, "gripper")
    if matched:
        sys.stdout.write(f"gripper {args.action} sent to {args.robot}\n")
    return 0 if matched else 1


def run_estop(args: argparse.Namespace) -> int:
    from xcontrol.bus import messages as msgs
    from xcontrol.bus import qos
    from xcontrol.cli.cmd_status import deployment_bus

    keys = deployment_bus(args.config).keys
    key = keys.estop(args.robot)
    reason = args.reason or ("released from the command line" if args.release
                             else "engaged from the command line")
    msg = msgs.EStop(engage=not args.release, reason=reason)
    matched, _ = _put_once(args, key, msgs.EStop, qos.ESTOP, msg, "estop", always=True)
    who = args.robot or "every robot"
    sys.stdout.write(f"e-stop {'released' if args.release else 'ENGAGED'} for {who} on {key}"
                     f"{'' if matched else ' (no driver matched in time)'}\n")
    return 0 if matched else 1
