"""Bus messages: round trips, the documented wire layout, validation and every rejection."""

from __future__ import annotations

import dataclasses
import struct
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from xcontrol.bus.messages import (
    DECODE_REASONS,
    HEADER_SIZE,
    LATENT_SHAPE,
    MAX_COUNTERS,
    MAX_JOINTS,
    MAX_PAYLOAD,
    MESSAGE_TYPES,
    AppliedCommand,
    DecodeStats,
    EStop,
    Goal,
    GoalResult,
    GripperCommand,
    HumanPose,
    JointState,
    JointTarget,
    LatentPose,
    Message,
    MessageDecodeError,
    MessageError,
    NodeStats,
    RobotState,
    RobotStatus,
    decode,
    encode,
    joint_names_hash,
)
from xcontrol.errors import BusError

_SETTINGS = settings(max_examples=40, deadline=None,
                     suppress_health_check=[HealthCheck.too_slow])

# -- strategies ------------------------------------------------------------------------------

names = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,24}", fullmatch=True)
texts = st.text(st.characters(exclude_categories=("Cs",)), max_size=40)
f64 = st.floats(allow_nan=True, allow_infinity=True, width=64)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
counters = st.dictionaries(texts.filter(bool), st.integers(0, 2**64 - 1), max_size=5)


def vec(n: int, elements: st.SearchStrategy = f64) -> st.SearchStrategy:
    return arrays(np.float64, (n,), elements=elements)


@st.composite
def headers(draw: st.DrawFn) -> dict:
    return {"t_ns": draw(st.integers(-(2**63), 2**63 - 1)),
            "seq": draw(st.integers(0, 2**64 - 1)),
            "sender": draw(st.one_of(st.just(""), names))}


@st.composite
def joint_ids(draw: st.DrawFn, n: int) -> dict:
    if draw(st.booleans()):
        jn = draw(st.lists(texts.filter(bool), min_size=n, max_size=n, unique=True))
        return {"joint_names": tuple(jn)}
    return {"names_hash": draw(st.integers(1, 2**64 - 1))}


@st.composite
def joint_targets(draw: st.DrawFn) -> JointTarget:
    n = draw(st.integers(1, 20))
    vel = draw(st.one_of(st.none(), vec(n)))
    return JointTarget(robot=draw(names), positions=draw(vec(n)), velocities=vel,
                       **draw(joint_ids(n)), **draw(headers()))


@st.composite
def joint_states(draw: st.DrawFn) -> JointState:
    n = draw(st.integers(1, 20))
    return JointState(robot=draw(names), positions=draw(vec(n)), velocities=draw(vec(n)),
                      efforts=draw(st.one_of(st.none(), vec(n))), **draw(joint_ids(n)),
                      **draw(headers()))


@st.composite
def applied_commands(draw: st.DrawFn) -> AppliedCommand:
    n = draw(st.integers(1, 20))
    return AppliedCommand(robot=draw(names), requested=draw(vec(n)), applied=draw(vec(n)),
                          limit_hit=draw(arrays(np.bool_, (n,))), **draw(joint_ids(n)),
                          **draw(headers()))


@st.composite
def human_poses(draw: st.DrawFn) -> HumanPose:
    return HumanPose(source=draw(names), keypoints=draw(arrays(np.float64, (14, 3), elements=f64)),
                     confidence=draw(vec(14, st.floats(0, 1))), valid=draw(st.booleans()),
                     frame=draw(st.sampled_from(["body", "world"])), **draw(headers()))


@st.composite
def latent_poses(draw: st.DrawFn) -> LatentPose:
    latent = draw(arrays(np.float32, LATENT_SHAPE, elements=st.floats(width=32)))
    return LatentPose(source=draw(names), latent=latent, mask=draw(arrays(np.bool_, (5,))),
                      **draw(headers()))


