"""The cia402 driver against simulated CiA 402 drives on python-can's virtual bus (no hardware).

Every test uses its own virtual channel, a 10 ms SYNC and generous deadlines (polling, no tight
timing asserts), and records every frame on the bus with a sniffer, so that "nothing is sent"
is checked on the bus itself.
"""

from __future__ import annotations

import re
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

can = pytest.importorskip("can")
canopen = pytest.importorskip("canopen")

from xcontrol.drivers.cia402 import Cia402Config, Cia402Driver  # noqa: E402
from xcontrol.drivers.cia402.objects import State402, object_dictionary  # noqa: E402
from xcontrol.drivers.cia402.simulated import start_simulated_drives  # noqa: E402

from xcontrol.control.driver import driver_class, make_driver  # noqa: E402
from xcontrol.control.host import DriverHost, HostConfig  # noqa: E402
from xcontrol.control.timing import MonotonicClock  # noqa: E402
from xcontrol.control.types import AppliedCommand, HostStatus, JointTarget  # noqa: E402
from xcontrol.errors import ConfigError, DriverError, DriverNotConnected  # noqa: E402
from xcontrol.robots.limits import JointLimits  # noqa: E402

README = Path(__file__).resolve().parents[1] / "drivers" / "cia402" / "README.md"
PERIOD = 0.01
J1, J2 = "arm_left_1_joint", "arm_left_2_joint"
# TIAGo++ arm joints 1 and 2 (URDF range and velocity; 0.07 rad margin).
_HW_LO = np.array([-1.1781, -1.1781])
_HW_HI = np.array([1.5708, 1.5708])
LIMITS = JointLimits(names=(J1, J2), lower=_HW_LO + 0.07, upper=_HW_HI - 0.07,
                     velocity=[1.95, 1.95], acceleration=[3.5, 3.5], jerk=[35.0, 35.0],
                     hardware_lower=_HW_LO, hardware_upper=_HW_HI, hardware_velocity=[1.95, 1.95])
JOINTS = [
    {"name": J1, "node_id": 3, "counts_per_rad": 10000.0, "offset_rad": 0.1, "direction": 1},
    {"name": J2, "node_id": 5, "counts_per_rad": 20000.0, "offset_rad": -0.2, "direction": -1},
]
DEADLINE = 10.0


def settings(channel: str, **over: Any) -> dict[str, Any]:
    d: dict[str, Any] = {"interface": "virtual", "channel": channel, "sync_period_s": PERIOD,
                         "heartbeat_producer_ms": 20, "heartbeat_timeout_s": 0.5,
                         "sdo_timeout_s": 0.5, "enable_timeout_s": 3.0,
                         "joints": [dict(j) for j in JOINTS]}
    d.update(over)
    return d


def wait_for(pred: Any, what: str, timeout: float = DEADLINE) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.01)


def is_subsequence(needle: list[int], hay: list[int]) -> bool:
    it = iter(hay)
    return all(any(x == y for y in it) for x in needle)


class Sniffer(can.Listener):
    """Every frame on a virtual channel: (time.monotonic(), arbitration id, data)."""

    def __init__(self, channel: str) -> None:
        self.frames: list[tuple[float, int, bytes]] = []
        self._lock = threading.Lock()
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def on_message_received(self, msg: Any) -> None:
        with self._lock:
            self.frames.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))

    def since(self, t: float = -np.inf) -> list[tuple[float, int, bytes]]:
        with self._lock:
            return [f for f in self.frames if f[0] > t]

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


def is_rpdo(cob: int) -> bool:
    return cob & 0x780 in (0x200, 0x300, 0x400, 0x500)


def from_master(cob: int) -> bool:
    """Frames only a master sends: NMT, SYNC, RPDOs, SDO requests."""
    return cob in (0x000, 0x080) or is_rpdo(cob) or cob & 0x780 == 0x600


def cmd(q: Any, dt: float = PERIOD) -> AppliedCommand:
    z = np.zeros(2)
    return AppliedCommand(t_s=0.0, q=np.asarray(q, dtype=float), dq=z, ddq=z, dt_s=dt,
                          status=HostStatus.OK)


class Rig:
    def __init__(self, cfg: Cia402Config, sim: Any, driver: Cia402Driver, sniffer: Sniffer):
        self.cfg, self.sim, self.driver, self.sniffer = cfg, sim, driver, sniffer

    def fresh_state(self) -> Any:
        seq = self.driver.read_state().seq
        return wait_for(lambda: (s := self.driver.read_state()).seq > seq and s, "a fresh state")


