"""The CiA 402 driver (registered type ``cia402``): CANopen servo drives in CSP mode.

One ``canopen.Network`` on one python-can bus, one ``canopen.RemoteNode`` per joint. The drives
run Cyclic Synchronous Position (mode 8, CiA 402-2 / IEC 61800-7-201): the driver sends SYNC
every ``sync_period_s``; each drive takes the controlword and target position of its RPDO at a
SYNC and answers with TPDOs (statusword, position actual, velocity actual) on the same SYNC.

``connect`` (blocking, bounded by the timeouts in the config):

1. opens the bus and asks every drive for its statusword ``0x6041`` by SDO, all at once; a
   drive that does not answer within ``sdo_timeout_s`` is a :class:`DriverError` naming its
   node id and joint, and nothing has been written to any drive;
2. per drive, by SDO in NMT PRE-OPERATIONAL: producer heartbeat ``0x1017``, the RPDO/TPDO
   mapping of the config (unused PDOs 1-4 disabled), interpolation period ``0x60C2``, mode of
   operation 8 checked in ``0x6061``, then reads position actual ``0x6064`` and writes it as
   target position ``0x607A``;
3. waits for every heartbeat, starts the nodes (NMT OPERATIONAL), starts SYNC, waits for the
   first TPDO of every drive;
4. walks the CiA 402 state machine through the RPDO controlword (SWITCH ON DISABLED -> READY
   TO SWITCH ON -> SWITCHED ON -> OPERATION ENABLED), the target following the measured
   position until each drive is enabled. A drive already in FAULT is not reset here: the
   driver connects with that fault reported, and :meth:`Cia402Driver.clear_fault` resets it.

The host's tick never waits on the bus: :meth:`~Cia402Driver.read_state` returns the latest
TPDO values (stored by callbacks in canopen's receive thread, under a lock) and
:meth:`~Cia402Driver.send_command` only updates the data of the RPDOs that python-can transmits
every SYNC period (``PdoMap.start``/``update``; on SocketCAN the kernel's broadcast manager
times them). ``seq`` increases once every drive has sent a new position.

Faults (a drive not OPERATION ENABLED, a heartbeat older than ``heartbeat_timeout_s`` or a
heartbeat reporting another NMT state, the mode display leaving 8, a refused command) latch:
the next state reports them, the RPDOs stop (nothing is sent; the drives hold their last
target), SYNC and the TPDOs go on. :meth:`~Cia402Driver.clear_fault` resets them (controlword
bit 7 rising edge for drives in FAULT) and re-enables every drive at its measured position;
the first command afterwards must be the measured position again.

Heartbeat and TPDO ages are measured on ``time.monotonic`` (the bus runs in real time whatever
clock the host uses); state time stamps use the injected clock. Sources: CiA 301 (NMT, SYNC,
PDO, heartbeat), CiA 402-2 (drive profile), canopen (https://canopen.readthedocs.io: Network,
RemoteNode, PDO maps, SYNC producer, NMT heartbeat callbacks), python-can
(https://python-can.readthedocs.io: ``can.Bus``, cyclic sending).
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from xcontrol.drivers.cia402 import objects as obj
from xcontrol.drivers.cia402.config_cia402 import Cia402Config, Cia402JointConfig, PdoConfig
from xcontrol.drivers.cia402.objects import State402

from xcontrol.control.driver import Driver, register_driver, requires_connected
from xcontrol.control.safety import hardware_refusal
from xcontrol.control.timing import Clock
from xcontrol.control.types import AppliedCommand, JointState
from xcontrol.errors import ConfigError, DriverError
from xcontrol.robots.limits import JointLimits

logger = logging.getLogger(__name__)

#: How long canopen's receive thread blocks per read [s]; short so that disconnect is quick.
_NOTIFIER_CYCLE_S = 0.1
#: Time for 0x6061 to show the mode written to 0x6060 [s] (canopen's p402 allows 0.5 s).
_MODE_TIMEOUT_S = 0.5
#: Objects every drive's dictionary must have.
_REQUIRED_OBJECTS = (obj.CONTROLWORD, obj.STATUSWORD, obj.MODES_OF_OPERATION,
                     obj.MODES_OF_OPERATION_DISPLAY, obj.POSITION_ACTUAL, obj.TARGET_POSITION)
_STATE_NAMES = obj.NMT_STATE_NAMES


def _import_sdk() -> tuple[Any, Any]:
    try:
        import can
        import canopen
    except ImportError as e:
        raise DriverError(f"the cia402 driver needs python-can and canopen ({e}); install the "
                          "hardware extra: pip install 'xcontrol[hardware]'") from e
    return canopen, can


@dataclass
class _Slot:
    """Where one object sits in a PDO: the canopen ``PdoMap``, byte offset, struct format."""

    pdo: Any
    offset: int
    fmt: str


@dataclass
class _Drive:
    """One joint's drive as the driver sees it."""

    i: int
    joint: Cia402JointConfig
    node: Any                                   # canopen.RemoteNode
    rpdos: list[Any] = field(default_factory=list)
    slots: dict[int, _Slot] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"joint {self.joint.name} (node {self.joint.node_id})"


