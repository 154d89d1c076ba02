"""Typed, versioned bus messages and their compact, fixed binary encoding.

Every message is a frozen dataclass carrying, besides its own fields, the header fields ``t_ns``
(the sender's monotonic clock when it was published [ns], int64), ``seq`` (the publisher's sequence
number, uint64) and ``sender`` (the publishing node's name). Publishers
(:class:`xcontrol.bus.session.Publisher`) stamp these three; a message built by hand leaves them at
``0``/``0``/``""``. Arrays are numpy, read-only, float64 for positions.

Wire format (little-endian, no padding)::

    header  magic b"XC" | type id u8 | version u8 | flags u8 | sender length u8 | t_ns i64 | seq u64
    sender  UTF-8, <sender length> bytes
    body    the type's fixed layout (see each class); a name is u8 length + UTF-8,
            a free text (reason, detail) is u16 length + UTF-8

The header is :data:`HEADER_SIZE` (22) bytes; a 14-DoF :class:`JointTarget` is about 170 bytes.
The ``flags`` byte holds the type's booleans (e.g. "velocities present"); bits a type does not
define must be zero.

:func:`decode` accepts only what :func:`encode` writes: payloads over :data:`MAX_PAYLOAD` bytes
(checked before parsing), a wrong magic, unknown type ids or versions, truncated or trailing
bytes, non-UTF-8 names and out-of-range values are rejected with a :class:`MessageDecodeError`
naming the message type and what is wrong; its ``reason`` is one of :data:`DECODE_REASONS`, which a
:class:`DecodeStats` counts.
"""

from __future__ import annotations

import enum
import hashlib
import math
import struct
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from typing import Any, ClassVar, TypeVar, overload

import numpy as np
from numpy.typing import NDArray

from xcontrol.bus.keys import is_valid_name, validate_name
from xcontrol.errors import BusError
from xcontrol.representation.skeleton import ARM_SEGMENTS, KEYPOINTS, SEGMENTS

#: Largest payload :func:`decode` parses and :func:`encode` produces [bytes].
MAX_PAYLOAD = 64 * 1024
#: Most joints a joint message may carry.
MAX_JOINTS = 128
#: Most named counters a :class:`RobotStatus` or :class:`NodeStats` may carry.
MAX_COUNTERS = 64
#: Longest name (robot, joint, frame, counter) [UTF-8 bytes].
MAX_NAME_BYTES = 255
#: Longest free text (reason, detail) [UTF-8 bytes].
MAX_TEXT_BYTES = 1024
#: Shape of the latent: one 16-dim subspace per segment (LA, RA, TK, LL, RL).
LATENT_SHAPE: tuple[int, int] = (len(SEGMENTS), 16)

_MAGIC = b"XC"
_HEADER = struct.Struct("<2sBBBBqQ")
HEADER_SIZE = _HEADER.size
_U8 = struct.Struct("<B")
_U16 = struct.Struct("<H")
_U64 = struct.Struct("<Q")
_F64 = struct.Struct("<d")
_HASH_N = struct.Struct("<QH")
_F8 = np.dtype("<f8")
_F4 = np.dtype("<f4")
_N_KEYPOINTS = len(KEYPOINTS)
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1
_UINT64_MAX = 2**64 - 1

#: Every ``reason`` a :class:`MessageDecodeError` can carry.
DECODE_REASONS: tuple[str, ...] = (
    "oversized",        # longer than MAX_PAYLOAD
    "truncated",        # ends before the layout does
    "trailing",         # bytes left after the layout
    "bad_magic",        # does not start with b"XC"
    "unknown_type",     # type id not in MESSAGE_TYPES
    "unknown_version",  # version this build does not read
    "wrong_type",       # a valid message of another type than the receiver expects
    "bad_utf8",         # a name or text is not UTF-8
    "bad_value",        # a field out of range: flags, enum, count, hash, name rule
)


class MessageError(BusError):
    """A message field is invalid (raised when a message is built or encoded)."""


class MessageDecodeError(BusError):
    """Bytes from the bus are not a valid message.

    Attributes:
        message_type: The message class name, or ``"unknown"`` when the header is unreadable.
        reason: One of :data:`DECODE_REASONS`.
    """

    def __init__(self, message_type: str, reason: str, detail: str) -> None:
        super().__init__(f"{message_type} message rejected ({reason}): {detail}")
        self.message_type = message_type
        self.reason = reason


