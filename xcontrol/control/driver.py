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
import types
import typing
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, TypeVar, Union

from xcontrol.control.timing import Clock, MonotonicClock
from xcontrol.control.types import AppliedCommand, JointState
from xcontrol.errors import ConfigError, DriverError, DriverNotConnected
from xcontrol.robots.limits import JointLimits

T = TypeVar("T")
F = TypeVar("F", bound=Callable[..., Any])
D = TypeVar("D", bound="type[Driver]")


# ---------------------------------------------------------------------- config loading
def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Check ``value`` against annotation ``tp`` (converting lists to tuples, ints to floats)."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        arms = [a for a in args if a is not type(None)]
        if len(arms) == 1:  # X | None: report the precise error of X
            return _coerce(value, arms[0], where)
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except ConfigError:
                continue
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping for {tp.__name__}, got {value!r}")
        from_dict = getattr(tp, "from_dict", None)
        if from_dict is not None:
            return from_dict(value, where=where)
        return config_from_dict(tp, value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} items, got {len(value)}: {value!r}")
        return tuple(_coerce(v, a, f"{where}[{i}]")
                     for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        kt, vt = args if args else (Any, Any)
        return {_coerce(k, kt, f"{where} key"): _coerce(v, vt, f"{where}.{k}")
                for k, v in value.items()}
    if isinstance(tp, type):
        if not isinstance(value, tp):
            raise ConfigError(f"{where}: expected {tp.__name__}, got {value!r}")
        return value
    raise ConfigError(f"{where}: cannot check values of type {_type_name(tp)}")


def config_from_dict(cls: type[T], d: Mapping[str, Any], where: str) -> T:
    """Build the frozen config dataclass ``cls`` from a YAML mapping.

    Unknown keys are rejected listing the known ones; each value is checked against the field's
    annotation (``float`` accepts integers, ``tuple[...]`` accepts lists) and the error names
    ``where.key``. Range checks are the dataclass's own ``__post_init__``.

    Args:
        cls: A dataclass type.
        d: The mapping (e.g. one YAML section).
        where: Where the mapping comes from, e.g. ``"robots.yaml:robots.tiago.driver"``.

    Returns:
        The config instance.
    """
    if not isinstance(d, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {d!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(map(str, unknown))}; known: "
                          f"{', '.join(sorted(fields)) or '(none)'}")
    hints = _hints(typing.cast(type, cls))
    kwargs = {k: _coerce(v, hints[k], f"{where}.{k}") for k, v in d.items()}
    missing = [n for n, f in fields.items() if n not in kwargs
               and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"{where}: missing key(s) {', '.join(missing)}")
    try:
        return cls(**kwargs)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from e
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where}: {e}") from e


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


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

    def clear_fault(self) -> None:  # noqa: B027 - optional hook, deliberately a no-op here
        """Ask the backend to reset a fault it reported (backends without one do nothing)."""

    def set_gripper(self, open: bool) -> None:  # noqa: A002 - the interface's word
        """Open (``True``) or close the gripper; drivers without one raise DriverError."""
        del open  # Unused.
        raise DriverError(f"driver {self.name!r} has no gripper")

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
