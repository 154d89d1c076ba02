"""Key expressions: the layout, name validation and parsing."""

from __future__ import annotations

import pytest
import zenoh

from xcontrol.bus.keys import ROBOT_TOPICS, KeyInfo, Keys, validate_name, validate_namespace
from xcontrol.errors import BusError


def test_default_layout() -> None:
    k = Keys()
    assert k.namespace == "xcontrol"
    assert k.target("tiago_dual") == "xcontrol/robot/tiago_dual/target"
    assert k.state("kinova_gen3") == "xcontrol/robot/kinova_gen3/state"
    assert k.applied("g1") == "xcontrol/robot/g1/applied"
    assert k.status("g1") == "xcontrol/robot/g1/status"
    assert k.goal("g1") == "xcontrol/robot/g1/goal"
    assert k.goal_result("g1") == "xcontrol/robot/g1/goal_result"
    assert k.gripper("g1") == "xcontrol/robot/g1/gripper"
    assert k.estop() == "xcontrol/estop"
    assert k.estop("g1") == "xcontrol/robot/g1/estop"
    assert k.estop_keys("g1") == ("xcontrol/estop", "xcontrol/robot/g1/estop")
    assert k.human_pose("cam0") == "xcontrol/human/cam0/pose"
    assert k.latent("cam0") == "xcontrol/latent/cam0"
    assert k.node_stats("retarget") == "xcontrol/node/retarget/stats"
    assert k.liveliness("driver-g1") == "xcontrol/alive/driver-g1"


def test_namespace_prefixes_every_key() -> None:
    k = Keys("lab2/xc")
    keys = [k.robot("r", t) for t in ROBOT_TOPICS] + [
        k.estop(), k.human_pose("s"), k.latent("s"), k.node_stats("n"), k.liveliness("n"),
        k.all_robots("status"), k.all_human_poses(), k.all_node_stats(), k.all_liveliness()]
    assert all(key.startswith("lab2/xc/") for key in keys)
    assert len(set(keys)) == len(keys)


@pytest.mark.parametrize("topic", ROBOT_TOPICS)
def test_wildcards_match_concrete_keys_of_their_topic_only(topic: str) -> None:
    k = Keys()
    wild = zenoh.KeyExpr(k.all_robots(topic))
    assert wild.intersects(zenoh.KeyExpr(k.robot("tiago_dual", topic)))
    for other in ROBOT_TOPICS:
        if other != topic:
            assert not wild.intersects(zenoh.KeyExpr(k.robot("tiago_dual", other)))


def test_other_wildcards_match() -> None:
    k = Keys()
    assert zenoh.KeyExpr(k.all_human_poses()).intersects(zenoh.KeyExpr(k.human_pose("cam1")))
    assert zenoh.KeyExpr(k.all_liveliness()).intersects(zenoh.KeyExpr(k.liveliness("driver")))
    assert zenoh.KeyExpr(k.all_node_stats()).intersects(zenoh.KeyExpr(k.node_stats("capture")))
    everything = zenoh.KeyExpr(k.everything())
    assert everything.intersects(zenoh.KeyExpr(k.estop()))
    assert not everything.intersects(zenoh.KeyExpr(Keys("other").estop()))


@pytest.mark.parametrize("bad, why", [
    ("a*b", "contains '*'"),
    ("a$b", "contains '$'"),
    ("a/b", "contains '/'"),
    ("a?b", "contains '?'"),
    ("a#b", "contains '#'"),
    ("tiago dual", "contains a space"),
    ("", "it is empty"),
    ("@robot", "starts with '@'"),
    ("_robot", "starts with '_'"),
    ("robotü", "contains 'ü'"),
    ("r" * 65, "has 65 characters"),
])
def test_invalid_names_are_rejected_naming_the_value(bad: str, why: str) -> None:
    with pytest.raises(BusError) as info:
        Keys().target(bad)
    msg = str(info.value)
    assert msg.startswith(f"robot name {bad!r} is invalid")
    assert why in msg
    assert "letters, digits" in msg


@pytest.mark.parametrize("method, what", [
    ("human_pose", "source name"), ("latent", "source name"),
    ("node_stats", "node name"), ("liveliness", "node name"), ("status", "robot name")])
def test_each_builder_validates_its_name(method: str, what: str) -> None:
    with pytest.raises(BusError, match=f"^{what} 'x y' is invalid"):
        getattr(Keys(), method)("x y")


def test_name_rules_accept_the_allowed_characters() -> None:
    for good in ("tiago_dual", "kinova-gen3", "g1", "robot.left", "R2", "a" * 64):
        assert validate_name(good) == good


def test_non_string_name() -> None:
    with pytest.raises(BusError, match="robot name must be a string, got int 3"):
        validate_name(3, "robot name")


@pytest.mark.parametrize("bad", ["", "/xcontrol", "xcontrol/", "a//b", "x*", "lab 2"])
def test_invalid_namespaces(bad: str) -> None:
    with pytest.raises(BusError, match="namespace"):
        Keys(bad)


def test_namespace_with_levels() -> None:
    assert validate_namespace("lab2/xcontrol") == "lab2/xcontrol"


def test_unknown_robot_topic_lists_topics() -> None:
    with pytest.raises(BusError, match="unknown robot topic 'cmd'; topics: state, target"):
        Keys().robot("g1", "cmd")
    with pytest.raises(BusError, match="unknown robot topic"):
        Keys().all_robots("cmd")


def test_parse_inverts_every_builder() -> None:
    k = Keys("lab/xc")
    cases = {k.robot("g1", t): KeyInfo(t, "g1") for t in ROBOT_TOPICS}
    cases.update({
        k.estop(): KeyInfo("estop", ""),
        k.human_pose("cam0"): KeyInfo("pose", "cam0"),
        k.latent("cam0"): KeyInfo("latent", "cam0"),
        k.node_stats("retarget"): KeyInfo("stats", "retarget"),
        k.liveliness("driver"): KeyInfo("alive", "driver"),
    })
    for key, info in cases.items():
        assert k.parse(key) == info


@pytest.mark.parametrize("key, why", [
    ("other/robot/g1/target", "outside namespace"),
    ("xcontrol/robot/g1/cmd", "does not follow"),
    ("xcontrol/robot/g1", "does not follow"),
    ("xcontrol/human/cam0/latent", "does not follow"),
    ("xcontrol/robot/g 1/target", "is invalid"),
    ("xcontrolx/estop", "outside namespace"),
])
def test_parse_rejects_foreign_keys(key: str, why: str) -> None:
    with pytest.raises(BusError, match=why):
        Keys().parse(key)


def test_keys_equality() -> None:
    assert Keys("a") == Keys("a")
    assert Keys("a") != Keys("b")
    assert len({Keys("a"), Keys("a")}) == 1