@pytest.fixture
def channel() -> str:
    return f"cia402-test-{uuid.uuid4().hex[:10]}"


@pytest.fixture
def rig(channel: str):
    made: list[Rig] = []

    def make(*, initial_q: Any = (0.2, -0.3), omit: tuple = (), sim: bool = True,
             **over: Any) -> Rig:
        cfg = Cia402Config.from_dict(settings(channel, **over), where="cia402")
        sniffer = Sniffer(channel)
        drives = (start_simulated_drives(cfg, limits=LIMITS, initial_q=initial_q, omit=omit)
                  if sim else None)
        r = Rig(cfg, drives, Cia402Driver(cfg, limits=LIMITS, clock=MonotonicClock()), sniffer)
        made.append(r)
        return r

    yield make
    for r in made:
        r.driver.disconnect()
        if r.sim is not None:
            r.sim.close()
        r.sniffer.close()


# ----------------------------------------------------------------------------- config
def test_config_from_yaml_with_hex_object_indices(channel: str) -> None:
    text = f"""
    interface: virtual
    channel: {channel}
    rpdo: [{{number: 2, objects: [0x607A, 0x6040]}}]
    tpdo: [{{number: 1, objects: [0x6041, 0x6064]}}, {{number: 3, objects: [0x606C, 0x6077]}}]
    joints:
      - {{name: {J1}, node_id: 3, counts_per_rad: 10000.0}}
    """
    cfg = Cia402Config.from_dict(yaml.safe_load(text))
    assert cfg.rpdo[0].number == 2 and cfg.rpdo[0].objects == (0x607A, 0x6040)
    assert cfg.tpdo[1].objects == (0x606C, 0x6077)
    assert cfg.joints[0].direction == 1 and cfg.joints[0].offset_rad == 0.0
    assert cfg.joints[0].velocity_scale == 10000.0
    defaults = Cia402Config(joints=cfg.joints)
    assert [p.objects for p in defaults.rpdo] == [(0x6040, 0x607A)]
    assert [p.objects for p in defaults.tpdo] == [(0x6041, 0x6064), (0x606C,)]


def test_readme_example_config_is_valid() -> None:
    block = re.search(r"```yaml\n(driver:\n  type: cia402\n.*?)```", README.read_text(), re.S)
    assert block is not None
    section = yaml.safe_load(block.group(1))["driver"]
    assert section.pop("type") == "cia402"
    cfg = Cia402Config.from_dict(section)
    assert len(cfg.joints) == 7 and cfg.joints[1].direction == -1
    assert cfg.joints[6].eds == Path("drives/wrist.eds")


def _joint(**over: Any) -> list[dict]:
    joints = [dict(j) for j in JOINTS]
    joints[1].update(over)
    return joints


