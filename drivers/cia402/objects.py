"""CiA 402 and CiA 301 constants shared by the driver, its config and the simulated drive.

Object indices, data types and the state machine are those of CiA 402-2 (IEC 61800-7-201, the
CANopen drive profile) and CiA 301 (the CANopen application layer: PDO, SYNC, NMT, heartbeat):

* Controlword ``0x6040`` and statusword ``0x6041`` with the power drive system state machine
  (CiA 402-2 section "device control"): the command a controlword encodes is read from bits 0-3
  and 7, the state a statusword reports from bits 0-3, 5 and 6 (masks below, the same table as
  canopen's ``canopen.profiles.p402``).
* Modes of operation ``0x6060`` / display ``0x6061``: 8 is Cyclic Synchronous Position (CSP),
  where the drive takes a new target position ``0x607A`` at every SYNC; ``0x6502`` lists the
  supported modes (bit 7: CSP).
* Position actual ``0x6064``, velocity actual ``0x606C`` (in the drive's velocity unit), torque
  actual ``0x6077``, following error actual ``0x60F4``; interpolation time period ``0x60C2``
  (sub 1 value, sub 2 power of ten: the cycle the drive interpolates over in CSP).
* PDOs (CiA 301): RPDO *n* communication ``0x1400 + n - 1`` and mapping ``0x1600 + n - 1``, TPDO
  *n* ``0x1800 + n - 1`` / ``0x1A00 + n - 1``; the pre-defined connection set gives RPDO 1-4
  the COB-IDs ``0x200/0x300/0x400/0x500 + node`` and TPDO 1-4 ``0x180/0x280/0x380/0x480 +
  node``; a mapping entry is ``index << 16 | subindex << 8 | bits``; bit 31 of a COB-ID marks
  the PDO not valid; transmission type 1 means every SYNC.
* Producer heartbeat time ``0x1017`` [ms]; heartbeat COB-ID ``0x700 + node`` carrying the NMT
  state (0 boot-up, 4 stopped, 5 operational, 127 pre-operational).

No vendor SDK is imported at module level: :func:`object_dictionary` imports ``canopen`` when
called, so the config can be validated on a machine without the ``hardware`` extra.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import Any

# ---------------------------------------------------------------------------- object indices
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
ERROR_CODE = 0x603F
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
FOLLOWING_ERROR_WINDOW = 0x6065
VELOCITY_ACTUAL = 0x606C
TORQUE_ACTUAL = 0x6077
TARGET_POSITION = 0x607A
INTERPOLATION_TIME_PERIOD = 0x60C2
FOLLOWING_ERROR_ACTUAL = 0x60F4
SUPPORTED_DRIVE_MODES = 0x6502
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
PRODUCER_HEARTBEAT_TIME = 0x1017

#: Mode of operation 8: Cyclic Synchronous Position (CiA 402-2).
MODE_CSP = 8
#: Bit of ``0x6502`` that says CSP is supported.
SUPPORTED_CSP_BIT = 1 << 7

RPDO_COMM = 0x1400
RPDO_MAPPING = 0x1600
TPDO_COMM = 0x1800
TPDO_MAPPING = 0x1A00
#: Pre-defined connection set COB-ID bases of PDO 1 (PDO n adds ``0x100 * (n - 1)``).
RPDO_COB_BASE = 0x200
TPDO_COB_BASE = 0x180
#: Bit 31 of a PDO COB-ID: the PDO is not valid (disabled).
PDO_NOT_VALID = 1 << 31
#: PDOs of the pre-defined connection set (numbers 1..4), the ones this driver configures.
PDO_NUMBERS = (1, 2, 3, 4)
#: Transmission type "synchronous, every SYNC" (CiA 301).
TRANS_TYPE_EVERY_SYNC = 1
#: A PDO carries at most 8 data bytes on classical CAN.
PDO_MAX_BITS = 64

SYNC_COB_ID = 0x80
EMCY_COB_BASE = 0x80
SDO_RX_COB_BASE = 0x600    # client -> server (the master's requests)
SDO_TX_COB_BASE = 0x580    # server -> client (the drive's responses)
HEARTBEAT_COB_BASE = 0x700
NMT_COB_ID = 0x000

#: NMT states as carried by the heartbeat (CiA 301).
NMT_BOOTUP = 0
NMT_STOPPED = 4
NMT_OPERATIONAL = 5
NMT_PRE_OPERATIONAL = 127
NMT_STATE_NAMES = {0: "BOOT-UP", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}

# ---------------------------------------------------------------------------- controlword
#: Device control commands (controlword values, CiA 402-2).
CW_DISABLE_VOLTAGE = 0x00
CW_QUICK_STOP = 0x02
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_DISABLE_OPERATION = 0x07
CW_ENABLE_OPERATION = 0x0F
#: Bit 7: fault reset, acted on at its rising edge.
CW_FAULT_RESET = 0x80


class Command402(enum.Enum):
    """The device control command a controlword encodes (CiA 402-2, bits 0-3 and 7)."""

    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"                       # also "disable operation" (same bits)
    ENABLE_OPERATION = "enable operation"         # also "switch on + enable operation"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"                   # bit 7 set (edge detection is the drive's)


def decode_controlword(cw: int) -> Command402:
    """The command in controlword ``cw`` (bit 7 wins, then the CiA 402-2 command table)."""
    if cw & 0x80:
        return Command402.FAULT_RESET
    if cw & 0x02 == 0:
        return Command402.DISABLE_VOLTAGE
    if cw & 0x06 == 0x02:
        return Command402.QUICK_STOP
    if cw & 0x07 == 0x06:
        return Command402.SHUTDOWN
    if cw & 0x0F == 0x07:
        return Command402.SWITCH_ON
    return Command402.ENABLE_OPERATION


# ---------------------------------------------------------------------------- statusword
class State402(enum.Enum):
    """Power drive system states (CiA 402-2), named as canopen's ``BaseNode402`` names them."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"
    UNKNOWN = "UNKNOWN"


