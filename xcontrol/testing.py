"""Test doubles and helpers shipped with xcontrol, for its own tests and for users' node tests.

:class:`FakeClock` (from :mod:`xcontrol.control.timing`) drives loops deterministically; bus
publishers take a nanosecond clock, e.g. ``clock_ns=lambda: round(fake.now() * 1e9)``.

Bus helpers: :func:`free_port` and :func:`loopback_config` build an isolated Zenoh setup on
127.0.0.1 (multicast scouting off, so parallel test runs never see each other), and
:func:`loopback_sessions` opens a connected group of sessions and closes them afterwards::

    from xcontrol.testing import loopback_sessions

    with loopback_sessions(2) as (a, b):
        ...  # a listens on a free port, b connects to it
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager

import zenoh

from xcontrol.bus.keys import DEFAULT_NAMESPACE
from xcontrol.bus.session import BusConfig, open_session
from xcontrol.control.timing import FakeClock
from xcontrol.errors import BusError

__all__ = ["FakeClock", "free_port", "loopback_config", "loopback_sessions", "wait_connected",
           "wait_until"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the OS's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_config(port: int, *, listen: bool = True,
                    namespace: str = DEFAULT_NAMESPACE) -> BusConfig:
    """A peer config on 127.0.0.1 with multicast scouting off.

    Args:
        port: The port of the first session of the group.
        listen: True for the first session (listens on ``port``); False for the others
            (connect to ``port``, listen on an ephemeral port so peers can mesh).
        namespace: Key namespace.
    """
    hub = BusConfig(listen=(f"tcp/127.0.0.1:{port}",), namespace=namespace)
    return hub if listen else hub.joining()


def wait_until(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.001) -> bool:
    """Poll ``predicate`` until it is true or ``timeout_s`` [s] passes; return its last value."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)


def wait_connected(session: zenoh.Session, peers: int, timeout_s: float = 2.0) -> None:
    """Wait until ``session`` has at least ``peers`` connected peers or routers.

    Raises:
        BusError: Not connected within ``timeout_s`` [s].
    """
    def count() -> int:
        info = session.info
        return len(list(info.peers_zid())) + len(list(info.routers_zid()))

    if not wait_until(lambda: count() >= peers, timeout_s):
        raise BusError(f"session {session.zid()} has {count()} peers after {timeout_s} s, "
                       f"expected {peers}")


@contextmanager
def loopback_sessions(n: int = 2, *, namespace: str = DEFAULT_NAMESPACE,
                      timeout_s: float = 2.0, port: int | None = None
                      ) -> Iterator[list[zenoh.Session]]:
    """Open ``n`` meshed peer sessions on 127.0.0.1 and close them all on exit.

    The first listens on ``port`` (default: a free one), the others join it; on entry every
    session is connected to the ``n - 1`` others.

    Raises:
        BusError: A session failed to open or the mesh did not form within ``timeout_s`` [s].
    """
    if n < 1:
        raise BusError(f"loopback_sessions needs n >= 1, got {n}")
    port = free_port() if port is None else port
    with ExitStack() as stack:
        sessions: list[zenoh.Session] = []
        for i in range(n):
            s = open_session(loopback_config(port, listen=i == 0, namespace=namespace))
            stack.callback(s.close)
            sessions.append(s)
        for s in sessions:
            wait_connected(s, n - 1, timeout_s)
        yield sessions
