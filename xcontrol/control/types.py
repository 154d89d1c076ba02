"""The values that cross the control layer: measured state, targets, applied commands, status.

These are the control layer's own types (layer 4 never imports the bus); the driver host node
converts them to and from :mod:`xcontrol.bus.messages`. Arrays are float64, shape ``(n,)`` in the
robot's command-joint order, read-only. Units: [rad] or [m] for positions, per second for
velocities, per second squared for accelerations. Times are seconds on the *receiver's* monotonic
clock unless a field says otherwise.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np


def frozen_array(values: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    """A read-only float64 copy of ``values``.

    Args:
        values: Any array-like of numbers.

    Returns:
        A new float64 array with ``writeable`` off (the input is never aliased).
    """
    out = np.array(values, dtype=np.float64)
    out.setflags(write=False)
    return out


class HostStatus(enum.Enum):
    """What the driver host is doing this tick.

    * ``OK``: following a fresh, valid target.
    * ``HOLD``: holding still with no target to follow yet (before the first target, after an
      e-stop release, after a fault is cleared or the state stream came back).
    * ``STALE``: the last valid target is older than ``command_timeout_s``; decelerating to a
      stop and holding until a fresh valid target arrives.
    * ``ESTOP``: e-stop latched; stopping as fast as the jerk limits allow, then holding;
      targets are ignored until :meth:`~xcontrol.control.host.DriverHost.release_estop`.
    * ``FAULT``: the backend reported a fault (or refused a command); nothing is sent until
      :meth:`~xcontrol.control.host.DriverHost.clear_fault`.
    * ``DISCONNECTED``: no fresh joint state for ``state_timeout_s`` (or the driver is not
      connected); the host brakes on its own commanded state.
    """

    OK = "ok"
    HOLD = "hold"
    STALE = "stale"
    ESTOP = "estop"
    FAULT = "fault"
    DISCONNECTED = "disconnected"


@dataclass(frozen=True, slots=True)
class JointState:
    """A joint state reading from a driver.

    Attributes:
        t_s: When the reading was taken, on the driver host's monotonic clock [s].
        q: Measured positions, shape ``(n,)`` [rad] or [m].
        dq: Measured velocities, shape ``(n,)``, or ``None`` when the backend has none.
        seq: The backend's frame counter. A reading with the same ``seq`` as the previous one is
            not fresh (the backend sent nothing new, e.g. a dropped UDP frame).
        fault: Empty, or the backend's own fault text (the robot has stopped itself).
    """

    t_s: float
    q: np.ndarray
    dq: np.ndarray | None = None
    seq: int = 0
    fault: str = ""


@dataclass(frozen=True, slots=True)
class JointTarget:
    """A joint-space target for one robot, as handed to the driver host (a latest value).

    Attributes:
        q: Target positions, shape ``(n,)`` [rad] or [m]. Anything is accepted here (NaN,
            wrong length, huge values): the host validates it and rejects it with a counted
            reason; it is never applied unchecked.
        seq: The sender's sequence number; must increase from one target to the next.
        names: Joint names of ``q`` if the sender gives them (any order of the robot's joints);
            ``None`` means the robot's command-joint order.
        stamp_s: The sender's own timestamp [s] (informational; staleness is measured on the
            receiver's clock when the host gets the target). ``nan`` if unknown.
    """

    q: np.ndarray
    seq: int
    names: tuple[str, ...] | None = None
    stamp_s: float = math.nan

    def __post_init__(self) -> None:
        try:
            q = np.array(self.q, dtype=np.float64)
        except (TypeError, ValueError):
            # Kept as an empty vector: the host rejects it as a wrong DoF count.
            q = np.zeros(0)
        q.setflags(write=False)
        object.__setattr__(self, "q", q)
        if self.names is not None:
            object.__setattr__(self, "names", tuple(str(n) for n in self.names))


@dataclass(frozen=True, slots=True)
class AppliedCommand:
    """A joint command: what the host asks a driver for, and what the driver actually applied.

    The host builds one per tick and passes it to
    :meth:`~xcontrol.control.driver.Driver.send_command`, which returns the command it actually
    applied (the same object when it applied it unchanged).

    Attributes:
        t_s: The host tick time on its monotonic clock [s].
        q: Commanded positions, shape ``(n,)`` [rad] or [m].
        dq: Commanded velocities, shape ``(n,)``.
        ddq: Commanded accelerations, shape ``(n,)``.
        dt_s: The trajectory time step of this command (the host period) [s].
        status: The host status when the command was made.
        target_seq: Sequence number of the target being followed, ``-1`` if none.
        epoch: Increases whenever the trajectory is re-seeded from the measured state (engage,
            resume far from the commanded state); within one epoch the commanded positions form
            one continuous, limit-respecting trajectory.
        refused: Empty, or why the driver refused the command (then ``q`` is what it holds).
    """

    t_s: float
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    dt_s: float
    status: HostStatus
    target_seq: int = -1
    epoch: int = 0
    refused: str = ""

    def holding(self, q: np.ndarray, refused: str = "") -> AppliedCommand:
        """This command as a backend that holds at ``q`` (n,) at rest applied it (a refusal
        with its reason, or a backend that sends nothing), with read-only copies."""
        held = frozen_array(q)
        zeros = frozen_array(np.zeros_like(held))
        return AppliedCommand(t_s=self.t_s, q=held, dq=zeros, ddq=zeros, dt_s=self.dt_s,
                              status=self.status, target_seq=self.target_seq,
                              epoch=self.epoch, refused=refused)


@dataclass(frozen=True, slots=True)
class LimitHit:
    """One limit that modified or stopped a command.

    Attributes:
        kind: ``position`` (target clamped), ``workspace`` (end effector outside its box),
            ``jump`` (teleport-like target), ``stop_distance`` (braking to stay inside the
            position limits), ``velocity`` / ``acceleration`` / ``jerk`` (an output finite
            difference over the limit).
        name: The joint (or, for ``workspace``, the segment) concerned.
        value: The offending value, in the kind's unit.
        limit: The limit it was checked against.
    """

    kind: str
    name: str
    value: float
    limit: float
