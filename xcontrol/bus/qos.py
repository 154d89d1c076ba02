"""Quality-of-service presets for every kind of bus traffic, and node liveliness.

Control streams (poses, latents, states, targets) are *latest value*: the publisher drops under
congestion (``CongestionControl.DROP``) rather than delaying newer data, and the receiver keeps a
ring of one (:class:`xcontrol.bus.session.LatestValue`); nothing on the control path queues
without bound. Commands that must not be lost (goals, gripper) are reliable and block. The e-stop
is reliable, blocking, ``Priority.REAL_TIME`` and express (sent at once, never batched), so it
overtakes a flood of control traffic.

Every node declares a liveliness token (:func:`declare_liveliness`) under
:meth:`Keys.liveliness <xcontrol.bus.keys.Keys.liveliness>`; the token disappears when the node's
session closes or its process dies, which :class:`LivelinessWatcher` reports.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from xcontrol.bus.keys import Keys, validate_name
from xcontrol.errors import BusError

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class QoS:
    """How a publisher sends and how its receivers should keep what arrives.

    Attributes:
        name: Preset name, for logs.
        congestion_control: ``DROP`` (a message that meets a full transmission queue is dropped)
            or ``BLOCK`` (the put waits for room).
        priority: Zenoh priority of the traffic.
        express: Send each message at once instead of batching.
        reliability: ``RELIABLE`` or ``BEST_EFFORT``.
        latest_value: Receivers keep only the newest message (a ring of one).
    """

    name: str
    congestion_control: zenoh.CongestionControl
    priority: zenoh.Priority
    express: bool
    reliability: zenoh.Reliability
    latest_value: bool

    def publisher_options(self) -> dict[str, Any]:
        """Keyword arguments for ``zenoh.Session.declare_publisher``."""
        return {"congestion_control": self.congestion_control, "priority": self.priority,
                "express": self.express, "reliability": self.reliability}

    def put_options(self) -> dict[str, Any]:
        """Keyword arguments for a one-off ``zenoh.Session.put``."""
        return {"congestion_control": self.congestion_control, "priority": self.priority,
                "express": self.express}


_R = zenoh.Reliability.RELIABLE
_DROP, _BLOCK = zenoh.CongestionControl.DROP, zenoh.CongestionControl.BLOCK
_P = zenoh.Priority

#: JointTarget: latest value, dropped rather than delayed, interactive priority, express.
TARGET = QoS("target", _DROP, _P.INTERACTIVE_HIGH, True, _R, True)
#: JointState and AppliedCommand: latest value, dropped rather than delayed.
STATE = QoS("state", _DROP, _P.DATA_HIGH, True, _R, True)
#: HumanPose and LatentPose: latest value, dropped rather than delayed.
POSE = QoS("pose", _DROP, _P.DATA_HIGH, True, _R, True)
#: RobotStatus: latest value at normal priority.
STATUS = QoS("status", _DROP, _P.DATA, False, _R, True)
#: Goal, GoalResult and GripperCommand: every message matters, so reliable and blocking.
COMMAND = QoS("command", _BLOCK, _P.INTERACTIVE_HIGH, True, _R, False)
#: EStop: reliable, blocking, highest priority, express.
ESTOP = QoS("estop", _BLOCK, _P.REAL_TIME, True, _R, False)
#: NodeStats: low priority, dropped under congestion.
STATS = QoS("stats", _DROP, _P.DATA_LOW, False, _R, True)

#: Every preset by name.
PRESETS: dict[str, QoS] = {q.name: q for q in (TARGET, STATE, POSE, STATUS, COMMAND, ESTOP,
                                                STATS)}


def declare_liveliness(session: zenoh.Session, keys: Keys,
                       node_name: str) -> zenoh.LivelinessToken:
    """Declare node ``node_name``'s liveliness token; keep the returned token alive.

    The token lives until ``token.undeclare()``, the session closes or the process dies.

    Args:
        session: The node's session.
        keys: The deployment's keys.
        node_name: The node's name (a key-chunk name).

    Returns:
        The token.

    Raises:
        BusError: ``node_name`` is invalid or zenoh refused the declaration.
    """
    key = keys.liveliness(validate_name(node_name, "node name"))
    try:
        return session.liveliness().declare_token(key)
    except zenoh.ZError as e:
        raise BusError(f"cannot declare liveliness token {key!r}: {e}") from e


class LivelinessWatcher:
    """Tracks which nodes of a namespace hold a liveliness token.

    Thread-safe. Tokens that exist when the watcher starts are reported too (history).

    Args:
        session: A session on the deployment's bus.
        keys: The deployment's keys.
        on_change: Optional ``callback(node_name, alive)`` called from a zenoh thread on
            every appearance (``True``) and disappearance (``False``); keep it short.
    """

    def __init__(self, session: zenoh.Session, keys: Keys,
                 on_change: Callable[[str, bool], None] | None = None) -> None:
        self._keys = keys
        self._on_change = on_change
        self._cond = threading.Condition()
        self._alive: set[str] = set()
        self._lost: dict[str, int] = {}
        try:
            self._sub = session.liveliness().declare_subscriber(
                keys.all_liveliness(), self._on_sample, history=True)
        except zenoh.ZError as e:
            raise BusError(f"cannot watch liveliness on {keys.all_liveliness()!r}: {e}") from e

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            node = self._keys.parse(key).name
        except BusError:
            logger.warning("ignoring liveliness token with foreign key %r", key)
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            if alive:
                self._alive.add(node)
            else:
                self._alive.discard(node)
                self._lost[node] = self._lost.get(node, 0) + 1
            self._cond.notify_all()
        if self._on_change is not None:
            self._on_change(node, alive)

    def alive(self) -> frozenset[str]:
        """Names of the nodes whose token is currently present."""
        with self._cond:
            return frozenset(self._alive)

    def losses(self, node: str) -> int:
        """How many times ``node``'s token has disappeared."""
        with self._cond:
            return self._lost.get(node, 0)

    def wait_until(self, predicate: Callable[[frozenset[str]], bool], timeout_s: float) -> bool:
        """Block until ``predicate(alive nodes)`` holds or ``timeout_s`` [s] passes.

        Returns:
            Whether the predicate held.
        """
        with self._cond:
            return self._cond.wait_for(lambda: predicate(frozenset(self._alive)), timeout_s)

    def close(self) -> None:
        """Stop watching."""
        self._sub.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub

    def __enter__(self) -> LivelinessWatcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
