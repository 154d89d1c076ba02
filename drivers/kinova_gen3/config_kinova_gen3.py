"""Config of the Kinova Gen3 driver (registered type ``kinova_gen3``, Kortex API over Ethernet).

Values and defaults from Kinova's Kortex Python examples (``Kinovarobotics/kortex``
``api_python/examples/utilities.py``, ``108-Gen3_torque_control/01-torque_control_cyclic.py``) and
ros2_kortex: the arm answers on TCP 10000 (sessions, high-level commands) and UDP 10001
(BaseCyclic, the 1 kHz low-level loop); factory address 192.168.1.10.
"""

from __future__ import annotations

import ipaddress
import math
import re
from dataclasses import dataclass

from xcontrol.control.driver import DriverConfig
from xcontrol.errors import ConfigError

#: Servoing modes this driver can run: ``low_level`` (Kortex LOW_LEVEL_SERVOING, joint positions
#: each cycle over UDP), ``high_level`` (SINGLE_LEVEL_SERVOING, joint speeds through the base's
#: own loop) and ``passive`` (SINGLE_LEVEL_SERVOING in admittance: state only, hand-guided).
SERVOING_MODES: tuple[str, ...] = ("low_level", "high_level", "passive")
#: Which implementation of the Kortex surface the driver talks to.
SDKS: tuple[str, ...] = ("kortex_api", "simulated")
#: Kortex admittance modes (``Base.AdmittanceMode``) usable for ``servoing: passive``.
ADMITTANCE_MODES: tuple[str, ...] = ("joint", "cartesian", "null_space")
#: Kortex's high-level API takes joint speed commands at up to 40 Hz ("The high level API is
#: still running at 40Hz", Kinova, github.com/Kinovarobotics/Kinova-kortex2_Gen3_G3L/issues/13).
MAX_HIGH_LEVEL_RATE_HZ = 40.0
#: Shortest robot-side watchdog accepted [ms]. Kortex documents no firmware minimum for
#: ``connection_inactivity_timeout`` (api_python/doc/markdown/messages/Session/
#: CreateSessionInfo.md); the Python SDK's ``SessionManager`` sends a KeepAlive only after 150 ms
#: without traffic (kortex_api/SessionManager.py, ``m_keepAliveInterval_ms = 150``), so a shorter
#: timeout could stop an idle session between two keep-alives.
MIN_CONNECTION_TIMEOUT_MS = 200
_ENV_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _in_range(value: float, lo: float, hi: float, *, lo_open: bool = False) -> bool:
    if not math.isfinite(value):
        return False
    return (lo < value if lo_open else lo <= value) and value <= hi


