"""The mock driver (registered type ``mock``): simulated servos with lag, latency, noise and
fault injection, behind the same host, shield and Ruckig path as hardware."""

from __future__ import annotations

from xcontrol.drivers.mock.config_mock import MockDriverConfig
from xcontrol.drivers.mock.mock import MockDriver

__all__ = ["MockDriver", "MockDriverConfig"]
