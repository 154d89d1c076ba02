"""The Kinova Gen3 driver against the simulated Kortex surface (no arm, no kortex_api wheel).

Every test asserts what crossed the SDK boundary (the simulated arm records each call in Kortex
units: degrees, deg/s, frame ids) and what the driver reported back (radians, faults).
"""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xcontrol.drivers.kinova_gen3  # noqa: F401 - registers kinova_gen3
from xcontrol.drivers.kinova_gen3.config_kinova_gen3 import KinovaGen3Config
from xcontrol.drivers.kinova_gen3.kinova_gen3 import (
    KinovaGen3Driver,
    continuous_joints,
    rad_to_wire,
    wire_to_rad,
)
from xcontrol.drivers.kinova_gen3.kortex import (
    ADMITTANCE,
    ARMSTATE_IN_FAULT,
    JOINT_FAULT,
    LOW_LEVEL_SERVOING,
    SINGLE_LEVEL_SERVOING,
    KortexFeedback,
    KortexTimeout,
)
from xcontrol.drivers.kinova_gen3.kortex_api_arm import KORTEX_WHEEL, probe_tcp
from xcontrol.drivers.kinova_gen3.simulated import SimulatedKortexArm

from xcontrol.control.driver import make_driver
from xcontrol.control.host import DriverHost, HostConfig
from xcontrol.control.timing import FakeClock
from xcontrol.control.types import AppliedCommand, HostStatus, JointTarget
from xcontrol.errors import ConfigError, DriverError, DriverNotConnected
from xcontrol.robots.catalog import load_robot
from xcontrol.schema import load_yaml

REPO = Path(__file__).resolve().parents[1]
LIMITS = load_robot("kinova_gen3").limits
N = LIMITS.dof
PW_ENV = "XCONTROL_TEST_KINOVA_PASSWORD"


def ranges_deg() -> list[tuple[float, float] | None]:
    return [None if c else (math.degrees(lo), math.degrees(hi))
            for c, lo, hi in zip(continuous_joints(LIMITS), LIMITS.hardware_lower,
                                 LIMITS.hardware_upper, strict=True)]


def rig(servoing: str = "low_level", initial_deg=None, arm_cls=SimulatedKortexArm,
        arm_kw: dict | None = None, **cfg):
    """A driver on a simulated arm sharing one FakeClock."""
    clock = FakeClock(100.0)
    kw = {"limits_deg": ranges_deg(), **(arm_kw or {})}
    sim = arm_cls(clock=clock, initial_deg=initial_deg, lag_s=0.0, **kw)
    config = KinovaGen3Config(sdk="simulated", servoing=servoing, password_env=PW_ENV, **cfg)
    return KinovaGen3Driver(config, limits=LIMITS, clock=clock, arm=sim), sim, clock


def command(q, *, t: float = 0.0, dt: float = 0.002, dq=None, ddq=None) -> AppliedCommand:
    q = np.asarray(q, dtype=float)
    z = np.zeros_like(q)
    return AppliedCommand(t_s=t, q=q, dq=z if dq is None else np.asarray(dq, dtype=float),
                          ddq=z if ddq is None else np.asarray(ddq, dtype=float), dt_s=dt,
                          status=HostStatus.OK)


def calls(sim: SimulatedKortexArm, name: str) -> list[tuple]:
    return [args for n, args in sim.calls if n == name]


