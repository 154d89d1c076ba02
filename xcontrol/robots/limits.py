"""Per-joint limits of a robot's commanded joints.

All arrays are float64, shape ``(n,)``, in the order of the robot's command joints (the
concatenation of its segment joints, ``LA, RA, TK, LL, RL``). Units: [rad] or [m] for position,
per second for velocity, per second squared for acceleration, per second cubed for jerk. The
arrays are read-only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from xcontrol.errors import RobotModelError


def _frozen(a: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class JointLimits:
    """Hard limits xcontrol enforces, already inside the hardware limits.

    Attributes:
        names: Joint names, shape ``(n,)``.
        lower: Lowest commandable position (hardware lower + margin).
        upper: Highest commandable position (hardware upper - margin).
        velocity: Max |velocity|.
        acceleration: Max |acceleration|.
        jerk: Max |jerk|.
        hardware_lower: The hardware's own lower position limit (URDF), before the margin.
        hardware_upper: The hardware's own upper position limit (URDF), before the margin.
        hardware_velocity: The hardware's own velocity limit (URDF).
        sources: Where each kind of limit comes from, e.g. ``{"jerk": "..."}``.
    """

    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    hardware_lower: np.ndarray
    hardware_upper: np.ndarray
    hardware_velocity: np.ndarray
    sources: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.names)
        for attr in ("lower", "upper", "velocity", "acceleration", "jerk", "hardware_lower",
                     "hardware_upper", "hardware_velocity"):
            arr = _frozen(getattr(self, attr))
            if arr.shape != (n,):
                raise RobotModelError(f"JointLimits.{attr} has shape {arr.shape}, expected ({n},)")
            if not np.all(np.isfinite(arr)):
                raise RobotModelError(f"JointLimits.{attr} has non-finite values: {arr.tolist()}")
            object.__setattr__(self, attr, arr)
        for i, name in enumerate(self.names):
            if not self.lower[i] < self.upper[i]:
                raise RobotModelError(
                    f"joint {name!r}: lower limit {self.lower[i]:.4f} is not below upper "
                    f"limit {self.upper[i]:.4f} (after the margin)")
            for attr in ("velocity", "acceleration", "jerk"):
                if not getattr(self, attr)[i] > 0:
                    raise RobotModelError(f"joint {name!r}: {attr} limit must be > 0, "
                                          f"got {getattr(self, attr)[i]}")

    @property
    def dof(self) -> int:
        """Number of joints."""
        return len(self.names)

    def index(self, name: str) -> int:
        """Position of joint ``name`` in the arrays; raises listing the known joints."""
        try:
            return self.names.index(name)
        except ValueError:
            raise RobotModelError(f"unknown joint {name!r}; known: {', '.join(self.names)}") \
                from None

    def subset(self, names: tuple[str, ...] | list[str]) -> JointLimits:
        """The limits of the joints ``names``, in that order."""
        idx = [self.index(n) for n in names]
        return JointLimits(
            names=tuple(names), lower=self.lower[idx], upper=self.upper[idx],
            velocity=self.velocity[idx], acceleration=self.acceleration[idx],
            jerk=self.jerk[idx], hardware_lower=self.hardware_lower[idx],
            hardware_upper=self.hardware_upper[idx],
            hardware_velocity=self.hardware_velocity[idx], sources=dict(self.sources))