@st.composite
def statuses(draw: st.DrawFn) -> RobotStatus:
    u64 = st.integers(0, 2**64 - 1)
    return RobotStatus(robot=draw(names), state=draw(st.sampled_from(list(RobotState))),
                       rejected=draw(counters), holds=draw(u64), limit_hits=draw(u64),
                       overruns=draw(u64), detail=draw(texts), **draw(headers()))


@st.composite
def goals(draw: st.DrawFn) -> Goal:
    return Goal(robot=draw(names), arm=draw(st.sampled_from(["LA", "RA"])),
                position=draw(vec(3, finite)), frame=draw(names),
                horizon_s=draw(st.floats(1e-3, 1e3)), goal_id=draw(st.integers(0, 2**64 - 1)),
                **draw(headers()))


@st.composite
def goal_results(draw: st.DrawFn) -> GoalResult:
    return GoalResult(robot=draw(names), goal_id=draw(st.integers(0, 2**64 - 1)),
                      reached=draw(st.booleans()), final_distance_m=draw(st.floats(0, 10)),
                      reason=draw(texts), **draw(headers()))


@st.composite
def grippers(draw: st.DrawFn) -> GripperCommand:
    return GripperCommand(robot=draw(names), close=draw(st.booleans()), **draw(headers()))


@st.composite
def estops(draw: st.DrawFn) -> EStop:
    return EStop(engage=draw(st.booleans()), reason=draw(texts), **draw(headers()))


@st.composite
def node_stats(draw: st.DrawFn) -> NodeStats:
    pos = st.floats(0, 1e6)
    u64 = st.integers(0, 2**64 - 1)
    return NodeStats(rate_hz=draw(pos), ticks=draw(u64), overruns=draw(u64),
                     decode_errors=draw(u64), cycle_p50_s=draw(pos), cycle_p99_s=draw(pos),
                     uptime_s=draw(pos), counters=draw(counters), **draw(headers()))


any_message = st.one_of(joint_targets(), joint_states(), applied_commands(), human_poses(),
                        latent_poses(), statuses(), goals(), goal_results(), grippers(),
                        estops(), node_stats())


# -- round trips -----------------------------------------------------------------------------


def test_every_registered_type_has_a_strategy() -> None:
    covered = {JointTarget, JointState, AppliedCommand, HumanPose, LatentPose, RobotStatus, Goal,
               GoalResult, GripperCommand, EStop, NodeStats}
    assert set(MESSAGE_TYPES.values()) == covered
    assert sorted(MESSAGE_TYPES) == list(range(1, len(covered) + 1))


@_SETTINGS
@given(any_message)
def test_round_trip(msg: Message) -> None:
    data = encode(msg)
    assert len(data) <= MAX_PAYLOAD
    out = decode(data)
    assert type(out) is type(msg)
    assert out == msg
    assert type(msg).decode(data) == msg
    for f in dataclasses.fields(out):
        value = getattr(out, f.name)
        if isinstance(value, np.ndarray):
            assert not value.flags.writeable


@_SETTINGS
@given(any_message)
def test_every_prefix_is_truncated_and_any_suffix_trailing(msg: Message) -> None:
    data = encode(msg)
    for cut in range(len(data)):
        with pytest.raises(MessageDecodeError) as info:
            decode(data[:cut])
        assert info.value.reason == "truncated"
    with pytest.raises(MessageDecodeError) as info:
        decode(data + b"\x00")
    assert info.value.reason == "trailing"


def test_wire_layout_of_a_joint_target() -> None:
    names_ = ("j1", "j2")
    msg = JointTarget(robot="kinova_gen3", positions=[0.5, -1.25], velocities=[0.0, 2.0],
                      joint_names=names_, t_ns=-7, seq=2**64 - 1, sender="retarget")
    expected = b"".join([
        struct.pack("<2sBBBBqQ", b"XC", 3, 1, 0b11, 8, -7, 2**64 - 1), b"retarget",
        bytes([11]), b"kinova_gen3",
        struct.pack("<QH", joint_names_hash(names_), 2),
        struct.pack("<2d", 0.5, -1.25), struct.pack("<2d", 0.0, 2.0),
        bytes([2]), b"j1", bytes([2]), b"j2",
    ])
    assert encode(msg) == expected
    assert HEADER_SIZE == 22