# ---------------------------------------------------------------------- package and config
def test_importing_the_package_registers_the_driver_and_never_imports_kortex_api():
    code = ("import sys, xcontrol.drivers.kinova_gen3 as k\n"
            "from xcontrol.control.driver import _REGISTRY\n"
            "assert _REGISTRY['kinova_gen3'] is k.KinovaGen3Driver\n"
            "sys.exit(3 if 'kortex_api' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO).returncode == 0
    assert KinovaGen3Driver.name == "kinova_gen3"
    assert KinovaGen3Driver.config_class is KinovaGen3Config
    assert KinovaGen3Driver.has_gripper


def test_config_defaults():
    c = KinovaGen3Config()
    assert (c.ip, c.tcp_port, c.udp_port, c.servoing, c.sdk) == (
        "192.168.1.10", 10000, 10001, "low_level", "kortex_api")
    assert c.connection_inactivity_timeout_ms == 500
    assert c.high_level_rate_hz == 40.0


@pytest.mark.parametrize("kwargs, pattern", [
    ({"servoing": "torque"}, r"kinova_gen3\.servoing: 'torque' is not one of low_level, "
                             r"high_level, passive"),
    ({"sdk": "ros"}, r"kinova_gen3\.sdk: 'ros' is not one of kortex_api, simulated"),
    ({"high_level_rate_hz": 100.0}, r"kinova_gen3\.high_level_rate_hz: must be in \(0, 40\]"),
    ({"high_level_rate_hz": 0.0}, r"kinova_gen3\.high_level_rate_hz"),
    ({"connection_inactivity_timeout_ms": 100},
     r"kinova_gen3\.connection_inactivity_timeout_ms: must be in \[200, 60000\] \[ms\], got 100"),
    ({"connection_inactivity_timeout_ms": 2}, r"looks like seconds"),
    ({"connection_inactivity_timeout_ms": 20000},
     r"kinova_gen3\.connection_inactivity_timeout_ms: 20000 must be below "
     r"session_inactivity_timeout_ms 10000"),
    ({"start_tolerance_rad": 5.0}, r"kinova_gen3\.start_tolerance_rad: .* looks like degrees"),
    ({"start_tolerance_rad": 0.0}, r"kinova_gen3\.start_tolerance_rad: must be in \(0, 0\.2\]"),
    ({"speed_gain_per_s": -1.0}, r"kinova_gen3\.speed_gain_per_s: must be in \[0, 40\]"),
    ({"admittance": "free"}, r"kinova_gen3\.admittance: 'free' is not one of joint, cartesian, "
                             r"null_space"),
    ({"connect_timeout_s": 0.0}, r"kinova_gen3\.connect_timeout_s: must be in \[0\.1, 30\]"),
    ({"cyclic_timeout_ms": 0}, r"kinova_gen3\.cyclic_timeout_ms: must be in \[1, 100\]"),
    ({"max_lost_frames": 0}, r"kinova_gen3\.max_lost_frames: must be in \[1, 1000\]"),
    ({"gripper_force_percent": 0.0}, r"kinova_gen3\.gripper_force_percent: must be in \(0, 100\]"),
    ({"sim_initial_q": (0.0, 90.0, 0.0, 0.0, 0.0, 0.0, 0.0)},
     r"kinova_gen3\.sim_initial_q: .* the unit is rad"),
    ({"sim_lag_s": 2.0}, r"kinova_gen3\.sim_lag_s: must be in \[0, 1\]"),
    ({"ip": "192.168.1.300"}, r"kinova_gen3\.ip: '192\.168\.1\.300' is not an IPv4 address"),
    ({"tcp_port": 10001}, r"tcp_port and udp_port are both 10001"),
])
def test_config_errors_name_the_key(kwargs, pattern):
    with pytest.raises(ConfigError, match=pattern):
        KinovaGen3Config(**kwargs)


def test_config_from_yaml_mapping_rejects_unknown_keys_and_wrong_types():
    with pytest.raises(ConfigError, match=r"password"):
        KinovaGen3Config.from_dict({"password": "admin"}, where="robots.kinova_gen3.driver")
    with pytest.raises(ConfigError, match=r"high_level_rate_hz"):
        KinovaGen3Config.from_dict({"high_level_rate_hz": "fast"})
    c = KinovaGen3Config.from_dict({"servoing": "passive", "sdk": "simulated",
                                    "sim_initial_q": [0.0] * 7})
    assert c.servoing == "passive" and c.sim_initial_q == (0.0,) * 7


def test_sim_initial_q_must_match_the_robot():
    with pytest.raises(ConfigError, match=r"sim_initial_q has 3 values, the robot has 7 joints"):
        KinovaGen3Driver(KinovaGen3Config(sdk="simulated", sim_initial_q=(0.0, 0.0, 0.0)),
                         limits=LIMITS)


# ---------------------------------------------------------------------- units and wrapping
def test_gen3_profile_continuous_joints_are_1_3_5_7():
    assert continuous_joints(LIMITS).tolist() == [True, False, True, False, True, False, True]


def test_wire_degrees_to_radians_wraps_limited_and_unwraps_continuous_joints():
    cont = continuous_joints(LIMITS)
    wire = np.array([359.5, 350.0, 181.0, 10.0, 0.5, 300.0, 180.0])
    first = wire_to_rad(wire, None, cont)
    np.testing.assert_allclose(np.rad2deg(first), [-0.5, -10.0, -179.0, 10.0, 0.5, -60.0,
                                                   -180.0], atol=1e-9)
    # Relative to a previous reading near +pi, 181 deg on the wire is +181 deg on a continuous
    # joint (no jump by a turn); limited joints stay absolute whatever the reference.
    ref = np.deg2rad([1.0, 20.0, 179.0, 0.0, 359.0, 0.0, 179.5])
    q = wire_to_rad(wire, ref, cont)
    np.testing.assert_allclose(np.rad2deg(q), [-0.5, -10.0, 181.0, 10.0, 360.5, -60.0, 180.0],
                               atol=1e-9)


def test_radians_to_wire_degrees_stay_in_0_360():
    deg = rad_to_wire(np.array([-1e-17, -0.1, 0.0, math.pi, -math.pi, 2.0 * math.pi + 0.1,
                                1.0]))
    np.testing.assert_allclose(deg, [0.0, 354.2704220486, 0.0, 180.0, 180.0, 5.7295779513,
                                     57.2957795131], atol=1e-9)
    assert ((deg >= 0.0) & (deg < 360.0)).all()


# ---------------------------------------------------------------------- connect / disconnect
def test_low_level_connect_and_disconnect_sequence():
    drv, sim, _ = rig()
    drv.connect()
    assert sim.names() == ["connect", "actuator_count", "refresh_feedback", "set_servoing_mode",
                           "get_servoing_mode"]
    assert calls(sim, "set_servoing_mode") == [(LOW_LEVEL_SERVOING,)]
    assert calls(sim, "connect")[0] == ("192.168.1.10", 10000, 10001, "admin", 10000, 500)
    assert sim.mode == LOW_LEVEL_SERVOING and drv.is_connected
    drv.disconnect()
    assert sim.names()[5:] == ["set_servoing_mode", "stop", "close"]
    assert calls(sim, "set_servoing_mode")[-1] == (SINGLE_LEVEL_SERVOING,)
    assert sim.mode == SINGLE_LEVEL_SERVOING and not sim.connected and not drv.is_connected
    drv.disconnect()  # twice is fine
    assert sim.names().count("close") == 1
    with pytest.raises(DriverNotConnected):
        drv.read_state()


def test_actuator_count_mismatch_fails_connect_and_closes():
    drv, sim, _ = rig(arm_kw={"n_joints": 6, "limits_deg": None}, initial_deg=np.zeros(6))
    with pytest.raises(DriverError, match=r"reports 6 actuators, the robot profile has 7 joints"):
        drv.connect()
    assert not drv.is_connected and sim.names()[-1] == "close"
    assert not calls(sim, "set_servoing_mode") and not calls(sim, "refresh")


def test_missing_password_variable_is_named(monkeypatch):
    monkeypatch.delenv(PW_ENV, raising=False)
    config = KinovaGen3Config(password_env=PW_ENV)  # sdk: kortex_api needs the password
    drv = KinovaGen3Driver(config, limits=LIMITS)
    with pytest.raises(DriverError, match=rf"kinova_gen3\.password_env: the environment "
                                          rf"variable {PW_ENV} is not set"):
        drv.connect()
    assert not drv.is_connected
    with pytest.raises(DriverNotConnected):
        drv.send_command(command(np.zeros(N)))


def test_missing_kortex_api_says_how_to_install(monkeypatch):
    try:
        import kortex_api  # noqa: F401
    except ImportError:
        pass
    else:  # pragma: no cover - only where the wheel is installed
        pytest.skip("kortex_api is installed here")
    monkeypatch.setenv(PW_ENV, "admin")
    drv = KinovaGen3Driver(KinovaGen3Config(password_env=PW_ENV), limits=LIMITS)
    with pytest.raises(DriverError) as e:
        drv.connect()
    text = str(e.value)
    assert "kortex_api is not on PyPI" in text and KORTEX_WHEEL in text
    assert "pip install" in text and "sdk: simulated" in text
    assert not drv.is_connected


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_unreachable_tcp_port_fails_within_the_timeout_naming_ip_and_port():
    port = _free_port()
    t0 = time.monotonic()
    with pytest.raises(DriverError, match=rf"Kinova Gen3 at 127\.0\.0\.1:{port} is unreachable "
                                          r"over TCP within 1 s"):
        probe_tcp("127.0.0.1", port, 1.0)
    assert time.monotonic() - t0 < 1.5
    t0 = time.monotonic()
    with pytest.raises(DriverError, match=r"Kinova Gen3 at 192\.0\.2\.1:10000 is unreachable.*"
                                          r"192\.0\.2\.0/24"):
        probe_tcp("192.0.2.1", 10000, 0.3)  # TEST-NET-1: nothing ever answers
    assert time.monotonic() - t0 < 1.5


def test_wrong_ip_and_wrong_credentials_never_send(monkeypatch):
    monkeypatch.setenv(PW_ENV, "wrong")
    drv, sim, _ = rig(ip="192.168.1.99")
    with pytest.raises(DriverError, match=r"Kinova Gen3 at 192\.168\.1\.99:10000 is unreachable"):
        drv.connect()
    drv, sim, _ = rig(arm_kw={"username": "admin", "password": "secret"})
    with pytest.raises(DriverError, match=r"session refused for user 'admin'"):
        drv.connect()
    assert not drv.is_connected
    assert sim.names() == ["connect", "close"]
    with pytest.raises(DriverNotConnected):
        drv.send_command(command(np.zeros(N)))


# ---------------------------------------------------------------------- low-level commands
def test_states_are_radians_and_frames_degrees_with_increasing_frame_ids():
    start = [350.0, 10.0, 90.0, 100.0, 200.0, 340.0, 0.0]
    drv, sim, clock = rig(initial_deg=start)
    drv.connect()
    st = drv.read_state()
    np.testing.assert_allclose(np.rad2deg(st.q), [-10.0, 10.0, 90.0, 100.0, -160.0, -20.0, 0.0],
                               atol=1e-9)
    assert st.fault == "" and st.seq == 1
    q0 = st.q.copy()
    q = q0.copy()
    for _ in range(3):
        q[0] += 0.001  # 1 mrad per 2 ms: 0.5 rad/s
        out = drv.send_command(command(q, dt=0.002))
        assert out is not None and out.refused == ""
        clock.advance(0.002)
        st = drv.read_state()
    frames = calls(sim, "refresh")
    assert [f[1] for f in frames] == [1, 2, 3]
    np.testing.assert_allclose(frames[-1][0], np.array(start) + [math.degrees(0.003), 0, 0, 0,
                                                                 0, 0, 0], atol=1e-9)
    # The state is the feedback that came back with the last frame (measured when it was
    # sent, one period earlier): no RefreshFeedback while frames are sent.
    assert sim.names().count("refresh_feedback") == 1 + 1  # connect and the first read
    np.testing.assert_allclose(st.q[0], q0[0] + 0.002, atol=1e-12)
    assert st.dq is not None and st.dq[0] == pytest.approx(0.5, rel=1e-6)
    np.testing.assert_allclose(drv.read_state().q, q, atol=1e-12)  # lag_s 0: where commanded
    assert drv.commands_sent == 3


def test_frame_id_wraps_after_65535():
    drv, sim, clock = rig()
    drv.connect()
    q = drv.read_state().q
    drv._frame_id = 65534  # white box: start near the wrap instead of sending 65534 frames
    for _ in range(3):
        drv.send_command(command(q))
        clock.advance(0.002)
        drv.read_state()
    assert [f[1] for f in calls(sim, "refresh")] == [65535, 0, 1]
    assert sim.rejected_frames == 0  # the simulated actuators took 0 as newer than 65535


def test_no_command_before_a_first_state():
    drv, sim, _ = rig()
    drv.connect()
    out = drv.send_command(command(np.zeros(N)))
    assert "no joint state read since connect" in out.refused
    assert not calls(sim, "refresh")
    np.testing.assert_array_equal(out.q, drv.read_state().q)
    assert "no joint state read" in drv.read_state().fault  # a refusal latches a fault


def test_first_command_far_from_the_measured_state_is_refused():
    drv, sim, _ = rig(initial_deg=[10.0] * N)
    drv.connect()
    st = drv.read_state()
    far = st.q.copy()
    far[3] += 0.1
    out = drv.send_command(command(far))
    assert out.refused.startswith("first command is 0.1000 rad from the measured position of "
                                  "joint_4")
    np.testing.assert_array_equal(out.q, st.q)
    assert not calls(sim, "refresh")
    assert drv.refusals == [out.refused]
    assert "first command" in drv.read_state().fault


def test_a_teleport_step_is_refused():
    drv, sim, clock = rig()
    drv.connect()
    q = drv.read_state().q.copy()
    drv.send_command(command(q))
    clock.advance(0.002)
    drv.read_state()
    q[1] += 0.1  # 50 rad/s
    out = drv.send_command(command(q))
    assert out.refused.startswith("step of joint_2 implies 50.0000 rad/s")
    assert len(calls(sim, "refresh")) == 1


def test_lost_frames_are_tolerated_up_to_max_lost_frames():
    class LossyArm(SimulatedKortexArm):
        lose = 0

        def refresh(self, positions_deg, frame_id, gripper_percent=None):
            super().refresh(positions_deg, frame_id, gripper_percent)
            if self.lose:
                self.lose -= 1
                raise KortexTimeout("BaseCyclic.Refresh: no answer in time")
            return self._feedback()

        def refresh_feedback(self):
            fb = super().refresh_feedback()
            if self.lose:
                self.lose -= 1
                raise KortexTimeout("BaseCyclic.RefreshFeedback: no answer in time")
            return fb

    drv, sim, clock = rig(arm_cls=LossyArm, max_lost_frames=3)
    drv.connect()
    st = drv.read_state()
    sim.lose = 1
    assert drv.read_state() is st  # no reply: the same state again (same seq, not fresh)
    sim.lose = 2
    assert drv.send_command(command(st.q)).refused == ""
    assert drv.send_command(command(st.q)).refused == ""
    assert drv.lost_frames == 3
    assert drv.send_command(command(st.q)).refused == ""  # a reply: the count starts over
    sim.lose = 3
    drv.send_command(command(st.q))
    drv.send_command(command(st.q))
    with pytest.raises(DriverError, match=r"3 consecutive BaseCyclic frames without a reply"):
        drv.send_command(command(st.q))


# ---------------------------------------------------------------------- faults
def test_arm_fault_is_reported_latched_and_blocks_commands_until_clear_fault():
    drv, sim, clock = rig()
    drv.connect()
    q = drv.read_state().q
    drv.send_command(command(q))
    sim.inject_fault(actuator=2)
    clock.advance(0.002)
    assert drv.read_state().fault == ""  # the feedback that came back with the last frame
    clock.advance(0.002)
    st = drv.read_state()  # the next feedback: the fault, within one period
    assert "arm state ARMSTATE_IN_FAULT" in st.fault
    assert "base fault bank A 0x10 (JOINT_FAULT)" in st.fault
    assert "actuator 3 fault bank A 0x1 (FOLLOWING_ERROR)" in st.fault
    frames = len(calls(sim, "refresh"))
    for _ in range(5):
        out = drv.send_command(command(q))
        assert out.refused.startswith("robot in fault (Kinova Gen3 reports a fault")
        clock.advance(0.002)
        assert drv.read_state().fault == st.fault
    with pytest.raises(DriverError, match=r"gripper command refused, the arm is in fault"):
        drv.set_gripper(True)
    assert len(calls(sim, "refresh")) == frames
    assert not calls(sim, "clear_faults")  # never cleared behind the operator's back
    n = len(sim.calls)
    drv.clear_fault()
    assert sim.names()[n:] == ["set_servoing_mode", "clear_faults", "set_servoing_mode",
                               "get_servoing_mode"]
    assert [a for a, in calls(sim, "set_servoing_mode")[-2:]] == [SINGLE_LEVEL_SERVOING,
                                                                 LOW_LEVEL_SERVOING]
    assert "no joint state read" in drv.send_command(command(q)).refused
    drv.clear_fault()
    st = drv.read_state()
    assert st.fault == ""
    assert drv.send_command(command(st.q)).refused == ""
    assert len(calls(sim, "refresh")) == frames + 1


def test_a_fault_that_vanishes_on_the_arm_stays_reported_until_clear_fault():
    class FlashArm(SimulatedKortexArm):
        flash = 0

        def refresh_feedback(self):
            fb = super().refresh_feedback()
            if self.flash:
                self.flash -= 1
                return dataclasses.replace(fb, arm_state=ARMSTATE_IN_FAULT,
                                           base_fault_bank_a=JOINT_FAULT)
            return fb

    drv, sim, clock = rig(arm_cls=FlashArm)
    drv.connect()
    drv.read_state()
    sim.flash = 1
    assert "JOINT_FAULT" in drv.read_state().fault
    for _ in range(3):
        clock.advance(0.002)
        assert "JOINT_FAULT" in drv.read_state().fault  # the arm reports none any more
    drv.clear_fault()
    assert calls(sim, "clear_faults") == [()]
    assert drv.read_state().fault == ""


def test_arm_in_fault_at_connect_is_reported_and_not_cleared():
    clock = FakeClock()
    sim = SimulatedKortexArm(clock=clock, limits_deg=ranges_deg())
    sim.inject_fault()  # the arm was faulted before this session
    drv = KinovaGen3Driver(KinovaGen3Config(sdk="simulated"), limits=LIMITS, clock=clock,
                           arm=sim)
    drv.connect()
    assert drv.is_connected and not calls(sim, "set_servoing_mode")
    assert "Kinova Gen3 in fault at connect" in drv.read_state().fault
    drv.clear_fault()
    assert sim.mode == LOW_LEVEL_SERVOING and drv.read_state().fault == ""


# ---------------------------------------------------------------------- passive mode
def test_passive_mode_sets_admittance_and_never_commands(monkeypatch):
    drv, sim, clock = rig("passive", initial_deg=[179.0, 350.0, 0.0, 90.0, 0.0, 0.0, 0.0])
    drv.connect()
    assert calls(sim, "set_servoing_mode") == [(SINGLE_LEVEL_SERVOING,)]
    assert calls(sim, "set_admittance") == [(ADMITTANCE["joint"],)]
    st = drv.read_state()
    out = drv.send_command(command(st.q + 0.5))
    assert out.refused == "" and out is not None
    np.testing.assert_array_equal(out.q, st.q)  # it holds where the hand put the arm
    assert not out.dq.any() and drv.skipped == 1
    with pytest.raises(DriverError, match=r"passive commands nothing"):
        drv.set_gripper(False)
    # Hand guiding joint 1 across 180 deg: the reading stays continuous (no jump by a turn).
    seen = []
    for deg in (179.5, 180.5, 181.0, 200.0):
        sim.push([deg, 350.0, 0.0, 90.0, 0.0, 0.0, 0.0])
        clock.advance(0.004)
        seen.append(drv.read_state().q[0])
    np.testing.assert_allclose(np.rad2deg(seen), [179.5, 180.5, 181.0, 200.0], atol=1e-9)
    assert drv.read_state().q[1] == pytest.approx(math.radians(-10.0))
    # A host with a passive Gen3 holds and never faults while no target arrives.
    host = DriverHost(drv, LIMITS, HostConfig(rate_hz=250.0), clock=clock)
    for _ in range(100):
        host.step()
        clock.advance(0.004)
    assert host.status is HostStatus.HOLD
    drv.disconnect()
    assert calls(sim, "set_admittance")[-1] == (ADMITTANCE["disabled"],)
    for name in ("refresh", "send_joint_speeds", "send_gripper_position"):
        assert not calls(sim, name), name
    assert sim.names()[-3:] == ["stop", "set_servoing_mode", "close"]


# ---------------------------------------------------------------------- high-level mode
def test_high_level_converts_the_position_command_to_degrees_per_second():
    drv, sim, clock = rig("high_level", speed_gain_per_s=5.0)
    drv.connect()
    assert calls(sim, "set_servoing_mode") == [(SINGLE_LEVEL_SERVOING,)]
    q = drv.read_state().q
    target = q.copy()
    target[0] += 0.01
    dq = np.zeros(N)
    dq[0] = 0.2
    ddq = np.zeros(N)
    ddq[0] = 1.0
    out = drv.send_command(command(target, dq=dq, ddq=ddq))
    assert out.refused == ""
    (speeds,), = calls(sim, "send_joint_speeds")
    expected = 0.2 + 0.5 * 0.025 * 1.0 + 5.0 * 0.01  # trajectory mean speed + gain x error
    assert speeds[0] == pytest.approx(math.degrees(expected))  # 15.04 deg/s on the wire
    assert speeds[1:] == (0.0,) * (N - 1)
    clock.advance(0.025)
    dq[:] = 10.0  # far above the limits: clamped to the profile's velocity limits
    drv.read_state()
    drv.send_command(command(target, dq=dq))
    np.testing.assert_allclose(calls(sim, "send_joint_speeds")[-1][0],
                               np.rad2deg(LIMITS.velocity))


def _run_host(drv, clock, target, seconds, rate_hz=1000.0, every=10):
    host = DriverHost(drv, LIMITS, HostConfig(rate_hz=rate_hz), clock=clock)
    dt = 1.0 / rate_hz
    for k in range(int(round(seconds * rate_hz))):
        if k % every == 0:
            host.set_target(JointTarget(q=np.asarray(target, dtype=float), seq=k + 1))
        host.step()
        clock.advance(dt)
    return host


def test_high_level_sends_at_most_40_hz_and_reaches_the_target():
    drv, sim, clock = rig("high_level")
    drv.connect()
    sent_at = []
    send = sim.send_joint_speeds

    def timed(speeds):
        sent_at.append(clock.now())
        send(speeds)

    sim.send_joint_speeds = timed  # type: ignore[method-assign]
    target = np.array([0.3, 0.2, -0.2, 0.4, 0.1, -0.3, 0.5])
    host = _run_host(drv, clock, target, 4.0)
    assert host.status is HostStatus.OK, host.fault_reason
    assert min(np.diff(sent_at)) >= 0.025 - 1e-9
    first_second = [t for t in sent_at if t < sent_at[0] + 1.0]
    assert 39 <= len(first_second) <= 40
    # A 1 kHz host: 24 of every 25 commands only update what the base already follows.
    assert drv.skipped + drv.commands_sent == host.events["sent"]
    assert drv.commands_sent == len(sent_at) and drv.skipped >= 23 * len(sent_at)
    np.testing.assert_allclose(drv.read_state().q, target, atol=5e-3)
    assert not sim.refusals


def test_high_level_stops_the_arm_when_the_host_stops_commanding():
    drv, sim, clock = rig("high_level")
    drv.connect()
    q = drv.read_state().q
    dq = np.full(N, 0.1)
    drv.send_command(command(q, dq=dq))
    assert np.any(calls(sim, "send_joint_speeds")[0][0])
    for _ in range(20):  # 40 ms: within two command periods, the speeds keep running
        clock.advance(0.002)
        drv.read_state()
    assert not calls(sim, "stop")
    for _ in range(10):
        clock.advance(0.002)
        drv.read_state()
    assert calls(sim, "stop") == [()] and drv.speed_stops == 1
    moved = drv.read_state().q.copy()
    clock.advance(0.5)
    np.testing.assert_allclose(drv.read_state().q, moved)  # stopped


# ---------------------------------------------------------------------- gripper
def test_gripper_high_level_uses_base_command_low_level_the_cyclic_frame():
    drv, sim, _ = rig("high_level")
    drv.connect()
    drv.set_gripper(False)
    drv.set_gripper(True)
    assert calls(sim, "send_gripper_position") == [(1.0,), (0.0,)]
    drv, sim, _ = rig(initial_deg=[5.0] * N)
    drv.connect()
    drv.set_gripper(False)  # before a first state: goes out with the first frame
    assert not calls(sim, "refresh")
    drv.read_state()
    drv.set_gripper(False)
    (positions, frame, grip), = calls(sim, "refresh")
    assert grip == 100.0 and frame == 1 and sim.gripper_percent == 100.0
    np.testing.assert_allclose(positions, [5.0] * N)  # holds the measured position
    assert not calls(sim, "send_gripper_position")
    drv, sim, _ = rig(gripper=False)
    drv.connect()
    with pytest.raises(DriverError, match=r"no gripper configured"):
        drv.set_gripper(True)


# ---------------------------------------------------------------------- probe
def test_probe_reports_and_changes_nothing():
    clock = FakeClock()
    sim = SimulatedKortexArm(clock=clock, initial_deg=[0.0, 10.0, 0.0, 90.0, 0.0, 350.0, 0.0])
    text = KinovaGen3Driver.probe(KinovaGen3Config(sdk="simulated"), LIMITS, 2.0, arm=sim)
    assert text.startswith("Kinova Gen3 at 192.168.1.10:10000/10001 (sdk simulated, firmware "
                           "simulated, serial SIMULATED-GEN3")
    assert "7 actuators, SINGLE_LEVEL_SERVOING, ARMSTATE_SERVOING_READY, no fault" in text
    assert "q [rad] = [0.0000, 0.1745, 0.0000, 1.5708, 0.0000, -0.1745, 0.0000]" in text
    assert "\n" not in text
    assert sim.names() == ["connect", "device_info", "actuator_count", "get_servoing_mode",
                           "refresh_feedback", "close"]
    text = KinovaGen3Driver.probe(KinovaGen3Config(sdk="simulated"), LIMITS, 2.0)
    assert "7 actuators" in text


def test_probe_failures_and_timeout_are_driver_errors():
    with pytest.raises(DriverError, match=r"192\.168\.1\.99:10000 is unreachable"):
        KinovaGen3Driver.probe(KinovaGen3Config(sdk="simulated", ip="192.168.1.99"), LIMITS,
                               2.0, arm=SimulatedKortexArm())

    class HangingArm(SimulatedKortexArm):
        def connect(self, **kw):
            time.sleep(1.0)

    t0 = time.monotonic()
    with pytest.raises(DriverError, match=r"probe got no complete answer within 0\.2 s"):
        KinovaGen3Driver.probe(KinovaGen3Config(sdk="simulated"), LIMITS, 0.2,
                               arm=HangingArm())
    assert time.monotonic() - t0 < 0.9


# ---------------------------------------------------------------------- the simulated arm
def test_simulated_arm_state_machine_and_watchdog():
    clock = FakeClock()
    sim = SimulatedKortexArm(clock=clock, lag_s=0.0)
    sim.connect(ip="192.168.1.10", tcp_port=10000, udp_port=10001, username="admin",
                password="", session_inactivity_timeout_ms=10000,
                connection_inactivity_timeout_ms=500, timeout_s=1.0)
    with pytest.raises(DriverError, match=r"Refresh with commands in SINGLE_LEVEL_SERVOING"):
        sim.refresh(np.zeros(7), 1)
    sim.send_joint_speeds(np.full(7, 10.0))
    clock.advance(2.0)  # no traffic: the connection watchdog stops the arm after 0.5 s
    fb = sim.refresh_feedback()
    np.testing.assert_allclose(fb.positions_deg, 5.0)
    assert sim.watchdog_trips == 1
    sim.set_servoing_mode(LOW_LEVEL_SERVOING)
    with pytest.raises(DriverError, match=r"SendJointSpeedsCommand in LOW_LEVEL_SERVOING"):
        sim.send_joint_speeds(np.zeros(7))
    sim.refresh(np.full(7, 6.0), 10)
    sim.refresh(np.full(7, 7.0), 9)  # older frame: rejected by the actuators
    assert sim.rejected_frames == 1
    clock.advance(0.01)
    np.testing.assert_allclose(sim.refresh_feedback().positions_deg, 6.0)
    sim.refresh(np.full(7, 40.0), 11)  # a 34 deg jump: following error
    clock.advance(0.01)
    fb = sim.refresh_feedback()
    assert fb.arm_state == ARMSTATE_IN_FAULT and "FOLLOWING_ERROR" in fb.fault_text()
    np.testing.assert_allclose(fb.positions_deg, 6.0)
    sim.clear_faults()
    assert sim.refresh_feedback().fault_text() == ""
    clock.advance(11.0)
    with pytest.raises(DriverError, match=r"session expired"):
        sim.refresh_feedback()


def test_feedback_fault_text_names_banks():
    fb = KortexFeedback(positions_deg=np.zeros(2), velocities_deg_s=np.zeros(2), arm_state=2,
                        base_fault_bank_a=0x800000 | 0x10,
                        actuator_fault_bank_a=np.array([0, 0x400000]),
                        actuator_fault_bank_b=np.array([0, 0]))
    assert fb.fault_text() == ("base fault bank A 0x800010 (JOINT_FAULT, "
                               "EMERGENCY_STOP_ACTIVATED); actuator 2 fault bank A 0x400000 "
                               "(COMMUNICATION_TICK_LOST)")


# ---------------------------------------------------------------------- the real driver host
def test_driver_host_drives_the_simulated_gen3_of_the_pick_place_config_to_a_target():
    section = dict(load_yaml(REPO / "configs" / "kinova_pick_place.yaml")
                   ["robots"]["kinova_gen3"]["driver"])
    section.update(sdk="simulated", sim_initial_q=[-0.2, 0.3, 3.0, 1.5, -3.0, -0.5, 0.1])
    clock = FakeClock()
    drv = make_driver(section, limits=LIMITS, clock=clock, where="robots.kinova_gen3.driver")
    assert isinstance(drv, KinovaGen3Driver)
    drv.connect()
    sim = drv.arm
    assert isinstance(sim, SimulatedKortexArm) and sim.mode == LOW_LEVEL_SERVOING
    # Joint 1 crosses 0 deg (wire 348.5 -> 11.5), joints 3 and 5 stay near +-172 deg.
    target = np.array([0.2, 0.1, 2.9, 1.2, -2.9, -0.2, 0.6])
    host = _run_host(drv, clock, target, 3.0, rate_hz=500.0, every=5)
    assert host.status is HostStatus.OK, host.fault_reason
    st = drv.read_state()
    np.testing.assert_allclose(st.q, target, atol=1e-3)
    frames = calls(sim, "refresh")
    assert len(frames) == drv.commands_sent > 1000
    wire = np.array([f[0] for f in frames])
    assert ((wire >= 0.0) & (wire < 360.0)).all()
    assert wire[:, 0].max() > 340.0 and wire[:, 0].min() < 20.0  # crossed 0/360 on the wire
    ids = np.array([f[1] for f in frames])
    assert (np.diff(ids) == 1).all() and sim.rejected_frames == 0 and not sim.refusals
    assert host.counters()["refused"] == 0
    host.driver.disconnect()
    assert sim.mode == SINGLE_LEVEL_SERVOING and not sim.connected


def test_xcontrol_env_has_no_password_for_simulated_sdk(monkeypatch):
    monkeypatch.delenv(PW_ENV, raising=False)
    drv = KinovaGen3Driver(KinovaGen3Config(sdk="simulated", password_env=PW_ENV),
                           limits=LIMITS, clock=FakeClock())
    drv.connect()  # the in-process arm has nothing to authenticate against
    assert drv.is_connected and PW_ENV not in os.environ
    drv.disconnect()


# ---------------------------------------------------------------------- the driver node
def test_driver_node_runs_a_simulated_gen3_from_its_config_section():
    """The ``xcontrol up`` path without --mock: the node builds the driver from the YAML
    section (``sdk: simulated``), follows targets over a loopback bus and drives the gripper."""
    import threading

    from xcontrol.bus import messages as msgs
    from xcontrol.bus.keys import Keys
    from xcontrol.bus.messages import joint_names_hash
    from xcontrol.bus.session import Subscriber, publisher_for
    from xcontrol.nodes import driver as driver_node
    from xcontrol.nodes.driver import DriverNodeConfig
    from xcontrol.testing import loopback_sessions, wait_until

    robot = load_robot("kinova_gen3")
    home = np.asarray(robot.home)
    goal = home + np.array([0.05, -0.04, 0.03, 0.02, -0.05, 0.04, 0.06])
    keys = Keys()
    cfg = DriverNodeConfig(robot="kinova_gen3",
                           driver={"type": "kinova_gen3", "sdk": "simulated",
                                   "sim_initial_q": home.tolist(), "sim_lag_s": 0.0},
                           host=HostConfig(rate_hz=250.0), workspace=False, state_rate_hz=50.0,
                           status_rate_hz=5.0, stats_period_s=0.2)
    states: list = []
    with loopback_sessions(2) as (a, b):
        sub = Subscriber(b, keys.state("kinova_gen3"), msgs.JointState, states.append)
        pub = publisher_for(b, keys, "kinova_gen3", "target", sender="test")
        grip = publisher_for(b, keys, "kinova_gen3", "gripper", sender="test")
        stop = threading.Event()
        box: list = []
        node = threading.Thread(target=lambda: box.append(driver_node.run(cfg, a, stop,
                                                                          keys=keys)))
        node.start()
        try:
            assert pub.wait_matched(5.0) and grip.wait_matched(5.0)
            assert wait_until(lambda: len(states) > 0, 5.0)
            np.testing.assert_allclose(states[-1].positions, home, atol=1e-9)
            n = 60
            for i in range(n):
                q = home + (i + 1) / n * (goal - home)
                pub.put(msgs.JointTarget(robot="kinova_gen3", positions=q,
                                         names_hash=joint_names_hash(robot.joint_names)))
                time.sleep(0.01)
            assert wait_until(lambda: np.abs(states[-1].positions - goal).max() < 2e-3, 5.0)
            grip.put(msgs.GripperCommand(robot="kinova_gen3", close=True))
            time.sleep(0.1)
        finally:
            stop.set()
            node.join(20.0)
            sub.close()
    assert not node.is_alive() and box, "driver node did not stop cleanly"
    summary = box[0]
    assert summary.grippers == 1
    assert summary.counters["accepted"] == n and summary.counters["refused"] == 0
    assert summary.counters["faults"] == 0