#: (mask, value, state) of the statusword (CiA 402-2).
STATUSWORD_STATES: tuple[tuple[int, int, State402], ...] = (
    (0x4F, 0x00, State402.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State402.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State402.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State402.SWITCHED_ON),
    (0x6F, 0x27, State402.OPERATION_ENABLED),
    (0x6F, 0x07, State402.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State402.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State402.FAULT),
)
#: The statusword bits 0-6 each state sets (used by the simulated drive).
STATE_BITS: dict[State402, int] = {
    State402.NOT_READY_TO_SWITCH_ON: 0x00,
    State402.SWITCH_ON_DISABLED: 0x40,
    State402.READY_TO_SWITCH_ON: 0x21,
    State402.SWITCHED_ON: 0x33,          # bit 4: voltage enabled
    State402.OPERATION_ENABLED: 0x37,
    State402.QUICK_STOP_ACTIVE: 0x17,
    State402.FAULT_REACTION_ACTIVE: 0x1F,
    State402.FAULT: 0x08,
}
#: Statusword bit 9: remote (the controlword is in effect).
SW_REMOTE = 1 << 9
#: Statusword bit 12 in CSP: the drive follows the target position.
SW_CSP_FOLLOWING = 1 << 12


def decode_statusword(sw: int) -> State402:
    """The state statusword ``sw`` reports."""
    for mask, value, state in STATUSWORD_STATES:
        if sw & mask == value:
            return state
    return State402.UNKNOWN


def next_controlword(state: State402) -> int:
    """The controlword that moves a drive in ``state`` one step towards OPERATION ENABLED.

    FAULT is not handled here (a fault reset needs a rising edge of bit 7 and is only done on
    request); a drive in QUICK STOP ACTIVE is taken through SWITCH ON DISABLED (transition 12),
    since the direct transition 16 depends on the drive's quick stop option code.
    """
    return {
        State402.SWITCH_ON_DISABLED: CW_SHUTDOWN,           # transition 2
        State402.READY_TO_SWITCH_ON: CW_SWITCH_ON,          # transition 3
        State402.SWITCHED_ON: CW_ENABLE_OPERATION,          # transition 4
        State402.OPERATION_ENABLED: CW_ENABLE_OPERATION,    # stay
    }.get(state, CW_DISABLE_VOLTAGE)


