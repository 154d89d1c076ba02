"""The driver interface every robot backend implements, its config base and the type registry.

A driver is a small subclass of :class:`Driver` (``connect``, ``is_connected``, ``read_state``,
``send_command`` returning the command actually applied, ``disconnect``, optional gripper),
registered under a short type name with :func:`register_driver`::

    @register_driver("mock")
    class MockDriver(Driver):
        config_class = MockDriverConfig
        ...

A YAML driver section selects its type with ``type:``; :func:`make_driver` looks the type up in
the registry (a plain dict that refuses duplicate names, no if/elif factory, no import paths in
YAML) and builds the driver's frozen config with :meth:`DriverConfig.from_dict`, which rejects
unknown keys and wrong types naming the key. Drivers never prompt (calibration prompts live in
``xcontrol calibrate``) and only talk to hardware; the driver host alone validates, clamps and
smooths.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, TypeVar

from xcontrol.control.timing import Clock, MonotonicClock
from xcontrol.control.types import AppliedCommand, JointState
from xcontrol.errors import ConfigError, DriverError, DriverNotConnected
from xcontrol.robots.limits import JointLimits
from xcontrol.schema import build

T = TypeVar("T")
F = TypeVar("F", bound=Callable[..., Any])
D = TypeVar("D", bound="type[Driver]")


# ---------------------------------------------------------------------- config loading
def config_from_dict(cls: type[T], d: Mapping[str, Any], where: str) -> T:
    """Build the frozen config dataclass ``cls`` from a YAML mapping, strictly.

    Unknown keys are rejected listing the known ones; each value is checked against the field's
    annotation and the error names ``where.key``; range checks are the dataclass's own
    ``__post_init__``. This is :func:`xcontrol.schema.build`, the one config reader of xcontrol.
    """
    return build(cls, d, where)


@dataclasses.dataclass(frozen=True, kw_only=True)
class DriverConfig:
    """Base of every driver's config: a frozen, keyword-only dataclass validated on creation.

    Subclasses add their fields (units in the names or a comment next to each field) and check
    ranges in ``__post_init__`` raising :class:`~xcontrol.errors.ConfigError`.
    """

    @classmethod
    def from_dict(cls: type[T], d: Mapping[str, Any], where: str = "driver") -> T:
        """Build from a YAML mapping (without its ``type:`` key); see :func:`config_from_dict`."""
        return config_from_dict(cls, d, where)


# ---------------------------------------------------------------------- the interface
def requires_connected(method: F) -> F:
    """Make a :class:`Driver` method raise :class:`DriverNotConnected` while disconnected."""

    @functools.wraps(method)
    def wrapper(self: Driver, *args: Any, **kwargs: Any) -> Any:
        if not self.is_connected:
            raise DriverNotConnected(f"{type(self).__name__}.{method.__name__}: driver "
                                     f"{self.name!r} is not connected (call connect() first)")
        return method(self, *args, **kwargs)

    return typing.cast(F, wrapper)


class Driver(ABC):
    """One robot backend (hardware SDK, bridge or simulation).

    Subclasses set the class attributes ``name`` (the registered type, set by
    :func:`register_driver`) and ``config_class``, and implement the abstract methods. The
    command a driver receives has already been validated, clamped and smoothed by the driver
    host; the driver may still refuse it the way the hardware would (then it returns what it
    actually holds with ``refused`` set, and reports the fault in its next state).

    Args:
        config: The driver's config (an instance of ``config_class``).
        limits: The robot's joint limits (``hardware_*`` hold the robot's own limits).
        clock: The driver host's monotonic clock, used to stamp states.
    """

    name: ClassVar[str] = ""
    config_class: ClassVar[type[DriverConfig]] = DriverConfig
    has_gripper: ClassVar[bool] = False

    def __init__(self, config: DriverConfig, *, limits: JointLimits,
                 clock: Clock | None = None) -> None:
        if not isinstance(config, self.config_class):
            raise ConfigError(f"{type(self).__name__} needs a {self.config_class.__name__}, got "
                              f"{type(config).__name__}")
        self.config = config
        self.limits = limits
        self.clock: Clock = clock if clock is not None else MonotonicClock()

    @property
    @abstractmethod
    def is_connected(self) -> bool:
        """Whether :meth:`connect` succeeded and :meth:`disconnect` has not been called."""

    @abstractmethod
    def connect(self) -> None:
        """Open the connection to the backend (raises :class:`DriverError` on failure)."""

    @abstractmethod
    def read_state(self) -> JointState:
        """The latest joint state (its ``seq`` does not change when nothing new arrived)."""

    @abstractmethod
    def send_command(self, cmd: AppliedCommand) -> AppliedCommand:
        """Send one command; returns the command actually applied."""

    @abstractmethod
    def disconnect(self) -> None:
        """Close the connection (safe to call twice)."""

    @property
    def commanded_joints(self) -> Any:
        """Bool mask ``(n,)`` of the joints this backend commands, or ``None`` for all of them.

        A backend that drives only some of the robot's joints (one arm of two) reports the
        others at their measured positions; the host then follows the measured values there
        instead of the target's, so the two never disagree.
        """
        return None

    def clear_fault(self) -> None:  # noqa: B027 - optional hook, deliberately a no-op here
        """Ask the backend to reset a fault it reported (backends without one do nothing)."""

    def set_gripper(self, open: bool) -> None:  # noqa: A002 - the interface's word
        """Open (``True``) or close the gripper; drivers without one raise DriverError."""
        del open  # Unused.
        raise DriverError(f"driver {self.name!r} has no gripper")

    @classmethod
    def probe(cls, config: DriverConfig, limits: JointLimits, timeout_s: float = 5.0) -> str:
        """Reach the robot, read one state and say what was found (``xcontrol check
        --connect``); never commands anything. Backends override it to report more (firmware,
        controllers, drives); this default connects, reads one state and disconnects.

        Args:
            config: The driver's config.
            limits: The robot's joint limits.
            timeout_s: How long to wait for the first state [s].

        Returns:
            One line for a person, e.g. ``"state read: 7 joints at [0.00, ...] rad"``.

        Raises:
            DriverError: The backend cannot be reached or sends no state within ``timeout_s``.
        """
        import time

        driver = cls(config, limits=limits)
        driver.connect()
        try:
            deadline = time.monotonic() + timeout_s
            while True:
                try:
                    state = driver.read_state()
                    break
                except DriverError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.02)
        finally:
            driver.disconnect()
        q = ", ".join(f"{x:.3f}" for x in state.q)
        return f"state read: {limits.dof} joints at [{q}] rad" + (
            f", backend fault: {state.fault}" if state.fault else "")

    def __enter__(self) -> Driver:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()


# ---------------------------------------------------------------------- the registry
_REGISTRY: dict[str, type[Driver]] = {}


def register_driver(name: str) -> Callable[[D], D]:
    """Class decorator registering a :class:`Driver` subclass under type ``name``.

    Raises:
        ConfigError: If ``name`` is already registered by another class, or the class lacks a
            ``config_class`` derived from :class:`DriverConfig`.
    """

    def deco(cls: D) -> D:
        if not (isinstance(cls, type) and issubclass(cls, Driver)):
            raise ConfigError(f"register_driver({name!r}) needs a Driver subclass, got {cls!r}")
        if not (isinstance(cls.config_class, type) and issubclass(cls.config_class, DriverConfig)
                and cls.config_class is not DriverConfig):
            raise ConfigError(f"driver {cls.__name__} must set config_class to its own "
                              "DriverConfig subclass")
        other = _REGISTRY.get(name)
        if other is not None and other is not cls:
            raise ConfigError(f"driver type {name!r} is already registered by "
                              f"{other.__module__}.{other.__qualname__}")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def registered_drivers() -> tuple[str, ...]:
    """The registered driver type names, sorted (after loading the built-in drivers)."""
    _load_builtins()
    return tuple(sorted(_REGISTRY))


def driver_class(type_name: str, where: str = "driver") -> type[Driver]:
    """The driver class registered as ``type_name``; raises listing the known types."""
    _load_builtins()
    cls = _REGISTRY.get(type_name)
    if cls is None:
        raise ConfigError(f"{where}.type: unknown driver type {type_name!r}; known: "
                          f"{', '.join(sorted(_REGISTRY)) or '(none)'}")
    return cls


def make_driver(cfg: Mapping[str, Any], *, limits: JointLimits, clock: Clock | None = None,
                where: str = "driver") -> Driver:
    """Build a driver from its YAML section: ``type:`` picks the class, the rest its config.

    Args:
        cfg: The mapping, e.g. ``{"type": "mock", "lag_s": 0.02}``.
        limits: The robot's joint limits.
        clock: The driver host's clock.
        where: Where ``cfg`` comes from, for error messages.

    Returns:
        The (not yet connected) driver.
    """
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"{where}: expected a mapping with a 'type' key, got {cfg!r}")
    if "type" not in cfg:
        raise ConfigError(f"{where}: missing key 'type'; known types: "
                          f"{', '.join(registered_drivers()) or '(none)'}")
    type_name = cfg["type"]
    if not isinstance(type_name, str):
        raise ConfigError(f"{where}.type: expected a string, got {type_name!r}")
    cls = driver_class(type_name, where)
    config = cls.config_class.from_dict({k: v for k, v in cfg.items() if k != "type"},
                                        where=where)
    return cls(config, limits=limits, clock=clock)


def _load_builtins() -> None:
    # The built-in drivers live in the top-level drivers/ package (installed as
    # xcontrol.drivers), one layer out; imported here, lazily, so make_driver works out of the
    # box while xcontrol.control itself never imports them at import time.
    from xcontrol.drivers import load_builtin_drivers

    load_builtin_drivers()
