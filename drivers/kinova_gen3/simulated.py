"""An in-process simulated Gen3 behind the Kortex surface (``kinova_gen3.sdk: simulated``).

:class:`SimulatedKortexArm` implements :class:`~xcontrol.drivers.kinova_gen3.kortex.KortexArm`
so the real driver code (unit conversions, angle unwrapping, servoing modes, frame ids, fault
latching, the 40 Hz speed cap) runs end to end without an arm: ``xcontrol up`` with a Gen3
config and ``sdk: simulated`` needs neither the wheel nor ``--mock``.

It simulates the **SDK surface, not the arm's dynamics**: degrees on its surface (positions
0..360 on the wire), the servoing-mode state machine (it refuses low-level frames unless in
LOW_LEVEL_SERVOING and joint speeds or Base gripper commands in it), BaseCyclic frame ids
(a frame that is not newer than the last is rejected, as the actuators do), the session
watchdogs (``connection_inactivity_timeout`` stops motion, ``session_inactivity_timeout`` closes
the sessions), faults that can be injected and are cleared only by ``ClearFaults``, a following
error when a frame asks for a jump (:data:`FOLLOWING_ERROR_DEG`, the Gen3 User Guide's default
threshold), hardware position limits on the limited joints, admittance with hand guiding
(:meth:`SimulatedKortexArm.push`) and the gripper position. Each actuator is a first-order
servo towards its position command (time constant ``lag_s``), like the mock driver; joint
speeds are followed exactly. No gravity, payload, torque, collision or timing jitter is modelled.

Every call is recorded in :attr:`SimulatedKortexArm.calls` as ``(name, args)`` with args in the
surface's units (degrees), so tests can assert exactly what the driver sent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from xcontrol.drivers.kinova_gen3.kortex import (
    ADMITTANCE_DISABLED,
    ARMSTATE_IN_FAULT,
    ARMSTATE_SERVOING_LOW_LEVEL,
    ARMSTATE_SERVOING_READY,
    FOLLOWING_ERROR,
    FRAME_ID_MAX,
    JOINT_FAULT,
    LOW_LEVEL_SERVOING,
    SERVOING_MODE_NAMES,
    SINGLE_LEVEL_SERVOING,
    DeviceInfo,
    KortexFeedback,
)

from xcontrol.control.timing import Clock, MonotonicClock
from xcontrol.errors import DriverError

#: Following-error threshold of the simulated actuators [deg] (Gen3 User Guide, actuator
#: safety thresholds: following error 5 deg by default).
FOLLOWING_ERROR_DEG = 5.0
_JOINT_LIMIT_HIGH = 0x4
_JOINT_LIMIT_LOW = 0x8
_FRAME_MOD = FRAME_ID_MAX + 1


def _wrap180(x: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.remainder(x + 180.0, 360.0) - 180.0
    return out


def _wire(q_deg: np.ndarray) -> np.ndarray:
    out = np.remainder(q_deg, 360.0)
    out[out >= 360.0] = 0.0
    out.setflags(write=False)
    return out


class SimulatedKortexArm:
    """A simulated Gen3 answering the :class:`~xcontrol.drivers.kinova_gen3.kortex.KortexArm`
    calls (see the module docstring for what is and is not simulated).

    Args:
        clock: Time source of the simulation (the driver's clock; a FakeClock in tests).
        n_joints: Number of actuators.
        initial_deg: Start positions, shape ``(n,)`` [deg] (any real value; reported 0..360).
        lag_s: First-order time constant of the actuators' position loop [s].
        ip: The address the simulated arm answers at.
        tcp_port: Its Kortex TCP port.
        udp_port: Its Kortex UDP port.
        username: The only user it accepts (``None``: any).
        password: The only password it accepts (``None``: any).
        limits_deg: Per joint ``(lower, upper)`` hardware range [deg], ``None`` for a
            continuous joint (default: all continuous).
        gripper: Whether a Robotiq 2F-85 is attached.
    """

    def __init__(self, *, clock: Clock | None = None, n_joints: int = 7,
                 initial_deg: Sequence[float] | np.ndarray | None = None, lag_s: float = 0.02,
                 ip: str = "192.168.1.10", tcp_port: int = 10000, udp_port: int = 10001,
                 username: str | None = None, password: str | None = None,
                 limits_deg: Sequence[tuple[float, float] | None] | None = None,
                 gripper: bool = True) -> None:
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.n = int(n_joints)
        q0 = np.zeros(self.n) if initial_deg is None else np.array(initial_deg, dtype=float)
        if q0.shape != (self.n,):
            raise DriverError(f"simulated Gen3: {q0.size} initial positions for {self.n} joints")
        self.lag_s = float(lag_s)
        self.ip, self.tcp_port, self.udp_port = ip, int(tcp_port), int(udp_port)
        self._username = username
        self._password = password
        lims = list(limits_deg) if limits_deg is not None else [None] * self.n
        if len(lims) != self.n:
            raise DriverError(f"simulated Gen3: {len(lims)} joint ranges for {self.n} joints")
        self._limited = np.array([lim is not None for lim in lims])
        self._lo = np.array([lim[0] if lim is not None else -math.inf for lim in lims])
        self._hi = np.array([lim[1] if lim is not None else math.inf for lim in lims])
        self.has_gripper = bool(gripper)
        #: Every call, oldest first: ``(name, args)`` in Kortex units.
        self.calls: list[tuple[str, tuple[Any, ...]]] = []
        #: Every refusal, oldest first.
        self.refusals: list[str] = []
        #: Frames the actuators dropped because their frame id was not newer than the last.
        self.rejected_frames = 0
        #: Times the connection watchdog stopped the arm.
        self.watchdog_trips = 0
        self.q_deg = q0.copy()  # true (unwrapped) positions [deg]
        self._v = np.zeros(self.n)
        self._target: np.ndarray | None = None  # low-level position commands [deg], 0..360
        self._speeds = np.zeros(self.n)
        self.mode = SINGLE_LEVEL_SERVOING
        self.admittance = ADMITTANCE_DISABLED
        self._base_fault = 0
        self._act_fault = np.zeros(self.n, dtype=np.int64)
        self._last_frame: int | None = None
        #: Gripper position [%] (0 open, 100 closed).
        self.gripper_percent = 0.0 if self.has_gripper else math.nan
        self.connected = False
        self._t = self.clock.now()
        self._last_activity = self._t
        self._session_timeout_s = math.inf
        self._connection_timeout_s = math.inf
        self._tripped = False

    # ------------------------------------------------------------------ test controls
    def inject_fault(self, base_bank: int = JOINT_FAULT, actuator: int | None = None,
                     actuator_bank: int = FOLLOWING_ERROR) -> None:
        """Raise a fault: the base bank gets ``base_bank``; with ``actuator`` (0-based), that
        actuator's bank A gets ``actuator_bank``. The arm stops until ClearFaults."""
        self._advance()
        self._fault(base_bank, actuator, actuator_bank)

    def push(self, q_deg: Sequence[float] | np.ndarray) -> None:
        """Move the arm by hand to ``q_deg`` [deg] (only in admittance, as the real arm)."""
        self._advance()
        if self.admittance == ADMITTANCE_DISABLED:
            raise DriverError("simulated Gen3: the arm is stiff (admittance disabled); it "
                              "cannot be pushed")
        self.q_deg[:] = np.asarray(q_deg, dtype=float)

    @property
    def faulted(self) -> bool:
        """Whether the arm is in fault."""
        return bool(self._base_fault) or bool(self._act_fault.any())

    def names(self) -> list[str]:
        """The recorded call names, in order."""
        return [c[0] for c in self.calls]

    # ------------------------------------------------------------------ KortexArm
    def connect(self, *, ip: str, tcp_port: int, udp_port: int, username: str, password: str,
                session_inactivity_timeout_ms: int, connection_inactivity_timeout_ms: int,
                timeout_s: float) -> None:
        """Answer only at ``ip``/``tcp_port``/``udp_port`` and to the configured user."""
        self.calls.append(("connect", (ip, tcp_port, udp_port, username,
                                       session_inactivity_timeout_ms,
                                       connection_inactivity_timeout_ms)))
        if ip != self.ip or tcp_port != self.tcp_port:
            raise DriverError(f"Kinova Gen3 at {ip}:{tcp_port} is unreachable over TCP within "
                              f"{timeout_s:g} s (simulated: no arm at this address); check the "
                              "Ethernet cable, this PC's static address and kinova_gen3.ip / "
                              "tcp_port")
        if udp_port != self.udp_port:
            raise DriverError(f"Kinova Gen3 at {ip}:{udp_port}: no answer to CreateSession over "
                              f"UDP within {timeout_s:g} s (is kinova_gen3.udp_port right?)")
        if ((self._username is not None and username != self._username)
                or (self._password is not None and password != self._password)):
            raise DriverError(f"Kinova Gen3 at {ip}:{tcp_port}: session refused for user "
                              f"{username!r} (simulated: wrong username or password); check "
                              "kinova_gen3.username and the password in the variable named by "
                              "kinova_gen3.password_env")
        self._advance()
        self.connected = True
        self._session_timeout_s = session_inactivity_timeout_ms / 1000.0
        self._connection_timeout_s = connection_inactivity_timeout_ms / 1000.0
        self._last_activity = self._t
        self._tripped = False

    def close(self) -> None:
        """Close the sessions (the arm keeps its state, as a real one would)."""
        self.calls.append(("close", ()))
        self._advance()
        self.connected = False

    def device_info(self) -> DeviceInfo:
        """Fixed identity of the simulation."""
        self._touch("device_info", ())
        return DeviceInfo(firmware="simulated", serial="SIMULATED-GEN3",
                          model="Gen3 7-DoF (simulated)")

    def actuator_count(self) -> int:
        """The number of simulated actuators."""
        self._touch("actuator_count", ())
        return self.n

    def get_servoing_mode(self) -> int:
        """The current servoing mode."""
        self._touch("get_servoing_mode", ())
        return self.mode

    def set_servoing_mode(self, mode: int) -> None:
        """Switch servoing mode; entering low level holds the current positions."""
        self._touch("set_servoing_mode", (int(mode),))
        if mode not in (SINGLE_LEVEL_SERVOING, LOW_LEVEL_SERVOING):
            self._refuse(f"SetServoingMode({mode}): not simulated")
        if mode == LOW_LEVEL_SERVOING and self.admittance != ADMITTANCE_DISABLED:
            self._refuse("SetServoingMode(LOW_LEVEL_SERVOING): admittance is active")
        if mode == LOW_LEVEL_SERVOING and self.mode != LOW_LEVEL_SERVOING:
            self._target = _wire(self.q_deg.copy())
            self._last_frame = None
        self._speeds[:] = 0.0
        self.mode = int(mode)

    def set_admittance(self, mode: int) -> None:
        """Admittance is a single-level feature."""
        self._touch("set_admittance", (int(mode),))
        if self.mode != SINGLE_LEVEL_SERVOING:
            self._refuse(f"SetAdmittance({mode}) in {SERVOING_MODE_NAMES[self.mode]}")
        self._speeds[:] = 0.0
        self.admittance = int(mode)

    def get_arm_state(self) -> int:
        """IN_FAULT, SERVOING_LOW_LEVEL or SERVOING_READY."""
        self._touch("get_arm_state", ())
        return self._arm_state()

    def clear_faults(self) -> None:
        """Clear every fault (the simulated causes are gone once cleared)."""
        self._touch("clear_faults", ())
        self._base_fault = 0
        self._act_fault[:] = 0
        if self.mode == LOW_LEVEL_SERVOING:
            self._target = _wire(self.q_deg.copy())

    def stop(self) -> None:
        """Stop high-level motion (accepted, and a no-op, in any mode)."""
        self._touch("stop", ())
        self._speeds[:] = 0.0

    def refresh_feedback(self) -> KortexFeedback:
        """The current feedback frame."""
        self._touch("refresh_feedback", ())
        return self._feedback()

    def refresh(self, positions_deg: np.ndarray, frame_id: int,
                gripper_percent: float | None = None) -> KortexFeedback:
        """One low-level frame: new position commands unless refused or out of order."""
        pos = np.array(positions_deg, dtype=float)
        self._touch("refresh", (tuple(pos.tolist()), int(frame_id), gripper_percent))
        if self.mode != LOW_LEVEL_SERVOING:
            self._refuse(f"BaseCyclic.Refresh with commands in {SERVOING_MODE_NAMES[self.mode]} "
                         "(low-level frames need LOW_LEVEL_SERVOING)")
        if pos.shape != (self.n,) or not np.isfinite(pos).all():
            self._refuse(f"BaseCyclic.Refresh: malformed positions {pos.tolist()}")
        if not (0 <= frame_id <= FRAME_ID_MAX):
            self._refuse(f"BaseCyclic.Refresh: frame_id {frame_id} outside 0..{FRAME_ID_MAX}")
        last = self._last_frame
        if last is not None and not 0 < (frame_id - last) % _FRAME_MOD < _FRAME_MOD // 2:
            self.rejected_frames += 1
            return self._feedback()
        self._last_frame = int(frame_id)
        if self.faulted:
            return self._feedback()
        if ((pos < 0.0) | (pos >= 360.0)).any():
            self._refuse(f"BaseCyclic.Refresh: positions must be in [0, 360) deg, got "
                         f"{pos.tolist()}")
        err = np.abs(_wrap180(pos - self.q_deg))
        if (err > FOLLOWING_ERROR_DEG).any():
            j = int(err.argmax())
            self._fault(JOINT_FAULT, j, FOLLOWING_ERROR)
            return self._feedback()
        signed = _wrap180(pos)
        bad = self._limited & ((signed < self._lo) | (signed > self._hi))
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            self._fault(JOINT_FAULT, j, _JOINT_LIMIT_HIGH if signed[j] > 0 else _JOINT_LIMIT_LOW)
            return self._feedback()
        self._target = pos
        if gripper_percent is not None and self.has_gripper:
            self.gripper_percent = float(min(max(gripper_percent, 0.0), 100.0))
        return self._feedback()

    def send_joint_speeds(self, speeds_deg_s: np.ndarray) -> None:
        """Joint speeds [deg/s], single-level only."""
        v = np.array(speeds_deg_s, dtype=float)
        self._touch("send_joint_speeds", (tuple(v.tolist()),))
        if self.mode != SINGLE_LEVEL_SERVOING:
            self._refuse(f"SendJointSpeedsCommand in {SERVOING_MODE_NAMES[self.mode]}")
        if self.admittance != ADMITTANCE_DISABLED:
            self._refuse("SendJointSpeedsCommand while admittance is active")
        if self.faulted:
            self._refuse("SendJointSpeedsCommand while the arm is in fault")
        if v.shape != (self.n,) or not np.isfinite(v).all():
            self._refuse(f"SendJointSpeedsCommand: malformed speeds {v.tolist()}")
        self._speeds[:] = v

    def send_gripper_position(self, fraction: float) -> None:
        """Base gripper command, 0 open .. 1 closed (single-level only)."""
        self._touch("send_gripper_position", (float(fraction),))
        if not self.has_gripper:
            self._refuse("SendGripperCommand: no gripper attached")
        if self.mode != SINGLE_LEVEL_SERVOING:
            self._refuse(f"SendGripperCommand in {SERVOING_MODE_NAMES[self.mode]} (use the "
                         "cyclic frame's interconnect command)")
        if not 0.0 <= fraction <= 1.0:
            self._refuse(f"SendGripperCommand: position {fraction} outside [0, 1]")
        self.gripper_percent = 100.0 * float(fraction)

    # ------------------------------------------------------------------ internals
    def _refuse(self, text: str) -> None:
        self.refusals.append(text)
        raise DriverError(f"simulated Gen3 refused: {text}")

    def _touch(self, name: str, args: tuple[Any, ...]) -> None:
        self.calls.append((name, args))
        if not self.connected:
            raise DriverError(f"simulated Gen3: {name} without a session (connect first)")
        self._advance()
        if self._t - self._last_activity > self._session_timeout_s:
            self.connected = False
            raise DriverError(f"simulated Gen3: the session expired after "
                              f"{self._session_timeout_s:g} s without traffic")
        self._last_activity = self._t
        self._tripped = False

    def _fault(self, base_bank: int, actuator: int | None, actuator_bank: int) -> None:
        self._base_fault |= int(base_bank)
        if actuator is not None:
            self._act_fault[actuator] |= int(actuator_bank)
        self._speeds[:] = 0.0
        self._target = _wire(self.q_deg.copy()) if self.mode == LOW_LEVEL_SERVOING else None

    def _arm_state(self) -> int:
        if self.faulted:
            return ARMSTATE_IN_FAULT
        if self.mode == LOW_LEVEL_SERVOING:
            return ARMSTATE_SERVOING_LOW_LEVEL
        return ARMSTATE_SERVOING_READY

    def _advance(self) -> None:
        now = self.clock.now()
        dt = now - self._t
        if dt <= 0.0:
            return
        q_before = self.q_deg.copy()
        moving_until = now
        if self.connected and not self._tripped:
            deadline = self._last_activity + self._connection_timeout_s
            if now > deadline:
                moving_until = max(self._t, deadline)
        self._move(moving_until - self._t)
        if moving_until < now and not self._tripped:
            # The connection watchdog: the arm stops the session's movements and holds.
            self._tripped = True
            self.watchdog_trips += 1
            self._speeds[:] = 0.0
            if self._target is not None:
                self._target = _wire(self.q_deg.copy())
        self._v = (self.q_deg - q_before) / dt
        self._t = now

    def _move(self, dt: float) -> None:
        if dt <= 0.0 or self.faulted:
            return
        if self.mode == LOW_LEVEL_SERVOING and self._target is not None:
            k = 1.0 if self.lag_s <= 0.0 else 1.0 - math.exp(-dt / self.lag_s)
            self.q_deg += k * _wrap180(self._target - self.q_deg)
        elif self.mode == SINGLE_LEVEL_SERVOING and self._speeds.any():
            self.q_deg += self._speeds * dt
            signed = _wrap180(self.q_deg)
            over = self._limited & ((signed < self._lo) | (signed > self._hi))
            if over.any():
                j = int(np.flatnonzero(over)[0])
                self.q_deg[j] -= signed[j] - min(max(signed[j], self._lo[j]), self._hi[j])
                self._fault(JOINT_FAULT, j,
                            _JOINT_LIMIT_HIGH if signed[j] > 0 else _JOINT_LIMIT_LOW)

    def _feedback(self) -> KortexFeedback:
        vel = self._v.copy()
        vel.setflags(write=False)
        fa = self._act_fault.copy()
        fa.setflags(write=False)
        zeros = np.zeros(self.n, dtype=np.int64)
        zeros.setflags(write=False)
        return KortexFeedback(positions_deg=_wire(self.q_deg.copy()), velocities_deg_s=vel,
                              arm_state=self._arm_state(), base_fault_bank_a=self._base_fault,
                              actuator_fault_bank_a=fa, actuator_fault_bank_b=zeros,
                              gripper_percent=self.gripper_percent)


__all__ = ["FOLLOWING_ERROR_DEG", "SimulatedKortexArm"]