@register_driver("cia402")
class Cia402Driver(Driver):
    """CANopen CiA 402 drives in Cyclic Synchronous Position mode (see the module docstring).

    Positions convert as ``q [rad] = direction * counts / counts_per_rad + offset_rad`` per
    joint; commands are rounded to whole counts (at most half a count off).

    Like the hardware would, :meth:`send_command` refuses (returning the held command with
    ``refused`` set, and latching a fault): any command while a fault is latched; a first
    command (after connect or a fault clear) further than ``first_command_tolerance_rad`` from
    the measured position; a position outside the hardware range; a step faster than
    ``(1 + velocity_tolerance) * hardware_velocity`` both from the last command and from the
    measured position.

    Args:
        config: Bus, timing, PDO mapping and joints.
        limits: The robot's limits; the joint names must be the config's, in order.
        clock: The driver host's clock (stamps the states).

    Attributes:
        commands: Commands accepted since connect.
        refusals: Every refusal, oldest first.
    """

    config_class: ClassVar[type[Cia402Config]] = Cia402Config
    config: Cia402Config

    def __init__(self, config: Cia402Config, *, limits: JointLimits,
                 clock: Clock | None = None) -> None:
        super().__init__(config, limits=limits, clock=clock)
        _check_joints(config, limits)
        joints = config.joints
        n = len(joints)
        self._n = n
        self._cpr = np.array([j.counts_per_rad for j in joints])
        self._dir = np.array([float(j.direction) for j in joints])
        self._off = np.array([j.offset_rad for j in joints])
        self._vscale = np.array([j.velocity_scale for j in joints])
        self._hw_mid = 0.5 * (limits.hardware_lower + limits.hardware_upper)
        self._hw_half = 0.5 * (limits.hardware_upper - limits.hardware_lower)
        self._vel_limit = limits.hardware_velocity * (1.0 + config.velocity_tolerance)
        tpdo_objects = {i for p in config.tpdo for i in p.objects}
        self._has_velocity = obj.VELOCITY_ACTUAL in tpdo_objects
        self._has_mode = obj.MODES_OF_OPERATION_DISPLAY in tpdo_objects
        self._has_error = obj.ERROR_CODE in tpdo_objects
        self._lock = threading.Lock()
        self._connected = False
        self._network: Any = None
        self._sim: Any = None
        self._drives: list[_Drive] = []
        self._sdk_errors: tuple[type[BaseException], ...] = ()
        self._reset_shared()
        self._fault = ""
        self._enabled = False
        self._first = True
        self._rpdo_running = False
        self._written = False
        self._seq = 0
        self._state: JointState | None = None
        self._held = np.zeros(n)
        self._cw = np.zeros(n, dtype=np.int64)
        self._target = np.zeros(n, dtype=np.int64)
        self.commands = 0
        self.refusals: list[str] = []

    def _reset_shared(self) -> None:
        n = self._n
        # Written by canopen's receive thread, read by the host: only under self._lock.
        self._pos = np.zeros(n, dtype=np.int64)       # position actual [count]
        self._vel = np.zeros(n)                       # velocity actual [drive unit]
        self._sw = np.zeros(n, dtype=np.int64)        # statusword
        self._mode = np.full(n, obj.MODE_CSP, dtype=np.int64)
        self._err = np.zeros(n, dtype=np.int64)       # error code 0x603F (if mapped)
        self._emcy = np.zeros(n, dtype=np.int64)      # last EMCY error code (0: none)
        self._fresh = np.zeros(n, dtype=bool)         # new position since the last fresh read
        self._got_pos = np.zeros(n, dtype=bool)
        self._got_sw = np.zeros(n, dtype=bool)
        self._hb_t = np.full(n, -np.inf)              # last heartbeat [s, time.monotonic]
        self._hb_state = np.full(n, -1, dtype=np.int64)
        self._stamp = 0.0                             # clock time of the last position TPDO

    # ------------------------------------------------------------------ Driver interface
    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def fault(self) -> str:
        """The latched fault (empty when none)."""
        return self._fault

    @property
    def simulation(self) -> Any:
        """The :class:`~xcontrol.drivers.cia402.simulated.SimulatedBus` started with
        ``simulated: true`` (``None`` otherwise), for fault injection."""
        return self._sim

    def drive_states(self) -> tuple[State402, ...]:
        """The CiA 402 state of each drive, from its latest statusword."""
        with self._lock:
            sw = self._sw.copy()
        return tuple(obj.decode_statusword(int(s)) for s in sw)

    def connect(self) -> None:
        """Open the bus and bring every drive to OPERATION ENABLED (see the module docstring).

        Raises:
            DriverError: The bus cannot be opened, a drive does not answer, rejects the
                configuration or does not enable within the timeouts. Whatever was started is
                stopped again.
        """
        if self._connected:
            return
        canopen, can = _import_sdk()
        cfg = self.config
        self._sdk_errors = (canopen.SdoAbortedError, canopen.SdoCommunicationError, can.CanError,
                            OSError, RuntimeError, ValueError, struct.error)
        self._reset_shared()
        self._fault = ""
        self._enabled = False
        self._first = True
        self._written = False
        self._state = None
        self.commands = 0
        if cfg.simulated:
            from xcontrol.drivers.cia402.simulated import start_simulated_drives

            self._sim = start_simulated_drives(cfg, limits=self.limits)
        try:
            self._network = _open_network(canopen, can, cfg)
            self._drives = [self._add_drive(canopen, i, j) for i, j in enumerate(cfg.joints)]
            sw = _ask_all(self._drives, obj.STATUSWORD, self._sdk_errors, cfg)
            with self._lock:
                self._sw[:] = sw
            self._written = True        # from here on, teardown stops what was started
            for d in self._drives:
                self._setup(d)
            hb_wait = max(3 * cfg.heartbeat_timeout_s, 1.0)
            self._wait(lambda i: bool(np.isfinite(self._hb_t[i])), hb_wait,
                       lambda i: "sent no heartbeat (check its producer heartbeat time 0x1017)")
            for d in self._drives:
                d.node.nmt.state = "OPERATIONAL"
            self._wait(lambda i: bool(self._hb_state[i] == obj.NMT_OPERATIONAL), hb_wait,
                       lambda i: f"did not enter NMT OPERATIONAL (its heartbeat reports "
                                 f"{_nmt_name(int(self._hb_state[i]))})")
            self._network.sync.start(cfg.sync_period_s)
            self._wait(lambda i: bool(self._got_pos[i] and self._got_sw[i]),
                       max(50 * cfg.sync_period_s, 1.0),
                       lambda i: "sent no TPDO after SYNC started (check its PDO mapping and "
                                 "transmission type)")
            self._connected = True
            faulted = [d for d, s in zip(self._drives, self.drive_states(), strict=True)
                       if s in (State402.FAULT, State402.FAULT_REACTION_ACTIVE)]
            if faulted:
                self._latch("; ".join(self._fault_text(d) for d in faulted)
                            + " at connect (clear_fault resets it)")
            else:
                self._enable(allow_reset=False)
                self._enabled = True
        except self._sdk_errors as e:
            self._teardown()
            raise DriverError(f"cia402: connect failed on {cfg.interface}:{cfg.channel}: "
                              f"{e}") from e
        except BaseException:
            self._teardown()
            raise
        logger.info("cia402: %d drives on %s:%s in CSP, SYNC every %.4g s%s", self._n,
                    cfg.interface, cfg.channel, cfg.sync_period_s,
                    f"; FAULT: {self._fault}" if self._fault else "")

    def disconnect(self) -> None:
        """Stop the drives (``stop_command``), stop SYNC, NMT PRE-OPERATIONAL, close the bus.

        Safe to call twice; errors on the way are logged, never raised.
        """
        if self._network is None:
            self._connected = False
            return
        self._connected = False
        self._teardown()

    @requires_connected
    def read_state(self) -> JointState:
        """The latest TPDO values (never waits on the bus).

        Returns:
            Positions ``(n,)`` [rad], velocities ``(n,)`` [rad/s] (``None`` without ``0x606C``
            in a TPDO), ``seq`` increased once every drive has sent a new position since the
            last fresh reading, ``t_s`` the clock time of the newest of those positions, and
            the latched fault text.
        """
        now = time.monotonic()
        with self._lock:
            fresh = bool(self._fresh.all())
            if fresh:
                self._fresh[:] = False
                pos = self._pos.astype(np.float64)
                vel = self._vel.copy()
                stamp = self._stamp
            reason = "" if self._fault else self._check(now)
        if reason:
            self._latch(reason)
        last = self._state
        if not fresh:
            if last is not None and last.fault == self._fault:
                return last
            if last is None:
                with self._lock:
                    pos = self._pos.astype(np.float64)
                    vel = self._vel.copy()
                    stamp = self._stamp
        if fresh or last is None:
            self._seq += 1
            q = self._dir * pos / self._cpr + self._off
            q.setflags(write=False)
            dq: np.ndarray | None = None
            if self._has_velocity:
                dq = self._dir * vel / self._vscale
                dq.setflags(write=False)
            state = JointState(t_s=stamp, q=q, dq=dq, seq=self._seq, fault=self._fault)
        else:
            state = JointState(t_s=last.t_s, q=last.q, dq=last.dq, seq=last.seq,
                               fault=self._fault)
        self._state = state
        return state

    @requires_connected
    def send_command(self, cmd: AppliedCommand) -> AppliedCommand:
        """Write ``cmd.q`` as the drives' target positions (sent at the next SYNC period).

        Returns:
            ``cmd`` itself when applied, else the held command with ``refused`` set (see the
            class docstring); a refusal latches a fault.
        """
        reason = self._refusal(cmd)
        if reason:
            self.refusals.append(reason)
            self._latch(reason)
            return cmd.holding(self._held, reason)
        counts = np.rint(self._dir * (cmd.q - self._off) * self._cpr).astype(np.int64)
        try:
            for i in np.flatnonzero(counts != self._target):   # at rest nothing changes
                self._write_rpdo(self._drives[i], obj.CW_ENABLE_OPERATION, int(counts[i]))
        except self._sdk_errors as e:
            raise DriverError(f"cia402: cannot update the RPDOs: {e}") from e
        self._held[:] = cmd.q
        self._first = False
        self.commands += 1
        return cmd

    def clear_fault(self) -> None:
        """Reset a latched fault and re-enable every drive at its measured position.

        Blocks for the CiA 402 walk (at most ``enable_timeout_s``): drives in FAULT get a fault
        reset (controlword 0x00, then 0x80: bit 7 rising edge), then every drive is walked to
        OPERATION ENABLED with its target at its measured position. The first command
        afterwards must start at the measured position.

        Raises:
            DriverError: A drive's heartbeat is still missing, it left NMT OPERATIONAL, or it
                did not reach OPERATION ENABLED in time (its fault stays latched).
        """
        if not self._connected or not self._fault:
            return
        now = time.monotonic()
        cfg = self.config
        with self._lock:
            age = now - self._hb_t
            hb_state = self._hb_state.copy()
        silent = [d.label for d in self._drives if age[d.i] > cfg.heartbeat_timeout_s]
        if silent:
            raise DriverError(f"cia402: cannot clear the fault: still no heartbeat from "
                              f"{', '.join(silent)}")
        gone = [f"{d.label} is in NMT {_nmt_name(int(hb_state[d.i]))}" for d in self._drives
                if hb_state[d.i] != obj.NMT_OPERATIONAL]
        if gone:
            raise DriverError(f"cia402: cannot clear the fault: {'; '.join(gone)} (the drive "
                              "restarted and lost its configuration): disconnect and connect "
                              "again")
        try:
            self._enable(allow_reset=True)
        except self._sdk_errors as e:
            self._stop_rpdos()
            raise DriverError(f"cia402: clearing the fault failed: {e}") from e
        except BaseException:
            self._stop_rpdos()
            raise
        logger.warning("cia402: fault cleared (was: %s)", self._fault)
        with self._lock:
            self._emcy[:] = 0
        self._fault = ""
        self._enabled = True
        self._first = True

    # ------------------------------------------------------------------ probe
    @classmethod
    def probe(cls, config: Cia402Config, limits: JointLimits, timeout_s: float = 5.0) -> str:
        """Find every drive and report its state and position (``xcontrol check --connect``).

        Opens the bus, reads statusword ``0x6041``, mode display ``0x6061`` and position actual
        ``0x6064`` of every drive by SDO (only reads), closes the bus.

        Args:
            config: The driver config.
            limits: The robot's limits (joint names; the hardware range the positions are
                checked against).
            timeout_s: Time budget [s]; each drive gets ``min(sdo_timeout_s, timeout_s / 3)``
                per SDO read, all drives asked at once.

        Returns:
            A multi-line report, one line per drive.

        Raises:
            DriverError: The bus cannot be opened or a drive does not answer.
        """
        _check_joints(config, limits)
        canopen, can = _import_sdk()
        errors = (canopen.SdoAbortedError, canopen.SdoCommunicationError, can.CanError, OSError,
                  RuntimeError, ValueError)
        sdo_timeout = max(0.01, min(config.sdo_timeout_s, timeout_s / 3.0))
        sim = None
        if config.simulated:
            from xcontrol.drivers.cia402.simulated import start_simulated_drives

            sim = start_simulated_drives(config, limits=limits)
        net = None
        try:
            net = _open_network(canopen, can, config)
            drives = []
            for i, j in enumerate(config.joints):
                node = canopen.RemoteNode(j.node_id, _dictionary(canopen, i, j))
                net.add_node(node)
                node.sdo.RESPONSE_TIMEOUT = sdo_timeout
                drives.append(_Drive(i, j, node))

            def ask(d: _Drive) -> tuple[_Drive, list[int | None], str]:
                values: list[int | None] = []
                for index in (obj.STATUSWORD, obj.POSITION_ACTUAL, obj.MODES_OF_OPERATION_DISPLAY):
                    try:
                        values.append(int(d.node.sdo[index].raw))
                    except errors as e:
                        if index == obj.STATUSWORD or not isinstance(e, canopen.SdoAbortedError):
                            return d, values, str(e)
                        values.append(None)
                return d, values, ""

            with ThreadPoolExecutor(max_workers=min(16, len(drives))) as pool:
                results = list(pool.map(ask, drives))
            missing = [f"node {d.joint.node_id} ({d.joint.name}): {err}"
                       for d, _, err in results if err]
            if missing:
                raise DriverError(f"cia402: no answer on {config.interface}:{config.channel} "
                                  f"within {sdo_timeout:g} s from {'; '.join(missing)}")
            lines = [f"cia402 on {config.interface}:{config.channel} at {config.bitrate} bit/s: "
                     f"{len(drives)} of {len(drives)} drives answer"]
            for d, (sw, counts, mode), _ in results:
                j = d.joint
                c = int(counts or 0)
                q = j.direction * c / j.counts_per_rad + j.offset_rad
                lo, hi = limits.hardware_lower[d.i], limits.hardware_upper[d.i]
                where = "" if lo <= q <= hi else f", OUTSIDE the hardware range [{lo:.4f}, " \
                                                 f"{hi:.4f}]"
                mode_text = "?" if mode is None else str(mode)
                lines.append(f"  {j.name} (node {j.node_id}): "
                             f"{obj.decode_statusword(int(sw or 0)).value} (statusword "
                             f"0x{int(sw or 0):04X}), mode {mode_text}, position {q:.4f} rad "
                             f"({c} counts){where}")
            return "\n".join(lines)
        finally:
            if net is not None:
                net.disconnect()
            if sim is not None:
                sim.close()

    # ------------------------------------------------------------------ setup
    def _add_drive(self, canopen: Any, i: int, j: Cia402JointConfig) -> _Drive:
        node = canopen.RemoteNode(j.node_id, _dictionary(canopen, i, j))
        self._network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = self.config.sdo_timeout_s
        d = _Drive(i, j, node)
        node.nmt.add_heartbeat_callback(lambda state, i=i: self._on_heartbeat(i, state))
        node.emcy.add_callback(lambda e, i=i: self._on_emcy(i, e))
        return d

    def _setup(self, d: _Drive) -> None:
        """Configure one drive by SDO (NMT PRE-OPERATIONAL): heartbeat, PDOs, period, mode."""
        cfg = self.config
        od = d.node.object_dictionary
        if cfg.heartbeat_producer_ms is not None:
            self._sdo_write(d, obj.PRODUCER_HEARTBEAT_TIME, cfg.heartbeat_producer_ms)
        d.rpdos = self._map_pdos(d, d.node.rpdo, cfg.rpdo, "RPDO")
        self._map_pdos(d, d.node.tpdo, cfg.tpdo, "TPDO")
        if obj.INTERPOLATION_TIME_PERIOD in od:
            value, exp = obj.interpolation_period(cfg.sync_period_s)
            try:
                self._sdo_write(d, obj.INTERPOLATION_TIME_PERIOD, value, 1)
                self._sdo_write(d, obj.INTERPOLATION_TIME_PERIOD, exp, 2)
            except DriverError as e:
                logger.warning("cia402: %s: interpolation period not set: %s", d.label, e)
        if obj.SUPPORTED_DRIVE_MODES in od:
            try:
                modes = self._sdo_read(d, obj.SUPPORTED_DRIVE_MODES)
            except DriverError as e:
                logger.info("cia402: %s: 0x6502 not readable (%s)", d.label, e)
            else:
                if not modes & obj.SUPPORTED_CSP_BIT:
                    raise DriverError(f"cia402: {d.label} does not support Cyclic Synchronous "
                                      f"Position (supported drive modes 0x6502 = 0x{modes:08X}, "
                                      "bit 7 clear)")
        self._sdo_write(d, obj.MODES_OF_OPERATION, obj.MODE_CSP)
        deadline = time.monotonic() + _MODE_TIMEOUT_S
        while True:
            mode = self._sdo_read(d, obj.MODES_OF_OPERATION_DISPLAY)
            if mode == obj.MODE_CSP:
                break
            if time.monotonic() > deadline:
                raise DriverError(f"cia402: {d.label}: modes of operation display 0x6061 is "
                                  f"{mode}, not {obj.MODE_CSP} (CSP), {_MODE_TIMEOUT_S} s after "
                                  "writing 0x6060")
            time.sleep(0.01)
        counts = self._sdo_read(d, obj.POSITION_ACTUAL)
        self._sdo_write(d, obj.TARGET_POSITION, counts)
        with self._lock:
            self._pos[d.i] = counts
        self._target[d.i] = counts
        self._held[d.i] = d.joint.direction * counts / d.joint.counts_per_rad + d.joint.offset_rad

    def _map_pdos(self, d: _Drive, pdos: Any, wanted: tuple[PdoConfig, ...],
                  kind: str) -> list[Any]:
        """Write the PDO mapping of ``wanted``; disable the other PDOs 1-4; returns the maps."""
        by_number = {p.number: p for p in wanted}
        out = []
        for n in obj.PDO_NUMBERS:
            if n not in pdos.map.maps:
                if n in by_number:
                    raise DriverError(f"cia402: {d.label}: its object dictionary has no {kind}{n} "
                                      f"(0x{(0x1400 if kind == 'RPDO' else 0x1800) + n - 1:04X})")
                continue
            m = pdos.map[n]
            pdo = by_number.get(n)
            try:
                if pdo is None:
                    m.com_record[1].raw = m.predefined_cob_id | obj.PDO_NOT_VALID
                    continue
                m.clear()
                slots: list[tuple[int, int, str]] = []
                offset = 0
                for index in pdo.objects:
                    info = obj.OBJECTS[index]
                    var = m.add_variable(index, 0, info.bits)
                    if var is None:
                        raise DriverError(f"cia402: {d.label}: object 0x{index:04X} "
                                          f"({info.name}) is not in its object dictionary")
                    if len(var.od) != info.bits:
                        raise DriverError(f"cia402: {d.label}: its dictionary declares "
                                          f"0x{index:04X} with {len(var.od)} bits, CiA 402 "
                                          f"{info.bits}")
                    slots.append((index, offset // 8, info.fmt))
                    offset += info.bits
                m.cob_id = m.predefined_cob_id
                m.trans_type = obj.TRANS_TYPE_EVERY_SYNC
                m.enabled = True
                m.save()
            except self._sdk_errors as e:
                raise DriverError(f"cia402: {d.label}: writing the {kind}{n} mapping failed: "
                                  f"{e}") from e
            if kind == "RPDO":
                for index, off, fmt in slots:
                    d.slots[index] = _Slot(m, off, fmt)
            else:
                m.add_callback(self._tpdo_callback(d.i, slots))
            out.append(m)
        return out

    # ------------------------------------------------------------------ callbacks
    def _tpdo_callback(self, i: int, slots: list[tuple[int, int, str]]
                       ) -> Callable[[Any], None]:
        arrays = {obj.STATUSWORD: self._sw, obj.POSITION_ACTUAL: self._pos,
                  obj.VELOCITY_ACTUAL: self._vel, obj.MODES_OF_OPERATION_DISPLAY: self._mode,
                  obj.ERROR_CODE: self._err}
        targets = [(arrays.get(index), off, fmt) for index, off, fmt in slots]
        has_pos = any(index == obj.POSITION_ACTUAL for index, _, _ in slots)
        has_sw = any(index == obj.STATUSWORD for index, _, _ in slots)

        def on_tpdo(pdo_map: Any) -> None:
            data = bytes(pdo_map.data)
            try:
                values = [struct.unpack_from(fmt, data, off)[0] for _, off, fmt in targets]
            except struct.error:
                logger.warning("cia402: short TPDO 0x%X (%d bytes) ignored", pdo_map.cob_id,
                               len(data))
                return
            stamp = self.clock.now()
            with self._lock:
                for (array, _, _), value in zip(targets, values, strict=True):
                    if array is not None:
                        array[i] = value
                if has_pos:
                    self._fresh[i] = True
                    self._got_pos[i] = True
                    self._stamp = stamp
                if has_sw:
                    self._got_sw[i] = True

        return on_tpdo

    def _on_heartbeat(self, i: int, state: int) -> None:
        t = time.monotonic()
        with self._lock:
            self._hb_t[i] = t
            self._hb_state[i] = obj.NMT_PRE_OPERATIONAL if state == obj.NMT_BOOTUP else state

    def _on_emcy(self, i: int, entry: Any) -> None:
        code = int(entry.code)
        with self._lock:
            self._emcy[i] = 0 if code & 0xFF00 == 0 else code

    # ------------------------------------------------------------------ state machine
    def _enable(self, *, allow_reset: bool) -> None:
        """Walk every drive to OPERATION ENABLED through the RPDO controlword (blocking)."""
        cfg = self.config
        period = cfg.sync_period_s
        deadline = time.monotonic() + cfg.enable_timeout_s
        low_since: dict[int, float] = {}
        started = False
        while True:
            now = time.monotonic()
            with self._lock:
                sw = self._sw.copy()
                pos = self._pos.copy()
            pending = []
            for d in self._drives:
                state = obj.decode_statusword(int(sw[d.i]))
                if state is State402.OPERATION_ENABLED and started:
                    continue
                if state is State402.FAULT:
                    if not allow_reset:
                        raise DriverError(f"cia402: {self._fault_text(d)}")
                    # Fault reset acts on the rising edge of bit 7: 0x00 for a few SYNCs, 0x80.
                    since = low_since.setdefault(d.i, now)
                    cw = obj.CW_FAULT_RESET if now - since >= 3 * period else obj.CW_DISABLE_VOLTAGE
                else:
                    low_since.pop(d.i, None)
                    cw = obj.next_controlword(state)
                # Not yet enabled: the target follows the measured position (CSP takes it the
                # moment the drive enables).
                self._write_rpdo(d, cw, int(pos[d.i]))
                if state is not State402.OPERATION_ENABLED:
                    pending.append((d, state, int(sw[d.i])))
            if not started:
                self._start_rpdos()
                started = True
                continue
            if not pending:
                self._held[:] = self._dir * self._target / self._cpr + self._off
                return
            if now > deadline:
                what = "; ".join(f"{d.label} stuck in {s.value} (statusword 0x{w:04X})"
                                 + (f", error code 0x{self._error_of(d):04X}"
                                    if self._error_of(d) else "")
                                 for d, s, w in pending)
                raise DriverError(f"cia402: drives not OPERATION ENABLED after "
                                  f"{cfg.enable_timeout_s} s: {what}")
            time.sleep(period)

    def _write_rpdo(self, d: _Drive, cw: int, target: int) -> None:
        s = d.slots[obj.CONTROLWORD]
        t = d.slots[obj.TARGET_POSITION]
        struct.pack_into(s.fmt, s.pdo.data, s.offset, cw)
        struct.pack_into(t.fmt, t.pdo.data, t.offset, target)
        self._cw[d.i] = cw
        self._target[d.i] = target
        s.pdo.update()
        if t.pdo is not s.pdo:
            t.pdo.update()

    def _start_rpdos(self) -> None:
        for d in self._drives:
            for m in d.rpdos:
                m.start(self.config.sync_period_s)
        self._rpdo_running = True

    def _stop_rpdos(self) -> None:
        self._rpdo_running = False
        for d in self._drives:
            for m in d.rpdos:
                try:
                    m.stop()
                except self._sdk_errors as e:
                    logger.error("cia402: %s: stopping its RPDO failed: %s", d.label, e)

    # ------------------------------------------------------------------ faults
    def _check(self, now: float) -> str:
        """Why the drives are in fault now (empty if they are not); under ``self._lock``."""
        cfg = self.config
        age = now - self._hb_t
        late = np.flatnonzero(age > cfg.heartbeat_timeout_s)
        if late.size:
            d = self._drives[int(late[0])]
            return (f"heartbeat of {d.label} lost: none for {age[d.i]:.3f} s (timeout "
                    f"{cfg.heartbeat_timeout_s} s)")
        off = np.flatnonzero(self._hb_state != obj.NMT_OPERATIONAL)
        if off.size:
            d = self._drives[int(off[0])]
            return (f"{d.label} left NMT OPERATIONAL: its heartbeat reports "
                    f"{_nmt_name(int(self._hb_state[d.i]))} (drive restarted?)")
        if self._enabled:
            bad = np.flatnonzero((self._sw & 0x6F) != 0x27)
            if bad.size:
                return self._fault_text(self._drives[int(bad[0])], locked=True)
            if self._has_mode:
                wrong = np.flatnonzero(self._mode != obj.MODE_CSP)
                if wrong.size:
                    d = self._drives[int(wrong[0])]
                    return (f"{d.label}: modes of operation display 0x6061 is "
                            f"{int(self._mode[d.i])}, not {obj.MODE_CSP} (CSP)")
        return ""

    def _error_of(self, d: _Drive, locked: bool = False) -> int:
        if not locked:
            with self._lock:
                return self._error_of(d, locked=True)
        if self._has_error and self._err[d.i]:
            return int(self._err[d.i])
        return int(self._emcy[d.i])

    def _fault_text(self, d: _Drive, locked: bool = False) -> str:
        if not locked:
            with self._lock:
                return self._fault_text(d, locked=True)
        sw = int(self._sw[d.i])
        state = obj.decode_statusword(sw)
        code = self._error_of(d, locked=True)
        what = f", error code 0x{code:04X}" if code else ""
        return f"{d.label}: drive in {state.value} (statusword 0x{sw:04X}{what})"

    def _latch(self, reason: str) -> None:
        if self._fault:
            return
        self._fault = reason
        self._enabled = False
        logger.error("cia402: FAULT: %s; no commands are sent until clear_fault()", reason)
        if self._rpdo_running:
            self._stop_rpdos()

    def _refusal(self, cmd: AppliedCommand) -> str:
        if self._fault:
            return f"drives in fault ({self._fault})"
        if not self._enabled:
            return "drives not enabled (no valid state yet)"
        q = cmd.q
        lim = self.limits
        reason = hardware_refusal(q, cmd.dt_s, lim, self._hw_mid, self._hw_half)
        if reason:
            return reason
        dt = cmd.dt_s
        with self._lock:
            measured = self._dir * self._pos / self._cpr + self._off
        if self._first:
            err = np.abs(q - measured)
            tol = self.config.first_command_tolerance_rad
            if not (err <= tol).all():
                j = int(err.argmax())
                return (f"first command of {lim.names[j]} is {err[j]:.4f} rad from its measured "
                        f"position {measured[j]:.4f} (tolerance {tol} rad): a first command must "
                        "start where the robot is")
            return ""
        max_step = self._vel_limit * dt
        step = np.abs(q - self._held)
        if (step <= max_step).all() or (np.abs(q - measured) <= max_step).all():
            return ""
        j = int(np.flatnonzero(step > max_step)[0])
        return (f"step of {lim.names[j]} implies {step[j] / dt:.4f} rad/s, over the hardware "
                f"velocity limit {lim.hardware_velocity[j]:.4f} rad/s")

    # ------------------------------------------------------------------ helpers
    def _wait(self, done: Callable[[int], bool], timeout_s: float,
              why: Callable[[int], str]) -> None:
        """Poll ``done(i)`` (under the lock) until true for every drive ``i``; else a
        DriverError naming each drive it is false for, with ``why(i)``."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                bad = [d for d in self._drives if not done(d.i)]
                if not bad:
                    return
                if time.monotonic() > deadline:
                    text = "; ".join(f"{d.label} {why(d.i)}" for d in bad)
                    break
            time.sleep(0.005)
        raise DriverError(f"cia402: within {timeout_s:g} s: {text}")

    def _sdo_read(self, d: _Drive, index: int, sub: int = 0) -> int:
        try:
            entry = d.node.sdo[index]
            return int((entry[sub] if sub else entry).raw)
        except self._sdk_errors as e:
            raise DriverError(f"cia402: {d.label}: SDO read of 0x{index:04X}:{sub:02X} failed: "
                              f"{e}") from e

    def _sdo_write(self, d: _Drive, index: int, value: int, sub: int = 0) -> None:
        try:
            entry = d.node.sdo[index]
            (entry[sub] if sub else entry).raw = value
        except self._sdk_errors as e:
            raise DriverError(f"cia402: {d.label}: SDO write of {value} to 0x{index:04X}:"
                              f"{sub:02X} failed: {e}") from e

    def _teardown(self) -> None:
        """Stop whatever connect started; never raises."""
        net = self._network
        self._connected = False
        try:
            if net is not None and self._drives and self._written:
                self._stop_drives(net)
        except Exception as e:  # noqa: BLE001 - teardown must finish closing the bus
            logger.error("cia402: stopping the drives failed: %s", e)
        finally:
            if net is not None:
                try:
                    net.disconnect()
                except Exception as e:  # noqa: BLE001 - as above
                    logger.error("cia402: closing the bus failed: %s", e)
            self._network = None
            self._drives = []
            self._enabled = False
            self._rpdo_running = False
            self._written = False
            if self._sim is not None:
                self._sim.close()
                self._sim = None

    def _stop_drives(self, net: Any) -> None:
        cfg = self.config
        cw = obj.CW_QUICK_STOP if cfg.stop_command == "quick_stop" else obj.CW_SHUTDOWN
        now = time.monotonic()
        with self._lock:
            alive = [d for d in self._drives if now - self._hb_t[d.i] <= cfg.heartbeat_timeout_s]
        if self._rpdo_running:
            for d in self._drives:
                self._write_rpdo(d, cw, int(self._target[d.i]))
            deadline = time.monotonic() + max(20 * cfg.sync_period_s, 0.2)
            while time.monotonic() < deadline:
                if State402.OPERATION_ENABLED not in self.drive_states():
                    break
                time.sleep(cfg.sync_period_s)
            self._stop_rpdos()
        net.sync.stop()
        states = self.drive_states()
        for d in alive:
            try:
                d.node.nmt.state = "PRE-OPERATIONAL"
                if states[d.i] is State402.OPERATION_ENABLED:
                    self._sdo_write(d, obj.CONTROLWORD, cw)
            except (DriverError, *self._sdk_errors) as e:
                logger.error("cia402: %s: stop failed: %s", d.label, e)


# ---------------------------------------------------------------------- module helpers
def _check_joints(config: Cia402Config, limits: JointLimits) -> None:
    names = tuple(j.name for j in config.joints)
    if len(names) != limits.dof:
        raise ConfigError(f"cia402.joints: {len(names)} joints, the robot has {limits.dof} "
                          f"command joints ({', '.join(limits.names)})")
    for i, (mine, theirs) in enumerate(zip(names, limits.names, strict=True)):
        if mine != theirs:
            raise ConfigError(f"cia402.joints[{i}].name: {mine!r}, but the robot's command joint "
                              f"{i} is {theirs!r} (joints must be the profile's command joints, "
                              f"in order: {', '.join(limits.names)})")
    for i in range(len(names)):
        for q in (limits.hardware_lower[i], limits.hardware_upper[i]):
            problem = config.counts_limit_problem(i, float(q))
            if problem:
                raise ConfigError(problem)


def _dictionary(canopen: Any, i: int, j: Cia402JointConfig) -> Any:
    if j.eds is None:
        return obj.object_dictionary(j.node_id)
    try:
        od = canopen.import_od(str(j.eds), j.node_id)
    except (OSError, ValueError, KeyError, canopen.ObjectDictionaryError) as e:
        raise DriverError(f"cia402.joints[{i}].eds: cannot read {str(j.eds)!r}: {e}") from e
    missing = [f"0x{x:04X}" for x in _REQUIRED_OBJECTS if x not in od]
    if missing:
        raise DriverError(f"cia402.joints[{i}].eds: {str(j.eds)!r} lacks {', '.join(missing)}")
    return od


def _open_network(canopen: Any, can: Any, cfg: Cia402Config) -> Any:
    net = canopen.Network()
    net.NOTIFIER_CYCLE = _NOTIFIER_CYCLE_S
    try:
        net.connect(interface=cfg.interface, channel=cfg.channel, bitrate=cfg.bitrate)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as e:
        hint = (f" (SocketCAN: ip link set {cfg.channel} up type can bitrate {cfg.bitrate})"
                if cfg.interface == "socketcan" else "")
        raise DriverError(f"cia402: cannot open CAN interface {cfg.interface!r} channel "
                          f"{cfg.channel!r} at {cfg.bitrate} bit/s: {e}{hint}") from e
    return net


def _ask_all(drives: list[_Drive], index: int, errors: tuple[type[BaseException], ...],
             cfg: Cia402Config) -> list[int]:
    """SDO-read ``index`` of every drive at once; DriverError naming each that did not answer."""

    def ask(d: _Drive) -> tuple[int | None, str]:
        try:
            return int(d.node.sdo[index].raw), ""
        except errors as e:
            return None, str(e) or type(e).__name__

    with ThreadPoolExecutor(max_workers=min(16, len(drives))) as pool:
        results = list(pool.map(ask, drives))
    missing = [f"node {d.joint.node_id} ({d.joint.name}): {err}"
               for d, (value, err) in zip(drives, results, strict=True) if value is None]
    if missing:
        raise DriverError(f"cia402: no answer on {cfg.interface}:{cfg.channel} within "
                          f"{cfg.sdo_timeout_s:g} s (SDO read of 0x{index:04X}) from "
                          f"{'; '.join(missing)}; check power, wiring, termination, bit rate "
                          f"({cfg.bitrate}) and node ids. Nothing was written to any drive.")
    return [int(v or 0) for v, _ in results]


def _nmt_name(state: int) -> str:
    return _STATE_NAMES.get(state, "no heartbeat" if state < 0 else f"state {state}")
