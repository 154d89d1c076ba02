"""Simulated CiA 402 servo drives on python-can's in-process ``virtual`` bus.

Each :class:`SimulatedDrive` is a ``canopen.LocalNode`` (an SDO server with its own object
dictionary, :func:`~xcontrol.drivers.cia402.objects.object_dictionary`) that behaves like a CSP
servo drive as CiA 402-2 describes one:

* the power drive system state machine, driven by the controlword (by SDO or RPDO), with fault
  reaction, fault reset on the rising edge of controlword bit 7, and quick stop;
* modes of operation ``0x6060`` with the display ``0x6061`` (CSP 8, and 1/3/6 accepted but not
  simulated; anything else is an SDO abort "value range exceeded");
* in CSP with OPERATION ENABLED, at each SYNC: the RPDOs received since the last SYNC take
  effect (synchronous RPDOs), the position follows the target with a first-order lag limited to
  the joint's hardware velocity over the interpolation period ``0x60C2``, and a following error
  beyond ``0x6065`` faults the drive (error code 0x8611);
* TPDOs with a synchronous transmission type (1..240) are sent every *n*-th SYNC in NMT
  OPERATIONAL (CiA 301); the PDO configuration written by the master is loaded when the node is
  started (NMT "start remote node");
* heartbeat production (``0x1017``) that a test can stop and restart, and fault injection
  (optionally not resettable), with an EMCY frame like a real drive sends.

The python-can ``virtual`` interface links buses of one process only (python-can docs,
"Virtual"), so the drives and the driver share a process. :func:`start_simulated_drives` starts
one drive per joint of a :class:`~xcontrol.drivers.cia402.config_cia402.Cia402Config`; the
driver does so itself with ``simulated: true``.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
from collections.abc import Iterable, Sequence
from typing import Any

from xcontrol.drivers.cia402 import objects as obj
from xcontrol.drivers.cia402.config_cia402 import Cia402Config
from xcontrol.drivers.cia402.objects import State402

from xcontrol.errors import DriverError
from xcontrol.robots.limits import JointLimits

logger = logging.getLogger(__name__)

#: Modes the simulated drive accepts in 0x6060 (only CSP moves).
_MODES = (1, 3, 6, obj.MODE_CSP)
#: Default following error window [rad] (converted to counts per joint).
_FOLLOWING_WINDOW_RAD = 0.5
#: Default velocity limit when no limits are given [rad/s].
_DEFAULT_VELOCITY_RAD_S = 2.0
#: CiA 301 / 402 error codes used by the simulation.
ERROR_FOLLOWING = 0x8611
ERROR_GENERIC = 0x1000
_NOTIFIER_CYCLE_S = 0.1


class SimulatedDrive:
    """One simulated CSP servo drive (a ``canopen.LocalNode``) on a ``canopen.Network``.

    All its state changes happen in the network's receive thread (SDO, NMT, RPDO, SYNC) or in
    the fault-injection methods, under one lock; the properties read consistent values.

    Args:
        network: The (connected) ``canopen.Network`` of the simulated drives.
        node_id: CANopen node id, 1..127.
        position_counts: Start position [count].
        max_velocity: Velocity limit of the position loop [count/s].
        time_constant_s: First-order time constant of the position loop [s].
        heartbeat_ms: Producer heartbeat time ``0x1017`` at boot [ms] (0: none until the
            master writes it).
        following_window: Following error window ``0x6065`` [count].
        name: Joint name, for messages.
    """

    def __init__(self, network: Any, node_id: int, *, position_counts: int,
                 max_velocity: float, time_constant_s: float = 0.02, heartbeat_ms: int = 50,
                 following_window: int = 2**31 - 1, name: str = "") -> None:
        od = obj.object_dictionary(node_id)
        od[obj.PRODUCER_HEARTBEAT_TIME].default = int(heartbeat_ms)
        od[obj.FOLLOWING_ERROR_WINDOW].default = int(min(following_window, 2**32 - 1))
        self.name = name or f"node {node_id}"
        self.node_id = node_id
        self.network = network
        self.node = network.create_node(node_id, od)
        self._lock = threading.RLock()
        self._state = State402.SWITCH_ON_DISABLED
        self._controlword = 0
        self._mode = 0
        self._position = float(position_counts)
        self._velocity = 0.0
        self._target = int(position_counts)
        self._window = int(following_window)
        self._max_velocity = float(max_velocity)
        self._tau = float(time_constant_s)
        self._ip_value, self._ip_exp = 1, -3
        self._error_code = 0
        self._resettable = True
        self._pending: list[Any] = []
        self._tpdo_count = 0
        self._mute_pdo = False
        self._callbacked: set[int] = set()
        self._heartbeat_ms = int(heartbeat_ms)
        #: Every state entered, oldest first (starts with SWITCH ON DISABLED).
        self.history: list[State402] = [self._state]
        #: Every controlword that took effect (by SDO or RPDO), oldest first.
        self.controlwords: list[int] = []
        #: (target, position) [count] at each entry into OPERATION ENABLED.
        self.enabled_at: list[tuple[int, int]] = []
        #: SYNCs seen, RPDO frames received, TPDO frames sent.
        self.syncs = 0
        self.rpdo_frames = 0
        self.tpdo_frames = 0
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        network.subscribe(obj.NMT_COB_ID, self._on_nmt)

    # ------------------------------------------------------------------ lifecycle
    def boot(self) -> None:
        """Send the boot-up message and enter PRE-OPERATIONAL (starting the heartbeat)."""
        self.node.nmt.state = "INITIALISING"      # sends the boot-up frame
        self.node.nmt.state = "PRE-OPERATIONAL"   # starts the heartbeat from 0x1017

    def stop_heartbeat(self) -> None:
        """Stop producing heartbeats (everything else keeps working): a lost heartbeat."""
        self.node.nmt.stop_heartbeat()

    def start_heartbeat(self, period_ms: int | None = None) -> None:
        """Produce heartbeats again, every ``period_ms`` (default: the last ``0x1017``)."""
        ms = period_ms if period_ms is not None else int(self.node.sdo[0x1017].raw)
        self.node.nmt.start_heartbeat(ms or self._heartbeat_ms)

    def mute_pdos(self, mute: bool = True) -> None:
        """Stop (or resume) sending TPDOs; SDO and heartbeat keep working."""
        with self._lock:
            self._mute_pdo = mute

    def inject_fault(self, code: int = ERROR_GENERIC, *, resettable: bool = True) -> None:
        """Go to FAULT with error code ``code`` (``0x603F``) and send an EMCY frame.

        Args:
            code: The CiA 301 / 402 error code.
            resettable: Whether a fault reset clears it; if not, it stays until
                :meth:`repair` (a fault whose cause persists).
        """
        with self._lock:
            self._fault(code)
            self._resettable = resettable

    def repair(self) -> None:
        """Make the injected fault resettable (its cause is gone)."""
        with self._lock:
            self._resettable = True

    def set_position(self, counts: int) -> None:
        """Move the simulated joint to ``counts`` [count] (an external push), velocity 0."""
        with self._lock:
            self._position = float(counts)
            self._velocity = 0.0

    # ------------------------------------------------------------------ read-outs
    @property
    def state(self) -> State402:
        """The CiA 402 state."""
        with self._lock:
            return self._state

    @property
    def statusword(self) -> int:
        """The statusword ``0x6041``."""
        with self._lock:
            return self._statusword()

    @property
    def mode(self) -> int:
        """Mode of operation display ``0x6061``."""
        with self._lock:
            return self._mode

    @property
    def position(self) -> int:
        """Position actual value ``0x6064`` [count]."""
        with self._lock:
            return int(round(self._position))

    @property
    def target(self) -> int:
        """Target position ``0x607A`` in effect [count]."""
        with self._lock:
            return self._target

    @property
    def controlword(self) -> int:
        """The last controlword in effect."""
        with self._lock:
            return self._controlword

    @property
    def error_code(self) -> int:
        """Error code ``0x603F`` (0: none)."""
        with self._lock:
            return self._error_code

    @property
    def nmt_state(self) -> str:
        """The NMT state (``PRE-OPERATIONAL``, ``OPERATIONAL``, ...)."""
        return str(self.node.nmt.state)

    def stored(self, index: int, subindex: int) -> int | None:
        """What the master wrote to ``index:subindex`` (``None`` if never written)."""
        raw = self.node.data_store.get(index, {}).get(subindex)
        if raw is None:
            return None
        entry = self.node.object_dictionary[index]
        var = entry[subindex] if subindex in getattr(entry, "subindices", {}) else entry
        return int(var.decode_raw(raw))

    def pdo_mapping(self, mapping_index: int) -> list[int]:
        """The mapping entries the master wrote to ``0x1600``.. / ``0x1A00``.. (in order)."""
        count = self.stored(mapping_index, 0) or 0
        return [self.stored(mapping_index, s) or 0 for s in range(1, count + 1)]

    # ------------------------------------------------------------------ the bus side
    def on_sync(self) -> None:
        """One SYNC: apply the synchronous RPDOs, step the position loop, send the TPDOs."""
        with self._lock:
            self.syncs += 1
            if self.node.nmt.state != "OPERATIONAL":
                return
            pending, self._pending = self._pending, []
            for pdo_map in pending:
                for var in pdo_map.map:
                    self._apply(var.index, int(var.raw))
            self._step(self._ip_value * 10.0 ** self._ip_exp)
            if self._mute_pdo:
                return
            self._tpdo_count += 1
            for pdo_map in self.node.tpdo.map.values():
                tt = pdo_map.trans_type
                if not pdo_map.enabled or tt is None or not 1 <= tt <= 240:
                    continue
                if self._tpdo_count % tt:
                    continue
                for var in pdo_map.map:
                    var.raw = self._value(var.index)
                pdo_map.transmit()
                self.tpdo_frames += 1

    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        del can_id, timestamp  # Unused.
        if len(data) < 2 or data[1] not in (0, self.node_id):
            return
        if data[0] == 1:   # start remote node: load the PDO configuration the master wrote
            with self._lock:
                self._load_pdos()

    def _load_pdos(self) -> None:
        self.node.rpdo.read()
        self.node.tpdo.read()
        for pdo_map in self.node.rpdo.map.values():
            if id(pdo_map) not in self._callbacked:
                pdo_map.add_callback(self._on_rpdo)
                self._callbacked.add(id(pdo_map))

    def _on_rpdo(self, pdo_map: Any) -> None:
        with self._lock:
            self.rpdo_frames += 1
            if pdo_map not in self._pending:
                self._pending.append(pdo_map)

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        del od  # Unused.
        with self._lock:
            if index == obj.MODES_OF_OPERATION:
                mode = struct.unpack("<b", data)[0]
                if mode not in _MODES:
                    from canopen.sdo import SdoAbortedError

                    raise SdoAbortedError(0x06090030)   # value range of parameter exceeded
                self._mode = mode
            elif index == obj.INTERPOLATION_TIME_PERIOD and subindex == 1:
                self._ip_value = struct.unpack("<B", data)[0]
            elif index == obj.INTERPOLATION_TIME_PERIOD and subindex == 2:
                self._ip_exp = struct.unpack("<b", data)[0]
            elif index == obj.FOLLOWING_ERROR_WINDOW:
                self._window = struct.unpack("<I", data)[0]
            elif index in (obj.CONTROLWORD, obj.TARGET_POSITION):
                fmt = obj.OBJECTS[index].fmt
                self._apply(index, struct.unpack(fmt, data)[0])

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        del od  # Unused.
        if subindex != 0:
            return None
        with self._lock:
            if index in (obj.STATUSWORD, obj.POSITION_ACTUAL, obj.VELOCITY_ACTUAL,
                         obj.MODES_OF_OPERATION_DISPLAY, obj.ERROR_CODE, obj.CONTROLWORD,
                         obj.TARGET_POSITION, obj.FOLLOWING_ERROR_ACTUAL, obj.TORQUE_ACTUAL,
                         obj.MODES_OF_OPERATION):
                return self._value(index)
        return None

    # ------------------------------------------------------------------ the drive
    def _value(self, index: int) -> int:
        if index == obj.STATUSWORD:
            return self._statusword()
        if index == obj.POSITION_ACTUAL:
            return int(round(self._position))
        if index == obj.VELOCITY_ACTUAL:
            return int(round(self._velocity))
        if index in (obj.MODES_OF_OPERATION_DISPLAY, obj.MODES_OF_OPERATION):
            return self._mode
        if index == obj.ERROR_CODE:
            return self._error_code
        if index == obj.CONTROLWORD:
            return self._controlword
        if index == obj.TARGET_POSITION:
            return self._target
        if index == obj.FOLLOWING_ERROR_ACTUAL:
            return int(round(self._target - self._position))
        return 0

    def _statusword(self) -> int:
        sw = obj.STATE_BITS.get(self._state, 0) | obj.SW_REMOTE
        if self._state is State402.OPERATION_ENABLED and self._mode == obj.MODE_CSP:
            sw |= obj.SW_CSP_FOLLOWING
        return sw

    def _apply(self, index: int, value: int) -> None:
        if index == obj.TARGET_POSITION:
            self._target = int(value)
        elif index == obj.CONTROLWORD:
            self._on_controlword(int(value))

    def _enter(self, state: State402) -> None:
        if state is not self._state:
            self._state = state
            self.history.append(state)
            if state is State402.OPERATION_ENABLED:
                self.enabled_at.append((self._target, int(round(self._position))))

    def _fault(self, code: int) -> None:
        self._error_code = code
        self._velocity = 0.0
        self._enter(State402.FAULT_REACTION_ACTIVE)
        self._enter(State402.FAULT)           # the fault reaction (a stop) is immediate here
        if self.node.has_network():
            self.node.emcy.send(code, register=0x01)

    def _on_controlword(self, cw: int) -> None:
        prev, self._controlword = self._controlword, cw
        self.controlwords.append(cw)
        s = self._state
        if s is State402.FAULT:
            if cw & obj.CW_FAULT_RESET and not prev & obj.CW_FAULT_RESET and self._resettable:
                self._error_code = 0
                self._enter(State402.SWITCH_ON_DISABLED)              # transition 15
                if self.node.has_network():
                    self.node.emcy.send(0, register=0)                # error reset
            return
        if s in (State402.FAULT_REACTION_ACTIVE, State402.NOT_READY_TO_SWITCH_ON):
            return
        cmd = obj.decode_controlword(cw)
        c = obj.Command402
        if cmd is c.FAULT_RESET:
            return
        if cmd is c.DISABLE_VOLTAGE and s is not State402.SWITCH_ON_DISABLED:
            self._enter(State402.SWITCH_ON_DISABLED)                  # 7, 9, 10, 12
        elif cmd is c.QUICK_STOP:
            if s is State402.OPERATION_ENABLED:
                self._enter(State402.QUICK_STOP_ACTIVE)               # 11
            elif s in (State402.READY_TO_SWITCH_ON, State402.SWITCHED_ON):
                self._enter(State402.SWITCH_ON_DISABLED)              # 7, 10
        elif cmd is c.SHUTDOWN and s in (State402.SWITCH_ON_DISABLED, State402.SWITCHED_ON,
                                         State402.OPERATION_ENABLED):
            self._enter(State402.READY_TO_SWITCH_ON)                  # 2, 6, 8
        elif cmd is c.SWITCH_ON:
            if s is State402.READY_TO_SWITCH_ON:
                self._enter(State402.SWITCHED_ON)                     # 3
            elif s is State402.OPERATION_ENABLED:
                self._enter(State402.SWITCHED_ON)                     # 5
        elif cmd is c.ENABLE_OPERATION:
            if s is State402.READY_TO_SWITCH_ON:
                self._enter(State402.SWITCHED_ON)                     # 3
                self._enable()                                        # 4
            elif s in (State402.SWITCHED_ON, State402.QUICK_STOP_ACTIVE):
                self._enable()                                        # 4, 16

    def _enable(self) -> None:
        self._enter(State402.OPERATION_ENABLED)
        if self._mode == obj.MODE_CSP and abs(self._target - self._position) > self._window:
            self._fault(ERROR_FOLLOWING)      # enabled with a target far from the position

    def _step(self, dt: float) -> None:
        if self._state is not State402.OPERATION_ENABLED or self._mode != obj.MODE_CSP:
            self._velocity = 0.0
            return
        err = self._target - self._position
        step = err * (1.0 - math.exp(-dt / self._tau)) if self._tau > 0.0 else err
        vmax = self._max_velocity * dt
        step = max(-vmax, min(vmax, step))
        self._position += step
        self._velocity = step / dt
        if abs(self._target - self._position) > self._window:
            self._fault(ERROR_FOLLOWING)


class SimulatedBus:
    """One simulated drive per joint of a config, on its virtual channel.

    Args:
        config: The driver config (its ``channel`` is the virtual channel; ``interface`` must
            be ``virtual``).
        limits: The robot's limits: start positions default to the middle of each joint's
            commandable range and the position loop is limited to ``hardware_velocity``.
        initial_q: Start positions [rad], one per joint of the config (default:
            ``config.sim_initial_q``, else from ``limits``, else 0).
        omit: Joint names or node ids to leave out (a drive missing from the bus).

    Attributes:
        drives: The drives by joint name, in the config's order.
    """

    def __init__(self, config: Cia402Config, *, limits: JointLimits | None = None,
                 initial_q: Sequence[float] | None = None, omit: Iterable[str | int] = ()) -> None:
        import canopen

        if config.interface != "virtual":
            raise DriverError(f"simulated drives run on interface 'virtual' only, not "
                              f"{config.interface!r}")
        n = len(config.joints)
        if initial_q is None:
            initial_q = config.sim_initial_q
        if initial_q is None:
            initial_q = ([0.5 * (lo + hi) for lo, hi in zip(limits.lower, limits.upper,
                                                              strict=True)]
                         if limits is not None else [0.0] * n)
        if len(initial_q) != n:
            raise DriverError(f"simulated drives: {len(initial_q)} start positions for {n} joints")
        skip = set(omit)
        self.config = config
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = _NOTIFIER_CYCLE_S
        self.network.connect(interface="virtual", channel=config.channel)
        self.drives: dict[str, SimulatedDrive] = {}
        hb = config.heartbeat_producer_ms or 50
        for i, j in enumerate(config.joints):
            if j.name in skip or j.node_id in skip:
                continue
            vel = (float(limits.hardware_velocity[i]) if limits is not None
                   else _DEFAULT_VELOCITY_RAD_S)
            counts = round(j.direction * (float(initial_q[i]) - j.offset_rad) * j.counts_per_rad)
            self.drives[j.name] = SimulatedDrive(
                self.network, j.node_id, position_counts=counts,
                max_velocity=vel * j.counts_per_rad, time_constant_s=config.sim_time_constant_s,
                heartbeat_ms=hb, following_window=round(_FOLLOWING_WINDOW_RAD * j.counts_per_rad),
                name=j.name)
        self.network.subscribe(obj.SYNC_COB_ID, self._on_sync)
        for drive in self.drives.values():
            drive.boot()
        self._closed = False

    def __getitem__(self, name: str) -> SimulatedDrive:
        return self.drives[name]

    def __enter__(self) -> SimulatedBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        del can_id, data, timestamp  # Unused.
        for drive in self.drives.values():
            drive.on_sync()

    def close(self) -> None:
        """Stop the heartbeats and disconnect (safe to call twice)."""
        if self._closed:
            return
        self._closed = True
        for drive in self.drives.values():
            drive.stop_heartbeat()
        self.network.disconnect()


def start_simulated_drives(config: Cia402Config, *, limits: JointLimits | None = None,
                           initial_q: Sequence[float] | None = None,
                           omit: Iterable[str | int] = ()) -> SimulatedBus:
    """Start one simulated CiA 402 drive per joint of ``config`` on its virtual channel.

    See :class:`SimulatedBus` for the arguments. Close it (or use it as a context manager)
    when done.
    """
    return SimulatedBus(config, limits=limits, initial_q=initial_q, omit=omit)
