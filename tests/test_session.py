"""Session config validation and real Zenoh sessions on 127.0.0.1 (multicast off)."""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import yaml
import zenoh

from xcontrol.bus import qos
from xcontrol.bus.keys import Keys
from xcontrol.bus.messages import EStop, HumanPose, JointTarget, RobotState, RobotStatus, encode
from xcontrol.bus.qos import LivelinessWatcher, declare_liveliness
from xcontrol.bus.session import (
    DEFAULT_LISTEN,
    ROBOT_TOPIC_TYPES,
    BusConfig,
    Endpoint,
    LatestValue,
    Publisher,
    Subscriber,
    open_session,
    parse_endpoint,
    publisher_for,
)
from xcontrol.errors import BusError, ConfigError
from xcontrol.testing import free_port, loopback_config, loopback_sessions, wait_until

KEYS = Keys()

# -- configuration ---------------------------------------------------------------------------


def test_default_is_loopback_only_without_multicast() -> None:
    cfg = BusConfig()
    assert cfg.mode == "peer"
    assert cfg.listen == (DEFAULT_LISTEN,) == ("tcp/127.0.0.1:7450",)
    assert cfg.connect == ()
    assert cfg.multicast_scouting is False
    assert all(parse_endpoint(e).is_loopback for e in cfg.listen)
    z = cfg.to_zenoh()
    assert json.loads(z.get_json("scouting/multicast/enabled")) is False
    assert json.loads(z.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7450"]
    assert json.loads(z.get_json("mode")) == "peer"


def test_empty_yaml_section_gives_the_defaults() -> None:
    assert BusConfig.from_mapping(None) == BusConfig()
    assert BusConfig.from_mapping({}) == BusConfig()


def test_full_mapping() -> None:
    cfg = BusConfig.from_mapping({
        "mode": "peer", "listen": ["tcp/0.0.0.0:7460"], "connect": ["tcp/192.168.1.20:7447"],
        "namespace": "lab/xc", "multicast_scouting": False, "gossip": False})
    assert cfg.listen == ("tcp/0.0.0.0:7460",)
    assert cfg.connect == ("tcp/192.168.1.20:7447",)
    assert cfg.keys == Keys("lab/xc")
    z = cfg.to_zenoh()
    assert json.loads(z.get_json("connect/endpoints")) == ["tcp/192.168.1.20:7447"]
    assert json.loads(z.get_json("scouting/gossip/enabled")) is False


def test_yaml_section() -> None:
    text = """
    bus:
      mode: peer
      listen: [tcp/127.0.0.1:7461]
      connect: ["tcp/[::1]:7462"]
      namespace: lab2
      multicast_scouting: false
    """
    cfg = BusConfig.from_mapping(yaml.safe_load(text)["bus"], source="x.yaml")
    assert (cfg.listen, cfg.connect, cfg.namespace, cfg.gossip) == (
        ("tcp/127.0.0.1:7461",), ("tcp/[::1]:7462",), "lab2", True)


def test_client_mode_listens_nowhere_by_default() -> None:
    cfg = BusConfig.from_mapping({"mode": "client", "connect": ["tcp/10.0.0.2:7447"]})
    assert cfg.listen == ()


@pytest.mark.parametrize("data, match", [
    ({"mdoe": "peer"}, "bus: unknown key(s) 'mdoe'; valid keys: mode, listen, connect"),
    ({"mode": "router"}, "bus.mode: 'router' is not a mode; valid: peer, client"),
    ({"listen": "tcp/127.0.0.1:7450"}, "bus.listen: expected a list of endpoints, got str"),
    ({"listen": ["tcp/127.0.0.1"]}, "bus.listen[0]: 'tcp/127.0.0.1' is not an endpoint"),
    ({"listen": ["tcp/127.0.0.1:7450", "http/1.2.3.4:80"]}, "bus.listen[1]: 'http/1.2.3.4:80'"),
    ({"listen": ["tcp/300.0.0.1:7450"]}, "invalid IPv4 address '300.0.0.1'"),
    ({"listen": ["tcp/127.0.0.1:70000"]}, "port 70000, valid ports are 0..65535"),
    ({"listen": ["tcp/[::g]:7450"]}, "bus.listen[0]: 'tcp/[::g]:7450' is not an endpoint"),
    ({"listen": ["tcp/[1.2.3.4]:7450"]}, "brackets are for IPv6"),
    ({"listen": ["tcp/-bad-.host:7450"]}, "invalid host name '-bad-.host'"),
    ({"listen": [7450]}, "bus.listen[0]: expected an endpoint string"),
    ({"connect": ["tcp/10.0.0.1:0"]}, "bus.connect[0]: 'tcp/10.0.0.1:0' has port 0"),
    ({"connect": ["tcp/0.0.0.0:7447"]}, "bus.connect[0]: 'tcp/0.0.0.0:7447' is a wildcard"),
    ({"mode": "client"}, "bus.connect: client mode needs at least one endpoint"),
    ({"mode": "client", "connect": ["tcp/10.0.0.1:7447"], "listen": ["tcp/127.0.0.1:1"]},
     "given in client mode"),
    ({"listen": [], "connect": []}, "this session could reach no other node"),
    ({"multicast_scouting": "no"}, "bus.multicast_scouting: expected true or false, got 'no'"),
    ({"gossip": 1}, "bus.gossip: expected true or false, got 1"),
    ({"namespace": "x/*"}, "bus.namespace: namespace 'x/*' is invalid"),
    ([1, 2], "bus: expected a mapping"),
])
def test_invalid_config_names_the_key(data: object, match: str) -> None:
    with pytest.raises(ConfigError) as info:
        BusConfig.from_mapping(data, source="configs/demo.yaml")  # type: ignore[arg-type]
    assert str(info.value).startswith("configs/demo.yaml: ")
    assert match in str(info.value)


@pytest.mark.parametrize("text, expected", [
    ("tcp/127.0.0.1:7450", Endpoint("tcp", "127.0.0.1", 7450)),
    ("udp/10.1.2.3:0", Endpoint("udp", "10.1.2.3", 0)),
    ("tcp/[::1]:7447", Endpoint("tcp", "::1", 7447)),
    ("tls/robot.local:7447", Endpoint("tls", "robot.local", 7447)),
    ("quic/localhost:1", Endpoint("quic", "localhost", 1)),
    ("unixsock-stream/tmp/xc.sock", Endpoint("unixsock-stream", "tmp/xc.sock", None)),
])
def test_endpoints_parse(text: str, expected: Endpoint) -> None:
    assert parse_endpoint(text) == expected
    assert str(expected) == text


def test_endpoint_exposure() -> None:
    assert parse_endpoint("tcp/127.0.0.5:1").is_loopback
    assert parse_endpoint("tcp/[::1]:1").is_loopback
    assert parse_endpoint("tcp/localhost:1").is_loopback
    assert not parse_endpoint("tcp/0.0.0.0:1").is_loopback
    assert parse_endpoint("tcp/0.0.0.0:1").is_wildcard
    assert parse_endpoint("tcp/[::]:1").is_wildcard
    assert not parse_endpoint("tcp/192.168.1.2:1").is_loopback
    assert not parse_endpoint("tcp/robot.local:1").is_loopback


def test_joining_connects_to_the_listen_endpoints() -> None:
    hub = BusConfig(listen=("tcp/0.0.0.0:7460", "tcp/127.0.0.1:0"),
                    connect=("tcp/10.0.0.9:7447",), namespace="ns")
    node = hub.joining()
    assert node.connect == ("tcp/127.0.0.1:7460", "tcp/10.0.0.9:7447")
    assert node.listen == ("tcp/127.0.0.1:0",)
    assert node.namespace == "ns"
    with pytest.raises(ConfigError, match="no listen endpoint with a fixed port"):
        BusConfig(listen=("tcp/127.0.0.1:0",)).joining()


def test_loopback_config_helper() -> None:
    port = free_port()
    hub, node = loopback_config(port), loopback_config(port, listen=False)
    assert hub.listen == (f"tcp/127.0.0.1:{port}",)
    assert node.connect == (f"tcp/127.0.0.1:{port}",)
    assert not hub.multicast_scouting and not node.multicast_scouting


def test_port_in_use_is_a_bus_error() -> None:
    cfg = loopback_config(free_port())
    with open_session(cfg):
        with pytest.raises(BusError, match=r"cannot open Zenoh session .*listen \['tcp/127"):
            open_session(cfg)


# -- real sessions ---------------------------------------------------------------------------


@pytest.fixture
def pair() -> Iterator[list[zenoh.Session]]:
    with loopback_sessions(2) as sessions:
        yield sessions


def _target(i: float = 0.0) -> JointTarget:
    return JointTarget(robot="tiago_dual", positions=np.arange(14) * 0.1 + i,
                       velocities=np.full(14, -0.5), names_hash=0xABCDEF)


def test_exact_values_arrive(pair: list[zenoh.Session]) -> None:
    a, b = pair
    key = KEYS.target("tiago_dual")
    with LatestValue(b, key, JointTarget, clock_ns=lambda: 777) as lv, \
            Publisher(a, key, JointTarget, sender="retarget", qos=qos.TARGET,
                      clock_ns=lambda: 123_456_789) as pub:
        assert lv.try_get() is None
        assert pub.wait_matched(1.0)
        assert pub.put(_target()) == 0
        msg = lv.wait(1.0)
        assert msg is not None
        assert msg == dataclasses.replace(_target(), t_ns=123_456_789, seq=0, sender="retarget")
        assert msg.positions.tolist() == (np.arange(14) * 0.1).tolist()
        assert lv.received_ns == 777
        assert lv.try_get() is None
        assert lv.peek() == msg
        assert (lv.received, lv.dropped, lv.decode_stats.total) == (1, 0, 0)
        assert pub.next_seq == 1


def test_latest_value_keeps_only_the_newest_under_a_burst(pair: list[zenoh.Session]) -> None:
    a, b = pair
    key = KEYS.target("kinova_gen3")
    # A blocking publisher, so that every message of the burst reaches the receiver: this
    # tests the receiver's ring of one, not the publisher's congestion control.
    blocking = dataclasses.replace(qos.TARGET, congestion_control=zenoh.CongestionControl.BLOCK)
    with LatestValue(b, key, JointTarget) as lv, \
            Publisher(a, key, JointTarget, sender="retarget", qos=blocking) as pub:
        assert pub.wait_matched(1.0)
        n = 200
        for i in range(n):
            pub.put(_target(float(i)))
        assert wait_until(lambda: lv.received == n, 1.5)
        msg = lv.try_get()
        assert msg is not None and msg.seq == n - 1
        assert msg.positions[0] == pytest.approx(n - 1)
        assert lv.try_get() is None
        assert lv.dropped == n - 1


def test_concurrent_reader_sees_increasing_seqs_and_consistent_counts(
        pair: list[zenoh.Session]) -> None:
    a, b = pair
    key = KEYS.state("g1")
    taken: list[int] = []
    done = threading.Event()
    blocking = dataclasses.replace(qos.STATE, congestion_control=zenoh.CongestionControl.BLOCK)
    with LatestValue(b, key, JointTarget) as lv, \
            Publisher(a, key, JointTarget, sender="driver", qos=blocking) as pub:
        assert pub.wait_matched(1.0)

        def reader() -> None:
            while not done.is_set():
                m = lv.try_get()
                if m is not None:
                    taken.append(m.seq)
                time.sleep(0.0001)

        t = threading.Thread(target=reader)
        t.start()
        try:
            for i in range(300):
                pub.put(_target(float(i)))
            assert wait_until(lambda: lv.received == 300, 1.5)
        finally:
            done.set()
            t.join(2.0)
        last = lv.try_get()
        if last is not None:
            taken.append(last.seq)
        assert taken == sorted(set(taken))
        assert taken[-1] == 299
        assert len(taken) + lv.dropped == lv.received == 300


def test_bad_payloads_are_counted_and_keep_the_value(pair: list[zenoh.Session]) -> None:
    a, b = pair
    key = KEYS.target("r1")
    with LatestValue(b, key, JointTarget) as lv:
        with Publisher(a, key, JointTarget, sender="retarget", qos=qos.TARGET) as pub:
            assert pub.wait_matched(1.0)
            pub.put(_target(1.0))
        assert lv.wait(1.0) is not None
        a.put(key, b"garbage that is no message")
        a.put(key, encode(EStop(engage=True)))
        a.put(key, encode(_target(2.0))[:-3])
        assert wait_until(lambda: lv.decode_stats.total == 3, 1.0)
        assert lv.decode_stats.as_dict() == {"bad_magic": 1, "wrong_type": 1, "truncated": 1}
        assert lv.try_get() is None
        assert lv.peek().positions[0] == pytest.approx(1.0)
        assert lv.received == 1


def test_wait_times_out_without_messages(pair: list[zenoh.Session]) -> None:
    _, b = pair
    with LatestValue(b, KEYS.human_pose("cam0"), HumanPose) as lv:
        assert lv.wait(0.02) is None


def test_estop_publisher_settings_and_delivery(pair: list[zenoh.Session]) -> None:
    a, b = pair
    assert (qos.ESTOP.congestion_control, qos.ESTOP.priority, qos.ESTOP.express,
            qos.ESTOP.reliability) == (zenoh.CongestionControl.BLOCK, zenoh.Priority.REAL_TIME,
                                       True, zenoh.Reliability.RELIABLE)
    assert not qos.ESTOP.latest_value
    got: list[EStop] = []
    arrived = threading.Event()

    def on_estop(m: EStop) -> None:
        got.append(m)
        arrived.set()

    with Subscriber(b, KEYS.estop(), EStop, on_estop) as sub, \
            Publisher(a, KEYS.estop(), EStop, sender="cli", qos=qos.ESTOP) as pub:
        zp = pub._pub
        assert zp.congestion_control == zenoh.CongestionControl.BLOCK
        assert zp.priority == zenoh.Priority.REAL_TIME
        assert pub.wait_matched(1.0)
        pub.put(EStop(engage=True, reason="operator"))
        pub.put(EStop(engage=False, reason="clear"))
        assert wait_until(lambda: len(got) == 2, 1.0)
        assert [(m.engage, m.reason, m.seq, m.sender) for m in got] == [
            (True, "operator", 0, "cli"), (False, "clear", 1, "cli")]
        assert sub.decode_stats.total == 0


def test_control_presets_drop_and_events_block() -> None:
    for preset in (qos.TARGET, qos.STATE, qos.POSE, qos.STATUS, qos.STATS):
        assert preset.congestion_control == zenoh.CongestionControl.DROP
        assert preset.latest_value
    assert qos.TARGET.priority == zenoh.Priority.INTERACTIVE_HIGH
    assert qos.STATE.priority == zenoh.Priority.DATA_HIGH
    assert qos.COMMAND.congestion_control == zenoh.CongestionControl.BLOCK
    assert set(qos.PRESETS) == {"target", "state", "pose", "status", "command", "estop", "stats"}


def test_subscriber_callback_errors_are_counted(pair: list[zenoh.Session]) -> None:
    a, b = pair

    def broken(m: EStop) -> None:
        raise RuntimeError("boom")

    with Subscriber(b, KEYS.estop(), EStop, broken) as sub, \
            Publisher(a, KEYS.estop(), EStop, sender="cli", qos=qos.ESTOP) as pub:
        assert pub.wait_matched(1.0)
        pub.put(EStop(engage=True))
        assert wait_until(lambda: sub.callback_errors == 1, 1.0)


def test_publisher_for_robot_topics(pair: list[zenoh.Session]) -> None:
    a, b = pair
    with publisher_for(a, KEYS, "kinova_gen3", "status", sender="driver") as pub, \
            LatestValue(b, KEYS.all_robots("status"), RobotStatus) as lv:
        assert pub.key == "xcontrol/robot/kinova_gen3/status"
        assert pub.msg_type is RobotStatus and pub.qos is qos.STATUS
        assert pub.wait_matched(1.0)
        pub.put(RobotStatus(robot="kinova_gen3", state=RobotState.HOLD, holds=2))
        msg = lv.wait(1.0)
        assert msg is not None and (msg.state, msg.holds) == (RobotState.HOLD, 2)
        with pytest.raises(BusError, match="sends RobotStatus, got JointTarget"):
            pub.put(_target())
    with pytest.raises(BusError, match="unknown robot topic 'cmd'"):
        publisher_for(a, KEYS, "r", "cmd", sender="x")
    assert set(ROBOT_TOPIC_TYPES) == {"state", "target", "applied", "status", "goal",
                                      "goal_result", "gripper", "estop"}


def test_publisher_rejects_an_invalid_sender(pair: list[zenoh.Session]) -> None:
    a, _ = pair
    with pytest.raises(BusError, match="sender node name 'my node' is invalid"):
        Publisher(a, KEYS.estop(), EStop, sender="my node", qos=qos.ESTOP)


def test_liveliness_token_seen_and_lost_on_close() -> None:
    port = free_port()
    changes: list[tuple[str, bool]] = []
    with open_session(loopback_config(port)) as watcher_session:
        with LivelinessWatcher(watcher_session, KEYS,
                               on_change=lambda n, alive: changes.append((n, alive))) as watch:
            node = open_session(loopback_config(port, listen=False))
            try:
                _token = declare_liveliness(node, KEYS, "driver-tiago")
                assert watch.wait_until(lambda alive: "driver-tiago" in alive, 1.0)
                assert watch.losses("driver-tiago") == 0
            finally:
                node.close()
            assert watch.wait_until(lambda alive: "driver-tiago" not in alive, 1.0)
            assert watch.losses("driver-tiago") == 1
            assert changes == [("driver-tiago", True), ("driver-tiago", False)]


def test_liveliness_history_and_undeclare(pair: list[zenoh.Session]) -> None:
    a, b = pair
    token = declare_liveliness(a, KEYS, "capture")
    with LivelinessWatcher(b, KEYS) as watch:
        assert watch.wait_until(lambda alive: alive == {"capture"}, 1.0)
        token.undeclare()
        assert watch.wait_until(lambda alive: not alive, 1.0)
    with pytest.raises(BusError, match="node name 'bad/name' is invalid"):
        declare_liveliness(a, KEYS, "bad/name")


def test_three_sessions_mesh_through_gossip() -> None:
    with loopback_sessions(3) as (_hub, x, y):
        key = KEYS.human_pose("cam0")
        pose = HumanPose(source="cam0", keypoints=np.ones((14, 3)), confidence=np.ones(14))
        with LatestValue(y, key, HumanPose) as lv, \
                Publisher(x, key, HumanPose, sender="capture", qos=qos.POSE) as pub:
            assert pub.wait_matched(1.0)
            pub.put(pose)
            msg = lv.wait(1.0)
            assert msg is not None and msg.keypoints.tolist() == pose.keypoints.tolist()
