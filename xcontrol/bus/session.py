"""Zenoh sessions from YAML, latest-value subscribers and typed, stamping publishers.

The ``bus:`` section of an xcontrol config becomes a :class:`BusConfig`::

    bus:
      mode: peer                         # peer | client
      listen: [tcp/127.0.0.1:7450]       # default: loopback only
      connect: []                        # other hosts only by explicit endpoints
      namespace: xcontrol
      multicast_scouting: false          # default false: never announce robots on the LAN
      gossip: true                       # peers learn each other through connected peers

By default a session listens on loopback only and multicast scouting is off, so a default run is
invisible from the network. Peers meet through gossip: a node joining a deployment connects to
the deployment's listen endpoint and listens on an ephemeral loopback port
(:meth:`BusConfig.joining`), and the peers then connect to each other directly. (A peer that does
not listen is reachable by nobody but the peer it connected to: peers do not relay between
other peers.)

Receivers of control streams use :class:`LatestValue` (a ring of one); event receivers such as
the e-stop use :class:`Subscriber` (a decoding callback). :class:`Publisher` stamps every message
with the sender's monotonic clock, a sequence number and the node name.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import zenoh

from xcontrol.bus import messages as msgs
from xcontrol.bus import qos as qos_presets
from xcontrol.bus.keys import DEFAULT_NAMESPACE, Keys, validate_name, validate_namespace
from xcontrol.bus.messages import DecodeStats, Message, MessageDecodeError, decode, encode
from xcontrol.bus.qos import QoS
from xcontrol.errors import BusError, ConfigError

logger = logging.getLogger(__name__)

#: Port of the default listen endpoint. (Zenoh routers and zenoh-bridge-ros2dds default to 7447;
#: a different port lets both run on one host.)
DEFAULT_PORT = 7450
DEFAULT_LISTEN = f"tcp/127.0.0.1:{DEFAULT_PORT}"
MODES: tuple[str, ...] = ("peer", "client")
CONFIG_KEYS: tuple[str, ...] = ("mode", "listen", "connect", "namespace", "multicast_scouting",
                                "gossip")

_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_ENDPOINT_RE = re.compile(r"(?P<proto>[a-z\-]+)/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+)"
                          r":(?P<port>[0-9]{1,5})")
_UNIX_RE = re.compile(r"unixsock-stream/(?P<path>[^?#]+)")
_HOSTNAME_RE = re.compile(r"[A-Za-z0-9]([A-Za-z0-9\-]{0,61}[A-Za-z0-9])?"
                          r"(\.[A-Za-z0-9]([A-Za-z0-9\-]{0,61}[A-Za-z0-9])?)*")
_ENDPOINT_FORMS = ("tcp/<ip>:<port>, udp/<ip>:<port>, tls/<host>:<port>, quic/<host>:<port>, "
                   "ws/<host>:<port> (IPv6 as [addr]), unixsock-stream/<path>")

M = TypeVar("M", bound=Message)


@dataclass(frozen=True)
class Endpoint:
    """A parsed Zenoh endpoint.

    Attributes:
        protocol: ``tcp``, ``udp``, ``tls``, ``quic``, ``ws`` or ``unixsock-stream``.
        host: IP address or host name (IPv6 without brackets); the socket path for
            ``unixsock-stream``.
        port: TCP/UDP port, ``None`` for ``unixsock-stream``.
    """

    protocol: str
    host: str
    port: int | None

    def __str__(self) -> str:
        if self.port is None:
            return f"{self.protocol}/{self.host}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.protocol}/{host}:{self.port}"

    @property
    def is_loopback(self) -> bool:
        """Whether only this host can reach the endpoint."""
        if self.port is None or self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False

    @property
    def is_wildcard(self) -> bool:
        """Whether the endpoint listens on every interface (``0.0.0.0`` or ``[::]``)."""
        try:
            return ipaddress.ip_address(self.host).is_unspecified
        except ValueError:
            return False


def parse_endpoint(text: object, where: str = "endpoint") -> Endpoint:
    """Parse and check one endpoint string.

    Args:
        text: E.g. ``"tcp/127.0.0.1:7450"``, ``"tcp/[::1]:7450"``, ``"tcp/robot.local:7447"``.
        where: The config key, for the error message (``"bus.listen[0]"``).

    Returns:
        The endpoint.

    Raises:
        ConfigError: ``text`` is not an endpoint of a supported protocol, the address is not
            an IP address or host name, or the port is above 65535.
    """
    if not isinstance(text, str):
        raise ConfigError(f"{where}: expected an endpoint string ({_ENDPOINT_FORMS}), "
                          f"got {type(text).__name__} {text!r}")
    m = _UNIX_RE.fullmatch(text)
    if m:
        return Endpoint("unixsock-stream", m["path"], None)
    m = _ENDPOINT_RE.fullmatch(text)
    if not m or m["proto"] not in _IP_PROTOCOLS:
        raise ConfigError(f"{where}: {text!r} is not an endpoint; expected one of "
                          f"{_ENDPOINT_FORMS}")
    host = m["host"]
    if host.startswith("["):
        try:
            ip = ipaddress.ip_address(host[1:-1])
        except ValueError as e:
            raise ConfigError(f"{where}: {text!r} has an invalid IPv6 address {host}") from e
        if ip.version != 6:
            raise ConfigError(f"{where}: {text!r}: brackets are for IPv6 addresses only")
        host = host[1:-1]
    elif re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError as e:
            raise ConfigError(f"{where}: {text!r} has an invalid IPv4 address {host!r}") from e
    elif not _HOSTNAME_RE.fullmatch(host):
        raise ConfigError(f"{where}: {text!r} has an invalid host name {host!r}")
    port = int(m["port"])
    if port > 65535:
        raise ConfigError(f"{where}: {text!r} has port {port}, valid ports are 0..65535")
    return Endpoint(m["proto"], host, port)


@dataclass(frozen=True, kw_only=True)
class BusConfig:
    """Validated Zenoh session settings (the ``bus:`` section of a config).

    Attributes:
        mode: ``"peer"`` (default) or ``"client"`` (connects to a router or peer only).
        listen: Endpoints to listen on; default ``(DEFAULT_LISTEN,)`` in peer mode, ``()`` in
            client mode (which cannot listen). Port 0 picks a free port.
        connect: Endpoints to connect to (other hosts only this way).
        namespace: Prefix of every key (see :class:`~xcontrol.bus.keys.Keys`).
        multicast_scouting: Announce and discover peers by UDP multicast on the LAN.
        gossip: Let connected peers tell each other about more peers.
    """

    mode: str = "peer"
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] = ()
    namespace: str = DEFAULT_NAMESPACE
    multicast_scouting: bool = False
    gossip: bool = True

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"bus.mode: {self.mode!r} is not a mode; valid: "
                              f"{', '.join(MODES)}")
        if self.listen is None:
            object.__setattr__(self, "listen", (DEFAULT_LISTEN,) if self.mode == "peer" else ())
        for key in ("listen", "connect"):
            value = getattr(self, key)
            if isinstance(value, str) or not isinstance(value, (list, tuple)):
                raise ConfigError(f"bus.{key}: expected a list of endpoints, got "
                                  f"{type(value).__name__} {value!r}")
            object.__setattr__(self, key, tuple(value))
            for i, text in enumerate(value):
                ep = parse_endpoint(text, f"bus.{key}[{i}]")
                if key == "connect" and ep.port == 0:
                    raise ConfigError(f"bus.connect[{i}]: {text!r} has port 0; a connect "
                                      "endpoint needs the peer's real port (1..65535)")
                if key == "connect" and ep.is_wildcard:
                    raise ConfigError(f"bus.connect[{i}]: {text!r} is a wildcard address; "
                                      "connect to a concrete host")
        if self.mode == "client":
            if self.listen:
                raise ConfigError(f"bus.listen: {list(self.listen)} given in client mode; a "
                                  "client only connects (use mode: peer to listen)")
            if not self.connect:
                raise ConfigError("bus.connect: client mode needs at least one endpoint to "
                                  "connect to")
        for key in ("multicast_scouting", "gossip"):
            if not isinstance(getattr(self, key), bool):
                raise ConfigError(f"bus.{key}: expected true or false, got "
                                  f"{getattr(self, key)!r}")
        if not self.listen and not self.connect and not self.multicast_scouting:
            raise ConfigError("bus: no listen or connect endpoint and multicast scouting off; "
                              "this session could reach no other node")
        try:
            validate_namespace(self.namespace)
        except BusError as e:
            raise ConfigError(f"bus.namespace: {e}") from e

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | None, source: str | None = None) -> BusConfig:
        """Build from a parsed YAML mapping (``None`` or ``{}`` gives the defaults).

        Args:
            data: The ``bus:`` mapping.
            source: Where it came from (e.g. ``"configs/demo.yaml"``), prefixed to errors.

        Raises:
            ConfigError: An unknown key, a value of the wrong type or an invalid endpoint; the
                message names the key (and ``source``).
        """
        try:
            if data is None:
                data = {}
            if not isinstance(data, Mapping):
                raise ConfigError(f"bus: expected a mapping with keys {', '.join(CONFIG_KEYS)}, "
                                  f"got {type(data).__name__}")
            unknown = sorted(str(k) for k in data if k not in CONFIG_KEYS)
            if unknown:
                raise ConfigError(f"bus: unknown key(s) {', '.join(map(repr, unknown))}; valid "
                                  f"keys: {', '.join(CONFIG_KEYS)}")
            return cls(**{str(k): v for k, v in data.items()})
        except ConfigError as e:
            if source is None:
                raise
            raise ConfigError(f"{source}: {e}") from e

    @property
    def keys(self) -> Keys:
        """The key expressions of this config's namespace."""
        return Keys(self.namespace)

    def joining(self) -> BusConfig:
        """The config of another session (a node) joining the sessions opened with this one.

        It connects to this config's listen endpoints (a wildcard address becomes loopback)
        and its connect endpoints and, in peer mode, listens on an ephemeral loopback port so
        that the other peers can reach it directly.

        Raises:
            ConfigError: There is nothing to connect to (no listen endpoint with a fixed port
                and no connect endpoint).
        """
        own_listen = self.listen or ()
        connect: list[str] = []
        for text in own_listen:
            ep = parse_endpoint(text)
            if ep.port == 0:
                continue
            if ep.is_wildcard:
                ep = Endpoint(ep.protocol, "::1" if ":" in ep.host else "127.0.0.1", ep.port)
            connect.append(str(ep))
        connect += [c for c in self.connect if c not in connect]
        if not connect:
            raise ConfigError("bus: cannot derive a node's config: no listen endpoint with a "
                              f"fixed port and no connect endpoint (listen={list(own_listen)})")
        listen = ("tcp/127.0.0.1:0",) if self.mode == "peer" else ()
        return BusConfig(mode=self.mode, listen=listen, connect=tuple(connect),
                         namespace=self.namespace, multicast_scouting=self.multicast_scouting,
                         gossip=self.gossip)

    def to_zenoh(self) -> zenoh.Config:
        """The equivalent ``zenoh.Config``."""
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("listen/endpoints", json.dumps(list(self.listen or ())))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        conf.insert_json5("scouting/gossip/enabled", json.dumps(self.gossip))
        # Return from open once the explicit endpoints are connected instead of spending up to
        # scouting/delay (500 ms) on peers learnt by gossip; those connect in the background.
        conf.insert_json5("open/return_conditions/connect_scouted", "false")
        return conf