# ---------------------------------------------------------------------------- objects
# CANopen data type codes (CiA 301).
INTEGER8 = 0x2
INTEGER16 = 0x3
INTEGER32 = 0x4
UNSIGNED8 = 0x5
UNSIGNED16 = 0x6
UNSIGNED32 = 0x7
_STRUCTS = {INTEGER8: "<b", INTEGER16: "<h", INTEGER32: "<i", UNSIGNED8: "<B",
            UNSIGNED16: "<H", UNSIGNED32: "<I"}


@dataclass(frozen=True)
class ObjectInfo:
    """One CiA 402 object (sub-index 0) the driver can map or access.

    Attributes:
        name: Its name in CiA 402-2.
        data_type: CANopen data type code (CiA 301).
        access: ``rw`` or ``ro``.
        rpdo: Whether the driver may map it into an RPDO (it writes it every cycle).
        tpdo: Whether the driver may map it into a TPDO (it decodes it).
    """

    name: str
    data_type: int
    access: str
    rpdo: bool = False
    tpdo: bool = False

    @property
    def bits(self) -> int:
        """Size [bit]."""
        return 8 * struct.calcsize(_STRUCTS[self.data_type])

    @property
    def fmt(self) -> str:
        """Little-endian :mod:`struct` format."""
        return _STRUCTS[self.data_type]


#: The sub-index-0 objects of the built-in dictionary (CiA 402-2 and CiA 301 names and types).
OBJECTS: dict[int, ObjectInfo] = {
    DEVICE_TYPE: ObjectInfo("Device type", UNSIGNED32, "ro"),
    ERROR_REGISTER: ObjectInfo("Error register", UNSIGNED8, "ro"),
    PRODUCER_HEARTBEAT_TIME: ObjectInfo("Producer heartbeat time", UNSIGNED16, "rw"),
    ERROR_CODE: ObjectInfo("Error code", UNSIGNED16, "ro", tpdo=True),
    CONTROLWORD: ObjectInfo("Controlword", UNSIGNED16, "rw", rpdo=True),
    STATUSWORD: ObjectInfo("Statusword", UNSIGNED16, "ro", tpdo=True),
    MODES_OF_OPERATION: ObjectInfo("Modes of operation", INTEGER8, "rw"),
    MODES_OF_OPERATION_DISPLAY: ObjectInfo("Modes of operation display", INTEGER8, "ro",
                                           tpdo=True),
    POSITION_ACTUAL: ObjectInfo("Position actual value", INTEGER32, "ro", tpdo=True),
    FOLLOWING_ERROR_WINDOW: ObjectInfo("Following error window", UNSIGNED32, "rw"),
    VELOCITY_ACTUAL: ObjectInfo("Velocity actual value", INTEGER32, "ro", tpdo=True),
    TORQUE_ACTUAL: ObjectInfo("Torque actual value", INTEGER16, "ro", tpdo=True),
    TARGET_POSITION: ObjectInfo("Target position", INTEGER32, "rw", rpdo=True),
    FOLLOWING_ERROR_ACTUAL: ObjectInfo("Following error actual value", INTEGER32, "ro",
                                       tpdo=True),
    SUPPORTED_DRIVE_MODES: ObjectInfo("Supported drive modes", UNSIGNED32, "ro"),
}
#: Objects an RPDO must carry (each exactly once over all RPDOs).
RPDO_REQUIRED = (CONTROLWORD, TARGET_POSITION)
#: Objects the TPDOs must carry.
TPDO_REQUIRED = (STATUSWORD, POSITION_ACTUAL)


def mapping_entry(index: int, subindex: int = 0, bits: int | None = None) -> int:
    """A PDO mapping entry ``index << 16 | subindex << 8 | bits`` (CiA 301)."""
    if bits is None:
        bits = OBJECTS[index].bits
    return (index << 16) | (subindex << 8) | bits