@pytest.mark.parametrize(("over", "message"), [
    ({"joints": _joint(node_id=0)}, "cia402.joints[1].node_id: 0 is not a CANopen node id"),
    ({"joints": _joint(node_id=128)}, "cia402.joints[1].node_id: 128"),
    ({"joints": _joint(node_id=3)}, "cia402.joints[1].node_id: 3 is also the node id of "
                                    "joints[0]"),
    ({"joints": _joint(name=J1)}, "cia402.joints[1].name: 'arm_left_1_joint' is also"),
    ({"joints": _joint(direction=2)}, "cia402.joints[1].direction: must be 1 or -1"),
    ({"joints": _joint(counts_per_rad=0.0)}, "cia402.joints[1].counts_per_rad"),
    ({"joints": _joint(offset_rad=180.0)}, "cia402.joints[1].offset_rad"),
    ({"joints": _joint(velocity_units_per_rad_s=-1.0)},
     "cia402.joints[1].velocity_units_per_rad_s"),
    ({"joints": _joint(eds="drive.xml")}, "cia402.joints[1].eds"),
    ({"joints": []}, "cia402.joints: needs one entry"),
    ({"bitrate": 1_234_567}, "cia402.bitrate: 1234567 is not a CiA 301 bit rate"),
    ({"sync_period_s": 2.0}, "cia402.sync_period_s: must be in [0.0005, 0.1]"),
    ({"sync_period_s": 0.0012345}, "cia402.sync_period_s: a period of"),
    ({"heartbeat_producer_ms": 100, "heartbeat_timeout_s": 0.1},
     "cia402.heartbeat_timeout_s: 0.1 s is shorter than 1.5 heartbeat periods"),
    ({"heartbeat_producer_ms": 0}, "cia402.heartbeat_producer_ms"),
    ({"sdo_timeout_s": 0.0}, "cia402.sdo_timeout_s"),
    ({"first_command_tolerance_rad": 0.0}, "cia402.first_command_tolerance_rad"),
    ({"stop_command": "brake"}, "stop_command: 'brake' is not one of"),
    ({"rpdo": [{"number": 1, "objects": [0x6040]}]}, "cia402.rpdo: must map 0x607A"),
    ({"rpdo": [{"number": 1, "objects": [0x6040, 0x607A, 0x6064]}]},
     "cia402.rpdo[0].objects[2]: 0x6064 cannot be mapped into an RPDO"),
    ({"tpdo": [{"number": 1, "objects": [0x6041, 0x6064, 0x606C]}]},
     "cia402.tpdo[0].objects: 80 bits do not fit"),
    ({"tpdo": [{"number": 1, "objects": [0x6041]}, {"number": 1, "objects": [0x6064]}]},
     "cia402.tpdo[1].number: TPDO1 is also tpdo[0]"),
    ({"tpdo": [{"number": 5, "objects": [0x6041, 0x6064]}]}, "cia402.tpdo[0].number: 5"),
    ({"tpdo": [{"number": 1, "objects": [0x6041, 0x6041]}]}, "0x6041 (Statusword) is mapped "
                                                              "twice"),
    ({"tpdo": [{"number": 1, "objects": [0x6064]}]}, "cia402.tpdo: must map 0x6041"),
    ({"simulated": True, "interface": "socketcan"}, "cia402.simulated: simulated drives run "
                                                    "only on interface 'virtual'"),
    ({"sim_initial_q": [0.0]}, "cia402.sim_initial_q: 1 values for 2 joints"),
    ({"interface": "Sock CAN"}, "cia402.interface"),
    ({"frequency": 3}, "unknown key(s) frequency"),
])
def test_config_errors_name_the_key(channel: str, over: dict, message: str) -> None:
    with pytest.raises(ConfigError) as e:
        Cia402Config.from_dict(settings(channel, **over), where="robots.arm.driver")
    assert message in str(e.value)


def test_joint_names_must_be_the_profiles_command_joints(channel: str) -> None:
    cfg = Cia402Config.from_dict(settings(channel, joints=list(reversed(JOINTS))))
    with pytest.raises(ConfigError, match=r"cia402.joints\[0\].name: 'arm_left_2_joint', but "
                                          r"the robot's command joint 0 is 'arm_left_1_joint'"):
        Cia402Driver(cfg, limits=LIMITS)
    one = Cia402Config.from_dict(settings(channel, joints=JOINTS[:1]))
    with pytest.raises(ConfigError, match="cia402.joints: 1 joints, the robot has 2"):
        Cia402Driver(one, limits=LIMITS)
    huge = Cia402Config.from_dict(settings(channel, joints=_joint(counts_per_rad=1e9,
                                                                  offset_rad=-1.0)))
    with pytest.raises(ConfigError, match=r"joints\[1\].counts_per_rad: .* outside INT32"):
        Cia402Driver(huge, limits=LIMITS)


def test_importing_the_package_registers_the_type(channel: str) -> None:
    assert driver_class("cia402") is Cia402Driver
    driver = make_driver({"type": "cia402", **settings(channel)}, limits=LIMITS)
    assert isinstance(driver, Cia402Driver) and not driver.is_connected
    with pytest.raises(DriverNotConnected):
        driver.read_state()


# ----------------------------------------------------------------------------- connect
def test_connect_walks_the_state_machine_to_operation_enabled_in_csp(rig) -> None:
    r = rig()
    r.driver.connect()
    assert r.driver.is_connected and r.driver.fault == ""
    for name in (J1, J2):
        drive = r.sim[name]
        assert drive.state is State402.OPERATION_ENABLED
        assert drive.history[:4] == [State402.SWITCH_ON_DISABLED, State402.READY_TO_SWITCH_ON,
                                     State402.SWITCHED_ON, State402.OPERATION_ENABLED]
        assert is_subsequence([0x06, 0x07, 0x0F], drive.controlwords)
        assert drive.mode == 8 and drive.nmt_state == "OPERATIONAL"
        target, position = drive.enabled_at[0]
        assert target == position            # enabled with the target at the measured position
        assert drive.stored(0x1017, 0) == 20
        assert (drive.stored(0x60C2, 1), drive.stored(0x60C2, 2)) == (10, -3)  # 10 ms
    assert r.driver.drive_states() == (State402.OPERATION_ENABLED,) * 2
    frames = r.sniffer.since()
    assert sum(cob == 0x080 for _, cob, _ in frames) > 0
    assert {cob for _, cob, _ in frames if is_rpdo(cob)} == {0x203, 0x205}
    state = r.fresh_state()
    np.testing.assert_allclose(state.q, [0.2, -0.3], atol=1e-4)
    assert state.dq is not None and state.fault == ""


