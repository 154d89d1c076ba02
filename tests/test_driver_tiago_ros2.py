"""The ``tiago_ros2`` driver against the fake TIAGo on loopback Zenoh (multicast scouting off).

Wire-format checks decode the raw samples here with rosbags' own type store, on key expressions
written out literally from the vendor documents (zenoh-plugin-ros2dds ``ros2_name_to_key_expr``;
rmw_zenoh ``docs/design.md``), not from the driver's helpers.
"""

from __future__ import annotations

import os
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore
from xcontrol.drivers.tiago_ros2 import TiagoRos2Config, TiagoRos2Driver
from xcontrol.drivers.tiago_ros2.fake import EXTRA_JOINTS, FakeTiago
from xcontrol.drivers.tiago_ros2.ros2 import Attachment, Codec, Topics, type_hash

from xcontrol.bus.session import BusConfig, open_session
from xcontrol.control.driver import driver_class, make_driver
from xcontrol.control.host import DriverHost, HostConfig
from xcontrol.control.types import AppliedCommand, HostStatus, JointTarget
from xcontrol.errors import ConfigError, DriverError, DriverNotConnected
from xcontrol.robots.profile import load_profile
from xcontrol.testing import FakeClock, free_port, wait_until

LIMITS = load_profile("tiago_dual").limits
LEFT = [LIMITS.index(f"arm_left_{i}_joint") for i in range(1, 8)]
RIGHT = [LIMITS.index(f"arm_right_{i}_joint") for i in range(1, 8)]
LEFT_NAMES = [f"arm_left_{i}_joint" for i in range(1, 8)]
RIGHT_NAMES = [f"arm_right_{i}_joint" for i in range(1, 8)]
JT = "trajectory_msgs/msg/JointTrajectory"
JS = "sensor_msgs/msg/JointState"
# Short timeouts keep every failure test within a second or two.
FAST = {"connect_timeout_s": 1.0, "state_timeout_s": 1.0, "controller_timeout_s": 1.0}
# Distinct start positions per joint (inside the profile's limits), to see the name mapping.
INITIAL = {**{f"arm_left_{i}_joint": 0.1 * i for i in range(1, 8)},
           **{f"arm_right_{i}_joint": 0.02 + 0.05 * i for i in range(1, 8)}}


@contextmanager
def fake_tiago(**kw: Any) -> Iterator[FakeTiago]:
    fake = FakeTiago(f"tcp/127.0.0.1:{free_port()}", **kw)
    fake.start()
    try:
        yield fake
    finally:
        fake.stop()


def config(fake: FakeTiago, **kw: Any) -> TiagoRos2Config:
    args: dict[str, Any] = {"connect": (fake.listen,), "transport": fake.transport,
                            "ros_distro": fake.ros_distro, **FAST}
    args.update(kw)
    return TiagoRos2Config(**args)


@contextmanager
def connected(fake: FakeTiago, clock: Any = None, **kw: Any) -> Iterator[TiagoRos2Driver]:
    drv = TiagoRos2Driver(config(fake, **kw), limits=LIMITS, clock=clock)
    drv.connect()
    try:
        yield drv
    finally:
        drv.disconnect()


def command(q: np.ndarray, dq: np.ndarray | None = None) -> AppliedCommand:
    q = np.array(q, dtype=float)
    dq = np.zeros(14) if dq is None else np.array(dq, dtype=float)
    return AppliedCommand(t_s=0.0, q=q, dq=dq, ddq=np.zeros(14), dt_s=0.004,
                          status=HostStatus.OK)


@contextmanager
def raw_session(fake: FakeTiago) -> Iterator[zenoh.Session]:
    s = open_session(BusConfig(mode="client", connect=(fake.listen,)))
    try:
        yield s
    finally:
        s.close()


def next_state(drv: TiagoRos2Driver, timeout_s: float = 1.0) -> Any:
    seq = drv.read_state().seq
    assert wait_until(lambda: drv.read_state().seq > seq, timeout_s)
    return drv.read_state()


