"""Config of the Kinova Gen3 driver (registered type ``kinova_gen3``, Kortex API over Ethernet).

Values and defaults from /work/shared/facts/hardware.md 1.3 (Kortex ``api_python`` examples and
ros2_kortex): the arm answers on TCP 10000 (sessions, high-level commands) and UDP 10001
(BaseCyclic, the 1 kHz low-level loop); factory address 192.168.1.10.
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass

from xcontrol.control.driver import DriverConfig
from xcontrol.errors import ConfigError

#: Servoing modes this driver can run (Kortex ``ServoingMode``).
SERVOING_MODES: tuple[str, ...] = ("low_level", "high_level")
_ENV_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


@dataclass(frozen=True, kw_only=True)
class KinovaGen3Config(DriverConfig):
    """How to reach and drive one Kinova Gen3 arm.

    Attributes:
        ip: The arm's IPv4 address (factory default 192.168.1.10; the PC needs a static address
            in the same subnet).
        tcp_port: Kortex TCP port for sessions and high-level commands (10000).
        udp_port: Kortex UDP port of the BaseCyclic 1 kHz loop (10001).
        username: Kortex user.
        password_env: Environment variable holding the password (never the password in YAML).
        servoing: ``low_level`` (joint positions each cycle over UDP, what xcontrol's host
            expects) or ``high_level`` (joint speeds through the base's own loop).
        session_inactivity_timeout_ms: Kortex session timeout [ms] (examples: 10000).
        connection_inactivity_timeout_ms: The robot-side watchdog [ms]: the arm stops when no
            command arrives for this long (Kortex default 2000 ms is long for teleoperation;
            set it as low as the firmware accepts, reliability.md row 17).
        gripper: A Robotiq 2F-85 is attached (commanded through the Kortex API).
    """

    ip: str = "192.168.1.10"
    tcp_port: int = 10000
    udp_port: int = 10001
    username: str = "admin"
    password_env: str = "KINOVA_PASSWORD"
    servoing: str = "low_level"
    session_inactivity_timeout_ms: int = 10000
    connection_inactivity_timeout_ms: int = 2000
    gripper: bool = True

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
        if not 1000 <= self.session_inactivity_timeout_ms <= 3_600_000:
            raise ConfigError(f"kinova_gen3.session_inactivity_timeout_ms: must be in "
                              f"[1000, 3600000] [ms], got {self.session_inactivity_timeout_ms}")
        if not 20 <= self.connection_inactivity_timeout_ms <= 60_000:
            hint = (" (it looks like seconds; the unit is ms)"
                    if self.connection_inactivity_timeout_ms < 20 else "")
            raise ConfigError(f"kinova_gen3.connection_inactivity_timeout_ms: must be in "
                              f"[20, 60000] [ms], got {self.connection_inactivity_timeout_ms}"
                              f"{hint}")