def test_pdo_mapping_is_written_from_the_config(rig) -> None:
    r = rig()
    r.driver.connect()
    drive = r.sim[J2]
    assert drive.pdo_mapping(0x1600) == [0x60400010, 0x607A0020]
    assert drive.pdo_mapping(0x1A00) == [0x60410010, 0x60640020]
    assert drive.pdo_mapping(0x1A01) == [0x606C0020]
    assert drive.stored(0x1800, 2) == 1 and drive.stored(0x1801, 2) == 1
    assert drive.stored(0x1400, 1) == 0x205 and drive.stored(0x1800, 1) == 0x185
    assert drive.stored(0x1802, 1) & (1 << 31)          # unused TPDO3 disabled
    assert drive.stored(0x1401, 1) & (1 << 31)          # unused RPDO2 disabled


def test_a_custom_pdo_mapping_is_used_end_to_end(rig) -> None:
    r = rig(rpdo=[{"number": 2, "objects": [0x607A, 0x6040]}],
            tpdo=[{"number": 1, "objects": [0x6064, 0x6041]},
                  {"number": 4, "objects": [0x6061, 0x603F]}])
    r.driver.connect()
    drive = r.sim[J1]
    assert drive.pdo_mapping(0x1601) == [0x607A0020, 0x60400010]
    assert drive.pdo_mapping(0x1A03) == [0x60610008, 0x603F0010]
    assert drive.stored(0x1401, 1) == 0x303 and drive.stored(0x1400, 1) & (1 << 31)
    assert drive.stored(0x1801, 1) & (1 << 31)          # TPDO2 unused here: disabled
    assert {cob for _, cob, _ in r.sniffer.since() if is_rpdo(cob)} == {0x303, 0x305}
    state = r.fresh_state()
    assert state.dq is None                              # no velocity TPDO
    q = state.q + np.array([0.005, -0.005])
    assert not r.driver.send_command(cmd(state.q)).refused
    assert not r.driver.send_command(cmd(q)).refused
    wait_for(lambda: drive.target == round((q[0] - 0.1) * 10000), "the RPDO2 target")


def test_counts_and_radians_with_offset_and_direction(rig) -> None:
    r = rig()
    r.sim[J1].set_position(2500)       # q = 2500 / 10000 + 0.1
    r.sim[J2].set_position(-14000)     # q = -(-14000) / 20000 - 0.2
    r.driver.connect()
    state = r.fresh_state()
    np.testing.assert_allclose(state.q, [0.35, 0.5], atol=1e-12)
    applied = r.driver.send_command(cmd([0.3501, 0.4999]))
    assert applied.refused == ""
    wait_for(lambda: r.sim[J1].target == 2501 and r.sim[J2].target == -13998,
             "targets in counts (2501, -13998)")
    wait_for(lambda: r.sim[J1].position == 2501 and r.sim[J2].position == -13998,
             "the drives at the targets")
    np.testing.assert_allclose(r.fresh_state().q, [0.3501, 0.4999], atol=1e-12)