_log_lock = threading.Lock()
_log_initialised = False


def open_session(cfg: BusConfig) -> zenoh.Session:
    """Open a Zenoh session for ``cfg``; the caller closes it (``with`` or ``close()``).

    Raises:
        BusError: Zenoh refused (e.g. a listen port already in use, or a client that reached
            none of its connect endpoints); the message names the endpoints.
    """
    global _log_initialised
    with _log_lock:
        if not _log_initialised:
            zenoh.init_log_from_env_or("error")
            _log_initialised = True
    exposed = [t for t in (cfg.listen or ()) if not parse_endpoint(t).is_loopback]
    if exposed:
        logger.warning("bus listens beyond this host on %s", ", ".join(exposed))
    if cfg.multicast_scouting:
        logger.warning("bus multicast scouting is on: this session announces itself on the LAN")
    try:
        session = zenoh.open(cfg.to_zenoh())
    except zenoh.ZError as e:
        raise BusError(f"cannot open Zenoh session (mode {cfg.mode}, listen "
                       f"{list(cfg.listen or ())}, connect {list(cfg.connect)}): {e}") from e
    logger.debug("opened Zenoh session %s (listen %s, connect %s)", session.zid(), cfg.listen,
                 cfg.connect)
    return session


def _declare_subscriber(session: zenoh.Session, key: str,
                        handler: Callable[[zenoh.Sample], None]) -> Any:
    try:
        return session.declare_subscriber(key, handler)
    except zenoh.ZError as e:
        raise BusError(f"cannot subscribe to {key!r}: {e}") from e


