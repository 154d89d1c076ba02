"""The narrow Kortex surface the Gen3 driver uses, as a ``Protocol``, plus its units and enums.

:class:`KortexArm` states exactly the part of Kinova's Kortex API (``kortex_api``, Python) the
driver calls: two transports and routers (TCP 10000 for the Base service, UDP 10001 for
BaseCyclic), one session on each, the servoing mode, admittance, BaseCyclic feedback and
low-level position frames, joint speeds, faults, the gripper and the device's identity. Two
implementations ship: :class:`~xcontrol.drivers.kinova_gen3.kortex_api_arm.KortexApiArm` (over
the real SDK, imported lazily) and
:class:`~xcontrol.drivers.kinova_gen3.simulated.SimulatedKortexArm` (in-process, no arm).

Units on this surface are Kortex's own (``BaseCyclic.proto`` ``ActuatorFeedback`` /
``ActuatorCommand``): joint positions in **degrees**, 0..360 on the wire, velocities in deg/s,
joint speed commands in deg/s, gripper positions as a fraction (Base, 0 open .. 1 closed) or a
percentage (cyclic interconnect, 0 open .. 100 closed). The driver converts to xcontrol's
radians; nothing in this module does.

Enum values are Kortex's (``api_python/doc/markdown/enums/Base/ServoingMode.md``,
``AdmittanceMode.md``, ``SafetyIdentifier.md``, ``enums/Common/ArmState.md``,
``enums/ActuatorConfig/SafetyIdentifierBankA.md`` in Kinovarobotics/kortex).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from xcontrol.errors import DriverError

# ------------------------------------------------------------------ Kortex enums (values)
#: ``Base.ServoingMode``: the boot default, the base runs the loop (high level).
SINGLE_LEVEL_SERVOING = 2
#: ``Base.ServoingMode``: the client sends actuator frames over BaseCyclic (low level).
LOW_LEVEL_SERVOING = 3
#: ``Base.ServoingMode``: bypass (not used by xcontrol).
BYPASS_SERVOING = 4
SERVOING_MODE_NAMES: Mapping[int, str] = {
    0: "UNSPECIFIED_SERVOING_MODE", SINGLE_LEVEL_SERVOING: "SINGLE_LEVEL_SERVOING",
    LOW_LEVEL_SERVOING: "LOW_LEVEL_SERVOING", BYPASS_SERVOING: "BYPASS_SERVOING"}

#: ``Base.AdmittanceMode`` values by xcontrol's config word, plus ``disabled``.
ADMITTANCE: Mapping[str, int] = {"cartesian": 1, "joint": 2, "null_space": 3, "disabled": 4}
ADMITTANCE_DISABLED = ADMITTANCE["disabled"]

#: ``Common.ArmState``.
ARMSTATE_IN_FAULT = 4
ARMSTATE_SERVOING_LOW_LEVEL = 6
ARMSTATE_SERVOING_READY = 7
ARM_STATE_NAMES: Mapping[int, str] = {
    0: "ARMSTATE_UNSPECIFIED", 1: "ARMSTATE_BASE_INITIALIZATION", 2: "ARMSTATE_IDLE",
    3: "ARMSTATE_INITIALIZATION", ARMSTATE_IN_FAULT: "ARMSTATE_IN_FAULT",
    5: "ARMSTATE_MAINTENANCE", ARMSTATE_SERVOING_LOW_LEVEL: "ARMSTATE_SERVOING_LOW_LEVEL",
    ARMSTATE_SERVOING_READY: "ARMSTATE_SERVOING_READY",
    8: "ARMSTATE_SERVOING_PLAYING_SEQUENCE", 9: "ARMSTATE_SERVOING_MANUALLY_CONTROLLED",
    255: "ARMSTATE_RESERVED"}

#: ``Base.SafetyIdentifier`` bits of the base's fault bank.
BASE_SAFETY_BITS: Mapping[int, str] = {
    0x1: "FIRMWARE_UPDATE_FAILURE", 0x2: "EXTERNAL_COMMUNICATION_ERROR",
    0x4: "MAXIMUM_AMBIENT_TEMPERATURE", 0x8: "MAXIMUM_CORE_TEMPERATURE", 0x10: "JOINT_FAULT",
    0x20: "CYCLIC_DATA_JITTER", 0x40: "REACHED_MAXIMUM_EVENT_LOGS",
    0x80: "NO_KINEMATICS_SUPPORT", 0x100: "BRAKE_REMOVAL_FAILURE", 0x200: "NETWORK_ERROR",
    0x400: "UNABLE_TO_REACH_POSE", 0x800: "JOINT_DETECTION_ERROR",
    0x1000: "NETWORK_INITIALIZATION_ERROR", 0x2000: "MAXIMUM_CURRENT",
    0x4000: "MAXIMUM_VOLTAGE", 0x8000: "MINIMUM_VOLTAGE",
    0x800000: "EMERGENCY_STOP_ACTIVATED", 0x1000000: "EMERGENCY_LINE_ACTIVATED",
    0x2000000: "INRUSH_CURRENT_LIMITER_FAULT", 0x4000000: "NVRAM_CORRUPTED",
    0x8000000: "INCOMPATIBLE_FIRMWARE_VERSION", 0x10000000: "POWERON_SELF_TEST_FAILURE",
    0x20000000: "DISCRETE_INPUT_STUCK_ACTIVE", 0x40000000: "ARM_INTO_ILLEGAL_POSITION"}
#: The base fault bit for a joint fault.
JOINT_FAULT = 0x10

#: ``ActuatorConfig.SafetyIdentifierBankA`` bits of an actuator's fault bank A.
ACTUATOR_SAFETY_BITS: Mapping[int, str] = {
    0x1: "FOLLOWING_ERROR", 0x2: "MAXIMUM_VELOCITY", 0x4: "JOINT_LIMIT_HIGH",
    0x8: "JOINT_LIMIT_LOW", 0x10: "STRAIN_GAUGE_MISMATCH", 0x20: "MAXIMUM_TORQUE",
    0x40: "UNRELIABLE_ABSOLUTE_POSITION", 0x80: "MAGNETIC_POSITION", 0x100: "HALL_POSITION",
    0x200: "HALL_SEQUENCE", 0x400: "INPUT_ENCODER_HALL_MISMATCH",
    0x800: "INPUT_ENCODER_INDEX_MISMATCH", 0x1000: "INPUT_ENCODER_MAGNETIC_MISMATCH",
    0x2000: "MAXIMUM_MOTOR_CURRENT", 0x4000: "MOTOR_CURRENT_MISMATCH",
    0x8000: "MAXIMUM_VOLTAGE", 0x10000: "MINIMUM_VOLTAGE", 0x20000: "MAXIMUM_MOTOR_TEMPERATURE",
    0x40000: "MAXIMUM_CORE_TEMPERATURE", 0x80000: "NON_VOLATILE_MEMORY_CORRUPTED",
    0x100000: "MOTOR_DRIVER_FAULT", 0x200000: "EMERGENCY_LINE_ASSERTED",
    0x400000: "COMMUNICATION_TICK_LOST", 0x800000: "WATCHDOG_TRIGGERED",
    0x1000000: "UNRELIABLE_CAPACITIVE_SENSOR", 0x2000000: "UNEXPECTED_GEAR_RATIO",
    0x4000000: "HALL_MAGNETIC_MISMATCH"}
#: Actuator fault bit: the position error exceeded the following-error threshold.
FOLLOWING_ERROR = 0x1

#: BaseCyclic ``Command.frame_id`` wraps after this value (Kortex cyclic example: "frame_id += 1;
#: if frame_id > 65535: frame_id = 0").
FRAME_ID_MAX = 65535
#: ``ActuatorCommand.flags`` value that makes an actuator servo its position command.
SERVOING_FLAG = 1


class KortexTimeout(DriverError):
    """A Kortex call got no answer within its timeout (a lost UDP frame, an unplugged cable)."""


def bit_names(bank: int, names: Mapping[int, str]) -> list[str]:
    """The names of the bits set in a Kortex fault bank (unknown bits as hex).

    Args:
        bank: The bank's integer value.
        names: Bit value -> name.

    Returns:
        The names, lowest bit first; empty when ``bank`` is 0.
    """
    out = []
    rest = int(bank)
    bit = 1
    while rest:
        if rest & bit:
            out.append(names.get(bit, f"0x{bit:x}"))
            rest &= ~bit
        bit <<= 1
    return out


@dataclass(frozen=True, slots=True)
class KortexFeedback:
    """One BaseCyclic feedback frame, in Kortex units.

    Attributes:
        positions_deg: Actuator positions, shape ``(n,)`` [deg], 0..360 as the arm reports them.
        velocities_deg_s: Actuator velocities, shape ``(n,)`` [deg/s].
        arm_state: ``BaseFeedback.active_state`` (a ``Common.ArmState`` value).
        base_fault_bank_a: ``BaseFeedback.fault_bank_a`` (``Base.SafetyIdentifier`` bits).
        base_fault_bank_b: ``BaseFeedback.fault_bank_b``.
        actuator_fault_bank_a: Per actuator ``fault_bank_a``, shape ``(n,)`` int64
            (``ActuatorConfig.SafetyIdentifierBankA`` bits).
        actuator_fault_bank_b: Per actuator ``fault_bank_b``, shape ``(n,)`` int64.
        gripper_percent: The Robotiq's measured position [%] (0 open, 100 closed), or ``nan``
            without a gripper.
    """

    positions_deg: np.ndarray
    velocities_deg_s: np.ndarray
    arm_state: int
    base_fault_bank_a: int = 0
    base_fault_bank_b: int = 0
    actuator_fault_bank_a: np.ndarray | None = None
    actuator_fault_bank_b: np.ndarray | None = None
    gripper_percent: float = float("nan")

    def fault_text(self) -> str:
        """Empty when the arm reports no fault, else a one-line description of every fault."""
        parts = []
        if self.arm_state == ARMSTATE_IN_FAULT:
            parts.append("arm state ARMSTATE_IN_FAULT")
        for label, bank in (("A", self.base_fault_bank_a), ("B", self.base_fault_bank_b)):
            if bank:
                names = bit_names(bank, BASE_SAFETY_BITS if label == "A" else {})
                parts.append(f"base fault bank {label} 0x{bank:x} ({', '.join(names)})")
        for label, banks in (("A", self.actuator_fault_bank_a),
                             ("B", self.actuator_fault_bank_b)):
            if banks is None:
                continue
            for i in np.flatnonzero(banks):
                bank = int(banks[i])
                names = bit_names(bank, ACTUATOR_SAFETY_BITS if label == "A" else {})
                parts.append(f"actuator {i + 1} fault bank {label} 0x{bank:x} "
                             f"({', '.join(names)})")
        return "; ".join(parts)


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """What the arm says about itself (best effort; empty strings when unavailable).

    Attributes:
        firmware: The base's firmware version (``DeviceConfig.GetFirmwareVersion``), decoded.
        serial: The base's serial number (``DeviceConfig.GetSerialNumber``).
        model: The base's model number (``DeviceConfig.GetModelNumber``).
    """

    firmware: str = ""
    serial: str = ""
    model: str = ""


class KortexArm(Protocol):
    """The part of the Kortex API the Gen3 driver uses (degrees on this surface).

    Every method raises :class:`~xcontrol.errors.DriverError` (or :class:`KortexTimeout`) with
    a message naming what failed; none returns an error code.
    """

    def connect(self, *, ip: str, tcp_port: int, udp_port: int, username: str, password: str,
                session_inactivity_timeout_ms: int, connection_inactivity_timeout_ms: int,
                timeout_s: float) -> None:
        """Open the TCP and UDP transports and routers and create a session on each.

        Raises within about ``timeout_s`` [s] when the arm does not answer ("... at IP:PORT")
        or refuses the credentials ("session refused for user X").
        """
        ...

    def close(self) -> None:
        """Close both sessions, then both transports (safe to call twice, never raises)."""
        ...

    def device_info(self) -> DeviceInfo:
        """The base's firmware, serial and model (best effort)."""
        ...

    def actuator_count(self) -> int:
        """``Base.GetActuatorCount``."""
        ...

    def get_servoing_mode(self) -> int:
        """``Base.GetServoingMode`` (a ``Base.ServoingMode`` value)."""
        ...

    def set_servoing_mode(self, mode: int) -> None:
        """``Base.SetServoingMode``."""
        ...

    def set_admittance(self, mode: int) -> None:
        """``Base.SetAdmittance`` (a ``Base.AdmittanceMode`` value; 4 disables it)."""
        ...

    def get_arm_state(self) -> int:
        """``Base.GetArmState`` (a ``Common.ArmState`` value)."""
        ...

    def clear_faults(self) -> None:
        """``Base.ClearFaults``."""
        ...

    def stop(self) -> None:
        """``Base.Stop``: stop any high-level movement."""
        ...

    def refresh_feedback(self) -> KortexFeedback:
        """``BaseCyclic.RefreshFeedback`` over UDP (reads, commands nothing)."""
        ...

    def refresh(self, positions_deg: np.ndarray, frame_id: int,
                gripper_percent: float | None = None) -> KortexFeedback:
        """``BaseCyclic.Refresh``: one low-level frame, returning the feedback frame.

        Args:
            positions_deg: Actuator position commands, shape ``(n,)`` [deg], 0..360.
            frame_id: ``Command.frame_id``, also each actuator's ``command_id`` (0..65535; the
                actuators reject frames that are not newer than the last).
            gripper_percent: Robotiq position command in the frame's interconnect [%]
                (0 open, 100 closed), or ``None`` to leave the gripper alone.
        """
        ...

    def send_joint_speeds(self, speeds_deg_s: np.ndarray) -> None:
        """``Base.SendJointSpeedsCommand`` for every joint, shape ``(n,)`` [deg/s]."""
        ...

    def send_gripper_position(self, fraction: float) -> None:
        """``Base.SendGripperCommand`` in ``GRIPPER_POSITION`` mode, 0 open .. 1 closed."""
        ...