def test_the_driver_host_drives_the_drives_to_a_target(rig) -> None:
    r = rig()
    clock = MonotonicClock()
    r.driver.clock = clock
    r.driver.connect()
    start = r.fresh_state().q.copy()
    goal = start + np.array([0.3, 0.25])
    host = DriverHost(r.driver, LIMITS, HostConfig(rate_hz=100.0, state_timeout_s=0.5,
                                                   command_timeout_s=0.5), clock=clock)
    seen_dq = []
    deadline = time.monotonic() + 20.0
    seq = 0
    while True:
        seq += 1
        host.set_target(JointTarget(q=goal, seq=seq))
        host.step()
        st = host.last_reading
        if st is not None and st.dq is not None:
            seen_dq.append(st.dq.copy())
        if st is not None and np.abs(st.q - goal).max() < 5e-4:
            break
        assert host.status not in (HostStatus.FAULT, HostStatus.ESTOP), host.fault_reason
        assert time.monotonic() < deadline, f"not at the goal: {st}"
        time.sleep(PERIOD)
    assert host.events["sent"] > 10 and host.events["refused"] == 0
    assert r.driver.commands == host.events["sent"]
    # Joint 2 has direction -1: its counts fall while its angle rises, dq is still positive.
    assert r.sim[J2].position < round(-(start[1] + 0.2) * 20000)
    assert max(dq[1] for dq in seen_dq) > 0.1 and max(dq[0] for dq in seen_dq) > 0.1
    np.testing.assert_allclose([r.sim[J1].position, r.sim[J2].position],
                               [round((goal[0] - 0.1) * 10000), round(-(goal[1] + 0.2) * 20000)],
                               atol=12)


def test_first_command_far_from_the_measured_position_is_refused(rig) -> None:
    r = rig()
    r.driver.connect()
    q = r.fresh_state().q
    target_before = r.sim[J1].target
    applied = r.driver.send_command(cmd(q + np.array([0.2, 0.0])))
    assert "first command of arm_left_1_joint is 0.2000 rad from its measured" in applied.refused
    np.testing.assert_allclose(applied.q, q, atol=1e-4)          # what it holds
    assert "first command" in r.driver.read_state().fault
    assert r.driver.send_command(cmd(q)).refused.startswith("drives in fault")
    time.sleep(5 * PERIOD)
    assert r.sim[J1].target == target_before


def test_a_step_faster_than_the_hardware_is_refused(rig) -> None:
    r = rig()
    r.driver.connect()
    q = r.fresh_state().q
    assert not r.driver.send_command(cmd(q)).refused
    applied = r.driver.send_command(cmd(q + np.array([0.0, 0.1])))     # 10 rad/s
    assert "step of arm_left_2_joint implies 10.0000 rad/s" in applied.refused
    assert r.driver.fault


# ----------------------------------------------------------------------------- faults
def test_drive_fault_is_reported_and_cleared_with_a_fault_reset(rig) -> None:
    r = rig()
    r.driver.connect()
    q = r.fresh_state().q
    r.sim[J2].inject_fault(0x2310)
    fault = wait_for(lambda: r.driver.read_state().fault, "the fault in the state")
    assert "joint arm_left_2_joint (node 5): drive in FAULT" in fault
    assert "error code 0x2310" in fault
    t_fault = time.monotonic()
    assert r.driver.send_command(cmd(q)).refused
    time.sleep(10 * PERIOD)
    assert not [f for f in r.sniffer.since(t_fault + 3 * PERIOD) if is_rpdo(f[1])]
    assert [f for f in r.sniffer.since(t_fault + 3 * PERIOD) if f[1] == 0x080]   # SYNC goes on
    n_before = len(r.sim[J2].controlwords)
    r.driver.clear_fault()
    tail = r.sim[J2].controlwords[n_before:]
    assert is_subsequence([0x00, 0x80, 0x06, 0x07, 0x0F], tail)
    assert r.sim[J2].state is State402.OPERATION_ENABLED and r.sim[J2].error_code == 0
    assert r.driver.fault == "" and r.fresh_state().fault == ""
    q = r.fresh_state().q
    assert r.driver.send_command(cmd(q)).refused == ""
    t_clear = time.monotonic()
    wait_for(lambda: [f for f in r.sniffer.since(t_clear) if is_rpdo(f[1])], "RPDOs again")


def test_a_fault_that_persists_keeps_clear_fault_failing(rig) -> None:
    r = rig(enable_timeout_s=0.5)
    r.driver.connect()
    r.sim[J1].inject_fault(0x4310, resettable=False)
    wait_for(lambda: r.driver.read_state().fault, "the fault")
    t0 = time.monotonic()
    with pytest.raises(DriverError, match=r"arm_left_1_joint \(node 3\) stuck in FAULT"):
        r.driver.clear_fault()
    assert time.monotonic() - t0 < 5.0
    assert r.driver.fault and r.driver.read_state().fault
    r.sim[J1].repair()
    r.driver.clear_fault()
    assert r.driver.fault == "" and r.sim[J1].state is State402.OPERATION_ENABLED


