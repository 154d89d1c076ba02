"""Config of the mock driver (registered type ``mock``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from xcontrol.control.driver import DriverConfig
from xcontrol.errors import ConfigError


@dataclass(frozen=True, kw_only=True)
class MockDriverConfig(DriverConfig):
    """Simulated joint servos behind the same host, shield and Ruckig path as hardware.

    Attributes:
        lag_s: First-order time constant of every joint servo [s]; ``0`` follows the command
            exactly.
        latency_ticks: A command takes effect this many commands after it is sent [-] (a real
            robot's bus and servo delay).
        noise: Standard deviation of Gaussian noise on the measured positions [rad] or [m].
        seed: Seed of the noise generator.
        initial_q: Start positions, one per joint [rad] or [m]; default: the middle of each
            joint's commandable range.
        gripper: Whether the simulated robot has a gripper.
        velocity_tolerance: Relative slack of the hardware velocity check [-] (a real servo
            also refuses only clearly excessive steps).
    """

    lag_s: float = 0.02
    latency_ticks: int = 1
    noise: float = 0.0
    seed: int = 0
    initial_q: tuple[float, ...] | None = None
    gripper: bool = False
    velocity_tolerance: float = 1e-6

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lag_s) and 0.0 <= self.lag_s <= 1.0):
            raise ConfigError(f"mock.lag_s must be in [0, 1] [s], got {self.lag_s}")
        if not 0 <= self.latency_ticks <= 100:
            raise ConfigError(f"mock.latency_ticks must be in [0, 100], got "
                              f"{self.latency_ticks}")
        if not (math.isfinite(self.noise) and 0.0 <= self.noise <= 0.1):
            raise ConfigError(f"mock.noise must be in [0, 0.1] [rad], got {self.noise}")
        if not (math.isfinite(self.velocity_tolerance) and 0.0 <= self.velocity_tolerance < 1.0):
            raise ConfigError(f"mock.velocity_tolerance must be in [0, 1), got "
                              f"{self.velocity_tolerance}")
        if self.initial_q is not None and not all(math.isfinite(x) for x in self.initial_q):
            raise ConfigError(f"mock.initial_q must be finite, got {list(self.initial_q)}")
