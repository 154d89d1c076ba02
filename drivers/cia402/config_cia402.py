"""Config of the CiA 402 driver (registered type ``cia402``): CANopen servo drives in CSP mode.

One CAN bus, one CiA 402 drive per joint (the series-elastic joint drives of the TIAGo-SEA
variant; see ``README.md`` for what is and is not known about them). Object indices and
defaults follow CiA 301 (PDO, SYNC, heartbeat) and CiA 402-2 / IEC 61800-7-201 (the drive
profile); bus settings are python-can's ``can.Bus(interface=..., channel=..., bitrate=...)``.
Every check here raises :class:`~xcontrol.errors.ConfigError` naming ``cia402.<key>`` or
``cia402.joints[i].<key>``. That the joint names are the robot profile's command joints, in
order, is checked when the driver is built (the profile is not known here).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from xcontrol.drivers.cia402.objects import (
    OBJECTS,
    PDO_MAX_BITS,
    PDO_NUMBERS,
    RPDO_REQUIRED,
    TPDO_REQUIRED,
    interpolation_period,
)

from xcontrol.control.driver import DriverConfig
from xcontrol.errors import ConfigError

#: Bit rates of the CiA 301 bit timing table [bit/s].
BITRATES: tuple[int, ...] = (10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000,
                             1_000_000)
_INTERFACE_RE = re.compile(r"[a-z][a-z0-9_]*")
_INT32_MAX = 2**31 - 1


@dataclass(frozen=True, kw_only=True)
class PdoConfig:
    """One PDO of the pre-defined connection set and the objects it carries, in frame order.

    Attributes:
        number: PDO number 1..4 (RPDO *n*: communication ``0x1400 + n - 1``, mapping
            ``0x1600 + n - 1``, COB-ID ``0x200 + 0x100 (n - 1) + node``; TPDO *n*: ``0x1800``,
            ``0x1A00``, ``0x180 + 0x100 (n - 1) + node``).
        objects: Object indices (sub-index 0), e.g. ``[0x6040, 0x607A]``; at most 64 bits.
    """

    number: int
    objects: tuple[int, ...]


def _default_rpdo() -> tuple[PdoConfig, ...]:
    return (PdoConfig(number=1, objects=(0x6040, 0x607A)),)


def _default_tpdo() -> tuple[PdoConfig, ...]:
    return (PdoConfig(number=1, objects=(0x6041, 0x6064)),
            PdoConfig(number=2, objects=(0x606C,)))


@dataclass(frozen=True, kw_only=True)
class Cia402JointConfig:
    """One joint: its drive on the bus and the conversion between counts and radians.

    ``q [rad] = direction * counts / counts_per_rad + offset_rad`` for the position (``0x6064``,
    ``0x607A``), ``dq [rad/s] = direction * velocity / velocity_units_per_rad_s`` for the
    velocity actual value (``0x606C``).

    Attributes:
        name: The joint's name (the profile's command joint at this position).
        node_id: The drive's CANopen node id, 1..127, unique on the bus.
        counts_per_rad: Position units per radian of the joint (encoder counts times the gear
            ratio, divided by 2 pi) [count/rad], > 0.
        offset_rad: Joint position at 0 counts [rad].
        direction: ``1`` or ``-1``: the sign between counts and the joint's positive direction.
        velocity_units_per_rad_s: Units of ``0x606C`` per rad/s; default ``counts_per_rad``
            (the drive reports counts/s; many drives report rpm or 0.1 rpm instead).
        eds: The drive's EDS or DCF file (relative paths from the working directory); default:
            the driver's built-in CiA 402 dictionary.
    """

    name: str
    node_id: int
    counts_per_rad: float
    offset_rad: float = 0.0
    direction: int = 1
    velocity_units_per_rad_s: float | None = None
    eds: Path | None = None

    @property
    def velocity_scale(self) -> float:
        """Units of ``0x606C`` per rad/s."""
        v = self.velocity_units_per_rad_s
        return self.counts_per_rad if v is None else v


@dataclass(frozen=True, kw_only=True)
class Cia402Config(DriverConfig):
    """A CAN bus of CiA 402 drives run in Cyclic Synchronous Position mode.

    Attributes:
        joints: One entry per command joint of the robot, in the profile's order.
        interface: python-can interface (``socketcan``, ``pcan``, ``kvaser``, ... or
            ``virtual`` for the in-process simulated bus).
        channel: python-can channel (``can0``; any name on ``virtual``).
        bitrate: Bus bit rate [bit/s], one of the CiA 301 rates (1 Mbit/s default); with
            SocketCAN the rate is set with ``ip link`` and this must match it.
        sync_period_s: SYNC period [s]: the drives take a new target and send their state every
            SYNC. Set it to the host period (``1 / host.rate_hz``); 0.5 ms .. 100 ms, exactly
            representable in ``0x60C2`` (µs steps). The default 4 ms (250 Hz) keeps a 7-drive
            bus at 1 Mbit/s near half load with the default mapping (README, "Wiring").
        heartbeat_producer_ms: Written to each drive's producer heartbeat time ``0x1017`` [ms]
            at connect; ``null`` leaves the drive's own setting (it must produce heartbeats).
        heartbeat_timeout_s: Heartbeat consumer time [s]: a drive whose heartbeat is older is
            lost (a fault; nothing is sent until it is cleared). At least 1.5 producer periods.
        sdo_timeout_s: Time a drive has to answer one SDO request [s] (canopen's default 0.3);
            a missing drive fails connect after about this long.
        enable_timeout_s: Time for the CiA 402 state machine walk (and a fault reset) [s].
        first_command_tolerance_rad: The first command after connect or a fault clear must be
            within this of the measured position of every joint [rad].
        velocity_tolerance: Relative slack of the step check [-]: a command stepping faster
            than ``(1 + velocity_tolerance) * hardware_velocity`` is refused.
        stop_command: What disconnect sends before stopping SYNC: ``quick_stop`` (the drive
            brakes and then behaves as its quick stop option code ``0x605A`` says) or
            ``shutdown`` (to READY TO SWITCH ON: power stage off, holding brake engaged).
        rpdo: RPDO mapping; must carry ``0x6040`` and ``0x607A`` exactly once; only those two.
        tpdo: TPDO mapping; must carry ``0x6041`` and ``0x6064``; may carry ``0x606C``
            (velocity), ``0x6061`` (mode display, checked to stay 8), ``0x603F`` (error code,
            reported with faults), ``0x6077``, ``0x60F4``.
        simulated: Start the shipped simulated drives (``drivers/cia402/simulated.py``) on the
            bus at connect, one per joint; needs ``interface: virtual``.
        sim_initial_q: Start positions of the simulated drives, one per joint [rad]; default:
            the middle of each joint's commandable range.
        sim_time_constant_s: First-order time constant of the simulated position loop [s].
    """

    joints: tuple[Cia402JointConfig, ...]
    interface: str = "socketcan"
    channel: str | int = "can0"
    bitrate: int = 1_000_000
    sync_period_s: float = 0.004
    heartbeat_producer_ms: int | None = 50
    heartbeat_timeout_s: float = 0.2
    sdo_timeout_s: float = 0.3
    enable_timeout_s: float = 2.0
    first_command_tolerance_rad: float = 0.01
    velocity_tolerance: float = 0.5
    stop_command: Literal["quick_stop", "shutdown"] = "quick_stop"
    rpdo: tuple[PdoConfig, ...] = field(default_factory=_default_rpdo)
    tpdo: tuple[PdoConfig, ...] = field(default_factory=_default_tpdo)
    simulated: bool = False
    sim_initial_q: tuple[float, ...] | None = None
    sim_time_constant_s: float = 0.02

    def __post_init__(self) -> None:
        self._check_bus()
        self._check_timing()
        self._check_joints()
        self._check_pdos("rpdo", self.rpdo, RPDO_REQUIRED)
        self._check_pdos("tpdo", self.tpdo, TPDO_REQUIRED)
        if self.sim_initial_q is not None:
            if len(self.sim_initial_q) != len(self.joints):
                raise ConfigError(f"cia402.sim_initial_q: {len(self.sim_initial_q)} values for "
                                  f"{len(self.joints)} joints")
            if not all(math.isfinite(v) for v in self.sim_initial_q):
                raise ConfigError(f"cia402.sim_initial_q: must be finite [rad], got "
                                  f"{list(self.sim_initial_q)}")
        if not (math.isfinite(self.sim_time_constant_s) and 0.0 < self.sim_time_constant_s <= 1.0):
            raise ConfigError(f"cia402.sim_time_constant_s: must be in (0, 1] [s], got "
                              f"{self.sim_time_constant_s}")

    # ------------------------------------------------------------------ checks
    def _check_bus(self) -> None:
        if not _INTERFACE_RE.fullmatch(self.interface):
            raise ConfigError(f"cia402.interface: {self.interface!r} is not a python-can "
                              "interface name (e.g. socketcan, pcan, kvaser, virtual)")
        if isinstance(self.channel, str) and not self.channel:
            raise ConfigError("cia402.channel: must not be empty (e.g. can0)")
        if self.bitrate not in BITRATES:
            raise ConfigError(f"cia402.bitrate: {self.bitrate} is not a CiA 301 bit rate; one "
                              f"of {', '.join(map(str, BITRATES))} [bit/s]")
        if self.simulated and self.interface != "virtual":
            raise ConfigError(f"cia402.simulated: simulated drives run only on interface "
                              f"'virtual' (python-can's in-process bus), not "
                              f"{self.interface!r}: they would answer on a real bus")

    def _check_timing(self) -> None:
        p = self.sync_period_s
        if not (math.isfinite(p) and 0.0005 <= p <= 0.1):
            hint = " (it looks like milliseconds; the unit is s)" if p >= 0.5 else ""
            raise ConfigError(f"cia402.sync_period_s: must be in [0.0005, 0.1] [s], got {p}"
                              f"{hint}")
        try:
            interpolation_period(p)
        except ValueError as e:
            raise ConfigError(f"cia402.sync_period_s: {e}") from None
        hb = self.heartbeat_producer_ms
        if hb is not None and not 1 <= hb <= 65535:
            raise ConfigError(f"cia402.heartbeat_producer_ms: must be in [1, 65535] [ms] (0x1017 "
                              f"is UNSIGNED16) or null, got {hb}")
        t = self.heartbeat_timeout_s
        if not (math.isfinite(t) and 0.01 <= t <= 10.0):
            hint = " (it looks like milliseconds; the unit is s)" if t > 10.0 else ""
            raise ConfigError(f"cia402.heartbeat_timeout_s: must be in [0.01, 10] [s], got {t}"
                              f"{hint}")
        if hb is not None and t < 1.5e-3 * hb:
            raise ConfigError(f"cia402.heartbeat_timeout_s: {t} s is shorter than 1.5 heartbeat "
                              f"periods ({1.5e-3 * hb:g} s for heartbeat_producer_ms {hb})")
        for key, lo, hi in (("sdo_timeout_s", 0.01, 5.0), ("enable_timeout_s", 0.05, 30.0)):
            v = getattr(self, key)
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ConfigError(f"cia402.{key}: must be in [{lo}, {hi}] [s], got {v}")
        tol = self.first_command_tolerance_rad
        if not (math.isfinite(tol) and 0.0 < tol <= 0.5):
            raise ConfigError(f"cia402.first_command_tolerance_rad: must be in (0, 0.5] [rad], "
                              f"got {tol}")
        vt = self.velocity_tolerance
        if not (math.isfinite(vt) and 0.0 <= vt <= 10.0):
            raise ConfigError(f"cia402.velocity_tolerance: must be in [0, 10], got {vt}")

    def _check_joints(self) -> None:
        if not self.joints:
            raise ConfigError("cia402.joints: needs one entry per command joint of the robot")
        names: dict[str, int] = {}
        ids: dict[int, int] = {}
        for i, j in enumerate(self.joints):
            at = f"cia402.joints[{i}]"
            if not j.name:
                raise ConfigError(f"{at}.name: must not be empty")
            if j.name in names:
                raise ConfigError(f"{at}.name: {j.name!r} is also joints[{names[j.name]}]")
            names[j.name] = i
            if not 1 <= j.node_id <= 127:
                raise ConfigError(f"{at}.node_id: {j.node_id} is not a CANopen node id (1..127)")
            if j.node_id in ids:
                raise ConfigError(f"{at}.node_id: {j.node_id} is also the node id of "
                                  f"joints[{ids[j.node_id]}] ({self.joints[ids[j.node_id]].name})")
            ids[j.node_id] = i
            if not (math.isfinite(j.counts_per_rad) and 0.0 < j.counts_per_rad <= 1e9):
                raise ConfigError(f"{at}.counts_per_rad: must be in (0, 1e9] [count/rad], got "
                                  f"{j.counts_per_rad}")
            if not (math.isfinite(j.offset_rad) and abs(j.offset_rad) <= 100.0):
                hint = " (it looks like degrees or counts; the unit is rad)" \
                    if math.isfinite(j.offset_rad) else ""
                raise ConfigError(f"{at}.offset_rad: must be finite and within +-100 [rad], got "
                                  f"{j.offset_rad}{hint}")
            if j.direction not in (1, -1):
                raise ConfigError(f"{at}.direction: must be 1 or -1, got {j.direction}")
            v = j.velocity_units_per_rad_s
            if v is not None and not (math.isfinite(v) and 0.0 < v <= 1e9):
                raise ConfigError(f"{at}.velocity_units_per_rad_s: must be in (0, 1e9] or null, "
                                  f"got {v}")
            if j.eds is not None and j.eds.suffix.lower() not in (".eds", ".dcf"):
                raise ConfigError(f"{at}.eds: {str(j.eds)!r} is not an .eds or .dcf file")

    @staticmethod
    def _check_pdos(key: str, pdos: tuple[PdoConfig, ...], required: tuple[int, ...]) -> None:
        kind = key.upper()
        if not pdos:
            raise ConfigError(f"cia402.{key}: needs at least one {kind}")
        seen_numbers: dict[int, int] = {}
        seen_objects: dict[int, int] = {}
        for i, pdo in enumerate(pdos):
            at = f"cia402.{key}[{i}]"
            if pdo.number not in PDO_NUMBERS:
                raise ConfigError(f"{at}.number: {pdo.number} is not a {kind} of the pre-defined "
                                  f"connection set (1..4)")
            if pdo.number in seen_numbers:
                raise ConfigError(f"{at}.number: {kind}{pdo.number} is also "
                                  f"{key}[{seen_numbers[pdo.number]}]")
            seen_numbers[pdo.number] = i
            if not pdo.objects:
                raise ConfigError(f"{at}.objects: must not be empty")
            bits = 0
            for k, index in enumerate(pdo.objects):
                info = OBJECTS.get(index)
                allowed = info is not None and (info.rpdo if key == "rpdo" else info.tpdo)
                if not allowed or info is None:
                    ok = sorted(i for i, o in OBJECTS.items() if (o.rpdo if key == "rpdo"
                                                                  else o.tpdo))
                    raise ConfigError(f"{at}.objects[{k}]: 0x{index:04X} cannot be mapped into "
                                      f"an {kind} by this driver; allowed: "
                                      f"{', '.join(f'0x{x:04X}' for x in ok)}")
                if index in seen_objects:
                    raise ConfigError(f"{at}.objects[{k}]: 0x{index:04X} ({info.name}) is mapped "
                                      f"twice")
                seen_objects[index] = i
                bits += info.bits
            if bits > PDO_MAX_BITS:
                raise ConfigError(f"{at}.objects: {bits} bits do not fit in one CAN frame "
                                  f"({PDO_MAX_BITS} bits); split them over two PDOs")
        for index in required:
            if index not in seen_objects:
                raise ConfigError(f"cia402.{key}: must map 0x{index:04X} "
                                  f"({OBJECTS[index].name})")

    # ------------------------------------------------------------------ helpers
    def counts_limit_problem(self, i: int, q: float) -> str:
        """Why joint ``i`` at ``q`` [rad] has no INT32 count (empty when it has one)."""
        j = self.joints[i]
        counts = j.direction * (q - j.offset_rad) * j.counts_per_rad
        if abs(counts) > _INT32_MAX:
            return (f"cia402.joints[{i}].counts_per_rad: {q:.4f} rad of {j.name} is "
                    f"{counts:.4g} counts, outside INT32 (0x607A, 0x6064)")
        return ""