def test_a_drive_in_fault_at_connect_is_reported_not_reset(rig) -> None:
    r = rig()
    r.sim[J1].inject_fault(0x5530)
    r.driver.connect()
    assert r.driver.is_connected
    assert "arm_left_1_joint (node 3): drive in FAULT" in r.driver.fault
    assert "at connect" in r.driver.read_state().fault
    assert r.sim[J1].state is State402.FAULT
    assert r.sim[J2].state is State402.SWITCH_ON_DISABLED       # nothing enabled
    assert not [f for f in r.sniffer.since() if is_rpdo(f[1])]
    r.driver.clear_fault()
    assert r.driver.drive_states() == (State402.OPERATION_ENABLED,) * 2


def test_a_lost_heartbeat_faults_and_the_host_holds_sending_nothing(rig) -> None:
    r = rig()
    clock = MonotonicClock()
    r.driver.clock = clock
    r.driver.connect()
    host = DriverHost(r.driver, LIMITS, HostConfig(rate_hz=100.0, state_timeout_s=0.5,
                                                   command_timeout_s=0.5), clock=clock)
    goal = r.fresh_state().q + np.array([0.05, 0.0])
    seq = 0

    def tick() -> None:
        nonlocal seq
        seq += 1
        host.set_target(JointTarget(q=goal, seq=seq))
        host.step()
        time.sleep(PERIOD)

    wait_for(lambda: tick() or host.status is HostStatus.OK, "host OK")
    r.sim[J1].stop_heartbeat()
    wait_for(lambda: tick() or host.status is HostStatus.FAULT, "host FAULT")
    assert "heartbeat of joint arm_left_1_joint (node 3) lost" in host.fault_reason
    t_fault = time.monotonic()
    sent, commands = host.events["sent"], r.driver.commands
    for _ in range(30):
        tick()
    assert host.status is HostStatus.FAULT
    assert (host.events["sent"], r.driver.commands) == (sent, commands)
    assert not [f for f in r.sniffer.since(t_fault + 3 * PERIOD) if is_rpdo(f[1])]
    with pytest.raises(DriverError, match="still no heartbeat from joint arm_left_1_joint"):
        r.driver.clear_fault()
    r.sim[J1].start_heartbeat()
    time.sleep(0.1)
    host.clear_fault()
    wait_for(lambda: tick() or host.status is HostStatus.OK, "host OK after the clear")
    assert host.events["sent"] > sent
    assert r.driver.fault == ""


def test_a_missing_node_is_a_clear_error_and_nothing_is_sent(rig) -> None:
    r = rig(omit=(J2,))
    t0 = time.monotonic()
    with pytest.raises(DriverError) as e:
        r.driver.connect()
    elapsed = time.monotonic() - t0
    assert "node 5 (arm_left_2_joint)" in str(e.value)
    assert "Nothing was written" in str(e.value) and "node 3" not in str(e.value)
    assert elapsed < 5.0
    assert not r.driver.is_connected
    time.sleep(0.1)
    sent = [(cob, data) for _, cob, data in r.sniffer.since() if from_master(cob)]
    assert sent, "the driver should have asked for the statusword"
    # Only SDO upload requests (0x40) of 0x6041 and, on timeout, canopen's SDO abort (0x80).
    assert {cob for cob, _ in sent} <= {0x603, 0x605}
    assert all(data[0] in (0x40, 0x80) for _, data in sent)
    assert all(data[1:3] == bytes([0x41, 0x60]) for _, data in sent if data[0] == 0x40)
    assert r.sim[J1].state is State402.SWITCH_ON_DISABLED
    assert r.sim[J1].nmt_state == "PRE-OPERATIONAL" and r.sim[J1].stored(0x1017, 0) is None


def test_an_eds_file_per_drive_is_read(rig, tmp_path: Path) -> None:
    eds = tmp_path / "drive5.eds"
    canopen.export_od(object_dictionary(5), str(eds), "eds")
    r = rig(joints=_joint(eds=str(eds)))
    r.driver.connect()
    assert r.driver.drive_states() == (State402.OPERATION_ENABLED,) * 2
    np.testing.assert_allclose(r.fresh_state().q, [0.2, -0.3], atol=1e-4)
    r.driver.disconnect()

    lacking = object_dictionary(5)
    del lacking[0x607A]
    canopen.export_od(lacking, str(tmp_path / "lacking.eds"), "eds")
    for name, message in (("lacking.eds", "lacks 0x607A"), ("absent.eds", "cannot read")):
        cfg = Cia402Config.from_dict(settings(r.cfg.channel,
                                              joints=_joint(eds=str(tmp_path / name))))
        with pytest.raises(DriverError, match=rf"cia402.joints\[1\].eds: .*{message}"):
            Cia402Driver(cfg, limits=LIMITS).connect()


