"""Target validation: the checks a target must pass before the safety shield sees it.

A target is rejected, with one counted reason from :data:`REJECT_REASONS`, when

* ``dof``: its position vector is not ``(n,)`` for the robot's ``n`` command joints;
* ``joint_names``: it names joints, and they are not exactly the robot's (unknown, missing or
  repeated names);
* ``non_finite``: any position is NaN or infinite;
* ``sequence``: its sequence number is not above the last accepted one (duplicate, replayed or
  out of order);
* ``stale``: it was received more than ``command_timeout_s`` ago, on the *receiver's*
  monotonic clock (the sender's stamp alone never decides: a sender whose clock runs behind or
  ahead cannot keep a target alive);
* ``sender_stamp``: optionally, its sender stamp is further than ``max_sender_age_s`` from the
  receiver's clock (only meaningful when both share one monotonic clock, e.g. on one machine).

Rejected targets are never applied; the robot keeps following the last valid one and holds when
that goes stale.
"""

from __future__ import annotations

import math

import numpy as np

from xcontrol.control.types import JointTarget

#: Every reason :func:`check_target` can return, in check order.
REJECT_REASONS: tuple[str, ...] = ("dof", "joint_names", "non_finite", "sequence", "stale",
                                   "sender_stamp")


def order_positions(target: JointTarget, names: tuple[str, ...]) -> np.ndarray | str:
    """The target's positions in the robot's joint order, or the reason they cannot be.

    Args:
        target: The target.
        names: The robot's command-joint names, ``(n,)``.

    Returns:
        Positions, shape ``(n,)`` (the target's own read-only array when already in order), or
        ``"dof"`` / ``"joint_names"``.
    """
    q = target.q
    n = len(names)
    if q.ndim != 1 or q.shape[0] != n:
        return "dof"
    if target.names is None or target.names == names:
        return q
    if len(target.names) != n or len(set(target.names)) != n or set(target.names) != set(names):
        return "joint_names"
    index = {name: i for i, name in enumerate(target.names)}
    return q[[index[name] for name in names]]


def check_target(target: JointTarget, *, names: tuple[str, ...], last_seq: int | None,
                 received_s: float, now_s: float, command_timeout_s: float,
                 max_sender_age_s: float | None = None) -> tuple[np.ndarray | None, str]:
    """Validate one target.

    Args:
        target: The target as received.
        names: The robot's command-joint names, ``(n,)``.
        last_seq: Sequence number of the last accepted target (``None``: none yet).
        received_s: When the host received the target, on its monotonic clock [s].
        now_s: The host's clock now [s].
        command_timeout_s: Oldest acceptable target age on the receiver's clock [s].
        max_sender_age_s: If set, the largest acceptable ``|now_s - target.stamp_s|`` [s]; a
            target without a finite stamp is then rejected too.

    Returns:
        ``(positions, "")`` with positions ``(n,)`` in the robot's joint order when valid, else
        ``(None, reason)`` with ``reason`` one of :data:`REJECT_REASONS`.
    """
    q = order_positions(target, names)
    if isinstance(q, str):
        return None, q
    if not np.isfinite(q).all():
        return None, "non_finite"
    seq = target.seq
    if isinstance(seq, bool) or not isinstance(seq, (int, np.integer)) or (
            last_seq is not None and seq <= last_seq):
        return None, "sequence"
    if not now_s - received_s <= command_timeout_s:
        return None, "stale"
    if max_sender_age_s is not None:
        stamp = target.stamp_s
        if not (math.isfinite(stamp) and abs(now_s - stamp) <= max_sender_age_s):
            return None, "sender_stamp"
    return q, ""