def _decode_sample(sample: zenoh.Sample, msg_type: type[M], stats: DecodeStats) -> M | None:
    """The typed message of a PUT sample, or None (deletes; decode errors, counted in
    ``stats`` and logged at debug level)."""
    if sample.kind != zenoh.SampleKind.PUT:
        return None
    try:
        return decode(sample.payload.to_bytes(), msg_type, stats)
    except MessageDecodeError as e:
        logger.debug("%s: %s", sample.key_expr, e)
        return None


class LatestValue(Generic[M]):
    """Keeps the newest valid message of one type from a key expression (a ring of one).

    A message that arrives before the previous one was taken replaces it and counts as
    dropped; a payload that does not decode as ``msg_type`` is counted in ``decode_stats`` and
    leaves the kept value unchanged. Thread-safe: zenoh's thread writes, any thread reads.

    Args:
        session: The session to subscribe on.
        key: Key expression (may contain wildcards).
        msg_type: The message class expected on ``key``.
        clock_ns: Monotonic clock stamping arrivals [ns].
        stats: Counter for rejected payloads (a new one if ``None``).
    """

    def __init__(self, session: zenoh.Session, key: str, msg_type: type[M], *,
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 stats: DecodeStats | None = None) -> None:
        self.key = key
        self.msg_type = msg_type
        self.decode_stats = stats if stats is not None else DecodeStats()
        self._clock_ns = clock_ns
        self._cond = threading.Condition()
        self._latest: M | None = None
        self._latest_ns: int | None = None
        self._fresh = False
        self._received = 0
        self._dropped = 0
        self._sub = _declare_subscriber(session, key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        msg = _decode_sample(sample, self.msg_type, self.decode_stats)
        if msg is None:
            return
        now = self._clock_ns()
        with self._cond:
            if self._fresh:
                self._dropped += 1
            self._latest, self._latest_ns, self._fresh = msg, now, True
            self._received += 1
            self._cond.notify_all()

    def try_get(self) -> M | None:
        """The newest message if one arrived since the last take, else ``None`` (never blocks)."""
        with self._cond:
            if not self._fresh:
                return None
            self._fresh = False
            return self._latest

    def wait(self, timeout_s: float) -> M | None:
        """Like :meth:`try_get`, but wait up to ``timeout_s`` [s] for a message to arrive."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._fresh, timeout_s):
                return None
            self._fresh = False
            return self._latest

    def peek(self) -> M | None:
        """The newest message ever received (taken or not), without taking it."""
        with self._cond:
            return self._latest

    @property
    def received_ns(self) -> int | None:
        """Local clock when the newest message arrived [ns], ``None`` before any."""
        with self._cond:
            return self._latest_ns

    @property
    def received(self) -> int:
        """Valid messages received."""
        with self._cond:
            return self._received

    @property
    def dropped(self) -> int:
        """Valid messages overwritten by a newer one before they were taken."""
        with self._cond:
            return self._dropped

    def close(self) -> None:
        """Stop receiving (a no-op once the session is closed)."""
        self._sub.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub

    def __enter__(self) -> LatestValue[M]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Subscriber(Generic[M]):
    """Calls ``callback(message)`` for every valid message of one type (on a zenoh thread).

    For events that must not be coalesced, such as the e-stop. Keep the callback short; an
    exception it raises is logged and counted in :attr:`callback_errors`.

    Args:
        session: The session to subscribe on.
        key: Key expression (may contain wildcards).
        msg_type: The message class expected on ``key``.
        callback: Called with each decoded message.
        stats: Counter for rejected payloads (a new one if ``None``).
    """

    def __init__(self, session: zenoh.Session, key: str, msg_type: type[M],
                 callback: Callable[[M], None], *, stats: DecodeStats | None = None) -> None:
        self.key = key
        self.msg_type = msg_type
        self.decode_stats = stats if stats is not None else DecodeStats()
        self.callback_errors = 0
        self._callback = callback
        self._sub = _declare_subscriber(session, key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        msg = _decode_sample(sample, self.msg_type, self.decode_stats)
        if msg is None:
            return
        try:
            self._callback(msg)
        except Exception:  # a zenoh thread is a process boundary for the callback
            self.callback_errors += 1
            logger.exception("callback for %s on %s failed", self.msg_type.__name__, self.key)

    def close(self) -> None:
        """Stop receiving (a no-op once the session is closed)."""
        self._sub.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub

    def __enter__(self) -> Subscriber[M]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Publisher(Generic[M]):
    """Publishes messages of one type on one key, stamping ``t_ns``, ``seq`` and ``sender``.

    ``seq`` starts at 0 and grows by one per message; ``t_ns`` is ``clock_ns()`` at the put.
    Thread-safe: concurrent puts go out in ``seq`` order.

    Args:
        session: The session to publish on.
        key: A concrete key (no wildcards).
        msg_type: The message class published on ``key``.
        sender: The publishing node's name.
        qos: Delivery settings (see :mod:`xcontrol.bus.qos`).
        clock_ns: Monotonic clock for ``t_ns`` [ns].
    """

    def __init__(self, session: zenoh.Session, key: str, msg_type: type[M], *, sender: str,
                 qos: QoS, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.key = key
        self.msg_type = msg_type
        self.sender = validate_name(sender, "sender node name")
        self.qos = qos
        self._clock_ns = clock_ns
        self._lock = threading.Lock()
        self._seq = 0
        try:
            self._pub = session.declare_publisher(key, **qos.publisher_options())
        except zenoh.ZError as e:
            raise BusError(f"cannot declare publisher on {key!r}: {e}") from e

    @property
    def next_seq(self) -> int:
        """The ``seq`` the next message will carry (= messages published so far)."""
        with self._lock:
            return self._seq

    def put(self, msg: M) -> int:
        """Stamp, encode and publish ``msg``.

        Returns:
            The ``seq`` it was sent with.

        Raises:
            BusError: ``msg`` is not a ``msg_type``, or zenoh failed to send.
        """
        if type(msg) is not self.msg_type:
            raise BusError(f"publisher on {self.key!r} sends {self.msg_type.__name__}, got "
                           f"{type(msg).__name__}")
        with self._lock:
            seq = self._seq
            data = encode(msg, t_ns=self._clock_ns(), seq=seq, sender=self.sender)
            try:
                self._pub.put(data)
            except zenoh.ZError as e:
                raise BusError(f"cannot publish {self.msg_type.__name__} on {self.key!r}: "
                               f"{e}") from e
            self._seq = seq + 1
        return seq

    def wait_matched(self, timeout_s: float, poll_s: float = 0.002) -> bool:
        """Wait until at least one subscriber matches the key, up to ``timeout_s`` [s].

        One-shot tools (``xcontrol estop``) call this before their single put.

        Returns:
            Whether a subscriber matched in time.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            # The stub says bool; zenoh 1.x returns a MatchingStatus with ``.matching``.
            status: Any = self._pub.matching_status
            if getattr(status, "matching", status):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)

    def close(self) -> None:
        """Undeclare the publisher (a no-op once the session is closed)."""
        self._pub.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub

    def __enter__(self) -> Publisher[M]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def publisher_for(session: zenoh.Session, keys: Keys, robot: str, topic: str, *, sender: str,
                  clock_ns: Callable[[], int] = time.monotonic_ns) -> Publisher[Any]:
    """A :class:`Publisher` for one of a robot's topics with the topic's preset QoS and type.

    Args:
        session: The session to publish on.
        keys: The deployment's keys.
        robot: Robot name.
        topic: One of :data:`~xcontrol.bus.keys.ROBOT_TOPICS`.
        sender: The publishing node's name.
        clock_ns: Monotonic clock for ``t_ns`` [ns].

    Raises:
        BusError: Unknown topic or invalid name.
    """
    if topic not in ROBOT_TOPIC_TYPES:
        raise BusError(f"unknown robot topic {topic!r}; topics: {', '.join(ROBOT_TOPIC_TYPES)}")
    msg_type, preset = ROBOT_TOPIC_TYPES[topic]
    return Publisher(session, keys.robot(robot, topic), msg_type, sender=sender, qos=preset,
                     clock_ns=clock_ns)


#: Message type and QoS preset of each per-robot topic.
ROBOT_TOPIC_TYPES: dict[str, tuple[type[Message], QoS]] = {
    "state": (msgs.JointState, qos_presets.STATE),
    "target": (msgs.JointTarget, qos_presets.TARGET),
    "applied": (msgs.AppliedCommand, qos_presets.STATE),
    "status": (msgs.RobotStatus, qos_presets.STATUS),
    "goal": (msgs.Goal, qos_presets.COMMAND),
    "goal_result": (msgs.GoalResult, qos_presets.COMMAND),
    "gripper": (msgs.GripperCommand, qos_presets.COMMAND),
    "estop": (msgs.EStop, qos_presets.ESTOP),
}