@dataclass(frozen=True, kw_only=True)
class KinovaGen3Config(DriverConfig):
    """How to reach and drive one Kinova Gen3 arm.

    Attributes:
        ip: The arm's IPv4 address (factory default 192.168.1.10; the PC needs a static address
            in the same /24 subnet).
        tcp_port: Kortex TCP port for sessions and high-level commands (10000).
        udp_port: Kortex UDP port of the BaseCyclic 1 kHz loop (10001).
        username: Kortex user.
        password_env: Environment variable holding the password (never the password in YAML).
        servoing: ``low_level`` (joint positions each cycle over UDP, what xcontrol's host
            expects), ``high_level`` (joint speeds through the base's own loop, at most
            ``high_level_rate_hz``) or ``passive`` (state only, the arm in Kortex admittance so
            it can be guided by hand; nothing is ever commanded).
        sdk: ``kortex_api`` (Kinova's wheel, installed separately) or ``simulated`` (the shipped
            in-process simulation of the Kortex surface, no arm needed).
        session_inactivity_timeout_ms: Kortex session timeout [ms] (examples: 10000).
        connection_inactivity_timeout_ms: The robot-side watchdog [ms]: the arm stops the
            movements of a session that sends nothing for this long. Kortex's example value
            2000 ms is long for teleoperation; the default 500 ms leaves the SDK's keep-alive
            thread (150 ms, it shares the interpreter with the control loop) headroom, the
            bound is :data:`MIN_CONNECTION_TIMEOUT_MS`.
        gripper: A Robotiq 2F-85 is attached (commanded through the Kortex API).
        connect_timeout_s: How long connect waits for the arm's TCP port and each session
            answer [s], so a wrong address fails in seconds.
        cyclic_timeout_ms: Reply timeout of one BaseCyclic refresh [ms] (Kortex's cyclic
            example uses 3 ms at 1 kHz).
        max_lost_frames: Consecutive BaseCyclic refreshes without a reply before a command
            fails with a DriverError [-] (a single lost UDP frame is not a fault).
        start_tolerance_rad: The first command after connect (or after a cleared fault) must
            be within this of the measured position on every joint [rad].
        high_level_rate_hz: Joint speed commands sent per second at most in ``high_level``
            [Hz], in (0, 40].
        speed_gain_per_s: ``high_level`` position-error feedback gain [1/s]: speed =
            trajectory speed + gain x (commanded - measured position).
        admittance: Kortex admittance mode of ``passive``: ``joint``, ``cartesian`` or
            ``null_space``.
        gripper_speed_percent: Gripper speed of a low-level (cyclic) gripper command [%].
        gripper_force_percent: Gripper force limit of a low-level gripper command [%].
        sim_initial_q: ``sdk: simulated`` only: start positions, one per joint [rad]
            (default: all zero).
        sim_lag_s: ``sdk: simulated`` only: first-order time constant of the simulated
            actuators' position loop [s].
    """

    ip: str = "192.168.1.10"
    tcp_port: int = 10000
    udp_port: int = 10001
    username: str = "admin"
    password_env: str = "KINOVA_PASSWORD"
    servoing: str = "low_level"
    sdk: str = "kortex_api"
    session_inactivity_timeout_ms: int = 10000
    connection_inactivity_timeout_ms: int = 500
    gripper: bool = True
    connect_timeout_s: float = 3.0
    cyclic_timeout_ms: int = 3
    max_lost_frames: int = 10
    start_tolerance_rad: float = 0.02
    high_level_rate_hz: float = MAX_HIGH_LEVEL_RATE_HZ
    speed_gain_per_s: float = 5.0
    admittance: str = "joint"
    gripper_speed_percent: float = 50.0
    gripper_force_percent: float = 50.0
    sim_initial_q: tuple[float, ...] | None = None
    sim_lag_s: float = 0.02

    def __post_init__(self) -> None:
        try:
            ipaddress.IPv4Address(self.ip)
        except ValueError as e:
            raise ConfigError(f"kinova_gen3.ip: {self.ip!r} is not an IPv4 address (factory "
                              "default 192.168.1.10)") from e
        for key in ("tcp_port", "udp_port"):
            port = getattr(self, key)
            if not 1 <= port <= 65535:
                raise ConfigError(f"kinova_gen3.{key}: {port} is not a port (1..65535)")
        if self.tcp_port == self.udp_port:
            raise ConfigError(f"kinova_gen3: tcp_port and udp_port are both {self.tcp_port}; "
                              "Kortex uses 10000 (TCP) and 10001 (UDP)")
        if not self.username:
            raise ConfigError("kinova_gen3.username: must not be empty")
        if not _ENV_RE.fullmatch(self.password_env):
            raise ConfigError(f"kinova_gen3.password_env: {self.password_env!r} is not an "
                              "environment variable name (the password itself never goes in "
                              "the config)")
        if self.servoing not in SERVOING_MODES:
            raise ConfigError(f"kinova_gen3.servoing: {self.servoing!r} is not one of "
                              f"{', '.join(SERVOING_MODES)}")
        if self.sdk not in SDKS:
            raise ConfigError(f"kinova_gen3.sdk: {self.sdk!r} is not one of {', '.join(SDKS)}")
        if not 1000 <= self.session_inactivity_timeout_ms <= 3_600_000:
            raise ConfigError(f"kinova_gen3.session_inactivity_timeout_ms: must be in "
                              f"[1000, 3600000] [ms], got {self.session_inactivity_timeout_ms}")
        lo = MIN_CONNECTION_TIMEOUT_MS
        if not lo <= self.connection_inactivity_timeout_ms <= 60_000:
            hint = (" (it looks like seconds; the unit is ms)"
                    if self.connection_inactivity_timeout_ms < 20 else "")
            raise ConfigError(f"kinova_gen3.connection_inactivity_timeout_ms: must be in "
                              f"[{lo}, 60000] [ms], got {self.connection_inactivity_timeout_ms}"
                              f"{hint}")
        if self.connection_inactivity_timeout_ms >= self.session_inactivity_timeout_ms:
            raise ConfigError(f"kinova_gen3.connection_inactivity_timeout_ms: "
                              f"{self.connection_inactivity_timeout_ms} must be below "
                              f"session_inactivity_timeout_ms "
                              f"{self.session_inactivity_timeout_ms} [ms]")
        if not _in_range(self.connect_timeout_s, 0.1, 30.0):
            raise ConfigError(f"kinova_gen3.connect_timeout_s: must be in [0.1, 30] [s], got "
                              f"{self.connect_timeout_s}")
        if not 1 <= self.cyclic_timeout_ms <= 100:
            raise ConfigError(f"kinova_gen3.cyclic_timeout_ms: must be in [1, 100] [ms], got "
                              f"{self.cyclic_timeout_ms}")
        if not 1 <= self.max_lost_frames <= 1000:
            raise ConfigError(f"kinova_gen3.max_lost_frames: must be in [1, 1000], got "
                              f"{self.max_lost_frames}")
        if not _in_range(self.start_tolerance_rad, 0.0, 0.2, lo_open=True):
            hint = " (it looks like degrees; the unit is rad)" if self.start_tolerance_rad > 0.2 \
                else ""
            raise ConfigError(f"kinova_gen3.start_tolerance_rad: must be in (0, 0.2] [rad], got "
                              f"{self.start_tolerance_rad}{hint}")
        if not _in_range(self.high_level_rate_hz, 0.0, MAX_HIGH_LEVEL_RATE_HZ, lo_open=True):
            raise ConfigError(f"kinova_gen3.high_level_rate_hz: must be in (0, "
                              f"{MAX_HIGH_LEVEL_RATE_HZ:g}] [Hz] (Kortex accepts joint speed "
                              f"commands at up to 40 Hz), got {self.high_level_rate_hz}")
        if not _in_range(self.speed_gain_per_s, 0.0, 40.0):
            raise ConfigError(f"kinova_gen3.speed_gain_per_s: must be in [0, 40] [1/s], got "
                              f"{self.speed_gain_per_s}")
        if self.admittance not in ADMITTANCE_MODES:
            raise ConfigError(f"kinova_gen3.admittance: {self.admittance!r} is not one of "
                              f"{', '.join(ADMITTANCE_MODES)}")
        for key in ("gripper_speed_percent", "gripper_force_percent"):
            v = getattr(self, key)
            if not _in_range(v, 0.0, 100.0, lo_open=True):
                raise ConfigError(f"kinova_gen3.{key}: must be in (0, 100] [%], got {v}")
        if self.sim_initial_q is not None and not all(math.isfinite(x)
                                                      for x in self.sim_initial_q):
            raise ConfigError(f"kinova_gen3.sim_initial_q: must be finite [rad], got "
                              f"{list(self.sim_initial_q)}")
        if self.sim_initial_q is not None and any(abs(x) > 2.0 * math.pi
                                                  for x in self.sim_initial_q):
            raise ConfigError(f"kinova_gen3.sim_initial_q: {list(self.sim_initial_q)} has a "
                              "value beyond one turn; the unit is rad, not degrees")
        if not _in_range(self.sim_lag_s, 0.0, 1.0):
            raise ConfigError(f"kinova_gen3.sim_lag_s: must be in [0, 1] [s], got "
                              f"{self.sim_lag_s}")