# ------------------------------------------------------------------------ key expressions
def test_bridge_keys_are_the_ros_names_without_the_leading_slash() -> None:
    t = Topics.build(transport="bridge")
    assert t.joint_states == "joint_states"
    assert t.arm_commands == {"left": "arm_left_controller/joint_trajectory",
                              "right": "arm_right_controller/joint_trajectory"}
    t = Topics.build(transport="bridge", namespace="/tiago", command_topic="safe_command")
    assert t.joint_states == "tiago/joint_states"
    assert t.arm_commands["right"] == "tiago/arm_right_controller/safe_command"


def test_rmw_zenoh_keys_have_domain_dds_type_name_and_type_hash() -> None:
    ts = get_typestore(Stores.ROS2_JAZZY)
    jt_hash = ts.hash_rihs01(JT)
    assert jt_hash == ("RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e")
    # The hash of the design doc's chatter example: rosbags reproduces rosidl's RIHS01.
    assert type_hash("jazzy", "std_msgs/msg/String") == (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")
    t = Topics.build(transport="rmw_zenoh", ros_distro="jazzy")
    assert t.arm_commands["right"] == (
        f"0/arm_right_controller/joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/"
        f"{jt_hash}")
    t = Topics.build(transport="rmw_zenoh", ros_distro="jazzy", domain_id=7, namespace="/tiago")
    assert t.joint_states == (f"7/tiago/joint_states/sensor_msgs::msg::dds_::JointState_/"
                              f"{ts.hash_rihs01(JS)}")
    # Humble has no type hashes; rmw_zenoh's humble branch puts a constant there.
    t = Topics.build(transport="rmw_zenoh", ros_distro="humble")
    assert t.arm_commands["left"] == ("0/arm_left_controller/joint_trajectory/"
                                      "trajectory_msgs::msg::dds_::JointTrajectory_/"
                                      "TypeHashNotSupported")


def test_rmw_zenoh_attachment_is_33_bytes_seq_timestamp_gid() -> None:
    gid = bytes(range(16))
    data = Attachment(5, 1_700_000_000_123_456_789, gid).encode()
    # design.md: int64 LE sequence number, int64 LE timestamp, 1 byte GID length, 16 bytes GID.
    assert data == struct.pack("<qq", 5, 1_700_000_000_123_456_789) + b"\x10" + gid
    assert len(data) == 33
    assert Attachment.decode(data) == Attachment(5, 1_700_000_000_123_456_789, gid)
    with pytest.raises(ValueError, match="must be 33 bytes, got 32"):
        Attachment.decode(data[:32])


# ------------------------------------------------------------------------ the wire format
WIRE_CASES = [
    # transport, distro, namespace, domain, literal left-arm command key, literal state key
    ("bridge", "humble", "/", 0, "arm_left_controller/joint_trajectory", "joint_states"),
    ("bridge", "humble", "/tiago", 0, "tiago/arm_left_controller/joint_trajectory",
     "tiago/joint_states"),
    ("rmw_zenoh", "jazzy", "/", 3,
     "3/arm_left_controller/joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/"
     "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e",
     "3/joint_states/sensor_msgs::msg::dds_::JointState_/"
     "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"),
    ("rmw_zenoh", "humble", "/tiago", 0,
     "0/tiago/arm_left_controller/joint_trajectory/"
     "trajectory_msgs::msg::dds_::JointTrajectory_/TypeHashNotSupported",
     "0/tiago/joint_states/sensor_msgs::msg::dds_::JointState_/TypeHashNotSupported"),
]


@pytest.mark.parametrize("transport,distro,ns,domain,cmd_key,state_key", WIRE_CASES,
                         ids=["bridge", "bridge-ns", "rmw_zenoh-jazzy", "rmw_zenoh-humble-ns"])
def test_commands_are_cdr_joint_trajectories_on_the_exact_keys(transport, distro, ns, domain,
                                                               cmd_key, state_key) -> None:
    ts = get_typestore(Stores.ROS2_JAZZY if distro == "jazzy" else Stores.ROS2_HUMBLE)
    samples: list[tuple[bytes, bytes | None]] = []
    states: list[bytes] = []
    with fake_tiago(transport=transport, ros_distro=distro, namespace=ns, domain_id=domain,
                    initial=INITIAL) as fake, raw_session(fake) as raw:
        sub = raw.declare_subscriber(cmd_key, lambda s: samples.append(
            (s.payload.to_bytes(), None if s.attachment is None else s.attachment.to_bytes())))
        sub2 = raw.declare_subscriber(state_key, lambda s: states.append(s.payload.to_bytes()))
        with connected(fake, namespace=ns, domain_id=domain, send_velocities=True) as drv:
            q0 = drv.read_state().q
            sent = []
            for k in range(3):
                q = q0.copy()
                q[LEFT[1]] += 0.001 * k
                dq = np.linspace(0.0, 0.13, 14)
                drv.send_command(command(q, dq))
                sent.append((q, dq))
            assert wait_until(lambda: len(samples) >= 3 and len(fake.commands(
                "arm_left_controller")) >= 3, 2.0)
        sub.undeclare()
        sub2.undeclare()
        assert fake.errors == []
    assert states, f"nothing on {state_key!r}"
    st = ts.deserialize_cdr(states[-1], JS)
    assert set(LEFT_NAMES + RIGHT_NAMES) <= set(st.name)
    t_before = time.time_ns()
    for k, (payload, att) in enumerate(samples[:3]):
        assert payload[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation
        msg = ts.deserialize_cdr(payload, JT)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (0, 0)  # JTC: start now
        assert msg.joint_names == LEFT_NAMES
        assert len(msg.points) == 1
        p = msg.points[0]
        np.testing.assert_array_equal(p.positions, sent[k][0][LEFT])
        np.testing.assert_array_equal(p.velocities, sent[k][1][LEFT])
        assert p.time_from_start.sec == 0 and p.time_from_start.nanosec == 50_000_000
        if transport == "bridge":
            assert att is None
        else:
            assert att is not None and len(att) == 33
            seq, stamp = struct.unpack("<qq", att[:16])
            assert seq == k + 1 and att[16] == 16
            assert abs(stamp - t_before) < 10e9  # ns since the UNIX epoch
    if transport == "rmw_zenoh":
        assert len({a[17:] for _, a in samples[:3]}) == 1  # one publisher GID


@pytest.mark.parametrize("transport,distro", [("bridge", "humble"), ("rmw_zenoh", "jazzy")])
def test_joint_states_are_mapped_to_the_profile_order(transport, distro) -> None:
    clock = FakeClock(123.0)
    with fake_tiago(transport=transport, ros_distro=distro, initial=INITIAL) as fake, \
            connected(fake, clock=clock) as drv:
        # The fake publishes extra joints, in an order unlike the profile's.
        assert set(EXTRA_JOINTS) <= set(fake.joint_order)
        arms = [n for n in fake.joint_order if n.startswith("arm_")]
        assert arms != list(LIMITS.names) and sorted(arms) == sorted(LIMITS.names)
        st = drv.read_state()
        np.testing.assert_allclose(st.q, [INITIAL[n] for n in LIMITS.names], atol=1e-12)
        assert st.t_s == 123.0 and st.fault == "" and st.dq is not None
        clock.advance(1.0)
        st2 = next_state(drv)
        assert st2.seq > st.seq and st2.t_s == 124.0
        t0 = time.perf_counter()
        for _ in range(200):
            drv.read_state()
        assert time.perf_counter() - t0 < 0.1  # never blocks
        assert drv.state_counts["rejected"] == 0


def test_incomplete_and_foreign_joint_states_are_rejected_or_ignored() -> None:
    codec = Codec()
    incomplete = codec.joint_state([n for n in LIMITS.names if n != "arm_left_3_joint"],
                                   np.zeros(13))
    foreign = codec.joint_state(["hand_right_thumb_joint"], np.zeros(1))
    stop = threading.Event()
    with fake_tiago() as fake:
        fake.pause_states()
        with raw_session(fake) as raw:
            def flood() -> None:
                while not stop.is_set():
                    raw.put("joint_states", incomplete)
                    raw.put("joint_states", foreign)
                    time.sleep(0.01)

            th = threading.Thread(target=flood)
            th.start()
            drv = TiagoRos2Driver(config(fake, state_timeout_s=0.4), limits=LIMITS)
            try:
                t0 = time.monotonic()
                with pytest.raises(DriverError, match=r"none had every joint of the robot: "
                                                      r"joint_states lacks arm_left_3_joint"):
                    drv.connect()
                assert time.monotonic() - t0 < 2.0
            finally:
                stop.set()
                th.join()
        assert drv.state_counts["rejected"] > 0 and drv.state_counts["ignored"] > 0
        assert drv.state_counts["accepted"] == 0
        assert not drv.is_connected
        assert all(len(v) == 0 for v in fake.received.values())


# ------------------------------------------------------------------------ commanding
def test_single_arm_config_commands_only_that_arm() -> None:
    with fake_tiago(initial=INITIAL) as fake, connected(fake, arms=("right",)) as drv:
        st = drv.read_state()
        assert st.q.shape == (14,)  # the held arm is still reported
        q = st.q.copy()
        q[LEFT] += 0.3  # the held arm's values are not sent
        q[RIGHT[0]] += 0.01
        applied = drv.send_command(command(q))
        assert not applied.refused
        np.testing.assert_array_equal(applied.q[LEFT], st.q[LEFT])
        np.testing.assert_array_equal(applied.dq[LEFT], 0.0)
        np.testing.assert_array_equal(applied.q[RIGHT], q[RIGHT])
        assert wait_until(lambda: len(fake.commands("arm_right_controller")) == 1, 1.0)
        time.sleep(0.1)
        assert fake.commands("arm_left_controller") == []
        got = fake.commands("arm_right_controller")[0]
        assert got.joint_names == tuple(RIGHT_NAMES)
        np.testing.assert_array_equal(got.points[0].positions, q[RIGHT])
        pos = fake.positions()
        assert [pos[n] for n in LEFT_NAMES] == [INITIAL[n] for n in LEFT_NAMES]
        assert fake.errors == []


def test_nothing_is_sent_before_the_first_state() -> None:
    with fake_tiago() as fake:
        fake.pause_states()
        time.sleep(0.05)
        drv = TiagoRos2Driver(config(fake, state_timeout_s=0.3), limits=LIMITS)
        t0 = time.monotonic()
        with pytest.raises(DriverError, match=r"no sensor_msgs/msg/JointState arrived on "
                                              r"'joint_states' within 0\.3 s"):
            drv.connect()
        assert time.monotonic() - t0 < 2.0
        assert not drv.is_connected
        with pytest.raises(DriverNotConnected):
            drv.read_state()
        with pytest.raises(DriverNotConnected):
            drv.send_command(command(np.zeros(14)))
        assert all(len(v) == 0 for v in fake.received.values())


def test_the_first_command_must_equal_the_measured_state() -> None:
    with fake_tiago(initial=INITIAL) as fake, connected(fake) as drv:
        st = drv.read_state()
        far = st.q.copy()
        far[RIGHT[1]] += 0.2
        applied = drv.send_command(command(far))
        assert "arm_right_2_joint" in applied.refused and "start_tolerance_rad" in applied.refused
        np.testing.assert_array_equal(applied.q, st.q)
        assert drv.read_state().fault == applied.refused  # reported until cleared
        assert "clear_fault first" in drv.send_command(command(st.q)).refused
        drv.clear_fault()
        nan = st.q.copy()
        nan[0] = np.nan
        assert "non-finite" in drv.send_command(command(nan)).refused
        time.sleep(0.1)
        assert all(len(v) == 0 for v in fake.received.values())
        drv.clear_fault()
        st = drv.read_state()
        assert st.fault == ""
        assert not drv.send_command(command(st.q)).refused
        step = st.q.copy()
        step[RIGHT[1]] += 0.1  # later commands are not held to the start tolerance
        assert not drv.send_command(command(step)).refused
        assert wait_until(lambda: len(fake.commands("arm_right_controller")) == 2, 1.0)
        first = fake.commands("arm_right_controller")[0]
        np.testing.assert_array_equal(first.points[0].positions, st.q[RIGHT])
        assert fake.errors == []


def test_driver_host_holds_and_goes_disconnected_when_joint_states_stop() -> None:
    clock = FakeClock(10.0)
    statuses: list[HostStatus] = []
    applied: list[AppliedCommand] = []
    with fake_tiago(initial=INITIAL, rate_hz=100.0) as fake, \
            connected(fake, clock=clock) as drv:
        host = DriverHost(drv, LIMITS, HostConfig(rate_hz=100.0, state_timeout_s=0.05,
                                                  command_timeout_s=5.0),
                          clock=clock, on_applied=applied.append,
                          on_status=lambda s, d: statuses.append(s))

        def fresh_tick() -> None:
            next_state(drv)
            host.step()
            clock.advance(0.01)

        q0 = drv.read_state().q
        target = q0.copy()
        target[RIGHT[0]] += 0.05
        host.set_target(JointTarget(q=target, seq=1))
        for _ in range(60):
            fresh_tick()
        assert host.status is HostStatus.OK
        sent = fake.commands("arm_right_controller")
        np.testing.assert_allclose(sent[0].points[0].positions, applied[0].q[RIGHT])
        np.testing.assert_allclose(applied[0].q, q0, atol=1e-3)  # engaged at the measured q
        assert abs(applied[-1].q[RIGHT[0]] - target[RIGHT[0]]) < 1e-3
        fake.pause_states()
        time.sleep(0.05)
        n_before = len(applied)
        for _ in range(10):
            host.step()
            clock.advance(0.01)
        assert host.status is HostStatus.DISCONNECTED
        assert HostStatus.DISCONNECTED in statuses
        held = np.array([a.q for a in applied[n_before:]])
        assert np.ptp(held, axis=0).max() < 1e-9  # braked to a hold: constant commands
        fake.resume_states()
        fresh_tick()
        assert host.status is not HostStatus.DISCONNECTED
        assert fake.errors == []


# ------------------------------------------------------------------------ failures
@pytest.mark.parametrize("transport,hint", [("bridge", "zenoh-bridge-ros2dds"),
                                            ("rmw_zenoh", "rmw_zenohd")])
def test_an_unreachable_endpoint_fails_within_the_connect_timeout(transport, hint) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = TiagoRos2Config(connect=(ep,), transport=transport, connect_timeout_s=0.8)
    drv = TiagoRos2Driver(cfg, limits=LIMITS)
    t0 = time.monotonic()
    with pytest.raises(DriverError, match=rf"cannot reach {re.escape(ep)} within 0\.8 s: is "
                                          rf".*{hint}.* running on the robot"):
        drv.connect()
    assert time.monotonic() - t0 < 3.0
    assert not drv.is_connected


def test_a_controller_that_is_not_running_fails_connect_naming_it() -> None:
    with fake_tiago(controllers=("left",)) as fake:
        drv = TiagoRos2Driver(config(fake, controller_timeout_s=0.5), limits=LIMITS)
        t0 = time.monotonic()
        with pytest.raises(DriverError, match=r"arm_right_controller not running: nothing "
                                              r"subscribes to 'arm_right_controller/"
                                              r"joint_trajectory' within 0\.5 s"):
            drv.connect()
        assert time.monotonic() - t0 < 2.0
        time.sleep(0.05)
        assert all(len(v) == 0 for v in fake.received.values())
        # Commanding only the running arm works.
        with connected(fake, arms=("left",)) as drv2:
            assert not drv2.send_command(command(drv2.read_state().q)).refused


def test_a_controller_that_stops_while_running_makes_send_fail() -> None:
    with fake_tiago() as fake, connected(fake) as drv:
        q = drv.read_state().q
        assert not drv.send_command(command(q)).refused
        fake.stop_controller("right")
        assert wait_until(lambda: not drv._pubs["right"].matched, 2.0)
        with pytest.raises(DriverError, match="arm_right_controller stopped: nothing subscribes"):
            drv.send_command(command(q))


# ------------------------------------------------------------------------ gripper
@pytest.mark.parametrize("gripper,names,open_final,close_final,points", [
    ("pal_gripper", ("gripper_right_right_finger_joint", "gripper_right_left_finger_joint"),
     (0.044, 0.044), (0.0, 0.0), 1),
    ("hey5", ("hand_right_thumb_joint", "hand_right_index_joint", "hand_right_mrl_joint"),
     (0.0, 0.0, 0.0), (6.2, 6.8, 9.2), 2),
])
def test_set_gripper_commands_the_commanded_arms_end_effector(gripper, names, open_final,
                                                              close_final, points) -> None:
    with fake_tiago(gripper=gripper, lag_s=0.0) as fake, \
            connected(fake, gripper=gripper, arms=("right",)) as drv:
        ctrl = {"pal_gripper": "gripper", "hey5": "hand"}[gripper]
        drv.set_gripper(False)
        drv.set_gripper(True)
        assert wait_until(lambda: len(fake.commands(f"{ctrl}_right_controller")) == 2, 1.0)
        got = fake.commands(f"{ctrl}_right_controller")
        assert fake.commands(f"{ctrl}_left_controller") == []
        assert [g.joint_names for g in got] == [names, names]
        assert len(got[0].points) == points
        np.testing.assert_allclose(got[0].points[-1].positions, close_final)
        np.testing.assert_allclose(got[1].points[-1].positions, open_final)
        assert got[0].stamp_ns == 0
        last = got[1].points[-1].time_from_start_s
        assert wait_until(lambda: np.allclose([fake.positions()[n] for n in names], open_final),
                          last + 1.0)
        report = TiagoRos2Driver.probe(config(fake, gripper=gripper, arms=("right",)), LIMITS, 1.0)
        assert f"gripper: {gripper}\n  {ctrl}_right_controller: running" in report
        assert fake.errors == []


def test_set_gripper_errors() -> None:
    with fake_tiago() as fake:
        with connected(fake) as drv, pytest.raises(DriverError, match="no gripper configured"):
            drv.set_gripper(True)
        with connected(fake, gripper="pal_gripper") as drv:
            with pytest.raises(DriverError, match=r"gripper_left_controller, "
                                                  r"gripper_right_controller not running"):
                drv.set_gripper(True)
        assert all(len(v) == 0 for v in fake.received.values())


# ------------------------------------------------------------------------ probe
def test_probe_reports_positions_and_controllers_and_sends_nothing() -> None:
    with fake_tiago(initial=INITIAL) as fake:
        text = TiagoRos2Driver.probe(config(fake, arms=("right",)), LIMITS, timeout_s=2.0)
        assert "tiago_ros2 over bridge at " + fake.listen in text
        assert re.search(r"arm_left_3_joint\s+\+0\.3000 rad", text)
        assert re.search(r"arm_right_7_joint\s+\+0\.3700 rad", text)
        assert "arm_right_controller: running (subscribes to 'arm_right_controller/" \
               "joint_trajectory'), commanded" in text
        assert "arm_left_controller: running" in text and "not commanded" in text
        assert "gripper: none" in text
        time.sleep(0.05)
        assert all(len(v) == 0 for v in fake.received.values())
    with pytest.raises(DriverError, match="cannot reach"):
        TiagoRos2Driver.probe(TiagoRos2Config(connect=(f"tcp/127.0.0.1:{free_port()}",)),
                              LIMITS, timeout_s=0.5)
    with pytest.raises(ConfigError, match="positive number"):
        TiagoRos2Driver.probe(TiagoRos2Config(connect=("tcp/127.0.0.1:1",)), LIMITS, 0)


# ------------------------------------------------------------------------ the fake itself
def test_fake_stops_following_after_its_cmd_timeout() -> None:
    with fake_tiago(initial=INITIAL, cmd_timeout_s=0.2, lag_s=0.5) as fake, \
            connected(fake) as drv:
        q = drv.read_state().q.copy()
        assert not drv.send_command(command(q)).refused
        q[RIGHT[0]] += 0.1
        drv.send_command(command(q))  # a far point, approached slowly (lag 0.5 s)
        name = "arm_right_1_joint"
        assert wait_until(lambda: fake.timeouts["arm_right_controller"] == 1, 1.5)
        p1 = fake.positions()[name]
        assert INITIAL[name] < p1 < q[RIGHT[0]] - 0.01  # followed, then stopped short
        time.sleep(0.1)
        assert fake.positions()[name] == p1  # holds


def test_fake_drops_wrong_joint_order_and_missing_attachment() -> None:
    codec = Codec("jazzy")
    wrong = codec.joint_trajectory(list(reversed(RIGHT_NAMES)), [(0.05, np.zeros(7), None)])
    with fake_tiago(transport="rmw_zenoh", ros_distro="jazzy") as fake, raw_session(fake) as raw:
        key = fake.topics.arm_commands["right"]
        raw.put(key, wrong, attachment=Attachment(1, time.time_ns(), bytes(16)).encode())
        raw.put(key, wrong)
        assert wait_until(lambda: len(fake.errors) == 2, 1.0)
        assert "not the controller's joints in its order" in fake.errors[0]
        assert "without attachment" in fake.errors[1]
        assert fake.commands("arm_right_controller") == []


def test_fake_runs_as_a_process_with_signals() -> None:
    port = free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "xcontrol.drivers.tiago_ros2.fake", "--listen",
         f"tcp/127.0.0.1:{port}", "--transport", "bridge", "--rate", "50", "--log-level",
         "WARNING"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        cfg = TiagoRos2Config(connect=(f"tcp/127.0.0.1:{port}",), connect_timeout_s=0.5,
                              state_timeout_s=1.0)
        text = ""
        deadline = time.monotonic() + 15.0
        while not text:
            try:
                text = TiagoRos2Driver.probe(cfg, LIMITS, timeout_s=1.0)
            except DriverError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
        assert "arm_left_controller: running" in text
        proc.send_signal(signal.SIGUSR1)  # pause joint_states
        time.sleep(0.2)
        with pytest.raises(DriverError, match="no sensor_msgs/msg/JointState arrived"):
            TiagoRos2Driver.probe(cfg, LIMITS, timeout_s=0.4)
        proc.send_signal(signal.SIGUSR2)
        assert "arm_right_controller: running" in TiagoRos2Driver.probe(cfg, LIMITS, 1.0)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=5.0)
        assert proc.returncode == 0, out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ------------------------------------------------------------------------ config, registry
def test_importing_the_package_registers_the_driver_type() -> None:
    assert driver_class("tiago_ros2") is TiagoRos2Driver
    drv = make_driver({"type": "tiago_ros2", "connect": ["tcp/10.68.0.1:7447"],
                       "arms": ["right"], "gripper": "hey5"}, limits=LIMITS)
    assert isinstance(drv, TiagoRos2Driver) and drv.config.arms == ("right",)
    assert not drv.is_connected


def test_limits_without_the_commanded_arm_are_rejected() -> None:
    left_only = LIMITS.subset(LEFT_NAMES)
    TiagoRos2Driver(TiagoRos2Config(connect=("tcp/10.68.0.1:7447",), arms=("left",)),
                    limits=left_only)
    with pytest.raises(ConfigError, match=r"tiago_ros2\.arms: the right arm's joints "
                                          r"arm_right_1_joint, .* are not joints of the robot"):
        TiagoRos2Driver(TiagoRos2Config(connect=("tcp/10.68.0.1:7447",)), limits=left_only)


@pytest.mark.parametrize("override,message", [
    ({"gripper": "robotiq"}, r"tiago_ros2\.gripper: 'robotiq' is not one of none, pal_gripper, "
                             r"hey5"),
    ({"gripper_controller": "my_gripper"}, r"tiago_ros2\.gripper_controller: .* '\{side\}'"),
    ({"zenoh_mode": "router"}, r"tiago_ros2\.zenoh_mode: 'router' is not one of client, peer"),
    ({"connect_timeout_s": 3000}, r"tiago_ros2\.connect_timeout_s: must be in \(0, 30\.0\] "
                                  r"\[s\], got 3000.*looks like ms"),
    ({"state_timeout_s": 0.0}, r"tiago_ros2\.state_timeout_s: must be in \(0, 30\.0\]"),
    ({"controller_timeout_s": -1.0}, r"tiago_ros2\.controller_timeout_s: must be in"),
    ({"start_tolerance_rad": 3.0}, r"tiago_ros2\.start_tolerance_rad: must be in \(0, 0\.5\] "
                                   r"\[rad\], got 3\.0 \(it looks like degrees"),
    ({"send_velocities": "yes"}, r"driver\.send_velocities: expected true or false"),
])
def test_config_rejects_bad_new_fields_naming_the_key(override, message) -> None:
    with pytest.raises(ConfigError, match=message):
        TiagoRos2Config.from_dict({"connect": ["tcp/10.68.0.1:7447"], **override})


def test_config_defaults() -> None:
    cfg = TiagoRos2Config.from_dict({"connect": ["tcp/10.68.0.1:7447"]})
    assert (cfg.transport, cfg.zenoh_mode, cfg.gripper, cfg.send_velocities) == (
        "bridge", "client", "none", False)
    assert cfg.robot_cmd_timeout_s > 0.6  # above PAL's goal_time, or the JTC ignores it
