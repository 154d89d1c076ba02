"""Robot drivers (installed as ``xcontrol.drivers``), one directory per driver type.

Each driver directory holds ``config_<robot>.py`` (its frozen config dataclass), ``<robot>.py``
(the :class:`~xcontrol.control.driver.Driver` subclass, registered with
:func:`~xcontrol.control.driver.register_driver`) and ``README.md`` (hardware notes and where each
limit comes from). :func:`load_builtin_drivers` is the one place that imports them, so the
registry is filled explicitly rather than by scattered side-effect imports.
"""

from __future__ import annotations

import importlib

#: Modules holding the built-in drivers, imported by :func:`load_builtin_drivers`.
BUILTIN_DRIVER_MODULES: tuple[str, ...] = ("xcontrol.drivers.mock", "xcontrol.drivers.kinova_gen3",
                                          "xcontrol.drivers.tiago_ros2", "xcontrol.drivers.cia402")


def load_builtin_drivers() -> None:
    """Import every built-in driver module, which registers its driver type (idempotent).

    Driver modules import their vendor SDKs lazily (in ``connect``), so this works without them.
    """
    for module in BUILTIN_DRIVER_MODULES:
        importlib.import_module(module)