def test_typical_sizes_are_compact() -> None:
    target = JointTarget(robot="tiago_dual", positions=np.zeros(14), names_hash=1,
                         sender="retarget")
    assert len(encode(target)) == 22 + 8 + 11 + 10 + 14 * 8
    pose = HumanPose(source="cam0", keypoints=np.zeros((14, 3)), confidence=np.ones(14),
                     sender="capture")
    assert len(encode(pose)) == 22 + 7 + 5 + 14 * 4 * 8


def test_encode_overrides_the_header_without_changing_the_message() -> None:
    msg = EStop(engage=True, reason="button")
    out = decode(encode(msg, t_ns=123, seq=9, sender="cli"))
    assert (out.t_ns, out.seq, out.sender, out.engage, out.reason) == (123, 9, "cli", True,
                                                                       "button")
    assert (msg.t_ns, msg.seq, msg.sender) == (0, 0, "")
    with pytest.raises(MessageError, match="EStop.sender is invalid"):
        encode(msg, sender="a b")
    with pytest.raises(MessageError, match="EStop header out of range"):
        encode(msg, seq=-1)


# -- construction ----------------------------------------------------------------------------


def test_arrays_are_read_only_copies() -> None:
    src = np.array([0.1, 0.2, 0.3])
    msg = JointTarget(robot="r", positions=src, names_hash=1)
    src[0] = 9.0
    assert msg.positions[0] == 0.1
    assert not msg.positions.flags.writeable
    with pytest.raises(ValueError):
        msg.positions[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        msg.robot = "other"  # type: ignore[misc]


def test_arrays_decoded_from_a_bytearray_do_not_alias_it() -> None:
    buf = bytearray(encode(JointTarget(robot="r", positions=[1.0, 2.0], names_hash=1)))
    msg = decode(buf, JointTarget)
    buf[-8:] = struct.pack("<d", 5.0)
    assert msg.positions.tolist() == [1.0, 2.0]


def test_names_hash_is_derived_from_names_and_checked() -> None:
    jn = ("a", "b")
    msg = JointState(robot="r", positions=[0, 0], velocities=[0, 0], joint_names=jn)
    assert msg.names_hash == joint_names_hash(jn) != 0
    assert joint_names_hash(["b", "a"]) != joint_names_hash(jn)
    assert JointState(robot="r", positions=[0, 0], velocities=[0, 0], joint_names=jn,
                      names_hash=msg.names_hash) == msg
    with pytest.raises(MessageError, match="JointState.names_hash .* does not match"):
        JointState(robot="r", positions=[0, 0], velocities=[0, 0], joint_names=jn, names_hash=5)


def test_status_counters_accept_a_mapping_and_sort() -> None:
    s = RobotStatus(robot="r", state=2, rejected={"stale": 3, "names": 1})
    assert s.state is RobotState.STALE
    assert s.rejected == (("names", 1), ("stale", 3))
    assert s.rejected_total == 4


def test_latent_segments() -> None:
    lat = LatentPose(source="cam0", latent=np.zeros(LATENT_SHAPE), mask=[1, 1, 0, 0, 0])
    assert lat.segments == ("LA", "RA")
    assert lat.latent.dtype == np.float32


def test_messages_with_arrays_compare_by_value() -> None:
    a = JointTarget(robot="r", positions=[np.nan, 1.0], names_hash=1)
    assert a == JointTarget(robot="r", positions=[np.nan, 1.0], names_hash=1)
    assert a != JointTarget(robot="r", positions=[np.nan, 2.0], names_hash=1)
    assert a != JointTarget(robot="r", positions=[np.nan, 1.0], names_hash=1,
                            velocities=[0.0, 0.0])
    assert a != EStop(engage=True)


def _jt(**kw: object) -> JointTarget:
    args: dict = {"robot": "r", "positions": [0.0, 0.0], "names_hash": 1}
    args.update(kw)
    return JointTarget(**args)


@pytest.mark.parametrize("build, match", [
    (lambda: _jt(positions=[]), r"JointTarget.positions must have 1 to 128 joints, got 0"),
    (lambda: _jt(positions=np.zeros(MAX_JOINTS + 1)), "must have 1 to 128 joints, got 129"),
    (lambda: _jt(positions=np.zeros((2, 2))), r"JointTarget.positions must have shape \(2,\)"),
    (lambda: _jt(positions=5.0), "JointTarget.positions must be a 1-D array"),
    (lambda: _jt(positions=["a", "b"]), "JointTarget.positions must be a numeric array"),
    (lambda: _jt(velocities=[1.0]), r"JointTarget.velocities must have shape \(2,\), got \(1,\)"),
    (lambda: _jt(names_hash=0), r"JointTarget.names_hash must be in \[1, "),
    (lambda: _jt(joint_names=("a",)), "JointTarget.joint_names has 1 names for 2 joints"),
    (lambda: _jt(joint_names=("a", "a")), "JointTarget.joint_names has duplicates"),
    (lambda: _jt(joint_names=("a", "")), r"JointTarget.joint_names\[1\] must not be empty"),
    (lambda: _jt(joint_names=("a", "x" * 256)), "is 256 bytes of UTF-8, at most 255"),
    (lambda: _jt(robot="tiago dual"), "JointTarget.robot is invalid: name 'tiago dual'"),
    (lambda: _jt(sender="no/slash"), "JointTarget.sender is invalid"),
    (lambda: _jt(seq=-1), r"JointTarget.seq must be in \[0, 18446744073709551615\], got -1"),
    (lambda: _jt(seq=True), "JointTarget.seq must be an int"),
    (lambda: _jt(t_ns=2**63), r"JointTarget.t_ns must be in \[-9223372036854775808"),
    (lambda: HumanPose(source="c", keypoints=np.zeros((13, 3)), confidence=np.ones(14)),
     r"HumanPose.keypoints must have shape \(14, 3\), got \(13, 3\)"),
    (lambda: HumanPose(source="c", keypoints=np.zeros((14, 3)), confidence=np.ones(14),
                       frame="camera"), "HumanPose.frame must be 'body' or 'world'"),
    (lambda: HumanPose(source="c", keypoints=np.zeros((14, 3)), confidence=np.ones(14),
                       valid=1), "HumanPose.valid must be a bool, got 1"),
    (lambda: LatentPose(source="c", latent=np.zeros((5, 8)), mask=np.ones(5)),
     r"LatentPose.latent must have shape \(5, 16\)"),
    (lambda: RobotStatus(robot="r", state=9),
     "RobotStatus.state must be one of OK, HOLD, STALE, ESTOP, FAULT, DISCONNECTED, got 9"),
    (lambda: RobotStatus(robot="r", state=0, rejected=[("a", 1), ("a", 2)]),
     "RobotStatus.rejected names counter 'a' twice"),
    (lambda: RobotStatus(robot="r", state=0, rejected={"a": -1}),
     r"RobotStatus.rejected\['a'\] must be in \[0, "),
    (lambda: RobotStatus(robot="r", state=0, rejected={str(i): 1 for i in range(65)}),
     f"has 65 counters, at most {MAX_COUNTERS} allowed"),
    (lambda: RobotStatus(robot="r", state=0, rejected=5), "must be a mapping"),
    (lambda: RobotStatus(robot="r", state=0, detail="x" * 1025), "at most 1024 allowed"),
    (lambda: Goal(robot="r", arm="LL", position=[0, 0, 0], frame="base", horizon_s=1,
                  goal_id=1), "Goal.arm must be one of LA, RA, got 'LL'"),
    (lambda: Goal(robot="r", arm="LA", position=[0, np.nan, 0], frame="base", horizon_s=1,
                  goal_id=1), "Goal.position must be finite"),
    (lambda: Goal(robot="r", arm="LA", position=[0, 0, 0], frame="base", horizon_s=0,
                  goal_id=1), "Goal.horizon_s must be positive and finite, got 0.0"),
    (lambda: Goal(robot="r", arm="LA", position=[0, 0, 0], frame="", horizon_s=1,
                  goal_id=1), "Goal.frame must not be empty"),
    (lambda: GoalResult(robot="r", goal_id=1, reached=False, final_distance_m=-0.1),
     "GoalResult.final_distance_m must be >= 0, got -0.1"),
    (lambda: GripperCommand(robot="r", close="yes"), "GripperCommand.close must be a bool"),
    (lambda: EStop(engage=True, reason="\ud800"), "EStop.reason is not encodable as UTF-8"),
    (lambda: NodeStats(rate_hz=float("inf")), "NodeStats.rate_hz must be finite, got inf"),
    (lambda: NodeStats(ticks=-1), r"NodeStats.ticks must be in \[0, "),
])
def test_invalid_fields_raise_naming_the_field(build, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        build()


def test_message_errors_are_bus_errors() -> None:
    assert issubclass(MessageError, BusError)
    assert issubclass(MessageDecodeError, BusError)


# -- rejections ------------------------------------------------------------------------------

_BASE = encode(JointTarget(robot="r1", positions=[0.1, 0.2], names_hash=7, sender="node",
                           seq=3, t_ns=10))
# Offsets in _BASE: header 0..21, sender 22..25, robot length 26, robot 27..28,
# names hash 29..36, joint count 37..38, positions 39..54.


def _patch(data: bytes, offset: int, new: bytes) -> bytes:
    return data[:offset] + new + data[offset + len(new):]


def _with_names() -> bytes:
    return encode(JointTarget(robot="r1", positions=[0.1, 0.2], joint_names=("a", "b")))


def _status(state: int) -> bytes:
    data = encode(RobotStatus(robot="r", state=RobotState.OK))
    return _patch(data, HEADER_SIZE + 2, bytes([state]))


def _counters_count(n: int) -> bytes:
    data = encode(NodeStats())
    return _patch(data, HEADER_SIZE + struct.calcsize("<dQQQddd"), bytes([n]))


def _goal(horizon: float = 1.0, arm: bytes = b"LA") -> bytes:
    data = encode(Goal(robot="r", arm="LA", position=[0, 0, 0], frame="f", horizon_s=1.0,
                       goal_id=1))
    data = _patch(data, len(data) - 8, struct.pack("<d", horizon))
    return _patch(data, HEADER_SIZE + 3, arm)


_LATENT = encode(LatentPose(source="s", latent=np.zeros(LATENT_SHAPE), mask=np.ones(5)))
_APPLIED = encode(AppliedCommand(robot="r", requested=[0.0], applied=[0.0], limit_hit=[False],
                                 names_hash=1))

REJECTIONS = [
    # (case, payload, expected type, reason, words in the message)
    ("oversized before parsing", b"XX" + bytes(MAX_PAYLOAD), None, "oversized",
     "unknown message rejected (oversized): 65538 bytes, over the 65536-byte cap"),
    ("oversized, type named", bytes(MAX_PAYLOAD + 1), JointTarget, "oversized",
     "JointTarget message rejected (oversized)"),
    ("empty", b"", None, "truncated", "shorter than the 22-byte header"),
    ("short header", _BASE[:10], JointTarget, "truncated", "JointTarget message rejected"),
    ("cut in positions", _BASE[:-1], None, "truncated",
     "JointTarget message rejected (truncated): positions needs 16 bytes at offset 39"),
    ("count beyond data", _patch(_BASE, 37, struct.pack("<H", 3)), None, "truncated",
     "positions needs 24 bytes"),
    ("trailing byte", _BASE + b"\x00", None, "trailing", "1 bytes after the end"),
    ("bad magic", b"XY" + _BASE[2:], None, "bad_magic", "starts with b'XY'"),
    ("unknown type", _patch(_BASE, 2, bytes([200])), None, "unknown_type",
     "type id 200 is not known (1 HumanPose, 2 LatentPose, 3 JointTarget"),
    ("unknown version", _patch(_BASE, 3, bytes([2])), None, "unknown_version",
     "JointTarget message rejected (unknown_version): version 2, this build reads version 1"),
    ("wrong type", encode(EStop(engage=True)), JointTarget, "wrong_type",
     "got a EStop message (type id 10), expected JointTarget"),
    ("reserved flag bits", _patch(_BASE, 4, bytes([0x84])), None, "bad_value",
     "flags 0x84 set bits outside 0x03"),
    ("sender not UTF-8", _patch(_BASE, 22, b"\xff\xfe\xfd\xfc"), None, "bad_utf8",
     "sender is not UTF-8"),
    ("robot not UTF-8", _patch(_BASE, 27, b"\xc3\x28"), None, "bad_utf8", "robot is not UTF-8"),
    ("robot breaks the name rule", _patch(_BASE, 27, b"r "), None, "bad_value",
     "JointTarget.robot is invalid"),
    ("sender breaks the name rule", _patch(_BASE, 22, b"n*de"), None, "bad_value",
     "JointTarget.sender is invalid"),
    ("zero joints", _patch(_BASE, 37, struct.pack("<H", 0)), None, "bad_value",
     "joint count 0 is outside [1, 128]"),
    ("too many joints", _patch(_BASE, 37, struct.pack("<H", 1000)), None, "bad_value",
     "joint count 1000"),
    ("no names and hash 0", _patch(_BASE, 29, bytes(8)), None, "bad_value",
     "JointTarget.names_hash must be in [1,"),
    ("names hash mismatch", _patch(_with_names(), 22 + 3, bytes(8)), None, "bad_value",
     "names hash does not match the joint names sent"),
    ("state out of enum", _status(9), None, "bad_value", "state 9 is not a RobotState"),
    ("limit_hit not 0/1", _APPLIED[:-1] + b"\x02", None, "bad_value",
     "limit_hit bytes must be 0 or 1"),
    ("latent mask bits", _patch(_LATENT, HEADER_SIZE + 2, bytes([0x20])), None, "bad_value",
     "segment mask 0x20 has bits beyond the 5 segments"),
    ("goal horizon negative", _goal(horizon=-1.0), None, "bad_value",
     "Goal.horizon_s must be positive"),
    ("goal arm unknown", _goal(arm=b"TK"), None, "bad_value", "Goal.arm must be one of LA, RA"),
    ("too many counters", _counters_count(MAX_COUNTERS + 1), None, "bad_value",
     "counters count 65 exceeds 64"),
]


@pytest.mark.parametrize("case, payload, expected, reason, words", REJECTIONS,
                         ids=[r[0] for r in REJECTIONS])
def test_rejections(case: str, payload: bytes, expected: type | None, reason: str,
                    words: str) -> None:
    del case  # Only the test id.
    with pytest.raises(MessageDecodeError) as info:
        decode(payload, expected)
    assert info.value.reason == reason
    assert reason in DECODE_REASONS
    assert words in str(info.value)


def test_the_base_payload_is_valid() -> None:
    msg = decode(_BASE, JointTarget)
    assert (msg.robot, msg.sender, msg.seq, msg.t_ns, msg.names_hash) == ("r1", "node", 3, 10, 7)
    assert decode(_with_names()).joint_names == ("a", "b")


def test_decode_stats_count_by_reason() -> None:
    stats = DecodeStats()
    for _, payload, expected, _, _ in REJECTIONS:
        with pytest.raises(MessageDecodeError):
            decode(payload, expected, stats)
    decode(_BASE, JointTarget, stats)
    assert stats.as_dict() == dict(Counter(r[3] for r in REJECTIONS))
    assert stats.total == len(REJECTIONS)
    assert stats["truncated"] == 4
    assert stats["never"] == 0


def test_decode_accepts_memoryview() -> None:
    assert decode(memoryview(_BASE)) == decode(_BASE)