class DecodeStats:
    """Thread-safe counts of rejected messages by :data:`DECODE_REASONS` reason."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}

    def record(self, reason: str) -> None:
        """Count one rejected message with ``reason``."""
        with self._lock:
            self._counts[reason] = self._counts.get(reason, 0) + 1

    def __getitem__(self, reason: str) -> int:
        with self._lock:
            return self._counts.get(reason, 0)

    @property
    def total(self) -> int:
        """All rejected messages."""
        with self._lock:
            return sum(self._counts.values())

    def as_dict(self) -> dict[str, int]:
        """A snapshot ``{reason: count}`` of the non-zero counts."""
        with self._lock:
            return dict(self._counts)

    def __repr__(self) -> str:
        return f"DecodeStats({self.as_dict()})"


# -- field validation ------------------------------------------------------------------------


def _fail(owner: str, field: str, what: str) -> MessageError:
    return MessageError(f"{owner}.{field} {what}")


def _check_int(owner: str, field: str, value: Any, lo: int, hi: int) -> int:
    if type(value) is int and lo <= value <= hi:
        return value
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise _fail(owner, field, f"must be an int in [{lo}, {hi}], got {value!r}")
    number = int(value)
    if not lo <= number <= hi:
        raise _fail(owner, field, f"must be in [{lo}, {hi}], got {number}")
    return number


def _check_str(owner: str, field: str, value: Any, max_bytes: int, *, empty: bool) -> bytes:
    if not isinstance(value, str):
        raise _fail(owner, field, f"must be a str, got {type(value).__name__} {value!r}")
    try:
        raw = value.encode("utf-8")
    except UnicodeEncodeError as e:
        raise _fail(owner, field, f"is not encodable as UTF-8: {value!r}") from e
    if not raw and not empty:
        raise _fail(owner, field, "must not be empty")
    if len(raw) > max_bytes:
        raise _fail(owner, field, f"is {len(raw)} bytes of UTF-8, at most {max_bytes} allowed")
    return raw


_KNOWN_NAMES: set[str] = set()  # Names already validated: robots and nodes repeat all day.
_KNOWN_NAMES_MAX = 4096


def _check_key_name(owner: str, field: str, value: Any, *, empty: bool = False) -> None:
    if type(value) is str and value in _KNOWN_NAMES:
        return
    if empty and value == "":
        return
    if is_valid_name(value):
        if len(_KNOWN_NAMES) < _KNOWN_NAMES_MAX:
            _KNOWN_NAMES.add(value)
        return
    try:
        validate_name(value, "name")
    except BusError as e:
        raise _fail(owner, field, f"is invalid: {e}") from e


def _check_float(owner: str, field: str, value: Any, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise _fail(owner, field, f"must be a float, got {value!r}")
    number = float(value)
    if not math.isfinite(number) or (positive and number <= 0.0):
        raise _fail(owner, field, f"must be {'positive and ' if positive else ''}finite, "
                    f"got {number}")
    return number


def _check_bool(owner: str, field: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise _fail(owner, field, f"must be a bool, got {value!r}")
    return bool(value)


def _frozen_array(owner: str, field: str, value: Any, dtype: type[np.generic],
                  shape: tuple[int, ...]) -> NDArray[Any]:
    if (type(value) is np.ndarray and value.dtype == dtype and value.shape == shape
            and not value.flags.writeable):
        return value  # Already what we keep (e.g. decoded from bytes).
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise _fail(owner, field, f"must be a numeric array of shape {shape}: {e}") from e
    if arr.shape != shape:
        raise _fail(owner, field, f"must have shape {shape}, got {arr.shape}")
    if arr.flags.writeable:
        arr = arr.copy()
        arr.setflags(write=False)
    return arr


def _check_counters(owner: str, field: str, value: Any) -> tuple[tuple[str, int], ...]:
    items = value.items() if isinstance(value, Mapping) else value
    try:
        pairs = [(k, c) for k, c in items]
    except (TypeError, ValueError) as e:
        raise _fail(owner, field, "must be a mapping {name: count} or (name, count) pairs") from e
    if len(pairs) > MAX_COUNTERS:
        raise _fail(owner, field, f"has {len(pairs)} counters, at most {MAX_COUNTERS} allowed")
    seen: set[str] = set()
    out = []
    for name, count in pairs:
        _check_str(owner, f"{field} name", name, MAX_NAME_BYTES, empty=False)
        if name in seen:
            raise _fail(owner, field, f"names counter {name!r} twice")
        seen.add(name)
        out.append((name, _check_int(owner, f"{field}[{name!r}]", count, 0, _UINT64_MAX)))
    return tuple(sorted(out))


def joint_names_hash(names: Iterable[str]) -> int:
    """A 64-bit fingerprint of an ordered list of joint names (never 0).

    Senders that do not put joint names on the wire send this instead; a receiver compares it with
    the hash of the joint order it expects.

    Args:
        names: Joint names, in command order.

    Returns:
        A non-zero uint64 (BLAKE2b-64 of the NUL-joined UTF-8 names).
    """
    digest = hashlib.blake2b(b"\0".join(n.encode("utf-8") for n in names), digest_size=8)
    return int.from_bytes(digest.digest(), "little") or 1


# -- wire helpers ----------------------------------------------------------------------------


def _name_bytes(raw: bytes) -> bytes:
    return _U8.pack(len(raw)) + raw


def _text_bytes(raw: bytes) -> bytes:
    return _U16.pack(len(raw)) + raw


class _Reader:
    """Cursor over one payload; every read checks bounds and raises a typed decode error.

    Error details (``what``) are formatted only when a read fails: this runs per message.
    """

    __slots__ = ("buf", "off", "size", "owner")

    def __init__(self, buf: bytes, off: int, owner: str) -> None:
        self.buf = buf
        self.off = off
        self.size = len(buf)
        self.owner = owner

    def fail(self, reason: str, detail: str) -> MessageDecodeError:
        return MessageDecodeError(self.owner, reason, detail)

    def _truncated(self, n: int, what: str, off: int) -> MessageDecodeError:
        return self.fail("truncated", f"{what} needs {n} bytes at offset {off}, "
                                      f"payload has {self.size}")

    def _take(self, n: int, what: str) -> int:
        off = self.off
        end = off + n
        if end > self.size:
            raise self._truncated(n, what, off)
        self.off = end
        return off

    def unpack(self, st: struct.Struct, what: str) -> tuple[Any, ...]:
        return st.unpack_from(self.buf, self._take(st.size, what))

    def u64(self, what: str) -> int:
        return int(_U64.unpack_from(self.buf, self._take(8, what))[0])

    def f64(self, what: str) -> float:
        return float(_F64.unpack_from(self.buf, self._take(8, what))[0])

    def _utf8(self, raw: bytes, what: str) -> str:
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise self.fail("bad_utf8", f"{what} is not UTF-8: {raw!r}") from e

    def _string(self, width: int, what: str) -> str:
        off = self.off
        if off + width > self.size:
            raise self._truncated(width, what + " length", off)
        n = self.buf[off] if width == 1 else _U16.unpack_from(self.buf, off)[0]
        start = off + width
        end = start + n
        if end > self.size:
            raise self._truncated(n, what, start)
        self.off = end
        return self._utf8(self.buf[start:end], what)

    def name(self, what: str) -> str:
        """A u8-length-prefixed UTF-8 string."""
        return self._string(1, what)

    def text(self, what: str) -> str:
        """A u16-length-prefixed UTF-8 string."""
        return self._string(2, what)

    def array(self, dtype: np.dtype[Any], count: int, what: str) -> NDArray[Any]:
        off = self._take(count * dtype.itemsize, what)
        return np.frombuffer(self.buf, dtype, count, off)  # Positional: 2x faster than kw.

    def names(self, count: int, what: str) -> tuple[str, ...]:
        return tuple(self.name(f"{what}[{i}]") for i in range(count))

    def counters(self, what: str) -> tuple[tuple[str, int], ...]:
        (n,) = self.unpack(_U8, f"{what} count")
        if n > MAX_COUNTERS:
            raise self.fail("bad_value", f"{what} count {n} exceeds {MAX_COUNTERS}")
        return tuple((self.name(f"{what} name"), self.u64(f"{what} count")) for _ in range(n))


def _counters_bytes(pairs: tuple[tuple[str, int], ...]) -> bytes:
    out = [_U8.pack(len(pairs))]
    for name, count in pairs:
        out.append(_name_bytes(name.encode("utf-8")))
        out.append(_U64.pack(count))
    return b"".join(out)


# -- the message types ----------------------------------------------------------------------

M = TypeVar("M", bound="Message")

#: Message classes by wire type id.
MESSAGE_TYPES: dict[int, type[Message]] = {}


def _build(cls: type[M], **values: Any) -> M:
    """Build a decoded message: the dataclass ``__init__`` minus its per-field frozen setattr,
    then the same ``__post_init__`` validation. ``values`` must name every field."""
    msg = object.__new__(cls)
    msg.__dict__.update(values)
    msg.__post_init__()
    return msg


def _register(cls: type[M]) -> type[M]:
    if cls.TYPE_ID in MESSAGE_TYPES:
        raise RuntimeError(f"message type id {cls.TYPE_ID} of {cls.__name__} is already used by "
                           f"{MESSAGE_TYPES[cls.TYPE_ID].__name__}")
    MESSAGE_TYPES[cls.TYPE_ID] = cls
    return cls


@dataclass(frozen=True, kw_only=True, eq=False)
class Message:
    """Fields every message carries (see the module docstring for who sets them).

    Attributes:
        t_ns: Sender's monotonic clock at publication [ns], int64.
        seq: Publisher's sequence number, uint64, starting at 0 and +1 per message.
        sender: Name of the publishing node (a key-chunk name), ``""`` before stamping.
    """

    TYPE_ID: ClassVar[int] = 0
    VERSION: ClassVar[int] = 1
    #: Flag bits this type defines; others must be zero on the wire.
    FLAGS_MASK: ClassVar[int] = 0

    t_ns: int = 0
    seq: int = 0
    sender: str = ""

    def __post_init__(self) -> None:
        # Fast path first: this runs for every message built or decoded.
        t_ns, seq = self.t_ns, self.seq
        if not (type(t_ns) is int and _INT64_MIN <= t_ns <= _INT64_MAX):
            object.__setattr__(self, "t_ns", _check_int(type(self).__name__, "t_ns", t_ns,
                                                        _INT64_MIN, _INT64_MAX))
        if not (type(seq) is int and 0 <= seq <= _UINT64_MAX):
            object.__setattr__(self, "seq", _check_int(type(self).__name__, "seq", seq, 0,
                                                       _UINT64_MAX))
        _check_key_name(type(self).__name__, "sender", self.sender, empty=True)

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)
                        and a.shape == b.shape
                        and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # arrays make messages unhashable

    def encode(self) -> bytes:
        """This message on the wire (see :func:`encode`)."""
        return encode(self)

    @classmethod
    def decode(cls: type[M], data: bytes | bytearray | memoryview,
               stats: DecodeStats | None = None) -> M:
        """Decode ``data``, which must hold a message of this type (see :func:`decode`)."""
        return decode(data, cls, stats)

    # Subclasses implement the body layout.
    def _body(self) -> tuple[int, list[bytes]]:
        raise NotImplementedError

    @classmethod
    def _parse(cls: type[M], r: _Reader, flags: int, head: dict[str, Any]) -> M:
        raise NotImplementedError


@_register
@dataclass(frozen=True, kw_only=True, eq=False)
class HumanPose(Message):
    """A human pose from one capture source.

    Body layout: source (name) | keypoints 14×3 f64 | confidence 14 f64.
    Flags: bit 0 valid, bit 1 world frame.

    Attributes:
        source: Capture source name (a key-chunk name).
        keypoints: Keypoint positions, shape ``(14, 3)`` [m], in :data:`KEYPOINTS` order, in
            the body frame (x forward, y left, z up, origin at the pelvis) or the world frame
            (z up), per ``frame``.
        confidence: Per-keypoint confidence in [0, 1], shape ``(14,)``.
        valid: False when tracking is lost; receivers then hold.
        frame: ``"body"`` or ``"world"``.
    """

    TYPE_ID: ClassVar[int] = 1
    FLAGS_MASK: ClassVar[int] = 0b11

    source: str
    keypoints: NDArray[np.float64]
    confidence: NDArray[np.float64]
    valid: bool = True
    frame: str = "body"

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_key_name("HumanPose", "source", self.source)
        object.__setattr__(self, "keypoints", _frozen_array(
            "HumanPose", "keypoints", self.keypoints, np.float64, (_N_KEYPOINTS, 3)))
        object.__setattr__(self, "confidence", _frozen_array(
            "HumanPose", "confidence", self.confidence, np.float64, (_N_KEYPOINTS,)))
        object.__setattr__(self, "valid", _check_bool("HumanPose", "valid", self.valid))
        if self.frame not in ("body", "world"):
            raise _fail("HumanPose", "frame", f"must be 'body' or 'world', got {self.frame!r}")

    def _body(self) -> tuple[int, list[bytes]]:
        flags = (1 if self.valid else 0) | (2 if self.frame == "world" else 0)
        return flags, [_name_bytes(self.source.encode()), self.keypoints.astype(_F8).tobytes(),
                       self.confidence.astype(_F8).tobytes()]

    @classmethod
    def _parse(cls, r: _Reader, flags: int, head: dict[str, Any]) -> HumanPose:
        source = r.name("source")
        kp = r.array(_F8, _N_KEYPOINTS * 3, "keypoints").reshape(_N_KEYPOINTS, 3)
        conf = r.array(_F8, _N_KEYPOINTS, "confidence")
        return _build(cls, source=source, keypoints=kp, confidence=conf, valid=bool(flags & 1),
                      frame="world" if flags & 2 else "body", **head)


@_register
@dataclass(frozen=True, kw_only=True, eq=False)
class LatentPose(Message):
    """A pose in the shared latent space.

    Body layout: source (name) | segment mask u8 (bit i = SEGMENTS[i]) | latent 5×16 f32.

    Attributes:
        source: What the latent was computed from (a capture source or a robot).
        latent: The latent, shape ``(5, 16)`` float32, one row per segment in
            :data:`~xcontrol.representation.skeleton.SEGMENTS` order.
        mask: Which segments are valid, shape ``(5,)`` bool.
    """

    TYPE_ID: ClassVar[int] = 2

    source: str
    latent: NDArray[np.float32]
    mask: NDArray[np.bool_]

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_key_name("LatentPose", "source", self.source)
        object.__setattr__(self, "latent", _frozen_array(
            "LatentPose", "latent", self.latent, np.float32, LATENT_SHAPE))
        object.__setattr__(self, "mask", _frozen_array(
            "LatentPose", "mask", self.mask, np.bool_, (len(SEGMENTS),)))

    @property
    def segments(self) -> tuple[str, ...]:
        """Names of the valid segments, in SEGMENTS order."""
        return tuple(s for s, m in zip(SEGMENTS, self.mask, strict=True) if m)

    def _body(self) -> tuple[int, list[bytes]]:
        bits = sum(1 << i for i, m in enumerate(self.mask) if m)
        return 0, [_name_bytes(self.source.encode()), _U8.pack(bits),
                   self.latent.astype(_F4).tobytes()]

    @classmethod
    def _parse(cls, r: _Reader, flags: int, head: dict[str, Any]) -> LatentPose:
        source = r.name("source")
        (bits,) = r.unpack(_U8, "segment mask")
        if bits >> len(SEGMENTS):
            raise r.fail("bad_value", f"segment mask {bits:#04x} has bits beyond the "
                                      f"{len(SEGMENTS)} segments")
        mask = np.array([bool(bits >> i & 1) for i in range(len(SEGMENTS))])
        latent = r.array(_F4, LATENT_SHAPE[0] * LATENT_SHAPE[1], "latent").reshape(LATENT_SHAPE)
        return _build(cls, source=source, latent=latent, mask=mask, **head)


@dataclass(frozen=True, kw_only=True, eq=False)
class _JointMessage(Message):
    """Shared fields of the per-joint messages: robot, joint names and their hash.

    Every joint message names its joint order, either by ``joint_names`` (sent on the wire,
    flag bit 0) or by ``names_hash`` alone (:func:`joint_names_hash`); given names, the hash is
    derived and a given hash must match it.
    """

    _F_NAMES: ClassVar[int] = 0b1

    robot: str
    joint_names: tuple[str, ...] | None = None
    names_hash: int = 0

    def _check_joints(self, n: int) -> None:
        owner = type(self).__name__
        _check_key_name(owner, "robot", self.robot)
        if self.joint_names is not None:
            names = tuple(self.joint_names)
            if len(names) != n:
                raise _fail(owner, "joint_names", f"has {len(names)} names for {n} joints")
            for i, name in enumerate(names):
                _check_str(owner, f"joint_names[{i}]", name, MAX_NAME_BYTES, empty=False)
            if len(set(names)) != n:
                raise _fail(owner, "joint_names", f"has duplicates: {names}")
            object.__setattr__(self, "joint_names", names)
            expect = joint_names_hash(names)
            got = _check_int(owner, "names_hash", self.names_hash, 0, _UINT64_MAX)
            if got not in (0, expect):
                raise _fail(owner, "names_hash", f"{got:#018x} does not match joint_names "
                            f"(hash {expect:#018x})")
            object.__setattr__(self, "names_hash", expect)
        else:
            h = self.names_hash
            if not (type(h) is int and 1 <= h <= _UINT64_MAX):
                got = _check_int(owner, "names_hash", h, 1, _UINT64_MAX)
                object.__setattr__(self, "names_hash", got)

    def _joint_vector(self, field: str, value: Any, n: int | None = None) -> NDArray[np.float64]:
        if (type(value) is np.ndarray and value.dtype == _F8 and value.ndim == 1
                and not value.flags.writeable and 1 <= len(value) <= MAX_JOINTS
                and (n is None or len(value) == n)):
            return value  # Already what we keep (e.g. decoded from bytes).
        owner = type(self).__name__
        if n is None:
            try:
                n = len(value)
            except TypeError as e:
                raise _fail(owner, field, f"must be a 1-D array, got {value!r}") from e
            if not 1 <= n <= MAX_JOINTS:
                raise _fail(owner, field, f"must have 1 to {MAX_JOINTS} joints, got {n}")
        arr = _frozen_array(owner, field, value, np.float64, (n,))
        object.__setattr__(self, field, arr)
        return arr

    def _head_bytes(self, n: int) -> bytes:
        return _name_bytes(self.robot.encode()) + _HASH_N.pack(self.names_hash, n)

    @staticmethod
    def _names_bytes(names: tuple[str, ...]) -> bytes:
        return b"".join(_name_bytes(nm.encode()) for nm in names)

    @staticmethod
    def _parse_head(r: _Reader) -> tuple[str, int, int]:
        robot = r.name("robot")
        names_hash, n = r.unpack(_HASH_N, "names hash and joint count")
        if not 1 <= n <= MAX_JOINTS:
            raise r.fail("bad_value", f"joint count {n} is outside [1, {MAX_JOINTS}]")
        return robot, names_hash, n

    @staticmethod
    def _parse_names(r: _Reader, flags: int, n: int, names_hash: int) -> tuple[str, ...] | None:
        if not flags & _JointMessage._F_NAMES:
            return None
        names = r.names(n, "joint_names")
        if joint_names_hash(names) != names_hash:
            raise r.fail("bad_value", "names hash does not match the joint names sent")
        return names


@_register
@dataclass(frozen=True, kw_only=True, eq=False)
class JointTarget(_JointMessage):
    """A joint-space target for one robot's driver (kept as a latest value).

    Body layout: robot (name) | names hash u64 | n u16 | positions n f64 | [velocities n f64]
    | [joint names n × name]. Flags: bit 0 names present, bit 1 velocities present.

    Attributes:
        robot: Robot name.
        positions: Target joint positions, shape ``(n,)`` [rad] or [m].
        velocities: Optional target joint velocities, shape ``(n,)`` [rad/s] or [m/s].
        joint_names: Optional joint names in command order, ``(n,)``.
        names_hash: :func:`joint_names_hash` of the joint order (derived from names if given).
    """

    TYPE_ID: ClassVar[int] = 3
    FLAGS_MASK: ClassVar[int] = 0b11

    positions: NDArray[np.float64]
    velocities: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        n = len(self._joint_vector("positions", self.positions))
        if self.velocities is not None:
            self._joint_vector("velocities", self.velocities, n)
        self._check_joints(n)

    def _body(self) -> tuple[int, list[bytes]]:
        n = len(self.positions)
        flags = 0
        parts = [self._head_bytes(n), self.positions.astype(_F8).tobytes()]
        if self.velocities is not None:
            flags |= 2
            parts.append(self.velocities.astype(_F8).tobytes())
        if self.joint_names is not None:
            flags |= 1
            parts.append(self._names_bytes(self.joint_names))
        return flags, parts

    @classmethod
    def _parse(cls, r: _Reader, flags: int, head: dict[str, Any]) -> JointTarget:
        robot, names_hash, n = cls._parse_head(r)
        pos = r.array(_F8, n, "positions")
        vel = r.array(_F8, n, "velocities") if flags & 2 else None
        names = cls._parse_names(r, flags, n, names_hash)
        return _build(cls, robot=robot, positions=pos, velocities=vel, joint_names=names,
                      names_hash=names_hash, **head)


@_register
@dataclass(frozen=True, kw_only=True, eq=False)
class JointState(_JointMessage):
    """A robot's measured joint state.

    Body layout: robot (name) | names hash u64 | n u16 | positions n f64 | velocities n f64
    | [efforts n f64] | [joint names n × name]. Flags: bit 0 names, bit 1 efforts present.

    Attributes:
        robot: Robot name.
        positions: Measured positions, shape ``(n,)`` [rad] or [m].
        velocities: Measured velocities, shape ``(n,)`` [rad/s] or [m/s].
        efforts: Optional measured efforts, shape ``(n,)`` [N·m] or [N].
        joint_names: Optional joint names, ``(n,)``.
        names_hash: :func:`joint_names_hash` of the joint order.
    """

    TYPE_ID: ClassVar[int] = 4
    FLAGS_MASK: ClassVar[int] = 0b11

    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    efforts: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        n = len(self._joint_vector("positions", self.positions))
        self._joint_vector("velocities", self.velocities, n)
        if self.efforts is not None:
            self._joint_vector("efforts", self.efforts, n)
        self._check_joints(n)

    def _body(self) -> tuple[int, list[bytes]]:
        n = len(self.positions)
        flags = 0
        parts = [self._head_bytes(n), self.positions.astype(_F8).tobytes(),
                 self.velocities.astype(_F8).tobytes()]
        if self.efforts is not None:
            flags |= 2
            parts.append(self.efforts.astype(_F8).tobytes())
        if self.joint_names is not None:
            flags |= 1
            parts.append(self._names_bytes(self.joint_names))
        return flags, parts

    @classmethod
    def _parse(cls, r: _Reader, flags: int, head: dict[str, Any]) -> JointState:
        robot, names_hash, n = cls._parse_head(r)
        pos = r.array(_F8, n, "positions")
        vel = r.array(_F8, n, "velocities")
        eff = r.array(_F8, n, "efforts") if flags & 2 else None
        names = cls._parse_names(r, flags, n, names_hash)
        return _build(cls, robot=robot, positions=pos, velocities=vel, efforts=eff,
                      joint_names=names, names_hash=names_hash, **head)


@_register
@dataclass(frozen=True, kw_only=True, eq=False)
class AppliedCommand(_JointMessage):
    """What a driver was asked for and what it actually sent after the safety shield.

    Body layout: robot (name) | names hash u64 | n u16 | requested n f64 | applied n f64
    | limit hit n u8 (0/1) | [joint names n × name]. Flags: bit 0 names present.

    Attributes:
        robot: Robot name.
        requested: Requested positions, shape ``(n,)`` [rad] or [m].
        applied: Positions sent to the hardware, shape ``(n,)`` [rad] or [m].
        limit_hit: Per joint, whether a limit modified the request, shape ``(n,)`` bool.
        joint_names: Optional joint names, ``(n,)``.
        names_hash: :func:`joint_names_hash` of the joint order.
    """

    TYPE_ID: ClassVar[int] = 5
    FLAGS_MASK: ClassVar[int] = 0b1

    requested: NDArray[np.float64]
    applied: NDArray[np.float64]
    limit_hit: NDArray[np.bool_]

    def __post_init__(self) -> None:
        super().__post_init__()
        n = len(self._joint_vector("requested", self.requested))
        self._joint_vector("applied", self.applied, n)
        object.__setattr__(self, "limit_hit", _frozen_array(
            "AppliedCommand", "limit_hit", self.limit_hit, np.bool_, (n,)))
        self._check_joints(n)

    def _body(self) -> tuple[int, list[bytes]]:
        n = len(self.requested)
        parts = [self._head_bytes(n), self.requested.astype(_F8).tobytes(),
                 self.applied.astype(_F8).tobytes(), self.limit_hit.astype(np.uint8).tobytes()]
        flags = 0
        if self.joint_names is not None:
            flags = 1
            parts.append(self._names_bytes(self.joint_names))
        return flags, parts

    @classmethod
    def _parse(cls, r: _Reader, flags: int, head: dict[str, Any]) -> AppliedCommand:
        robot, names_hash, n = cls._parse_head(r)
        req = r.array(_F8, n, "requested")
        app = r.array(_F8, n, "applied")
        hit = r.array(np.dtype(np.uint8), n, "limit_hit")
        if np.any(hit > 1):
            raise r.fail("bad_value", f"limit_hit bytes must be 0 or 1, got {hit.tolist()}")
        names = cls._parse_names(r, flags, n, names_hash)
        return _build(cls, robot=robot, requested=req, applied=app, limit_hit=hit.astype(bool),
                      joint_names=names, names_hash=names_hash, **head)


_STATUS_COUNTS = struct.Struct("<QQQ")


class RobotState(enum.IntEnum):
    """The state a driver reports in :class:`RobotStatus`."""

    OK = 0            # following targets
    HOLD = 1          # holding position (no fresh target, invalid input)
    STALE = 2         # state readings are old
    ESTOP = 3         # e-stop engaged
    FAULT = 4         # the driver or hardware reported a fault
    DISCONNECTED = 5  # no connection to the hardware


@_register
@dataclass(frozen=True, kw_only=True, eq=False)
class RobotStatus(Message):
    """A driver's state and its counters since start.

    Body layout: robot (name) | state u8 | holds u64 | limit hits u64 | overruns u64
    | rejected: count u8, then (reason name, count u64) each | detail (text).

    Attributes:
        robot: Robot name.
        state: The driver's :class:`RobotState`.
        rejected: Rejected targets by reason, as sorted ``(reason, count)`` pairs (a mapping is
            accepted and converted).
        holds: Times the driver entered HOLD.
        limit_hits: Commands a limit modified.
        overruns: Control ticks that overran their period.
        detail: Free text, e.g. the fault message.
    """

    TYPE_ID: ClassVar[int] = 6

    robot: str
    state: RobotState
    rejected: tuple[tuple[str, int], ...] = ()
    holds: int = 0
    limit_hits: int = 0
    overruns: int = 0
    detail: str = ""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_key_name("RobotStatus", "robot", self.robot)
        try:
            state = RobotState(self.state)
        except ValueError as e:
            raise _fail("RobotStatus", "state", f"must be one of "
                        f"{', '.join(s.name for s in RobotState)}, got {self.state!r}") from e
        object.__setattr__(self, "state", state)
        object.__setattr__(self, "rejected",
                           _check_counters("RobotStatus", "rejected", self.rejected))
        for f in ("holds", "limit_hits", "overruns"):
            object.__setattr__(self, f, _check_int("RobotStatus", f, getattr(self, f), 0,
                                                   _UINT64_MAX))
        _check_str("RobotStatus", "detail", self.detail, MAX_TEXT_BYTES, empty=True)

    @property
    def rejected_total(self) -> int:
        """All rejected targets, every reason."""
        return sum(c for _, c in self.rejected)

    def _body(self) -> tuple[int, list[bytes]]:
        return 0, [_name_bytes(self.robot.encode()), _U8.pack(int(self.state)),
                   _STATUS_COUNTS.pack(self.holds, self.limit_hits, self.overruns),
                   _counters_bytes(self.rejected), _text_bytes(self.detail.encode())]

    @classmethod
    def _parse(cls, r: _Reader, flags: int, head: dict[str, Any]) -> RobotStatus:
        robot = r.name("robot")
        (state,) = r.unpack(_U8, "state")
        if state not in RobotState._value2member_map_:
            raise r.fail("bad_value", f"state {state} is not a RobotState "
                                      f"(0..{len(RobotState) - 1})")
        holds, hits, overruns = r.unpack(_STATUS_COUNTS, "counters")
        rejected = r.counters("rejected")
        detail = r.text("detail")
        return _build(cls, robot=robot, state=RobotState(state), rejected=rejected, holds=holds,
                      limit_hits=hits, overruns=overruns, detail=detail, **head)


@_register
@dataclass(frozen=True, kw_only=True, eq=False)
class Goal(Message):
    """A Cartesian goal for one arm's end effector, executed by the policy node.

    Body layout: robot (name) | arm (name) | frame (name) | goal id u64 | position 3 f64
    | horizon f64.

    Attributes:
        robot: Robot name.
        arm: ``"LA"`` or ``"RA"``.
        position: Goal position of the end effector, shape ``(3,)`` [m], in ``frame``.
        frame: Name of the frame ``position`` is expressed in (e.g. ``"base_link"``).
        horizon_s: Time allowed to reach the goal [s], > 0.
        goal_id: Identifier echoed in the :class:`GoalResult`.
    """

    TYPE_ID: ClassVar[int] = 7

    robot: str
    arm: str
    position: NDArray[np.float64]
    frame: str
    horizon_s: float
    goal_id: int

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_key_name("Goal", "robot", self.robot)
        if self.arm not in ARM_SEGMENTS:
            raise _fail("Goal", "arm", f"must be one of {', '.join(ARM_SEGMENTS)}, "
                        f"got {self.arm!r}")
        pos = _frozen_array("Goal", "position", self.position, np.float64, (3,))
        if not np.all(np.isfinite(pos)):
            raise _fail("Goal", "position", f"must be finite, got {pos.tolist()}")
        object.__setattr__(self, "position", pos)
        _check_str("Goal", "frame", self.frame, MAX_NAME_BYTES, empty=False)
        object.__setattr__(self, "horizon_s",
                           _check_float("Goal", "horizon_s", self.horizon_s, positive=True))
        object.__setattr__(self, "goal_id",
                           _check_int("Goal", "goal_id", self.goal_id, 0, _UINT64_MAX))

    def _body(self) -> tuple[int, list[bytes]]:
        return 0, [_name_bytes(self.robot.encode()), _name_bytes(self.arm.encode()),
                   _name_bytes(self.frame.encode()), _U64.pack(self.goal_id),
                   self.position.astype(_F8).tobytes(), _F64.pack(self.horizon_s)]

    @classmethod
    def _parse(cls, r: _Reader, flags: int, head: dict[str, Any]) -> Goal:
        robot, arm, frame = r.name("robot"), r.name("arm"), r.name("frame")
        goal_id = r.u64("goal id")
        pos = r.array(_F8, 3, "position")
        horizon = r.f64("horizon")
        return _build(cls, robot=robot, arm=arm, position=pos, frame=frame, horizon_s=horizon,
                      goal_id=goal_id, **head)


@_register
@dataclass(frozen=True, kw_only=True, eq=False)
class GoalResult(Message):
    """The outcome of a :class:`Goal`.

    Body layout: robot (name) | goal id u64 | final distance f64 | reason (text).
    Flags: bit 0 reached.

    Attributes:
        robot: Robot name.
        goal_id: The goal's identifier.
        reached: True if the goal was reached within tolerance.
        final_distance_m: End-effector distance to the goal when it finished [m], >= 0.
        reason: Why it failed (or ``""``).
    """

    TYPE_ID: ClassVar[int] = 8
    FLAGS_MASK: ClassVar[int] = 0b1

    robot: str
    goal_id: int
    reached: bool
    final_distance_m: float
    reason: str = ""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_key_name("GoalResult", "robot", self.robot)
        object.__setattr__(self, "goal_id",
                           _check_int("GoalResult", "goal_id", self.goal_id, 0, _UINT64_MAX))
        object.__setattr__(self, "reached", _check_bool("GoalResult", "reached", self.reached))
        d = _check_float("GoalResult", "final_distance_m", self.final_distance_m)
        if d < 0.0:
            raise _fail("GoalResult", "final_distance_m", f"must be >= 0, got {d}")
        object.__setattr__(self, "final_distance_m", d)
        _check_str("GoalResult", "reason", self.reason, MAX_TEXT_BYTES, empty=True)

    def _body(self) -> tuple[int, list[bytes]]:
        return int(self.reached), [_name_bytes(self.robot.encode()), _U64.pack(self.goal_id),
                                   _F64.pack(self.final_distance_m),
                                   _text_bytes(self.reason.encode())]

    @classmethod
    def _parse(cls, r: _Reader, flags: int, head: dict[str, Any]) -> GoalResult:
        robot = r.name("robot")
        goal_id = r.u64("goal id")
        dist = r.f64("final distance")
        reason = r.text("reason")
        return _build(cls, robot=robot, goal_id=goal_id, reached=bool(flags & 1),
                      final_distance_m=dist, reason=reason, **head)


@_register
@dataclass(frozen=True, kw_only=True, eq=False)
class GripperCommand(Message):
    """Open or close a robot's gripper.

    Body layout: robot (name). Flags: bit 0 close.

    Attributes:
        robot: Robot name.
        close: True to close, False to open.
    """

    TYPE_ID: ClassVar[int] = 9
    FLAGS_MASK: ClassVar[int] = 0b1

    robot: str
    close: bool

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_key_name("GripperCommand", "robot", self.robot)
        object.__setattr__(self, "close", _check_bool("GripperCommand", "close", self.close))

    def _body(self) -> tuple[int, list[bytes]]:
        return int(self.close), [_name_bytes(self.robot.encode())]

    @classmethod
    def _parse(cls, r: _Reader, flags: int, head: dict[str, Any]) -> GripperCommand:
        return _build(cls, robot=r.name("robot"), close=bool(flags & 1), **head)


@_register
@dataclass(frozen=True, kw_only=True, eq=False)
class EStop(Message):
    """Engage or release the emergency stop (its key says whether globally or for one robot).

    Body layout: reason (text). Flags: bit 0 engage.

    Attributes:
        engage: True to engage, False to release.
        reason: Why (shown in logs and the run summary).
    """

    TYPE_ID: ClassVar[int] = 10
    FLAGS_MASK: ClassVar[int] = 0b1

    engage: bool
    reason: str = ""

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "engage", _check_bool("EStop", "engage", self.engage))
        _check_str("EStop", "reason", self.reason, MAX_TEXT_BYTES, empty=True)

    def _body(self) -> tuple[int, list[bytes]]:
        return int(self.engage), [_text_bytes(self.reason.encode())]

    @classmethod
    def _parse(cls, r: _Reader, flags: int, head: dict[str, Any]) -> EStop:
        return _build(cls, engage=bool(flags & 1), reason=r.text("reason"), **head)


_NODE_STATS = struct.Struct("<dQQQddd")


@_register
@dataclass(frozen=True, kw_only=True, eq=False)
class NodeStats(Message):
    """A node's loop statistics, published periodically (the node is the ``sender``).

    Body layout: rate f64 | ticks u64 | overruns u64 | decode errors u64 | cycle p50 f64
    | cycle p99 f64 | uptime f64 | counters: count u8, then (name, count u64) each.

    Attributes:
        rate_hz: Measured loop rate [Hz].
        ticks: Loop iterations since start.
        overruns: Iterations that overran their period.
        decode_errors: Messages this node rejected.
        cycle_p50_s: Median loop body duration [s].
        cycle_p99_s: 99th-percentile loop body duration [s].
        uptime_s: Time since the node started [s].
        counters: Named counters (e.g. messages published per key), sorted ``(name, count)``.
    """

    TYPE_ID: ClassVar[int] = 11

    rate_hz: float = 0.0
    ticks: int = 0
    overruns: int = 0
    decode_errors: int = 0
    cycle_p50_s: float = 0.0
    cycle_p99_s: float = 0.0
    uptime_s: float = 0.0
    counters: tuple[tuple[str, int], ...] = ()

    def __post_init__(self) -> None:
        super().__post_init__()
        for f in ("rate_hz", "cycle_p50_s", "cycle_p99_s", "uptime_s"):
            v = _check_float("NodeStats", f, getattr(self, f))
            if v < 0.0:
                raise _fail("NodeStats", f, f"must be >= 0, got {v}")
            object.__setattr__(self, f, v)
        for f in ("ticks", "overruns", "decode_errors"):
            object.__setattr__(self, f, _check_int("NodeStats", f, getattr(self, f), 0,
                                                   _UINT64_MAX))
        object.__setattr__(self, "counters",
                           _check_counters("NodeStats", "counters", self.counters))

    def _body(self) -> tuple[int, list[bytes]]:
        return 0, [_NODE_STATS.pack(self.rate_hz, self.ticks, self.overruns, self.decode_errors,
                                    self.cycle_p50_s, self.cycle_p99_s, self.uptime_s),
                   _counters_bytes(self.counters)]

    @classmethod
    def _parse(cls, r: _Reader, flags: int, head: dict[str, Any]) -> NodeStats:
        rate, ticks, overruns, errors, p50, p99, up = r.unpack(_NODE_STATS, "statistics")
        return _build(cls, rate_hz=rate, ticks=ticks, overruns=overruns, decode_errors=errors,
                      cycle_p50_s=p50, cycle_p99_s=p99, uptime_s=up,
                      counters=r.counters("counters"), **head)


# -- encode / decode ---------------------------------------------------------------------------


def encode(msg: Message, *, t_ns: int | None = None, seq: int | None = None,
           sender: str | None = None) -> bytes:
    """Encode ``msg`` for the bus, optionally overriding its header fields.

    Publishers pass ``t_ns``, ``seq`` and ``sender`` to stamp a message without rebuilding it.

    Args:
        msg: The message.
        t_ns: Overrides ``msg.t_ns`` [ns], int64.
        seq: Overrides ``msg.seq``, uint64.
        sender: Overrides ``msg.sender``; must be a valid node name.

    Returns:
        The payload, at most :data:`MAX_PAYLOAD` bytes.

    Raises:
        MessageError: An override is out of range, or the payload would exceed
            :data:`MAX_PAYLOAD`.
    """
    cls = type(msg)
    owner = cls.__name__
    if cls.TYPE_ID not in MESSAGE_TYPES or MESSAGE_TYPES[cls.TYPE_ID] is not cls:
        raise MessageError(f"{owner} is not a registered message type")
    if sender is None:
        sender = msg.sender
    else:
        _check_key_name(owner, "sender", sender, empty=True)
    sender_raw = sender.encode("utf-8")
    flags, parts = msg._body()
    try:
        head = _HEADER.pack(_MAGIC, cls.TYPE_ID, cls.VERSION, flags, len(sender_raw),
                            msg.t_ns if t_ns is None else t_ns, msg.seq if seq is None else seq)
    except struct.error as e:
        raise MessageError(f"{owner} header out of range (t_ns int64, seq uint64, t_ns={t_ns}, "
                           f"seq={seq}): {e}") from e
    data = b"".join([head, sender_raw, *parts])
    if len(data) > MAX_PAYLOAD:
        raise MessageError(f"{owner} encodes to {len(data)} bytes, over the {MAX_PAYLOAD}-byte "
                           "payload cap")
    return data


def _decode(data: bytes | bytearray | memoryview, expected: type[Message] | None) -> Message:
    if len(data) > MAX_PAYLOAD:
        name = expected.__name__ if expected else "unknown"
        raise MessageDecodeError(name, "oversized", f"{len(data)} bytes, over the "
                                                    f"{MAX_PAYLOAD}-byte cap")
    buf = data if isinstance(data, bytes) else bytes(data)
    if len(buf) < HEADER_SIZE:
        name = expected.__name__ if expected else "unknown"
        raise MessageDecodeError(name, "truncated", f"{len(buf)} bytes, shorter than the "
                                                    f"{HEADER_SIZE}-byte header")
    magic, type_id, version, flags, sender_len, t_ns, seq = _HEADER.unpack_from(buf, 0)
    if magic != _MAGIC:
        name = expected.__name__ if expected else "unknown"
        raise MessageDecodeError(name, "bad_magic", f"starts with {magic!r}, not {_MAGIC!r}")
    cls = MESSAGE_TYPES.get(type_id)
    if cls is None:
        known = ", ".join(f"{i} {c.__name__}" for i, c in sorted(MESSAGE_TYPES.items()))
        raise MessageDecodeError(expected.__name__ if expected else "unknown", "unknown_type",
                                 f"type id {type_id} is not known ({known})")
    owner = cls.__name__
    if expected is not None and cls is not expected:
        raise MessageDecodeError(expected.__name__, "wrong_type",
                                 f"got a {owner} message (type id {type_id}), "
                                 f"expected {expected.__name__}")
    if version != cls.VERSION:
        raise MessageDecodeError(owner, "unknown_version",
                                 f"version {version}, this build reads version {cls.VERSION}")
    if flags & ~cls.FLAGS_MASK:
        raise MessageDecodeError(owner, "bad_value", f"flags {flags:#04x} set bits outside "
                                                     f"{cls.FLAGS_MASK:#04x}")
    end = HEADER_SIZE + sender_len
    r = _Reader(buf, end, owner)
    if end > len(buf):
        raise r.fail("truncated", f"sender needs {sender_len} bytes at offset {HEADER_SIZE}, "
                                  f"payload has {len(buf)}")
    head = {"t_ns": t_ns, "seq": seq, "sender": r._utf8(buf[HEADER_SIZE:end], "sender")}
    try:
        msg = cls._parse(r, flags, head)
    except MessageError as e:
        raise MessageDecodeError(owner, "bad_value", str(e)) from e
    if r.off != len(buf):
        raise MessageDecodeError(owner, "trailing", f"{len(buf) - r.off} bytes after the end "
                                                    f"of the message at offset {r.off}")
    return msg


@overload
def decode(data: bytes | bytearray | memoryview, expected: type[M],
           stats: DecodeStats | None = None) -> M: ...


@overload
def decode(data: bytes | bytearray | memoryview, expected: None = None,
           stats: DecodeStats | None = None) -> Message: ...


def decode(data: bytes | bytearray | memoryview, expected: type[Message] | None = None,
           stats: DecodeStats | None = None) -> Message:
    """Decode one payload written by :func:`encode`.

    Args:
        data: The payload.
        expected: If given, the payload must hold this message type (else ``wrong_type``).
        stats: If given, a rejection is counted here before it is raised.

    Returns:
        The message, an instance of ``expected`` when given. Its arrays are read-only.

    Raises:
        MessageDecodeError: The payload is not a valid message; ``reason`` says why.
    """
    try:
        return _decode(data, expected)
    except MessageDecodeError as e:
        if stats is not None:
            stats.record(e.reason)
        raise