def interpolation_period(period_s: float) -> tuple[int, int]:
    """``0x60C2`` for a cycle of ``period_s`` [s]: (value, exponent), period = value * 10^exp.

    The value is an UNSIGNED8 and the exponent an INTEGER8 (CiA 402-2); the coarsest exponent
    in -3 (ms) .. -6 (µs) that represents the period exactly (to 1 µs) in 1..255 is used.

    Raises:
        ValueError: The period cannot be written that way.
    """
    for exp in (-3, -4, -5, -6):
        value = round(period_s * 10 ** (-exp))
        if 1 <= value <= 255 and abs(value * 10.0 ** exp - period_s) < 1e-7:
            return value, exp
    raise ValueError(f"a period of {period_s} s has no exact 0x60C2 form (value 1..255 times "
                     "10^-3..10^-6)")


def object_dictionary(node_id: int) -> Any:
    """A ``canopen.ObjectDictionary`` with the CiA 301/402 objects this driver uses.

    It holds :data:`OBJECTS`, ``0x60C2`` and the four RPDO/TPDO communication and mapping
    records of the pre-defined connection set (COB-IDs for ``node_id``; by default RPDO 1
    carries the controlword and TPDO 1 the statusword, asynchronous, the rest disabled). It is
    what the driver uses for a drive without an EDS file and what the simulated drive serves.

    Args:
        node_id: The drive's node id (1..127), for the default COB-IDs.
    """
    import canopen
    from canopen.objectdictionary import ODRecord, ODVariable

    od = canopen.ObjectDictionary()
    od.node_id = node_id

    def var(name: str, index: int, sub: int, data_type: int, access: str,
            default: int | None = 0) -> Any:
        v = ODVariable(name, index, sub)
        v.data_type = data_type
        v.access_type = access
        v.default = default
        v.pdo_mappable = index >= 0x6000
        return v

    for index, info in OBJECTS.items():
        od.add_object(var(info.name, index, 0, info.data_type, info.access))
    od[SUPPORTED_DRIVE_MODES].default = SUPPORTED_CSP_BIT | 0x1 | 0x4 | 0x20   # CSP, PP, PV, HM
    od[DEVICE_TYPE].default = 0x00020192       # CiA 402 servo drive (profile 402 = 0x192)
    rec = ODRecord("Interpolation time period", INTERPOLATION_TIME_PERIOD)
    rec.add_member(var("Highest sub-index supported", INTERPOLATION_TIME_PERIOD, 0, UNSIGNED8,
                       "const", 2))
    rec.add_member(var("Interpolation time period value", INTERPOLATION_TIME_PERIOD, 1,
                       UNSIGNED8, "rw", 1))
    rec.add_member(var("Interpolation time index", INTERPOLATION_TIME_PERIOD, 2, INTEGER8,
                       "rw", -3))
    od.add_object(rec)

    for n in PDO_NUMBERS:
        for comm, mapping, base, kind in ((RPDO_COMM, RPDO_MAPPING, RPDO_COB_BASE, "RPDO"),
                                          (TPDO_COMM, TPDO_MAPPING, TPDO_COB_BASE, "TPDO")):
            cob = base + 0x100 * (n - 1) + node_id
            first = n == 1
            if not first:
                cob |= PDO_NOT_VALID
            ci = comm + n - 1
            c = ODRecord(f"{kind}{n} communication parameter", ci)
            c.add_member(var("Highest sub-index supported", ci, 0, UNSIGNED8, "const", 5))
            c.add_member(var("COB-ID", ci, 1, UNSIGNED32, "rw", cob))
            c.add_member(var("Transmission type", ci, 2, UNSIGNED8, "rw", 255))
            c.add_member(var("Inhibit time", ci, 3, UNSIGNED16, "rw", 0))
            c.add_member(var("Event timer", ci, 5, UNSIGNED16, "rw", 0))
            od.add_object(c)
            mi = mapping + n - 1
            m = ODRecord(f"{kind}{n} mapping parameter", mi)
            obj = CONTROLWORD if kind == "RPDO" else STATUSWORD
            m.add_member(var("Number of mapped objects", mi, 0, UNSIGNED8, "rw",
                             1 if first else 0))
            for sub in range(1, 9):
                m.add_member(var(f"Mapped object {sub}", mi, sub, UNSIGNED32, "rw",
                                 mapping_entry(obj) if first and sub == 1 else 0))
            od.add_object(m)
    return od