def test_no_bus_is_a_driver_error(channel: str) -> None:
    cfg = Cia402Config.from_dict(settings(channel, interface="no_such_interface"))
    with pytest.raises(DriverError, match="cannot open CAN interface 'no_such_interface'"):
        Cia402Driver(cfg, limits=LIMITS).connect()


def test_read_state_never_blocks_and_keeps_seq_without_new_tpdos(rig) -> None:
    r = rig()
    r.driver.connect()
    r.fresh_state()
    r.sim[J2].mute_pdos()
    time.sleep(5 * PERIOD)
    first = r.driver.read_state()
    t0 = time.perf_counter()
    states = [r.driver.read_state() for _ in range(200)]
    assert time.perf_counter() - t0 < 1.0
    assert {s.seq for s in states} <= {first.seq, first.seq + 1}
    time.sleep(10 * PERIOD)
    assert r.driver.read_state().seq == states[-1].seq and states[-1].fault == ""
    r.sim[J2].mute_pdos(False)
    r.fresh_state()


# ----------------------------------------------------------------------------- the rest
@pytest.mark.parametrize(("stop_command", "state"), [
    ("quick_stop", State402.QUICK_STOP_ACTIVE), ("shutdown", State402.READY_TO_SWITCH_ON)])
def test_disconnect_stops_the_drives_and_sync(rig, stop_command: str, state: State402) -> None:
    r = rig(stop_command=stop_command)
    r.driver.connect()
    r.driver.disconnect()
    assert not r.driver.is_connected
    t0 = time.monotonic()
    for name in (J1, J2):
        assert r.sim[name].state is state
        assert r.sim[name].nmt_state == "PRE-OPERATIONAL"
    time.sleep(10 * PERIOD)
    assert not [f for f in r.sniffer.since(t0 + 2 * PERIOD) if from_master(f[1])]
    with pytest.raises(DriverNotConnected):
        r.driver.send_command(cmd([0.0, 0.0]))
    r.driver.disconnect()                                    # twice is fine


def test_probe_reports_every_drive_and_only_reads(rig) -> None:
    r = rig()
    report = Cia402Driver.probe(r.cfg, LIMITS, timeout_s=2.0)
    lines = report.splitlines()
    assert "2 of 2 drives answer" in lines[0]
    assert lines[1].startswith("  arm_left_1_joint (node 3): SWITCH ON DISABLED (statusword "
                               "0x0240), mode 0, position 0.2000 rad (1000 counts)")
    assert "arm_left_2_joint (node 5)" in lines[2] and "-0.3000 rad" in lines[2]
    sent = [data for _, cob, data in r.sniffer.since() if from_master(cob)]
    assert sent and all(data[0] == 0x40 for data in sent)


def test_probe_names_a_missing_drive(rig) -> None:
    r = rig(omit=(J1,))
    with pytest.raises(DriverError, match=r"node 3 \(arm_left_1_joint\)"):
        Cia402Driver.probe(r.cfg, LIMITS, timeout_s=1.0)


def test_simulated_true_runs_end_to_end_without_a_bus(channel: str) -> None:
    section = {"type": "cia402", **settings(channel, simulated=True, sim_initial_q=[0.4, 0.1])}
    driver = make_driver(section, limits=LIMITS, clock=MonotonicClock())
    assert driver.simulation is None
    try:
        driver.connect()
        assert driver.simulation is not None
        assert driver.simulation[J1].state is State402.OPERATION_ENABLED
        seq = driver.read_state().seq
        state = wait_for(lambda: (s := driver.read_state()).seq > seq and s, "a fresh state")
        np.testing.assert_allclose(state.q, [0.4, 0.1], atol=1e-4)
        assert not driver.send_command(cmd(state.q)).refused
        report = Cia402Driver.probe(Cia402Config.from_dict(
            settings(f"{channel}-probe", simulated=True)), LIMITS)
        assert "OUTSIDE" not in report and "2 of 2 drives answer" in report
    finally:
        driver.disconnect()
    assert driver.simulation is None and not driver.is_connected
